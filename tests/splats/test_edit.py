"""Object-level splat editing (`airvla_synth.splats.edit`) and ``airvla-synth scene edit``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from airvla_synth import geometry as geo
from airvla_synth.authoring.check import object_views
from airvla_synth.cli import main as cli_main
from airvla_synth.config import load_config
from airvla_synth.render.api import render_batch
from airvla_synth.scene.cameras import Camera
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.edit import ObjectMove, move_object, moved_spec, select_object
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.splats.procedural import build_room_parts, build_room_splat

MOVE = ObjectMove((0.3, -0.2, 0.1), 15.0)


def ring(spec, count=8, size=64, distance=2.0, hfov=90.0):
    c = np.asarray(spec.gate.center, dtype=float)
    lo, hi = np.asarray(spec.room.min) + 0.3, np.asarray(spec.room.max) - 0.3
    out = []
    for k in range(count):
        a = np.pi + 2 * np.pi * k / count
        eye = np.clip(c + distance * np.array([np.cos(a), np.sin(a), 0.15]), lo, hi)
        out.append(Camera.from_fov(geo.look_at(eye, c), hfov, size, size))
    return out


def psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((a - b) ** 2))


@pytest.fixture(scope="module")
def gate_left_edit():
    spec = load_scene("gate_left")
    room = build_room_splat(spec)
    return spec, room, move_object(room, spec, "gate", MOVE)


def test_moving_the_gate_equals_building_the_room_with_it_there(gate_left_edit):
    spec, room, edit = gate_left_edit
    assert edit.spec.gate.center == [0.3, 0.5, 1.35] and edit.spec.gate.yaw_deg == 15.0
    ref_parts = build_room_parts(edit.spec, layout=spec)
    # everything but the gate is untouched, Gaussian for Gaussian
    keep = ~edit.moved
    for name in ("means", "quats", "scales", "opacities", "sh"):
        assert np.array_equal(getattr(edit.gaussians, name)[keep], getattr(room, name)[keep])
    # the moved Gaussians are the gate part's (a floor strip under its posts stays)
    parts = build_room_parts(spec)
    gate_idx = cKDTree(room.means).query(parts["gate"].means)[1]
    assert set(np.flatnonzero(edit.moved)) <= set(gate_idx) and edit.count >= 0.99 * len(parts["gate"])
    # the frame's bars land on the bars built there, with their colours; only the posts differ
    moved = edit.gaussians.subset(edit.moved)
    d, j = cKDTree(ref_parts["gate"].means).query(moved.means)
    local_up = edit.spec.gate.to_gate(moved.means)[:, 2]
    bars = local_up > -edit.spec.gate.half_height - edit.spec.gate.frame_width + 0.02
    assert bars.sum() > 0.5 * edit.count
    assert d[bars].max() < 1e-5
    assert np.abs(moved.colors[bars] - ref_parts["gate"].colors[j[bars]]).max() < 1e-5
    assert np.median(d[~bars]) > 1e-3  # the posts: resampled to reach the floor in the built room
    # renders from 8 views on a 2 m ring around the moved gate
    reference = build_room_splat(edit.spec, layout=spec)
    cams = ring(edit.spec)
    edited = render_batch(edit.gaussians, cams, backend="cpu")
    built = render_batch(reference, cams, backend="cpu")
    unedited = render_batch(room, cams, backend="cpu")
    values = [psnr(e.rgb, b.rgb) for e, b in zip(edited, built, strict=True)]
    assert min(values) >= 30.0, values
    assert max(psnr(o.rgb, b.rgb) for o, b in zip(unedited, built, strict=True)) < 25.0
    # and as the scene check frames the gate (hfov 60, frame and posts filling the view): measured 33.6-41.9 dB;
    # 29.4 dB when the two posts drew from one random stream (the longer built post re-drew the other's bands)
    check = dataclasses.replace(load_config("gate_left").scene_check, views=8, resolution=64)
    cams = object_views(edit.spec, "gate", check)
    edited = render_batch(edit.gaussians, cams, backend="cpu")
    built = render_batch(reference, cams, backend="cpu")
    values = [psnr(e.rgb, b.rgb) for e, b in zip(edited, built, strict=True)]
    assert min(values) >= 30.0, values


def test_sh_turn_with_the_object():
    """A degree-3 gate seen from a camera turned with it looks as the unmoved gate from the original camera."""
    spec = load_scene("ci_tiny")
    gate = build_room_parts(spec)["gate"]
    gate = gate.subset(select_object(gate, spec, "gate"))  # without the posts' feet (level discs on the floor)
    rng = np.random.default_rng(3)
    sh = np.concatenate([gate.sh, rng.normal(0.0, 0.4, (len(gate), 15, 3)).astype(np.float32)], axis=1)
    gate = Gaussians(gate.means, gate.quats, gate.scales, gate.opacities, sh)
    edit = move_object(gate, spec, "gate", ObjectMove((0.2, 0.1, 0.0), 40.0))
    assert edit.count == len(gate)
    cams = ring(spec, count=3, size=48, distance=1.5, hfov=70.0)
    moved_cams = [Camera(edit.T @ c.T_WC, c.fx, c.fy, c.cx, c.cy, c.width, c.height) for c in cams]
    before = render_batch(gate, cams, backend="cpu", background=(0, 0, 0))
    after = render_batch(edit.gaussians, moved_cams, backend="cpu", background=(0, 0, 0))
    for b, a in zip(before, after, strict=True):
        assert psnr(a.rgb, b.rgb) > 40.0  # measured 47.7, 111, 127 dB; with the SH left unrotated 23 dB


def test_selection_leaves_the_floor_and_other_objects():
    spec = load_scene("gate_left")
    parts = build_room_parts(spec)
    for name in ("floor", "table", "walls", "bin", "object"):
        assert not select_object(parts[name], spec, "gate").any(), name
    assert select_object(parts["table"], spec, "table").mean() > 0.99
    assert select_object(parts["object"], spec, "object").mean() > 0.95
    with pytest.raises(ValueError, match="cannot be turned"):
        moved_spec(spec, "table", ObjectMove((0.0, 0.0, 0.0), 10.0))


def test_scene_edit_writes_a_scene_folder_commands_run_on(tmp_path, capsys):
    spec = load_scene("ci_tiny")
    room = build_room_splat(spec)
    src = tmp_path / "room.ply"
    save_ply(room, src)
    out = tmp_path / "edited"
    args = ["scene", "edit", "--config", "ci_tiny", "--object", "gate", "--move", "0.2,-0.1,0.05", "--yaw", "10",
            "--out", str(out), f"splat={src}", f"work_dir={tmp_path / 'w'}"]
    assert cli_main(args) == 0
    assert "Gaussians moved" in capsys.readouterr().out
    edited = load_scene(out)
    assert edited.gate.center == [0.2, -0.1, 1.15] and edited.gate.yaw_deg == 10.0
    assert edited.splat.kind == "ply" and edited.splat.path == "splat.ply"
    expected = move_object(room, spec, "gate", ObjectMove((0.2, -0.1, 0.05), 10.0)).gaussians
    got = load_ply(out / "splat.ply")
    assert np.allclose(got.means, expected.means, atol=1e-6) and np.allclose(got.quats, expected.quats, atol=1e-6)
    # the folder is a scene: the splat stage imports its PLY
    assert cli_main(["scene", "edit", "--config", "ci_tiny", "--object", "gate", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert cli_main(["scene", "edit", "--config", "ci_tiny", "--object", "table", "--yaw", "5", "--out",
                     str(tmp_path / "t"), f"splat={src}"]) == 2
    assert "--yaw" in capsys.readouterr().err
    assert cli_main(["scene", "edit", "--config", "ci_tiny", "--object", "gate", "--move", "1,2", "--out",
                     str(tmp_path / "t"), f"splat={src}"]) == 2
    assert "--move" in capsys.readouterr().err


def test_scene_check_passes_on_the_edit_and_names_the_gate_centre_on_the_old_splat(tmp_path, capsys):
    spec = load_scene("gate_left")
    src = tmp_path / "room.ply"
    save_ply(build_room_splat(spec), src)
    out = tmp_path / "edited"
    quick = ["scene_check.resolution=64", "scene_check.views=4"]
    assert cli_main(["scene", "edit", "--config", "gate_left", "--object", "gate", "--move", "0.3,-0.2,0.1",
                     "--yaw", "15", "--out", str(out), f"splat={src}", f"work_dir={tmp_path / 'w0'}"]) == 0
    assert cli_main(["scene", "check", f"scene={out}", f"work_dir={tmp_path / 'w1'}", *quick]) == 0
    assert "agrees with the splat" in capsys.readouterr().out
    assert cli_main(["scene", "check", f"scene={out}", f"splat={src}", f"work_dir={tmp_path / 'w2'}", *quick]) == 2
    err = capsys.readouterr().err
    assert "scene.yaml: gate.center:" in err
