"""A payload in the simulator (``sim.payload_kg``, ``sim.payload_at``, ``sim.close_gripper_at``): mass added to the
plant that the MPC is not told about, with the disturbance observer off, makes a hovering delta policy sag; a
scripted gripper close overrides the policy's gripper command and ``payload_at: grasp`` waits for the closed
gripper. State-only flights of ci_tiny attempt 1000003 (no splat needed)."""

from __future__ import annotations

import numpy as np

from airvla_synth.config import load_config
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.stages.sim_assets import load_run_assets

ATTEMPT = 1_000_003


def hover_in_place(tmp_path, *overrides, frames: int = 20):
    """Fly 'hold where you are' (a zero delta action, gripper open) for ``frames`` frames; (env, z - z0 per frame)."""
    config = load_config("ci_tiny", [f"work_dir={tmp_path}", "sim.max_episode_s=4", *overrides])
    env = AirvlaEnv(config, load_run_assets(config, images=False), observe_images=False)
    env.reset(seed=ATTEMPT)
    z0 = env.state[2]
    hold = np.zeros(env.action_space.shape, env.action_space.dtype)
    hold[6] = -1.0  # gripper: open
    dz, apertures, payloads = [], [], []
    for _ in range(frames):
        obs, _, terminated, truncated, info = env.step(hold)
        assert not terminated and not truncated, info["reason"]
        dz.append(env.state[2] - z0)
        apertures.append(float(obs["agent_pos"][6]))
        payloads.append(env._plant.payload_kg)
    return env, np.array(dz), np.array(apertures), np.array(payloads)


def test_a_payload_the_mpc_is_not_told_about_makes_the_hover_sag(tmp_path):
    free, dz_free, _, _ = hover_in_place(tmp_path)
    light, dz_light, _, _ = hover_in_place(tmp_path, "sim.payload_kg=0.1")
    heavy, dz_heavy, _, _ = hover_in_place(tmp_path, "sim.payload_kg=0.2")
    # measured (deterministic): after 2 s 0.002 m without, -0.112 m with 0.1 kg, -0.282 m with 0.2 kg
    assert abs(dz_free[-1]) < 0.03
    assert -0.16 < dz_light[-1] < -0.07
    assert -0.35 < dz_heavy[-1] < -0.2 and dz_heavy[-1] < 2 * dz_light[-1] + 0.03
    vehicle = free.config.vehicle.mass
    drawn = free._plant.quadrotor.mass
    assert heavy._plant.quadrotor.mass == drawn + 0.2  # the plant carries it ...
    assert heavy._mpc.quadrotor.mass == vehicle == free._mpc.quadrotor.mass  # ... the MPC is not told
    assert np.all(heavy._plant.force_estimate == 0) and np.any(free._plant.force_estimate != 0)  # observer off


def test_a_scripted_close_overrides_the_policy_and_the_payload_comes_with_the_grasp(tmp_path):
    env, dz, apertures, payloads = hover_in_place(tmp_path, "sim.payload_kg=0.2", "sim.payload_at=grasp",
                                                  "sim.close_gripper_at=0.5")
    # frames end at 0.1, 0.2, ... s: open until 0.5 s, then closing at sim.gripper_rate = 2 / s (0.5 s), closed at 1 s
    assert apertures[4] == 1.0 and 0.0 < apertures[7] < 1.0 and apertures[9] == 0.0 and env.current_setpoint(
    ).gripper_command == 1.0
    assert payloads[8] == 0.0 and payloads[9] == 0.2
    assert abs(dz[8]) < 0.03 and dz[-1] < -0.1  # no sag before the grasp, then it sags
