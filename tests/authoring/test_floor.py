"""The floor fit of `scene init` / `scene check` on synthetic rooms (points drawn here, with noise):
level and tilted floors, and a room whose frame is y up, found through the capture's "up"."""

from __future__ import annotations

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.authoring.floor import fit_floor, up_from_body_poses


def room_points(rng: np.random.Generator, n: int = 4000, floor_z: float = 0.1) -> np.ndarray:
    """A 6 x 5 x 3 m room's floor, walls, ceiling and a table top, 1 cm noise."""
    parts = []
    u = rng.uniform(size=(n, 2))
    parts.append(np.c_[-3 + 6 * u[:, 0], -2.5 + 5 * u[:, 1], np.full(n, floor_z)])  # floor
    parts.append(np.c_[-3 + 6 * u[:, 0], -2.5 + 5 * u[:, 1], np.full(n, floor_z + 3.0)][: n // 3])  # ceiling
    for x in (-3.0, 3.0):
        parts.append(np.c_[np.full(n, x), -2.5 + 5 * u[:, 0], floor_z + 3 * u[:, 1]][: n // 2])
    for y in (-2.5, 2.5):
        parts.append(np.c_[-3 + 6 * u[:, 0], np.full(n, y), floor_z + 3 * u[:, 1]][: n // 2])
    parts.append(np.c_[1.4 + 1.2 * u[:, 0], -0.4 + 0.8 * u[:, 1], np.full(n, floor_z + 0.75)][: n // 4])  # table
    p = np.concatenate(parts)
    return p + rng.normal(0.0, 0.01, p.shape)


def test_level_floor_height_and_tilt():
    rng = np.random.default_rng(0)
    fit = fit_floor(room_points(rng, floor_z=0.1))
    assert abs(fit.height_m - 0.1) < 0.005 and fit.tilt_deg < 0.5 and fit.likely_axis_swap() is None
    assert fit.rms_m < 0.015 and fit.inliers > 3000


def test_tilted_floor_is_measured():
    rng = np.random.default_rng(1)
    R = geo.quat_to_rotmat(geo.quat_from_axis_angle(np.array([0.6, 0.8, 0.0]), np.deg2rad(5.0)))
    fit = fit_floor(room_points(rng) @ R.T)
    assert abs(fit.tilt_deg - 5.0) < 0.3 and fit.likely_axis_swap() is None


def test_y_up_frame_shows_through_the_capture_up_and_hides_without_it():
    rng = np.random.default_rng(2)
    to_y_up = geo.quat_to_rotmat(geo.quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), -np.pi / 2))  # z -> +y
    p = room_points(rng) @ to_y_up.T
    # a walk-through carried upright: body z up in the true frame, then expressed in the y-up frame
    yaw = rng.uniform(-np.pi, np.pi, 50)
    T_WB = geo.make_transform(to_y_up @ geo.quat_to_rotmat(geo.quat_from_yaw(yaw)), np.zeros((50, 3)))
    up = up_from_body_poses(T_WB)
    assert np.allclose(up, [0.0, 1.0, 0.0], atol=1e-9)
    fit = fit_floor(p, up)
    assert fit.tilt_deg > 89.0 and fit.likely_axis_swap() == "+y up"
    # searching along +z instead finds a wall that looks like a level floor: why the capture's up is used
    assert fit_floor(p).tilt_deg < 1.0
