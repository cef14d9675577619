"""``airvla-synth dagger`` on ci_tiny: a tiny airflow checkpoint (random weights, made here) flown for one round of
two short flights; the round's merged set read back with LeRobot: the training set's episodes, then one episode
per run of labelled states, each frame's action the expert's command recomputed here from that frame's state
(the plan re-planned from it, the data's expert, the command limits, the export's action), its images the
renders at that state, the dropped states counted; a rerun skips every step; bad input exits 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from airvla_synth import episode as ep
from airvla_synth import geometry as geo
from airvla_synth.cli import expand_aliases
from airvla_synth.commands.dagger import OVERRIDE_ALIASES
from airvla_synth.compositing.library import load_library
from airvla_synth.config import load_config
from airvla_synth.dagger.expert import expert_label, replanned
from airvla_synth.dynamics.executor import CommandLimits, RampFitExpert, steady_step_ratio
from airvla_synth.dynamics.reference import plan_reference
from airvla_synth.dynamics.state import ATTITUDE, POSITION
from airvla_synth.export.lerobot import open_dataset, read_synthesis_table
from airvla_synth.export.schema import dataset_schema
from airvla_synth.randomize.attempt import check_plan, draw_attempt, fly_attempt
from airvla_synth.randomize.plans import placed_scene
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.ply import load_ply

OVERRIDES = ("rounds=1", "episodes=2", "dagger.first_attempt=2000001", "sim.max_episode_s=2", "evaluate.starts=all",
             "evaluate.execution=async", "--no-progress")
"""Two 2 s flights (20 frames each); attempt 2000002 starts where no plan is feasible (its course re-planned from
the start touches the wall), so some visited states are dropped. One chunk at a time (``async``): the random-weight
policy's chunks, ensembled (the default), nearly cancel, and the drone would barely move between the frames whose
renders a test tells apart."""


@pytest.fixture(scope="module")
def airflow_checkpoint(ci_tiny_run, tmp_path_factory):
    """A tiny airflow policy (random weights; cameras and state in, action chunks out) for the ci_tiny dataset's
    features and stats, saved as lerobot-train saves a checkpoint (``pretrained_model/``: config, weights,
    processors)."""
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from airvla_synth.evaluation.lerobot_policy import register_plugins

    register_plugins()
    from lerobot_policy_airflow.configuration_airflow import AirflowConfig
    from lerobot_policy_airflow.modeling_airflow import AirflowPolicy

    meta = open_dataset(ci_tiny_run / "dataset").meta
    features = dataset_to_policy_features(meta.features)
    cfg = AirflowConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1, dim_feedforward=64, chunk_size=10,
                        n_action_steps=10, encoder_channels=(8, 16), num_steps=4,
                        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
                        output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION})
    torch.manual_seed(0)
    policy = AirflowPolicy(cfg, dataset_stats=meta.stats)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    folder = tmp_path_factory.mktemp("dagger_airflow") / "pretrained_model"
    for part in (policy, pre, post):
        part.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def dagger_run(run_cli, ci_tiny_run, airflow_checkpoint, tmp_path_factory):
    """One DAgger round of two flights in a work folder with the ci_tiny run's splat and gripper library."""
    work = tmp_path_factory.mktemp("dagger_work")
    for name in ("splat", "gripper_library"):
        shutil.copytree(ci_tiny_run / name, work / name)
    args = ("dagger", "--config", "ci_tiny", f"work_dir={work}", f"policy={airflow_checkpoint}",
            f"dagger.dataset={ci_tiny_run / 'dataset'}", *OVERRIDES)
    assert run_cli(*args) == 0
    config = load_config("ci_tiny", expand_aliases([f"work_dir={work}", *OVERRIDES[:-1]], OVERRIDE_ALIASES))
    return work / "dagger" / "round_1", config, args


def _visited(round_dir, attempt):
    with np.load(round_dir / "flights" / f"attempt_{attempt:07d}.npz") as z:
        return {k: z[k] for k in z.files}


def _new_episodes(round_dir):
    """(episode index in the merged set, flight attempt, first visited frame, frames) of the new episodes."""
    table = read_synthesis_table(round_dir / "dataset")
    rows = table[table["kind"] == "dagger"]
    out = []
    for _, r in rows.iterrows():
        m = json.loads(r["metrics"]) if isinstance(r["metrics"], str) else r["metrics"]  # the table keeps JSON text
        out.append((int(r["episode_index"]), int(m["flight_attempt"]), int(m["first_frame"]), int(m["frames"])))
    return out


