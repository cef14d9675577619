"""`ClosedLoopPlant` (the env's plant loop) flies what `fly` flies: driving it with `fly`'s own MPC
commands gives the same inputs, forces and states bit for bit, with a disturbance draw whose every
part is on (plant mass and k_th, wind, gusts, actuation noise, delay, observer)."""

from __future__ import annotations

import numpy as np

from airvla_synth.config import load_config
from airvla_synth.dynamics.closed_loop import ClosedLoopPlant
from airvla_synth.dynamics.disturbances import Disturbances
from airvla_synth.dynamics.mpc import TrackingMPC
from airvla_synth.dynamics.reference import plan_reference
from airvla_synth.dynamics.simulate import fly
from airvla_synth.dynamics.state import ATTITUDE
from airvla_synth.randomize.plans import draw_plan
from airvla_synth.randomness import episode_rng
from airvla_synth.scene.spec import load_scene


def test_closed_loop_plant_reproduces_fly_with_every_disturbance_on():
    cfg = load_config("ci_tiny", ["simulation.disturbance_observer_gain=0.1"])
    plan = draw_plan(load_scene(cfg.scene_dir), cfg.randomize, cfg.seed, 4, cfg.vehicle.radius)
    reference = plan_reference(plan.waypoints, plan.yaws, cfg.dynamics, x0=plan.x0)
    drawn = Disturbances(mass_scale=1.08, k_th_scale=0.97, wind_mean=(0.2, -0.1, 0.05), gust_std=0.1,
                         gust_time_constant=0.8, actuation_noise=(0.01, 0.05, 0.05, 0.05), delay_steps=2)
    rollout = fly(plan.x0, reference, cfg.dynamics, mpc=TrackingMPC.from_config(cfg.vehicle, cfg.mpc),
                  rng=episode_rng(11, 0), disturbances=drawn)
    assert rollout.status == "ok"
    mpc = TrackingMPC.from_config(cfg.vehicle, cfg.mpc)
    plant = ClosedLoopPlant(cfg.dynamics, mpc, len(reference.t) - 1, drawn, episode_rng(11, 0))
    assert plant.quadrotor.mass == rollout.vehicle["mass"] and plant.quadrotor.k_th == rollout.vehicle["k_th"]
    x = np.array(plan.x0, float)
    x[ATTITUDE] /= np.linalg.norm(x[ATTITUDE])
    for k in range(len(rollout.u)):
        command, _ = mpc.track(x, reference, k / cfg.control_hz)
        step = plant.apply(x, command)
        np.testing.assert_array_equal(step.u, rollout.u[k])
        np.testing.assert_array_equal(step.f_ext, rollout.f_ext[k])
        x = step.x
        np.testing.assert_array_equal(x, rollout.x[k + 1])
    assert np.abs(rollout.f_ext).max() > 0.2 and np.abs(rollout.u - rollout.u_command).max() > 0.01  # disturbed
