"""From a dataset action to what the low-level MPC tracks during one frame.

A dataset action names the setpoint of the next frame in the dataset's schema
(`airvla_synth.export.schema.DatasetSchema`: the default layout or a matched dataset's names, order,
dtype, gripper range and meaning). The mapping both ways is the export's own
(`schema.actions_for_setpoints`, the forward direction the export writes its actions with, and its
inverse `schema.setpoints_from_actions`); this module only turns its result into a `Setpoint`: with the
"delta" meaning ``setpoint_{k+1} = state_k + action_k`` for each motion quantity the action holds, with
"absolute" ``setpoint_{k+1} = action_k``; quantities the action does not hold stay where they are; the
gripper dimension is the command (delta) or the next aperture (absolute), as a command here (aperture
a <-> command 1 - 2 a); pads are ignored. Roll and pitch dimensions are read but not tracked: the
reference attitude of a frame is level at the setpoint's yaw.

Over the frame [t_k, t_k + T] (T = 1 / fps) the MPC tracks a straight ramp from the measured
position and yaw at t_k to the setpoint at t_k + T, at the constant velocity v (and yaw rate) that
takes; after t_k + T the ramp coasts on with its speed decaying exponentially with time constant
``coast_s``: p(T + s) = setpoint + v c (1 - exp(-s / c)). ``coast_s`` = 0 stops at the setpoint
(the MPC then expects to stop after every frame and lags a steady motion by far); a large one
extrapolates the motion (the MPC anticipates steady deltas). The reference attitude is level at
the ramp's yaw, the reference input hover thrust with the ramp's yaw rate. World frame, metres,
radians, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.dynamics.state import ATTITUDE, POSITION
from airvla_synth.export.schema import DatasetSchema

POSITION_QUANTITIES = ("x", "y", "z")


@dataclass(frozen=True)
class Setpoint:
    """The commanded pose of the next frame instant and the gripper command."""

    position: np.ndarray
    """[3] world, m."""
    yaw: float
    """rad, within pi of the state's yaw (no spins)."""
    gripper_command: float
    """in [-1, 1], +1 = close."""
    roll: float | None = None
    pitch: float | None = None
    """rad, what an action with roll / pitch dimensions names (not tracked: the reference attitude is level);
    None: the current angles."""


def command_from_gripper(value: float, meaning: str) -> float:
    """The gripper command in [-1, 1] of an action's native gripper value: the command itself ("delta") or the
    commanded aperture a in [0, 1] ("absolute": command 1 - 2 a, whose target aperture (1 - command) / 2 is a)."""
    return float(value) if meaning == "delta" else float(1.0 - 2.0 * value)


def gripper_from_command(command: float, meaning: str) -> float:
    """The inverse of `command_from_gripper`: the command ("delta") or the aperture (1 - command) / 2 ("absolute")."""
    command = float(np.clip(command, -1.0, 1.0))
    return command if meaning == "delta" else 0.5 * (1.0 - command)


def setpoint_from_action(layout: DatasetSchema, now: dict[str, np.ndarray], action: np.ndarray,
                         gripper_command: float) -> Setpoint:
    """The setpoint that one dataset ``action`` [Da] of ``layout`` names from ``now`` (the motion quantities [1] of
    the current instant as the state holds them: `DatasetSchema.pose_at`); ``gripper_command``: the command kept
    when the action has no gripper dimension."""
    sp = layout.setpoints_from_actions(now, np.asarray(action).reshape(1, -1))
    command = gripper_command
    if "gripper" in sp:
        command = command_from_gripper(float(sp["gripper"][0]), layout.action_meaning)
    return Setpoint(position=np.array([sp[q][0] for q in POSITION_QUANTITIES]), yaw=float(sp["yaw"][0]),
                    gripper_command=float(np.clip(command, -1.0, 1.0)), roll=float(sp["roll"][0]),
                    pitch=float(sp["pitch"][0]))


