"""Tracking MPC: multiple shooting, Gauss-Newton SQP real-time iteration, HPIPM.

The optimal control problem over N steps of dt (decision vector
z = (x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N), the order HPIPM's CasADi interface
expects, sliced by `airvla_synth.dynamics.state.DecisionLayout`):

    min  sum_k |W_s r_k(x_k, u_k)|^2 + |W_N r_N(x_N)|^2
    s.t. F(x_k, u_k) - x_{k+1} = 0,  x_0 = measured state,  u_min <= u_k <= u_max

with r_k = (p - p_ref, v - v_ref, 2 vec(q_ref^-1 q), u - u_ref) (a sign-safe attitude error:
q and -q are the same attitude) and F the RK4 model of `airvla_synth.dynamics.quadrotor`.
Each control step linearises the residuals and the gaps at the warm-started guess (one
compiled casadi.Function returns the Gauss-Newton Hessian J^T J, gradient J^T r, the gap
Jacobian and the gaps), solves the QP in the step dz numerically with
``casadi.conic(..., "hpipm")`` and takes the full step. Mass, k_th and the weights are runtime
inputs: one `TrackingMPC` serves every rollout of a horizon / dt.

`IpoptTrackingMPC` solves the same OCP to convergence with IPOPT (the benchmark baseline).
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from airvla_synth.dynamics.config import MPCConfig, MPCWeights, VehicleConfig
from airvla_synth.dynamics.quadrotor import Quadrotor, rk4_expr
from airvla_synth.dynamics.reference import ReferenceClock
from airvla_synth.dynamics.state import ATTITUDE, NP, NU, NX, POSITION, VELOCITY, DecisionLayout

NR = 13
"""Stage residual size: position 3, velocity 3, attitude 3, input 4."""
NR_TERMINAL = 9
_INF = 1e8
HPIPM_STATUS = {1: "maximum QP iterations reached", 2: "minimum step length reached", 3: "NaN in the QP solution",
                4: "inconsistent equality constraints"}


def _attitude_error(q, q_ref):
    """2 vec(q_ref^-1 (x) q) for CasADi symbols: ~ the rotation vector from q_ref to q (rad)."""
    rw, rx, ry, rz = q_ref[0], q_ref[1], q_ref[2], q_ref[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    return 2 * ca.vertcat(rw * qx - rx * qw - ry * qz + rz * qy,
                          rw * qy + rx * qz - ry * qw - rz * qx,
                          rw * qz - rx * qy + ry * qx - rz * qw)


def _stage_residual(x, u, x_ref, u_ref):
    return ca.vertcat(_terminal_residual(x, x_ref), u - u_ref)


def _terminal_residual(x, x_ref):
    return ca.vertcat(x[POSITION] - x_ref[POSITION], x[VELOCITY] - x_ref[VELOCITY],
                      _attitude_error(x[ATTITUDE], x_ref[ATTITUDE]))


def weight_vectors(weights: MPCWeights) -> tuple[np.ndarray, np.ndarray]:
    """Square roots of the stage [13] and terminal [9] diagonal weights (the residual scaling)."""
    stage = np.concatenate([weights.position, weights.velocity, weights.attitude, [weights.thrust], weights.rates])
    terminal = weights.terminal * stage[:NR_TERMINAL]
    return np.sqrt(stage), np.sqrt(terminal)


@functools.cache
def _ocp_symbols(horizon: int, dt: float, substeps: int):
    """Symbolic OCP pieces: z, parameters, scaled residual vector r(z), gaps c(z)."""
    layout = DecisionLayout(horizon)
    z = ca.SX.sym("z", layout.size)
    xref = ca.SX.sym("xref", NX, horizon + 1)
    uref = ca.SX.sym("uref", NU, horizon)
    p = ca.SX.sym("p", NP)
    ws = ca.SX.sym("ws", NR)
    wt = ca.SX.sym("wt", NR_TERMINAL)
    xs = [z[layout.state(k)] for k in range(horizon + 1)]
    us = [z[layout.input(k)] for k in range(horizon)]
    res, gaps = [], []
    for k in range(horizon):
        res.append(ws * _stage_residual(xs[k], us[k], xref[:, k], uref[:, k]))
        gaps.append(rk4_expr(xs[k], us[k], p, dt, substeps) - xs[k + 1])
    res.append(wt * _terminal_residual(xs[horizon], xref[:, horizon]))
    return z, xref, uref, p, ws, wt, ca.vertcat(*res), ca.vertcat(*gaps)


@functools.cache
def _gauss_newton_function(horizon: int, dt: float, substeps: int):
    """``(z, xref, uref, p, ws, wt) -> (H = J^T J, g = J^T r, A = dc/dz, c)`` as one casadi.Function."""
    z, xref, uref, p, ws, wt, r, c = _ocp_symbols(horizon, dt, substeps)
    J = ca.jacobian(r, z)
    H = ca.mtimes(J.T, J)
    g = ca.mtimes(J.T, r)
    A = ca.jacobian(c, z)
    return ca.Function("mpc_gn", [z, xref, uref, p, ws, wt], [H, g, A, c],
                       ["z", "xref", "uref", "p", "ws", "wt"], ["H", "g", "A", "c"])


def data_layout(horizon: int) -> dict[str, slice]:
    """Where each numeric input sits in the one data vector passed to `_prepare_function`."""
    sizes = [("x", NX), ("xref", NX * (horizon + 1)), ("uref", NU * horizon), ("p", NP), ("ws", NR),
             ("wt", NR_TERMINAL), ("umin", NU), ("umax", NU), ("shift", 1), ("cold", 1)]
    out, at = {}, 0
    for name, n in sizes:
        out[name] = slice(at, at + n)
        at += n
    out["size"] = slice(0, at)
    return out


@functools.cache
def _prepare_function(horizon: int, dt: float, substeps: int):
    """``(z_prev, data) -> (H, g, A, lba, uba, lbx, ubx, z_lin)``: the QP of one SQP iteration.

    z_lin is the linearisation point: the reference window on a cold start (cold = 1), else z_prev
    shifted by ``shift`` in [0, 1] of a step. All numbers travel as one vector (see `data_layout`):
    converting numpy arrays to casadi costs more than the arithmetic, so there is one conversion per call.
    """
    lay = data_layout(horizon)
    layout = DecisionLayout(horizon)
    z_prev = ca.SX.sym("z_prev", layout.size)
    data = ca.SX.sym("data", lay["size"].stop)
    x_meas = data[lay["x"]]
    xref = ca.reshape(data[lay["xref"]], NX, horizon + 1)
    uref = ca.reshape(data[lay["uref"]], NU, horizon)
    a = data[lay["shift"]]
    cold = data[lay["cold"]]
    xs = [z_prev[layout.state(k)] for k in range(horizon + 1)]
    us = [z_prev[layout.input(k)] for k in range(horizon)]
    parts = []
    for k in range(horizon):
        xw = (1 - a) * xs[k] + a * xs[min(k + 1, horizon)]
        uw = (1 - a) * us[k] + a * us[min(k + 1, horizon - 1)]
        x_cold = x_meas if k == 0 else xref[:, k]
        parts += [cold * x_cold + (1 - cold) * xw, cold * uref[:, k] + (1 - cold) * uw]
    parts.append(cold * xref[:, horizon] + (1 - cold) * xs[horizon])
    z_lin = ca.vertcat(*parts)
    H, g, A, c = _gauss_newton_function(horizon, dt, substeps)(
        z_lin, xref, uref, data[lay["p"]], data[lay["ws"]], data[lay["wt"]])
    umin, umax = data[lay["umin"]], data[lay["umax"]]
    lo_parts, hi_parts = [], []
    for k in range(horizon):
        lo_parts += [-_INF * ca.DM.ones(NX) if k else x_meas, umin]
        hi_parts += [_INF * ca.DM.ones(NX) if k else x_meas, umax]
    lo_parts.append(-_INF * ca.DM.ones(NX))
    hi_parts.append(_INF * ca.DM.ones(NX))
    lbz = ca.vertcat(*lo_parts)
    ubz = ca.vertcat(*hi_parts)
    return ca.Function("mpc_prepare", [z_prev, data],
                       [H, g, A, -c, -c, lbz - z_lin, ubz - z_lin, z_lin],
                       ["z_prev", "data"], ["h", "g", "a", "lba", "uba", "lbx", "ubx", "z_lin"])


CODEGEN_CACHE = Path(os.environ.get("AIRVLA_SYNTH_CACHE", Path.home() / ".cache" / "airvla_synth")) / "casadi"
"""Where compiled MPC functions are kept (one shared object per generated source; env AIRVLA_SYNTH_CACHE)."""


@functools.cache
def compiled_prepare_function(horizon: int, dt: float, substeps: int):
    """`_prepare_function` code-generated to C and compiled with gcc -O1 once per machine (cached by the
    source's digest); the casadi VM version when no compiler works. ~10x faster to evaluate, ~30 s to build."""
    fn = _prepare_function(horizon, dt, substeps)
    compiler = shutil.which(os.environ.get("CC", "gcc"))
    if compiler is None:
        warnings.warn("mpc.codegen: no C compiler found; using casadi's virtual machine", stacklevel=2)
        return fn
    CODEGEN_CACHE.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=CODEGEN_CACHE) as tmp:
        source = Path(tmp) / f"{fn.name()}.c"
        gen = ca.CodeGenerator(source.name, {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        digest = hashlib.sha256(source.read_bytes()).hexdigest()[:16]
        library = CODEGEN_CACHE / f"{fn.name()}_{digest}.so"
        if not library.is_file():
            partial = Path(tmp) / library.name
            done = subprocess.run([compiler, "-fPIC", "-shared", "-O1", str(source), "-o", str(partial)],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                warnings.warn(f"mpc.codegen: {compiler} failed ({done.stderr.strip()[:200]}); "
                              "using casadi's virtual machine", stacklevel=2)
                return fn
            os.replace(partial, library)  # atomic: concurrent workers see a complete library or none
    return ca.external(fn.name(), str(library))


@functools.cache
def _hpipm_solver(horizon: int, dt: float, substeps: int, mode: str, iter_max: int):
    prepare = _prepare_function(horizon, dt, substeps)  # the QP data's sparsity, nonzero for nonzero
    opts = {
        "N": horizon,
        "nx": [NX] * (horizon + 1),
        "nu": [NU] * horizon + [0],
        "ng": [0] * (horizon + 1),
        "error_on_fail": False,
        "print_problem": False,
        "print_time": False,
        "hpipm": {"mode": mode, "iter_max": iter_max, "warm_start": 0},
    }
    return ca.conic("mpc_qp", "hpipm", {"h": prepare.sparsity_out("h"), "a": prepare.sparsity_out("a")}, opts)


def _shift(z: np.ndarray, horizon: int, fraction: float) -> np.ndarray:
    """Warm start: the previous solution advanced by ``fraction`` of a step (linear interpolation)."""
    if fraction <= 0:
        return z.copy()
    layout = DecisionLayout(horizon)
    xs, us = layout.states(z), layout.inputs(z)
    whole = int(np.floor(fraction))
    a = fraction - whole
    idx = np.arange(horizon + 1) + whole
    i0 = np.minimum(idx, horizon)
    i1 = np.minimum(idx + 1, horizon)
    xs_new = (1 - a) * xs[i0] + a * xs[i1]
    ju0 = np.minimum(idx[:horizon], horizon - 1)
    ju1 = np.minimum(idx[:horizon] + 1, horizon - 1)
    us_new = (1 - a) * us[ju0] + a * us[ju1]
    return layout.pack(xs_new, us_new)


class TrackingMPC:
    """Gauss-Newton SQP-RTI tracking MPC over ``horizon`` steps of ``dt`` s, QP solved by HPIPM.

    ``weights``: `MPCWeights`; ``options``: the solver settings of an `MPCConfig` (integrator, QP,
    SQP iterations, resynchronisation, codegen; its horizon / dt / weights are not read).
    Not thread-safe: it holds its warm start and evaluation buffers.

    ``solve(x, reference)``: x [10] the measured state; ``reference`` either a tuple
    (x_ref [N + 1, 10], u_ref [N, 4]) of the window at t, t + dt, ..., or one array [N + 1, 14]
    of (x_ref, u_ref) rows (the last row's u is ignored). Returns u [4] within the vehicle bounds.
    `track(x, reference, t)` takes a whole `Reference` and the current time, resynchronises the
    window to the nearest reference sample and calls `solve`.
    """

    def __init__(self, vehicle: VehicleConfig, horizon: int, dt: float, weights: MPCWeights,
                 options: MPCConfig):
        self.horizon = int(horizon)
        self.dt = float(dt)
        self.layout = DecisionLayout(self.horizon)
        """Where x_k and u_k sit in the decision vector z."""
        self.substeps = options.integrator_substeps
        self.qp_iter_max = options.qp_iter_max
        self.sqp_iterations = options.sqp_iterations
        self.initial_iterations = options.initial_iterations
        self.clock = ReferenceClock.from_config(options)
        """The reference clock `track` resynchronises (`dynamics.reference.ReferenceClock`)."""
        codegen = bool(options.codegen)
        self._prepare = (compiled_prepare_function if codegen else _prepare_function)(
            self.horizon, self.dt, self.substeps)
        self._qp = _hpipm_solver(self.horizon, self.dt, self.substeps, options.hpipm_mode, self.qp_iter_max)
        # a QP the fast mode cannot finish is retried once in HPIPM's robust mode with more iterations
        self._qp_fallback = _hpipm_solver(self.horizon, self.dt, self.substeps, "robust", 4 * self.qp_iter_max)
        self.quadrotor = Quadrotor(vehicle)
        self._ws, self._wt = weight_vectors(weights)
        self._bind_buffers(self.layout.size)
        self.reset()

    def _bind_buffers(self, nz: int) -> None:
        """Zero-copy evaluation: numpy arrays bound to casadi FunctionBuffers (prepare -> HPIPM).

        Converting numpy arrays to casadi matrices costs more than the QP on this problem size, so the
        QP data live in numpy arrays that both functions read and write in place.
        """
        self._data_layout = data_layout(self.horizon)
        self._data = np.zeros(self._data_layout["size"].stop)
        self._z_prev = np.zeros(nz)
        self._pbuf, self._prep_eval = self._prepare.buffer()
        self._pbuf.set_arg(0, memoryview(self._z_prev))
        self._pbuf.set_arg(1, memoryview(self._data))
        self._qp_data = {}
        for i, name in enumerate(self._prepare.name_out()):
            self._qp_data[name] = np.zeros(self._prepare.nnz_out(i))
            self._pbuf.set_res(i, memoryview(self._qp_data[name]))
        self._qp_in = [self._qp_data[name] if name in self._qp_data else np.zeros(self._qp.nnz_in(i))
                       for i, name in enumerate(self._qp.name_in())]
        self._qp_out = {name: np.zeros(self._qp.nnz_out(i)) for i, name in enumerate(self._qp.name_out())}

    def _solve_qp(self, solver=None):
        """Run HPIPM (``solver``, default the configured one) on the bound QP data; returns its FunctionBuffer.

        A fresh buffer per solve: re-evaluating one HPIPM FunctionBuffer leaves its outputs unwritten
        (casadi 3.7), while a new buffer over the same arrays costs ~0.05 ms.
        """
        buf, evaluate = (solver or self._qp).buffer()
        for i, arr in enumerate(self._qp_in):
            buf.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self._qp_out.values()):  # HPIPM writes every output: bind them all
            buf.set_res(i, memoryview(arr))
        self._qp_out["x"][:] = np.nan
        evaluate()
        return buf

    @classmethod
    def from_config(cls, vehicle: VehicleConfig, mpc: MPCConfig) -> TrackingMPC:
        """The MPC of the ``mpc`` section for ``vehicle``."""
        return cls(vehicle, mpc.horizon, mpc.dt, mpc.weights, mpc)

    # ----------------------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the warm start and the reference clock (call before a new rollout)."""
        self._z: np.ndarray | None = None
        self.clock.reset()
        self.last_status = "not solved"
        self.last_qp_iterations = 0
        self.fallbacks = 0
        """QPs retried in HPIPM's robust mode since the last reset."""

    def set_params(self, mass: float | None = None, k_th: float | None = None,
                   f_ext: np.ndarray | None = None) -> None:
        """Runtime model parameters of the prediction: mass (kg), k_th (N), external force (N, world);
        None keeps a value. Nothing is rebuilt."""
        self.quadrotor = self.quadrotor.with_params(mass=mass, k_th=k_th, f_ext=f_ext)

    # ----------------------------------------------------------------------------- solving
    def _window(self, reference) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(reference, tuple):
            x_ref, u_ref = (np.asarray(r, float) for r in reference)
        else:
            arr = np.asarray(reference, float)
            x_ref, u_ref = arr[:, :NX], arr[:-1, NX:]
        n = self.horizon
        if x_ref.shape != (n + 1, NX) or u_ref.shape != (n, NU):
            raise ValueError(f"reference window must be x [{n + 1}, {NX}] and u [{n}, {NU}]; "
                             f"got {x_ref.shape} and {u_ref.shape}")
        return x_ref, u_ref

    def solve(self, x: np.ndarray, reference, elapsed: float | None = None) -> np.ndarray:
        """One SQP-RTI step from measured state x [10]; u [4] (f_th, omega_B) to apply now.

        ``elapsed``: seconds since the previous solve, to shift the warm start (None = one dt).
        ``last_status`` is "ok" or the QP solver's failure status (the input is then the warm start's).
        """
        x = np.asarray(x, float)
        x_ref, u_ref = self._window(reference)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(x_ref)) and np.all(np.isfinite(u_ref))):
            self.last_status = "non-finite state or reference"
            return self.quadrotor.hover_input()
        flip = np.sum(x_ref[:, ATTITUDE] * x[ATTITUDE], axis=1) < 0  # same attitudes, sign nearest the state
        if np.any(flip):
            x_ref = x_ref.copy()
            x_ref[flip, ATTITUDE] *= -1.0
        cold = self._z is None
        lay, data = self._data_layout, self._data
        data[lay["x"]] = x
        data[lay["xref"]] = x_ref.ravel()
        data[lay["uref"]] = u_ref.ravel()
        data[lay["p"]] = self.quadrotor.params
        data[lay["ws"]] = self._ws
        data[lay["wt"]] = self._wt
        data[lay["umin"]] = self.quadrotor.u_min
        data[lay["umax"]] = self.quadrotor.u_max
        data[lay["shift"]] = 0.0 if cold else min(max((self.dt if elapsed is None else elapsed) / self.dt, 0.0), 1.0)
        data[lay["cold"]] = 1.0 if cold else 0.0
        self._z_prev[:] = 0.0 if cold else self._z
        status = "ok"
        z = None
        for it in range(self.initial_iterations if cold else self.sqp_iterations):
            if it > 0:  # later iterations relinearise at the updated point, no shift
                data[lay["shift"]] = 0.0
                data[lay["cold"]] = 0.0
                self._z_prev[:] = z
            self._prep_eval()
            z_lin = self._qp_data["z_lin"]
            stats = self._solve_qp().stats()
            if not stats.get("success", False):
                self.fallbacks += 1
                stats = self._solve_qp(self._qp_fallback).stats()
            self.last_qp_iterations = int(stats.get("iter_count", 0) or 0)
            if not stats.get("success", False):
                code = stats.get("return_status", -1)
                status = f"HPIPM status {code}: {HPIPM_STATUS.get(code, 'failure')}"
                z = z_lin.copy()
                break
            z = z_lin + self._qp_out["x"]
        u = z[self.layout.input(0)]
        if status == "ok" and not np.all(np.isfinite(z)):
            status = "non-finite QP step"
        self.last_status = status
        if status == "ok" or self._z is None:
            self._z = z
        if not np.all(np.isfinite(u)):
            return self.quadrotor.hover_input()
        return np.clip(u, self.quadrotor.u_min, self.quadrotor.u_max)

    def resync(self, x: np.ndarray, reference, t: float) -> float:
        """The reference time (s) for state x at clock time t: `ReferenceClock` (``self.clock``) at x's position."""
        return self.clock(np.asarray(x, float)[POSITION], reference, t)

    def track(self, x: np.ndarray, reference, t: float) -> tuple[np.ndarray, float]:
        """u [4] tracking ``reference`` (a `Reference`) at clock time t (s); also the resynced time (s)."""
        elapsed = None if self.clock.t_last is None else t - self.clock.t_last
        tau = self.resync(x, reference, t)
        window = reference.window(tau, self.horizon, self.dt)
        return self.solve(x, window, elapsed=elapsed), tau


