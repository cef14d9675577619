"""Config section of the compositing stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.config_fields import bounded


@dataclass(frozen=True)
class CompositingConfig:
    """Gripper segmentation backend, its box prompt (x0, y0, x1, y1 as fractions of the image)."""

    backend: Literal["grabcut", "sam"]
    box: list[float] = bounded(length=4, ge=0, le=1)
    sam_checkpoint: str | None