def _expert_setpoint(config, spec, plan, x, gate_passed):
    """The expert's command at state ``x`` recomputed from the pieces: the plan's course from x (the gate entry
    while still before it, the exit and after-gate point, the goal; the goal alone once the gate is passed), its
    reference from x, the data's ramp-fit expert over the MPC horizon at time 0, the command limits."""
    names = list(plan.waypoint_names)
    if gate_passed:
        keep = [len(names) - 1]
    else:
        entry = names.index("gate_entry")
        before = (x[:3] - plan.waypoints[entry]) @ plan.crossing_direction < 0
        keep = [i for i, n in enumerate(names) if n in (("gate_entry",) if before else ()) + ("gate_exit",
                                                                                                "after_gate", "goal")]
    yaw = float(geo.yaw_from_quat(x[ATTITUDE]))
    dyn = config.dynamics
    reference = plan_reference(np.vstack([x[:3], plan.waypoints[keep]]), np.r_[yaw, plan.yaws[keep]], dyn, x0=x)
    horizon = dyn.mpc.horizon * dyn.mpc.dt
    position, yaw_cmd = RampFitExpert(reference, config.fps, dyn.mpc, config.sim.setpoint_coast_s, horizon)(x[:3], yaw)
    ratio = steady_step_ratio(1.0 / config.fps, config.sim.setpoint_coast_s, dyn.mpc.dt, dyn.mpc.horizon)
    position, yaw_cmd, _ = CommandLimits.from_dynamics(dyn).filter(x, position, yaw_cmd, 1.0 / config.fps, ratio)
    return np.array([*position, geo.wrap_angle(yaw_cmd)]), reference


def test_the_merged_set_reads_back_with_the_training_set_then_the_labelled_runs(dagger_run, ci_tiny_run):
    round_dir, config, _ = dagger_run
    doc = json.loads((round_dir / "dagger.json").read_text())
    base = open_dataset(ci_tiny_run / "dataset")
    ds = open_dataset(round_dir / "dataset")
    new = _new_episodes(round_dir)
    assert doc["episodes_flown"] == 2 and len(doc["attempts"]) == 2 and min(doc["attempts"]) >= 2_000_000
    assert doc["previous_episodes"] == base.meta.total_episodes
    assert ds.meta.total_episodes == base.meta.total_episodes + len(new) == doc["dataset_episodes"]
    assert len(new) == doc["new_episodes"] >= 1
    assert [e for e, *_ in new] == list(range(base.meta.total_episodes, ds.meta.total_episodes))
    # the training set's episodes come first, unchanged
    hf, hb = ds.hf_dataset.with_format("numpy"), base.hf_dataset.with_format("numpy")
    n = len(hb)
    np.testing.assert_array_equal(np.stack(hf["action"][:n]), np.stack(hb["action"]))
    # every visited state is labelled or dropped; the new frames are the labelled ones
    flights = [json.loads((round_dir / "flights" / f"attempt_{a:07d}.json").read_text()) for a in doc["attempts"]]
    assert doc["visited"] == sum(f["steps"] for f in flights) == doc["labelled"] + doc["dropped"]
    assert doc["labelled"] == sum(frames for *_, frames in new) == len(ds) - n
    assert sum(doc["dropped_reasons"].values()) == doc["dropped"] >= 1
    assert doc["success_rate"] == sum(f["success"] for f in flights) / 2


def test_each_frames_action_is_the_experts_command_at_its_state(dagger_run):
    round_dir, config, _ = dagger_run
    spec = load_scene(config.scene_dir)
    layout = dataset_schema(config.export, config.image_size)
    ds = open_dataset(round_dir / "dataset")
    hf = ds.hf_dataset.with_format("numpy")
    episodes = np.asarray(hf["episode_index"])
    checked = 0
    for episode, attempt, first, frames in _new_episodes(round_dir):
        visited = _visited(round_dir, attempt)
        plan = draw_attempt(config.attempt, spec, attempt)[0]
        rows = np.flatnonzero(episodes == episode)
        assert len(rows) == frames
        actions, states = np.stack(hf["action"][rows]), np.stack(hf["observation.state"][rows])
        for j in range(frames):
            x = visited["x"][first + j]
            setpoint, _ = _expert_setpoint(config, spec, plan, x, bool(visited["gate_passed"][first + j]))
            state, action = layout.state_and_action(x[None, POSITION], x[None, ATTITUDE], visited["aperture"][None, 0],
                                                    visited["command"][None, 0], setpoint=setpoint[None],
                                                    hold_last=False)
            np.testing.assert_array_equal(states[j], state[0])
            np.testing.assert_allclose(actions[j], action[0], rtol=0, atol=1e-6, err_msg=f"{episode}/{j}")
            checked += 1
    assert checked >= 3


