"""`airvla_synth.export.lerobot_compat`: every non-public LeRobot name it lists exists in the installed
lerobot and behaves as the module assumes (one test per touch point, or per group of names used
together); a name that moved, or a changed signature, is refused with an error naming the version and
the name; and no module of the package other than it reaches LeRobot's non-public names."""

from __future__ import annotations

import ast
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import pattern_frames

from airvla_synth.config import load_config
from airvla_synth.episode import dataset_episode, sample_frames
from airvla_synth.export import lerobot_compat as lr
from airvla_synth.export.lerobot import _FinishedVideos, encoder_config, write_shard
from airvla_synth.export.video import image_stats
from airvla_synth.geometry import quat_from_yaw

REPO = Path(__file__).resolve().parents[2]
RES = 32
COVERED: dict[str, str] = {}
"""Touch point name -> the test below that checks its behaviour."""


def covers(*names: str):
    def mark(fn):
        for name in names:
            COVERED[name] = fn.__name__
        return fn
    return mark


def _features():
    video = {"dtype": "video", "shape": (RES, RES, 3), "names": ["height", "width", "channels"]}
    return {"observation.images.forward": video,
            "observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]}}


class _RecordingVideos(_FinishedVideos):
    """The lean writer's encoder, recording which of its methods LeRobot's writer calls."""

    calls: list[str] = []

    def cancel_episode(self) -> None:
        _RecordingVideos.calls.append("cancel_episode")
        super().cancel_episode()

    def close(self) -> None:
        _RecordingVideos.calls.append("close")
        super().close()


@covers("LeRobotDataset._build_streaming_encoder", "DatasetWriter", "DatasetWriter.__init__",
        "StreamingVideoEncoder.cancel_episode", "StreamingVideoEncoder.close")
def test_the_writer_holds_the_built_encoder_and_calls_cancel_and_close(tmp_path):
    cls = lr.lean_dataset_class(_RecordingVideos)
    ds = cls.create(repo_id="t/x", fps=10, features=_features(), root=tmp_path / "d", use_videos=True,
                    streaming_encoding=True, rgb_encoder=encoder_config(load_config("ci_tiny").export))
    encoder = lr.streaming_encoder_of(ds)
    assert type(encoder) is _RecordingVideos and type(ds.writer) is lr.LeanDatasetWriter
    _RecordingVideos.calls = []
    ds.clear_episode_buffer()
    assert _RecordingVideos.calls == ["cancel_episode"]
    ds.finalize()
    assert _RecordingVideos.calls[-1] == "close"
    # LeRobot's own class still builds its own encoder, in a writer of its own class
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.video_utils import StreamingVideoEncoder

    plain = LeRobotDataset.create(repo_id="t/y", fps=10, features=_features(), root=tmp_path / "p", use_videos=True,
                                  streaming_encoding=True)
    assert type(lr.streaming_encoder_of(plain)) is StreamingVideoEncoder
    assert type(plain.writer) is lr.dataset_writer.DatasetWriter
    plain.finalize()


def _episode(n: int):
    t = np.arange(5 * (n - 1) + 1) / 50
    p = np.stack([np.cos(t), np.sin(t), 1.0 + 0.1 * t], axis=1)
    x = np.concatenate([p, np.zeros_like(p), quat_from_yaw(0.5 * t)], axis=1)
    frames = sample_frames(t, x, np.clip(1.0 - 0.2 * t, 0, 1), np.where(t > 1.0, 1.0, -1.0), fps=10)
    return dataset_episode(frames, pattern_frames(len(frames), 1, RES), "fly through the gate", {})


@covers("StreamingVideoEncoder.finish_episode", "StreamingVideoEncoder.start_episode",
        "StreamingVideoEncoder.feed_frame")
def test_save_episode_takes_finished_videos_and_their_stats(tmp_path):
    """``save_episode`` takes key -> (mp4, stats) from ``finish_episode`` (the mp4 moved into the dataset,
    the stats scaled by 1/255 into stats.json), and never starts or feeds the encoder."""
    cfg = load_config("ci_tiny")
    ep = _episode(12)
    root = write_shard(tmp_path / "shard", [ep], cfg.export, RES, cfg.fps)
    mp4s = sorted(root.glob("videos/*/chunk-000/file-000.mp4"))
    assert len(mp4s) == 3 and not list(tmp_path.glob(".shard.videos.partial-*"))
    stats = json.loads((root / "meta" / "stats.json").read_text())["observation.images.forward"]
    ours = image_stats(ep.images["forward"])  # what our encoder handed over, per channel in 0..255
    for name in ("min", "max", "mean", "std", "q50"):
        np.testing.assert_allclose(np.asarray(stats[name]).reshape(-1), ours[name] / 255.0, rtol=1e-6, err_msg=name)
    assert stats["count"] == [len(ep.images["forward"])]


@covers("DatasetWriter._save_episode_data", "embed_images", "require_storage_embed")
def test_embed_images_is_skipped_only_where_it_changes_nothing_and_only_in_the_lean_writer(tmp_path):
    import datasets

    from airvla_synth.export.lerobot import _lerobot

    plain = datasets.Dataset.from_dict({"state": [[1.0, 2.0], [3.0, 4.0]], "episode_index": [0, 0]})
    embedded = lr.dataset_writer.embed_images(plain)
    assert embedded.to_dict() == plain.to_dict() and embedded.features == plain.features  # what skipping keeps
    assert lr._embed_images_when_needed(plain) is plain
    images = datasets.Dataset.from_dict({"img": [np.zeros((2, 2, 3), np.uint8)]},
                                        features=datasets.Features({"img": datasets.Image()}))
    assert any(lr.require_storage_embed(f) for f in images.features.values())  # such a table is embedded
    # scoped: LeRobot's module keeps its own embed_images; only the lean writer's copy is bound to the skip
    _lerobot()
    assert lr.dataset_writer.embed_images.__module__ == "lerobot.datasets.io_utils"
    assert lr.dataset_writer.DatasetWriter._save_episode_data.__globals__["embed_images"] \
        is lr.dataset_writer.embed_images
    assert lr.LeanDatasetWriter._save_episode_data.__globals__["embed_images"] is lr._embed_images_when_needed


@pytest.fixture(scope="module")
def shard(tmp_path_factory):
    cfg = load_config("ci_tiny")
    return write_shard(tmp_path_factory.mktemp("compat") / "episode_000000", [_episode(15)], cfg.export, RES, cfg.fps)


@covers("load_info", "load_tasks", "load_stats", "check_version_compatibility", "EPISODES_DIR",
        "DEFAULT_DATA_PATH", "DEFAULT_VIDEO_PATH", "get_file_size_in_mb", "get_parquet_file_size_in_mb")
def test_metadata_loaders_and_file_layout(shard):
    info = lr.load_info(shard)
    assert (info.total_episodes, info.total_frames, info.fps) == (1, 15, 10)
    assert list(lr.load_tasks(shard).index) == ["fly through the gate"]
    assert lr.load_stats(shard)["observation.state"]["min"].shape == (7,)
    from lerobot.datasets import CODEBASE_VERSION

    lr.check_version_compatibility("t/x", info.codebase_version, CODEBASE_VERSION)  # no error
    assert (shard / lr.EPISODES_DIR).is_dir()
    data = shard / lr.DATA_PATH.format(chunk_index=0, file_index=0)
    mp4 = shard / lr.VIDEO_PATH.format(video_key="observation.images.forward", chunk_index=0, file_index=0)
    assert data.is_file() and mp4.is_file()
    assert lr.file_size_mb(mp4) == pytest.approx(mp4.stat().st_size / 1024**2)
    assert lr.parquet_file_size_mb(data) > 0  # uncompressed size from the parquet footer, not the file's


@covers("DEFAULT_CHUNK_SIZE", "DEFAULT_DATA_FILE_SIZE_IN_MB", "DEFAULT_VIDEO_FILE_SIZE_IN_MB",
        "update_chunk_file_indices")
def test_rotation_defaults_and_next_chunk_file():
    assert (lr.CHUNK_SIZE, lr.DATA_FILE_MB, lr.VIDEO_FILE_MB) == (1000, 100, 200)
    assert lr.next_chunk_file(0, 3, 1000) == (0, 4)
    assert lr.next_chunk_file(0, 999, 1000) == (1, 0)


@covers("get_video_duration_in_s", "concatenate_video_files")
def test_video_duration_is_the_offset_the_concatenation_shifts_by(shard, tmp_path):
    import av

    mp4 = shard / lr.VIDEO_PATH.format(video_key="observation.images.forward", chunk_index=0, file_index=0)
    duration = lr.video_duration_s(mp4)
    assert duration == pytest.approx(15 / 10, abs=1e-6)
    out = tmp_path / "two.mp4"
    lr.concatenate_video_files([mp4, mp4], out, compatibility_check=True)
    with av.open(str(mp4)) as c:
        one = [(p.pts, bytes(p)) for p in c.demux(video=0) if p.dts is not None]
        base = c.streams.video[0].time_base
    with av.open(str(out)) as c:
        two = [(p.pts, bytes(p)) for p in c.demux(video=0) if p.dts is not None]
    assert [b for _, b in two] == [b for _, b in one] * 2  # a stream copy
    shift = (two[len(one)][0] - one[0][0]) * base
    assert float(shift) == pytest.approx(duration, abs=1e-6)  # the second file starts at the first's duration


@covers("decode_video_frames")
def test_decode_video_frames_gives_the_frame_at_a_time(shard):
    from lerobot.datasets import LeRobotDataset

    mp4 = shard / lr.VIDEO_PATH.format(video_key="observation.images.forward", chunk_index=0, file_index=0)
    got = lr.decode_video_frames(mp4, [0.7], 1e-3, backend="pyav")
    want = LeRobotDataset("local/x", root=shard, video_backend="pyav")[7]["observation.images.forward"]
    assert tuple(got.shape) == (1, 3, RES, RES)
    np.testing.assert_array_equal(got[0].numpy(), want.numpy())


@covers("validate_all_metadata", "merge_video_feature_info_for_aggregate", "update_data_df", "update_meta_data",
        "finalize_aggregation", "to_parquet_one_row_group_per_episode")
def test_aggregation_steps_renumber_by_the_index_maps(shard, tmp_path):
    from lerobot.datasets import LeRobotDatasetMetadata

    from airvla_synth.export.merge import SourceMetadata

    src = SourceMetadata.read(shard)
    fps, robot_type, _ = lr.validate_all_metadata([src, src])
    features = lr.merge_video_feature_info([src, src])
    assert fps == 10 and set(features) == set(src.features)
    dst = LeRobotDatasetMetadata.create(repo_id="t/m", fps=fps, robot_type=robot_type, features=features,
                                        root=tmp_path / "m", use_videos=True)
    dst.tasks = pd.DataFrame({"task_index": [0, 1]}, index=pd.Index(["other", "fly through the gate"], name="task"))
    dst.info.total_episodes, dst.info.total_frames = 3, 40
    data = pd.read_parquet(shard / lr.DATA_PATH.format(chunk_index=0, file_index=0))
    rows = lr.update_data_df(data.copy(), src, dst)
    assert rows["episode_index"].tolist() == [3] * 15 and rows["index"].tolist() == list(range(40, 55))
    assert rows["task_index"].tolist() == [1] * 15  # mapped by the task's name
    key = "observation.images.forward"
    videos = {k: lr.video_index({(0, 0): (0, 2)}, {(0, 0): 4.5})
              for k, f in src.features.items() if f["dtype"] == "video"}
    episodes = lr.update_meta_data(src.episodes.copy(), dst, {(0, 0): (0, 7)}, videos)
    e, e0 = episodes.iloc[0], src.episodes.iloc[0]
    assert (e["episode_index"], e["dataset_from_index"], e["dataset_to_index"]) == (3, 40, 55)
    assert (e["data/chunk_index"], e["data/file_index"]) == (0, 7)
    assert (e[f"videos/{key}/chunk_index"], e[f"videos/{key}/file_index"]) == (0, 2)
    assert e[f"videos/{key}/from_timestamp"] == pytest.approx(e0[f"videos/{key}/from_timestamp"] + 4.5)
    assert e[f"videos/{key}/to_timestamp"] == pytest.approx(e0[f"videos/{key}/to_timestamp"] + 4.5)
    out = tmp_path / "rows.parquet"
    lr.to_parquet_one_row_group_per_episode(rows, out)
    import pyarrow.parquet as pq

    assert pq.read_metadata(out).num_row_groups == 1 and len(pd.read_parquet(out)) == 15
    lr.finalize_aggregation(dst, [src, src])
    info = json.loads((tmp_path / "m" / "meta" / "info.json").read_text())
    assert (info["total_episodes"], info["total_frames"], info["splits"]) == (2, 30, {"train": "0:2"})
    assert (tmp_path / "m" / "meta" / "stats.json").is_file()


@covers("dataset_to_policy_features")
def test_policy_features_are_channel_first_with_types():
    from lerobot.configs import FeatureType

    feats = lr.dataset_to_policy_features({**_features(), "action": {"dtype": "float32", "shape": (7,), "names": None}})
    assert feats["observation.images.forward"].type is FeatureType.VISUAL
    assert tuple(feats["observation.images.forward"].shape) == (3, RES, RES)
    assert feats["observation.state"].type is FeatureType.STATE and tuple(feats["action"].shape) == (7,)


@covers("freeze_after_episode_end")
def test_a_finished_env_replays_its_last_step_until_a_new_rollout():
    import gymnasium as gym
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION

    class Counter(gym.Env):
        observation_space = gym.spaces.Box(0, 100, (1,))
        action_space = gym.spaces.Box(0, 1, (1,))
        steps = 0

        def reset(self, *, seed=None, options=None):
            self.t = 0
            return np.zeros(1, np.float32), {}

        def step(self, action):
            Counter.steps += 1
            self.t += 1
            return np.full(1, self.t, np.float32), 1.0, self.t >= 2, False, {}

    env = lr.freeze_after_episode_end(Counter)()
    env.reset()
    env.step(np.zeros(1))
    last = env.step(np.zeros(1))
    assert last[2] and Counter.steps == 2
    again = env.step(np.zeros(1))
    env.reset()  # an autoreset: still frozen
    assert Counter.steps == 2 and again[0][0] == last[0][0] == 2
    env.reset(options={NEW_ROLLOUT_OPTION: True})
    assert env.step(np.zeros(1))[0][0] == 1 and Counter.steps == 3


@covers("register_third_party_plugins")
def test_plugin_discovery_registers_the_airflow_policy_type():
    from lerobot.configs.policies import PreTrainedConfig

    lr.register_third_party_plugins()   # make install installs plugins/lerobot_policy_airflow
    assert PreTrainedConfig.get_choice_class("airflow").__name__ == "AirflowConfig"


@covers("sample_noise")
def test_flow_noise_is_standard_normal_float32():
    import torch

    torch.manual_seed(0)
    x = lr.sample_noise((4000, 5), "cpu")
    assert x.dtype == torch.float32 and tuple(x.shape) == (4000, 5)
    assert abs(float(x.mean())) < 0.02 and abs(float(x.std()) - 1.0) < 0.02


@covers("sample_time_beta")
def test_flow_times_are_a_scaled_beta():
    import torch

    torch.manual_seed(0)
    t = lr.sample_time_beta(20000, "cpu", alpha=1.5, beta=1.0, scale=0.999, offset=0.001)
    assert t.dtype == torch.float32 and tuple(t.shape) == (20000,)
    assert 0.001 <= float(t.min()) and float(t.max()) <= 1.0
    assert abs(float(t.mean()) - (0.6 * 0.999 + 0.001)) < 0.01   # Beta(1.5, 1) has mean 1.5 / 2.5


@covers("euler_integrate")
def test_euler_integration_runs_from_noise_at_t1_to_t0():
    import torch

    noise = torch.ones(2, 3)
    times = []

    def velocity(x, t):   # dx/dt = 2: x(0) = x(1) - 2, whatever the step count
        times.append(float(t[0]))
        return torch.full_like(x, 2.0)

    out = lr.euler_integrate(velocity, noise, 4)
    assert torch.allclose(out, torch.full((2, 3), -1.0)) and times == [1.0, 0.75, 0.5, 0.25]


def test_every_touch_point_has_a_behaviour_test():
    assert sorted(p.name for p in lr.TOUCH_POINTS) == sorted(COVERED)


# ----------------------------------------------------------------------------- the check itself
def test_installed_lerobot_passes_the_check():
    assert lr.problems() == [] and lr.installed_version() in lr.SUPPORTED_VERSIONS


def test_a_missing_name_is_refused_naming_version_and_name(monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    monkeypatch.delattr(LeRobotDataset, "_build_streaming_encoder")
    with pytest.raises(lr.LeRobotCompatError) as err:
        lr.check(version="0.7.0")
    assert str(err.value) == ("lerobot 0.7.0: LeRobotDataset has no _build_streaming_encoder; "
                              "airvla_synth supports lerobot 0.6.1")


def test_a_changed_signature_and_a_missing_module_are_refused(monkeypatch):
    from lerobot.datasets import aggregate

    monkeypatch.setattr(aggregate, "update_data_df", lambda df, dst_meta: df)
    points = (*lr.TOUCH_POINTS, lr.TouchPoint("lerobot.datasets.no_such_module", "thing", "function"))
    with pytest.raises(lr.LeRobotCompatError) as err:
        lr.check(points)
    message = str(err.value)
    assert "update_data_df takes (df, dst_meta), expected (df, src_meta, dst_meta, ...)" in message
    assert "module lerobot.datasets.no_such_module cannot be imported" in message
    assert message.startswith(f"lerobot {lr.installed_version()}: ")


def test_another_version_with_every_name_present_only_warns():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lr.check(version="0.6.2")
    assert [str(w.message).split(":")[0] for w in caught] == ["lerobot 0.6.2"]


# ----------------------------------------------------------------------------- nobody else
def _private_names(files) -> set[str]:
    """``_name``s defined (``def _name``, ``self._name =``, ``_name =`` at the left margin) in ``files``."""
    pattern = re.compile(r"(?:def |self\.|^)(_[a-z]\w*)\b", re.MULTILINE)
    return {m for f in files for m in pattern.findall(f.read_text(errors="ignore"))}


def _non_public_imports(path: Path, tree: ast.AST) -> list[str]:
    """``from lerobot.<pkg>[.<sub>...].<module> import name`` where ``name`` is in the ``__all__`` of none of
    the packages on the way (``lerobot.<pkg>``, ``lerobot.<pkg>.<sub>``, ...: e.g. ``lerobot.policies.rtc``
    exports ``RTCConfig``)."""
    import importlib

    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("lerobot."):
            parts = node.module.split(".")
            public = set()
            for depth in range(2, len(parts) + 1):
                module = importlib.import_module(".".join(parts[:depth]))
                if hasattr(module, "__path__"):   # a package: its __all__ says what it exports
                    public |= set(getattr(module, "__all__", ()))
            out += [f"{path.name}:{node.lineno} {node.module}.{a.name}" for a in node.names if a.name not in public]
    return out


def test_no_other_module_touches_lerobot_internals():
    """Outside lerobot_compat.py (package, plugins, benches): every name imported from lerobot is in its
    package's ``__all__``, and no ``._name`` read is a private name of LeRobot's (one the package does
    not define itself)."""
    import lerobot

    ours = [p for d in ("airvla_synth", "plugins", "bench") for p in (REPO / d).rglob("*.py")]
    files = [p for p in ours if p.name != "lerobot_compat.py"]
    theirs = _private_names(Path(lerobot.__file__).parent.rglob("*.py")) - _private_names(files)
    found = []
    for path in files:
        tree = ast.parse(path.read_text())
        found += _non_public_imports(path, tree)
        found += [f"{path.name}:{n.lineno} .{n.attr}" for n in ast.walk(tree)
                  if isinstance(n, ast.Attribute) and n.attr in theirs]
    assert found == []
