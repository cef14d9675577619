"""Randomized trajectory synthesis: draw distributions, gate geometry, acceptance, the stage."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy import stats

from airvla_synth import geometry as geo
from airvla_synth.artifacts import to_jsonable
from airvla_synth.config import load_config
from airvla_synth.dynamics.disturbances import Disturbances
from airvla_synth.dynamics.simulate import fly
from airvla_synth.errors import InputError
from airvla_synth.randomize.acceptance import check_hover, check_inputs, check_path, check_rollout, gate_crossings
from airvla_synth.randomize.attempt import evaluate_plan, fly_attempt
from airvla_synth.randomize.plans import check_course, draw_plan, recovery_waypoint
from airvla_synth.randomness import episode_rng
from airvla_synth.scene.obstacles import clearances, densify, gate_obstacles
from airvla_synth.scene.spec import GATE_SIDES, load_scene
from airvla_synth.stages.trajectories import trajectories_stage

N_PLANS = 3000


@pytest.fixture(scope="module")
def ci_config():
    return load_config("ci_tiny")


@pytest.fixture(scope="module")
def ci_spec(ci_config):
    return load_scene(ci_config.scene)


@pytest.fixture(scope="module")
def plans(ci_config, ci_spec):
    return [draw_plan(ci_spec, ci_config.randomize, 7, k, ci_config.vehicle.radius) for k in range(N_PLANS)]


# ----------------------------------------------------------------------------- distributions
def test_goal_height_uniform(plans, ci_config, ci_spec):
    lo, hi = ci_config.randomize.goal_height
    h = np.array([p.goal_height for p in plans])
    assert h.min() >= lo and h.max() <= hi
    assert stats.kstest(h, stats.uniform(lo, hi - lo).cdf).pvalue > 1e-3
    # the goal is the object's reference point (its base by default) + (0, 0, h)
    goals = np.array([p.goal for p in plans])
    np.testing.assert_allclose(goals - ci_spec.object.reference_point, np.c_[np.zeros((N_PLANS, 2)), h], atol=1e-12)


def test_after_gate_delta_uniform_in_ball(plans, ci_config, ci_spec):
    R = ci_config.randomize.after_gate_radius
    d = np.array([p.after_gate_delta for p in plans])
    r = np.linalg.norm(d, axis=1)
    assert r.max() <= R + 1e-12
    # uniform in the volume: P(|delta| <= r) = (r / R)^3, so (r / R)^3 ~ U(0, 1)
    assert stats.kstest((r / R) ** 3, "uniform").pvalue > 1e-3
    # the same test has the power to reject a radius uniform in [0, R] (uniform along the radius)
    linear = R * episode_rng(1, 0).uniform(size=N_PLANS)
    assert stats.kstest((linear / R) ** 3, "uniform").pvalue < 1e-6
    # isotropic: each coordinate of the unit direction ~ U(-1, 1) (Archimedes), mean ~ 0
    u = d / r[:, None]
    for axis in range(3):
        assert stats.kstest(u[:, axis], stats.uniform(-1, 2).cdf).pvalue > 1e-3
    np.testing.assert_allclose(np.array([p.after_gate for p in plans]) - ci_spec.course.after_gate, d, atol=1e-12)


def test_sides_equally_frequent(plans, ci_config):
    rec = [p for p in plans if p.recovery]
    # recovery coin ~ Bernoulli(recovery_prob)
    assert stats.binomtest(len(rec), N_PLANS, ci_config.randomize.recovery_prob).pvalue > 1e-3
    counts = [sum(p.side == s for p in rec) for s in GATE_SIDES]
    assert stats.chisquare(counts).pvalue > 1e-3
    assert all(p.side is None and p.recovery_point is None for p in plans if not p.recovery)
    assert all(len(p.waypoints) == 6 and p.waypoint_names[1] == f"recovery_{p.side}" for p in rec)


def test_x0_inside_its_box(plans, ci_config, ci_spec):
    cfg = ci_config.randomize
    x0 = np.array([p.x0 for p in plans])
    dp = x0[:, :3] - ci_spec.course.start_position
    dv = x0[:, 3:6]
    yaw = np.rad2deg(geo.yaw_from_quat(x0[:, 6:])) - ci_spec.course.start_yaw_deg
    for values, half in ((dp, np.asarray(cfg.x0_position)), (dv, np.asarray(cfg.x0_velocity)),
                         (yaw[:, None], np.array([cfg.x0_yaw_deg]))):
        assert np.all(np.abs(values) <= half + 1e-9)
        # and it fills the box: uniform per component
        for i in range(values.shape[1]):
            assert stats.kstest(values[:, i], stats.uniform(-half[i], 2 * half[i]).cdf).pvalue > 1e-3
    np.testing.assert_allclose(np.linalg.norm(x0[:, 6:], axis=1), 1.0, atol=1e-12)
    # roll and pitch within their half-width, and filling it
    tilt = np.array([p.x0_tilt_delta_deg for p in plans])
    assert np.all(np.abs(tilt) <= cfg.x0_tilt_deg + 1e-9)
    for i in range(2):
        assert stats.kstest(tilt[:, i], stats.uniform(-cfg.x0_tilt_deg, 2 * cfg.x0_tilt_deg).cdf).pvalue > 1e-3
    R = geo.quat_to_rotmat(x0[:, 6:])
    np.testing.assert_allclose(np.rad2deg(np.arcsin(-R[:, 2, 0])), tilt[:, 1], atol=1e-9)  # pitch
    # track mode (the default): the reference starts at the unperturbed start, at rest and level
    assert {p.mode for p in plans} == {"track"}
    np.testing.assert_allclose(np.array([p.waypoints[0] for p in plans]), np.broadcast_to(
        ci_spec.course.start_position, (len(plans), 3)))
    np.testing.assert_allclose(np.array([p.reference_start for p in plans])[:, 3:6], 0.0)
    replan = draw_plan(ci_spec, dataclasses.replace(cfg, rollout="replan"), 7, 0, ci_config.vehicle.radius)
    np.testing.assert_array_equal(replan.waypoints[0], replan.x0[:3])
    np.testing.assert_array_equal(replan.reference_start, replan.x0)


def test_crossing_points_fill_the_shrunk_opening(plans, ci_config, ci_spec):
    """The crossing point is uniform over the opening shrunk by the vehicle radius + margin, and the
    path enters and leaves it along a direction tilted from the normal by at most crossing_tilt_deg."""
    cfg, r, g = ci_config.randomize, ci_config.vehicle.radius, ci_spec.gate
    half = np.array([g.half_width, g.half_height]) - r - cfg.crossing_margin
    off = np.array([p.crossing_offset for p in plans])
    for i in range(2):
        assert np.all(np.abs(off[:, i]) <= half[i] + 1e-12)
        assert stats.kstest(off[:, i], stats.uniform(-half[i], 2 * half[i]).cdf).pvalue > 1e-3
    for p in plans[:200]:
        np.testing.assert_allclose(g.to_gate(p.crossing_point), [0.0, *p.crossing_offset], atol=1e-12)
        i = p.waypoint_names.index("gate_entry")
        entry, exit_ = p.waypoints[i], p.waypoints[i + 1]
        np.testing.assert_allclose(0.5 * (entry + exit_), p.crossing_point, atol=1e-12)
        d = (exit_ - entry) / np.linalg.norm(exit_ - entry)
        assert np.rad2deg(np.arccos(d @ g.normal)) <= np.hypot(cfg.crossing_tilt_deg, cfg.crossing_tilt_deg) + 1e-9


def test_plans_deterministic(ci_config, ci_spec):
    a = draw_plan(ci_spec, ci_config.randomize, 3, 11, ci_config.vehicle.radius)
    b = draw_plan(ci_spec, ci_config.randomize, 3, 11, ci_config.vehicle.radius)
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        else:
            assert va == vb
    c = draw_plan(ci_spec, ci_config.randomize, 4, 11, ci_config.vehicle.radius)
    assert not np.array_equal(a.x0, c.x0)
    assert json.loads(json.dumps(a.draws())) == a.draws()


def test_yaw_faces_gate_then_goal(plans, ci_spec):
    for p in plans[:200]:
        if p.recovery:
            d = p.crossing_point - p.waypoints[1]
            assert abs(np.angle(np.exp(1j * (p.yaws[1] - np.arctan2(d[1], d[0]))))) < 1e-9
        cross_yaw = np.arctan2(p.crossing_direction[1], p.crossing_direction[0])
        assert abs(np.angle(np.exp(1j * (p.yaws[-3] - cross_yaw)))) < 1e-9  # along the crossing direction
        d = p.goal - p.after_gate
        assert abs(np.angle(np.exp(1j * (p.yaws[-2] - np.arctan2(d[1], d[0]))))) < 1e-9
        assert np.all(np.abs(np.diff(p.yaws)) <= np.pi)


# ----------------------------------------------------------------------------- gate geometry
@pytest.mark.parametrize("scene", ["gate_left", "gate_right"])
def test_recovery_waypoints_on_approach_side(scene):
    config = load_config(scene)
    spec = load_scene(scene)
    cfg = config.randomize
    for yaw in (spec.gate.yaw_deg, 30.0):  # the scene's gate and the same gate turned by 30 deg
        gate = dataclasses.replace(spec.gate, yaw_deg=yaw)
        g = gate
        center = np.asarray(g.center, dtype=float)
        start_s = (np.asarray(spec.course.start_position) - center) @ g.normal
        bars = {"top": center + (g.half_height + 0.5 * gate.frame_width) * g.up,
                "bottom": center - (g.half_height + 0.5 * gate.frame_width) * g.up,
                "left": center + (g.half_width + 0.5 * gate.frame_width) * g.lateral,
                "right": center - (g.half_width + 0.5 * gate.frame_width) * g.lateral}
        for side in GATE_SIDES:
            p_wp, p_bar, n_s = recovery_waypoint(gate, side, cfg)
            s_wp, lat, up = g.to_gate(p_wp)
            # before the gate plane, between the start and the gate
            assert s_wp == pytest.approx(-cfg.recovery_approach)
            assert start_s < s_wp < 0
            # n_s: unit, in the gate plane, pointing away from the frame bar of that side
            assert np.linalg.norm(n_s) == pytest.approx(1.0) and abs(n_s @ g.normal) < 1e-12
            assert (bars[side] - center) @ n_s < 0
            np.testing.assert_allclose(p_wp, p_bar + cfg.recovery_buffer * n_s, atol=1e-12)
            # near that side: offset from the centre axis = half extent + edge offset - b, towards the side
            half = g.half_height if side in ("top", "bottom") else g.half_width
            offset = {"top": up, "bottom": -up, "left": lat, "right": -lat}[side]
            other = {"top": lat, "bottom": lat, "left": up, "right": up}[side]
            assert offset == pytest.approx(half + cfg.recovery_edge_offset - cfg.recovery_buffer)
            assert other == pytest.approx(0.0, abs=1e-12)
    # the two scenes mirror each other in y: so do their recovery waypoints
    if scene == "gate_right":
        left = load_scene("gate_left")
        for side, mirrored in (("top", "top"), ("bottom", "bottom"), ("left", "right"), ("right", "left")):
            a, _, _ = recovery_waypoint(left.gate, side, cfg)
            b, _, _ = recovery_waypoint(spec.gate, mirrored, cfg)
            np.testing.assert_allclose(a * [1, -1, 1], b, atol=1e-12)


def _straight(spec, lateral, vertical, n=201):
    """A straight path along the gate normal, 1 m either side, at in-plane offset (lateral, vertical)."""
    g = spec.gate
    s = np.linspace(-1.0, 1.0, n)
    return np.asarray(g.center) + s[:, None] * g.normal + lateral * g.lateral + vertical * g.up


def test_gate_passage_clearance(ci_config, ci_spec):
    r = ci_config.vehicle.radius
    half = 0.5 * ci_spec.gate.opening[0]
    cfg, veh = ci_config.randomize, ci_config.vehicle
    ok = check_path(ci_spec, _straight(ci_spec, half - r - 1e-3, 0.0), veh, cfg)
    assert ok.accepted, ok.reason
    assert ok.metrics["gate_clearance"] == pytest.approx(r + 1e-3)
    # 2 mm closer: the sphere touches the side bar
    bad = check_path(ci_spec, _straight(ci_spec, half - r + 1e-3, 0.0), veh, cfg)
    assert bad.reason == "collision:gate"
    # through the bar itself, and over the top of the gate entirely
    assert check_path(ci_spec, _straight(ci_spec, 0.0, half + 0.03), veh, cfg).reason == "collision:gate"
    g = ci_spec.gate
    crossings = gate_crossings(ci_spec.gate, _straight(ci_spec, 0.1, -0.2, n=200))
    assert len(crossings) == 1 and crossings[0].forward
    assert crossings[0].lateral == pytest.approx(0.1) and crossings[0].vertical == pytest.approx(-0.2)
    assert crossings[0].clearance == pytest.approx(half - 0.2)
    np.testing.assert_allclose(crossings[0].point, np.asarray(g.center) + 0.1 * g.lateral - 0.2 * g.up, atol=1e-12)
    # never reaching the gate plane is a miss
    short = _straight(ci_spec, 0.0, 0.0)[:90]
    assert check_path(ci_spec, short, veh, cfg).reason == "gate_miss"
    assert len(densify(short, 4)) == 4 * 89 + 1


def test_inputs_and_hover_checks(ci_config):
    veh, cfg = ci_config.vehicle, ci_config.randomize
    u = np.tile([0.5 * (veh.thrust_min + veh.thrust_max), 0.0, 0.0, 0.0], (10, 1))
    assert check_inputs(u, veh).accepted
    u[3, 2] = veh.rate_max[1] * 1.01
    assert check_inputs(u, veh).reason == "input_limits"
    t = np.arange(0, 5.0, 0.02)
    goal = np.array([0.0, 0.0, 1.5])
    x = np.zeros((len(t), 10))
    x[:, :3] = goal
    x[:, 6] = 1.0
    assert check_hover(t, x, goal, cfg).accepted
    x[-1, 0] += 1.1 * cfg.hover_position_tol
    assert check_hover(t, x, goal, cfg).reason == "no_hover"


# ----------------------------------------------------------------------------- flights
def test_plan_forced_into_frame_is_a_collision(ci_config, ci_spec):

    plan = draw_plan(ci_spec, ci_config.randomize, 0, 0, ci_config.vehicle.radius)
    g = ci_spec.gate
    waypoints = plan.waypoints.copy()
    # the path through the gate moved onto the middle of the top bar of the frame
    bar = np.asarray(g.center) + (g.half_height + 0.5 * ci_spec.gate.frame_width) * g.up
    for name in ("gate_entry", "gate_exit"):
        row = plan.waypoint_names.index(name)
        waypoints[row] = bar + (waypoints[row] - plan.crossing_point) @ g.normal * g.normal
    forced = dataclasses.replace(plan, waypoints=waypoints)
    pre = evaluate_plan(ci_config.attempt, ci_spec, forced)
    assert (pre.accepted, pre.reason, pre.stage, pre.rollout) == (False, "collision:gate", "reference", None)
    flown = evaluate_plan(ci_config.attempt, ci_spec, forced, preflight=False)
    assert flown.rollout is not None and flown.stage == "rollout"
    assert (flown.accepted, flown.reason) == (False, "collision:gate")
    # the flown collision point really is within a vehicle radius of the frame
    point = np.asarray(flown.acceptance.metrics["collision_point"])
    assert min(b.distance(point[None])[0] for b in gate_obstacles(ci_spec)) < ci_config.vehicle.radius


def test_acceptance_collapse_is_a_clear_error(run_cli, tmp_path):
    # goals mostly above the ceiling: most attempts are rejected before any flight
    config = load_config("ci_tiny", [f"work_dir={tmp_path}", "randomize.goal_height=[1.8, 6.0]", "episodes=2",
                                     "randomize.max_attempts_factor=1.5"])
    with pytest.raises(InputError, match="goal_out_of_room") as err:
        trajectories_stage(config, progress=False)
    assert "randomize.max_attempts_factor" in str(err.value) and "3 attempts" in str(err.value)
    assert not (tmp_path / "trajectories").exists()  # nothing half-written left behind
    assert not list(tmp_path.glob(".trajectories*"))
    # no goal height at all keeps the goal in the room: named before any attempt
    assert run_cli("trajectories", "--config", "ci_tiny", f"work_dir={tmp_path}", "randomize.goal_height=[5, 6]") == 2


def _episodes(work):
    files = sorted((work / "trajectories").glob("episode_*.npz"))
    return [(np.load(f), json.loads(f.with_suffix(".json").read_text()) | {"_file": f.name}) for f in files]


def npz_path(meta: dict) -> str:
    return meta["_file"]


def test_ci_tiny_stage_outputs(ci_tiny_trajectories, ci_config, ci_spec, run_cli):
    out = ci_tiny_trajectories / "trajectories"
    episodes = _episodes(ci_tiny_trajectories)
    assert len(episodes) == ci_config.episodes
    summary = json.loads((out / "summary.json").read_text())
    assert summary["accepted"] == ci_config.episodes
    assert summary["attempts"] == summary["accepted"] + sum(summary["rejected"].values())
    assert len(list((out / "rejected").glob("attempt_*.json"))) == sum(summary["rejected"].values())
    import matplotlib.colors
    import matplotlib.image

    for name in ("trajectories.png", "draws.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = matplotlib.image.imread(out / name)
        assert img.shape[0] > 400 and img.shape[1] > 400 and img[..., :3].std() > 0.05
    # the accepted paths are drawn: pixels of the nominal or recovery colour are present
    img = matplotlib.image.imread(out / "trajectories.png")[..., :3]
    colours = [np.array(matplotlib.colors.to_rgb(c)) for c in ("tab:blue", "tab:orange")]
    assert max(int((np.abs(img - c).max(axis=-1) < 0.05).sum()) for c in colours) > 100
    attempts = []
    for npz, meta in episodes:
        assert (meta["status"], meta["reason"], meta["seed"]) == ("accepted", "", ci_config.seed)
        assert npz_path(meta) == f"episode_{meta['attempt_index']:06d}.npz"  # files named by attempt index
        attempts.append(meta["attempt_index"])
        T = len(npz["t"])
        assert npz["x"].shape == (T, 10) and npz["u"].shape == (T - 1, 4) and npz["x_ref"].shape == (T, 10)
        np.testing.assert_array_equal(npz["gripper_aperture"], np.ones(T))
        np.testing.assert_array_equal(npz["gripper_command"], -np.ones(T))
        assert meta["task"] in ci_spec.tasks
        assert meta["draws"]["goal_height"] >= ci_config.randomize.goal_height[0]
        np.testing.assert_allclose(npz["x"][0], meta["draws"]["x0"])
        np.testing.assert_allclose(npz["t"], np.arange(T) / ci_config.control_hz)
        # the plant flew with its drawn mass (the MPC with the nominal one)
        drawn = meta["draws"]["disturbances"]
        assert meta["vehicle"]["mass"] == pytest.approx(ci_config.vehicle.mass * drawn["mass_scale"])
        # it ends hovering at the goal it drew
        assert np.linalg.norm(npz["x"][-1, :3] - meta["draws"]["goal"]) < ci_config.randomize.hover_position_tol
    assert attempts == sorted(attempts) == summary["episode_attempts"]
    # unchanged inputs: the stage is skipped (the files are not rewritten)
    stamp = (out / "stage.json").stat().st_mtime_ns
    assert run_cli("trajectories", "--config", "ci_tiny", f"work_dir={ci_tiny_trajectories}") == 0
    assert (out / "stage.json").stat().st_mtime_ns == stamp


def test_accepted_trajectories_cross_the_opening(ci_tiny_trajectories, ci_config, ci_spec):
    """Independent check on the written files: interpolate where x crosses the gate plane (ci_tiny's gate
    faces +x) and demand the sphere's clearance from the inner edges of the opening."""
    assert ci_spec.gate.yaw_deg == 0.0
    c = np.asarray(ci_spec.gate.center)
    w, h = 0.5 * np.asarray(ci_spec.gate.opening)
    r = ci_config.vehicle.radius
    for npz, meta in _episodes(ci_tiny_trajectories):
        p = npz["x"][:, :3]
        s = p[:, 0] - c[0]
        k = np.flatnonzero((s[:-1] < 0) & (s[1:] >= 0))
        assert len(k) == 1 and np.all(s[k[0] + 1:] >= 0) and np.all(s[:k[0] + 1] < 0)
        f = s[k[0]] / (s[k[0]] - s[k[0] + 1])
        y, z = (p[k[0]] + f * (p[k[0] + 1] - p[k[0]]))[1:] - c[1:]
        clearance = min(w - abs(y), h - abs(z))
        assert clearance >= r
        assert clearance == pytest.approx(meta["acceptance"]["gate_clearance"], abs=1e-9)
        # the whole densified path keeps the sphere off every solid of the scene
        dense = densify(p, 8)
        assert all(d.min() >= r for d in clearances(ci_spec, dense).values())


