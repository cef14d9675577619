"""The LeRobot policy plugin ``lerobot_policy_airflow`` (installed by ``make install``): LeRobot discovers it as
``--policy.type=airflow``, ``lerobot-train`` trains a tiny one for a few steps on the ci_tiny dataset, and the
checkpoint loads with ``from_pretrained`` (through the evaluator's own loader) and predicts action chunks of the
configured shape, with RTC."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from airvla_synth.export.lerobot import open_dataset

CHUNK = 10


def _script(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def test_lerobot_discovers_the_policy():
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # what lerobot-train and lerobot-eval do before parsing --policy.type
    assert "airflow" in PreTrainedConfig.get_known_choices()
    cls = get_policy_class("airflow")
    assert cls.__name__ == "AirflowPolicy" and cls.__module__ == "lerobot_policy_airflow.modeling_airflow"


@pytest.fixture(scope="module")
def trained(ci_tiny_run, tmp_path_factory) -> Path:
    """A tiny airflow policy trained 3 steps by ``lerobot-train`` on the ci_tiny run's dataset."""
    out = tmp_path_factory.mktemp("airflow") / "train"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "2"}
    subprocess.run([
        _script("lerobot-train"), "--dataset.repo_id=airvla_synth/synthetic",
        f"--dataset.root={ci_tiny_run / 'dataset'}", "--dataset.video_backend=pyav", "--policy.type=airflow",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.dim_model=32", "--policy.n_heads=2",
        "--policy.n_layers=1", "--policy.dim_feedforward=64", "--policy.encoder_channels=[8,16]",
        f"--policy.chunk_size={CHUNK}", f"--policy.n_action_steps={CHUNK}", "--policy.num_steps=4",
        f"--output_dir={out}", "--steps=3", "--batch_size=4", "--num_workers=0", "--save_freq=3", "--log_freq=1",
        "--wandb.enable=false",
    ], check=True, env=env, timeout=600, capture_output=True)
    return out


def test_lerobot_train_writes_an_airflow_checkpoint_with_the_datasets_statistics(trained, ci_tiny_run):
    import torch
    from lerobot.policies.factory import get_policy_class

    folder = trained / "checkpoints" / "last" / "pretrained_model"
    doc = json.loads((folder / "config.json").read_text())
    assert doc["type"] == "airflow" and doc["chunk_size"] == CHUNK and doc["guidance"]["enabled"] is False
    assert (folder / "policy_preprocessor.json").is_file() and (folder / "policy_postprocessor.json").is_file()
    policy = get_policy_class("airflow").from_pretrained(folder, local_files_only=True)
    stats = json.loads((ci_tiny_run / "dataset" / "meta" / "stats.json").read_text())
    # the guidance reads physical units with the dataset's statistics, saved with the weights
    assert torch.allclose(policy.action_mean, torch.tensor(stats["action"]["mean"], dtype=torch.float32))
    assert torch.allclose(policy.state_std, torch.tensor(stats["observation.state"]["std"], dtype=torch.float32))


def test_the_checkpoint_predicts_chunks_with_rtc(trained, ci_tiny_run):
    import torch
    from lerobot.policies.rtc.configuration_rtc import RTCConfig

    from airvla_synth.config import load_config
    from airvla_synth.evaluation.lerobot_policy import LeRobotPolicy, checkpoint_folder
    from airvla_synth.export import schema

    config = load_config("ci_tiny", [f"work_dir={ci_tiny_run}"])
    loaded = LeRobotPolicy(checkpoint_folder(trained), schema.dataset_schema(config.export, config.image_size))
    policy = loaded.policy
    assert type(policy).__name__ == "AirflowPolicy" and policy.supports_rtc()
    frame = open_dataset(ci_tiny_run / "dataset")[5]
    observation = {k: v for k, v in frame.items() if k.startswith("observation.")}
    batch = loaded.preprocessor(observation | {"task": [frame["task"]]})
    torch.manual_seed(0)
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (1, CHUNK, 7) and torch.isfinite(chunk).all()
    actions = loaded.postprocessor(chunk)
    assert actions.shape == (1, CHUNK, 7)
    # select_action: the chunk's actions one at a time
    policy.reset()
    torch.manual_seed(0)
    first = policy.select_action(batch)
    assert first.shape == (1, 7) and torch.allclose(first, chunk[:, 0]) and len(policy._queue) == CHUNK - 1
    # RTC as LeRobot's ActionQueue drives it: the previous chunk's left-over [T_prev, Da], the delay frozen
    policy.config.rtc_config = RTCConfig(enabled=True, execution_horizon=6)
    policy.init_rtc_processor()
    left_over = chunk[0, 3:]
    inpainted = policy.predict_action_chunk(batch, inference_delay=2, prev_chunk_left_over=left_over)
    fresh = policy.predict_action_chunk(batch)
    assert inpainted.shape == (1, CHUNK, 7)
    gap_rtc = float((inpainted[0, :2] - left_over[:2]).abs().max())
    gap_fresh = float((fresh[0, :2] - left_over[:2]).abs().max())
    assert gap_rtc < 0.5 * gap_fresh  # the frozen prefix follows the previous chunk


