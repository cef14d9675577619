"""One episode attempt, with no file writes: plan -> reference -> flight -> verdict.

`fly_attempt(attempt_config, spec, attempt_index)`: the plan's draws come from `episode_rng(seed,
attempt_index)` (around the scene's course, or around seed flight (k // rollouts_per_seed) mod n when
the run has seed flights: `randomize.seeds`), then the plant and disturbance draw
(`dynamics.disturbances.Disturbances.draw`) from the same generator, then the goal check, the
reference (`dynamics.reference.plan_reference`), a geometric pre-check of the reference, the
closed-loop flight (`dynamics.executor.fly_frames`: one frame command per frame from the planned reference,
executed as the evaluation env executes a dataset action) and the acceptance of the flown rollout. Attempt k is the
same wherever and whenever it runs, so the accepted episodes of a run are the first ``episodes``
accepted attempts in attempt order.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from airvla_synth.dynamics.config import DynamicsConfig
from airvla_synth.dynamics.disturbances import Disturbances
from airvla_synth.dynamics.executor import fly_frames
from airvla_synth.dynamics.reference import plan_reference
from airvla_synth.dynamics.simulate import mpc_for
from airvla_synth.dynamics.state import POSITION
from airvla_synth.errors import InputError
from airvla_synth.randomize.acceptance import Acceptance, RejectReason, check_goal, check_path, check_rollout
from airvla_synth.randomize.config import AttemptConfig
from airvla_synth.randomize.plans import (
    EpisodePlan,
    check_course,
    draw_plan,
    gate_pose_draw,
    gripper_closed_draw,
    placed_scene,
)
from airvla_synth.randomize.recovery import recovery_metrics
from airvla_synth.randomize.seeds import SeedFlight, load_seed_flights, seed_for_attempt
from airvla_synth.randomness import episode_rng
from airvla_synth.scene.spec import SceneSpec


@dataclass
class Attempt:
    """One attempt: its plan, reference and rollout (None where it was rejected before them), the verdict."""

    plan: EpisodePlan
    reference: Any
    """`dynamics.reference.Reference` or None."""
    rollout: Any
    """`dynamics.simulate.Rollout` or None."""
    acceptance: Acceptance
    stage: str
    """Where the verdict was reached: 'plan', 'reference' or 'rollout'."""
    seconds: float
    disturbances: Disturbances
    """The plant and disturbance draw it was flown with."""

    @property
    def accepted(self) -> bool:
        return self.acceptance.accepted

    @property
    def reason(self) -> str:
        return self.acceptance.reason

    def positions(self) -> np.ndarray | None:
        """Flown positions [T, 3] (or the reference's when it was not flown), world m."""
        if self.rollout is not None:
            return np.asarray(self.rollout.x)[:, POSITION]
        if self.reference is not None:
            return np.asarray(self.reference.x)[:, POSITION]
        return None


def draw_attempt(config: AttemptConfig, spec: SceneSpec, attempt_index: int,
                 flights: tuple[SeedFlight, ...] | None = None,
                 ) -> tuple[EpisodePlan, Disturbances, np.random.Generator]:
    """The draws of attempt ``attempt_index``, in their fixed order from `episode_rng(seed, attempt_index)`:
    the plan (around its seed flight when the run has seed flights; in the episode's placed scene,
    `placed_scene`, with ``randomize.gate_pose``, whose draw has a stream of its own; whether the gripper is
    closed, `gripper_closed_draw`, likewise), then the plant and disturbance draw;
    and the generator, which goes on to drive the rollout's gusts and noise. Raises InputError when the
    scene or a seed flight makes every attempt impossible. ``flights``: the run's seed flights as
    `load_seed_flights` returns them, loaded elsewhere (None: loaded here, from their files)."""
    if flights is None:
        flights = load_seed_flights(config.seeds, spec, config.randomize, config.dynamics)
    if not flights:
        check_course(spec, config.randomize, config.dynamics.vehicle.radius)
    flight = seed_for_attempt(flights, attempt_index, config.randomize.rollouts_per_seed)
    rng = episode_rng(config.seed, attempt_index)
    pose = gate_pose_draw(spec, config.randomize.gate_pose, config.seed, attempt_index)
    if pose is not None and flights:
        raise InputError("gate placement moves the course, but a seed flight is a fixed path through the scene's "
                         "gate: turn one of them off", None, "randomize.gate_pose.enabled")
    plan = draw_plan(placed_scene(spec, pose), config.randomize, config.seed, attempt_index,
                     config.dynamics.vehicle.radius, rng=rng, seed_flight=flight)
    if pose is not None:
        plan = dataclasses.replace(plan, gate_pose=pose)
    if gripper_closed_draw(config.randomize, config.seed, attempt_index):
        plan = dataclasses.replace(plan, gripper_closed=True)
    return plan, Disturbances.draw(rng, config.disturbances), rng


def reference_for(plan: EpisodePlan, dynamics: DynamicsConfig):
    """The reference of ``plan`` (`dynamics.reference.plan_reference`): through its waypoints and yaws, from
    ``plan.reference_start``, with ``plan.waypoint_times`` as the initial timing when it has them (a seed
    flight's). The one definition, for the randomizer and the evaluation env."""
    return plan_reference(plan.waypoints, plan.yaws, dynamics, x0=plan.reference_start, times=plan.waypoint_times)


def fly_attempt(config: AttemptConfig, spec: SceneSpec, attempt_index: int, preflight: bool = True, mpc=None,
                flights: tuple[SeedFlight, ...] | None = None) -> Attempt:
    """Plan, fly and judge attempt ``attempt_index`` of the run (no file writes).

    ``preflight``: reject a reference whose path already collides or misses the gate without
    flying it (the flown rollout is judged by the same checks either way). ``mpc``: a
    `TrackingMPC` to reuse (default: the simulator's own cache). ``flights``: the run's seed flights when
    they were loaded elsewhere (`draw_attempt`; a worker without the driver's files). The plan is judged in
    the episode's placed scene (`plans.placed_scene`: its gate pose, when drawn). Raises InputError
    when the scene's course does not run through its gate (`check_course`).
    """
    start = time.perf_counter()
    plan, disturbances, rng = draw_attempt(config, spec, attempt_index, flights)
    result = evaluate_plan(config, placed_scene(spec, plan.gate_pose), plan, rng, preflight=preflight, mpc=mpc,
                           disturbances=disturbances)
    result.seconds = time.perf_counter() - start
    return result


def check_plan(config: AttemptConfig, spec: SceneSpec, plan: EpisodePlan,
               path: bool = True) -> tuple[Acceptance, str, Any]:
    """The verdict on a plan before anything is flown: the goal inside the room (stage "plan"), a feasible
    reference (`reference_for`) ("reference") and, with ``path``, that reference's path clear of the scene and
    through the gate (`check_path`, "reference"). Returns (verdict, stage, reference or None)."""
    vehicle = config.dynamics.vehicle
    verdict = check_goal(spec, plan.goal, vehicle.radius)
    if not verdict.accepted:
        return verdict, "plan", None
    reference = reference_for(plan, config.dynamics)
    if not reference.feasible:
        return (Acceptance(False, RejectReason.INFEASIBLE_REFERENCE, {"reference_reason": reference.reason}),
                "reference", reference)
    if path:
        verdict = check_path(spec, reference.x[:, POSITION], vehicle, config.randomize)
    return verdict, "reference", reference


def evaluate_plan(config: AttemptConfig, spec: SceneSpec, plan: EpisodePlan, rng: np.random.Generator | None = None,
                  preflight: bool = True, mpc=None, disturbances: Disturbances | None = None) -> Attempt:
    """Judge a given plan: goal check -> reference (from ``plan.reference_start``, with the plan's
    ``waypoint_times`` as its initial timing when it has them) -> (pre-flight path
    check) -> flight from ``plan.x0`` under ``disturbances`` (`fly_frames`) -> acceptance, with the rollout's recovery
    content in the metrics.

    ``rng`` continues the attempt's generator for the simulator's gusts and noise (when they are on).
    """
    disturbances = disturbances or Disturbances()
    start = time.perf_counter()

    def done(verdict: Acceptance, stage: str, reference=None, rollout=None) -> Attempt:
        return Attempt(plan, reference, rollout, verdict, stage, time.perf_counter() - start, disturbances)

    verdict, stage, reference = check_plan(config, spec, plan, path=preflight)
    if not verdict.accepted:
        return done(verdict, stage, reference)
    mpc = mpc or mpc_for(config.dynamics.vehicle, config.dynamics.mpc)
    rollout = fly_frames(plan.x0, reference, config.dynamics, config.execution, mpc, rng, disturbances=disturbances)
    vehicle = config.dynamics.vehicle
    verdict = check_rollout(spec, rollout.t, rollout.x, rollout.u, plan.goal, vehicle, config.randomize,
                            status=rollout.status)
    if rollout.status != "ok":
        verdict.metrics["simulator_reason"] = rollout.reason
    verdict.metrics["recovery"] = recovery_metrics(spec, rollout.t, rollout.x, rollout.x_ref,
                                                   reference.x[:, POSITION], vehicle.radius,
                                                   config.randomize.collision_substeps)
    verdict.metrics["tracking_rmse"] = verdict.metrics["recovery"]["tracking_rmse"]
    verdict.metrics["duration_s"] = float(rollout.t[-1] - rollout.t[0]) if len(rollout.t) else 0.0
    verdict.metrics["reference_retimes"] = int(getattr(reference, "retimes", 0))
    verdict.metrics["frames"] = rollout.metrics.get("frames")
    verdict.metrics["command_clipped_frames"] = rollout.metrics.get("command_clipped_frames")
    return done(verdict, "rollout", reference, rollout)
