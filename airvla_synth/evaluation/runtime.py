"""Action chunks executed in simulated time: inference latency and the execution modes of ``evaluate.execution``.

Time is counted in dataset frames (``fps``; one `AirvlaEnv.step` is one frame). A policy call made at frame f
from the observation of frame f delivers its chunk at frame f + d, d = `latency_frames` (``evaluate.latency_s``
rounded up to whole frames, or with ``measured`` the call's own wall time, rounded up likewise); action k of a
chunk is meant for frame (its observation's frame) + k, as the policy was trained (action_t from observation_t).
While a chunk is being computed the drone keeps executing what it has; when it has nothing, it holds the last
setpoint it was given (at the start: the start pose). An action is read in the env's schema at the frame it is
executed (`AirvlaEnv.setpoint_for`: a delta action from the pose then, as the dataset's delta was taken).

Modes (`Executor`):

- ``sync``: request a chunk; hold the last setpoint for d frames; execute its first ``n_action_steps`` actions
  (from action 0: the robot waited); request the next. A synchronous robot.
- ``async``: request the next chunk d frames before the current one's ``n_action_steps`` run out (at once when
  that is earlier than its arrival); when it arrives, switch to it at the index of the frame it arrives at
  (its first d actions are stale). If the current chunk runs out first, hold its last setpoint.
- ``ensemble``: ACT's temporal ensembling: a new chunk is requested whenever none is being computed (every frame
  at d = 0, every d frames otherwise); each frame executes the weighted mean of every arrived chunk's action for
  that frame, weights exp(-m i) with i = 0 for the oldest (``temporal_ensemble_coeff`` of the policy's config,
  else ACT's 0.01).
- ``rtc``: LeRobot's own `lerobot.policies.rtc.action_queue.ActionQueue` (RTC enabled) and the policy's
  ``predict_action_chunk(batch, inference_delay=d, prev_chunk_left_over=<the queue's unexecuted original
  actions>)`` (its `RTCProcessor` inpaints the committed prefix): a request is made like ``async``'s, with the
  RTC execution horizon in place of ``n_action_steps``; on arrival the queue is replaced by the chunk less its
  first d actions (`ActionQueue.merge`).
- ``ideal``: time stops while the policy computes (the policy's own ``select_action`` every frame; latency is
  ignored), as in LeRobot's ``lerobot-eval``. An RTC-enabled policy (whose ``select_action`` refuses) runs as
  ``sync`` at d = 0, which is the same schedule.

A chunked policy (``chunked`` true) provides ``chunk(observation, env, **rtc) -> Chunk`` (`LeRobotPolicy`);
its ``n_action_steps`` and ``rtc_execution_horizon`` say how many actions of a chunk it was trained to run.
`InferenceLog` records each call's wall time and the delay it was given.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.sim.setpoint import Setpoint

EXECUTIONS = ("ideal", "sync", "async", "ensemble", "rtc")
"""The execution modes (``evaluate.execution``)."""
ACT_ENSEMBLE_COEFF = 0.01
"""ACT's temporal ensembling coefficient m (weights exp(-m i)), the ACT paper's and LeRobot's suggested value."""


def latency_frames(seconds: float, fps: int) -> int:
    """Whole frames of a latency of ``seconds`` at ``fps`` Hz, rounded up (a chunk is used from the first frame
    that starts after it is ready); 0 for 0."""
    if seconds <= 0:
        return 0
    return int(math.ceil(seconds * fps - 1e-9))


@dataclass
class Chunk:
    """One policy call's output: ``actions`` [n, Da] (the dataset's action space, unnormalised), ``original``
    (the policy's own output before its postprocessor, [n, Da] torch tensor: what RTC inpaints against; None for
    policies without one)."""

    actions: np.ndarray
    original: Any = None


class ChunkPolicy(Protocol):
    """A policy the chunk modes can run (module docstring)."""

    n_action_steps: int
    rtc_execution_horizon: int

    def chunk(self, observation: dict[str, Any], env: AirvlaEnv, **rtc: Any) -> Chunk: ...


