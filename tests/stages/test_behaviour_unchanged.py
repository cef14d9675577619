"""The ci_tiny run keeps flying the recorded flights, and the cameras keep seeing what they saw along them:
behaviour changes only when someone means it, on any x86-64 CPU.

``tests/data/ci_tiny_behaviour.{npz,json}`` hold, for every episode of ``airvla-synth run --config ci_tiny``
(the config's fixed seed), the dataset's state and action arrays, its attempt indices and the views of the
three cameras at every frame, rendered from the flown states in the ci_tiny procedural room (a splat that no
training made: fixed arrays) with a fixed gripper library, by `tests/data/record_ci_tiny_behaviour.py`
(`flown_views`: the episode code the episodes stage runs, at tiny resolution). They are re-recorded only for an
intended change of behaviour, with that script and the reason.

- The arrays must agree to 1e-6 (the flight is numpy and CasADi: the same on every CPU).
- Every frame's view must agree within `FRAME_MAE_LSB` (mean absolute difference over the frame, uint8 grey
  levels) and every camera's colour, per channel over an episode, within `CHANNEL_BIAS_LSB`. The renderer's
  numba kernels are compiled for the host CPU and round differently on another one: the recording machine
  (AVX-512) and ``NUMBA_CPU_NAME=generic`` differ in 17 of 1.1M values, by 1 each (frame MAE <= 0.004).
  What the tolerances are for: one frame's body pose moved by 2 cm gives that frame's forward and downward
  views a mean difference of 3-8 grey levels, turned by 2 degrees 5-15, a one-frame shift or the forward and
  downward cameras swapped 17-60 on (almost) every frame, one colour channel scaled by 1.05 a bias of 6-8.

The trained ci_tiny splat is not compared with a recording (its training is chaotic: a 1-LSB rounding
difference in the capture renders trains another splat); `tests/reconstruct/test_train.py` checks its
held-out PSNR against a floor instead.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
FRAME_MAE_LSB = 0.5
"""Largest mean |difference| over one frame of one camera, grey levels (uint8)."""
CHANNEL_BIAS_LSB = 0.25
"""Largest mean signed difference of one colour channel of one camera over an episode, grey levels."""


@pytest.fixture(scope="module")
def recorder():
    """`tests/data/record_ci_tiny_behaviour.py` (what is recorded and how)."""
    spec = importlib.util.spec_from_file_location("record_ci_tiny_behaviour", DATA / "record_ci_tiny_behaviour.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def recorded() -> tuple[dict[str, np.ndarray], list[int]]:
    """(the recorded arrays, the recorded episodes' attempt indices)."""
    with np.load(DATA / "ci_tiny_behaviour.npz") as data:
        arrays = {k: data[k] for k in data.files}
    return arrays, json.loads((DATA / "ci_tiny_behaviour.json").read_text())["attempts"]


def view_differences(got: np.ndarray, want: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean |difference| of each frame [F], mean signed difference of each channel [3]) of two uint8
    [F, H, W, 3] views, grey levels."""
    d = got.astype(np.float64) - want.astype(np.float64)
    return np.abs(d).mean(axis=(1, 2, 3)), d.mean(axis=(0, 1, 2))


def test_dataset_arrays_equal_the_recorded_ones(ci_tiny_run, recorder, recorded):
    want, attempts = recorded
    arrays, got_attempts = recorder.dataset_arrays(ci_tiny_run)
    assert got_attempts == attempts
    assert sorted(arrays) == sorted(k for k in want if k.endswith(("_state", "_action")))
    for key, got in arrays.items():
        assert got.shape == want[key].shape, key
        np.testing.assert_allclose(got, want[key], atol=1e-6, err_msg=key)


def test_views_along_the_recorded_flights_equal_the_recorded_views(ci_tiny_trajectories, recorder, recorded):
    want, attempts = recorded
    views = recorder.flown_views(ci_tiny_trajectories / "trajectories", attempts)
    assert sorted(views) == sorted(k for k in want if not k.endswith(("_state", "_action")))
    problems = []
    for key, got in sorted(views.items()):
        assert got.shape == want[key].shape, (key, got.shape, want[key].shape)
        mae, bias = view_differences(got, want[key])
        bad = np.flatnonzero(mae > FRAME_MAE_LSB)
        if len(bad):
            problems.append(f"{key}: {len(bad)} of {len(mae)} frames differ (frame {bad[0]}: mean |difference| "
                            f"{mae[bad[0]]:.2f} > {FRAME_MAE_LSB} grey levels; worst frame {int(mae.argmax())}: "
                            f"{mae.max():.2f})")
        if np.abs(bias).max() > CHANNEL_BIAS_LSB:
            problems.append(f"{key}: colour bias (R, G, B) {np.round(bias, 2).tolist()} grey levels "
                            f"(> {CHANNEL_BIAS_LSB})")
    assert not problems, "the views along the recorded flights changed:\n" + "\n".join(problems)
