"""Config section of batch runs (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from airvla_synth.config_fields import bounded


@dataclass(frozen=True)
class BatchConfig:
    """Local worker processes (1 = in-process) and an optional Ray address."""

    workers: int = bounded(ge=1)
    ray_address: str | None
