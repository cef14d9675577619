"""The episodes stage: accepted attempts rendered and written as one-episode shard datasets.

Every executor (`airvla_synth.batch.executors`: in the driver, a local process pool, Ray) runs the
same function, `produce_attempt(config, attempt_index, context)`: fly attempt k (its randomness
comes from (seed, k) only, `airvla_synth.randomize.attempt`) or reuse its files, and if it is
accepted sample the states at the frame instants, render and composite its views
(`airvla_synth.episode`) and write a one-episode *shard* dataset ``<work>/batch/shards/episode_<k>/``
(built in a hidden folder, renamed when finalized). Its journal entry
``<work>/batch/journal/attempt_<k>.json`` is written last, so an attempt is done exactly when its
entry exists; a process killed at any moment leaves at most a hidden partial folder, which the next
run removes and redoes. The attempts are issued in order (`airvla_synth.batch.ordered`) and the
dataset holds the first ``episodes`` accepted ones, whatever the number of workers.

**Ray** (``batch.ray_address``): no folder is shared with the workers, so a cluster of machines with
local disks works. The driver puts what every attempt reads into Ray's object store once per run
(`ShippedInputs`: the scene spec, the seed flights, the splat and gripper library files' bytes, the
``export.match`` dataset's meta and data) and sends each attempt the trajectory files it already has for
it (from the trajectories stage or an interrupted run); the worker (`produce_shipped_attempt`) builds the
attempt in a temporary folder of its own and returns the files it made (`ShippedAttempt`: relative path
-> bytes, the shard's and the trajectory's); the driver (`receive_attempt`) writes them into
``<work>/batch`` and then the journal entry, so the journal and resume work as above (a driver killed
mid-run loses only the attempts in flight).

``<work>/batch/`` is a resumable stage folder (`airvla_synth.artifacts.run_stage`): its stamp holds
the digest of everything an episode depends on (config sections, scene spec, splat and gripper
library bytes, and the code that flies, renders, composites and writes an episode); when it changes
the folder is emptied and every episode redone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from airvla_synth import episode as ep
from airvla_synth.appearance.look import draw_look, noise_rng
from airvla_synth.artifacts import (
    StageInputs,
    StageResult,
    atomic_write_bytes,
    atomic_write_json,
    clean_partials,
    file_digest,
    inputs_digest,
    read_stamp,
    read_tree,
    run_stage,
    write_files,
    write_tree,
)
from airvla_synth.batch.executors import ProcessExecutor, make_executor, ray_node_id
from airvla_synth.batch.ordered import run_in_order
from airvla_synth.batch.plan import plan_workers
from airvla_synth.compositing.library import LIBRARY_FILE, load_library
from airvla_synth.errors import InputError
from airvla_synth.export.lerobot import EpisodeVideos, write_shard
from airvla_synth.export.schema import dataset_schema
from airvla_synth.randomize.acceptance import AttemptStatus, RejectReason, reason_key
from airvla_synth.randomize.attempt import fly_attempt
from airvla_synth.randomize.plans import gate_move
from airvla_synth.randomize.seeds import SeedFlight, load_seed_flights
from airvla_synth.randomize.trajectory_files import (
    FlownTrajectory,
    episode_stem,
    read_attempt,
    rejected_path,
    write_attempt,
)
from airvla_synth.render.api import set_threads
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.splats.edit import ObjectMover
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.ply import load_ply, read_header
from airvla_synth.stages.trajectories import (
    STAGE_DIR as TRAJECTORIES_DIR,
)
from airvla_synth.stages.trajectories import (
    collapse_error,
    max_attempts,
    trajectories_stage_digest,
    trajectory_inputs,
)

BATCH_DIR = "batch"
CODE = ("airvla_synth.episode", "airvla_synth.export.lerobot", "airvla_synth.randomize.attempt",
        "airvla_synth.splats.edit",
        "airvla_synth.randomize.trajectory_files", "airvla_synth.export.video", "airvla_synth.appearance.look")
"""The library an episode runs through (flight, frames, renders, compositing, schema, writer)."""
WORKER_PRELOAD = ("airvla_synth.stages.episodes", "lerobot.datasets.lerobot_dataset")
"""Modules the fork server imports once, so each worker starts with them loaded."""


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

    @property
    def trajectories(self) -> Path:
        return self.root / "trajectories"

    def entry(self, attempt: int) -> Path:
        return self.journal / f"attempt_{attempt:06d}.json"

    def shard(self, attempt: int) -> Path:
        return self.shards / f"episode_{attempt:06d}"

    def clean(self) -> None:
        """Remove the partial shards and files that killed processes left."""
        for folder in (self.shards, self.journal, self.trajectories, self.trajectories / "rejected"):
            clean_partials(folder)

    @staticmethod
    def of(config) -> BatchPaths:
        return BatchPaths(config.work_path / BATCH_DIR)


@dataclass(frozen=True)
class AttemptOutcome:
    """What one attempt produced (its journal entry)."""

    attempt_index: int
    status: str
    """"accepted" or "rejected" (`AttemptStatus`)."""
    reason: str | None
    num_frames: int
    shard: str | None
    """Shard folder name under ``batch/shards`` (accepted attempts)."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds: trajectory, render, composite, encode."""
    worker: str = ""
    """``<host name>:<pid>`` of the process that ran the attempt."""
    node: str = ""
    """The Ray node id (hex) of that process (`ray_node_id`); "" when it ran without Ray (in the driver, a
    local process pool) and in entries written before this field existed."""

    @property
    def accepted(self) -> bool:
        return self.status == AttemptStatus.ACCEPTED

    @staticmethod
    def read(path: Path) -> AttemptOutcome | None:
        try:
            return AttemptOutcome(**json.loads(path.read_text()))
        except (OSError, ValueError, TypeError):
            return None


