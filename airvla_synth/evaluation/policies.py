"""The scripted policies of the evaluation, over `airvla_synth.sim.AirvlaEnv`: the upper and the lower bound.

A policy is anything with ``name``, ``needs_images`` (whether it reads the cameras), ``reset(env)`` (a new
episode has started in ``env``) and ``act(observation, env) -> action`` (a dataset action [Da] in the env's
schema: `AirvlaEnv.schema`, the default layout or a matched dataset's). The scripted ones read the episode's
plan and the pose from the env (privileged information a learned policy does not get) and name their setpoint
through `AirvlaEnv.action_for` (the export's setpoint -> action mapping, whatever the schema);
`airvla_synth.evaluation.lerobot_policy.LeRobotPolicy` reads only the observation.

`OraclePolicy` tracks the episode's planned reference (`AirvlaEnv.planned_reference`, what the randomizer's
MPC tracks when it makes the data): the reference time is the MPC's own resynchronised clock
(`dynamics.reference.ReferenceClock`, at the frame instants), and the setpoint of each frame is the one whose
setpoint ramp (`sim.setpoint.SetpointRamp`: straight to the setpoint over the frame, then coasting with
``sim.setpoint_coast_s``) is the least-squares fit of the reference over the next ``evaluate.oracle_horizon_s``
(sampled every ``mpc.dt``), per axis and for the yaw. Because the ramp is linear in the commanded step, that
fit is closed form: step = sum_j g_j (r_j - p) / sum_j g_j^2 with g_j the fraction of the step the ramp has
covered at look-ahead j. What limits it is the action interface itself: one setpoint per frame (10 Hz) and
the MPC seeing only that ramp, not the course, with the command delay, the drawn plant and the wind acting
on it; plans whose own reference touches the gate frame cannot be flown cleanly by anything.

`HoverPolicy` commands the start pose (x, y, z, yaw of the first observation) every frame: the vehicle stops
and stays where it was handed over, so it never passes the gate.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.dynamics.config import MPCConfig
from airvla_synth.dynamics.reference import ReferenceClock
from airvla_synth.randomize.trajectory_files import GRIPPER_COMMAND_OPEN
from airvla_synth.sim.config import SimConfig
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.sim.setpoint import Setpoint, SetpointRamp


class Policy(Protocol):
    """What `airvla_synth.evaluation.rollout.fly_episode` flies."""

    name: str
    needs_images: bool

    def reset(self, env: AirvlaEnv) -> None: ...

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray: ...


def ramp_fraction(lookahead: np.ndarray, frame_dt: float, coast_s: float) -> np.ndarray:
    """g(tau) [n]: the fraction of a frame's commanded step that the setpoint ramp has covered ``lookahead``
    [n] s after the frame began (1 at the frame's end, up to 1 + coast_s / frame_dt while coasting)."""
    unit = SetpointRamp(start_position=np.zeros(3), start_yaw=0.0, velocity=np.full(3, 1.0 / frame_dt),
                        yaw_rate=1.0 / frame_dt, duration=frame_dt, coast_s=coast_s)
    return unit.sample(np.asarray(lookahead, dtype=float))[0][:, 0]


class OraclePolicy:
    """Tracks the episode's planned reference (module docstring): at the env's frame rate ``fps`` (Hz), sampling
    the reference every ``mpc.dt`` s over ``horizon_s`` s (``evaluate.oracle_horizon_s``) and fitting the step
    through the env's setpoint ramp (``sim.setpoint_coast_s``)."""

    name = "oracle"
    needs_images = False

    def __init__(self, fps: int, mpc: MPCConfig, sim: SimConfig, horizon_s: float):
        self.frame_dt = 1.0 / fps
        self.sample_dt = float(mpc.dt)
        samples = max(1, int(round(horizon_s / self.sample_dt)))
        self.samples = samples
        self.gain = ramp_fraction(self.sample_dt * np.arange(1, samples + 1), self.frame_dt, sim.setpoint_coast_s)
        self.clock = ReferenceClock.from_config(mpc)
        self._reference = None
        self._t = 0.0

    def reset(self, env: AirvlaEnv) -> None:
        self._reference = env.planned_reference()
        self.clock.reset()
        self._t = 0.0

    def reference_time(self) -> float | None:
        """The reference time (s) the last action was fitted from."""
        return self.clock.tau

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray:
        now = env.current_setpoint()  # the pose as the dataset state holds it
        ref = self._reference
        tau = self.clock(now.position, ref, self._t)
        self._t += self.frame_dt
        x_ref, _ = ref.window(tau, self.samples, self.sample_dt)
        targets = x_ref[1:]
        yaw_now = now.yaw
        ref_yaw = np.array([geo.yaw_from_quat(q) for q in targets[:, 6:10]])
        yaw_err = geo.wrap_angle(ref_yaw - yaw_now)
        g = self.gain
        step = (g[:, None] * (targets[:, :3] - now.position)).sum(axis=0) / float(g @ g)
        yaw_step = float(g @ yaw_err) / float(g @ g)
        return env.action_for(Setpoint(now.position + step, yaw_now + yaw_step, GRIPPER_COMMAND_OPEN))


class HoverPolicy:
    """Holds the start pose (module docstring)."""

    name = "hover"
    needs_images = False

    def __init__(self):
        self._start: Setpoint | None = None

    def reset(self, env: AirvlaEnv) -> None:
        self._start = None

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray:
        if self._start is None:
            now = env.current_setpoint()
            self._start = Setpoint(now.position.copy(), now.yaw, GRIPPER_COMMAND_OPEN)
        return env.action_for(self._start)
