"""The paper's semi-kinematic quadrotor ("Drone Dynamics Model"), defined once in CasADi.

State x = (p [3] m, v [3] m/s, q [4] = q_WB (w, x, y, z)) in the z-up world frame;
control u = (f_th [-] normalised thrust, omega_B [3] rad/s body rates, FLU).

    p' = v
    v' = -g e3 + (k_th / m) f_th R(q) e3 + f_ext / m
    q' = 1/2 q * (0, omega_B)

``f_ext`` (world force, N) is a runtime parameter used for wind; mass and k_th are runtime
parameters too, so nothing is rebuilt when a rollout draws a new payload. The symbolic
right-hand side (`dynamics_expr`) is discretised with RK4 (`rk4_function`) and the same
compiled `casadi.Function` serves the numpy rollout (`Quadrotor.step`) and the MPC.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass, replace
from functools import cached_property

import casadi as ca
import numpy as np

from airvla_synth.dynamics.config import VehicleConfig
from airvla_synth.dynamics.state import (
    ATTITUDE,
    BODY_RATES,
    NP,
    NU,
    NX,
    PARAM_F_EXT,
    PARAM_K_TH,
    PARAM_MASS,
    THRUST,
    VELOCITY,
)
from airvla_synth.geometry import GRAVITY


def dynamics_expr(x, u, params):
    """Continuous-time right-hand side x' for CasADi symbols (or numbers) x [10], u [4], params [5]."""
    v = x[VELOCITY]
    q = x[ATTITUDE]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    omega = u[BODY_RATES]
    f_th, wx, wy, wz = u[THRUST], omega[0], omega[1], omega[2]
    mass, k_th = params[PARAM_MASS], params[PARAM_K_TH]
    f_ext = params[PARAM_F_EXT]
    # third column of R(q): the body z axis in world coordinates
    zb = ca.vertcat(2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
    acc = (k_th / mass) * f_th * zb + f_ext / mass + ca.vertcat(0, 0, -GRAVITY)
    # q' = 1/2 q (x) (0, omega)
    qdot = 0.5 * ca.vertcat(
        -qx * wx - qy * wy - qz * wz,
        qw * wx + qy * wz - qz * wy,
        qw * wy - qx * wz + qz * wx,
        qw * wz + qx * wy - qy * wx,
    )
    return ca.vertcat(v, acc, qdot)


@functools.cache
def continuous_function():
    """``f(x [10], u [4], params [5]) -> x' [10]`` as a casadi.Function."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", NP)
    return ca.Function("quad_f", [x, u, p], [dynamics_expr(x, u, p)], ["x", "u", "p"], ["xdot"])


def rk4_expr(x, u, params, dt, substeps: int):
    """RK4 over ``dt`` in ``substeps`` equal steps, u held (zero-order hold); symbolic or numeric."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = dynamics_expr(x, u, params)
        k2 = dynamics_expr(x + 0.5 * h * k1, u, params)
        k3 = dynamics_expr(x + 0.5 * h * k2, u, params)
        k4 = dynamics_expr(x + h * k3, u, params)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@functools.cache
def rk4_function(substeps: int):
    """``F(x [10], u [4], params [5], dt) -> x_next [10]``: RK4 with ``substeps`` steps (no renorm)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", NP)
    dt = ca.SX.sym("dt")
    return ca.Function(f"quad_rk4_{substeps}", [x, u, p, dt], [rk4_expr(x, u, p, dt, substeps)],
                       ["x", "u", "p", "dt"], ["x_next"])


@functools.cache
def _rk4_packed_function(substeps: int):
    """`rk4_function` taking one vector (x, u, params, dt) [20]: one numpy -> casadi conversion per call."""
    v = ca.SX.sym("v", NX + NU + NP + 1)
    out = rk4_function(substeps)(v[:NX], v[NX:NX + NU], v[NX + NU:NX + NU + NP], v[-1])
    return ca.Function(f"quad_rk4_packed_{substeps}", [v], [out])


_LOCAL = threading.local()


def _stepper(substeps: int):
    """(input array [20], output array [10], evaluate) bound to a FunctionBuffer of the packed RK4, per thread.

    A FunctionBuffer reads and writes numpy arrays in place: ~10x cheaper than converting arguments.
    """
    cache = getattr(_LOCAL, "steppers", None)
    if cache is None:
        cache = _LOCAL.steppers = {}
    entry = cache.get(substeps)
    if entry is None:
        buf, evaluate = _rk4_packed_function(substeps).buffer()
        arg, res = np.zeros(NX + NU + NP + 1), np.zeros(NX)
        buf.set_arg(0, memoryview(arg))
        buf.set_res(0, memoryview(res))
        entry = cache[substeps] = (arg, res, evaluate, buf)
    return entry


@dataclass(frozen=True)
class Quadrotor:
    """A vehicle: limits from `VehicleConfig` plus runtime mass (kg), k_th (N) and wind force (N, world).

    ``Quadrotor(vehicle)`` uses the config's mass and k_th; `with_params` returns a copy with a
    new payload or wind, sharing the compiled functions (nothing is rebuilt).
    """

    vehicle: VehicleConfig
    mass: float | None = None
    k_th: float | None = None
    f_ext: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.mass is None:
            object.__setattr__(self, "mass", float(self.vehicle.mass))
        if self.k_th is None:
            object.__setattr__(self, "k_th", float(self.vehicle.k_th))
        object.__setattr__(self, "f_ext", tuple(float(f) for f in self.f_ext))

    def with_params(self, mass: float | None = None, k_th: float | None = None,
                    f_ext: np.ndarray | None = None) -> Quadrotor:
        """A copy with other runtime parameters (None keeps the current value)."""
        return replace(self, mass=self.mass if mass is None else float(mass),
                       k_th=self.k_th if k_th is None else float(k_th),
                       f_ext=self.f_ext if f_ext is None else tuple(np.asarray(f_ext, float)))

    @cached_property
    def params(self) -> np.ndarray:
        """The runtime parameter vector (mass, k_th, f_ext x, y, z) of the casadi functions."""
        return np.array([self.mass, self.k_th, *self.f_ext])

    @property
    def hover_thrust(self) -> float:
        """Normalised thrust that balances gravity: m g / k_th."""
        return self.mass * GRAVITY / self.k_th

    @cached_property
    def u_min(self) -> np.ndarray:
        """Lower control bounds (f_th, omega_B)."""
        r = np.asarray(self.vehicle.rate_max, float)
        return np.concatenate([[self.vehicle.thrust_min], -r])

    @cached_property
    def u_max(self) -> np.ndarray:
        """Upper control bounds (f_th, omega_B)."""
        r = np.asarray(self.vehicle.rate_max, float)
        return np.concatenate([[self.vehicle.thrust_max], r])

    def hover_input(self) -> np.ndarray:
        """u = (m g / k_th, 0, 0, 0)."""
        return np.array([self.hover_thrust, 0.0, 0.0, 0.0])

    def derivative(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Continuous-time x' [10] at x [10], u [4]."""
        return np.asarray(continuous_function()(x, u, self.params)).ravel()

    def step(self, x: np.ndarray, u: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
        """x after ``dt`` s with u held: RK4 in ``substeps`` steps, quaternion renormalised."""
        arg, res, evaluate, _ = _stepper(int(substeps))
        arg[:NX] = x
        arg[NX:NX + NU] = u
        arg[NX + NU:NX + NU + NP] = self.params
        arg[-1] = dt
        evaluate()
        out = res.copy()
        out[ATTITUDE] /= np.linalg.norm(out[ATTITUDE])
        return out

    def limits(self) -> dict:
        """Vehicle parameters (mass kg, k_th N) and limits as written into trajectory metadata."""
        return {"mass": self.mass, "k_th": self.k_th, "thrust_min": self.vehicle.thrust_min,
                "thrust_max": self.vehicle.thrust_max, "rate_max": list(self.vehicle.rate_max),
                "radius": self.vehicle.radius}
