"""A new scene's ``scene.yaml`` from a real room: what `airvla-synth scene init` writes.

`room_from_points` estimates the room's bounds from its points (COLMAP points or splat centres in the
mocap frame) and a fitted floor; `seed_flights` lists the flight logs a capture folder holds;
`scene_yaml` fills the commented template ``scene.yaml.template`` (beside this module): the room, the
camera rig copied from an existing scene, the splat source, the seed flights, and the course and
objects as ``TODO`` fields that `airvla_synth.scene.spec.load_scene` refuses until they are filled in.
"""

from __future__ import annotations

import dataclasses
import json
import string
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from airvla_synth.authoring.floor import FloorFit
from airvla_synth.scene.spec import SceneSpec

TEMPLATE = Path(__file__).with_name("scene.yaml.template")
CAPTURE_CSVS = ("mocap.csv", "images.csv")
"""CSV files of a capture folder that are the capture itself, not seed flights."""
OUTER_FRACTION = 0.35
"""A wall (or the ceiling) is searched among this outermost fraction of the points along its axis."""
WALL_BIN_M = 0.05
"""... as the densest slab of this thickness there (the wall plane), refined to the median of its points."""
PEAK_RATIO = 2.0
INNER_EDGE_FRACTION = 0.2
"""A densest slab in the inner fifth of the outer points is the tail of the room's contents, not a wall."""
FALLBACK_PERCENTILE = 99.5
WALL_BAND_M = 0.2
"""Walls are estimated from the points this far above the floor and below the ceiling."""


@dataclass(frozen=True)
class RoomEstimate:
    """Axis-aligned room bounds (world metres, rounded to cm): ``min`` (floor height from the floor fit
    at ``min[2]``) and ``max``."""

    min: list[float]
    max: list[float]


def outer_plane(values: np.ndarray, upper: bool) -> float:
    """Where the wall is along one axis: the densest `WALL_BIN_M` slab among the `OUTER_FRACTION`
    outermost ``values`` (upper or lower side), refined to the median of the values in it. Points of a
    wall pile up there; noise and points seen through windows or doors spread beyond it. When no slab
    stands out (`PEAK_RATIO` x the median slab, and not at the inner edge: a wall or ceiling the capture
    hardly saw), the `FALLBACK_PERCENTILE` of all values (the larger room)."""
    v = np.asarray(values, dtype=float)
    q = np.quantile(v, 1.0 - OUTER_FRACTION if upper else OUTER_FRACTION)
    outer = v[v >= q] if upper else v[v <= q]
    bins = max(1, int(np.ceil((outer.max() - outer.min()) / WALL_BIN_M)))
    hist, edges = np.histogram(outer, bins=bins)
    k = int(np.argmax(hist))
    inner_edge = k < INNER_EDGE_FRACTION * bins if upper else k >= (1.0 - INNER_EDGE_FRACTION) * bins
    if bins >= 3 and (hist[k] < PEAK_RATIO * np.median(hist) or inner_edge):
        return float(np.percentile(v, FALLBACK_PERCENTILE if upper else 100.0 - FALLBACK_PERCENTILE))
    centre = 0.5 * (edges[k] + edges[k + 1])
    return float(np.median(outer[np.abs(outer - centre) <= WALL_BIN_M]))


def room_from_points(points: np.ndarray, floor: FloorFit) -> RoomEstimate:
    """The room around ``points`` [N, 3] (a z-up frame): the floor at the fitted floor's height, the ceiling
    at `outer_plane` along z, the walls at `outer_plane` along x and y of the points more than
    `WALL_BAND_M` above the floor and below the ceiling (the floor and ceiling reach the walls too)."""
    p = np.asarray(points, dtype=float)
    top = outer_plane(p[:, 2], upper=True)
    band = p[(p[:, 2] > floor.height_m + WALL_BAND_M) & (p[:, 2] < top - WALL_BAND_M)]
    walls = band if len(band) >= 20 else p
    lo = [outer_plane(walls[:, k], upper=False) for k in range(2)] + [floor.height_m]
    hi = [outer_plane(walls[:, k], upper=True) for k in range(2)] + [top]
    return RoomEstimate([round(float(v), 2) for v in lo], [round(float(v), 2) for v in hi])


