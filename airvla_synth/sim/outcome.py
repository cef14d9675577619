"""What a closed-loop flight achieved so far: contact, gate passage, goal hold, clearances, path length.

`FlightMonitor` is told every control step (previous and next state) and applies the data's own
acceptance geometry (`airvla_synth.scene.obstacles`, `randomize.acceptance.gate_crossings`), one step at a
time (nothing is recomputed over the whole path): the vehicle is a sphere of ``vehicle.radius``; a step
touches something when a point of the segment between the two states (``randomize.collision_substeps``
points per step) comes closer than the radius to the floor, ceiling, walls, table, bin, gate frame and
posts or the object (latched, with the surface touched first); the gate is passed (latched) at the
first step that crosses the gate plane forwards inside the opening with the radius clear, when the
path started before the plane and every earlier crossing was inside the opening too (the data's
`gate_passage` rule, decided when it first holds: flying back out afterwards does not un-pass it); a
crossing outside the opening before that marks the flight as ``bypassed`` (it went round the gate) and
no later crossing counts. The goal is held once the vehicle has stayed within
``randomize.hover_position_tol`` of the goal and below ``hover_speed_tol`` for ``hover_window_s``
(``reached_goal``, latched, at any time); the paper's second marker is that hold *after* the gate was
passed (``hover_after_gate``). Success = ``hover_after_gate`` (gate passed, then the goal held).

`episode_outcome` names how an ended episode went, one of `OUTCOMES`. World frame, metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth.dynamics.state import POSITION, VELOCITY
from airvla_synth.randomize.acceptance import gate_crossings
from airvla_synth.randomize.plans import goal_point
from airvla_synth.scene.obstacles import clearances, densify, first_collision
from airvla_synth.scene.spec import SceneSpec

FRAME = "gate"
"""The clearance name of the gate frame and its posts (`acceptance.clearances`)."""

OUTCOMES = ("success", "bypassed", "collision_gate", "collision_other", "diverged", "timeout_before_gate",
            "no_hover_after_gate")
"""How an episode ended (`episode_outcome`): gate passed then the goal held; flew round the gate (crossed its
plane outside the opening) and never passed it; touched the gate frame or posts; touched anything else;
the controller lost the vehicle (diverged: non-finite state, tilt, too far from the command; also a solver
failure or a non-finite action); the time ran out before the gate; the gate was passed but the goal not held
after it."""


def episode_outcome(reason: str, monitor: FlightMonitor) -> str | None:
    """The `OUTCOMES` entry of an episode that ended with the env's ``reason`` (``info["reason"]``: success,
    collision:<surface>, diverged, solver_failure, invalid_action, timeout); None while it has not ended. A
    collision is a collision whatever else tripped in the same step."""
    if not reason:
        return None
    if monitor.collision:
        return "collision_gate" if monitor.collided_with == FRAME else "collision_other"
    if reason == "success":
        return "success"
    if reason in ("diverged", "solver_failure", "invalid_action"):
        return "diverged"
    if monitor.gate_passed:
        return "no_hover_after_gate"
    return "bypassed" if monitor.bypassed else "timeout_before_gate"


@dataclass(frozen=True)
class GoalRegion:
    """Where the vehicle must hover: the segment from ``low`` to ``high`` (a point when they are equal)."""

    low: np.ndarray
    high: np.ndarray

    def distance(self, p: np.ndarray) -> float:
        """Distance (m) of the point ``p`` [3] from the segment."""
        p = np.asarray(p, dtype=float)
        d = self.high - self.low
        length2 = float(d @ d)
        s = 0.0 if length2 == 0.0 else float(np.clip((p - self.low) @ d / length2, 0.0, 1.0))
        return float(np.linalg.norm(p - (self.low + s * d)))


def goal_region(spec: SceneSpec, goal_height: tuple[float, float] | list[float], drawn_goal: np.ndarray,
                mode: str) -> GoalRegion:
    """"region": the randomizer's goal point (`randomize.plans.goal_point`) for h over ``goal_height`` [lo, hi];
    "drawn": the episode's goal."""
    if mode == "drawn":
        g = np.asarray(drawn_goal, dtype=float)
        return GoalRegion(g.copy(), g.copy())
    if mode != "region":
        raise ValueError(f"unknown goal mode {mode!r} (region | drawn)")
    lo, hi = goal_height
    return GoalRegion(goal_point(spec, lo), goal_point(spec, hi))


