"""Merge time of N one-episode shards, three merges on the same shards in the same run, each checked to write
the same dataset (files, parquet rows, info, stats, mp4 packets): LeRobot's ``aggregate_datasets`` (source
after source, each appended to the growing files; up to ``--lerobot-max`` shards), `merge_per_source` (the
one-pass merge as it was before: each destination file written once, each source's episode rows
renumbered by LeRobot's ``update_meta_data`` on their own) and the product's
`airvla_synth.export.merge.aggregate_in_one_pass` (each destination file written once, every episode row
renumbered in one pass); the three take turns, ``--repeats`` times, the fastest of each kept.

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
from collections.abc import Callable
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


def merge_per_source(sources: list[Path], out: Path, repo_id: str, data_files_size_in_mb: float | None = None,
                          video_files_size_in_mb: float | None = None) -> None:
    """The merge as `aggregate_in_one_pass` wrote it before its episode rows were renumbered in one pass:
    every destination file written once, but each source's episode rows renumbered by LeRobot's
    ``update_meta_data`` on their own (~100 pandas column operations per source). Kept here only to time
    against."""
    import pandas as pd
    from lerobot.datasets import DEFAULT_EPISODES_PATH, LeRobotDatasetMetadata, aggregate_datasets

    from airvla_synth.export import lerobot_compat as lr
    from airvla_synth.export.merge import (
        ChunkFile,
        DestinationFile,
        FilePacker,
        SourceMetadata,
        _chunk_files,
        quiet_lerobot_logs,
    )

    data_mb = lr.DATA_FILE_MB if data_files_size_in_mb is None else data_files_size_in_mb
    video_mb = lr.VIDEO_FILE_MB if video_files_size_in_mb is None else video_files_size_in_mb
    quiet_lerobot_logs()
    all_meta = [SourceMetadata.read(s) for s in sources]
    fps, robot_type, _ = lr.validate_all_metadata(all_meta)
    if all_meta[0].image_keys:  # images inside the parquet files: LeRobot's own HF-image path
        aggregate_datasets([m.repo_id for m in all_meta], repo_id, roots=sources, aggr_root=out,
                           data_files_size_in_mb=data_mb, video_files_size_in_mb=video_mb)
        return
    features = lr.merge_video_feature_info(all_meta)
    video_keys = [k for k, f in features.items() if f["dtype"] == "video"]
    dst = LeRobotDatasetMetadata.create(
        repo_id=repo_id, fps=fps, robot_type=robot_type, features=features, root=out, use_videos=bool(video_keys),
        chunks_size=lr.CHUNK_SIZE, data_files_size_in_mb=data_mb, video_files_size_in_mb=video_mb)
    tasks = pd.concat([m.tasks for m in all_meta]).index.unique()
    dst.tasks = pd.DataFrame({"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task"))

    def destination(template: str, chunk_file: ChunkFile, **keys) -> Path:
        path = out / template.format(chunk_index=chunk_file[0], file_index=chunk_file[1], **keys)
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def video_writer(key: str) -> Callable[[DestinationFile], None]:
        def write(f: DestinationFile) -> None:
            path = destination(lr.VIDEO_PATH, f.chunk_file, video_key=key)
            if len(f.items) == 1:
                shutil.copy(f.items[0], path)
            else:  # one stream copy of all of them, each file's codec, size, rate and pixel format checked first
                lr.concatenate_video_files(f.items, path, compatibility_check=True)
        return write

    def write_data(f: DestinationFile) -> None:
        lr.to_parquet_one_row_group_per_episode(pd.concat(f.items, ignore_index=True),
                                                      destination(lr.DATA_PATH, f.chunk_file))

    def write_episodes(f: DestinationFile) -> None:
        table = pd.concat(f.items, ignore_index=True)
        table["meta/episodes/chunk_index"], table["meta/episodes/file_index"] = f.chunk_file
        table.to_parquet(destination(DEFAULT_EPISODES_PATH, f.chunk_file))

    videos = {k: FilePacker(video_mb, lr.CHUNK_SIZE, video_writer(k)) for k in video_keys}
    data = FilePacker(data_mb, lr.CHUNK_SIZE, write_data)
    episodes = FilePacker(lr.DATA_FILE_MB, lr.CHUNK_SIZE, write_episodes)
    for src in all_meta:
        # where each of the source's files goes (LeRobot's `src_to_dst`) and, for videos, at what time (`src_to_offset`)
        videos_idx = {}
        for key in video_keys:
            src_to_dst, src_to_offset = {}, {}
            for chunk_file in _chunk_files(src.episodes, f"videos/{key}"):
                path = src.root / lr.VIDEO_PATH.format(video_key=key, chunk_index=chunk_file[0],
                                                                  file_index=chunk_file[1])
                src_to_dst[chunk_file], src_to_offset[chunk_file] = videos[key].add(
                    path, lr.file_size_mb(path), lr.video_duration_s(path))
            videos_idx[key] = lr.video_index(src_to_dst, src_to_offset)
        data_src_to_dst = {}
        for chunk_file in _chunk_files(src.episodes, "data"):
            path = src.root / lr.DATA_PATH.format(chunk_index=chunk_file[0], file_index=chunk_file[1])
            frame_rows = lr.update_data_df(pd.read_parquet(path), src, dst)
            data_src_to_dst[chunk_file], _ = data.add(frame_rows, lr.parquet_file_size_mb(path))
        for chunk_file in _chunk_files(src.episodes, "meta/episodes"):
            path = src.root / DEFAULT_EPISODES_PATH.format(chunk_index=chunk_file[0], file_index=chunk_file[1])
            in_file = ((src.episodes["meta/episodes/chunk_index"] == chunk_file[0])
                       & (src.episodes["meta/episodes/file_index"] == chunk_file[1]))
            episode_rows = lr.update_meta_data(src.episodes[in_file].copy(), dst, data_src_to_dst, videos_idx)
            episodes.add(episode_rows, lr.parquet_file_size_mb(path))
        dst.info.total_episodes += src.total_episodes
        dst.info.total_frames += src.total_frames
    for packer in (*videos.values(), data, episodes):
        packer.close()
    lr.finalize_aggregation(dst, all_meta)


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
        "before": lambda shards, out: merge_per_source(shards, out, "bench/merged"),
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
    head = ["N", "aggregate_datasets", "before (per source)", "after (one pass)", "before / after", "same output"]
    print(" | ".join(f"{h:>22}" for h in head))
    for r in rows:
        n = r["shards"]

        def cell(t, n=n):
            return "-" if t is None else f"{t:.2f} ({1000 * t / n:.0f})"

        cells = [n, cell(r["lerobot_s"]), cell(r["before_s"]), cell(r["after_s"]),
                 f"{r['before_s'] / r['after_s']:.2f}x", "yes" if r["same"] else "NO"]
        print(" | ".join(f"{c!s:>22}" for c in cells))
    print(json.dumps({"rows": rows}))
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
