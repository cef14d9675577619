"""Episodes flown carrying (``randomize.gripper_closed_prob``): the draw on its own stream, the trajectory
files and the evaluation env starting closed, the scripted policies keeping it closed."""

from __future__ import annotations

import json

import numpy as np

from airvla_synth.config import load_config
from airvla_synth.evaluation.policies import HoverPolicy
from airvla_synth.randomize.attempt import draw_attempt
from airvla_synth.randomize.plans import gripper_closed_draw
from airvla_synth.randomize.trajectory_files import episode_stem, read_attempt
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.stages.sim_assets import load_run_assets
from airvla_synth.stages.trajectories import trajectories_stage


def test_the_draw_has_its_probability_and_its_own_stream():
    half = load_config("gate_left", ["randomize.gripper_closed_prob=0.3"])
    draws = [gripper_closed_draw(half.randomize, 7, k) for k in range(600)]
    assert 0.25 < np.mean(draws) < 0.35
    assert not any(gripper_closed_draw(load_config("gate_left").randomize, 7, k) for k in range(50))
    spec = load_scene("gate_left")
    closed = next(k for k in range(50) if gripper_closed_draw(half.randomize, half.seed, k))
    base, base_plant, _ = draw_attempt(load_config("gate_left").attempt, spec, closed)
    plan, plant, _ = draw_attempt(half.attempt, spec, closed)
    assert plan.gripper_closed and not base.gripper_closed and plan.draws()["gripper_closed"] is True
    for key in ("x0", "goal", "crossing_point", "after_gate", "task"):  # the plan's own draws are unchanged
        assert np.array_equal(np.asarray(getattr(base, key)), np.asarray(getattr(plan, key))), key
    assert base_plant == plant


def test_trajectory_files_and_the_env_start_closed(tmp_path):
    config = load_config("ci_tiny", [f"work_dir={tmp_path}", "episodes=1", "randomize.gripper_closed_prob=1"])
    result = trajectories_stage(config, progress=False)
    stem = episode_stem(result.path, 0)
    assert json.loads(stem.with_suffix(".json").read_text())["draws"]["gripper_closed"] is True
    traj = read_attempt(result.path, 0)
    assert np.all(traj.gripper_aperture == 0.0) and np.all(traj.gripper_command == 1.0)

    env = AirvlaEnv(config, load_run_assets(config, images=False), observe_images=False)
    obs, _ = env.reset(seed=0)
    aperture = 6  # the default state: x, y, z, yaw, 0, 0, aperture
    assert obs["agent_pos"][aperture] == 0.0
    policy = HoverPolicy()
    policy.reset(env)
    for _ in range(5):
        obs, *_ = env.step(policy.act(obs, env))
    assert obs["agent_pos"][aperture] == 0.0  # the hover policy keeps the gripper as it is
    open_config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    obs, _ = AirvlaEnv(open_config, load_run_assets(open_config, images=False), observe_images=False).reset(seed=0)
    assert obs["agent_pos"][aperture] == 1.0
