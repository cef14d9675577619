"""Closed loop: the tracking MPC at ``control_hz`` flying the RK4 quadrotor, and trajectory files.

Timing (exact, no rounding): t[k] = k / control_hz; x[k] is the state at t[k]; u[k] is the input
held on [t[k], t[k+1]) and integrated in ``simulation.substeps`` RK4 steps. The rollout lasts as
long as the reference. Disturbances (off by default, all recorded in ``metrics``): Gaussian
actuation noise on the applied input, a constant wind force plus Gaussian gusts (world N, held per
control step), a command delay of whole control steps. A QP failure or a state that leaves the
reference by ``simulation.divergence_m`` (or tilts past ``divergence_tilt_deg``) ends the rollout
with status "solver_failure" / "diverged" and the reason; nothing raises.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import atomic_save_npz, atomic_write_json, to_jsonable
from airvla_synth.dynamics.mpc import TrackingMPC
from airvla_synth.dynamics.quadrotor import Quadrotor
from airvla_synth.dynamics.reference import Reference
from airvla_synth.geometry import quat_angle_between, quat_to_rotmat


@dataclass
class Rollout:
    """A flown trajectory. t [T] s; x [T, 10] states at t; u [T - 1, 4] applied inputs (u[k] on
    [t_k, t_k+1)); reference_x [T, 10] / reference_u [T, 4] the reference at the resynchronised
    reference time ``reference_t`` [T]; status "ok" | "solver_failure" | "diverged"."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    reference_x: np.ndarray
    reference_u: np.ndarray
    reference_t: np.ndarray
    status: str
    reason: str
    metrics: dict
    vehicle: dict
    """Vehicle parameters used by the plant (mass, k_th, limits)."""
    reference: Reference | None = field(default=None, repr=False)
    u_command: np.ndarray | None = None
    """[T - 1, 4] MPC outputs before delay and noise."""
    wind: np.ndarray | None = None
    """[T - 1, 3] wind force applied on each control interval (N, world)."""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


_MPC_CACHE: dict = {}


def mpc_for(config) -> TrackingMPC:
    """A `TrackingMPC` for ``config`` shared across rollouts (keyed by the vehicle limits and mpc section)."""
    key = (repr(config.vehicle), repr(config.mpc))
    mpc = _MPC_CACHE.get(key)
    if mpc is None:
        mpc = _MPC_CACHE[key] = TrackingMPC.from_config(config)
    return mpc


def tracking_metrics(x: np.ndarray, ref_x: np.ndarray, clock_x: np.ndarray, u: np.ndarray, quad: Quadrotor) -> dict:
    """Position RMSE (vs the resynchronised and the clock reference), final errors, input bound checks."""
    err = np.linalg.norm(x[:, :3] - ref_x[:, :3], axis=1)
    err_clock = np.linalg.norm(x[:, :3] - clock_x[:, :3], axis=1)
    tol = 1e-9
    inside = bool(np.all(u >= quad.u_min - tol) and np.all(u <= quad.u_max + tol)) if len(u) else True
    return {
        "position_rmse": float(np.sqrt(np.mean(err ** 2))),
        "position_rmse_clock": float(np.sqrt(np.mean(err_clock ** 2))),
        "position_error_max": float(err.max()),
        "final_position_error": float(err_clock[-1]),
        "final_speed": float(np.linalg.norm(x[-1, 3:6])),
        "final_attitude_error_deg": float(np.degrees(quat_angle_between(x[-1, 6:10], clock_x[-1, 6:10]))),
        "inputs_within_bounds": inside,
        "thrust_range": [float(u[:, 0].min()), float(u[:, 0].max())] if len(u) else [],
        "rate_max_abs": np.abs(u[:, 1:]).max(axis=0).tolist() if len(u) else [],
    }


