"""LeRobot export: the state / action definition, frame sampling, shards written and read back
with LeRobot, layouts, and merging with a separately written (teleoperation-like) dataset."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest
from conftest import assert_decoded_frame, pattern_frames
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from airvla_synth import geometry as geo
from airvla_synth.config import load_config
from airvla_synth.episode import dataset_episode, frame_times, sample_frames
from airvla_synth.errors import InputError
from airvla_synth.export import schema
from airvla_synth.export.lerobot import (
    EpisodeData,
    open_dataset,
    read_synthesis_table,
    write_shard,
)
from airvla_synth.export.merge import merge_datasets
from airvla_synth.scene.cameras import CAMERA_NAMES

RES = 64


def _control_log(duration: float, control_hz: int, yaw_rate: float = 1.3):
    """A helix flown at control rate: p = (cos wt, sin wt, 1 + 0.1 t), yaw = yaw_rate t (crosses +-pi)."""
    t = np.arange(int(round(duration * control_hz)) + 1) / control_hz
    p = np.stack([np.cos(0.5 * t), np.sin(0.5 * t), 1.0 + 0.1 * t], axis=1)
    q = geo.quat_from_yaw(yaw_rate * t + 2.5)
    x = np.concatenate([p, np.zeros_like(p), q], axis=1)
    aperture = np.clip(1.0 - 0.2 * t, 0.0, 1.0)
    command = np.where(t > 2.0, 1.0, -1.0)
    return t, x, aperture, command


def test_frames_are_the_control_states_at_frame_instants():
    t, x, ap, cmd = _control_log(6.0, 50)
    frames = sample_frames(t, x, ap, cmd, fps=10)
    assert len(frames) == 61
    np.testing.assert_allclose(frames.t, np.arange(61) / 10)
    np.testing.assert_allclose(frames.p, x[::5, :3], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(frames.q * x[::5, 6:], axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(frames.aperture, ap[::5], atol=1e-12)
    np.testing.assert_array_equal(frames.command, cmd[::5])


def test_frames_between_control_instants_interpolate():
    # a 3 Hz log sampled at 2 fps: instants 0.5 s fall between samples
    t = np.arange(10) / 3.0
    p = np.stack([t, 2 * t, np.zeros_like(t)], axis=1)
    x = np.concatenate([p, np.zeros_like(p), geo.quat_from_yaw(0.4 * t)], axis=1)
    frames = sample_frames(t, x, np.linspace(1, 0, 10), np.sign(t - 1.6), fps=2)
    np.testing.assert_allclose(frames.t, np.arange(7) / 2)
    np.testing.assert_allclose(frames.p[:, 0], frames.t, atol=1e-12)
    np.testing.assert_allclose(frames.p[:, 1], 2 * frames.t, atol=1e-12)
    np.testing.assert_allclose(frames.yaw, 0.4 * frames.t, atol=2e-3)
    # zero-order hold of the command: the value at the last control instant at or before t
    held = np.sign(t[np.floor(frames.t * 3 + 1e-9).astype(int)] - 1.6)
    np.testing.assert_array_equal(frames.command, held)
    assert len(frame_times(t, 2)) == 7


def test_action_names_the_executed_frame_command_when_the_log_has_them():
    t, x, ap, cmd = _control_log(6.0, 50)
    n = len(t)
    rng = np.random.default_rng(0)
    # a frame command that leads the flown state (what the executor logs, held over each frame), yaw across +-pi
    setpoint = np.concatenate([x[:, :3] + rng.normal(0.0, 0.05, (n, 3)), np.full((n, 1), np.pi - 0.01)], axis=1)
    frames = sample_frames(t, x, ap, cmd, fps=10, setpoint=setpoint)
    np.testing.assert_array_equal(frames.setpoint, setpoint[::5])
    for meaning in ("delta", "absolute"):
        state, action = schema.state_and_action(frames.p, frames.q, frames.aperture, frames.command,
                                                meaning=meaning, setpoint=frames.setpoint)
        base = 0.0 if meaning == "absolute" else state[:-1, :3].astype(float)
        np.testing.assert_allclose(action[:-1, :3], frames.setpoint[:-1, :3] - base, atol=1e-6)
        yaw = action[:-1, 3] if meaning == "absolute" else state[:-1, 3] + action[:-1, 3]
        np.testing.assert_allclose(np.cos(yaw - (np.pi - 0.01)), 1.0, atol=1e-6)
        assert np.all(np.abs(action[:, 3]) <= np.pi)
        # the last frame holds its own stored pose: delta 0, absolute its state
        np.testing.assert_array_equal(action[-1, :4], 0.0 if meaning == "delta" else state[-1, :4])
    no_commands = schema.state_and_action(frames.p, frames.q, frames.aperture, frames.command)[1]
    assert np.abs(no_commands[:-1, :3] - action[:-1, :3]).max() > 0.01   # the next state is another action


def test_action_is_next_state_minus_state_with_wrapped_yaw():
    t, x, ap, cmd = _control_log(6.0, 50)
    frames = sample_frames(t, x, ap, cmd, fps=10)
    images = {c: np.zeros((len(frames), 4, 4, 3), np.uint8) for c in CAMERA_NAMES}
    ep = dataset_episode(frames, images, "fly")
    s, a = ep.state, ep.action
    assert s.dtype == np.float32 and a.dtype == np.float32 and s.shape == a.shape == (61, 7)
    # state: position, yaw in (-pi, pi], zeros, aperture
    np.testing.assert_allclose(s[:, :3], x[::5, :3], atol=1e-6)
    yaw_true = geo.wrap_angle(1.3 * t[::5] + 2.5)
    np.testing.assert_allclose(np.cos(s[:, 3] - yaw_true), 1.0, atol=1e-6)
    assert np.all(s[:, 3] > -np.pi) and np.all(s[:, 3] <= np.pi)
    assert np.any(np.abs(np.diff(s[:, 3])) > np.pi)  # the heading did wrap
    np.testing.assert_array_equal(s[:, 4:6], 0.0)
    np.testing.assert_allclose(s[:, 6], ap[::5], atol=1e-6)
    # action: exact next-state differences; yaw difference is the small wrapped step 1.3 / 10
    np.testing.assert_allclose(a[:-1, :3], s[1:, :3].astype(float) - s[:-1, :3], atol=1e-6)
    np.testing.assert_allclose(a[:-1, 3], 0.13, atol=1e-5)
    np.testing.assert_array_equal(a[-1, :6], 0.0)
    np.testing.assert_array_equal(a[:, 4:6], 0.0)
    np.testing.assert_array_equal(a[:, 6], cmd[::5])
    recon = geo.wrap_angle(s[:-1, 3].astype(float) + a[:-1, 3] - s[1:, 3])
    np.testing.assert_allclose(recon, 0.0, atol=1e-5)


def test_layouts_and_key_renames():
    cfg = load_config("ci_tiny")
    f = schema.features(cfg.export, RES)
    assert list(f) == ["observation.images.external", "observation.images.forward", "observation.images.downward",
                       "observation.state", "action"]
    assert f["observation.images.forward"]["shape"] == (RES, RES, 3)
    assert f["observation.state"]["names"][6] == "gripper_aperture"
    assert f["action"]["names"][6] == "gripper_command"
    openpi = load_config("ci_tiny", ["export.layout=openpi", "export.keys={observation.state: state, action: actions}"])
    keys = schema.DatasetKeys.from_config(openpi.export)
    assert keys.images == {"external": "3pov_1", "forward": "image", "downward": "wrist_image"}
    assert (keys.state, keys.action) == ("state", "actions")
    with pytest.raises(InputError, match="export.keys"):
        load_config("ci_tiny", ["export.keys={observation.depth: d}"])


def _episode(n: int, seed: int, task: str = "fly through the gate") -> EpisodeData:
    t, x, ap, cmd = _control_log((n - 1) / 10, 50)
    frames = sample_frames(t, x, ap, cmd, fps=10)
    return dataset_episode(frames, pattern_frames(len(frames), seed, RES), task,
                           {"attempt_index": seed, "seed": 7, "draws": {"goal_height": 1.2 + seed}})


@pytest.fixture(scope="module")
def two_shards(tmp_path_factory):
    cfg = load_config("ci_tiny")
    root = tmp_path_factory.mktemp("shards")
    eps = [_episode(55, 0), _episode(52, 1)]
    shards = [write_shard(root / f"episode_{i:06d}", [ep], cfg.export, RES, cfg.fps) for i, ep in enumerate(eps)]
    return cfg, root, shards, eps


def test_shard_reads_back_with_lerobot(two_shards):
    cfg, root, shards, eps = two_shards
    assert not list(root.glob(".*partial*"))
    ds = open_dataset(shards[0])
    assert ds.num_episodes == 1 and len(ds) == 55 and ds.fps == 10
    item = ds[30]
    np.testing.assert_array_equal(item["observation.state"].numpy(), eps[0].state[30])
    np.testing.assert_array_equal(item["action"].numpy(), eps[0].action[30])
    assert item["task"] == "fly through the gate"
    for cam in CAMERA_NAMES:
        img = item[f"observation.images.{cam}"].numpy()  # C, H, W float in [0, 1]
        assert img.shape == (3, RES, RES)
        assert_decoded_frame(np.transpose(img, (1, 2, 0)) * 255, eps[0].images[cam], 30, what=cam)
    table = read_synthesis_table(shards[0])
    assert table["attempt_index"].tolist() == [0] and table["num_frames"].tolist() == [55]
    mp4s = list(shards[0].rglob("*.mp4"))
    assert len(mp4s) == 3 and all(os.stat(p).st_mode & stat.S_IRGRP for p in mp4s)


def test_shard_write_is_atomic_on_failure(tmp_path):
    cfg = load_config("ci_tiny")
    bad = _episode(52, 0)
    bad.images["forward"] = bad.images["forward"][:-1]  # one frame short
    with pytest.raises(ValueError, match="forward"):
        write_shard(tmp_path / "episode_000000", [bad], cfg.export, RES, cfg.fps)
    assert list(tmp_path.iterdir()) == []


def test_merge_with_separately_written_teleop_dataset(two_shards, tmp_path):
    cfg, root, shards, eps = two_shards
    # "real" data: written directly with LeRobot by another program, same schema, its own task, no synthesis table
    teleop_root = tmp_path / "teleop"
    ds = LeRobotDataset.create(repo_id=cfg.export.repo_id, fps=cfg.fps, features=schema.features(cfg.export, RES),
                               root=teleop_root, robot_type=cfg.export.robot_type, use_videos=True)
    rng = np.random.default_rng(3)
    for k in range(50):
        frame = {f"observation.images.{c}": rng.integers(0, 255, (RES, RES, 3), dtype=np.uint8) for c in CAMERA_NAMES}
        frame["observation.state"] = np.array([k * 0.01, 0, 1, 0, 0, 0, 1], np.float32)
        frame["action"] = np.array([0.01, 0, 0, 0, 0, 0, -1], np.float32)
        frame["task"] = "pick up the penguin"
        ds.add_frame(frame)
    ds.save_episode()
    ds.finalize()

    merged = merge_datasets([*shards, teleop_root], tmp_path / "merged", cfg.export.repo_id)
    out = open_dataset(merged)
    assert out.num_episodes == 3 and len(out) == 55 + 52 + 50
    assert set(out.meta.tasks.index) == {"fly through the gate", "pick up the penguin"}
    first_teleop = out[55 + 52]
    assert first_teleop["episode_index"].item() == 2 and first_teleop["task"] == "pick up the penguin"
    np.testing.assert_allclose(first_teleop["observation.state"].numpy(), [0, 0, 1, 0, 0, 0, 1])
    np.testing.assert_array_equal(out[55 + 10]["observation.state"].numpy(), eps[1].state[10])
    table = read_synthesis_table(merged)
    assert table["episode_index"].tolist() == [0, 1] and table["attempt_index"].tolist() == [0, 1]
    assert table["source"].tolist() == ["episode_000000", "episode_000001"]
    assert not list(tmp_path.glob(".merged*"))


def test_openpi_layout_shard_reads_back(tmp_path):
    cfg = load_config("ci_tiny", ["export.layout=openpi", "export.keys={action: actions}"])
    ep = _episode(50, 2)
    root = write_shard(tmp_path / "openpi", [ep], cfg.export, RES, cfg.fps)
    ds = open_dataset(root)
    assert {"image", "wrist_image", "3pov_1", "observation.state", "actions"} <= set(ds.features)
    assert ds.meta.video_keys == ["3pov_1", "image", "wrist_image"]
    item = ds[10]
    np.testing.assert_array_equal(item["actions"].numpy(), ep.action[10])
    # image is the forward camera, wrist_image the downward one
    for key, cam in (("image", "forward"), ("wrist_image", "downward"), ("3pov_1", "external")):
        got = np.transpose(item[key].numpy(), (1, 2, 0)) * 255
        assert_decoded_frame(got, ep.images[cam], 10, what=key)
        others = [c for c in CAMERA_NAMES if c != cam]   # and not another camera's frame
        assert all(np.abs(got - ep.images[c][10]).mean() > 10.0 for c in others), key
