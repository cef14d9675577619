"""Config section of batch runs (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class BatchConfig:
    """How episode attempts are spread over workers.

    ``workers``: local worker processes (1 = in the driver process; 0 = one locally, every CPU of a
    Ray cluster), or the Ray tasks run at once. ``ray_address``: a Ray
    cluster address ("local" starts one with ``ray.init()``); when set, Ray replaces the
    local pool. ``in_flight_per_worker``: attempts queued ahead per worker (the attempt cap
    is ``randomize.max_attempts_factor``). ``worker_threads``: render and encoder threads per
    worker (0 = cores / workers). ``encode_during_render``: a camera's video encoder starts as soon as
    its images are final, while the other cameras render (the same bytes either way).
    """

    workers: int = bounded(ge=0)
    ray_address: str | None
    in_flight_per_worker: int = bounded(ge=1)
    worker_threads: int = bounded(ge=0)
    encode_during_render: bool
