"""``airvla-synth scene init`` and ``scene check`` end to end on the gate_right room treated as a real one:
its procedural splat (``--splat``) and a simulated walk-through capture with mocap (``--capture``) are the
only inputs; the objects are then filled in from the true spec, as an author would measure them. Wrong
specs (the gate 0.2 m off, turned 10 deg, the table 0.15 m off) must exit 2 naming object and field, and
their pictures must show it; a capture whose mocap is y up must be refused by the floor fit."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.config import load_config
from airvla_synth.scene.spec import load_scene
from airvla_synth.stages.procedural import SPLAT_NAME, procedural_stage

TRUE = load_scene("gate_right")
TO_Y_UP = geo.quat_to_rotmat(geo.quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), -np.pi / 2))
"""A y-up mocap convention: the true up (+z) reported as +y."""


def fill_in(path: Path, values: dict) -> None:
    """Replace each ``key: TODO`` line of a scene.yaml with the value from ``values`` (the true spec's
    ``values()``), keeping the comments: what an author does by hand."""
    out, section = [], None
    for line in path.read_text().splitlines():
        top = re.match(r"^([a-z_]+):", line)
        if top:
            section = top.group(1)
        todo = re.match(r"^(\s*)([a-z_]+): TODO(.*)$", line)
        if todo:
            indent, key, rest = todo.groups()
            value = values[key] if not indent else values[section][key]
            line = f"{indent}{key}: {json.dumps(value)}{rest}"
        out.append(line)
    path.write_text("\n".join(out) + "\n")


def with_change(scene: Path, dst: Path, section: str, key: str, value) -> Path:
    """A copy of scene folder ``scene`` at ``dst`` with ``section.key`` set to ``value`` (one line edited)."""
    dst.mkdir(parents=True)
    text, section_now, done = [], None, False
    for line in (scene / "scene.yaml").read_text().splitlines():
        top = re.match(r"^([a-z_]+):", line)
        if top:
            section_now = top.group(1)
        m = re.match(rf"^(\s+){key}: ([^#]*)(#.*)?$", line)
        if m and section_now == section:
            line = f"{m.group(1)}{key}: {json.dumps(value)}"
            done = True
        text.append(line)
    assert done, f"{section}.{key} not found"
    (dst / "scene.yaml").write_text("\n".join(text) + "\n")
    return dst


def colour_counts(png: Path) -> dict[str, int]:
    """Pixels of the check's exact overlay colours in a PNG, and ``reddish`` ones (the top view's fitted
    outlines: drawn red, anti-aliased; the splat's dots are drawn at alpha 0.6 over white, so none of
    their channels is below 100)."""
    rgb = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB).reshape(-1, 3).astype(int)
    named = {"green": (0, 255, 0), "red": (255, 0, 0), "blue": (0, 0, 255)}
    out = {k: int(np.all(rgb == v, axis=1).sum()) for k, v in named.items()}
    out["reddish"] = int(((rgb[:, 0] > 200) & (rgb[:, 1] < 80) & (rgb[:, 2] < 80)).sum())
    return out


@pytest.fixture(scope="module")
def room_splat(tmp_path_factory) -> Path:
    """gate_right's procedural splat: the room as a trained splat would show it."""
    work = tmp_path_factory.mktemp("gate_right_room")
    return procedural_stage(load_config("gate_right", [f"work_dir={work}"])).path / SPLAT_NAME


@pytest.fixture(scope="module")
def authored(tmp_path_factory, room_splat, run_cli) -> Path:
    """``scene init`` from the splat, then the TODO fields filled in from the true spec."""
    scene = tmp_path_factory.mktemp("scenes") / "my_room"
    assert run_cli("scene", "init", str(scene), "--splat", str(room_splat), "--rig-from", "gate_right") == 0
    (scene / "written.yaml").write_text((scene / "scene.yaml").read_text())
    fill_in(scene / "scene.yaml", TRUE.values())
    return scene


def check(run_cli, scene: Path, work: Path) -> int:
    return run_cli("scene", "check", f"scene={scene}", f"work_dir={work}")


@pytest.fixture(scope="module")
def good_check(authored, tmp_path_factory, run_cli) -> tuple[int, Path]:
    """(exit status, check folder) of ``scene check`` on the filled-in spec."""
    work = tmp_path_factory.mktemp("good_check")
    return check(run_cli, authored, work), work / "scene_check"


def test_init_estimates_the_room_and_leaves_the_objects_to_fill_in(authored, room_splat, tmp_path, run_cli, capsys):
    import yaml

    written = yaml.safe_load((authored / "written.yaml").read_text())
    assert np.allclose(written["room"]["min"], TRUE.room.min, atol=0.05)
    assert np.allclose(written["room"]["max"], TRUE.room.max, atol=0.05)
    assert written["gate"]["center"] == "TODO" and written["object"]["base"] == "TODO"
    assert written["cameras"]["forward"] == {k: v for k, v in TRUE.values()["cameras"]["forward"].items()}
    assert written["splat"]["kind"] == "ply"
    # unfilled, the spec refuses to load and says which fields to fill
    todo = tmp_path / "todo"
    todo.mkdir()
    shutil.copy(authored / "written.yaml", todo / "scene.yaml")
    capsys.readouterr()
    assert check(run_cli, todo, tmp_path / "work") == 2
    err = capsys.readouterr().err
    assert "not filled in yet" in err and "gate.center" in err and "course.after_gate" in err
    # an existing spec is kept unless --force
    assert run_cli("scene", "init", str(todo), "--splat", str(room_splat)) == 2
    assert "already exists; pass --force" in capsys.readouterr().err
    assert run_cli("scene", "init", str(todo), "--splat", str(room_splat), "--force") == 0


