"""Minimum-snap references through timed waypoints, mapped by differential flatness to (x, u).

Position (world, m) is a piecewise polynomial of degree 7 per segment minimising the
integral of squared snap, yaw (rad) a piecewise cubic minimising squared angular
acceleration. Ends are fixed (rest at the goal; rest or a given state at the start), inner
waypoints fix only the value: the optimum of such a problem is the piecewise polynomial of
degree 2r-1 whose derivatives up to 2r-2 are continuous at the inner waypoints (r = 4 for
snap, 2 for acceleration), so it is the solution of one square linear system per axis
(`piecewise_polynomial`).

Differential flatness (z-up world, FLU body, heading from the body x axis):
    f_th = m |a + g e3| / k_th,  z_B = (a + g e3) / |a + g e3|,
    x_B ~ y_C x z_B with y_C = (-sin yaw, cos yaw, 0),  y_B = z_B x x_B,
    omega_x = -y_B . j / c,  omega_y = x_B . j / c,
    omega_z = (yaw' x_C . x_B + omega_y y_C . z_B) / |y_C x z_B|.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import factorial

import numpy as np

from airvla_synth.dynamics.config import DynamicsConfig, ReferenceConfig, VehicleConfig
from airvla_synth.dynamics.state import ATTITUDE, BODY_RATES, POSITION, THRUST, VELOCITY
from airvla_synth.geometry import GRAVITY, quat_to_rotmat, rotmat_to_quat, yaw_from_quat


# ----------------------------------------------------------------------------- piecewise polynomials
@dataclass(frozen=True)
class PiecewisePolynomial:
    """Polynomials in local time: value on segment s at t = knots[s] + tau is sum_i coeffs[s, i] tau^i."""

    knots: np.ndarray
    """Segment start times [S + 1] (s), knots[-1] = end time."""
    coeffs: np.ndarray
    """[S, n, d] coefficients of degree n - 1 for d dimensions."""

    def __call__(self, t: np.ndarray, derivative: int = 0) -> np.ndarray:
        """The ``derivative``-th time derivative at times t [T] -> [T, d]; held constant outside."""
        t = np.atleast_1d(np.asarray(t, float))
        n = self.coeffs.shape[1]
        seg = np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, len(self.knots) - 2)
        tau = np.clip(t - self.knots[seg], 0.0, self.knots[seg + 1] - self.knots[seg])
        out = np.zeros((t.size, self.coeffs.shape[2]))
        for i in range(derivative, n):
            scale = factorial(i) / factorial(i - derivative)
            out += scale * self.coeffs[seg, i] * (tau ** (i - derivative))[:, None]
        if derivative > 0:
            outside = (t < self.knots[0]) | (t > self.knots[-1])
            out[outside] = 0.0
        return out


def _derivative_row(n: int, k: int, tau: float) -> np.ndarray:
    """Row r with r . c = k-th derivative at tau of sum_i c_i tau^i (n coefficients)."""
    row = np.zeros(n)
    for i in range(k, n):
        row[i] = factorial(i) / factorial(i - k) * tau ** (i - k)
    return row


def piecewise_polynomial(times: np.ndarray, values: np.ndarray, r: int,
                         start: np.ndarray | None = None, end: np.ndarray | None = None) -> PiecewisePolynomial:
    """Minimise sum over segments of the integral of |d^r p / dt^r|^2 through ``values`` [M, d] at ``times`` [M].

    ``start`` / ``end`` [r - 1, d]: the fixed derivatives 1..r-1 at the ends (zeros = rest).
    Returns degree 2r - 1 polynomials, C^(2r-2) at inner waypoints.
    """
    times = np.asarray(times, float)
    values = np.asarray(values, float)
    if values.ndim == 1:
        values = values[:, None]
    m, d = values.shape
    if m < 2 or times.shape != (m,) or np.any(np.diff(times) <= 0):
        raise ValueError("need >= 2 waypoints with strictly increasing times")
    start = np.zeros((r - 1, d)) if start is None else np.asarray(start, float).reshape(r - 1, d)
    end = np.zeros((r - 1, d)) if end is None else np.asarray(end, float).reshape(r - 1, d)
    n = 2 * r
    segs = m - 1
    durations = np.diff(times)
    A = np.zeros((n * segs, n * segs))
    b = np.zeros((n * segs, d))
    row = 0

    def put(seg: int, k: int, tau: float, sign: float = 1.0) -> None:
        A[row, seg * n:(seg + 1) * n] += sign * _derivative_row(n, k, tau)

    for k in range(r):  # start value and derivatives
        put(0, k, 0.0)
        b[row] = values[0] if k == 0 else start[k - 1]
        row += 1
    for k in range(r):  # end
        put(segs - 1, k, durations[-1])
        b[row] = values[-1] if k == 0 else end[k - 1]
        row += 1
    for j in range(1, m - 1):  # inner waypoint j joins segment j-1 and j
        put(j - 1, 0, durations[j - 1])
        b[row] = values[j]
        row += 1
        put(j, 0, 0.0)
        b[row] = values[j]
        row += 1
        for k in range(1, n - 1):
            put(j - 1, k, durations[j - 1])
            put(j, k, 0.0, -1.0)
            row += 1
    coeffs = np.linalg.solve(A, b).reshape(segs, n, d)
    return PiecewisePolynomial(knots=times.copy(), coeffs=coeffs)


# ----------------------------------------------------------------------------- flatness
def flat_to_state(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, jerk: np.ndarray, yaw: np.ndarray,
                  yaw_rate: np.ndarray, mass: float, k_th: float) -> tuple[np.ndarray, np.ndarray]:
    """Flat outputs [T, 3] / [T] -> states x [T, 10] (sign-continuous quaternions) and inputs u [T, 4]."""
    a_t = acc + np.array([0.0, 0.0, GRAVITY])
    c = np.linalg.norm(a_t, axis=1)
    zb = a_t / c[:, None]
    xc = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    yc = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=1)
    xb_raw = np.cross(yc, zb)
    nx = np.linalg.norm(xb_raw, axis=1)
    xb = xb_raw / nx[:, None]
    yb = np.cross(zb, xb)
    wx = -np.sum(yb * jerk, axis=1) / c
    wy = np.sum(xb * jerk, axis=1) / c
    wz = (yaw_rate * np.sum(xc * xb, axis=1) + wy * np.sum(yc * zb, axis=1)) / nx
    R = np.stack([xb, yb, zb], axis=2)
    q = rotmat_to_quat(R)
    for i in range(1, len(q)):  # keep the sign continuous along the trajectory
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    x = np.concatenate([pos, vel, q], axis=1)
    u = np.stack([mass * c / k_th, wx, wy, wz], axis=1)
    return x, u


# ----------------------------------------------------------------------------- the reference
@dataclass(frozen=True)
class Reference:
    """A state and input reference sampled at ``control_hz``.

    x [T, 10] = (p, v, q_WB) world; u [T, 4] = (f_th, omega_B) the flat inputs; t [T] s from 0.
    The course ends at ``waypoint_times[-1]``; after it the reference hovers at the goal.
    ``feasible`` is False (with ``reason``) when thrust or rate limits stay violated; the speed limit is
    soft (segments are stretched while that slows them down; a remaining excess is noted in ``reason``).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    waypoint_times: np.ndarray
    feasible: bool
    reason: str
    position: PiecewisePolynomial | None = field(default=None, repr=False)
    """The min-snap position polynomial (world m, t in s)."""
    yaw: PiecewisePolynomial | None = field(default=None, repr=False)
    """The min-acceleration yaw polynomial (rad, unwrapped)."""
    retimes: int = 0
    """How many re-timing rounds were needed."""

    @property
    def dt(self) -> float:
        """Sample spacing (s), 1 / control_hz."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    def window(self, t0: float, steps: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference states [steps + 1, 10] and inputs [steps, 4] at t0 + k dt (linear interpolation,
        quaternions normalised; held at the last sample past the end)."""
        tk = t0 + dt * np.arange(steps + 1)
        s = np.clip(tk / self.dt, 0.0, len(self.t) - 1)
        i0 = np.minimum(np.floor(s).astype(int), len(self.t) - 2)
        a = (s - i0)[:, None]
        xs = (1 - a) * self.x[i0] + a * self.x[i0 + 1]
        xs[:, ATTITUDE] /= np.linalg.norm(xs[:, ATTITUDE], axis=1, keepdims=True)
        us = (1 - a) * self.u[i0] + a * self.u[i0 + 1]
        return xs, us[:steps]


