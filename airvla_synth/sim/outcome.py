"""What a closed-loop flight achieved so far: contact, gate passage, goal hold, clearances, path length.

`FlightMonitor` is told every control step (previous and next state) and applies the data's own
acceptance geometry (`airvla_synth.scene.obstacles`, `randomize.acceptance.gate_passage`): the vehicle is a sphere of
``vehicle.radius``; a step touches something when a point of the segment between the two states
(``randomize.collision_substeps`` points per step) comes closer than the radius to the floor,
ceiling, walls, table, bin, gate frame and posts or the object; the gate is passed when the path
starts before the gate plane, is past it now, and crossed it only inside the opening with the
radius clear (`gate_passage`); the goal is held once the vehicle has stayed within
``randomize.hover_position_tol`` of the goal and below ``hover_speed_tol`` for
``hover_window_s``. Success = gate passed and goal held. World frame, metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth.dynamics.state import POSITION, VELOCITY
from airvla_synth.randomize.acceptance import gate_passage
from airvla_synth.randomize.plans import goal_point
from airvla_synth.scene.obstacles import clearances, densify, first_collision
from airvla_synth.scene.spec import SceneSpec

FRAME = "gate"
"""The clearance name of the gate frame and its posts (`acceptance.clearances`)."""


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
        self.gate_passed = False
        self.goal_distance = goal.distance(p0)
        self.hold_s = 0.0
        """How long the vehicle has now been hovering inside the goal tolerances, s."""
        self._holding = self._in_goal(np.asarray(x0, dtype=float))
        self.reached_goal = False
        """Latched: the vehicle has held the goal for ``hover_window_s``."""

    @property
    def collision(self) -> bool:
        return bool(self.collided_with)

    @property
    def success(self) -> bool:
        return self.gate_passed and self.reached_goal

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
        self.gate_passed = gate_passage(self.spec.gate, np.asarray(self._path), self.radius)[0]
        x = np.asarray(x_next, dtype=float)
        self.goal_distance = self.goal.distance(x[POSITION])
        if self._in_goal(x):
            self.hold_s = self.hold_s + self.dt if self._holding else 0.0
            self._holding = True
        else:
            self.hold_s, self._holding = 0.0, False
        if self.hold_s >= self.hold_needed_s - 1e-9:
            self.reached_goal = True

    @property
    def path(self) -> np.ndarray:
        """Positions [n, 3] at the control instants so far."""
        return np.asarray(self._path)
