"""The scene's solids: signed distances to boxes and cylinders, the room shell, the gate frame's bars
and posts (the geometry collision checks and the procedural room share)."""

from __future__ import annotations

import numpy as np
import pytest

from airvla_synth.config import load_config
from airvla_synth.scene.obstacles import (
    Obstacle,
    box_distance,
    clearances,
    footprint_boxes,
    gate_obstacles,
    scene_obstacles,
)
from airvla_synth.scene.spec import load_scene


@pytest.fixture(scope="module")
def ci_spec():
    return load_scene(load_config("ci_tiny").scene)


def test_obstacle_distances_analytic(ci_spec):
    box = Obstacle("b", "box", np.zeros(3), np.eye(3), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(box.distance(np.array([[2.0, 0, 0], [0, 0, 0], [2.0, 3.0, 3.0], [0.5, 0, 0]])),
                               [1.0, -1.0, np.sqrt(2.0), -0.5])
    a = np.deg2rad(30.0)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    turned = Obstacle("b", "box", np.array([1.0, 1.0, 0.0]), rot, np.array([1.0, 2.0, 3.0]))
    assert turned.distance((np.array([1.0, 1.0, 0.0]) + 3.0 * rot[:, 0])[None])[0] == pytest.approx(2.0)
    cyl = Obstacle("c", "cylinder", np.array([0, 0, 1.0]), np.eye(3), np.array([0.5, 0.5, 1.0]))
    np.testing.assert_allclose(cyl.distance(np.array([[0.3, 0.4, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 2.5],
                                                      [0.8, 0.0, 2.4]])), [-0.0, 0.5, 0.5, 0.5])
    # room shell
    c = clearances(ci_spec, np.array([[0.0, 0.0, 0.3], [1.5, 0.0, 2.0]]))
    np.testing.assert_allclose(c["floor"], [0.3, 2.0])
    np.testing.assert_allclose(c["ceiling"], [2.3, 0.6])
    np.testing.assert_allclose(c["wall"], [1.4, 0.3])


def test_gate_frame_geometry(ci_spec):
    gate = ci_spec.gate
    boxes = gate_obstacles(ci_spec)
    assert len(boxes) == 6  # 4 bars + 2 posts
    g = gate
    center = np.asarray(g.center, dtype=float)
    # every point strictly inside the opening (in the gate plane) is outside all bars; the frame ring is inside one
    inside = center + 0.39 * g.lateral + 0.39 * g.up
    assert min(b.distance(inside[None])[0] for b in boxes) == pytest.approx(0.01)
    ring = center + (g.half_width + 0.5 * gate.frame_width) * g.lateral
    assert min(b.distance(ring[None])[0] for b in boxes) < 0
    post_foot = center + (g.half_width + 0.5 * gate.frame_width) * g.lateral
    post_foot[2] = 0.05
    assert min(b.distance(post_foot[None])[0] for b in boxes) < 0
    assert [ob.name for ob in scene_obstacles(ci_spec)].count("gate") == 6


def test_footprint_boxes_contain_every_solid(ci_spec):
    """The walk-through's coarse boxes enclose the exact solids: no surface point of a solid lies outside them."""
    boxes = footprint_boxes(ci_spec)
    rng = np.random.default_rng(0)
    for ob in scene_obstacles(ci_spec):
        local = rng.uniform(-1, 1, (500, 3)) * ob.half
        if ob.shape == "cylinder":
            local[:, :2] *= 1 / np.sqrt(2)
        pts = ob.center + local @ ob.axes.T
        d = np.min([box_distance(pts, lo, hi) for lo, hi in boxes], axis=0)
        assert d.max() < 1e-9, ob.name
