"""Fixtures of the env tests that need no run: the procedural ci_tiny room with a drawn gripper library (in
memory, or written where a run leaves its splat and library), and two small "real" datasets to match."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from airvla_synth.compositing.library import GripperLibrary, save_library
from airvla_synth.scene.spec import load_scene
from airvla_synth.sim.assets import SimAssets
from airvla_synth.splats.ply import save_ply
from airvla_synth.splats.procedural import build_room_splat
from airvla_synth.stages.sim_assets import run_artifact_paths

FRONT, WRIST = "observation.images.cam_front", "observation.images.cam_wrist"


def drawn_library(res: int = 32) -> GripperLibrary:
    """Three gripper appearances with distinct masks and colours (wider with the aperture)."""
    aps = np.array([0.0, 0.5, 1.0])
    patches = np.zeros((3, res, res, 3), np.uint8)
    masks = np.zeros((3, res, res), np.float32)
    for k, a in enumerate(aps):
        patches[k] = (40 + 80 * k, 200 - 60 * k, 90)
        half = 3 + int(6 * a)
        masks[k, res // 2:, res // 2 - half:res // 2 + half] = 1.0
    return GripperLibrary(aps, patches, masks)


@pytest.fixture(scope="session")
def room_assets() -> SimAssets:
    """The ci_tiny spec, its procedural room splat and `drawn_library` (no run needed)."""
    spec = load_scene("ci_tiny")
    return SimAssets(spec, build_room_splat(spec), drawn_library())


@pytest.fixture(scope="session")
def room_work_dir(tmp_path_factory, room_assets) -> Path:
    """A work folder holding `room_assets`' splat and library where a run leaves them (`run_artifact_paths`)."""
    from airvla_synth.config import load_config

    work = tmp_path_factory.mktemp("room_work")
    splat, library = run_artifact_paths(load_config("ci_tiny", [f"work_dir={work}"]))
    splat.parent.mkdir(parents=True)
    save_ply(room_assets.gaussians, splat)
    save_library(room_assets.library, library.parent, previews=False)
    return work


@pytest.fixture(scope="session")
def matched_datasets(tmp_path_factory, teleop_dataset) -> dict[str, Path]:
    """Two "real" datasets (LeRobot's own writer) with state / action x, y, z, roll, pitch, yaw, gripper, two
    cameras of different non-square sizes (front 40 x 24, wrist 32 x 20) and no external one; "absolute" and
    "delta" actions; the absolute one's gripper reads 0.2 (closed) .. 0.8 (open) in the state and 0 .. 100 in
    the action (its stats)."""
    root = tmp_path_factory.mktemp("matched")
    out = {}
    for meaning in ("absolute", "delta"):
        path = teleop_dataset(root / meaning, meaning, height=24, width=40, episodes=1, frames=12,
                              cameras=(FRONT, WRIST))
        info_path = path / "meta" / "info.json"
        info = json.loads(info_path.read_text())
        info["features"][WRIST]["shape"] = [20, 32, 3]  # the wrist camera is smaller than the front one
        info_path.write_text(json.dumps(info))
        if meaning == "absolute":
            stats_path = path / "meta" / "stats.json"
            stats = json.loads(stats_path.read_text())
            stats["observation.state"]["min"][6], stats["observation.state"]["max"][6] = 0.2, 0.8
            stats["action"]["min"][6], stats["action"]["max"][6] = 0.0, 100.0
            stats_path.write_text(json.dumps(stats))
        out[meaning] = path
    return out


@pytest.fixture(scope="session")
def match_overrides(matched_datasets):
    """``match_overrides(meaning) -> [key=value]``: match `matched_datasets`' ``meaning`` one, the rig's forward and
    downward cameras on its two, the external one left out."""
    def overrides(meaning: str) -> list[str]:
        return [f"export.match={matched_datasets[meaning]}", f"export.cameras.forward={FRONT}",
                f"export.cameras.downward={WRIST}", "export.cameras.external=null"]

    return overrides
