"""The floor fit of `scene init` / `scene check` on synthetic rooms (points drawn here, with noise):
level and tilted floors, a room whose frame is y up, found through the capture's "up", and the thick floor
layer of a short splat training (the scene check's layer refit, walls left out)."""

from __future__ import annotations

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.authoring.check import FLOOR_LAYER_M, judge_floor
from airvla_synth.authoring.floor import fit_floor, up_from_body_poses
from airvla_synth.config import load_config
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.gaussians import Gaussians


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



def thick_floor_room(rng: np.random.Generator, floor_z: float = 0.0,
                     tilt_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(floor, walls) centres of a room as a short splat training leaves it (ci_tiny's 3.6 x 2.8 x 2.6 m): 500
    floor centres in a ~30 cm layer (heights normal about ``floor_z``, 8 cm deviation, as measured on ci_tiny's
    splats; the layer tilted by ``tilt_deg`` about y) and 2000 wall centres, from the floor up."""
    xy = rng.uniform([-1.8, -1.4], [1.8, 1.4], (500, 2))
    z = floor_z + np.tan(np.deg2rad(tilt_deg)) * xy[:, 0] + rng.normal(0.0, 0.08, 500)
    walls = []
    for x in (-1.8, 1.8):
        walls.append(np.c_[np.full(500, x), rng.uniform(-1.4, 1.4, 500), rng.uniform(floor_z, 2.6, 500)])
    for y in (-1.4, 1.4):
        walls.append(np.c_[rng.uniform(-1.8, 1.8, 500), np.full(500, y), rng.uniform(floor_z, 2.6, 500)])
    return np.c_[xy, z], np.concatenate(walls)


def test_layer_refit_finds_a_thick_floor_whatever_the_ransac_seed():
    """RANSAC's densest 3 cm slab of a 30 cm floor layer, drawn from the layer's lowest points, lies low in it
    and moves with the seed; the biweight refit (``layer_m``) returns the layer's centre, the same for every
    seed, level, and follows a tilted layer."""
    floor, _ = thick_floor_room(np.random.default_rng(3), floor_z=0.2)
    slab = np.array([fit_floor(floor, seed=s).height_m for s in range(20)])
    layer = [fit_floor(floor, seed=s, layer_m=0.15) for s in range(20)]
    heights = np.array([f.height_m for f in layer])
    assert slab.max() < 0.2 - 0.05 and np.ptp(slab) > 0.005, slab  # why the refit exists
    assert np.ptp(heights) < 1e-3 and abs(heights[0] - 0.2) < 0.015, heights
    assert max(f.tilt_deg for f in layer) < 1.5
    tilted, _ = thick_floor_room(np.random.default_rng(4), tilt_deg=5.0)
    fit = fit_floor(tilted, seed=0, layer_m=0.15)
    assert abs(fit.tilt_deg - 5.0) < 1.5, fit.describe()


def test_scene_check_floor_leaves_the_walls_out():
    """`judge_floor` fits the open floor (inside the walls by ``wall_clearance_m``): every seed finds the one
    height, at the layer's centre; with the walls' lowest centres in the fit it is pulled up by 2 cm."""
    floor, walls = thick_floor_room(np.random.default_rng(5))
    p = np.concatenate([floor, walls])
    n = len(p)
    g = Gaussians.from_colors(p, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), 0.02), np.full(n, 0.9),
                              np.full((n, 3), 0.5))
    spec = load_scene("ci_tiny")
    cfg = load_config("ci_tiny").scene_check
    results = [judge_floor(spec, g, cfg, seed) for seed in range(10)]
    heights = np.array([r.fit.height_m for r in results])
    assert all(r.passed for r in results), [r.message for r in results]
    assert np.ptp(heights) < 1e-3 and abs(heights[0]) < 0.015, heights
    with_walls = fit_floor(p, weights=g.opacities, seed=0, layer_m=FLOOR_LAYER_M)
    assert with_walls.height_m > heights[0] + 0.015, with_walls.describe()