def test_logged_inputs_reproduce_logged_states(ci_tiny_trajectories, ci_config):
    """x[k+1] = Quadrotor.step(x[k], u[k]) with the logged vehicle parameters; and an independent
    high-accuracy ODE integration of the paper's model agrees on a sample of steps."""
    from scipy.integrate import solve_ivp

    from airvla_synth.dynamics.quadrotor import Quadrotor
    from airvla_synth.geometry import GRAVITY, quat_multiply, quat_to_rotmat

    for npz, meta in _episodes(ci_tiny_trajectories):
        x, u, f_ext = npz["x"], npz["u"], npz["f_ext"]
        assert np.abs(f_ext).max() > 0  # disturbances were on
        dt = 1.0 / meta["control_hz"]
        veh = meta["vehicle"]
        assert veh["mass"] != ci_config.vehicle.mass  # the plant's drawn mass, not the nominal
        quad = Quadrotor(ci_config.vehicle).with_params(mass=veh["mass"], k_th=veh["k_th"])
        pred = np.array([quad.with_params(f_ext=f_ext[k]).step(x[k], u[k], dt, meta["simulation"]["substeps"])
                         for k in range(len(u))])
        np.testing.assert_allclose(pred, x[1:], atol=1e-9, rtol=0)

        def rhs(_t, s, uk, fk, k_over_m=veh["k_th"] / veh["mass"], m=veh["mass"]):
            a = -GRAVITY * np.array([0, 0, 1.0]) + k_over_m * uk[0] * quat_to_rotmat(s[6:])[:, 2] + fk / m
            return np.concatenate([s[3:6], a, 0.5 * quat_multiply(s[6:], np.r_[0.0, uk[1:]])])

        for k in np.linspace(0, len(u) - 1, 15).astype(int):
            sol = solve_ivp(rhs, (0, dt), x[k], args=(u[k], f_ext[k]), rtol=1e-11, atol=1e-12, method="DOP853")
            end = sol.y[:, -1]
            end[6:] /= np.linalg.norm(end[6:])
            np.testing.assert_allclose(end, x[k + 1], atol=1e-7)


