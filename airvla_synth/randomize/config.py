"""Config section of the randomization stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from airvla_synth.config_fields import bounded


@dataclass(frozen=True)
class RandomizeConfig:
    recovery_prob: float = bounded(ge=0, le=1)
    goal_height: list[float] = bounded(length=2, ge=0)
    after_gate_radius: float = bounded(ge=0)
