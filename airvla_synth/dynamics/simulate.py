"""Closed loop: the tracking MPC at ``control_hz`` flying the RK4 quadrotor, and trajectory files.

Timing (exact, no rounding): t[k] = k / control_hz; x[k] is the state at t[k]; u[k] is the input
that acted on [t[k], t[k+1]) and integrated in ``simulation.substeps`` RK4 steps with the world
force f_ext[k]. The rollout lasts as long as the reference. What disturbs the plant is one
`Disturbances` value (nominal by default; `Disturbances.draw` draws one per rollout): plant mass and
k_th scales, a mean wind force plus Ornstein-Uhlenbeck gusts (world N, held per control step),
Gaussian actuation noise on the applied input, a command delay of whole control steps. The logged
u and f_ext are what acted, so x[k + 1] = step(x[k], u[k]) with the logged mass, k_th and f_ext[k].
A QP failure or a state that leaves the reference by ``simulation.divergence_m`` (or tilts past
``divergence_tilt_deg``) ends the rollout with `ExitStatus` "solver_failure" / "diverged" and the
reason; nothing raises. The exits are small pure checks (`solver_failed`, `non_finite_state`,
`too_far_from_reference`, `too_tilted`) ORed in order.
"""

from __future__ import annotations

import enum
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import atomic_save_npz, atomic_write_json, to_jsonable
from airvla_synth.dynamics.closed_loop import ClosedLoopPlant
from airvla_synth.dynamics.config import DynamicsConfig, MPCConfig, VehicleConfig
from airvla_synth.dynamics.disturbances import Disturbances
from airvla_synth.dynamics.mpc import TrackingMPC
from airvla_synth.dynamics.quadrotor import Quadrotor
from airvla_synth.dynamics.reference import Reference
from airvla_synth.dynamics.state import ATTITUDE, BODY_RATES, NU, NX, POSITION, THRUST, VELOCITY
from airvla_synth.geometry import quat_angle_between, quat_to_rotmat


class ExitStatus(enum.StrEnum):
    """How a rollout ended (the value is what trajectory files record)."""

    OK = "ok"
    """Flew the whole reference."""
    SOLVER_FAILURE = "solver_failure"
    """The MPC's QP failed (or its input was not finite)."""
    DIVERGED = "diverged"
    """The state left the reference (non-finite, too far, too tilted)."""


@dataclass(frozen=True)
class Exit:
    """An exit check's verdict: the status and a reason naming what and when."""

    status: ExitStatus
    reason: str


# ----------------------------------------------------------------------------- exit checks
# Each check is pure: it looks at one instant and returns an `Exit` or None; `fly` ORs them.
def solver_failed(mpc_status: str, t: float) -> Exit | None:
    """The MPC's solve at time t (s) did not succeed (``mpc_status`` is its `last_status`)."""
    if mpc_status == "ok":
        return None
    return Exit(ExitStatus.SOLVER_FAILURE, f"QP failed at t = {t:.2f} s: {mpc_status}")


def non_finite_state(x: np.ndarray, t: float) -> Exit | None:
    """Some entry of the state x [10] at time t (s) is NaN or infinite."""
    if np.all(np.isfinite(x)):
        return None
    return Exit(ExitStatus.DIVERGED, f"non-finite state at t = {t:.2f} s")


def too_far_from_reference(x: np.ndarray, p_ref: np.ndarray, limit_m: float, t: float) -> Exit | None:
    """The position of x [10] is more than ``limit_m`` (m) from the reference position p_ref [3] at time t (s)."""
    off = np.linalg.norm(x[POSITION] - p_ref)
    if not off > limit_m:
        return None
    return Exit(ExitStatus.DIVERGED, f"{off:.2f} m from the reference at t = {t:.2f} s")


def too_tilted(x: np.ndarray, limit_deg: float, t: float) -> Exit | None:
    """The body z axis of x [10] is tilted from the world z axis by more than ``limit_deg`` at time t (s)."""
    tilt_cos = quat_to_rotmat(x[ATTITUDE])[2, 2]
    if not tilt_cos < np.cos(np.radians(limit_deg)):
        return None
    return Exit(ExitStatus.DIVERGED, f"tilt {np.degrees(np.arccos(np.clip(tilt_cos, -1, 1))):.0f} deg at t = {t:.2f} s")


def diverged(x: np.ndarray, p_ref: np.ndarray, sim, t: float) -> Exit | None:
    """The state checks of one instant, in order: non-finite, too far (``sim.divergence_m``), too tilted
    (``sim.divergence_tilt_deg``); ``sim`` a `SimulationConfig`."""
    return (non_finite_state(x, t) or too_far_from_reference(x, p_ref, sim.divergence_m, t)
            or too_tilted(x, sim.divergence_tilt_deg, t))