def fly(x0: np.ndarray, reference: Reference, config, quadrotor: Quadrotor | None = None,
        mpc: TrackingMPC | None = None, rng: np.random.Generator | None = None) -> Rollout:
    """Fly ``reference`` from state x0 [10] with the MPC at ``config.control_hz``; never raises on failure.

    ``quadrotor`` is the plant (default: the config's vehicle; pass ``Quadrotor(...).with_params(mass=..)``
    for a payload draw); the MPC predicts with the plant's mass and k_th (or the nominal ones when
    ``simulation.mpc_knows_params`` is false). ``rng`` drives the noise and
    gusts (required only when they are on).
    """
    sim = config.simulation
    quad = quadrotor or Quadrotor(config.vehicle)
    mpc = mpc or mpc_for(config)
    mpc.reset()
    if sim.mpc_knows_params:
        mpc.set_params(mass=quad.mass, k_th=quad.k_th, f_ext=np.zeros(3))
    else:
        mpc.set_params(mass=config.vehicle.mass, k_th=config.vehicle.k_th, f_ext=np.zeros(3))
    observer = sim.disturbance_observer_gain
    f_hat = np.zeros(3)
    noise = np.asarray(sim.actuation_noise, float)
    wind0 = np.asarray(sim.wind_force, float)
    disturbed = bool(np.any(noise > 0) or sim.wind_gust_std > 0)
    if disturbed and rng is None:
        raise ValueError("actuation noise / wind gusts are on: pass rng (a numpy Generator)")
    dt = 1.0 / config.control_hz
    if len(reference.t) < 2 or abs(reference.dt - dt) > 1e-9:
        raise ValueError(f"the reference is sampled every {reference.dt} s; control_hz {config.control_hz} "
                         f"needs {dt} s (plan it with the same config)")
    steps = len(reference.t)
    x = np.zeros((steps, 10))
    u = np.zeros((max(steps - 1, 0), 4))
    u_cmd = np.zeros_like(u)
    wind = np.zeros((max(steps - 1, 0), 3))
    ref_t = np.zeros(steps)
    x[0] = np.asarray(x0, float)
    x[0, 6:10] /= np.linalg.norm(x[0, 6:10])
    pending: deque = deque([quad.hover_input()] * sim.delay_steps)
    status, reason = "ok", ""
    last = steps - 1
    solve_s = []
    cos_tilt = np.cos(np.radians(sim.divergence_tilt_deg))
    for k in range(steps - 1):
        t = k / config.control_hz
        tic = time.perf_counter()
        cmd, tau = mpc.track(x[k], reference, t)
        solve_s.append(time.perf_counter() - tic)
        ref_t[k] = tau
        if mpc.last_status != "ok":
            status, reason, last = "solver_failure", f"QP failed at t = {t:.2f} s: {mpc.last_status}", k
            break
        u_cmd[k] = cmd
        pending.append(cmd)
        intended = pending.popleft()  # what the controller's model believes is applied (noise unknown to it)
        applied = intended + noise * rng.standard_normal(4) if np.any(noise > 0) else intended
        u[k] = np.clip(applied, quad.u_min, quad.u_max)
        wind[k] = wind0 + (sim.wind_gust_std * rng.standard_normal(3) if sim.wind_gust_std > 0 else 0.0)
        plant = quad if not np.any(wind[k]) else quad.with_params(f_ext=wind[k])
        x[k + 1] = plant.step(x[k], u[k], dt, sim.substeps)
        if observer > 0:  # the force that explains the velocity the MPC's model did not predict
            predicted = mpc.quadrotor.step(x[k], intended, dt, sim.substeps)
            f_hat = f_hat + observer * (mpc.quadrotor.mass * (x[k + 1, 3:6] - predicted[3:6]) / dt)
            mpc.set_params(f_ext=f_hat)
        i_ref = min(int(round(tau / reference.dt)), len(reference.t) - 1)
        off = np.linalg.norm(x[k + 1, :3] - reference.x[i_ref, :3])
        tilt_cos = quat_to_rotmat(x[k + 1, 6:10])[2, 2]
        if not np.all(np.isfinite(x[k + 1])) or off > sim.divergence_m or tilt_cos < cos_tilt:
            what = ("non-finite state" if not np.all(np.isfinite(x[k + 1])) else
                    f"{off:.2f} m from the reference" if off > sim.divergence_m else
                    f"tilt {np.degrees(np.arccos(np.clip(tilt_cos, -1, 1))):.0f} deg")
            status, reason, last = "diverged", f"{what} at t = {t + dt:.2f} s", k + 1
            break
    if status == "ok":
        ref_t[last] = mpc.resync(x[last], reference, last * dt)
    elif status == "diverged":
        ref_t[last] = min(ref_t[last - 1] + dt, reference.t[-1])
    n = last + 1
    t_arr = np.arange(n) / config.control_hz
    idx = np.clip(np.round(ref_t[:n] / reference.dt).astype(int), 0, len(reference.t) - 1)
    clock_idx = np.clip(np.arange(n), 0, len(reference.t) - 1)
    metrics = tracking_metrics(x[:n], reference.x[idx], reference.x[clock_idx], u[:last], quad)
    metrics.update({
        "solve_ms_median": float(np.median(solve_s) * 1e3) if solve_s else 0.0,
        "solve_ms_max": float(np.max(solve_s) * 1e3) if solve_s else 0.0,
        "qp_fallbacks": int(getattr(mpc, "fallbacks", 0)),
        "reference_feasible": bool(reference.feasible),
        "duration_s": float(t_arr[-1]),
        "disturbances": {"actuation_noise": noise.tolist(), "wind_force": wind0.tolist(),
                         "wind_gust_std": sim.wind_gust_std, "delay_steps": sim.delay_steps,
                         "mpc_mass": mpc.quadrotor.mass, "mpc_k_th": mpc.quadrotor.k_th,
                         "observer_gain": observer, "force_estimate": f_hat.tolist()},
    })
    return Rollout(t=t_arr, x=x[:n], u=u[:last], reference_x=reference.x[idx], reference_u=reference.u[idx],
                   reference_t=ref_t[:n], status=status, reason=reason, metrics=metrics, vehicle=quad.limits(),
                   reference=reference, u_command=u_cmd[:last], wind=wind[:last])