def test_filled_in_spec_agrees_with_the_splat(authored, good_check, run_cli, capsys):
    status, folder = good_check
    assert status == 0
    report = json.loads((folder / "report.json").read_text())
    assert report["passed"] and report["floor"]["passed"]
    for name, obj in report["objects"].items():
        assert obj["passed"] and obj["within_tolerance"] >= 0.75, (name, obj["message"])
        assert obj["median_abs_error_m"] < 0.03, name
    colours = colour_counts(folder / "gate.png")
    assert colours["green"] > 20 * (colours["red"] + colours["blue"])
    assert colour_counts(folder / "points.png")["reddish"] == 0  # no fitted outline drawn
    # unchanged: the stage is skipped
    capsys.readouterr()
    assert check(run_cli, authored, folder.parent) == 0
    assert "unchanged, skipped" in capsys.readouterr().out


WRONG = [
    ("gate", "center", [0.0, -0.5, 1.25], "gate.center", [0.0, -0.2, 0.0]),   # 0.2 m along y
    ("gate", "yaw_deg", 10.0, "gate.yaw_deg", [-10.0]),                       # turned 10 deg
    ("table", "center", [2.15, 0.0, 0.375], "table.center", [-0.15, 0.0, 0.0]),  # 0.15 m along x
]


@pytest.mark.parametrize(("section", "key", "value", "field", "correction"), WRONG,
                         ids=[w[3] for w in WRONG])
def test_wrong_spec_exits_2_naming_object_and_field(authored, good_check, tmp_path, run_cli, capsys, section, key,
                                                    value, field, correction):
    wrong = with_change(authored, tmp_path / "wrong", section, key, value)
    work = tmp_path / "work"
    capsys.readouterr()
    assert check(run_cli, wrong, work) == 2
    err = capsys.readouterr().err
    assert f"scene.yaml: {field}:" in err and f"[{field}] {section}" in err, err
    report = json.loads((work / "scene_check" / "report.json").read_text())
    assert [f["field"] for f in report["failures"]] == [field]
    fit = next(f for f in report["objects"][section]["fits"] if f["field"] == field)
    assert np.allclose(fit["delta"], correction, atol=0.03 if section != "gate" or key != "yaw_deg" else 1.0)
    # the pictures show it: red and blue where the declared object disagrees, at least twice as much as in
    # the good spec's picture of it (measured: gate 214 px there, table 5151), and the top view's fitted outline
    colours = colour_counts(work / "scene_check" / f"{section}.png")
    good = colour_counts(good_check[1] / f"{section}.png")
    assert colours["red"] + colours["blue"] > 2 * (good["red"] + good["blue"]), (colours, good)
    assert colour_counts(work / "scene_check" / "points.png")["reddish"] > 100


def test_run_stops_at_a_wrong_spec_before_rendering(authored, tmp_path, run_cli, capsys):
    wrong = with_change(authored, tmp_path / "wrong", "gate", "center", [0.0, -0.5, 1.25])
    work = tmp_path / "work"
    capsys.readouterr()
    assert run_cli("run", f"scene={wrong}", f"work_dir={work}", "--no-report") == 2
    err = capsys.readouterr().err
    assert "scene.yaml: gate.center:" in err and "scene_check.enabled=false" in err
    assert (work / "scene_check" / "gate.png").is_file()
    assert not (work / "gripper_library").exists() and not (work / "batch").exists()


@pytest.mark.slow
def test_trained_splat_of_a_capture(ci_tiny_splat, tmp_path, run_cli, capsys):
    """The full path: ci_tiny's walk-through capture -> COLMAP -> trained splat (6000 Gaussians, coarse: the
    ci_tiny config's loose tolerances); init from that splat and its capture, fill in, check; the gate 0.3 m
    off is caught."""
    truth = load_scene("ci_tiny")
    scene = tmp_path / "scenes" / "trained_room"
    assert run_cli("scene", "init", str(scene), "--config", "ci_tiny", "--capture", str(ci_tiny_splat / "capture"),
                   "--splat", str(ci_tiny_splat / "splat" / "splat.ply")) == 0
    fill_in(scene / "scene.yaml", truth.values())
    work = tmp_path / "work"
    assert run_cli("scene", "check", "--config", "ci_tiny", f"scene={scene}", f"work_dir={work}") == 0
    report = json.loads((work / "scene_check" / "report.json").read_text())
    assert all(o["passed"] for o in report["objects"].values())
    wrong = with_change(scene, tmp_path / "wrong", "gate", "center", [0.0, 0.3, 1.1])
    capsys.readouterr()
    assert run_cli("scene", "check", "--config", "ci_tiny", f"scene={wrong}", f"work_dir={work}") == 2
    assert "scene.yaml: gate.center:" in capsys.readouterr().err


