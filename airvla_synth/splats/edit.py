"""Object-level splat editing: move a declared object's Gaussians by a rigid transform.

A splat is a set of Gaussians and ``scene.yaml`` declares each object's solid (the gate's bars and
posts, the table and bin boxes, the object's cylinder: `airvla_synth.authoring.check.object_solids`,
the geometry the scene check ray-casts). `select_object` picks the Gaussians of one object: those
whose centre lies within ``margin_m`` of its solids and no nearer to another declared solid, except the
floor's (`is_floor_gaussian`: a flat Gaussian lying level within ``margin_m`` of ``room.min[2]``, even
under a post's foot).
`move_object` moves them by `airvla_synth.scene.placement.ObjectMove` (a translation in world metres
and a turn about the vertical through the object's centre): means, rotations and SH bands 1-3
(`Gaussians.transformed`, the Wigner-D rotation of `airvla_synth.splats.sh_rotation`), and returns the
spec with the object where it now is (`airvla_synth.scene.placement.moved_spec`: the gate's course moves
with it). Every other Gaussian is left exactly as it was, so what the room shows where the object stood
is what the splat holds there: in the procedural room the complete surfaces behind it; in a trained
splat whatever the capture saw of them from other views (docs/scene_editing.md measures it).

World frame (z up), metres, degrees. Rigid only: an object moved up keeps its posts' length, so they
end above the floor (the spec's posts, `Gate.frame_boxes`, reach the floor from any height).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.authoring.check import object_solids, other_solids
from airvla_synth.authoring.config import CHECKED_OBJECTS
from airvla_synth.scene.placement import TURNABLE_OBJECTS, ObjectMove, moved_spec, object_center
from airvla_synth.scene.spec import SceneSpec
from airvla_synth.splats.gaussians import Gaussians

__all__ = ["EDITABLE_OBJECTS", "TURNABLE_OBJECTS", "ObjectEdit", "ObjectMove", "ObjectMover", "is_floor_gaussian",
           "move_object", "move_selected", "moved_spec", "select_object"]

EDITABLE_OBJECTS = CHECKED_OBJECTS
"""The objects `move_object` can move (``scene.yaml`` sections with a declared solid)."""
SELECTION_MARGIN_M = 0.03
"""Default `select_object` margin around the declared solids, m (a trained splat's surface Gaussians sit a
few mm to cm off the declared surface)."""
FLOOR_FLATNESS = 0.3
"""A Gaussian is flat when its smallest standard deviation is at most this fraction of the middle one."""
FLOOR_NORMAL_DEG = 30.0
"""... and lies level when its smallest axis is within this angle of vertical."""


def is_floor_gaussian(gaussians: Gaussians, floor_z: float, margin_m: float) -> np.ndarray:
    """Mask [N] of the Gaussians that are floor: centre within ``margin_m`` of height ``floor_z`` (world z,
    m), flat (`FLOOR_FLATNESS`) and level (`FLOOR_NORMAL_DEG`). A post's side faces there stand upright and
    are the post's."""
    z = gaussians.means[:, 2].astype(float)
    near = np.abs(z - floor_z) <= margin_m
    order = np.argsort(gaussians.scales, axis=1)
    s = np.take_along_axis(gaussians.scales, order, axis=1)
    flat = s[:, 0] <= FLOOR_FLATNESS * s[:, 1]
    R = geo.quat_to_rotmat(gaussians.quats.astype(float))  # [N, 3, 3], columns: the local axes in world
    short_axis = np.take_along_axis(R, order[:, None, :1].repeat(3, axis=1), axis=2)[:, :, 0]
    level = np.abs(short_axis[:, 2]) >= np.cos(np.deg2rad(FLOOR_NORMAL_DEG))
    return near & flat & level


def select_object(gaussians: Gaussians, spec: SceneSpec, name: str,
                  margin_m: float = SELECTION_MARGIN_M) -> np.ndarray:
    """Boolean mask [N] of the Gaussians of object ``name``: centre within ``margin_m`` of its declared
    solids (inside counts), no nearer to any other declared solid, and not floor (`is_floor_gaussian`)."""
    if name not in EDITABLE_OBJECTS:
        raise ValueError(f"unknown object {name!r} (objects: {', '.join(EDITABLE_OBJECTS)})")
    p = gaussians.means.astype(float)
    own = np.min([s.distance(p) for s in object_solids(spec, name)], axis=0)
    others = other_solids(spec, name)
    other = np.min([s.distance(p) for s in others], axis=0) if others else np.full(len(p), np.inf)
    near = (own <= margin_m) & (own <= other)
    floor = np.zeros(len(p), dtype=bool)
    if near.any():
        floor[near] = is_floor_gaussian(gaussians.subset(near), spec.room.min[2], margin_m)
    return near & ~floor


@dataclass(frozen=True)
class ObjectEdit:
    """What `move_object` did: the edited splat, the spec with the object moved, the mask of the moved
    Gaussians (indices of the input = of the output: the order is kept) and the 4x4 world transform."""

    gaussians: Gaussians
    spec: SceneSpec
    moved: np.ndarray
    T: np.ndarray

    @property
    def count(self) -> int:
        return int(self.moved.sum())


def move_object(gaussians: Gaussians, spec: SceneSpec, name: str, move: ObjectMove,
                margin_m: float = SELECTION_MARGIN_M) -> ObjectEdit:
    """Move object ``name``'s Gaussians (`select_object`) of the room ``gaussians`` declared by ``spec`` by
    ``move``; every other Gaussian unchanged, the order kept. ValueError when no Gaussian lies at the object
    (the splat does not show it where ``spec`` declares it)."""
    new_spec = moved_spec(spec, name, move)
    mask = select_object(gaussians, spec, name, margin_m)
    if not mask.any():
        raise ValueError(f"no Gaussian of the splat lies within {margin_m} m of the declared {name}")
    T = move.matrix(object_center(spec, name))
    return ObjectEdit(move_selected(gaussians, mask, T), new_spec, mask, T)


def move_selected(gaussians: Gaussians, mask: np.ndarray, T: np.ndarray) -> Gaussians:
    """``gaussians`` with those of ``mask`` [N] moved by the rigid 4x4 world transform ``T`` (means, rotations,
    SH bands 1-3), the others and the order unchanged (scales and opacities shared with the input)."""
    part = gaussians.subset(mask).transformed(T)
    out = Gaussians(gaussians.means.copy(), gaussians.quats.copy(), gaussians.scales, gaussians.opacities,
                    gaussians.sh.copy())
    out.means[mask], out.quats[mask], out.sh[mask] = part.means, part.quats, part.sh
    return out


class ObjectMover:
    """One object of a room splat moved again and again (per-episode placement): the selection
    (`select_object`) is made once, at construction; `moved(move)` is the room with the object moved by
    ``move`` (`move_selected`)."""

    def __init__(self, gaussians: Gaussians, spec: SceneSpec, name: str, margin_m: float = SELECTION_MARGIN_M):
        self.gaussians = gaussians
        self.pivot = object_center(spec, name)
        self.mask = select_object(gaussians, spec, name, margin_m)

    def moved(self, move: ObjectMove) -> Gaussians:
        return move_selected(self.gaussians, self.mask, move.matrix(self.pivot))
