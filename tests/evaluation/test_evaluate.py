"""``airvla-synth evaluate`` (`airvla_synth.stages.evaluate`) and its library (`airvla_synth.evaluation`): the
oracle flies >= 95 % of 20 seeded ci_tiny starts with the disturbances on, hovering passes none, flying into
the gate frame counts as a collision, an evaluation is deterministic, a LeRobot checkpoint is flown through
its own processors (with a video per episode) and one whose features do not fit the env is refused naming
the keys, and the Wilson interval matches its published values."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from airvla_synth.config import load_config
from airvla_synth.errors import InputError
from airvla_synth.evaluation.load import load_policy
from airvla_synth.evaluation.policies import HoverPolicy, OraclePolicy
from airvla_synth.evaluation.rollout import evaluation_starts, fly_episode
from airvla_synth.evaluation.summary import mean_interval, paired_comparison, summarize, wilson_interval
from airvla_synth.export.lerobot import open_dataset, read_synthesis_table
from airvla_synth.export.schema import dataset_schema
from airvla_synth.randomize.attempt import fly_attempt
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.env import STATE, AirvlaEnv
from airvla_synth.stages.sim_assets import load_run_assets


def state_env(config) -> AirvlaEnv:
    return AirvlaEnv(config, load_run_assets(config, images=False), observe_images=False)


def evaluate(run_cli, work, *overrides) -> dict:
    rc = run_cli("evaluate", "--config", "ci_tiny", f"work_dir={work}", "evaluate.video=false", *overrides,
                 "--no-progress")
    assert rc == 0
    name = next(o.split("=", 1)[1] for o in overrides if o.startswith("name="))
    return json.loads((work / "eval" / name / "eval.json").read_text())


# ----------------------------------------------------------------------------- the bounds
def test_oracle_passes_95_percent_of_20_disturbed_starts(run_cli, tmp_path):
    doc = evaluate(run_cli, tmp_path, "policy=oracle", "episodes=20", "name=oracle")  # state only: no run needed
    assert doc["disturbances"] is True and doc["episodes_flown"] == 20 and doc["policy_kind"] == "oracle"
    episodes = doc["episodes"]
    assert len(episodes) == 20 and len({e["attempt"] for e in episodes}) == 20
    assert min(e["attempt"] for e in episodes) >= doc["first_attempt"] == 1_000_000  # held out
    assert doc["success_rate"] >= 0.95
    k = doc["success_count"]
    assert doc["success_rate"] == k / 20 and doc["success_rate_ci95"] == pytest.approx(list(wilson_interval(k, 20)))
    for e in episodes:
        assert set(e) >= {"success", "gate_passed", "collision", "reason", "min_frame_clearance", "path_length",
                          "time"}
        if e["success"]:
            assert e["gate_passed"] and e["reached_goal"] and not e["collision"] and e["min_frame_clearance"] > 0
            assert e["outcome"] == "success" and e["hover_after_gate"]
    assert any(e["plan_kind"] == "recovery" for e in episodes)  # recovery plans are flown too
    # the paper's two markers and the failure taxonomy: counts over every outcome add up to the episodes
    assert sum(doc["outcomes"].values()) == 20 and doc["outcomes"]["success"] == k
    assert list(doc["outcomes"]) == ["success", "bypassed", "collision_gate", "collision_other", "diverged",
                                     "timeout_before_gate", "no_hover_after_gate"]
    passed = sum(e["gate_passed"] for e in episodes)
    assert doc["hover_given_gate_rate"] == k / passed
    assert doc["hover_given_gate_rate_ci95"] == pytest.approx(list(wilson_interval(k, passed)))
    assert doc["command_clip_rate"] == sum(e["command_clips"] for e in episodes) / sum(e["steps"] for e in episodes)
    # the skipped starts are exactly those whose plan the randomizer itself rejects before flying
    config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    spec = load_scene(config.scene)
    for s in doc["skipped"]:
        attempt = fly_attempt(config.attempt, spec, s["attempt"])
        assert not attempt.accepted and attempt.stage in ("plan", "reference") and attempt.reason == s["reason"]
    assert (tmp_path / "eval" / "oracle" / "paths.png").stat().st_size > 10_000


def test_hover_passes_none(run_cli, tmp_path):
    doc = evaluate(run_cli, tmp_path, "policy=hover", "episodes=20", "name=hover", "sim.max_episode_s=6")
    assert doc["episodes_flown"] == 20 and doc["success_rate"] == 0.0 and doc["gate_passed_rate"] == 0.0
    assert doc["success_rate_ci95"][0] == 0.0 and doc["success_rate_ci95"][1] == pytest.approx(0.1611, abs=1e-4)
    assert doc["reasons"] == {"timeout": 20} and doc["collision_rate"] == 0.0
    assert doc["outcomes"]["timeout_before_gate"] == 20 and doc["hover_given_gate_rate"] is None


def test_replaying_a_finished_run_flies_its_recorded_paths(run_cli, ci_tiny_run, tmp_path):
    doc = evaluate(run_cli, tmp_path, "policy=replay", f"evaluate.replay_run={ci_tiny_run}", "name=replay")
    table = read_synthesis_table(ci_tiny_run / "dataset")
    assert [e["attempt"] for e in doc["episodes"]] == list(table.sort_values("episode_index")["attempt_index"])
    assert doc["policy_kind"] == "replay" and doc["skipped"] == []
    for e in doc["episodes"]:
        # open loop from its recorded start, under its plant and disturbances: the recorded flight
        assert e["replay_gap_m"] < 1e-4 and e["replayed_steps"] > 0.5 * e["recorded_steps"], e
        assert e["outcome"] == "success"
    rc = run_cli("evaluate", "--config", "ci_tiny", f"work_dir={tmp_path}", "policy=replay", "name=r2")
    assert rc == 2                                                  # no evaluate.replay_run: a clear input error


def test_hover_holds_the_start(tmp_path):
    config = load_config("ci_tiny", [f"work_dir={tmp_path}", "sim.max_episode_s=4"])
    env = state_env(config)
    result = fly_episode(env, HoverPolicy(), 1_000_003)
    start = env.plan.x0[:3]
    assert result.info["reason"] == "timeout" and result.steps == 40
    hover_speed = config.randomize.hover_speed_tol  # what the data calls hovering (the gusts still push it)
    assert np.linalg.norm(env.state[:3] - start) < 0.05 and np.linalg.norm(env.state[3:6]) < hover_speed
    assert np.linalg.norm(result.path - start, axis=1).max() < 0.4  # the start's velocity is braked, then held


def test_a_placed_gate_is_recorded_and_drawn_in_paths_png_where_the_episode_had_it(tmp_path):
    # randomize.gate_pose (a held-out region): each record carries its placement, and paths.png outlines that gate
    # in the outcome's colour (the scene's gate faint) rather than only the scene's gate
    from PIL import Image

    from airvla_synth.evaluation.plots import OUTCOME_COLORS, plot_paths
    from airvla_synth.randomize.plans import placed_scene

    config = load_config("ci_tiny", [f"work_dir={tmp_path}", "sim.max_episode_s=0.5",
                                     "randomize.gate_pose.region=left"])
    env = state_env(config)
    result = fly_episode(env, HoverPolicy(), 1_000_003)
    record = result.record()
    assert record["gate_pose"]["region"] == "left"
    assert placed_scene(env.scene, record["gate_pose"]).gate == env.placed_scene.gate != env.scene.gate
    plain = {k: v for k, v in record.items() if k != "gate_pose"}
    for r in (record, plain):
        r["success"] = True  # drawn green: the colour counted below

    def green_pixels(png) -> int:
        from matplotlib.colors import to_rgb

        rgb = np.asarray(Image.open(png).convert("RGB"), dtype=float)
        target = 255 * np.array(to_rgb(OUTCOME_COLORS["success"]))
        return int((np.abs(rgb - target).max(axis=2) < 40).sum())

    path = np.asarray(result.path)
    with_gate = green_pixels(plot_paths(env.scene, [record], [path], tmp_path / "placed.png"))
    without = green_pixels(plot_paths(env.scene, [plain], [path], tmp_path / "plain.png"))
    assert with_gate > without + 200, (with_gate, without)  # the moved gate's outline, in green


def test_flying_into_the_gate_frame_counts_as_a_collision(tmp_path):
    config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    env = state_env(config)
    gate = env.scene.gate
    bar = np.asarray(gate.center) + gate.lateral * (0.5 * gate.opening[0] + 0.5 * gate.frame_width)  # left bar

    class IntoTheBar:
        name, needs_images = "into the bar", False

        def reset(self, env):
            pass

        def act(self, observation, env):
            d = bar - observation[STATE][:3].astype(float)
            action = np.zeros(7, np.float32)
            action[:3] = 0.06 * d / np.linalg.norm(d)  # 0.6 m/s straight at it
            action[6] = -1.0
            return action

    records = [fly_episode(env, IntoTheBar(), k).record() for k in (1_000_000, 1_000_001)]
    for r in records:
        assert r["collision"] and r["collided_with"] == "gate" and r["reason"] == "collision:gate"
        assert not r["success"] and not r["gate_passed"] and r["min_frame_clearance"] < 0
    summary = summarize(records)
    assert summary["collision_rate"] == 1.0 and summary["success_rate"] == 0.0
    assert summary["reasons"] == {"collision:gate": 2} and summary["mean_min_frame_clearance_m"] < 0


def test_an_evaluation_episode_is_deterministic(tmp_path):
    config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    oracle = OraclePolicy(config.fps, config.mpc, config.sim, config.evaluate.oracle_horizon_s)
    first = fly_episode(state_env(config), oracle, 1_000_002)
    reused = state_env(config)
    fly_episode(reused, oracle, 1_000_005)  # another episode first: nothing may leak into the next
    again = fly_episode(reused, oracle, 1_000_002)
    assert first.info == again.info and first.steps == again.steps
    np.testing.assert_array_equal(first.path, again.path)


def test_flyable_starts_skip_only_plans_the_randomizer_rejects_before_flying(tmp_path):
    config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    spec = load_scene(config.scene)
    every = evaluation_starts(config.attempt, spec, 12, 500, flyable=False)
    assert every.attempts == list(range(500, 512)) and not every.skipped
    flyable = evaluation_starts(config.attempt, spec, 12, 500, flyable=True)
    assert len(flyable.attempts) == 12 and flyable.attempts[0] >= 500
    assert sorted(flyable.attempts + list(flyable.skipped)) == list(range(500, flyable.attempts[-1] + 1))
    for k in list(flyable.skipped)[:2] + flyable.attempts[:2]:
        attempt = fly_attempt(config.attempt, spec, k)
        assert (attempt.stage == "rollout") == (k in flyable.attempts)


def test_a_missing_checkpoint_is_a_clear_error(run_cli, tmp_path, capsys):
    rc = run_cli("evaluate", "--config", "ci_tiny", f"work_dir={tmp_path}", f"policy={tmp_path / 'nothing'}")
    assert rc == 2
    err = capsys.readouterr().err
    assert "evaluate.policy" in err and "not a LeRobot checkpoint" in err and "oracle | hover" in err


# ----------------------------------------------------------------------------- the dataset schema
def test_the_oracle_flies_in_a_matched_schema(run_cli, tmp_path, match_overrides):
    """The evaluation speaks the matched dataset's schema: with delta actions over the same quantities the
    oracle names the same setpoints as in the default layout, so it flies the same episodes; with absolute ones
    (and a 0 .. 100 gripper) it still flies the course."""
    docs = {}
    for name, overrides in (("default", []), ("delta", match_overrides("delta")),
                            ("absolute", match_overrides("absolute"))):
        docs[name] = evaluate(run_cli, tmp_path, "policy=oracle", "episodes=1", f"name={name}", *overrides)
    assert "default schema" in docs["default"]["schema"]
    for meaning in ("delta", "absolute"):
        assert f"action {meaning}" in docs[meaning]["schema"] and "schema of" in docs[meaning]["schema"]
        assert docs[meaning]["image_sizes"] == {"forward": "40x24", "downward": "32x20"}
    assert docs["delta"]["episodes"] == [{**e, "seconds": d["seconds"]} for e, d in
                                         zip(docs["default"]["episodes"], docs["delta"]["episodes"], strict=True)]
    assert docs["absolute"]["success_rate"] == docs["default"]["success_rate"] == 1.0


def test_a_video_shows_the_schemas_cameras_at_their_sizes(run_cli, room_work_dir, match_overrides):
    import av

    rc = run_cli("evaluate", "--config", "ci_tiny", f"work_dir={room_work_dir}", "policy=hover", "episodes=1",
                 "name=matched_video", "sim.max_episode_s=0.3", "evaluate.video=true", *match_overrides("absolute"),
                 "--no-progress")
    assert rc == 0
    doc = json.loads((room_work_dir / "eval" / "matched_video" / "eval.json").read_text())
    (episode,) = doc["episodes"]
    with av.open(str(room_work_dir / "eval" / "matched_video" / episode["video"])) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == episode["steps"] + 1 == 4
    assert frames[0].shape == (24, 72, 3)  # front 40 x 24 | wrist 32 x 20 (padded below)


def test_evaluate_makes_the_splat_scene_check_and_library_it_renders_with(run_cli, room_assets, tmp_path):
    """A work folder with nothing in it: evaluate runs the splat stage (here importing a PLY), the scene check
    and the gripper-library stage itself, then flies; no dataset is made."""
    from airvla_synth.splats.ply import load_ply, save_ply

    ply = tmp_path / "room.ply"
    save_ply(room_assets.gaussians, ply)
    work = tmp_path / "new"
    rc = run_cli("evaluate", "--config", "ci_tiny", f"work_dir={work}", f"splat={ply}", "policy=hover", "episodes=1",
                 "name=fresh", "sim.max_episode_s=0.3", "evaluate.video=true", "--no-progress",
                 "scene_check.views=3", "scene_check.resolution=64", "compositing.frames=5")  # a cheaper check, library
    assert rc == 0
    assert load_ply(work / "splat" / "splat.ply").means.shape == room_assets.gaussians.means.shape
    check = json.loads((work / "scene_check" / "report.json").read_text())
    assert not check["failures"], check["failures"]
    assert (work / "gripper_library" / "library.npz").is_file() and not (work / "dataset").exists()
    doc = json.loads((work / "eval" / "fresh" / "eval.json").read_text())
    assert doc["episodes_flown"] == 1 and (work / "eval" / "fresh" / doc["episodes"][0]["video"]).is_file()


# ----------------------------------------------------------------------------- statistics
def test_the_summary_counts_every_outcome_and_the_hover_given_the_gate():
    def record(outcome, gate, hover, clips=0, steps=10):
        return {"success": outcome == "success", "outcome": outcome, "gate_passed": gate, "hover_after_gate": hover,
                "collision": outcome.startswith("collision"), "reached_goal": hover, "reason": outcome,
                "min_frame_clearance": 0.1, "time": 5.0, "path_length": 3.0, "command_clips": clips, "steps": steps}

    records = ([record("success", True, True, clips=1)] * 6 + [record("no_hover_after_gate", True, False)] * 2
               + [record("collision_gate", False, False)] + [record("bypassed", False, False, clips=3)])
    out = summarize(records)
    assert out["outcomes"] == {"success": 6, "bypassed": 1, "collision_gate": 1, "collision_other": 0, "diverged": 0,
                               "timeout_before_gate": 0, "no_hover_after_gate": 2}
    assert sum(out["outcomes"].values()) == len(records)
    assert out["hover_given_gate_rate"] == 6 / 8                       # of the 8 that passed, not of the 10
    assert out["hover_given_gate_rate_ci95"] == pytest.approx(list(wilson_interval(6, 8)))
    assert out["command_clip_rate"] == pytest.approx(9 / 100)


def test_wilson_interval_matches_published_values():
    # Newcombe (1998), Table I (95 %): 81/263 -> 0.2553-0.3662; 15/148 -> 0.0624-0.1605; 0/20 -> 0-0.1611; 1/29
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    assert wilson_interval(15, 148) == pytest.approx((0.0624, 0.1605), abs=1e-4)
    assert wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=1e-4)
    assert wilson_interval(1, 29) == pytest.approx((0.0061, 0.1718), abs=1e-4)
    assert wilson_interval(20, 20) == pytest.approx((0.8389, 1.0), abs=1e-4)
    mean, lo, hi = mean_interval([1.0, 2.0, 3.0, 4.0])  # t(0.975, 3) = 3.1824, sd = 1.2910
    assert mean == 2.5 and (lo, hi) == pytest.approx((2.5 - 2.0542, 2.5 + 2.0542), abs=1e-4)


def test_paired_comparison_is_the_exact_mcnemar_test():
    # 10 discordant starts split 9 : 1 -> 2 * (C(10,0) + C(10,1)) / 2^10 = 22 / 1024 (counted by hand, not scipy)
    a = {("gate_left", k): k < 12 for k in range(20)}                # succeeds on 0..11
    b = {("gate_left", k): 2 <= k < 3 or k >= 11 for k in range(20)}  # on 2, 11..19
    out = paired_comparison(a, b)
    assert (out["n"], out["both"], out["only_a"], out["only_b"], out["neither"]) == (20, 2, 10, 8, 0)
    a9 = {k: k < 9 or k == 9 for k in range(12)}                      # 0..9
    b9 = {k: k == 9 or k == 10 for k in range(12)}                    # 9, 10
    nine_one = paired_comparison(a9, b9)
    assert (nine_one["only_a"], nine_one["only_b"]) == (9, 1)
    assert nine_one["mcnemar_p"] == pytest.approx(2 * (math.comb(10, 0) + math.comb(10, 1)) / 2 ** 10, rel=1e-9)
    assert paired_comparison(a9, a9)["mcnemar_p"] == 1.0              # no discordant pair
    assert out["mcnemar_p"] == pytest.approx(1 - math.comb(18, 9) / 2 ** 18)  # 10 : 8 of 18: 2 P(X <= 8)
    with pytest.raises(ValueError, match="share no start"):
        paired_comparison({1: True}, {2: True})


# ----------------------------------------------------------------------------- LeRobot checkpoints
@pytest.fixture(scope="module")
def act_checkpoint(ci_tiny_run, tmp_path_factory):
    """An ACT policy (random weights, no pretrained backbone) for the ci_tiny dataset's features and stats,
    saved by LeRobot as ``lerobot-train`` saves a checkpoint: ``pretrained_model/`` with config, weights and
    the pre/post-processor pipelines."""
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    meta = open_dataset(ci_tiny_run / "dataset").meta
    features = dataset_to_policy_features(meta.features)
    cfg = ACTConfig(device="cpu", pretrained_backbone_weights=None, dim_model=32, dim_feedforward=64, n_heads=2,
                    n_encoder_layers=1, n_decoder_layers=1, chunk_size=5, n_action_steps=5, use_vae=False,
                    input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
                    output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION})
    torch.manual_seed(0)
    policy = ACTPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    folder = tmp_path_factory.mktemp("act") / "checkpoints" / "000000" / "pretrained_model"
    for part in (policy, pre, post):
        part.save_pretrained(folder)
    (folder.parents[1] / "last").symlink_to("000000")  # as lerobot-train links its last checkpoint
    return folder


def test_a_lerobot_checkpoint_is_flown_with_a_video_per_episode(run_cli, ci_tiny_run, act_checkpoint, tmp_path):
    import av

    work = tmp_path / "work"
    for name in ("splat", "gripper_library"):  # what the env renders with: the run's splat and gripper
        shutil.copytree(ci_tiny_run / name, work / name)
    rc = run_cli("evaluate", "--config", "ci_tiny", f"work_dir={work}", f"policy={act_checkpoint.parents[2]}",
                 "episodes=2", "sim.max_episode_s=1", "evaluate.starts=all", "--no-progress")
    assert rc == 0
    out = work / "eval" / f"{act_checkpoint.parents[2].name}_000000"  # <train dir>_<step>
    doc = json.loads((out / "eval.json").read_text())
    assert doc["policy_kind"] == "checkpoint" and doc["episodes_flown"] == 2
    for e in doc["episodes"]:
        assert 1 <= e["steps"] <= 10 and e["reason"] and isinstance(e["success"], bool)
        with av.open(str(out / e["video"])) as container:
            frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
        assert len(frames) == e["steps"] + 1 and frames[0].shape == (64, 192, 3)
    assert (out / "paths.png").is_file()
    # the policy saw the dataset's keys, and its action is the network's output unnormalised with the dataset's
    # action statistics (ACT: mean / std), read here from the dataset's meta/stats.json
    config = load_config("ci_tiny", [f"work_dir={work}", f"evaluate.policy={act_checkpoint}"])
    env = AirvlaEnv(config, load_run_assets(config))
    policy = load_policy(config.evaluate, env.schema, config.fps, config.mpc, config.sim)
    obs, _ = env.reset(seed=1_000_000)
    policy.reset(env)
    batch = policy.batch(obs, env.task_description)
    assert set(policy.config.input_features) <= set(batch) and batch["task"] == [env.task_description]
    assert batch["observation.images.forward"].shape == (1, 3, 64, 64)
    import torch

    with torch.inference_mode():
        raw = policy.policy.select_action(policy.preprocessor(batch)).cpu().numpy().reshape(-1)  # normalised
    policy.reset(env)                                                  # the same first step of the chunk again
    action = policy.act(obs, env)
    stats = json.loads((ci_tiny_run / "dataset" / "meta" / "stats.json").read_text())["action"]
    mean, std = np.asarray(stats["mean"]), np.asarray(stats["std"])
    assert action.shape == (7,) and action.dtype == np.float32
    np.testing.assert_allclose(action, raw * std + mean, rtol=1e-5, atol=1e-6)
    moving = std > 1e-6                                                # the dimensions that vary in the data
    assert np.abs(action - raw)[moving].min() > 1e-4                   # not the normalised output passed through


def test_a_checkpoint_whose_features_do_not_fit_the_env_is_refused(act_checkpoint, tmp_path):
    config = load_config("ci_tiny", [f"work_dir={tmp_path}", f"evaluate.policy={act_checkpoint}", "resolution=48",
                                     "export.layout=openpi"])
    with pytest.raises(InputError) as caught:
        load_policy(config.evaluate, dataset_schema(config.export, config.image_size), config.fps, config.mpc,
                    config.sim)
    message = str(caught.value)
    assert "evaluate.policy" in message and "config.json" in message
    assert "observation.images.forward (3, 64, 64): not in the env" in message  # openpi names it "image"
    assert "image (3, 48, 48)" in message  # the env's keys are listed


def test_sampler_guidance_for_a_policy_without_it_is_refused(act_checkpoint, tmp_path):
    config = load_config("ci_tiny", [f"work_dir={tmp_path}", f"evaluate.policy={act_checkpoint}",
                                     "evaluate.guidance.enabled=true"])
    with pytest.raises(InputError) as caught:
        load_policy(config.evaluate, dataset_schema(config.export, config.image_size), config.fps, config.mpc,
                    config.sim)
    message = str(caught.value)
    assert "evaluate.guidance.enabled" in message and "config.json" in message and "act policy" in message
