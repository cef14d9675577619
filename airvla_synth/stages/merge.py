"""The merge stage: the chosen shard datasets merged into ``<work>/dataset`` (one LeRobot dataset).

Built by `airvla_synth.export.merge.merge_datasets` in a hidden staging folder renamed into place;
skipped when the shards and the repo id are unchanged.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.artifacts import StageInputs, StageResult, run_stage
from airvla_synth.export.merge import merge_datasets

DATASET_DIR = "dataset"


def merge_stage(config, shards: list[Path]) -> StageResult:
    """Merge ``shards`` (in episode order) into ``<work>/dataset``."""

    def build(out: Path) -> dict:
        merge_datasets(shards, out, config.export.repo_id)
        return {"episodes": len(shards), "shards": [s.name for s in shards]}

    inputs = StageInputs(values=(config.export.repo_id, [s.name for s in shards]), files=tuple(shards),
                         code=("airvla_synth.export.merge",))
    return run_stage("merge", config.work_path / DATASET_DIR, inputs, build, create=False)
