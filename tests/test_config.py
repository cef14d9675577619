"""Layered configuration (default <- file <- key=value) and scene specs: values and error messages."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from airvla_synth.config import COMMAND_LINE, CONFIG_DIR, DEFAULT_CONFIG, SCENES_DIR, load_config
from airvla_synth.errors import InputError
from airvla_synth.scene.spec import load_scene

SCENES = sorted(p.name for p in SCENES_DIR.iterdir() if (p / "scene.yaml").is_file())


def _error(config=None, overrides=()) -> InputError:
    with pytest.raises(InputError) as exc:
        load_config(config, overrides)
    return exc.value


def test_layering_default_file_command_line(tmp_path):
    default = yaml.safe_load(DEFAULT_CONFIG.read_text())
    base = load_config()
    assert base.resolution == default["resolution"] and base.scene == default["scene"]
    assert base.mpc.horizon == default["mpc"]["horizon"]
    tiny = load_config("ci_tiny")
    ci = yaml.safe_load((CONFIG_DIR / "ci_tiny.yaml").read_text())
    assert tiny.resolution == ci["resolution"] and tiny.scene == "ci_tiny"
    assert tiny.mpc.horizon == default["mpc"]["horizon"]  # untouched keys keep the default
    assert tiny.sources == (str(DEFAULT_CONFIG), str(CONFIG_DIR / "ci_tiny.yaml"))
    over = load_config("ci_tiny", ["resolution=32", "mpc.horizon=40", "render.background=[0.5, 0.5, 0.5]"])
    assert over.resolution == 32 and over.mpc.horizon == 40 and over.render.background == [0.5, 0.5, 0.5]
    assert over.sources[-1] == COMMAND_LINE
    # a config by path; a nested mapping merges key by key
    path = tmp_path / "mine.yaml"
    path.write_text("scene: gate_right\nbatch:\n  worker_threads: 1\n")
    mine = load_config(path, ["seed=7"])
    assert mine.scene == "gate_right" and mine.batch.worker_threads == 1 and mine.seed == 7
    assert mine.render.backend == default["render"]["backend"]
    assert mine.work_path == Path("outputs") / "gate_right"
    assert load_config(path, [f"work_dir={tmp_path}"]).work_path == tmp_path


def test_unknown_key_names_file_and_dotted_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("render:\n  backnd: cpu\n")
    err = _error(path)
    assert err.path == path and err.field == "render.backnd"
    assert str(path) in str(err) and "render.backnd" in str(err) and "unknown key" in str(err)
    err = _error(None, ["mpc.horizn=3"])
    assert str(err.path) == COMMAND_LINE and err.field == "mpc.horizn"
    err = _error(None, ["nonsense=1"])
    assert err.field == "nonsense"


@pytest.mark.parametrize("override, field, words", [
    ("resolution=abc", "resolution", "integer"),
    ("resolution=64.5", "resolution", "integer"),
    ("batch.worker_threads=[1]", "batch.worker_threads", "integer"),
    ("batch.workers=many", "batch.workers", "integer"),
    ("mpc.dt=fast", "mpc.dt", "number"),
    ("render.backend=vulkan", "render.backend", "one of"),
    ("render.background=0.5", "render.background", "list"),
    ("render.background=[0, 0]", "render.background", "3 values"),
    ("resolution=8", "resolution", ">= 16"),
    ("seed=-1", "seed", ">= 0"),
    ("render.background=[0, 2, 0]", "render.background", "<= 1"),
    ("mpc.dt=0", "mpc.dt", "> 0"),
])
def test_wrong_type_and_out_of_range_from_command_line(override, field, words):
    err = _error("ci_tiny", [override])
    assert err.field == field and str(err.path) == COMMAND_LINE
    assert words in str(err), str(err)


def test_wrong_value_in_a_file_names_that_file(tmp_path):
    path = tmp_path / "range.yaml"
    path.write_text("mpc:\n  horizon: 1\n")
    err = _error(path)
    assert err.path == path and err.field == "mpc.horizon" and ">= 2" in str(err)
    # the same key fixed on the command line is fine again (later layers win before checking)
    assert load_config(path, ["mpc.horizon=5"]).mpc.horizon == 5
    broken = tmp_path / "broken.yaml"
    broken.write_text("render: [unclosed\n")
    err = _error(broken)
    assert err.path == broken and "YAML" in str(err)
    err = _error(tmp_path / "absent.yaml")
    assert "not found" in str(err)
    err = _error(None, ["resolution"])  # not key=value
    assert "key=value" in str(err)


def test_an_entry_of_a_mapping_set_on_the_command_line_is_named_there(tmp_path):
    """A bad entry added to a mapping the defaults declare empty (export.cameras, export.keys) is the
    command line's (or that file's), named by its own dotted key, not the defaults file's."""
    for override, field in (("export.cameras.bogus=observation.images.x", "export.cameras.bogus"),
                            ("export.keys.bogus=x", "export.keys.bogus")):
        err = _error("ci_tiny", [override])
        assert err.field == field and str(err.path) == COMMAND_LINE, str(err)
    path = tmp_path / "cams.yaml"
    path.write_text("export:\n  cameras:\n    sideways: observation.images.x\n")
    err = _error(path)
    assert err.path == path and err.field == "export.cameras.sideways", str(err)