@dataclass
class ReferenceClock:
    """Where along a `Reference` a vehicle is: the reference time the tracking MPC (and the evaluation's
    oracle) tracks from, resynchronised to the vehicle.

    A running clock tau advances with the time t. The reference sample nearest the vehicle within
    +-``search_s`` of the clock says where it is along the course; when that sample is closer to it than
    the clock's by more than ``tolerance_m``, the clock moves to it, forward at once (a vehicle ahead),
    backward no faster than the clock slowed to ``min_rate`` x real time (a vehicle behind: a perturbed
    start, a gust). So the vehicle is not made to chase the clock, small tracking errors leave the clock
    alone, and a persistent offset (an unknown payload, a steady wind) cannot stall it. Seconds, metres.
    """

    search_s: float
    min_rate: float
    tolerance_m: float
    tau: float | None = None
    """The reference time of the last call (None before the first)."""
    t_last: float | None = None
    """The time of the last call."""

    @classmethod
    def from_config(cls, mpc) -> ReferenceClock:
        """The clock of an `MPCConfig` (``resync_search_s``, ``resync_min_rate``, ``resync_tolerance_m``)."""
        return cls(float(mpc.resync_search_s), float(mpc.resync_min_rate), float(mpc.resync_tolerance_m))

    def reset(self) -> None:
        """Forget the clock (a new flight starts at reference time min(t, end) on the next call)."""
        self.tau = self.t_last = None

    def __call__(self, position: np.ndarray, reference: Reference, t: float) -> float:
        """The reference time (s) for a vehicle at ``position`` [3] (world m) at time t (s)."""
        dt_ref = reference.dt
        last = len(reference.t) - 1
        end = float(reference.t[last])
        if self.tau is None:
            guess = lower = float(np.clip(t, 0.0, end))
        else:
            elapsed = max(t - self.t_last, 0.0)
            guess = min(self.tau + elapsed, end)
            lower = min(self.tau + self.min_rate * elapsed, end)
        span = self.search_s
        i_lo = int(np.clip(np.floor((guess - span) / dt_ref + 1e-9), 0, last))
        i_hi = int(np.clip(np.floor((guess + span) / dt_ref + 1e-9), i_lo, last))
        d = np.linalg.norm(reference.x[i_lo:i_hi + 1, POSITION] - position, axis=1)
        i_near = i_lo + int(np.argmin(d))
        i_clock = int(np.clip(round(guess / dt_ref), i_lo, i_hi))
        if d[i_clock - i_lo] - d[i_near - i_lo] > self.tolerance_m:
            tau = float(np.clip(reference.t[i_near], lower, end))
        else:
            tau = guess
        self.tau, self.t_last = tau, t
        return tau