def read_journal(paths: BatchPaths) -> dict[int, AttemptOutcome]:
    """Completed attempts: index -> outcome (an accepted entry whose shard is missing is dropped)."""
    out: dict[int, AttemptOutcome] = {}
    if not paths.journal.is_dir():
        return out
    for p in sorted(paths.journal.glob("attempt_*.json")):
        o = AttemptOutcome.read(p)
        if o is None or (o.accepted and not (paths.shards / str(o.shard)).is_dir()):
            continue
        out[o.attempt_index] = o
    return out


def rejected_reasons(outcomes: dict[int, AttemptOutcome]) -> dict[str, int]:
    """Rejected attempts counted by reason (without the detail: ``collision:gate`` -> ``collision``)."""
    return dict(Counter(reason_key(o.reason) for o in outcomes.values() if not o.accepted))


# ----------------------------------------------------------------------------- inputs
def episode_inputs(config, spec: SceneSpec, splat_path: Path, library_path: Path) -> StageInputs:
    """Everything one episode's bytes depend on: what its flight depends on (seed flight files included),
    plus resolution, fps, rendering, compositing and export sections (and a matched
    dataset's schema), the splat and gripper library files and the code that renders and writes it (not the
    episode count, workers, threads or ``export.merge_with``)."""
    render = dataclasses.asdict(config.render)
    flight = trajectory_inputs(config, spec)
    export = dataclasses.asdict(config.export)
    export.pop("merge_with")  # what a later stage merges the dataset with, not the episodes
    matched = (dataset_schema(config.export).summary(),) if config.export.match else ()
    return StageInputs(values=(*flight.values, config.resolution, config.fps, render, config.compositing,
                               export, *matched), files=(*flight.files, Path(splat_path), Path(library_path)),
                       code=flight.code + CODE)


# ----------------------------------------------------------------------------- the worker
@dataclass(frozen=True)
class WorkerContext:
    """What a worker needs besides the config: the splat and gripper library paths, threads, and the
    trajectories stage's folder when its files may be reused."""

    splat_path: str
    library_path: str
    threads: int
    trajectories: str | None = None
    encode_during_render: bool = True
    """A camera's video encoder starts as soon as its images are final, while the other cameras render
    (the same bytes either way); off only to measure what the overlap gains (`bench/pipeline.py`)."""


