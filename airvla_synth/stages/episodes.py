"""Episode attempts spread over workers: in the driver, a local process pool, or Ray.

Every way runs the same function, `produce_attempt(config, attempt_index)`: fly attempt k
(its randomness comes from (seed, k) only), and if it is accepted render its views, build
its dataset frames and write them as a one-episode *shard* dataset
``<work>/batch/shards/episode_<k>/`` (built in a hidden folder, renamed when finalized).
Its journal entry ``<work>/batch/journal/attempt_<k>.json`` is written last, so an attempt
is done exactly when its entry exists; a worker or driver killed at any moment leaves at
most a hidden partial folder, which the next run removes and redoes.

Assignment is deterministic: attempts are issued in index order and the dataset holds the
first ``episodes`` accepted attempts, whatever the number of workers. No more attempts are in
flight than episodes still missing, so nothing past the last needed attempt is rendered.
``<work>/batch/stage.json`` holds the digest of everything an episode depends on; when it
changes, the journal and shards are discarded.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from airvla_synth.artifacts import atomic_write_json, file_digest, inputs_digest, is_fresh, write_stamp

ACCEPTED = "accepted"
REJECTED = "rejected"


# ----------------------------------------------------------------------------- layout
@dataclass(frozen=True)
class BatchPaths:
    """Folders of a batch run under ``<work>/batch``."""

    root: Path

    @property
    def journal(self) -> Path:
        return self.root / "journal"

    @property
    def shards(self) -> Path:
        return self.root / "shards"

    def entry(self, attempt: int) -> Path:
        return self.journal / f"attempt_{attempt:06d}.json"

    def shard(self, attempt: int) -> Path:
        return self.shards / f"episode_{attempt:06d}"

    @staticmethod
    def of(config) -> BatchPaths:
        return BatchPaths(config.work_path / "batch")


@dataclass(frozen=True)
class AttemptOutcome:
    """What one attempt produced (its journal entry)."""

    attempt_index: int
    status: str
    """"accepted" or "rejected"."""
    reason: str | None
    num_frames: int
    shard: str | None
    """Shard folder name under ``batch/shards`` (accepted attempts)."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds: trajectory, render, composite, encode."""
    worker: str = ""

    @staticmethod
    def read(path: Path) -> AttemptOutcome | None:
        try:
            data = json.loads(path.read_text())
            return AttemptOutcome(**data)
        except (OSError, ValueError, TypeError):
            return None


def read_journal(paths: BatchPaths) -> dict[int, AttemptOutcome]:
    """Completed attempts: index -> outcome (an accepted entry whose shard is missing is dropped)."""
    out: dict[int, AttemptOutcome] = {}
    if not paths.journal.is_dir():
        return out
    for p in sorted(paths.journal.glob("attempt_*.json")):
        o = AttemptOutcome.read(p)
        if o is None:
            continue
        if o.status == ACCEPTED and not (paths.shards / str(o.shard)).is_dir():
            continue
        out[o.attempt_index] = o
    return out


# ----------------------------------------------------------------------------- inputs
def episode_inputs(config) -> dict[str, Any]:
    """Everything one episode's bytes depend on (not the episode count, workers or threads)."""
    from airvla_synth.scene.spec import load_scene

    render = dataclasses.asdict(config.render)
    render.pop("threads", None)
    return {
        "seed": config.seed, "resolution": config.resolution, "fps": config.fps, "control_hz": config.control_hz,
        "render": render, "vehicle": config.vehicle, "reference": config.reference, "mpc": config.mpc,
        "simulation": config.simulation, "randomize": config.randomize, "compositing": config.compositing,
        "export": config.export, "scene": dataclasses.asdict(load_scene(config.scene_dir)),
    }


def batch_digest(config, splat_path: Path, library_path: Path) -> str:
    return inputs_digest(episode_inputs(config), file_digest(splat_path), file_digest(library_path))


# ----------------------------------------------------------------------------- the worker
@dataclass(frozen=True)
class WorkerContext:
    """What a worker needs besides the config: the splat and gripper library paths, threads."""

    splat_path: str
    library_path: str
    threads: int


_CACHE: dict[str, Any] = {}


def _cached(key: str, make: Callable[[], Any]) -> Any:
    if key not in _CACHE:
        _CACHE[key] = make()
    return _CACHE[key]


