"""Shard write path vs the raw codec: per frame, the time `write_shard` takes to encode an episode's
three cameras and finish a LeRobot shard, next to PyAV encoding the same frames alone, per codec;
with the bytes per frame and LeRobot's decode time per frame (pyav and torchcodec backends).

The frames are a real episode: one gate_left attempt flown, rendered (procedural room) and written by
the episodes stage (not timed), decoded back from its shard. A *frame* is a dataset row: one image of
each camera. "raw" is `export.video.encode_frames`, the plain PyAV loop the write path's encoders run (the
codec options LeRobot's ``RGBEncoderConfig.get_codec_options`` gives, as the write path uses), on the three
cameras concurrently, one thread each, as `write_shard` encodes them ("raw conc"), and one camera after
another ("raw seq", for scale); "write" is `airvla_synth.export.lerobot.write_shard` of the whole episode
(encoders, parquet, meta, stats, finalize, checks, rename). Each is the best of ``--reps`` runs, alternated.
Target: write / raw conc <= 1.5 (the fair ratio: the same concurrency on both sides).

    .venv/bin/python bench/write_path.py            # 3 reps, 1 encoder thread (the 2-worker setting)
    .venv/bin/python bench/write_path.py --threads 2 --reps 2
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("SVT_LOG", "1")

CODECS = (("libsvtav1", None, 30), ("h264", None, 30), ("h264", "veryfast", 30), ("h264", None, 23),
          ("h264", "veryfast", 23))
"""(vcodec, preset, crf) measured; preset None = LeRobot's (SVT-AV1 12, x264 medium). x264's crf scale is not
SVT-AV1's: crf 23 is about the same error as SVT-AV1's 30 (see the error column)."""


def rendered_episode(scene: str, resolution: int, root: Path):
    """(config, camera -> uint8 [F, H, W, 3]) of the first accepted attempt of ``scene``, rendered by the
    episodes stage and decoded back from its shard."""
    import av

    from airvla_synth.config import load_config
    from airvla_synth.export.schema import dataset_schema
    from airvla_synth.stages.episodes import episodes_stage, shard_paths
    from airvla_synth.stages.gripper_library import gripper_library_stage, library_path
    from airvla_synth.stages.splat import scene_splat_path

    config = load_config(scene, [f"resolution={resolution}", "episodes=1", f"work_dir={root}"])
    splat = Path(scene_splat_path(config, progress=False))
    batch = episodes_stage(config, splat, library_path(gripper_library_stage(config, progress=False)),
                           workers=1, progress=False)
    shard = shard_paths(config, batch)[0]
    keys = dataset_schema(config.export, config.image_size).keys
    images = {}
    for cam, key in keys.images.items():
        (path,) = sorted((shard / "videos" / key).rglob("*.mp4"))
        with av.open(str(path)) as container:
            images[cam] = np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
    return config, images


def raw_encode(images: dict[str, np.ndarray], folder: Path, encoder, fps: int, threads: int,
               concurrent: bool = True) -> float:
    """Seconds PyAV takes to encode each camera's frames to an mp4 (`export.video.encode_frames`, the plain
    PyAV loop, without the write path around it): the cameras concurrently, one Python thread each, as
    `write_shard` runs its encoders (``concurrent``), or one after another."""
    from airvla_synth.export.video import VideoSettings, encode_frames

    settings = VideoSettings.from_encoder(encoder, fps, threads)
    jobs = [(frames, folder / f"raw_{cam}.mp4") for cam, frames in images.items()]
    start = time.perf_counter()
    if concurrent:
        errors: list[BaseException] = []

        def run(frames: np.ndarray, path: Path) -> None:
            try:
                encode_frames(frames, path, settings)
            except BaseException as exc:  # noqa: BLE001 - re-raised below, in the caller's thread
                errors.append(exc)

        workers = [threading.Thread(target=run, args=job) for job in jobs]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        if errors:
            raise errors[0]
    else:
        for frames, path in jobs:
            encode_frames(frames, path, settings)
    return time.perf_counter() - start


def decode_ms_per_frame(shard: Path, backend: str, samples: int = 40) -> float:
    """Mean ms LeRobot's ``decode_video_frames`` takes for one frame at a random timestamp (all cameras);
    NaN when the backend cannot load (torchcodec needs FFmpeg's shared libraries on the library path)."""
    if backend == "torchcodec":
        try:
            import torchcodec.decoders  # noqa: F401
        except (ImportError, RuntimeError, OSError):
            return float("nan")
    from airvla_synth.export.lerobot_compat import decode_video_frames
    from airvla_synth.export.video import mp4_frame_count

    paths = sorted(shard.rglob("*.mp4"))
    rng = np.random.default_rng(0)
    total = 0.0
    for path in paths:
        n = mp4_frame_count(path)
        times = rng.integers(0, n, samples) / 10.0
        decode_video_frames(path, [float(times[0])], 1e-3, backend=backend)  # warm-up (opens the decoder)
        start = time.perf_counter()
        for t in times:
            decode_video_frames(path, [float(t)], 1e-3, backend=backend)
        total += time.perf_counter() - start
    return 1000.0 * total / samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="gate_left")
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1, help="encoder threads per camera")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--keep", action="store_true")
    args = parser.parse_args()

    import lerobot.datasets.lerobot_dataset  # noqa: F401 - one-time import, not a shard's cost

    from airvla_synth.export.lerobot import EpisodeData, encoder_config, open_dataset, write_shard
    from airvla_synth.export.schema import dataset_schema

    root = Path(tempfile.mkdtemp(prefix="bench_write_path_"))
    t0 = time.perf_counter()
    config, images = rendered_episode(args.scene, args.resolution, root / "render")
    n = len(next(iter(images.values())))
    layout = dataset_schema(config.export, config.image_size)
    feats = layout.features()
    rng = np.random.default_rng(1)
    state = rng.normal(size=(n, *feats[layout.keys.state]["shape"])).astype(np.float32)
    action = rng.normal(size=(n, *feats[layout.keys.action]["shape"])).astype(np.float32)
    episode = EpisodeData(images, state, action, "fly through the gate")
    sizes = ", ".join(f"{c} {v.shape[2]}x{v.shape[1]}" for c, v in images.items())
    print(f"episode: {n} frames ({sizes}), rendered in {time.perf_counter() - t0:.0f} s (not timed below)")

    rows = []
    for vcodec, preset, crf in CODECS:
        export = dataclasses.replace(config.export, vcodec=vcodec, preset=preset, crf=crf)
        encoder = encoder_config(export)
        raw, seq, write = [], [], []
        for rep in range(args.reps):
            folder = root / f"{vcodec}_{preset}_{crf}_{rep}"
            folder.mkdir()
            seq.append(raw_encode(images, folder, encoder, config.fps, args.threads, concurrent=False))
            raw.append(raw_encode(images, folder, encoder, config.fps, args.threads, concurrent=True))
            start = time.perf_counter()
            shard = write_shard(folder / "shard", [episode], export, config.resolution, config.fps,
                                encoder_threads=args.threads)
            write.append(time.perf_counter() - start)
        size = sum(p.stat().st_size for p in shard.rglob("*.mp4"))
        ds = open_dataset(shard, decode_backend="pyav")
        err = np.mean([np.abs(np.transpose(ds[int(k)][key].numpy(), (1, 2, 0)) * 255 - images[cam][k]).mean()
                       for k in np.linspace(0, n - 1, 8).astype(int) for cam, key in layout.keys.images.items()])
        rows.append({"codec": vcodec, "preset": str(encoder.preset), "crf": crf,
                     "raw": min(raw) / n, "seq": min(seq) / n, "write": min(write) / n,
                     "kb": size / n / 1e3, "pyav": decode_ms_per_frame(shard, "pyav"),
                     "torchcodec": decode_ms_per_frame(shard, "torchcodec"), "err": err})

    print(f"\n{args.scene} at {args.resolution} px, {os.cpu_count()} cores, {args.threads} encoder thread(s) per "
          f"camera, best of {args.reps}; per frame = one image of each of {len(images)} cameras")
    head = ["codec", "preset", "crf", "raw seq ms/fr", "raw conc ms/fr", "write ms/frame", "write/raw conc",
            "write/raw seq", "kB/frame", "dec pyav ms", "dec torchc. ms", "|err| /255"]
    print(" | ".join(f"{h:>14}" for h in head))
    for r in rows:
        cells = [r["codec"], r["preset"], r["crf"], f"{1000 * r['seq']:.2f}", f"{1000 * r['raw']:.2f}",
                 f"{1000 * r['write']:.2f}", f"{r['write'] / r['raw']:.2f}x", f"{r['write'] / r['seq']:.2f}x",
                 f"{r['kb']:.1f}", f"{r['pyav']:.2f}", f"{r['torchcodec']:.2f}", f"{r['err']:.2f}"]
        print(" | ".join(f"{c!s:>14}" for c in cells))
    worst = max(r["write"] / r["raw"] for r in rows)
    print(f"\nworst write / raw (concurrent, as write_shard): {worst:.2f}x (target <= 1.5): "
          f"{'MET' if worst <= 1.5 else 'NOT MET'}")
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
