"""Splat training speed: iterations per second of `airvla_synth.reconstruct.train.train_gaussians`.

Scene: the ci_tiny procedural room rendered (torch rasterizer) along the simulated walk-through
from the forward camera; the fit starts from a perturbed subset of the room's Gaussians, as from
COLMAP points. For each resolution it prints the training rate (forward + backward + Adam +
densification statistics, one view per iteration) and, as the baseline measured in the same run,
the forward-only render rate of the same splat, and their ratio. CUDA rows are added when a GPU
is present (torch backend on CUDA, and gsplat when installed).

    .venv/bin/python bench/train.py [--quick] [--gaussians N] [--iterations K]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from airvla_synth.config import load_config  # noqa: E402
from airvla_synth.reconstruct import train as tr  # noqa: E402
from airvla_synth.reconstruct.capture import walkthrough_body_poses  # noqa: E402
from airvla_synth.scene.cameras import CameraRig  # noqa: E402
from airvla_synth.scene.spec import load_scene  # noqa: E402
from airvla_synth.splats.procedural import build_room_splat  # noqa: E402


def _views(width: int, height: int, frames: int):
    config = load_config("ci_tiny")
    spec = load_scene("ci_tiny")
    room = build_room_splat(spec)
    rig = CameraRig.from_spec(spec.cameras)
    T_WB = walkthrough_body_poses(spec, config.walkthrough)[:frames]
    cams = rig.cameras_along("forward", T_WB, width, height)
    images = tr.render_training_views(room, cams, [0.0, 0.0, 0.0])
    return room, [tr.TrainView(f"{k:04d}", c, im) for k, (c, im) in enumerate(zip(cams, images, strict=True))]


def _init(room, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(room), size=min(n, len(room)), replace=False)
    return tr.init_gaussians_from_points(room.means[idx] + rng.normal(0, 0.01, (len(idx), 3)),
                                         room.colors[idx], 0.1, 3)


def _forward_rate(g, views, backend: str, device: str, repeats: int) -> float:
    tr.render_training_views(g, [views[0].camera], [0, 0, 0], backend, device)        # warm-up
    t0 = time.perf_counter()
    for k in range(repeats):
        tr.render_training_views(g, [views[k % len(views)].camera], [0, 0, 0], backend, device)
    if device == "cuda":
        torch.cuda.synchronize()
    return repeats / (time.perf_counter() - t0)


def _train_rate(init, views, backend: str, device: str, iterations: int) -> tuple[float, int]:
    cfg = load_config("ci_tiny", [f"train.backend={backend}", f"train.iterations={iterations}",
                                  "train.sh_degree=0", "train.densify.start=0",
                                  f"train.densify.stop={iterations + 1}",
                                  f"train.densify.every={iterations + 1}"]).train
    res = tr.train_gaussians(init, views, cfg, progress=False, device=device)
    return res.iterations / res.seconds, len(res.gaussians)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few iterations, for a smoke run")
    ap.add_argument("--gaussians", type=int, default=3000)
    ap.add_argument("--iterations", type=int, default=None)
    args = ap.parse_args()
    iters = args.iterations or (6 if args.quick else 40)
    torch.set_num_threads(os.cpu_count() or 1)
    rows = []
    targets = [("torch", "cpu")]
    if torch.cuda.is_available():
        targets.append(("torch", "cuda"))
        if tr.training_backend("auto")[0] == "gsplat":
            targets.append(("gsplat", "cuda"))
    for width, height in ((64, 48), (128, 96)):
        room, views = _views(width, height, 8 if args.quick else 24)
        init = _init(room, args.gaussians)
        for backend, device in targets:
            fwd = _forward_rate(init, views, backend, device, max(3, iters // 2))
            rate, n = _train_rate(init, views, backend, device, iters)
            rows.append((f"{width}x{height}", backend, device, n, rate, fwd, rate / fwd))
    print(f"{'size':>8} {'backend':>8} {'device':>6} {'gaussians':>9} {'train it/s':>10} "
          f"{'render/s':>9} {'train/render':>12}")
    for size, backend, device, n, rate, fwd, ratio in rows:
        print(f"{size:>8} {backend:>8} {device:>6} {n:>9d} {rate:>10.2f} {fwd:>9.2f} {ratio:>12.3f}")
    print(f"({torch.get_num_threads()} CPU threads; {iters} iterations per row; one view per iteration)")


if __name__ == "__main__":
    main()
