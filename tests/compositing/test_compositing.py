"""Gripper segmentation, library, compositing and the drone in the external view."""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.compositing.composite import composite, composite_episode, feather_mask, to_uint8
from airvla_synth.compositing.library import build_library, load_library, save_library
from airvla_synth.compositing.segment import (
    Segmentation,
    box_pixels,
    check_consistency,
    clean_mask,
    mask_iou,
    segment_frames,
    segment_gripper,
    segmentation_scores,
    temporal_prior,
)
from airvla_synth.config import load_config
from airvla_synth.errors import InputError

RES = 64


def run_cli(*argv: str) -> int:
    """``airvla-synth argv...`` in-process; its exit status."""
    from airvla_synth.cli import main

    return main(list(argv))


FRAME_RES = 96  # generated downward frames: the thin striped fingers need ~96 px for IoU >= 0.9
N_FRAMES = 20


@pytest.fixture(scope="module")
def tiny():
    """ci_tiny's config, spec, camera rig and procedural room splat."""
    from airvla_synth.scene.cameras import CameraRig
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.procedural import build_room_splat

    config = load_config("ci_tiny")
    spec = load_scene("ci_tiny")
    return config, spec, CameraRig.from_spec(spec.cameras), build_room_splat(spec)


@pytest.fixture(scope="module")
def frames(tiny):
    """20 generated downward frames at 96 px over floor / table / bin / object, 5 apertures."""
    from airvla_synth.compositing.frames import generate_downward_frames

    config, spec, _, scene = tiny
    return generate_downward_frames(spec, scene, N_FRAMES, config.compositing.apertures, FRAME_RES,
                                    np.random.default_rng(0), backend="cpu")


# ----------------------------------------------------------------------------- compositing
def test_composite_outside_is_render_inside_is_patch(drawn_gripper_library):
    rng = np.random.default_rng(0)
    lib = drawn_gripper_library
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


def test_chosen_patch_follows_the_aperture(drawn_gripper_library):
    lib = drawn_gripper_library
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
    blended = composite_episode(renders[:1], np.array([0.25]), lib, feather=0.0, mode="blend")
    np.testing.assert_array_equal(blended[0], composite(renders[0], p, m))


def test_feathered_edge_keeps_outside_and_ramps_inside(drawn_gripper_library):
    lib = drawn_gripper_library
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


def test_composite_single_frame_and_resizing(drawn_gripper_library):
    lib = drawn_gripper_library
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
    m[14, 14] = False  # enclosed hole: filled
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


def test_sam_backend_fails_before_any_frame_is_made(tmp_path, capsys):
    missing = tmp_path / "sam_vit_b_01ec64.pth"
    assert run_cli("gripper-library", "--config", "ci_tiny", f"work_dir={tmp_path / 'work'}", "compositing.backend=sam",
                   f"compositing.sam_checkpoint={missing}") == 2
    assert str(missing) in capsys.readouterr().err
    assert not (tmp_path / "work" / "gripper_library").exists()


def test_grabcut_needs_background_outside_the_box():
    img = np.zeros((RES, RES, 3), np.uint8)
    with pytest.raises(InputError, match="compositing.box"):
        segment_gripper(img, [0.0, 0.0, 1.0, 1.0], "grabcut", iterations=1, kernel=0, min_component_frac=0)


def test_config_rejects_an_empty_box():
    with pytest.raises(InputError, match="compositing.box"):
        load_config("ci_tiny", ["compositing.box=[0.5, 0.5, 0.4, 1.0]"])


def test_config_rejects_an_even_morphology_kernel():
    with pytest.raises(InputError, match="compositing.morph_kernel"):
        load_config("ci_tiny", ["compositing.morph_kernel=2"])


