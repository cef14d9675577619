"""Merging LeRobot datasets (shards, or synthetic + real teleoperation data) into one.

`merge_datasets` calls ``lerobot.datasets.aggregate.aggregate_datasets`` (videos are remuxed,
not re-encoded) into a hidden staging folder beside the output, carries the synthesis
tables over with episode indices renumbered, and renames the staging folder into place:
a merge killed at any moment leaves either the previous output or none, never a partial one.
Episodes keep the order of ``sources``.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

from airvla_synth.artifacts import staged_directory
from airvla_synth.errors import InputError
from airvla_synth.export.lerobot import (
    dataset_repo_id,
    is_complete_dataset,
    make_group_readable,
    read_synthesis_table,
    write_synthesis_table,
)


def clean_stale_partials(parent: str | Path, name: str) -> None:
    """Remove hidden partial / old folders of ``name`` left in ``parent`` by killed runs."""
    parent = Path(parent)
    if not parent.is_dir():
        return
    for p in parent.glob(f".{name}.*"):
        if ".partial-" in p.name or ".old-" in p.name:
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def merge_datasets(sources: list[str | Path], out: str | Path, repo_id: str) -> Path:
    """Merge complete datasets ``sources`` (same fps, robot type and features) into ``out``.

    ``out`` is replaced atomically. The merged ``meta/synthesis.parquet`` holds the sources'
    rows with ``episode_index`` shifted to the merged numbering and a ``source`` column
    (the source folder name); sources without a table (real data) contribute no rows.
    """
    from lerobot.datasets.aggregate import aggregate_datasets

    sources = [Path(s) for s in sources]
    if not sources:
        raise ValueError("nothing to merge")
    for s in sources:
        if not is_complete_dataset(s):
            raise InputError("not a complete LeRobot dataset (meta/info.json, episodes and data)", s)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_partials(out.parent, out.name)
    logging.getLogger("lerobot").setLevel(logging.WARNING)
    with staged_directory(out, create=False) as tmp:
        aggregate_datasets([dataset_repo_id(s) for s in sources], repo_id, roots=sources, aggr_root=tmp)
        rows, offset = [], 0
        for s in sources:
            table = read_synthesis_table(s)
            for row in table.to_dict("records"):
                row["episode_index"] = int(row["episode_index"]) + offset
                row.setdefault("source", s.name)
                rows.append(row)
            offset += _total_episodes(s)
        if rows:
            write_synthesis_table(tmp, rows)
        make_group_readable(tmp)
    return out


def _total_episodes(root: Path) -> int:
    import json

    return int(json.loads((root / "meta" / "info.json").read_text())["total_episodes"])
