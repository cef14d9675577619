"""COLMAP stage speed (seconds per image for each step: extract, match, map, align) and, for the
simulated walk-through, its rotation error against the true camera poses (deg, mean / max).

Cases (all measured in this run; ratios are against the first row, the baseline):
- ci_tiny walk-through (simulated with the ci_tiny config), sequential matching (the CI default);
- the same capture with exhaustive matching;
- with ``--fox``: the first ``--fox-images`` frames of the shared test data's fox capture (``FOX``) at
  ``--fox-size`` px (no mocap).

    .venv/bin/python bench/colmap.py [--fox] [--fox-images 20] [--fox-size 640]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FOX = REPO.parent / "shared" / "data" / "fox"
STEPS = ("extract", "match", "map", "align")


def _rotation_errors(capture_dir: Path, colmap_dir: Path) -> tuple[float, float]:
    """(mean, max) angle in degrees between the recovered and the true camera rotations."""
    from airvla_synth import geometry as geo
    from airvla_synth.scene.cameras import Camera

    truth_file = capture_dir / "ground_truth.json"
    if not truth_file.is_file():
        return float("nan"), float("nan")
    truth = json.loads(truth_file.read_text())
    true_T = dict(zip(truth["names"], np.asarray(truth["T_WC"]), strict=True))
    tf = json.loads((colmap_dir / "transforms.json").read_text())
    err = [np.rad2deg(geo.quat_angle_between(geo.rotmat_to_quat(Camera.from_nerfstudio_frame(fr, tf).T_WC[:3, :3]),
                                            geo.rotmat_to_quat(true_T[Path(fr["file_path"]).name][:3, :3])))
           for fr in tf["frames"]]
    return float(np.mean(err)), float(np.max(err))


def _case(name: str, capture, cfg, T_BC, work: Path) -> dict:
    from airvla_synth.reconstruct.colmap import run_colmap

    out = work / name.replace(" ", "_")
    out.mkdir(parents=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        doc = run_colmap(capture, out, cfg, T_BC, seed=0, progress=False)
    rot_mean, rot_max = _rotation_errors(capture.folder, out)
    return {"name": name, "images": len(capture), "registered": doc["registered"], "rot_mean": rot_mean,
            "rot_max": rot_max, **doc["seconds_per_image"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fox", action="store_true", help="also time a subset of the real fox capture")
    parser.add_argument("--fox-images", type=int, default=20)
    parser.add_argument("--fox-size", type=int, default=640)
    args = parser.parse_args()

    from airvla_synth.config import load_config
    from airvla_synth.reconstruct.capture import Capture, load_capture
    from airvla_synth.scene.cameras import CameraRig
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.stages.capture import capture_stage

    work = Path(tempfile.mkdtemp(prefix="bench_colmap_"))
    try:
        config = load_config("ci_tiny", [f"work_dir={work / 'ci_tiny'}"])
        capture = load_capture(capture_stage(config, progress=False).path)
        T_BC = CameraRig.from_spec(load_scene("ci_tiny").cameras).T_BC["forward"]
        rows = [_case("ci_tiny sequential", capture, config.colmap, T_BC, work),
                _case("ci_tiny exhaustive", capture, replace(config.colmap, matcher="exhaustive"), T_BC, work)]
        if args.fox:
            if not FOX.is_dir():
                print(f"fox capture not found at {FOX}; skipped", file=sys.stderr)
            else:
                fox = load_capture(FOX)
                fox = Capture(fox.folder, fox.names[:args.fox_images], None, None, None)
                cfg = replace(load_config().colmap, max_image_size=args.fox_size, min_images=3)
                rows.append(_case(f"fox {args.fox_images} @ {args.fox_size}px", fox, cfg, np.eye(4), work))
    finally:
        shutil.rmtree(work, ignore_errors=True)

    base = rows[0]
    head = (f"{'case':<26} {'reg':>7} " + " ".join(f"{s + ' s/img':>13}" for s in STEPS)
            + f" {'total s/img':>12} {'ratio':>6} {'rot mean/max deg':>17}")
    print(head)
    print("-" * len(head))
    base_total = sum(base[s] for s in STEPS)
    for r in rows:
        total = sum(r[s] for s in STEPS)
        print(f"{r['name']:<26} {r['registered']:>3}/{r['images']:<3} "
              + " ".join(f"{r[s]:>13.4f}" for s in STEPS) + f" {total:>12.4f} {total / base_total:>6.2f}"
              + f" {r['rot_mean']:>8.3f}/{r['rot_max']:<8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