def test_dropped_states_are_those_without_a_feasible_plan(dagger_run):
    round_dir, config, _ = dagger_run
    spec = load_scene(config.scene_dir)
    doc = json.loads((round_dir / "dagger.json").read_text())
    labelled_at = {(a, first + j) for _, a, first, frames in _new_episodes(round_dir) for j in range(frames)}
    dropped = 0
    for attempt in doc["attempts"]:
        visited = _visited(round_dir, attempt)
        plan = draw_attempt(config.attempt, spec, attempt)[0]
        placed = placed_scene(spec, plan.gate_pose)
        for i, x in enumerate(visited["x"]):
            if visited["gate_passed"][i]:
                continue
            # before the gate: the randomizer's own plan checks judge the course re-planned from the state
            verdict, _, _ = check_plan(config.attempt, placed, replanned(plan, x, False))
            assert verdict.accepted == ((attempt, i) in labelled_at), (attempt, i, verdict.reason)
        dropped += len(visited["x"]) - sum(1 for a, _ in labelled_at if a == attempt)
    assert dropped == doc["dropped"]


MOVED_LSB = 16.0
"""A pixel counts as moved between the three instants when their renders differ by more than this, grey levels."""


def test_each_frames_images_are_the_renders_at_its_state(dagger_run):
    """The longest new episode re-rendered at its visited states: per camera, at the keyframe where that camera's
    renders move most, the dataset's frame is nearer its own instant's render than its neighbours' (keyframes
    only: with ``export.gop`` 2 a predicted frame copies a barely moving region from the keyframe before it, as
    `tests/stages/test_match_pipeline.py` measured), over the pixels where the three instants' renders differ (the
    external view is a still room but for the small drone: over the whole image the codec's error hides it)."""
    round_dir, config, _ = dagger_run
    work = round_dir.parents[1]
    spec = load_scene(config.scene_dir)
    splat, library = load_ply(work / "splat" / "splat.ply"), load_library(work / "gripper_library")
    ds = open_dataset(round_dir / "dataset")
    longest = max(_new_episodes(round_dir), key=lambda e: e[3])
    episode, attempt, first, frames = longest
    assert frames >= 3, longest
    visited = _visited(round_dir, attempt)
    start = int(np.flatnonzero(np.asarray(ds.hf_dataset.with_format("numpy")["episode_index"]) == episode)[0])
    x = visited["x"][first:first + frames]
    states = ep.FrameStates(np.arange(frames) / config.fps, x[:, :3], x[:, 6:],
                            visited["aperture"][first:first + frames], visited["command"][first:first + frames])
    cams = ("external", "forward", "downward")
    views = ep.render_views(config.render, config.compositing, spec, splat, states, library,
                            {cam: config.image_size for cam in cams})
    gop = config.export.gop
    for cam in cams:
        renders = views.images[cam].astype(float)
        motion = {k: min(np.mean((renders[k] - renders[j]) ** 2) for j in (k - 1, k + 1))
                  for k in range(1, frames - 1) if k % gop == 0}
        assert motion, (frames, gop)
        k = max(motion, key=motion.get)
        # where the three instants' renders differ (the whole view of a body camera; the drone in the external one)
        moved = np.abs(renders[k + 1] - renders[k - 1]).max(axis=-1) + np.abs(renders[k] - renders[k - 1]).max(axis=-1)
        where = moved > MOVED_LSB
        got = np.transpose(ds[start + k][f"observation.images.{cam}"].numpy(), (1, 2, 0)) * 255.0
        mse = [float(np.mean((renders[j] - got)[where] ** 2)) for j in (k - 1, k, k + 1)]
        assert where.sum() >= 4 and mse[1] < min(mse[0], mse[2]), (k, cam, int(where.sum()), mse)


def test_a_rerun_skips_every_step(dagger_run, run_cli):
    round_dir, _, args = dagger_run
    stamps = {p: p.stat().st_mtime_ns for p in round_dir.glob("*/stage.json")}
    assert {p.parent.name for p in stamps} == {"flights", "labels", "shards", "dataset"}
    assert run_cli(*args) == 0
    assert {p: p.stat().st_mtime_ns for p in round_dir.glob("*/stage.json")} == stamps


def test_the_expert_at_a_replan_attempts_start_commands_the_datas_first_frame():
    config = load_config("ci_tiny", ["randomize.rollout=replan", "randomize.recovery_prob=0"])
    spec = load_scene(config.scene_dir)
    attempt = next(a for a in (fly_attempt(config.attempt, spec, k) for k in range(10)) if a.rollout is not None)
    plan = attempt.plan
    label = expert_label(config.attempt, placed_scene(spec, plan.gate_pose), plan, plan.x0, False)
    np.testing.assert_array_equal(label.setpoint, attempt.rollout.setpoint[0])


