"""`sim.outcome.FlightMonitor`, the code that decides a closed-loop flight's outcome, on scripted paths in the
ci_tiny room (gate at x = 0, opening 0.8 x 0.8 m around (0, 0, 1.1), the goal above the penguin at x = 1.1 m).

Each path is a polyline flown at a constant speed, one control step (1 / control_hz) at a time, with the
velocity of the motion in the state, then held still for a while. What the code does, and these tests pin:

- success needs the gate passed *and* the goal held; going around the gate, or holding the goal before the
  gate is passed, is no success;
- the gate passage is not latched: it is a property of the whole path so far (it starts before the gate
  plane, is past it now and crossed it only inside the opening), so flying back out through the opening
  un-passes the gate (the env ends an episode at its first success step, so a success is final there);
- holding the goal is latched (``reached_goal``) once ``hover_window_s`` has been spent inside the hover
  tolerances;
- a contact is latched with the name of the surface touched first; `success` does not look at it (the env
  checks the contact first in a step and ends the episode there).
"""

from __future__ import annotations

import numpy as np
import pytest

from airvla_synth.config import load_config
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.outcome import FlightMonitor, goal_region

SPEED = 0.5
"""m/s of the scripted flights."""
START = (-1.2, 0.0, 1.0)
BEFORE_GATE = (-0.5, 0.0, 1.1)
AFTER_GATE = (0.5, 0.0, 1.2)
SOUTH_BEFORE, SOUTH_AFTER = (-0.5, -1.0, 1.0), (0.5, -1.0, 1.0)
"""Waypoints around the gate, 1 m to its side (its post is at 0.47 m, the vehicle's radius 0.17 m)."""


class Script:
    """Drives a `FlightMonitor` along scripted motions and records what it said after each step."""

    def __init__(self):
        self.config = load_config("ci_tiny")
        self.spec = load_scene(self.config.scene)
        self.goal = goal_region(self.spec, self.config.randomize.goal_height, np.zeros(3), "region")
        self.dt = 1.0 / self.config.control_hz
        self.x = self._state(START, np.zeros(3))
        self.monitor = FlightMonitor(self.spec, self.goal, self.x, self.config.vehicle.radius, self.config.randomize,
                                     self.dt)
        self.log: list[tuple[bool, bool, bool, bool]] = []
        """(gate_passed, reached_goal, success, collision) after every step."""

    @property
    def goal_point(self) -> tuple[float, float, float]:
        return tuple(0.5 * (self.goal.low + self.goal.high))

    @staticmethod
    def _state(p, v) -> np.ndarray:
        x = np.zeros(10)
        x[0:3], x[3:6], x[6] = p, v, 1.0
        return x

    def _step(self, p, v) -> None:
        x = self._state(p, v)
        self.monitor.update(self.x, x)
        self.x = x
        m = self.monitor
        self.log.append((m.gate_passed, m.reached_goal, m.success, m.collision))

    def fly(self, *points) -> Script:
        """Straight segments from where the vehicle is through ``points`` at `SPEED`."""
        for target in points:
            a, b = self.x[0:3].copy(), np.asarray(target, float)
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / (SPEED * self.dt))))
            v = (b - a) / (n * self.dt)
            for k in range(1, n + 1):
                self._step(a + (b - a) * k / n, v)
        return self

    def hold(self, seconds: float) -> Script:
        """Stay still where the vehicle is."""
        for _ in range(int(round(seconds / self.dt))):
            self._step(self.x[0:3].copy(), np.zeros(3))
        return self

    def mark(self) -> int:
        return len(self.log)


@pytest.fixture
def script() -> Script:
    return Script()


def test_the_scripted_room_is_what_the_paths_assume(script):
    gate = script.spec.gate
    np.testing.assert_allclose(gate.center, [0.0, 0.0, 1.1])
    np.testing.assert_allclose(gate.normal, [1.0, 0.0, 0.0], atol=1e-12)
    assert script.monitor.hold_needed_s == 1.0 and script.monitor.position_tol == 0.15
    assert script.goal_point[0] == pytest.approx(1.1) and 1.5 <= script.goal_point[2] <= 2.0
    assert not script.monitor.gate_passed and not script.monitor.collision


