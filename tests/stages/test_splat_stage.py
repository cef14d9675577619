"""The splat stage and the procedural-room stage: where ``<work>/splat/splat.ply`` comes from, what
is cached, what is rebuilt."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from airvla_synth.config import load_config
from airvla_synth.errors import InputError
from airvla_synth.scene.spec import SCENES_DIR, load_scene
from airvla_synth.splats.drone_asset import drone_splat
from airvla_synth.splats.order import spatial_order
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.splats.procedural import build_room_splat
from airvla_synth.stages.procedural import SPLAT_NAME, procedural_stage
from airvla_synth.stages.splat import load_scene_splat, scene_splat_path


def test_scene_splat_path_caches_and_rebuilds(tmp_path):
    config = load_config("gate_left", [f"work_dir={tmp_path}"]).replace(scene="ci_tiny")
    spec = load_scene("ci_tiny")
    # ci_tiny's own kind is "capture"; the procedural room is always available for the capture simulation
    room = procedural_stage(config).path / SPLAT_NAME
    assert room == tmp_path / "procedural" / "splat.ply"
    stamp = (room.parent / "stage.json").read_text()
    mtime = room.stat().st_mtime_ns
    # unchanged: not rebuilt
    assert procedural_stage(config).path / SPLAT_NAME == room and room.stat().st_mtime_ns == mtime
    assert (room.parent / "stage.json").read_text() == stamp
    g = load_ply(room)
    ref = build_room_splat(spec)
    np.testing.assert_allclose(g.means, ref.means, atol=1e-6)
    # a PLY override is validated and re-saved as <work>/splat/splat.ply
    override = config.replace(splat=str(room))
    p = scene_splat_path(override)
    assert p == tmp_path / "splat" / "splat.ply"
    assert len(load_scene_splat(override)) == len(ref)
    info = json.loads((p.parent / "stage.json").read_text())
    assert info["summary"]["gaussians"] == len(ref)


def test_procedural_kind_writes_work_splat(tmp_path):
    config = load_config("gate_left", [f"work_dir={tmp_path}"])
    p = scene_splat_path(config)
    assert p == tmp_path / "splat" / "splat.ply"
    spec = load_scene("gate_left")
    assert abs(len(load_ply(p)) - spec.splat.gaussians) < 0.05 * spec.splat.gaussians
    mtime = p.stat().st_mtime_ns
    assert scene_splat_path(config) == p and p.stat().st_mtime_ns == mtime


def test_ply_kind_scene_imports_its_file(tmp_path):
    """A scene with ``splat.kind: ply`` imports the PLY at its (scene-relative) path, its Gaussians in
    spatial order; a missing one is named."""
    scene_dir = tmp_path / "my_room"
    scene_dir.mkdir()
    data = yaml.safe_load((SCENES_DIR / "ci_tiny" / "scene.yaml").read_text())
    data["splat"] = {"kind": "ply", "path": "room.ply", "gaussians": 1000, "texture_seed": 0}
    (scene_dir / "scene.yaml").write_text(yaml.safe_dump(data))
    g = drone_splat(1.0)
    save_ply(g, scene_dir / "room.ply")
    config = load_config("ci_tiny", [f"work_dir={tmp_path / 'work'}"]).replace(scene=str(scene_dir))
    p = scene_splat_path(config)
    np.testing.assert_allclose(load_ply(p).means, g.means[spatial_order(g.means)], atol=1e-6)
    (scene_dir / "room.ply").unlink()
    with pytest.raises(InputError) as exc:
        scene_splat_path(config)
    assert exc.value.field == "splat.path" and exc.value.path == scene_dir / "scene.yaml"


def test_splat_transform_brings_an_imported_ply_into_the_mocap_frame(run_cli, tmp_path, capsys):
    """``splat=<ply> splat_transform=<4x4 json>``: the imported splat's means are the file's mapped by the
    similarity; a broken transform file or a transform without an imported PLY is exit 2 naming it."""
    g = drone_splat(1.0)
    src = save_ply(g, tmp_path / "in_trainer_frame.ply")
    a = np.deg2rad(30.0)
    M = np.eye(4)
    M[:3, :3] = 2.0 * np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    M[:3, 3] = [0.5, -1.0, 0.25]
    transform = tmp_path / "T.json"
    transform.write_text(json.dumps({"T_mocap_splat": M.tolist()}))
    work = tmp_path / "work"
    assert run_cli("train", "--config", "ci_tiny", f"work_dir={work}", f"splat={src}",
                   f"splat_transform={transform}") == 0
    out = load_ply(work / "splat" / "splat.ply")
    mapped = load_ply(src).means @ M[:3, :3].T + M[:3, 3]
    order = spatial_order(mapped)   # the import writes the mapped splat in spatial order
    np.testing.assert_allclose(out.means, mapped[order], atol=1e-5)
    np.testing.assert_allclose(out.scales, 2.0 * load_ply(src).scales[order], rtol=1e-5)
    capsys.readouterr()
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"T_mocap_splat": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]}))
    assert run_cli("train", "--config", "ci_tiny", f"work_dir={work}", f"splat={src}", f"splat_transform={bad}") == 2
    err = capsys.readouterr().err
    assert "bad.json" in err and "T_mocap_splat" in err and "reflection" in err
    assert run_cli("train", "--config", "ci_tiny", f"work_dir={tmp_path / 'w2'}", f"splat_transform={transform}") == 2
    assert "splat_transform" in capsys.readouterr().err
