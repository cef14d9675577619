"""``airvla-synth merge REAL SYNTH -o OUT``: one training set from a (real) LeRobot dataset and a
synthetic one, written as LeRobot's own aggregation writes it (`airvla_synth.export.merge.merge_datasets`):
REAL's episodes first, then SYNTH's. Datasets whose schemas differ are refused (exit 2) with every
difference listed (key, dtype, shape, names, fps, codec, robot type); ``meta/synthesis.parquet``
holds SYNTH's rows renumbered to the merged episode indices (REAL's episodes have none). OUT is
built in a hidden sibling folder and appears only when complete.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.artifacts import staged_directory
from airvla_synth.errors import InputError
from airvla_synth.export.dataset_info import DatasetInfo
from airvla_synth.export.lerobot import read_synthesis_table
from airvla_synth.export.merge import merge_datasets


def add_arguments(parser) -> None:
    parser.add_argument("real", help="a LeRobot dataset root (the real, teleoperated episodes)")
    parser.add_argument("synth", help="a LeRobot dataset root (synthetic episodes, e.g. <work>/dataset)")
    parser.add_argument("-o", "--out", required=True, help="the merged dataset's folder (must not exist)")
    parser.add_argument("--force", action="store_true", help="replace an existing OUT")


def main(config, args) -> str:
    out = Path(args.out)
    sources = [Path(args.real), Path(args.synth)]
    if out.exists() and not args.force:
        raise InputError("already exists (--force replaces it)", out, "--out")
    if any(out.resolve() == s.resolve() for s in sources):
        raise InputError("the output cannot be one of the inputs", out, "--out")
    with staged_directory(out, create=False) as tmp:
        merge_datasets(sources, tmp, config.export.repo_id)
    real, synth = (DatasetInfo.read(s, "meta/info.json") for s in sources)
    merged = DatasetInfo.read(out, "meta/info.json")
    rows = len(read_synthesis_table(out))
    return (f"{real.total_episodes} real + {synth.total_episodes} synthetic = {merged.total_episodes} episodes "
            f"-> {out} (synthesis table: {rows} rows)")
