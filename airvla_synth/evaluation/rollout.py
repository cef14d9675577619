"""One evaluation episode (a policy flown closed loop from one start) and the starts of an evaluation.

`fly_episode(env, policy, attempt)` resets the env to randomizer attempt ``attempt``, lets the policy act
until the env ends the episode (success, collision, divergence, ... or the ``sim.max_episode_s`` timeout)
and returns the env's final ``info`` with the flown path; ``on_frame`` receives ``env.render()`` (the three
cameras side by side) after the reset and after every step, for a video. With a ``runtime``
(`evaluation.runtime.Runtime`: ``evaluate.execution`` and ``latency_s``) a chunked policy's chunks are executed
in simulated time by `runtime.Executor`; with a ``codec`` (`evaluation.codec.FrameCodec`) every camera image
the policy sees has been through the dataset's video codec (the video shows the renders). `evaluation_starts` picks the
attempts: every attempt from the first, or (``flyable``) only those whose plan the randomizer would fly
(`randomize.attempt.check_plan`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from airvla_synth.errors import InputError
from airvla_synth.evaluation.codec import FrameCodec
from airvla_synth.evaluation.policies import Policy
from airvla_synth.evaluation.runtime import InferenceLog, Runtime, executor_for
from airvla_synth.randomize.attempt import check_plan, draw_attempt
from airvla_synth.randomize.config import AttemptConfig
from airvla_synth.randomize.plans import placed_scene
from airvla_synth.scene.spec import SceneSpec
from airvla_synth.sim.env import PIXELS, AirvlaEnv

EPISODE_FIELDS = ("success", "outcome", "gate_passed", "reached_goal", "hover_after_gate", "collision", "collided_with",
                  "reason", "min_frame_clearance", "min_clearance", "path_length", "time", "goal_distance",
                  "command_clips")
"""The per-episode results of ``eval.json`` (env ``info`` names; ``success`` is ``is_success``)."""


@dataclass
class EpisodeResult:
    """One flown evaluation episode: the env's final ``info``, ``steps`` frames, the ``path`` [n, 3] (world m,
    at the control instants), the plan's kind and recovery side, and the wall ``seconds`` it took."""

    attempt: int
    info: dict
    steps: int
    path: np.ndarray
    plan_kind: str
    recovery_side: str | None
    seconds: float
    inference: InferenceLog | None = None
    """The chunk executor's log (None: the policy acted every frame itself)."""
    codec_s: float = 0.0
    """Wall seconds spent round-tripping observations through the dataset codec."""
    gate_pose: dict | None = None
    """The episode's gate placement (`randomize.plans.gate_pose_draw` record; None: the scene's gate)."""

    @property
    def success(self) -> bool:
        return bool(self.info["is_success"])

    def record(self) -> dict:
        """The episode's entry of ``eval.json``."""
        out: dict = {"attempt": self.attempt}
        for name in EPISODE_FIELDS:
            out[name] = self.info["is_success" if name == "success" else name]
        out.update({"steps": self.steps, "plan_kind": self.plan_kind, "recovery_side": self.recovery_side,
                    "seconds": round(self.seconds, 3)})
        if self.inference is not None:
            out["inference"] = self.inference.summary()
        if self.codec_s:
            out["codec_s"] = round(self.codec_s, 3)
        if self.gate_pose is not None:
            out["gate_pose"] = self.gate_pose
        return out


def fly_episode(env: AirvlaEnv, policy: Policy, attempt: int,
                on_frame: Callable[[np.ndarray], None] | None = None, runtime: Runtime | None = None,
                codec: FrameCodec | None = None,
                on_state: Callable[[AirvlaEnv], None] | None = None) -> EpisodeResult:
    """Fly ``policy`` from randomizer attempt ``attempt`` until the env ends the episode (module docstring).
    ``on_state(env)`` is called before every action is chosen, with the env at the state the vehicle flies that
    frame from (``airvla-synth dagger`` records the visited states there)."""
    start = time.perf_counter()
    observation, info = env.reset(seed=attempt)
    policy.reset(env)
    coded = policy if codec is None else CodedObservations(policy, codec)
    executor = executor_for(runtime, coded)
    if on_frame is not None:
        on_frame(env.render())
    steps = 0
    while True:
        if on_state is not None:
            on_state(env)
        action = coded.act(observation, env) if executor is None else executor.action(observation, env)
        observation, _, terminated, truncated, info = env.step(action)
        steps += 1
        if on_frame is not None:
            on_frame(env.render())
        if terminated or truncated:
            break
    plan = env.plan
    return EpisodeResult(attempt, dict(info), steps, env.path.copy(), plan.kind, plan.side,
                         time.perf_counter() - start, None if executor is None else executor.log,
                         getattr(coded, "seconds", 0.0), plan.gate_pose)


