"""The splat stage: ``<work>/splat/splat.ply``, the room splat every later stage renders.

Where it comes from, first match wins:

- ``config.splat`` (a PLY path from the command line): that file, validated by loading it and
  re-saved in the standard layout;
- ``config.capture`` (a capture folder) or a scene whose ``splat.kind`` is ``capture``: trained from
  the COLMAP stage's output (`airvla_synth.reconstruct.train`), with ``train_report.json`` and
  ``holdout.png`` beside it;
- scene ``splat.kind: ply``: the scene's ``splat.path`` (relative to the scene folder), imported;
- ``procedural``: the procedural room of the spec.

An imported PLY is written with its Gaussians in Morton order of their means
(`airvla_synth.splats.order`: the cpu renderer's block cull needs neighbours in a block; a splat from
3DGS or nerfstudio is stored in the order its points were made); the procedural room is built in that
order. The splat trained here keeps its own order, for now: the scene check's floor fit samples points
by index, and on ci_tiny's coarse splat a reordering moved that fit past its tolerance. The
procedural room itself is its own artifact (`airvla_synth.stages.procedural`).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from airvla_synth.artifacts import StageInputs, StageResult, atomic_write_json, run_stage
from airvla_synth.errors import InputError
from airvla_synth.figures import write_filmstrip
from airvla_synth.reconstruct import train
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.order import in_spatial_order
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.splats.transform import read_splat_transform, transform_gaussians
from airvla_synth.stages.colmap import COLMAP_DIR
from airvla_synth.stages.procedural import SPLAT_NAME, procedural_stage

SPLAT_DIR = "splat"


def _import_ply(config, src: Path, named_in: str | Path, field: str) -> StageResult:
    """Validate ``src`` by loading it and re-save it as ``<work>/splat/splat.ply``, brought into the
    mocap frame by ``config.splat_transform`` when given. ``named_in`` / ``field``: where the path
    was given (for the error when it does not exist)."""
    if not src.is_file():
        what = "splat PLY not found" if Path(named_in) == src else f"splat PLY {str(src)!r} not found"
        raise InputError(what, named_in, field)
    transform_file = Path(config.splat_transform) if config.splat_transform else None
    # read first: a bad transform file is an error even when the PLY was imported before
    similarity = read_splat_transform(transform_file) if transform_file else None

    def build(out: Path) -> dict:
        gaussians = load_ply(src)
        if similarity is not None:
            gaussians = transform_gaussians(gaussians, similarity)
        save_ply(in_spatial_order(gaussians), out / SPLAT_NAME)
        return {"gaussians": len(gaussians), "source": str(src),
                "transform": None if similarity is None else {"file": str(transform_file),
                                                              "T_mocap_splat": similarity.matrix()}}

    files = (src, transform_file) if transform_file else (src,)
    inputs = StageInputs(values=("import", str(src.resolve())), files=files,
                         code=("airvla_synth.splats.ply", "airvla_synth.splats.transform", "airvla_synth.splats.order"))
    return run_stage("splat", config.work_path / SPLAT_DIR, inputs, build)


def _copy_procedural(config, spec: SceneSpec) -> StageResult:
    room = procedural_stage(config, spec).path / SPLAT_NAME

    def build(out: Path) -> dict:
        shutil.copyfile(room, out / SPLAT_NAME)
        return {"source": "procedural", "scene": spec.name}

    return run_stage("splat", config.work_path / SPLAT_DIR, StageInputs(values=("procedural",), files=(room,)), build)


def _train(config, progress: bool) -> StageResult:
    """Train the splat from the COLMAP stage's ``<work>/colmap`` (which must exist)."""
    colmap = config.work_path / COLMAP_DIR
    transforms, points = colmap / train.TRANSFORMS_NAME, colmap / train.POINTS_NAME
    for p in (transforms, points):
        if not p.is_file():
            raise InputError("not found; run `airvla-synth colmap` first", p)
    views = train.load_transforms_views(transforms, capture_image_dirs(config), config.train.resolution_scale)

    def build(out: Path) -> dict:
        trained = train.train_splat(views, points, config.train, config.seed, progress=progress)
        save_ply(trained.gaussians, out / SPLAT_NAME)
        atomic_write_json(out / train.REPORT_NAME, trained.report)
        if trained.holdout:
            write_filmstrip({"capture": [v.image for v in trained.holdout], "trained splat": trained.holdout_renders},
                            out / train.PREVIEW_NAME, titles=[f"{v.name}: {d['psnr']:.1f} dB"
                                                              for v, d in zip(trained.holdout, trained.report[
                                                                  "holdout_views_detail"], strict=False)],
                            suptitle="held-out views: capture (top) / trained splat (bottom)")
        return {"source": "capture", "holdout_psnr": trained.report["holdout_psnr"],
                "gaussians": len(trained.gaussians)}

    inputs = StageInputs(values=("train", config.train, config.seed, [v.image.shape for v in views]),
                         files=(transforms, points, *(v.path for v in views)), code=("airvla_synth.reconstruct.train",))
    return run_stage("splat", config.work_path / SPLAT_DIR, inputs, build)


def capture_image_dirs(config) -> list[Path]:
    """Folders where the capture's images may be (``transforms.json`` names them relative to COLMAP's folder)."""
    dirs = []
    if config.capture:
        dirs.append(Path(config.capture) / "images")
    spec = load_scene(config.scene)
    if spec.splat.path:
        dirs.append(spec.resolve(spec.splat.path) / "images")
    dirs.append(config.work_path / "capture" / "images")
    return dirs


def splat_stage(config, progress: bool = True) -> StageResult:
    """Make sure ``<work>/splat/splat.ply`` exists for ``config``'s scene (see the module docstring)."""
    spec = load_scene(config.scene)
    if config.splat:
        src = Path(config.splat)
        return _import_ply(config, src, src, "splat")
    kind = "capture" if config.capture else spec.splat.kind
    if config.splat_transform and kind != "ply":
        raise InputError(f"a splat transform applies to an imported PLY (splat=<file.ply> or a scene of splat.kind "
                         f"'ply'), not to a {kind!r} splat", "command line", "splat_transform")
    if kind == "ply":
        if not spec.splat.path:
            raise InputError("splat.kind is 'ply' but splat.path is empty", spec.file, "splat.path")
        return _import_ply(config, spec.resolve(spec.splat.path), spec.file, "splat.path")
    if kind == "procedural":
        return _copy_procedural(config, spec)
    if kind == "capture":
        return _train(config, progress)
    raise InputError(f"unknown splat kind {kind!r}", spec.file, "splat.kind")


def scene_splat_path(config, progress: bool = True) -> Path:
    """The run's splat file (`splat_stage`, made when missing or stale)."""
    return splat_stage(config, progress).path / SPLAT_NAME


def load_scene_splat(config) -> Gaussians:
    """The run's scene splat, loaded."""
    return load_ply(scene_splat_path(config))
