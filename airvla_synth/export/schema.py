"""The dataset schema: keys, LeRobot features, and the state / action definition.

State and action (docs/dataset.md; the 4-DoF-plus-gripper space of the real teleoperation data):

- ``state[k]`` float32 [7] = x, y, z (world metres), yaw (rad, (-pi, pi]) of the flown state
  at the frame instant ``t_k = k / fps``, 0, 0, gripper aperture in [0, 1] (1 = open);
- ``action[k]`` float32 [7] = ``setpoint_{k+1} - state_k`` for x, y, z and yaw (wrapped into
  [-pi, pi)), 0, 0, gripper command in [-1, 1] (+1 = close) at index 6. The setpoint of
  frame k+1 is the flown state at the next frame instant, so the motion part of the
  action equals the state difference exactly; the last frame's motion action is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.export.config import ExportConfig

CAMERAS = ("external", "forward", "downward")
"""The dataset's cameras, in the order their features are declared."""

STATE_NAMES = ("x", "y", "z", "yaw", "pad_0", "pad_1", "gripper_aperture")
ACTION_NAMES = ("dx", "dy", "dz", "dyaw", "pad_0", "pad_1", "gripper_command")
STATE_DIM = len(STATE_NAMES)

OPENPI_CAMERA_KEYS = {"forward": "image", "downward": "wrist_image", "external": "3pov_1"}
"""Layout "openpi": pi0's LeRobot recipes call the main view ``image`` (here the forward
camera the drone flies by), the manipulator view ``wrist_image`` (the downward camera that
sees the gripper) and a third-person view ``3pov_1`` (the fixed external camera)."""


@dataclass(frozen=True)
class DatasetKeys:
    """The dataset key of each camera and of the state and action."""

    images: dict[str, str]
    state: str
    action: str

    @staticmethod
    def from_config(export: ExportConfig) -> DatasetKeys:
        """Keys of ``export.layout`` with ``export.keys`` renames (canonical airvla key -> name)."""
        if export.layout == "openpi":
            images = dict(OPENPI_CAMERA_KEYS)
        else:
            images = {c: f"observation.images.{c}" for c in CAMERAS}
        rename = export.keys
        images = {c: rename.get(f"observation.images.{c}", k) for c, k in images.items()}
        return DatasetKeys(images=images, state=rename.get("observation.state", "observation.state"),
                           action=rename.get("action", "action"))


def features(export: ExportConfig, resolution: int) -> dict[str, dict]:
    """LeRobot ``features`` of the dataset: three uint8 video cameras (H = W = ``resolution``),
    state and action float32 [7] with per-dimension names."""
    keys = DatasetKeys.from_config(export)
    out: dict[str, dict] = {}
    for cam in CAMERAS:
        out[keys.images[cam]] = {"dtype": "video", "shape": (resolution, resolution, 3),
                                 "names": ["height", "width", "channels"]}
    out[keys.state] = {"dtype": "float32", "shape": (STATE_DIM,), "names": list(STATE_NAMES)}
    out[keys.action] = {"dtype": "float32", "shape": (STATE_DIM,), "names": list(ACTION_NAMES)}
    return out


def state_from_flown(positions: np.ndarray, yaws: np.ndarray, apertures: np.ndarray) -> np.ndarray:
    """State [F, 7] float32 from world positions [F, 3] (m), yaws [F] (rad) and apertures [F] in [0, 1]."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    n = len(positions)
    state = np.zeros((n, STATE_DIM), dtype=np.float64)
    state[:, :3] = positions
    state[:, 3] = geo.wrap_angle(np.asarray(yaws, dtype=float).reshape(n))
    # wrap_angle maps to [-pi, pi); the heading convention is (-pi, pi]
    state[state[:, 3] <= -np.pi + 1e-12, 3] = np.pi
    state[:, 6] = np.clip(np.asarray(apertures, dtype=float).reshape(n), 0.0, 1.0)
    return state.astype(np.float32)


def actions_from_states(state: np.ndarray, gripper_command: np.ndarray) -> np.ndarray:
    """Action [F, 7] float32: next frame's state minus this frame's for x, y, z, yaw (wrapped),
    0 for the last frame; the gripper command [F] (clipped to [-1, 1]) at index 6.

    Differences are taken in float64 of the float32 states, so ``state[k] + action[k]`` gives
    ``state[k+1]`` to float32 rounding.
    """
    s = np.asarray(state, dtype=np.float32).astype(np.float64)
    n = len(s)
    action = np.zeros((n, STATE_DIM), dtype=np.float64)
    if n > 1:
        action[:-1, :3] = s[1:, :3] - s[:-1, :3]
        action[:-1, 3] = geo.wrap_angle(s[1:, 3] - s[:-1, 3])
    action[:, 6] = np.clip(np.asarray(gripper_command, dtype=float).reshape(n), -1.0, 1.0)
    return action.astype(np.float32)
