"""Timing helper shared by the bench scripts (run as ``python bench/<name>.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable


def mean_ms(fn: Callable[[], object], reps: int) -> float:
    """Mean wall milliseconds of ``fn()`` over ``reps`` calls, after one warm-up call."""
    fn()
    start = time.perf_counter()
    for _ in range(reps):
        fn()
    return 1000.0 * (time.perf_counter() - start) / reps
