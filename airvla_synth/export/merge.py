"""Merging LeRobot datasets (shards, or synthetic + real teleoperation data) into one.

`merge_datasets` writes the sources' episodes, in the order of ``sources``, into a new folder
(`aggregate_in_one_pass`) and carries the synthesis tables over with episode indices renumbered.
Datasets whose schemas differ are refused first, with every difference listed
(`airvla_synth.export.dataset_info.schema_differences`). The merge stage builds it in a hidden
staging folder renamed into place, so a killed merge leaves the previous output or none.

**Why not ``lerobot.datasets.aggregate.aggregate_datasets`` as it is.** It appends source after
source: every appended source's video is concatenated onto the growing destination mp4 of its
camera by remuxing the *whole* destination file again (`concatenate_video_files([dst, src], dst)`),
and the data and episodes parquet files are read back and rewritten the same way, so merging N
one-episode shards moves O(N^2) bytes; and it loads each source's ``LeRobotDatasetMetadata``, whose
Hugging Face ``datasets`` load of the episodes table costs ~0.3 s a shard (gate_left at 256 px, 2 cores:
50 shards 29 s). `aggregate_in_one_pass` does the same bookkeeping with LeRobot's own pieces
(`validate_all_metadata`, `merge_video_feature_info_for_aggregate`, `update_data_df`,
`finalize_aggregation`, the same file-size rotation and the same from/to-timestamp offsets: the
summed stream durations of the video files before; all through `airvla_synth.export.lerobot_compat`)
but first *plans* which source files go into which destination file, then writes each destination
file once: each camera's mp4 by one `concatenate_video_files(all its sources)` (a stream copy, no
re-encode; the concat demuxer shifts each file by the summed durations of the files before, which
is the offset written in the episodes table), each data / episodes parquet file by one write; a
source's meta is read by `SourceMetadata` (pandas). The episode rows of every source are renumbered
together (`renumber_episodes`: what LeRobot's ``update_meta_data`` does to one source's rows, as one
column operation over all rows), so the per-source cost is reading its files and planning them.
Sources with image (not video) features stored in the parquet files
go through ``aggregate_datasets`` itself (LeRobot's HF-image handling).
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from airvla_synth.errors import InputError
from airvla_synth.export.dataset_info import DatasetInfo, schema_differences
from airvla_synth.export.lerobot import (
    dataset_repo_id,
    is_complete_dataset,
    make_group_readable,
    read_synthesis_table,
    write_synthesis_table,
)

ChunkFile = tuple[int, int]
"""A LeRobot v3 file's (chunk index, file index)."""


def merge_datasets(sources: list[str | Path], out: str | Path, repo_id: str) -> Path:
    """Merge complete datasets ``sources`` (same fps, robot type and features) into the new folder
    ``out`` (which must not exist). The merged ``meta/synthesis.parquet`` holds the sources'
    rows with ``episode_index`` shifted to the merged numbering and a ``source`` column
    (the source folder name); sources without a table (real data) contribute no rows.
    """
    sources = [Path(s) for s in sources]
    if not sources:
        raise ValueError("nothing to merge")
    for s in sources:
        if not is_complete_dataset(s):
            raise InputError("not a complete LeRobot dataset (meta/info.json, episodes and data)", s)
    check_same_schema(sources)
    out = Path(out)
    aggregate_in_one_pass(sources, out, repo_id)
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


def quiet_lerobot_logs() -> None:
    """LeRobot's info logs off; FFmpeg's errors only (LeRobot restores FFmpeg's own log callback, whose
    mp4 muxer says "Starting second pass" for every remuxed file)."""
    import av.logging  # lazy: PyAV loads FFmpeg; only video code needs it

    logging.getLogger("lerobot").setLevel(logging.WARNING)
    av.logging.set_libav_level(av.logging.ERROR)


