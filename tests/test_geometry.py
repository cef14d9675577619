"""Round trips of the frame conventions (geometry.py) and the cameras (cameras.py)."""

from __future__ import annotations

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.scene.cameras import Camera, CameraRig
from airvla_synth.scene.spec import SCENES_DIR, load_scene

RNG = np.random.default_rng(42)


def random_quats(n: int) -> np.ndarray:
    q = geo.quat_normalize(RNG.normal(size=(n, 4)))
    q[q[:, 0] < 0] *= -1
    return q


def rodrigues(axis, angle) -> np.ndarray:
    """Independent reference: R = I + sin(a) K + (1 - cos(a)) K^2."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def random_pose() -> np.ndarray:
    return geo.make_transform(geo.quat_to_rotmat(random_quats(1)[0]), RNG.normal(0, 2, 3))


# ----------------------------------------------------------------------------- rotations
def test_quat_rotmat_round_trip():
    q = random_quats(200)
    R = geo.quat_to_rotmat(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(geo.rotmat_to_quat(R), q, atol=1e-12)
    # every branch of the matrix -> quaternion conversion (trace <= 0 with each axis largest)
    for axis in np.eye(3):
        Rb = rodrigues(axis, np.pi * 0.97)
        np.testing.assert_allclose(geo.quat_to_rotmat(geo.rotmat_to_quat(Rb)), Rb, atol=1e-12)


def test_axis_angle_matches_rodrigues_and_hamilton_product():
    for _ in range(20):
        axis, angle = RNG.normal(size=3), RNG.uniform(-np.pi, np.pi)
        np.testing.assert_allclose(geo.quat_to_rotmat(geo.quat_from_axis_angle(axis, angle)), rodrigues(axis, angle),
                                   atol=1e-12)
    a, b = random_quats(50), random_quats(50)
    np.testing.assert_allclose(geo.quat_to_rotmat(geo.quat_multiply(a, b)),
                               geo.quat_to_rotmat(a) @ geo.quat_to_rotmat(b), atol=1e-12)
    np.testing.assert_allclose(geo.quat_multiply(a, geo.quat_conjugate(a)), np.tile([1.0, 0, 0, 0], (50, 1)),
                               atol=1e-12)
    # q_WB maps body vectors to world: a 90 degree yaw takes body x to world y
    np.testing.assert_allclose(geo.quat_to_rotmat(geo.quat_from_yaw(np.pi / 2)) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_euler_yaw_and_angles():
    roll, pitch, yaw = 0.3, -0.4, 2.5
    q = geo.quat_from_euler_zyx(roll, pitch, yaw)
    ref = rodrigues([0, 0, 1], yaw) @ rodrigues([0, 1, 0], pitch) @ rodrigues([1, 0, 0], roll)
    np.testing.assert_allclose(geo.quat_to_rotmat(q), ref, atol=1e-12)
    assert geo.yaw_from_quat(q) == pytest.approx(yaw, abs=1e-12)
    yaws = np.linspace(-3 * np.pi, 3 * np.pi, 37)
    np.testing.assert_allclose(geo.wrap_angle(geo.yaw_from_quat(geo.quat_from_yaw(yaws)) - yaws), 0.0, atol=1e-9)
    w = geo.wrap_angle(yaws)
    assert np.all((w >= -np.pi) & (w < np.pi))
    assert float(geo.wrap_angle(np.pi)) == pytest.approx(-np.pi)
    qa = random_quats(1)[0]
    assert geo.quat_angle_between(qa, -qa) == pytest.approx(0.0, abs=1e-6)
    qb = geo.quat_multiply(qa, geo.quat_from_axis_angle([0, 1, 0], 0.7))
    assert geo.quat_angle_between(qa, qb) == pytest.approx(0.7, abs=1e-9)


def test_transforms():
    T = random_pose()
    np.testing.assert_allclose(T @ geo.invert_transform(T), np.eye(4), atol=1e-12)
    p = RNG.normal(size=(10, 3))
    np.testing.assert_allclose(geo.transform_points(geo.invert_transform(T), geo.transform_points(T, p)), p,
                               atol=1e-12)
    q = random_quats(1)[0]
    Tp = geo.pose_to_transform([1.0, 2.0, 3.0], q)
    np.testing.assert_allclose(Tp[:3, :3], geo.quat_to_rotmat(q))
    np.testing.assert_allclose(Tp[:3, 3], [1, 2, 3])


# ----------------------------------------------------------------------------- camera conventions
def test_look_at_and_project():
    eye, target = np.array([1.0, -2.0, 1.5]), np.array([0.0, 1.0, 1.0])
    T = geo.look_at(eye, target)
    cam = Camera.from_fov(T, 90.0, 64, 48)
    forward = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(T[:3, 2], forward, atol=1e-12)  # OpenCV +z is the viewing direction
    uv, z = cam.project(target[None])
    np.testing.assert_allclose(uv[0], [32.0, 24.0], atol=1e-9)  # principal point at W/2, H/2
    assert z[0] == pytest.approx(np.linalg.norm(target - eye))
    right = np.cross(forward, [0, 0, 1])
    uv2, _ = cam.project(np.array([target + 0.1 * right, target + [0, 0, 0.1]]))
    assert uv2[0, 0] > 32 and abs(uv2[0, 1] - 24) < 1e-6  # image x to the right
    assert uv2[1, 1] < 24  # world up is image up (OpenCV y down)
    # horizontal field of view: a ray at hfov / 2 lands on the right image edge (pixel centres at +0.5)
    edge = eye + forward + np.tan(np.deg2rad(45.0)) * right / np.linalg.norm(right)
    assert cam.project(edge[None])[0][0, 0] == pytest.approx(64.0)
    small = cam.scaled(32, 24)
    np.testing.assert_allclose(small.project(target[None])[0], uv / 2, atol=1e-9)


def test_opencv_opengl_round_trip():
    T = random_pose()
    T_gl = geo.opencv_to_opengl_c2w(T)
    np.testing.assert_allclose(geo.opengl_to_opencv_c2w(T_gl), T, atol=1e-12)
    np.testing.assert_allclose(T_gl[:3, 2], -T[:3, 2])  # OpenGL looks along -z
    np.testing.assert_allclose(T_gl[:3, 1], -T[:3, 1])  # and y is up
    np.testing.assert_allclose(T_gl[:3, 0], T[:3, 0])
    np.testing.assert_allclose(T_gl[:3, 3], T[:3, 3])


def test_colmap_round_trip_and_projection():
    T = random_pose()
    qvec, tvec = geo.opencv_c2w_to_colmap(T)
    assert qvec[0] >= 0
    np.testing.assert_allclose(geo.colmap_to_opencv_c2w(qvec, tvec), T, atol=1e-12)
    # COLMAP's x_cam = R(qvec) x_world + tvec is our world -> camera
    p = RNG.normal(size=(5, 3))
    np.testing.assert_allclose(p @ geo.quat_to_rotmat(qvec).T + tvec, geo.transform_points(geo.invert_transform(T), p),
                               atol=1e-12)


def test_camera_nerfstudio_and_colmap_round_trips():
    cam = Camera(random_pose(), 210.0, 205.0, 63.5, 47.0, 128, 96)
    frame = cam.to_nerfstudio_frame("images/000.png")
    np.testing.assert_allclose(np.asarray(frame["transform_matrix"]), geo.opencv_to_opengl_c2w(cam.T_WC))
    back = Camera.from_nerfstudio_frame(frame)
    shared = {k: frame.pop(k) for k in ("fl_x", "fl_y", "cx", "cy", "w", "h")}
    back_top = Camera.from_nerfstudio_frame(frame, defaults=shared)  # intrinsics at the file's top level
    qvec, tvec, params = cam.to_colmap()
    back_colmap = Camera.from_colmap(qvec, tvec, params, cam.width, cam.height)
    p = cam.position + 3.0 * cam.T_WC[:3, 2] + RNG.normal(0, 0.3, (20, 3))
    uv, z = cam.project(p)
    for other in (back, back_top, back_colmap):
        np.testing.assert_allclose(other.T_WC, cam.T_WC, atol=1e-12)
        assert (other.fx, other.fy, other.cx, other.cy, other.width, other.height) == (210, 205, 63.5, 47, 128, 96)
        np.testing.assert_allclose(other.project(p)[0], uv, atol=1e-9)


def test_projection_matches_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    cam = Camera(random_pose(), 180.0, 170.0, 66.0, 50.0, 128, 96)
    qvec, tvec, params = cam.to_colmap()
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.r_[qvec[1:], qvec[0]]), tvec)  # pycolmap quats are (x, y, z, w)
    pc = pycolmap.Camera(model="PINHOLE", width=128, height=96, params=params)
    p = cam.position + 2.0 * cam.T_WC[:3, 2] + RNG.normal(0, 0.2, (10, 3))
    ref = np.array([pc.img_from_cam(pose * x) for x in p])
    np.testing.assert_allclose(cam.project(p)[0], ref, atol=1e-8)


# ----------------------------------------------------------------------------- the rig
@pytest.mark.parametrize("name", sorted(p.name for p in SCENES_DIR.iterdir() if (p / "scene.yaml").is_file()))
def test_rig_axes(name):
    spec = load_scene(name)
    rig = CameraRig.from_spec(spec.cameras)
    fwd, down = rig.T_BC["forward"], rig.T_BC["downward"]
    for T in (fwd, down):
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    # forward camera: optical axis along body +x (tilted a little down), image down ~ body -z
    assert fwd[:3, 2] @ [1, 0, 0] > 0.95 and fwd[:3, 2][2] <= 0
    assert fwd[:3, 1] @ [0, 0, -1] > 0.95
    np.testing.assert_allclose(fwd[:3, 3], spec.cameras.forward.position)
    # downward camera: optical axis along body -z, image top = body +x (image down = body -x)
    np.testing.assert_allclose(down[:3, 2], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(down[:3, 1], [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(down[:3, 0], [0, -1, 0], atol=1e-12)  # image right = body right (-y)

    # in the world: a drone at p with yaw 90 degrees looks along world +y
    p = np.array([0.5, 0.2, 1.2])
    T_WB = geo.pose_to_transform(p, geo.quat_from_yaw(np.pi / 2))
    cam = rig.camera("forward", T_WB, 64)
    ahead = cam.position + 2.0 * (T_WB[:3, :3] @ spec.cameras.forward.optical_axis)
    np.testing.assert_allclose(cam.project(ahead[None])[0][0], [32, 32], atol=1e-9)
    dcam = rig.camera("downward", T_WB, 64)
    below = dcam.position - [0, 0, 1.0]
    np.testing.assert_allclose(dcam.project(below[None])[0][0], [32, 32], atol=1e-9)
    ahead_below = below + 0.3 * T_WB[:3, 0]  # in front of the drone (body +x): top half of the image
    assert dcam.project(ahead_below[None])[0][0, 1] < 32
    left_below = below + 0.3 * T_WB[:3, 1]  # to the drone's left: left half
    assert dcam.project(left_below[None])[0][0, 0] < 32
    ext = rig.camera("external", None, 64)
    np.testing.assert_allclose(ext.project(np.asarray(spec.cameras.external.look_at)[None])[0][0], [32, 32], atol=1e-9)
    with pytest.raises(ValueError):
        rig.camera("forward", None, 64)
    with pytest.raises(KeyError):
        rig.camera("rear", T_WB, 64)
