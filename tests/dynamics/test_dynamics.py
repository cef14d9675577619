"""Quadrotor model and minimum-snap references: analytic answers and independent references."""

from __future__ import annotations

from math import factorial

import numpy as np
import pytest

from airvla_synth.config import load_config
from airvla_synth.dynamics.quadrotor import Quadrotor, rk4_function
from airvla_synth.dynamics.reference import piecewise_polynomial, plan_reference
from airvla_synth.geometry import (
    GRAVITY,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_euler_zyx,
    quat_multiply,
    quat_to_rotmat,
    yaw_from_quat,
)


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture(scope="module")
def quad(config):
    return Quadrotor(config.vehicle)


def hover_state(p=(0.0, 0.0, 1.0), yaw=0.0) -> np.ndarray:
    return np.concatenate([p, np.zeros(3), quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)])


# ----------------------------------------------------------------------------- model
def test_hover_thrust_holds_position_for_10s(quad):
    x0 = hover_state(yaw=0.7)
    x = x0.copy()
    u = quad.hover_input()
    assert u[0] == pytest.approx(quad.mass * GRAVITY / quad.k_th)
    for _ in range(500):  # 10 s at 50 Hz, 4 RK4 substeps
        x = quad.step(x, u, 0.02, 4)
    assert np.linalg.norm(x[:3] - x0[:3]) < 1e-3
    assert np.linalg.norm(x[:3] - x0[:3]) < 1e-9  # in fact exact up to rounding
    np.testing.assert_allclose(x[3:], x0[3:], atol=1e-12)


def test_free_fall_matches_parabola(quad):
    p0, v0 = np.array([0.3, -1.0, 2.0]), np.array([0.5, 0.2, 1.5])
    x = np.concatenate([p0, v0, quat_from_euler_zyx(0.2, -0.1, 0.4)])
    u = np.zeros(4)
    g = np.array([0.0, 0.0, -GRAVITY])
    for k in range(1, 101):
        x = quad.step(x, u, 0.01, 2)
        t = 0.01 * k
        np.testing.assert_allclose(x[:3], p0 + v0 * t + 0.5 * g * t * t, atol=1e-9)
        np.testing.assert_allclose(x[3:6], v0 + g * t, atol=1e-9)


def test_constant_body_rates_match_closed_form_quaternion(quad):
    q0 = quat_from_euler_zyx(0.3, -0.2, 1.0)
    omega = np.array([1.2, -0.7, 2.5])
    x = np.concatenate([np.zeros(6), q0])
    u = np.concatenate([[0.0], omega])
    angle = np.linalg.norm(omega)
    for k in range(1, 101):
        x = quad.step(x, u, 0.02, 4)
        # q(t) = q0 (x) exp(omega t / 2): rotation about the body axis omega / |omega| by |omega| t
        expected = quat_multiply(q0, quat_from_axis_angle(omega, angle * 0.02 * k))
        np.testing.assert_allclose(x[6:10], expected, atol=1e-9)


def _numpy_rhs(x, u, mass, k_th, f_ext=(0.0, 0.0, 0.0)):
    """An independent numpy model from geometry's rotation and quaternion product."""
    q = x[6:10]
    acc = (k_th / mass) * u[0] * quat_to_rotmat(q)[:, 2] + np.asarray(f_ext) / mass + np.array([0.0, 0.0, -GRAVITY])
    qdot = 0.5 * quat_multiply(q, np.concatenate([[0.0], u[1:]]))
    return np.concatenate([x[3:6], acc, qdot])


