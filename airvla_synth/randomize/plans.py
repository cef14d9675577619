"""Randomized episode plans: the paper's domain randomization, computed from the scene's own geometry.

A plan is everything drawn for one episode attempt before anything is flown: the perturbed
initial state x0 (position, velocity, yaw, roll and pitch), the point where the gate is crossed
(uniform over the opening shrunk by the vehicle radius and a margin) and the direction it is
crossed in (the gate normal tilted within a configured angle), the goal height h, the after-gate
offset delta, the optional recovery waypoint near one side of the gate, the task prompt, and the
resulting waypoints and yaws (world frame, metres, radians) that
`dynamics.reference.plan_reference` turns into a reference.

Rollout modes (``randomize.rollout``): ``track`` (FiGS; the default) plans the reference from the
*unperturbed* start and the MPC tracks it from the perturbed x0, so the first seconds are a
feedback recovery onto the course; ``replan`` plans the reference from the perturbed x0 itself.
Both carry the crossing point and the recovery waypoint.

Around a seed flight (`randomize.seeds.SeedFlight`, a real flight fitted with a reference) the nominal is
the seed's own: x0 is perturbed around the seed's start state (its position and velocity, level, its yaw)
by the same draws; a nominal rollout keeps the seed's waypoints and re-timed times, so its reference is the
seed's fitted reference (track) and it crosses the gate where the seed did; a recovery rollout replaces the
seed's waypoints between ``crossing_lead`` before the recovery waypoint and the gate entry by the recovery
waypoint (timed where the seed was as far from the gate plane) and keeps the seed's entry, crossing, exit
and what follows. The goal is the seed's hover point (``goal_height`` records its height over p_obj; the
drawn h, after-gate delta, crossing offset and tilt are drawn but unused, so the stream never shifts).

Every draw of attempt k comes from `episode_rng(seed, k)` in a fixed order, so attempt k
regenerated alone equals attempt k of a full run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.randomize.config import GatePoseConfig, RandomizeConfig
from airvla_synth.randomize.seeds import SeedFlight
from airvla_synth.randomness import GATE_POSE, GRIPPER_STATE, episode_rng, stream_rng
from airvla_synth.scene.obstacles import clearances
from airvla_synth.scene.placement import ObjectMove, moved_spec
from airvla_synth.scene.spec import GATE_SIDES, Gate, SceneSpec


def crossing_half_extent(gate: Gate, radius: float, margin: float) -> tuple[float, float]:
    """Half-extents (lateral, vertical) of the region the vehicle's centre may cross the gate plane in:
    the opening shrunk by the vehicle radius plus a margin on every side, m (negative: too small)."""
    return gate.half_width - radius - margin, gate.half_height - radius - margin


def crossing_direction(gate: Gate, yaw_tilt: float, pitch_tilt: float) -> np.ndarray:
    """Unit direction of travel through the gate: the normal turned by ``yaw_tilt`` about world z and
    by ``pitch_tilt`` towards ``up`` (radians)."""
    d = (np.cos(pitch_tilt) * (np.cos(yaw_tilt) * gate.normal + np.sin(yaw_tilt) * gate.lateral)
         + np.sin(pitch_tilt) * gate.up)
    return d / np.linalg.norm(d)


def recovery_waypoint(gate: Gate, side: str, cfg: RandomizeConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recovery waypoint p_wp = p_bar_s + b n_s for ``side`` of the gate; returns (p_wp, p_bar_s, n_s).

    p_bar_s is the extremity of the opening on ``side`` (the inner edge of that frame bar, moved
    ``cfg.recovery_edge_offset`` outwards), ``cfg.recovery_approach`` before the gate plane (along
    -normal); n_s is the in-plane unit vector pointing away from that bar (into the opening) and
    b = ``cfg.recovery_buffer`` (vehicle radius plus the clearance a recovering pilot leaves). World
    frame, metres.
    """
    e_s, half = gate.side_axis(side)
    center = np.asarray(gate.center, dtype=float)
    p_bar = center - cfg.recovery_approach * gate.normal + (half + cfg.recovery_edge_offset) * e_s
    n_s = -e_s
    return p_bar + cfg.recovery_buffer * n_s, p_bar, n_s


