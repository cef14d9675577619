"""Writing and reading LeRobot datasets (lerobot 0.6.x, codebase v3.0).

An episode is written with ``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` /
``finalize`` (without ``finalize`` the parquet files are invalid). A *shard* is a complete,
finalized dataset of one or more episodes, built in a hidden sibling folder and renamed
into place only when complete, so a killed writer never leaves a shard that looks whole.
Per-episode synthesis metadata (attempt index, seed, draws, metrics) is a table
``meta/synthesis.parquet`` beside LeRobot's own files, one row per episode.

Video: PyAV's bundled encoders (SVT-AV1 by default) on CPU, decoded back with PyAV (no
system ffmpeg). LeRobot writes mp4 files 0600; shards are made group-readable.
Nothing is ever fetched from the Hugging Face hub (``HF_HUB_OFFLINE=1``).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from airvla_synth.artifacts import atomic_write_bytes, staged_directory, to_jsonable
from airvla_synth.export import schema, video
from airvla_synth.export.config import ExportConfig
from airvla_synth.figures import evenly_spaced
from airvla_synth.pixels import to_uint8

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only on stderr

SYNTHESIS_TABLE = Path("meta") / "synthesis.parquet"
"""Per-episode synthesis metadata, relative to a dataset root."""

JSON_COLUMNS = ("draws", "metrics", "vehicle", "timings")
"""Synthesis-table columns holding JSON text (nested values)."""


@dataclass
class EpisodeData:
    """One episode ready to write: frames at ``fps``.

    ``images``: camera name (`airvla_synth.scene.cameras.CAMERA_NAMES`) -> uint8 [F, H, W, 3] RGB;
    ``state`` / ``action``: float32 [F, 7] (see `airvla_synth.export.schema`);
    ``task``: the language prompt; ``synthesis``: metadata row (attempt_index, seed, draws,
    metrics, vehicle, ...; nested values are stored as JSON text).
    """

    images: dict[str, np.ndarray]
    state: np.ndarray
    action: np.ndarray
    task: str
    synthesis: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.state)


def _lerobot():
    import datasets  # lazy: HF datasets is slow to import
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # lazy: lerobot is slow to import

    # HF datasets draws a "Map" bar per saved episode; the pipeline shows its own progress
    datasets.disable_progress_bars()
    return LeRobotDataset


def encoder_config(export: ExportConfig):
    """LeRobot's RGB encoder settings from the export section."""
    from lerobot.configs.video import RGBEncoderConfig  # lazy: lerobot (with torch and datasets) is slow to import

    return RGBEncoderConfig(vcodec=export.vcodec, pix_fmt=export.pix_fmt, crf=export.crf, g=export.gop,
                            preset=export.preset)


def video_frame_counts(root: str | Path) -> dict[str, int]:
    """Decoded frame count of every mp4 under dataset ``root`` (path relative to root -> frames)."""
    import av  # lazy: PyAV loads FFmpeg; only video code needs it

    root = Path(root)
    counts = {}
    for path in sorted(root.rglob("*.mp4")):
        with av.open(str(path)) as container:
            counts[str(path.relative_to(root))] = sum(1 for _ in container.decode(video=0))
    return counts


def video_index_frame_counts(root: str | Path) -> dict[str, int]:
    """Frame count of every mp4 under dataset ``root`` from its index, without decoding (relative path -> frames)."""
    root = Path(root)
    return {str(path.relative_to(root)): video.mp4_frame_count(path) for path in sorted(root.rglob("*.mp4"))}


def check_video_frames(root: str | Path, frames: int) -> None:
    """Raise unless every camera's videos under ``root`` hold exactly ``frames`` frames in all (by their index)."""
    per_camera: dict[str, int] = {}
    for rel, n in video_index_frame_counts(root).items():
        cam = Path(rel).parts[1]
        per_camera[cam] = per_camera.get(cam, 0) + n
    bad = {cam: n for cam, n in per_camera.items() if n != frames}
    if bad or not per_camera:
        raise RuntimeError(f"{root}: videos hold {bad or per_camera} frames, expected {frames} per camera")


def make_group_readable(root: str | Path) -> None:
    """Give the group read access to every file (and traversal of every folder) under ``root``."""
    root = Path(root)
    for p in [root, *root.rglob("*")]:
        mode = p.stat().st_mode
        extra = stat.S_IRGRP | (stat.S_IXGRP if p.is_dir() else 0)
        if mode & extra != extra:
            os.chmod(p, mode | extra)