# ----------------------------------------------------------------------------- generated frames
def test_generated_frames_cover_backgrounds_apertures_and_true_masks(frames, tiny):
    from airvla_synth.compositing.frames import gripper_layer

    _, _, rig, _ = tiny
    assert len(frames) == N_FRAMES and not frames.occluded.any()
    assert set(frames.targets) == {"floor", "table", "bin", "object"}
    assert sorted(set(frames.apertures.tolist())) == [0.0, 0.25, 0.5, 0.75, 1.0]
    # every (background, aperture) pair occurs once: 4 x 5 = 20 distinct combinations
    assert len(set(zip(frames.targets, frames.apertures.tolist(), strict=True))) == N_FRAMES
    heights = frames.T_WB[:, 2, 3]
    assert heights.min() > 0.5 and np.ptp(heights) > 0.3
    # the gripper is rigid in the image: the truth depends on the aperture only, and opens with it
    area = {a: frames.masks[frames.apertures == a].sum(axis=(1, 2)) for a in np.unique(frames.apertures)}
    assert all(np.ptp(v) == 0 for v in area.values())
    # wider aperture -> fingers further apart: the mask's column span grows
    span = [np.ptp(np.flatnonzero(frames.masks[frames.apertures == a][0].any(axis=0))) for a in sorted(area)]
    assert all(b > a for a, b in zip(span, span[1:], strict=False))
    # in the truth the frame shows the gripper layer (it is in front of everything)
    k = 0
    layer = gripper_layer(frames.apertures[k], rig, FRAME_RES, "cpu")
    m = frames.masks[k] & (layer.alpha > 0.98)
    np.testing.assert_allclose(frames.images[k][m], layer.rgb[m], atol=0.03)


def test_grabcut_masks_reach_iou_09_on_generated_frames(frames, tiny):
    config, _, _, _ = tiny
    from airvla_synth.compositing.library import bin_apertures

    groups = bin_apertures(frames.apertures, config.compositing.apertures)
    seg = segment_frames(frames.images, config.compositing, groups)
    ious = np.array([mask_iou(m, t) for m, t in zip(seg.masks, frames.masks, strict=True)])
    assert len(ious) >= 20
    assert ious.min() >= 0.9, ious.round(3)
    assert all(p is not None for p in seg.priors.values())


def test_grabcut_is_weak_from_the_box_alone(frames, tiny):
    """Measured weakness: the striped light-grey fingers over a textured floor. One frame and the
    box alone (no temporal prior), GrabCut's colour models mix gripper and floor: measured mean IoU
    0.34 at 96 px (0 to 0.88 per frame), 0.32 at 128 px. The same holds when the background barely
    moves (hovering): the prior then has no evidence (`temporal_prior` returns None) and GrabCut
    falls back to the box."""
    config, _, _, _ = tiny
    cc = config.compositing
    box_only = [segment_gripper(img, cc.box, iterations=cc.grabcut_iterations, kernel=cc.morph_kernel,
                                min_component_frac=cc.min_component_frac) for img in frames.images]
    ious = np.array([mask_iou(m, t) for m, t in zip(box_only, frames.masks, strict=True)])
    assert ious.mean() < 0.7, ious.round(3)
    # hovering: four frames of the same view give no prior
    same = np.repeat(frames.images[:1], 4, axis=0)
    assert temporal_prior(same, cc.box) is None


def test_grabcut_is_weak_over_a_room_of_the_gripper_s_colour(tiny):
    """Measured weakness: a flat light-grey room (the fingers' grey, 0.82). The background hardly
    changes between frames, so there is no temporal prior and GrabCut works from the box alone on
    similar colours: measured mean IoU 0.91 with 4/8 frames below the 0.9 target at 96 px (0.70 and
    0/8 with the earlier, jittered room discs), against every frame >= 0.9 (mean 0.96) over the
    textured room. (A grey room that keeps its texture: the prior still works.)"""
    from airvla_synth.compositing.frames import generate_downward_frames
    from airvla_synth.compositing.library import bin_apertures
    from airvla_synth.splats.gaussians import Gaussians

    config, spec, _, scene = tiny
    grey = Gaussians.from_colors(scene.means, scene.quats, scene.scales, scene.opacities,
                                 np.full((len(scene), 3), 0.82, np.float32))
    fr = generate_downward_frames(spec, grey, 8, [0.0, 1.0], FRAME_RES, np.random.default_rng(0), backend="cpu")
    seg = segment_frames(fr.images, config.compositing, bin_apertures(fr.apertures, [0.0, 1.0]))
    assert all(p is None for p in seg.priors.values())
    ious = np.array([mask_iou(m, t) for m, t in zip(seg.masks, fr.masks, strict=True)])
    assert (ious < 0.9).sum() >= 2 and ious.mean() < 0.94, ious.round(3)