def goal_point(spec: SceneSpec, h: float) -> np.ndarray:
    """Goal hover point p_goal = p_obj + (0, 0, h), p_obj the object's reference point
    (`SceneObject.reference_point`: its base, centre or top), world metres."""
    return spec.object.reference_point + np.array([0.0, 0.0, h])


def heading(frm: np.ndarray, to: np.ndarray, fallback: float) -> float:
    """Yaw (rad) of the horizontal direction from ``frm`` to ``to``; ``fallback`` when they are stacked."""
    d = np.asarray(to, dtype=float)[:2] - np.asarray(frm, dtype=float)[:2]
    return float(np.arctan2(d[1], d[0])) if np.hypot(*d) > 1e-6 else float(fallback)


def unwrap_near(yaws: list[float]) -> np.ndarray:
    """Yaws shifted by multiples of 2 pi so each is within pi of the previous one (no spins)."""
    out = [float(yaws[0])]
    for y in yaws[1:]:
        out.append(out[-1] + float(geo.wrap_angle(y - out[-1])))
    return np.asarray(out)


def check_course(spec: SceneSpec, cfg: RandomizeConfig, radius: float) -> None:
    """What makes every attempt of a scene impossible, as an InputError naming the file and field: the
    course must run through the gate along its normal (start before the gate plane, farther from it
    than the recovery waypoint, the after-gate point past it), the opening must leave a crossing
    region for a vehicle of ``radius``, and some goal height must keep the goal inside the room."""
    scene_file = spec.file
    s_start = float(spec.gate.to_gate(spec.course.start_position)[0])
    s_after = float(spec.gate.to_gate(spec.course.after_gate)[0])
    if s_start >= 0.0:
        raise InputError(f"the start is {s_start:.2f} m past the gate plane (the course crosses the gate along "
                         "its normal, world x rotated by gate.yaw_deg)", scene_file, "course.start_position")
    if s_after <= cfg.crossing_lead:
        raise InputError(f"the after-gate point is {s_after:.2f} m past the gate plane, not beyond the crossing's "
                         f"exit point ({cfg.crossing_lead} m, randomize.crossing_lead)", scene_file,
                         "course.after_gate")
    if cfg.recovery_prob > 0 and cfg.recovery_approach >= -s_start:
        raise InputError(f"recovery waypoints {cfg.recovery_approach} m before the gate would lie behind the start "
                         f"({-s_start:.2f} m before it) in scene {spec.name}", None, "randomize.recovery_approach")
    if cfg.recovery_prob > 0 and cfg.recovery_approach <= cfg.crossing_lead:
        raise InputError(f"recovery waypoints {cfg.recovery_approach} m before the gate must lie before the "
                         f"crossing's entry point ({cfg.crossing_lead} m, randomize.crossing_lead)", None,
                         "randomize.recovery_approach")
    lat, ver = crossing_half_extent(spec.gate, radius, cfg.crossing_margin)
    if min(lat, ver) < 0.0:
        raise InputError(f"the gate opening {list(spec.gate.opening)} leaves no crossing region for a vehicle of "
                         f"radius {radius} m with a margin of {cfg.crossing_margin} m", scene_file, "gate.opening")
    goals = [goal_point(spec, h) for h in np.linspace(cfg.goal_height[0], cfg.goal_height[1], 11)]
    room = [min(float(v[0]) for k, v in clearances(spec, g[None]).items() if k in ("floor", "ceiling", "wall"))
            for g in goals]
    if max(room) < radius:
        raise InputError(f"no goal height in {list(cfg.goal_height)} m above the object's "
                         f"{spec.object.goal_reference} keeps a vehicle of radius {radius} m inside the room "
                         f"(best clearance {max(room):.2f} m)", None, "randomize.goal_height")