# ----------------------------------------------------------------------------- rollouts
@dataclass
class Rollout:
    """A flown trajectory. t [T] s; x [T, 10] states at t; u [T - 1, 4] the inputs that acted (u[k] on
    [t_k, t_k+1), after delay, noise and the bounds); f_ext [T - 1, 3] the world force that acted over
    each step (N: wind + gusts; zeros when off); x_ref [T, 10] / u_ref [T, 4] the reference the MPC
    tracked at each control instant (the reference at the resynchronised time ``t_ref`` [T], s); how it
    ended: ``status`` and ``reason`` ("" when ok)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    f_ext: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    t_ref: np.ndarray
    status: ExitStatus
    reason: str
    metrics: dict
    vehicle: dict
    """The plant's parameters (the mass and k_th that acted, limits)."""
    u_command: np.ndarray
    """[T - 1, 4] MPC outputs before delay and noise."""
    disturbances: Disturbances = field(default_factory=Disturbances)
    """What was drawn for this rollout."""
    setpoint: np.ndarray | None = None
    """[T, 4] a frame-command flight's (`dynamics.executor.fly_frames`) executed command at each control instant
    (x, y, z world m, yaw rad in [-pi, pi); held over its frame, the last instant its own pose); None for `fly`."""
    command_clipped: np.ndarray | None = None
    """[T] bool: the command limits changed that command (a frame-command flight's)."""


_MPC_CACHE: dict = {}


def mpc_for(vehicle: VehicleConfig, mpc_config: MPCConfig) -> TrackingMPC:
    """A `TrackingMPC` for ``vehicle`` and the ``mpc`` section shared across rollouts (keyed by both)."""
    key = (repr(vehicle), repr(mpc_config))
    mpc = _MPC_CACHE.get(key)
    if mpc is None:
        mpc = _MPC_CACHE[key] = TrackingMPC.from_config(vehicle, mpc_config)
    return mpc


def tracking_metrics(x: np.ndarray, ref_x: np.ndarray, clock_x: np.ndarray, u: np.ndarray, quad: Quadrotor) -> dict:
    """Position RMSE (vs the resynchronised and the clock reference), final errors, input bound checks."""
    err = np.linalg.norm(x[:, POSITION] - ref_x[:, POSITION], axis=1)
    err_clock = np.linalg.norm(x[:, POSITION] - clock_x[:, POSITION], axis=1)
    tol = 1e-9
    inside = bool(np.all(u >= quad.u_min - tol) and np.all(u <= quad.u_max + tol)) if len(u) else True
    return {
        "position_rmse": float(np.sqrt(np.mean(err ** 2))),
        "position_rmse_clock": float(np.sqrt(np.mean(err_clock ** 2))),
        "position_error_max": float(err.max()),
        "final_position_error": float(err_clock[-1]),
        "final_speed": float(np.linalg.norm(x[-1, VELOCITY])),
        "final_attitude_error_deg": float(np.degrees(quat_angle_between(x[-1, ATTITUDE], clock_x[-1, ATTITUDE]))),
        "inputs_within_bounds": inside,
        "thrust_range": [float(u[:, THRUST].min()), float(u[:, THRUST].max())] if len(u) else [],
        "rate_max_abs": np.abs(u[:, BODY_RATES]).max(axis=0).tolist() if len(u) else [],
    }


