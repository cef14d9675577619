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
``infeasible_reference`` (or by the same path checks, see `synthesize.evaluate_plan`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from airvla_synth.dynamics.config import VehicleConfig
from airvla_synth.randomize.config import RandomizeConfig
from airvla_synth.randomize.plans import gate_frame
from airvla_synth.scene.spec import Gate, SceneSpec

LIMIT_TOLERANCE = 1e-6
"""Slack on input limits for floating-point round-off (normalised thrust, rad/s)."""

REASONS = ("infeasible_reference", "goal_out_of_room", "solver_failure", "diverged", "collision", "gate_miss",
           "input_limits", "no_hover")
"""Rejection reasons, in the order they are checked (``collision`` appears as ``collision:<name>``)."""


# ----------------------------------------------------------------------------- obstacles
@dataclass(frozen=True)
class Obstacle:
    """A solid the vehicle must not touch: an oriented box (``shape='box'``: ``center``, ``axes``
    [3, 3] whose columns are the box axes in world, ``half`` extents along them) or a vertical
    cylinder (``shape='cylinder'``: ``center`` of its axis midpoint, ``half`` = (radius, radius,
    half height)). World metres."""

    name: str
    shape: str
    center: np.ndarray
    axes: np.ndarray
    half: np.ndarray

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [N] from ``points`` [N, 3] to the solid's surface (negative inside), m."""
        local = (np.asarray(points, dtype=float) - self.center) @ self.axes
        if self.shape == "cylinder":
            d = np.stack([np.hypot(local[:, 0], local[:, 1]) - self.half[0], np.abs(local[:, 2]) - self.half[2]], -1)
        else:
            d = np.abs(local) - self.half
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
        return outside + np.minimum(d.max(axis=-1), 0.0)


def axis_box(name: str, lo: np.ndarray, hi: np.ndarray) -> Obstacle:
    """An axis-aligned box obstacle from its corners."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return Obstacle(name, "box", 0.5 * (lo + hi), np.eye(3), 0.5 * (hi - lo))


def gate_obstacles(spec: SceneSpec) -> list[Obstacle]:
    """The gate frame, all named ``gate``: top, bottom, left and right bars of width ``frame_width``
    (in the gate plane) and depth ``frame_depth`` (along the normal) around the opening, and two
    posts under the side bars down to the floor — the same boxes the procedural splat is built from
    (`airvla_synth.splats.procedural.gate_boxes`)."""
    from airvla_synth.splats.procedural import gate_boxes, gate_rotation

    axes = gate_rotation(spec)
    return [Obstacle("gate", "box", np.asarray(c, dtype=float), axes, 0.5 * np.asarray(size, dtype=float))
            for c, size in gate_boxes(spec)]


def scene_obstacles(spec: SceneSpec) -> list[Obstacle]:
    """Every solid of the scene except the room shell: table, bin, gate frame and posts, the object."""
    obj = spec.object
    base = np.asarray(obj.base, dtype=float)
    return [
        axis_box("table", spec.table.min, spec.table.max),
        axis_box("bin", spec.bin.min, spec.bin.max),
        *gate_obstacles(spec),
        Obstacle(obj.name, "cylinder", base + np.array([0.0, 0.0, 0.5 * obj.height]), np.eye(3),
                 np.array([obj.radius, obj.radius, 0.5 * obj.height])),
    ]


def clearances(spec: SceneSpec, points: np.ndarray) -> dict[str, np.ndarray]:
    """Distance [N] of ``points`` [N, 3] from each named surface (room shell: floor, ceiling, wall;
    solids: min over the obstacles of that name), m; negative means inside a solid / outside the room."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    out = {
        "floor": p[:, 2] - lo[2],
        "ceiling": hi[2] - p[:, 2],
        "wall": np.minimum(np.min(p[:, :2] - lo[:2], axis=1), np.min(hi[:2] - p[:, :2], axis=1)),
    }
    for ob in scene_obstacles(spec):
        d = ob.distance(p)
        out[ob.name] = np.minimum(out[ob.name], d) if ob.name in out else d
    return out


def densify(p: np.ndarray, substeps: int) -> np.ndarray:
    """Positions [T, 3] with ``substeps`` - 1 linearly interpolated points inserted per interval."""
    p = np.asarray(p, dtype=float)
    if substeps <= 1 or len(p) < 2:
        return p
    f = np.arange(substeps) / substeps
    seg = p[:-1, None, :] + f[None, :, None] * (p[1:] - p[:-1])[:, None, :]
    return np.concatenate([seg.reshape(-1, 3), p[-1:]], axis=0)


