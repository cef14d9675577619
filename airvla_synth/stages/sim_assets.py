"""The evaluation env's assets from a finished run: ``<work>/splat/splat.ply`` and
``<work>/gripper_library/library.npz``, the splat and gripper library the run's dataset was rendered
with. Nothing is built here: the env flies in the run's room, or says which run to make first.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.compositing.library import LIBRARY_FILE, load_library
from airvla_synth.errors import InputError
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.assets import SimAssets
from airvla_synth.splats.ply import load_ply
from airvla_synth.stages.gripper_library import STAGE_DIR as LIBRARY_DIR
from airvla_synth.stages.procedural import SPLAT_NAME
from airvla_synth.stages.splat import SPLAT_DIR


def run_artifact_paths(config) -> tuple[Path, Path]:
    """(splat PLY, gripper library) paths in ``config``'s work folder."""
    return config.work_path / SPLAT_DIR / SPLAT_NAME, config.work_path / LIBRARY_DIR / LIBRARY_FILE


def load_run_assets(config, images: bool = True) -> SimAssets:
    """The env's assets for ``config``'s run (``images`` False: the scene spec only); InputError naming the
    missing file when the run has not made it."""
    spec = load_scene(config.scene_dir)
    if not images:
        return SimAssets(spec)
    splat, library = run_artifact_paths(config)
    for path, what in ((splat, "splat"), (library, "gripper library")):
        if not path.is_file():
            raise InputError(f"no {what} in the run's work folder: run `airvla-synth run --config <config> "
                             f"work_dir={config.work_path}` for scene {config.scene!r} first (the env renders "
                             "from that run's artifacts)", path, "work_dir")
    return SimAssets(spec, load_ply(splat), load_library(library))
