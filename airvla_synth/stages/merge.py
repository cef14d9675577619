"""The merge stages: the chosen shard datasets merged into ``<work>/dataset`` (one LeRobot dataset),
and, with ``export.merge_with=<real root>``, that dataset merged after the real one into
``<work>/training_set``.

Built by `airvla_synth.export.merge.merge_datasets` in a hidden staging folder renamed into place;
skipped when the inputs (the shards, the repo id; the real dataset's ``meta/`` files and the
synthetic dataset's stamp) are unchanged.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.artifacts import StageInputs, StageResult, read_stamp, run_stage
from airvla_synth.errors import InputError
from airvla_synth.export.merge import merge_datasets

DATASET_DIR = "dataset"
TRAINING_SET_DIR = "training_set"


def merge_stage(config, shards: list[Path]) -> StageResult:
    """Merge ``shards`` (in episode order) into ``<work>/dataset``."""

    def build(out: Path) -> dict:
        merge_datasets(shards, out, config.export.repo_id)
        return {"episodes": len(shards), "shards": [s.name for s in shards]}

    inputs = StageInputs(values=(config.export.repo_id, [s.name for s in shards]), files=tuple(shards),
                         code=("airvla_synth.export.merge",))
    return run_stage("merge", config.work_path / DATASET_DIR, inputs, build, create=False)


def training_set_stage(config, dataset: Path) -> StageResult:
    """Merge ``export.merge_with`` (first) and the synthetic ``dataset`` into ``<work>/training_set``."""
    real = Path(config.export.merge_with)
    if not (real / "meta").is_dir():
        raise InputError("not a LeRobot dataset (no meta/ folder)", real, "export.merge_with")

    def build(out: Path) -> dict:
        merge_datasets([real, dataset], out, config.export.repo_id)
        return {"real": str(real), "synthetic": str(dataset)}

    inputs = StageInputs(values=(config.export.repo_id, str(real.resolve()), read_stamp(dataset).get("inputs")),
                         files=(real / "meta",), code=("airvla_synth.export.merge",))
    return run_stage("training_set", config.work_path / TRAINING_SET_DIR, inputs, build, create=False)