def _numpy_rk4(x, u, dt, substeps, mass, k_th, f_ext=(0.0, 0.0, 0.0)):
    h = dt / substeps
    for _ in range(substeps):
        k1 = _numpy_rhs(x, u, mass, k_th, f_ext)
        k2 = _numpy_rhs(x + 0.5 * h * k1, u, mass, k_th, f_ext)
        k3 = _numpy_rhs(x + 0.5 * h * k2, u, mass, k_th, f_ext)
        k4 = _numpy_rhs(x + h * k3, u, mass, k_th, f_ext)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_casadi_model_agrees_with_independent_numpy_model(quad):
    rng = np.random.default_rng(3)
    for _ in range(30):
        x = np.concatenate([rng.normal(size=3), rng.normal(size=3), quat_from_euler_zyx(*rng.uniform(-1, 1, 3))])
        u = np.concatenate([rng.uniform(0, 1, 1), rng.uniform(-4, 4, 3)])
        mass, k_th = rng.uniform(0.4, 1.0), rng.uniform(10, 20)
        wind = rng.normal(size=3)
        q = quad.with_params(mass=mass, k_th=k_th, f_ext=wind)
        np.testing.assert_allclose(q.derivative(x, u), _numpy_rhs(x, u, mass, k_th, wind), atol=1e-12)
        ref = _numpy_rk4(x, u, 0.02, 4, mass, k_th, wind)
        raw = np.asarray(rk4_function(4)(x, u, q.params, 0.02)).ravel()
        np.testing.assert_allclose(raw, ref, atol=1e-9)
        stepped = q.step(x, u, 0.02, 4)
        ref[6:10] /= np.linalg.norm(ref[6:10])
        np.testing.assert_allclose(stepped, ref, atol=1e-9)
        assert np.linalg.norm(stepped[6:10]) == pytest.approx(1.0, abs=1e-14)


def test_mass_and_k_th_are_runtime_parameters(quad):
    fn = rk4_function(4)
    heavy = quad.with_params(mass=quad.mass * 1.3)
    assert rk4_function(4) is fn  # nothing rebuilt
    assert heavy.hover_thrust == pytest.approx(1.3 * quad.hover_thrust)
    x = hover_state()
    # the nominal hover thrust lets the heavier vehicle sink with a = -0.3 g / 1.3
    x1 = heavy.step(x, quad.hover_input(), 1.0, 50)
    assert x1[2] - 1.0 == pytest.approx(0.5 * (-GRAVITY * 0.3 / 1.3), rel=1e-9)
    x2 = heavy.step(x, heavy.hover_input(), 1.0, 50)
    assert abs(x2[2] - 1.0) < 1e-12


# ----------------------------------------------------------------------------- references
def _course(config):
    from airvla_synth.scene.spec import load_scene

    scene = load_scene(config.scene)
    goal = np.asarray(scene.object.top) + np.array([0.0, 0.0, 1.2])
    return np.array([scene.course.start_position, scene.gate.center, scene.course.after_gate, goal])


def _segment_derivative(poly, seg, k, tau):
    c = poly.coeffs[seg]
    return sum(factorial(i) / factorial(i - k) * c[i] * tau ** (i - k) for i in range(k, c.shape[0]))


def test_reference_passes_waypoints_at_their_times_with_continuous_snap(config):
    wps = _course(config)
    yaws = np.array([0.0, 0.3, -0.2, 0.5])
    ref = plan_reference(wps, yaws, config.dynamics)
    assert ref.feasible, ref.reason
    assert len(ref.waypoint_times) == len(wps) and ref.waypoint_times[0] == 0.0
    np.testing.assert_allclose(ref.position(ref.waypoint_times), wps, atol=1e-9)
    np.testing.assert_allclose(ref.yaw(ref.waypoint_times)[:, 0], yaws, atol=1e-9)
    poly = ref.position
    for j in range(1, len(wps) - 1):  # inner knots: derivatives 0..6 agree from both sides (snap = 4)
        T = poly.knots[j] - poly.knots[j - 1]
        for k in range(7):
            left = _segment_derivative(poly, j - 1, k, T)
            right = _segment_derivative(poly, j, k, 0.0)
            np.testing.assert_allclose(left, right, atol=1e-7 * max(1.0, np.abs(right).max()))
    for k in (1, 2, 3):  # ends at rest
        np.testing.assert_allclose(poly(np.array([0.0, poly.knots[-1]]), k), 0.0, atol=1e-9)
    # the sampled states carry the same positions and velocities
    np.testing.assert_allclose(ref.t, np.arange(len(ref.t)) / config.control_hz)
    course = ref.t <= ref.waypoint_times[-1]
    np.testing.assert_allclose(ref.x[course, :3], poly(ref.t[course]), atol=1e-12)
    np.testing.assert_allclose(ref.x[course, 3:6], poly(ref.t[course], 1), atol=1e-12)
    np.testing.assert_allclose(yaw_from_quat(ref.x[course, 6:10]), ref.yaw(ref.t[course])[:, 0], atol=1e-9)


