"""Merge time of N one-episode shards, two merges on the same shards in the same run, checked to write the
same dataset (files, parquet rows, info, stats, mp4 packets): LeRobot's ``aggregate_datasets`` (the baseline:
source after source, each appended to the growing files; up to ``--lerobot-max`` shards) and the product's
`airvla_synth.export.merge.aggregate_in_one_pass` (each destination file written once, every episode row
renumbered in one pass); the two take turns, ``--repeats`` times, the fastest of each kept.

The shards are the pipeline's: ``--episodes`` gate_left attempts flown, rendered and written by the
episodes stage (not timed; procedural room, ``--resolution``, 2 workers); for N above that the shards are
copies of those (cycled, under their own folder names: a merge reads every shard's files alike, whatever
they hold). ``--shards DIR`` takes the ``episode_*`` shard folders of an earlier run instead. Target: the
merge linear in N and a small share of the batch (at ~930 episodes/hour, 50 episodes take ~190 s).

    .venv/bin/python bench/merge.py                      # N = 20 50 200 at 256 px, 10 rendered
    .venv/bin/python bench/merge.py --counts 10 20 --episodes 4 --resolution 128
    .venv/bin/python bench/merge.py --shards outputs/gate_left/batch/shards --counts 50 100
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("SVT_LOG", "1")


def rendered_shards(scene: str, resolution: int, episodes: int, work: Path) -> list[Path]:
    """The shard folders of ``episodes`` accepted attempts of ``scene``, made by the episodes stage."""
    from airvla_synth.config import load_config
    from airvla_synth.stages.episodes import episodes_stage, shard_paths
    from airvla_synth.stages.gripper_library import gripper_library_stage, library_path
    from airvla_synth.stages.splat import scene_splat_path

    config = load_config(scene, [f"resolution={resolution}", f"episodes={episodes}", f"work_dir={work}",
                                 "batch.workers=2"])
    splat = Path(scene_splat_path(config))
    library = library_path(gripper_library_stage(config, progress=False))
    return shard_paths(config, episodes_stage(config, splat, library, workers=2, progress=False))


def shard_set(originals: list[Path], count: int, folder: Path) -> list[Path]:
    """``count`` shard folders under ``folder``: the originals, then copies of them in turn."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for k in range(count):
        dst = folder / f"episode_{k:06d}"
        if not dst.exists():
            shutil.copytree(originals[k % len(originals)], dst)
        out.append(dst)
    return out


def same_dataset(a: Path, b: Path) -> bool:
    """Both merges wrote the same files with the same rows, metadata and video packets."""
    import av
    import pandas as pd

    files = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file())
    if files != sorted(str(p.relative_to(b)) for p in b.rglob("*") if p.is_file()):
        return False
    for rel in files:
        if rel.endswith(".json") and json.loads((a / rel).read_text()) != json.loads((b / rel).read_text()):
            return False
        if rel.endswith(".parquet"):
            x, y = pd.read_parquet(a / rel), pd.read_parquet(b / rel)
            if list(x.columns) != list(y.columns) or any(str(x[c].tolist()) != str(y[c].tolist()) for c in x.columns):
                return False
        if rel.endswith(".mp4"):
            packets = []
            for path in (a / rel, b / rel):
                with av.open(str(path)) as container:
                    packets.append([(p.pts, bytes(p)) for p in container.demux(video=0) if p.dts is not None])
            if packets[0] != packets[1]:
                return False
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[20, 50, 200], help="shards merged, N")
    parser.add_argument("--episodes", type=int, default=10, help="episodes rendered (the other shards are copies)")
    parser.add_argument("--scene", default="gate_left")
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--shards", type=Path, default=None, help="a folder of episode_* shards to use instead")
    parser.add_argument("--lerobot-max", type=int, default=50, help="time LeRobot's aggregate only up to this N")
    parser.add_argument("--repeats", type=int, default=1, help="turns of the merges per N (fastest kept)")
    args = parser.parse_args()

    import lerobot.datasets.lerobot_dataset  # noqa: F401 - one-time import, not a merge's cost
    from lerobot.datasets import aggregate_datasets

    from airvla_synth.export.lerobot import dataset_repo_id
    from airvla_synth.export.merge import aggregate_in_one_pass, quiet_lerobot_logs

    root = Path(tempfile.mkdtemp(prefix="bench_merge_"))
    start = time.perf_counter()
    if args.shards is not None:
        originals = sorted(p for p in args.shards.glob("episode_*") if p.is_dir())
        where = f"{len(originals)} shards from {args.shards}"
    else:
        originals = rendered_shards(args.scene, args.resolution, args.episodes, root / "work")
        where = f"{len(originals)} {args.scene} episodes rendered at {args.resolution} px"
    print(f"{where} ({time.perf_counter() - start:.0f} s, not timed below)")
    mb = sum(f.stat().st_size for p in originals for f in p.rglob("*.mp4")) / 1024**2 / len(originals)
    quiet_lerobot_logs()
    merges = {
        "lerobot": lambda shards, out: aggregate_datasets([dataset_repo_id(s) for s in shards], "bench/merged",
                                                          roots=shards, aggr_root=out),
        "after": lambda shards, out: aggregate_in_one_pass(shards, out, "bench/merged"),
    }
    rows = []
    for count in args.counts:
        shards = shard_set(originals, count, root / "shards")
        names = [n for n in merges if n != "lerobot" or count <= args.lerobot_max]
        best = {n: float("inf") for n in names}
        same = True
        for turn in range(args.repeats):
            for name in names if turn % 2 == 0 else names[::-1]:
                out = root / f"{name}_{count}"
                shutil.rmtree(out, ignore_errors=True)
                start = time.perf_counter()
                merges[name](shards, out)
                best[name] = min(best[name], time.perf_counter() - start)
            same = same and all(same_dataset(root / f"after_{count}", root / f"{n}_{count}") for n in names)
        rows.append({"shards": count, **{f"{n}_s": best.get(n) for n in merges}, "same": same})
        for name in names:
            shutil.rmtree(root / f"{name}_{count}", ignore_errors=True)

    print(f"\nmerge of N one-episode shards ({mb:.1f} MB of video each, 3 cameras), {os.cpu_count()} cores; "
          "s (ms a shard)")
    head = ["N", "aggregate_datasets", "product (one pass)", "aggregate / product", "same output"]
    print(" | ".join(f"{h:>22}" for h in head))
    for r in rows:
        n = r["shards"]

        def cell(t, n=n):
            return "-" if t is None else f"{t:.2f} ({1000 * t / n:.0f})"

        ratio = "-" if r["lerobot_s"] is None else f"{r['lerobot_s'] / r['after_s']:.2f}x"
        cells = [n, cell(r["lerobot_s"]), cell(r["after_s"]), ratio, "yes" if r["same"] else "NO"]
        print(" | ".join(f"{c!s:>22}" for c in cells))
    print(json.dumps({"rows": rows}))
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