def write_trajectory(stem: str | Path, rollout: Rollout, meta: dict) -> None:
    """Write ``<stem>.npz`` (t, x, u, reference, reference_u, reference_t, u_command, wind + meta["arrays"])
    and ``<stem>.json`` (meta + vehicle + status, reason, metrics), each atomically.

    ``meta["status"]`` / ``meta["reason"]`` (an acceptance verdict) win over the rollout's, which stay
    under ``rollout_status`` / ``rollout_reason``; ``meta["metrics"]`` is merged into the rollout metrics.
    """
    stem = Path(stem)
    meta = dict(meta)
    extra = meta.pop("arrays", None) or {}
    arrays = {"t": rollout.t, "x": rollout.x, "u": rollout.u, "reference": rollout.reference_x,
              "reference_u": rollout.reference_u, "reference_t": rollout.reference_t}
    if rollout.u_command is not None:
        arrays["u_command"] = rollout.u_command
    if rollout.wind is not None:
        arrays["wind"] = rollout.wind
    for name, value in extra.items():
        if name in arrays:
            raise ValueError(f"meta arrays may not replace {name!r}")
        arrays[name] = np.asarray(value)
    doc = dict(meta)
    doc["vehicle"] = rollout.vehicle
    doc["rollout_status"] = rollout.status
    doc["rollout_reason"] = rollout.reason
    doc.setdefault("status", rollout.status)
    doc.setdefault("reason", rollout.reason)
    doc["metrics"] = {**rollout.metrics, **(meta.get("metrics") or {})}
    atomic_save_npz(stem.with_name(stem.name + ".npz"), **arrays)
    atomic_write_json(stem.with_name(stem.name + ".json"), to_jsonable(doc))
