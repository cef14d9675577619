"""``airvla-synth run`` on ci_tiny end to end (the ``ci_tiny_run`` fixture): the dataset opened
offline with LeRobot, its schema, counts, dtypes and ranges, actions naming the executed frame
commands, every video frame decoding, the synthesis table and report, a rerun that skips,
and a tiny ACT policy trained on it for a few steps with 50-step action chunks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from airvla_synth.export import schema
from airvla_synth.export.lerobot import open_dataset, read_synthesis_table, video_frame_counts
from airvla_synth.scene.cameras import CAMERA_NAMES
from airvla_synth.scene.spec import load_scene

CHUNK = 50
DECODED_TOL = 10.0
"""Mean |decoded - rendered| of a dataset frame, /255 (the video's crf 30 on 64 px renders: 3-8)."""


@pytest.fixture(scope="module")
def dataset(ci_tiny_run):
    return open_dataset(ci_tiny_run / "dataset")


@pytest.fixture(scope="module")
def columns(dataset):
    hf = dataset.hf_dataset.with_format("numpy")
    return {k: np.asarray(hf[k]) for k in ("observation.state", "action", "episode_index", "frame_index",
                                           "timestamp", "task_index")}


def test_features_counts_and_dtypes(dataset, ci_tiny_config, ci_tiny_run):
    report = json.loads((ci_tiny_run / "report" / "report.json").read_text())
    assert json.loads((ci_tiny_run / "report.json").read_text()) == report  # the design's <work>/report.json
    assert dataset.num_episodes == ci_tiny_config.episodes == report["episodes"] == 3
    assert dataset.fps == ci_tiny_config.fps == 10
    assert len(dataset) == report["frames"]
    f = dataset.features
    for cam in CAMERA_NAMES:
        key = f"observation.images.{cam}"
        assert f[key]["dtype"] == "video" and tuple(f[key]["shape"]) == (64, 64, 3)
    assert f["observation.state"]["dtype"] == "float32" and tuple(f["observation.state"]["shape"]) == (7,)
    assert f["action"]["dtype"] == "float32" and tuple(f["action"]["shape"]) == (7,)
    assert f["observation.state"]["names"] == list(schema.STATE_NAMES)
    assert f["action"]["names"] == list(schema.ACTION_NAMES)
    lengths = [ep["length"] for ep in dataset.meta.episodes]
    assert min(lengths) >= CHUNK  # pi0 reads 50-step action chunks
    item = dataset[len(dataset) - 1]
    assert item["observation.state"].dtype.is_floating_point and item["observation.images.forward"].shape == (3, 64, 64)
    assert item["task"] in load_scene(ci_tiny_config.scene_dir).tasks


def test_ranges_and_actions_name_the_executed_commands(columns, ci_tiny_config, ci_tiny_run):
    from airvla_synth.randomize.trajectory_files import read_attempt

    s, a, ep = columns["observation.state"], columns["action"], columns["episode_index"]
    assert s.dtype == np.float32 and a.dtype == np.float32
    room = load_scene(ci_tiny_config.scene_dir).room
    assert np.all(s[:, :3] > np.asarray(room.min)) and np.all(s[:, :3] < np.asarray(room.max))
    assert np.all(np.abs(s[:, 3]) <= np.pi + 1e-6)
    np.testing.assert_array_equal(s[:, 4:6], 0.0)
    np.testing.assert_array_equal(a[:, 4:6], 0.0)
    assert np.all((s[:, 6] >= 0) & (s[:, 6] <= 1))
    assert np.all((a[:, 6] >= -1) & (a[:, 6] <= 1))
    attempts = read_synthesis_table(ci_tiny_run / "dataset")["attempt_index"].tolist()
    steps = ci_tiny_config.control_hz // ci_tiny_config.fps
    for e in np.unique(ep):
        idx = np.flatnonzero(ep == e)
        np.testing.assert_array_equal(columns["frame_index"][idx], np.arange(len(idx)))
        np.testing.assert_allclose(columns["timestamp"][idx], np.arange(len(idx)) / ci_tiny_config.fps, atol=1e-4)
        se, ae = s[idx].astype(np.float64), a[idx].astype(np.float64)
        # delta: the frame command the randomizer executed from each frame, minus the state
        command = read_attempt(ci_tiny_run / "batch" / "trajectories", int(attempts[int(e)])).setpoint[::steps]
        np.testing.assert_allclose(ae[:-1, :3], command[:len(idx) - 1, :3] - se[:-1, :3], atol=2e-6)
        dyaw = (command[:len(idx) - 1, 3] - se[:-1, 3] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(ae[:-1, 3], dyaw, atol=2e-6)
        np.testing.assert_array_equal(ae[-1, :4], 0.0)
        # a flown trajectory moves: 10 fps steps are small but not all zero
        step = np.linalg.norm(ae[:-1, :3], axis=1)
        assert step.max() > 0.01 and step.max() < 0.5


def test_every_video_frame_decodes_to_its_own_render(dataset, ci_tiny_run, ci_tiny_config):
    from conftest import assert_decoded_frame

    from airvla_synth import episode as episode_code
    from airvla_synth.compositing.library import load_library
    from airvla_synth.randomize.trajectory_files import read_attempt
    from airvla_synth.splats.ply import load_ply
    from airvla_synth.stages.sim_assets import run_artifact_paths

    counts = video_frame_counts(ci_tiny_run / "dataset")
    per_cam: dict[str, int] = {}
    for rel, n in counts.items():
        per_cam[rel.split("/")[1]] = per_cam.get(rel.split("/")[1], 0) + n
    assert per_cam == {f"observation.images.{c}": len(dataset) for c in CAMERA_NAMES}
    # LeRobot's own decoder (PyAV) at each episode's first and last frame gives the view rendered at that
    # frame's state (rendered again here from the run's splat and gripper library), not a neighbouring one's
    splat, library = run_artifact_paths(ci_tiny_config)
    gaussians, library = load_ply(splat), load_library(library)
    attempts = read_synthesis_table(ci_tiny_run / "dataset")["attempt_index"].tolist()
    spec = load_scene(ci_tiny_config.scene_dir)
    for ep, attempt in zip(dataset.meta.episodes, attempts, strict=True):
        traj = read_attempt(ci_tiny_run / "batch" / "trajectories", attempt)
        frames = episode_code.sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command,
                                            ci_tiny_config.fps)
        n = len(frames)
        assert n == ep["length"]
        # the checked middle frame: where the body moves most against its neighbours (so that a decode off by one
        # frame is farther from it than the codec's error), frames 2 .. n - 3
        motion = (np.linalg.norm(frames.p[2:] - frames.p[:-2], axis=1)
                  + np.abs(np.angle(np.exp(1j * (frames.yaw[2:] - frames.yaw[:-2])))))
        m = 2 + int(np.argmax(motion[1:n - 3]))
        pick = [0, 1, m - 1, m, m + 1]
        some = episode_code.FrameStates(frames.t[pick], frames.p[pick], frames.q[pick], frames.aperture[pick],
                                        frames.command[pick])
        sizes = schema.dataset_schema(ci_tiny_config.export, ci_tiny_config.image_size).image_sizes
        views = episode_code.render_views(ci_tiny_config.render, ci_tiny_config.compositing, spec, gaussians, some,
                                          library, sizes).images
        for k, j in ((0, 0), (m, 3)):
            item = dataset[int(ep["dataset_from_index"]) + k]
            for c in CAMERA_NAMES:
                img = np.transpose(item[f"observation.images.{c}"].numpy(), (1, 2, 0)) * 255
                assert img.shape == (64, 64, 3)
                what = f"episode {ep['episode_index']} {c}"
                if c == "external":  # a still room but for the small drone: only the codec's error is measured
                    assert np.abs(img - views[c][j]).mean() < DECODED_TOL, (what, k)
                else:                # crf 30 on 64 px renders: 3-8 / 255; a neighbouring frame's view 7-48
                    assert_decoded_frame(img, views[c], j, tol=DECODED_TOL, what=what)


def test_synthesis_table_and_report(ci_tiny_run, dataset):
    table = read_synthesis_table(ci_tiny_run / "dataset")
    report = json.loads((ci_tiny_run / "report" / "report.json").read_text())
    assert table["episode_index"].tolist() == list(range(dataset.num_episodes))
    assert table["attempt_index"].tolist() == report["episode_attempts"]
    assert (table["seed"] == 0).all()
    assert table["num_frames"].tolist() == [ep["length"] for ep in dataset.meta.episodes]
    draws = [json.loads(d) for d in table["draws"]]
    assert all(1.0 <= d["goal_height"] <= 1.5 for d in draws)
    for name in ("trajectories", "draws", "filmstrip", "compositing", "timing"):
        assert name in report["pngs"], report["png_errors"]
        with open(report["pngs"][name], "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    for stage in ("splat", "gripper_library", "episodes", "merge", "report"):
        assert report["stage_seconds"][stage] >= 0
    assert set(report["episode_step_seconds"]) == {"trajectory", "render", "composite", "encode"}


def test_rerun_with_unchanged_inputs_skips(run_cli, ci_tiny_run, capsys):
    stamp = ci_tiny_run / "dataset" / "stage.json"
    before = stamp.stat().st_mtime_ns
    capsys.readouterr()
    assert run_cli("run", "--config", "ci_tiny", f"work_dir={ci_tiny_run}", "--no-report") == 0
    assert stamp.stat().st_mtime_ns == before
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("run: 3 episodes") and "report" not in line  # --no-report: no report path printed


def test_tiny_act_policy_trains_on_the_dataset(ci_tiny_run, dataset):
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny model: more threads only contend on a shared 2-core machine
    features = dataset_to_policy_features(dataset.meta.features)
    outputs = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    inputs = {k: f for k, f in features.items() if k not in outputs}
    cfg = ACTConfig(input_features=inputs, output_features=outputs, chunk_size=CHUNK, n_action_steps=CHUNK,
                    pretrained_backbone_weights=None, dim_model=64, dim_feedforward=128, n_heads=2,
                    n_encoder_layers=1, n_decoder_layers=1, latent_dim=8, device="cpu")
    policy = ACTPolicy(cfg)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    chunked = open_dataset(ci_tiny_run / "dataset",
                           delta_timestamps={"action": [i / dataset.fps for i in range(CHUNK)]})
    loader = torch.utils.data.DataLoader(chunked, batch_size=4, shuffle=True, num_workers=0)
    batch = next(iter(loader))
    assert batch["action"].shape == (4, CHUNK, 7) and batch["action_is_pad"].shape == (4, CHUNK)
    batch = pre(batch)
    optim = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    policy.train()
    losses = []
    try:
        for _ in range(8):
            loss, _ = policy.forward(batch)
            optim.zero_grad()
            loss.backward()
            optim.step()
            losses.append(loss.item())
    finally:
        torch.set_num_threads(threads)
    assert all(np.isfinite(losses))
    assert losses[-1] < losses[0]  # it learns (overfits one batch)