def test_cross_field_check_names_field():
    err = _error(None, ["fps=7"])  # control_hz 50 is not a multiple of 7
    assert err.field == "fps"


def test_missing_scene():
    err = _error(None, ["scene=no_such_room"])
    assert err.field == "scene" and "no_such_room" in str(err) and str(err.path) == COMMAND_LINE
    for name in SCENES:
        assert name in str(err)  # the message lists the scenes there are


def test_a_scene_may_be_a_folder_path_relative_to_the_current_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(SCENES_DIR.parent)
    here = load_config(None, ["scene=scenes/gate_left"])  # from the repository root
    assert here.scene == str(SCENES_DIR / "gate_left") and here.scene_dir == SCENES_DIR / "gate_left"
    assert here.work_path == Path("outputs") / "gate_left" and load_scene(here.scene_dir).name == "gate_left"
    mine = tmp_path / "rooms" / "my_room"
    mine.mkdir(parents=True)
    (mine / "scene.yaml").write_text((SCENES_DIR / "ci_tiny" / "scene.yaml").read_text())
    monkeypatch.chdir(tmp_path)
    cfg = load_config(None, ["scene=rooms/my_room"])  # a folder outside scenes/
    assert Path(cfg.scene) == mine.resolve() and cfg.scene_dir == mine.resolve()
    assert cfg.work_path == Path("outputs") / "my_room"
    assert load_config(None, ["scene=gate_right"]).scene == "gate_right"  # a name: the repository's scenes/
    err = _error(None, ["scene=rooms/nothing_here"])
    assert err.field == "scene" and "rooms/nothing_here" in str(err)


@pytest.mark.parametrize("name", SCENES)
def test_every_scene_loads(name):
    spec = load_scene(name)
    assert spec.name == name
    assert spec.path == SCENES_DIR / name
    cfg = load_config(None, [f"scene={name}"])
    assert cfg.scene == name
    lo, hi = spec.room.min, spec.room.max
    assert all(a < b for a, b in zip(lo, hi, strict=True))
    for p in (spec.course.start_position, spec.course.after_gate, spec.gate.center, spec.object.base):
        assert all(a <= v <= b for a, v, b in zip(lo, p, hi, strict=True))
    assert spec.tasks and spec.splat.kind in ("procedural", "ply", "capture")
    assert abs(spec.gate.normal @ spec.gate.lateral) < 1e-12


def _scene_copy(tmp_path, edit) -> Path:
    data = yaml.safe_load((SCENES_DIR / "gate_left" / "scene.yaml").read_text())
    edit(data)
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("edit, field, words", [
    (lambda d: d["gate"].update(opening=[0.9, -0.1]), "gate.opening", "> 0"),
    (lambda d: d["gate"].update(colour=[1, 0, 0]), "gate.colour", "unknown key"),
    (lambda d: d["gate"].pop("frame_width"), "gate.frame_width", "missing"),
    (lambda d: d["room"].update(min=[0, 0, 0], max=[1, -1, 1]), "room.min", "below max"),
    (lambda d: d["course"].update(start_position=[9.0, 0.0, 1.0]), "course.start_position", "outside the room"),
    (lambda d: d.update(tasks=[]), "tasks", "task"),
    (lambda d: d["splat"].update(kind="nerf"), "splat.kind", "one of"),
    (lambda d: d["cameras"]["downward"].update(hfov_deg=200), "cameras.downward.hfov_deg", "< 179"),
])
def test_bad_scene_names_file_and_field(tmp_path, edit, field, words):
    path = _scene_copy(tmp_path, edit)
    with pytest.raises(InputError) as exc:
        load_scene(path)
    err = exc.value
    assert err.path == path and err.field == field, str(err)
    assert words in str(err), str(err)


def test_exponent_floats_without_a_dot_are_numbers(tmp_path):
    """YAML 1.1 reads ``1e-4`` as a string; the loader accepts it as the number it means."""
    cfg = load_config("ci_tiny", ["train.lr.sh_dc=2.5e-3", "mpc.dt=5e-2"])
    assert cfg.mpc.dt == 0.05 and cfg.train.lr.sh_dc == 0.0025
    with pytest.raises(InputError, match="mpc.dt"):
        load_config("ci_tiny", ["mpc.dt=fast"])
