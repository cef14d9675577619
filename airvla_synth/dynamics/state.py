"""Names for the parts of the state, input and parameter vectors, and of the MPC decision vector.

State x [10] = (p [3] m, v [3] m/s, q_WB [4] (w, x, y, z)) in the z-up world frame; input
u [4] = (f_th normalised thrust, omega_B [3] rad/s, FLU); runtime parameters [5] = (mass kg,
k_th N, f_ext [3] N world). Index arrays of any leading shape on the last axis:
``x[..., POSITION]``, ``u[..., BODY_RATES]``; CasADi symbols take the same slices.

The MPC decision vector z = (x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N) (the order HPIPM's
CasADi interface expects) is sliced by `DecisionLayout`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NX = 10
"""State size: p (3), v (3), q_WB (4)."""
POSITION = slice(0, 3)
"""p, world m."""
VELOCITY = slice(3, 6)
"""v, world m/s."""
ATTITUDE = slice(6, 10)
"""q_WB (w, x, y, z), body -> world."""

NU = 4
"""Input size: f_th (1), omega_B (3)."""
THRUST = 0
"""f_th, normalised thrust in [thrust_min, thrust_max] (an index: ``u[THRUST]`` is a scalar)."""
BODY_RATES = slice(1, 4)
"""omega_B, rad/s, FLU body axes."""

NP = 5
"""Parameter size: mass (kg), k_th (N), f_ext (3, world N)."""
PARAM_MASS = 0
PARAM_K_TH = 1
PARAM_F_EXT = slice(2, 5)


@dataclass(frozen=True)
class DecisionLayout:
    """Where x_k and u_k sit in the decision vector z [size] of an N-step (``horizon``) OCP."""

    horizon: int

    @property
    def stride(self) -> int:
        """Entries per stage (x_k, u_k)."""
        return NX + NU

    @property
    def size(self) -> int:
        """len(z) = N (NX + NU) + NX."""
        return self.horizon * self.stride + NX

    def state(self, k: int) -> slice:
        """Slice of x_k, k = 0..N."""
        start = k * self.stride
        return slice(start, start + NX)

    def input(self, k: int) -> slice:
        """Slice of u_k, k = 0..N-1."""
        start = k * self.stride + NX
        return slice(start, start + NU)

    def states(self, z: np.ndarray) -> np.ndarray:
        """x_0..x_N as [N + 1, NX] (a copy)."""
        return np.stack([z[self.state(k)] for k in range(self.horizon + 1)])

    def inputs(self, z: np.ndarray) -> np.ndarray:
        """u_0..u_{N-1} as [N, NU] (a copy)."""
        return np.stack([z[self.input(k)] for k in range(self.horizon)])

    def pack(self, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        """z [size] from states [N + 1, NX] and inputs [N, NU]."""
        z = np.empty(self.size)
        for k in range(self.horizon):
            z[self.state(k)] = xs[k]
            z[self.input(k)] = us[k]
        z[self.state(self.horizon)] = xs[self.horizon]
        return z
