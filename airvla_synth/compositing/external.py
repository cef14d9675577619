"""The drone drawn into the external (fixed scene) camera's view.

A static room splat has no drone in it, but real external footage always shows the drone.
For the external camera only, the drone asset splat (body frame FLU, origin at the CoM, from
`airvla_synth.splats.drone_asset.drone_splat`) is posed at the episode's ``T_WB(t)`` with its
gripper at aperture ``a(t)`` and concatenated with the scene splat. Body cameras never render
it (they see only the composited gripper layer, see `composite`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from tqdm import tqdm

from airvla_synth.render.api import POSED_PARTS_KEPT, Render, StaticScene
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.drone_asset import drone_splat
from airvla_synth.splats.gaussians import Gaussians

DRONE_PARTS = ("body", "arms", "gripper")


def drone_at(T_WB: np.ndarray, aperture: float, parts: Sequence[str] = DRONE_PARTS) -> Gaussians:
    """The drone asset (``parts``) with the gripper at ``aperture`` in [0, 1], posed at T_WB (4x4, body -> world)."""
    return drone_splat(float(np.clip(aperture, 0.0, 1.0)), parts=tuple(parts)).transformed(np.asarray(T_WB, float))


def scene_with_drone(scene: Gaussians, T_WB: np.ndarray, aperture: float) -> Gaussians:
    """The scene splat plus the whole drone posed at ``T_WB`` with the gripper at ``aperture``
    (for the external camera only)."""
    return Gaussians.concatenate([scene, drone_at(T_WB, aperture)])


def render_external_episode(scene: Gaussians, T_WB: np.ndarray, apertures: np.ndarray, camera: Camera,
                            backend: str = "auto", background=None, progress: bool = False) -> list[Render]:
    """Render ``camera`` (the fixed external view) over an episode with the drone drawn in.

    ``T_WB`` [T, 4, 4] body poses, ``apertures`` [T] gripper apertures, ``background`` rgb as for
    `airvla_synth.render.api.render`; returns one `Render` (rgb, depth, alpha) per frame, each the
    render of `scene_with_drone` (to float32 rounding of the drone's covariances). The room is
    prepared once per episode (`StaticScene`), the drone once per distinct aperture in its body
    frame (the assets of the `POSED_PARTS_KEPT` apertures used last kept, as `StaticScene` keeps their
    prepared data), and moved to ``T_WB`` per frame.
    """
    T_WB = np.asarray(T_WB, float).reshape(-1, 4, 4)
    apertures = np.asarray(apertures, float).reshape(-1)
    if len(apertures) != len(T_WB):
        raise ValueError(f"{len(apertures)} apertures for {len(T_WB)} poses")
    body = lru_cache(maxsize=POSED_PARTS_KEPT)(lambda a: drone_splat(a, parts=DRONE_PARTS))  # per aperture
    frames = tqdm(range(len(T_WB)), desc="external view", unit="frame", disable=not progress)
    static = StaticScene(scene, backend)
    out = []
    for t in frames:
        a = float(np.clip(apertures[t], 0.0, 1.0))
        out.extend(static.render(body(a), [camera], background, pose=T_WB[t]))
    return out
