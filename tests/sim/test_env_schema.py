"""`AirvlaEnv` speaks the dataset schema the export writes, for the default layout and for a schema matched to
another dataset (``export.match``): an observation is the dataset frame of the same state (keys, shapes, dtypes,
state values in the matched order, units and gripper range; a camera mapped to null is absent; per-camera,
non-square image sizes), and the dataset's actions name the frame commands the randomizer executed through
the env (the inverse of the export's mapping), delta and absolute, so replaying them flies the recorded
flight. No run needed: the procedural room and a drawn gripper
library stand in for the run's splat and library, and the recorded episode is one flown attempt."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from airvla_synth import episode as ep
from airvla_synth import geometry as geo
from airvla_synth.config import load_config
from airvla_synth.export import schema
from airvla_synth.randomize.attempt import fly_attempt
from airvla_synth.scene.cameras import ImageSize
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.assets import SimAssets
from airvla_synth.sim.env import PIXELS, STATE, AirvlaEnv, dataset_frame
from airvla_synth.sim.setpoint import Setpoint, action_for_setpoint, setpoint_from_action


@pytest.fixture(scope="module")
def assets(room_assets):
    return room_assets


@pytest.fixture(scope="module")
def matched(match_overrides):
    return match_overrides


def configs(matched) -> dict:
    return {
        "default": load_config("ci_tiny"),
        "default-absolute-40x24-no-external": load_config("ci_tiny", [
            "export.action=absolute", "resolution=40x24", "export.cameras.external=null",
            "export.cameras.forward=front"]),
        "openpi": load_config("ci_tiny", ["export.layout=openpi", "resolution=24x40"]),
        "matched-absolute": load_config("ci_tiny", matched("absolute")),
        "matched-delta": load_config("ci_tiny", matched("delta")),
    }


def tilted_state(yaw: float = 2.9) -> np.ndarray:
    """A state [10] with roll, pitch and a yaw near the +-pi cut, inside the ci_tiny room."""
    x = np.zeros(10)
    x[:3] = [-1.2, 0.3, 1.1]
    x[3:6] = [0.2, -0.1, 0.05]
    x[6:10] = geo.quat_from_euler_zyx(0.12, -0.08, yaw)
    return x


def test_an_observation_is_the_dataset_frame_of_the_same_state(assets, matched):
    seen = {}
    for name, cfg in configs(matched).items():
        layout = schema.dataset_schema(cfg.export, cfg.image_size)
        env = AirvlaEnv(cfg, assets)
        assert env.schema == layout and env.action_meaning == layout.action_meaning
        x, aperture = tilted_state(), 0.3
        obs, _ = env.reset(seed=0, options={"x0": x, "aperture": aperture})
        assert env.observation_space.contains(obs), name
        # what the export writes for a frame at this state: its renders and its state row
        frames = ep.FrameStates(t=np.zeros(1), p=x[None, :3], q=x[None, 6:10] / np.linalg.norm(x[6:10]),
                                aperture=np.array([aperture]), command=np.array([-1.0]))
        views = ep.render_views(cfg.render, cfg.compositing, assets.spec, assets.gaussians, frames, assets.library,
                                layout.image_sizes)
        row = ep.dataset_episode(frames, views.images, "fly", layout=layout)
        frame = dataset_frame(obs, layout.keys)
        features = layout.features()
        assert set(frame) == set(features) - {layout.keys.action}, name  # every key the dataset has, no other
        for key, value in frame.items():
            assert tuple(value.shape) == tuple(features[key]["shape"]), (name, key)
            assert value.dtype == (np.uint8 if features[key]["dtype"] == "video" else np.dtype(features[key]["dtype"]))
        np.testing.assert_array_equal(obs[STATE], row.state[0], err_msg=name)
        for cam in layout.cameras:
            np.testing.assert_array_equal(obs[PIXELS][cam], row.images[cam][0], err_msg=f"{name} {cam}")
        seen[name] = (layout, obs)
        strip = env.render()  # the views side by side, the lower one padded
        sizes = [layout.image_sizes[c] for c in layout.cameras]
        assert strip.shape == (max(s.height for s in sizes), sum(s.width for s in sizes), 3)

    layout, obs = seen["default-absolute-40x24-no-external"]
    assert set(obs[PIXELS]) == {"forward", "downward"} and obs[PIXELS]["forward"].shape == (24, 40, 3)
    assert layout.keys.images["forward"] == "front"
    assert seen["openpi"][1][PIXELS]["downward"].shape == (40, 24, 3)
    # matched: the dataset's quantities in its order (roll, pitch of the attitude), its cameras at their sizes
    layout, obs = seen["matched-absolute"]
    assert layout.state.names == ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
    assert layout.action_meaning == "absolute"
    assert layout.image_sizes == {"forward": ImageSize(40, 24), "downward": ImageSize(32, 20)}
    assert set(obs[PIXELS]) == {"forward", "downward"} and obs[PIXELS]["downward"].shape == (20, 32, 3)
    state = obs[STATE].astype(float)
    np.testing.assert_allclose(state[:3], tilted_state()[:3], atol=1e-6)
    np.testing.assert_allclose(state[3:6], [0.12, -0.08, 2.9], atol=1e-6)
    assert state[6] == pytest.approx(0.2 + 0.6 * 0.3, abs=1e-6)  # aperture 0.3 in the dataset's 0.2 .. 0.8
    assert seen["matched-delta"][1][STATE][6] == pytest.approx(0.3, abs=1e-6)  # its stats span 0 .. 1


@pytest.fixture(scope="module")
def recorded():
    """A flown ci_tiny attempt at the frame instants, with a gripper that closes on the way (aperture ramp, command
    +1 from 1 s): the frames the export makes an episode of, and the control-rate states they were taken at."""
    cfg = load_config("ci_tiny")
    attempt = fly_attempt(cfg.attempt, load_scene(cfg.scene), 0)
    assert attempt.accepted
    r = attempt.rollout
    t = r.t - r.t[0]
    aperture = np.clip(1.5 - t / 2, 0.0, 1.0)
    command = np.where(t >= 1.0, 1.0, -1.0)
    frames = ep.sample_frames(r.t, r.x, aperture, command, cfg.fps, setpoint=r.setpoint)
    steps = cfg.control_hz // cfg.fps
    return {"frames": frames, "x": r.x[::steps][:len(frames)], "aperture": aperture[::steps][:len(frames)]}


def test_the_dataset_actions_name_the_executed_commands(matched, recorded):
    frames, xs = recorded["frames"], recorded["x"]
    spec = load_scene("ci_tiny")
    n = 30  # frames checked (the episode's first 3 s: the gripper closes in them)
    for name, cfg in configs(matched).items():
        env = AirvlaEnv(cfg, SimAssets(spec), observe_images=False)
        layout = env.schema
        row = ep.dataset_episode(frames, {}, "fly", layout=layout)  # the export's state and action
        q = layout.state.quantities
        for k in range(n):
            obs, _ = env.reset(seed=0, options={"x0": xs[k], "aperture": float(frames.aperture[k])})
            np.testing.assert_array_equal(obs[STATE], row.state[k], err_msg=f"{name} frame {k}")
            sp = env.setpoint_for(row.action[k])
            command = frames.setpoint[k]  # the frame command the randomizer executed from frame k
            np.testing.assert_allclose(sp.position, command[:3], atol=2e-6, err_msg=name)
            assert abs(geo.wrap_angle(sp.yaw - command[3])) < 2e-6, (name, k)
            assert abs(sp.yaw - float(obs[STATE][q.index("yaw")])) <= np.pi  # no spin
            if layout.action_meaning == "delta":
                assert sp.gripper_command == frames.command[k], (name, k)
            else:  # the next aperture, whatever range the dataset's gripper action has
                assert 0.5 * (1.0 - sp.gripper_command) == pytest.approx(frames.aperture[k + 1], abs=1e-5)
            # and back: the setpoint of the next frame is the dataset's action
            back = env.action_for(Setpoint(sp.position, sp.yaw, sp.gripper_command, sp.roll, sp.pitch))
            assert back.dtype == row.action.dtype
            np.testing.assert_allclose(back, row.action[k], atol=1e-4 if layout.action.gripper_range[1] > 1 else 2e-6,
                                       err_msg=f"{name} frame {k}")


def test_replaying_the_dataset_actions_follows_the_recorded_flight(matched, recorded):
    """Open loop through the closed-loop env (the attempt's own start, plant and disturbances)."""
    frames = recorded["frames"]
    spec = load_scene("ci_tiny")
    cfgs = configs(matched)
    errors = {}
    for name in ("default", "matched-absolute", "matched-delta"):
        env = AirvlaEnv(cfgs[name], SimAssets(spec), observe_images=False)
        row = ep.dataset_episode(frames, {}, "fly", layout=env.schema)
        obs, _ = env.reset(seed=0)
        np.testing.assert_array_equal(obs[STATE], row.state[0])  # the randomizer's start of attempt 0
        q = env.schema.state.quantities
        xyz = [q.index(a) for a in "xyz"]
        err = []
        for k in range(20):
            obs, _, terminated, truncated, info = env.step(row.action[k])
            assert not (terminated or truncated), (name, info["reason"])
            err.append(float(np.linalg.norm(obs[STATE][xyz].astype(float) - row.state[k + 1][xyz])))
        errors[name] = max(err)
    # an action is the command the randomizer executed: the replay is the recorded flight, to the float32 rounding
    # of the stored actions and states (measured: 4.5e-8 m default and matched delta,
    # 1.3e-7 m matched absolute, over 20 frames)
    assert max(errors.values()) < 1e-4, errors


def test_a_wrong_action_shape_names_the_schema(matched):
    cfg = configs(matched)["matched-absolute"]
    env = AirvlaEnv(cfg, SimAssets(load_scene("ci_tiny")), observe_images=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected an action \[7\] \(x, y, z, roll, pitch, yaw, gripper\)"):
        env.step(np.zeros(4, np.float32))


def test_what_an_action_does_not_hold_stays_where_it_is():
    """An action vector without yaw or gripper (x, y, z, pad, float64): the setpoint keeps the yaw and the
    gripper command of now, both ways."""
    base = schema.dataset_schema(load_config("ci_tiny").export, 64)
    layout = schema.VectorLayout(("px", "py", "pz", "unused"), ("x", "y", "z", "pad"), "float64")
    now = {"x": np.array([1.0]), "y": np.array([-0.5]), "z": np.array([1.2]), "roll": np.array([0.1]),
           "pitch": np.array([0.0]), "yaw": np.array([2.0])}
    for meaning, action, position in (("delta", [0.1, 0.0, -0.2, 0.0], [1.1, -0.5, 1.0]),
                                      ("absolute", [0.3, 0.4, 1.5, 0.0], [0.3, 0.4, 1.5])):
        s = dataclasses.replace(base, action=layout, action_meaning=meaning)
        sp = setpoint_from_action(s, now, np.array(action), gripper_command=0.25)
        np.testing.assert_allclose(sp.position, position, atol=1e-15)
        assert sp.yaw == 2.0 and sp.gripper_command == 0.25 and sp.roll == 0.1
        back = action_for_setpoint(s, now, sp)
        assert back.dtype == np.float64
        np.testing.assert_allclose(back, action, atol=1e-15)