# ----------------------------------------------------------------------------- gate placement
def gate_pose_draw(spec: SceneSpec, cfg: GatePoseConfig, seed: int, attempt_index: int) -> dict | None:
    """Attempt ``attempt_index``'s gate placement (None when ``cfg`` is not `GatePoseConfig.active`), drawn
    from its own stream `stream_rng(seed, GATE_POSE, attempt_index)` (so the plan's draws are those of the run
    without placement): the offset along the scene gate's (normal, lateral, up) (U(-position, position), or
    the region's box) and the turn (deg). Returned as the record `placed_scene` reads: ``offset`` [3],
    ``translation`` [3] (world, m), ``yaw_deg``, ``region``, ``center`` [3] and ``gate_yaw_deg`` (the episode's
    gate)."""
    if not cfg.active:
        return None
    rng = stream_rng(seed, GATE_POSE, attempt_index)
    if cfg.region is not None:
        r = cfg.regions[cfg.region]
        offset = rng.uniform(r.offset_min, r.offset_max)
        yaw = float(rng.uniform(*r.yaw_deg))
    else:
        offset = rng.uniform(-1.0, 1.0, 3) * np.asarray(cfg.position, dtype=float)
        yaw = float(rng.uniform(-1.0, 1.0) * cfg.yaw_deg)
    translation = spec.gate.axes @ offset
    placed = moved_spec(spec, "gate", ObjectMove(tuple(float(v) for v in translation), yaw))
    return {"offset": offset.tolist(), "translation": translation.tolist(), "yaw_deg": yaw, "region": cfg.region,
            "center": list(placed.gate.center), "gate_yaw_deg": placed.gate.yaw_deg}


def gripper_closed_draw(cfg: RandomizeConfig, seed: int, attempt_index: int) -> bool:
    """Whether attempt ``attempt_index`` is flown with the gripper closed (P = ``randomize.gripper_closed_prob``),
    from its own stream `stream_rng(seed, GRIPPER_STATE, attempt_index)` (the plan's draws stay those of a run
    without it); False without a draw at probability 0."""
    if cfg.gripper_closed_prob <= 0:
        return False
    return bool(stream_rng(seed, GRIPPER_STATE, attempt_index).uniform() < cfg.gripper_closed_prob)


def gate_move(record: dict) -> ObjectMove:
    """The `ObjectMove` of a `gate_pose_draw` record (as stored in an episode's draws)."""
    return ObjectMove(tuple(float(v) for v in record["translation"]), float(record["yaw_deg"]))


def placed_scene(spec: SceneSpec, record: dict | None) -> SceneSpec:
    """The scene an episode was flown in: ``spec`` with the gate (and the course's after-gate point) where the
    episode's `gate_pose_draw` record put it; ``spec`` itself when ``record`` is None."""
    return spec if record is None else moved_spec(spec, "gate", gate_move(record))