_CACHE: dict[str, Any] = {}


def _cached(key: str, make: Callable[[], Any]) -> Any:
    if key not in _CACHE:
        _CACHE[key] = make()
    return _CACHE[key]


def episode_room(spec: SceneSpec, gaussians: Gaussians, gate_pose: dict | None) -> Gaussians:
    """The room an episode is rendered in: ``gaussians`` with the gate's Gaussians (`select_object`, found once
    per splat) moved to the episode's gate pose (`randomize.plans.gate_pose_draw` record; None: as it is)."""
    if not gate_pose:
        return gaussians
    mover = _cached(f"gate-mover:{id(gaussians)}", lambda: ObjectMover(gaussians, spec, "gate"))
    return mover.moved(gate_move(gate_pose))


def _limit_threads(threads: int) -> None:
    if threads <= 0 or _CACHE.get("threads") == threads:
        return
    _CACHE["threads"] = threads
    set_threads(threads)
    torch.set_num_threads(threads)


def copy_reused_attempt(reuse: Path, folder: Path, attempt_index: int) -> bool:
    """Copy attempt ``attempt_index``'s files from the trajectories stage's folder ``reuse`` into ``folder``;
    False when it has none."""
    copied = False
    stem = episode_stem(reuse, attempt_index)
    for src, dst in ((stem.with_suffix(".npz"), episode_stem(folder, attempt_index).with_suffix(".npz")),
                     (stem.with_suffix(".json"), episode_stem(folder, attempt_index).with_suffix(".json")),
                     (rejected_path(reuse, attempt_index), rejected_path(folder, attempt_index))):
        if src.is_file():
            atomic_write_bytes(dst, src.read_bytes())
            copied = True
    return copied


def flown_trajectory(config, spec: SceneSpec, attempt_index: int, folder: Path, reuse: Path | None,
                     flights: tuple[SeedFlight, ...] | None = None) -> FlownTrajectory:
    """Attempt ``attempt_index`` from ``folder``, else copied from the trajectories stage's ``reuse``
    folder, else flown (around ``flights``, None: the config's seed flights read here) and written into
    ``folder``; read back."""
    done = read_attempt(folder, attempt_index)
    if done is not None:
        return done
    if reuse is None or not copy_reused_attempt(reuse, folder, attempt_index):
        write_attempt(folder, fly_attempt(config.attempt, spec, attempt_index, flights=flights), config.attempt, spec)
    traj = read_attempt(folder, attempt_index)
    if traj is None:
        raise RuntimeError(f"attempt {attempt_index}: trajectory files missing under {folder} after writing them")
    return traj


def produce_attempt(config, attempt_index: int, context: WorkerContext) -> AttemptOutcome:
    """Fly attempt ``attempt_index``; when accepted, render, export its shard; journal it.

    Idempotent: a journaled attempt is returned as it is. The one code path of every executor (a Ray
    worker runs it in a folder of its own, `produce_shipped_attempt`).
    """
    spec = _cached(f"scene:{config.scene_dir}", lambda: load_scene(config.scene_dir))
    return _produce(config, attempt_index, context, BatchPaths.of(config), spec, None,
                    gaussians=lambda: _cached(f"splat:{context.splat_path}", lambda: load_ply(context.splat_path)),
                    library=lambda: _cached(f"library:{context.library_path}",
                                            lambda: load_library(context.library_path)))


