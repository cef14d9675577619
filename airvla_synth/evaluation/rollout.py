"""One evaluation episode (a policy flown closed loop from one start) and the starts of an evaluation.

`fly_episode(env, policy, attempt)` resets the env to randomizer attempt ``attempt``, lets the policy act
until the env ends the episode (success, collision, divergence, ... or the ``sim.max_episode_s`` timeout)
and returns the env's final ``info`` with the flown path; ``on_frame`` receives ``env.render()`` (the three
cameras side by side) after the reset and after every step, for a video. `evaluation_starts` picks the
attempts: every attempt from the first, or (``flyable``) only those whose plan the randomizer would fly
(`randomize.attempt.check_plan`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from airvla_synth.errors import InputError
from airvla_synth.evaluation.policies import Policy
from airvla_synth.randomize.attempt import check_plan, draw_attempt
from airvla_synth.randomize.config import AttemptConfig
from airvla_synth.randomize.plans import placed_scene
from airvla_synth.scene.spec import SceneSpec
from airvla_synth.sim.env import AirvlaEnv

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
        return out


def fly_episode(env: AirvlaEnv, policy: Policy, attempt: int,
                on_frame: Callable[[np.ndarray], None] | None = None) -> EpisodeResult:
    """Fly ``policy`` from randomizer attempt ``attempt`` until the env ends the episode."""
    start = time.perf_counter()
    observation, info = env.reset(seed=attempt)
    policy.reset(env)
    if on_frame is not None:
        on_frame(env.render())
    steps = 0
    while True:
        observation, _, terminated, truncated, info = env.step(policy.act(observation, env))
        steps += 1
        if on_frame is not None:
            on_frame(env.render())
        if terminated or truncated:
            break
    plan = env.plan
    return EpisodeResult(attempt, dict(info), steps, env.path.copy(), plan.kind, plan.side,
                         time.perf_counter() - start)


@dataclass(frozen=True)
class Starts:
    """The attempts an evaluation flies, and those it skipped (attempt -> the randomizer's reason)."""

    attempts: list[int]
    skipped: dict[int, str]


def evaluation_starts(config: AttemptConfig, spec: SceneSpec, episodes: int, first_attempt: int,
                      flyable: bool) -> Starts:
    """``episodes`` attempts from ``first_attempt`` on; with ``flyable``, skipping those whose plan the randomizer
    rejects before flying it (`check_plan`: decided by the course draws alone, not by x0 or the disturbances)."""
    attempts: list[int] = []
    skipped: dict[int, str] = {}
    k = first_attempt
    while len(attempts) < episodes:
        if flyable:
            plan, _, _ = draw_attempt(config, spec, k)
            verdict, _, _ = check_plan(config, placed_scene(spec, plan.gate_pose), plan)
            if not verdict.accepted:
                skipped[k] = verdict.reason
                k += 1
                if len(skipped) > 10 * episodes + 100:
                    raise InputError(f"{len(skipped)} of {k - first_attempt} attempts from {first_attempt} have plans "
                                     f"the randomizer rejects ({sorted(set(skipped.values()))}): the scene and "
                                     "randomize section leave too few flyable starts", None, "evaluate.starts")
                continue
        attempts.append(k)
        k += 1
    return Starts(attempts, skipped)
