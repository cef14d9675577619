"""The room a run flies and renders in, made by its stages (each skipped when its inputs are unchanged):
the splat (``capture`` and ``colmap`` first for a capture scene or a ``capture=`` folder, without a
``splat=`` override; then ``splat``: the procedural room, a PLY, or training from the COLMAP model) and the
scene check of the spec against it (``scene_check.enabled: false`` skips it; a spec that disagrees is an
`InputError`, exit status 2, naming the field). `airvla_synth.stages.run` starts with it, and
`airvla_synth.stages.sim_assets` makes it (with the gripper library) for ``evaluate`` and the env plugin.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from airvla_synth.artifacts import StageResult
from airvla_synth.scene.spec import load_scene
from airvla_synth.stages.capture import capture_stage
from airvla_synth.stages.colmap import colmap_stage
from airvla_synth.stages.scene_check import require_agreement, scene_check_stage
from airvla_synth.stages.splat import SPLAT_NAME, splat_stage

Timed = Callable[[str, Callable[[], StageResult]], StageResult]
"""``timed(name, stage) -> stage()``: how the caller runs (and times) each stage."""


def _untimed(name: str, stage: Callable[[], StageResult]) -> StageResult:
    return stage()


def room_splat(config, progress: bool = True, timed: Timed = _untimed) -> Path:
    """``<work>/splat/splat.ply`` made (or found fresh) by the capture, colmap, splat and scene_check stages
    ``config`` needs, each run through ``timed``."""
    if not config.splat and (config.capture or load_scene(config.scene).splat.kind == "capture"):
        timed("capture", lambda: capture_stage(config, progress))
        timed("colmap", lambda: colmap_stage(config, progress))
    splat = timed("splat", lambda: splat_stage(config, progress)).path / SPLAT_NAME
    if config.scene_check.enabled:  # a wrong scene.yaml stops here, not after hours of rendering
        require_agreement(config, timed("scene_check", lambda: scene_check_stage(config, progress, splat)))
    return splat