def allocate_times(points: np.ndarray, v_max: float, a_max: float, min_segment_s: float) -> np.ndarray:
    """Segment durations [M - 1] (s) from a rest-to-rest trapezoidal speed profile per segment."""
    d = np.linalg.norm(np.diff(points, axis=0), axis=1)
    d_switch = v_max ** 2 / a_max
    t = np.where(d >= d_switch, d / v_max + v_max / a_max, 2.0 * np.sqrt(d / a_max))
    return np.maximum(t, min_segment_s)


def _start_derivatives(x0: np.ndarray | None) -> tuple[np.ndarray, float | None]:
    """Fixed start derivatives (v, a, j) [3, 3] of the min-snap problem and the start yaw (or None)."""
    start = np.zeros((3, 3))
    if x0 is None:
        return start, None
    x0 = np.asarray(x0, float)
    start[0] = x0[VELOCITY]
    zb = quat_to_rotmat(x0[ATTITUDE])[:, 2]
    # thrust that holds altitude at the given tilt: the horizontal acceleration the attitude implies
    start[1] = GRAVITY * zb / max(zb[2], 0.2) - np.array([0.0, 0.0, GRAVITY])
    return start, float(yaw_from_quat(x0[ATTITUDE]))


def _sample(times: np.ndarray, points: np.ndarray, yaws: np.ndarray, start: np.ndarray, hover_s: float,
            control_hz: int, mass: float, k_th: float):
    pos_poly = piecewise_polynomial(times, points, 4, start=start)
    yaw_poly = piecewise_polynomial(times, yaws, 2)
    t_end = times[-1]
    count = int(np.floor((t_end + hover_s) * control_hz + 1e-9)) + 1
    t = np.arange(count) / control_hz
    course = t <= t_end
    pos = np.where(course[:, None], pos_poly(t), points[-1])
    vel, acc, jerk = (np.where(course[:, None], pos_poly(t, k), 0.0) for k in (1, 2, 3))
    yaw = np.where(course, yaw_poly(t)[:, 0], yaws[-1])
    yaw_rate = np.where(course, yaw_poly(t, 1)[:, 0], 0.0)
    x, u = flat_to_state(pos, vel, acc, jerk, yaw, yaw_rate, mass, k_th)
    return t, x, u, pos_poly, yaw_poly


