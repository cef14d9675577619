"""From a dataset action to what the low-level MPC tracks during one frame.

A dataset action (`airvla_synth.export.schema`) names the setpoint of the next frame: with the
"delta" meaning ``setpoint_{k+1} = state_k + action_k`` for x, y, z and yaw, with "absolute"
``setpoint_{k+1} = action_k``; index 6 is the gripper command in [-1, 1] (+1 = close), the pads
(4, 5) are ignored. This module is the inverse of the default layout's actions
(`schema.state_and_action`).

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

ACTION_MEANINGS = ("delta", "absolute")
GRIPPER_INDEX = 6


@dataclass(frozen=True)
class Setpoint:
    """The commanded pose of the next frame instant and the gripper command."""

    position: np.ndarray
    """[3] world, m."""
    yaw: float
    """rad, within pi of the state's yaw (no spins)."""
    gripper_command: float
    """in [-1, 1], +1 = close."""


def setpoint_from_action(state: np.ndarray, action: np.ndarray, meaning: str = "delta") -> Setpoint:
    """The setpoint that dataset ``action`` [7] names from dataset ``state`` [7] (x, y, z, yaw, 0, 0, aperture)."""
    if meaning not in ACTION_MEANINGS:
        raise ValueError(f"unknown action meaning {meaning!r} (meanings: {', '.join(ACTION_MEANINGS)})")
    s = np.asarray(state, dtype=np.float32).astype(np.float64)
    a = np.asarray(action, dtype=np.float32).astype(np.float64)
    if meaning == "delta":
        position = s[:3] + a[:3]
        yaw = s[3] + a[3]
    else:
        position = a[:3].copy()
        yaw = s[3] + float(geo.wrap_angle(a[3] - s[3]))
    return Setpoint(position=position, yaw=float(yaw),
                    gripper_command=float(np.clip(a[GRIPPER_INDEX], -1.0, 1.0)))


def action_for_setpoint(state: np.ndarray, position: np.ndarray, yaw: float, gripper_command: float,
                        meaning: str = "delta") -> np.ndarray:
    """The dataset action [7] float32 that names the setpoint (``position`` [3] world m, ``yaw`` rad) from dataset
    ``state`` [7], with ``gripper_command`` at index 6: the forward direction of `setpoint_from_action`."""
    if meaning not in ACTION_MEANINGS:
        raise ValueError(f"unknown action meaning {meaning!r} (meanings: {', '.join(ACTION_MEANINGS)})")
    s = np.asarray(state, dtype=np.float32).astype(np.float64)
    action = np.zeros(7, dtype=np.float64)
    if meaning == "delta":
        action[:3] = np.asarray(position, dtype=float) - s[:3]
        action[3] = geo.wrap_angle(float(yaw) - s[3])
    else:
        action[:3] = position
        action[3] = geo.wrap_angle(float(yaw))
    action[GRIPPER_INDEX] = np.clip(gripper_command, -1.0, 1.0)
    return action.astype(np.float32)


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
