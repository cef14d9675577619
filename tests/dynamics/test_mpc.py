"""Tracking MPC and closed loop on the gate_left course: accuracy, recovery, logging, failure handling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from airvla_synth.config import load_config
from airvla_synth.dynamics.disturbances import Disturbances, gust_forces
from airvla_synth.dynamics.mpc import IpoptTrackingMPC, TrackingMPC
from airvla_synth.dynamics.quadrotor import Quadrotor
from airvla_synth.dynamics.reference import plan_reference
from airvla_synth.dynamics.simulate import fly, mpc_for, write_trajectory
from airvla_synth.geometry import quat_from_euler_zyx, quat_from_yaw, yaw_from_quat
from airvla_synth.scene.spec import load_scene


def gate_left_course() -> np.ndarray:
    """start -> gate centre -> after_gate -> 1.2 m above the object (scenes/gate_left/scene.yaml)."""
    scene = load_scene("gate_left")
    goal = np.asarray(scene.object.top) + np.array([0.0, 0.0, 1.2])
    return np.array([scene.course.start_position, scene.gate.center, scene.course.after_gate, goal])


@pytest.fixture(scope="module")
def config():
    return load_config(overrides=["scene=gate_left"])


@pytest.fixture(scope="module")
def nominal(config):
    wps = gate_left_course()
    ref = plan_reference(wps, np.zeros(len(wps)), config.dynamics)
    assert ref.feasible, ref.reason
    return ref


def test_nominal_gate_left_tracks_within_5cm_and_bounds(config, nominal):
    ro = fly(nominal.x[0], nominal, config.dynamics)
    assert ro.status == "ok", ro.reason
    m = ro.metrics
    assert m["position_rmse_clock"] < 0.05 and m["position_rmse"] < 0.05
    assert m["inputs_within_bounds"]
    quad = Quadrotor(config.vehicle)
    assert np.all(ro.u >= quad.u_min) and np.all(ro.u <= quad.u_max)
    # it flies through the gate centre at the planned time and ends hovering at the goal
    k_gate = int(round(nominal.waypoint_times[1] * config.control_hz))
    assert np.linalg.norm(ro.x[k_gate, :3] - gate_left_course()[1]) < 0.05
    assert m["final_position_error"] < 0.01 and m["final_speed"] < 0.01
    assert len(ro.t) == len(nominal.t) and ro.u.shape == (len(ro.t) - 1, 4)


def test_rollout_logs_states_at_control_instants(config, nominal):
    """x[k] is the state at t[k] = k / control_hz, u[k] held on [t_k, t_k+1): replaying u reproduces x."""
    short = config.replace(reference=config.reference.__class__(**{**config.reference.__dict__, "hover_s": 0.0}))
    wps = gate_left_course()[:2]
    ref = plan_reference(wps, np.zeros(2), short.dynamics)
    ro = fly(ref.x[0], ref, short.dynamics)
    assert ro.status == "ok", ro.reason
    np.testing.assert_array_equal(ro.t, np.arange(len(ro.t)) / config.control_hz)
    quad = Quadrotor(config.vehicle)
    x = ro.x[0]
    for k in range(len(ro.u)):
        x = quad.step(x, ro.u[k], 1.0 / config.control_hz, config.simulation.substeps)
        np.testing.assert_allclose(ro.x[k + 1], x, atol=1e-12)
        x = ro.x[k + 1]


def test_twenty_perturbed_starts_all_recover(config):
    """+-0.3 m, +-0.3 m/s, +-10 deg about the nominal start, tracking the nominal reference (resynchronised).

    Lean but honest: the course's first two legs (start -> gate -> after_gate, where the recovery
    happens) and a 1 s hover; the full course is flown unperturbed in the nominal test.
    """
    lean = config.replace(reference=config.reference.__class__(**{**config.reference.__dict__, "hover_s": 1.0}))
    wps = gate_left_course()[:3]
    ref = plan_reference(wps, np.zeros(len(wps)), lean.dynamics)
    rng = np.random.default_rng(20261213)
    mpc = mpc_for(lean.vehicle, lean.mpc)
    failures, errors = [], []
    for i in range(20):
        x0 = ref.x[0].copy()
        x0[:3] += rng.uniform(-0.3, 0.3, 3)
        x0[3:6] += rng.uniform(-0.3, 0.3, 3)
        x0[6:10] = quat_from_euler_zyx(*np.radians(rng.uniform(-10, 10, 3)))
        ro = fly(x0, ref, lean.dynamics, mpc=mpc)
        m = ro.metrics
        errors.append(m["final_position_error"])
        ok = (ro.status == "ok" and m["inputs_within_bounds"] and m["final_position_error"] < 0.05
              and m["final_speed"] < 0.1 and m["final_attitude_error_deg"] < 5.0)
        # it also passes the gate opening (0.9 m square) within 0.25 m of its centre
        near_gate = np.min(np.linalg.norm(ro.x[:, :3] - wps[1], axis=1))
        if not ok or near_gate > 0.25:
            failures.append((i, ro.status, ro.reason, m["final_position_error"], near_gate))
    assert not failures, failures
    assert np.max(errors) < 0.05


def test_attitude_error_is_sign_safe(config):
    """Starting at q = -q_ref (the same attitude) must not make the MPC spin round."""
    quad = Quadrotor(config.vehicle)
    mpc = TrackingMPC.from_config(config.vehicle, config.mpc)
    n = config.mpc.horizon
    yaw = 0.8
    x_ref = np.tile(np.concatenate([[0, 0, 1.0], np.zeros(3), quat_from_yaw(yaw)]), (n + 1, 1))
    u_ref = np.tile(quad.hover_input(), (n, 1))
    x = x_ref[0].copy()
    x[6:10] *= -1.0
    rates = []
    for _ in range(50):
        u = mpc.solve(x, (x_ref, u_ref), elapsed=1.0 / config.control_hz)
        rates.append(np.abs(u[1:]).max())
        x = quad.step(x, u, 1.0 / config.control_hz, 4)
    assert max(rates) < 1e-6
    assert abs(yaw_from_quat(x[6:10]) - yaw) < 1e-6
    assert np.linalg.norm(x[:3] - [0, 0, 1.0]) < 1e-6


def test_stacked_window_equals_tuple_window(config):
    quad = Quadrotor(config.vehicle)
    n = config.mpc.horizon
    x_ref = np.tile(np.concatenate([[0, 0, 1.0], np.zeros(3), quat_from_yaw(0.0)]), (n + 1, 1))
    u_ref = np.tile(quad.hover_input(), (n, 1))
    x = x_ref[0] + np.concatenate([[0.2, -0.1, 0.05], np.zeros(7)])
    a, b = TrackingMPC.from_config(config.vehicle, config.mpc), TrackingMPC.from_config(config.vehicle, config.mpc)
    stacked = np.hstack([x_ref, np.vstack([u_ref, np.zeros((1, 4))])])
    np.testing.assert_allclose(a.solve(x, (x_ref, u_ref)), b.solve(x, stacked), atol=1e-12)
    with pytest.raises(ValueError):
        a.solve(x, (x_ref[:-1], u_ref))


def test_rti_closed_loop_matches_ipopt_full_solves():
    """Gauss-Newton RTI + HPIPM and IPOPT on the same OCP fly the same recovery (N = 10 for speed)."""
    cfg = load_config(overrides=["mpc.horizon=10", "mpc.dt=0.1"])
    quad = Quadrotor(cfg.vehicle)
    n = cfg.mpc.horizon
    x_ref = np.tile(np.concatenate([[0, 0, 1.0], np.zeros(3), quat_from_yaw(0.0)]), (n + 1, 1))
    u_ref = np.tile(quad.hover_input(), (n, 1))
    x0 = np.concatenate([[0.4, -0.3, 1.2], [0.3, 0.2, -0.2], quat_from_euler_zyx(0.15, -0.1, 0.2)])
    paths = []
    for mpc in (TrackingMPC.from_config(cfg.vehicle, cfg.mpc),
                IpoptTrackingMPC(cfg.vehicle, n, cfg.mpc.dt, cfg.mpc.weights, cfg.mpc)):
        x, path = x0.copy(), []
        for _ in range(100):
            u = mpc.solve(x, (x_ref, u_ref), elapsed=0.02)
            assert mpc.last_status == "ok"
            x = quad.step(x, u, 0.02, 4)
            path.append(x[:3])
        paths.append(np.array(path))
    assert np.max(np.linalg.norm(paths[0] - paths[1], axis=1)) < 0.01
    assert np.linalg.norm(paths[0][-1] - [0, 0, 1.0]) < 0.01


def test_mass_is_a_runtime_parameter_of_the_mpc(config):
    """A 10 % heavier plant: the MPC told the true mass holds altitude, one with the nominal mass sags."""
    quad = Quadrotor(config.vehicle)
    heavy = quad.with_params(mass=1.1 * quad.mass)
    n = config.mpc.horizon
    x_ref = np.tile(np.concatenate([[0, 0, 1.0], np.zeros(3), quat_from_yaw(0.0)]), (n + 1, 1))
    mpc = TrackingMPC.from_config(config.vehicle, config.mpc)
    prepare = mpc._prepare
    offsets = {}
    for told in ("true", "nominal"):
        mpc.reset()
        mpc.set_params(mass=heavy.mass if told == "true" else quad.mass)
        u_ref = np.tile(mpc.quadrotor.hover_input(), (n, 1))
        x = x_ref[0].copy()
        for _ in range(250):
            x = heavy.step(x, mpc.solve(x, (x_ref, u_ref), elapsed=0.02), 0.02, 4)
        offsets[told] = abs(x[2] - 1.0)
    assert mpc._prepare is prepare  # no rebuild
    assert offsets["true"] < 1e-4
    assert 0.005 < offsets["nominal"] < 0.05


def test_unknown_payload_offset_and_the_disturbance_observer():
    """A 10 % heavier plant and an MPC told the nominal mass (simulation.mpc_knows_params=false): without
    the disturbance observer a steady offset remains (no integral action), with it the offset vanishes."""
    wps = gate_left_course()[:2]
    results = {}
    for knows, gain in ((True, 0.0), (False, 0.0), (False, 0.1)):
        cfg = load_config(overrides=["scene=gate_left", f"simulation.mpc_knows_params={str(knows).lower()}",
                                     f"simulation.disturbance_observer_gain={gain}", "reference.hover_s=3.0"])
        ref = plan_reference(wps, np.zeros(2), cfg.dynamics)
        heavy = Quadrotor(cfg.vehicle).with_params(mass=1.1 * cfg.vehicle.mass)
        ro = fly(ref.x[0], ref, cfg.dynamics, quadrotor=heavy)
        assert ro.status == "ok", ro.reason
        results[knows, gain] = (ro.metrics["final_position_error"], ro.metrics["disturbances"])
    assert results[True, 0.0][0] < 1e-3 and results[True, 0.0][1]["mpc_mass"] == pytest.approx(1.1 * 0.65)
    assert 0.005 < results[False, 0.0][0] < 0.05 and results[False, 0.0][1]["mpc_mass"] == pytest.approx(0.65)
    assert results[False, 0.1][0] < 2e-3
    # the learnt force is the unmodelled weight: -0.1 m g on z
    np.testing.assert_allclose(results[False, 0.1][1]["force_estimate"], [0, 0, -0.065 * 9.81], atol=0.01)


def test_failures_end_the_rollout_with_a_status(config, nominal):
    x0 = nominal.x[0].copy()
    x0[0] = np.nan
    ro = fly(x0, nominal, config.dynamics)
    assert ro.status == "solver_failure" and "non-finite" in ro.reason
    ro = fly(nominal.x[0], nominal, config.dynamics, disturbances=Disturbances(wind_mean=(0.0, 15.0, 0.0)))
    assert ro.status in ("diverged", "solver_failure") and ro.reason
    assert len(ro.t) < len(nominal.t) and len(ro.u) == len(ro.t) - 1 and len(ro.f_ext) == len(ro.u)
    assert ro.metrics["disturbances"]["wind_mean"] == (0.0, 15.0, 0.0)
    np.testing.assert_array_equal(ro.f_ext, np.tile([0.0, 15.0, 0.0], (len(ro.u), 1)))


def test_disturbances_are_seeded_and_recorded(config):
    """Noise, gusts and delay come from the rollout's rng: the same seed flies the same rollout; the
    applied input is the command from two steps earlier plus noise."""
    short = config.replace(reference=config.reference.__class__(**{**config.reference.__dict__, "hover_s": 0.5}))
    wps = gate_left_course()[:3]
    ref = plan_reference(wps, np.zeros(3), short.dynamics)
    noisy = Disturbances(actuation_noise=(0.01, 0.05, 0.05, 0.05), gust_std=0.05, gust_time_constant=0.02,
                         delay_steps=2)
    a = fly(ref.x[0], ref, short.dynamics, rng=np.random.default_rng(5), disturbances=noisy)
    b = fly(ref.x[0], ref, short.dynamics, rng=np.random.default_rng(5), disturbances=noisy)
    assert a.status == "ok", a.reason
    np.testing.assert_array_equal(a.x, b.x)
    assert a.metrics["disturbances"]["delay_steps"] == 2 and a.disturbances == noisy
    np.testing.assert_allclose(a.metrics["disturbances"]["actuation_noise"], [0.01, 0.05, 0.05, 0.05])
    assert np.std(a.f_ext[:, 1]) == pytest.approx(0.05, rel=0.3)
    quad = Quadrotor(short.vehicle)
    diff = a.u[2:] - np.clip(a.u_command[:-2], quad.u_min, quad.u_max)
    assert 0.003 < np.std(diff[:, 0]) < 0.03
    np.testing.assert_array_equal(a.u[:2, 1:] != 0, True)  # the first two steps: hover + noise, not commands
    assert np.all(np.abs(a.u[:2, 0] - quad.hover_thrust) < 0.05)
    assert a.metrics["position_rmse"] < 0.1
    with pytest.raises(ValueError):
        fly(ref.x[0], ref, short.dynamics, disturbances=noisy)  # noise on but no rng


def test_gust_process_has_the_configured_std_and_correlation_time():
    """The Ornstein-Uhlenbeck gusts: stationary std and lag autocorrelation exp(-lag dt / tau), checked on a
    long sample against the closed form."""
    dt, std, tau = 0.02, 0.2, 0.8
    g = gust_forces(np.random.default_rng(0), 200_000, dt, std, tau)
    assert g.shape == (200_000, 3)
    np.testing.assert_allclose(g.std(axis=0), std, rtol=0.03)
    np.testing.assert_allclose(g.mean(axis=0), 0.0, atol=0.02)
    for lag in (1, 10, 40):
        rho = np.mean([np.corrcoef(g[:-lag, i], g[lag:, i])[0, 1] for i in range(3)])
        assert rho == pytest.approx(np.exp(-lag * dt / tau), abs=0.02)
    # stationary from the first step: the first samples of many independent processes have the same std
    first = np.array([gust_forces(np.random.default_rng(s), 1, dt, std, tau)[0] for s in range(2000)])
    assert first.std() == pytest.approx(std, rel=0.05)
    assert not gust_forces(np.random.default_rng(0), 5, dt, 0.0, tau).any()


def test_disturbance_draws_follow_the_config_ranges():
    cfg = load_config().disturbances
    rng = np.random.default_rng(11)
    draws = [Disturbances.draw(rng, cfg) for _ in range(400)]
    mass = np.array([d.mass_scale for d in draws])
    lo, hi = cfg.mass_scale
    assert lo <= mass.min() < lo + 0.02 and hi - 0.02 < mass.max() <= hi
    k_th = np.array([d.k_th_scale for d in draws])
    assert np.all((k_th >= cfg.k_th_scale[0]) & (k_th <= cfg.k_th_scale[1]))
    wind = np.array([d.wind_mean for d in draws])
    w = np.asarray(cfg.wind_mean_n)
    assert np.all(np.abs(wind) <= w) and np.all(wind.std(axis=0) > 0.2 * w)
    assert {d.delay_steps for d in draws} == set(range(cfg.delay_steps[0], cfg.delay_steps[1] + 1))
    assert all(d.actuation_noise == tuple(cfg.actuation_noise) for d in draws)
    assert all(cfg.gust_time_constant_s[0] <= d.gust_time_constant <= cfg.gust_time_constant_s[1] for d in draws)
    again = np.random.default_rng(11)
    assert [Disturbances.draw(again, cfg) for _ in range(400)] == draws
    off = load_config(overrides=["disturbances.enabled=false"]).disturbances
    untouched = np.random.default_rng(3)
    assert Disturbances.draw(untouched, off) == Disturbances()
    assert untouched.random() == np.random.default_rng(3).random()  # nothing drawn


def _paper_model_step(x, u, f_ext, mass, k_th, dt):
    """An independent integration of the paper's model plus f_ext / m (scipy, DOP853, tight tolerances)."""
    from scipy.integrate import solve_ivp

    from airvla_synth.geometry import GRAVITY, quat_multiply, quat_to_rotmat

    def rhs(_t, s):
        a = -GRAVITY * np.array([0, 0, 1.0]) + (k_th / mass) * u[0] * quat_to_rotmat(s[6:])[:, 2] + f_ext / mass
        return np.concatenate([s[3:6], a, 0.5 * quat_multiply(s[6:], np.r_[0.0, u[1:]])])

    end = solve_ivp(rhs, (0, dt), x, rtol=1e-10, atol=1e-12, method="DOP853").y[:, -1]
    end[6:] /= np.linalg.norm(end[6:])
    return end


