"""The closed-loop env `airvla_synth.sim.AirvlaEnv` in the ci_tiny run's splat (``ci_tiny_run`` fixture):
its observation is a dataset frame (against the exported episode and the export's own renders), a
seed and an action sequence determine everything, flying into the gate frame is a collision,
tracking the episode's plan succeeds and hovering does not, gymnasium's checker passes, and
setpoints invert the dataset's actions."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest

from airvla_synth import episode as ep
from airvla_synth import geometry as geo
from airvla_synth.config import load_config
from airvla_synth.export import schema
from airvla_synth.export.lerobot import open_dataset, read_synthesis_table
from airvla_synth.randomize.plans import placed_scene
from airvla_synth.randomize.trajectory_files import read_attempt
from airvla_synth.scene.cameras import CAMERA_NAMES
from airvla_synth.sim.env import ENV_ID, PIXELS, STATE, AirvlaEnv, dataset_frame
from airvla_synth.sim.setpoint import Setpoint, SetpointRamp, setpoint_from_action
from airvla_synth.stages.episodes import BatchPaths
from airvla_synth.stages.sim_assets import load_run_assets


@pytest.fixture(scope="module")
def assets(ci_tiny_config):
    return load_run_assets(ci_tiny_config)


@pytest.fixture(scope="module")
def exported(ci_tiny_run, ci_tiny_config):
    """Dataset episode 0: its attempt index, control-rate trajectory, frame states and dataset rows."""
    table = read_synthesis_table(ci_tiny_run / "dataset")
    attempt = int(table.loc[table["episode_index"] == 0, "attempt_index"].iloc[0])
    flown = read_attempt(BatchPaths.of(ci_tiny_config).trajectories, attempt)
    traj = {"x": flown.x, "gripper_aperture": flown.gripper_aperture}
    frames = ep.sample_frames(flown.t, flown.x, flown.gripper_aperture, flown.gripper_command, ci_tiny_config.fps,
                              setpoint=flown.setpoint)
    dataset = open_dataset(ci_tiny_run / "dataset")
    hf = dataset.hf_dataset.with_format("numpy")
    rows = np.asarray(hf["episode_index"]) == 0
    return {"attempt": attempt, "traj": traj, "frames": frames, "dataset": dataset,
            "state": np.asarray(hf["observation.state"])[rows], "action": np.asarray(hf["action"])[rows]}


def tracking_action(env: AirvlaEnv, obs: dict, k: int, gain: float = 0.5) -> np.ndarray:
    """The planned reference's own displacement over frame k plus ``gain`` x the error to it (a test policy)."""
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


def fly_policy(env: AirvlaEnv, policy, seed: int, max_steps: int = 1000):
    obs, info = env.reset(seed=seed)
    for k in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(policy(env, obs, k))
        if terminated or truncated:
            return k + 1, reward, terminated, truncated, info
    raise AssertionError(f"no end after {max_steps} steps")