def first_collision(spec: SceneSpec, points: np.ndarray, radius: float) -> tuple[str, int] | None:
    """(surface name, index of the first point) where a sphere of ``radius`` at ``points`` touches
    something, or None when the path is clear."""
    first: tuple[str, int] | None = None
    for name, d in clearances(spec, points).items():
        hit = np.flatnonzero(d < radius)
        if hit.size and (first is None or hit[0] < first[1]):
            first = (name, int(hit[0]))
    return first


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
    g = gate_frame(gate)
    s = (np.asarray(p, dtype=float) - g.center) @ g.normal
    out = []
    for k in np.flatnonzero((s[:-1] < 0.0) != (s[1:] < 0.0)):
        f = float(s[k] / (s[k] - s[k + 1]))
        point = p[k] + f * (p[k + 1] - p[k])
        _, lat, ver = g.to_gate(point)
        clearance = min(g.half_width - abs(lat), g.half_height - abs(ver))
        out.append(Crossing(int(k), f, point, float(lat), float(ver), float(clearance), bool(s[k + 1] >= 0.0)))
    return out


def gate_passage(gate: Gate, p: np.ndarray, radius: float) -> tuple[bool, float | None, list[Crossing]]:
    """(passed, min crossing clearance, crossings): passed means the path starts before the gate
    plane, ends past it, and crosses it only inside the opening with clearance >= ``radius``."""
    crossings = gate_crossings(gate, p)
    if not crossings:
        return False, None, crossings
    clearance = min(c.clearance for c in crossings)
    g = gate_frame(gate)
    s0, s1 = (np.asarray(p[[0, -1]], dtype=float) - g.center) @ g.normal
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
        return _reject("goal_out_of_room", goal_clearance=d)
    return Acceptance(True, "", {"goal_clearance": d})


def check_path(spec: SceneSpec, positions: np.ndarray, vehicle: VehicleConfig, cfg: RandomizeConfig) -> Acceptance:
    """Geometry only: no collision along ``positions`` [T, 3] (densified) and a clean gate passage."""
    dense = densify(positions, cfg.collision_substeps)
    clear = {k: float(v.min()) for k, v in clearances(spec, dense).items()}
    metrics = {"min_clearance": clear}
    hit = first_collision(spec, dense, vehicle.radius)
    if hit is not None:
        metrics["collision_point"] = dense[hit[1]].tolist()
        return _reject(f"collision:{hit[0]}", **metrics)
    passed, gate_clear, crossings = gate_passage(spec.gate, positions, vehicle.radius)
    metrics["gate_clearance"] = gate_clear
    metrics["gate_crossings"] = [{"point": c.point.tolist(), "lateral": c.lateral, "vertical": c.vertical,
                                  "clearance": c.clearance, "forward": c.forward} for c in crossings]
    if not passed:
        return _reject("gate_miss", **metrics)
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
    return Acceptance(bool(ok), "" if ok else "input_limits", metrics)


def check_hover(t: np.ndarray, x: np.ndarray, goal: np.ndarray, cfg: RandomizeConfig) -> Acceptance:
    """Over the final ``cfg.hover_window_s`` the vehicle stays within the hover tolerances of ``goal``."""
    t = np.asarray(t, dtype=float)
    window = t >= t[-1] - cfg.hover_window_s - 1e-9
    dist = np.linalg.norm(x[window, :3] - goal, axis=1)
    speed = np.linalg.norm(x[window, 3:6], axis=1)
    metrics = {"final_goal_distance": float(dist[-1]), "hover_max_distance": float(dist.max()),
               "hover_max_speed": float(speed.max())}
    ok = dist.max() <= cfg.hover_position_tol and speed.max() <= cfg.hover_speed_tol
    return Acceptance(bool(ok), "" if ok else "no_hover", metrics)


def check_rollout(spec: SceneSpec, t: np.ndarray, x: np.ndarray, u: np.ndarray, goal: np.ndarray,
                  vehicle: VehicleConfig, cfg: RandomizeConfig, status: str = "ok") -> Acceptance:
    """Full verdict on a flown rollout (t [T], x [T, 10], u [T-1, 4], simulator ``status``).

    Checks in order: simulator status, collisions, gate passage, input limits, final hover;
    the first failure names the reason. A rollout the simulator ended early (solver failure,
    divergence) is rejected for a collision when it touched something before it ended, else for
    its status. Metrics of every check that ran are kept.
    """
    if status != "ok":
        dense = densify(x[:, :3], cfg.collision_substeps)
        hit = first_collision(spec, dense, vehicle.radius)
        if hit is not None:
            return _reject(f"collision:{hit[0]}", collision_point=dense[hit[1]].tolist(), simulator_status=status)
        return _reject(status if status in ("solver_failure", "diverged") else f"simulator:{status}")
    metrics: dict = {}
    for verdict in (lambda: check_path(spec, x[:, :3], vehicle, cfg), lambda: check_inputs(u, vehicle),
                    lambda: check_hover(t, x, goal, cfg)):
        v = verdict()
        metrics.update(v.metrics)
        if not v.accepted:
            return Acceptance(False, v.reason, metrics)
    return Acceptance(True, "", metrics)
