"""Capture folders, the simulated walk-through, COLMAP pose recovery + metric alignment, and the
loud failures of degenerate captures (exit 2, a message naming the cause, no output folder)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.cli import main as _cli_main
from airvla_synth.config import load_config
from airvla_synth.errors import InputError
from airvla_synth.geometry import Similarity
from airvla_synth.reconstruct import capture as cap
from airvla_synth.reconstruct.colmap import read_points_ply, robust_sim3, umeyama
from airvla_synth.scene.cameras import Camera, CameraRig
from airvla_synth.scene.obstacles import box_distance, footprint_boxes
from airvla_synth.scene.spec import load_scene


def run_cli(*argv: str) -> int:
    return _cli_main(list(argv))


# ----------------------------------------------------------------------------- helpers
def _write_images(folder: Path, images: list[np.ndarray]) -> list[str]:
    import cv2

    (folder / "images").mkdir(parents=True, exist_ok=True)
    names = []
    for k, img in enumerate(images):
        name = f"{k:04d}.png"
        cv2.imwrite(str(folder / "images" / name), img)
        names.append(name)
    return names


def _write_mocap_for(folder: Path, T_WB: np.ndarray) -> None:
    q = geo.rotmat_to_quat(T_WB[:, :3, :3])
    cap.write_mocap_csv(folder / "mocap.csv", np.arange(len(T_WB)) * 0.1, T_WB[:, :3, 3], q)


def _colmap_exit(tmp_path: Path, folder: Path, capsys, *extra: str) -> tuple[int, str]:
    work = tmp_path / "work"
    rc = run_cli("colmap", "--config", "ci_tiny", f"capture={folder}", f"work_dir={work}", *extra)
    err = capsys.readouterr().err
    assert not (work / "colmap").exists(), "a failed colmap stage must leave no output folder"
    return rc, err


@pytest.fixture(scope="module")
def ci_spec():
    return load_scene("ci_tiny")


@pytest.fixture(scope="module")
def ci_splat(ci_spec):
    from airvla_synth.splats.procedural import build_room_splat

    return build_room_splat(ci_spec)


def _simulate(folder: Path, spec, splat, T_WB: np.ndarray, width: int = 128, height: int = 96) -> None:
    """Render body poses T_WB of the ci_tiny room into a capture folder (noise-free mocap)."""
    from airvla_synth.config import load_config
    from airvla_synth.render.api import render_batch

    cfg = load_config("ci_tiny", ["walkthrough.position_noise_m=0", "walkthrough.rotation_noise_deg=0"]).walkthrough
    rig = CameraRig.from_spec(spec.cameras)
    camera = rig.camera("forward", T_WB[0], width, height)
    cap.write_simulated_capture(folder, T_WB, rig.T_BC["forward"], camera,
                                lambda cams: [r.rgb for r in render_batch(splat, cams, "cpu")], cfg,
                                np.random.default_rng(0), progress=False)


# ----------------------------------------------------------------------------- mocap.csv and capture folders
def test_mocap_csv_reads_back(tmp_path):
    rng = np.random.default_rng(1)
    p = rng.normal(size=(5, 3))
    q = geo.quat_normalize(rng.normal(size=(5, 4)))
    cap.write_mocap_csv(tmp_path / "mocap.csv", np.arange(5) * 0.5, p, q)
    t, p2, q2 = cap.read_mocap_csv(tmp_path / "mocap.csv")
    np.testing.assert_allclose(t, np.arange(5) * 0.5)
    np.testing.assert_allclose(p2, p, atol=1e-8)
    np.testing.assert_allclose(np.abs(np.sum(q2 * q, axis=1)), 1.0, atol=1e-8)


@pytest.mark.parametrize("text, where", [
    ("t,x,y,z,qw,qx,qy\n0,0,0,0,1,0,0\n", "line 1"),
    ("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0.1,0,abc,0,1,0,0,0\n", "line 3, column y"),
    ("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0.1,0,0,0,1,0,0\n", "line 3"),
    ("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0,0,0,0,1,0,0,0\n", "line 3, column t"),
    ("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,0,0,0,0\n", "line 2, column qw"),
    ("t,x,y,z,qw,qx,qy,qz\n0,0,nan,0,1,0,0,0\n", "line 2, column y"),
])
def test_malformed_mocap_names_line_and_column(tmp_path, text, where):
    path = tmp_path / "mocap.csv"
    path.write_text(text)
    with pytest.raises(InputError) as exc:
        cap.read_mocap_csv(path)
    assert str(path) in str(exc.value) and where in str(exc.value)


def test_one_mocap_row_per_image_is_required(tmp_path):
    _write_images(tmp_path, [np.zeros((8, 8, 3), np.uint8)] * 3)
    _write_mocap_for(tmp_path, geo.pose_to_transform(np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1))))
    with pytest.raises(InputError, match="2 rows but the capture has 3 images"):
        cap.load_capture(tmp_path)


def test_mocap_interpolated_at_image_times(tmp_path):
    """A 100 Hz mocap stream and images.csv time stamps: poses interpolated at the image times match
    the analytic motion (constant velocity, constant yaw rate)."""
    t = np.arange(0.0, 2.0, 0.01)
    p = np.stack([0.5 * t, np.zeros_like(t), 1.0 + 0.1 * t], axis=1)
    q = geo.quat_from_yaw(0.8 * t)
    cap.write_mocap_csv(tmp_path / "mocap.csv", t, p, q)
    names = _write_images(tmp_path, [np.zeros((8, 8, 3), np.uint8)] * 4)
    t_img = np.array([0.123, 0.5, 1.005, 1.9])
    stamps = "".join(f"{n},{ti}\n" for n, ti in zip(names, t_img, strict=True))
    (tmp_path / "images.csv").write_text("image,t\n" + stamps)
    c = cap.load_capture(tmp_path)
    np.testing.assert_allclose(c.T_WB[:, :3, 3], np.stack([0.5 * t_img, 0 * t_img, 1 + 0.1 * t_img], 1), atol=1e-9)
    np.testing.assert_allclose(geo.yaw_from_quat(geo.rotmat_to_quat(c.T_WB[:, :3, :3])), 0.8 * t_img, atol=1e-9)
    late = "".join(f"{n},{ti + 0.2}\n" for n, ti in zip(names, t_img, strict=True))
    (tmp_path / "images.csv").write_text("image,t\n" + late)
    with pytest.raises(InputError, match="outside the mocap time span"):
        cap.load_capture(tmp_path)


def test_missing_capture_folder_exit_2(tmp_path, capsys):
    rc, err = _colmap_exit(tmp_path, tmp_path / "nope", capsys)
    assert rc == 2 and "capture folder not found" in err and "nope" in err


def test_malformed_mocap_exit_2(tmp_path, capsys):
    folder = tmp_path / "cap"
    _write_images(folder, [np.zeros((8, 8, 3), np.uint8)] * 2)
    (folder / "mocap.csv").write_text("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0.1,0,0,zero,1,0,0,0\n")
    rc, err = _colmap_exit(tmp_path, folder, capsys)
    assert rc == 2 and "mocap.csv" in err and "line 3, column z" in err


# ----------------------------------------------------------------------------- walk-through
def test_walkthrough_loop_clears_obstacles_and_has_parallax(ci_spec):
    cfg = load_config("ci_tiny").walkthrough
    T_WB = cap.walkthrough_body_poses(ci_spec, cfg)
    assert T_WB.shape == (cfg.frames, 4, 4)
    p = T_WB[:, :3, 3]
    lo, hi = np.asarray(ci_spec.room.min), np.asarray(ci_spec.room.max)
    assert np.all(p > lo + cfg.clearance_m) and np.all(p < hi - cfg.clearance_m)
    for blo, bhi in footprint_boxes(ci_spec):
        assert box_distance(p, blo, bhi).min() >= cfg.clearance_m - 1e-9
    # real translation: centres spread over most of the room, heights vary
    assert np.ptp(p[:, 0]) > 0.5 * (hi[0] - lo[0]) and np.ptp(p[:, 2]) > 0.2
    # body level (FLU z up) and the forward camera looks inward (towards the room centre)
    np.testing.assert_allclose(T_WB[:, :3, 2], np.tile([0, 0, 1.0], (len(p), 1)), atol=1e-12)
    T_WC = T_WB @ CameraRig.from_spec(ci_spec.cameras).T_BC["forward"]
    to_centre = 0.5 * (lo + hi) - T_WC[:, :3, 3]
    cos = np.sum(T_WC[:, :3, 2] * to_centre, axis=1) / np.linalg.norm(to_centre, axis=1)
    assert cos.min() > 0.0 and cos.mean() > 0.5


def _views_and_sides(spec, T_WB: np.ndarray, name: str) -> tuple[int, int]:
    """(frames whose forward camera has at least half of object ``name``'s declared corners in frame, how many
    of the 8 compass octants around the object those frames look from)."""
    from airvla_synth.authoring.check import _corners, object_solids

    rig = CameraRig.from_spec(spec.cameras)
    cam = rig.camera("forward", T_WB[0], load_config("ci_tiny").walkthrough.image_size)
    pts = np.concatenate([_corners(s) for s in object_solids(spec, name)])
    octants, n = set(), 0
    for T_WC in T_WB @ rig.T_BC["forward"]:
        T_CW = np.linalg.inv(T_WC)
        pc = pts @ T_CW[:3, :3].T + T_CW[:3, 3]
        if np.any(pc[:, 2] <= 0.05):
            continue
        u, v = cam.fx * pc[:, 0] / pc[:, 2] + cam.cx, cam.fy * pc[:, 1] / pc[:, 2] + cam.cy
        if np.mean((u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)) >= 0.5:
            n += 1
            d = T_WC[:3, 3] - pts.mean(axis=0)
            octants.add(int((np.degrees(np.arctan2(d[1], d[0])) + 180.0) // 45.0) % 8)
    return n, len(octants)


def test_walkthrough_looking_at_objects_sees_each_from_several_sides(ci_spec):
    """ci_tiny's ``look_at: objects`` loop frames the table and the penguin on it in 38 and 42 of its 64 views
    from 4 compass octants (the gate from 6, the bin in its corner from 2); the same loop looking at the room centre
    frames the table in 17 views, all from one octant, the under-observed table whose fit came out 0.26 m low.
    The heading still turns at most 40 deg between frames (COLMAP's sequential matching links them)."""
    cfg = load_config("ci_tiny").walkthrough
    assert cfg.look_at == "objects"
    T_WB = cap.walkthrough_body_poses(ci_spec, cfg)
    seen = {name: _views_and_sides(ci_spec, T_WB, name) for name in ("gate", "table", "object", "bin")}
    for name, (views, sides) in seen.items():
        assert views >= 28, (name, views)
        assert sides >= (2 if name == "bin" else 4), (name, sides)
    yaw = np.unwrap(np.arctan2(T_WB[:, 1, 0], T_WB[:, 0, 0]))
    assert np.degrees(np.abs(np.diff(yaw))).max() < 40.0
    room = cap.walkthrough_body_poses(ci_spec, dataclasses.replace(cfg, look_at="room"))
    assert _views_and_sides(ci_spec, room, "table") == (17, 1)


def test_mocap_noise_has_configured_std():
    rng = np.random.default_rng(3)
    T = np.tile(np.eye(4), (4000, 1, 1))
    p, q = cap.mocap_noise(T, 0.002, 0.1, rng)
    assert abs(p.std() - 0.002) < 1e-4
    ang = np.rad2deg(geo.quat_angle_between(q, np.tile([1.0, 0, 0, 0], (len(q), 1))))
    # |rotvec| of a 3D Gaussian with per-axis std 0.1 deg: RMS = 0.1 * sqrt(3)
    assert abs(np.sqrt(np.mean(ang ** 2)) - 0.1 * np.sqrt(3)) < 0.01


# ----------------------------------------------------------------------------- Sim3
def test_umeyama_recovers_known_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(30, 3))
    R = geo.quat_to_rotmat(geo.quat_normalize(np.array([0.3, -0.2, 0.9, 0.1])))
    true = Similarity(2.5, R, np.array([1.0, -2.0, 0.5]))
    est = umeyama(src, true.apply(src))
    assert abs(est.scale - 2.5) < 1e-10
    np.testing.assert_allclose(est.rotation, R, atol=1e-10)
    np.testing.assert_allclose(est.translation, true.translation, atol=1e-10)
    T = geo.make_transform(geo.quat_to_rotmat(np.array([0.9, 0.1, 0.2, 0.3])), [0.1, 0.2, 0.3])
    moved = est.transform_pose(T)
    np.testing.assert_allclose(moved[:3, 3], true.apply(T[None, :3, 3])[0], atol=1e-9)
    np.testing.assert_allclose(moved[:3, :3], R @ T[:3, :3], atol=1e-9)


