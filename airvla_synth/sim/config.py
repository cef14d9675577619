"""Config section of the closed-loop evaluation env (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class SimConfig:
    """How `airvla_synth.sim.AirvlaEnv` executes dataset actions and ends episodes.

    The success test reuses the data's acceptance tolerances (``randomize.hover_position_tol``,
    ``hover_speed_tol``, ``hover_window_s``), the collision test ``vehicle.radius`` and
    ``randomize.collision_substeps``, divergence ``simulation.divergence_m`` / ``divergence_tilt_deg``:
    an evaluated flight succeeds where an accepted data episode would.
    """

    max_episode_s: float = bounded(gt=0)
    """Episodes are truncated ("timeout") after this long, s."""
    setpoint_coast_s: float = bounded(ge=0)
    """The MPC reference of a frame is a ramp from the state to the commanded setpoint over the frame that
    then coasts on, its speed decaying with this time constant (s; 0 = stop at the setpoint), see `sim.setpoint`."""
    command_limits: bool
    """Filter every frame command to a feasible one before the MPC tracks it (`dynamics.executor.CommandLimits`:
    the reference planner's speed, acceleration and yaw-rate limits); the data's flights are flown the same way."""
    max_step_m: float = bounded(gt=0)
    """Bound of the motion action per axis and frame (the action space; larger actions are clipped), m."""
    max_step_yaw_deg: float = bounded(gt=0, le=180)
    """Bound of the yaw action per frame, deg."""
    gripper_rate: float = bounded(gt=0)
    """Gripper aperture change per second towards the commanded aperture (1 - command) / 2, 1/s."""
    payload_kg: float = bounded(ge=0)
    """Mass added to the plant during the episode (a carried payload) that the MPC is not told about, kg; with a
    payload (> 0) the disturbance observer (``simulation.disturbance_observer_gain``) is off for the episode (the
    paper's MPC has none), so the payload shows as the hover sag it causes."""
    payload_at: float | Literal["grasp"]
    """When the payload is added: a time from the episode start, s (0 = at take-off), or ``grasp``: when the
    gripper has closed (aperture 0)."""
    close_gripper_at: float | None
    """A scripted gripper close: from this time on (s from the start; checked at each frame) the gripper command
    is close (+1) whatever the policy commands, so a navigation policy can be flown under load; null: the
    policy's command."""
    goal: Literal["region", "drawn"]
    """Where the vehicle must hover: anywhere on the goal segment the randomizer draws from (the object's
    reference point + (0, 0, h), `randomize.plans.goal_point`, h in ``randomize.goal_height``: the prompt does
    not say h) or at the episode's drawn goal."""