@dataclass
class InferenceLog:
    """Per call: wall seconds and the delay (frames) it was given."""

    wall_s: list[float] = field(default_factory=list)
    delay_frames: list[int] = field(default_factory=list)
    held_frames: int = 0
    """Frames the drone held its last setpoint because no action was available."""

    def summary(self) -> dict:
        w = np.asarray(self.wall_s, dtype=float)
        return {"calls": int(w.size), "wall_s_mean": round(float(w.mean()), 5) if w.size else None,
                "wall_s_max": round(float(w.max()), 5) if w.size else None,
                "delay_frames_mean": round(float(np.mean(self.delay_frames)), 3) if self.delay_frames else None,
                "held_frames": int(self.held_frames)}


@dataclass(frozen=True)
class Runtime:
    """What `Executor` runs: ``execution`` (`EXECUTIONS`), ``latency_s`` (s, or ``"measured"``), ``fps``;
    ``horizon``: actions of a chunk executed before the next one is due in ``sync``, ``async`` and ``rtc`` (RTC's
    execution horizon), None: the policy's own (``n_action_steps``; ``rtc_execution_horizon`` for ``rtc``)."""

    execution: str
    latency_s: float | str
    fps: int
    horizon: int | None = None

    def __post_init__(self):
        if self.execution not in EXECUTIONS:
            raise ValueError(f"unknown execution {self.execution!r} ({', '.join(EXECUTIONS)})")
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"an execution horizon is at least 1 action, got {self.horizon}")

    def delay(self, wall_s: float) -> int:
        """The delay in frames of a call that took ``wall_s`` wall seconds."""
        return latency_frames(wall_s if self.latency_s == "measured" else float(self.latency_s), self.fps)


@dataclass
class _Pending:
    ready: int
    obs_frame: int
    chunk: Chunk
    delay: int
    index_before: int | None = 0


