"""The lean write path (`export.lerobot.write_shard` with `export.video`): shards written for both codecs
are read back by LeRobot (features, frame counts, codec in info.json, decoded frames equal to the
written images within codec tolerance with the pyav and torchcodec backends, stats present and
right), a two-episode shard, and the per-channel stats and index frame counts against direct counts."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import pattern_frames

from airvla_synth.config import load_config
from airvla_synth.export.lerobot import (
    EpisodeData,
    EpisodeVideos,
    encoder_config,
    open_dataset,
    video_frame_counts,
    write_shard,
)
from airvla_synth.export.video import VideoSettings, encode_frames, image_stats, mp4_frame_count, stats_sample
from airvla_synth.scene.cameras import CAMERA_NAMES

RES = 64
STREAM_CODEC = {"libsvtav1": "av1", "h264": "h264"}


def _episode(n: int, seed: int) -> EpisodeData:
    k = np.arange(n, dtype=np.float32)[:, None]
    state = np.concatenate([k * 0.01, np.full((n, 6), seed, np.float32)], axis=1)
    action = np.concatenate([np.full((n, 6), 0.01, np.float32), np.sign(k - n / 2)], axis=1)
    return EpisodeData(pattern_frames(n, seed, RES), state, action, f"task {seed}", {"attempt_index": seed})


@pytest.fixture(scope="module", params=["libsvtav1", "h264"])
def codec_shard(request, tmp_path_factory):
    """(vcodec, shard root, its episode): a one-episode shard written with ``export.vcodec``."""
    cfg = load_config("ci_tiny", [f"export.vcodec={request.param}"])
    ep = _episode(57, 0)
    return request.param, write_shard(tmp_path_factory.mktemp(request.param) / "shard", [ep], cfg.export, RES,
                                      cfg.fps), ep


def test_shard_of_either_codec_has_lerobot_metadata(codec_shard):
    vcodec, root, ep = codec_shard
    info = json.loads((root / "meta" / "info.json").read_text())
    for cam in CAMERA_NAMES:
        feature = info["features"][f"observation.images.{cam}"]
        assert feature["dtype"] == "video" and feature["shape"] == [RES, RES, 3]
        assert feature["info"]["video.codec"] == STREAM_CODEC[vcodec]
        assert feature["info"]["video.pix_fmt"] == "yuv420p"
    assert info["total_episodes"] == 1 and info["total_frames"] == 57
    assert set(video_frame_counts(root).values()) == {57}  # decoded, every camera
    stats = json.loads((root / "meta" / "stats.json").read_text())
    for cam in CAMERA_NAMES:
        s = stats[f"observation.images.{cam}"]
        assert {"min", "max", "mean", "std", "count", "q01", "q50", "q99"} <= set(s)
        assert np.shape(s["mean"]) == (3, 1, 1)
        sample = ep.images[cam][stats_sample(57)].reshape(-1, 3) / 255
        np.testing.assert_allclose(np.ravel(s["mean"]), sample.mean(axis=0), atol=1e-6)
        np.testing.assert_allclose(np.ravel(s["std"]), sample.std(axis=0), atol=1e-6)
        np.testing.assert_allclose(np.ravel(s["max"]), sample.max(axis=0), atol=1e-9)
    np.testing.assert_allclose(stats["observation.state"]["mean"], ep.state.mean(axis=0), atol=1e-5)


@pytest.mark.parametrize("backend", ["pyav", "torchcodec"])
def test_shard_of_either_codec_decodes_with_lerobot(codec_shard, backend):
    vcodec, root, ep = codec_shard
    if backend == "torchcodec":
        try:
            import torchcodec.decoders  # noqa: F401 - lazy: torchcodec loads the system's FFmpeg libraries
        except (ImportError, RuntimeError, OSError) as exc:
            pytest.skip(f"torchcodec cannot load FFmpeg libraries here: {str(exc).splitlines()[0]}")
    ds = open_dataset(root, decode_backend=backend)
    assert len(ds) == 57 and ds.num_episodes == 1
    assert {f"observation.images.{c}" for c in CAMERA_NAMES} | {"observation.state", "action"} <= set(ds.features)
    for k in (0, 28, 56):
        item = ds[k]
        assert item["task"] == "task 0" and item["frame_index"].item() == k
        np.testing.assert_array_equal(item["observation.state"].numpy(), ep.state[k])
        np.testing.assert_array_equal(item["action"].numpy(), ep.action[k])
        for cam in CAMERA_NAMES:
            got = np.transpose(item[f"observation.images.{cam}"].numpy(), (1, 2, 0)) * 255
            err = np.abs(got - ep.images[cam][k]).mean()
            assert err < 4.0, (vcodec, backend, cam, k, err)  # crf 30 on smooth images: ~1-2 / 255


def test_two_episode_shard_concatenates_videos(tmp_path):
    cfg = load_config("ci_tiny")
    eps = [_episode(52, 1), _episode(60, 2)]
    root = write_shard(tmp_path / "two", eps, cfg.export, RES, cfg.fps)
    ds = open_dataset(root)
    assert ds.num_episodes == 2 and len(ds) == 112
    assert set(video_frame_counts(root).values()) == {112}
    item = ds[52 + 30]
    assert item["episode_index"].item() == 1 and item["task"] == "task 2"
    np.testing.assert_array_equal(item["observation.state"].numpy(), eps[1].state[30])
    got = np.transpose(item["observation.images.forward"].numpy(), (1, 2, 0)) * 255
    assert np.abs(got - eps[1].images["forward"][30]).mean() < 4.0


def test_wrong_image_size_is_refused_before_writing(tmp_path):
    cfg = load_config("ci_tiny")
    ep = _episode(52, 0)
    ep.images["external"] = ep.images["external"][:, :32]
    with pytest.raises(ValueError, match="external"):
        write_shard(tmp_path / "bad", [ep], cfg.export, RES, cfg.fps)
    assert list(tmp_path.iterdir()) == []


def test_image_stats_are_the_sampled_frames_statistics():
    rng = np.random.default_rng(4)
    frames = rng.integers(10, 200, (150, 8, 6, 3), dtype=np.uint8)
    frames[..., 2] //= 2
    stats = image_stats(frames)
    idx = stats_sample(150)
    assert len(idx) == 100 and idx[0] == 0 and idx[-1] == 149
    flat = frames[idx].reshape(-1, 3).astype(float)
    np.testing.assert_array_equal(stats["min"], flat.min(axis=0))
    np.testing.assert_array_equal(stats["max"], flat.max(axis=0))
    np.testing.assert_allclose(stats["mean"], flat.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats["std"], flat.std(axis=0), rtol=1e-9)
    for q in (1, 10, 50, 90, 99):
        np.testing.assert_array_equal(stats[f"q{q:02d}"], np.quantile(flat, q / 100, axis=0, method="inverted_cdf"))
    assert stats["count"].tolist() == [100]


@pytest.mark.parametrize("vcodec", ["libsvtav1", "h264"])
def test_index_frame_count_is_the_decoded_count(tmp_path, vcodec):
    import av  # lazy: PyAV loads FFmpeg

    cfg = load_config("ci_tiny", [f"export.vcodec={vcodec}"])
    path = tmp_path / "v.mp4"
    settings = VideoSettings.from_encoder(encoder_config(cfg.export), cfg.fps)
    encode_frames(pattern_frames(23, 0, RES)["forward"], path, settings)
    with av.open(str(path)) as container:
        decoded = sum(1 for _ in container.decode(video=0))
    assert mp4_frame_count(path) == decoded == 23


def test_encoders_started_early_are_taken_and_their_folder_removed(tmp_path):
    cfg = load_config("ci_tiny")
    ep = _episode(52, 3)
    videos = EpisodeVideos(tmp_path / "early", cfg.export, RES, cfg.fps)
    videos.start("forward", ep.images["forward"])
    videos.start("external", ep.images["external"][::-1].copy())  # not the episode's frames: encoded again
    assert videos.folder.is_dir() and videos.folder.name.startswith(".early.videos.partial-")
    root = write_shard(tmp_path / "early", [ep], cfg.export, RES, cfg.fps, started=[videos])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["early"]
    ds = open_dataset(root)
    assert len(ds) == 52
    for cam in ("forward", "external", "downward"):
        got = np.transpose(ds[40][f"observation.images.{cam}"].numpy(), (1, 2, 0)) * 255
        assert np.abs(got - ep.images[cam][40]).mean() < 4.0, cam
