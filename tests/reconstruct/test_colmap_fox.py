"""Slow COLMAP checks: the real fox capture against its reference poses, the simulated gate_left
walk-through against its true poses, and the pipeline's accuracy on a view-consistent splat.

Run with ``pytest -m slow tests/reconstruct/test_colmap_fox.py`` (several CPU-minutes each).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.cli import main as cli_main
from airvla_synth.reconstruct.colmap import umeyama
from airvla_synth.scene.cameras import Camera

pytestmark = pytest.mark.slow


def _poses(transforms: Path) -> dict[str, np.ndarray]:
    """image file name -> OpenCV T_WC from a nerfstudio transforms.json (frames with an image only)."""
    tf = json.loads(transforms.read_text())
    out = {}
    for fr in tf["frames"]:
        path = transforms.parent / fr["file_path"]
        if path.is_file():
            out[path.name] = geo.opengl_to_opencv_c2w(np.asarray(fr["transform_matrix"], dtype=float))
    return out


def _errors(est: dict[str, np.ndarray], ref: dict[str, np.ndarray], sim3: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per-image centre error and rotation error (deg) of ``est`` vs ``ref`` (after a Sim3 when asked)."""
    names = sorted(set(est) & set(ref))
    src = np.array([est[n][:3, 3] for n in names])
    tgt = np.array([ref[n][:3, 3] for n in names])
    R = np.eye(3)
    if sim3:
        s = umeyama(src, tgt)
        src, R = s.apply(src), s.rotation
    pos = np.linalg.norm(src - tgt, axis=1)
    rot = np.array([np.rad2deg(geo.quat_angle_between(geo.rotmat_to_quat(R @ est[n][:3, :3]),
                                                      geo.rotmat_to_quat(ref[n][:3, :3]))) for n in names])
    return pos, rot


def test_fox_real_capture(shared_data, tmp_path):
    """All 50 hand-held frames registered; after a Sim3 to the reference centres ATE < 0.5 % of the
    scene extent and median rotation error < 0.5 deg (no mocap: COLMAP frame, with a warning)."""
    fox = shared_data / "fox"
    with pytest.warns(UserWarning, match="no mocap"):
        assert cli_main(["colmap", f"capture={fox}", f"work_dir={tmp_path}"]) == 0
    al = json.loads((tmp_path / "colmap" / "alignment.json").read_text())
    assert al["frame"] == "colmap" and al["sim3"] is None
    est = _poses(tmp_path / "colmap" / "transforms.json")
    ref = _poses(fox / "transforms.json")
    assert len(ref) == 50 and len(est) == 50
    pos, rot = _errors(est, ref, sim3=True)
    centres = np.array([T[:3, 3] for T in ref.values()])
    extent = float(np.linalg.norm(centres.max(0) - centres.min(0)))
    ate = float(np.sqrt(np.mean(pos ** 2)))
    print(f"fox: {len(est)}/50 registered, ATE {100 * ate / extent:.3f} % of {extent:.2f}, rotation median "
          f"{np.median(rot):.3f} deg, s/img {al['seconds_per_image']}")
    assert ate < 0.005 * extent, f"ATE {ate:.4f} = {100 * ate / extent:.3f} % of the extent {extent:.2f}"
    assert np.median(rot) < 0.5, f"median rotation error {np.median(rot):.3f} deg"


@pytest.fixture(scope="module")
def gate_left_work(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("gate_left")
    assert cli_main(["colmap", "--config", "gate_left", f"work_dir={work}"]) == 0
    return work


def _vs_truth(work: Path) -> tuple[int, np.ndarray, np.ndarray]:
    truth = json.loads((work / "capture" / "ground_truth.json").read_text())
    ref = dict(zip(truth["names"], np.asarray(truth["T_WC"]), strict=True))
    tf = json.loads((work / "colmap" / "transforms.json").read_text())
    est = {Path(f["file_path"]).name: Camera.from_nerfstudio_frame(f, tf).T_WC for f in tf["frames"]}
    pos, rot = _errors(est, ref, sim3=False)
    return len(truth["names"]), pos, rot


def test_gate_left_registration_and_centres(gate_left_work):
    """>= 95 % registered; camera centres within 1 cm RMS of the TRUE poses (metric mocap frame)."""
    n, pos, rot = _vs_truth(gate_left_work)
    print(f"gate_left: {len(pos)}/{n} registered, centres {1000 * np.sqrt(np.mean(pos ** 2)):.2f} mm RMS, "
          f"rotation mean {rot.mean():.3f} max {rot.max():.3f} deg")
    assert len(pos) >= 0.95 * n
    assert np.sqrt(np.mean(pos ** 2)) < 0.01


def test_gate_left_rotations(gate_left_work):
    """Every rotation within 0.5 deg of the truth (measured 0.22 mean / 0.49 max with the room's smaller,
    unjittered discs; 0.44 / 0.87 with the old overlapping ones, whose depth-order popping biased COLMAP)."""
    _n, _pos, rot = _vs_truth(gate_left_work)
    assert rot.max() < 0.5, f"rotation error mean {rot.mean():.3f}, max {rot.max():.3f} deg"


def test_view_consistent_splat_accuracy(tmp_path):
    """The ci_tiny walk-through (256 x 192) rendered from the room splat with its Gaussians shrunk to
    0.6 x (the discs no longer overlap: no depth-order popping, and the gaps between them make sharp,
    view-consistent corners): centres within 1 cm RMS and every rotation within 0.5 deg of the truth.
    Isolates COLMAP + alignment accuracy from the splat's view consistency."""
    from airvla_synth.config import load_config
    from airvla_synth.reconstruct import capture as cap
    from airvla_synth.render.api import render_batch
    from airvla_synth.scene.cameras import CameraRig
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.gaussians import Gaussians
    from airvla_synth.splats.procedural import build_room_splat
    from airvla_synth.stages.colmap import colmap_stage

    spec = load_scene("ci_tiny")
    g = build_room_splat(spec)
    g = Gaussians(g.means, g.quats, 0.6 * g.scales, g.opacities, g.sh)
    config = load_config("ci_tiny", [f"work_dir={tmp_path / 'work'}", f"capture={tmp_path / 'cap'}",
                                     "walkthrough.resolution=256x192"])
    rig = CameraRig.from_spec(spec.cameras)
    T_WB = cap.walkthrough_body_poses(spec, config.walkthrough)
    camera = rig.camera("forward", T_WB[0], config.walkthrough.image_size)
    cap.write_simulated_capture(tmp_path / "cap", T_WB, rig.T_BC["forward"], camera,
                                lambda cams: [r.rgb for r in render_batch(g, cams, "cpu")], config.walkthrough,
                                np.random.default_rng(0), progress=False)
    colmap_stage(config, progress=False)
    n, pos, rot = _vs_truth(tmp_path / "work")
    assert len(pos) >= 0.95 * n
    assert np.sqrt(np.mean(pos ** 2)) < 0.01
    assert rot.max() < 0.5, f"rotation error mean {rot.mean():.3f}, max {rot.max():.3f} deg"