def _produce(config, attempt_index: int, context: WorkerContext, paths: BatchPaths, spec: SceneSpec,
             flights: tuple[SeedFlight, ...] | None, gaussians: Callable, library: Callable) -> AttemptOutcome:
    """`produce_attempt` into ``paths`` with the scene, seed flights (None: read from the config's files)
    and the splat and gripper library (loaded when first called) given."""
    done = AttemptOutcome.read(paths.entry(attempt_index))
    if done is not None and (not done.accepted or (paths.shards / str(done.shard)).is_dir()):
        return done
    _limit_threads(context.threads)
    worker, node = f"{os.uname().nodename}:{os.getpid()}", ray_node_id()
    timings: dict[str, float] = {}

    start = time.perf_counter()
    reuse = Path(context.trajectories) if context.trajectories else None
    traj = flown_trajectory(config, spec, attempt_index, paths.trajectories, reuse, flights)
    timings["trajectory"] = time.perf_counter() - start

    def finish(status: str, reason: str | None, n: int, shard: str | None) -> AttemptOutcome:
        out = AttemptOutcome(attempt_index, status, reason, n, shard, timings, worker, node)
        atomic_write_json(paths.entry(attempt_index), dataclasses.asdict(out))
        return out

    if not traj.accepted:
        return finish(AttemptStatus.REJECTED, traj.reason or RejectReason.SOLVER_FAILURE, 0, None)
    frames = ep.sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command, config.fps,
                              setpoint=traj.setpoint)
    if len(frames) < config.export.min_frames:
        return finish(AttemptStatus.REJECTED, f"{RejectReason.TOO_SHORT} ({len(frames)} frames < export.min_frames "
                      f"{config.export.min_frames})", len(frames), None)

    shard = paths.shard(attempt_index)
    timings.update(write_episode_shard(config, spec, attempt_index, traj, frames, shard, gaussians(), library(),
                                       context.threads, context.encode_during_render))
    return finish(AttemptStatus.ACCEPTED, None, len(frames), shard.name)


def write_episode_shard(config, spec: SceneSpec, attempt_index: int, traj: FlownTrajectory, frames: ep.FrameStates,
                        shard: Path, gaussians: Gaussians, library, threads: int = 0,
                        encode_during_render: bool = True) -> dict[str, float]:
    """Render ``frames`` of the flown ``traj`` (attempt ``attempt_index``: its look, sensor noise and gate pose)
    and write them as the one-episode shard dataset ``shard``: the views (`episode.render_views`, the gripper
    composited), the states and the actions naming ``frames.setpoint`` (`episode.dataset_episode`), in the
    config's dataset schema. The one render + export path of an episode (the batch's and ``dagger``'s); returns
    the seconds of render, composite and encode."""
    layout = dataset_schema(config.export, config.image_size)
    videos = EpisodeVideos(shard, config.export, config.resolution, config.fps, threads or None) \
        if encode_during_render else None
    look = draw_look(config.randomize.appearance, config.seed, attempt_index) \
        if config.randomize.appearance.enabled else None
    sensor = None if look is None else (
        lambda cam, img: look.apply(img, noise_rng(config.seed, attempt_index, cam)))
    views = ep.render_views(config.render, config.compositing, spec if look is None else look.rig_spec(spec),
                            episode_room(spec, gaussians, (traj.synthesis.get("draws") or {}).get("gate_pose")),
                            frames, library, layout.image_sizes,
                            on_view=videos.start if videos is not None else None, sensor=sensor)
    timings = dict(views.timings)
    start = time.perf_counter()
    synthesis = {"attempt_index": attempt_index, "seed": config.seed, **traj.synthesis,
                 **(look.record() if look is not None else {})}
    episode = ep.dataset_episode(frames, views.images, traj.task, synthesis, layout)
    write_shard(shard, [episode], config.export, config.resolution, config.fps,
                encoder_threads=threads or None, started=[videos])
    timings["encode"] = time.perf_counter() - start
    return timings


