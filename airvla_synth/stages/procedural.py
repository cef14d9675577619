"""The procedural-room stage: ``<work>/procedural/splat.ply``, the room the scene spec describes.

Built for every scene kind (whatever ``splat.kind`` says): the simulated capture walk-through and
the gripper library render it, and a ``procedural`` scene uses it as its splat. Rebuilt when the
spec or the generator's code changes.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.artifacts import StageInputs, StageResult, run_stage
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.splats.procedural import build_room_splat

PROCEDURAL_DIR = "procedural"
SPLAT_NAME = "splat.ply"


def procedural_stage(config, spec: SceneSpec | None = None) -> StageResult:
    """``<work>/procedural/splat.ply``: the scene's procedural room, built once per spec and generator code."""
    spec = spec or load_scene(config.scene)

    def build(out: Path) -> dict:
        gaussians = build_room_splat(spec)
        save_ply(gaussians, out / SPLAT_NAME)
        return {"gaussians": len(gaussians), "source": "procedural", "scene": spec.name}

    inputs = StageInputs(values=(spec.values(),), code=("airvla_synth.splats.procedural", "airvla_synth.splats.ply"))
    return run_stage("procedural", config.work_path / PROCEDURAL_DIR, inputs, build)


def load_procedural_splat(config) -> Gaussians:
    """The scene's procedural room, loaded."""
    return load_ply(procedural_stage(config).path / SPLAT_NAME)
