"""Renderer throughput: frames/s of the cpu (numba) and torch backends, gsplat when CUDA exists.

Scenes are room-like: the procedural room splat of a scene (when `airvla_synth.splats.procedural`
is available) built with the requested count, else a synthetic surface cloud (flat
Gaussians on the walls, floor and a few boxes of a 6 x 5 x 3 m room). Cameras look around the room
from inside it, as the drone does.

    .venv/bin/python bench/render.py            # full table
    .venv/bin/python bench/render.py --quick    # 64/256 px, 10k/50k, fewer frames

Ratios are against the torch backend measured in the same run (same scene, same cameras).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("KMP_BLOCKTIME", "0")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from airvla_synth import geometry as geo  # noqa: E402
from airvla_synth.scene.cameras import Camera  # noqa: E402
from airvla_synth.splats.gaussians import Gaussians  # noqa: E402

ROOM_MIN = np.array([0.0, 0.0, 0.0])
ROOM_MAX = np.array([6.0, 5.0, 3.0])


def surface_cloud(n: int, seed: int = 0) -> Gaussians:
    """``n`` flat Gaussians on the inside of a room box and on three furniture boxes (world, metres)."""
    rng = np.random.default_rng(seed)
    boxes = [(ROOM_MIN, ROOM_MAX, True), (np.array([3.5, 2.0, 0.0]), np.array([4.7, 2.8, 0.75]), False),
             (np.array([2.0, 1.2, 0.0]), np.array([2.1, 3.8, 2.0]), False),
             (np.array([4.8, 3.4, 0.0]), np.array([5.2, 3.8, 0.4]), False)]
    faces = []
    for lo, hi, _inside in boxes:
        size = hi - lo
        for axis in range(3):
            for side in (0, 1):
                a, b = [k for k in range(3) if k != axis]
                faces.append((lo, hi, axis, side, size[a] * size[b]))
    areas = np.array([f[4] for f in faces])
    pick = rng.choice(len(faces), size=n, p=areas / areas.sum())
    means = np.empty((n, 3))
    normals = np.zeros((n, 3))
    for k, (lo, hi, axis, side, _) in enumerate(faces):
        sel = pick == k
        m = rng.uniform(lo, hi, size=(sel.sum(), 3))
        m[:, axis] = hi[axis] if side else lo[axis]
        means[sel] = m
        normals[sel, axis] = 1.0
    spacing = np.sqrt(areas.sum() / n)
    scales = np.stack([rng.uniform(0.6, 1.4, n) * spacing, rng.uniform(0.6, 1.4, n) * spacing,
                       np.full(n, 0.05 * spacing)], axis=1)
    # local z along the face normal, random spin about it
    z = normals
    x = np.cross(z, rng.normal(size=(n, 3)))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    quats = geo.rotmat_to_quat(np.stack([x, y, z], axis=2))
    tex = 0.5 + 0.35 * np.sin(means @ rng.normal(size=(3, 3)) * 3.0)
    colors = np.clip(tex + rng.normal(scale=0.08, size=(n, 3)), 0.02, 0.98)
    opac = rng.uniform(0.5, 0.99, n)
    return Gaussians.from_colors(means, quats, scales, opac, colors)


def room_scene(n: int, seed: int = 0) -> tuple[Gaussians, np.ndarray, np.ndarray, str]:
    """The procedural gate_left room built with ``n`` Gaussians (or, without H1's procedural
    module, a surface cloud), its room bounds (min, max) and a description."""
    try:
        from airvla_synth.scene.spec import load_scene
        from airvla_synth.splats.procedural import build_room_splat
    except ImportError:
        return surface_cloud(n, seed), ROOM_MIN, ROOM_MAX, "synthetic surface cloud"
    spec = load_scene("gate_left")
    spec = dataclasses.replace(spec, splat=dataclasses.replace(spec.splat, gaussians=max(n, 1000)))
    return build_room_splat(spec), np.asarray(spec.room.min), np.asarray(spec.room.max), "procedural gate_left"


def cameras(size: int, count: int, lo: np.ndarray, hi: np.ndarray) -> list[Camera]:
    """``count`` 90 deg HFOV cameras at 1.2 m height on an ellipse round the room centre, looking
    ahead and slightly down, as the drone's forward camera does."""
    c = 0.5 * (lo + hi)
    r = 0.25 * (hi - lo)
    out = []
    for k in range(count):
        a = 2 * np.pi * k / count
        eye = np.array([c[0] + r[0] * np.cos(a), c[1] + r[1] * np.sin(a), lo[2] + 1.2])
        target = eye + np.array([np.cos(a + 1.2), np.sin(a + 1.2), -0.25])
        out.append(Camera.from_fov(geo.look_at(eye, target), 90.0, size, size))
    return out


