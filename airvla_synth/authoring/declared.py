"""The depth of the declared solids seen from a camera: ray-box and ray-cylinder intersection.

This is the scene check's reference: what a camera would see if the room were exactly the solids
that ``scene.yaml`` declares (`airvla_synth.scene.obstacles.Obstacle`: oriented boxes, vertical
cylinders). It is plain ray casting, written independently of the splat renderer. Depths are
camera z (OpenCV, metres), the same quantity as `airvla_synth.render.api.Render.depth`; pixel
(i, j) is cast through its centre (j + 0.5, i + 0.5), as the renderer evaluates it.

Faces are named by the outward normal in the solid's own axes: ``+x -x +y -y +z -z`` for a box
(its ``axes`` columns; for an axis-aligned box, world axes), ``+z`` / ``-z`` (caps) and ``side``
for a cylinder.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth.scene.cameras import Camera
from airvla_synth.scene.obstacles import Obstacle

FACE_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z", "side")
"""Face codes: the index into this tuple."""
NO_FACE = -1
_TINY = 1e-12


def face_code(name: str) -> int:
    """The code of a face name (`FACE_NAMES`); ValueError for an unknown one."""
    if name not in FACE_NAMES:
        raise ValueError(f"unknown face {name!r} (faces: {', '.join(FACE_NAMES)})")
    return FACE_NAMES.index(name)


def pixel_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(origin [3], directions [H * W, 3]) of the camera's pixel rays in world coordinates, row-major.
    A direction is scaled so that its camera-z component is 1: the ray parameter t is the camera-z depth."""
    j, i = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    d_cam = np.stack([(j.ravel() - camera.cx) / camera.fx, (i.ravel() - camera.cy) / camera.fy,
                      np.ones(j.size)], axis=1)
    return camera.position, d_cam @ camera.T_WC[:3, :3].T


def _safe(d: np.ndarray) -> np.ndarray:
    return np.where(np.abs(d) < _TINY, np.where(d < 0, -_TINY, _TINY), d)


def ray_span(solid: Obstacle, origin: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_in [N], t_out [N], face [N]): where each ray ``origin + t d`` enters ``solid`` (t > 0), where it
    leaves it, and through which face it enters (a `FACE_NAMES` code); inf, inf and `NO_FACE` where it
    misses, or starts inside."""
    o = (np.asarray(origin, dtype=float) - solid.center) @ solid.axes
    d = np.asarray(directions, dtype=float) @ solid.axes
    n = len(d)
    if solid.shape == "box":
        # slabs axis by axis (columns, not reductions over a length-3 axis: several times faster)
        t_in = np.full(n, -np.inf)
        t_out = np.full(n, np.inf)
        face = np.zeros(n, dtype=int)
        for k in range(3):
            dk = _safe(d[:, k])
            t1 = (-solid.half[k] - o[k]) / dk
            t2 = (solid.half[k] - o[k]) / dk
            near, far = np.minimum(t1, t2), np.maximum(t1, t2)
            later = near > t_in
            t_in = np.where(later, near, t_in)
            # entering along +axis crosses the -axis face, and the other way round
            face = np.where(later, 2 * k + (dk > 0), face)
            t_out = np.minimum(t_out, far)
    elif solid.shape == "cylinder":
        r, hz = solid.half[0], solid.half[2]
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2.0 * (o[0] * d[:, 0] + o[1] * d[:, 1])
        c = o[0] ** 2 + o[1] ** 2 - r * r
        disc = b * b - 4.0 * a * c
        root = np.sqrt(np.maximum(disc, 0.0))
        a_safe = np.maximum(a, _TINY)
        side_in = np.where(a > _TINY, (-b - root) / (2.0 * a_safe), -np.inf)
        side_out = np.where(a > _TINY, (-b + root) / (2.0 * a_safe), np.inf)
        # a vertical ray is inside the side slab for ever (c <= 0) or never
        side_in = np.where((a <= _TINY) & (c > 0), np.inf, side_in)
        side_out = np.where((a <= _TINY) & (c > 0), -np.inf, side_out)
        side_in = np.where(disc < 0, np.inf, side_in)
        side_out = np.where(disc < 0, -np.inf, side_out)
        inv = 1.0 / _safe(d[:, 2])
        z1, z2 = (-hz - o[2]) * inv, (hz - o[2]) * inv
        cap_in, cap_out = np.minimum(z1, z2), np.maximum(z1, z2)
        t_in = np.maximum(side_in, cap_in)
        t_out = np.minimum(side_out, cap_out)
        through_cap = cap_in >= side_in
        face = np.where(through_cap, np.where(d[:, 2] > 0, face_code("-z"), face_code("+z")), face_code("side"))
    else:
        raise ValueError(f"unknown solid shape {solid.shape!r}")
    hit = (t_in <= t_out) & (t_in > 0.0) & np.isfinite(t_in)
    return np.where(hit, t_in, np.inf), np.where(hit, t_out, np.inf), np.where(hit, face, NO_FACE)


@dataclass(frozen=True)
class FirstHits:
    """The first declared surface along each ray: ``depth`` [N] (camera z, m; inf: none), ``exit`` [N]
    (where the ray leaves that solid), ``solid`` [N] (index into the solids cast, -1: none), ``face`` [N]
    (`FACE_NAMES` code, -1: none)."""

    depth: np.ndarray
    exit: np.ndarray
    solid: np.ndarray
    face: np.ndarray


def first_hits(solids: list[Obstacle], origin: np.ndarray, directions: np.ndarray) -> FirstHits:
    """The nearest entry among ``solids`` along each ray (see `ray_span`)."""
    n = len(directions)
    depth = np.full(n, np.inf)
    exit_ = np.full(n, np.inf)
    index = np.full(n, -1)
    face = np.full(n, NO_FACE)
    for k, solid in enumerate(solids):
        t_in, t_out, f = ray_span(solid, origin, directions)
        nearer = t_in < depth
        depth = np.where(nearer, t_in, depth)
        exit_ = np.where(nearer, t_out, exit_)
        index = np.where(nearer, k, index)
        face = np.where(nearer, f, face)
    return FirstHits(depth, exit_, index, face)
