"""``scene init``: a new ``scenes/<name>/scene.yaml`` from a real room's capture or splat.

Where the points come from, the capture's mocap or an imported splat:

- ``--capture <folder>`` (images/ + mocap.csv, as ``capture=``): the COLMAP stage is run on it (or
  reused when unchanged) into ``<work>`` (``work_dir``, default ``outputs/<name>``) with the camera rig
  of ``--rig-from``, and its ``points3D.ply`` (mocap frame) is what the room is estimated from; the
  spec's splat is that capture (``kind: capture``), and its CSV flight logs are listed as seeds;
- ``--splat <file.ply>`` (with ``--splat-transform`` when it is not in the mocap frame): the splat's
  opaque centres; the spec's splat is that PLY (``kind: ply``). Given with ``--capture`` too, the
  capture is only read for its seed flights and its mocap's "up".

The floor is fitted (`airvla_synth.authoring.floor.fit_floor`) below the points along the capture's
mocap "up" (+z without a capture): further than ``scene_check.floor_error_deg`` from level is an
`InputError` naming the capture's mocap.csv (or the splat and its transform), beyond
``scene_check.floor_warn_deg`` a warning. Then `airvla_synth.authoring.template.scene_yaml` writes the
spec (atomically; an existing one only with ``force``).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import atomic_write_text
from airvla_synth.authoring.floor import FloorFit, fit_floor, up_from_body_poses
from airvla_synth.authoring.template import RoomEstimate, room_from_points, scene_yaml, seed_flights
from airvla_synth.errors import InputError
from airvla_synth.reconstruct.capture import load_capture
from airvla_synth.reconstruct.colmap import read_points_ply
from airvla_synth.reconstruct.train import POINTS_NAME
from airvla_synth.scene.spec import SCENES_DIR, SceneSpec, load_scene
from airvla_synth.splats.ply import load_ply
from airvla_synth.splats.transform import read_splat_transform, transform_gaussians
from airvla_synth.stages.colmap import colmap_stage

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
SPLAT_OPACITY = 0.5
"""Splat centres at least this opaque are the room's points."""
PROCEDURAL_GAUSSIANS = 50000
"""``splat.gaussians`` written into a new spec (the procedural room of the spec: the gripper library and
simulated captures render it)."""


@dataclass(frozen=True)
class SceneInit:
    """What ``scene init`` wrote: the spec ``path``, the room and floor it estimated, the seed flights it
    listed, and ``warnings`` for the author."""

    path: Path
    room: RoomEstimate
    floor: FloorFit
    seeds: list[Path]
    warnings: list[str] = field(default_factory=list)


def scene_folder(name: str) -> Path:
    """``scenes/<name>``, or the folder ``name`` when it is a path (contains a slash)."""
    folder = Path(name) if ("/" in name or Path(name).is_absolute()) else SCENES_DIR / name
    if not NAME_PATTERN.match(folder.name):
        raise InputError(f"a scene name is letters, digits, '_', '-' and '.', got {folder.name!r}", "command line",
                         "name")
    return folder


def scene_argument(folder: Path) -> str:
    """How later commands name the scene: its folder name under scenes/, else its path."""
    return folder.name if folder.resolve().parent == SCENES_DIR.resolve() else str(folder)


def _floor_error(fit: FloorFit, capture: Path | None, splat: Path | None, transform: Path | None,
                 colmap_dir: Path | None) -> tuple[str, Path, str | None]:
    swap = fit.likely_axis_swap()
    what = f"the floor is not level in the mocap frame: {fit.describe()}"
    hint = (f" The floor's normal lies along {swap.split()[0]}: the mocap frame looks {swap!r}, not z up."
            if swap else "")
    if capture is not None:
        where = f"; the COLMAP model was aligned to it ({colmap_dir / 'alignment.json'})" if colmap_dir else ""
        return (f"{what}.{hint} The world frame must be z up (docs/conventions.md): convert mocap.csv's positions "
                f"and attitudes to a z-up frame (for a y-up system, (x, y, z) -> (x, -z, y) and the same rotation "
                f"applied to each attitude) and run scene init again{where}",
                capture / "mocap.csv", None)
    if transform is not None:
        return (f"{what}.{hint} The transform does not bring the splat into a z-up mocap frame", transform, None)
    return (f"{what}.{hint} Give the transform that brings the splat into the mocap frame (--splat-transform)",
            splat, None)