class CodedObservations:
    """``policy`` seeing every camera image of an observation after ``codec`` (`FrameCodec.roundtrip`), only
    when it is called (a chunk executor calls it once per chunk); everything else is the policy's.
    ``seconds``: wall time spent in the codec."""

    def __init__(self, policy, codec: FrameCodec):
        self._policy = policy
        self._codec = codec
        self.seconds = 0.0

    def __getattr__(self, name):
        return getattr(self._policy, name)

    def _coded(self, observation: dict[str, Any]) -> dict[str, Any]:
        if PIXELS not in observation:
            return observation
        start = time.perf_counter()
        pixels = {cam: self._codec.roundtrip(img) for cam, img in observation[PIXELS].items()}
        self.seconds += time.perf_counter() - start
        return {**observation, PIXELS: pixels}

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray:
        return self._policy.act(self._coded(observation), env)

    def chunk(self, observation: dict[str, Any], env: AirvlaEnv, **rtc: Any):
        return self._policy.chunk(self._coded(observation), env, **rtc)


@dataclass(frozen=True)
class Starts:
    """The attempts an evaluation flies, and those it skipped (attempt -> the randomizer's reason)."""

    attempts: list[int]
    skipped: dict[int, str]


class StartSequence:
    """The held-out starts of an evaluation as an endless sequence: ``starts[i]`` is the i-th attempt from
    ``first_attempt`` on (with ``flyable``, among those whose plan the randomizer would fly), the same attempts
    in the same order as `evaluation_starts`; computed on demand and kept. ``lerobot-eval`` seeds map through it
    (episode seed i -> ``starts[i]``)."""

    def __init__(self, config: AttemptConfig, spec: SceneSpec, first_attempt: int, flyable: bool):
        self.config, self.spec, self.flyable = config, spec, flyable
        self.attempts: list[int] = []
        self.skipped: dict[int, str] = {}
        self.first_attempt = first_attempt
        self._next = first_attempt

    def __getitem__(self, index: int) -> int:
        if index < 0:
            raise IndexError(f"start index must be >= 0, got {index}")
        while len(self.attempts) <= index:
            k = self._next
            self._next += 1
            if self.flyable:
                plan, _, _ = draw_attempt(self.config, self.spec, k)
                verdict, _, _ = check_plan(self.config, placed_scene(self.spec, plan.gate_pose), plan)
                if not verdict.accepted:
                    self.skipped[k] = verdict.reason
                    if len(self.skipped) > 10 * len(self.attempts) + 100:
                        raise InputError(f"{len(self.skipped)} of {k + 1 - self.first_attempt} attempts from "
                                         f"{self.first_attempt} have plans the randomizer rejects "
                                         f"({sorted(set(self.skipped.values()))}): the scene and randomize section "
                                         "leave too few flyable starts", None, "evaluate.starts")
                    continue
            self.attempts.append(k)
        return self.attempts[index]


def evaluation_starts(config: AttemptConfig, spec: SceneSpec, episodes: int, first_attempt: int,
                      flyable: bool) -> Starts:
    """``episodes`` attempts from ``first_attempt`` on; with ``flyable``, skipping those whose plan the randomizer
    rejects before flying it (`check_plan`: decided by the course draws alone, not by x0 or the disturbances)."""
    sequence = StartSequence(config, spec, first_attempt, flyable)
    attempts = [sequence[i] for i in range(episodes)]
    return Starts(attempts, dict(sequence.skipped))
