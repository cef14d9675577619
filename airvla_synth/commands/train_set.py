"""``airvla-synth train-set --scenes gate_left,gate_right``: one training set from several scenes.

Each scene is run end to end (`airvla_synth.stages.run.run_pipeline`, resumable and skipped when unchanged)
with the config and overrides given, in its own work folder ``<out>/<scene>`` (`stages.scenes.scene_configs`),
and their datasets are merged into ``<out>/dataset`` by the same merge as ``airvla-synth merge``
(`export.merge.merge_datasets`: LeRobot's aggregation, episodes in scene order, ``meta/synthesis.parquet`` with
each row's ``source``). ``<out>`` is ``work_dir`` when given, else ``outputs/train_set``. The merged folder is
rebuilt each time (in a hidden sibling, appearing only when complete). ``evaluate scenes=<the same> work_dir=<out>``
then flies a policy in each scene's splat.

    airvla-synth train-set --scenes gate_left,gate_right episodes=50 resolution=64
    make train-set SCENES=gate_left,gate_right ARGS="episodes=50 resolution=64"
"""

from __future__ import annotations

import shutil
from pathlib import Path

from airvla_synth.artifacts import staged_directory
from airvla_synth.commands.run import add_workers_argument, checked_workers
from airvla_synth.export.dataset_info import DatasetInfo
from airvla_synth.export.merge import merge_datasets
from airvla_synth.stages.run import run_pipeline
from airvla_synth.stages.scenes import scene_configs

DEFAULT_OUT = Path("outputs") / "train_set"
"""The training set's folder without a ``work_dir``."""
MERGED = "dataset"


def add_arguments(parser) -> None:
    parser.add_argument("--scenes", required=True, help="comma-separated scenes (names under scenes/ or folders)")
    add_workers_argument(parser)


def main(config, args) -> str:
    out = Path(config.work_dir) if config.work_dir else DEFAULT_OUT
    configs = scene_configs(config, args.scenes, out, "--scenes")
    runs = [run_pipeline(c, workers=checked_workers(args), report=False) for c in configs]
    merged = out / MERGED
    if merged.exists():
        shutil.rmtree(merged)
    with staged_directory(merged, create=False) as tmp:
        merge_datasets([Path(r.dataset) for r in runs], tmp, config.export.repo_id)
    total = DatasetInfo.read(merged, "meta/info.json").total_episodes
    parts = " + ".join(f"{Path(c.scene).name} {r.episodes}" for c, r in zip(configs, runs, strict=True))
    return f"{parts} = {total} episodes -> {merged}"