def _violations(t: np.ndarray, x: np.ndarray, u: np.ndarray, times: np.ndarray, veh: VehicleConfig,
                ref: ReferenceConfig):
    """Limit checks on the course samples (with the margin).

    Returns (segments breaking thrust / rate limits, segments over the speed limit, peak speed per
    segment [S], description of the first hard violation, description of the first speed violation).
    """
    m = ref.limit_margin
    span = veh.thrust_max - veh.thrust_min
    lo, hi = veh.thrust_min + (1 - m) * span, veh.thrust_max - (1 - m) * span
    rate = m * np.asarray(veh.rate_max)
    speed = np.linalg.norm(x[:, VELOCITY], axis=1)
    course = t <= times[-1]
    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    bad_thrust = (u[:, THRUST] < lo) | (u[:, THRUST] > hi)
    bad_rate = np.any(np.abs(u[:, BODY_RATES]) > rate, axis=1)
    bad_hard = (bad_thrust | bad_rate) & course
    bad_speed = (speed > ref.v_max / m) & course
    peaks = np.array([speed[course & (seg == s)].max(initial=0.0) for s in range(len(times) - 1)])
    hard_text = speed_text = ""
    if np.any(bad_hard):
        k = int(np.flatnonzero(bad_hard)[0])
        what = (f"thrust {u[k, THRUST]:.3f} outside [{lo:.3f}, {hi:.3f}]" if bad_thrust[k] else
                f"body rate {np.abs(u[k, BODY_RATES]).max():.2f} rad/s beyond {m:.0%} of rate_max")
        hard_text = f"{what} at t = {t[k]:.2f} s"
    if np.any(bad_speed):
        k = int(np.flatnonzero(bad_speed)[0])
        speed_text = f"speed {speed[k]:.2f} m/s above v_max / limit_margin = {ref.v_max / m:.2f} at t = {t[k]:.2f} s"
    return (set(int(s) for s in seg[bad_hard]), set(int(s) for s in seg[bad_speed]), peaks, hard_text, speed_text)


def plan_reference(waypoints: np.ndarray, yaws: np.ndarray, dynamics: DynamicsConfig, x0: np.ndarray | None = None,
                   times: np.ndarray | None = None) -> Reference:
    """A feasible-if-possible reference through ``waypoints`` [M, 3] (world m) with headings ``yaws`` [M] (rad).

    The first waypoint is the start: at rest, or, when ``x0`` [10] is given, at x0's position with its
    velocity, the acceleration its tilt implies at altitude-holding thrust, and its yaw (``yaws[0]`` and
    ``waypoints[0]`` are then replaced). The last waypoint is the goal, reached at rest and held for
    ``reference.hover_s``. ``times`` [M] (from 0) replaces the time allocation as the initial timing;
    segments that break the limits are stretched either way. Never raises on infeasibility: the result
    carries ``feasible`` and ``reason``.
    """
    points = np.array(waypoints, float, copy=True)
    yaw_in = np.array(yaws, float, copy=True).ravel()
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2 or yaw_in.shape != (len(points),):
        raise ValueError(f"waypoints must be [M >= 2, 3] with yaws [M]; got {points.shape} and {yaw_in.shape}")
    start, yaw0 = _start_derivatives(x0)
    if x0 is not None:
        points[0] = np.asarray(x0, float)[POSITION]
        yaw_in[0] = yaw0
    yaw_unwrapped = np.unwrap(yaw_in)
    ref_cfg, veh = dynamics.reference, dynamics.vehicle
    if times is None:
        durations = allocate_times(points, ref_cfg.v_max, ref_cfg.a_max, ref_cfg.min_segment_s)
        # headings also need time: half the yaw-rate limit on average
        durations = np.maximum(durations, np.abs(np.diff(yaw_unwrapped)) / (0.5 * veh.rate_max[2]))
    else:
        times = np.asarray(times, float)
        if times.shape != (len(points),) or np.any(np.diff(times) <= 0):
            raise ValueError("times must be [M] strictly increasing")
        durations = np.diff(times)
    last_peaks = np.full(len(durations), np.inf)
    for attempt in range(ref_cfg.max_retimes + 1):
        knots = np.concatenate([[0.0], np.cumsum(durations)])
        t, x, u, pos_poly, yaw_poly = _sample(knots, points, yaw_unwrapped, start, ref_cfg.hover_s,
                                              dynamics.control_hz, veh.mass, veh.k_th)
        hard, fast, peaks, hard_text, speed_text = _violations(t, x, u, knots, veh, ref_cfg)
        # speed is a soft limit: stretch a fast segment only while stretching still slows it down
        # (a fast start state, for one, cannot be slowed by time)
        fast = {s for s in fast if peaks[s] < 0.99 * last_peaks[s]}
        if not hard and not fast:
            return Reference(t, x, u, knots, True, speed_text, pos_poly, yaw_poly, attempt)
        if attempt < ref_cfg.max_retimes:
            last_peaks = np.where([s in fast for s in range(len(durations))], peaks, 0.0)
            for s in hard | fast:
                durations[s] *= ref_cfg.retime_factor
    if not hard:
        return Reference(t, x, u, knots, True, speed_text, pos_poly, yaw_poly, ref_cfg.max_retimes)
    return Reference(t, x, u, knots, False, f"infeasible after {ref_cfg.max_retimes} re-timings: {hard_text}",
                     pos_poly, yaw_poly, ref_cfg.max_retimes)
