"""``policy=oracle_chunks``: the oracle answering in action chunks, the upper bound of the execution modes.

`OracleChunks` is a chunked policy (`evaluation.runtime.ChunkPolicy`): a call at frame t, from the pose then,
returns ``chunk_size`` actions for frames t, t + 1, ... that a perfect learned policy would predict: frame k's
setpoint is the oracle's least-squares ramp fit (`dynamics.executor.RampFitExpert.fit`) to the planned reference
at the reference time tau + k / fps (tau from the MPC's resynchronised clock at frame t), from the pose the
previous setpoint names
(where the drone is planned to be by then; the pose now for k = 0), and its action names that setpoint from
that pose in the env's schema (`sim.setpoint.action_for_setpoint`). Executed later than computed, or held, it
suffers from latency exactly as a learned chunked policy does, without a network's errors; with the run's own
execution mode the same starts give the cost of the runtime alone. It reads the plan (privileged) and no image.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from airvla_synth.dynamics.config import MPCConfig
from airvla_synth.dynamics.executor import RampFitExpert
from airvla_synth.evaluation.runtime import Chunk
from airvla_synth.sim.config import SimConfig
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.sim.setpoint import Setpoint, action_for_setpoint

CHUNK_SIZE = 20
N_ACTION_STEPS = 10
"""The chunk of the small ACT of bench/closed_loop.py (``chunk_size`` 20, ``n_action_steps`` 10)."""


class OracleChunks:
    """The oracle's chunks (module docstring): at ``fps`` Hz, the fit over ``horizon_s`` sampled every ``mpc.dt``
    through the env's setpoint ramp (``sim.setpoint_coast_s``)."""

    name = "oracle_chunks"
    needs_images = False
    chunked = True
    rtc_enabled = False
    supports_rtc = False

    def __init__(self, fps: int, mpc: MPCConfig, sim: SimConfig, horizon_s: float, chunk_size: int = CHUNK_SIZE,
                 n_action_steps: int = N_ACTION_STEPS):
        self.fps, self.mpc, self.coast_s, self.horizon_s = int(fps), mpc, float(sim.setpoint_coast_s), float(horizon_s)
        self.frame_dt = 1.0 / fps
        self.chunk_size = int(chunk_size)
        self.n_action_steps = int(n_action_steps)
        self.rtc_execution_horizon = self.n_action_steps
        self.ensemble_coeff = None
        self._expert: RampFitExpert | None = None

    def reset(self, env: AirvlaEnv) -> None:
        self._expert = RampFitExpert(env.planned_reference(), self.fps, self.mpc, self.coast_s, self.horizon_s)

    def _fit(self, tau: float, position: np.ndarray, yaw: float, gripper_command: float) -> Setpoint:
        """The setpoint whose ramp from (``position``, ``yaw``) best fits the reference from time ``tau``; the gripper
        command kept."""
        target, target_yaw = self._expert.fit(tau, position, yaw)
        return Setpoint(target, target_yaw, gripper_command)

    def chunk(self, observation: dict[str, Any], env: AirvlaEnv, **rtc: Any) -> Chunk:
        pose = env.pose()
        now = env.current_setpoint()
        # the reference time at the episode time of this frame
        tau = self._expert.clock(now.position, self._expert.reference, float(env.frame_states().t[0]))
        actions = []
        position, yaw = now.position.copy(), now.yaw
        for k in range(self.chunk_size):
            setpoint = self._fit(tau + k * self.frame_dt, position, yaw, now.gripper_command)
            at = {**pose, "x": np.array([position[0]]), "y": np.array([position[1]]), "z": np.array([position[2]]),
                  "yaw": np.array([yaw])}
            actions.append(action_for_setpoint(env.schema, at, setpoint))
            position, yaw = setpoint.position, setpoint.yaw
        return Chunk(np.asarray(actions, dtype=np.float32))

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray:
        return self.chunk(observation, env).actions[0]