@pytest.fixture(scope="module")
def disturbed_rollout(config):
    """The gate_left course (start -> gate -> after-gate) flown with every disturbance on: one draw from
    the default ranges plus gusts and a 2-step delay for sure."""
    short = config.replace(reference=config.reference.__class__(**{**config.reference.__dict__, "hover_s": 1.0}))
    wps = gate_left_course()[:3]
    ref = plan_reference(wps, np.zeros(3), short.dynamics)
    drawn = Disturbances.draw(np.random.default_rng(2), short.disturbances)
    dist = Disturbances(**{**drawn.__dict__, "gust_std": 0.15, "delay_steps": 2})
    ro = fly(ref.x[0], ref, short.dynamics, rng=np.random.default_rng(8), disturbances=dist)
    return short, ref, dist, ro


def test_logged_inputs_and_forces_reintegrate_to_the_logged_states(disturbed_rollout):
    """With mass / k_th mismatch, wind, gusts, noise and delay on, x[k + 1] is the paper's model integrated
    from the logged x[k] with the logged u[k], f_ext[k], mass and k_th: what is logged is what acted."""
    cfg, ref, dist, ro = disturbed_rollout
    assert ro.status == "ok", ro.reason
    assert dist.mass_scale != 1.0 and dist.k_th_scale != 1.0 and min(dist.actuation_noise) > 0
    mass, k_th = ro.vehicle["mass"], ro.vehicle["k_th"]
    assert mass == pytest.approx(cfg.vehicle.mass * dist.mass_scale, rel=1e-15)
    assert k_th == pytest.approx(cfg.vehicle.k_th * dist.k_th_scale, rel=1e-15)
    assert ro.metrics["disturbances"]["mpc_mass"] == cfg.vehicle.mass  # the MPC plans with the nominal vehicle
    dt = 1.0 / cfg.control_hz
    assert ro.f_ext.shape == (len(ro.u), 3) and np.std(ro.f_ext, axis=0).min() > 0.01
    err = np.array([np.abs(_paper_model_step(ro.x[k], ro.u[k], ro.f_ext[k], mass, k_th, dt) - ro.x[k + 1])
                    for k in range(len(ro.u))])
    assert err[:, :3].max() < 1e-3  # the requirement: 1 mm per step
    assert err.max() < 1e-7  # in fact the same up to integration error
    # the MPC's command differs from what acted (delay + noise): logging u_command instead would not re-integrate
    assert np.abs(ro.u_command - ro.u).max() > 0.01


