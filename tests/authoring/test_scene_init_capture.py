"""``scene init`` from a capture folder (images/ + mocap.csv + flights/*.csv) of the gate_right room,
simulated at low resolution and treated as a real one: through COLMAP, the floor fit, the seed flights;
and the same capture with its mocap in a y-up convention, which the floor fit must refuse, naming
mocap.csv. A splat tilted a little gets a warning, tilted a lot an error naming the splat."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from airvla_synth import geometry as geo
from airvla_synth.reconstruct.capture import read_mocap_csv
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.splats.transform import transform_gaussians

TO_Y_UP = geo.quat_to_rotmat(geo.quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), -np.pi / 2))
"""A y-up mocap convention: the true up (+z) reported as +y."""
LOW_RES = ["walkthrough.frames=48", "walkthrough.resolution=128x96", "colmap.threads=1"]


def rotated(rotation: np.ndarray) -> geo.Similarity:
    return geo.Similarity(1.0, rotation, np.zeros(3))


def write_rotated_mocap(src: Path, dst: Path, rotation: np.ndarray) -> None:
    """``mocap.csv`` with every position and attitude expressed in a frame rotated by ``rotation``."""
    t, p, q = read_mocap_csv(src)
    p2 = p @ rotation.T
    q2 = geo.quat_multiply(np.broadcast_to(geo.rotmat_to_quat(rotation), q.shape), q)
    rows = ["t,x,y,z,qw,qx,qy,qz"] + [",".join(f"{v:.9g}" for v in (ti, *pi, *qi)) for ti, pi, qi in zip(t, p2, q2,
                                                                                                     strict=True)]
    dst.write_text("\n".join(rows) + "\n")


@pytest.fixture(scope="module")
def capture_folder(tmp_path_factory, run_cli) -> Path:
    """A walk-through of gate_right (48 frames, 128 x 96) copied as a user's capture folder, with a seed flight."""
    work = tmp_path_factory.mktemp("gate_right_walkthrough")
    assert run_cli("capture", "--config", "gate_right", f"work_dir={work}", *LOW_RES) == 0
    folder = tmp_path_factory.mktemp("my_capture") / "capture"
    shutil.copytree(work / "capture", folder)
    (folder / "stage.json").unlink()
    (folder / "flights").mkdir()
    shutil.copy(folder / "mocap.csv", folder / "flights" / "pilot_01.csv")
    return folder


@pytest.fixture(scope="module")
def y_up_capture(capture_folder, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("y_up") / "capture"
    shutil.copytree(capture_folder, folder)
    write_rotated_mocap(capture_folder / "mocap.csv", folder / "mocap.csv", TO_Y_UP)
    return folder


@pytest.fixture(scope="module")
def room_splat(tmp_path_factory) -> Path:
    from airvla_synth.config import load_config
    from airvla_synth.stages.procedural import SPLAT_NAME, procedural_stage

    work = tmp_path_factory.mktemp("gate_right_room")
    return procedural_stage(load_config("gate_right", [f"work_dir={work}"])).path / SPLAT_NAME


def test_init_from_a_capture_through_colmap(capture_folder, tmp_path, run_cli, capsys):
    scene = tmp_path / "scenes" / "from_capture"
    assert run_cli("scene", "init", str(scene), "--capture", str(capture_folder), "--rig-from", "gate_right",
                   f"work_dir={tmp_path / 'work'}", *LOW_RES) == 0
    text = (scene / "scene.yaml").read_text()
    spec = yaml.safe_load(text)
    assert spec["splat"] == {"kind": "capture", "path": str(capture_folder.resolve()), "gaussians": 50000,
                             "texture_seed": 0}
    # from the sparse COLMAP points of 128 x 96 images, in the mocap frame: the floor within 3 cm and level,
    # the walls and ceiling (where fewer points are, noisier) within 0.3 m
    assert abs(spec["room"]["min"][2] - 0.0) < 0.03
    assert np.allclose(spec["room"]["min"], [-3.0, -2.5, 0.0], atol=0.3)
    assert np.allclose(spec["room"]["max"], [3.0, 2.5, 3.0], atol=0.3)
    tilt = float(re.search(r"floor plane fitted at z = \S+ m \(normal \(.*?\), ([0-9.]+) deg from \+z", text).group(1))
    assert "COLMAP points" in text and tilt < 2.0
    # the seed flight is listed as a live seeds: entry (SceneSpec has the field)
    assert f'  - "{capture_folder / "flights" / "pilot_01.csv"}"' in text
    assert f'#   - "{capture_folder / "flights" / "pilot_01.csv"}"' not in text
    assert "mocap.csv" not in text.split("seeds")[-1]
    assert (tmp_path / "work" / "colmap" / "points3D.ply").is_file()


def test_y_up_capture_is_refused_by_the_floor_fit(y_up_capture, tmp_path, run_cli, capsys):
    scene = tmp_path / "scenes" / "y_up"
    capsys.readouterr()
    assert run_cli("scene", "init", str(scene), "--capture", str(y_up_capture), "--rig-from", "gate_right",
                   f"work_dir={tmp_path / 'work'}", *LOW_RES) == 2
    err = capsys.readouterr().err
    assert f"{y_up_capture / 'mocap.csv'}: the floor is not level in the mocap frame" in err, err
    assert "'+y up'" in err and "alignment.json" in err and re.search(r"(89|90|91)\.\d deg from \+z", err)
    assert not (scene / "scene.yaml").exists()


def test_y_up_splat_with_its_capture_is_refused(y_up_capture, room_splat, tmp_path, run_cli, capsys):
    splat = tmp_path / "y_up.ply"
    save_ply(transform_gaussians(load_ply(room_splat), rotated(TO_Y_UP)), splat)
    capsys.readouterr()
    assert run_cli("scene", "init", str(tmp_path / "scenes" / "y_up"), "--capture", str(y_up_capture), "--splat",
                   str(splat)) == 2
    err = capsys.readouterr().err
    assert f"{y_up_capture / 'mocap.csv'}: the floor is not level" in err and "'+y up'" in err, err


@pytest.mark.parametrize(("tilt_deg", "status"), [(4.0, 0), (15.0, 2)])
def test_tilted_splat_warns_or_is_refused(room_splat, tmp_path, run_cli, capsys, tilt_deg, status):
    R = geo.quat_to_rotmat(geo.quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.deg2rad(tilt_deg)))
    splat = tmp_path / "tilted.ply"
    save_ply(transform_gaussians(load_ply(room_splat), rotated(R)), splat)
    capsys.readouterr()
    assert run_cli("scene", "init", str(tmp_path / "scenes" / "tilted"), "--splat", str(splat)) == status
    err = capsys.readouterr().err
    assert f"{tilt_deg:.1f} deg from +z" in err or f"{tilt_deg - 0.1:.1f} deg from +z" in err, err
    if status == 0:
        assert "warning: the floor is" in err
    else:
        assert f"{splat}: the floor is not level" in err and "--splat-transform" in err