def _limit_threads(threads: int) -> None:
    if threads <= 0 or _CACHE.get("threads") == threads:
        return
    _CACHE["threads"] = threads
    from airvla_synth.render.api import set_threads

    set_threads(threads)
    import torch

    torch.set_num_threads(threads)


def produce_attempt(config, attempt_index: int, context: WorkerContext) -> AttemptOutcome:
    """Fly attempt ``attempt_index``; when accepted, render, export its shard; journal it.

    Idempotent: a journaled attempt is returned as it is. The one code path of every executor.
    """
    from airvla_synth import episode as ep
    from airvla_synth.compositing.library import load_library
    from airvla_synth.export.lerobot import write_shard
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.ply import load_ply
    from airvla_synth.stages.flown import flown_trajectory

    paths = BatchPaths.of(config)
    done = AttemptOutcome.read(paths.entry(attempt_index))
    if done is not None and (done.status != ACCEPTED or (paths.shards / str(done.shard)).is_dir()):
        return done
    _limit_threads(context.threads)
    worker = f"{os.uname().nodename}:{os.getpid()}"
    spec = _cached(f"scene:{config.scene_dir}", lambda: load_scene(config.scene_dir))
    timings: dict[str, float] = {}

    start = time.perf_counter()
    traj = flown_trajectory(config, spec, attempt_index)
    timings["trajectory"] = time.perf_counter() - start

    def finish(status: str, reason: str | None, n: int, shard: str | None) -> AttemptOutcome:
        out = AttemptOutcome(attempt_index, status, reason, n, shard, timings, worker)
        atomic_write_json(paths.entry(attempt_index), dataclasses.asdict(out))
        return out

    if traj.status != ACCEPTED:
        return finish(REJECTED, traj.reason or "rejected", 0, None)
    frames = ep.sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command, config.fps)
    if len(frames) < config.export.min_frames:
        return finish(REJECTED, f"too_short ({len(frames)} frames < export.min_frames {config.export.min_frames})",
                      len(frames), None)

    gaussians = _cached(f"splat:{context.splat_path}", lambda: load_ply(context.splat_path))
    library = _cached(f"library:{context.library_path}", lambda: load_library(context.library_path))
    views = ep.render_views(config, spec, gaussians, frames, library)
    timings.update(views.timings)

    start = time.perf_counter()
    synthesis = {"attempt_index": attempt_index, "seed": config.seed, **traj.synthesis}
    episode = ep.dataset_episode(frames, views.images, traj.task, synthesis)
    shard = paths.shard(attempt_index)
    write_shard(shard, [episode], config.export, config.resolution, config.fps,
                encoder_threads=context.threads or None)
    timings["encode"] = time.perf_counter() - start
    return finish(ACCEPTED, None, len(frames), shard.name)


def _init_worker(env: dict[str, str]) -> None:
    os.environ.update(env)


# ----------------------------------------------------------------------------- executors
class InlineExecutor:
    """Runs attempts one at a time in the driver process."""

    name = "inline"

    def __init__(self, fn: Callable, workers: int = 1):
        self.fn = fn
        self.workers = 1
        self._ready: list[tuple[int, Any]] = []

    def submit(self, attempt: int, *args) -> int:
        self._ready.append((attempt, self.fn(*args)))
        return attempt

    def wait_any(self) -> list[tuple[int, Any]]:
        ready, self._ready = self._ready, []
        return ready

    def close(self) -> None:
        pass


WORKER_PRELOAD = ["airvla_synth.episode", "airvla_synth.export.lerobot", "lerobot.datasets.lerobot_dataset",
                  "airvla_synth.render.api", "airvla_synth.randomize.synthesize"]
"""Modules the fork server imports once, so each worker starts with them loaded."""