def test_disturbed_rollout_is_bit_identical_when_regenerated(disturbed_rollout):
    cfg, ref, dist, ro = disturbed_rollout
    again = fly(ref.x[0], ref, cfg.dynamics, rng=np.random.default_rng(8), disturbances=dist)
    for name in ("t", "x", "u", "f_ext", "x_ref", "u_ref", "t_ref", "u_command"):
        np.testing.assert_array_equal(getattr(again, name), getattr(ro, name), err_msg=name)
    other = fly(ref.x[0], ref, cfg.dynamics, rng=np.random.default_rng(9), disturbances=dist)
    assert not np.array_equal(other.x, ro.x)


def test_write_trajectory_round_trip(tmp_path, config, nominal):
    wps = gate_left_course()[:2]
    short = config.replace(reference=config.reference.__class__(**{**config.reference.__dict__, "hover_s": 0.2}))
    ref = plan_reference(wps, np.zeros(2), short.dynamics)
    heavy = Quadrotor(config.vehicle).with_params(mass=0.7)
    ro = fly(ref.x[0], ref, short.dynamics, quadrotor=heavy)
    stem = tmp_path / "trajectories" / "episode_000003"
    write_trajectory(stem, ro, {"seed": 7, "draws": {"goal_height": 1.2}, "arrays": {"waypoints": wps}})
    data = np.load(stem.with_suffix(".npz"))
    np.testing.assert_array_equal(data["t"], ro.t)
    np.testing.assert_array_equal(data["x"], ro.x)
    np.testing.assert_array_equal(data["u"], ro.u)
    np.testing.assert_array_equal(data["x_ref"], ro.x_ref)
    np.testing.assert_array_equal(data["f_ext"], ro.f_ext)
    assert data["x_ref"].shape == (len(data["t"]), 10) and data["f_ext"].shape == (len(data["t"]) - 1, 3)
    np.testing.assert_array_equal(data["waypoints"], wps)
    assert data["x"].shape == (len(data["t"]), 10) and data["u"].shape == (len(data["t"]) - 1, 4)
    meta = json.loads(stem.with_suffix(".json").read_text())
    assert meta["seed"] == 7 and meta["draws"] == {"goal_height": 1.2}
    assert meta["vehicle"]["mass"] == 0.7 and meta["vehicle"]["k_th"] == config.vehicle.k_th
    assert meta["vehicle"]["rate_max"] == list(config.vehicle.rate_max)
    assert meta["status"] == "ok" and meta["rollout_status"] == "ok"
    assert meta["metrics"]["position_rmse"] == pytest.approx(ro.metrics["position_rmse"])
    assert not list(stem.parent.glob(".*partial*"))
    # a rejected verdict from the caller wins; a colliding array name writes nothing
    write_trajectory(stem, ro, {"status": "rejected", "reason": "collision with the gate"})
    assert json.loads(stem.with_suffix(".json").read_text())["status"] == "rejected"
    with pytest.raises(ValueError):
        write_trajectory(tmp_path / "other", ro, {"arrays": {"x": np.zeros(3)}})
    assert not (tmp_path / "other.npz").exists() and not (tmp_path / "other.json").exists()


