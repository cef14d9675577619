"""Config sections of the dynamics stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from airvla_synth.config_fields import bounded


@dataclass(frozen=True)
class VehicleConfig:
    """Quadrotor parameters: mass (kg), k_th (N at full normalised thrust), thrust bounds
    (normalised, [0, 1]), body-rate limits (rad/s, per axis), collision radius (m)."""

    mass: float = bounded(gt=0)
    k_th: float = bounded(gt=0)
    thrust_min: float = bounded(ge=0, le=1)
    thrust_max: float = bounded(ge=0, le=1)
    rate_max: list[float] = bounded(length=3, gt=0)
    radius: float = bounded(gt=0)


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference generation: speed (m/s) and acceleration (m/s^2) limits for time allocation."""

    v_max: float = bounded(gt=0)
    a_max: float = bounded(gt=0)


@dataclass(frozen=True)
class MPCConfig:
    """Tracking MPC: horizon steps, step (s)."""

    horizon: int = bounded(ge=2)
    dt: float = bounded(gt=0)


@dataclass(frozen=True)
class SimulationConfig:
    """Closed-loop simulation: integration substeps per control step."""

    substeps: int = bounded(ge=1)