@dataclass
class SourceMetadata:
    """What LeRobot's aggregation reads of a source dataset (the attributes of ``LeRobotDatasetMetadata`` it
    uses), read with LeRobot's own loaders, except the episodes table: one pandas read of
    ``meta/episodes/*.parquet`` instead of ``LeRobotDatasetMetadata``'s Hugging Face ``datasets`` load, which
    costs about 0.3 s per one-episode shard (its feature bookkeeping over the ~120 stats columns)."""

    root: Path
    repo_id: str
    info: Any  # lerobot.datasets.utils.DatasetInfo
    tasks: Any  # pandas.DataFrame: task -> task_index
    episodes: Any  # pandas.DataFrame: one row per episode, LeRobot's columns
    stats: dict | None

    @classmethod
    def read(cls, root: Path) -> SourceMetadata:
        import pandas as pd  # lazy: slow to import
        from lerobot.datasets import CODEBASE_VERSION  # lazy: lerobot is slow to import

        from airvla_synth.export import lerobot_compat as lr  # lazy: lerobot is slow to import (checked on import)

        repo_id = dataset_repo_id(root)
        info = lr.load_info(root)
        lr.check_version_compatibility(repo_id, info.codebase_version, CODEBASE_VERSION)
        files = sorted((root / lr.EPISODES_DIR).glob("chunk-*/file-*.parquet"))
        episodes = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
        return cls(root, repo_id, info, lr.load_tasks(root), episodes, lr.load_stats(root))

    @property
    def fps(self) -> int:
        return self.info.fps

    @property
    def robot_type(self) -> str | None:
        return self.info.robot_type

    @property
    def features(self) -> dict[str, dict]:
        return self.info.features

    @property
    def image_keys(self) -> list[str]:
        """Keys of images stored inside the parquet files (not videos)."""
        return [k for k, f in self.features.items() if f["dtype"] == "image"]

    @property
    def total_episodes(self) -> int:
        return self.info.total_episodes

    @property
    def total_frames(self) -> int:
        return self.info.total_frames


@dataclass
class DestinationFile:
    """One file of the merged dataset: the source items that fill it, in order."""

    chunk_file: ChunkFile
    items: list[Any] = field(default_factory=list)
    size_mb: float = 0.0
    duration_s: float = 0.0


@dataclass
class FilePacker:
    """Assigns source files, in order, to destination files the way LeRobot's aggregation rotates them
    (a new file when the current one's size plus the source's would reach ``limit_mb``; ``chunk_size``
    files per chunk), and hands each finished destination file to ``write`` exactly once."""

    limit_mb: float
    chunk_size: int
    write: Callable[[DestinationFile], None]
    current: DestinationFile | None = None

    def add(self, item: Any, size_mb: float, duration_s: float = 0.0) -> tuple[ChunkFile, float]:
        """Place ``item`` (of ``size_mb`` MB, lasting ``duration_s`` s); -> its destination file and the
        time at which it starts in that file (s)."""
        from airvla_synth.export import lerobot_compat as lr  # lazy: lerobot is slow to import (checked on import)

        if self.current is None:
            self.current = DestinationFile((0, 0))
        elif self.current.items and self.current.size_mb + size_mb >= self.limit_mb:
            self.write(self.current)
            self.current = DestinationFile(lr.next_chunk_file(*self.current.chunk_file, self.chunk_size))
        start = self.current.duration_s
        self.current.items.append(item)
        self.current.size_mb += size_mb
        self.current.duration_s += duration_s
        return self.current.chunk_file, start

    def close(self) -> None:
        if self.current is not None and self.current.items:
            self.write(self.current)
        self.current = None


@dataclass
class EpisodeBlock:
    """The rows of one source episodes file, and what renumbers them: the episodes and frames merged before
    its source (``episode_offset``, ``frame_offset``), where the source's data files went (``data_files``:
    source (chunk, file) -> merged) and each camera's mp4s (``video_files``: key -> source (chunk, file) ->
    (merged (chunk, file), the time it starts there in s))."""

    rows: Any  # pandas.DataFrame: LeRobot's episodes columns
    episode_offset: int
    frame_offset: int
    data_files: dict[ChunkFile, ChunkFile]
    video_files: dict[str, dict[ChunkFile, tuple[ChunkFile, float]]]


