"""Record ``ci_tiny_behaviour.{npz,json}``: what ``airvla-synth run --config ci_tiny`` makes today.

Run it only when a change of behaviour is intended (and say why in the commit), never to make
`tests/stages/test_behaviour_unchanged.py` pass after an accident:

    python tests/data/record_ci_tiny_behaviour.py "why the ci_tiny dataset changes"

It runs the whole ci_tiny pipeline in a temporary work folder and stores, per episode, the state
and action arrays and the decoded first and last frame of every camera (uint8), with sha256
digests and the commit and reason in the json.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from airvla_synth.cli import main as cli_main
from airvla_synth.export.lerobot import open_dataset
from airvla_synth.scene.cameras import CAMERA_NAMES

HERE = Path(__file__).resolve().parent


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def record(reason: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        code = cli_main(["run", "--config", "ci_tiny", f"work_dir={tmp}"])
        if code:
            raise SystemExit(f"airvla-synth run --config ci_tiny exited {code}")
        ds = open_dataset(Path(tmp) / "dataset")
        hf = ds.hf_dataset.with_format("numpy")
        arrays: dict[str, np.ndarray] = {}
        digests: dict[str, dict[str, str]] = {}
        for e in range(ds.meta.total_episodes):
            a, b = int(ds.meta.episodes[e]["dataset_from_index"]), int(ds.meta.episodes[e]["dataset_to_index"])
            ep: dict[str, str] = {}
            for key, column in (("state", "observation.state"), ("action", "action")):
                arrays[f"e{e}_{key}"] = np.stack([hf[i][column] for i in range(a, b)]).astype(np.float32)
            for idx, tag in ((a, "first"), (b - 1, "last")):
                item = ds[idx]
                for cam in CAMERA_NAMES:
                    img = np.transpose(item[f"observation.images.{cam}"].numpy(), (1, 2, 0))
                    arrays[f"e{e}_{cam}_{tag}"] = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
            for k in sorted(arrays):
                if k.startswith(f"e{e}_"):
                    ep[k.split("_", 1)[1]] = _digest(arrays[k])
            digests[str(e)] = ep
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True, text=True).stdout.strip()
    np.savez_compressed(HERE / "ci_tiny_behaviour.npz", **arrays)
    made_from = f"airvla-synth run --config ci_tiny (seed from configs), commit {commit}: {reason}"
    (HERE / "ci_tiny_behaviour.json").write_text(json.dumps({"made_from": made_from, "episodes": digests},
                                                            indent=1, sort_keys=True) + "\n")
    print(f"recorded {len(digests)} episodes -> {HERE / 'ci_tiny_behaviour.npz'}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    record(sys.argv[1])