def synthesis_rows(episodes: list[EpisodeData], first_index: int = 0) -> list[dict]:
    """Table rows (episode_index, task, num_frames, then each episode's synthesis entries)."""
    rows = []
    for i, ep in enumerate(episodes):
        row: dict[str, Any] = {"episode_index": first_index + i, "task": ep.task, "num_frames": ep.num_frames}
        for key, value in ep.synthesis.items():
            value = to_jsonable(value)
            row[key] = json.dumps(value, sort_keys=True) if key in JSON_COLUMNS or isinstance(value, (dict, list)) \
                else value
        rows.append(row)
    return rows


def write_synthesis_table(root: str | Path, rows: list[dict]) -> Path:
    """Write ``meta/synthesis.parquet`` under dataset ``root`` (rows sorted by episode_index)."""
    import pandas as pd  # lazy: pandas is slow to import

    path = Path(root) / SYNTHESIS_TABLE
    path.parent.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame(rows)
    if len(frame):
        frame = frame.sort_values("episode_index").reset_index(drop=True)
    buf = io.BytesIO()
    frame.to_parquet(buf, index=False)
    return atomic_write_bytes(path, buf.getvalue())


def read_synthesis_table(root: str | Path):
    """The synthesis table of a dataset as a pandas DataFrame (empty when the dataset has none)."""
    import pandas as pd  # lazy: pandas is slow to import

    path = Path(root) / SYNTHESIS_TABLE
    if not path.is_file():
        return pd.DataFrame({"episode_index": pd.Series([], dtype="int64")})
    return pd.read_parquet(path)


class EpisodeVideos:
    """One episode's camera encoders, each started by `start` as soon as that camera's frames are final
    (``episode.render_views``'s ``on_view``), so encoding overlaps what comes next (rendering the other
    cameras); `write_shard` takes them (``started=``) and closes them. The mp4s are written in a hidden
    folder beside ``root`` (``.<name>.videos.partial-<pid>``), which `close` removes (and
    ``artifacts.clean_partials`` after a killed process)."""

    def __init__(self, root: str | Path, export: ExportConfig, resolution: int | str, fps: int,
                 encoder_threads: int | None = None):
        root = Path(root)
        self.keys = schema.dataset_schema(export, resolution).keys
        self.settings = video.VideoSettings.from_encoder(encoder_config(export), fps, encoder_threads)
        self.folder = root.with_name(f".{root.name}.videos.partial-{os.getpid()}")
        self.encoders: dict[str, video.EpisodeEncoder] = {}
        """camera -> its running (or finished) encoder"""

    def start(self, camera: str, frames: np.ndarray) -> None:
        """Start encoding ``camera``'s uint8 [F, H, W, 3] frames (a camera the dataset does not hold is ignored)."""
        key = self.keys.images.get(camera)
        if key is None or camera in self.encoders:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        self.encoders[camera] = video.EpisodeEncoder(frames, _video_temp_path(self.folder, key), self.settings)

    def close(self) -> None:
        """Wait for every encoder and remove the folder (what LeRobot took has been moved out of it)."""
        for enc in self.encoders.values():
            enc.wait()
        shutil.rmtree(self.folder, ignore_errors=True)


def write_shard(root: str | Path, episodes: list[EpisodeData], export: ExportConfig, resolution: int | str, fps: int,
                encoder_threads: int | None = None, started: list[EpisodeVideos | None] | None = None) -> Path:
    """Write ``episodes`` as one finalized dataset at ``root``, atomically (the lean write path).

    ``started``: per episode, encoders already running (`EpisodeVideos`, closed here), or None; a camera
    whose encoder was not started on that very frames array (with these settings) is encoded here.
    Every camera of every episode is encoded straight to mp4 by its own `video.EpisodeEncoder` thread
    (the cameras concurrently; ``encoder_threads`` codec threads each), its frame count read from the
    mp4 index and checked against the episode's rows; LeRobot then takes the finished files
    (`_FinishedVideos`) and writes data parquet, episode metadata, stats and info through
    ``save_episode`` / ``finalize``, encoding nothing again (it writes the episode's parquet while the
    encoders still run, and takes the videos when they are done). The dataset is built in a hidden sibling
    folder and renamed to ``root`` only after ``finalize``, the synthesis table and the permission
    fix; an existing ``root`` is replaced.
    """
    layout = schema.dataset_schema(export, resolution)
    features = layout.features()
    started = list(started or [None] * len(episodes))
    try:
        for ep in episodes:
            check_episode(ep, layout.keys, features)
        return _write_lean_shard(Path(root), episodes, export, layout, features, fps, encoder_threads, started)
    finally:
        for videos in started:
            if videos is not None:
                videos.close()


