"""The lean write path (`export.lerobot.write_shard` with `export.video`): shards written for both codecs
are read back by LeRobot (features, frame counts, codec in info.json, decoded frames equal to the
written images within codec tolerance with the pyav and torchcodec backends, stats present and
right), a two-episode shard, and the per-channel stats and index frame counts against direct counts."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import assert_decoded_frame, pattern_frames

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


def test_shard_of_either_codec_has_lerobot_metadata(codec_shard, tmp_path):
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
        assert np.shape(stats[f"observation.images.{cam}"]["mean"]) == (3, 1, 1)
    assert_stats_equal(stats, lerobot_episode_stats(ep, info["features"], tmp_path))


QUANTILE_ATOL = 0.1 / 255
"""LeRobot estimates quantiles from a 5000-bin histogram between the sample's min and max and interpolates
in the bin (the package takes them exactly from the uint8 values): they agree within a bin (<= 0.06 / 255
here), a tenth of a grey level."""
FLOAT32_MEAN_ATOL = 1e-3
"""`compute_episode_stats` reads the images as uint8 and sums them in float32 along the pixel axis (no pairwise
summation there): on 57 frames of 64 x 64 its per-channel mean and std are off by up to 5e-4 (of 1) from the
exact values the package writes (`test_image_stats_are_lerobots_on_the_sampled_frames` compares LeRobot's
code on float64 input exactly). A quarter of a grey level."""


def lerobot_episode_stats(ep: EpisodeData, features: dict, folder) -> dict:
    """LeRobot's own statistics of an episode (`lerobot.datasets.compute_stats.compute_episode_stats`, what
    ``LeRobotDataset.save_episode`` runs): the images as PNG files, as LeRobot's image writer leaves them."""
    from lerobot.datasets.compute_stats import compute_episode_stats
    from PIL import Image

    data: dict = {}
    for cam, frames in ep.images.items():
        key = f"observation.images.{cam}"
        paths = []
        for k, frame in enumerate(frames):
            paths.append(str(folder / f"{cam}_{k:04d}.png"))
            Image.fromarray(frame).save(paths[-1])
        data[key] = paths
    data["observation.state"], data["action"] = ep.state, ep.action
    return compute_episode_stats(data, {k: features[k] for k in data})


def assert_stats_equal(written: dict, lerobot: dict) -> None:
    """``meta/stats.json``'s statistics equal LeRobot's for every feature LeRobot computed: min, max and count to
    1e-6, mean and std within `FLOAT32_MEAN_ATOL`, quantiles within `QUANTILE_ATOL`."""
    for key, want in lerobot.items():
        got = written[key]
        assert set(want) <= set(got), (key, sorted(set(want) - set(got)))
        for name, value in want.items():
            atol = QUANTILE_ATOL if name.startswith("q") else FLOAT32_MEAN_ATOL if name in ("mean", "std") else 1e-6
            np.testing.assert_allclose(np.asarray(got[name], float), np.asarray(value, float), rtol=0, atol=atol,
                                       err_msg=f"{key} {name}")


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
            # crf 30 on smooth images: ~1-2 / 255, nearer than the neighbouring frames
            assert_decoded_frame(got, ep.images[cam], k, what=f"{vcodec} {backend} {cam}")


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
    assert_decoded_frame(got, eps[1].images["forward"], 30, what="episode 1 forward")
    from lerobot.datasets.compute_stats import aggregate_stats

    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    per_episode = []
    for e, ep in enumerate(eps):
        (tmp_path / f"png{e}").mkdir()
        per_episode.append(lerobot_episode_stats(ep, features, tmp_path / f"png{e}"))
    assert_stats_equal(json.loads((root / "meta" / "stats.json").read_text()), aggregate_stats(per_episode))


def test_wrong_image_size_is_refused_before_writing(tmp_path):
    cfg = load_config("ci_tiny")
    ep = _episode(52, 0)
    ep.images["external"] = ep.images["external"][:, :32]
    with pytest.raises(ValueError, match="external"):
        write_shard(tmp_path / "bad", [ep], cfg.export, RES, cfg.fps)
    assert list(tmp_path.iterdir()) == []


def test_image_stats_are_lerobots_on_the_sampled_frames():
    from lerobot.datasets.compute_stats import get_feature_stats, sample_indices

    for n in (1, 7, 99, 100, 101, 150, 499, 600, 2000, 50_000):
        assert stats_sample(n).tolist() == sample_indices(n), n
    rng = np.random.default_rng(4)
    frames = rng.integers(10, 200, (150, 8, 6, 3), dtype=np.uint8)
    frames[..., 2] //= 2
    stats = image_stats(frames)
    sampled = np.transpose(frames[sample_indices(150)], (0, 3, 1, 2)).astype(np.float64)  # exact sums in float64
    want = get_feature_stats(sampled, axis=(0, 2, 3), keepdims=True)
    assert set(want) == set(stats) and stats["count"].tolist() == [100] == want["count"].tolist()
    for name, value in want.items():
        atol = QUANTILE_ATOL * 255 if name.startswith("q") else 1e-9
        np.testing.assert_allclose(stats[name], np.ravel(value), rtol=0, atol=atol, err_msg=name)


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
        assert_decoded_frame(got, ep.images[cam], 40, what=cam)
