"""The evaluation env with per-episode gate placement (``randomize.gate_pose``, e.g. a held-out region): the
episode is judged against the gate where its draw put it."""

from __future__ import annotations

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.config import load_config
from airvla_synth.export import schema
from airvla_synth.randomize.plans import placed_scene
from airvla_synth.sim.env import STATE, AirvlaEnv
from airvla_synth.stages.sim_assets import load_run_assets


def follow_the_plan(env: AirvlaEnv, obs: dict, k: int, gain: float = 0.5) -> np.ndarray:
    ref = env.planned_reference()
    cfg = env.config
    last = len(ref.t) - 1
    i0, i1 = (min(int(round(f * cfg.control_hz / cfg.fps)), last) for f in (k, k + 1))
    state = obs[STATE].astype(float)
    yaw0, yaw1 = (float(geo.yaw_from_quat(ref.x[i, 6:10])) for i in (i0, i1))
    action = np.zeros(schema.STATE_DIM, dtype=np.float32)
    action[:3] = ref.x[i1, :3] - ref.x[i0, :3] + gain * (ref.x[i0, :3] - state[:3])
    action[3] = geo.wrap_angle(yaw1 - yaw0 + gain * geo.wrap_angle(yaw0 - state[3]))
    action[6] = -1.0
    return action


def test_a_held_out_region_moves_the_gate_the_episode_is_judged_by(tmp_path):
    config = load_config("gate_left", [f"work_dir={tmp_path}", "randomize.gate_pose.region=left",
                                       "randomize.recovery_prob=0"])
    env = AirvlaEnv(config, load_run_assets(config, images=False), observe_images=False)
    obs, _ = env.reset(seed=1)
    pose = env._plan.gate_pose
    r = config.randomize.gate_pose.regions["left"]
    assert pose["region"] == "left" and r.offset_min[1] <= pose["offset"][1] <= r.offset_max[1]
    assert env.placed_scene.gate == placed_scene(env.scene, pose).gate != env.scene.gate
    for k in range(1000):
        obs, reward, terminated, truncated, info = env.step(follow_the_plan(env, obs, k))
        if terminated or truncated:
            break
    assert info["reason"] == "success" and info["gate_passed"] and not info["collision"]
