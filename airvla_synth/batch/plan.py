"""How many local worker processes a batch runs, and threads each: `plan_workers` (``batch.workers: auto``).

The choice comes from measurements (`bench/pipeline.py` on 2 cores, gate_left at 256 x 256; numbers in
``airvla_synth/batch/README.md``): one process per core, one render / encode thread each, was the fastest
setting for the ~50k-Gaussian procedural room and for a ~1M-Gaussian room alike (an episode's trajectory,
compositing and encoding run in one thread, so processes use the cores better than threads within one
render). Each process holds its own copy of the splat and the renderer's data, so fewer processes are
started when the memory available would not hold that many (`worker_bytes`), each then with more threads.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

WORKER_BASE_BYTES = 1_500_000_000
"""Resident memory of an episode worker before its splat (Python, torch, numba, LeRobot, PyAV, the
encoders' buffers): about 1.2-1.4 GB measured (RSS of the workers of `bench/pipeline.py`), rounded up."""
BYTES_PER_GAUSSIAN = 800
"""Resident memory per Gaussian of the splat in a worker: the splat itself (59 float32 = 236 bytes at SH
degree 0), the renderer's camera-independent data three times (the room kept for `render_batch`, the room
alone and the room with the drone of the external view: about 60 bytes each) and their per-Gaussian
scratch arrays (about 100 bytes per prepared copy), rounded up: a 1M splat about 0.8 GB."""
MEMORY_SHARE = 0.8
"""The share of the memory available (``MemAvailable``) the planned workers may take together."""


@dataclass(frozen=True)
class WorkerPlan:
    """``processes`` local workers (1 = in the driver process), ``threads`` render / encode threads
    each; ``why``: one line saying how they were chosen (printed by ``run``)."""

    processes: int
    threads: int
    why: str

    def describe(self) -> str:
        return f"{self.processes} process{'es' if self.processes != 1 else ''} x {self.threads} thread" \
               f"{'s' if self.threads != 1 else ''} ({self.why})"


def local_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:   # not Linux
        return max(1, os.cpu_count() or 1)


def available_memory(meminfo: Path = Path("/proc/meminfo")) -> int | None:
    """Bytes of memory available to new processes (Linux ``MemAvailable``); None where unknown."""
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def worker_bytes(gaussians: int) -> int:
    """Estimated resident bytes of one episode worker rendering a splat of ``gaussians``."""
    return WORKER_BASE_BYTES + BYTES_PER_GAUSSIAN * max(0, int(gaussians))


def plan_workers(workers: int, threads: int, gaussians: int, cores: int | None = None,
                 memory: int | None = None, tasks: int | None = None) -> WorkerPlan:
    """The local worker plan for ``batch.workers`` = ``workers`` (0 = auto) and ``batch.worker_threads`` =
    ``threads`` (0 = cores / processes) with a splat of ``gaussians``; ``cores`` and ``memory`` (bytes
    available) default to this machine's (`local_cores`, `available_memory`; unknown memory: not limited).

    Auto: one process per core, as many as ``MEMORY_SHARE`` of the memory holds (`worker_bytes`), no more
    than ``tasks`` (the episodes wanted, when given: a second process for one episode only costs its
    start-up), at least one."""
    cores = local_cores() if cores is None else max(1, int(cores))
    memory = available_memory() if memory is None else memory
    if workers > 0:
        processes = int(workers)
        why = "batch.workers"
    else:
        processes = cores
        why = f"auto: one per core of {cores}"
        if tasks is not None and 0 < tasks < processes:
            processes = int(tasks)
            why = f"auto: one per episode wanted, {tasks}, on {cores} cores"
        if memory is not None:
            fit = max(1, int(MEMORY_SHARE * memory) // worker_bytes(gaussians))
            if fit < processes:
                processes = fit
                why = (f"auto: {fit} of {cores} cores, as {MEMORY_SHARE:.0%} of the {memory / 1e9:.1f} GB available "
                       f"holds {fit} worker{'s' if fit != 1 else ''} of {worker_bytes(gaussians) / 1e9:.1f} GB "
                       f"({gaussians:,} Gaussians)")
    per = int(threads) if threads > 0 else max(1, cores // processes)
    return WorkerPlan(processes, per, why)
