"""Procedural room splats, the drone asset and the scene's splat source."""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.config import load_config
from airvla_synth.scene.cameras import Camera, CameraRig
from airvla_synth.scene.spec import SCENES_DIR, load_scene
from airvla_synth.splats.drone_asset import PARTS, drone_splat, finger_gap, gripper_image_box
from airvla_synth.splats.procedural import ROOM_PARTS, build_room_parts, build_room_splat

SCENES = sorted(p.name for p in SCENES_DIR.iterdir() if (p / "scene.yaml").is_file())


@lru_cache(maxsize=4)
def parts_of(name: str):
    return build_room_parts(load_scene(name))


def test_deterministic_from_texture_seed():
    spec = load_scene("ci_tiny")
    a, b = build_room_splat(spec), build_room_splat(spec)
    for field in ("means", "quats", "scales", "opacities", "sh"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    splat = dataclasses.replace(spec.splat, texture_seed=spec.splat.texture_seed + 1)
    reseeded = dataclasses.replace(spec, splat=splat)
    other = build_room_splat(reseeded)
    assert not np.array_equal(a.sh, other.sh)  # another seed, another texture


@pytest.mark.parametrize("name", SCENES)
def test_budget_and_room_coverage(name):
    spec = load_scene(name)
    parts = parts_of(name)
    assert set(parts) == set(ROOM_PARTS)
    total = sum(len(p) for p in parts.values())
    assert abs(total - spec.splat.gaussians) < 0.05 * spec.splat.gaussians
    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    means = np.concatenate([p.means for p in parts.values()])
    assert np.all(means >= lo - 1e-3) and np.all(means <= hi + 1e-3)
    room = np.concatenate([parts[k].means for k in ("floor", "ceiling", "walls")])
    extent = hi - lo
    np.testing.assert_allclose(room.min(0), lo, atol=0.03 * extent.max())
    np.testing.assert_allclose(room.max(0), hi, atol=0.03 * extent.max())
    # every 0.5 m cell of the floor has Gaussians (no holes in the budget)
    floor = parts["floor"].means
    cells = np.floor((floor[:, :2] - lo[:2]) / 0.5).astype(int)
    n_cells = np.ceil(extent[:2] / 0.5).astype(int)
    assert len({tuple(c) for c in cells}) == n_cells[0] * n_cells[1]
    for g in parts.values():
        assert np.all(np.isfinite(g.means)) and np.all(g.scales > 0)
        np.testing.assert_allclose(np.linalg.norm(g.quats, axis=1), 1.0, atol=1e-5)


def test_surfaces_are_flat_discs_and_denser_near_the_course():
    parts = parts_of("gate_left")
    walls = parts["walls"]
    s = np.sort(walls.scales, axis=1)
    assert np.all(s[:, 0] < 0.1 * s[:, 1])  # one tiny scale along the normal
    assert np.all(walls.opacities > 0.95)
    # the normal (local z) of the floor discs is world z
    R = geo.quat_to_rotmat(parts["floor"].quats)
    np.testing.assert_allclose(np.abs(R[:, :, 2] @ [0, 0, 1]), 1.0, atol=1e-5)
    # the course's objects get smaller Gaussians than the far walls and the ceiling
    med = {k: np.median(parts[k].scales.max(1)) for k in parts}
    assert med["gate"] < med["walls"] and med["object"] < med["walls"] and med["walls"] < med["ceiling"]
    # and near the course the floor is denser than in its far corner
    spec = load_scene("gate_left")
    f = parts["floor"]
    near = np.linalg.norm(f.means[:, :2] - np.asarray(spec.gate.center)[:2], axis=1) < 0.5
    far = np.linalg.norm(f.means[:, :2] - np.asarray(spec.room.min)[:2], axis=1) < 0.5
    assert np.median(f.scales[near].max(1)) < 0.8 * np.median(f.scales[far].max(1))


@pytest.mark.parametrize("name, yaw_deg", [("gate_left", None), ("gate_right", None), ("ci_tiny", 35.0)])
def test_gate_frame_lies_in_the_frame_region(name, yaw_deg):
    spec = load_scene(name)
    if yaw_deg is None:
        gate = parts_of(name)["gate"]
    else:  # a turned gate: the frame turns with it
        spec = dataclasses.replace(spec, gate=dataclasses.replace(spec.gate, yaw_deg=yaw_deg))
        gate = build_room_parts(spec)["gate"]
    local = (gate.means - np.asarray(spec.gate.center)) @ spec.gate.axes  # (normal, lateral, up)
    w, h = spec.gate.opening
    fw, fd = spec.gate.frame_width, spec.gate.frame_depth
    tol = 1e-3
    assert np.all(np.abs(local[:, 0]) <= 0.5 * fd + tol)
    assert np.all(np.abs(local[:, 1]) <= 0.5 * w + fw + tol)
    assert np.all(local[:, 2] <= 0.5 * h + fw + tol)
    assert local[:, 2].min() < spec.room.min[2] - spec.gate.center[2] + 0.05  # posts reach the floor
    in_opening = (np.abs(local[:, 1]) < 0.5 * w - tol) & (np.abs(local[:, 2]) < 0.5 * h - tol)
    assert not in_opening.any()
    # the frame is all around the opening: bars above, below, left and right
    assert (local[:, 2] > 0.5 * h).sum() > 50 and (np.abs(local[:, 2]) < 0.5 * h).sum() > 50
    below = (local[:, 2] < -0.5 * h) & (local[:, 2] > -0.5 * h - fw - tol)
    assert below.sum() > 50
    # mostly the gate colour (orange) with dark tape bands
    colors = gate.colors
    orange = np.linalg.norm(colors - np.asarray(spec.gate.color), axis=1) < 0.25
    assert 0.4 < orange.mean() < 0.95


def test_object_and_bin_look_right():
    spec = load_scene("gate_left")
    parts = parts_of("gate_left")
    obj = parts["object"]
    base = np.asarray(spec.object.base)
    assert np.all(obj.means[:, 2] >= base[2] - 1e-3)
    assert obj.means[:, 2].max() == pytest.approx(base[2] + spec.object.height, abs=0.1 * spec.object.height)
    assert np.all(np.linalg.norm(obj.means[:, :2] - base[:2], axis=1) < 1.3 * spec.object.radius)
    c = obj.colors
    black = c.max(1) < 0.15
    white = c.min(1) > 0.7
    orange = (c[:, 0] > 0.7) & (c[:, 2] < 0.2)
    assert black.mean() > 0.3 and white.mean() > 0.1 and orange.mean() > 0.03
    # the white belly faces the start (the drone's approach)
    facing = np.asarray(spec.course.start_position)[:2] - base[:2]
    assert np.mean((obj.means[white, :2] - base[:2]) @ facing) > 0
    b = parts["bin"]
    assert np.all(b.means >= np.asarray(spec.bin.center) - 0.5 * np.asarray(spec.bin.size) - 1e-3)
    assert np.all(b.means <= np.asarray(spec.bin.center) + 0.5 * np.asarray(spec.bin.size) + 1e-3)
    assert np.median(b.colors[:, 2]) > 2 * np.median(b.colors[:, 0])  # blue
    # open at the top: nothing covers the opening at the rim height
    top = b.means[:, 2] > spec.bin.center[2] + 0.5 * spec.bin.size[2] - 0.01
    inner = np.all(np.abs(b.means[:, :2] - np.asarray(spec.bin.center)[:2]) < 0.4 * np.asarray(spec.bin.size[:2]),
                   axis=1)
    assert not (top & inner).any()


def test_render_from_inside_has_no_holes_and_sift_features():
    """Renders from inside ci_tiny's room are fully covered and give SIFT plenty of keypoints."""
    import cv2

    from airvla_synth.render.api import render

    spec = load_scene("ci_tiny")
    g = build_room_splat(spec)
    rig = CameraRig.from_spec(spec.cameras)
    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    centre = 0.5 * (lo + hi)
    cams = [rig.camera("external", None, 128)]
    for yaw in (0.0, 1.6, 3.1, -1.6):
        T_WB = geo.pose_to_transform(centre + [-0.25 * (hi[0] - lo[0]), 0.0, 0.0], geo.quat_from_yaw(yaw))
        cams.append(rig.camera("forward", T_WB, 128))
    sift = cv2.SIFT_create()
    for cam in cams:
        r = render(g, cam, backend="cpu")
        assert r.alpha.min() > 0.95  # no holes at this resolution
        gray = cv2.cvtColor(r.to_uint8(), cv2.COLOR_RGB2GRAY)
        assert len(sift.detect(gray, None)) >= 40


def test_drone_asset_parts_and_fingers():
    full = drone_splat(0.5)
    sizes = {p: len(drone_splat(0.5, parts=(p,))) for p in PARTS}
    assert len(full) == sum(sizes.values()) and min(sizes.values()) > 100
    # Starling-2 class: about 0.25 m motor to motor, CoM at the origin, dark body
    arms = drone_splat(0.5, parts=("arms",))
    span = arms.means[:, :2].max(0) - arms.means[:, :2].min(0)
    assert 0.25 < span.max() < 0.45
    body = drone_splat(0.5, parts=("body",))
    assert np.abs(body.means.mean(0)).max() < 0.02
    assert np.median(body.colors) < 0.2
    with pytest.raises(ValueError):
        drone_splat(0.5, parts=("propeller",))

    separations = []
    for a in np.linspace(0.0, 1.0, 6):
        g = drone_splat(a, parts=("gripper",))
        fingers = g.means[:, 2] < -0.07  # below the servo housing and rail
        y = g.means[fingers, 1]
        left, right = y[y > 0], y[y < 0]
        assert len(left) > 50 and len(right) > 50
        np.testing.assert_allclose(left.mean(), -right.mean(), atol=5e-4)  # symmetric in body y (up to jitter)
        separations.append(left.min() - right.max())  # inner gap between the fingers
    assert np.all(np.diff(separations) > 0)
    assert separations[0] < 0.01 and separations[-1] > 0.03
    np.testing.assert_allclose(separations[-1], finger_gap(1.0) - 2 * 0.003, atol=0.004)  # minus the tip pads
    # the gripper is light grey with black stripes: a distinct colour
    c = drone_splat(1.0, parts=("gripper",)).colors
    assert (c.min(1) > 0.6).mean() > 0.3 and (c.max(1) < 0.1).mean() > 0.1


def test_downward_camera_sees_fingers_in_the_lower_middle():
    spec = load_scene("gate_left")
    config = load_config("gate_left")
    rig = CameraRig.from_spec(spec.cameras)
    x0, y0, x1, y1 = config.compositing.box
    for a in (0.0, 0.5, 1.0):
        box = gripper_image_box(a, rig.T_BC["downward"], spec.cameras.downward.hfov_deg)
        assert np.all(np.isfinite(box))
        assert box[1] >= y0 and box[3] > 0.9  # from the bottom edge up into the lower part
        assert box[0] > x0 - 0.05 and box[2] < x1 + 0.05  # about the prompt box horizontally
    # and the render agrees: gripper pixels in the lower middle only
    from airvla_synth.render.api import render

    cam = Camera.from_fov(rig.T_BC["downward"], spec.cameras.downward.hfov_deg, 64, 64)
    alpha = render(drone_splat(1.0, parts=("gripper",)), cam, backend="cpu").alpha
    rows, cols = np.nonzero(alpha > 0.5)
    assert len(rows) > 30
    assert rows.min() >= y0 * 64 - 2 and cols.min() >= (x0 - 0.06) * 64 and cols.max() <= (x1 + 0.06) * 64


def test_capture_override_trains_instead_of_building(tmp_path):
    """``capture=`` makes even a procedural scene's splat come from training, which needs COLMAP's output."""
    from airvla_synth.errors import InputError
    from airvla_synth.stages.splat import scene_splat_path

    config = load_config("gate_left", [f"work_dir={tmp_path}", f"capture={tmp_path / 'my_capture'}"])
    with pytest.raises(InputError, match="colmap"):
        scene_splat_path(config)
    assert not (tmp_path / "splat" / "splat.ply").exists()