def test_robust_sim3_ignores_outliers():
    rng = np.random.default_rng(1)
    src = rng.uniform(-1, 1, size=(60, 3))
    R = geo.quat_to_rotmat(geo.quat_from_yaw(0.7))
    tgt = 3.0 * src @ R.T + [0.5, 0.0, 1.0] + rng.normal(0, 0.002, size=src.shape)
    bad = rng.choice(60, 12, replace=False)
    tgt[bad] += rng.uniform(0.5, 2.0, size=(12, 3))
    sim, inliers = robust_sim3(src, tgt, 0.02, seed=0)
    assert not inliers[bad].any() and inliers.sum() == 48
    assert abs(sim.scale - 3.0) < 0.005
    np.testing.assert_allclose(sim.rotation, R, atol=5e-3)


# ----------------------------------------------------------------------------- ci_tiny end to end
def _truth(work: Path) -> dict:
    return json.loads((work / "capture" / "ground_truth.json").read_text())


def _errors_vs_truth(work: Path) -> tuple[int, np.ndarray, np.ndarray, dict, dict]:
    """(images, centre errors m, rotation errors deg, transforms.json, truth) of the registered frames."""
    truth = _truth(work)
    tf = json.loads((work / "colmap" / "transforms.json").read_text())
    true_T = dict(zip(truth["names"], np.asarray(truth["T_WC"]), strict=True))
    err_p, err_r = [], []
    for fr in tf["frames"]:
        cam = Camera.from_nerfstudio_frame(fr, tf)
        name = Path(fr["file_path"]).name
        err_p.append(np.linalg.norm(cam.position - true_T[name][:3, 3]))
        err_r.append(np.rad2deg(geo.quat_angle_between(geo.rotmat_to_quat(cam.T_WC[:3, :3]),
                                                       geo.rotmat_to_quat(true_T[name][:3, :3]))))
    return len(true_T), np.array(err_p), np.array(err_r), tf, truth


