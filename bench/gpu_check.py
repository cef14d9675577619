"""GPU checks of the gsplat backend (run by bench/gpu.sh on a CUDA machine).

1. gsplat renders equal the cpu backend's: PSNR >= 40 dB on the ci_tiny procedural room and on the
   real guitar splat (256 px, cameras of `bench/render.py`);
2. one short splat training run on gsplat (`airvla_synth.reconstruct.train.train_gaussians` on the
   ci_tiny room's forward views, ``train.backend=gsplat``), timed;
3. ``--write-room PATH`` saves the ci_tiny procedural room as a PLY (the splat gpu.sh's episode runs on).

Exit status: 0 all checks pass, 1 a check failed, 2 no CUDA device (or no gsplat) here.

    .venv/bin/python bench/gpu_check.py [--splats DIR] [--iterations K] [--write-room PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import render as render_bench  # noqa: E402  # bench/render.py: the scenes and cameras of the render bench

from airvla_synth.render.api import render_batch  # noqa: E402
from airvla_synth.scene.cameras import Camera  # noqa: E402
from airvla_synth.splats.gaussians import Gaussians  # noqa: E402

MIN_PSNR_DB = 40.0
NO_CUDA_EXIT = 2


def backend_psnrs(g: Gaussians, cameras: list[Camera], backend: str, reference: str = "cpu",
                  background=(0.0, 0.0, 0.0)) -> list[float]:
    """PSNR (dB) of ``backend``'s rgb against ``reference``'s, per camera."""
    ours = render_batch(g, cameras, backend=backend, background=background)
    ref = render_batch(g, cameras, backend=reference, background=background)
    return [render_bench.psnr(a.rgb, b.rgb) for a, b in zip(ours, ref, strict=True)]


def renders_agree(values: list[float], min_psnr_db: float = MIN_PSNR_DB) -> bool:
    """The verdict on `backend_psnrs`' values: every camera's PSNR at least ``min_psnr_db``."""
    return len(values) > 0 and min(values) >= min_psnr_db


def cuda_status() -> str | None:
    """None when torch sees a CUDA device and gsplat is importable, else why not (one line)."""
    try:
        import torch  # lazy: only here to ask for CUDA
    except ImportError:
        return "torch is not installed"
    if not torch.cuda.is_available():
        return "no CUDA device present (torch.cuda.is_available() is False)"
    try:
        import gsplat  # noqa: F401  # lazy: the optional CUDA extra
    except ImportError as e:
        return f"gsplat is not importable ({e}); pip install -e '.[gsplat]'"
    return None


def ci_tiny_room() -> tuple[Gaussians, list[Camera]]:
    """The ci_tiny procedural room and 4 cameras inside it (256 px, `bench/render.py`'s layout)."""
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.procedural import build_room_splat

    spec = load_scene("ci_tiny")
    cams = render_bench.room_cameras(np.asarray(spec.room.min, float), np.asarray(spec.room.max, float), 256, 4)
    return build_room_splat(spec), cams


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--splats", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data" / "splats",
                    help="folder with guitar.compressed.ply")
    ap.add_argument("--iterations", type=int, default=300, help="training iterations of the timed run")
    ap.add_argument("--write-room", type=Path, default=None, help="save the ci_tiny procedural room PLY here")
    args = ap.parse_args(argv)

    if args.write_room is not None:
        from airvla_synth.splats.ply import save_ply

        save_ply(ci_tiny_room()[0], args.write_room)
        print(f"wrote {args.write_room}")
    why = cuda_status()
    if why is not None:
        print(f"gpu_check: skipped: {why}; the gsplat checks need CUDA (exit {NO_CUDA_EXIT})")
        return NO_CUDA_EXIT

    import torch  # lazy: CUDA present (checked above)

    print(f"device: {torch.cuda.get_device_name(0)}")
    failed = []
    scenes = [("ci_tiny procedural room", *ci_tiny_room())]
    guitar = args.splats / "guitar.compressed.ply"
    if guitar.exists():
        from airvla_synth.splats.ply import load_ply

        s = render_bench.object_scene("guitar", load_ply(guitar), 256, 4)
        scenes.append(("real guitar splat", s.gaussians, s.cameras))
    else:
        print(f"FAIL: {guitar} not found (the real-splat check needs it; --splats DIR)")
        failed.append("guitar splat missing")
    for name, g, cams in scenes:
        values = backend_psnrs(g, cams, "gsplat")
        ok = renders_agree(values)
        print(f"{'PASS' if ok else 'FAIL'}: gsplat vs cpu on {name} ({len(g)} Gaussians, 256 px): "
              f"PSNR {', '.join(f'{v:.1f}' for v in values)} dB (>= {MIN_PSNR_DB:.0f})")
        if not ok:
            failed.append(name)

    import train as train_bench  # bench/train.py: views and init of its timed runs

    room, views = train_bench._views(128, 96, 24)
    init = train_bench._init(room, 3000)
    t0 = time.perf_counter()
    rate, n = train_bench._train_rate(init, views, "gsplat", "cuda", args.iterations)
    print(f"PASS: gsplat training, {args.iterations} iterations at 128 x 96 ({len(init)} -> {n} Gaussians): "
          f"{rate:.1f} it/s, {time.perf_counter() - t0:.1f} s")
    if failed:
        print(f"gpu_check: FAILED: {', '.join(failed)}")
        return 1
    print("gpu_check: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
