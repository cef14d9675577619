"""Randomized episode plans: the paper's domain randomization, computed from the scene's own geometry.

A plan is everything drawn for one episode attempt before anything is flown: the perturbed
initial state x0, the goal height h, the after-gate offset delta, the optional recovery
waypoint near one side of the gate, the task prompt, and the resulting waypoints and yaws
(world frame, metres, radians) that `dynamics.reference.plan_reference` turns into a reference.

Every draw of attempt k comes from `episode_rng(seed, k)` in a fixed order, so attempt k
regenerated alone equals attempt k of a full run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.randomize.config import RandomizeConfig
from airvla_synth.scene.spec import GATE_SIDES, Gate, SceneSpec


def episode_rng(seed: int, index: int) -> np.random.Generator:
    """The one generator of episode attempt ``index`` of a run with ``seed``."""
    return np.random.default_rng([int(seed), int(index)])


def recovery_waypoint(gate: Gate, side: str, cfg: RandomizeConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recovery waypoint p_wp = p_bar_s + b n_s for ``side`` of the gate; returns (p_wp, p_bar_s, n_s).

    p_bar_s lies ``cfg.recovery_approach`` before the gate plane (approach side, along -normal), at
    the edge of the opening on ``side`` moved ``cfg.recovery_edge_offset`` outwards (towards the
    frame); n_s is the in-plane unit vector pointing away from that frame bar (into the opening) and
    b = ``cfg.recovery_buffer``. World frame, metres.
    """
    e_s, half = gate.side_axis(side)
    center = np.asarray(gate.center, dtype=float)
    p_bar = center - cfg.recovery_approach * gate.normal + (half + cfg.recovery_edge_offset) * e_s
    n_s = -e_s
    return p_bar + cfg.recovery_buffer * n_s, p_bar, n_s


def goal_point(spec: SceneSpec, h: float) -> np.ndarray:
    """Goal hover point: the object's TOP (base + height) + (0, 0, h), world metres."""
    return spec.object.top + np.array([0.0, 0.0, h])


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


def check_course(spec: SceneSpec, cfg: RandomizeConfig) -> None:
    """The course must run through the gate along its normal: start before the gate plane, farther from
    it than the recovery waypoint, the after-gate point past it. InputError names the file and field."""

    scene_file = spec.file
    s_start = float(spec.gate.to_gate(spec.course.start_position)[0])
    s_after = float(spec.gate.to_gate(spec.course.after_gate)[0])
    if s_start >= 0.0:
        raise InputError(f"the start is {s_start:.2f} m past the gate plane (the course crosses the gate along "
                         "its normal, world x rotated by gate.yaw_deg)", scene_file, "course.start_position")
    if s_after <= 0.0:
        raise InputError(f"the after-gate point is {-s_after:.2f} m before the gate plane", scene_file,
                         "course.after_gate")
    if cfg.recovery_prob > 0 and cfg.recovery_approach >= -s_start:
        raise InputError(f"recovery waypoints {cfg.recovery_approach} m before the gate would lie behind the start "
                         f"({-s_start:.2f} m before it) in scene {spec.name}", None, "randomize.recovery_approach")


# ----------------------------------------------------------------------------- plans
@dataclass(frozen=True)
class EpisodePlan:
    """Everything drawn for one attempt (world frame; metres, m/s, radians unless named _deg)."""

    seed: int
    attempt_index: int
    x0: np.ndarray
    """Perturbed initial state [10]: p, v, q (w, x, y, z) with a pure yaw attitude."""
    x0_position_delta: np.ndarray
    x0_velocity_delta: np.ndarray
    x0_yaw_delta_deg: float
    goal_height: float
    """h: the goal is the object's top + (0, 0, h)."""
    goal: np.ndarray
    after_gate_delta: np.ndarray
    after_gate: np.ndarray
    recovery: bool
    side: str | None
    """Gate side of the recovery waypoint (None for a nominal episode)."""
    recovery_point: np.ndarray | None
    task: str
    task_index: int
    waypoints: np.ndarray
    """[M, 3]: start -> [recovery] -> gate centre -> after-gate -> goal."""
    yaws: np.ndarray
    """[M] rad, unwrapped: start yaw, facing the gate, then facing the goal."""
    waypoint_names: tuple[str, ...]

    @property
    def kind(self) -> str:
        """'recovery' or 'nominal'."""
        return "recovery" if self.recovery else "nominal"

    def draws(self) -> dict:
        """Every draw and derived point, as plain JSON types (stored in the episode's json)."""
        return {
            "kind": self.kind,
            "x0": self.x0.tolist(),
            "x0_position_delta": self.x0_position_delta.tolist(),
            "x0_velocity_delta": self.x0_velocity_delta.tolist(),
            "x0_yaw_delta_deg": self.x0_yaw_delta_deg,
            "goal_height": self.goal_height,
            "goal": self.goal.tolist(),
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
        }