STAT_SHIFTS = ("min", "max", "mean", "q01", "q10", "q50", "q90", "q99")
"""The per-episode stats of ``episode_index`` and ``index`` that move with a constant shift (not std, count)."""
TASK_QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def renumber_episodes(blocks: list[EpisodeBlock], tasks) -> Any:
    """The rows of ``blocks`` as one merged episodes table (pandas), renumbered at once: what LeRobot's
    ``update_meta_data`` does to each source's rows (episode and frame indices shifted, data and video files
    mapped, video times shifted by their file's start, the stats of ``episode_index`` / ``index`` shifted
    and those of ``task_index`` recomputed from the episode's task names through ``tasks``, the merged
    task table), over every row of every source in one column operation each."""
    import pandas as pd  # lazy: slow to import

    table = pd.concat([b.rows for b in blocks], ignore_index=True)
    block_of_row = np.repeat(np.arange(len(blocks)), [len(b.rows) for b in blocks])
    episode_offset = np.array([b.episode_offset for b in blocks], dtype=np.int64)[block_of_row]
    frame_offset = np.array([b.frame_offset for b in blocks], dtype=np.int64)[block_of_row]

    def mapped(prefix: str, lookup) -> list:
        pairs = zip(block_of_row, table[f"{prefix}/chunk_index"], table[f"{prefix}/file_index"], strict=True)
        return [lookup(blocks[b], (int(c), int(f))) for b, c, f in pairs]

    files = np.array(mapped("data", lambda b, cf: b.data_files[cf]), dtype=np.int64).reshape(-1, 2)
    table["data/chunk_index"], table["data/file_index"] = files[:, 0], files[:, 1]
    video_keys = sorted({k for b in blocks for k in b.video_files})
    for key in video_keys:
        prefix = f"videos/{key}"
        placed = mapped(prefix, lambda b, cf, key=key: b.video_files[key][cf])
        files = np.array([p[0] for p in placed], dtype=np.int64).reshape(-1, 2)
        start = np.array([p[1] for p in placed], dtype=np.float64)
        table[f"{prefix}/chunk_index"], table[f"{prefix}/file_index"] = files[:, 0], files[:, 1]
        table[f"{prefix}/from_timestamp"] = table[f"{prefix}/from_timestamp"].to_numpy() + start
        table[f"{prefix}/to_timestamp"] = table[f"{prefix}/to_timestamp"].to_numpy() + start
    for column in ("dataset_from_index", "dataset_to_index"):
        table[column] = table[column].to_numpy() + frame_offset
    table["episode_index"] = table["episode_index"].to_numpy() + episode_offset
    for name, offset in (("episode_index", episode_offset), ("index", frame_offset)):
        for stat in STAT_SHIFTS:
            column = f"stats/{name}/{stat}"
            if column in table.columns:
                table[column] = pd.Series([cell + int(o) for cell, o in zip(table[column], offset, strict=True)],
                                          index=table.index, dtype=object)
    if any(c.startswith("stats/task_index/") for c in table.columns):
        index = tasks["task_index"]
        ids = [np.array([index.loc[t] for t in row], dtype=np.float64) for row in table["tasks"]]
        for stat in ("min", "max", "mean", "std", *TASK_QUANTILES):
            column = f"stats/task_index/{stat}"
            if column in table.columns:
                table[column] = pd.Series([np.full_like(orig, _task_stat(i, stat)) for orig, i in
                                           zip(table[column], ids, strict=True)], index=table.index, dtype=object)
    return table


def _task_stat(ids, stat: str) -> float:
    """One per-episode stat of its task indices, as LeRobot's aggregation recomputes it."""
    if stat in ("min", "max", "std"):
        return getattr(ids, stat)()
    if stat in TASK_QUANTILES:
        return np.quantile(ids, TASK_QUANTILES[stat])
    return ids.mean()