def test_bad_input_exits_2_naming_the_key(run_cli, dagger_run, ci_tiny_run, teleop_dataset, tmp_path, capsys):
    round_dir, _, args = dagger_run
    work = round_dir.parents[1]
    base = ("dagger", "--config", "ci_tiny", f"work_dir={work}", *OVERRIDES)
    assert run_cli(*base, f"dagger.dataset={ci_tiny_run / 'dataset'}") == 2
    assert "dagger.policy" in capsys.readouterr().err
    assert run_cli(*base, f"policy={tmp_path}", f"dagger.dataset={ci_tiny_run / 'dataset'}") == 2
    assert "not a LeRobot checkpoint" in capsys.readouterr().err
    policy = next(a for a in args if a.startswith("policy="))
    other = teleop_dataset(tmp_path / "teleop", "absolute")
    assert run_cli(*base, policy, f"dagger.dataset={other}") == 2
    err = capsys.readouterr().err
    assert "dagger.dataset" in err and "info.json" in err and "schema differs" in err


def test_the_next_rounds_training_takes_the_checkpoints_own_arguments(tmp_path):
    from airvla_synth.stages.dagger import lerobot_train_command

    folder = tmp_path / "pretrained_model"
    folder.mkdir()
    (folder / "train_config.json").write_text(json.dumps({"steps": 1500, "policy": {"type": "airflow"}}))
    command = lerobot_train_command(folder, tmp_path / "set", tmp_path / "out", None, "dagger_round_1")
    assert command[0].endswith("lerobot-train") and f"--config_path={folder / 'train_config.json'}" in command
    assert {f"--dataset.root={tmp_path / 'set'}", f"--output_dir={tmp_path / 'out'}", "--steps=1500",
            "--save_freq=1500", "--resume=false"} <= set(command)
    assert not any(a.startswith("--policy.type") for a in command)  # the type and its arguments: the file's
    assert "--steps=7" in lerobot_train_command(folder, tmp_path / "set", tmp_path / "out", 7, "j")


@pytest.mark.slow
def test_two_rounds_train_the_second_rounds_policy_with_lerobot_train(run_cli, ci_tiny_run, tmp_path):
    """Round 1 flies a tiny airflow policy lerobot-train made; its merged set trains round 2's policy (2 steps,
    the checkpoint's own arguments), which round 2 flies; round 2's set is round 1's plus its new episodes."""
    import os
    import subprocess
    import sys

    train = tmp_path / "train"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "2"}
    subprocess.run([
        str(Path(sys.executable).with_name("lerobot-train")),
        "--dataset.repo_id=airvla_synth/synthetic", f"--dataset.root={ci_tiny_run / 'dataset'}",
        "--dataset.video_backend=pyav", "--policy.type=airflow", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--policy.dim_model=32", "--policy.n_heads=2", "--policy.n_layers=1", "--policy.dim_feedforward=64",
        "--policy.encoder_channels=[8,16]", "--policy.chunk_size=10", "--policy.n_action_steps=10",
        "--policy.num_steps=4", f"--output_dir={train}", "--steps=3", "--batch_size=4", "--num_workers=0",
        "--save_freq=3", "--log_freq=1", "--wandb.enable=false"], check=True, env=env, timeout=600,
        capture_output=True)
    work = tmp_path / "work"
    for name in ("splat", "gripper_library"):
        shutil.copytree(ci_tiny_run / name, work / name)
    assert run_cli("dagger", "--config", "ci_tiny", f"work_dir={work}", f"policy={train}",
                   f"dagger.dataset={ci_tiny_run / 'dataset'}", "rounds=2", "episodes=1", "dagger.steps=2",
                   "sim.max_episode_s=1", "evaluate.starts=all", "--no-progress") == 0
    first, second = (json.loads((work / "dagger" / f"round_{k}" / "dagger.json").read_text()) for k in (1, 2))
    trained = work / "dagger" / "round_1" / "train" / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((trained / "config.json").read_text())
    original = json.loads((train / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["type"] == "airflow" and config["dim_model"] == original["dim_model"] == 32
    assert json.loads((trained / "train_config.json").read_text())["steps"] == 2
    assert first["trained"] == str(work / "dagger" / "round_1" / "train") == second["policy"]
    assert second["previous_episodes"] == first["dataset_episodes"]
    assert second["dataset_episodes"] == first["dataset_episodes"] + second["new_episodes"]
