"""Merging LeRobot datasets (shards, or synthetic + real teleoperation data) into one.

`merge_datasets` calls ``lerobot.datasets.aggregate.aggregate_datasets`` (videos are remuxed,
not re-encoded) into a new folder and carries the synthesis tables over with episode indices
renumbered. Episodes keep the order of ``sources``. Datasets whose schemas differ are refused
first, with every difference listed (`airvla_synth.export.dataset_info.schema_differences`). The
merge stage builds it in a hidden staging folder renamed into place, so a killed merge leaves
the previous output or none.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from airvla_synth.errors import InputError
from airvla_synth.export.dataset_info import DatasetInfo, schema_differences
from airvla_synth.export.lerobot import (
    dataset_repo_id,
    is_complete_dataset,
    make_group_readable,
    read_synthesis_table,
    write_synthesis_table,
)


def merge_datasets(sources: list[str | Path], out: str | Path, repo_id: str) -> Path:
    """Merge complete datasets ``sources`` (same fps, robot type and features) into the new folder
    ``out`` (which must not exist). The merged ``meta/synthesis.parquet`` holds the sources'
    rows with ``episode_index`` shifted to the merged numbering and a ``source`` column
    (the source folder name); sources without a table (real data) contribute no rows.
    """
    from lerobot.datasets.aggregate import aggregate_datasets  # lazy: lerobot is slow to import

    sources = [Path(s) for s in sources]
    if not sources:
        raise ValueError("nothing to merge")
    for s in sources:
        if not is_complete_dataset(s):
            raise InputError("not a complete LeRobot dataset (meta/info.json, episodes and data)", s)
    check_same_schema(sources)
    import av.logging  # lazy: PyAV loads FFmpeg; only video code needs it

    out = Path(out)
    logging.getLogger("lerobot").setLevel(logging.WARNING)
    # LeRobot restores FFmpeg's own log callback, whose mp4 muxer says "Starting second pass" for every remuxed file
    av.logging.set_libav_level(av.logging.ERROR)
    aggregate_datasets([dataset_repo_id(s) for s in sources], repo_id, roots=sources, aggr_root=out)
    rows, offset = [], 0
    for s in sources:
        table = read_synthesis_table(s)
        for row in table.to_dict("records"):
            row["episode_index"] = int(row["episode_index"]) + offset
            row.setdefault("source", s.name)
            rows.append(row)
        offset += _total_episodes(s)
    if rows:
        write_synthesis_table(out, rows)
    make_group_readable(out)
    return out


def check_same_schema(sources: list[Path]) -> None:
    """InputError listing every difference between the first dataset's schema and each other's."""
    infos = [DatasetInfo.read(s, "meta/info.json") for s in sources]
    problems = [f"{info.root}: {d}" for info in infos[1:] for d in schema_differences(infos[0], info)]
    if problems:
        raise InputError(f"the datasets' schemas differ from {infos[0].root}'s, so they cannot be merged "
                         f"({len(problems)} difference{'s' if len(problems) > 1 else ''}):\n  " + "\n  ".join(problems),
                         infos[0].info_path)


def _total_episodes(root: Path) -> int:
    return int(json.loads((root / "meta" / "info.json").read_text())["total_episodes"])