class IpoptTrackingMPC(TrackingMPC):
    """The same OCP solved to convergence by IPOPT each step (exact Hessian, primal-dual warm start): the baseline."""

    def __init__(self, vehicle: VehicleConfig, horizon: int, dt: float, weights: MPCWeights,
                 options: MPCConfig):
        super().__init__(vehicle, horizon, dt, weights, options)
        self._nlp = _ipopt_solver(self.horizon, self.dt, self.substeps)
        lo, hi = np.full(self.layout.size, -_INF), np.full(self.layout.size, _INF)
        for k in range(self.horizon):
            lo[self.layout.input(k)] = self.quadrotor.u_min
            hi[self.layout.input(k)] = self.quadrotor.u_max
        self._lbz, self._ubz = lo, hi

    def reset(self) -> None:
        super().reset()
        self._lam_g = self._lam_x = None
        self.last_iterations = 0

    def solve(self, x: np.ndarray, reference, elapsed: float | None = None) -> np.ndarray:
        x = np.asarray(x, float)
        x_ref, u_ref = self._window(reference)
        x_ref = x_ref.copy()
        flip = np.sum(x_ref[:, ATTITUDE] * x[ATTITUDE], axis=1) < 0
        x_ref[flip, ATTITUDE] *= -1.0
        if self._z is None:
            z = self.layout.pack(x_ref, u_ref)
            lam_g, lam_x = np.zeros(self.horizon * NX), np.zeros(z.size)
            cold = True
        else:
            z = _shift(self._z, self.horizon, (self.dt if elapsed is None else elapsed) / self.dt)
            lam_g, lam_x = self._lam_g, self._lam_x
            cold = False
        z[self.layout.state(0)] = x
        lbx, ubx = self._lbz.copy(), self._ubz.copy()
        lbx[self.layout.state(0)] = ubx[self.layout.state(0)] = x
        p = np.concatenate([x_ref.T.ravel(order="F"), u_ref.T.ravel(order="F"), self.quadrotor.params,
                            self._ws, self._wt])
        solver = self._nlp[0 if cold else 1]
        sol = solver(x0=z, p=p, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0, lam_g0=lam_g, lam_x0=lam_x)
        stats = solver.stats()
        self.last_status = "ok" if stats.get("success", False) else str(stats.get("return_status"))
        self.last_iterations = int(stats.get("iter_count", 0))
        self._z = np.asarray(sol["x"]).ravel()
        self._lam_g = np.asarray(sol["lam_g"]).ravel()
        self._lam_x = np.asarray(sol["lam_x"]).ravel()
        return np.clip(self._z[self.layout.input(0)], self.quadrotor.u_min, self.quadrotor.u_max)


@functools.cache
def _ipopt_solver(horizon: int, dt: float, substeps: int):
    """(cold, warm) IPOPT solvers of the OCP; the warm one starts from the previous primal-dual point."""
    z, xref, uref, p, ws, wt, r, c = _ocp_symbols(horizon, dt, substeps)
    params = ca.vertcat(ca.vec(xref), ca.vec(uref), p, ws, wt)
    nlp = {"x": z, "p": params, "f": 0.5 * ca.sumsqr(r), "g": c}
    base = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-6,
            "error_on_fail": False}
    warm = {**base, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4,
            "ipopt.warm_start_bound_push": 1e-8, "ipopt.warm_start_mult_bound_push": 1e-8,
            "ipopt.warm_start_slack_bound_push": 1e-8}
    return ca.nlpsol("mpc_ipopt_cold", "ipopt", nlp, base), ca.nlpsol("mpc_ipopt", "ipopt", nlp, warm)
