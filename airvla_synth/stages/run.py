"""``airvla-synth run``: every stage end to end, each skipped when its inputs are unchanged.

Stages, in order (each timed for the report):

1. ``capture``, ``colmap`` (capture scenes without a ``splat`` override:
   `scene.capture.make_capture`, `scene.colmap.make_colmap`) and ``splat``:
   `airvla_synth.stages.splat.scene_splat_path` (procedural, a PLY, or training from the
   COLMAP model), each with its own skip stamp;
2. ``gripper_library``: `airvla_synth.stages.gripper_library.build_gripper_library`;
3. ``episodes``: `airvla_synth.stages.episodes.run_batch` (trajectories, renders, compositing
   and one shard dataset per accepted attempt, over the driver / processes / Ray, resumable);
4. ``merge``: the chosen shards merged into ``<work>/dataset`` (`merge.merge_datasets`),
   skipped when ``dataset/stage.json`` names the same shards and inputs;
5. ``report``: ``<work>/report.json`` and PNGs (`airvla_synth.stages.report`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from airvla_synth.artifacts import inputs_digest, is_fresh, write_stamp


@dataclass
class RunResult:
    """Where a run's outputs are and how long each stage took (s)."""

    dataset: Path
    report: Path
    episodes: int
    frames: int
    attempts: int
    rejected: dict[str, int]
    stage_seconds: dict[str, float] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    executor: str = ""
    workers: int = 1


def dataset_path(config) -> Path:
    return config.work_path / "dataset"


def merge_stage(config, batch, paths) -> tuple[Path, bool]:
    """Merge the chosen shards into ``<work>/dataset``; returns (path, skipped)."""
    from airvla_synth.export.merge import merge_datasets

    out = dataset_path(config)
    digest = inputs_digest("dataset", batch.digest, batch.chosen, config.export.repo_id)
    if is_fresh(out, digest):
        return out, True
    merge_datasets(batch.shard_paths(paths), out, config.export.repo_id)
    write_stamp(out, digest, attempts=batch.chosen)
    return out, False


def run_pipeline(config, workers: int | None = None, ray_address: str | None = None, progress: bool = True,
                 report: bool = True) -> RunResult:
    """Run every stage for ``config``; ``workers`` / ``ray_address`` override ``config.batch``."""
    from airvla_synth.compositing.library import LIBRARY_FILE
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.stages.episodes import BatchPaths, run_batch
    from airvla_synth.stages.gripper_library import build_gripper_library
    from airvla_synth.stages.splat import scene_splat_path

    seconds: dict[str, float] = {}
    skipped: list[str] = []

    if not config.splat and load_scene(config.scene_dir).splat.kind == "capture":
        from airvla_synth.reconstruct.capture import make_capture
        from airvla_synth.reconstruct.colmap import make_colmap

        start = time.perf_counter()
        _, ran = make_capture(config, progress=progress)
        seconds["capture"] = time.perf_counter() - start
        if not ran:
            skipped.append("capture")
        start = time.perf_counter()
        _, _, ran = make_colmap(config, progress=progress)
        seconds["colmap"] = time.perf_counter() - start
        if not ran:
            skipped.append("colmap")
    start = time.perf_counter()
    splat = Path(scene_splat_path(config))
    seconds["splat"] = time.perf_counter() - start

    start = time.perf_counter()
    library_dir, library_report = build_gripper_library(config, progress=progress)
    seconds["gripper_library"] = time.perf_counter() - start
    if library_report.get("skipped"):
        skipped.append("gripper_library")

    start = time.perf_counter()
    batch = run_batch(config, splat, Path(library_dir) / LIBRARY_FILE, workers=workers, ray_address=ray_address,
                      progress=progress)
    seconds["episodes"] = time.perf_counter() - start
    if batch.newly_done == 0:
        skipped.append("episodes")

    start = time.perf_counter()
    paths = BatchPaths.of(config)
    dataset, merge_skipped = merge_stage(config, batch, paths)
    seconds["merge"] = time.perf_counter() - start
    if merge_skipped:
        skipped.append("merge")

    frames = sum(batch.outcomes[k].num_frames for k in batch.chosen)
    result = RunResult(dataset=dataset, report=config.work_path / "report.json", episodes=len(batch.chosen),
                       frames=frames, attempts=max(batch.chosen) + 1 if batch.chosen else 0,
                       rejected=batch.rejected_reasons, stage_seconds=seconds, skipped=skipped,
                       executor=batch.executor, workers=batch.workers)
    if report:
        from airvla_synth.stages.report import write_report

        start = time.perf_counter()
        seconds["report"] = 0.0
        write_report(config, result, batch, splat, Path(library_dir))
        seconds["report"] = time.perf_counter() - start
    return result