def test_evaluate_guidance_sets_the_checkpoints_guidance_and_keeps_the_rest(trained, ci_tiny_run):
    from airvla_synth.config import load_config
    from airvla_synth.evaluation.load import load_policy
    from airvla_synth.export import schema

    config = load_config("ci_tiny", [f"work_dir={ci_tiny_run}", f"evaluate.policy={trained}",
                                     "evaluate.guidance.enabled=true", "evaluate.guidance.scale=7",
                                     "evaluate.guidance.intent=aperture"])
    loaded = load_policy(config.evaluate, schema.dataset_schema(config.export, config.image_size), config.fps,
                         config.mpc, config.sim)
    guidance = loaded.policy.config.guidance
    assert guidance.enabled and guidance.scale == 7.0 and guidance.intent == "aperture"
    assert guidance.lambda_z == 0.5 and guidance.dz == 0.15 and guidance.k == 4  # the checkpoint's (the paper's)


def test_airvla_synth_evaluate_flies_the_checkpoint_with_a_payload_and_guidance(trained, ci_tiny_run, tmp_path):
    """A fresh process (nothing imported the plugin before): evaluate registers LeRobot's plugins itself."""
    import shutil

    work = tmp_path / "work"
    for name in ("splat", "gripper_library", "procedural", "scene_check"):
        if (ci_tiny_run / name).is_dir():
            shutil.copytree(ci_tiny_run / name, work / name)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "2"}
    subprocess.run([sys.executable, "-m", "airvla_synth.cli", "evaluate", "--config", "ci_tiny", f"work_dir={work}",
                    f"policy={trained}", "episodes=1", "name=airflow", "sim.max_episode_s=1", "evaluate.video=false",
                    "sim.payload_kg=0.1", "sim.close_gripper_at=0", "evaluate.guidance.enabled=true",
                    "evaluate.guidance.intent=aperture", "evaluate.execution=rtc", "evaluate.latency_s=0.1",
                    "evaluate.execution_horizon=5", "--no-progress"], check=True, env=env, timeout=600)
    doc = json.loads((work / "eval" / "airflow" / "eval.json").read_text())
    assert doc["policy_kind"] == "checkpoint" and doc["episodes_flown"] == 1 and len(doc["episodes"]) == 1
    assert (doc["execution"], doc["latency_frames"], doc["execution_horizon"]) == ("rtc", 1, 5)


def test_an_execution_horizon_remakes_the_checkpoints_rtc_processor(trained, ci_tiny_run):
    from airvla_synth.config import load_config
    from airvla_synth.evaluation.load import load_policy
    from airvla_synth.evaluation.runtime import Runtime, executor_for
    from airvla_synth.export import schema

    config = load_config("ci_tiny", [f"work_dir={ci_tiny_run}", f"evaluate.policy={trained}"])
    loaded = load_policy(config.evaluate, schema.dataset_schema(config.export, config.image_size), config.fps,
                         config.mpc, config.sim)
    own = loaded.rtc_execution_horizon
    executor = executor_for(Runtime("rtc", 0.1, config.fps, 3), loaded)
    assert own != 3 and executor.horizon == 3 and loaded.rtc_execution_horizon == 3
    assert loaded.policy.rtc_processor.rtc_config.execution_horizon == 3
    assert executor.queue.cfg.execution_horizon == 3


@pytest.mark.slow
def test_lerobot_eval_flies_the_checkpoint_in_the_env_plugin(trained, ci_tiny_run, tmp_path):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "2"}
    out = tmp_path / "eval"
    subprocess.run([_script("lerobot-eval"), f"--policy.path={trained / 'checkpoints' / 'last' / 'pretrained_model'}",
                    "--policy.device=cpu", "--env.type=airvla", "--env.scene=ci_tiny", f"--env.work_dir={ci_tiny_run}",
                    '--env.overrides=["sim.max_episode_s=2"]', "--eval.n_episodes=1", "--eval.batch_size=1",
                    "--eval.use_async_envs=false", f"--output_dir={out}"], check=True, env=env, timeout=900)
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1 and len(info["per_task"][0]["metrics"]["successes"]) == 1