def _snap_gram(T: float, n: int = 8, r: int = 4) -> np.ndarray:
    """Q with c^T Q c = integral_0^T (d^r/dt^r sum c_i t^i)^2 dt."""
    Q = np.zeros((n, n))
    for i in range(r, n):
        for j in range(r, n):
            a = factorial(i) / factorial(i - r) * factorial(j) / factorial(j - r)
            Q[i, j] = a * T ** (i + j - 2 * r + 1) / (i + j - 2 * r + 1)
    return Q


def test_minimum_snap_is_the_constrained_optimum():
    """The square C^6 system equals the KKT solution of min integral snap^2 s.t. waypoints + C^3 only."""
    times = np.array([0.0, 1.3, 2.1, 3.9, 5.0])
    values = np.array([0.0, 1.0, 0.4, -0.5, 0.2])
    start = np.array([[0.3], [0.0], [0.0]])
    ours = piecewise_polynomial(times, values, 4, start=start)
    n, segs = 8, len(times) - 1
    Q = np.zeros((n * segs, n * segs))
    rows, rhs = [], []

    def row(seg, k, tau, sign=1.0, into=None):
        r = np.zeros(n * segs) if into is None else into
        for i in range(k, n):
            r[seg * n + i] += sign * factorial(i) / factorial(i - k) * tau ** (i - k)
        return r

    durations = np.diff(times)
    for s in range(segs):
        Q[s * n:(s + 1) * n, s * n:(s + 1) * n] = _snap_gram(durations[s])
    for k in range(4):
        rows.append(row(0, k, 0.0))
        rhs.append(values[0] if k == 0 else start[k - 1, 0])
        rows.append(row(segs - 1, k, durations[-1]))
        rhs.append(values[-1] if k == 0 else 0.0)
    for j in range(1, len(times) - 1):
        rows.append(row(j - 1, 0, durations[j - 1]))
        rhs.append(values[j])
        rows.append(row(j, 0, 0.0))
        rhs.append(values[j])
        for k in range(1, 4):
            rows.append(row(j, k, 0.0, -1.0, row(j - 1, k, durations[j - 1])))
            rhs.append(0.0)
    A = np.array(rows)
    kkt = np.block([[2 * Q, A.T], [A, np.zeros((len(A), len(A)))]])
    sol = np.linalg.solve(kkt, np.concatenate([np.zeros(n * segs), rhs]))
    c_kkt = sol[:n * segs].reshape(segs, n)
    t = np.linspace(0, times[-1], 301)
    from airvla_synth.dynamics.reference import PiecewisePolynomial

    theirs = PiecewisePolynomial(times, c_kkt[:, :, None])
    for k in range(5):
        np.testing.assert_allclose(ours(t, k), theirs(t, k), atol=1e-6 * max(1.0, np.abs(theirs(t, k)).max()))
    cost = lambda c: sum(c[s] @ _snap_gram(durations[s]) @ c[s] for s in range(segs))  # noqa: E731
    assert cost(ours.coeffs[:, :, 0]) == pytest.approx(cost(c_kkt), rel=1e-8)


