"""`sim.outcome.FlightMonitor`, the code that decides a closed-loop flight's outcome, on scripted paths in the
ci_tiny room (gate at x = 0, opening 0.8 x 0.8 m around (0, 0, 1.1), the goal above the penguin at x = 1.1 m).

Each path is a polyline flown at a constant speed, one control step (1 / control_hz) at a time, with the
velocity of the motion in the state, then held still for a while. What the code does, and these tests pin:

- success needs the gate passed and *then* the goal held; going around the gate, or holding the goal before the
  gate is passed, is no success;
- the gate passage is latched at the first forward crossing inside the opening of a path that started before
  the plane and never crossed it outside the opening; flying back out does not un-pass it; a crossing outside
  the opening first marks the flight ``bypassed`` and no later crossing counts;
- holding the goal is latched (``reached_goal``) once ``hover_window_s`` has been spent inside the hover
  tolerances, and ``hover_after_gate`` once that much of it lies after the passage;
- a contact is latched with the name of the surface touched first; `success` does not look at it (the env
  checks the contact first in a step and ends the episode there), `episode_outcome` names it a collision
  whatever else ended the episode.
"""

from __future__ import annotations

import numpy as np
import pytest

from airvla_synth.config import load_config
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.outcome import OUTCOMES, FlightMonitor, episode_outcome, goal_region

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
    assert script.monitor.bypassed and episode_outcome("timeout", script.monitor) == "bypassed"
    script.fly(SOUTH_AFTER, SOUTH_BEFORE, START, BEFORE_GATE, AFTER_GATE, (1.1, 0.0, 1.2))  # back round, then through
    m = script.monitor
    assert m.reached_goal and not m.collision
    assert not m.gate_passed and not m.success   # the passage counts only for a path that never went round it
    assert not any(success for _, _, success, _ in script.log)


def test_hovering_on_the_goal_side_before_the_gate_needs_a_new_hold_after_it(script):
    # a goal placed before the gate is held first, the gate passed after: that hold is not the paper's hover
    before = (-0.5, 0.0, 1.1)
    script.fly(before).hold(2.0)
    m = script.monitor
    assert not m.gate_passed and not m.reached_goal and episode_outcome("timeout", m) == "timeout_before_gate"
    monitor = FlightMonitor(script.spec, type(script.goal)(np.asarray(before, float), np.asarray(before, float)),
                            script.x, script.config.vehicle.radius, script.config.randomize, script.dt)
    script.monitor = monitor
    script.hold(1.5)                                      # the goal (here: before the gate) held first
    assert monitor.reached_goal and not monitor.hover_after_gate and not monitor.success
    script.fly(AFTER_GATE)
    assert monitor.gate_passed and not monitor.success   # passing later does not make the old hold a success
    assert episode_outcome("timeout", monitor) == "no_hover_after_gate"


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


def test_through_then_back_out_keeps_the_gate_passed(script):
    script.fly(BEFORE_GATE, AFTER_GATE)
    assert script.monitor.gate_passed
    passed_at = script.monitor.gate_passed_time
    script.fly(BEFORE_GATE)
    m = script.monitor
    assert m.gate_passed and not m.collision and not m.bypassed   # latched: backing out does not un-pass it
    assert m.gate_passed_time == passed_at
    script.fly(START).hold(2.0)
    assert not script.monitor.success and episode_outcome("timeout", script.monitor) == "no_hover_after_gate"


def test_back_out_after_a_success_keeps_the_success(script):
    script.fly(BEFORE_GATE, AFTER_GATE, script.goal_point).hold(1.5)
    assert script.monitor.success
    script.fly(AFTER_GATE, BEFORE_GATE)
    m = script.monitor
    assert m.reached_goal and m.gate_passed and m.success


def test_the_gate_passage_is_decided_step_by_step(script):
    """The latched rule agrees with the data's whole-path rule (`acceptance.gate_passage`) at the step it first
    holds, on a path through the opening."""
    from airvla_synth.randomize.acceptance import gate_passage

    script.fly(BEFORE_GATE, AFTER_GATE)
    path = script.monitor.path
    first = next(k for k, (passed, *_) in enumerate(script.log) if passed)
    assert gate_passage(script.spec.gate, path[:first + 2], script.monitor.radius)[0]
    assert not gate_passage(script.spec.gate, path[:first + 1], script.monitor.radius)[0]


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


def test_through_then_collide_is_a_collision_even_when_the_tilt_trips_too(script):
    script.fly(BEFORE_GATE, AFTER_GATE, (0.9, 0.2, 0.55))
    m = script.monitor
    assert m.gate_passed and m.collision
    # the env's reason is the first check that fires; the outcome is the collision whatever it was
    assert episode_outcome("diverged", m) == "collision_other"
    assert episode_outcome("collision:table", m) == "collision_other"


def test_into_the_gate_frame_is_a_gate_collision(script):
    script.fly(BEFORE_GATE, (-0.1, 0.46, 1.1))              # sideways into the frame's side bar before the plane
    m = script.monitor
    assert m.collision and m.collided_with == "gate" and not m.gate_passed
    assert episode_outcome("collision:gate", m) == "collision_gate"


def test_outcomes_of_the_other_endings(script):
    m = script.monitor
    assert episode_outcome("", m) is None                   # not ended
    assert episode_outcome("timeout", m) == "timeout_before_gate"
    for reason in ("diverged", "solver_failure", "invalid_action"):
        assert episode_outcome(reason, m) == "diverged"
    script.fly(BEFORE_GATE, AFTER_GATE, script.goal_point).hold(1.5)
    assert episode_outcome("success", script.monitor) == "success"
    assert set(OUTCOMES) == {"success", "bypassed", "collision_gate", "collision_other", "diverged",
                             "timeout_before_gate", "no_hover_after_gate"}