def action_for_setpoint(layout: DatasetSchema, now: dict[str, np.ndarray], setpoint: Setpoint) -> np.ndarray:
    """The dataset action [Da] (``layout``'s dtype) that names ``setpoint`` from ``now`` (as in
    `setpoint_from_action`, whose inverse it is); a roll or pitch of None is held (delta 0, absolute the current
    angle). With the "absolute" meaning the angles are wrapped into [-pi, pi)."""
    target = {k: np.asarray(v, dtype=np.float64).reshape(1).copy() for k, v in now.items()}
    for j, q in enumerate(POSITION_QUANTITIES):
        target[q] = np.array([float(setpoint.position[j])])
    for q, angle in (("roll", setpoint.roll), ("pitch", setpoint.pitch), ("yaw", setpoint.yaw)):
        if angle is not None:
            target[q] = np.array([float(angle) if layout.action_meaning == "delta" else float(geo.wrap_angle(angle))])
    target["gripper"] = np.array([gripper_from_command(setpoint.gripper_command, layout.action_meaning)])
    return layout.actions_for_setpoints(now, target)[0]


@dataclass(frozen=True)
class SetpointRamp:
    """The reference of one frame: from ``start_position`` / ``start_yaw`` (at tau = 0) to the setpoint
    at tau = ``duration``, then coasting with time constant ``coast_s``. tau: seconds since the frame began."""

    start_position: np.ndarray
    start_yaw: float
    velocity: np.ndarray
    """[3] m/s along the ramp."""
    yaw_rate: float
    """rad/s along the ramp."""
    duration: float
    coast_s: float

    @staticmethod
    def between(x: np.ndarray, setpoint: Setpoint, duration: float, coast_s: float) -> SetpointRamp:
        """The ramp from the measured state ``x`` [10] (p, v, q_WB) to ``setpoint`` in ``duration`` s."""
        if coast_s < 0:
            raise ValueError(f"coast_s must be >= 0, got {coast_s}")
        x = np.asarray(x, dtype=float)
        yaw = float(geo.yaw_from_quat(x[ATTITUDE]))
        target_yaw = yaw + float(geo.wrap_angle(setpoint.yaw - yaw))
        return SetpointRamp(start_position=x[POSITION].copy(), start_yaw=yaw,
                            velocity=(np.asarray(setpoint.position, float) - x[POSITION]) / duration,
                            yaw_rate=(target_yaw - yaw) / duration, duration=float(duration), coast_s=float(coast_s))

    def sample(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(positions [n, 3], velocities [n, 3], yaws [n], yaw rates [n]) at times ``tau`` [n]."""
        tau = np.asarray(tau, dtype=float).reshape(-1)
        after = np.maximum(tau - self.duration, 0.0)
        if self.coast_s > 0:
            decay = np.exp(-after / self.coast_s)
            travel = np.minimum(tau, self.duration) + self.coast_s * (1.0 - decay)
        else:
            decay = np.zeros_like(tau)
            travel = np.minimum(tau, self.duration)
        speed = np.where(tau < self.duration, 1.0, decay)
        p = self.start_position + travel[:, None] * self.velocity
        v = speed[:, None] * self.velocity
        return p, v, self.start_yaw + travel * self.yaw_rate, speed * self.yaw_rate

    def window(self, tau: float, steps: int, dt: float, hover_thrust: float) -> tuple[np.ndarray, np.ndarray]:
        """MPC reference window from ``tau``: states [steps + 1, 10] (p, v, level attitude at the yaw) and
        inputs [steps, 4] (``hover_thrust``, body rates (0, 0, yaw rate)) at tau + j dt."""
        p, v, yaw, yaw_rate = self.sample(tau + dt * np.arange(steps + 1))
        x_ref = np.concatenate([p, v, geo.quat_from_yaw(yaw)], axis=1)
        u_ref = np.zeros((steps, 4))
        u_ref[:, 0] = hover_thrust
        u_ref[:, 3] = yaw_rate[:steps]
        return x_ref, u_ref