def test_flat_inputs_match_finite_differences_and_fly_open_loop(config, quad):
    wps = _course(config)
    ref = plan_reference(wps, np.array([0.0, 0.4, 0.4, -0.3]), config.dynamics)
    dt = ref.dt
    q = ref.x[:, 6:10]
    qdot = (q[2:] - q[:-2]) / (2 * dt)
    omega_fd = 2 * quat_multiply(quat_conjugate(q[1:-1]), qdot)[:, 1:]
    np.testing.assert_allclose(ref.u[1:-1, 1:], omega_fd, atol=2e-3)
    acc_fd = (ref.x[2:, 3:6] - ref.x[:-2, 3:6]) / (2 * dt)
    thrust = quad.mass * np.linalg.norm(acc_fd + np.array([0, 0, GRAVITY]), axis=1) / quad.k_th
    np.testing.assert_allclose(ref.u[1:-1, 0], thrust, atol=2e-3)
    # the thrust axis of each reference attitude is the direction of a + g e3
    zb = quat_to_rotmat(q[1:-1])[:, :, 2]
    tilt_dir = (acc_fd + np.array([0, 0, GRAVITY]))
    tilt_dir /= np.linalg.norm(tilt_dir, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(zb - tilt_dir, axis=1)) < 2e-3
    # open loop: the reference inputs (zero-order hold at 50 Hz) reproduce the states over 1 s
    x = ref.x[0].copy()
    for k in range(50):
        x = quad.step(x, ref.u[k], dt, 4)
    assert np.linalg.norm(x[:3] - ref.x[50, :3]) < 5e-3


def test_reference_from_a_perturbed_state(config):
    wps = _course(config)
    x0 = np.concatenate([wps[0] + [0.2, -0.1, 0.15], [0.3, -0.2, 0.1], quat_from_euler_zyx(0.15, -0.1, 0.12)])
    ref = plan_reference(wps, np.zeros(len(wps)), config.dynamics, x0=x0)
    assert ref.feasible, ref.reason
    np.testing.assert_allclose(ref.x[0, :6], x0[:6], atol=1e-12)
    assert abs(abs(np.dot(ref.x[0, 6:10], x0[6:10])) - 1.0) < 1e-12  # tilt and yaw of x0
    np.testing.assert_allclose(ref.position(0.0, 3), 0.0, atol=1e-12)  # jerk at rest


def test_reference_ends_hovering_at_the_goal(config, quad):
    wps = _course(config)
    ref = plan_reference(wps, np.zeros(len(wps)), config.dynamics)
    hover = ref.t > ref.waypoint_times[-1]
    assert ref.t[-1] - ref.waypoint_times[-1] == pytest.approx(config.reference.hover_s, abs=1.0 / config.control_hz)
    np.testing.assert_allclose(ref.x[hover, :3], np.broadcast_to(wps[-1], (hover.sum(), 3)), atol=1e-12)
    np.testing.assert_allclose(ref.x[hover, 3:6], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref.u[hover, 0], quad.hover_thrust, rtol=1e-12)
    np.testing.assert_allclose(ref.u[hover, 1:], 0.0, atol=1e-12)


def test_infeasible_segments_are_retimed_or_reported(config):
    wps = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.5], [3.0, 1.0, 1.0]])
    fast = np.array([0.0, 0.6, 1.0])
    ref = plan_reference(wps, np.zeros(3), config.dynamics, times=fast)
    assert ref.feasible, ref.reason
    assert ref.retimes > 0 and ref.waypoint_times[-1] > fast[-1]
    np.testing.assert_allclose(ref.position(ref.waypoint_times), wps, atol=1e-9)
    veh = config.vehicle
    assert ref.u[:, 0].max() <= veh.thrust_max and ref.u[:, 0].min() >= veh.thrust_min
    assert np.all(np.abs(ref.u[:, 1:]) <= np.asarray(veh.rate_max))
    strict = config.replace(reference=config.reference.__class__(**{**config.reference.__dict__, "max_retimes": 0}))
    bad = plan_reference(wps, np.zeros(3), strict.dynamics, times=fast)
    assert not bad.feasible
    assert "infeasible" in bad.reason and ("thrust" in bad.reason or "rate" in bad.reason or "speed" in bad.reason)
    assert bad.x.shape == (len(bad.t), 10) and bad.u.shape == (len(bad.t), 4)


