"""The capture stage: ``<work>/capture`` (images/ + mocap.csv, see `airvla_synth.reconstruct.capture`).

A given capture (``capture=<folder>``, or the scene's ``splat.path`` when its splat kind is
``capture``) is validated and copied; otherwise a walk-through is rendered with the forward camera
from the splat the scene names: ``splat=<file.ply>`` or the scene's PLY, else the procedural room.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.artifacts import StageInputs, StageResult, run_stage
from airvla_synth.randomness import CAPTURE_NOISE, stream_rng
from airvla_synth.reconstruct.capture import copy_capture, load_capture, walkthrough_body_poses, write_simulated_capture
from airvla_synth.render.api import render_batch
from airvla_synth.scene.cameras import CameraRig
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.splats.ply import load_ply
from airvla_synth.stages.procedural import SPLAT_NAME, procedural_stage

CAPTURE_DIR = "capture"


def capture_source(config, spec: SceneSpec) -> Path | None:
    """The capture folder a run reads instead of simulating one: ``config.capture``, else the scene's
    ``splat.path`` when its splat kind is "capture"; None -> simulate from the scene's splat."""
    if config.capture:
        return Path(config.capture)
    if spec.splat.kind == "capture" and spec.splat.path:
        return spec.resolve(spec.splat.path)
    return None


def walkthrough_splat(config, spec: SceneSpec) -> Path:
    """The PLY a simulated walk-through is rendered from: ``config.splat`` or the scene's PLY, else
    the procedural room (also for a "capture" scene without a folder)."""
    if config.splat:
        return Path(config.splat)
    if spec.splat.kind == "ply" and spec.splat.path:
        return spec.resolve(spec.splat.path)
    return procedural_stage(config, spec).path / SPLAT_NAME


def capture_stage(config, progress: bool = True) -> StageResult:
    """``<work>/capture``: a validated copy of the given capture, or a simulated walk-through."""
    spec = load_scene(config.scene)
    out = config.work_path / CAPTURE_DIR
    source = capture_source(config, spec)
    if source is not None:
        capture = load_capture(source)

        def copy(tmp: Path) -> dict:
            copy_capture(capture, tmp)
            return {"source": str(source), "images": len(capture), "simulated": False, "mocap": capture.has_mocap}

        inputs = StageInputs(values=("copy", str(source.resolve())), files=(source,),
                             code=("airvla_synth.reconstruct.capture",))
        return run_stage("capture", out, inputs, copy)

    splat = walkthrough_splat(config, spec)
    rig = CameraRig.from_spec(spec.cameras)
    size = config.walkthrough.image_size

    def simulate(tmp: Path) -> dict:
        gaussians = load_ply(splat)
        T_WB = walkthrough_body_poses(spec, config.walkthrough)
        camera = rig.camera("forward", T_WB[0], size)

        def render_rgb(cameras):
            return [r.rgb for r in render_batch(gaussians, cameras, config.render.backend, config.render.background)]

        write_simulated_capture(tmp, T_WB, rig.T_BC["forward"], camera, render_rgb, config.walkthrough,
                                stream_rng(config.seed, CAPTURE_NOISE), frame_dt=1.0 / config.fps,
                                progress=progress)
        return {"images": len(T_WB), "simulated": True, "mocap": True, "resolution": [size.width, size.height]}

    inputs = StageInputs(values=("simulate", config.walkthrough, spec.values(), config.seed, config.fps,
                                 config.render.background), files=(splat,),
                         code=("airvla_synth.reconstruct.capture", "airvla_synth.render.api"))
    return run_stage("capture", out, inputs, simulate)