def seed_flights(capture: Path) -> list[Path]:
    """The CSV files in a capture folder (any depth) other than its own `CAPTURE_CSVS`: flight logs to
    seed episodes from (e.g. ``flights/*.csv``), sorted."""
    top = {capture / name for name in CAPTURE_CSVS}
    return sorted(p for p in Path(capture).rglob("*.csv") if p.is_file() and p not in top)


def _flow(values) -> str:
    return "[" + ", ".join(f"{round(float(v), 3):g}" for v in values) + "]"


def _mapping(obj) -> str:
    """A dataclass as a one-line YAML flow mapping (lists flow too)."""
    items = []
    for key, value in dataclasses.asdict(obj).items():
        items.append(f"{key}: {_flow(value) if isinstance(value, (list, tuple)) else value}")
    return "{" + ", ".join(items) + "}"


def _moved_into(point, old_lo, old_hi, new_lo, new_hi) -> list[float]:
    frac = (np.asarray(point, dtype=float) - old_lo) / (old_hi - old_lo)
    return list(new_lo + frac * (new_hi - new_lo))


def scene_yaml(name: str, points: np.ndarray, room: RoomEstimate, floor: FloorFit, rig: SceneSpec,
               splat_source: dict, seeds: list[Path], source_text: str, points_text: str, scene_arg: str,
               check_extra: str = "", splat_note: str = "") -> str:
    """The text of a new ``scene.yaml`` (see the module doc) for a room of ``points`` [N, 3] estimated as
    ``room`` and ``floor``. ``rig``: the scene whose camera rig is copied;
    ``splat_source``: the ``splat`` mapping (kind, path, gaussians, texture_seed); ``seeds``: the seed flights,
    written as the spec's ``seeds:`` list."""
    old_lo, old_hi = np.asarray(rig.room.min, dtype=float), np.asarray(rig.room.max, dtype=float)
    new_lo, new_hi = np.asarray(room.min, dtype=float), np.asarray(room.max, dtype=float)
    ext = rig.cameras.external
    external = dataclasses.replace(ext, position=_moved_into(ext.position, old_lo, old_hi, new_lo, new_hi),
                                   look_at=_moved_into(ext.look_at, old_lo, old_hi, new_lo, new_hi))
    if seeds:
        lines = [f"  - {json.dumps(str(p))}" for p in seeds]
        head = "seeds:                       # seed flights found in the capture folder"
        seeds_text = "\n".join([head, *lines]) + "\n"
    else:
        seeds_text = "# seeds: none found in the capture folder (CSV files other than mocap.csv / images.csv)\n"
    lo, hi = np.percentile(points, 0.5, axis=0), np.percentile(points, 99.5, axis=0)
    reach = ", ".join(f"{a} {lo[k]:.2f} .. {hi[k]:.2f}" for k, a in enumerate("xyz")) + " (0.5 .. 99.5 %)"
    n = floor.normal
    floor_text = (f"normal ({n[0]:+.3f}, {n[1]:+.3f}, {n[2]:+.3f}), {floor.tilt_deg:.1f} deg from +z, "
                  f"{floor.inliers} of {floor.points} points within the inlier distance, "
                  f"RMS {1000 * floor.rms_m:.0f} mm")
    splat = "{" + ", ".join(f"{k}: {json.dumps(v) if isinstance(v, str) else v}" for k, v in splat_source.items()) + "}"
    return string.Template(TEMPLATE.read_text()).substitute(
        name=name, source=source_text, reach=reach, scene_arg=scene_arg, check_extra=check_extra,
        points_text=points_text,
        floor_z=f"{floor.height_m:.3f}", floor_text=floor_text, room_min=_flow(room.min), room_max=_flow(room.max),
        rig_from=rig.name, forward=_mapping(rig.cameras.forward), downward=_mapping(rig.cameras.downward),
        external=_mapping(external), splat=splat, splat_note=splat_note, seeds=seeds_text)
