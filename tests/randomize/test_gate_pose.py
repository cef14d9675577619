"""Per-episode gate placement (``randomize.gate_pose``): draws, the course moving with the gate, the checks
in the placed scene, the logs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from airvla_synth.config import load_config
from airvla_synth.dynamics.state import POSITION
from airvla_synth.errors import InputError
from airvla_synth.randomize.acceptance import check_path
from airvla_synth.randomize.attempt import draw_attempt, reference_for
from airvla_synth.randomize.plans import gate_pose_draw, placed_scene
from airvla_synth.randomize.trajectory_files import episode_stem, read_attempt
from airvla_synth.scene.spec import load_scene
from airvla_synth.stages.trajectories import trajectories_stage


def placed_config(name="gate_left", **pose):
    config = load_config(name)
    gp = dataclasses.replace(config.randomize.gate_pose, enabled=True, **pose)
    return dataclasses.replace(config, randomize=dataclasses.replace(config.randomize, gate_pose=gp))


def test_draws_stay_in_their_box_and_on_their_own_stream():
    config = placed_config()
    spec = load_scene("gate_left")
    cfg = config.randomize.gate_pose
    poses = [gate_pose_draw(spec, cfg, 3, k) for k in range(300)]
    off = np.array([p["offset"] for p in poses])
    assert np.all(np.abs(off) <= np.asarray(cfg.position) + 1e-12) and np.all(off.std(0)[1:] > 0.2 * np.asarray(
        cfg.position)[1:])
    assert max(abs(p["yaw_deg"]) for p in poses) <= cfg.yaw_deg
    assert gate_pose_draw(spec, load_config("gate_left").randomize.gate_pose, 3, 0) is None
    front = gate_pose_draw(spec, dataclasses.replace(cfg, region="front"), 3, 0)
    r = cfg.regions["front"]
    assert all(lo <= v <= hi for v, lo, hi in zip(front["offset"], r.offset_min, r.offset_max, strict=True))
    # the plan's own draws are those of the run without placement
    base, _, _ = draw_attempt(load_config("gate_left").attempt, spec, 5)
    placed, _, _ = draw_attempt(config.attempt, spec, 5)
    for key in ("x0_position_delta", "goal_height", "after_gate_delta", "crossing_offset", "side", "goal"):
        assert np.array_equal(np.asarray(getattr(base, key)), np.asarray(getattr(placed, key))), key


def test_the_course_moves_with_the_gate_and_the_checks_use_the_moved_gate():
    config = placed_config(region="left")  # 0.6-1.0 m to the side: no path through it clears the scene's gate
    spec = load_scene("gate_left")
    for k in range(4):
        plan, _, _ = draw_attempt(config.attempt, spec, k)
        pose = plan.gate_pose
        assert pose is not None and plan.draws()["gate_pose"] == pose
        placed = placed_scene(spec, pose)
        assert placed.gate.center == pose["center"] and placed.gate.yaw_deg == pose["gate_yaw_deg"]
        # the crossing lies in the moved gate's opening, the goal stays with the object
        local = placed.gate.to_gate(plan.crossing_point)
        assert abs(local[0]) < 1e-9 and abs(local[1]) < placed.gate.half_width
        assert np.allclose(plan.goal[:2], spec.object.reference_point[:2])
        after_local = placed.gate.to_gate(np.asarray(plan.after_gate) - plan.after_gate_delta)
        assert np.allclose(after_local, spec.gate.to_gate(spec.course.after_gate), atol=1e-9)
        # the reference passes the moved gate; judged against the scene's gate it is not clear
        path = reference_for(plan, config.dynamics).x[:, POSITION]
        assert check_path(placed, path, config.vehicle, config.randomize).accepted
        assert not check_path(spec, path, config.vehicle, config.randomize).accepted


def test_seed_flights_and_placement_do_not_mix(tmp_path):
    config = placed_config("ci_tiny")
    spec = load_scene("ci_tiny")
    attempt = dataclasses.replace(config.attempt, seeds=None)
    with pytest.raises(InputError, match="randomize.gate_pose.enabled"):
        draw_attempt(attempt, spec, 0, flights=(object(),))


def test_the_stage_logs_each_episode_gate(tmp_path):
    config = load_config("ci_tiny", [f"work_dir={tmp_path}", "episodes=2", "randomize.gate_pose.enabled=true",
                                     "randomize.recovery_prob=0"])
    result = trajectories_stage(config, progress=False)
    record = json.loads(episode_stem(result.path, 0).with_suffix(".json").read_text())
    pose = record["draws"]["gate_pose"]
    assert len(pose["center"]) == 3 and pose["region"] is None
    traj = read_attempt(result.path, 0)
    assert traj.synthesis["gate_center"] == pose["center"] and traj.synthesis["gate_yaw_deg"] == pose["gate_yaw_deg"]
    assert (result.path / "trajectories.png").is_file()
