"""`bounded`: a config dataclass field with a range, read by the loader in `airvla_synth.config`."""

from __future__ import annotations

from dataclasses import field
from typing import Any


def bounded(*, ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None, length: int | None = None) -> Any:
    """A dataclass field (no default) with a numeric range and/or a fixed sequence length.

    Ranges apply to a number, or to every element of a list of numbers.
    """
    return field(metadata={"ge": ge, "gt": gt, "le": le, "lt": lt, "length": length})