# ----------------------------------------------------------------------------- Ray: no shared folder
@dataclass(frozen=True)
class ShippedInputs:
    """What every attempt of a Ray run reads, sent through the object store once per run (the worker
    never opens a path of the driver's): the scene spec, the seed flights (loaded by the driver), the
    splat and gripper library files' bytes, ``export.match``'s dataset without its videos (``meta/`` and
    ``data/``, relative path -> bytes; {} without a match: what its schema is read from) and a digest of
    them all (the worker's cache key)."""

    spec: SceneSpec
    flights: tuple[SeedFlight, ...]
    splat_name: str
    splat: bytes
    library_name: str
    library: bytes
    matched: dict[str, bytes]
    digest: str

    @staticmethod
    def of(config, spec: SceneSpec, splat_path: Path, library_path: Path) -> ShippedInputs:
        splat, library = Path(splat_path), Path(library_path)
        if library.is_dir():
            library = library / LIBRARY_FILE
        for path, field_name in ((splat, "splat"), (library, "gripper library")):
            if not path.is_file():
                raise InputError(f"{field_name} file not found", path)
        matched: dict[str, bytes] = {}
        if config.export.match:
            root = Path(config.export.match)
            matched = {f"{part}/{name}": data for part in ("meta", "data")
                       for name, data in read_tree(root / part).items()}
        digest = inputs_digest(file_digest(splat), file_digest(library), sorted(matched),
                               [hashlib.sha256(data).hexdigest() for _, data in sorted(matched.items())])
        flights = load_seed_flights(config.seeds, spec, config.randomize, config.dynamics)
        return ShippedInputs(spec, flights, splat.name, splat.read_bytes(), library.name, library.read_bytes(),
                             matched, digest)

    def config_here(self, config):
        """``config`` with ``export.match`` pointing at this process's copy of the matched dataset (kept for
        the process's life), or as it is without a match."""
        if not self.matched:
            return config

        def unpack() -> tempfile.TemporaryDirectory:
            folder = _worker_temp_dir("airvla_synth_match_")
            write_files(folder.name, self.matched)
            return folder

        local = _cached(f"match:{self.digest}", unpack).name
        return dataclasses.replace(config, export=dataclasses.replace(config.export, match=local))


@dataclass(frozen=True)
class ShippedAttempt:
    """What a Ray worker sends back: the outcome and the files it wrote (POSIX path relative to the batch
    folder -> bytes: ``shards/episode_<k>/...`` of an accepted attempt, ``trajectories/...`` of a newly
    flown one). The journal entry is the driver's to write (`receive_attempt`)."""

    outcome: AttemptOutcome
    files: dict[str, bytes]


def attempt_files(paths: BatchPaths, reuse: Path | None, attempt_index: int) -> dict[str, bytes]:
    """The trajectory files of attempt ``attempt_index`` the driver already has, relative to the batch folder:
    ``batch/trajectories``' (an interrupted run's), after copying in the trajectories stage's from ``reuse``
    when it has none (what `flown_trajectory` does on a local worker); {} when the attempt is still to fly."""
    folder = paths.trajectories
    if read_attempt(folder, attempt_index) is None and reuse is not None:
        copy_reused_attempt(reuse, folder, attempt_index)
    stem = episode_stem(folder, attempt_index)
    found = (stem.with_suffix(".npz"), stem.with_suffix(".json"), rejected_path(folder, attempt_index))
    return {f"trajectories/{p.relative_to(folder).as_posix()}": p.read_bytes() for p in found if p.is_file()}


WORKER_TEMP_PREFIXES = ("airvla_synth_attempt_", "airvla_synth_input_", "airvla_synth_match_")
"""Temporary folders a Ray worker builds in, named ``<prefix><pid>_<random>`` in the node's temp dir."""


def sweep_dead_workers_folders(temp_dir: str | Path | None = None) -> list[Path]:
    """Remove the `WORKER_TEMP_PREFIXES` folders in ``temp_dir`` (None: the system's) whose worker
    process is gone (killed mid-attempt: SIGKILL or a lost node skips the folder's cleanup); a folder
    of a live process, or of a pid this user may not signal, is kept. Returns the removed folders."""
    removed = []
    root = Path(temp_dir or tempfile.gettempdir())
    for path in root.iterdir() if root.is_dir() else ():
        prefix = next((p for p in WORKER_TEMP_PREFIXES if path.name.startswith(p)), None)
        pid = path.name[len(prefix):].partition("_")[0] if prefix else ""
        if not pid.isdigit() or not path.is_dir():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
        except PermissionError:   # alive, another user's
            pass
    return removed


