"""``scene edit``: a new scene folder with one declared object moved in the splat and in the spec.

`scene_edit` reads the config's scene and its splat (the splat stage's ``<work>/splat/splat.ply``: the
scene's PLY, the procedural room or the trained splat), moves the object's Gaussians
(`airvla_synth.splats.edit.move_object`) and writes ``<out>/splat.ply`` and ``<out>/scene.yaml``: the
source spec with the object where it now is, ``splat: {kind: ply, path: splat.ply}`` and its seed
flights as absolute paths, so that ``scene=<out>`` runs every command on the edited room.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from airvla_synth.artifacts import atomic_write_text
from airvla_synth.errors import InputError
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.edit import EDITABLE_OBJECTS, TURNABLE_OBJECTS, ObjectMove, move_object
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.stages.splat import scene_splat_path

SPLAT_FILE = "splat.ply"


@dataclass(frozen=True)
class SceneEdit:
    """What ``scene edit`` wrote: the scene folder, how many Gaussians moved (of how many), the object's
    new placing field values."""

    path: Path
    moved: int
    gaussians: int
    placement: dict


def parse_move(text: str) -> tuple[float, float, float]:
    """``"DX,DY,DZ"`` (metres) -> a tuple; InputError naming ``--move`` otherwise."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(abs(v) < 1e3 for v in values):
        raise InputError(f"must be three numbers DX,DY,DZ in metres, got {text!r}", "command line", "--move")
    return values


def scene_edit(config, name: str, move: ObjectMove, out: Path, margin_m: float, force: bool = False) -> SceneEdit:
    """Move object ``name`` of ``config``'s scene by ``move`` and write the scene folder ``out``."""
    if name not in EDITABLE_OBJECTS:
        raise InputError(f"unknown object {name!r}; objects: {', '.join(EDITABLE_OBJECTS)}", "command line",
                         "--object")
    if move.yaw_deg and name not in TURNABLE_OBJECTS:
        raise InputError(f"the {name} is an axis-aligned box in scene.yaml and cannot be turned; "
                         f"turnable: {', '.join(TURNABLE_OBJECTS)}", "command line", "--yaw")
    out = Path(out)
    if (out / "scene.yaml").exists() and not force:
        raise InputError("already holds a scene.yaml (--force overwrites it)", out, "--out")
    spec = load_scene(config.scene)
    splat = scene_splat_path(config)
    gaussians = load_ply(splat)
    try:
        edit = move_object(gaussians, spec, name, move, margin_m)
    except ValueError as exc:
        raise InputError(f"{exc}: the splat {splat} does not show it where scene.yaml declares it (run "
                         "`airvla-synth scene check`)", spec.file, name) from None
    values = edit.spec.values()
    values["name"] = out.name
    values["splat"] = {"kind": "ply", "path": SPLAT_FILE, "gaussians": spec.splat.gaussians,
                       "texture_seed": spec.splat.texture_seed}
    values["seeds"] = [str(spec.resolve(s).resolve()) for s in spec.seeds]
    out.mkdir(parents=True, exist_ok=True)
    save_ply(edit.gaussians, out / SPLAT_FILE)
    header = (f"# {spec.name} with its {name} moved by {list(move.translation)} m and turned {move.yaw_deg} deg\n"
              f"# (airvla-synth scene edit; {edit.count} of {len(gaussians)} Gaussians of {splat} moved).\n")
    atomic_write_text(out / "scene.yaml", header + yaml.safe_dump(values, sort_keys=False, default_flow_style=None))
    placement = values[name if name != "object" else "object"]
    keys = {"gate": ("center", "yaw_deg"), "object": ("base",), "table": ("center",), "bin": ("center",)}[name]
    return SceneEdit(out, edit.count, len(gaussians), {f"{name}.{k}": placement[k] for k in keys})
