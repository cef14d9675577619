"""Pipeline throughput: accepted episodes per hour for gate_left at 256 x 256 with 1 and 2 worker
processes, and where the time goes (trajectory, render, composite, encode, merge).

Each worker count runs the batch + merge stages in a fresh work folder (trajectories are flown,
nothing reused) on the same splat and gripper library, built once beforehand and not timed.
Ratios are against the 1-worker run of the same invocation. Target: >= 100 episodes/hour on
2 cores (10 s episodes, 3 cameras).

    .venv/bin/python bench/pipeline.py            # 6 episodes per worker count
    .venv/bin/python bench/pipeline.py --quick    # 2 episodes, 1 and 2 workers
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 episodes per worker count")
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--scene", default="gate_left")
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--keep", action="store_true", help="keep the work folders")
    args = parser.parse_args()
    episodes = args.episodes or (2 if args.quick else 6)

    import lerobot.datasets.lerobot_dataset  # noqa: F401 - one-time import, not an episode's cost

    from airvla_synth.config import load_config
    from airvla_synth.stages.episodes import BatchPaths, episodes_stage, read_journal, shard_paths
    from airvla_synth.stages.gripper_library import gripper_library_stage, library_path
    from airvla_synth.stages.merge import merge_stage
    from airvla_synth.stages.report import EPISODE_STEPS, episode_step_seconds
    from airvla_synth.stages.splat import scene_splat_path

    root = Path(tempfile.mkdtemp(prefix="bench_pipeline_"))
    base = [f"resolution={args.resolution}", f"episodes={episodes}"]
    setup = load_config(args.scene, [*base, f"work_dir={root / 'setup'}"])
    t0 = time.perf_counter()
    splat = Path(scene_splat_path(setup))
    library_dir = gripper_library_stage(setup, progress=False).path
    print(f"setup (splat + gripper library, not timed below): {time.perf_counter() - t0:.1f} s")

    rows = []
    for workers in args.workers:
        work = root / f"workers_{workers}"
        work.mkdir()
        shutil.copytree(library_dir, work / "gripper_library")
        config = load_config(args.scene, [*base, f"work_dir={work}", f"splat={splat}", f"batch.workers={workers}"])
        start = time.perf_counter()
        batch = episodes_stage(config, splat, library_path(gripper_library_stage(config, progress=False)),
                               workers=workers, progress=False)
        t_batch = time.perf_counter() - start
        start = time.perf_counter()
        merge_stage(config, shard_paths(config, batch))
        t_merge = time.perf_counter() - start
        outcomes = read_journal(BatchPaths.of(config))
        chosen = batch.summary["chosen"]
        steps = episode_step_seconds(outcomes)
        steps["(external view)"] = sum(float(o.timings.get("render_external", 0.0)) for o in outcomes.values())
        rows.append({"workers": workers, "episodes": len(chosen), "attempts": len(outcomes),
                     "batch_s": t_batch, "merge_s": t_merge, "steps": steps,
                     "eph": 3600.0 * len(chosen) / (t_batch + t_merge)})

    base_eph = rows[0]["eph"]
    steps = [*EPISODE_STEPS, "(external view)"]
    head = ["workers", "episodes", "attempts", "wall s", "ep/hour", "ratio", *[f"{s} s/ep" for s in steps], "merge s"]
    print(f"\n{args.scene} at {args.resolution} x {args.resolution}, {os.cpu_count()} cores "
          f"(per-episode steps: CPU-seconds per accepted episode, summed over workers)")
    print(" | ".join(f"{h:>14}" for h in head))
    for r in rows:
        n = max(r["episodes"], 1)
        cells = [r["workers"], r["episodes"], r["attempts"], f"{r['batch_s'] + r['merge_s']:.1f}", f"{r['eph']:.0f}",
                 f"{r['eph'] / base_eph:.2f}x", *[f"{r['steps'][s] / n:.2f}" for s in steps],
                 f"{r['merge_s']:.1f}"]
        print(" | ".join(f"{c!s:>14}" for c in cells))
    best = max(r["eph"] for r in rows)
    print(f"\nbest: {best:.0f} episodes/hour (target >= 100 on 2 cores): {'MET' if best >= 100 else 'NOT MET'}")
    print(json.dumps({"rows": rows}, default=float))
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