def _write_lean_shard(root: Path, episodes: list[EpisodeData], export: ExportConfig, layout: schema.DatasetSchema,
                      features: dict[str, dict], fps: int, encoder_threads: int | None,
                      started: list[EpisodeVideos | None]) -> Path:
    with staged_directory(root, create=False) as tmp:
        from airvla_synth.export import lerobot_compat  # lazy: lerobot is slow to import (checked on import)

        dataset = lerobot_compat.lean_dataset_class(_FinishedVideos).create(
            repo_id=export.repo_id, fps=fps, features=features, root=tmp, robot_type=export.robot_type,
            use_videos=True, video_backend=export.decode_backend, rgb_encoder=encoder_config(export),
            streaming_encoding=True, encoder_threads=encoder_threads)
        videos = lerobot_compat.streaming_encoder_of(dataset)
        if not isinstance(videos, _FinishedVideos):
            raise RuntimeError(f"lerobot's writer has no finished-videos slot (got {type(videos).__name__})")
        settings = video.VideoSettings.from_encoder(encoder_config(export), fps, encoder_threads)

        def encoder(ep: EpisodeData, videos: EpisodeVideos | None, cam: str, key: str) -> video.EpisodeEncoder:
            running = videos.encoders.get(cam) if videos is not None and videos.settings == settings else None
            if running is not None and running.frames is ep.images[cam]:
                return running
            return video.EpisodeEncoder(ep.images[cam], _video_temp_path(tmp, key), settings)

        encoders = [{key: encoder(ep, videos, cam, key) for cam, key in layout.keys.images.items()}
                    for ep, videos in zip(episodes, started, strict=True)]
        try:
            for ep, ep_encoders in zip(episodes, encoders, strict=True):
                videos.hand_over(ep_encoders, ep.num_frames)
                dataset.save_episode(episode_data=_episode_buffer(dataset, ep, layout.keys))
        finally:
            for enc in (e for ep_encoders in encoders for e in ep_encoders.values()):
                enc.wait()  # no encoder still writes into the folder when it is kept or removed
            dataset.finalize()
        check_video_frames(tmp, sum(ep.num_frames for ep in episodes))
        write_synthesis_table(tmp, synthesis_rows(episodes))
        make_group_readable(tmp)
    return root


def check_episode(episode: EpisodeData, keys: schema.DatasetKeys, features: dict[str, dict]) -> None:
    """ValueError naming the camera or key unless every camera of ``keys`` holds uint8 [F, H, W, 3] frames
    of its feature's size and state / action are [F, D] of the features' widths (F = the episode's frames)."""
    n = episode.num_frames
    for cam, key in keys.images.items():
        frames = episode.images.get(cam)
        shape = (n, *features[key]["shape"])
        if frames is None or frames.dtype != np.uint8 or frames.shape != shape:
            got = "nothing" if frames is None else f"{frames.dtype} {frames.shape}"
            raise ValueError(f"camera {cam!r} ({key}): expected uint8 {list(shape)}, got {got}")
    for key, values in ((keys.state, episode.state), (keys.action, episode.action)):
        shape = (n, *features[key]["shape"])
        if np.shape(values) != shape:
            raise ValueError(f"{key}: expected {list(shape)}, got {list(np.shape(values))}")


def _episode_buffer(dataset, episode: EpisodeData, keys: schema.DatasetKeys) -> dict[str, Any]:
    """The episode as LeRobot's writer buffers it frame by frame (``add_frame``), built at once: its
    ``episode_index``, ``frame_index`` and ``timestamp`` (k / fps), the task per frame, state and action in
    the features' dtypes, and a None per frame for each video (whose mp4 is handed over finished);
    ``index`` and ``task_index`` are placeholders ``save_episode`` overwrites."""
    n = episode.num_frames
    features = dataset.features
    buffer: dict[str, Any] = {"size": n, "task": [episode.task] * n}
    frame_index = np.arange(n)
    for key in features:
        buffer[key] = [None] * n if features[key]["dtype"] == "video" else frame_index
    buffer["episode_index"] = dataset.meta.total_episodes
    buffer["timestamp"] = (frame_index / dataset.fps).astype(np.float32)
    buffer[keys.state] = np.asarray(episode.state, dtype=features[keys.state]["dtype"])
    buffer[keys.action] = np.asarray(episode.action, dtype=features[keys.action]["dtype"])
    return buffer