def test_ci_tiny_colmap_rotations(ci_tiny_colmap):
    """ci_tiny's COLMAP rotations against the true poses: 0.48 deg mean / 1.58 deg max for seed 0 (0.47 / 1.58
    under the generic CPU target; seeds 6 and 8: 0.46 / 1.41 and 0.43 / 1.50), the same on every run (one
    thread). The max is at frames 5-6, where the ``look_at: objects`` heading turns ~30 deg per frame from the
    gate to the table (looking at the room centre the loop turned less: 0.50-0.53 mean, 1.2-1.3 max). The
    0.5 deg max met by gate_left (slow test) is not met at 128 x 96 px: renders of the procedural splat are
    not view-consistent enough (depth-order popping of overlapping opaque surface discs); bench/colmap.py
    prints these errors. This bound keeps them from getting worse."""
    _n, _p, err_r, _tf, _truth = _errors_vs_truth(ci_tiny_colmap)
    assert err_r.mean() < 0.55 and err_r.max() < 1.75, \
        f"rotation error mean {err_r.mean():.3f}, max {err_r.max():.3f} deg"


def test_ci_tiny_colmap_metric_poses(ci_tiny_colmap):
    """>= 95 % registered; after the Sim3 to (noisy) mocap, camera centres within 1 cm RMS of the
    TRUE poses; rotations within 3 deg (tighter: see the test above)."""
    truth = _truth(ci_tiny_colmap)
    tf = json.loads((ci_tiny_colmap / "colmap" / "transforms.json").read_text())
    assert np.allclose(tf["applied_transform"], np.eye(4)[:3])
    true_T = dict(zip(truth["names"], np.asarray(truth["T_WC"]), strict=True))
    frames = tf["frames"]
    assert len(frames) >= 0.95 * len(true_T)
    err_p, err_r = [], []
    for fr in frames:
        cam = Camera.from_nerfstudio_frame(fr, tf)
        name = Path(fr["file_path"]).name
        assert (ci_tiny_colmap / "colmap" / fr["file_path"]).resolve() == \
            (ci_tiny_colmap / "capture" / "images" / name).resolve()
        err_p.append(np.linalg.norm(cam.position - true_T[name][:3, 3]))
        err_r.append(np.rad2deg(geo.quat_angle_between(geo.rotmat_to_quat(cam.T_WC[:3, :3]),
                                                       geo.rotmat_to_quat(true_T[name][:3, :3]))))
    rms = float(np.sqrt(np.mean(np.square(err_p))))
    assert rms < 0.01, f"camera centres {1000 * rms:.1f} mm RMS from the true poses"
    assert max(err_r) < 3.0, f"rotation error up to {max(err_r):.3f} deg"
    # focal length close to the rendered camera's
    cam_true = truth["camera"]
    assert abs(tf["fl_x"] / cam_true["fx"] - 1) < 0.05 and abs(tf["fl_y"] / cam_true["fy"] - 1) < 0.05