def test_episode_regenerated_alone(ci_tiny_trajectories, ci_config, ci_spec):
    """Episode k regenerated from its attempt index alone equals episode k of the full run, array for array."""
    npz, meta = _episodes(ci_tiny_trajectories)[-1]
    again = fly_attempt(ci_config.attempt, ci_spec, meta["attempt_index"])
    assert again.accepted
    np.testing.assert_array_equal(again.rollout.x, npz["x"])
    np.testing.assert_array_equal(again.rollout.u, npz["u"])
    draws = {**again.plan.draws(), "disturbances": again.disturbances}
    assert json.loads(json.dumps(to_jsonable(draws))) == meta["draws"]


def test_two_processes_fly_the_same_attempts(ci_tiny_trajectories, tmp_path):
    """The trajectories stage over a 2-process pool writes the same attempts, byte for byte in the
    arrays, as the sequential ci_tiny run."""
    config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    result = trajectories_stage(config, workers=2, progress=False)
    assert result.summary["workers"] == 2
    ours, theirs = _episodes(tmp_path), _episodes(ci_tiny_trajectories)
    assert [m["attempt_index"] for _, m in ours] == [m["attempt_index"] for _, m in theirs]
    for (a, _), (b, _) in zip(ours, theirs, strict=True):
        np.testing.assert_array_equal(a["x"], b["x"])
        np.testing.assert_array_equal(a["u"], b["u"])


