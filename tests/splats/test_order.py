"""Spatial (Morton) order of a splat: a permutation that keeps the splat (same images) and packs
neighbours into the renderer's blocks; the splat stage writes imported PLYs in it."""

from __future__ import annotations

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.config import load_config
from airvla_synth.render.api import render
from airvla_synth.render.cpu import _BLOCK, prepare
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.order import morton_codes, spatial_order
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.stages.splat import splat_stage


def scattered_room(n: int, seed: int) -> Gaussians:
    """``n`` small Gaussians spread over a 6 x 4 x 2.5 m box, in random order (as a trained splat)."""
    rng = np.random.default_rng(seed)
    means = rng.uniform([-3, -2, 0], [3, 2, 2.5], (n, 3))
    sh = rng.normal(scale=0.5, size=(n, 1, 3))
    return Gaussians(means, rng.normal(size=(n, 4)), rng.uniform(0.01, 0.05, (n, 3)), rng.uniform(0.2, 0.9, n), sh)


def test_morton_codes_interleave_the_axes():
    """Codes of the box corners and of one step along each axis are the interleaved bits."""
    pts = np.array([[0, 0, 0], [1, 1, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    codes = morton_codes(np.concatenate([pts, np.full((400, 3), 0.5)]))[:5]  # 0.5 fills the percentile range
    assert codes[0] == 0 and codes[1] == (1 << 30) - 1
    assert (codes[2], codes[3], codes[4]) == (0o1111111111, 0o2222222222, 0o4444444444)


def test_spatial_order_is_a_permutation_that_keeps_the_images_and_tightens_the_blocks():
    g = scattered_room(20_000, 0)
    perm = spatial_order(g.means)
    assert np.array_equal(np.sort(perm), np.arange(len(g)))
    ordered = g.subset(perm)
    cam = Camera.from_fov(geo.look_at(np.array([-2.5, 0.0, 1.2]), np.array([0.0, 0.3, 1.0])), 80.0, 96, 72)
    a, b = render(g, cam, backend="cpu"), render(ordered, cam, backend="cpu")
    np.testing.assert_array_equal(a.rgb, b.rgb)   # random depths: no ties, the same composite
    radius = {name: float(np.median(prepare(x).block_radius)) for name, x in (("file", g), ("morton", ordered))}
    assert radius["morton"] < 0.6 * radius["file"], radius
    assert len(g) // _BLOCK > 50


def test_an_imported_ply_is_written_in_spatial_order(tmp_path):
    g = scattered_room(3_000, 1)
    src = save_ply(g, tmp_path / "room.ply")
    config = load_config("ci_tiny", [f"work_dir={tmp_path / 'work'}", f"splat={src}"])
    out = load_ply(splat_stage(config, progress=False).path / "splat.ply")
    perm = spatial_order(g.means)
    np.testing.assert_allclose(out.means, g.means[perm], atol=1e-6)
    np.testing.assert_allclose(out.opacities, g.opacities[perm], atol=1e-6)
    assert np.all(np.diff(morton_codes(out.means).astype(np.int64)) >= 0)