def test_ci_tiny_colmap_artifacts_read_back(ci_tiny_colmap):
    import pycolmap

    out = ci_tiny_colmap / "colmap"
    al = json.loads((out / "alignment.json").read_text())
    for key in ("registered", "registered_ratio", "mean_reprojection_error_px", "points3D"):
        assert key in al
    s = al["sim3"]
    for key in ("scale", "rotation", "translation", "residual_rmse_m", "residual_median_m", "residual_max_m",
                "inliers"):
        assert key in s
    assert al["frame"] == "mocap" and al["registered_ratio"] >= 0.95 and s["residual_inlier_rmse_m"] < 0.01
    # the saved model is the aligned one: its camera centres equal transforms.json's
    rec = pycolmap.Reconstruction(out / "sparse" / "0")
    tf = json.loads((out / "transforms.json").read_text())
    by_name = {Path(f["file_path"]).name: Camera.from_nerfstudio_frame(f, tf) for f in tf["frames"]}
    assert rec.num_reg_images() == len(by_name) == al["registered"]
    for im in rec.images.values():
        np.testing.assert_allclose(np.asarray(im.projection_center()), by_name[im.name].position, atol=1e-6)
    ply = read_points_ply(out / "points3D.ply")
    assert len(ply["x"]) == rec.num_points3D() > 100
    normals = np.stack([ply["nx"], ply["ny"], ply["nz"]], 1)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    xyz = np.stack([ply["x"], ply["y"], ply["z"]], 1)
    spec = load_scene("ci_tiny")
    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    inside = np.all((xyz > lo - 0.1) & (xyz < hi + 0.1), axis=1)
    assert inside.mean() > 0.95, "metric points should lie inside the room"


