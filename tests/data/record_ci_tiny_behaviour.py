"""Record ``ci_tiny_behaviour.{npz,json}``: what ``airvla-synth run --config ci_tiny`` flies today, and what
the cameras see along those flights in a room that no training made.

Run it only when a change of behaviour is intended (and say why in the commit), never to make
`tests/stages/test_behaviour_unchanged.py` pass after an accident:

    python tests/data/record_ci_tiny_behaviour.py "why the ci_tiny behaviour changes"
    python tests/data/record_ci_tiny_behaviour.py --work <a finished ci_tiny run's work_dir> "why ..."

It runs the whole ci_tiny pipeline in a temporary work folder and stores, per dataset episode ``e``:

- ``e<e>_state``, ``e<e>_action``: the dataset's state and action arrays (float32 [F, 7]);
- ``e<e>_<camera>`` for external, forward and downward: `flown_views`, uint8 [F, H, W, 3] at
  `VIEW_SIZES`: every frame of the episode rendered from the flown states (`airvla_synth.episode`'s
  `sample_frames` and `render_views`, the code the episodes stage runs) with the cpu backend, in the ci_tiny
  procedural room (`build_room_splat`: deterministic arrays, no training) and with `fixed_library`.

The trained splat of the run is not recorded: its renders depend on a chaotic training (a 1-LSB
rounding difference of another CPU's SIMD paths trains another splat) and are checked for quality
instead. The json holds the commit and reason (``made_from``) and sha256 digests of the arrays.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
VIEW_SIZES = {"external": 32, "forward": 16, "downward": 16}
"""Side of each camera's recorded views, px: tiny, so that the fixture stays small (the body cameras' textured
views hardly compress; the external one, the room still but for the drone, does). At 16 px one frame's body
pose moved by 2 cm still changes its forward and downward views by 3.5-6 grey levels on average."""


def fixed_library():
    """The tests' drawn gripper library (`conftest.drawn_library`: three appearances with distinct masks and
    colours): fixed numbers, so the downward views do not depend on the gripper-library stage."""
    if str(HERE.parent) not in sys.path:
        sys.path.insert(0, str(HERE.parent))
    from conftest import drawn_library

    return drawn_library()


def dataset_arrays(work: Path) -> tuple[dict[str, np.ndarray], list[int]]:
    """(``e<e>_state`` / ``e<e>_action`` float32 [F, 7] of every episode of ``<work>/dataset``, the attempt
    index of each episode)."""
    from airvla_synth.export.lerobot import open_dataset, read_synthesis_table

    root = Path(work) / "dataset"
    ds = open_dataset(root)
    hf = ds.hf_dataset.with_format("numpy")
    arrays: dict[str, np.ndarray] = {}
    for e in range(ds.meta.total_episodes):
        a, b = int(ds.meta.episodes[e]["dataset_from_index"]), int(ds.meta.episodes[e]["dataset_to_index"])
        for key, column in (("state", "observation.state"), ("action", "action")):
            arrays[f"e{e}_{key}"] = np.stack([hf[i][column] for i in range(a, b)]).astype(np.float32)
    table = read_synthesis_table(root).sort_values("episode_index")
    return arrays, [int(k) for k in table["attempt_index"]]


def flown_views(trajectories: Path, attempts: list[int]) -> dict[str, np.ndarray]:
    """``e<e>_<camera>`` -> uint8 [F, S, S, 3] (S: `VIEW_SIZES`): the views along attempt ``attempts[e]``'s flight
    (read from the folder ``trajectories``: a run's ``batch/trajectories`` or the trajectories stage's folder) in
    the ci_tiny procedural room, cpu backend, `fixed_library`."""
    from airvla_synth import episode as ep
    from airvla_synth.config import load_config
    from airvla_synth.randomize.trajectory_files import read_attempt
    from airvla_synth.scene.cameras import CAMERA_NAMES, ImageSize
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.procedural import build_room_splat

    config = load_config("ci_tiny", ["render.backend=cpu"])
    spec = load_scene(config.scene_dir)
    room, library = build_room_splat(spec), fixed_library()
    out: dict[str, np.ndarray] = {}
    for e, attempt in enumerate(attempts):
        traj = read_attempt(trajectories, attempt)
        if traj is None or not traj.accepted:
            raise FileNotFoundError(f"no accepted trajectory of attempt {attempt} under {trajectories}")
        frames = ep.sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command, config.fps)
        sizes = {c: ImageSize(VIEW_SIZES[c], VIEW_SIZES[c]) for c in CAMERA_NAMES}
        views = ep.render_views(config.render, config.compositing, spec, room, frames, library, sizes)
        for cam in CAMERA_NAMES:
            out[f"e{e}_{cam}"] = views.images[cam]
    return out


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def record(reason: str, work: Path | None = None) -> None:
    """Record from a fresh ci_tiny run (or from the finished run in ``work``)."""
    from airvla_synth.cli import main as cli_main

    with tempfile.TemporaryDirectory() as tmp:
        if work is None:
            work = Path(tmp)
            code = cli_main(["run", "--config", "ci_tiny", f"work_dir={tmp}"])
            if code:
                raise SystemExit(f"airvla-synth run --config ci_tiny exited {code}")
        arrays, attempts = dataset_arrays(work)
        arrays.update(flown_views(work / "batch" / "trajectories", attempts))
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True, text=True).stdout.strip()
    np.savez_compressed(HERE / "ci_tiny_behaviour.npz", **arrays)
    made_from = (f"airvla-synth run --config ci_tiny (seed from configs), views {VIEW_SIZES} px in the procedural "
                 f"room, commit {commit}: {reason}")
    digests = {k: _digest(v) for k, v in sorted(arrays.items())}
    (HERE / "ci_tiny_behaviour.json").write_text(json.dumps({"made_from": made_from, "attempts": attempts,
                                                             "arrays": digests}, indent=1, sort_keys=True) + "\n")
    print(f"recorded {len(attempts)} episodes -> {HERE / 'ci_tiny_behaviour.npz'}")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--work":
        record(sys.argv[3], Path(sys.argv[2]))
    elif len(sys.argv) == 2:
        record(sys.argv[1])
    else:
        raise SystemExit(__doc__)
