"""``airvla-synth scene init | check``: author a scene for your own room.

``scene init <name> --capture <folder> | --splat <file.ply> [--splat-transform FILE] [--rig-from SCENE]
[--force]`` writes ``scenes/<name>/scene.yaml`` (`airvla_synth.stages.scene_init`): the room and floor
estimated from the capture's COLMAP points or the splat, the rig copied from ``--rig-from`` (default:
the config's ``scene``), the seed flights found in the capture folder, the course and objects as TODO
fields to fill in.

``scene check`` renders the config's splat around every object of the config's scene and compares
depths with the declared solids (`airvla_synth.stages.scene_check`); exit status 2 names the field of
scene.yaml that disagrees. Writes ``<work>/scene_check/`` (report.json, <object>.png, points.png).

``scene edit --object NAME --move DX,DY,DZ [--yaw DEG] --out DIR [--margin M] [--force]`` moves a declared
object's Gaussians in the config's splat (`airvla_synth.stages.scene_edit`) and writes DIR as a scene folder
(scene.yaml with the object moved, splat.ply): ``scene=DIR`` runs every command on it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from airvla_synth.splats.edit import EDITABLE_OBJECTS, SELECTION_MARGIN_M, ObjectMove
from airvla_synth.stages.scene_check import require_agreement, scene_check_stage, summary_line
from airvla_synth.stages.scene_edit import parse_move, scene_edit
from airvla_synth.stages.scene_init import scene_init


def add_subcommands(parser, add_common) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    init = actions.add_parser("init", help="write scenes/<name>/scene.yaml from a capture or a splat",
                              description="Write scenes/<name>/scene.yaml from a real room's capture or splat.")
    init.add_argument("name", help="the new scene: a folder name under scenes/, or a path to a scene folder")
    add_common(init)
    init.add_argument("--capture", type=Path, default=None,
                      help="capture folder (images/ + mocap.csv, optional flights/*.csv): run through COLMAP")
    init.add_argument("--splat", type=Path, default=None, help="a 3DGS PLY of the room (instead of the COLMAP points)")
    init.add_argument("--splat-transform", type=Path, default=None,
                      help="nerfstudio dataparser_transforms.json or a 4x4 similarity JSON into the mocap frame")
    init.add_argument("--rig-from", default=None, help="scene whose camera rig is copied (default: the config's scene)")
    init.add_argument("--force", action="store_true", help="overwrite an existing scene.yaml")
    check = actions.add_parser("check", help="compare the config's scene spec with its splat (exit 2 naming the field)",
                               description="Render the splat around each declared object and compare depths.")
    add_common(check)
    edit = actions.add_parser("edit", help="move a declared object in the splat and the spec -> a new scene folder",
                              description="Move a declared object's Gaussians (means, rotations, SH) and write a "
                                          "scene folder (scene.yaml with the object moved, splat.ply).")
    add_common(edit)
    edit.add_argument("--object", required=True, choices=EDITABLE_OBJECTS, help="the scene.yaml object to move")
    edit.add_argument("--move", default="0,0,0", help="translation DX,DY,DZ in world metres (default 0,0,0)")
    edit.add_argument("--yaw", type=float, default=0.0,
                      help="turn about the vertical through the object's centre, deg, added to its yaw")
    edit.add_argument("--out", type=Path, required=True, help="the scene folder to write")
    edit.add_argument("--margin", type=float, default=SELECTION_MARGIN_M,
                      help=f"Gaussians within this of the declared solid are the object's, m "
                           f"(default {SELECTION_MARGIN_M})")
    edit.add_argument("--force", action="store_true", help="overwrite an existing scene.yaml in --out")


def main(config, args) -> str:
    if args.action == "init":
        result = scene_init(config, args.name, args.capture, args.splat, args.splat_transform, args.rig_from,
                            args.force)
        for warning in result.warnings:
            print(f"airvla-synth scene init: warning: {warning}", file=sys.stderr)
        seeds = f", {len(result.seeds)} seed flights listed" if result.seeds else ""
        return (f"wrote {result.path}: room {result.room.min} .. {result.room.max}, floor {result.floor.tilt_deg:.1f} "
                f"deg from level{seeds}; fill in its TODO fields, then run `airvla-synth scene check "
                f"scene={result.path.parent if '/' in args.name else args.name}`")
    if args.action == "edit":
        edit = scene_edit(config, args.object, ObjectMove(parse_move(args.move), args.yaw), args.out, args.margin,
                          args.force)
        placed = ", ".join(f"{k} {v}" for k, v in edit.placement.items())
        return (f"wrote {edit.path}/scene.yaml and splat.ply: {edit.moved} of {edit.gaussians} Gaussians moved "
                f"({placed}); run commands on it with scene={edit.path}")
    result = scene_check_stage(config)
    require_agreement(config, result)
    return summary_line(result)
