"""The gripper-library stage: downward frames -> gripper masks -> ``<work>/gripper_library/``.

Frames come from ``compositing.frames_dir`` when set (real downward frames of the user's drone: a
folder with ``apertures.csv``, columns ``file,aperture``), otherwise they are generated
(`airvla_synth.compositing.frames.generate_downward_frames`) over the scene's procedural room (cheap
for every scene kind, and the room whose floor / table / bin / object the spec describes exactly),
which also gives ground-truth masks. Only the gripper's pixels enter the library, so the
backgrounds need only vary. Frames are used at ``resolution`` (N or W x H px; real frames are resized).

The folder holds ``library.npz``, a PNG preview per aperture, ``segmentation.png`` and
``report.json`` (per-frame IoU against ground truth when known, consistency outliers).
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import StageInputs, StageResult, atomic_write_json, run_stage
from airvla_synth.compositing.frames import generate_downward_frames, read_frames_dir
from airvla_synth.compositing.library import LIBRARY_FILE, bin_apertures, build_library, save_library
from airvla_synth.compositing.preview import write_segmentation_preview
from airvla_synth.compositing.segment import sam_predictor, segment_frames, segmentation_scores
from airvla_synth.errors import InputError
from airvla_synth.randomness import GRIPPER_FRAMES, stream_rng
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.ply import load_ply
from airvla_synth.stages.procedural import SPLAT_NAME, procedural_stage

STAGE_DIR = "gripper_library"
COMPOSITING_TIME_KEYS = ("feather_px", "lookup")
"""Keys of the compositing section used when compositing, not when building the library."""
CODE = ("airvla_synth.compositing.frames", "airvla_synth.compositing.library", "airvla_synth.compositing.segment",
        "airvla_synth.compositing.preview", "airvla_synth.splats.drone_asset", "airvla_synth.render.api")


def library_path(result: StageResult) -> Path:
    """The ``library.npz`` of the stage's folder."""
    return result.path / LIBRARY_FILE


def gripper_library_stage(config, force: bool = False, progress: bool = True) -> StageResult:
    """Build (or find up to date) the run's gripper library; the summary is the stage's report."""
    cc = config.compositing
    res = config.resolution  # as configured (N or "WxH"), for the digest and the report
    size = config.image_size
    spec = load_scene(config.scene)
    library_inputs = {k: v for k, v in asdict(cc).items() if k not in COMPOSITING_TIME_KEYS}
    if cc.backend == "sam":  # fail on a missing checkpoint / package before any frame is made
        sam_predictor(cc.sam_checkpoint, cc.sam_model_type)
    if cc.frames_dir:
        folder = Path(cc.frames_dir)
        if not folder.is_dir():
            raise InputError("frames folder not found", folder, "compositing.frames_dir")
        inputs = StageInputs(values=("frames_dir", library_inputs, res), files=(folder,), code=CODE)
        room = None
    else:
        room = procedural_stage(config, spec).path / SPLAT_NAME
        inputs = StageInputs(values=("generated", library_inputs, res, config.seed, spec.values(),
                                     config.render.background), files=(room,), code=CODE)

    def build(out: Path) -> dict:
        start = time.perf_counter()
        if room is None:
            images, apertures, names = read_frames_dir(cc.frames_dir, size)
            truth, targets, occluded = None, names, 0
            distinct = np.unique(apertures)  # logged apertures: their own bins if few, else the config's
            bins = distinct.tolist() if len(distinct) <= 32 else list(cc.apertures)
        else:
            rng = stream_rng(config.seed, GRIPPER_FRAMES)
            frames = generate_downward_frames(spec, load_ply(room), cc.frames, cc.apertures, size, rng,
                                              config.render.backend, background=tuple(config.render.background),
                                              progress=progress)
            images, apertures, truth, targets = frames.images, frames.apertures, frames.masks, frames.targets
            occluded = int(frames.occluded.sum())
            bins = list(cc.apertures)
        t_frames = time.perf_counter() - start
        start = time.perf_counter()
        seg = segment_frames(images, cc, groups=bin_apertures(apertures, bins), progress=progress)
        t_seg = time.perf_counter() - start
        library = build_library(images, seg.masks, apertures, bins, exclude=seg.consistency.outlier)
        library.info.update({"box": list(cc.box), "backend": cc.backend, "resolution": res,
                             "source": str(cc.frames_dir) if cc.frames_dir else "generated"})
        per_frame, scores = segmentation_scores(seg, apertures, targets, truth, cc.box)
        report = {
            "frames": len(images), "source": library.info["source"], "backend": cc.backend, "resolution": res,
            "library_apertures": library.apertures.tolist(), "outliers": int(seg.consistency.outlier.sum()),
            "seconds": {"frames": t_frames, "segmentation": t_seg},
            "segmentation_ms_per_frame": 1000.0 * t_seg / max(1, len(images)),
            "config": asdict(cc), "per_frame": per_frame,
        }
        if truth is not None:
            report.update({"occluded_frames": occluded, **scores})
        save_library(library, out)
        write_segmentation_preview(out / "segmentation.png", images, seg.masks, truth,
                                   [f"{t} a={a:.2f}" for t, a in zip(targets, apertures, strict=True)])
        atomic_write_json(out / "report.json", report)
        return {k: v for k, v in report.items() if k not in ("per_frame", "config")}

    return run_stage("gripper_library", config.work_path / STAGE_DIR, inputs, build, force=force)


def summary_line(result: StageResult) -> str:
    """One-line summary of the stage."""
    report = result.summary
    head = "built" if result.ran else "up to date"
    text = (f"{head}: {len(report.get('library_apertures', []))} apertures from {report.get('frames', '?')} frames "
            f"({report.get('outliers', 0)} outliers)")
    if "iou_mean" in report:
        text += f", mask IoU vs truth mean {report['iou_mean']:.3f} min {report['iou_min']:.3f}"
    return text + f" -> {result.path}"
