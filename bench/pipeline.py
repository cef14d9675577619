"""Pipeline throughput: accepted episodes per hour for gate_left at 256 x 256 with 1 and 2 worker
processes, and where the time goes (trajectory, render, composite, encode + write, merge).

Each worker count runs the batch + merge stages in a fresh work folder (trajectories are flown,
nothing reused) on the same splat and gripper library, built once beforehand and not timed.
Ratios are against the first run of the same invocation (``--compare-overlap``: each worker count
without, then with the encoders started while the other cameras render, the episodes stage's
``encode_during_render``). ``--workers 0`` is the default's auto plan (`airvla_synth.batch.plan`), printed.
``--threads N`` sets ``batch.worker_threads`` for every row. Target: >= 1000 episodes/hour on 2 cores
(3 cameras, the procedural room).

The encode step (`write_shard`: the cameras' encoders, parquet, meta, stats, finalize) per frame is
printed next to the raw codec per frame measured in the same run: PyAV alone encoding the first
chosen episode's frames (decoded back from its shard), the three cameras concurrently as `write_shard`
encodes them (and one after another, for scale), with the codec options and thread count the workers
used (`bench/write_path.py`'s `raw_encode`). A frame is a dataset row (one image per camera).

``--tile PLY --gaussians N``: the scene splat is copies of PLY (e.g. a real capture) scaled into a
grid across the room until about N Gaussians (the render cost of a large real splat), imported through
the splat stage as ``run splat=<ply>`` would; ``--tile-order random`` stores it with its Gaussians in
random order first, as a splat trained by 3DGS / nerfstudio is stored.

    .venv/bin/python bench/pipeline.py            # 6 episodes per worker count
    .venv/bin/python bench/pipeline.py --quick    # 2 episodes, 1 and 2 workers
    .venv/bin/python bench/pipeline.py --quick --workers 2 --tile capture.ply --gaussians 1000000
    .venv/bin/python bench/pipeline.py --workers 2 --set export.vcodec=h264 export.preset=veryfast export.crf=23
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


def tiled_splat(source, count: int, lo: np.ndarray, hi: np.ndarray):
    """About ``count`` Gaussians: copies of ``source`` (its 2-98 % extent scaled to 80 % of a cell) on a
    grid of cells filling the room box [lo, hi] (world, m), one copy per cell."""
    from airvla_synth.splats.gaussians import Gaussians

    copies = max(1, int(round(count / len(source))))
    nz = 2 if copies >= 8 else 1
    nx = int(np.ceil(np.sqrt(copies / nz * (hi[0] - lo[0]) / (hi[1] - lo[1]))))
    ny = int(np.ceil(copies / nz / nx))
    cell = (hi - lo) / np.array([nx, ny, nz])
    a, b = np.percentile(source.means, [2, 98], axis=0)
    scale = 0.8 * float(np.min(cell / np.maximum(b - a, 1e-9)))
    centre = 0.5 * (a + b)
    parts = []
    for k in range(copies):
        i, j, m = k % nx, (k // nx) % ny, k // (nx * ny)
        offset = lo + (np.array([i, j, m]) + 0.5) * cell
        parts.append(((source.means - centre) * scale + offset, source.scales * scale))
    return Gaussians(np.concatenate([p[0] for p in parts]), np.tile(source.quats, (copies, 1)),
                     np.concatenate([p[1] for p in parts]), np.tile(source.opacities, copies),
                     np.tile(source.sh, (copies, 1, 1)))


def raw_codec_ms_per_frame(shard: Path, config, threads: int) -> tuple[float, float]:
    """(concurrent, sequential) ms per frame PyAV alone takes to encode ``shard``'s first episode (decoded
    back) with the export's codec options and ``threads`` threads each: the cameras concurrently, as
    `write_shard` encodes them, and one after another (`write_path.raw_encode`, the plain PyAV loop the
    write path's encoders run, without the write path around it)."""
    import av
    from write_path import raw_encode  # bench/write_path.py: one definition of the raw codec run

    from airvla_synth.export.lerobot import encoder_config

    images = {}
    for path in sorted(shard.rglob("*.mp4")):
        with av.open(str(path)) as container:
            images[path.parent.name] = np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
    frames = max(len(next(iter(images.values()))), 1)
    with tempfile.TemporaryDirectory() as folder:
        encoder = encoder_config(config.export)
        conc = raw_encode(images, Path(folder), encoder, config.fps, threads, concurrent=True)
        seq = raw_encode(images, Path(folder), encoder, config.fps, threads, concurrent=False)
    return 1000.0 * conc / frames, 1000.0 * seq / frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 episodes per worker count")
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--scene", default="gate_left")
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts, one row each; 0 = auto")
    parser.add_argument("--threads", type=int, default=0,
                        help="batch.worker_threads of every row (0 = cores / workers)")
    parser.add_argument("--keep", action="store_true", help="keep the work folders")
    parser.add_argument("--tile", type=Path, default=None, help="a PLY whose copies make the scene splat")
    parser.add_argument("--gaussians", type=int, default=1_000_000, help="with --tile: about this many Gaussians")
    parser.add_argument("--tile-order", choices=("copies", "random"), default="copies",
                        help="with --tile: the file holds the copies one after the other, or its Gaussians in random "
                             "order (as a trained splat is stored)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="config overrides for every row, e.g. --set export.vcodec=h264 export.preset=veryfast")
    parser.add_argument("--compare-overlap", action="store_true",
                        help="each worker count also with the encoders started after rendering (run first)")
    args = parser.parse_args()
    episodes = args.episodes or (2 if args.quick else 6)

    import lerobot.datasets.lerobot_dataset  # noqa: F401 - one-time import, not an episode's cost

    from airvla_synth.batch.plan import plan_workers
    from airvla_synth.config import load_config
    from airvla_synth.splats.ply import read_header
    from airvla_synth.stages.episodes import BatchPaths, episodes_stage, read_journal, shard_paths
    from airvla_synth.stages.gripper_library import gripper_library_stage, library_path
    from airvla_synth.stages.merge import merge_stage
    from airvla_synth.stages.report import EPISODE_STEPS, episode_step_seconds
    from airvla_synth.stages.splat import scene_splat_path

    root = Path(tempfile.mkdtemp(prefix="bench_pipeline_"))
    base = [f"resolution={args.resolution}", f"episodes={episodes}", *args.overrides]
    setup = load_config(args.scene, [*base, f"work_dir={root / 'setup'}"])
    t0 = time.perf_counter()
    splat = Path(scene_splat_path(setup))
    if args.tile is not None:
        from airvla_synth.scene.spec import load_scene
        from airvla_synth.splats.ply import load_ply, save_ply

        room = load_scene(setup.scene).room
        tiled = tiled_splat(load_ply(args.tile), args.gaussians, np.asarray(room.min), np.asarray(room.max))
        if args.tile_order == "random":   # as a trained 3DGS / nerfstudio file stores its Gaussians
            tiled = tiled.subset(np.random.default_rng(0).permutation(len(tiled)))
        ply = save_ply(tiled, root / "tiled.ply")
        # imported as `run splat=<ply>` imports it (the splat stage: validated, written in spatial order)
        splat = Path(scene_splat_path(load_config(args.scene, [*base, f"work_dir={root / 'import'}", f"splat={ply}"]),
                                      progress=False))
        print(f"scene splat: {len(tiled)} Gaussians, copies of {args.tile.name} across the room "
              f"({args.tile_order} order in the file), imported by the splat stage")
    library_dir = gripper_library_stage(setup, progress=False).path
    print(f"setup (splat + gripper library, not timed below): {time.perf_counter() - t0:.1f} s")

    rows = []
    runs = [(w, o) for w in args.workers for o in ((False, True) if args.compare_overlap else (True,))]
    for workers, overlap in runs:
        work = root / f"workers_{workers}_{'overlap' if overlap else 'after'}"
        work.mkdir()
        shutil.copytree(library_dir, work / "gripper_library")
        config = load_config(args.scene, [*base, f"work_dir={work}", f"splat={splat}", f"batch.workers={workers}",
                                          f"batch.worker_threads={args.threads}"])
        start = time.perf_counter()
        batch = episodes_stage(config, splat, library_path(gripper_library_stage(config, progress=False)),
                               workers=workers, progress=False, encode_during_render=overlap)
        t_batch = time.perf_counter() - start
        start = time.perf_counter()
        merge_stage(config, shard_paths(config, batch))
        t_merge = time.perf_counter() - start
        outcomes = read_journal(BatchPaths.of(config))
        chosen = batch.summary["chosen"]
        steps = episode_step_seconds(outcomes)
        steps["(external view)"] = sum(float(o.timings.get("render_external", 0.0)) for o in outcomes.values())
        frames = sum(outcomes[k].num_frames for k in chosen)
        encode_s = sum(float(outcomes[k].timings.get("encode", 0.0)) for k in chosen)
        plan = plan_workers(workers, args.threads, read_header(splat).element("vertex").count)
        threads = plan.threads
        raw_ms, seq_ms = raw_codec_ms_per_frame(shard_paths(config, batch)[0], config, threads)
        if workers == 0:
            print(f"auto: {batch.summary['plan']}")
        rows.append({"workers": workers or f"auto {plan.processes}", "overlap": overlap, "episodes": len(chosen),
                     "attempts": len(outcomes),
                     "batch_s": t_batch, "merge_s": t_merge, "steps": steps,
                     "eph": 3600.0 * len(chosen) / (t_batch + t_merge), "frames": frames, "threads": threads,
                     "write_ms": 1000.0 * encode_s / max(frames, 1), "raw_ms": raw_ms, "seq_ms": seq_ms})

    base_eph = rows[0]["eph"]
    steps = [*EPISODE_STEPS, "(external view)"]
    head = ["workers", "enc. overlap", "episodes", "attempts", "wall s", "ep/hour", "ratio",
            *[f"{s} s/ep" for s in steps], "merge s"]
    print(f"\n{args.scene} at {args.resolution} x {args.resolution}, {os.cpu_count()} cores "
          f"(per-episode steps: CPU-seconds per accepted episode, summed over workers)")
    print(" | ".join(f"{h:>14}" for h in head))
    for r in rows:
        n = max(r["episodes"], 1)
        cells = [r["workers"], "yes" if r["overlap"] else "no", r["episodes"], r["attempts"],
                 f"{r['batch_s'] + r['merge_s']:.1f}", f"{r['eph']:.0f}",
                 f"{r['eph'] / base_eph:.2f}x", *[f"{r['steps'][s] / n:.2f}" for s in steps],
                 f"{r['merge_s']:.1f}"]
        print(" | ".join(f"{c!s:>14}" for c in cells))
    print("\nencode + write per frame (chosen episodes, in the workers) vs raw codec per frame (PyAV alone, "
          "first chosen episode's frames, same options and threads, nothing else running; the three cameras "
          "concurrently as write_shard encodes them, and one after another)")
    for r in rows:
        print(f"  {r['workers']} worker(s), {r['threads']} encoder thread(s): write {r['write_ms']:.2f} ms/frame, "
              f"raw codec concurrent {r['raw_ms']:.2f} ms/frame (ratio {r['write_ms'] / r['raw_ms']:.2f}x), "
              f"one camera after another {r['seq_ms']:.2f} ms/frame (ratio {r['write_ms'] / r['seq_ms']:.2f}x) "
              f"({r['frames']} frames)")
    best = max(r["eph"] for r in rows)
    print(f"\nbest: {best:.0f} episodes/hour (target >= 1000 on 2 cores): {'MET' if best >= 1000 else 'NOT MET'}")
    print(json.dumps({"rows": rows}, default=float))
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
