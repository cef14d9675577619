"""The DAgger expert: the frame command the data's expert gives from a state the policy visited.

At a visited state x [10] (p, v, q_WB; world frame, SI units) of an episode whose randomizer plan is ``plan``,
the expert re-plans from x (`replanned`: the plan in ``replan`` mode, its reference starting at x with x's
velocity, tilt and yaw) through what is left of the course and flies it with the randomizer's own expert
(`dynamics.executor.expert_command`: the `RampFitExpert`'s first frame command through the command limits, what
`dynamics.executor.fly_frames` executes over the first frame of a replan attempt started at x). What is left of
the course:

- the gate not yet passed: the gate entry (only while the vehicle is still before it along the crossing direction),
  the gate exit (or a seed flight's crossing) and every waypoint after it, to the goal; the start and a recovery
  waypoint are dropped (they are where the data's episodes come from, not where the expert goes);
- the gate passed (`sim.AirvlaEnv.gate_passed`): the goal alone.

A state is dropped (no label) when no feasible plan exists from it, judged by the randomizer's plan checks
(`randomize.attempt.check_plan`: the goal in the room, a feasible reference, its path clear of the scene and
through the gate); after the gate, the path is checked for collisions only (it need not cross the gate again).
`expert_label` returns the command, or the reason the state was dropped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.dynamics.executor import expert_command
from airvla_synth.dynamics.state import ATTITUDE, POSITION
from airvla_synth.randomize.acceptance import RejectReason
from airvla_synth.randomize.attempt import check_plan
from airvla_synth.randomize.config import AttemptConfig
from airvla_synth.randomize.plans import EpisodePlan
from airvla_synth.scene.obstacles import densify, first_collision
from airvla_synth.scene.spec import SceneSpec

GATE_ENTRY = "gate_entry"
AFTER_ENTRY = ("gate_exit", "gate_crossing")
"""The waypoint after the gate entry: the scene course's exit, or a seed flight's crossing point."""


@dataclass(frozen=True)
class ExpertLabel:
    """The expert's command from one visited state, or why there is none."""

    setpoint: np.ndarray | None
    """[4] x, y, z (world m) and yaw (rad, wrapped to [-pi, pi)) of the frame command; None: dropped."""
    reason: str
    """"" when labelled; else the plan check's reason (``infeasible_reference``, ``collision:<surface>``,
    ``gate_miss``, ``goal_out_of_room``)."""
    clipped: bool = False
    """The command limits changed the expert's command."""

    @property
    def labelled(self) -> bool:
        return self.setpoint is not None


def replanned(plan: EpisodePlan, x: np.ndarray, gate_passed: bool) -> EpisodePlan:
    """``plan`` re-planned from state ``x`` [10] (module docstring): ``replan`` mode with x0 = x, the waypoints
    [x's position, what is left of the course] and their yaws (x's yaw first), no recovery waypoint and no given
    timing (the reference allocates its own)."""
    x = np.asarray(x, dtype=float)
    names = list(plan.waypoint_names)
    if gate_passed:
        keep = [len(names) - 1]
    else:
        entry = names.index(GATE_ENTRY)
        before = float((x[POSITION] - plan.waypoints[entry]) @ plan.crossing_direction) < 0.0
        first = entry if before else next(i for i, n in enumerate(names) if n in AFTER_ENTRY)
        keep = list(range(first, len(names)))
    yaw = float(geo.yaw_from_quat(x[ATTITUDE]))
    waypoints = np.concatenate([x[None, POSITION], plan.waypoints[keep]])
    yaws = np.concatenate([[yaw], plan.yaws[keep]])
    return dataclasses.replace(plan, mode="replan", x0=x.copy(), waypoints=waypoints, yaws=yaws,
                               waypoint_names=("start", *(names[i] for i in keep)), waypoint_times=None,
                               recovery=False, side=None, recovery_point=None)


def expert_label(config: AttemptConfig, spec: SceneSpec, plan: EpisodePlan, x: np.ndarray,
                 gate_passed: bool) -> ExpertLabel:
    """The expert's frame command from state ``x`` [10] of the episode ``plan`` in its placed scene ``spec``
    (`randomize.plans.placed_scene`), the gate passed or not (module docstring)."""
    x = np.asarray(x, dtype=float).copy()
    x[ATTITUDE] /= np.linalg.norm(x[ATTITUDE])
    replan = replanned(plan, x, gate_passed)
    verdict, _, reference = check_plan(config, spec, replan, path=not gate_passed)
    if verdict.accepted and gate_passed:
        hit = first_collision(spec, densify(reference.x[:, POSITION], config.randomize.collision_substeps),
                              config.dynamics.vehicle.radius)
        if hit is not None:
            return ExpertLabel(None, f"{RejectReason.COLLISION}:{hit[0]}")
    if not verdict.accepted:
        return ExpertLabel(None, str(verdict.reason))
    position, yaw, clipped = expert_command(reference, x, config.dynamics, config.execution)
    return ExpertLabel(np.array([*position, float(geo.wrap_angle(yaw))]), "", clipped)


def label_states(config: AttemptConfig, spec: SceneSpec, plan: EpisodePlan, x: np.ndarray,
                 gate_passed: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """`expert_label` at each visited state ``x`` [F, 10] (``gate_passed`` [F]): the commands [F, 4] (x, y, z, yaw;
    NaN where dropped) and the reasons [F] ("" where labelled)."""
    setpoints = np.full((len(x), 4), np.nan)
    reasons: list[str] = []
    for i, (state, passed) in enumerate(zip(x, gate_passed, strict=True)):
        label = expert_label(config, spec, plan, state, bool(passed))
        reasons.append(label.reason)
        if label.labelled:
            setpoints[i] = label.setpoint
    return setpoints, reasons


def labelled_runs(labelled: np.ndarray) -> list[tuple[int, int]]:
    """The runs [i, j) of consecutive True in ``labelled`` [F] (bool), in order: each becomes one episode."""
    runs, i, n = [], 0, len(labelled)
    while i < n:
        if not labelled[i]:
            i += 1
            continue
        j = i
        while j < n and labelled[j]:
            j += 1
        runs.append((i, j))
        i = j
    return runs
