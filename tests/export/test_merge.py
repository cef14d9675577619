"""The one-pass merge (`airvla_synth.export.merge.aggregate_in_one_pass`, what `merge_datasets` writes):
the same dataset as LeRobot's own ``aggregate_datasets`` (file for file: parquet rows, info, stats,
tasks, and each mp4's packets), with and without file-size rotation and from an already merged
(multi-file) source; loaded by ``LeRobotDataset`` with the episodes, indices and decoded frames of
the shards (a stream copy: pixel-exact); `FilePacker`'s rotation rule."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import av
import numpy as np
import pandas as pd
import pytest
from conftest import pattern_frames
from lerobot.datasets.aggregate import aggregate_datasets
from lerobot.datasets.io_utils import get_parquet_file_size_in_mb

from airvla_synth import geometry as geo
from airvla_synth.config import load_config
from airvla_synth.episode import dataset_episode, sample_frames
from airvla_synth.export.lerobot import dataset_repo_id, open_dataset, read_synthesis_table, write_shard
from airvla_synth.export.merge import DestinationFile, FilePacker, aggregate_in_one_pass, merge_datasets
from airvla_synth.scene.cameras import CAMERA_NAMES

RES = 48
LENGTHS = (31, 36, 29, 34, 30)  # any two shards fit in a file of `_limits`, no three
TASKS = ("fly through the gate", "fly through the gate", "hover over the penguin", "fly through the gate",
         "hover over the penguin")


def _episode(n: int, seed: int, task: str):
    t = np.arange(5 * (n - 1) + 1) / 50
    p = np.stack([np.cos(0.3 * t + seed), np.sin(0.3 * t), 1.0 + 0.05 * t * seed], axis=1)
    x = np.concatenate([p, np.zeros_like(p), geo.quat_from_yaw(0.7 * t + seed)], axis=1)
    frames = sample_frames(t, x, np.clip(1.0 - 0.1 * t, 0, 1), np.where(t > 1.5, 1.0, -1.0), fps=10)
    return dataset_episode(frames, pattern_frames(len(frames), seed, RES), task, {"attempt_index": 10 + seed})


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """Five one-episode shards (lengths `LENGTHS`, two tasks) and their episodes."""
    cfg = load_config("ci_tiny")
    root = tmp_path_factory.mktemp("merge_shards")
    eps = [_episode(n, k, task) for k, (n, task) in enumerate(zip(LENGTHS, TASKS, strict=True))]
    paths = [write_shard(root / f"episode_{k:06d}", [ep], cfg.export, RES, cfg.fps) for k, ep in enumerate(eps)]
    return cfg, paths, eps


def _limits(shards) -> tuple[float, float]:
    """(data MB, video MB) limits that put about two shards in a file."""
    _, paths, _ = shards
    data = max(get_parquet_file_size_in_mb(f) for p in paths for f in p.glob("data/*/*.parquet"))  # as LeRobot rotates
    video = max(f.stat().st_size for p in paths for f in p.glob("videos/*/*/*.mp4")) / 1024**2
    return 2.2 * data, 2.2 * video


def _packets(path) -> list[tuple[int, int, bytes]]:
    with av.open(str(path)) as container:
        return [(p.pts, p.dts, bytes(p)) for p in container.demux(video=0) if p.dts is not None]


def _assert_same_dataset(a, b) -> None:
    files_a = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file())
    files_b = sorted(str(p.relative_to(b)) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b
    for rel in files_a:
        if rel.endswith(".json"):
            assert json.loads((a / rel).read_text()) == json.loads((b / rel).read_text()), rel
        elif rel.endswith(".parquet"):
            x, y = pd.read_parquet(a / rel), pd.read_parquet(b / rel)
            assert list(x.columns) == list(y.columns) and len(x) == len(y), rel
            for column in x.columns:
                assert str(x[column].tolist()) == str(y[column].tolist()), (rel, column)
        elif rel.endswith(".mp4"):
            assert _packets(a / rel) == _packets(b / rel), rel


@pytest.mark.parametrize("rotate", [False, True], ids=["one_file", "rotated_files"])
def test_one_pass_writes_what_lerobot_aggregate_writes(shards, rotate, tmp_path):
    _, paths, _ = shards
    data_mb, video_mb = _limits(shards) if rotate else (None, None)
    aggregate_datasets([dataset_repo_id(p) for p in paths], "test/merged", roots=paths, aggr_root=tmp_path / "lerobot",
                       data_files_size_in_mb=data_mb, video_files_size_in_mb=video_mb)
    aggregate_in_one_pass(paths, tmp_path / "one_pass", "test/merged", data_mb, video_mb)
    _assert_same_dataset(tmp_path / "lerobot", tmp_path / "one_pass")
    mp4s = sorted((tmp_path / "one_pass" / "videos" / "observation.images.forward").rglob("*.mp4"))
    assert len(mp4s) == (3 if rotate else 1)  # 2 + 2 + 1 shards a file when rotated
    assert len(list((tmp_path / "one_pass" / "data").rglob("*.parquet"))) == (3 if rotate else 1)


def test_one_pass_merges_a_merged_multi_file_dataset_like_lerobot(shards, tmp_path):
    _, paths, _ = shards
    data_mb, video_mb = _limits(shards)
    aggregate_in_one_pass(paths[:3], tmp_path / "first3", "test/first3", data_mb, video_mb)  # 2 files a camera
    sources = [tmp_path / "first3", *paths[3:]]
    aggregate_datasets([dataset_repo_id(p) for p in sources], "test/merged", roots=sources,
                       aggr_root=tmp_path / "lerobot")
    aggregate_in_one_pass(sources, tmp_path / "one_pass", "test/merged")
    _assert_same_dataset(tmp_path / "lerobot", tmp_path / "one_pass")


def test_the_same_merge_writes_the_same_bytes_in_any_process(shards, tmp_path):
    # LeRobot's stats aggregation orders features by a set: without `stats_in_feature_order` the two processes'
    # string hashing (PYTHONHASHSEED) gave stats.json files that differ (a cached step downstream saw a change)
    _, paths, _ = shards
    code = ("import sys; from pathlib import Path; from airvla_synth.export.merge import aggregate_in_one_pass; "
            "aggregate_in_one_pass([Path(p) for p in sys.argv[2:]], Path(sys.argv[1]), 'test/merged')")
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        subprocess.run([sys.executable, "-c", code, str(tmp_path / seed), *map(str, paths[:2])], env=env, check=True)
    files = sorted(p.relative_to(tmp_path / "1") for p in (tmp_path / "1").rglob("*") if p.is_file())
    assert files and files == sorted(p.relative_to(tmp_path / "2") for p in (tmp_path / "2").rglob("*") if p.is_file())
    differ = [str(f) for f in files if (tmp_path / "1" / f).read_bytes() != (tmp_path / "2" / f).read_bytes()]
    assert differ == []
    stats = json.loads((tmp_path / "1" / "meta" / "stats.json").read_text())
    assert list(stats)[:3] == list(json.loads((tmp_path / "1" / "meta" / "info.json").read_text())["features"])[:3]


def test_merged_dataset_loads_with_lerobot_and_holds_the_shards_frames(shards, tmp_path):
    cfg, paths, eps = shards
    data_mb, video_mb = _limits(shards)
    merged = tmp_path / "merged"
    aggregate_in_one_pass(paths, merged, cfg.export.repo_id, data_mb, video_mb)
    ds = open_dataset(merged)
    assert ds.num_episodes == 5 and len(ds) == sum(LENGTHS) == ds.meta.total_frames
    starts = np.concatenate([[0], np.cumsum(LENGTHS)])
    episodes = ds.meta.episodes
    assert list(episodes["episode_index"]) == [0, 1, 2, 3, 4] and list(episodes["length"]) == list(LENGTHS)
    assert list(episodes["dataset_from_index"]) == list(starts[:-1])
    assert list(episodes["dataset_to_index"]) == list(starts[1:])
    forward = "videos/observation.images.forward"
    assert list(episodes[f"{forward}/file_index"]) == [0, 0, 1, 1, 2]
    np.testing.assert_allclose(episodes[f"{forward}/from_timestamp"], [0.0, 3.1, 0.0, 2.9, 0.0], atol=1e-9)
    np.testing.assert_allclose(episodes[f"{forward}/to_timestamp"], [3.1, 6.7, 2.9, 6.3, 3.0], atol=1e-9)
    assert set(ds.meta.tasks.index) == set(TASKS)
    # every frame of episodes 0, 1 (second in its file) and 3 (second in the second file), every camera:
    # the merged decode equals the shard's decode exactly (packets copied, not re-encoded)
    keys = [f"observation.images.{c}" for c in CAMERA_NAMES]
    for k in (0, 1, 3):
        shard = open_dataset(paths[k])
        for i in range(LENGTHS[k]):
            got, want = ds[int(starts[k]) + i], shard[i]
            assert got["episode_index"].item() == k and got["frame_index"].item() == i
            assert got["index"].item() == starts[k] + i and got["task"] == TASKS[k]
            np.testing.assert_array_equal(got["observation.state"].numpy(), eps[k].state[i])
            np.testing.assert_array_equal(got["action"].numpy(), eps[k].action[i])
            for key in keys:
                assert got[key].shape == (3, RES, RES)
                np.testing.assert_array_equal(got[key].numpy(), want[key].numpy(), err_msg=f"{key} {k} {i}")
    # stats merged over all frames
    stats = json.loads((merged / "meta" / "stats.json").read_text())["observation.state"]
    states = np.concatenate([ep.state for ep in eps])
    np.testing.assert_allclose(stats["min"], states.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(stats["max"], states.max(axis=0), atol=1e-6)
    np.testing.assert_allclose(stats["mean"], states.mean(axis=0), atol=1e-5)
    assert stats["count"] == [sum(LENGTHS)]


def test_merge_datasets_renumbers_synthesis_rows(shards, tmp_path):
    cfg, paths, _ = shards
    out = merge_datasets([paths[2], paths[0]], tmp_path / "merged", cfg.export.repo_id)
    table = read_synthesis_table(out)
    assert table["episode_index"].tolist() == [0, 1] and table["attempt_index"].tolist() == [12, 10]
    assert table["source"].tolist() == ["episode_000002", "episode_000000"]
    assert list(open_dataset(out).meta.episodes["length"]) == [LENGTHS[2], LENGTHS[0]]
    shutil.rmtree(out)


def test_file_packer_rotates_like_lerobot():
    written: list[DestinationFile] = []
    packer = FilePacker(limit_mb=2.5, chunk_size=2, write=written.append)
    placed = [packer.add(name, size, duration) for name, size, duration in
              [("a", 1.0, 3.0), ("b", 1.0, 4.0), ("c", 1.0, 2.0), ("d", 3.0, 5.0), ("e", 1.0, 1.0), ("f", 0.5, 2.0)]]
    packer.close()
    # a new file when the current size plus the next would reach 2.5 MB; file 1 of chunk 0 is followed by chunk 1
    assert placed == [((0, 0), 0.0), ((0, 0), 3.0), ((0, 1), 0.0), ((1, 0), 0.0), ((1, 1), 0.0), ((1, 1), 1.0)]
    assert [(f.chunk_file, f.items, f.size_mb, f.duration_s) for f in written] == [
        ((0, 0), ["a", "b"], 2.0, 7.0), ((0, 1), ["c"], 1.0, 2.0), ((1, 0), ["d"], 3.0, 5.0),
        ((1, 1), ["e", "f"], 1.5, 3.0)]
