"""The scripted policies of the evaluation, over `airvla_synth.sim.AirvlaEnv`: the upper and the lower bound.

A policy is anything with ``name``, ``needs_images`` (whether it reads the cameras), ``reset(env)`` (a new
episode has started in ``env``) and ``act(observation, env) -> action`` (a dataset action [Da] in the env's
schema: `AirvlaEnv.schema`, the default layout or a matched dataset's). The scripted ones read the episode's
plan and the pose from the env (privileged information a learned policy does not get) and name their setpoint
through `AirvlaEnv.action_for` (the export's setpoint -> action mapping, whatever the schema);
`airvla_synth.evaluation.lerobot_policy.LeRobotPolicy` reads only the observation.

`OraclePolicy` flies the episode's planned reference (`AirvlaEnv.planned_reference`) with the expert the
randomizer makes its data with (`dynamics.executor.RampFitExpert`): the reference time is the MPC's own
resynchronised clock (`dynamics.reference.ReferenceClock`, at the frame instants), and the command of each
frame is the one whose setpoint ramp (`dynamics.executor.SetpointRamp`: straight to the setpoint over the
frame, then coasting with ``sim.setpoint_coast_s``) is the least-squares fit of the reference over the next
``evaluate.oracle_horizon_s`` (sampled every ``mpc.dt``), per axis and for the yaw. With the default look-ahead
(the MPC's horizon, the expert's) it commands what the data's expert commands from the same pose. What
limits it is the action interface itself: one command per frame (10 Hz), the MPC seeing only that ramp, with
the command delay, the drawn plant and the wind acting on it.

`ReplayPolicy` replays a finished run's dataset episodes: from the attempt's start (the env's reset to that
attempt draws the recorded plan, plant and disturbances) it returns the episode's recorded actions in order,
then holds the last pose; `replay_gap_m` is the largest distance between the replayed and the flown path.

`HoverPolicy` commands the start pose (x, y, z, yaw of the first observation) every frame: the vehicle stops
and stays where it was handed over, so it never passes the gate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np

from airvla_synth.dynamics.config import MPCConfig
from airvla_synth.dynamics.executor import RampFitExpert
from airvla_synth.errors import InputError
from airvla_synth.export.lerobot import read_synthesis_table
from airvla_synth.export.schema import DatasetSchema
from airvla_synth.randomize.trajectory_files import read_attempt
from airvla_synth.sim.config import SimConfig
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.sim.setpoint import Setpoint


class Policy(Protocol):
    """What `airvla_synth.evaluation.rollout.fly_episode` flies."""

    name: str
    needs_images: bool

    def reset(self, env: AirvlaEnv) -> None: ...

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray: ...


class OraclePolicy:
    """Tracks the episode's planned reference (module docstring): the data's own expert
    (`dynamics.executor.RampFitExpert`) at the env's frame rate ``fps`` (Hz), sampling the reference every
    ``mpc.dt`` s over ``horizon_s`` s (``evaluate.oracle_horizon_s``) and fitting the step through the env's
    setpoint ramp (``sim.setpoint_coast_s``)."""

    name = "oracle"
    needs_images = False

    def __init__(self, fps: int, mpc: MPCConfig, sim: SimConfig, horizon_s: float):
        self.fps = int(fps)
        self.mpc = mpc
        self.coast_s = float(sim.setpoint_coast_s)
        self.horizon_s = float(horizon_s)
        self._expert: RampFitExpert | None = None

    def reset(self, env: AirvlaEnv) -> None:
        self._expert = RampFitExpert(env.planned_reference(), self.fps, self.mpc, self.coast_s, self.horizon_s)

    def reference_time(self) -> float | None:
        """The reference time (s) the last action was fitted from."""
        return None if self._expert is None else self._expert.tau

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray:
        now = env.current_setpoint()  # the pose as the dataset state holds it
        position, yaw = self._expert(now.position, now.yaw)
        return env.action_for(Setpoint(position, yaw, now.gripper_command))  # the gripper stays as it is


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
            self._start = Setpoint(now.position.copy(), now.yaw, now.gripper_command)
        return env.action_for(self._start)


class ReplayPolicy:
    """Replays the episodes of the LeRobot dataset ``dataset`` (module docstring): ``attempts`` are the attempts
    its episodes came from (its synthesis table), in episode order; the actions are read from the dataset's
    ``layout.keys.action`` column, the flown path from the attempt's trajectory file (control rate) in the first
    of ``trajectories`` (folders) that has it."""

    name = "replay"
    needs_images = False

    def __init__(self, dataset: str | Path, trajectories: list[Path], layout: DatasetSchema,
                 field: str = "evaluate.replay_run"):
        import pandas as pd  # lazy: pandas is slow to import

        dataset = Path(dataset)
        root = dataset
        table = read_synthesis_table(dataset)
        files = sorted((dataset / "data").glob("chunk-*/file-*.parquet"))
        if table.empty or not files:
            raise InputError(f"no finished run here: {dataset} has no synthesis table or data files", str(root), field)
        data = pd.concat([pd.read_parquet(f, columns=["episode_index", "frame_index", layout.keys.action])
                          for f in files]).sort_values(["episode_index", "frame_index"])
        self.run_dir = root
        self._actions: dict[int, np.ndarray] = {}
        self._paths: dict[int, np.ndarray] = {}
        for episode, attempt in zip(table["episode_index"], table["attempt_index"], strict=True):
            rows = data[data["episode_index"] == episode][layout.keys.action]
            self._actions[int(attempt)] = np.stack([np.asarray(a) for a in rows]).astype(layout.action.dtype)
            traj = next((t for t in (read_attempt(folder, int(attempt)) for folder in trajectories)
                         if t is not None and t.x is not None), None)
            if traj is None:
                raise InputError(f"attempt {attempt}'s trajectory file is in none of "
                                 f"{', '.join(str(f) for f in trajectories)}", str(dataset), field)
            self._paths[int(attempt)] = traj.x[:, :3]
        self.attempts = [int(a) for a in table.sort_values("episode_index")["attempt_index"]]
        """The attempts flown, in episode order."""
        self._queue: list[np.ndarray] = []
        self._hold: Setpoint | None = None

    def reset(self, env: AirvlaEnv) -> None:
        if env.attempt not in self._actions:
            raise ValueError(f"attempt {env.attempt} is not an episode of {self.run_dir}")
        self._queue = list(self._actions[env.attempt])
        self._hold = None

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray:
        if self._queue:
            return self._queue.pop(0)
        if self._hold is None:
            now = env.current_setpoint()
            self._hold = Setpoint(now.position.copy(), now.yaw, now.gripper_command)
        return env.action_for(self._hold)

    def episode_fields(self, attempt: int, path: np.ndarray) -> dict:
        """``replay_gap_m``: the largest distance (m) between the replayed ``path`` [n, 3] and the flown one over
        the control instants both have; ``replayed_steps``: how many that is."""
        flown = self._paths[attempt]
        n = min(len(flown), len(path))
        gap = float(np.max(np.linalg.norm(np.asarray(path)[:n] - flown[:n], axis=1))) if n else float("nan")
        return {"replay_gap_m": gap, "replayed_steps": n, "recorded_steps": len(flown)}
