"""The LeRobot env plugin ``lerobot_env_airvla`` (installed by ``make install``): LeRobot discovers it
the way ``lerobot-eval`` does, its features are the exported dataset's (the default layout, a "WxH" resolution,
a camera left out, a matched dataset's schema: in the procedural room, no run needed), ``scene`` defaults to the
config's, a wrong option or key is named, its vector env reports success through LeRobot's ``final_info``, and
(slow) ``lerobot-train`` with ``--env.type=airvla`` evaluates while training, and ``lerobot-eval`` and
``airvla-synth evaluate`` evaluate the checkpoint it wrote."""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from airvla_synth.export.lerobot import open_dataset, read_synthesis_table


@pytest.fixture(scope="module")
def run_dir(ci_tiny_run):
    return ci_tiny_run


@pytest.fixture(scope="module")
def env_config(run_dir):
    from lerobot.envs.factory import make_env_config
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # what lerobot-eval and lerobot-train do before parsing --env.type
    return make_env_config("airvla", scene="ci_tiny", work_dir=str(run_dir))


def test_lerobot_discovers_the_plugin(env_config):
    from lerobot.envs.configs import EnvConfig

    dist = importlib.metadata.distribution("lerobot_env_airvla")
    assert dist.metadata["Name"] == "lerobot_env_airvla"  # underscores: LeRobot imports the Name as the module
    assert "airvla" in EnvConfig.get_known_choices()
    assert type(env_config).__module__ == "lerobot_env_airvla" and env_config.type == "airvla"


def test_env_features_are_the_datasets(env_config, run_dir):
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.utils.feature_utils import dataset_to_policy_features

    meta = open_dataset(run_dir / "dataset").meta
    assert env_config.fps == meta.fps
    from_env = env_to_policy_features(env_config)
    from_dataset = dataset_to_policy_features(meta.features)
    assert from_env == from_dataset  # keys, types and (channel-first) shapes


def test_vector_env_reports_success_in_final_info(env_config, run_dir):
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION, env_to_policy_features, preprocess_observation

    from airvla_synth import geometry as geo

    table = read_synthesis_table(run_dir / "dataset")
    attempt = int(table["attempt_index"].iloc[0])  # an attempt the randomizer flew and accepted
    envs = env_config.create_envs(n_envs=1)
    vec = envs["airvla"][0]
    try:
        obs, _ = vec.reset(options={NEW_ROLLOUT_OPTION: True, "attempt": attempt})  # that attempt, not a start index
        batch = preprocess_observation(obs)
        expected = env_to_policy_features(env_config)
        for key, feature in expected.items():
            if key != "action":
                assert batch[key].shape == (1, *feature.shape) and str(batch[key].dtype) == "torch.float32", key
        env = vec.envs[0].unwrapped
        assert list(vec.call("task_description")) == [env.plan.task] and vec.call("_max_episode_steps")[0] == 300
        ref, cfg = env.planned_reference(), env.config
        last = len(ref.t) - 1
        for k in range(300):
            i0, i1 = (min(int(round(f * cfg.control_hz / cfg.fps)), last) for f in (k, k + 1))
            state = obs["agent_pos"][0].astype(float)
            action = np.zeros((1, 7), np.float32)
            action[0, :3] = ref.x[i1, :3] - ref.x[i0, :3] + 0.5 * (ref.x[i0, :3] - state[:3])
            yaw0, yaw1 = (float(geo.yaw_from_quat(ref.x[i, 6:10])) for i in (i0, i1))
            action[0, 3] = geo.wrap_angle(yaw1 - yaw0 + 0.5 * geo.wrap_angle(yaw0 - state[3]))
            action[0, 6] = -1.0
            obs, reward, terminated, truncated, info = vec.step(action)
            if terminated[0] or truncated[0]:
                break
        assert terminated[0] and reward[0] == 1.0
        final = info["final_info"]
        assert bool(final["is_success"][0]) and bool(final["gate_passed"][0]) and final["reason"][0] == "success"
        frame = vec.envs[0].render()
        assert frame.dtype == np.uint8 and frame.shape == (64, 192, 3)
    finally:
        vec.close()


# ----------------------------------------------------------------------------- the schema, without a run
@pytest.fixture(scope="module")
def plugin():
    from lerobot.envs.factory import make_env_config
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    return make_env_config


def _policy_features(features: dict) -> dict:
    """LeRobot's policy features of dataset ``features``: key -> (type, channel-first shape)."""
    from lerobot.utils.feature_utils import dataset_to_policy_features

    return _typed_shapes(dataset_to_policy_features(features))


