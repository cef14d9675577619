"""Renderer throughput: the cpu (numba) kernel before and after issue 13, on real-scale splats.

Rows (256 px unless --size): the procedural gate_left room (the scene the pipeline renders), the real
guitar (90,854 Gaussians) and donut (45,624) splats, and the guitar tiled into a room of ~0.5M and
~1M Gaussians (rotated copies on a floor grid; the cameras stand inside that room and look round it
horizontally, as the drone's forward camera does). Each row times the frozen old kernel
(`bench/render_baseline_kernel.py`) and the current one (`airvla_synth/render/cpu.py`) on the same
cameras with 1 and 2 numba threads, and checks the two images agree (PSNR, dB). The torch backend is
timed on the procedural room only (a ratio), gsplat (single camera and batched) when CUDA exists.

A second table times each row's cameras rendered one after another at one thread count, as
`render_batch` renders an episode's frames, on 1 and 2 threads taking turns batch by batch (the
first table changes the thread count from one render to the next).

Two rows where the room fills the view (not with --quick): the guitar copied on a grid filling the
gate_left room box until ~1M Gaussians (`bench/pipeline.py`'s ``--tile``, the splat ``run splat=<ply>``
renders), seen (a) from `room_cameras` inside the room looking across it and (b) by the drone's forward
camera along the gate_left course (start -> gate -> after the gate, `stages.preview.course_poses`), as
an episode renders it. ``--only TEXT`` times only the rows whose name holds TEXT.

``--phases`` prints, per row, the new kernel's ms per phase at 1 and 2 threads and how evenly its tiles
split between two threads (`tile_balance`: each tile rasterized alone, the two-thread work queue replayed
over those times). After the table, the first ~1M row times `render()` called once per camera against one
`render_batch` (`print_single_calls`), and per camera `render()` against the kernel alone on the kept data,
with the cost of the change check every call makes (`airvla_synth.render.cache.splat_digest`).

The "ord" columns time the current kernel on the same splat in the order the splat stage writes an
imported PLY (`airvla_synth.splats.order`, Morton order of the means): what the pipeline renders. The
"guitar x11 shuffled" row is the ~1M room with its Gaussians in random order, as a splat trained by
3DGS / nerfstudio is stored (the order its points were made in), before and after that reordering.

    .venv/bin/python bench/render.py              # full table (< 5 min on 2 cores)
    .venv/bin/python bench/render.py --quick      # fewer frames, no 1M row
    .venv/bin/python bench/render.py --splats DIR # where guitar.compressed.ply / donut.ply are
    .venv/bin/python bench/render.py --phases     # the new kernel's ms per phase, 1 and 2 threads

The development machine is 2 vCPUs of a shared host whose second vCPU comes and goes: the "host"
column is a pure compute loop's two-thread speed-up (`host_scaling`) just before and just after the
row (the smaller; about 2.0 with both there), and the two-thread scaling target is printed for every
row and for the rows whose host check was >= `HOST_FREE` on both sides.

Real splats are looked for in ``--splats`` (default: ``../shared/data/splats`` next to the
repository); missing ones are reported and their rows skipped.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("KMP_BLOCKTIME", "0")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterable, Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from airvla_synth import geometry as geo  # noqa: E402
from airvla_synth.scene.cameras import Camera  # noqa: E402
from airvla_synth.splats.gaussians import Gaussians  # noqa: E402

DEFAULT_SPLATS = Path(__file__).resolve().parents[2] / "shared" / "data" / "splats"


@dataclasses.dataclass
class BenchScene:
    """A splat and the cameras it is timed from (world frame)."""

    name: str
    gaussians: Gaussians
    cameras: list[Camera]


def procedural_room(n: int, size: int, count: int) -> BenchScene:
    """The procedural gate_left room with ``n`` Gaussians seen from `room_cameras`."""
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.procedural import build_room_splat

    spec = load_scene("gate_left")
    spec = dataclasses.replace(spec, splat=dataclasses.replace(spec.splat, gaussians=max(n, 1000)))
    g = build_room_splat(spec)
    cams = room_cameras(np.asarray(spec.room.min, float), np.asarray(spec.room.max, float), size, count)
    return BenchScene(f"procedural gate_left {len(g) // 1000}k", g, cams)


def room_cameras(lo: np.ndarray, hi: np.ndarray, size: int, count: int) -> list[Camera]:
    """``count`` 90 deg HFOV cameras in the room box (lo, hi) (world, m) at 1.2 m height (at most
    the box's middle) on an ellipse round its centre, looking ahead and slightly down."""
    c, r = 0.5 * (lo + hi), 0.25 * (hi - lo)
    cams = []
    for k in range(count):
        a = 2 * np.pi * k / count
        eye = np.array([c[0] + r[0] * np.cos(a), c[1] + r[1] * np.sin(a), min(lo[2] + 1.2, c[2])])
        target = eye + np.array([np.cos(a + 1.2), np.sin(a + 1.2), -0.25])
        cams.append(Camera.from_fov(geo.look_at(eye, target), 90.0, size, size))
    return cams


def object_scene(name: str, g: Gaussians, size: int, count: int) -> BenchScene:
    """A real object splat seen from ``count`` 60 deg HFOV cameras orbiting it at 2.2x the radius
    holding 90 % of its means, 20 deg above its centre, looking at it."""
    c = np.median(g.means, axis=0)
    radius = float(np.percentile(np.linalg.norm(g.means - c, axis=1), 90))
    cams = []
    for k in range(count):
        a = 2 * np.pi * k / count
        d = np.array([np.cos(a) * np.cos(0.35), np.sin(a) * np.cos(0.35), np.sin(0.35)])
        cams.append(Camera.from_fov(geo.look_at(c + 2.2 * radius * d, c), 60.0, size, size))
    return BenchScene(f"{name} {len(g) // 1000}k", g, cams)


def tiled_room(name: str, g: Gaussians, copies: int, size: int, count: int, seed: int = 0) -> BenchScene:
    """``copies`` of ``g``, each turned by a random yaw about its centre, on a floor grid spaced by the
    splat's extent (a room full of objects); ``count`` 90 deg HFOV cameras at the grid centre, at the
    objects' height, looking round it horizontally (slightly down)."""
    rng = np.random.default_rng(seed)
    c = np.median(g.means, axis=0)
    span = np.percentile(g.means, 95, axis=0) - np.percentile(g.means, 5, axis=0)
    pitch = 1.3 * max(span[0], span[1])
    side = int(np.ceil(np.sqrt(copies)))
    parts = []
    for k in range(copies):
        yaw = rng.uniform(0, 2 * np.pi)
        place = np.array([(k % side) * pitch, (k // side) * pitch, 0.0])
        R = geo.quat_to_rotmat(geo.quat_from_axis_angle([0.0, 0.0, 1.0], yaw))
        T = geo.make_transform(R, place + c - R @ c)
        parts.append(g.transformed(T))
    room = Gaussians.concatenate(parts)
    centre = c + np.array([0.5 * (side - 1) * pitch, 0.5 * (np.ceil(copies / side) - 1) * pitch, 0.0])
    cams = []
    for k in range(count):
        a = 2 * np.pi * k / count + 0.3
        eye = centre + np.array([0.25 * pitch * np.cos(a), 0.25 * pitch * np.sin(a), 0.0])
        target = eye + np.array([np.cos(a + 1.0), np.sin(a + 1.0), -0.15])
        cams.append(Camera.from_fov(geo.look_at(eye, target), 90.0, size, size))
    return BenchScene(f"{name} x{copies} {len(room) / 1e6:.2f}M", room, cams)


def fps(fn: Callable[[Camera], object], cams: list[Camera], frames: int) -> float:
    """Frames/s of ``fn(camera)`` over ``frames`` calls cycling through ``cams`` (after one warm-up)."""
    fn(cams[0])
    t0 = time.perf_counter()
    for k in range(frames):
        fn(cams[k % len(cams)])
    return frames / (time.perf_counter() - t0)


def paired_fps(fns: dict, cams: list[Camera], rounds: int, seed: int = 0) -> dict:
    """Frames/s of each renderer in ``fns`` over ``cams``: every camera is rendered by each renderer in
    turn, ``rounds`` times, and each (renderer, camera) keeps its fastest wall time, so a load spike
    on a shared machine hits the renderers alike and a spike in one round is discarded. The turn
    order is drawn afresh (seeded) for each camera of each round, so each renderer follows every other
    one about equally often (a turn order rotated from camera to camera would keep each renderer's
    successor, whose arrays have just taken the cache)."""
    for fn in fns.values():
        fn(cams[0])  # warm-up (compile, scratch arrays)
    names = list(fns)
    rng = np.random.default_rng(seed)
    best = {name: [float("inf")] * len(cams) for name in fns}
    for _ in range(rounds):
        for k, cam in enumerate(cams):
            for i in rng.permutation(len(names)):
                name = names[i]
                t0 = time.perf_counter()
                fns[name](cam)
                best[name][k] = min(best[name][k], time.perf_counter() - t0)
    return {name: len(cams) / sum(times) for name, times in best.items()}


def batch_fps(kernel, prep, cams: list[Camera], size: int, rounds: int) -> dict[int, float]:
    """Frames/s of all of ``cams`` rendered one after another at one thread count, as `render_batch`
    renders an episode's frames, on 1 and on 2 threads. The table above changes the thread count
    from one render to the next (each camera is rendered by every (renderer, threads) in turn); here
    it stays while a batch runs. The two thread counts take turns in each round (a seeded order), and
    each keeps its fastest round."""
    frame = {threads: kernel_renderer(kernel, prep, size, threads) for threads in (1, 2)}

    def batch(threads: int) -> None:
        for c in cams:
            frame[threads](c)

    batch(1)
    batch(2)   # warm-up (scratch arrays of both thread counts)
    best = {1: float("inf"), 2: float("inf")}
    rng = np.random.default_rng(1)
    for _ in range(rounds):
        for threads in rng.permutation([1, 2]):
            t0 = time.perf_counter()
            batch(int(threads))
            best[int(threads)] = min(best[int(threads)], time.perf_counter() - t0)
    kernel.set_threads(0)
    return {threads: len(cams) / t for threads, t in best.items()}


def load_average() -> str:
    """The machine's load average over 1, 5 and 15 minutes (runnable processes), printed with the tables."""
    return ", ".join(f"{v:.1f}" for v in os.getloadavg())


HOST_FREE = 1.8
"""A host check at or above this: both of the machine's vCPUs were there (about 2.0 on two free cores)."""


def print_scaling_target(label: str, ratios: dict[str, float], hosts: dict[str, float]) -> None:
    """The two-thread scaling target (>= 1.6x) over ``ratios`` (2t/1t per row), and again over the rows
    whose host check (``hosts``) was >= `HOST_FREE` before and after (both vCPUs there)."""
    if not ratios:
        return
    worst = min(ratios.values())
    print(f"target two-thread scaling >= 1.6x, {label} (worst row): {worst:.2f}x {'PASS' if worst >= 1.6 else 'FAIL'}")
    free = [r for name, r in ratios.items() if hosts[name] >= HOST_FREE]
    if free:
        print(f"  among the {len(free)} of {len(ratios)} rows with the host check >= {HOST_FREE}x before and after "
              f"(both vCPUs there): worst {min(free):.2f}x")


def host_scaling() -> float:
    """Two-thread over one-thread speed of a pure compute loop (independent fused multiply-adds, no
    memory traffic): about 2.0 when this machine's two vCPUs run on two free cores, near 1.0 when
    they share one (a loaded host). Printed before and after the table, to read its 2t/1t columns by."""
    import numba

    from airvla_synth.render.cpu import set_threads

    @numba.njit(parallel=True, fastmath=True, cache=False)
    def work(n, pieces):
        out = np.zeros(pieces)
        for t in numba.prange(pieces):
            a = np.full(64, 1.0 + t * 1e-9)
            for _ in range(n):
                for k in range(64):
                    a[k] = a[k] * 0.9999999 + 1e-7
            out[t] = a.sum()
        return out.sum()

    before = numba.get_num_threads()
    work(10, 4)
    best = {}
    for t in (1, 2, 1, 2):
        set_threads(t)
        t0 = time.perf_counter()
        work(200_000, 16)
        best[t] = min(best.get(t, float("inf")), time.perf_counter() - t0)
    set_threads(before)
    return best[1] / best[2]


def kernel_renderer(kernel, prep, size: int, threads: int | None = None) -> Callable[[Camera], tuple]:
    """One-camera frame of ``kernel`` (the cpu module or the frozen baseline) from its prepared data,
    on ``threads`` numba threads when given (set before each frame, so that renderers with different
    thread counts can take turns)."""
    from airvla_synth.render.cpu import set_threads

    bg = np.zeros(3)

    def frame(c: Camera) -> tuple:
        if threads is not None:
            set_threads(threads)
        return kernel.render_prepared(prep, c.T_CW, c.fx, c.fy, c.cx, c.cy, size, size, bg)
    return frame


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR (dB) of two images with values in [0, 1] (clipped to it; inf when equal)."""
    if np.shape(a) != np.shape(b):
        raise ValueError(f"images of different shapes {np.shape(a)} and {np.shape(b)}")
    mse = float(np.mean((np.clip(np.asarray(a, float), 0, 1) - np.clip(np.asarray(b, float), 0, 1)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def room_filling_scenes(g: Gaussians, size: int, count: int, gaussians: int = 1_000_000) -> Iterator[BenchScene]:
    """Copies of ``g`` on a grid filling the gate_left room box until about ``gaussians``
    (`pipeline.tiled_splat`, in the splat stage's order as ``run splat=<ply>`` stores it), seen (a) by
    `room_cameras` inside the room looking across it, (b) by the forward camera along the gate_left
    course (``count`` body poses from the start through the gate to the after-gate point)."""
    from pipeline import tiled_splat  # bench/pipeline.py: the --tile room of its 1M rows

    from airvla_synth.scene.cameras import CameraRig, ImageSize
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.order import in_spatial_order
    from airvla_synth.stages.preview import course_poses

    spec = load_scene("gate_left")
    lo, hi = np.asarray(spec.room.min, float), np.asarray(spec.room.max, float)
    room = in_spatial_order(tiled_splat(g, gaussians, lo, hi))
    n = f"{len(room) / 1e6:.2f}M"
    yield BenchScene(f"room fill {n}, across", room, room_cameras(lo, hi, size, count))
    rig = CameraRig.from_spec(spec.cameras)
    yield BenchScene(f"room fill {n}, flight fwd", room,
                     rig.cameras_along("forward", course_poses(spec, count), ImageSize(size, size)))


def bench_scenes(size: int, count: int, splats: Path, quick: bool, only: str | None = None) -> Iterator[BenchScene]:
    """The table's scenes, made one at a time as they are timed (real splats only when present in
    ``splats``), so that only one tiled room is in memory at once; ``only``: just the scenes whose name
    holds it."""
    from airvla_synth.splats.ply import load_ply

    guitar, donut = splats / "guitar.compressed.ply", splats / "donut.ply"
    for path in (guitar, donut):
        if not path.exists():
            print(f"(no {path}: its rows skipped)")

    def wanted(*names: str) -> bool:
        return only is None or any(only in name for name in names)

    if wanted("procedural gate_left"):
        yield procedural_room(50_000, size, count)
    g = load_ply(guitar) if guitar.exists() else None
    if g is not None and wanted("guitar 90k"):
        yield object_scene("guitar", g, size, count)
    if donut.exists() and wanted("donut 45k"):
        yield object_scene("donut", load_ply(donut), size, count)
    if g is None:
        return
    if wanted("guitar x5 0.45M"):
        yield tiled_room("guitar", g, 5, size, count)
    if quick:
        return
    if wanted("guitar x11 1.00M", "guitar x11 shuffled 1.00M"):
        big = tiled_room("guitar", g, 11, size, count)
        if wanted(big.name):
            yield big
        if wanted(big.name.replace("x11", "x11 shuffled")):
            shuffled = big.gaussians.subset(np.random.default_rng(0).permutation(len(big.gaussians)))
            yield BenchScene(big.name.replace("x11", "x11 shuffled"), shuffled, big.cameras)
            del shuffled
        del big
    if wanted("room fill 1.00M, across", "room fill 1.00M, flight fwd"):
        for scene in room_filling_scenes(g, size, count):
            if wanted(scene.name):
                yield scene


def phase_ms(kernel, prep, cams: list[Camera], size: int, rounds: int, threads: list[int]) -> dict[int, dict]:
    """Per thread count, the mean over ``cams`` of each phase's fastest time in ``rounds`` renders (ms
    per frame), plus the total; the thread counts take turns on each camera."""
    best = {t: [dict.fromkeys(kernel.PHASES, float("inf")) for _ in cams] for t in threads}
    for t in threads:
        kernel.set_threads(t)
        kernel.render_prepared(prep, cams[0].T_CW, cams[0].fx, cams[0].fy, cams[0].cx, cams[0].cy, size, size,
                               np.zeros(3))
    for _ in range(rounds):
        for k, c in enumerate(cams):
            for t in threads:
                kernel.set_threads(t)
                got: dict[str, float] = {}
                kernel.render_prepared(prep, c.T_CW, c.fx, c.fy, c.cx, c.cy, size, size, np.zeros(3),
                                       phase_seconds=got)
                best[t][k] = {name: min(best[t][k][name], got[name]) for name in kernel.PHASES}
    out = {}
    for t in threads:
        out[t] = {name: 1e3 * sum(b[name] for b in best[t]) / len(cams) for name in kernel.PHASES}
        out[t]["total"] = sum(out[t].values())
    return out


def tile_balance(kernel, prep, cams: list[Camera], size: int, rounds: int) -> tuple[float, float, float]:
    """How evenly the rasterizer's tiles split between two threads: per camera, each tile rasterized
    alone on one thread (`kernel._rasterize` with that one tile, from a one-thread render's lists;
    fastest of ``rounds``), then the two-thread work queue replayed over those times in the kernel's
    order (costliest first by pair count: a thread takes the next tile when it is free). Returns the
    heaviest tile's share of a frame's rasterization (the largest over the cameras), and the smallest
    and mean over the cameras of total / (the queue's finish time): 2.0 when the tiles split evenly."""
    kernel.set_threads(1)
    shares, bounds = [], []
    bg = np.zeros(3)
    for c in cams:
        kernel.render_prepared(prep, c.T_CW, c.fx, c.fy, c.cx, c.cy, size, size, bg)
        ws = prep.workspace
        offsets, order = ws["offsets"], ws["order"]
        longest = int((offsets[1:] - offsets[:-1]).max())
        out = (np.empty((size, size, 3), np.float32), np.empty((size, size), np.float32),
               np.empty((size, size), np.float32))
        cost = np.full(len(order), np.inf)
        for _ in range(rounds):
            for tile in range(len(order)):
                one = np.array([tile], np.int64)
                t0 = time.perf_counter()
                kernel._rasterize(offsets, ws["pairs"], ws["rec"], size, size, ws["ntx"], bg, one, *out, 1, False,
                                  longest)
                cost[tile] = min(cost[tile], time.perf_counter() - t0)
        free = [0.0, 0.0]
        for tile in order:
            free[int(np.argmin(free))] += cost[tile]
        shares.append(cost.max() / cost.sum())
        bounds.append(cost.sum() / max(free))
    kernel.set_threads(0)
    return max(shares), min(bounds), float(np.mean(bounds))


def print_phases(kernel, scenes: Iterable[BenchScene], size: int, threads: list[int], rounds: int) -> None:
    """Per scene (in the splat stage's order) the kernel's ms per frame in each phase, per thread count,
    and the two-thread scaling of each phase."""
    from airvla_synth.splats.order import in_spatial_order

    names = [*kernel.PHASES, "total"]
    print(f"ms per frame (mean over cameras of the fastest of {rounds}; the thread counts take turns), "
          f"splat-stage order, {size} px")
    print(f"{'scene':<28} {'threads':>7} " + " ".join(f"{n:>9}" for n in names))
    for scene in scenes:
        prep = kernel.prepare(in_spatial_order(scene.gaussians))
        got = phase_ms(kernel, prep, scene.cameras, size, rounds, threads)
        for t in threads:
            print(f"{scene.name:<28} {t:>7} " + " ".join(f"{got[t][n]:>9.2f}" for n in names), flush=True)
        if len(threads) > 1:
            t1, t2 = threads[0], threads[-1]
            print(f"{scene.name:<28} {'scaling':>7} " + " ".join(f"{got[t1][n] / got[t2][n]:>8.2f}x" for n in names))
        share, worst, mean = tile_balance(kernel, prep, scene.cameras, size, rounds)
        print(f"{scene.name:<28} tiles: the heaviest <= {100 * share:.1f} % of a frame's rasterization; two threads "
              f"taking them costliest first would finish {worst:.2f}-{mean:.2f}x as fast as one (2.00 = even)",
              flush=True)
        kernel.set_threads(0)
    print("sort: on one thread, or few survivors, the whole list's sort; else only the entries' gather (each tile's "
          "list is then sorted by the rasterizer's threads, inside rasterize)")


def print_single_calls(scene: BenchScene, rounds: int) -> None:
    """ms per frame of `render(g, camera)` called once per camera (what a viewer or an evaluation script
    does; the cpu backend keeps the splat's prepared data between calls) against one
    `render_batch(g, cameras)`, on the same splat object, all threads: the whole loop and the whole
    batch take turns ``rounds`` times (a seeded order), each keeping its fastest. Then, per camera, one
    `render` call against the kernel alone on the kept data (`render_prepared`, what the batch spends
    per frame less the once-per-call check), taking turns, fastest of ``rounds`` each: the per-call
    cost, with what the change check (`splat_digest`) takes of it."""
    from airvla_synth.render import cache as render_cache
    from airvla_synth.render import cpu as render_cpu
    from airvla_synth.render.api import prepared_cache, render, render_batch

    render_cpu.set_threads(0)
    g, cams = scene.gaussians, scene.cameras
    render_batch(g, cams, backend="cpu")   # warm-up: compile, prepare, scratch arrays
    prepares = prepared_cache().prepares
    best = {"render() per camera": float("inf"), "render_batch": float("inf")}
    rng = np.random.default_rng(2)
    for _ in range(rounds):
        for i in rng.permutation(2):
            name = list(best)[i]
            t0 = time.perf_counter()
            if name == "render_batch":
                render_batch(g, cams, backend="cpu")
            else:
                for c in cams:
                    render(g, c, backend="cpu")
            best[name] = min(best[name], (time.perf_counter() - t0) / len(cams))
    single, batch = best["render() per camera"], best["render_batch"]
    print(f"{scene.name}: a loop of render() calls {1e3 * single:.1f} ms per frame, render_batch {1e3 * batch:.1f} ms "
          f"per frame: {single / batch:.2f}x (target <= 1.3x: {'PASS' if single <= 1.3 * batch else 'FAIL'}); "
          f"prepared again during the loop: {prepared_cache().prepares - prepares} times")
    with prepared_cache().prepared(g) as prep:
        pass   # the kept entry's data: used below between render() calls, in this thread alone
    bg = np.zeros(3)
    turns = {"render": lambda c: render(g, c, backend="cpu"),
             "kernel": lambda c: render_cpu.render_prepared(prep, c.T_CW, c.fx, c.fy, c.cx, c.cy, c.width, c.height,
                                                            bg),
             "digest": lambda c: render_cache.splat_digest(g)}
    per = {name: [float("inf")] * len(cams) for name in turns}
    for _ in range(rounds):
        for k, c in enumerate(cams):
            for i in rng.permutation(len(turns)):
                name = list(turns)[i]
                t0 = time.perf_counter()
                turns[name](c)
                per[name][k] = min(per[name][k], time.perf_counter() - t0)
    ms = {name: 1e3 * sum(v) / len(v) for name, v in per.items()}
    print(f"  per camera, taking turns: render() {ms['render']:.1f} ms, the kernel on the kept data "
          f"{ms['kernel']:.1f} ms ({ms['render'] / ms['kernel']:.2f}x); the change check (splat_digest, every "
          f"call) {ms['digest']:.2f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames, no 1M row")
    ap.add_argument("--frames", type=int, default=None, help="cameras per scene (default 8, quick 4)")
    ap.add_argument("--rounds", type=int, default=None, help="renders per camera, fastest kept (default 3, quick 2)")
    ap.add_argument("--size", type=int, default=256, help="image width and height, px")
    ap.add_argument("--splats", type=Path, default=DEFAULT_SPLATS, help="folder of the real splats")
    ap.add_argument("--no-torch", action="store_true", help="skip the torch backend")
    ap.add_argument("--only", default=None, metavar="TEXT", help="only the rows whose scene name holds TEXT")
    ap.add_argument("--phases", action="store_true",
                    help="only the new kernel's time per phase (ms/frame, 1 and 2 threads, splat-stage order)")
    args = ap.parse_args()

    import numba
    import render_baseline_kernel as old  # bench/render_baseline_kernel.py (frozen)

    from airvla_synth.render import cpu as new
    from airvla_synth.render.api import gsplat_available, render_batch
    from airvla_synth.splats.order import in_spatial_order

    frames = args.frames or (4 if args.quick else 8)
    rounds = args.rounds or (2 if args.quick else 3)
    threads = sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)})
    print(f"load average (1, 5, 15 min) at the start: {load_average()} on {os.cpu_count()} cores")
    if args.phases:
        print(f"host check: a pure compute loop runs {host_scaling():.2f}x as fast on 2 threads as on 1")
        scenes = bench_scenes(args.size, frames, args.splats, args.quick, args.only)
        print_phases(new, scenes, args.size, threads, rounds)
        print(f"load average at the end: {load_average()}")
        return
    has_gsplat = gsplat_available()
    print(f"numba threads available: {numba.config.NUMBA_NUM_THREADS}; {args.size} px; {frames} cameras per scene, "
          f"each rendered {rounds} times by old, new and new in the splat order at 1 and 2 threads in turn "
          "(in a turn order drawn per camera), fastest kept; "
          f"old = bench/render_baseline_kernel.py (frozen), new = airvla_synth/render/cpu.py")
    print(f"host check: a pure compute loop runs {host_scaling():.2f}x as fast on 2 threads as on 1")
    cols = [f"{k} {t}t" for t in threads for k in ("old", "new")]
    header = f"{'scene':<28} {'N':>8} " + " ".join(f"{c:>8}" for c in cols)
    header += f" {'new/old 1t':>10} {'new/old 2t':>10} {'2t/1t old':>9} {'2t/1t new':>9} {'PSNR dB':>8}"
    header += " " + " ".join(f"{'ord ' + str(t) + 't':>8}" for t in threads) + f" {'ord/old 2t':>10}"
    header += f" {'host':>5}"
    if has_gsplat:
        header += f" {'gsplat 1':>9} {'gsplat b':>9}"
    print("fps; ratios of fps; PSNR of new vs old image")
    print(header)
    rows = {}
    single_call_scenes = []
    ordered_rows = {}
    batches = {}
    torch_scene = None
    for scene in bench_scenes(args.size, frames, args.splats, args.quick, args.only):
        g, cams = scene.gaussians, scene.cameras
        preps = {"old": old.prepare(g), "new": new.prepare(g), "ord": new.prepare(in_spatial_order(g))}
        # every (renderer, thread count) takes its turn on each camera, so the 2t/1t ratios, like the
        # new/old ones, compare renders made moments apart on this shared machine
        # the host check just before and after the row: its 2t/1t columns count where both held
        host_before = host_scaling()
        got = paired_fps({(name, t): kernel_renderer(kernel, preps[name], args.size, t) for t in threads
                          for name, kernel in (("old", old), ("new", new), ("ord", new))}, cams, rounds)
        if len(threads) > 1:
            batches[scene.name] = batch_fps(new, preps["ord"], cams, args.size, rounds)
        host = min(host_before, host_scaling())
        f = {key: v for key, v in got.items() if key[0] != "ord"}
        f_ord = {t: got["ord", t] for t in threads}
        del preps["ord"]
        new.set_threads(0)
        t1, t2 = threads[0], threads[-1]
        img_old = old.render_prepared(preps["old"], cams[0].T_CW, cams[0].fx, cams[0].fy, cams[0].cx, cams[0].cy,
                                      args.size, args.size, np.zeros(3))[0]
        img_new = new.render_prepared(preps["new"], cams[0].T_CW, cams[0].fx, cams[0].fy, cams[0].cx, cams[0].cy,
                                      args.size, args.size, np.zeros(3))[0]
        row = f"{scene.name:<28} {len(g):>8} " + " ".join(f"{f[k, t]:>8.1f}" for t in threads for k in ("old", "new"))
        row += (f" {f['new', t1] / f['old', t1]:>9.2f}x {f['new', t2] / f['old', t2]:>9.2f}x"
                f" {f['old', t2] / f['old', t1]:>8.2f}x {f['new', t2] / f['new', t1]:>8.2f}x"
                f" {psnr(img_new, img_old):>8.1f}")
        row += " " + " ".join(f"{f_ord[t]:>8.1f}" for t in threads) + f" {f_ord[t2] / f['old', t2]:>9.2f}x"
        row += f" {host:>4.2f}x"
        if has_gsplat:
            one = fps(lambda c, g=g: render_batch(g, [c], backend="gsplat"), cams, frames)
            batched = len(cams) * fps(lambda c, g=g, cs=cams: render_batch(g, cs, backend="gsplat"), cams, frames)
            row += f" {one:>9.1f} {batched:>9.1f}"
        print(row, flush=True)
        rows[scene.name] = (len(g), f, host)
        ordered_rows[scene.name] = f_ord
        if torch_scene is None:
            torch_scene = scene
        if len(g) >= 900_000 and not single_call_scenes:   # the first ~1M row: render() in a loop, below
            single_call_scenes.append(BenchScene(scene.name, in_spatial_order(g), cams))
        del preps, g, scene   # this scene's splat, prepared copies and scratch arrays, before the next is made
    print("scenes: procedural = the gate_left room as the pipeline builds it; guitar / donut = real trained "
          "splats seen from orbiting cameras; guitar xK = K rotated copies on a floor grid, cameras inside "
          f"looking round; numba threading layer: {numba.threading_layer()}")
    print(f"host check after the table: {host_scaling():.2f}x on 2 threads")
    for name, (n, f, host) in rows.items():
        if n < 900_000:
            continue
        t = threads[-1]
        r, r_ord = f["new", t] / f["old", t], ordered_rows[name][t] / f["old", t]
        print(f"target >= 4x at ~1M Gaussians ({t} threads), {name}: kernel alone {r:.2f}x "
              f"{'PASS' if r >= 4 else 'FAIL'}; in the splat stage's order {r_ord:.2f}x "
              f"{'PASS' if r_ord >= 4 else 'FAIL'} (host check around the row {host:.2f}x)")
    hosts = {name: host for name, (_, _, host) in rows.items()}
    if len(threads) > 1:
        print_scaling_target("one camera at a time, new kernel",
                             {name: f["new", 2] / f["new", 1] for name, (_, f, _) in rows.items()}, hosts)
        print("each row's cameras one after another at one thread count, as render_batch renders an episode "
              "(new kernel, splat stage's order), fps")
        print(f"{'scene':<28} {'1t':>8} {'2t':>8} {'2t/1t':>7} {'host':>5}")
        for name, b in batches.items():
            print(f"{name:<28} {b[1]:>8.1f} {b[2]:>8.1f} {b[2] / b[1]:>6.2f}x {hosts[name]:>4.2f}x")
        print_scaling_target("cameras one after another", {name: b[2] / b[1] for name, b in batches.items()}, hosts)
    proc = next((f for name, (_, f, _) in rows.items() if name.startswith("procedural")), None)
    if proc is not None:
        r = min(proc["new", t] / proc["old", t] for t in threads)
        print(f"target no slower on the procedural room: {r:.2f}x {'PASS' if r >= 1.0 else 'FAIL'}")
    for scene in single_call_scenes:
        print_single_calls(scene, max(rounds, 5))
    if not args.no_torch and torch_scene is not None:
        import torch

        from airvla_synth.render import torch_raster as render_torch

        g, cams = torch_scene.gaussians, torch_scene.cameras
        tg = [torch.as_tensor(a) for a in (g.means, g.quats, g.scales, g.opacities, g.sh)]

        def torch_frame(c: Camera):
            with torch.no_grad():
                return render_torch.rasterize(*tg, torch.as_tensor(c.T_CW, dtype=torch.float32),
                                              torch.as_tensor(c.K, dtype=torch.float32), args.size, args.size)
        tf = fps(torch_frame, cams, max(1, frames // 4))
        best = max(proc["new", t] for t in threads)
        print(f"torch backend on {torch_scene.name}: {tf:.2f} fps; new cpu kernel {best:.1f} fps = {best / tf:.0f}x")
    print(f"load average at the end: {load_average()}")


if __name__ == "__main__":
    main()
