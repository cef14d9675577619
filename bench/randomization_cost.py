"""What per-episode gate placement and appearance randomization cost on top of rendering an episode.

In one process, on the same flown trajectories of a finished run (``--work``: its splat, gripper library and
``batch/trajectories``), each episode is rendered (`airvla_synth.episode.render_views`, the episodes
stage's code) three ways, alternating arm by arm so that a load change hits them alike: ``off`` (the room as
it is), ``gate_pose`` (the gate's Gaussians moved to a drawn pose first: `ObjectMover`, its selection made
once per splat and counted in the first episode) and ``appearance`` (a drawn look: the rig moved, the sensor
applied to every camera). Prints and writes seconds per frame and the episodes/hour they mean for the
rendering part (flight and encoding are the same in every arm).

    python bench/randomization_cost.py --work outputs/gate_left --frames 60 --json bench/results/randomization_cost.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from airvla_synth import episode as ep
from airvla_synth.appearance.look import draw_look, noise_rng
from airvla_synth.compositing.library import LIBRARY_FILE, load_library
from airvla_synth.config import load_config
from airvla_synth.export.schema import dataset_schema
from airvla_synth.randomize.plans import gate_move, gate_pose_draw
from airvla_synth.randomize.trajectory_files import read_attempt
from airvla_synth.render.api import set_threads
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.edit import ObjectMover
from airvla_synth.splats.ply import load_ply


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--config", default="gate_left")
    ap.add_argument("--frames", type=int, default=60, help="frames rendered per episode (its first ones)")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    set_threads(args.threads)
    config = load_config(args.config, [f"work_dir={args.work}"])
    spec = load_scene(config.scene)
    room = load_ply(args.work / "splat" / "splat.ply")
    library = load_library(args.work / "gripper_library" / LIBRARY_FILE)
    layout = dataset_schema(config.export, config.image_size)
    pose_cfg = dataclasses.replace(config.randomize.gate_pose, enabled=True)
    look_cfg = dataclasses.replace(config.randomize.appearance, enabled=True)
    trajs = [t for k in range(args.episodes * 3) if (t := read_attempt(args.work / "batch" / "trajectories", k))
             is not None and t.accepted][:args.episodes]
    seconds = {"off": 0.0, "gate_pose": 0.0, "appearance": 0.0}
    frames_total = 0
    mover = None
    ep.render_views(config.render, config.compositing, spec, room,  # warm up: compile and prepare
                    _first(ep.sample_frames(trajs[0].t, trajs[0].x, trajs[0].gripper_aperture,
                                            trajs[0].gripper_command, config.fps), 2), library, layout.image_sizes)
    for k, traj in enumerate(trajs):
        frames = _first(ep.sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command, config.fps),
                        args.frames)
        frames_total += len(frames)
        for arm in seconds:
            start = time.perf_counter()
            scene, gaussians, sensor = spec, room, None
            if arm == "gate_pose":
                if mover is None:
                    mover = ObjectMover(room, spec, "gate")
                gaussians = mover.moved(gate_move(gate_pose_draw(spec, pose_cfg, config.seed, k)))
            elif arm == "appearance":
                look = draw_look(look_cfg, config.seed, k)
                scene = look.rig_spec(spec)
                sensor = lambda cam, img, look=look, k=k: look.apply(img, noise_rng(config.seed, k, cam))  # noqa: E731
            ep.render_views(config.render, config.compositing, scene, gaussians, frames, library, layout.image_sizes,
                            sensor=sensor)
            seconds[arm] += time.perf_counter() - start
    frames_per_episode = frames_total / len(trajs)
    result = {"work": str(args.work), "episodes": len(trajs), "frames": frames_total, "threads": args.threads,
              "arms": {arm: {"ms_per_frame": round(1000 * s / frames_total, 1),
                             "render_episodes_per_hour": round(3600 / (s / len(trajs)), 1),
                             "relative_to_off": round(s / seconds["off"], 3)} for arm, s in seconds.items()},
              "frames_per_episode": frames_per_episode}
    print(json.dumps(result["arms"]))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


def _first(frames: ep.FrameStates, n: int) -> ep.FrameStates:
    return dataclasses.replace(frames, t=frames.t[:n], p=frames.p[:n], q=frames.q[:n], aperture=frames.aperture[:n],
                               command=frames.command[:n])


if __name__ == "__main__":
    sys.exit(main())