# ----------------------------------------------------------------------------- plans
@dataclass(frozen=True)
class EpisodePlan:
    """Everything drawn for one attempt (world frame; metres, m/s, radians unless named _deg)."""

    seed: int
    attempt_index: int
    mode: str
    """``track`` (the reference starts at the unperturbed start) or ``replan`` (at x0)."""
    x0: np.ndarray
    """Perturbed initial state [10]: p, v, q (w, x, y, z) (yaw, roll and pitch perturbed)."""
    x0_nominal: np.ndarray
    """The unperturbed initial state [10]: the course's start at rest, level, facing its start yaw."""
    x0_position_delta: np.ndarray
    x0_velocity_delta: np.ndarray
    x0_yaw_delta_deg: float
    x0_tilt_delta_deg: np.ndarray
    """[2] roll and pitch of x0, deg."""
    goal_height: float
    """h: the goal is the object's reference point + (0, 0, h)."""
    goal: np.ndarray
    crossing_offset: np.ndarray
    """[2] (lateral, vertical) offset of the crossing point from the opening's centre, in the gate plane, m."""
    crossing_point: np.ndarray
    crossing_tilt_deg: np.ndarray
    """[2] (yaw, pitch) tilt of the crossing direction from the gate normal, deg."""
    crossing_direction: np.ndarray
    after_gate_delta: np.ndarray
    after_gate: np.ndarray
    recovery: bool
    side: str | None
    """Gate side of the recovery waypoint (None for a nominal episode)."""
    recovery_point: np.ndarray | None
    task: str
    task_index: int
    waypoints: np.ndarray
    """[M, 3]: start -> [recovery] -> gate entry -> gate exit -> after-gate -> goal."""
    yaws: np.ndarray
    """[M] rad, unwrapped: start yaw, facing the crossing, along the crossing, then facing the goal."""
    waypoint_names: tuple[str, ...]
    waypoint_times: np.ndarray | None = None
    """[M] s from the start: the initial timing of the reference (a seed flight's re-timed times), or None
    (the reference allocates its own)."""
    seed_flight: dict | None = None
    """The seed flight the plan is drawn around (`SeedFlight.label`: name, file, episode, index), or None
    (the scene's course)."""
    gate_pose: dict | None = None
    """The episode's gate placement (`gate_pose_record`), or None: the scene's gate."""
    gripper_closed: bool = False
    """The episode is flown carrying (`gripper_closed_draw`): the gripper closed from the start."""

    @property
    def kind(self) -> str:
        """'recovery' or 'nominal'."""
        return "recovery" if self.recovery else "nominal"

    @property
    def reference_start(self) -> np.ndarray:
        """The state the reference is planned from: x0_nominal (track) or x0 (replan)."""
        return self.x0_nominal if self.mode == "track" else self.x0

    def draws(self) -> dict:
        """Every draw and derived point, as plain JSON types (stored in the episode's json)."""
        return {
            "kind": self.kind,
            "mode": self.mode,
            "x0": self.x0.tolist(),
            "x0_nominal": self.x0_nominal.tolist(),
            "x0_position_delta": self.x0_position_delta.tolist(),
            "x0_velocity_delta": self.x0_velocity_delta.tolist(),
            "x0_yaw_delta_deg": self.x0_yaw_delta_deg,
            "x0_tilt_delta_deg": self.x0_tilt_delta_deg.tolist(),
            "goal_height": self.goal_height,
            "goal": self.goal.tolist(),
            "crossing_offset": self.crossing_offset.tolist(),
            "crossing_point": self.crossing_point.tolist(),
            "crossing_tilt_deg": self.crossing_tilt_deg.tolist(),
            "crossing_direction": self.crossing_direction.tolist(),
            "after_gate_delta": self.after_gate_delta.tolist(),
            "after_gate_delta_norm": float(np.linalg.norm(self.after_gate_delta)),
            "after_gate": self.after_gate.tolist(),
            "recovery": self.recovery,
            "side": self.side,
            "recovery_point": None if self.recovery_point is None else self.recovery_point.tolist(),
            "task_index": self.task_index,
            "waypoints": self.waypoints.tolist(),
            "waypoint_names": list(self.waypoint_names),
            "yaws": self.yaws.tolist(),
            "planned_waypoint_times": None if self.waypoint_times is None else self.waypoint_times.tolist(),
            "seed_flight": self.seed_flight,
            "gate_pose": self.gate_pose,
            "gripper_closed": self.gripper_closed,
        }


