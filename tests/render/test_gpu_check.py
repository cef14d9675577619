"""bench/gpu_check.py on a machine without CUDA: a clear message and exit 2; its comparison (`backend_psnrs`,
`renders_agree`) between two real backends here (torch on the CPU against the cpu kernel), and its verdict on
renders with planted errors (a colour channel 5 % off, a one-pixel shift, one camera of several wrong) against
one within a grey level (passes)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"


@pytest.fixture(scope="module")
def gpu_check():
    sys.path.insert(0, str(BENCH))
    try:
        import gpu_check as module
    finally:
        sys.path.remove(str(BENCH))
    return module


def test_gpu_check_without_cuda_says_so_and_exits_2():
    from airvla_synth.render.api import gsplat_available

    if gsplat_available():
        pytest.skip("CUDA and gsplat are present here: gpu_check runs its checks")
    done = subprocess.run([sys.executable, str(BENCH / "gpu_check.py")], capture_output=True, text=True, timeout=300,
                          cwd=BENCH.parent)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "no CUDA device present" in done.stdout or "gsplat is not importable" in done.stdout


@pytest.fixture(scope="module")
def room(gpu_check):
    """(the ci_tiny room, 3 cameras at 48 px, their cpu renders)."""
    from airvla_synth.render.api import render_batch

    g, _ = gpu_check.ci_tiny_room()
    cams = gpu_check.render_bench.room_cameras(*_box(), 48, 3)
    return g, cams, [r.rgb for r in render_batch(g, cams, backend="cpu")]


def test_torch_backend_on_the_cpu_agrees_with_the_cpu_kernel(gpu_check, room):
    g, cams, _ = room
    for background in ((0.0, 0.0, 0.0), (0.5, 0.5, 0.5)):
        values = gpu_check.backend_psnrs(g, cams, "torch", reference="cpu", background=background)
        assert len(values) == 3 and all(np.isfinite(v) for v in values), values  # two codes, not one twice
        assert gpu_check.renders_agree(values), values


def test_the_verdict_fails_renders_nearly_right(gpu_check, room):
    _, _, ref = room
    psnr = gpu_check.render_bench.psnr

    def verdict(images) -> bool:
        return gpu_check.renders_agree([psnr(a, b) for a, b in zip(images, ref, strict=True)])

    rng = np.random.default_rng(0)
    lsb = [np.clip(r + rng.integers(-1, 2, r.shape) / 255.0, 0, 1) for r in ref]   # +-1 grey level everywhere
    assert verdict(lsb)
    red = [r * np.array([1.05, 1.0, 1.0]) for r in ref]                           # one channel 5 % brighter
    assert not verdict(red)
    shifted = [np.roll(r, 1, axis=1) for r in ref]                                 # one pixel to the side
    assert not verdict(shifted)
    one_wrong = [ref[0], ref[1], np.roll(ref[2], 1, axis=0)]                       # one camera of three
    assert not verdict(one_wrong)
    assert not gpu_check.renders_agree([])                                         # nothing compared: no pass
    a, b = ref[0], ref[1]
    mse = float(np.mean((a.astype(float) - b.astype(float)) ** 2))
    assert psnr(a, b) == pytest.approx(10 * np.log10(1 / mse), rel=1e-9) and psnr(a, b) < 30.0
    assert psnr(a, a) == float("inf")
    with pytest.raises(ValueError, match="shapes"):
        psnr(a, a[:-1])


def _box():
    from airvla_synth.scene.spec import load_scene

    spec = load_scene("ci_tiny")
    return np.asarray(spec.room.min, float), np.asarray(spec.room.max, float)