# ----------------------------------------------------------------------------- observation = dataset frame
def test_observation_is_the_dataset_frame_of_the_same_state(ci_tiny_config, assets, exported):
    frames = exported["frames"]
    # the export's own renders
    env = AirvlaEnv(ci_tiny_config, assets)
    renders = ep.render_views(ci_tiny_config.render, ci_tiny_config.compositing, assets.spec, assets.gaussians, frames,
                              assets.library, env.schema.image_sizes).images
    keys = env.schema.keys
    features = exported["dataset"].meta.features
    steps = ci_tiny_config.control_hz // ci_tiny_config.fps
    for k in (0, len(frames) // 2, len(frames) - 1):
        x = exported["traj"]["x"][k * steps]
        obs, info = env.reset(options={"attempt": exported["attempt"], "x0": x,
                                       "aperture": float(exported["traj"]["gripper_aperture"][k * steps])})
        frame = dataset_frame(obs, keys)
        assert set(frame) == {keys.state, *keys.images.values()} and set(frame) <= set(features)
        for key, value in frame.items():
            assert tuple(value.shape) == tuple(features[key]["shape"]), key
        assert obs[STATE].dtype == np.float32 and obs[STATE].shape == (7,)
        np.testing.assert_array_equal(obs[STATE], exported["state"][k])  # the dataset's own row, bit for bit
        for cam in CAMERA_NAMES:
            image = obs[PIXELS][cam]
            assert image.dtype == np.uint8 and image.shape == (ci_tiny_config.resolution, ci_tiny_config.resolution, 3)
            np.testing.assert_array_equal(image, renders[cam][k], err_msg=f"{cam} frame {k}")
        assert info["attempt"] == exported["attempt"] and not info["collision"]


def test_replaying_the_dataset_actions_follows_the_dataset(ci_tiny_config, exported):
    env = AirvlaEnv(ci_tiny_config, load_run_assets(ci_tiny_config, images=False), observe_images=False)
    obs, _ = env.reset(seed=exported["attempt"])
    np.testing.assert_array_equal(obs[STATE], exported["state"][0])  # the same start as the randomizer's
    errors = []
    for k in range(len(exported["action"]) - 1):
        obs, _, terminated, truncated, info = env.step(exported["action"][k])
        if terminated or truncated:  # at its success step, inside a frame: not a frame instant of the dataset
            assert info["reason"] == "success"
            break
        errors.append(float(np.linalg.norm(obs[STATE][:3] - exported["state"][k + 1][:3])))
    # an action is the command the randomizer executed, so open loop is the recorded flight (float32 rounding)
    assert max(errors) < 1e-4 and len(errors) > 50


# ----------------------------------------------------------------------------- determinism
def test_deterministic_for_a_seed_and_an_action_sequence(ci_tiny_config, assets):
    cfg = ci_tiny_config  # disturbances on (configs/default.yaml): the plant, wind, gusts, noise and delay are drawn
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1.0, 1.0, (8, 7)).astype(np.float32) * np.array([0.08, 0.08, 0.04, 0.1, 0, 0, 1], np.float32)

    def run(env):
        out = [env.reset(seed=7)]
        out += [env.step(a) for a in actions]
        return out

    env = AirvlaEnv(cfg, assets)
    first, second = run(env), run(AirvlaEnv(cfg, assets))
    assert env.disturbances.stochastic and env.disturbances.delay_steps >= 1 and env.disturbances.mass_scale != 1.0
    again = run(_reused(cfg, assets))
    for a, b, c in zip(first, second, again, strict=True):
        for x, y in ((a, b), (a, c)):
            np.testing.assert_array_equal(x[0][STATE], y[0][STATE])
            for cam in CAMERA_NAMES:
                np.testing.assert_array_equal(x[0][PIXELS][cam], y[0][PIXELS][cam])
            assert x[1:] == y[1:]
    other = AirvlaEnv(cfg, assets).reset(seed=8)[0][STATE]
    assert np.abs(other - first[0][0][STATE]).max() > 1e-3  # another seed, another start


def _reused(cfg, assets) -> AirvlaEnv:
    """An env that already flew another episode (its MPC warm start and plant state must not leak)."""
    env = AirvlaEnv(cfg, assets, observe_images=True)
    env.reset(seed=3)
    for _ in range(3):
        env.step(np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0], np.float32))
    return env