def test_temporal_prior_estimates_gripper_coverage(frames, tiny):
    config, _, rig, _ = tiny
    from airvla_synth.compositing.frames import gripper_layer

    a = 0.5
    sel = frames.images[frames.apertures == a]
    prior = temporal_prior(sel, config.compositing.box)
    alpha = gripper_layer(a, rig, FRAME_RES, "cpu").alpha
    # opaque gripper -> prior near 1, far background -> near 0
    assert np.median(prior[alpha > 0.98]) > 0.8
    assert np.median(prior[:FRAME_RES // 2]) < 0.2


def test_consistency_catches_a_frame_from_another_aperture(frames, tiny):
    config, _, _, _ = tiny
    truth = frames.masks.copy()
    groups = frames.apertures.copy()
    i0, i1 = np.flatnonzero(groups == 0.0)[0], np.flatnonzero(groups == 1.0)[0]
    truth[i0] = frames.masks[i1]  # a mislabelled frame: open gripper in the closed group
    res = check_consistency(truth, groups, config.compositing.consistency_iou)
    assert res.outlier.tolist() == [k == i0 for k in range(len(truth))]
    np.testing.assert_array_equal(res.masks[i0], frames.masks[i0])


def test_library_from_generated_frames_composites_the_right_gripper(frames, tiny, tmp_path):
    """End to end on rendered frames: the library's patch inside its mask is the rendered gripper."""
    config, _, rig, _ = tiny
    from airvla_synth.compositing.frames import gripper_layer

    cc = config.compositing
    lib = build_library(frames.images, frames.masks, frames.apertures, cc.apertures)
    assert lib.apertures.tolist() == cc.apertures
    for a in (0.0, 1.0):
        layer = gripper_layer(a, rig, FRAME_RES, "cpu")
        p, m = lib.lookup(a)
        inside = (m == 1) & (layer.alpha > 0.98)
        assert inside.sum() > 50
        assert np.abs(p[inside] / 255.0 - layer.rgb[inside]).max() < 0.05
    # a closed-gripper episode gets the closed mask, an open one the open mask
    renders = np.zeros((2, FRAME_RES, FRAME_RES, 3), np.float32)
    out = composite_episode(renders, np.array([0.0, 1.0]), lib, feather=0.0)
    for t, a in enumerate((0.0, 1.0)):
        drawn = out[t].max(axis=-1) > 0
        assert mask_iou(drawn, frames.masks[frames.apertures == a][0]) > 0.97


# ----------------------------------------------------------------------------- external view
def test_external_view_draws_the_drone_where_it_is(tiny):
    from airvla_synth.compositing.external import render_external_episode, scene_with_drone
    from airvla_synth.render.api import render

    _, _, rig, scene = tiny
    cam = rig.camera("external", None, 128)
    p0, p1 = np.array([-0.6, -0.4, 1.4]), np.array([-0.6, 0.5, 1.4])  # in front of the gate, clear view
    T_WB = np.stack([geo.pose_to_transform(p, geo.quat_from_yaw(0.3)) for p in (p0, p1)])
    out = render_external_episode(scene, T_WB, np.array([1.0, 0.0]), cam, backend="cpu")
    empty = render(scene, cam, backend="cpu")
    assert len(out) == 2
    centres = []
    for r, p in zip(out, (p0, p1), strict=True):
        uv, z = cam.project(p[None])
        u, v = (int(c) for c in uv[0])
        # at the drone's projected centre: opaque, and the depth is the drone's (within its 0.37 m size;
        # faint room Gaussians near the camera pull the expected depth a little closer), not the room's
        assert r.alpha[v, u] > 0.9
        assert abs(r.depth[v, u] - z[0]) < 0.25, (r.depth[v, u], z[0])
        assert empty.depth[v, u] > z[0] + 0.5
        changed = np.abs(r.rgb - empty.rgb).max(axis=-1) > 0.1
        ys, xs = np.nonzero(changed)
        centres.append(np.array([xs.mean() + 0.5, ys.mean() + 0.5]))
        assert np.linalg.norm(centres[-1] - uv[0]) < 3.0  # the changed pixels sit around the projection
    # moving the drone 0.9 m to the left moves it in the image by the projected offset
    shift = cam.project(p1[None])[0][0] - cam.project(p0[None])[0][0]
    assert np.linalg.norm(shift) > 10
    np.testing.assert_allclose(centres[1] - centres[0], shift, atol=3.0)
    # the helper for one frame is the same splat
    g = scene_with_drone(scene, T_WB[0], 1.0)
    np.testing.assert_allclose(render(g, cam, backend="cpu").rgb, out[0].rgb, atol=1e-6)



# ----------------------------------------------------------------------------- command and previews
def test_gripper_library_command_builds_reports_and_skips(tmp_path, capsys):
    work = tmp_path / "work"
    args = ("gripper-library", "--config", "ci_tiny", f"work_dir={work}", "compositing.frames=8",
            "compositing.apertures=[0.0, 1.0]")
    assert run_cli(*args) == 0
    out = work / "gripper_library"
    report = json.loads((out / "report.json").read_text())
    assert report["frames"] == 8 and report["library_apertures"] == [0.0, 1.0]
    assert len(report["per_frame"]) == 8 and all(0.0 <= r["iou"] <= 1.0 for r in report["per_frame"])
    assert report["iou_mean"] > 0.85  # 64 px, 4 frames per aperture
    lib = load_library(out)
    assert lib.size == (64, 64) and lib.apertures.tolist() == [0.0, 1.0]
    # the open gripper covers more of the image than the closed one
    assert lib.masks[1].sum() > lib.masks[0].sum()
    for name in ("preview_aperture_0.000.png", "preview_aperture_1.000.png", "segmentation.png", "stage.json"):
        assert (out / name).stat().st_size > 0
    stamp = (out / "stage.json").stat().st_mtime_ns
    capsys.readouterr()
    assert run_cli(*args) == 0
    assert "up to date" in capsys.readouterr().out
    assert (out / "stage.json").stat().st_mtime_ns == stamp
    # compositing-time keys do not rebuild the library; a segmentation key does
    assert run_cli(*args, "compositing.feather_px=3") == 0
    assert "up to date" in capsys.readouterr().out
    assert run_cli(*args, "compositing.grabcut_iterations=3") == 0
    assert "built" in capsys.readouterr().out
    assert (out / "stage.json").stat().st_mtime_ns != stamp


def test_gripper_library_from_a_folder_of_real_frames(frames, tmp_path, capsys):
    import cv2

    folder = tmp_path / "downward"
    folder.mkdir()
    rows = []
    for k, (img, a) in enumerate(zip(frames.images, frames.apertures, strict=True)):
        cv2.imwrite(str(folder / f"f{k:03d}.png"), to_uint8(img)[..., ::-1])
        rows.append({"file": f"f{k:03d}.png", "aperture": a})
    with open(folder / "apertures.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["file", "aperture"])
        w.writeheader()
        w.writerows(rows)
    work = tmp_path / "work"
    base = ("gripper-library", "--config", "ci_tiny", f"work_dir={work}", f"resolution={FRAME_RES}",
            f"compositing.frames_dir={folder}")
    assert run_cli(*base) == 0
    report = json.loads((work / "gripper_library" / "report.json").read_text())
    assert report["source"] == str(folder) and "iou_mean" not in report  # no ground truth for real frames
    lib = load_library(work / "gripper_library")
    assert lib.apertures.tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    for k, a in enumerate(lib.apertures):  # the library masks match the truth we rendered
        assert mask_iou(lib.masks[k] >= 0.5, frames.masks[frames.apertures == a][0]) > 0.9
    # bad input: exit 2 naming the file and field, and no library left behind for a later stage
    bad_work = tmp_path / "bad"
    (folder / "apertures.csv").write_text("file,aperture\nf000.png,1.5\n")
    capsys.readouterr()
    assert run_cli("gripper-library", "--config", "ci_tiny", f"work_dir={bad_work}",
                   f"compositing.frames_dir={folder}") == 2
    err = capsys.readouterr().err
    assert "apertures.csv" in err and "aperture" in err and "outside [0, 1]" in err
    assert not (bad_work / "gripper_library").exists()
    assert run_cli("gripper-library", "--config", "ci_tiny", f"work_dir={bad_work}",
                   f"compositing.frames_dir={tmp_path / 'nowhere'}") == 2


def test_compositing_preview_png(frames, tmp_path):
    import matplotlib.image as mpimg

    from airvla_synth.compositing.preview import write_compositing_preview

    lib = build_library(frames.images, frames.masks, frames.apertures, [0.0, 0.5, 1.0])
    before = np.roll(frames.images[:6], 20, axis=1)  # other backgrounds
    after = composite_episode(before, frames.apertures[:6], lib, feather=1.5)
    path = write_compositing_preview(tmp_path / "compositing.png", before, after, external=frames.images[:6],
                                     apertures=frames.apertures[:6], title="episode 0")
    img = mpimg.imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 600


def test_external_episode_equals_rendering_the_joined_splat(tiny):
    """The cpu path (scene prepared once, drone per frame) renders exactly what the joined splat does,
    also for a scene with view-dependent colour (SH degree 1 padded against the degree-0 drone)."""
    from airvla_synth.compositing.external import render_external_episode, scene_with_drone
    from airvla_synth.render.api import render
    from airvla_synth.splats.gaussians import Gaussians

    _, _, rig, scene = tiny
    rng = np.random.default_rng(3)
    sub = scene.subset(slice(0, len(scene), 4))
    sh = np.concatenate([sub.sh, rng.normal(0, 0.2, (len(sub), 3, 3)).astype(np.float32)], axis=1)
    sub = Gaussians(sub.means, sub.quats, sub.scales, sub.opacities, sh)
    cam = rig.camera("external", None, 48)
    T_WB = np.stack([geo.pose_to_transform(p, geo.quat_from_yaw(y)) for p, y in
                     ((np.array([-0.6, -0.4, 1.4]), 0.0), (np.array([-0.2, 0.3, 1.1]), 1.0))])
    aps = np.array([0.2, 0.9])
    bg = (0.1, 0.2, 0.3)
    fast = render_external_episode(sub, T_WB, aps, cam, backend="cpu", background=bg)
    for r, T, a in zip(fast, T_WB, aps, strict=True):
        ref = render(scene_with_drone(sub, T, a), cam, backend="cpu", background=bg)
        np.testing.assert_allclose(r.rgb, ref.rgb, atol=1e-6)
        np.testing.assert_allclose(r.depth, ref.depth, atol=1e-5)
        np.testing.assert_allclose(r.alpha, ref.alpha, atol=1e-6)


def test_external_episode_past_the_kept_apertures_still_equals_the_joined_splat(tiny):
    """More distinct apertures than are kept (`POSED_PARTS_KEPT`), the first coming back after it was
    dropped: every frame is still the joined splat's render."""
    from airvla_synth.compositing.external import render_external_episode, scene_with_drone
    from airvla_synth.render.api import POSED_PARTS_KEPT, render

    _, _, rig, scene = tiny
    sub = scene.subset(slice(0, len(scene), 8))
    cam = rig.camera("external", None, 32)
    aps = np.concatenate([np.linspace(0.0, 1.0, POSED_PARTS_KEPT + 2), [0.0]])
    T_WB = np.stack([geo.pose_to_transform(np.array([-0.6 + 0.02 * k, -0.4, 1.3]), geo.quat_from_yaw(0.1 * k))
                     for k in range(len(aps))])
    fast = render_external_episode(sub, T_WB, aps, cam, backend="cpu")
    for k in (0, POSED_PARTS_KEPT + 1, len(aps) - 1):
        ref = render(scene_with_drone(sub, T_WB[k], aps[k]), cam, backend="cpu")
        np.testing.assert_allclose(fast[k].rgb, ref.rgb, atol=1e-6)
        np.testing.assert_allclose(fast[k].alpha, ref.alpha, atol=1e-6)
    assert not np.allclose(fast[0].rgb, fast[len(aps) // 2].rgb)   # the drone moved and opened


@pytest.mark.parametrize("table, message", [
    (None, "apertures.csv (columns file,aperture) not found"),
    ("name,a\nf0.png,0.5\n", "columns file,aperture"),
    ("file,aperture\nf0.png,half\n", "line 2: aperture 'half' is not a number"),
    ("file,aperture\nmissing.png,0.5\n", "line 2: cannot read image"),
])
def test_frames_folder_errors_name_the_file_and_field(tmp_path, table, message):
    import cv2

    from airvla_synth.stages.gripper_library import read_frames_dir

    cv2.imwrite(str(tmp_path / "f0.png"), np.zeros((8, 8, 3), np.uint8))
    if table is not None:
        (tmp_path / "apertures.csv").write_text(table)
    with pytest.raises(InputError, match=re.escape(message)) as err:
        read_frames_dir(tmp_path, 16)
    assert str(tmp_path) in str(err.value)


def test_segmentation_scores_against_truth():
    truth = np.zeros((3, 10, 10), bool)
    truth[:, 2:7, 2:7] = True                   # 25 px, 9 of them inside the box's top-left 5 x 5 px
    raw = truth.copy()
    raw[1, :, 5:] = False                       # frame 1 keeps 15 of the 25: IoU 0.6
    cons = check_consistency(raw, None, 0.7, prune=False)   # the majority is the truth: frame 1 is repaired
    seg = Segmentation(raw, cons.masks, cons, {})
    rows, totals = segmentation_scores(seg, np.array([1.0, 1.0, 0.5]), ["floor", "table", "bin"], truth,
                                       (0.0, 0.0, 0.5, 0.5))
    assert [r["background"] for r in rows] == ["floor", "table", "bin"] and rows[2]["aperture"] == 0.5
    assert [r["outlier"] for r in rows] == [False, True, False]
    np.testing.assert_allclose([r["consistency_iou"] for r in rows], [1.0, 0.6, 1.0])
    np.testing.assert_allclose([r["iou_raw"] for r in rows], [1.0, 0.6, 1.0])
    np.testing.assert_allclose([r["iou"] for r in rows], [1.0, 1.0, 1.0])
    assert totals["truth_outside_box"] == pytest.approx(16 / 25)
    assert totals["iou_raw_mean"] == pytest.approx(2.6 / 3) and totals["iou_raw_min"] == pytest.approx(0.6)
    assert totals["iou_mean"] == 1.0 and totals["frames_iou_ge_0.9"] == 3
    rows, totals = segmentation_scores(seg, np.ones(3), ["a", "b", "c"], None, (0.0, 0.0, 0.5, 0.5))
    assert totals == {} and "iou" not in rows[0]
