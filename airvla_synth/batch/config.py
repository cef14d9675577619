"""Config section of batch runs (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from airvla_synth.typed_yaml import bounded

AUTO = 0
"""``batch.workers`` (and ``--workers``) value meaning auto; ``auto`` in YAML or on the command line reads as it."""


def _workers(value):
    """``auto`` -> `AUTO`; anything else is left to the integer check."""
    return AUTO if value == "auto" else value


@dataclass(frozen=True)
class BatchConfig:
    """How episode attempts are spread over workers.

    ``workers``: local worker processes (1 = in the driver process), or the Ray tasks run at once;
    ``auto`` (= 0): locally as `airvla_synth.batch.plan.plan_workers` picks from the cores, the memory and
    the splat's size, every CPU of a Ray cluster. ``ray_address``: a Ray cluster address ("local" starts
    one with ``ray.init()``); when set, Ray replaces the local pool. ``in_flight_per_worker``: attempts
    queued ahead per worker (the attempt cap is ``randomize.max_attempts_factor``). ``worker_threads``:
    render and encoder threads per worker (0 = cores / workers).
    """

    workers: int = bounded(ge=0, convert=_workers)
    ray_address: str | None
    in_flight_per_worker: int = bounded(ge=1)
    worker_threads: int = bounded(ge=0)