def test_ci_tiny_table_moved_is_caught_on_the_trained_splat(ci_tiny_splat, tmp_path, run_cli, capsys):
    """On the session's trained ci_tiny splat (coarse: the ci_tiny config's 0.25 m tolerance) the true spec
    agrees, and ci_tiny's table declared 0.3 m off in -x (towards the room centre) exits 2 naming table.center,
    with the fit moving it back by 0.3-0.4 m. (It passed while a check view of the table, pulled in by the wall
    to 0.18 m from its face, filled its image with the table: the fitted move would swallow that camera, so
    the fit stopped at +0.125 m.) The fit may run to its bound (``search_m``, 0.4 m): on the seed-0 splat
    (host CPU) beyond +0.3 m the moved table hides, from views placed around the declared one, the pixels
    nearest the wall, whose errors were the largest (6501 -> 5588 pixels), so its mean capped error keeps
    falling (0.074 -> 0.064 m; the fraction within 0.95 -> 0.97)."""
    splat = ci_tiny_splat / "splat" / "splat.ply"
    true_scene = Path(load_scene("ci_tiny").path)
    work = tmp_path / "work"
    assert run_cli("scene", "check", "--config", "ci_tiny", f"splat={splat}", f"work_dir={work}") == 0
    report = json.loads((work / "scene_check" / "report.json").read_text())
    assert report["objects"]["table"]["within_tolerance"] > 0.8
    wrong = with_change(true_scene, tmp_path / "scenes" / "ci_tiny", "table", "center", [0.8, 0.0, 0.25])
    capsys.readouterr()
    assert run_cli("scene", "check", "--config", "ci_tiny", f"scene={wrong}", f"splat={splat}",
                   f"work_dir={tmp_path / 'wrong'}") == 2
    assert "scene.yaml: table.center:" in capsys.readouterr().err
    table = json.loads((tmp_path / "wrong" / "scene_check" / "report.json").read_text())["objects"]["table"]
    fit = next(f for f in table["fits"] if f["field"] == "table.center")
    search_m = load_config("ci_tiny").scene_check.search_m
    assert 0.25 < fit["delta"][0] <= search_m and abs(fit["delta"][1]) < 0.1, fit["delta"]
    assert fit["within"] - table["within_tolerance"] > 0.2


def test_ci_tiny_trained_splat_floor_is_one_height_for_every_ransac_seed(ci_tiny_splat):
    """The session's trained ci_tiny splat (its floor Gaussians a ~30 cm layer): `judge_floor` passes for RANSAC
    seeds 0-9 with one height and tilt, within 4 deg of level (0.4-2.3 measured) and 3.5 cm of room.min[2] (5 cm
    allowed). Before the layer refit over the open floor the same splats gave heights -0.06 to +0.05 m and tilts
    up to 20 deg by seed."""
    from airvla_synth.authoring.check import judge_floor
    from airvla_synth.splats.ply import load_ply

    g = load_ply(ci_tiny_splat / "splat" / "splat.ply")
    spec, cfg = load_scene("ci_tiny"), load_config("ci_tiny").scene_check
    results = [judge_floor(spec, g, cfg, seed) for seed in range(10)]
    assert all(r.passed for r in results), [r.message for r in results]
    heights = np.array([r.fit.height_m for r in results])
    tilts = np.array([r.fit.tilt_deg for r in results])
    assert np.ptp(heights) < 1e-3 and np.ptp(tilts) < 0.1, (heights, tilts)
    assert abs(heights[0] - spec.room.min[2]) < 0.035 and tilts[0] < 4.0, results[0].message


@pytest.mark.parametrize("scene", ["ci_tiny", "gate_right"])
def test_check_views_keep_the_search_range_from_their_object(scene):
    """Every check view stays at least search_m (0.4 m) from its own object's solids, or, for an object so
    small that its full view distance is nearer, no nearer than that distance leaves from its bounding sphere
    (ci_tiny's penguin: 0.20 m, its bin: 0.32 m); each object keeps at least 3 views. Before, ci_tiny's table
    had a view 0.17 m from it and its bin one 0.07 m away (pulled in by a wall)."""
    from airvla_synth.authoring.check import CHECKED_OBJECTS, bounding_sphere, object_solids, object_views

    cfg = load_config(scene).scene_check
    spec = load_scene(scene)
    for name in CHECKED_OBJECTS:
        own = object_solids(spec, name)
        _, radius = bounding_sphere(own)
        full = cfg.view_margin * radius / np.sin(np.deg2rad(0.5 * cfg.hfov_deg))
        cams = object_views(spec, name, cfg)
        assert len(cams) >= 3, (name, len(cams))
        nearest = min(float(s.distance(c.position[None])[0]) for s in own for c in cams)
        assert nearest >= min(cfg.search_m, full - radius), (name, nearest)