def _worker_temp_dir(prefix: str) -> tempfile.TemporaryDirectory:
    """A temporary folder of this worker process (``<prefix><pid>_...``); the first call of a process
    also sweeps the folders dead workers left (`sweep_dead_workers_folders`)."""
    if not _CACHE.get("swept"):
        _CACHE["swept"] = True
        sweep_dead_workers_folders()
    return tempfile.TemporaryDirectory(prefix=f"{prefix}{os.getpid()}_")


def _from_bytes(loader: Callable[[Path], Any], name: str, data: bytes) -> Any:
    with _worker_temp_dir("airvla_synth_input_") as tmp:
        path = Path(tmp) / name
        path.write_bytes(data)
        return loader(path)


def produce_shipped_attempt(config, attempt_index: int, context: WorkerContext, inputs: ShippedInputs,
                            given: dict[str, bytes]) -> ShippedAttempt:
    """`produce_attempt` on a Ray worker that shares no folder with the driver: the attempt is built in a
    temporary folder of the worker's own (seeded with the ``given`` trajectory files), from ``inputs``
    (splat and library parsed once per worker process, ``export.match`` read from the copy sent;
    ``context`` names no path); its new files are returned as bytes."""
    config = inputs.config_here(config)
    with _worker_temp_dir("airvla_synth_attempt_") as tmp:
        paths = BatchPaths(Path(tmp) / BATCH_DIR)
        write_files(paths.root, given)
        outcome = _produce(config, attempt_index, context, paths, inputs.spec, inputs.flights,
                           gaussians=lambda: _cached(f"splat:{inputs.digest}",
                                                     lambda: _from_bytes(load_ply, inputs.splat_name, inputs.splat)),
                           library=lambda: _cached(f"library:{inputs.digest}", lambda: _from_bytes(
                               load_library, inputs.library_name, inputs.library)))
        files = {k: v for k, v in read_tree(paths.root).items()
                 if not k.startswith("journal/") and given.get(k) != v}
    return ShippedAttempt(outcome, files)


def receive_attempt(paths: BatchPaths, shipped: ShippedAttempt) -> AttemptOutcome:
    """Write what a Ray worker sent back into ``paths`` (trajectory files, then the shard folder, atomically),
    then its journal entry, last (as `produce_attempt` does); returns the outcome."""
    outcome = shipped.outcome
    write_files(paths.root, {k: v for k, v in shipped.files.items() if k.startswith("trajectories/")})
    if outcome.accepted:
        prefix = f"shards/{outcome.shard}/"
        shard = {k[len(prefix):]: v for k, v in shipped.files.items() if k.startswith(prefix)}
        if not shard:
            raise RuntimeError(f"attempt {outcome.attempt_index}: accepted but its worker sent no shard files")
        write_tree(paths.shards / str(outcome.shard), shard)
    atomic_write_json(paths.entry(outcome.attempt_index), dataclasses.asdict(outcome))
    return outcome