def draw_plan(spec: SceneSpec, cfg: RandomizeConfig, seed: int, attempt_index: int, radius: float,
              rng: np.random.Generator | None = None, seed_flight: SeedFlight | None = None) -> EpisodePlan:
    """Draw the plan of attempt ``attempt_index`` (from `episode_rng(seed, attempt_index)` unless ``rng``)
    for a vehicle of ``radius`` (m), around the scene's course or ``seed_flight`` (module docstring).

    Draw order (fixed; every draw is made even when unused so the stream never shifts):
    x0 position delta [3], velocity delta [3], yaw delta, h, delta direction [3] (normal), delta
    radius fraction u (r = R u^(1/3): uniform in the ball's volume), recovery coin, side, task,
    x0 roll and pitch [2], crossing offset (lateral, vertical) [2], crossing tilt (yaw, pitch) [2].
    """
    rng = episode_rng(seed, attempt_index) if rng is None else rng
    dp = rng.uniform(-1.0, 1.0, 3) * np.asarray(cfg.x0_position)
    dv = rng.uniform(-1.0, 1.0, 3) * np.asarray(cfg.x0_velocity)
    dyaw_deg = float(rng.uniform(-1.0, 1.0) * cfg.x0_yaw_deg)
    h = float(rng.uniform(cfg.goal_height[0], cfg.goal_height[1]))
    direction = rng.standard_normal(3)
    direction /= max(np.linalg.norm(direction), 1e-12)
    radius_frac = cfg.after_gate_radius * float(rng.uniform()) ** (1.0 / 3.0)
    delta = radius_frac * direction
    recovery = bool(rng.uniform() < cfg.recovery_prob)
    side_index = int(rng.integers(len(GATE_SIDES)))
    task_index = int(rng.integers(len(spec.tasks)))
    tilt_deg = rng.uniform(-1.0, 1.0, 2) * cfg.x0_tilt_deg
    half = np.asarray(crossing_half_extent(spec.gate, radius, cfg.crossing_margin))
    offset = rng.uniform(-1.0, 1.0, 2) * np.maximum(half, 0.0)
    cross_tilt_deg = rng.uniform(-1.0, 1.0, 2) * cfg.crossing_tilt_deg
    if seed_flight is not None:
        return seed_plan(spec, cfg, seed, attempt_index, seed_flight, dp, dv, dyaw_deg, tilt_deg, recovery,
                         GATE_SIDES[side_index], task_index)

    gate = spec.gate
    start = np.asarray(spec.course.start_position, dtype=float)
    yaw_nominal = float(np.deg2rad(spec.course.start_yaw_deg))
    x0_nominal = np.concatenate([start, np.zeros(3), geo.quat_from_yaw(yaw_nominal)])
    yaw0 = yaw_nominal + float(np.deg2rad(dyaw_deg))
    roll0, pitch0 = np.deg2rad(tilt_deg)
    x0 = np.concatenate([start + dp, dv, geo.quat_from_euler_zyx(roll0, pitch0, yaw0)])
    cross = np.asarray(gate.center, dtype=float) + offset[0] * gate.lateral + offset[1] * gate.up
    u = crossing_direction(gate, *np.deg2rad(cross_tilt_deg))
    entry, exit_ = cross - cfg.crossing_lead * u, cross + cfg.crossing_lead * u
    after = np.asarray(spec.course.after_gate, dtype=float) + delta
    goal = goal_point(spec, h)
    cross_yaw = float(np.arctan2(u[1], u[0]))
    goal_yaw = heading(after, goal, cross_yaw)

    mode = cfg.rollout
    first = x0_nominal if mode == "track" else x0
    points, yaws, names = [first[:3]], [yaw_nominal if mode == "track" else yaw0], ["start"]
    side = GATE_SIDES[side_index] if recovery else None
    p_wp = None
    if recovery:
        p_wp, _, _ = recovery_waypoint(gate, side, cfg)
        points.append(p_wp)
        yaws.append(heading(p_wp, cross, cross_yaw))
        names.append(f"recovery_{side}")
    points += [entry, exit_, after, goal]
    yaws += [cross_yaw, cross_yaw, goal_yaw, goal_yaw]
    names += ["gate_entry", "gate_exit", "after_gate", "goal"]
    return EpisodePlan(
        seed=int(seed), attempt_index=int(attempt_index), mode=mode, x0=x0, x0_nominal=x0_nominal,
        x0_position_delta=dp, x0_velocity_delta=dv, x0_yaw_delta_deg=dyaw_deg, x0_tilt_delta_deg=tilt_deg,
        goal_height=h, goal=goal, crossing_offset=offset, crossing_point=cross, crossing_tilt_deg=cross_tilt_deg,
        crossing_direction=u, after_gate_delta=delta, after_gate=after, recovery=recovery, side=side,
        recovery_point=p_wp, task=spec.tasks[task_index], task_index=task_index, waypoints=np.asarray(points),
        yaws=unwrap_near(yaws), waypoint_names=tuple(names),
    )