def test_ci_tiny_colmap_skipped_when_unchanged(ci_tiny_colmap):
    stamp = ci_tiny_colmap / "colmap" / "stage.json"
    before = stamp.stat().st_mtime_ns
    assert run_cli("colmap", "--config", "ci_tiny", f"work_dir={ci_tiny_colmap}") == 0
    assert stamp.stat().st_mtime_ns == before


# ----------------------------------------------------------------------------- loud failures
def test_too_few_images_exit_2(tmp_path, ci_tiny_capture, capsys):
    import cv2

    folder = tmp_path / "three"
    _write_images(folder, [cv2.imread(str(ci_tiny_capture / "capture" / "images" / f"{k:04d}.png"))
                           for k in range(3)])
    rc, err = _colmap_exit(tmp_path, folder, capsys)
    assert rc == 2 and "too few images" in err and str(folder) in err


def test_textureless_exit_2(tmp_path, capsys):
    rng = np.random.default_rng(0)
    imgs = [np.clip(128 + rng.normal(0, 1.0, (96, 128, 3)), 0, 255).astype(np.uint8) for _ in range(10)]
    folder = tmp_path / "flat"
    _write_images(folder, imgs)
    rc, err = _colmap_exit(tmp_path, folder, capsys)
    assert rc == 2 and "no texture" in err and str(folder) in err


def test_near_duplicates_exit_2(tmp_path, ci_tiny_capture, capsys):
    import cv2

    img = cv2.imread(str(ci_tiny_capture / "capture" / "images" / "0000.png"))
    folder = tmp_path / "dups"
    _write_images(folder, [img] * 10)
    rc, err = _colmap_exit(tmp_path, folder, capsys)
    assert rc == 2 and "near-duplicate" in err and str(folder) in err


def test_pure_rotation_exit_2(tmp_path, ci_spec, ci_splat, capsys):
    """The body spins in place at the room centre: a plausible-looking sequence without parallax."""
    n = 16
    yaw = np.linspace(0.0, np.deg2rad(120.0), n)
    T_WB = geo.pose_to_transform(np.tile([0.0, -0.6, 1.2], (n, 1)), geo.quat_from_yaw(yaw))
    folder = tmp_path / "spin"
    _simulate(folder, ci_spec, ci_splat, T_WB)
    rc, err = _colmap_exit(tmp_path, folder, capsys)
    assert rc == 2 and "pure rotation" in err and str(folder) in err


def test_mocap_disagreeing_with_images_exit_2(tmp_path, ci_tiny_capture, capsys):
    """A mocap.csv whose rows are shuffled against the images: COLMAP succeeds, the Sim3 check fails."""
    folder = tmp_path / "shuffled"
    c = cap.load_capture(ci_tiny_capture / "capture")
    cap.copy_capture(c, folder)
    lines = (folder / "mocap.csv").read_text().splitlines()
    rows = lines[1:]
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(rows))
    times = [r.split(",")[0] for r in rows]
    shuffled = [",".join([times[i]] + rows[j].split(",")[1:]) for i, j in enumerate(perm)]
    (folder / "mocap.csv").write_text("\n".join([lines[0]] + shuffled) + "\n")
    rc, err = _colmap_exit(tmp_path, folder, capsys)
    assert rc == 2 and "disagree with mocap" in err and str(folder) in err


