"""Another LeRobot dataset's schema and data, read as values (codebase v3.0 layout).

`DatasetInfo.read(root)` reads ``meta/info.json``: fps, robot type, episode count and the features
(key -> dtype, shape, names; a video feature's ``info`` holds its codec and pixel format), without
LeRobot's per-frame bookkeeping columns (`BOOKKEEPING`). `schema_differences` lists what keeps two
datasets from merging (what LeRobot's aggregation compares: fps, robot type, feature keys, dtypes,
shapes, names, and of a video its codec, pixel format, size and rate, not its encoder settings).
`read_columns` reads vector columns of ``data/*.parquet``; `feature_range` a dimension's observed
range from ``meta/stats.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airvla_synth.errors import InputError
from airvla_synth.scene.cameras import ImageSize

INFO = Path("meta") / "info.json"
STATS = Path("meta") / "stats.json"
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
"""Features LeRobot adds to every dataset itself."""
ENCODER_SETTINGS = ("video.g", "video.crf", "video.preset", "video.fast_decode", "video.extra_options",
                    "video.video_backend")
"""Video ``info`` entries of how a video was encoded, which need not agree for a merge
(lerobot.configs.video.VIDEO_ENCODER_INFO_KEYS)."""
CODEC_ENCODERS = {"av1": ("libsvtav1", "libaom-av1"), "h264": ("h264", "libx264"), "hevc": ("hevc", "libx265")}
"""Stream codec (``video.codec``) -> the PyAV encoders LeRobot can write it with (first: the choice)."""


@dataclass(frozen=True)
class DatasetInfo:
    """A LeRobot dataset's ``meta/info.json``: ``features`` without the bookkeeping columns, in file order."""

    root: Path
    fps: int
    robot_type: str | None
    total_episodes: int
    features: dict[str, dict] = field(default_factory=dict)

    @property
    def info_path(self) -> Path:
        return self.root / INFO

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    @property
    def image_keys(self) -> list[str]:
        """Keys of image-like features (video, or stored as images)."""
        return [k for k, f in self.features.items() if f.get("dtype") in ("video", "image")]

    def image_size(self, key: str) -> ImageSize:
        """Width x height of RGB image feature ``key`` (axes by its names, else H, W, C or C, H, W);
        InputError unless it has 3 channels."""
        f = self.features[key]
        shape = [int(s) for s in f.get("shape", ())]
        names = list(f.get("names") or [])
        if len(shape) == 3 and len(names) == 3 and {"height", "width", "channels"} <= set(names):
            h, w, c = (shape[names.index(n)] for n in ("height", "width", "channels"))
        elif len(shape) == 3 and shape[-1] == 3:
            h, w, c = shape
        elif len(shape) == 3 and shape[0] == 3:
            c, h, w = shape
        else:
            raise InputError(f"image feature {key!r}: cannot read height, width and channels from shape {shape}, "
                             f"names {names}", self.info_path, f"features.{key}.shape")
        if c != 3:
            raise InputError(f"image feature {key!r}: {c} channels; only RGB (3) video can be written",
                             self.info_path, f"features.{key}.shape")
        return ImageSize(w, h)

    def video_info(self, key: str) -> dict:
        return dict(self.features[key].get("info") or {})

    def vector_names(self, key: str) -> list[str]:
        """Per-dimension names of a 1-D feature (a list, or LeRobot's older ``{"motors": [...]}``)."""
        f = self.features[key]
        names = f.get("names")
        if isinstance(names, dict) and len(names) == 1:
            names = next(iter(names.values()))
        shape = [int(s) for s in f.get("shape", ())]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InputError(f"{key}: the dimensions have no names ({names!r}), so they cannot be mapped",
                             self.info_path, f"features.{key}.names")
        if len(shape) != 1 or shape[0] != len(names):
            raise InputError(f"{key}: shape {shape} does not match its {len(names)} names", self.info_path,
                             f"features.{key}.shape")
        return names

    @staticmethod
    def read(root: str | Path, field_name: str = "export.match") -> DatasetInfo:
        """Read ``root/meta/info.json``; InputError naming the file (and ``field_name``) when it is not one."""
        root = Path(root)
        path = root / INFO
        if not path.is_file():
            raise InputError("not a LeRobot dataset: meta/info.json not found", path, field_name)
        try:
            doc = json.loads(path.read_text())
            features = {k: v for k, v in doc["features"].items() if k not in BOOKKEEPING}
            return DatasetInfo(root=root, fps=int(doc["fps"]), robot_type=doc.get("robot_type"),
                               total_episodes=int(doc.get("total_episodes", 0)), features=features)
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise InputError(f"not a LeRobot info.json ({type(exc).__name__}: {exc})", path, field_name) from None