def test_around_the_gate_then_holding_the_goal_is_no_success(script):
    script.fly(SOUTH_BEFORE, SOUTH_AFTER, script.goal_point).hold(2.0)
    m = script.monitor
    assert m.reached_goal and not m.collision          # the goal was held, nothing touched
    assert not m.gate_passed and not m.success          # but the plane was crossed outside the opening
    assert m.goal_distance < 1e-9 and m.min_frame_clearance > 0.3


def test_holding_the_goal_before_passing_the_gate_is_no_success(script):
    script.fly(SOUTH_BEFORE, SOUTH_AFTER, script.goal_point).hold(2.0)
    assert script.monitor.reached_goal and not script.monitor.success
    script.fly(SOUTH_AFTER, SOUTH_BEFORE, START, BEFORE_GATE, AFTER_GATE, (1.1, 0.0, 1.2))  # back round, then through
    m = script.monitor
    assert m.reached_goal and not m.collision
    assert not m.gate_passed and not m.success   # the passage counts only for a path that never went round it
    assert not any(success for _, _, success, _ in script.log)


def test_through_the_gate_then_holding_the_goal_is_a_success_once_the_hold_is_long_enough(script):
    script.fly(BEFORE_GATE, AFTER_GATE)
    assert script.monitor.gate_passed and not script.monitor.success
    script.fly(script.goal_point)
    arrived = script.mark()
    script.hold(1.5)
    m = script.monitor
    assert m.gate_passed and m.reached_goal and m.success and not m.collision
    first = next(k for k, (_, _, success, _) in enumerate(script.log) if success)
    # the first success is hover_window_s after arriving (the arrival step's speed is the flight's, over tol)
    assert (first - arrived) * script.dt == pytest.approx(script.monitor.hold_needed_s, abs=1.5 * script.dt)


def test_a_hold_too_short_or_too_fast_is_no_success(script):
    script.fly(BEFORE_GATE, AFTER_GATE, script.goal_point).hold(0.8)
    assert script.monitor.gate_passed and not script.monitor.reached_goal
    # drifting through the goal at 0.5 m/s (over hover_speed_tol) never counts as holding it
    g = np.asarray(script.goal_point)
    script.fly(g + [0.1, 0.0, 0.0], g - [0.1, 0.0, 0.0], g + [0.1, 0.0, 0.0], g - [0.1, 0.0, 0.0])
    assert not script.monitor.reached_goal and not script.monitor.success


def test_through_then_back_out_unpasses_the_gate(script):
    script.fly(BEFORE_GATE, AFTER_GATE)
    assert script.monitor.gate_passed
    script.fly(BEFORE_GATE)
    m = script.monitor
    assert not m.gate_passed and not m.collision            # not latched: the path ends before the plane again
    script.fly(BEFORE_GATE, START).hold(2.0)
    assert not script.monitor.success
    script.fly(BEFORE_GATE, AFTER_GATE)                     # every crossing inside the opening: passed again
    assert script.monitor.gate_passed


def test_back_out_after_a_success_leaves_no_success_but_the_hold_latched(script):
    script.fly(BEFORE_GATE, AFTER_GATE, script.goal_point).hold(1.5)
    assert script.monitor.success
    script.fly(AFTER_GATE, BEFORE_GATE)
    m = script.monitor
    assert m.reached_goal and not m.gate_passed and not m.success
    script.fly(AFTER_GATE)                                   # through again: success without another hold
    assert script.monitor.success


def test_through_then_into_the_table_is_a_collision_and_no_success(script):
    script.fly(BEFORE_GATE, AFTER_GATE, (0.9, 0.2, 0.55))   # down onto the table top (0.5 m), beside the penguin
    m = script.monitor
    assert m.gate_passed and m.collision and not m.success
    assert m.collided_with == "table" and m.min_clearance < 0.0
    first = m.collided_with
    script.fly(script.goal_point).hold(2.0)
    # the contact is latched with its first surface; `success` itself does not look at contacts: the env
    # checks the contact first and ends the episode at that step, so a flight that touched something never
    # gets to a success there
    assert script.monitor.collision and script.monitor.collided_with == first
    assert script.monitor.reached_goal and script.monitor.success


def test_through_then_into_the_gate_post_names_the_gate(script):
    script.fly(BEFORE_GATE, AFTER_GATE, (0.1, 0.5, 1.1))    # turn back into the side bar of the frame
    m = script.monitor
    assert m.collision and m.collided_with == "gate" and m.min_frame_clearance < 0.0