class FlightMonitor:
    """Running outcome of one flight from ``x0`` [10]. ``radius``: the vehicle's (m); ``randomize``: the
    `RandomizeConfig` (collision substeps, hover tolerances); ``dt``: the control step (s)."""

    def __init__(self, spec: SceneSpec, goal: GoalRegion, x0: np.ndarray, radius: float, randomize, dt: float):
        self.spec = spec
        self.goal = goal
        self.radius = float(radius)
        self.substeps = int(randomize.collision_substeps)
        self.position_tol = float(randomize.hover_position_tol)
        self.speed_tol = float(randomize.hover_speed_tol)
        self.hold_needed_s = float(randomize.hover_window_s)
        self.dt = float(dt)
        p0 = np.asarray(x0, dtype=float)[POSITION]
        self._path = [p0]
        self.time = 0.0
        self.path_length = 0.0
        clear = clearances(spec, p0[None])
        self.min_clearance = min(float(v[0]) for v in clear.values()) - self.radius
        """Smallest distance of the sphere from any surface so far, m (negative: contact)."""
        self.min_frame_clearance = float(clear[FRAME][0]) - self.radius
        """Smallest distance of the sphere from the gate frame and posts so far, m."""
        self.collided_with = ""
        """Name of the surface touched (``acceptance.clearances`` names), "" when none."""
        hit = first_collision(spec, p0[None], self.radius)
        if hit is not None:
            self.collided_with = hit[0]
        self._gate = spec.gate
        self._started_before = self._side(p0) < 0.0
        self.gate_passed = False
        """Latched at the first forward crossing inside the opening of a path that started before the plane and
        crossed it only inside the opening so far."""
        self.gate_passed_time: float | None = None
        """When the gate was passed, s (None: not yet)."""
        self.bypassed = False
        """The path crossed the gate plane outside the opening before passing the gate (latched)."""
        self.goal_distance = goal.distance(p0)
        self.hold_s = 0.0
        """How long the vehicle has now been hovering inside the goal tolerances, s."""
        self.hold_after_gate_s = 0.0
        """How much of that hold lies after the gate passage, s."""
        self._holding = self._in_goal(np.asarray(x0, dtype=float))
        self.reached_goal = False
        """Latched: the vehicle has held the goal for ``hover_window_s``."""
        self.hover_after_gate = False
        """Latched: the vehicle held the goal for ``hover_window_s`` after passing the gate."""

    @property
    def collision(self) -> bool:
        return bool(self.collided_with)

    @property
    def success(self) -> bool:
        """Gate passed, then the goal held (`hover_after_gate`)."""
        return self.hover_after_gate

    def _side(self, p: np.ndarray) -> float:
        """Signed distance of ``p`` [3] from the gate plane along its normal (negative: before it), m."""
        return float((np.asarray(p, dtype=float) - np.asarray(self._gate.center, dtype=float)) @ self._gate.normal)

    def _account_crossings(self, a: np.ndarray, b: np.ndarray) -> None:
        """The gate rule for the step from ``a`` to ``b`` [3] (module docstring)."""
        if self.gate_passed or self.bypassed:
            return
        for crossing in gate_crossings(self._gate, np.stack([a, b])):
            if crossing.clearance < self.radius:
                self.bypassed = True
                return
        if self._started_before and self._side(b) >= 0.0 and self._side(a) < 0.0:
            self.gate_passed = True
            self.gate_passed_time = self.time

    def _in_goal(self, x: np.ndarray) -> bool:
        return (self.goal.distance(x[POSITION]) <= self.position_tol
                and float(np.linalg.norm(x[VELOCITY])) <= self.speed_tol)

    def update(self, x_prev: np.ndarray, x_next: np.ndarray) -> None:
        """Account for the control step from ``x_prev`` to ``x_next`` (states [10])."""
        a, b = np.asarray(x_prev, dtype=float)[POSITION], np.asarray(x_next, dtype=float)[POSITION]
        self.time += self.dt
        self.path_length += float(np.linalg.norm(b - a))
        self._path.append(b)
        dense = densify(np.stack([a, b]), self.substeps)
        clear = clearances(self.spec, dense)
        step_clearance = min(float(v.min()) for v in clear.values()) - self.radius
        self.min_clearance = min(self.min_clearance, step_clearance)
        self.min_frame_clearance = min(self.min_frame_clearance, float(clear[FRAME].min()) - self.radius)
        if not self.collided_with and step_clearance < 0.0:  # which surface was touched first
            hit = first_collision(self.spec, dense, self.radius)
            if hit is not None:
                self.collided_with = hit[0]
        self._account_crossings(a, b)
        x = np.asarray(x_next, dtype=float)
        self.goal_distance = self.goal.distance(x[POSITION])
        if self._in_goal(x):
            self.hold_s = self.hold_s + self.dt if self._holding else 0.0
            self._holding = True
        else:
            self.hold_s, self._holding = 0.0, False
        self.hold_after_gate_s = min(self.hold_s, self.time - self.gate_passed_time) if self.gate_passed else 0.0
        if self.hold_s >= self.hold_needed_s - 1e-9:
            self.reached_goal = True
        if self.hold_after_gate_s >= self.hold_needed_s - 1e-9:
            self.hover_after_gate = True

    @property
    def path(self) -> np.ndarray:
        """Positions [n, 3] at the control instants so far."""
        return np.asarray(self._path)