# ----------------------------------------------------------------------------- outcomes
def test_flying_straight_into_the_gate_frame_is_a_collision(ci_tiny_config):
    env = AirvlaEnv(ci_tiny_config, load_run_assets(ci_tiny_config, images=False), observe_images=False)
    gate = env.scene.gate
    bar = np.asarray(gate.center) + gate.lateral * (0.5 * gate.opening[0] + 0.5 * gate.frame_width)  # left bar

    def into_the_bar(env, obs, k):
        d = bar - obs[STATE][:3].astype(float)
        action = np.zeros(7, np.float32)
        action[:3] = 0.06 * d / np.linalg.norm(d)  # 0.6 m/s straight at it
        action[6] = -1.0
        return action

    steps, reward, terminated, truncated, info = fly_policy(env, into_the_bar, seed=0)
    assert terminated and not truncated and reward == 0.0
    assert info["collision"] and info["collided_with"] == "gate" and info["reason"] == "collision:gate"
    assert not info["is_success"] and not info["gate_passed"] and info["min_frame_clearance"] < 0.0
    assert np.linalg.norm(env.path[-1] - bar) < 0.5 * gate.frame_width + ci_tiny_config.vehicle.radius + 0.05


def test_tracking_the_plan_succeeds_and_hovering_does_not(ci_tiny_config, exported):
    env = AirvlaEnv(ci_tiny_config, load_run_assets(ci_tiny_config, images=False), observe_images=False)
    steps, reward, terminated, truncated, info = fly_policy(env, tracking_action, seed=exported["attempt"])
    assert terminated and reward == 1.0 and info["reason"] == "success"
    assert info["is_success"] and info["gate_passed"] and info["reached_goal"] and not info["collision"]
    assert info["min_frame_clearance"] > 0.0 and info["path_length"] > 2.0
    assert info["goal_distance"] <= ci_tiny_config.randomize.hover_position_tol
    assert info["time"] == pytest.approx(steps / ci_tiny_config.fps, abs=1.0 / ci_tiny_config.fps)
    # the passage time: where the path crosses the gate plane (the signed distance along the normal changes sign)
    gate = env.placed_scene.gate
    along = (env.path - np.asarray(gate.center)) @ np.asarray(gate.normal)
    crossing = int(np.argmax(along > 0))
    assert 0 < info["gate_passed_time"] < info["time"]
    assert info["gate_passed_time"] == pytest.approx(crossing * env.control_dt, abs=1.5 * env.control_dt)

    short = load_config("ci_tiny", [f"work_dir={ci_tiny_config.work_path}", "sim.max_episode_s=3"])
    hover = AirvlaEnv(short, load_run_assets(short, images=False), observe_images=False)
    still = np.array([0, 0, 0, 0, 0, 0, -1], np.float32)
    steps, reward, terminated, truncated, info = fly_policy(hover, lambda env, obs, k: still, seed=exported["attempt"])
    assert truncated and not terminated and steps == 30 and info["reason"] == "timeout"
    assert not info["is_success"] and not info["gate_passed"] and not info["collision"]
    assert info["gate_passed_time"] is None
    assert np.linalg.norm(hover.state[3:6]) < 0.05  # it stopped where it was


def test_gymnasium_env_checker_passes(ci_tiny_config, assets):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(ENV_ID, config=ci_tiny_config, assets=assets)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not [w for w in caught if "not within" in str(w.message) or "deterministic" in str(w.message)]
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (ci_tiny_config.resolution, 3 * ci_tiny_config.resolution, 3) and frame.dtype == np.uint8
    env.close()


# ----------------------------------------------------------------------------- setpoints
def test_setpoints_invert_the_dataset_actions(ci_tiny_config, exported):
    state, action, commands = exported["state"], exported["action"], exported["frames"].setpoint
    delta = schema.dataset_schema(ci_tiny_config.export, ci_tiny_config.image_size)
    absolute = schema.dataset_schema(dataclasses.replace(ci_tiny_config.export, action="absolute"),
                                     ci_tiny_config.image_size)
    for k in range(len(state) - 1):
        now = {"x": state[k][:1], "y": state[k][1:2], "z": state[k][2:3], "yaw": state[k][3:4],
               "roll": np.zeros(1), "pitch": np.zeros(1)}
        sp = setpoint_from_action(delta, now, action[k], gripper_command=0.0)
        np.testing.assert_allclose(sp.position, commands[k][:3], atol=1e-6)   # the command executed from frame k
        assert abs(geo.wrap_angle(sp.yaw - commands[k][3])) < 1e-6 and sp.gripper_command == action[k][6]
        absolute_action = np.concatenate([commands[k][:3], [geo.wrap_angle(commands[k][3])], [0, 0],
                                          state[k + 1][6:]]).astype(np.float32)  # absolute: the next aperture
        sp_abs = setpoint_from_action(absolute, now, absolute_action, gripper_command=0.0)
        np.testing.assert_allclose(sp_abs.position, commands[k][:3], atol=1e-6)
        assert abs(sp_abs.yaw - sp.yaw) < 1e-6
        assert sp_abs.gripper_command == pytest.approx(1.0 - 2.0 * state[k + 1][6])


