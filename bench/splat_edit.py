"""Is moving an object's Gaussians the same as building the room with the object there?

In the procedural room of ``--scene`` (default gate_left) the gate is moved by ``--move`` and turned by
``--yaw`` by editing the splat (`airvla_synth.splats.edit.move_object`) and compared with the room built
with the gate at that pose (`build_room_splat(moved_spec, layout=spec)`: the same surface density and tape
pattern, so that only the gate's own Gaussians can differ). Views: ``--views`` around the moved gate as the
scene check frames it (hfov 60, the frame and posts filling the view) and as the forward camera would
(hfov 90, 2 m away); PSNR of each, and of the same views with the pixels where a declared post is the first
surface left out (the posts are where the two rooms differ: see docs/scene_editing.md).

    python bench/splat_edit.py --json bench/results/splat_edit.json --png docs/images/splat_edit.png

(the committed picture is that PNG at half size)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.authoring.check import object_solids, object_views
from airvla_synth.authoring.declared import first_hits, pixel_rays
from airvla_synth.config import load_config
from airvla_synth.render.api import render_batch
from airvla_synth.scene.cameras import Camera
from airvla_synth.scene.spec import GATE_BARS, load_scene
from airvla_synth.splats.edit import ObjectMove, move_object
from airvla_synth.splats.procedural import build_room_splat


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    d = (np.asarray(a, float) - np.asarray(b, float)) ** 2
    mse = float(d.mean() if mask is None else d[mask].mean())
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def flight_views(spec, count: int, size: int, distance: float = 2.0, hfov: float = 90.0) -> list[Camera]:
    """``count`` cameras on a ring ``distance`` m around the gate at its height, inside the room."""
    c = np.asarray(spec.gate.center, dtype=float)
    lo, hi = np.asarray(spec.room.min) + 0.3, np.asarray(spec.room.max) - 0.3
    az0 = np.arctan2(-spec.gate.normal[1], -spec.gate.normal[0])
    out = []
    for k in range(count):
        a = az0 + 2 * np.pi * k / count
        eye = np.clip(c + distance * np.array([np.cos(a), np.sin(a), 0.15]), lo, hi)
        out.append(Camera.from_fov(geo.look_at(eye, c), hfov, size, size))
    return out


def post_pixels(spec, camera: Camera) -> np.ndarray:
    """[H, W] mask: a declared post of the gate is the nearest declared gate solid along the pixel's ray."""
    solids = object_solids(spec, "gate")
    o, d = pixel_rays(camera)
    hits = first_hits(solids, o, d)
    return (hits.solid >= GATE_BARS).reshape(camera.height, camera.width)  # frame_boxes: the bars, then posts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="gate_left")
    ap.add_argument("--move", default="0.3,-0.2,0.1")
    ap.add_argument("--yaw", type=float, default=15.0)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--png", type=Path, default=None)
    args = ap.parse_args(argv)
    spec = load_scene(args.scene)
    move = ObjectMove(tuple(float(v) for v in args.move.split(",")), args.yaw)
    t0 = time.perf_counter()
    room = build_room_splat(spec)
    edit = move_object(room, spec, "gate", move)
    t_edit = time.perf_counter() - t0
    reference = build_room_splat(edit.spec, layout=spec)
    cfg = dataclasses.replace(load_config(args.scene).scene_check, views=args.views, resolution=args.size)
    framings = {"scene_check": object_views(edit.spec, "gate", cfg),
                "flight": flight_views(edit.spec, args.views, args.size)}
    result = {"scene": args.scene, "move_m": list(move.translation), "yaw_deg": move.yaw_deg,
              "gaussians": len(room), "moved": edit.count, "reference_gaussians": len(reference),
              "edit_s": round(t_edit, 2), "size": args.size, "framings": {}}
    rows = []
    for name, cams in framings.items():
        edited = render_batch(edit.gaussians, cams, backend="cpu")
        ref = render_batch(reference, cams, backend="cpu")
        old = render_batch(room, cams, backend="cpu")
        per = []
        for cam, e, r, o in zip(cams, edited, ref, old, strict=True):
            keep = ~post_pixels(edit.spec, cam)
            per.append({"psnr_db": round(float(psnr(e.rgb, r.rgb)), 2),
                        "psnr_without_posts_db": round(float(psnr(e.rgb, r.rgb, keep)), 2),
                        "post_pixel_fraction": round(float(1 - keep.mean()), 3),
                        "unedited_psnr_db": round(float(psnr(o.rgb, r.rgb)), 2)})
            if name == "scene_check":
                diff = np.clip(4 * np.abs(e.rgb - r.rgb), 0, 1)
                rows.append(np.concatenate([e.rgb, r.rgb, diff], axis=1))
        result["framings"][name] = {"views": per, "min_psnr_db": min(v["psnr_db"] for v in per),
                                    "min_psnr_without_posts_db": min(v["psnr_without_posts_db"] for v in per)}
        print(f"{name}: PSNR edited vs built there {[v['psnr_db'] for v in per]} dB; without post pixels "
              f"{[v['psnr_without_posts_db'] for v in per]}; unedited room {[v['unedited_psnr_db'] for v in per]}")
    if args.png:
        from PIL import Image  # lazy: only for the picture

        grid = np.concatenate([np.concatenate(rows[k:k + 2], axis=1) for k in range(0, len(rows), 2)], axis=0)
        args.png.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray((grid * 255 + 0.5).astype(np.uint8)).save(args.png)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
