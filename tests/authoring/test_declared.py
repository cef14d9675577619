"""The declared-depth reference of the scene check: ray-box / ray-cylinder entry depths against an
independent answer (marching along each ray on the solid's signed distance, `Obstacle.distance`) and
against hand-computed depths."""

from __future__ import annotations

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.authoring.declared import FACE_NAMES, first_hits, pixel_rays, ray_span
from airvla_synth.scene.cameras import Camera
from airvla_synth.scene.obstacles import Obstacle


def _entry_by_marching(solid: Obstacle, origin: np.ndarray, d: np.ndarray, t_max: float = 10.0) -> float:
    """First t with signed distance <= 0 on origin + t d: fine steps, then bisection (inf: no hit)."""
    ts = np.linspace(0.0, t_max, 20001)
    dist = solid.distance(origin + ts[:, None] * d)
    inside = np.flatnonzero(dist <= 0.0)
    if not inside.size:
        return np.inf
    lo, hi = ts[inside[0] - 1], ts[inside[0]]
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if solid.distance((origin + mid * d)[None])[0] <= 0.0 else (mid, hi)
    return hi


def _rotated_box() -> Obstacle:
    axes = geo.quat_to_rotmat(geo.quat_from_axis_angle(np.array([0.3, -0.5, 0.8]), 0.7))
    return Obstacle("box", "box", np.array([0.4, -0.2, 1.1]), axes, np.array([0.5, 0.2, 0.35]))


def _cylinder() -> Obstacle:
    return Obstacle("cyl", "cylinder", np.array([-0.3, 0.5, 0.9]), np.eye(3), np.array([0.25, 0.25, 0.4]))


def test_entry_depths_match_marching_on_the_signed_distance():
    rng = np.random.default_rng(3)
    for solid in (_rotated_box(), _cylinder()):
        origin = np.array([-2.5, -1.8, 2.0])
        hits = 0
        for _ in range(150):
            target = solid.center + rng.uniform(-0.6, 0.6, 3)
            d = target - origin
            t_in, t_out, face = ray_span(solid, origin, d[None])
            expected = _entry_by_marching(solid, origin, d)
            if np.isinf(expected):
                assert np.isinf(t_in[0]) and face[0] == -1
                continue
            hits += 1
            assert abs(t_in[0] - expected) < 1e-6, (solid.shape, t_in[0], expected)
            assert t_out[0] > t_in[0]
            assert solid.distance((origin + (t_out[0] + 1e-6) * d)[None])[0] > 0  # it really leaves there
        assert hits > 30


def test_camera_z_depth_and_faces_of_an_axis_aligned_box():
    # a camera 3 m in front of a box's -x face, looking along +x: every hit pixel sees that face at z = 2.5
    box = Obstacle("b", "box", np.array([0.0, 0.0, 1.0]), np.eye(3), np.array([0.5, 0.4, 0.3]))
    cam = Camera.from_fov(geo.look_at([-3.0, 0.0, 1.0], [0.0, 0.0, 1.0]), 60.0, 41, 31)
    origin, dirs = pixel_rays(cam)
    t, _, face = ray_span(box, origin, dirs)
    hit = np.isfinite(t)
    assert np.allclose(t[hit], 2.5) and set(face[hit]) == {FACE_NAMES.index("-x")}
    # its image: |y| <= 0.4 and |z - 1| <= 0.3 at depth 2.5, projected with the pinhole model
    f = cam.fx
    j, i = np.meshgrid(np.arange(41) + 0.5, np.arange(31) + 0.5)
    inside = (np.abs((j - cam.cx) / f * 2.5) < 0.4) & (np.abs((i - cam.cy) / f * 2.5) < 0.3)
    assert np.array_equal(hit.reshape(31, 41), inside)
    # from above the top face is hit, and from below through an open face the ray enters "-z"
    t_top, _, f_top = ray_span(box, np.array([0.0, 0.0, 3.0]), np.array([[0.0, 0.0, -1.0]]))
    assert t_top[0] == 3.0 - 1.3 and FACE_NAMES[f_top[0]] == "+z"
    _, _, f_side = ray_span(_cylinder(), np.array([-2.0, 0.5, 0.9]), np.array([[1.0, 0.0, 0.0]]))
    assert FACE_NAMES[f_side[0]] == "side"


def test_first_hits_takes_the_nearest_solid():
    near = Obstacle("near", "box", np.array([1.0, 0.0, 0.0]), np.eye(3), np.full(3, 0.1))
    far = Obstacle("far", "box", np.array([3.0, 0.0, 0.0]), np.eye(3), np.full(3, 0.5))
    dirs = np.array([[1.0, 0.0, 0.0], [1.0, 0.15, 0.0], [1.0, 1.0, 0.0]])
    hits = first_hits([far, near], np.zeros(3), dirs)
    assert hits.solid.tolist() == [1, 0, -1]
    assert np.allclose(hits.depth[:2], [0.9, 2.5]) and np.isinf(hits.depth[2])
    assert np.isclose(hits.exit[0], 1.1)