def _video_temp_path(root: Path, key: str) -> Path:
    """A fresh mp4 path in its own temporary folder under ``root`` (LeRobot moves the file and removes the folder)."""
    return Path(tempfile.mkdtemp(dir=root)) / f"{key.replace('/', '_')}.mp4"


class _FinishedVideos:
    """Stands where LeRobot's streaming encoder stands in its writer (``StreamingVideoEncoder``'s
    ``finish_episode`` / ``cancel_episode`` / ``close``), holding videos encoded by our own encoders:
    `hand_over` gives it an episode's `video.EpisodeEncoder`s (running), and ``save_episode``, after
    writing the episode's parquet, takes their finished files and per-channel stats from
    `finish_episode`. Frames are never fed to it (``add_frame`` is not used)."""

    def __init__(self):
        self._pending: dict[str, video.EpisodeEncoder] = {}
        self._num_frames = 0

    def hand_over(self, encoders: dict[str, video.EpisodeEncoder], num_frames: int) -> None:
        """Hold ``encoders`` (dataset key -> encoder of an episode of ``num_frames`` frames) for the next
        ``save_episode``."""
        self._pending, self._num_frames = dict(encoders), num_frames

    def finish_episode(self) -> dict[str, tuple[Path, dict[str, np.ndarray] | None]]:
        """Wait for the held encoders: dataset key -> (mp4 path, stats); RuntimeError unless each mp4's
        index holds the episode's frames."""
        videos = {key: enc.result() for key, enc in self._pending.items()}
        self._pending = {}
        bad = {key: v.frames for key, v in videos.items() if v.frames != self._num_frames}
        if bad:
            raise RuntimeError(f"encoded videos hold {bad} frames, expected {self._num_frames}")
        return {key: (v.path, v.stats) for key, v in videos.items()}

    def start_episode(self, *args, **kwargs) -> None:
        raise RuntimeError("the lean writer takes finished videos: write episodes with write_shard, not add_frame")

    def feed_frame(self, *args, **kwargs) -> None:
        raise RuntimeError("the lean writer takes finished videos: write episodes with write_shard, not add_frame")

    def cancel_episode(self) -> None:
        self._pending = {}

    def close(self) -> None:
        self._pending = {}


def open_dataset(root: str | Path, repo_id: str | None = None, decode_backend: str = "pyav", **kwargs):
    """Open a local dataset read-only, offline, decoding video with ``decode_backend``."""
    root = Path(root)
    if repo_id is None:
        repo_id = dataset_repo_id(root)
    return _lerobot()(repo_id, root=root, video_backend=decode_backend, **kwargs)


def dataset_repo_id(root: str | Path) -> str:
    """A repo id for a local dataset (LeRobot's info.json does not store one)."""
    return f"local/{Path(root).resolve().name}"


def is_complete_dataset(root: str | Path) -> bool:
    """True when ``root`` holds a finalized dataset (info, episodes and data parquet present)."""
    root = Path(root)
    info = root / "meta" / "info.json"
    try:
        total = json.loads(info.read_text()).get("total_episodes", 0)
    except (OSError, ValueError):
        return False
    episodes = any((root / "meta" / "episodes").rglob("*.parquet"))
    return total > 0 and episodes and any((root / "data").rglob("*.parquet"))


def decode_episode_frames(root: str | Path, export: ExportConfig, episode: int = 0,
                          max_frames: int = 8) -> tuple[dict[str, np.ndarray], list[int]]:
    """Up to ``max_frames`` evenly spaced frames of ``episode`` decoded from the dataset's videos:
    (camera -> uint8 [K, H, W, 3], the K frame indices within the episode)."""
    ds = open_dataset(root, decode_backend=export.decode_backend, episodes=[episode])
    keys = schema.DatasetKeys.from_config(export)
    idx = evenly_spaced(len(ds), max_frames)
    out: dict[str, list] = {c: [] for c in keys.images}
    for i in idx:
        item = ds[int(i)]
        for c, key in keys.images.items():
            out[c].append(to_uint8(np.transpose(item[key].numpy(), (1, 2, 0))))
    return {c: np.stack(v) for c, v in out.items()}, [int(i) for i in idx]
