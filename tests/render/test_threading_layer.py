"""The cpu renderer's numba thread pool: TBB from the ``tbb`` wheel where it is installed (a
dependency on Linux x86-64), the user's NUMBA_THREADING_LAYER otherwise respected, and the image the
same on either pool."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

PROBE = """
import hashlib, json, numba, numpy as np
from airvla_synth import geometry as geo
from airvla_synth.render.api import render, set_threads
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians
rng = np.random.default_rng(3)
n = 3000
g = Gaussians(rng.uniform(-1, 1, (n, 3)) + [0, 0, 4], np.tile([1.0, 0, 0, 0], (n, 1)),
              np.full((n, 3), 0.04), np.full(n, 0.6), rng.uniform(-1, 1, (n, 1, 3)))
cam = Camera.from_fov(geo.make_transform(np.eye(3), [0, 0, 0]), 60.0, 64, 64)
set_threads(2)
rgb = render(g, cam, backend="cpu").rgb
print(json.dumps({"layer": numba.threading_layer(), "sum": float(rgb.astype(np.float64).sum()),
                  "sha256": hashlib.sha256(np.ascontiguousarray(rgb).tobytes()).hexdigest()}))
"""


def _probe(layer: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if layer:
        env["NUMBA_THREADING_LAYER"] = layer
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


wheel_tbb = Path(sys.prefix, "lib", "libtbb.so.12")


@pytest.mark.skipif(not (sys.platform.startswith("linux") and platform.machine() == "x86_64"),
                    reason="the tbb wheel is a dependency on Linux x86-64 only")
def test_renderer_runs_on_the_wheels_tbb_and_the_users_choice_is_kept():
    assert wheel_tbb.is_file(), f"{wheel_tbb} missing: the tbb dependency is not installed"
    on_tbb = _probe(None)
    assert on_tbb["layer"] == "tbb" and on_tbb["sum"] > 0
    on_omp = _probe("omp")
    assert on_omp["layer"] == "omp"      # NUMBA_THREADING_LAYER names the layer: left alone
    assert on_tbb["sha256"] == on_omp["sha256"]      # the same image, bit for bit, on either pool
