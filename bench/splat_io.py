"""Splat I/O and procedural build speed.

Rows: `load_ply` (header parse, memory map, activation into `Gaussians`, compressed decoding)
against trimesh's PLY reader parsing the same file into raw arrays only (the baseline, measured
in the same run: `trimesh.exchange.ply.load_ply`), on the shared real files and on synthetic
SH-degree-3 splats written here; `save_ply`; and `build_room_splat` for each scene.

    .venv/bin/python bench/splat_io.py [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from timing import mean_ms  # bench/timing.py

from airvla_synth import geometry as geo
from airvla_synth.scene.spec import SCENES_DIR, load_scene
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.splats.procedural import build_room_splat

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "splats"




def _trimesh_parse(path: Path) -> None:
    from trimesh.exchange.ply import load_ply as trimesh_load_ply

    with open(path, "rb") as fh:
        trimesh_load_ply(fh)


def synthetic(n: int, degree: int) -> Gaussians:
    rng = np.random.default_rng(0)
    return Gaussians(rng.normal(size=(n, 3)), geo.quat_normalize(rng.normal(size=(n, 4))),
                     np.exp(rng.uniform(-5, -1, (n, 3))), rng.uniform(0.05, 0.95, n),
                     rng.normal(0, 0.3, (n, (degree + 1) ** 2, 3)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, smaller synthetic splats")
    args = parser.parse_args()
    reps = 2 if args.quick else 10
    sizes = (50_000,) if args.quick else (50_000, 200_000, 1_000_000)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        files = [(p.name, p) for p in (SHARED / "donut.ply", SHARED / "guitar.compressed.ply") if p.is_file()]
        for n in sizes:
            path = Path(tmp) / f"synthetic_{n}_sh3.ply"
            g = synthetic(n, 3)
            save_ms = mean_ms(lambda g=g, path=path: save_ply(g, path), max(1, reps // 5))
            files.append((f"synthetic {n:,} SH3", path))
            rows.append(("save_ply", f"synthetic {n:,} SH3", n, save_ms, float("nan")))
        for name, path in files:
            n = len(load_ply(path))
            ours = mean_ms(lambda path=path: load_ply(path), reps)
            try:
                base = mean_ms(lambda path=path: _trimesh_parse(path), reps)
            except ValueError:  # trimesh cannot read the compressed layout (no x/y/z): no baseline
                base = float("nan")
            rows.append(("load_ply", name, n, ours, base))
    for scene in sorted(p.name for p in SCENES_DIR.iterdir() if (p / "scene.yaml").is_file()):
        spec = load_scene(scene)
        ms = mean_ms(lambda spec=spec: build_room_splat(spec), 1 if args.quick else 3)
        rows.append(("build_room_splat", scene, spec.splat.gaussians, ms, float("nan")))

    print(f"{'operation':<18} {'input':<28} {'gaussians':>10} {'ms':>9} {'baseline ms':>12} {'ratio':>7} "
          f"{'M gauss/s':>10}")
    for op, name, n, ms, base in rows:
        ratio = base / ms if np.isfinite(base) else float("nan")
        print(f"{op:<18} {name:<28} {n:>10,} {ms:>9.1f} {base:>12.1f} {ratio:>7.2f} {n / ms / 1000:>10.2f}")
    print("baseline: trimesh.exchange.ply.load_ply parsing the same file to raw arrays (no activation); "
          "it cannot read the compressed layout")


if __name__ == "__main__":
    main()