def draw_plan(spec: SceneSpec, cfg: RandomizeConfig, seed: int, attempt_index: int,
              rng: np.random.Generator | None = None) -> EpisodePlan:
    """Draw the plan of attempt ``attempt_index`` (from `episode_rng(seed, attempt_index)` unless ``rng``).

    Draw order (fixed; every draw is made even when unused so the stream never shifts):
    x0 position delta [3], velocity delta [3], yaw delta, h, delta direction [3] (normal), delta
    radius fraction u (r = R u^(1/3): uniform in the ball's volume), recovery coin, side, task.
    """
    rng = episode_rng(seed, attempt_index) if rng is None else rng
    dp = rng.uniform(-1.0, 1.0, 3) * np.asarray(cfg.x0_position)
    dv = rng.uniform(-1.0, 1.0, 3) * np.asarray(cfg.x0_velocity)
    dyaw_deg = float(rng.uniform(-1.0, 1.0) * cfg.x0_yaw_deg)
    h = float(rng.uniform(cfg.goal_height[0], cfg.goal_height[1]))
    direction = rng.standard_normal(3)
    direction /= max(np.linalg.norm(direction), 1e-12)
    radius = cfg.after_gate_radius * float(rng.uniform()) ** (1.0 / 3.0)
    delta = radius * direction
    recovery = bool(rng.uniform() < cfg.recovery_prob)
    side_index = int(rng.integers(len(GATE_SIDES)))
    task_index = int(rng.integers(len(spec.tasks)))

    p0 = np.asarray(spec.course.start_position, dtype=float) + dp
    yaw0 = float(np.deg2rad(spec.course.start_yaw_deg + dyaw_deg))
    x0 = np.concatenate([p0, dv, geo.quat_from_yaw(yaw0)])
    gate = np.asarray(spec.gate.center, dtype=float)
    after = np.asarray(spec.course.after_gate, dtype=float) + delta
    goal = goal_point(spec, h)
    gate_yaw = float(np.arctan2(spec.gate.normal[1], spec.gate.normal[0]))
    goal_yaw = heading(after, goal, gate_yaw)

    points, yaws, names = [p0], [yaw0], ["start"]
    side = GATE_SIDES[side_index] if recovery else None
    p_wp = None
    if recovery:
        p_wp, _, _ = recovery_waypoint(spec.gate, side, cfg)
        points.append(p_wp)
        yaws.append(heading(p_wp, gate, gate_yaw))
        names.append(f"recovery_{side}")
    points += [gate, after, goal]
    yaws += [gate_yaw, goal_yaw, goal_yaw]
    names += ["gate", "after_gate", "goal"]
    return EpisodePlan(
        seed=int(seed), attempt_index=int(attempt_index), x0=x0, x0_position_delta=dp, x0_velocity_delta=dv,
        x0_yaw_delta_deg=dyaw_deg, goal_height=h, goal=goal, after_gate_delta=delta, after_gate=after,
        recovery=recovery, side=side, recovery_point=p_wp, task=spec.tasks[task_index], task_index=task_index,
        waypoints=np.asarray(points), yaws=unwrap_near(yaws), waypoint_names=tuple(names),
    )
