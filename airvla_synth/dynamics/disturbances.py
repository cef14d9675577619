"""What acts on one rollout's plant besides the MPC's commands: a plant draw and the disturbances.

`Disturbances` is a value: the plant's mass and thrust-constant scales (the MPC keeps the nominal
vehicle unless ``simulation.mpc_knows_params``), a mean world wind force, the parameters of a
gust process, the actuation-noise std and a command delay. `Disturbances.draw(rng, cfg)` draws one
from the ranges of a `DisturbanceConfig` (``configs/default.yaml`` ``disturbances:``) in a fixed
order; `simulate.fly(..., disturbances=d, rng=rng)` applies it, drawing the per-step gusts
(`gust_forces`) and noise from the same ``rng``. So a rollout is a function of (x0, reference,
config, the draw, the rng state): the same seed regenerates it bit for bit.

Gusts are a first-order Gauss-Markov (Ornstein-Uhlenbeck) force per world axis, stationary from
the first step, sampled exactly at the control rate and held over each control step:

    g_0 ~ N(0, s^2),   g_{k+1} = a g_k + s sqrt(1 - a^2) n_k,   a = exp(-dt / tau),  n_k ~ N(0, I)

so g has std s and autocorrelation exp(-|j| dt / tau) at lag j.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth.dynamics.config import DisturbanceConfig


@dataclass(frozen=True)
class Disturbances:
    """One rollout's plant and disturbance draw. The default is the nominal, undisturbed plant."""

    mass_scale: float = 1.0
    """Plant mass / nominal mass."""
    k_th_scale: float = 1.0
    """Plant thrust constant / nominal k_th."""
    wind_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant world force over the rollout, N."""
    gust_std: float = 0.0
    """Stationary std of the gust force per world axis, N (0 = no gusts)."""
    gust_time_constant: float = 1.0
    """Correlation time of the gusts, s."""
    actuation_noise: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """Std of Gaussian noise added to the applied (f_th, omega_B rad/s) per control step."""
    delay_steps: int = 0
    """Whole control steps between a command and the step it acts on."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "wind_mean", tuple(float(f) for f in self.wind_mean))
        object.__setattr__(self, "actuation_noise", tuple(float(s) for s in self.actuation_noise))
        if len(self.wind_mean) != 3 or len(self.actuation_noise) != 4:
            raise ValueError("wind_mean needs 3 values (N, world) and actuation_noise 4 (f_th, omega_B)")
        if self.mass_scale <= 0 or self.k_th_scale <= 0 or self.gust_time_constant <= 0:
            raise ValueError("mass_scale, k_th_scale and gust_time_constant must be positive")
        if self.gust_std < 0 or min(self.actuation_noise) < 0 or self.delay_steps < 0:
            raise ValueError("gust_std, actuation_noise and delay_steps must not be negative")

    @property
    def stochastic(self) -> bool:
        """Whether flying it draws from an rng (gusts or actuation noise are on)."""
        return self.gust_std > 0 or any(s > 0 for s in self.actuation_noise)

    @classmethod
    def draw(cls, rng: np.random.Generator, cfg: DisturbanceConfig) -> Disturbances:
        """One draw from ``cfg``'s ranges, in a fixed order (mass, k_th, wind x y z, gust std, gust time
        constant, delay); nominal, with nothing drawn from ``rng``, when ``cfg.enabled`` is false."""
        if not cfg.enabled:
            return cls()
        mass_scale = float(rng.uniform(*cfg.mass_scale))
        k_th_scale = float(rng.uniform(*cfg.k_th_scale))
        w = np.asarray(cfg.wind_mean_n, float)
        wind_mean = tuple(float(v) for v in rng.uniform(-w, w))
        gust_std = float(rng.uniform(*cfg.gust_std_n))
        gust_time_constant = float(rng.uniform(*cfg.gust_time_constant_s))
        delay_steps = int(rng.integers(cfg.delay_steps[0], cfg.delay_steps[1] + 1))
        return cls(mass_scale=mass_scale, k_th_scale=k_th_scale, wind_mean=wind_mean, gust_std=gust_std,
                   gust_time_constant=gust_time_constant, actuation_noise=tuple(cfg.actuation_noise),
                   delay_steps=delay_steps)


def gust_forces(rng: np.random.Generator, steps: int, dt: float, std: float, time_constant: float) -> np.ndarray:
    """[steps, 3] Ornstein-Uhlenbeck force (N, world) held over each control step of ``dt`` s; stationary
    std ``std`` (N) per axis, correlation time ``time_constant`` (s). Zeros, nothing drawn, when std is 0."""
    out = np.zeros((steps, 3))
    if std <= 0 or steps == 0:
        return out
    a = np.exp(-dt / time_constant)
    n = rng.standard_normal((steps, 3))
    out[0] = std * n[0]
    b = std * np.sqrt(1.0 - a * a)
    for k in range(1, steps):
        out[k] = a * out[k - 1] + b * n[k]
    return out