def test_resync_follows_the_drone_not_the_clock(config, nominal):
    """The reference clock jumps to the sample nearest the drone when the drone is off its clock sample."""
    mpc = mpc_for(config.vehicle, config.mpc)
    dt = 1.0 / config.control_hz
    k = int(1.5 * config.control_hz)
    # drone ahead of the clock: the clock jumps forward to it
    mpc.reset()
    assert mpc.resync(nominal.x[k], nominal, t=1.5 - 0.8 * config.mpc.resync_search_s) == pytest.approx(1.5)
    # drone on its reference: the clock just runs
    mpc.reset()
    for j in range(10):
        assert mpc.resync(nominal.x[k + j], nominal, t=1.5 + j * dt) == pytest.approx(1.5 + j * dt)
    # drone stuck at the 1.5 s sample: the clock slows to resync_min_rate of real time, never stops
    mpc.reset()
    mpc.resync(nominal.x[k], nominal, t=1.5)
    taus = [mpc.resync(nominal.x[k], nominal, t=1.5 + j * dt) for j in range(1, 51)]
    rate = (taus[-1] - 1.5) / (50 * dt)
    assert rate == pytest.approx(config.mpc.resync_min_rate, abs=0.05)


def test_steady_headwind_does_not_stall_the_reference():
    """A constant wind: without the observer it leaves a tracking offset (no integral action) but the
    reference clock still reaches the goal; with the observer (gain 0.1) tracking is offset-free."""
    wps = gate_left_course()
    final = {}
    for gain in (0.0, 0.1):
        cfg = load_config(overrides=["scene=gate_left", f"simulation.disturbance_observer_gain={gain}"])
        ref = plan_reference(wps, np.zeros(len(wps)), cfg.dynamics)
        ro = fly(ref.x[0], ref, cfg.dynamics, disturbances=Disturbances(wind_mean=(-1.0, 0.5, 0.0)))
        assert ro.status == "ok", ro.reason
        assert ro.t_ref[-1] > ref.waypoint_times[-1]  # the clock reached the hover at the goal
        final[gain] = ro.metrics
    assert 0.05 < final[0.0]["final_position_error"] < 0.3
    assert final[0.1]["final_position_error"] < 0.01 and final[0.1]["position_rmse"] < 0.05
    np.testing.assert_allclose(final[0.1]["disturbances"]["force_estimate"], [-1.0, 0.5, 0.0], atol=0.02)