def test_flown_rollout_blown_off_course_is_rejected(ci_spec):
    """A clean reference flown in a strong side wind (3 N on a 0.65 kg vehicle) does not make the gate:
    the verdict comes from the flown states, not the plan."""
    config = load_config("ci_tiny", ["simulation.disturbance_observer_gain=0.0"])  # an observer learns 3 N
    calm = fly_attempt(config.attempt, ci_spec, 0)
    assert calm.stage == "rollout"  # its reference passed the pre-flight path check
    ro = fly(calm.plan.x0, calm.reference, config.dynamics, disturbances=Disturbances(wind_mean=(0.0, 3.0, 0.0)))
    verdict = check_rollout(ci_spec, ro.t, ro.x, ro.u, calm.plan.goal, config.vehicle, config.randomize,
                            status=ro.status)
    assert not verdict.accepted
    assert verdict.reason in ("collision:gate", "gate_miss", "diverged")
    p = ro.x[:, :3]
    r = config.vehicle.radius
    touched = clearances(ci_spec, densify(p, 8))["gate"].min() < r
    crossed = [c.clearance >= r for c in gate_crossings(ci_spec.gate, p)]
    assert touched or not crossed or not all(crossed)


def test_course_checks_name_the_field(ci_config, ci_spec, run_cli, tmp_path):
    check_course(ci_spec, ci_config.randomize, ci_config.vehicle.radius)
    backwards = dataclasses.replace(ci_spec, course=dataclasses.replace(ci_spec.course, start_position=[1.0, 0.0, 1.0]))
    with pytest.raises(InputError, match="course.start_position"):
        check_course(backwards, ci_config.randomize, ci_config.vehicle.radius)
    far = dataclasses.replace(ci_config.randomize, recovery_approach=1.5)
    with pytest.raises(InputError, match="randomize.recovery_approach"):
        check_course(ci_spec, far, ci_config.vehicle.radius)
    rc = run_cli("trajectories", "--config", "ci_tiny", "randomize.recovery_approach=1.5", f"work_dir={tmp_path}")
    assert rc == 2
    assert not (tmp_path / "trajectories").exists()