def fps(fn, cams: list[Camera], frames: int) -> float:
    """Frames/s of ``fn(camera)`` over ``frames`` calls cycling through ``cams`` (after one warm-up)."""
    fn(cams[0])  # warm-up (compile / allocate)
    t0 = time.perf_counter()
    for k in range(frames):
        fn(cams[k % len(cams)])
    return frames / (time.perf_counter() - t0)


def cpu_renderer(prep, size: int):
    """One-camera cpu-backend frame from prepared splat data (what `render_batch` does per camera)."""
    from airvla_synth.render import cpu as render_cpu

    bg = np.zeros(3)
    return lambda c: render_cpu.render_prepared(prep, c.T_CW, c.fx, c.fy, c.cx, c.cy, size, size, bg)


def torch_renderer(tensors, size: int):
    """One-camera torch-backend frame (no autograd) from tensors uploaded once."""
    import torch

    from airvla_synth.render import torch_raster as render_torch

    def frame(c: Camera):
        with torch.no_grad():
            return render_torch.rasterize(*tensors, torch.as_tensor(c.T_CW, dtype=torch.float32),
                                          torch.as_tensor(c.K, dtype=torch.float32), size, size)
    return frame


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short run: fewer sizes, counts and frames")
    ap.add_argument("--frames", type=int, default=None, help="frames per measurement")
    ap.add_argument("--no-torch", action="store_true", help="skip the torch backend (no ratio)")
    args = ap.parse_args()

    import numba
    import torch

    from airvla_synth.render import cpu as render_cpu
    from airvla_synth.render.api import gsplat_available, render_batch

    sizes = (64, 256) if args.quick else (64, 128, 256)
    counts = (10_000, 50_000) if args.quick else (10_000, 50_000, 200_000)
    frames = args.frames or (3 if args.quick else 8)
    max_threads = numba.config.NUMBA_NUM_THREADS
    threads = sorted({1, min(2, max_threads)})
    has_gsplat = gsplat_available()

    print(f"numba threads available: {max_threads}; torch threads: {torch.get_num_threads()}")
    header = f"{'N':>8} {'px':>5} " + " ".join(f"{f'cpu {t}t fps':>12}" for t in threads)
    header += f" {'torch fps':>10} {'cpu/torch':>10}" + (f" {'gsplat fps':>11}" if has_gsplat else "")
    print(header)
    results: dict = {}
    for n in counts:
        g, lo, hi, source = room_scene(n)
        prep = render_cpu.prepare(g)
        tg = [torch.as_tensor(a) for a in (g.means, g.quats, g.scales, g.opacities, g.sh)]
        for size in sizes:
            cams = cameras(size, frames, lo, hi)
            row = f"{n:>8} {size:>5} "
            best_cpu, tf = 0.0, None
            for t in threads:
                render_cpu.set_threads(t)
                f = fps(cpu_renderer(prep, size), cams, frames)
                best_cpu = max(best_cpu, f)
                results[(n, size, t)] = f
                row += f"{f:>12.1f} "
            render_cpu.set_threads(0)
            if args.no_torch:
                row += f"{'-':>10} {'-':>10}"
            else:
                tf = fps(torch_renderer(tg, size), cams, max(1, frames // 2))
                row += f"{tf:>10.2f} {best_cpu / tf:>9.1f}x"
            if has_gsplat:
                gf = len(cams) * fps(lambda c, cs=cams, g=g: render_batch(g, cs, backend="gsplat"), cams, frames)
                row += f" {gf:>11.1f}"
            results[(n, size, "torch")] = tf
            print(row, flush=True)
    print(f"scene: {source} (N = Gaussians built); cameras: 90 deg HFOV inside the room; "
          "cpu/torch uses the best cpu column; gsplat: batched render_batch over all cameras; "
          f"numba threading layer: {numba.threading_layer()}")
    key = (50_000, 256)
    if (*key, max(threads)) in results:
        f = results[(*key, max(threads))]
        print(f"target >= 10 fps at 256 px, 50k Gaussians, {max(threads)} threads: {f:.1f} fps "
              f"{'PASS' if f >= 10 else 'FAIL'}")
        if results.get((*key, "torch")):
            r = max(results[(*key, t)] for t in threads) / results[(*key, "torch")]
            print(f"target >= 8x the torch backend there: {r:.1f}x {'PASS' if r >= 8 else 'FAIL'}")


if __name__ == "__main__":
    main()
