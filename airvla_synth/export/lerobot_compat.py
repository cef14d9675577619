"""The one place airvla_synth touches LeRobot's non-public names (and one of Hugging Face ``datasets``').

LeRobot's public API (``lerobot.datasets.__all__``: ``LeRobotDataset``, ``LeRobotDatasetMetadata``,
``aggregate_datasets``, ...; ``lerobot.configs``, ``lerobot.envs``, ``lerobot.policies``,
``lerobot.processor``) is imported where it is used. Everything else the export needs lives here, in
`TOUCH_POINTS`, and is checked against the installed lerobot when this module is imported: every name
must exist, be what it was (function, class, method, constant) and take the parameters it is called
with. Anything that moved raises `LeRobotCompatError` naming the installed version, the name and what
changed, e.g. ``lerobot 0.7.0: LeRobotDataset has no _build_streaming_encoder; airvla_synth supports
lerobot 0.6.1``. A different version whose names all check out only warns.

What the names are for:

- **The lean write path** (`lean_dataset_class`, used by `airvla_synth.export.lerobot.write_shard`):
  ``LeRobotDataset._build_streaming_encoder`` is overridden so that the writer's streaming encoder (the
  writer's ``_streaming_encoder``, read back by `streaming_encoder_of`) is an object holding videos
  encoded elsewhere; the writer calls it as it calls ``StreamingVideoEncoder`` (``start_episode``,
  ``feed_frame``, ``finish_episode`` -> key -> (mp4 path, stats), ``cancel_episode``, ``close``). The
  writers of that class (only those: the process's other writers are untouched) skip
  ``dataset_writer.embed_images`` (a per-row ``datasets.map``, ~1 ms a row) for a table without a column
  that needs embedding (``datasets.features.features.require_storage_embed``), where it returns the
  table unchanged.
- **The one-pass merge** (`airvla_synth.export.merge.aggregate_in_one_pass`): LeRobot's aggregation
  steps (``lerobot.datasets.aggregate``: ``validate_all_metadata``,
  ``merge_video_feature_info_for_aggregate``, ``update_data_df``, ``finalize_aggregation``), its
  metadata loaders and writers (``io_utils``), its file layout and rotation (``utils``) and its video
  helpers (``video_utils``). ``update_meta_data`` (with its index dictionaries, `video_index`) is what
  `airvla_synth.export.merge.renumber_episodes` does to all sources' episode rows at once; the product
  does not call it: it is kept, with its test here, as LeRobot's own statement of the renumbering that
  `renumber_episodes` reproduces (a change of it in a new lerobot is a change the merge must follow).
- **Evaluation and the env plugin**: ``lerobot.utils.feature_utils.dataset_to_policy_features`` (the
  env's policy features, `airvla_synth.evaluation.lerobot_policy`) and
  ``lerobot.envs.utils.freeze_after_episode_end`` (the plugin's vector env).
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import inspect
import types
import warnings
from dataclasses import dataclass
from typing import Any

SUPPORTED_VERSIONS = ("0.6.1",)
"""The lerobot versions whose internals this module was written against (``pyproject.toml`` pins one)."""


class LeRobotCompatError(ImportError):
    """The installed lerobot lacks (or changed) a non-public name airvla_synth relies on."""


@dataclass(frozen=True)
class TouchPoint:
    """One non-public name: ``module`` (importable), ``name`` (``Class.attribute`` for a member), ``kind``
    (``function``, ``class``, ``method``, ``staticmethod``, ``constant``) and, for callables, the leading
    parameters it is called with, in order (``self`` / ``cls`` left out); ``use``: what it is for."""

    module: str
    name: str
    kind: str
    parameters: tuple[str, ...] = ()
    use: str = ""

    @property
    def qualified(self) -> str:
        return f"{self.module}.{self.name}"


_WRITER = "lerobot.datasets.dataset_writer"
_DATASET = "lerobot.datasets.lerobot_dataset"
_VIDEO = "lerobot.datasets.video_utils"
_AGGREGATE = "lerobot.datasets.aggregate"
_IO = "lerobot.datasets.io_utils"
_UTILS = "lerobot.datasets.utils"
_FLOW = "lerobot.policies.common.flow_matching"

TOUCH_POINTS = (
    # the lean write path
    TouchPoint(_DATASET, "LeRobotDataset._build_streaming_encoder", "staticmethod",
               ("fps", "rgb_encoder", "depth_encoder", "encoder_queue_maxsize", "encoder_threads"),
               "overridden: the writer's streaming encoder holds videos encoded by export.video"),
    TouchPoint(_WRITER, "DatasetWriter", "class", use="the writer LeRobotDataset.create makes; subclassed"),
    TouchPoint(_WRITER, "DatasetWriter.__init__", "method",
               ("meta", "root", "rgb_encoder", "depth_encoder", "encoder_threads", "batch_encoding_size",
                "streaming_encoder"),
               "keeps streaming_encoder as its _streaming_encoder (read back by streaming_encoder_of)"),
    TouchPoint(_WRITER, "DatasetWriter._save_episode_data", "method", ("episode_buffer",),
               "re-bound in the lean writer with embed_images skipped when nothing needs embedding"),
    TouchPoint(_WRITER, "embed_images", "function", ("dataset",), "what _save_episode_data calls by that name"),
    TouchPoint("datasets.features.features", "require_storage_embed", "function", ("feature",),
               "whether a table column needs embed_images"),
    TouchPoint(_VIDEO, "StreamingVideoEncoder.start_episode", "method", ("video_keys", "temp_dir"),
               "refused by the lean writer's encoder (frames are never fed)"),
    TouchPoint(_VIDEO, "StreamingVideoEncoder.feed_frame", "method", ("video_key", "image"), "as above"),
    TouchPoint(_VIDEO, "StreamingVideoEncoder.finish_episode", "method", (),
               "save_episode takes key -> (mp4 path, stats) from it"),
    TouchPoint(_VIDEO, "StreamingVideoEncoder.cancel_episode", "method", (), "called by the writer on clear"),
    TouchPoint(_VIDEO, "StreamingVideoEncoder.close", "method", (), "called by the writer on finalize"),
    # the one-pass merge
    TouchPoint(_AGGREGATE, "validate_all_metadata", "function", ("all_metadata",), "fps, robot type, features"),
    TouchPoint(_AGGREGATE, "merge_video_feature_info_for_aggregate", "function", ("all_metadata",),
               "the merged video features"),
    TouchPoint(_AGGREGATE, "update_data_df", "function", ("df", "src_meta", "dst_meta"),
               "a source data file's rows renumbered"),
    TouchPoint(_AGGREGATE, "update_meta_data", "function", ("df", "dst_meta", "meta_idx", "data_idx", "videos_idx"),
               "one source's episode rows renumbered (what merge.renumber_episodes does for all)"),
    TouchPoint(_AGGREGATE, "finalize_aggregation", "function", ("aggr_meta", "all_metadata"),
               "tasks, info and stats of the merged dataset"),
    TouchPoint(_IO, "load_info", "function", ("local_dir",), "a source's info.json"),
    TouchPoint(_IO, "load_tasks", "function", ("local_dir",), "a source's tasks.parquet"),
    TouchPoint(_IO, "load_stats", "function", ("local_dir",), "a source's stats.json"),
    TouchPoint(_IO, "to_parquet_one_row_group_per_episode", "function", ("df", "path"), "a merged data file"),
    TouchPoint(_IO, "get_file_size_in_mb", "function", ("file_path",), "video file rotation"),
    TouchPoint(_IO, "get_parquet_file_size_in_mb", "function", ("parquet_path",), "data file rotation"),
    TouchPoint(_UTILS, "check_version_compatibility", "function", ("repo_id", "version_to_check", "current_version"),
               "a source's codebase version"),
    TouchPoint(_UTILS, "update_chunk_file_indices", "function", ("chunk_idx", "file_idx", "chunks_size"),
               "the next (chunk, file)"),
    TouchPoint(_UTILS, "EPISODES_DIR", "constant"),
    TouchPoint(_UTILS, "DEFAULT_DATA_PATH", "constant"),
    TouchPoint(_UTILS, "DEFAULT_VIDEO_PATH", "constant"),
    TouchPoint(_UTILS, "DEFAULT_CHUNK_SIZE", "constant"),
    TouchPoint(_UTILS, "DEFAULT_DATA_FILE_SIZE_IN_MB", "constant"),
    TouchPoint(_UTILS, "DEFAULT_VIDEO_FILE_SIZE_IN_MB", "constant"),
    TouchPoint(_VIDEO, "concatenate_video_files", "function",
               ("input_video_paths", "output_video_path", "overwrite", "compatibility_check"),
               "one stream copy of a merged mp4's sources"),
    TouchPoint(_VIDEO, "get_video_duration_in_s", "function", ("video_path",), "a source mp4's time offset"),
    TouchPoint(_VIDEO, "decode_video_frames", "function", ("video_path", "timestamps", "tolerance_s", "backend"),
               "bench/write_path.py: LeRobot's decode speed of a shard's videos"),
    # evaluation and the env plugin
    TouchPoint("lerobot.utils.feature_utils", "dataset_to_policy_features", "function", ("features",),
               "the env's policy features from the export's dataset features"),
    TouchPoint("lerobot.envs.utils", "freeze_after_episode_end", "function", ("env_fn",),
               "the plugin's vector env: a finished sub-env replays its last step"),
    TouchPoint("lerobot.utils.import_utils", "register_third_party_plugins", "function", (),
               "evaluate: a lerobot_policy_* plugin's policy type registered before its checkpoint loads"),
    # the airflow policy plugin (plugins/lerobot_policy_airflow): LeRobot's own flow-matching samplers
    TouchPoint(_FLOW, "sample_noise", "function", ("shape", "device"), "x_1 ~ N(0, I) of a training pair"),
    TouchPoint(_FLOW, "sample_time_beta", "function", ("bsize", "device"), "the training time tau"),
    TouchPoint(_FLOW, "euler_integrate", "function", ("denoise_fn", "noise", "num_steps"),
               "sampling, with its RTC hook"),
)
"""Every non-public name the package uses (tests/export/test_lerobot_compat.py checks each one's behaviour)."""


def installed_version() -> str:
    """The installed lerobot's version (its distribution metadata)."""
    return importlib.metadata.version("lerobot")


def _resolve(point: TouchPoint) -> tuple[Any, str | None]:
    """(the object, None) or (None, what is wrong)."""
    try:
        obj = importlib.import_module(point.module)
    except ImportError as exc:
        return None, f"module {point.module} cannot be imported ({exc})"
    owner_name = point.module
    for part in point.name.split("."):
        if inspect.isclass(obj) and part in vars(obj):
            raw = vars(obj)[part]
        elif hasattr(obj, part):
            raw = inspect.getattr_static(obj, part)
        else:
            return None, f"{owner_name.rsplit('.', 1)[-1]} has no {part}"
        owner_name, obj = part, raw
    return obj, None


def _problem(point: TouchPoint, obj: Any) -> str | None:
    """What is wrong with the resolved ``obj`` for ``point`` (None: nothing)."""
    label = point.name
    if point.kind == "constant":
        return None if isinstance(obj, (str, int, float)) else f"{label} is no longer a constant ({type(obj).__name__})"
    if point.kind == "class":
        return None if inspect.isclass(obj) else f"{label} is no longer a class"
    if point.kind == "staticmethod" and not isinstance(obj, staticmethod):
        return f"{label} is no longer a staticmethod ({type(obj).__name__})"
    fn = obj.__func__ if isinstance(obj, (staticmethod, classmethod)) else obj
    if not callable(fn):
        return f"{label} is no longer callable"
    params = [p for p in inspect.signature(fn).parameters if p not in ("self", "cls")]
    if tuple(params[:len(point.parameters)]) != point.parameters:
        return f"{label} takes ({', '.join(params)}), expected ({', '.join(point.parameters)}, ...)"
    return None


def problems(points: tuple[TouchPoint, ...] = TOUCH_POINTS) -> list[str]:
    """One line per touch point the installed lerobot does not provide as expected (empty: all do)."""
    out = []
    for point in points:
        obj, missing = _resolve(point)
        problem = missing if missing is not None else _problem(point, obj)
        if problem is not None:
            out.append(problem)
    if not out:
        save = _resolve(TouchPoint(_WRITER, "DatasetWriter._save_episode_data", "method"))[0]
        if "embed_images" not in save.__code__.co_names:
            out.append("DatasetWriter._save_episode_data no longer calls embed_images")
    return out


def check(points: tuple[TouchPoint, ...] = TOUCH_POINTS, version: str | None = None) -> None:
    """LeRobotCompatError naming the version and every touch point that moved; a warning for an untested
    version whose names all check out."""
    version = installed_version() if version is None else version
    found = problems(points)
    supported = ", ".join(SUPPORTED_VERSIONS)
    if found:
        raise LeRobotCompatError(f"lerobot {version}: {'; '.join(found)}; airvla_synth supports lerobot {supported}")
    if version not in SUPPORTED_VERSIONS:
        warnings.warn(f"lerobot {version}: airvla_synth was written against lerobot {supported}; the non-public "
                      "names it uses are all present", stacklevel=2)


check()

# Below, only names checked above.
import datasets  # noqa: E402 - after the check: HF datasets is slow to import, and lerobot needs it anyway
from datasets.features.features import require_storage_embed  # noqa: E402
from lerobot.datasets import aggregate, dataset_writer, io_utils, utils, video_utils  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.envs import utils as env_utils  # noqa: E402
from lerobot.policies.common import flow_matching  # noqa: E402
from lerobot.utils import feature_utils, import_utils  # noqa: E402

datasets.disable_progress_bars()  # HF datasets draws a "Map" bar per saved episode; the pipeline shows its own

EPISODES_DIR: str = utils.EPISODES_DIR
DATA_PATH: str = utils.DEFAULT_DATA_PATH
"""``data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`` (relative to a dataset root)."""
VIDEO_PATH: str = utils.DEFAULT_VIDEO_PATH
"""``videos/{video_key}/chunk-.../file-....mp4``."""
CHUNK_SIZE: int = utils.DEFAULT_CHUNK_SIZE
"""Files per chunk folder."""
DATA_FILE_MB: float = utils.DEFAULT_DATA_FILE_SIZE_IN_MB
VIDEO_FILE_MB: float = utils.DEFAULT_VIDEO_FILE_SIZE_IN_MB
"""LeRobot's default file size limits, MB."""

validate_all_metadata = aggregate.validate_all_metadata
merge_video_feature_info = aggregate.merge_video_feature_info_for_aggregate
update_data_df = aggregate.update_data_df
finalize_aggregation = aggregate.finalize_aggregation
load_info = io_utils.load_info
load_tasks = io_utils.load_tasks
load_stats = io_utils.load_stats
to_parquet_one_row_group_per_episode = io_utils.to_parquet_one_row_group_per_episode
file_size_mb = io_utils.get_file_size_in_mb
parquet_file_size_mb = io_utils.get_parquet_file_size_in_mb
check_version_compatibility = utils.check_version_compatibility
next_chunk_file = utils.update_chunk_file_indices
concatenate_video_files = video_utils.concatenate_video_files
video_duration_s = video_utils.get_video_duration_in_s
decode_video_frames = video_utils.decode_video_frames
dataset_to_policy_features = feature_utils.dataset_to_policy_features
freeze_after_episode_end = env_utils.freeze_after_episode_end
register_third_party_plugins = import_utils.register_third_party_plugins
sample_noise = flow_matching.sample_noise
sample_time_beta = flow_matching.sample_time_beta
euler_integrate = flow_matching.euler_integrate


# ----------------------------------------------------------------------------- merge
def meta_index() -> dict:
    """``update_meta_data``'s ``meta_idx``: the episodes files keep their own (chunk, file) (offset 0)."""
    return {"chunk": 0, "file": 0}


def data_index(src_to_dst: dict[tuple[int, int], tuple[int, int]]) -> dict:
    """``update_meta_data``'s ``data_idx``: source data file (chunk, file) -> merged data file."""
    return {"chunk": 0, "file": 0, "src_to_dst": dict(src_to_dst)}


def video_index(src_to_dst: dict[tuple[int, int], tuple[int, int]],
                src_to_offset: dict[tuple[int, int], float]) -> dict:
    """One camera's entry of ``update_meta_data``'s ``videos_idx``: source mp4 (chunk, file) -> merged mp4
    and the time (s) at which it starts there."""
    return {"chunk": 0, "file": 0, "latest_duration": 0.0, "episode_duration": 0.0,
            "src_to_dst": dict(src_to_dst), "src_to_offset": dict(src_to_offset)}


def update_meta_data(episodes, dst_meta, data_src_to_dst: dict, videos: dict[str, dict]):
    """A source episodes table's rows (pandas, changed in place and returned) renumbered after what
    ``dst_meta`` holds so far, their data files mapped by ``data_src_to_dst`` and each camera's by
    ``videos`` (key -> `video_index`)."""
    return aggregate.update_meta_data(episodes, dst_meta, meta_index(), data_index(data_src_to_dst), videos)


# ----------------------------------------------------------------------------- lean writer
def _embed_images_when_needed(dataset):
    """``embed_images`` for a table with a column that needs it; the table itself otherwise (where
    ``embed_images`` would return it unchanged, after a per-row ``datasets.map``)."""
    if any(require_storage_embed(f) for f in dataset.features.values()):
        return dataset_writer.embed_images(dataset)
    return dataset


def _with_globals(fn: types.FunctionType, **names: Any) -> types.FunctionType:
    """``fn``'s code bound to a copy of its module's globals with ``names`` replaced (the module keeps its own)."""
    scope = dict(fn.__globals__)
    scope.update(names)
    out = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    out.__kwdefaults__, out.__qualname__, out.__doc__ = fn.__kwdefaults__, fn.__qualname__, fn.__doc__
    return out


class LeanDatasetWriter(dataset_writer.DatasetWriter):
    """LeRobot's writer, saving an episode's table without ``embed_images`` when no column needs it."""

    _save_episode_data = _with_globals(dataset_writer.DatasetWriter._save_episode_data,
                                       embed_images=_embed_images_when_needed)


@functools.cache
def lean_dataset_class(make_encoder) -> type[LeRobotDataset]:
    """``LeRobotDataset`` whose ``create(..., streaming_encoding=True)`` gives its writer ``make_encoder()``
    as streaming encoder, and whose writer is a `LeanDatasetWriter` (made once per ``make_encoder``)."""

    class LeanLeRobotDataset(LeRobotDataset):
        @staticmethod
        def _build_streaming_encoder(fps, rgb_encoder, depth_encoder, encoder_queue_maxsize, encoder_threads):
            return make_encoder()

        @classmethod
        def create(cls, *args, **kwargs):
            dataset = super().create(*args, **kwargs)
            if type(dataset.writer) is dataset_writer.DatasetWriter:
                dataset.writer.__class__ = LeanDatasetWriter
            return dataset

    return LeanLeRobotDataset


def streaming_encoder_of(dataset: LeRobotDataset):
    """The streaming encoder a dataset's writer holds (None without one)."""
    return dataset.writer._streaming_encoder
