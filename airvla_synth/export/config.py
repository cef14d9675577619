"""Config section of the export stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class ExportConfig:
    """LeRobot dataset layout ("airvla" or "openpi") and repo id."""

    layout: Literal["airvla", "openpi"]
    repo_id: str
