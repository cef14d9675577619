"""The gripper-library stage: frames -> masks -> library, written to ``<work>/gripper_library/``.

Frames come from ``compositing.frames_dir`` when set (real downward frames: a folder with
``apertures.csv``, columns ``file,aperture``, file names relative to the folder), otherwise they are
generated (`frames.generate_downward_frames`) over the scene's procedural room
(`airvla_synth.stages.splat.load_procedural_splat`: cheap for every scene kind, and the room whose
floor/table/bin/object positions the spec describes exactly), which also gives the ground-truth
masks. Only the gripper's pixels enter the library, so the backgrounds need only vary. Frames are
used at ``resolution`` x ``resolution`` px (real frames are resized). The folder holds
``library.npz``, a PNG preview per aperture, ``segmentation.png``, ``report.json`` (per-frame IoU
against ground truth when known, consistency outliers) and the ``stage.json`` stamp; it is built
aside and renamed into place, and skipped when its inputs are unchanged.
"""

from __future__ import annotations

import csv
import hashlib
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import (
    atomic_write_json,
    file_digest,
    inputs_digest,
    is_fresh,
    staged_directory,
    write_stamp,
)
from airvla_synth.compositing.library import GripperLibrary, build_library, load_library, save_library
from airvla_synth.compositing.preview import write_segmentation_preview
from airvla_synth.compositing.segment import mask_iou, segment_frames
from airvla_synth.errors import InputError

STAGE_DIR = "gripper_library"
APERTURES_CSV = "apertures.csv"
COMPOSITING_TIME_KEYS = ("feather_px", "lookup")
"""Keys of the compositing section used when compositing, not when building the library."""
RNG_STREAM = 6_000_001
"""Second seed word of the generator of the library frames' poses: (run seed, RNG_STREAM)."""


def library_dir(config) -> Path:
    return config.work_path / STAGE_DIR


