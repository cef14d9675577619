"""Acceptance of flown rollouts: gate passage with clearance, collisions, input limits, final hover.

The vehicle is a sphere of ``vehicle.radius`` around its centre of mass. Scene geometry
(world frame, metres) comes from the scene spec: the room's floor, ceiling and walls, the
table and bin boxes, the gate frame (four bars around the opening plus two posts to the
floor, oriented by the gate's normal/lateral) and the object (a vertical cylinder of
``object.radius`` from ``object.base`` up ``object.height``).

A rollout is accepted only if it crosses the gate plane inside the opening with the sphere
clear of the frame (the crossing interpolated between samples), touches nothing, keeps its
inputs within the vehicle limits and ends hovering near the goal. Otherwise it gets one
reason: ``solver_failure``, ``diverged``, ``collision:<name>`` (floor, ceiling, wall, table,
bin, gate, or the object's name), ``gate_miss``, ``input_limits`` or ``no_hover``; before any
flight a plan can already be rejected as ``goal_out_of_room`` and a reference as
``infeasible_reference`` (or by the same path checks, see `attempt.evaluate_plan`). `RejectReason`
names them all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from airvla_synth.dynamics.config import VehicleConfig
from airvla_synth.dynamics.state import POSITION, VELOCITY
from airvla_synth.randomize.config import RandomizeConfig
from airvla_synth.scene.obstacles import clearances, densify, first_collision
from airvla_synth.scene.spec import Gate, SceneSpec

LIMIT_TOLERANCE = 1e-6
"""Slack on input limits for floating-point round-off (normalised thrust, rad/s)."""



class AttemptStatus(StrEnum):
    """The verdict on an episode attempt, as written in its files."""

    ACCEPTED = "accepted"
    REJECTED = "rejected"


class RejectReason(StrEnum):
    """Why an attempt was rejected, in the order the checks run. A reason text is the value, or
    ``collision:<surface>`` for a collision (floor, ceiling, wall, table, bin, gate, the object)."""

    GOAL_OUT_OF_ROOM = "goal_out_of_room"
    INFEASIBLE_REFERENCE = "infeasible_reference"
    SOLVER_FAILURE = "solver_failure"
    DIVERGED = "diverged"
    COLLISION = "collision"
    GATE_MISS = "gate_miss"
    INPUT_LIMITS = "input_limits"
    NO_HOVER = "no_hover"
    TOO_SHORT = "too_short"
    """Accepted flight, but fewer dataset frames than ``export.min_frames``."""


def reason_key(reason: str | None) -> str:
    """The reason of a reason text without its detail: ``collision:gate`` -> ``collision``,
    ``too_short (12 frames ...)`` -> ``too_short`` (an unknown text is returned cut the same way)."""
    return (reason or RejectReason.SOLVER_FAILURE).split(" (")[0].split(":")[0]


# ----------------------------------------------------------------------------- gate passage
@dataclass(frozen=True)
class Crossing:
    """A crossing of the gate plane between samples ``index`` and ``index + 1`` (fraction ``f``):
    ``point`` (world), in-plane offsets ``lateral`` / ``vertical`` from the opening's centre,
    ``clearance`` = distance of the centre from the nearest inner edge (negative: outside the
    opening), ``forward`` = along the gate normal. Metres."""

    index: int
    fraction: float
    point: np.ndarray
    lateral: float
    vertical: float
    clearance: float
    forward: bool


def gate_crossings(gate: Gate, p: np.ndarray) -> list[Crossing]:
    """Every crossing of the gate plane by the path ``p`` [T, 3], linearly interpolated between samples."""
    s = (np.asarray(p, dtype=float) - np.asarray(gate.center, dtype=float)) @ gate.normal
    out = []
    for k in np.flatnonzero((s[:-1] < 0.0) != (s[1:] < 0.0)):
        f = float(s[k] / (s[k] - s[k + 1]))
        point = p[k] + f * (p[k + 1] - p[k])
        _, lat, ver = gate.to_gate(point)
        clearance = min(gate.half_width - abs(lat), gate.half_height - abs(ver))
        out.append(Crossing(int(k), f, point, float(lat), float(ver), float(clearance), bool(s[k + 1] >= 0.0)))
    return out


def gate_passage(gate: Gate, p: np.ndarray, radius: float) -> tuple[bool, float | None, list[Crossing]]:
    """(passed, min crossing clearance, crossings): passed means the path starts before the gate
    plane, ends past it, and crosses it only inside the opening with clearance >= ``radius``."""
    crossings = gate_crossings(gate, p)
    if not crossings:
        return False, None, crossings
    clearance = min(c.clearance for c in crossings)
    s0, s1 = (np.asarray(p[[0, -1]], dtype=float) - np.asarray(gate.center, dtype=float)) @ gate.normal
    return bool(s0 < 0.0 <= s1 and clearance >= radius), clearance, crossings


# ----------------------------------------------------------------------------- verdicts
@dataclass
class Acceptance:
    """Verdict on a plan, a reference or a flown rollout: ``reason`` is "" when accepted."""

    accepted: bool
    reason: str
    metrics: dict = field(default_factory=dict)


def _reject(reason: str, **metrics) -> Acceptance:
    return Acceptance(False, reason, metrics)


def check_goal(spec: SceneSpec, goal: np.ndarray, radius: float) -> Acceptance:
    """The goal hover point must leave the sphere clear of the ceiling, walls and floor."""
    d = {k: float(v[0]) for k, v in clearances(spec, goal[None]).items() if k in ("floor", "ceiling", "wall")}
    if min(d.values()) < radius:
        return _reject(RejectReason.GOAL_OUT_OF_ROOM, goal_clearance=d)
    return Acceptance(True, "", {"goal_clearance": d})


def check_path(spec: SceneSpec, positions: np.ndarray, vehicle: VehicleConfig, cfg: RandomizeConfig) -> Acceptance:
    """Geometry only: no collision along ``positions`` [T, 3] (densified) and a clean gate passage."""
    dense = densify(positions, cfg.collision_substeps)
    clear = {k: float(v.min()) for k, v in clearances(spec, dense).items()}
    metrics = {"min_clearance": clear}
    hit = first_collision(spec, dense, vehicle.radius)
    if hit is not None:
        metrics["collision_point"] = dense[hit[1]].tolist()
        return _reject(f"{RejectReason.COLLISION}:{hit[0]}", **metrics)
    passed, gate_clear, crossings = gate_passage(spec.gate, positions, vehicle.radius)
    metrics["gate_clearance"] = gate_clear
    metrics["gate_crossings"] = [{"point": c.point.tolist(), "lateral": c.lateral, "vertical": c.vertical,
                                  "clearance": c.clearance, "forward": c.forward} for c in crossings]
    if not passed:
        return _reject(RejectReason.GATE_MISS, **metrics)
    return Acceptance(True, "", metrics)


def check_inputs(u: np.ndarray, vehicle: VehicleConfig) -> Acceptance:
    """Inputs [K, 4] (f_th, omega_B) within thrust bounds and body-rate limits."""
    u = np.asarray(u, dtype=float)
    if u.size == 0:
        return Acceptance(True, "", {})
    metrics = {"thrust_min": float(u[:, 0].min()), "thrust_max": float(u[:, 0].max()),
               "rate_abs_max": np.abs(u[:, 1:]).max(axis=0).tolist()}
    ok = (u[:, 0].min() >= vehicle.thrust_min - LIMIT_TOLERANCE and u[:, 0].max() <= vehicle.thrust_max
          + LIMIT_TOLERANCE and np.all(np.abs(u[:, 1:]) <= np.asarray(vehicle.rate_max) + LIMIT_TOLERANCE))
    return Acceptance(bool(ok), "" if ok else RejectReason.INPUT_LIMITS, metrics)


def check_hover(t: np.ndarray, x: np.ndarray, goal: np.ndarray, cfg: RandomizeConfig) -> Acceptance:
    """Over the final ``cfg.hover_window_s`` the vehicle stays within the hover tolerances of ``goal``."""
    t = np.asarray(t, dtype=float)
    window = t >= t[-1] - cfg.hover_window_s - 1e-9
    dist = np.linalg.norm(x[window, POSITION] - goal, axis=1)
    speed = np.linalg.norm(x[window, VELOCITY], axis=1)
    metrics = {"final_goal_distance": float(dist[-1]), "hover_max_distance": float(dist.max()),
               "hover_max_speed": float(speed.max())}
    ok = dist.max() <= cfg.hover_position_tol and speed.max() <= cfg.hover_speed_tol
    return Acceptance(bool(ok), "" if ok else RejectReason.NO_HOVER, metrics)


def check_rollout(spec: SceneSpec, t: np.ndarray, x: np.ndarray, u: np.ndarray, goal: np.ndarray,
                  vehicle: VehicleConfig, cfg: RandomizeConfig, status: str = "ok") -> Acceptance:
    """Full verdict on a flown rollout (t [T], x [T, 10], u [T-1, 4], simulator ``status``).

    Checks in order: simulator status, collisions, gate passage, input limits, final hover;
    the first failure names the reason. A rollout the simulator ended early (solver failure,
    divergence) is rejected for a collision when it touched something before it ended, else for
    its status. Metrics of every check that ran are kept.
    """
    if status != "ok":
        dense = densify(x[:, POSITION], cfg.collision_substeps)
        hit = first_collision(spec, dense, vehicle.radius)
        if hit is not None:
            return _reject(f"{RejectReason.COLLISION}:{hit[0]}", collision_point=dense[hit[1]].tolist(),
                           simulator_status=str(status))
        return _reject(RejectReason(str(status)))
    metrics: dict = {}
    for verdict in (lambda: check_path(spec, x[:, POSITION], vehicle, cfg), lambda: check_inputs(u, vehicle),
                    lambda: check_hover(t, x, goal, cfg)):
        v = verdict()
        metrics.update(v.metrics)
        if not v.accepted:
            return Acceptance(False, v.reason, metrics)
    return Acceptance(True, "", metrics)