class ProcessExecutor:
    """A pool of ``workers`` local processes forked from a fresh fork server (no inherited
    thread pools; the heavy imports are done once in the server, ``WORKER_PRELOAD``).

    A worker killed mid-attempt breaks the pool; the pool is restarted and the attempts that
    were in flight are submitted again (their partial output is discarded and redone).
    """

    name = "processes"

    def __init__(self, fn: Callable, workers: int, env: dict[str, str] | None = None, max_restarts: int = 3):
        self.fn, self.workers, self.env = fn, workers, dict(env or {})
        self.max_restarts, self.restarts = max_restarts, 0
        self._pending: dict[Any, tuple[int, tuple]] = {}
        self._pool = self._start()

    def _start(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        os.environ.update(self.env)  # the fork server inherits these
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(WORKER_PRELOAD)
        return ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker, initargs=(self.env,))

    def submit(self, attempt: int, *args) -> int:
        self._pending[self._pool.submit(self.fn, *args)] = (attempt, args)
        return attempt

    def wait_any(self) -> list[tuple[int, Any]]:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        done, _ = wait(list(self._pending), return_when=FIRST_COMPLETED)
        out = []
        broken = False
        for fut in done:
            attempt, args = self._pending.pop(fut)
            try:
                out.append((attempt, fut.result()))
            except BrokenProcessPool:
                broken = True
                self._pending[fut] = (attempt, args)
        if broken:
            if self.restarts >= self.max_restarts:
                raise RuntimeError(f"worker processes died {self.restarts + 1} times; giving up")
            self.restarts += 1
            self._pool.shutdown(wait=False, cancel_futures=True)
            retry = list(self._pending.values())
            self._pending.clear()
            clean_partials(self._paths)
            self._pool = self._start()
            for attempt, args in retry:
                self.submit(attempt, *args)
        return out

    _paths: BatchPaths | None = None

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Ray tasks on a cluster (``address``) or a local instance (``"local"``); one CPU per task.

    Ray re-runs a task whose worker died (``max_retries``). On a cluster every node needs the
    package installed and ``<work>`` on a shared filesystem (workers write shards there)."""

    name = "ray"

    def __init__(self, fn: Callable, workers: int, address: str, env: dict[str, str] | None = None):
        try:
            import ray
        except ImportError as exc:
            from airvla_synth.errors import InputError

            raise InputError(f"Ray address {address!r} given but ray is not installed "
                             "(pip install -e '.[ray]')", "command line", "--ray / batch.ray_address") from exc

        self._ray = ray
        self._owns = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "runtime_env": {"env_vars": dict(env or {})}}
            if address == "local":
                ray.init(num_cpus=workers, **kwargs)
            else:
                ray.init(address=address, **kwargs)
            self._owns = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", workers)))
        self._remote = ray.remote(num_cpus=1, max_retries=3)(fn)
        self._pending: dict[Any, int] = {}

    def submit(self, attempt: int, *args) -> int:
        self._pending[self._remote.remote(*args)] = attempt
        return attempt

    def wait_any(self) -> list[tuple[int, Any]]:
        ready, _ = self._ray.wait(list(self._pending), num_returns=1)
        return [(self._pending.pop(ref), self._ray.get(ref)) for ref in ready]

    def close(self) -> None:
        if self._owns:
            self._ray.shutdown()


def make_executor(fn: Callable, workers: int, ray_address: str | None, env: dict[str, str]):
    if ray_address:
        return RayExecutor(fn, workers, ray_address, env)
    if workers > 1:
        return ProcessExecutor(fn, workers, env)
    return InlineExecutor(fn)


# ----------------------------------------------------------------------------- the driver
@dataclass
class BatchResult:
    """The outcome of a batch run."""

    chosen: list[int]
    """Attempt indices of the dataset's episodes, in episode order."""
    outcomes: dict[int, AttemptOutcome]
    """Every journaled attempt."""
    executor: str
    workers: int
    digest: str
    seconds: float
    newly_done: int = 0
    """Attempts flown by this run (not read from the journal)."""
    newly_accepted: int = 0

    @property
    def rejected_reasons(self) -> dict[str, int]:
        return dict(Counter(_reason_key(o.reason) for o in self.outcomes.values() if o.status == REJECTED))

    def shard_paths(self, paths: BatchPaths) -> list[Path]:
        return [paths.shards / str(self.outcomes[k].shard) for k in self.chosen]


def _reason_key(reason: str | None) -> str:
    return (reason or "rejected").split(" (")[0].split(":")[0]


def clean_partials(paths: BatchPaths | None) -> None:
    """Remove hidden partial shard folders and journal temporaries left by killed processes."""
    if paths is None:
        return
    for folder in (paths.shards, paths.journal):
        if folder.is_dir():
            for p in folder.glob(".*.partial-*"):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def prepare(config, digest: str) -> BatchPaths:
    """The batch folder for ``digest``: reset when the inputs changed, partials removed."""
    paths = BatchPaths.of(config)
    if paths.root.exists() and not is_fresh(paths.root, digest):
        for folder in (paths.journal, paths.shards, paths.root / "trajectories"):
            shutil.rmtree(folder, ignore_errors=True)
    paths.journal.mkdir(parents=True, exist_ok=True)
    paths.shards.mkdir(parents=True, exist_ok=True)
    if not is_fresh(paths.root, digest):
        write_stamp(paths.root, digest)
    clean_partials(paths)
    return paths