@pytest.mark.slow
def test_codegen_matches_the_virtual_machine(tmp_path, monkeypatch):
    """mpc.codegen compiles the QP-building function (gcc, ~30-60 s): same numbers as casadi's VM."""
    import airvla_synth.dynamics.mpc as mpc_module

    monkeypatch.setattr(mpc_module, "CODEGEN_CACHE", tmp_path)
    compiled = mpc_module.compiled_prepare_function.__wrapped__(8, 0.05, 1)
    plain = mpc_module._prepare_function(8, 0.05, 1)
    assert list(tmp_path.glob("*.so"))
    rng = np.random.default_rng(1)
    z, data = rng.normal(size=plain.nnz_in(0)), rng.normal(size=plain.nnz_in(1))
    a, b = compiled(z, data), plain(z, data)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-12)


def test_exit_checks_are_pure_and_ordered(config):
    """Each exit check looks at one instant; `diverged` ORs them: non-finite, then too far, then too tilted."""
    from airvla_synth.dynamics.simulate import (
        ExitStatus,
        diverged,
        non_finite_state,
        solver_failed,
        too_far_from_reference,
        too_tilted,
    )

    x = np.concatenate([[1.0, 2.0, 1.5], np.zeros(3), quat_from_yaw(0.3)])
    p_ref = np.array([1.0, 2.0, 1.5])
    assert solver_failed("ok", 1.0) is None and non_finite_state(x, 1.0) is None
    assert too_far_from_reference(x, p_ref, 0.5, 1.0) is None and too_tilted(x, 80.0, 1.0) is None
    assert diverged(x, p_ref, config.simulation, 1.0) is None
    fail = solver_failed("HPIPM status 3: NaN in the QP solution", 0.42)
    assert fail.status == ExitStatus.SOLVER_FAILURE == "solver_failure"
    assert fail.reason == "QP failed at t = 0.42 s: HPIPM status 3: NaN in the QP solution"
    far = too_far_from_reference(x, p_ref + [0.0, 0.6, 0.0], 0.5, 2.0)
    assert far.status == "diverged" and far.reason == "0.60 m from the reference at t = 2.00 s"
    tilted = x.copy()
    tilted[6:10] = quat_from_euler_zyx(0.0, np.radians(85.0), 0.0)
    assert too_tilted(tilted, 80.0, 3.0).reason == "tilt 85 deg at t = 3.00 s"
    assert too_tilted(tilted, 89.0, 3.0) is None
    broken = tilted.copy()
    broken[0] = np.nan
    broken[1] = 10.0  # far too, but non-finite is reported first
    assert diverged(broken, p_ref, config.simulation, 3.0).reason == "non-finite state at t = 3.00 s"
    far_and_tilted = tilted.copy()
    far_and_tilted[:3] += [0.0, 0.0, 2.0]
    assert diverged(far_and_tilted, p_ref, config.simulation, 3.0).reason.startswith("2.00 m from the reference")
