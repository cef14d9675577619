"""Config section of rendering (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class RenderConfig:
    """Rendering: backend "auto" or a name of `airvla_synth.render.api.BACKENDS` (the same names: a
    test checks). CPU threads are not a render setting: a stage run in the driver renders on every core,
    an episode worker on ``batch.worker_threads``."""

    backend: Literal["auto", "cpu", "torch", "gsplat"]
    background: list[float] = bounded(length=3, ge=0, le=1)
