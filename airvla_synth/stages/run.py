"""``run``: every stage end to end, each skipped when its inputs are unchanged.

1. the room (`airvla_synth.stages.room.room_splat`): ``capture``, ``colmap`` (a capture scene, or any scene
   given ``capture=``, without a ``splat`` override) and ``splat``
   (`airvla_synth.stages.splat`: procedural, a PLY, or training from the COLMAP model);
   then ``scene_check`` (`airvla_synth.stages.scene_check`: the scene spec against that splat; a
   disagreeing spec stops the run with exit status 2 naming the field; ``scene_check.enabled: false``
   skips it);
2. ``gripper_library`` (`airvla_synth.stages.gripper_library`);
   ``seeds`` when the run has seed flights (`airvla_synth.stages.seeds`: their fits and ``seeds.png``; a bad
   seed flight stops the run here);
3. ``episodes`` (`airvla_synth.stages.episodes`: trajectories, renders, compositing and one shard
   dataset per accepted attempt, over the driver / processes / Ray, resumable);
4. ``merge``: the chosen shards merged into ``<work>/dataset`` (`airvla_synth.stages.merge`), and
   with ``export.merge_with`` ``training_set``: the real dataset and it merged into ``<work>/training_set``;
5. ``report``: ``<work>/report/`` (``report.json`` and PNGs, `airvla_synth.stages.report`); ``report.json`` is
   then published at ``<work>/report.json``.
"""

from __future__ import annotations

import time

from airvla_synth.artifacts import StageResult
from airvla_synth.export.schema import dataset_schema
from airvla_synth.randomize.seeds import seed_sources
from airvla_synth.scene.spec import load_scene
from airvla_synth.stages.episodes import BatchPaths, episodes_stage, read_journal, rejected_reasons, shard_paths
from airvla_synth.stages.gripper_library import gripper_library_stage, library_path
from airvla_synth.stages.merge import merge_stage, training_set_stage
from airvla_synth.stages.report import RunResult, publish_report, report_path, report_stage
from airvla_synth.stages.room import room_splat
from airvla_synth.stages.seeds import seeds_stage


def run_pipeline(config, workers: int | None = None, ray_address: str | None = None, progress: bool = True,
                 report: bool = True) -> RunResult:
    """Run every stage for ``config``; ``workers`` / ``ray_address`` override ``config.batch``."""
    seconds: dict[str, float] = {}
    results: dict[str, StageResult] = {}

    def timed(name: str, fn) -> StageResult:
        start = time.perf_counter()
        results[name] = out = fn()
        seconds[name] = time.perf_counter() - start
        return out

    splat = room_splat(config, progress, timed)  # capture, colmap, splat, scene_check
    library = library_path(timed("gripper_library", lambda: gripper_library_stage(config, progress=progress)))
    if seed_sources(config.seeds, load_scene(config.scene)):
        timed("seeds", lambda: seeds_stage(config))
    episodes = timed("episodes", lambda: episodes_stage(config, splat, library, workers, ray_address, progress))
    dataset = timed("merge", lambda: merge_stage(config, shard_paths(config, episodes))).path
    training_set = None
    if config.export.merge_with:
        training_set = timed("training_set", lambda: training_set_stage(config, dataset)).path

    ran_episodes = episodes.ran and episodes.summary.get("ran", 0) > 0
    skipped = [name for name, r in results.items() if not (ran_episodes if name == "episodes" else r.ran)]
    chosen = list(episodes.summary["chosen"])
    outcomes = read_journal(BatchPaths.of(config))
    result = RunResult(dataset=dataset, report=report_path(config.work_path) if report else None, episodes=len(chosen),
                       frames=int(episodes.summary["frames"]), attempts=max(chosen) + 1 if chosen else 0,
                       rejected=rejected_reasons(outcomes),
                       stage_seconds=seconds, skipped=skipped,
                       executor=str(episodes.summary.get("executor", "")) if ran_episodes else "none (all journaled)",
                       workers=int(episodes.summary.get("workers", 1)),
                       plan=str(episodes.summary.get("plan", "")) if ran_episodes else "",
                       accepted_now=int(episodes.summary.get("accepted_now", 0)) if ran_episodes else 0,
                       schema=dataset_schema(config.export, config.image_size).describe(),
                       training_set=training_set)
    if report:
        depends = tuple(results[k] for k in ("splat", "gripper_library", "episodes", "merge"))
        timed("report", lambda: report_stage(config, result, chosen, splat, library, depends))
        if not results["report"].ran:
            result.skipped.append("report")
        publish_report(config.work_path)
    return result