def fly(x0: np.ndarray, reference: Reference, dynamics: DynamicsConfig, quadrotor: Quadrotor | None = None,
        mpc: TrackingMPC | None = None, rng: np.random.Generator | None = None, *,
        disturbances: Disturbances | None = None) -> Rollout:
    """Fly ``reference`` from state x0 [10] with the MPC at ``dynamics.control_hz``; never raises on failure.

    ``dynamics``: its ``simulation``, ``vehicle``, ``control_hz`` and ``mpc`` are read.
    ``quadrotor``: the nominal plant (default: ``dynamics.vehicle``); ``disturbances`` (default: none)
    scales its mass and k_th and adds wind, gusts, actuation noise and delay. The MPC predicts with the
    nominal ``dynamics.vehicle`` (or, with ``simulation.mpc_knows_params``, the plant's mass and k_th) and,
    with ``simulation.disturbance_observer_gain`` > 0, learns an external force. ``rng`` drives the
    gusts and noise (required only when they are on; `ClosedLoopPlant` draws them from two child streams).
    With a delay of d steps the first d steps act with the plant's hover input.
    Each step: the MPC solves (a failure ends the rollout, `solver_failed`), the plant integrates, the
    state checks (`diverged`) may end it.
    """
    sim = dynamics.simulation
    dt = 1.0 / dynamics.control_hz
    if len(reference.t) < 2 or abs(reference.dt - dt) > 1e-9:
        raise ValueError(f"the reference is sampled every {reference.dt} s; control_hz {dynamics.control_hz} "
                         f"needs {dt} s (plan it with the same config)")
    mpc = mpc or mpc_for(dynamics.vehicle, dynamics.mpc)
    mpc.reset()
    steps = len(reference.t)
    plant = ClosedLoopPlant(dynamics, mpc, steps - 1, disturbances, rng, quadrotor)
    quad, dist = plant.quadrotor, plant.disturbances
    x = np.zeros((steps, NX))
    u = np.zeros((steps - 1, NU))
    u_cmd = np.zeros_like(u)
    ref_t = np.zeros(steps)
    x[0] = np.asarray(x0, float)
    x[0, ATTITUDE] /= np.linalg.norm(x[0, ATTITUDE])
    ended = Exit(ExitStatus.OK, "")
    last = steps - 1
    solve_s = []
    for k in range(steps - 1):
        t = k / dynamics.control_hz
        tic = time.perf_counter()
        cmd, tau = mpc.track(x[k], reference, t)
        solve_s.append(time.perf_counter() - tic)
        ref_t[k] = tau
        failure = solver_failed(mpc.last_status, t)
        if failure:
            ended, last = failure, k
            break
        u_cmd[k] = cmd
        acted = plant.apply(x[k], cmd)
        x[k + 1], u[k] = acted.x, acted.u
        i_ref = min(int(round(tau / reference.dt)), len(reference.t) - 1)
        divergence = diverged(x[k + 1], reference.x[i_ref, POSITION], sim, t + dt)
        if divergence:
            ended, last = divergence, k + 1
            break
    f_ext = plant.f_ext
    observer, f_hat = sim.disturbance_observer_gain, plant.force_estimate
    if ended.status == ExitStatus.OK:
        ref_t[last] = mpc.resync(x[last], reference, last * dt)
    elif ended.status == ExitStatus.DIVERGED:
        ref_t[last] = min(ref_t[last - 1] + dt, reference.t[-1])
    n = last + 1
    t_arr = np.arange(n) / dynamics.control_hz
    idx = np.clip(np.round(ref_t[:n] / reference.dt).astype(int), 0, len(reference.t) - 1)
    clock_idx = np.clip(np.arange(n), 0, len(reference.t) - 1)
    metrics = tracking_metrics(x[:n], reference.x[idx], reference.x[clock_idx], u[:last], quad)
    metrics.update({
        "solve_ms_median": float(np.median(solve_s) * 1e3) if solve_s else 0.0,
        "solve_ms_max": float(np.max(solve_s) * 1e3) if solve_s else 0.0,
        "qp_fallbacks": int(mpc.fallbacks),
        "reference_feasible": bool(reference.feasible),
        "duration_s": float(t_arr[-1]),
        "disturbances": {**asdict(dist), "mpc_mass": mpc.quadrotor.mass, "mpc_k_th": mpc.quadrotor.k_th,
                         "observer_gain": observer, "force_estimate": f_hat.tolist()},
    })
    return Rollout(t=t_arr, x=x[:n], u=u[:last], f_ext=f_ext[:last], x_ref=reference.x[idx],
                   u_ref=reference.u[idx], t_ref=ref_t[:n], status=ended.status, reason=ended.reason,
                   metrics=metrics, vehicle=quad.limits(), u_command=u_cmd[:last], disturbances=dist)


def write_trajectory(stem: str | Path, rollout: Rollout, meta: dict) -> None:
    """Write ``<stem>.npz`` (t, x, u, f_ext, x_ref, u_ref, t_ref, u_command, a frame-command flight's setpoint and
    command_clipped + meta["arrays"]) and
    ``<stem>.json`` (meta + vehicle (the plant's mass, k_th, limits) + status, reason, metrics (with the
    disturbance draw under ``metrics["disturbances"]``)), each atomically.

    ``meta["status"]`` / ``meta["reason"]`` (an acceptance verdict) win over the rollout's, which stay
    under ``rollout_status`` / ``rollout_reason``; ``meta["metrics"]`` is merged into the rollout metrics.
    """
    stem = Path(stem)
    meta = dict(meta)
    extra = meta.pop("arrays", None) or {}
    arrays = {"t": rollout.t, "x": rollout.x, "u": rollout.u, "f_ext": rollout.f_ext, "x_ref": rollout.x_ref,
              "u_ref": rollout.u_ref, "t_ref": rollout.t_ref, "u_command": rollout.u_command}
    if rollout.setpoint is not None:
        arrays["setpoint"] = rollout.setpoint
        arrays["command_clipped"] = rollout.command_clipped
    for name, value in extra.items():
        if name in arrays:
            raise ValueError(f"meta arrays may not replace {name!r}")
        arrays[name] = np.asarray(value)
    doc = dict(meta)
    doc["vehicle"] = rollout.vehicle
    doc["rollout_status"] = str(rollout.status)
    doc["rollout_reason"] = rollout.reason
    doc.setdefault("status", str(rollout.status))
    doc.setdefault("reason", rollout.reason)
    doc["metrics"] = {**rollout.metrics, **(meta.get("metrics") or {})}
    atomic_save_npz(stem.with_name(stem.name + ".npz"), **arrays)
    atomic_write_json(stem.with_name(stem.name + ".json"), to_jsonable(doc))
