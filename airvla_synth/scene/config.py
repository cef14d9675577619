"""Config sections of the scene stages (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.config_fields import bounded


@dataclass(frozen=True)
class RenderConfig:
    """Rendering: backend "auto" | "cpu" | "torch" | "gsplat"; ``threads`` 0 = all cores."""

    backend: Literal["auto", "cpu", "torch", "gsplat"]
    threads: int = bounded(ge=0)
    background: list[float] = bounded(length=3, ge=0, le=1)


@dataclass(frozen=True)
class WalkthroughConfig:
    """The simulated capture walk-through made by ``airvla-synth capture``."""

    frames: int = bounded(ge=3, le=2000)
    resolution: int = bounded(ge=32, le=4096)
    position_noise_m: float = bounded(ge=0)
    rotation_noise_deg: float = bounded(ge=0)


@dataclass(frozen=True)
class ColmapConfig:
    """COLMAP pose recovery."""

    matcher: Literal["sequential", "exhaustive"]
    max_image_size: int = bounded(ge=64)
    min_registered_ratio: float = bounded(ge=0, le=1)


@dataclass(frozen=True)
class TrainConfig:
    """Splat training from a capture."""

    backend: Literal["auto", "torch", "gsplat"]
    iterations: int = bounded(ge=1)
    holdout_every: int = bounded(ge=2)
