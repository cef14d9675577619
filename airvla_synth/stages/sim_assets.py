"""The evaluation env's assets: ``<work>/splat/splat.ply`` and ``<work>/gripper_library/library.npz``, the splat
and gripper library a run's dataset is rendered with, used as the work folder holds them. What it lacks is made
by the same stages ``run`` starts with (`airvla_synth.stages.room.room_splat`: capture, colmap, splat and the
scene check; then the gripper library), so ``evaluate`` and the env plugin need no prior run; the dataset is
not made.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.compositing.library import LIBRARY_FILE, load_library
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.assets import SimAssets
from airvla_synth.splats.ply import load_ply
from airvla_synth.stages.gripper_library import STAGE_DIR as LIBRARY_DIR
from airvla_synth.stages.gripper_library import gripper_library_stage, library_path
from airvla_synth.stages.procedural import SPLAT_NAME
from airvla_synth.stages.room import room_splat
from airvla_synth.stages.splat import SPLAT_DIR


def run_artifact_paths(config) -> tuple[Path, Path]:
    """(splat PLY, gripper library) paths in ``config``'s work folder."""
    return config.work_path / SPLAT_DIR / SPLAT_NAME, config.work_path / LIBRARY_DIR / LIBRARY_FILE


def make_run_assets(config, progress: bool = True) -> tuple[Path, Path]:
    """(splat PLY, gripper library) of ``config``'s work folder: those there (the run's room, as its dataset was
    rendered), else made by their stages (`room_splat`, whose scene check raises the InputError naming the field
    of a spec that disagrees with the splat; the gripper-library stage)."""
    splat, library = run_artifact_paths(config)
    if not splat.is_file():
        splat = room_splat(config, progress)
    if not library.is_file():
        library = library_path(gripper_library_stage(config, progress=progress))
    return splat, library


def load_run_assets(config, images: bool = True, progress: bool = True) -> SimAssets:
    """The env's assets for ``config``'s run (``images`` False: the scene spec only, nothing made), the splat and
    gripper library made first when the work folder lacks them (`make_run_assets`)."""
    spec = load_scene(config.scene_dir)
    if not images:
        return SimAssets(spec)
    splat, library = make_run_assets(config, progress)
    return SimAssets(spec, load_ply(splat), load_library(library))