def _typed_shapes(features: dict) -> dict:
    return {k: (f.type, tuple(f.shape)) for k, f in features.items()}


def _fly_a_few_frames(env_config) -> tuple[dict, np.ndarray]:
    """Reset the config's vector env (one env), step twice with zero actions; the first observation batch and a
    rendered frame."""
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION, preprocess_observation

    vec = env_config.create_envs(n_envs=1)["airvla"][0]
    try:
        obs, _ = vec.reset(seed=[3], options={NEW_ROLLOUT_OPTION: True})
        batch = preprocess_observation(obs)
        action = np.zeros((1, env_config.features["action"].shape[0]), np.float32)
        for _ in range(2):
            vec.step(action)
        return batch, vec.envs[0].render()
    finally:
        vec.close()


def test_features_follow_the_schema_for_a_non_square_resolution(plugin, room_work_dir):
    from lerobot.envs.utils import env_to_policy_features

    from airvla_synth.config import load_config
    from airvla_synth.export.schema import features

    cfg = plugin("airvla", scene="ci_tiny", work_dir=str(room_work_dir), resolution="40x24",
                 overrides=["export.cameras.external=null", "sim.max_episode_s=1"])
    config = load_config("ci_tiny", ["resolution=40x24", "export.cameras.external=null"])
    assert _typed_shapes(env_to_policy_features(cfg)) == _policy_features(features(config.export, config.resolution))
    assert cfg.features["pixels/forward"].shape == (24, 40, 3) and "pixels/external" not in cfg.features
    batch, frame = _fly_a_few_frames(cfg)
    assert tuple(batch["observation.images.forward"].shape) == (1, 3, 24, 40)
    assert "observation.images.external" not in batch and tuple(batch["observation.state"].shape) == (1, 7)
    assert frame.shape == (24, 80, 3)  # forward | downward
    # the command line's form: draccus parses --env.resolution=40x24 into the "WxH" string
    import draccus

    parsed = draccus.parse(type(cfg), args=["--scene=ci_tiny", "--resolution=40x24"])
    assert parsed.resolution == "40x24" and parsed.features["pixels/downward"].shape == (24, 40, 3)
    assert draccus.parse(type(cfg), args=["--scene=ci_tiny", "--resolution=48"]).features[
        "pixels/external"].shape == (48, 48, 3)


def test_features_follow_a_matched_dataset(plugin, room_work_dir, matched_datasets, match_overrides):
    from lerobot.envs.utils import env_to_policy_features

    from airvla_synth.export.dataset_info import DatasetInfo

    cfg = plugin("airvla", scene="ci_tiny", work_dir=str(room_work_dir),
                 overrides=[*match_overrides("absolute"), "sim.max_episode_s=1"])
    info = DatasetInfo.read(matched_datasets["absolute"])
    # keys, types and channel-first shapes
    assert _typed_shapes(env_to_policy_features(cfg)) == _policy_features(info.features)
    assert cfg.features_map == {"action": "action", "agent_pos": "observation.state",
                                "pixels/forward": "observation.images.cam_front",
                                "pixels/downward": "observation.images.cam_wrist"}
    batch, frame = _fly_a_few_frames(cfg)
    preprocessor, _ = cfg.get_env_processors()
    renamed = preprocessor(batch)  # LeRobot's default keys -> the dataset's
    assert tuple(renamed["observation.images.cam_front"].shape) == (1, 3, 24, 40)
    assert tuple(renamed["observation.images.cam_wrist"].shape) == (1, 3, 20, 32)
    assert frame.shape == (24, 72, 3)  # front 40 x 24 | wrist 32 x 20 padded to 24 high


def test_scene_defaults_to_the_configured_one(plugin, room_work_dir, tmp_path):
    config = tmp_path / "mine.yaml"
    config.write_text(f"scene: ci_tiny\nresolution: 48x32\nwork_dir: {room_work_dir}\n")
    cfg = plugin("airvla", config=str(config))
    assert cfg.scene is None and cfg.features["pixels/external"].shape == (32, 48, 3)
    vec = cfg.create_envs(n_envs=1)["airvla"][0]
    try:
        assert vec.envs[0].unwrapped.scene.name == "ci_tiny"
    finally:
        vec.close()


