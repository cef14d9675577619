"""Gripper segmentation, library, compositing and the drone in the external view (issue 6)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from airvla_synth.compositing.composite import composite, composite_episode, feather_mask, to_uint8
from airvla_synth.compositing.library import GripperLibrary, build_library, load_library, save_library
from airvla_synth.compositing.segment import (
    box_pixels,
    check_consistency,
    clean_mask,
    mask_iou,
    segment_frames,
    segment_gripper,
)
from airvla_synth.config import load_config
from airvla_synth.errors import InputError

RES = 64


def _library(res: int = 32) -> GripperLibrary:
    """Three entries with distinct hard masks (wider with the aperture) and flat distinct colours."""
    aps = np.array([0.0, 0.5, 1.0])
    patches = np.zeros((3, res, res, 3), np.uint8)
    masks = np.zeros((3, res, res), np.float32)
    for k, a in enumerate(aps):
        patches[k] = (40 + 80 * k, 200 - 60 * k, 90)
        half = 3 + int(6 * a)
        masks[k, res // 2:, res // 2 - half:res // 2 + half] = 1.0
    return GripperLibrary(aps, patches, masks)


# ----------------------------------------------------------------------------- compositing
def test_composite_outside_is_render_inside_is_patch():
    rng = np.random.default_rng(0)
    lib = _library()
    renders = rng.integers(0, 256, (5, 32, 32, 3), dtype=np.uint8)
    apertures = np.array([0.0, 0.2, 0.5, 0.9, 1.0])
    out = composite_episode(renders, apertures, lib, feather=0.0)
    assert out.dtype == np.uint8 and out.shape == renders.shape
    for t, k in enumerate([0, 0, 1, 2, 2]):  # nearest entries
        m = lib.masks[k]
        np.testing.assert_array_equal(out[t][m == 0], renders[t][m == 0])
        np.testing.assert_array_equal(out[t][m == 1], lib.patches[k][m == 1])
    # float renders in [0, 1]: outside exact, inside the patch / 255
    fr = renders.astype(np.float32) / 255.0
    outf = composite_episode(fr, apertures, lib, feather=0.0)
    m = lib.masks[1]
    np.testing.assert_array_equal(outf[2][m == 0], fr[2][m == 0])
    np.testing.assert_allclose(outf[2][m == 1], lib.patches[1][m == 1] / 255.0, atol=1e-6)


def test_chosen_patch_follows_the_aperture():
    lib = _library()
    renders = np.zeros((4, 32, 32, 3), np.uint8)
    out = composite_episode(renders, np.array([1.0, 0.0, 0.6, 0.3]), lib, feather=0.0)
    # mask area of the composite grows with the aperture's entry: 1.0 -> widest, 0.0 -> narrowest
    area = (out.sum(axis=-1) > 0).sum(axis=(1, 2))
    expected = lib.masks.sum(axis=(1, 2))[[2, 0, 1, 1]]
    np.testing.assert_array_equal(area, expected)
    assert tuple(out[0, 31, 16]) == tuple(lib.patches[2, 31, 16])
    assert tuple(out[1, 31, 16]) == tuple(lib.patches[0, 31, 16])
    # blend half way between 0 and 0.5: mask is the mean of the two masks
    p, m = lib.lookup(0.25, mode="blend")
    np.testing.assert_allclose(m, 0.5 * (lib.masks[0] + lib.masks[1]))
    both = (lib.masks[0] == 1) & (lib.masks[1] == 1)
    np.testing.assert_allclose(p[both], np.rint(0.5 * (lib.patches[0][both].astype(float) + lib.patches[1][both])),
                               atol=0.5)


def test_feathered_edge_keeps_outside_and_ramps_inside():
    lib = _library()
    renders = np.full((1, 32, 32, 3), 10, np.uint8)
    out = composite_episode(renders, np.array([1.0]), lib, feather=3.0)
    m = lib.masks[2]
    np.testing.assert_array_equal(out[0][m == 0], renders[0][m == 0])
    w = feather_mask(m, 3.0)
    assert w[m == 0].max() == 0.0
    # a column on the mask's side edge (distance 1 px) has weight 1/3; the image border is not an edge
    col = int(np.flatnonzero(m[31])[0])
    assert w[31, col] == pytest.approx(1 / 3, abs=1e-6)
    assert w[31, 16] == pytest.approx(1.0)
    assert np.all(out[0][w == 1] == lib.patches[2][w == 1])
    expect = np.rint((1 - w[31, col]) * 10 + w[31, col] * lib.patches[2, 31, col].astype(float))
    np.testing.assert_array_equal(out[0, 31, col], expect)


def test_composite_single_frame_and_resizing():
    lib = _library(32)
    big = lib.resized(64, 64)
    assert big.size == (64, 64) and len(big) == 3
    renders = np.zeros((2, 64, 64, 3), np.float32)
    out = composite_episode(renders, np.array([0.5, 0.5]), lib, feather=0.0)
    np.testing.assert_allclose(out[0], composite(renders[0], big.patches[1], big.masks[1]), atol=1e-6)
    assert abs(big.masks[1].sum() / 4 - lib.masks[1].sum()) < 1.0  # area scales with the pixel count


# ----------------------------------------------------------------------------- library
def test_library_build_save_load_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    n, res = 12, 24
    apertures = np.array([0.0, 0.5, 1.0] * 4)
    masks = np.zeros((n, res, res), bool)
    images = rng.integers(0, 256, (n, res, res, 3), dtype=np.uint8)
    for i, a in enumerate(apertures):
        masks[i, 12:, 8:8 + 4 + int(8 * a)] = True
        images[i][masks[i]] = (int(50 + 100 * a), 30, 30)  # the gripper's colour depends on the aperture
    lib = build_library(images, masks, apertures + rng.uniform(-0.05, 0.05, n), bins=[0.0, 0.5, 1.0, 0.25])
    assert lib.apertures.tolist() == [0.0, 0.5, 1.0] and lib.info["empty_bins"] == [0.25]
    for k, a in enumerate(lib.apertures):
        ref = masks[np.flatnonzero(apertures == a)[0]]
        np.testing.assert_array_equal(lib.masks[k], ref.astype(np.float32))
        assert np.all(lib.patches[k][ref] == (int(50 + 100 * a), 30, 30))
    save_library(lib, tmp_path)
    back = load_library(tmp_path)
    np.testing.assert_array_equal(back.patches, lib.patches)
    np.testing.assert_array_equal(back.masks, lib.masks)
    assert back.info == lib.info
    assert sorted(p.name for p in tmp_path.glob("preview_*.png")) == [
        "preview_aperture_0.000.png", "preview_aperture_0.500.png", "preview_aperture_1.000.png"]
    with pytest.raises(InputError, match="gripper library not found"):
        load_library(tmp_path / "nowhere")


# ----------------------------------------------------------------------------- segmentation
def test_box_pixels_and_clean_mask():
    assert box_pixels([0.3, 0.55, 0.7, 1.0], 64, 64) == (19, 35, 45, 64)
    m = np.zeros((32, 32), bool)
    m[10:20, 10:20] = True
    m[2, 2] = True  # speck: removed by opening
    m[25:27, 25:27] = True  # small component < 10 % of the largest: dropped
    m[14, 14] = False  # hole: closed
    out = clean_mask(m, kernel=3, min_component_frac=0.1)
    ref = np.zeros_like(m)
    ref[10:20, 10:20] = True
    np.testing.assert_array_equal(out, ref)


def test_consistency_flags_and_repairs_outliers():
    base = np.zeros((8, 16, 16), bool)
    base[:, 8:, 5:11] = True
    base[4:, 8:, 3:13] = True  # a second aperture group with a wider mask
    groups = [0, 0, 0, 0, 1, 1, 1, 1]
    bad = base.copy()
    bad[2] = False
    bad[2, :4, :4] = True  # wrong place
    bad[6] = False  # empty
    res = check_consistency(bad, groups, threshold=0.8)
    assert res.outlier.tolist() == [False, False, True, False, False, False, True, False]
    np.testing.assert_array_equal(res.masks, base)
    assert res.iou[0] == 1.0 and res.iou[2] == 0.0


def test_sam_backend_errors_name_the_missing_file_or_package(tmp_path):
    img = np.zeros((RES, RES, 3), np.uint8)
    missing = tmp_path / "sam_vit_b.pth"
    with pytest.raises(InputError, match="SAM checkpoint file not found") as err:
        segment_gripper(img, [0.3, 0.5, 0.7, 1.0], "sam", iterations=1, kernel=0, min_component_frac=0,
                        sam_checkpoint=str(missing), sam_model_type="vit_b")
    assert str(missing) in str(err.value) and "compositing.sam_checkpoint" in str(err.value)
    with pytest.raises(InputError, match="compositing.sam_checkpoint"):
        segment_gripper(img, [0.3, 0.5, 0.7, 1.0], "sam", iterations=1, kernel=0, min_component_frac=0,
                        sam_checkpoint=None, sam_model_type="vit_b")
    bogus = tmp_path / "bogus.pth"
    bogus.write_bytes(b"not a checkpoint")
    try:
        import segment_anything  # noqa: F401
        expect = "cannot load"  # installed: the bogus file is bad input naming the checkpoint
    except ImportError:
        expect = "segment-anything package"
    with pytest.raises(InputError, match=expect):
        segment_gripper(img, [0.3, 0.5, 0.7, 1.0], "sam", iterations=1, kernel=0, min_component_frac=0,
                        sam_checkpoint=str(bogus), sam_model_type="vit_b")


def test_grabcut_needs_background_outside_the_box():
    img = np.zeros((RES, RES, 3), np.uint8)
    with pytest.raises(InputError, match="compositing.box"):
        segment_gripper(img, [0.0, 0.0, 1.0, 1.0], "grabcut", iterations=1, kernel=0, min_component_frac=0)


def test_config_rejects_an_empty_box():
    with pytest.raises(InputError, match="compositing.box"):
        load_config("ci_tiny", ["compositing.box=[0.5, 0.5, 0.4, 1.0]"])