def choose(outcomes: dict[int, AttemptOutcome], episodes: int, upto: int) -> list[int] | None:
    """The first ``episodes`` accepted attempts if every attempt before the last of them is done."""
    accepted = []
    for k in range(upto):
        o = outcomes.get(k)
        if o is None:
            return None
        if o.status == ACCEPTED:
            accepted.append(k)
            if len(accepted) == episodes:
                return accepted
    return None


def _collapse(config, outcomes: dict[int, AttemptOutcome], accepted: int):
    """The trajectories stage's error for a collapsed acceptance rate (InputError naming the config key)."""
    from types import SimpleNamespace

    from airvla_synth.randomize.synthesize import collapse_error

    flown = [SimpleNamespace(accepted=o.status == ACCEPTED, reason=_reason_key(o.reason)) for o in outcomes.values()]
    return collapse_error(config, flown, accepted)


def run_batch(config, splat_path: Path, library_path: Path, workers: int | None = None,
              ray_address: str | None = None, progress: bool = True) -> BatchResult:
    """Produce the first ``config.episodes`` accepted attempts' shards (resuming a journal)."""
    from tqdm import tqdm

    start = time.perf_counter()
    workers = workers or config.batch.workers
    ray_address = ray_address if ray_address is not None else config.batch.ray_address
    digest = batch_digest(config, splat_path, library_path)
    paths = prepare(config, digest)
    outcomes = read_journal(paths)
    n_cores = os.cpu_count() or 1
    threads = config.batch.worker_threads or max(1, n_cores // max(1, workers))
    context = WorkerContext(str(Path(splat_path).resolve()), str(Path(library_path).resolve()), threads)
    max_attempts = math.ceil(config.episodes * config.randomize.max_attempts_factor)
    chosen = choose(outcomes, config.episodes, max_attempts)
    newly = newly_accepted = 0
    executor = None
    if chosen is None:
        # read by workers at start-up; numba's thread count is set in the worker (`_limit_threads`), never via
        # NUMBA_NUM_THREADS, which numba refuses to see change in a process whose threads are running
        env = {"OMP_WAIT_POLICY": "PASSIVE", "HF_HUB_OFFLINE": "1", "SVT_LOG": "1",
               "OMP_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": str(threads)}
        executor = make_executor(produce_attempt, workers, ray_address, env)
        if isinstance(executor, ProcessExecutor):
            executor._paths = paths
        in_flight: set[int] = set()
        next_attempt = 0
        bar = tqdm(total=config.episodes, desc="episodes", unit="ep", disable=not progress)

        def accepted_count(below: int = max_attempts) -> int:
            return sum(o.status == ACCEPTED for k, o in outcomes.items() if k < below)

        bar.update(min(config.episodes, accepted_count()))
        try:
            while True:
                chosen = choose(outcomes, config.episodes, max_attempts)
                if chosen is not None:
                    break
                capacity = executor.workers * config.batch.in_flight_per_worker
                while (len(in_flight) < capacity and next_attempt < max_attempts
                       and accepted_count(next_attempt) + len(in_flight) < config.episodes):
                    if next_attempt not in outcomes:
                        executor.submit(next_attempt, config, next_attempt, context)
                        in_flight.add(next_attempt)
                    next_attempt += 1
                if not in_flight:
                    if next_attempt >= max_attempts:
                        raise _collapse(config, outcomes, accepted_count())
                    continue
                for attempt, outcome in executor.wait_any():
                    in_flight.discard(attempt)
                    outcomes[attempt] = outcome
                    newly += 1
                    newly_accepted += outcome.status == ACCEPTED
                    if outcome.status == ACCEPTED and accepted_count() <= config.episodes:
                        bar.update(1)
        finally:
            bar.close()
            executor.close()
    name = executor.name if executor is not None else "none (all journaled)"
    n_workers = executor.workers if executor is not None else workers
    return BatchResult(chosen, outcomes, name, n_workers, digest, time.perf_counter() - start, newly, newly_accepted)