def aggregate_in_one_pass(sources: list[Path], out: Path, repo_id: str, data_files_size_in_mb: float | None = None,
                          video_files_size_in_mb: float | None = None) -> None:
    """Write the episodes of LeRobot datasets ``sources`` (validated alike: fps, robot type, features)
    into the new dataset ``out``, in order, as ``aggregate_datasets(..., data_files_size_in_mb,
    video_files_size_in_mb)`` would (same files, rows, indices, timestamps, tasks and stats; file size
    limits in MB, LeRobot's defaults 100 and 200 when None), writing every destination file once and
    renumbering every episode row in one pass (`renumber_episodes`; see the module docstring)."""
    import pandas as pd  # lazy: slow to import
    from lerobot.datasets import DEFAULT_EPISODES_PATH, LeRobotDatasetMetadata, aggregate_datasets  # lazy: slow

    from airvla_synth.export import lerobot_compat as lr  # lazy: lerobot is slow to import (checked on import)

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

    videos = {k: FilePacker(video_mb, lr.CHUNK_SIZE, video_writer(k)) for k in video_keys}
    data = FilePacker(data_mb, lr.CHUNK_SIZE, write_data)
    episode_files: list[DestinationFile] = []  # written after the loop, each renumbered in one pass
    episodes = FilePacker(lr.DATA_FILE_MB, lr.CHUNK_SIZE, episode_files.append)
    for src in all_meta:
        # where each of the source's files goes and, for videos, at what time it starts there
        video_files = {}
        for key in video_keys:
            video_files[key] = {}
            for chunk_file in _chunk_files(src.episodes, f"videos/{key}"):
                path = src.root / lr.VIDEO_PATH.format(video_key=key, chunk_index=chunk_file[0],
                                                       file_index=chunk_file[1])
                video_files[key][chunk_file] = videos[key].add(path, lr.file_size_mb(path), lr.video_duration_s(path))
        data_files = {}
        for chunk_file in _chunk_files(src.episodes, "data"):
            path = src.root / lr.DATA_PATH.format(chunk_index=chunk_file[0], file_index=chunk_file[1])
            frame_rows = lr.update_data_df(pd.read_parquet(path), src, dst)
            data_files[chunk_file], _ = data.add(frame_rows, lr.parquet_file_size_mb(path))
        for chunk_file in _chunk_files(src.episodes, "meta/episodes"):
            path = src.root / DEFAULT_EPISODES_PATH.format(chunk_index=chunk_file[0], file_index=chunk_file[1])
            in_file = ((src.episodes["meta/episodes/chunk_index"] == chunk_file[0])
                       & (src.episodes["meta/episodes/file_index"] == chunk_file[1]))
            block = EpisodeBlock(src.episodes[in_file], dst.info.total_episodes, dst.info.total_frames, data_files,
                                 video_files)
            episodes.add(block, lr.parquet_file_size_mb(path))
        dst.info.total_episodes += src.total_episodes
        dst.info.total_frames += src.total_frames
    for packer in (*videos.values(), data, episodes):
        packer.close()
    for f in episode_files:
        table = renumber_episodes(f.items, dst.tasks)
        table["meta/episodes/chunk_index"], table["meta/episodes/file_index"] = f.chunk_file
        table.to_parquet(destination(DEFAULT_EPISODES_PATH, f.chunk_file))
    lr.finalize_aggregation(dst, all_meta)
    stats_in_feature_order(out)


def stats_in_feature_order(root: Path) -> None:
    """Rewrite ``root/meta/stats.json`` with its features in ``meta/info.json``'s order. LeRobot's aggregation
    collects the features in a set, so their order (and the file's bytes) changed with Python's string hashing
    from one process to the next: the same sources merged twice gave different files."""
    path = root / "meta" / "stats.json"
    stats = json.loads(path.read_text())
    order = list(json.loads((root / "meta" / "info.json").read_text())["features"])
    keys = [k for k in order if k in stats] + sorted(k for k in stats if k not in order)
    path.write_text(json.dumps({k: stats[k] for k in keys}, indent=4, ensure_ascii=False))


def _chunk_files(episodes, prefix: str) -> list[ChunkFile]:
    """The distinct (chunk, file) pairs of a dataset's episodes table under column prefix ``prefix``, sorted."""
    return sorted({(int(c), int(f)) for c, f in zip(episodes[f"{prefix}/chunk_index"],
                                                     episodes[f"{prefix}/file_index"], strict=True)})


def _total_episodes(root: Path) -> int:
    return int(json.loads((root / "meta" / "info.json").read_text())["total_episodes"])
