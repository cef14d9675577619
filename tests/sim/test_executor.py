"""One meaning of an action (`dynamics.executor`): the randomizer flies its episodes through the frame executor
the env executes dataset actions with, so replaying an episode's dataset actions from its start under its plant
and disturbance draws flies the recorded path; the command limits keep commands feasible (a far absolute action
is clipped, not a divergence); a non-finite state ends an episode as diverged. State-only envs of ci_tiny (no
splat needed), disturbances on."""

from __future__ import annotations

import numpy as np
import pytest

from airvla_synth import episode as ep
from airvla_synth.config import load_config
from airvla_synth.dynamics.executor import CommandLimits, steady_step_ratio
from airvla_synth.dynamics.state import POSITION, VELOCITY
from airvla_synth.randomize.attempt import fly_attempt
from airvla_synth.randomize.trajectory_files import GRIPPER_COMMAND_OPEN, GRIPPER_OPEN
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.assets import SimAssets
from airvla_synth.sim.env import STATE, AirvlaEnv

ATTEMPTS = (0, 1)


def _env(overrides=()) -> AirvlaEnv:
    config = load_config("ci_tiny", list(overrides))
    return AirvlaEnv(config, SimAssets(load_scene(config.scene_dir)), observe_images=False)


@pytest.fixture(scope="module")
def flights():
    """The randomizer's accepted flights of ci_tiny attempts `ATTEMPTS` (rollout + frame states with setpoints)."""
    config = load_config("ci_tiny")
    spec = load_scene(config.scene_dir)
    out = {}
    for k in ATTEMPTS:
        attempt = fly_attempt(config.attempt, spec, k)
        r = attempt.rollout
        assert r is not None and r.setpoint is not None and str(r.status) == "ok", attempt.reason
        n = len(r.t)
        frames = ep.sample_frames(r.t, r.x, np.full(n, GRIPPER_OPEN), np.full(n, GRIPPER_COMMAND_OPEN), config.fps,
                                  setpoint=r.setpoint)
        out[k] = (r, frames)
    return out


def replay_gap(env: AirvlaEnv, attempt: int, rollout, actions: np.ndarray) -> float:
    """Largest distance (m) between the env's path replaying ``actions`` from ``attempt`` and the rollout's."""
    env.reset(seed=attempt)
    for a in actions[:-1]:
        _, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            assert info["reason"] == "success", info["reason"]
            break
    path = env.path
    n = min(len(path), len(rollout.x))
    assert n > 0.5 * len(rollout.x)
    return float(np.max(np.linalg.norm(path[:n] - rollout.x[:n, POSITION], axis=1)))


@pytest.mark.parametrize("meaning", ["delta", "absolute"])
def test_replaying_the_actions_flies_the_recorded_path(flights, meaning):
    env = _env([f"export.action={meaning}"])
    layout = env.schema
    for k, (rollout, frames) in flights.items():
        _, action = layout.state_and_action(frames.p, frames.q, frames.aperture, frames.command,
                                            setpoint=frames.setpoint)
        # the motion action names the executed command, not the state reached: they differ by the tracking lag
        assert np.max(np.abs(action[:-1, :3] - (frames.setpoint[:-1, :3] - (frames.p[:-1] if meaning == "delta"
                                                                              else 0.0)))) < 1e-5
        gap = replay_gap(env, k, rollout, action)
        assert gap < 1e-3, f"attempt {k} {meaning}: replay {gap:.4f} m from the flown path"