class Executor:
    """Runs one episode of ``policy`` (a `ChunkPolicy`) under ``runtime``: `action(observation, env)` once per
    frame gives the action to step the env with (module docstring)."""

    def __init__(self, runtime: Runtime, policy: ChunkPolicy, ensemble_coeff: float = ACT_ENSEMBLE_COEFF):
        self.runtime = runtime
        self.mode = "sync" if runtime.execution == "ideal" else runtime.execution
        self.policy = policy
        own = policy.rtc_execution_horizon if self.mode == "rtc" else policy.n_action_steps
        self.horizon = max(1, int(own if runtime.horizon is None else runtime.horizon))
        self.ensemble_coeff = float(ensemble_coeff)
        self.log = InferenceLog()
        self.frame = 0
        self.pending: _Pending | None = None
        self.held: Setpoint | None = None
        self.chunk: np.ndarray | None = None
        self.obs_frame = 0
        self.executed = 0
        self.ensemble: list[tuple[int, np.ndarray]] = []
        self.queue = None
        if self.mode == "rtc":
            from lerobot.policies.rtc.action_queue import ActionQueue  # lazy: LeRobot is heavy and optional
            from lerobot.policies.rtc.configuration_rtc import RTCConfig  # lazy: as above

            self.queue = ActionQueue(RTCConfig(enabled=True, execution_horizon=self.horizon))

    # -------------------------------------------------------------------------------------------- schedule
    def _wants_request(self) -> bool:
        if self.pending is not None:
            return False
        if self.mode == "ensemble":
            return True
        if self.mode == "sync":
            return self.chunk is None or self.executed >= min(self.horizon, len(self.chunk))
        if self.mode == "rtc" and self.queue.queue is None:
            return True
        if self.mode == "async" and self.chunk is None:
            return True
        # async / rtc: request d frames (the last delay) before the horizon of the current chunk runs out
        d = self.log.delay_frames[-1] if self.log.delay_frames else 0
        return self.frame - self.obs_frame + d >= self.horizon

    def _request(self, observation: dict[str, Any], env: AirvlaEnv) -> None:
        extra: dict[str, Any] = {}
        index_before: int | None = 0
        if self.mode == "rtc":
            # the delay is not known before the call when measured: the last one's (the configured one first)
            guess = self.log.delay_frames[-1] if self.log.delay_frames else self.runtime.delay(0.0)
            # the first chunk of an episode has no queue to count consumed actions in (the drone held meanwhile)
            index_before = None if self.queue.queue is None else self.queue.get_action_index()
            extra = {"inference_delay": guess, "prev_chunk_left_over": self.queue.get_left_over()}
        start = time.perf_counter()
        chunk = self.policy.chunk(observation, env, **extra)
        wall = time.perf_counter() - start
        delay = 0 if self.runtime.execution == "ideal" else self.runtime.delay(wall)
        self.log.wall_s.append(wall)
        self.log.delay_frames.append(delay)
        self.pending = _Pending(self.frame + delay, self.frame, chunk, delay, index_before)

    def _arrive(self) -> None:
        p = self.pending
        if p is None or p.ready > self.frame:
            return
        self.pending = None
        if self.mode == "rtc":
            import torch  # lazy: only LeRobot policies run rtc

            processed = torch.as_tensor(p.chunk.actions)
            original = p.chunk.original if p.chunk.original is not None else processed
            self.queue.merge(original, processed, p.delay, p.index_before)
            self.obs_frame = p.obs_frame
            return
        if self.mode == "ensemble":
            self.ensemble.append((p.obs_frame, np.asarray(p.chunk.actions, dtype=float)))
            self.ensemble = [(s, a) for s, a in self.ensemble if self.frame - s < len(a)]
            return
        self.chunk = np.asarray(p.chunk.actions, dtype=float)
        self.obs_frame = p.obs_frame
        self.executed = 0

    def _select(self) -> np.ndarray | None:
        if self.mode == "rtc":
            action = self.queue.get()
            return None if action is None else np.asarray(action.cpu().numpy(), dtype=float)
        if self.mode == "ensemble":
            rows = [a[self.frame - s] for s, a in self.ensemble if 0 <= self.frame - s < len(a)]
            if not rows:
                return None
            w = np.exp(-self.ensemble_coeff * np.arange(len(rows)))  # oldest first, as ACT's ensembler
            return (w[:, None] * np.asarray(rows)).sum(axis=0) / w.sum()
        if self.chunk is None:
            return None
        if self.mode == "sync":
            if self.executed >= min(self.horizon, len(self.chunk)):
                return None
            self.executed += 1
            return self.chunk[self.executed - 1]
        i = self.frame - self.obs_frame
        return self.chunk[i] if 0 <= i < len(self.chunk) else None

    # -------------------------------------------------------------------------------------------- per frame
    def action(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray:
        """The action [Da] for the current frame (call once per frame, with the frame's observation)."""
        if self.held is None:
            self.held = env.current_setpoint()
        self._arrive()
        if self._wants_request():
            self._request(observation, env)
            self._arrive()  # at d = 0 it is there at once
        action = self._select()
        if action is None:
            self.log.held_frames += 1
            action = env.action_for(self.held)
        else:
            action = np.asarray(action, dtype=env.action_space.dtype)
            self.held = env.setpoint_for(np.clip(action, env.action_space.low, env.action_space.high))
        self.frame += 1
        return np.asarray(action, dtype=env.action_space.dtype)


def executor_for(runtime: Runtime | None, policy: Any) -> Executor | None:
    """The `Executor` that flies ``policy`` under ``runtime``, or None where the policy acts every frame itself
    (no runtime; a scripted policy, which is not ``chunked``; ``ideal`` with a policy whose ``select_action``
    runs). ``rtc`` gives the policy its RTC processor (`LeRobotPolicy.enable_rtc`, with the runtime's horizon)."""
    if runtime is None or not getattr(policy, "chunked", False):
        return None
    if runtime.execution == "ideal" and not getattr(policy, "rtc_enabled", False):
        return None
    if runtime.execution == "rtc":
        policy.enable_rtc(runtime.horizon)
    coeff = getattr(policy, "ensemble_coeff", None)
    return Executor(runtime, policy, ACT_ENSEMBLE_COEFF if coeff is None else float(coeff))
