"""From a dataset action to the frame command the low-level controller executes (and back).

A dataset action is the command to the low-level controller for the next frame: the pose the vehicle is
asked to be at one frame later, in the dataset's schema (`airvla_synth.export.schema.DatasetSchema`: the
default layout or a matched dataset's names, order, dtype, gripper range and meaning). The mapping both ways
is the export's own (`schema.actions_for_setpoints`, the forward direction the export writes its actions
with, and its inverse `schema.setpoints_from_actions`); this module only turns its result into a `Setpoint`:
with the "delta" meaning ``setpoint_{k+1} = state_k + action_k`` for each motion quantity the action holds,
with "absolute" ``setpoint_{k+1} = action_k``; quantities the action does not hold stay where they are; the
gripper dimension is the command (delta) or the next aperture (absolute), as a command here (aperture
a <-> command 1 - 2 a); pads are ignored. Roll and pitch dimensions are read but not tracked: the
reference attitude of a frame is level at the setpoint's yaw.

What the controller does with the setpoint over the frame (the command limits, the `SetpointRamp` the MPC
tracks, the control steps) is `airvla_synth.dynamics.executor`, the one executor of the data's flights and
the env. World frame, metres, radians, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.dynamics.executor import SetpointRamp
from airvla_synth.export.schema import DatasetSchema

POSITION_QUANTITIES = ("x", "y", "z")

__all__ = ["POSITION_QUANTITIES", "Setpoint", "SetpointRamp", "action_for_setpoint", "command_from_gripper",
           "gripper_from_command", "setpoint_from_action"]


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