def test_an_empty_work_folder_gets_the_library_it_renders_with(plugin, room_work_dir, tmp_path):
    """``--env.work_dir`` holding a splat but no gripper library: create_envs makes the library (the gripper-library
    stage) once, before the envs, and the env renders the composited downward view with it."""
    work = tmp_path / "work"
    (work / "splat").mkdir(parents=True)
    shutil.copy(room_work_dir / "splat" / "splat.ply", work / "splat" / "splat.ply")
    cfg = plugin("airvla", scene="ci_tiny", work_dir=str(work), resolution=32, overrides=["compositing.frames=5"])
    batch, frame = _fly_a_few_frames(cfg)
    assert (work / "gripper_library" / "library.npz").is_file() and (work / "gripper_library" / "stage.json").is_file()
    assert frame.shape[0] == 32 and frame.std() > 0.02 and not (work / "dataset").exists()


def test_a_wrong_option_or_key_is_named(plugin, tmp_path):
    cases = [("overrides", {"scene": "ci_tiny", "overrides": ["sim.max_episod_s=3"]}, "sim.max_episod_s: unknown key"),
             ("overrides", {"scene": "ci_tiny", "overrides": ["sim.max_episode_s"]}, "expected key=value"),
             ("overrides", {"scene": "ci_tiny", "overrides": [f"export.match={tmp_path}"]},
              "export.match: not a LeRobot dataset"),
             ("scene", {"scene": "nowhere"}, "unknown scene 'nowhere'"),
             ("resolution", {"scene": "ci_tiny", "resolution": "40x8"}, "height must be >= 16"),
             ("action_meaning", {"scene": "ci_tiny", "action_meaning": "relative"}, "export.action: must be one of"),
             ("config", {"config": str(tmp_path / "none.yaml")}, "none.yaml: config file not found")]
    for option, kwargs, words in cases:
        with pytest.raises(ValueError, match=f"^--env.type=airvla: --env.{option}: ") as exc:
            plugin("airvla", **kwargs)
        assert words in str(exc.value), (option, str(exc.value))


def _script(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


@pytest.mark.slow
def test_lerobot_train_evaluates_in_the_env_and_lerobot_eval_runs_its_checkpoint(run_dir, tmp_path):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "2"}
    env_args = ["--env.type=airvla", "--env.scene=ci_tiny", f"--env.work_dir={run_dir}",
                '--env.overrides=["sim.max_episode_s=2"]']
    eval_args = ["--eval.batch_size=1", "--eval.use_async_envs=false"]
    train = tmp_path / "train"
    subprocess.run([
        _script("lerobot-train"), "--dataset.repo_id=airvla_synth/synthetic", f"--dataset.root={run_dir / 'dataset'}",
        "--dataset.video_backend=pyav", "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null", "--policy.dim_model=64", "--policy.dim_feedforward=128",
        "--policy.n_heads=2", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.chunk_size=10",
        "--policy.n_action_steps=10", "--policy.use_vae=false", f"--output_dir={train}", "--steps=4",
        "--batch_size=4", "--num_workers=0", "--save_freq=4", "--log_freq=1", "--wandb.enable=false",
        *env_args, "--env_eval_freq=4", "--eval.n_episodes=1", *eval_args,
    ], check=True, env=env, timeout=900)
    assert (train / "eval" / "videos_step_000004" / "airvla_0" / "eval_episode_0.mp4").is_file()
    checkpoint = train / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "eval"
    subprocess.run([_script("lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *env_args,
                    "--eval.n_episodes=2", *eval_args, f"--output_dir={out}"], check=True, env=env, timeout=900)
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2 and len(info["per_task"][0]["metrics"]["successes"]) == 2
    assert len(info["overall"]["video_paths"]) == 2 and all(Path(p).is_file() for p in info["overall"]["video_paths"])
    # airvla-synth evaluate flies the same checkpoint (the training folder names its last checkpoint)
    subprocess.run([sys.executable, "-m", "airvla_synth.cli", "evaluate", "--config", "ci_tiny", f"work_dir={run_dir}",
                    f"policy={train}", "episodes=2", "name=trained", "sim.max_episode_s=2", "--force", "--no-progress"],
                   check=True, env=env, timeout=900)
    doc = json.loads((run_dir / "eval" / "trained" / "eval.json").read_text())
    assert doc["policy_kind"] == "checkpoint" and doc["episodes_flown"] == 2 and len(doc["episodes"]) == 2
    assert doc["success_rate"] == sum(e["success"] for e in doc["episodes"]) / 2          # the episodes' own count
    assert all(e["success"] == (e["reason"] == "success") for e in doc["episodes"])
    assert all((run_dir / "eval" / "trained" / e["video"]).is_file() for e in doc["episodes"])