def scene_init(config, name: str, capture: Path | None = None, splat: Path | None = None,
               splat_transform: Path | None = None, rig_from: str | None = None, force: bool = False,
               progress: bool = True) -> SceneInit:
    """Write ``scenes/<name>/scene.yaml`` (see the module doc)."""
    folder = scene_folder(name)
    target = folder / "scene.yaml"
    if target.exists() and not force:
        raise InputError("already exists; pass --force to overwrite it", target)
    capture = Path(capture) if capture else (Path(config.capture) if config.capture else None)
    splat = Path(splat) if splat else (Path(config.splat) if config.splat else None)
    splat_transform = Path(splat_transform) if splat_transform else (
        Path(config.splat_transform) if config.splat_transform else None)
    if capture is None and splat is None:
        raise InputError("give the room: --capture <folder> (images/ + mocap.csv) or --splat <file.ply>",
                         "command line", "--capture")
    if splat_transform is not None and splat is None:
        raise InputError("--splat-transform applies to --splat", "command line", "--splat-transform")
    rig: SceneSpec = load_scene(rig_from or config.scene)
    cfg = config.scene_check

    up = np.array([0.0, 0.0, 1.0])
    seeds: list[Path] = []
    colmap_dir = None
    if capture is not None:
        cap = load_capture(capture)
        if not cap.has_mocap:
            raise InputError("no mocap.csv: scene init needs the capture's mocap poses (the world frame is the "
                             "mocap frame)", capture)
        up = up_from_body_poses(cap.T_WB)
        seeds = seed_flights(capture)
    if splat is not None:
        gaussians = load_ply(splat)
        if splat_transform is not None:
            gaussians = transform_gaussians(gaussians, read_splat_transform(splat_transform))
        keep = gaussians.opacities >= SPLAT_OPACITY
        points, weights = gaussians.means[keep].astype(float), gaussians.opacities[keep].astype(float)
        points_text = f"the splat's {int(keep.sum())} centres with opacity >= {SPLAT_OPACITY}"
        source = {"kind": "ply", "path": str(splat.resolve()), "gaussians": PROCEDURAL_GAUSSIANS, "texture_seed": 0}
        source_text = f"the splat {splat}" + (f" (with {splat_transform})" if splat_transform else "")
    else:
        work = Path(config.work_dir) if config.work_dir else Path("outputs") / folder.name
        colmap_config = dataclasses.replace(config, capture=str(capture), scene=rig.directory, work_dir=str(work),
                                            splat=None, splat_transform=None)
        colmap_dir = colmap_stage(colmap_config, progress).path
        xyz = read_points_ply(colmap_dir / POINTS_NAME)
        points = np.stack([xyz["x"], xyz["y"], xyz["z"]], axis=1).astype(float)
        weights = None
        points_text = f"the {len(points)} COLMAP points of the capture ({colmap_dir})"
        source = {"kind": "capture", "path": str(capture.resolve()), "gaussians": PROCEDURAL_GAUSSIANS,
                  "texture_seed": 0}
        source_text = f"the capture {capture}"
    try:
        floor = fit_floor(points, up, weights, cfg.floor_inlier_m, config.seed)
    except ValueError as exc:
        raise InputError(f"cannot fit a floor to {points_text}: {exc}", capture or splat) from exc
    warnings = []
    if floor.tilt_deg > cfg.floor_error_deg:
        message, path, fld = _floor_error(floor, capture, splat, splat_transform, colmap_dir)
        raise InputError(message, path, fld)
    if floor.tilt_deg > cfg.floor_warn_deg:
        warnings.append(f"the floor is {floor.tilt_deg:.1f} deg from level ({floor.describe()}): the alignment to the "
                        f"mocap frame may be poor (scene_check.floor_warn_deg = {cfg.floor_warn_deg})")
    room = room_from_points(points, floor)
    if not all(a < b for a, b in zip(room.min, room.max, strict=True)):
        raise InputError(f"no room fits the points (bounds {room.min} .. {room.max})", capture or splat)
    check_extra = f" splat_transform={splat_transform}" if splat_transform else ""
    splat_note = (f"   # in its trainer's frame: pass splat_transform={splat_transform} to every command"
                  if splat_transform else "")
    text = scene_yaml(folder.name, points, room, floor, rig, source, seeds, source_text, points_text,
                      scene_argument(folder), check_extra, splat_note)
    atomic_write_text(target, text)
    return SceneInit(target, room, floor, seeds, warnings)
