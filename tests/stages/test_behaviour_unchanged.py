"""The ci_tiny run keeps giving the recorded dataset: behaviour changes only when someone means it.

``tests/data/ci_tiny_behaviour.{npz,json}`` hold, for every episode of ``airvla-synth run --config
ci_tiny`` (the config's fixed seed), the state and action arrays and the decoded first and last
frame of every camera, with their sha256 digests (the json, whose ``made_from`` names the commit
and the reason). They were first recorded before the package was restructured (commit 5585f1d)
and the restructured code reproduced them bit for bit; they are re-recorded only for an intended
change of behaviour, with `tests/data/record_ci_tiny_behaviour.py` and the reason. The arrays must
agree to 1e-6 and the frames to 40 dB: on the recording machine they are bit-identical, and the
tolerance only lets another CPU's SIMD paths round differently.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from airvla_synth.export.lerobot import open_dataset

DATA = Path(__file__).resolve().parents[1] / "data" / "ci_tiny_behaviour"


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def test_ci_tiny_dataset_equals_the_recorded_one(ci_tiny_run):
    recorded = np.load(DATA.with_suffix(".npz"))
    digests = json.loads(DATA.with_suffix(".json").read_text())["episodes"]
    ds = open_dataset(ci_tiny_run / "dataset")
    assert ds.meta.total_episodes == len(digests)
    hf = ds.hf_dataset.with_format("numpy")
    for e in range(ds.meta.total_episodes):
        a, b = int(ds.meta.episodes[e]["dataset_from_index"]), int(ds.meta.episodes[e]["dataset_to_index"])
        for key, column in (("state", "observation.state"), ("action", "action")):
            got = np.stack([hf[i][column] for i in range(a, b)]).astype(np.float32)
            want = recorded[f"e{e}_{key}"]
            assert got.shape == want.shape, (e, key)
            np.testing.assert_allclose(got, want, atol=1e-6, err_msg=f"episode {e} {key}")
        for idx, tag in ((a, "first"), (b - 1, "last")):
            item = ds[idx]
            for cam in ("external", "forward", "downward"):
                img = np.clip(np.rint(np.transpose(item[f"observation.images.{cam}"].numpy(), (1, 2, 0)) * 255),
                              0, 255).astype(np.uint8)
                want = recorded[f"e{e}_{cam}_{tag}"]
                assert img.shape == want.shape
                assert _psnr(img, want) >= 40.0, (e, cam, tag, _psnr(img, want))
