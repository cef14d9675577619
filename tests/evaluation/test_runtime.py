"""Chunk execution in simulated time (`airvla_synth.evaluation.runtime`): which chunk's which action each frame
executes under ``sync``, ``async``, ``ensemble`` and ``rtc`` at a given latency, what is held meanwhile, and
latency rounding. The policy here is a recorder (it numbers its chunks' actions so that the schedule can be
read back), flown in the real ci_tiny env (state-only)."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pytest

from airvla_synth.config import load_config
from airvla_synth.evaluation.runtime import Chunk, Executor, Runtime, executor_for, latency_frames
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.stages.sim_assets import load_run_assets

CHUNK = 8
STEPS = 4


class NumberedChunks:
    """A chunked policy whose call c (made at the executor's frame f) answers a chunk whose action k is
    x = 0.001 * (10 * c + k) (a distinct small delta step); ``calls`` records (frame, kwargs) per call."""

    chunked = True

    def __init__(self, n_action_steps=STEPS, chunk=CHUNK, sleep_s=0.0, rtc_enabled=False):
        self.n_action_steps = n_action_steps
        self.rtc_execution_horizon = n_action_steps
        self.size = chunk
        self.sleep_s = sleep_s
        self.rtc_enabled = rtc_enabled
        self.calls: list[tuple[int, dict]] = []
        self.executor: Executor | None = None

    def enable_rtc(self, execution_horizon=None):
        self.rtc_enabled = True

    def chunk(self, observation, env, **rtc) -> Chunk:
        import torch

        c = len(self.calls)
        self.calls.append((self.executor.frame, rtc))
        if self.sleep_s:
            time.sleep(self.sleep_s)
        actions = np.zeros((self.size, 7), dtype=np.float32)
        actions[:, 0] = 0.001 * (10 * c + np.arange(self.size))
        return Chunk(actions, torch.as_tensor(actions) * 2.0)  # "original": another space, to tell them apart


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    config = load_config("ci_tiny", [f"work_dir={tmp_path_factory.mktemp('runtime')}"])
    env = AirvlaEnv(config, load_run_assets(config, images=False), observe_images=False)
    env.reset(seed=1_000_000)
    return env


def schedule(env, execution, latency_s, frames=12, horizon=None, **policy_args):
    """Per frame: (call, index) of the chunk action executed, or "hold"; and the policy. The env is not stepped
    (the pose, which a delta is read from, stays put)."""
    policy = NumberedChunks(**policy_args)
    executor = executor_for(Runtime(execution, latency_s, env.config.fps, horizon), policy)
    policy.executor = executor
    out = []
    obs = {"agent_pos": np.zeros(7, np.float32)}
    for _ in range(frames):
        before = executor.log.held_frames
        a = executor.action(obs, env)
        out.append("hold" if executor.log.held_frames > before else divmod(round(float(a[0]) / 0.001), 10))
    return out, policy, executor


def test_latency_is_rounded_up_to_whole_frames():
    assert [latency_frames(s, 10) for s in (0.0, 0.05, 0.1, 0.1000000001, 0.3, 0.31)] == [0, 1, 1, 1, 3, 4]
    assert Runtime("sync", "measured", 10).delay(0.25) == 3 and Runtime("sync", 0.1, 10).delay(5.0) == 1


def test_sync_holds_while_the_next_chunk_is_computed(env):
    got, policy, _ = schedule(env, "sync", 0.2)
    # d = 2: hold 2 frames, run actions 0..3 of the chunk, hold 2, run the next chunk's 0..3
    assert got == ["hold", "hold", (0, 0), (0, 1), (0, 2), (0, 3), "hold", "hold", (1, 0), (1, 1), (1, 2), (1, 3)]
    assert [f for f, _ in policy.calls] == [0, 6]


def test_an_execution_horizon_overrides_the_policys_n_action_steps(env):
    got, policy, executor = schedule(env, "sync", 0.1, frames=9, horizon=2)
    # d = 1: hold 1, run actions 0..1 (not the policy's 4), hold 1, ...
    assert got == ["hold", (0, 0), (0, 1), "hold", (1, 0), (1, 1), "hold", (2, 0), (2, 1)]
    assert executor.horizon == 2
    got, policy, executor = schedule(env, "async", 0.0, frames=6, horizon=3)
    assert got == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    with pytest.raises(ValueError, match="execution horizon"):
        Runtime("sync", 0.1, 10, 0)


def test_async_requests_the_next_chunk_latency_before_the_current_runs_out(env):
    got, policy, _ = schedule(env, "async", 0.1, frames=13)
    # d = 1: chunk c observed at frame 3c + (0 for c = 0), requested 1 frame before its 4 steps run out
    assert [f for f, _ in policy.calls] == [0, 3, 6, 9, 12]
    # each chunk is entered at the index of the frame it arrives at (its first action is stale)
    assert got[:8] == ["hold", (0, 1), (0, 2), (0, 3), (1, 1), (1, 2), (1, 3), (2, 1)]


def test_async_at_no_latency_is_sync_at_no_latency(env):
    a, _, _ = schedule(env, "async", 0.0)
    s, _, _ = schedule(env, "sync", 0.0)
    assert a == s == [(c, k) for c in range(3) for k in range(4)]


def test_a_latency_longer_than_the_horizon_runs_the_chunk_further_then_holds(env):
    got, policy, _ = schedule(env, "async", 0.5, frames=16, chunk=6)
    # d = 5 > 4 steps: every chunk is requested the frame the previous arrives; it has 6 actions, so from the
    # arrival (index 5) one action runs, then the drone holds until the next arrives 5 frames after it was asked
    assert [f for f, _ in policy.calls] == [0, 5, 10, 15]
    assert got[:11] == ["hold"] * 5 + [(0, 5)] + ["hold"] * 4 + [(1, 5)]


def test_ensemble_averages_every_chunk_that_covers_the_frame(env):
    got_frames = 6
    policy = NumberedChunks()
    executor = executor_for(Runtime("ensemble", 0.0, env.config.fps), policy)
    policy.executor = executor
    obs = {"agent_pos": np.zeros(7, np.float32)}
    m = executor.ensemble_coeff
    for f in range(got_frames):
        a = executor.action(obs, env)
        # chunk c (observed at frame c) holds action f - c for frame f; oldest first, weights exp(-m i)
        values = np.array([0.001 * (10 * c + (f - c)) for c in range(f + 1)])
        w = np.exp(-m * np.arange(f + 1))
        assert a[0] == pytest.approx((w * values).sum() / w.sum(), rel=1e-5)
    assert len(policy.calls) == got_frames


def test_rtc_passes_the_delay_and_the_unexecuted_leftover_and_replaces_the_queue(env, caplog):
    with caplog.at_level(logging.WARNING, logger="lerobot.policies.rtc.action_queue"):
        got, policy, executor = schedule(env, "rtc", 0.2, frames=10)
    # every chunk's consumed actions equal its delay, the first one's (nothing queued yet) included
    assert not [r for r in caplog.records if "Indexes diff" in r.getMessage()]
    # LeRobot's ActionQueue (RTC on): a chunk replaces the queue less its first d = 2 actions
    assert got[:6] == ["hold", "hold", (0, 2), (0, 3), (1, 2), (1, 3)]
    first, second = policy.calls[0][1], policy.calls[1][1]
    assert first["inference_delay"] == 2 and first["prev_chunk_left_over"] is None
    # asked at frame 2 (0 executed of the queue [2:8]): the leftover is the original (x 2) actions 2..7 of chunk 0
    left = second["prev_chunk_left_over"].numpy()
    assert left.shape == (6, 7) and np.allclose(left[:, 0], 2 * 0.001 * np.arange(2, 8))
    assert type(executor.queue).__module__ == "lerobot.policies.rtc.action_queue"


def test_ideal_is_the_policys_own_select_action_unless_it_runs_rtc(env):
    assert executor_for(Runtime("ideal", 0.3, 10), NumberedChunks()) is None
    got, _, executor = schedule(env, "ideal", 0.3, rtc_enabled=True)  # select_action would refuse: sync at d = 0
    assert executor.mode == "sync" and got == [(c, k) for c in range(3) for k in range(4)]


def test_measured_latency_is_the_calls_wall_time(env):
    got, policy, executor = schedule(env, "sync", "measured", frames=8, sleep_s=0.25)
    assert executor.log.delay_frames[0] == 3 and min(executor.log.wall_s) >= 0.25
    assert got[:7] == ["hold"] * 3 + [(0, 0), (0, 1), (0, 2), (0, 3)]


# ----------------------------------------------------------------------------- the dataset's codec
def test_oracle_chunks_first_action_is_the_oracles_own_at_every_frame(env):
    """``policy=oracle_chunks`` asked every frame answers, for that frame, exactly what ``policy=oracle`` does
    (the same expert fit from the same pose and reference time); the rest of its chunk continues the fit from
    the setpoints it names."""
    from airvla_synth.evaluation.oracle_chunks import OracleChunks
    from airvla_synth.evaluation.policies import OraclePolicy

    cfg = env.config
    args = (cfg.fps, cfg.dynamics.mpc, cfg.sim, cfg.evaluate.oracle_horizon_s)
    chunks, oracle = OracleChunks(*args), OraclePolicy(*args)
    obs, _ = env.reset(seed=1_000_000)
    chunks.reset(env)
    oracle.reset(env)
    moved = 0.0
    for _ in range(30):
        chunk = chunks.chunk(obs, env).actions
        action = oracle.act(obs, env)
        np.testing.assert_array_equal(chunk[0], action)
        assert chunk.shape == (chunks.chunk_size, action.shape[0])
        moved = max(moved, float(np.abs(chunk[1:, :3]).max()))
        obs, _, terminated, truncated, _ = env.step(action)
        assert not (terminated or truncated)
    assert moved > 1e-3   # later chunk steps go on along the course (not a copy of the first)
    env.reset(seed=1_000_000)


def test_an_observation_through_the_codec_is_what_the_exports_encoder_makes_of_it(room_assets, tmp_path):
    """A rendered frame round-tripped by `FrameCodec` is bit for bit the frame of the export's own one-frame video
    of it (`export.video.encode_frames`, the same settings, decoded by PyAV), and differs from the render about as
    much as a frame inside an exported clip does (0.7-1.5 x)."""
    import av

    from airvla_synth.evaluation.codec import FrameCodec
    from airvla_synth.export.lerobot import encoder_config
    from airvla_synth.export.video import VideoSettings, encode_frames

    config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    env = AirvlaEnv(config, room_assets)
    codec = FrameCodec.from_export(config.export, config.fps)
    settings = VideoSettings.from_encoder(encoder_config(config.export), config.fps)
    obs, _ = env.reset(seed=1_000_000)
    clip = [obs["pixels"]]
    for _ in range(5):
        obs, *_ = env.step(env.action_for(env.current_setpoint()))
        clip.append(obs["pixels"])

    def decoded(frames, path):
        encode_frames(np.stack(frames), path, settings)
        with av.open(str(path)) as container:
            return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]

    for cam in env.cameras:
        image = clip[0][cam]
        coded = codec.roundtrip(image)
        assert coded.dtype == np.uint8 and np.array_equal(coded, decoded([image], tmp_path / f"{cam}_1.mp4")[0])
        in_clip = decoded([c[cam] for c in clip], tmp_path / f"{cam}_clip.mp4")[0]
        error, clip_error = (np.abs(x.astype(int) - image).mean() for x in (coded, in_clip))
        assert clip_error > 0.5 and 0.7 * clip_error <= error <= 1.5 * clip_error, (cam, error, clip_error)


# ----------------------------------------------------------------------------- several scenes
def test_one_policy_in_several_scenes_gives_a_row_each_and_the_pooled_rate(run_cli, tmp_path):
    import json
    import shutil

    from airvla_synth.scene.spec import SCENES_DIR

    other = tmp_path / "ci_tiny_b"
    shutil.copytree(SCENES_DIR / "ci_tiny", other)  # the same room under another name: its own work folder
    rc = run_cli("evaluate", "--config", "ci_tiny", f"work_dir={tmp_path / 'work'}", "policy=oracle", "episodes=3",
                 f"scenes=ci_tiny,{other}", "evaluate.video=false", "name=both", "--no-progress")
    assert rc == 0
    doc = json.loads((tmp_path / "work" / "eval" / "both" / "eval.json").read_text())
    assert [Path(r["eval"]).parents[2].name for r in doc["scenes"]] == ["ci_tiny", "ci_tiny_b"]  # work folders
    assert doc["episodes_flown"] == 6 and len(doc["episodes"]) == 6
    assert [e["scene"] for e in doc["episodes"]] == [r["scene"] for r in doc["scenes"] for _ in range(3)]
    pooled = sum(r["success_count"] for r in doc["scenes"])
    assert doc["success_count"] == pooled and doc["success_rate"] == pytest.approx(pooled / 6)
    for row in doc["scenes"]:  # each scene's own evaluation, in its own work folder
        assert json.loads(open(row["eval"]).read())["episodes_flown"] == 3
    assert (tmp_path / "work" / "ci_tiny" / "eval" / "both" / "eval.json").is_file()


@pytest.mark.slow
def test_train_set_runs_each_scene_and_merges_their_datasets(run_cli, room_work_dir, tmp_path):
    import json
    import shutil

    from airvla_synth.export.lerobot import read_synthesis_table
    from airvla_synth.scene.spec import SCENES_DIR

    other = tmp_path / "ci_tiny_b"
    shutil.copytree(SCENES_DIR / "ci_tiny", other)
    splat = room_work_dir / "splat" / "splat.ply"   # the procedural room: no capture, COLMAP or training
    out = tmp_path / "set"
    rc = run_cli("train-set", "--config", "ci_tiny", "--scenes", f"ci_tiny,{other}", f"work_dir={out}",
                 f"splat={splat}", "episodes=1")
    assert rc == 0
    info = json.loads((out / "dataset" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2
    for name in ("ci_tiny", "ci_tiny_b"):
        assert json.loads((out / name / "dataset" / "meta" / "info.json").read_text())["total_episodes"] == 1
    table = read_synthesis_table(out / "dataset")
    assert sorted(table["episode_index"]) == [0, 1]
