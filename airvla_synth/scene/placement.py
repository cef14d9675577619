"""Where a declared object stands: a rigid move of one object of a scene spec.

`ObjectMove` (a world translation, m, and a turn about the vertical through the object's centre, deg) and
`moved_spec`, the spec with the object moved: the gate's ``center`` and ``yaw_deg`` (the course's
after-gate point moves with it, rigidly: the course runs through the gate; the start and the object stay),
the object's ``base``, the table's or bin's ``center``. The splat editor (`airvla_synth.splats.edit`) moves
the object's Gaussians by the same transform; the randomizer's per-episode gate placement
(`airvla_synth.randomize.plans.gate_pose_draw`) places the gate with it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.scene.spec import SceneSpec

PLACEABLE_OBJECTS = ("gate", "table", "object", "bin")
"""``scene.yaml`` sections with a declared solid that can be moved."""
TURNABLE_OBJECTS = ("gate", "object")
"""Objects that may be turned: the gate (its ``yaw_deg``) and the object (a vertical cylinder, the same solid
turned). The table and bin are axis-aligned boxes in ``scene.yaml``: moved only."""
DIGITS = 9
"""Moved spec values are rounded to this many decimals (m, deg), so a written scene.yaml reads 0.5, not
0.49999999999999994."""


@dataclass(frozen=True)
class ObjectMove:
    """A rigid move of one object: ``translation`` (world, m) and ``yaw_deg`` (about world z, through the
    object's centre before the move, counter-clockwise seen from above)."""

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0

    def matrix(self, pivot: np.ndarray) -> np.ndarray:
        """The 4x4 world transform: turn about the vertical through ``pivot`` [3], then translate."""
        a = np.deg2rad(self.yaw_deg)
        R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        p = np.asarray(pivot, dtype=float)
        return geo.make_transform(R, p - R @ p + np.asarray(self.translation, dtype=float))


def object_center(spec: SceneSpec, name: str) -> np.ndarray:
    """The point an object turns about: the gate's opening centre, the table's and bin's box centre, the
    object's base (its axis), world m."""
    if name == "gate":
        return np.asarray(spec.gate.center, dtype=float)
    if name == "object":
        return np.asarray(spec.object.base, dtype=float)
    if name in ("table", "bin"):
        return np.asarray(getattr(spec, name).center, dtype=float)
    raise ValueError(f"unknown object {name!r} (objects: {', '.join(PLACEABLE_OBJECTS)})")


def _rounded(v) -> list[float]:
    return [round(float(a), DIGITS) for a in v]


def moved_spec(spec: SceneSpec, name: str, move: ObjectMove) -> SceneSpec:
    """``spec`` with object ``name`` moved by ``move`` (module docstring). ValueError for an unknown object or
    a turn of the table or bin."""
    if name not in PLACEABLE_OBJECTS:
        raise ValueError(f"unknown object {name!r} (objects: {', '.join(PLACEABLE_OBJECTS)})")
    if move.yaw_deg and name not in TURNABLE_OBJECTS:
        raise ValueError(f"the {name} is an axis-aligned box in scene.yaml and cannot be turned "
                         f"(turnable: {', '.join(TURNABLE_OBJECTS)})")
    t = np.asarray(move.translation, dtype=float)
    if name == "gate":
        g = spec.gate
        T = move.matrix(object_center(spec, name))
        after = geo.transform_points(T, np.asarray(spec.course.after_gate, dtype=float)[None])[0]
        return dataclasses.replace(
            spec, gate=dataclasses.replace(g, center=_rounded(np.asarray(g.center, dtype=float) + t),
                                           yaw_deg=round(float(g.yaw_deg + move.yaw_deg), DIGITS)),
            course=dataclasses.replace(spec.course, after_gate=_rounded(after)))
    if name == "object":
        return dataclasses.replace(spec, object=dataclasses.replace(
            spec.object, base=_rounded(np.asarray(spec.object.base, dtype=float) + t)))
    box = getattr(spec, name)
    return dataclasses.replace(spec, **{name: dataclasses.replace(box, center=_rounded(np.asarray(box.center) + t))})
