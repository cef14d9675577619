"""The scene's solids as geometry: what a vehicle must not touch, and how far a point is from each.

World frame, metres. The room shell (floor, ceiling, walls) is the spec's axis-aligned room; the
solids are the table and bin boxes, the gate frame (bars around the opening and posts to the
floor, oriented by the gate's axes: `airvla_synth.scene.spec.Gate.frame_boxes`) and the object (a
vertical cylinder of ``object.radius`` from ``object.base`` up ``object.height``). `clearances`
gives the signed distance of points to each named surface; `first_collision` finds where a
sphere of a given radius first touches one. `footprint_boxes` are coarser axis-aligned boxes
around the same solids, for planning a capture walk-through around them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth.scene.spec import SceneSpec


@dataclass(frozen=True)
class Obstacle:
    """A solid the vehicle must not touch: an oriented box (``shape='box'``: ``center``, ``axes``
    [3, 3] whose columns are the box axes in world, ``half`` extents along them) or a vertical
    cylinder (``shape='cylinder'``: ``center`` of its axis midpoint, ``half`` = (radius, radius,
    half height)). World metres."""

    name: str
    shape: str
    center: np.ndarray
    axes: np.ndarray
    half: np.ndarray

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [N] from ``points`` [N, 3] to the solid's surface (negative inside), m."""
        local = (np.asarray(points, dtype=float) - self.center) @ self.axes
        if self.shape == "cylinder":
            d = np.stack([np.hypot(local[:, 0], local[:, 1]) - self.half[0], np.abs(local[:, 2]) - self.half[2]], -1)
        else:
            d = np.abs(local) - self.half
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
        return outside + np.minimum(d.max(axis=-1), 0.0)


def axis_box(name: str, lo: np.ndarray, hi: np.ndarray) -> Obstacle:
    """An axis-aligned box obstacle from its corners."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return Obstacle(name, "box", 0.5 * (lo + hi), np.eye(3), 0.5 * (hi - lo))


def gate_obstacles(spec: SceneSpec) -> list[Obstacle]:
    """The gate frame, all named ``gate``: its bars and posts (`Gate.frame_boxes`), the same boxes the
    procedural splat is built from."""
    axes = spec.gate.axes
    return [Obstacle("gate", "box", np.asarray(c, dtype=float), axes, 0.5 * np.asarray(size, dtype=float))
            for c, size in spec.gate.frame_boxes(spec.room.min[2])]


def scene_obstacles(spec: SceneSpec) -> list[Obstacle]:
    """Every solid of the scene except the room shell: table, bin, gate frame and posts, the object."""
    obj = spec.object
    base = np.asarray(obj.base, dtype=float)
    return [
        axis_box("table", spec.table.min, spec.table.max),
        axis_box("bin", spec.bin.min, spec.bin.max),
        *gate_obstacles(spec),
        Obstacle(obj.name, "cylinder", base + np.array([0.0, 0.0, 0.5 * obj.height]), np.eye(3),
                 np.array([obj.radius, obj.radius, 0.5 * obj.height])),
    ]


def clearances(spec: SceneSpec, points: np.ndarray) -> dict[str, np.ndarray]:
    """Distance [N] of ``points`` [N, 3] from each named surface (room shell: floor, ceiling, wall;
    solids: min over the obstacles of that name), m; negative means inside a solid / outside the room."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    out = {
        "floor": p[:, 2] - lo[2],
        "ceiling": hi[2] - p[:, 2],
        "wall": np.minimum(np.min(p[:, :2] - lo[:2], axis=1), np.min(hi[:2] - p[:, :2], axis=1)),
    }
    for ob in scene_obstacles(spec):
        d = ob.distance(p)
        out[ob.name] = np.minimum(out[ob.name], d) if ob.name in out else d
    return out


def densify(p: np.ndarray, substeps: int) -> np.ndarray:
    """Positions [T, 3] with ``substeps`` - 1 linearly interpolated points inserted per interval."""
    p = np.asarray(p, dtype=float)
    if substeps <= 1 or len(p) < 2:
        return p
    f = np.arange(substeps) / substeps
    seg = p[:-1, None, :] + f[None, :, None] * (p[1:] - p[:-1])[:, None, :]
    return np.concatenate([seg.reshape(-1, 3), p[-1:]], axis=0)


def first_collision(spec: SceneSpec, points: np.ndarray, radius: float) -> tuple[str, int] | None:
    """(surface name, index of the first point) where a sphere of ``radius`` at ``points`` touches
    something, or None when the path is clear."""
    first: tuple[str, int] | None = None
    for name, d in clearances(spec, points).items():
        hit = np.flatnonzero(d < radius)
        if hit.size and (first is None or hit[0] < first[1]):
            first = (name, int(hit[0]))
    return first


def box_distance(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Euclidean distance of points [N, 3] to an axis-aligned box (0 inside)."""
    d = np.maximum(np.maximum(lo - points, points - hi), 0.0)
    return np.linalg.norm(d, axis=1)


def footprint_boxes(spec: SceneSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    """Conservative axis-aligned (min, max) corners of the solids: table, bin, object, and the gate frame
    with its posts as one box over its footprint from the floor to the top bar (what a walk-through avoids)."""
    boxes = [(spec.table.min, spec.table.max), (spec.bin.min, spec.bin.max)]
    base = np.asarray(spec.object.base, dtype=float)
    r = spec.object.radius
    boxes.append((base - [r, r, 0.0], base + [r, r, spec.object.height]))
    g = spec.gate
    c = np.asarray(g.center, dtype=float)
    half_w = 0.5 * g.opening[0] + g.frame_width
    half_d = 0.5 * g.frame_depth
    # the gate frame and posts as one box over its footprint, floor to top bar (conservative)
    corners = np.array([c + s * half_w * g.lateral + e * half_d * g.normal for s in (-1, 1) for e in (-1, 1)])
    top = c[2] + 0.5 * g.opening[1] + g.frame_width
    boxes.append((np.r_[corners[:, :2].min(0), 0.0], np.r_[corners[:, :2].max(0), top]))
    return [(np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)) for lo, hi in boxes]