def seed_plan(spec: SceneSpec, cfg: RandomizeConfig, seed: int, attempt_index: int, flight: SeedFlight,
              dp: np.ndarray, dv: np.ndarray, dyaw_deg: float, tilt_deg: np.ndarray, recovery: bool, side: str,
              task_index: int) -> EpisodePlan:
    """The plan of an attempt around ``flight`` from its draws (x0 deltas, recovery coin and side, task):
    the seed's waypoints and times, with a recovery waypoint in place of its approach (module docstring)."""
    gate = spec.gate
    x0_nominal = flight.x0_nominal.copy()
    yaw_nominal = flight.start_yaw
    yaw0 = yaw_nominal + float(np.deg2rad(dyaw_deg))
    roll0, pitch0 = np.deg2rad(tilt_deg)
    x0 = np.concatenate([x0_nominal[:3] + dp, x0_nominal[3:6] + dv, geo.quat_from_euler_zyx(roll0, pitch0, yaw0)])
    cross, u = flight.segment.crossing_point, flight.segment.crossing_direction
    offset = gate.to_gate(cross)[1:]
    cross_tilt_deg = np.rad2deg([np.arctan2(u @ gate.lateral, u @ gate.normal), np.arcsin(np.clip(u @ gate.up, -1, 1))])
    goal = flight.goal.copy()
    names = list(flight.names)
    points, yaws, times = flight.waypoints.copy(), flight.yaws.copy(), flight.times.copy()
    exit_index = names.index("gate_exit") if "gate_exit" in names else names.index("gate_crossing")
    after = points[min(exit_index + 1, len(points) - 1)].copy()
    p_wp = None
    if recovery:
        p_wp, _, _ = recovery_waypoint(gate, side, cfg)
        s_wp = -cfg.recovery_approach
        entry = names.index("gate_entry")
        along = gate.to_gate(points)[:, 0]
        t_wp = flight.retimed(flight.time_before_gate(s_wp))
        keep = [i for i in range(entry) if i == 0 or (along[i] < s_wp - cfg.crossing_lead and times[i] < t_wp)]
        lo, hi = times[keep[-1]], times[entry]
        t_wp = float(np.clip(t_wp, lo + 0.25 * (hi - lo), hi - 0.25 * (hi - lo)))
        cross_yaw = float(np.arctan2(u[1], u[0]))
        yaw_wp = yaws[keep[-1]] + float(geo.wrap_angle(heading(p_wp, cross, cross_yaw) - yaws[keep[-1]]))
        points = np.concatenate([points[keep], p_wp[None], points[entry:]])
        yaws = np.concatenate([yaws[keep], [yaw_wp], yaws[entry:]])
        times = np.concatenate([times[keep], [t_wp], times[entry:]])
        names = [names[i] for i in keep] + [f"recovery_{side}"] + names[entry:]
    mode = cfg.rollout
    if mode == "replan":
        points[0], yaws[0] = x0[:3], yaw0
    return EpisodePlan(
        seed=int(seed), attempt_index=int(attempt_index), mode=mode, x0=x0, x0_nominal=x0_nominal,
        x0_position_delta=dp, x0_velocity_delta=dv, x0_yaw_delta_deg=dyaw_deg, x0_tilt_delta_deg=tilt_deg,
        goal_height=float(goal[2] - spec.object.reference_point[2]), goal=goal, crossing_offset=offset,
        crossing_point=cross.copy(), crossing_tilt_deg=cross_tilt_deg, crossing_direction=u.copy(),
        after_gate_delta=np.zeros(3), after_gate=after, recovery=recovery, side=side if recovery else None,
        recovery_point=p_wp, task=spec.tasks[task_index], task_index=task_index, waypoints=points,
        yaws=unwrap_near(list(yaws)), waypoint_names=tuple(names), waypoint_times=times, seed_flight=flight.label(),
    )
