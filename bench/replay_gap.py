"""Open-loop replay of a finished run's episodes in several dataset schemas: the largest position gap to the flown
path, median and worst over the episodes.

    .venv/bin/python bench/replay_gap.py --config gate_left --work <finished run> [--schema delta absolute matched]

For each dataset episode of ``<work>/dataset`` (its attempt, from the synthesis table) the actions are made from
the attempt's trajectory file by the export's own mapping (`DatasetSchema.state_and_action` over the executed
frame commands, what the episodes stage writes) in the schema asked for, then flown open loop in a state-only
`AirvlaEnv` from the attempt's start (its plan, plant and disturbances drawn again), as
``airvla-synth evaluate policy=replay`` flies a dataset's own actions. Schemas: ``delta`` and ``absolute`` (the
default layout, ``export.action``) and ``matched`` (a LeRobot teleoperation dataset written here with
state / action x, y, z, roll, pitch, yaw, gripper and absolute actions, ``export.match``). Nothing is rendered.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def matched_overrides(root: Path) -> list[str]:
    """A teleoperation dataset (the tests' `write_teleop_dataset`, absolute actions) and the overrides that match it."""
    sys.path.insert(0, str(REPO / "tests"))
    from conftest import FRONT, WRIST, write_teleop_dataset

    path = write_teleop_dataset(root / "teleop", "absolute", height=24, width=40, episodes=1, frames=12,
                                cameras=(FRONT, WRIST))
    return [f"export.match={path}", f"export.cameras.forward={FRONT}", f"export.cameras.downward={WRIST}",
            "export.cameras.external=null"]


def replay_gaps(config_name: str, work: Path, overrides: list[str]) -> dict:
    from airvla_synth import episode as ep
    from airvla_synth.config import load_config
    from airvla_synth.export.lerobot import read_synthesis_table
    from airvla_synth.randomize.trajectory_files import read_attempt
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.sim.assets import SimAssets
    from airvla_synth.sim.env import AirvlaEnv
    from airvla_synth.stages.episodes import BatchPaths

    config = load_config(config_name, [f"work_dir={work}", *overrides])
    env = AirvlaEnv(config, SimAssets(load_scene(config.scene_dir)), observe_images=False)
    layout = env.schema
    table = read_synthesis_table(work / "dataset").sort_values("episode_index")
    gaps, clips, outcomes = [], 0, {}
    start = time.perf_counter()
    for attempt in table["attempt_index"]:
        traj = read_attempt(BatchPaths.of(config).trajectories, int(attempt))
        frames = ep.sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command, config.fps,
                                  setpoint=traj.setpoint)
        _, actions = layout.state_and_action(frames.p, frames.q, frames.aperture, frames.command,
                                             setpoint=frames.setpoint)
        env.reset(seed=int(attempt))
        info = {}
        for a in actions[:-1]:
            _, _, terminated, truncated, info = env.step(a)
            if terminated or truncated:
                break
        n = min(len(env.path), len(traj.x))
        gaps.append(float(np.max(np.linalg.norm(env.path[:n] - traj.x[:n, :3], axis=1))))
        clips += int(info.get("command_clips", 0))
        outcomes[info.get("outcome")] = outcomes.get(info.get("outcome"), 0) + 1
    g = np.asarray(gaps)
    return {"schema": layout.describe(), "episodes": len(g), "median_gap_m": float(np.median(g)),
            "worst_gap_m": float(g.max()), "replay_command_clips": clips, "outcomes": outcomes,
            "seconds": round(time.perf_counter() - start, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="gate_left")
    parser.add_argument("--work", type=Path, required=True, help="a finished run's work folder")
    parser.add_argument("--schema", nargs="+", default=["delta", "absolute", "matched"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.schema:
            overrides = {"delta": ["export.action=delta"], "absolute": ["export.action=absolute"]}.get(name)
            if overrides is None:
                overrides = matched_overrides(Path(tmp))
            print(json.dumps({"name": name, **replay_gaps(args.config, args.work, overrides)}), flush=True)


if __name__ == "__main__":
    main()
