"""Config section of rendering (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class RenderConfig:
    """Rendering: backend "auto" | "cpu" | "torch" | "gsplat"; ``threads`` 0 = all cores."""

    backend: Literal["auto", "cpu", "torch", "gsplat"]
    threads: int = bounded(ge=0)
    background: list[float] = bounded(length=3, ge=0, le=1)