def read_frames_dir(folder: str | Path, resolution: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Real downward frames of ``folder``/apertures.csv (``file,aperture``) -> (images [N, R, R, 3]
    uint8 RGB resized to ``resolution``, apertures [N], file names). Bad input raises InputError
    naming the file and field."""
    import cv2

    folder = Path(folder)
    table = folder / APERTURES_CSV
    if not folder.is_dir():
        raise InputError("frames folder not found", folder, "compositing.frames_dir")
    if not table.is_file():
        raise InputError(f"{APERTURES_CSV} (columns file,aperture) not found in the frames folder", table)
    with open(table, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not {"file", "aperture"} <= set(rows[0]):
        raise InputError("expected a header with columns file,aperture and at least one row", table)
    images, apertures, names = [], [], []
    for i, row in enumerate(rows, start=2):
        try:
            a = float(row["aperture"])
        except (TypeError, ValueError):
            raise InputError(f"line {i}: aperture {row['aperture']!r} is not a number", table, "aperture") from None
        if not 0.0 <= a <= 1.0:
            raise InputError(f"line {i}: aperture {a} is outside [0, 1]", table, "aperture")
        path = folder / row["file"]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"line {i}: cannot read image", path, "file")
        img = cv2.resize(img, (resolution, resolution), interpolation=cv2.INTER_AREA)
        images.append(img[..., ::-1])
        apertures.append(a)
        names.append(row["file"])
    return np.stack(images), np.asarray(apertures), names


def _splat_digest(gaussians) -> str:
    h = hashlib.sha256()
    for a in (gaussians.means, gaussians.quats, gaussians.scales, gaussians.opacities, gaussians.sh):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _code_digest() -> str:
    """Digest of the code that makes the library: a changed algorithm rebuilds it."""
    from airvla_synth.compositing import frames, library, segment

    return inputs_digest([file_digest(Path(m.__file__)) for m in (frames, library, segment)])


def _gripper_digest(apertures) -> str:
    from airvla_synth.splats.drone_asset import drone_splat

    return inputs_digest([_splat_digest(drone_splat(float(a), parts=("gripper",))) for a in apertures])


def build_gripper_library(config, force: bool = False, progress: bool = True) -> tuple[Path, dict]:
    """Run the stage for ``config`` (a run `Config`); returns (folder, report). Skipped when fresh."""
    from airvla_synth.scene.spec import load_scene

    cc = config.compositing
    out = library_dir(config)
    res = config.resolution
    spec = load_scene(config.scene)
    # what the library depends on: not the compositing-time keys (feather_px, lookup)
    inputs = {k: v for k, v in asdict(cc).items() if k not in COMPOSITING_TIME_KEYS}
    if cc.backend == "sam":  # fail on a missing checkpoint / package before any frame is made
        from airvla_synth.compositing.segment import sam_predictor

        sam_predictor(cc.sam_checkpoint, cc.sam_model_type)
    if cc.frames_dir:
        folder = Path(cc.frames_dir)
        if not folder.is_dir():
            raise InputError("frames folder not found", folder, "compositing.frames_dir")
        digest = inputs_digest("gripper_library", inputs, res, file_digest(folder), _code_digest())
        scene = None
    else:
        from airvla_synth.stages.splat import load_procedural_splat

        scene = load_procedural_splat(config)
        digest = inputs_digest("gripper_library", inputs, res, config.seed, spec, config.render.background,
                               _splat_digest(scene), _gripper_digest(cc.apertures), _code_digest())
    if not force and is_fresh(out, digest):
        return out, {"skipped": True, **_read_report(out)}

    start = time.perf_counter()
    if scene is None:
        images, apertures, names = read_frames_dir(cc.frames_dir, res)
        truth, targets, occluded = None, names, 0
        distinct = np.unique(apertures)  # logged apertures: their own bins if few, else the config's
        bins = distinct.tolist() if len(distinct) <= 32 else list(cc.apertures)
    else:
        from airvla_synth.compositing.frames import generate_downward_frames
        from airvla_synth.render.api import resolve_backend, set_threads

        if resolve_backend(config.render.backend) == "cpu":
            set_threads(config.render.threads)
        rng = np.random.default_rng([config.seed, RNG_STREAM])
        frames = generate_downward_frames(spec, scene, cc.frames, cc.apertures, res, rng, config.render.backend,
                                          background=tuple(config.render.background), progress=progress)
        images, apertures, truth, targets = frames.images, frames.apertures, frames.masks, frames.targets
        occluded = int(frames.occluded.sum())
        bins = list(cc.apertures)
    t_frames = time.perf_counter() - start

    from airvla_synth.compositing.library import bin_apertures

    groups = bin_apertures(apertures, bins)
    start = time.perf_counter()
    seg = segment_frames(images, cc, groups=groups, progress=progress)
    t_seg = time.perf_counter() - start
    library = build_library(images, seg.masks, apertures, bins, exclude=seg.consistency.outlier)
    library.info.update({"box": list(cc.box), "backend": cc.backend, "resolution": res,
                         "source": str(cc.frames_dir) if cc.frames_dir else "generated"})

    per_frame = []
    for k in range(len(images)):
        row = {"frame": k, "aperture": float(apertures[k]), "background": targets[k],
               "consistency_iou": float(seg.consistency.iou[k]), "outlier": bool(seg.consistency.outlier[k])}
        if truth is not None:
            row["iou_raw"] = mask_iou(seg.raw[k], truth[k])
            row["iou"] = mask_iou(seg.masks[k], truth[k])
        per_frame.append(row)
    report = {
        "frames": len(images), "source": library.info["source"], "backend": cc.backend, "resolution": res,
        "library_apertures": library.apertures.tolist(), "outliers": int(seg.consistency.outlier.sum()),
        "seconds": {"frames": t_frames, "segmentation": t_seg},
        "segmentation_ms_per_frame": 1000.0 * t_seg / max(1, len(images)),
        "config": asdict(cc), "per_frame": per_frame,
    }
    if truth is not None:
        from airvla_synth.compositing.segment import box_pixels

        x0, y0, x1, y1 = box_pixels(cc.box, res, res)
        inside = np.zeros((res, res), bool)
        inside[y0:y1, x0:x1] = True
        report["occluded_frames"] = occluded
        # the box prompt must hold the gripper: the truth's share outside it says by how much it does not
        report["truth_outside_box"] = float((truth & ~inside).sum() / max(1, truth.sum()))
        ious = np.array([r["iou"] for r in per_frame])
        raw = np.array([r["iou_raw"] for r in per_frame])
        report.update({"iou_mean": float(ious.mean()), "iou_min": float(ious.min()),
                       "iou_raw_mean": float(raw.mean()), "iou_raw_min": float(raw.min()),
                       "frames_iou_ge_0.9": int((ious >= 0.9).sum())})
    with staged_directory(out) as tmp:
        save_library(library, tmp)
        write_segmentation_preview(tmp / "segmentation.png", images, seg.masks, truth, [
            f"{t} a={a:.2f}" for t, a in zip(targets, apertures, strict=True)])
        atomic_write_json(tmp / "report.json", report)
        write_stamp(tmp, digest, stage="gripper_library")
    return out, report


def _read_report(out: Path) -> dict:
    import json

    try:
        return json.loads((out / "report.json").read_text())
    except (OSError, ValueError):
        return {}


def ensure_gripper_library(config, progress: bool = False) -> GripperLibrary:
    """The run's gripper library, built first if missing or stale."""
    out, _ = build_gripper_library(config, progress=progress)
    return load_library(out)


def summary_line(out: Path, report: dict) -> str:
    """One-line summary of the stage."""
    head = "up to date" if report.get("skipped") else "built"
    text = (f"{head}: {len(report.get('library_apertures', []))} apertures from {report.get('frames', '?')} frames "
            f"({report.get('outliers', 0)} outliers)")
    if "iou_mean" in report:
        text += f", mask IoU vs truth mean {report['iou_mean']:.3f} min {report['iou_min']:.3f}"
    return text + f" -> {out}"