def test_time_allocation_respects_speed_limit(config):
    wps = _course(config)
    ref = plan_reference(wps, np.zeros(len(wps)), config.dynamics)
    speed = np.linalg.norm(ref.x[:, 3:6], axis=1)
    assert speed.max() <= config.reference.v_max / config.reference.limit_margin + 1e-9
    assert speed.max() > 0.5 * config.reference.v_max  # and is not needlessly slow


def test_bad_waypoints_raise_value_error(config):
    with pytest.raises(ValueError):
        plan_reference(np.zeros((1, 3)), np.zeros(1), config.dynamics)
    with pytest.raises(ValueError):
        plan_reference(np.zeros((3, 3)), np.zeros(2), config.dynamics)


def test_yaw_takes_the_short_way_round(config):
    wps = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    ref = plan_reference(wps, np.array([3.0, -3.0, 3.0]), config.dynamics)  # +-3 rad are 0.28 rad apart
    yaw = ref.yaw(ref.t)[:, 0]
    assert np.max(np.abs(np.diff(yaw))) < 0.05
    assert np.max(np.abs(yaw - 3.0)) < 0.4  # never swings through 0
    assert ref.feasible, ref.reason


def test_vehicle_config_errors_name_the_field():
    from airvla_synth.errors import InputError

    with pytest.raises(InputError, match=r"command line: vehicle\.k_th"):
        load_config(overrides=["vehicle.k_th=5.0"])  # cannot lift 0.65 kg
    with pytest.raises(InputError, match=r"vehicle\.thrust_min"):
        load_config(overrides=["vehicle.thrust_min=0.95"])
    with pytest.raises(InputError, match=r"mpc\.hpipm_mode"):
        load_config(overrides=["mpc.hpipm_mode=fastest"])


def test_decision_layout_slices_states_and_inputs():
    """z = (x_0, u_0, ..., x_{N-1}, u_{N-1}, x_N): each x_k and u_k where the stage order puts it."""
    from airvla_synth.dynamics.state import ATTITUDE, BODY_RATES, POSITION, THRUST, VELOCITY, DecisionLayout

    layout = DecisionLayout(3)
    assert layout.size == 3 * 14 + 10
    assert (layout.state(0), layout.input(0), layout.state(1), layout.input(2), layout.state(3)) == (
        slice(0, 10), slice(10, 14), slice(14, 24), slice(38, 42), slice(42, 52))
    xs, us = np.arange(40.0).reshape(4, 10), -np.arange(12.0).reshape(3, 4)
    z = layout.pack(xs, us)
    np.testing.assert_array_equal(z, np.concatenate([xs[0], us[0], xs[1], us[1], xs[2], us[2], xs[3]]))
    np.testing.assert_array_equal(layout.states(z), xs)
    np.testing.assert_array_equal(layout.inputs(z), us)
    x = np.arange(10)
    assert list(x[POSITION]) == [0, 1, 2] and list(x[VELOCITY]) == [3, 4, 5] and list(x[ATTITUDE]) == [6, 7, 8, 9]
    u = np.arange(4)
    assert u[THRUST] == 0 and list(u[BODY_RATES]) == [1, 2, 3]


def test_disturbance_ranges_are_checked():
    from airvla_synth.errors import InputError

    with pytest.raises(InputError, match=r"disturbances\.mass_scale"):
        load_config(overrides=["disturbances.mass_scale=[1.1, 0.9]"])
    with pytest.raises(InputError, match=r"disturbances\.delay_steps"):
        load_config(overrides=["disturbances.delay_steps=[-1, 2]"])
    with pytest.raises(InputError, match=r"disturbances\.wind_mean_n"):
        load_config(overrides=["disturbances.wind_mean_n=[0.3, 0.3]"])