def test_sequential_pairs_wrap_only_for_a_closed_loop():
    from airvla_synth.reconstruct.colmap import closes_loop, image_pairs

    cfg = load_config("ci_tiny").colmap
    n, k = 40, cfg.overlap
    names = [f"{i:04d}.png" for i in range(n)]
    open_pairs = image_pairs(names, cfg, loop=False)
    loop_pairs = image_pairs(names, cfg, loop=True)
    assert len(open_pairs) == sum(min(k, n - 1 - i) for i in range(n))
    assert len(loop_pairs) == n * k and set(open_pairs) < set(loop_pairs)
    assert ("0000.png", "0039.png") in loop_pairs and ("0000.png", "0039.png") not in open_pairs
    s = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    circle = np.stack([np.cos(s), np.sin(s), 0 * s], 1)
    assert closes_loop(circle, 3) and not closes_loop(circle[:25], 3)


def test_given_capture_is_validated_copied_and_skipped_when_unchanged(tmp_path, ci_tiny_capture):
    src = tmp_path / "mine"
    cap.copy_capture(cap.load_capture(ci_tiny_capture / "capture"), src)
    work = tmp_path / "work"
    assert run_cli("capture", "--config", "ci_tiny", f"capture={src}", f"work_dir={work}") == 0
    copied = cap.load_capture(work / "capture")
    assert copied.names == cap.load_capture(src).names and copied.has_mocap
    np.testing.assert_allclose(copied.T_WB, cap.load_capture(src).T_WB)
    stamp = work / "capture" / "stage.json"
    before = stamp.stat().st_mtime_ns
    assert run_cli("capture", "--config", "ci_tiny", f"capture={src}", f"work_dir={work}") == 0
    assert stamp.stat().st_mtime_ns == before
    (src / "mocap.csv").write_text((src / "mocap.csv").read_text().replace("t,x,y", "t,x,why"))
    assert run_cli("capture", "--config", "ci_tiny", f"capture={src}", f"work_dir={work}") == 2
    assert stamp.stat().st_mtime_ns == before, "a bad capture must not replace the last good copy"


def test_without_mocap_poses_stay_in_colmap_frame(tmp_path, ci_tiny_capture):
    """No mocap.csv: exit 0 with a warning, alignment.json says frame "colmap", and the poses equal
    the true ones up to a similarity."""
    import shutil

    src = tmp_path / "nomocap"
    shutil.copytree(ci_tiny_capture / "capture" / "images", src / "images")
    shutil.copy(ci_tiny_capture / "capture" / "camera.json", src / "camera.json")
    work = tmp_path / "work"
    with pytest.warns(UserWarning, match="no mocap"):
        assert run_cli("colmap", "--config", "ci_tiny", f"capture={src}", f"work_dir={work}") == 0
    al = json.loads((work / "colmap" / "alignment.json").read_text())
    assert al["frame"] == "colmap" and not al["metric"] and al["sim3"] is None
    tf = json.loads((work / "colmap" / "transforms.json").read_text())
    assert tf["world_frame"].startswith("colmap")
    truth = _truth(ci_tiny_capture)
    true_c = dict(zip(truth["names"], np.asarray(truth["T_WC"])[:, :3, 3], strict=True))
    est = {Path(f["file_path"]).name: Camera.from_nerfstudio_frame(f, tf).position for f in tf["frames"]}
    names = sorted(est)
    src_c, tgt_c = np.array([est[n] for n in names]), np.array([true_c[n] for n in names])
    sim = umeyama(src_c, tgt_c)
    assert abs(sim.scale - 1.0) > 1e-3, "COLMAP's own scale is arbitrary, not metres"
    rms = np.sqrt(np.mean(np.sum((sim.apply(src_c) - tgt_c) ** 2, axis=1)))
    extent = float(np.linalg.norm(np.ptp(tgt_c, axis=0)))
    # vision alone drifts on this small, popping splat (~3 % of the loop); mocap priors remove that
    assert rms < 0.05 * extent, f"{1000 * rms:.1f} mm RMS after a Sim3 to the true centres (extent {extent:.2f} m)"