def test_setpoint_ramp_reaches_the_setpoint_then_coasts():
    x = np.zeros(10)
    x[:3] = [1.0, 2.0, 1.0]
    x[6:10] = geo.quat_from_yaw(3.0)
    sp = Setpoint(np.array([1.1, 1.9, 1.0]), 3.0 + 0.2 - 2 * np.pi, -1.0)  # yaw across the +-pi cut
    T = 0.1
    for coast in (0.0, 0.5):
        ramp = SetpointRamp.between(x, sp.position, sp.yaw, T, coast)
        p, v, yaw, rate = ramp.sample(np.array([0.0, 0.5 * T, T, T + 10.0]))
        np.testing.assert_allclose(p[0], x[:3])
        np.testing.assert_allclose(p[1], 0.5 * (x[:3] + sp.position))
        np.testing.assert_allclose(p[2], sp.position)
        np.testing.assert_allclose(v[1], (sp.position - x[:3]) / T)
        np.testing.assert_allclose(yaw[2], 3.2)  # +0.2 rad, not a turn the long way round
        # coasting: the distance a speed v decaying with time constant c still covers is v c
        np.testing.assert_allclose(p[3], sp.position + coast * (sp.position - x[:3]) / T, atol=1e-6)
        np.testing.assert_allclose(v[3], 0.0, atol=1e-6)
        x_ref, u_ref = ramp.window(0.0, 20, 0.05, hover_thrust=0.4)
        assert x_ref.shape == (21, 10) and u_ref.shape == (20, 4) and np.all(u_ref[:, 0] == 0.4)
        np.testing.assert_allclose(np.linalg.norm(x_ref[:, 6:10], axis=1), 1.0)


# ----------------------------------------------------------------------------- the episode's goal and plan
def test_every_drawn_goal_is_in_the_goal_region_and_the_plan_starts_where_the_randomizer_plans_it(tmp_path):
    from airvla_synth.randomize.attempt import draw_attempt
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.sim.outcome import goal_region

    config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    spec = load_scene(config.scene)
    region = goal_region(spec, config.randomize.goal_height, np.zeros(3), "region")
    env = AirvlaEnv(config, load_run_assets(config, images=False), observe_images=False)
    for k in range(12):
        plan, _, _ = draw_attempt(config.attempt, spec, k)
        assert region.distance(plan.goal) < 1e-9, k  # the region is the segment the randomizer draws goals on
        env.reset(seed=k)
        ref = env.planned_reference()  # "track": planned from the unperturbed start, flown from the perturbed x0
        np.testing.assert_allclose(ref.x[0, :3], plan.x0_nominal[:3], atol=1e-9)
        np.testing.assert_allclose(ref.x[-1, :3], plan.goal, atol=1e-6)
        assert np.linalg.norm(env.state[:3] - plan.x0_nominal[:3]) > 1e-3


# Per-episode gate placement (``randomize.gate_pose``, e.g. a held-out region): the episode is judged against
# the gate where its draw put it.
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
        obs, reward, terminated, truncated, info = env.step(tracking_action(env, obs, k))
        if terminated or truncated:
            break
    assert info["reason"] == "success" and info["gate_passed"] and not info["collision"]