def encoder_for_codec(codec: str, current: str, where: tuple = (None, None)) -> str:
    """The PyAV encoder to write stream codec ``codec`` with: ``current`` when it writes that codec."""
    if codec not in CODEC_ENCODERS:
        raise InputError(f"video codec {codec!r} cannot be written (codecs: {', '.join(CODEC_ENCODERS)})", *where)
    encoders = CODEC_ENCODERS[codec]
    return current if current in encoders else encoders[0]


def _video_signature(f: dict) -> dict:
    return {k: v for k, v in (f.get("info") or {}).items() if k not in ENCODER_SETTINGS}


def schema_differences(a: DatasetInfo, b: DatasetInfo) -> list[str]:
    """What keeps datasets ``a`` and ``b`` from merging, one line per difference (empty: none)."""
    out = []
    if a.fps != b.fps:
        out.append(f"fps: {a.fps} vs {b.fps}")
    if a.robot_type != b.robot_type:
        out.append(f"robot_type: {a.robot_type!r} vs {b.robot_type!r}")
    for key in a.features:
        if key not in b.features:
            out.append(f"{key}: only in {a.root}")
    for key in b.features:
        if key not in a.features:
            out.append(f"{key}: only in {b.root}")
    for key in (k for k in a.features if k in b.features):
        fa, fb = a.features[key], b.features[key]
        for part in ("dtype", "shape", "names"):
            va, vb = fa.get(part), fb.get(part)
            if part == "shape":
                va, vb = list(va or []), list(vb or [])
            if va != vb:
                out.append(f"{key} {part}: {va} vs {vb}")
        video = fa.get("dtype") == "video" and fb.get("dtype") == "video"
        if video:
            sa, sb = _video_signature(fa), _video_signature(fb)
            for k in sorted(set(sa) | set(sb)):
                if sa.get(k) != sb.get(k):
                    out.append(f"{key} {k.removeprefix('video.')}: {sa.get(k)!r} vs {sb.get(k)!r}")
        skip = ("dtype", "shape", "names", "info") if video else ("dtype", "shape", "names")
        rest_a = {k: v for k, v in fa.items() if k not in skip}
        rest_b = {k: v for k, v in fb.items() if k not in skip}
        if rest_a != rest_b:
            out.append(f"{key} other entries: {rest_a} vs {rest_b}")
    return out


def read_columns(root: str | Path, keys: tuple[str, ...], max_frames: int = 200_000) -> dict[str, np.ndarray]:
    """Columns ``keys`` (vectors -> [N, D] float64) plus ``episode_index`` and ``frame_index`` [N] of the
    dataset's frames in episode and frame order (at most ``max_frames``, whole files)."""
    import pandas as pd  # lazy: pandas is slow to import

    files = sorted((Path(root) / "data").rglob("*.parquet"))
    columns = [*keys, "episode_index", "frame_index"]
    frames, n = [], 0
    for path in files:
        try:
            frame = pd.read_parquet(path, columns=columns)
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"cannot read columns {columns}: {exc}", path) from None
        frames.append(frame)
        n += len(frame)
        if n >= max_frames:
            break
    if not frames:
        empty = {k: np.zeros((0, 0)) for k in keys}
        return empty | {"episode_index": np.zeros(0, np.int64), "frame_index": np.zeros(0, np.int64)}
    table = pd.concat(frames, ignore_index=True).sort_values(["episode_index", "frame_index"], kind="stable")
    out = {k: np.stack([np.asarray(v, dtype=np.float64).reshape(-1) for v in table[k]]) for k in keys}
    out["episode_index"] = table["episode_index"].to_numpy(dtype=np.int64)
    out["frame_index"] = table["frame_index"].to_numpy(dtype=np.int64)
    return out


def feature_range(root: str | Path, key: str, dim: int) -> tuple[float, float] | None:
    """(min, max) of dimension ``dim`` of feature ``key`` from ``meta/stats.json`` (None when absent)."""
    path = Path(root) / STATS
    try:
        stats = json.loads(path.read_text())[key]
        return float(np.asarray(stats["min"]).reshape(-1)[dim]), float(np.asarray(stats["max"]).reshape(-1)[dim])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None
