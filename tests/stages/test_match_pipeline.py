"""The pipeline writing another dataset's schema, and at a non-square size, end to end.

- ``export.match`` of a "real" dataset written with LeRobot's own API in a layout unlike ours (state
  x, y, z, roll, pitch, yaw, gripper; absolute actions; 240 x 320 images under other camera keys):
  identical features; yaw, roll and pitch of the flown attitude in their slots; every action the next
  state's setpoint; the two merged by LeRobot's aggregation (``airvla-synth merge`` and the ``run``
  option ``export.merge_with``), the merge loaded by ``LeRobotDataset``, the synthesis table carried
  over renumbered, and a tiny ACT policy trained on it for a few steps on CPU.
- ``resolution=96x72``: a ci_tiny run whose every frame decodes at 96 x 72, and whose frames are the renders
  at the flown state of their instant: those renders, encoded with the dataset's settings, decode to the
  dataset's frames, and at each camera's most moving keyframe the frame is nearer its own instant's render
  than its neighbours'.

Both reuse the session's ci_tiny splat and trajectories (``seed_work_dir``), so only the gripper
library (at the new size) and the episodes are made.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from airvla_synth import episode as ep
from airvla_synth.compositing.library import load_library
from airvla_synth.config import load_config
from airvla_synth.export.dataset_info import DatasetInfo, schema_differences
from airvla_synth.export.lerobot import open_dataset, read_synthesis_table, video_frame_counts
from airvla_synth.randomize.trajectory_files import read_attempt
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.ply import load_ply

CAMS = {"forward": "observation.images.cam_front", "downward": "observation.images.cam_wrist",
        "external": "observation.images.cam_room"}
CHUNK = 20


def _flown_frames(work, attempt, fps):
    """The flown states of ``attempt`` at the frame instants, from its trajectory file."""
    traj = read_attempt(work / "batch" / "trajectories", attempt)
    return ep.sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command, fps, setpoint=traj.setpoint)


@pytest.fixture(scope="module")
def matched(ci_tiny_run, seed_work_dir, teleop_dataset, run_cli, tmp_path_factory):
    root = tmp_path_factory.mktemp("match")
    real = teleop_dataset(root / "real", "absolute", height=240, width=320, episodes=2, frames=30)
    work = root / "work"
    overrides = [*seed_work_dir(ci_tiny_run, work), "episodes=1", f"export.match={real}",
                 *[f"export.cameras.{c}={k}" for c, k in CAMS.items()]]
    assert run_cli("run", "--config", "ci_tiny", *overrides) == 0
    return real, work, overrides


def test_match_writes_the_real_datasets_features(matched):
    real, work, overrides = matched
    synth = work / "dataset"
    a, b = DatasetInfo.read(real), DatasetInfo.read(synth)
    assert schema_differences(a, b) == []
    assert (b.fps, b.robot_type) == (10, "starling_gripper")
    # the features LeRobot's aggregation compares, and the shapes: 240 x 320, three channels
    from lerobot.datasets.feature_utils import features_equal_for_merge

    fa = json.loads((real / "meta" / "info.json").read_text())["features"]
    fb = json.loads((synth / "meta" / "info.json").read_text())["features"]
    assert features_equal_for_merge(fa, fb)
    for key in CAMS.values():
        assert fb[key]["shape"] == [240, 320, 3] and fb[key]["info"]["video.codec"] == fa[key]["info"]["video.codec"]
    report = json.loads((work / "report" / "report.json").read_text())
    assert report["dataset_schema"]["action"] == "absolute"
    assert report["dataset_schema"]["action_note"].startswith("inferred: actions fit absolute")
    assert report["png_errors"] == {}


def test_match_puts_the_flown_attitude_in_its_slots_and_absolute_actions(matched):
    real, work, overrides = matched
    ds = open_dataset(work / "dataset")
    hf = ds.hf_dataset.with_format("numpy")
    s, a = np.asarray(hf["observation.state"]), np.asarray(hf["action"])
    attempt = int(read_synthesis_table(work / "dataset")["attempt_index"][0])
    frames = _flown_frames(work, attempt, 10)
    assert len(s) == len(frames) >= 50
    w, x, y, z = frames.q.T  # ZYX Euler angles written out here, not by the package's geometry
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(2 * (w * y - x * z))
    np.testing.assert_allclose(s[:, :3], frames.p, atol=1e-5)
    np.testing.assert_allclose(np.cos(s[:, 3] - roll), 1.0, atol=1e-9)
    np.testing.assert_allclose(s[:, 4], pitch, atol=1e-6)
    np.testing.assert_allclose(np.cos(s[:, 5] - yaw), 1.0, atol=1e-9)
    assert np.abs(yaw).max() > 0.01 and np.abs(s[:, 3:5]).max() > 1e-3  # not vacuous: it heads off zero and tilts
    np.testing.assert_allclose(s[:, 6], frames.aperture, atol=1e-6)  # the real gripper spans 0 .. 1
    # absolute: the executed frame command for x, y, z, yaw (its slots 0-2 and 5), the next frame's flown roll,
    # pitch (not commanded) and aperture
    command = frames.setpoint.astype(np.float32)
    np.testing.assert_array_equal(a[:-1, :3], command[:-1, :3])
    np.testing.assert_allclose(np.cos(a[:-1, 5] - command[:-1, 3]), 1.0, atol=1e-9)
    np.testing.assert_array_equal(a[:-1, 3:5], s[1:, 3:5])
    np.testing.assert_array_equal(a[:-1, 6], s[1:, 6])
    assert np.abs(a[:-1, :3] - s[1:, :3]).max() > 1e-3    # a command, not the state it led to
    np.testing.assert_array_equal(a[-1], s[-1])
    item = ds[3]
    for key in CAMS.values():
        assert tuple(item[key].shape) == (3, 240, 320)


def test_merge_with_the_real_dataset_loads_and_trains(matched, run_cli, tmp_path):
    real, work, overrides = matched
    out = tmp_path / "merged"
    assert run_cli("merge", str(real), str(work / "dataset"), "-o", str(out)) == 0
    merged = open_dataset(out)
    n_synth = len(open_dataset(work / "dataset"))
    assert merged.num_episodes == 3 and len(merged) == 2 * 30 + n_synth
    assert set(merged.meta.tasks.index) >= {"pick up the penguin"}
    table = read_synthesis_table(out)
    assert table["episode_index"].tolist() == [2]  # the real episodes (0, 1) have no synthesis rows
    last = merged[len(merged) - 1]
    assert last["episode_index"].item() == 2 and tuple(last[CAMS["downward"]].shape) == (3, 240, 320)
    # the run option gives the same training set in <work>/training_set
    assert run_cli("run", "--config", "ci_tiny", *overrides, f"export.merge_with={real}", "--no-report") == 0
    training = open_dataset(work / "training_set")
    assert training.num_episodes == 3 and read_synthesis_table(work / "training_set")["episode_index"].tolist() == [2]
    _train_act(merged, out)


def _train_act(dataset, root):
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    features = dataset_to_policy_features(dataset.meta.features)
    outputs = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    inputs = {k: f for k, f in features.items() if k not in outputs}
    cfg = ACTConfig(input_features=inputs, output_features=outputs, chunk_size=CHUNK, n_action_steps=CHUNK,
                    pretrained_backbone_weights=None, dim_model=32, dim_feedforward=64, n_heads=2,
                    n_encoder_layers=1, n_decoder_layers=1, latent_dim=8, device="cpu")
    policy = ACTPolicy(cfg)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    chunked = open_dataset(root, delta_timestamps={"action": [i / dataset.fps for i in range(CHUNK)]})
    loader = torch.utils.data.DataLoader(chunked, batch_size=2, shuffle=True, num_workers=0,
                                         generator=torch.Generator().manual_seed(0))
    batch = pre(next(iter(loader)))
    assert batch["action"].shape == (2, CHUNK, 7)
    optim = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    policy.train()
    losses = []
    try:
        for _ in range(5):
            loss, _ = policy.forward(batch)
            optim.zero_grad()
            loss.backward()
            optim.step()
            losses.append(loss.item())
    finally:
        torch.set_num_threads(threads)
    assert all(np.isfinite(losses)) and losses[-1] < losses[0]


@pytest.fixture(scope="module")
def non_square(ci_tiny_run, seed_work_dir, run_cli, tmp_path_factory):
    work = tmp_path_factory.mktemp("non_square")
    overrides = [*seed_work_dir(ci_tiny_run, work), "resolution=96x72"]
    assert run_cli("run", "--config", "ci_tiny", *overrides) == 0
    return work, load_config("ci_tiny", overrides)


def test_non_square_run_decodes_at_96_x_72(non_square):
    import av

    work, config = non_square
    ds = open_dataset(work / "dataset")
    assert ds.num_episodes == config.episodes == 3
    for cam in ("external", "forward", "downward"):
        assert tuple(ds.features[f"observation.images.{cam}"]["shape"]) == (72, 96, 3)
    counts = video_frame_counts(work / "dataset")
    assert sum(counts.values()) == 3 * len(ds)
    for rel in counts:
        with av.open(str(work / "dataset" / rel)) as container:
            sizes = {(f.width, f.height) for f in container.decode(video=0)}
        assert sizes == {(96, 72)}, rel
    library = load_library(work / "gripper_library")
    assert library.size == (96, 72)
    report = json.loads((work / "report" / "report.json").read_text())
    assert report["png_errors"] == {} and report["resolution"] == "96x72"
    assert {"filmstrip", "compositing"} <= set(report["pngs"])


def _decoded(path) -> np.ndarray:
    """Every frame of the mp4 at ``path``, float RGB [F, H, W, 3] on the 0..255 scale."""
    import av

    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)]).astype(float)


def test_non_square_frames_match_the_flown_state_of_their_instant(non_square, tmp_path):
    """Episode 0 re-rendered at the flown state of each frame's instant: per camera, (1) those renders encoded
    with the dataset's video settings decode to the dataset's frames (every frame), and (2) at the keyframe
    where the camera sees most motion the dataset's frame is nearer its own render than its neighbours'.

    (2) looks at keyframes only: with ``export.gop`` 2 every other frame is predicted from the keyframe
    before it, and at crf 30 AV1 copies a barely-moving region from there (measured on this run: the
    external camera's decoded frame was nearer the previous instant's render on 47 of 79 frames, odd
    frames mostly, while the renders' own re-encode matched the dataset bit for bit). (1) covers every frame.
    """
    from airvla_synth.export import video
    from airvla_synth.export.lerobot import encoder_config

    work, config = non_square
    spec = load_scene(config.scene)
    splat, library = load_ply(work / "splat" / "splat.ply"), load_library(work / "gripper_library")
    attempt = int(read_synthesis_table(work / "dataset")["attempt_index"][0])
    frames = _flown_frames(work, attempt, config.fps)
    ds = open_dataset(work / "dataset", episodes=[0])
    n = len(frames)
    assert len(ds) == n
    cams = ("external", "forward", "downward")
    views = ep.render_views(config.render, config.compositing, spec, splat, frames, library,
                            {cam: config.image_size for cam in cams})
    settings = video.VideoSettings.from_encoder(encoder_config(config.export), config.fps)
    gop = config.export.gop
    for cam in cams:
        renders = views.images[cam].astype(float)
        got = np.stack([np.transpose(ds[k][f"observation.images.{cam}"].numpy(), (1, 2, 0)) for k in range(n)]) * 255
        video.encode_frames(views.images[cam], tmp_path / f"{cam}.mp4", settings)
        again = _decoded(tmp_path / f"{cam}.mp4")
        own = np.abs(got - again).mean(axis=(1, 2, 3))
        shifted = np.abs(got[1:] - again[:-1]).mean(axis=(1, 2, 3))
        # the encoder's threads may round a few pixels differently (seen: 0.002 mean); one frame late is 10x more
        assert own.max() < 0.1 and shifted.mean() > 10 * max(own.mean(), 0.01), (cam, own.max(), shifted.mean())
        motion = [min(np.mean((renders[k] - renders[j]) ** 2) for j in (k - 1, k + 1)) for k in range(1, n - 1)]
        keyframes = [k for k in range(1, n - 1) if k % gop == 0]
        k = max(keyframes, key=lambda k: motion[k - 1])
        mse = [float(np.mean((renders[j] - got[k]) ** 2)) for j in (k - 1, k, k + 1)]
        assert motion[k - 1] > 1.0 and mse[1] < min(mse[0], mse[2]), (k, cam, motion[k - 1], mse)
