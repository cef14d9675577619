"""bench/gpu_check.py on a machine without CUDA: a clear message and exit 2; its PSNR comparison
on two cpu renders."""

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


def test_psnr_comparison_on_two_cpu_renders(gpu_check):
    g, _ = gpu_check.ci_tiny_room()
    cams = gpu_check.render_bench.room_cameras(*_box(), 48, 2)
    same = gpu_check.backend_psnrs(g, cams, "cpu", reference="cpu")
    assert same == [float("inf"), float("inf")]                      # one backend against itself: equal images
    grey = gpu_check.backend_psnrs(g, cams, "cpu", reference="cpu", background=(0.5, 0.5, 0.5))
    assert grey == [float("inf"), float("inf")]
    from airvla_synth.render.api import render

    a = render(g, cams[0], backend="cpu").rgb
    b = render(g, cams[1], backend="cpu").rgb
    mse = float(np.mean((a.astype(float) - b.astype(float)) ** 2))
    value = gpu_check.render_bench.psnr(a, b)
    assert np.isfinite(value) and value < 30.0                       # two views of the room differ
    assert value == pytest.approx(10 * np.log10(1 / mse), rel=1e-9)
    assert gpu_check.render_bench.psnr(a, np.clip(a + 0.01, 0, 1)) == pytest.approx(40.0, abs=0.5)
    with pytest.raises(ValueError, match="shapes"):
        gpu_check.render_bench.psnr(a, a[:-1])


def _box():
    from airvla_synth.scene.spec import load_scene

    spec = load_scene("ci_tiny")
    return np.asarray(spec.room.min, float), np.asarray(spec.room.max, float)