def test_the_limits_filter_is_idempotent_and_bounds_the_command_velocity():
    config = load_config("ci_tiny")
    limits = CommandLimits.from_dynamics(config.dynamics)
    assert limits.speed == pytest.approx(config.reference.v_max / config.reference.limit_margin)
    assert limits.acceleration == pytest.approx(0.815 * 16.0 / 0.65 - 9.81)   # the planner's thrust bound, upwards
    T = 1.0 / config.fps
    kappa = steady_step_ratio(T, config.sim.setpoint_coast_s, config.mpc.dt, config.mpc.horizon)
    assert 1.5 < kappa < 2.5
    x = np.zeros(10)
    x[6] = 1.0
    x[VELOCITY] = [0.5, 0.0, 0.0]
    near = x[POSITION] + x[VELOCITY] * kappa * T
    p, yaw, clipped = limits.filter(x, near, 0.05, T, kappa)
    assert not clipped and np.array_equal(p, near) and yaw == 0.05      # a steady command passes untouched
    far = x[POSITION] + np.array([0.0, 3.0, 0.0])                       # sideways at 3 m/s x kappa from 0.5 m/s
    p, yaw, clipped = limits.filter(x, far, 2.0, T, kappa)
    u = (p - x[POSITION]) / (kappa * T)
    assert clipped and np.linalg.norm(u) == pytest.approx(limits.speed)
    assert yaw == pytest.approx(limits.yaw_rate * T)
    p2, yaw2, clipped2 = limits.filter(x, p.astype(np.float32).astype(float), yaw, T, kappa)
    assert not clipped2 and np.allclose(p2, p, atol=1e-6)              # its own output (rounded) passes again
    slow = x.copy()
    slow[VELOCITY] = [-1.0, 0.0, 0.0]                                   # reversing from -1 m/s to +1 m/s in a frame
    p, _, clipped = limits.filter(slow, slow[POSITION] + np.array([1.0, 0, 0]) * kappa * T, 0.0, T, kappa)
    u = (p - slow[POSITION]) / (kappa * T)
    assert clipped and u[0] == pytest.approx(-1.0 + limits.acceleration * T)


FAR = (0.0, 0.6, 0.9)
"""An absolute action this far (m) from the start: 1.08 m, beyond ``simulation.divergence_m`` = 1.0, in free space."""


def far_absolute_flight(limits_on: bool):
    env = _env(["export.action=absolute", f"sim.command_limits={str(limits_on).lower()}", "sim.max_episode_s=4",
                "simulation.divergence_m=1.0"])
    obs, info = env.reset(seed=0)
    start = obs[STATE][:3].astype(float)
    target = start + np.array(FAR)
    action = np.zeros(env.action_space.shape, env.action_space.dtype)
    action[:3] = target
    action[3] = obs[STATE][3]
    action[6] = GRIPPER_OPEN
    steps, clips = [], []
    while True:
        before = env.state[POSITION]
        obs, _, terminated, truncated, info = env.step(action)
        steps.append(float(np.linalg.norm(env.command.position - before)))
        clips.append(info["command_clipped"])
        if terminated or truncated:
            return env, info, steps, clips


def test_a_far_absolute_action_is_limited_not_a_divergence():
    env, info, steps, clips = far_absolute_flight(limits_on=True)
    assert info["reason"] == "timeout" and info["outcome"] == "timeout_before_gate", info["reason"]
    limits = CommandLimits.from_dynamics(env.dynamics)
    executor_step = limits.speed * env._executor.step_ratio / env.config.fps
    assert clips[0] and info["command_clips"] == sum(clips) >= 5
    assert max(steps) <= executor_step * (1 + 1e-6)                  # each executed command within the speed limit
    assert np.linalg.norm(env.state[POSITION] - env.path[0] - FAR) < 0.1   # and it got there
    _, info_off, steps_off, clips_off = far_absolute_flight(limits_on=False)
    assert not any(clips_off) and info_off["command_clips"] == 0
    assert info_off["reason"] == "diverged" and len(steps_off) == 1   # commanded 1.08 m in one frame


def test_a_non_finite_state_ends_the_episode_as_diverged():
    # a plant of 1e-320 x the vehicle mass: the first control step's acceleration overflows (inf, then nan)
    env = _env(["disturbances.mass_scale=[1e-320,1e-320]"])
    obs, info = env.reset(seed=0)
    action = np.zeros(env.action_space.shape, env.action_space.dtype)
    action[6] = GRIPPER_COMMAND_OPEN
    obs, reward, terminated, truncated, info = env.step(action)
    assert terminated and info["reason"] == "diverged" and info["outcome"] == "diverged"
    assert np.all(np.isfinite(obs[STATE])) and np.all(np.isfinite(env.state))   # the last finite state is kept
