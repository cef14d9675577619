"""The COLMAP stage: ``<work>/colmap`` (sparse model, transforms.json, points3D.ply, alignment.json)
from the capture stage's folder, through `airvla_synth.reconstruct.colmap.run_colmap`.

The folder only appears when every check of the reconstruction passed; a failing capture raises
`ColmapFailure` (an `InputError`, exit status 2) naming the user's capture folder.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.artifacts import StageInputs, StageResult, run_stage
from airvla_synth.reconstruct.capture import load_capture
from airvla_synth.reconstruct.colmap import ColmapFailure, run_colmap
from airvla_synth.scene.cameras import CameraRig
from airvla_synth.scene.spec import load_scene
from airvla_synth.stages.capture import capture_source, capture_stage

COLMAP_DIR = "colmap"


def colmap_stage(config, progress: bool = True) -> StageResult:
    """Run the capture stage if needed, then COLMAP into ``<work>/colmap``; the summary is
    ``alignment.json`` (registration, reprojection, the Sim3 to mocap)."""
    capture_dir = capture_stage(config, progress).path
    spec = load_scene(config.scene)
    T_BC = CameraRig.from_spec(spec.cameras).T_BC["forward"]
    source = capture_source(config, spec)

    def build(tmp: Path) -> dict:
        try:
            return run_colmap(load_capture(capture_dir), tmp, config.colmap, T_BC, config.seed, progress)
        except ColmapFailure as exc:
            if source is None:
                raise
            raise ColmapFailure(exc.cause, exc.detail, source) from None  # name the user's folder, not our copy

    inputs = StageInputs(values=(config.colmap, config.seed, T_BC), files=(capture_dir,),
                         code=("airvla_synth.reconstruct.colmap",))
    return run_stage("colmap", config.work_path / COLMAP_DIR, inputs, build)