# ----------------------------------------------------------------------------- the stage
def episodes_stage(config, splat_path: Path, library_path: Path, workers: int | None = None,
                   ray_address: str | None = None, progress: bool = True,
                   encode_during_render: bool = True) -> StageResult:
    """Produce the first ``config.episodes`` accepted attempts' shards, resuming the journal.

    ``workers`` / ``ray_address`` override ``config.batch`` (workers 0 = auto: `plan_workers` picks the
    local processes and threads from the cores, the memory and the splat's size). The summary holds the
    chosen attempts (``chosen``, in episode order), the executor, the plan (``plan``: processes x threads
    and why) and how many attempts this call ran. ``encode_during_render``: see `WorkerContext`."""
    spec = load_scene(config.scene)
    # bad seed flights fail here, before any worker starts
    load_seed_flights(config.seeds, spec, config.randomize, config.dynamics)
    paths = BatchPaths.of(config)
    workers = config.batch.workers if workers is None else workers
    ray_address = ray_address if ray_address is not None else config.batch.ray_address
    cap = max_attempts(config)

    def build(root: Path) -> dict:
        start = time.perf_counter()
        paths.journal.mkdir(parents=True, exist_ok=True)
        paths.shards.mkdir(parents=True, exist_ok=True)
        paths.clean()
        plan = plan_workers(workers if not ray_address else 1, config.batch.worker_threads,
                            read_header(splat_path).element("vertex").count, tasks=config.episodes)
        n_local, threads = plan.processes, plan.threads
        stage = config.work_path / TRAJECTORIES_DIR
        reuse = str(stage) if read_stamp(stage).get("inputs") == trajectories_stage_digest(config, spec) else None
        context = WorkerContext(str(Path(splat_path).resolve()), str(Path(library_path).resolve()), threads, reuse,
                                encode_during_render)
        done = read_journal(paths)
        # read by workers at start-up; numba's thread count is set in the worker (`_limit_threads`), never via
        # NUMBA_NUM_THREADS, which numba refuses to see change in a process whose threads are running
        env = {"OMP_WAIT_POLICY": "PASSIVE", "HF_HUB_OFFLINE": "1", "SVT_LOG": "1",
               "OMP_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": str(threads)}
        if ray_address:  # nothing shared but the object store (module docstring)
            inputs = ShippedInputs.of(config, spec, splat_path, library_path)
            reuse_path = Path(reuse) if reuse else None
            context = WorkerContext("", "", threads, None, encode_during_render)  # opens none of the driver's paths
            executor = make_executor(produce_shipped_attempt, workers, ray_address, env,
                                     receive=lambda shipped: receive_attempt(paths, shipped))
            task_args = lambda k: (config, k, context, inputs, attempt_files(paths, reuse_path, k))  # noqa: E731
        else:
            executor = make_executor(produce_attempt, n_local, None, env, preload=WORKER_PRELOAD,
                                     on_restart=paths.clean)
            task_args = lambda k: (config, k, context)  # noqa: E731
        try:
            run = run_in_order(executor, task_args, config.episodes, cap,
                               accepted=lambda o: o.accepted, done=done,
                               in_flight_per_worker=config.batch.in_flight_per_worker, progress=progress)
        finally:
            executor.close()
        if run.chosen is None:
            reasons = Counter(reason_key(o.reason) for o in run.outcomes.values() if not o.accepted)
            raise collapse_error(config, reasons, sum(o.accepted for o in run.outcomes.values()), len(run.outcomes))
        new = [o for k, o in run.outcomes.items() if k not in done]
        return {"chosen": run.chosen, "executor": executor.name if run.ran else "none (all journaled)",
                "workers": executor.workers, "plan": "ray" if ray_address else plan.describe(),
                "ran": run.ran, "accepted_now": sum(o.accepted for o in new),
                "frames": sum(run.outcomes[k].num_frames for k in run.chosen), "seconds": time.perf_counter() - start,
                "process_restarts": executor.restarts if isinstance(executor, ProcessExecutor) else 0}

    return run_stage("episodes", paths.root, episode_inputs(config, spec, splat_path, library_path), build,
                     resumable=True, goal=config.episodes)


def shard_paths(config, result: StageResult) -> list[Path]:
    """The chosen shards of an episodes-stage result, in episode order."""
    paths = BatchPaths.of(config)
    return [paths.shard(k) for k in result.summary["chosen"]]


def require_trajectories(config) -> None:
    """InputError unless the trajectories stage is up to date for ``config`` (the ``export`` command
    renders its episodes without flying new ones)."""
    spec = load_scene(config.scene)
    stage = config.work_path / TRAJECTORIES_DIR
    if read_stamp(stage).get("inputs") != trajectories_stage_digest(config, spec):
        raise InputError("no up-to-date trajectories for this config: run `airvla-synth trajectories` first "
                         "(or `airvla-synth run` for every stage)", stage)
