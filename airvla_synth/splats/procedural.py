"""Procedural room splats: a deterministic, textured Gaussian splat built from a `SceneSpec`.

`build_room_splat(spec)` covers the floor, four walls, ceiling, table, gate (frame and
posts), a penguin-like object and an open blue bin with flat, disc-like Gaussians (two
scales in the surface, a tiny one along its normal, high opacity) laid on jittered grids
dense enough to leave no holes. Surfaces are textured for SIFT (COLMAP runs on renders of
this room): multi-scale value noise, random tiles and stains on the floor, posters with
stripes / rings / text-like marks on the walls, wood grain on the table, tape bands on the
gate. The Gaussian budget ``spec.splat.gaussians`` is spent by area, weighted up near the
course (start -> gate -> after-gate point -> object) so Gaussians are smaller there.
Everything is drawn from ``numpy.random.default_rng([spec.splat.texture_seed, part])``, so
a spec always gives the same arrays. World frame, metres; colours linear RGB in [0, 1].

The primitives (`rect_gaussians`, `box_gaussians`, `ellipsoid_gaussians`, `disc_gaussians`)
take a spacing in metres and a colour function; `drone_asset` builds the drone with them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.scene.spec import GATE_BARS, SceneSpec
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.order import in_spatial_order

ColorFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""colour(uv [M, 2] surface coordinates in metres, points [M, 3] world) -> rgb [M, 3]."""

SURFACE_OPACITY = 0.99
IN_PLANE_SCALE = 0.75
"""In-surface standard deviation as a fraction of the grid spacing (neighbours overlap: no holes)."""
NORMAL_SCALE = 0.06
"""Along-normal standard deviation as a fraction of the in-surface one (flat discs)."""
JITTER = 0.15
"""Grid jitter, fraction of the spacing (breaks up the regular grid)."""
ROOM_PARTS = ("floor", "ceiling", "walls", "table", "gate", "object", "bin")
"""Part names of `build_room_parts`, in build order (each has its own random stream)."""
SURFACE_WEIGHT = {"floor": 1.3, "ceiling": 0.35, "walls": 1.0, "table": 4.0, "gate": 8.0, "object": 15.0, "bin": 5.0}
"""Gaussians per m^2 relative to a far wall."""
COURSE_BOOST = 3.0
"""Extra weight at the course, falling off as exp(-(d / COURSE_FALLOFF_M)^2)."""
COURSE_FALLOFF_M = 1.2
ROOM_SPECKLE = 0.5
"""Per-Gaussian brightness grain of the room surfaces, U(1 -/+ this). Together with feature sizes
tied to the grid spacing, COLMAP registers every walk-through frame: with the `ROOM_IN_PLANE_SCALE` discs,
0.5 gives ci_tiny (128 x 96 px, texture seed 2) 48/48 and gate_left 80/80 with rotations 0.22 deg mean /
0.49 max (0.35: 0.24 / 0.51; splats/README.md has the measurements without the grain)."""
TILE_M = 0.75
"""Room surfaces are split into tiles of at most this size, each with its own density."""
ROOM_IN_PLANE_SCALE = 0.6
"""`IN_PLANE_SCALE` of the room's Gaussians (all parts). The renderer composites each pixel in the order
of the Gaussians' centre depths, so where two coplanar opaque discs overlap the one nearer the camera
wins and the texture (here with per-Gaussian grain) slides along the surface as the viewpoint moves:
COLMAP's rotations on walk-throughs of this room came out biased (0.75 with jitter 0.15: ci_tiny
0.86 deg mean / 2.1 max, gate_left 0.44 / 0.87; 0.6 without jitter: ci_tiny 0.43 / 1.16, gate_left
0.22 / 0.49). Smaller discs on an unjittered grid overlap less and still cover the surfaces (min alpha
0.95 at 128 px from inside ci_tiny's room; 0.55 drops it to 0.92). A second, smooth layer of larger
discs behind small grained ones (to fill their gaps) did worse: the centre-depth sort puts the back
discs in front of the grain at grazing views, painting it over (ci_tiny registration fell to 20-45/48)."""
ROOM_JITTER = 0.0
"""`JITTER` of the room's grids: none (jitter opens holes between the smaller discs)."""
_ROOM_GRID = {"in_plane_scale": ROOM_IN_PLANE_SCALE, "jitter": ROOM_JITTER}


# ----------------------------------------------------------------------------- primitives
def frame_quat(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Quaternion [..., 4] of the rotation whose columns are (u, v, u x v): local x -> u, y -> v, z -> normal."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    n = np.cross(u, v)
    return geo.rotmat_to_quat(np.stack([u, v, n], axis=-1))


def rect_gaussians(origin, u, v, size: Sequence[float], spacing: float, color: ColorFn,
                   rng: np.random.Generator, uv_offset=(0.0, 0.0), opacity: float = SURFACE_OPACITY,
                   speckle: float = 0.0, in_plane_scale: float = IN_PLANE_SCALE, jitter: float = JITTER) -> Gaussians:
    """Flat Gaussians covering the rectangle origin + a u + b v, a in [0, size[0]], b in [0, size[1]].

    ``u``, ``v``: orthonormal in-surface axes (the normal is u x v); ``spacing``: grid step, m.
    ``color`` is called with uv = (a, b) + ``uv_offset`` (so tiles of one surface share a texture);
    ``speckle``: each Gaussian's brightness is scaled by U(1 - speckle, 1 + speckle) (grain at the
    finest scale the splat has, which SIFT finds at low resolution); ``in_plane_scale``, ``jitter``: as
    `IN_PLANE_SCALE`, `JITTER`.
    """
    origin, u, v = (np.asarray(a, dtype=float) for a in (origin, u, v))
    su, sv = float(size[0]), float(size[1])
    nu = max(1, int(round(su / spacing)))
    nv = max(1, int(round(sv / spacing)))
    du, dv = su / nu, sv / nv
    a, b = np.meshgrid((np.arange(nu) + 0.5) * du, (np.arange(nv) + 0.5) * dv, indexing="ij")
    a = a.ravel() + rng.uniform(-jitter, jitter, a.size) * du
    b = b.ravel() + rng.uniform(-jitter, jitter, b.size) * dv
    points = origin + a[:, None] * u + b[:, None] * v
    uv = np.stack([a + uv_offset[0], b + uv_offset[1]], axis=1)
    m = len(points)
    s_in = in_plane_scale * np.array([du, dv])
    scales = np.tile([s_in[0], s_in[1], NORMAL_SCALE * min(s_in)], (m, 1))
    quats = np.tile(frame_quat(u, v), (m, 1))
    rgb = color(uv, points)
    if speckle:
        rgb = rgb * rng.uniform(1.0 - speckle, 1.0 + speckle, (m, 1))
    return Gaussians.from_colors(points, quats, scales, np.full(m, opacity), np.clip(rgb, 0.0, 1.0))


BOX_FACES = ("+x", "-x", "+y", "-y", "+z", "-z")


def box_gaussians(center, R, size: Sequence[float], spacing: float, color: ColorFn, rng: np.random.Generator,
                  faces: Sequence[str] = BOX_FACES, opacity: float = SURFACE_OPACITY,
                  in_plane_scale: float = IN_PLANE_SCALE, jitter: float = JITTER) -> Gaussians:
    """The faces of a box: ``center`` (world), rotation ``R`` (box axes -> world), full ``size`` along them.

    ``faces`` picks faces by outward box-frame normal ("+x" ... "-z"). The colour function gets
    per-face uv in metres (offset per face so faces do not share a pattern). ``in_plane_scale``,
    ``jitter``: as in `rect_gaussians`.
    """
    center = np.asarray(center, dtype=float)
    R = np.asarray(R, dtype=float)
    half = 0.5 * np.asarray(size, dtype=float)
    parts = []
    for k, face in enumerate(faces):
        axis = "xyz".index(face[1])
        n = (1.0 if face[0] == "+" else -1.0) * R[:, axis]
        # v is the box's z axis on side faces (so "up" is +v there), y on the top and bottom
        j = 2 if axis != 2 else 1
        i = 3 - axis - j
        u, v = R[:, i], R[:, j]
        if np.dot(np.cross(u, v), n) < 0:
            u = -u  # keep u x v pointing outwards
        origin = center + half[axis] * n - half[i] * u - half[j] * v
        parts.append(rect_gaussians(origin, u, v, (2 * half[i], 2 * half[j]), spacing, color, rng,
                                    uv_offset=(7.3 * k, 3.1 * k), opacity=opacity,
                                    in_plane_scale=in_plane_scale, jitter=jitter))
    return Gaussians.concatenate(parts)


def _tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ref = np.where(np.abs(normals[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    t1 = np.cross(ref, normals)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(normals, t1)


def ellipsoid_area(semi_axes: Sequence[float]) -> float:
    """Surface area of an ellipsoid (Knud Thomsen's approximation, < 1.1 % error), m^2."""
    a, b, c = (float(s) for s in semi_axes)
    p = 1.6075
    return 4.0 * np.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3.0) ** (1.0 / p)


def ellipsoid_gaussians(center, R, semi_axes: Sequence[float], spacing: float, color: ColorFn,
                        opacity: float = SURFACE_OPACITY, in_plane_scale: float = IN_PLANE_SCALE) -> Gaussians:
    """Flat Gaussians covering an ellipsoid surface (Fibonacci lattice, so deterministic without a generator).

    ``R``: ellipsoid axes -> world; ``semi_axes`` in metres. ``color`` gets uv = (azimuth,
    elevation) in radians and world points; ``in_plane_scale``: as `IN_PLANE_SCALE`.
    """
    center = np.asarray(center, dtype=float)
    R = np.asarray(R, dtype=float)
    abc = np.asarray(semi_axes, dtype=float)
    m = max(8, int(round(ellipsoid_area(abc) / spacing**2)))
    k = np.arange(m) + 0.5
    z = 1.0 - 2.0 * k / m
    phi = np.pi * (1.0 + 5.0**0.5) * k
    r = np.sqrt(1.0 - z * z)
    unit = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    local = unit * abc
    normals_local = local / abc**2
    normals = normals_local @ R.T
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = center + local @ R.T
    t1, t2 = _tangent_frames(normals)
    rot = np.stack([t1, t2, normals], axis=-1)
    s = in_plane_scale * spacing
    scales = np.tile([s, s, NORMAL_SCALE * s], (m, 1))
    uv = np.stack([np.mod(phi, 2 * np.pi), np.arcsin(np.clip(z, -1, 1))], axis=1)
    return Gaussians.from_colors(points, geo.rotmat_to_quat(rot), scales, np.full(m, opacity),
                                 np.clip(color(uv, points), 0.0, 1.0))


def disc_gaussians(center, normal, radius: float, spacing: float, color: ColorFn, inner_radius: float = 0.0,
                   opacity: float = SURFACE_OPACITY) -> Gaussians:
    """Flat Gaussians covering a disc (or annulus) of ``radius`` around ``center`` with ``normal``.

    ``color`` gets uv = (radius, angle) and world points.
    """
    center = np.asarray(center, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    t1, t2 = (a[0] for a in _tangent_frames(n[None]))
    rings = max(1, int(round((radius - inner_radius) / spacing)))
    pts, uvs = [], []
    for i in range(rings):
        rr = inner_radius + (i + 0.5) * (radius - inner_radius) / rings
        count = max(1 if rr < spacing else 6, int(round(2 * np.pi * rr / spacing)))
        ang = (np.arange(count) + 0.5 * (i % 2)) * 2 * np.pi / count
        pts.append(center + rr * (np.cos(ang)[:, None] * t1 + np.sin(ang)[:, None] * t2))
        uvs.append(np.stack([np.full(count, rr), ang], axis=1))
    points = np.concatenate(pts)
    uv = np.concatenate(uvs)
    m = len(points)
    s = IN_PLANE_SCALE * spacing
    scales = np.tile([s, s, NORMAL_SCALE * s], (m, 1))
    quats = np.tile(frame_quat(t1, t2), (m, 1))
    return Gaussians.from_colors(points, quats, scales, np.full(m, opacity), np.clip(color(uv, points), 0.0, 1.0))


# ----------------------------------------------------------------------------- textures
def noise_field(rng: np.random.Generator, extent: Sequence[float], cell: float) -> Callable[[np.ndarray], np.ndarray]:
    """Smooth value noise in [0, 1] over uv in [0, extent] (m) with lattice ``cell`` (m)."""
    nx = int(np.ceil(extent[0] / cell)) + 3
    ny = int(np.ceil(extent[1] / cell)) + 3
    lattice = rng.random((nx, ny))

    def field(uv: np.ndarray) -> np.ndarray:
        g = np.clip(uv / cell, 0.0, [nx - 2.001, ny - 2.001])
        i = np.floor(g).astype(int)
        f = g - i
        f = f * f * (3.0 - 2.0 * f)
        i0, j0 = i[:, 0], i[:, 1]
        top = lattice[i0, j0] * (1 - f[:, 0]) + lattice[i0 + 1, j0] * f[:, 0]
        bottom = lattice[i0, j0 + 1] * (1 - f[:, 0]) + lattice[i0 + 1, j0 + 1] * f[:, 0]
        return top * (1 - f[:, 1]) + bottom * f[:, 1]

    return field


def fbm_field(rng: np.random.Generator, extent: Sequence[float],
              cells: Sequence[float] = (0.8, 0.3, 0.12, 0.05)) -> Callable[[np.ndarray], np.ndarray]:
    """Multi-scale value noise (octaves of `noise_field`, halving amplitude), in [0, 1]."""
    fields = [noise_field(rng, extent, c) for c in cells]
    weights = 0.5 ** np.arange(len(cells))
    weights /= weights.sum()
    return lambda uv: sum(w * f(uv) for w, f in zip(weights, fields, strict=True))


def _random_color(rng: np.random.Generator, saturated: bool = True) -> np.ndarray:
    if saturated:
        c = rng.random(3)
        c[rng.integers(3)] = rng.uniform(0.75, 1.0)
        c[rng.integers(3)] = rng.uniform(0.0, 0.2)
        return c
    return np.full(3, rng.uniform(0.1, 0.9))


def _draw_pattern(rng: np.random.Generator, local: np.ndarray, size: np.ndarray, detail: float = 0.0) -> np.ndarray:
    """Poster artwork at local coordinates in [0, size] -> rgb; one of several random designs.

    ``detail``: the surface's grid spacing (m); no feature is made finer than about 2-4 of it."""
    fine = detail
    kind = rng.integers(4)
    bg, fg = _random_color(rng), _random_color(rng, saturated=rng.random() < 0.5)
    if rng.random() < 0.5:  # light paper
        bg = 0.75 + 0.25 * rng.random(3)
    out = np.tile(bg, (len(local), 1))
    if kind == 0:  # stripes at a random angle and period
        ang = rng.uniform(0, np.pi)
        period = rng.uniform(max(0.08, 4 * fine), max(0.25, 8 * fine))
        t = local @ np.array([np.cos(ang), np.sin(ang)])
        out[np.mod(t, period) < 0.45 * period] = fg
    elif kind == 1:  # a few rings / discs
        for _ in range(rng.integers(2, 6)):
            c = rng.random(2) * size
            r = rng.uniform(0.05, 0.3) * min(size) + max(0.04, 2 * fine)
            d = np.linalg.norm(local - c, axis=1)
            out[(d < r) & (d > r * rng.uniform(0.0, 0.7))] = _random_color(rng)
    elif kind == 2:  # text-like lines of dark marks
        line_h = rng.uniform(max(0.05, 2 * fine), max(0.09, 3 * fine))
        ink = np.array([0.05, 0.05, 0.08]) if bg.mean() > 0.4 else np.array([0.95, 0.95, 0.9])
        rows = np.floor(local[:, 1] / (1.6 * line_h)).astype(int)
        in_row = np.mod(local[:, 1], 1.6 * line_h) < line_h
        word = noise_field(rng, size + 1.0, max(0.06, 2 * fine))(local + 0.5)
        out[in_row & (word > 0.5) & (rows % 5 != 4)] = ink
    else:  # random blocks (a non-repeating two-colour mosaic)
        cell = rng.uniform(max(0.06, 2 * fine), max(0.14, 4 * fine))
        ij = np.floor(local / cell).astype(int)
        h = (ij[:, 0] * 73856093) ^ (ij[:, 1] * 19349663) ^ int(rng.integers(1 << 30))
        out[(h % 7) < 3] = fg
    return out


def _posters(rng: np.random.Generator, extent: Sequence[float], count: int, min_size: float = 0.25,
             max_size: float = 1.0, v_range: tuple[float, float] | None = None, detail: float = 0.0) -> list[tuple]:
    """Random poster rectangles (lower corner, size, design seed, detail) over a surface of ``extent``."""
    out = []
    ext = np.asarray(extent, dtype=float)
    for _ in range(count):
        size = rng.uniform(min_size, max_size, 2)
        size = np.minimum(size, 0.9 * ext)
        lo_v, hi_v = (0.0, ext[1]) if v_range is None else v_range
        corner = np.array([rng.uniform(0, ext[0] - size[0]),
                           rng.uniform(lo_v, max(lo_v, min(hi_v, ext[1]) - size[1]))])
        out.append((corner, size, int(rng.integers(1 << 31)), detail))
    return out


def _apply_posters(rgb: np.ndarray, uv: np.ndarray, posters: list[tuple], frame: bool = True) -> np.ndarray:
    for corner, size, seed, detail in posters:
        local = uv - corner
        inside = np.all((local >= 0) & (local <= size), axis=1)
        if not inside.any():
            continue
        prng = np.random.default_rng(seed)
        rgb[inside] = _draw_pattern(prng, local[inside], size, detail)
        if frame:
            width = max(0.03, 0.8 * detail)
            border = inside & (np.min(np.concatenate([local, size - local], axis=1), axis=1) < width)
            rgb[border] = 0.08
    return rgb


def floor_texture(rng: np.random.Generator, extent: Sequence[float], detail: float = 0.0) -> ColorFn:
    """Tiles of random tone with dark grout, stains and noise; uv in metres; ``detail``: grid spacing, m."""
    tile = rng.uniform(0.4, 0.55)
    base = np.array([0.62, 0.58, 0.52])
    tones = rng.uniform(0.55, 1.25, (int(extent[0] / tile) + 3, int(extent[1] / tile) + 3))
    tints = rng.uniform(-0.06, 0.06, tones.shape + (3,))
    fbm = fbm_field(rng, extent)
    stains = _marks(rng, extent, 1.2, (max(0.04, 1.2 * detail), max(0.18, 4 * detail)), saturated=0.6)
    marks = _posters(rng, extent, max(2, int(0.25 * extent[0] * extent[1])), 0.25, 0.7, detail=detail)
    grout_w = max(0.02, 0.5 * detail)

    def color(uv: np.ndarray, _points: np.ndarray) -> np.ndarray:
        ij = np.floor(uv / tile).astype(int) + 1
        ij = np.clip(ij, 0, np.array(tones.shape) - 1)
        rgb = base * tones[ij[:, 0], ij[:, 1], None] + tints[ij[:, 0], ij[:, 1]]
        rgb = rgb * (0.7 + 0.6 * fbm(uv))[:, None]
        f = np.mod(uv, tile)
        grout = np.min(np.minimum(f, tile - f), axis=1) < grout_w
        rgb[grout] = 0.15
        rgb = _apply_marks(rgb, uv, stains)
        return _apply_posters(rgb, uv, marks, frame=False)

    return color


def _marks(rng: np.random.Generator, extent: Sequence[float], per_m2: float, radius: tuple[float, float],
           saturated: float = 0.5) -> list[tuple]:
    """Random round marks (centre, radius, colour) over uv in [0, extent]: stains, stickers, spots."""
    count = max(1, int(per_m2 * extent[0] * extent[1]))
    return [(rng.random(2) * extent, rng.uniform(*radius), _random_color(rng, saturated=rng.random() < saturated))
            for _ in range(count)]


def _apply_marks(rgb: np.ndarray, uv: np.ndarray, marks: list[tuple]) -> np.ndarray:
    for c, r, col in marks:
        rgb[np.sum((uv - c) ** 2, axis=1) < r * r] = col
    return rgb


def wall_texture(rng: np.random.Generator, extent: Sequence[float], base: np.ndarray, detail: float = 0.0) -> ColorFn:
    """Painted plaster (noise) with posters, spots, text-like marks and a dark skirting board;
    ``detail``: grid spacing, m."""
    fbm = fbm_field(rng, extent, (1.0, 0.35, 0.12))
    posters = _posters(rng, extent, max(3, int(0.8 * extent[0] * extent[1])), 0.25, 0.9,
                       v_range=(0.3, extent[1] - 0.2), detail=detail)
    spots = _marks(rng, extent, 3.0, (max(0.03, 1.2 * detail), max(0.1, 3 * detail)))

    def color(uv: np.ndarray, _points: np.ndarray) -> np.ndarray:
        rgb = base * (0.55 + 0.9 * fbm(uv))[:, None]
        rgb = _apply_marks(rgb, uv, spots)
        rgb[uv[:, 1] < 0.1] = 0.12
        return _apply_posters(rgb, uv, posters)

    return color


def ceiling_texture(rng: np.random.Generator, extent: Sequence[float], detail: float = 0.0) -> ColorFn:
    """Ceiling panels with random lamps and vents; ``detail``: grid spacing, m."""
    fbm = fbm_field(rng, extent, (1.2, 0.4, 0.15))
    panel = rng.uniform(0.55, 0.7)
    lamps = _posters(rng, extent, max(2, int(0.15 * extent[0] * extent[1])), 0.25, 0.6, detail=detail)
    spots = _marks(rng, extent, 1.0, (max(0.04, 1.2 * detail), max(0.12, 3 * detail)), saturated=0.3)
    line_w = max(0.025, 0.5 * detail)

    def color(uv: np.ndarray, _points: np.ndarray) -> np.ndarray:
        rgb = np.array([0.8, 0.8, 0.76]) * (0.7 + 0.5 * fbm(uv))[:, None]
        f = np.mod(uv, panel)
        rgb[np.min(np.minimum(f, panel - f), axis=1) < line_w] = 0.3
        rgb = _apply_marks(rgb, uv, spots)
        return _apply_posters(rgb, uv, lamps)

    return color


def wood_texture(rng: np.random.Generator, base: Sequence[float], extent: Sequence[float] = (4.0, 4.0)) -> ColorFn:
    """Wood grain: warped bands along u, knots, and a few random stickers."""
    warp = fbm_field(rng, extent, (0.5, 0.15))
    period = rng.uniform(0.04, 0.07)
    knots = [(rng.random(2) * extent, rng.uniform(0.02, 0.05)) for _ in range(int(4 * extent[0] * extent[1]))]
    stickers = _posters(rng, extent, 3, 0.08, 0.2)
    base = np.asarray(base, dtype=float)

    def color(uv: np.ndarray, _points: np.ndarray) -> np.ndarray:
        uv = np.mod(uv, extent)
        w = warp(uv)
        t = uv[:, 1] + 0.25 * w
        grain = 0.5 + 0.5 * np.sin(2 * np.pi * t / period + 6.0 * w)
        rgb = base * (0.6 + 0.55 * grain)[:, None]
        for c, r in knots:
            rgb[np.linalg.norm((uv - c) * [0.5, 1.0], axis=1) < r] = base * 0.35
        return _apply_posters(rgb, uv, stickers, frame=False)

    return color


def banded_texture(rng: np.random.Generator, base: Sequence[float], axis: Sequence[float],
                   band: Sequence[float] = (0.05, 0.05, 0.05), widths: tuple[float, float] = (0.03, 0.09),
                   gaps: tuple[float, float] = (0.08, 0.3), noise_cell: float = 0.05) -> ColorFn:
    """Solid ``base`` with bands of colour ``band`` along world direction ``axis``: random band
    ``widths`` and ``gaps`` (m, uniform ranges), plus light value noise of lattice ``noise_cell``."""
    base = np.asarray(base, dtype=float)
    band = np.asarray(band, dtype=float)
    axis = np.asarray(axis, dtype=float)
    edges = np.cumsum(rng.uniform([widths[0], gaps[0]], [widths[1], gaps[1]], (200, 2)).ravel())
    wrap = min(40.0, 300.0 * noise_cell)
    noise = noise_field(rng, (wrap, wrap), noise_cell)

    def color(uv: np.ndarray, points: np.ndarray) -> np.ndarray:
        t = np.mod(points @ axis + 20.0, edges[-1])
        on = np.searchsorted(edges, t) % 2 == 0
        return np.where(on[:, None], band, base) * (0.85 + 0.3 * noise(np.mod(uv, wrap)))[:, None]

    return color


def solid_texture(rgb: Sequence[float], rng: np.random.Generator | None = None, amount: float = 0.15,
                  cell: float = 0.03) -> ColorFn:
    """A flat colour with ``amount`` of value-noise brightness variation (none without ``rng``)."""
    rgb = np.asarray(rgb, dtype=float)
    wrap = min(40.0, 300.0 * cell)
    noise = noise_field(rng, (wrap, wrap), cell) if rng is not None else None

    def color(uv: np.ndarray, _points: np.ndarray) -> np.ndarray:
        if noise is None:
            return np.tile(rgb, (len(uv), 1))
        return rgb * (1.0 - amount + 2 * amount * noise(np.mod(uv, wrap)))[:, None]

    return color


# ----------------------------------------------------------------------------- the room
def course_points(spec: SceneSpec) -> np.ndarray:
    """The nominal course as a polyline [K, 3]: start, before the gate, gate, after-gate, above the object."""
    g = np.asarray(spec.gate.center)
    return np.array([spec.course.start_position, g - 0.6 * spec.gate.normal, g, spec.course.after_gate,
                     spec.object.top + np.array([0.0, 0.0, 1.2])], dtype=float)


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Euclidean distance [M] from points [M, 3] to a polyline [K, 3]."""
    points = np.atleast_2d(points)
    best = np.full(len(points), np.inf)
    for a, b in zip(polyline[:-1], polyline[1:], strict=True):
        ab = b - a
        t = np.clip((points - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


def _course_weight(spec: SceneSpec, points: np.ndarray) -> np.ndarray:
    d = distance_to_polyline(points, course_points(spec))
    return 1.0 + COURSE_BOOST * np.exp(-((d / COURSE_FALLOFF_M) ** 2))


class _Rect:
    """A room surface: origin + a u + b v, (a, b) in [0, size]."""

    def __init__(self, origin, u, v, size):
        self.origin = np.asarray(origin, dtype=float)
        self.u = np.asarray(u, dtype=float)
        self.v = np.asarray(v, dtype=float)
        self.size = np.asarray(size, dtype=float)

    def tiles(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(uv corner, uv size) of tiles of at most TILE_M."""
        n = np.maximum(1, np.ceil(self.size / TILE_M)).astype(int)
        step = self.size / n
        return [(np.array([i, j]) * step, step) for i in range(n[0]) for j in range(n[1])]

    def point(self, uv: np.ndarray) -> np.ndarray:
        return self.origin + uv[0] * self.u + uv[1] * self.v


def _room_rects(spec: SceneSpec) -> dict[str, list[_Rect]]:
    lo, hi = np.asarray(spec.room.min, dtype=float), np.asarray(spec.room.max, dtype=float)
    ext = hi - lo
    x, y, z = np.eye(3)
    return {
        "floor": [_Rect(lo, x, y, ext[[0, 1]])],
        "ceiling": [_Rect([lo[0], hi[1], hi[2]], x, -y, ext[[0, 1]])],
        "walls": [
            _Rect([lo[0], hi[1], lo[2]], -y, z, ext[[1, 2]]),  # x = min, normal +x
            _Rect([hi[0], lo[1], lo[2]], y, z, ext[[1, 2]]),  # x = max, normal -x
            _Rect([lo[0], lo[1], lo[2]], x, z, ext[[0, 2]]),  # y = min, normal +y
            _Rect([hi[0], hi[1], lo[2]], -x, z, ext[[0, 2]]),  # y = max, normal -y
        ],
    }


def _penguin_facing(spec: SceneSpec) -> np.ndarray:
    d = np.asarray(spec.course.start_position, dtype=float) - np.asarray(spec.object.base, dtype=float)
    d[2] = 0.0
    n = np.linalg.norm(d)
    return d / n if n > 1e-6 else np.array([-1.0, 0.0, 0.0])


def _penguin(spec: SceneSpec, spacing: float, rng: np.random.Generator) -> Gaussians:
    """Black body ellipsoid with a white belly, black head with eyes, orange beak and feet, black flippers."""
    o = spec.object
    base = np.asarray(o.base, dtype=float)
    h, r = o.height, o.radius
    f = _penguin_facing(spec)
    up = np.array([0.0, 0.0, 1.0])
    side = np.cross(up, f)
    R = np.stack([f, side, up], axis=1)
    black, white, orange = np.array([0.04, 0.04, 0.05]), np.array([0.93, 0.93, 0.9]), np.array([1.0, 0.5, 0.05])
    fur = noise_field(rng, (8.0, 8.0), 0.3)

    body_c = base + np.array([0.0, 0.0, 0.38 * h])
    body_ax = (0.95 * r, r, 0.38 * h)
    head_r = min(0.75 * r, 0.2 * h)
    head_c = base + np.array([0.0, 0.0, 0.76 * h + 0.3 * head_r])

    def body_color(_uv, p):
        d = (p - body_c) / body_ax
        n = d / np.linalg.norm(d, axis=1, keepdims=True)
        rgb = np.where(((n @ f) > 0.25)[:, None], white, black)
        return rgb * (0.85 + 0.3 * fur(np.mod(_uv * 3.0, 7.0)))[:, None]

    def head_color(_uv, p):
        n = (p - head_c) / head_r
        rgb = np.tile(black, (len(p), 1))
        for s in (1.0, -1.0):
            eye = f * 0.8 + side * 0.45 * s + up * 0.35
            eye /= np.linalg.norm(eye)
            c = n @ eye
            rgb[c > np.cos(np.deg2rad(22))] = white
            rgb[c > np.cos(np.deg2rad(9))] = black
        return rgb

    parts = [
        ellipsoid_gaussians(body_c, R, body_ax, spacing, body_color, in_plane_scale=ROOM_IN_PLANE_SCALE),
        ellipsoid_gaussians(head_c, R, (head_r,) * 3, spacing, head_color, in_plane_scale=ROOM_IN_PLANE_SCALE),
        ellipsoid_gaussians(head_c + f * 0.95 * head_r - up * 0.15 * head_r, R,
                            (0.55 * head_r, 0.25 * head_r, 0.18 * head_r), 0.6 * spacing, solid_texture(orange),
                            in_plane_scale=ROOM_IN_PLANE_SCALE),
    ]
    for s in (1.0, -1.0):
        foot_h = 0.1 * r
        parts.append(ellipsoid_gaussians(base + f * 0.55 * r + side * s * 0.4 * r + up * foot_h, R,
                                         (0.4 * r, 0.2 * r, foot_h), 0.6 * spacing, solid_texture(orange),
                                         in_plane_scale=ROOM_IN_PLANE_SCALE))
        tilt = geo.quat_to_rotmat(geo.quat_from_axis_angle(f, s * 0.25)) @ R
        parts.append(ellipsoid_gaussians(body_c + side * s * 0.95 * r + up * 0.05 * h, tilt,
                                         (0.3 * r, 0.12 * r, 0.28 * h), spacing, solid_texture(black * 1.5, rng),
                                         in_plane_scale=ROOM_IN_PLANE_SCALE))
    return Gaussians.concatenate(parts)


def _penguin_area(spec: SceneSpec) -> float:
    o = spec.object
    return ellipsoid_area((0.95 * o.radius, o.radius, 0.38 * o.height)) + ellipsoid_area((min(0.75 * o.radius,
                                                                                              0.2 * o.height),) * 3)


def _box_area(size: np.ndarray, faces: Sequence[str]) -> float:
    return float(sum(np.prod(np.delete(size, "xyz".index(f[1]))) for f in faces))


BIN_FACES = ("+x", "-x", "+y", "-y")
TABLE_FACES = ("+x", "-x", "+y", "-y", "+z")


def _bin(spec: SceneSpec, spacing: float, rng: np.random.Generator) -> Gaussians:
    """An open box: four side walls and the bottom, blue with a white label and a light rim band."""
    b = spec.bin
    size = np.asarray(b.size, dtype=float)
    center = np.asarray(b.center, dtype=float)
    color = np.asarray(b.color, dtype=float)
    noise = noise_field(rng, (12.0, 12.0), 0.04)
    face = (size[1], size[2])  # the +x face: u along y, v up
    label = _posters(rng, face, 1, 0.6 * min(face), 0.8 * min(face), v_range=(0.03, face[1] - 0.04))

    def side_color(uv, _p):
        rgb = color * (0.8 + 0.4 * noise(np.mod(uv, 12.0)))[:, None]
        rgb[uv[:, 1] > size[2] - 0.025] = np.clip(color + 0.35, 0, 1)
        return rgb

    def front_color(uv, p):
        rgb = side_color(uv, p)
        return _apply_posters(rgb, uv, label)

    walls = [box_gaussians(center, np.eye(3), size, spacing, front_color if k == 0 else side_color, rng, faces=(f,),
                           **_ROOM_GRID)
             for k, f in enumerate(BIN_FACES)]
    bottom = rect_gaussians(center - 0.5 * size + np.array([0, 0, 0.01]), np.array([1.0, 0, 0]),
                            np.array([0, 1.0, 0]), size[:2], spacing, solid_texture(color * 0.55, rng), rng,
                            **_ROOM_GRID)
    return Gaussians.concatenate(walls + [bottom])


def _part_weight_area(spec: SceneSpec) -> dict[str, float]:
    """Weighted area (m^2) of the non-room parts (the room surfaces are weighted per tile)."""
    gate_area = sum(_box_area(s, BOX_FACES) for _, s in spec.gate.frame_boxes(spec.room.min[2]))
    table_area = _box_area(np.asarray(spec.table.size), TABLE_FACES)
    bin_size = np.asarray(spec.bin.size)
    bin_area = _box_area(bin_size, BIN_FACES) + bin_size[0] * bin_size[1]
    return {
        "table": SURFACE_WEIGHT["table"] * table_area,
        "gate": SURFACE_WEIGHT["gate"] * gate_area,
        "object": SURFACE_WEIGHT["object"] * _penguin_area(spec) * 1.35,  # beak, feet, flippers
        "bin": SURFACE_WEIGHT["bin"] * bin_area,
    }


def _gate_texture_in_layout(tex: ColorFn, gate, layout_gate) -> ColorFn:
    """``tex`` (a colour function of world points) evaluated where each point of ``gate`` lies on
    ``layout_gate`` (the same gate-frame coordinates): the tape bands stay attached to the frame."""
    if gate == layout_gate:
        return tex
    c, axes = np.asarray(gate.center, dtype=float), gate.axes
    c0, axes0 = np.asarray(layout_gate.center, dtype=float), layout_gate.axes
    return lambda uv, points: tex(uv, c0 + ((points - c) @ axes) @ axes0.T)


def build_room_parts(spec: SceneSpec, layout: SceneSpec | None = None) -> dict[str, Gaussians]:
    """The room's splat by part (`ROOM_PARTS`), deterministic from ``spec.splat.texture_seed``.

    The total count is about ``spec.splat.gaussians``. ``layout`` (default: ``spec``) is the spec whose
    course and parts set the Gaussian density of every surface, and on whose gate the gate's tape bands
    are laid (they are a pattern of world coordinates): the room with ``spec``'s gate pose and
    ``layout``'s density and tape is what moving the gate's Gaussians of ``layout``'s room by the rigid
    transform between the two poses gives (`airvla_synth.splats.edit`), bar the posts, which reach the
    floor from wherever the frame is.
    """
    layout = spec if layout is None else layout
    seed = spec.splat.texture_seed
    rects = _room_rects(spec)
    tile_w: dict[str, list[list[float]]] = {}
    weighted = 0.0
    for name, surfaces in rects.items():
        tile_w[name] = []
        for rect in surfaces:
            ws = []
            for corner, step in rect.tiles():
                w = SURFACE_WEIGHT[name] * float(_course_weight(layout, rect.point(corner + 0.5 * step)[None])[0])
                ws.append(w)
                weighted += w * step[0] * step[1]
            tile_w[name].append(ws)
    other = _part_weight_area(layout)
    weighted += sum(other.values())
    density = spec.splat.gaussians / weighted  # Gaussians per weighted m^2

    def spacing(weight: float) -> float:
        return 1.0 / np.sqrt(density * weight)

    out: dict[str, Gaussians] = {}
    wall_bases = [np.array([0.78, 0.74, 0.66]), np.array([0.62, 0.72, 0.78]),
                  np.array([0.80, 0.70, 0.62]), np.array([0.70, 0.78, 0.64])]
    for index, name in enumerate(ROOM_PARTS):
        rng = np.random.default_rng([seed, index])
        if name in rects:
            pieces = []
            for k, rect in enumerate(rects[name]):
                detail = float(np.median([spacing(w) for w in tile_w[name][k]]))  # features >= 2-4 spacings
                if name == "floor":
                    tex = floor_texture(rng, rect.size, detail)
                elif name == "ceiling":
                    tex = ceiling_texture(rng, rect.size, detail)
                else:
                    tex = wall_texture(rng, rect.size, wall_bases[k % 4], detail)
                for (corner, step), w in zip(rect.tiles(), tile_w[name][k], strict=True):
                    pieces.append(rect_gaussians(rect.point(corner), rect.u, rect.v, step, spacing(w), tex, rng,
                                                 uv_offset=corner, speckle=ROOM_SPECKLE, **_ROOM_GRID))
            out[name] = Gaussians.concatenate(pieces)
        elif name == "table":
            t = spec.table
            out[name] = box_gaussians(t.center, np.eye(3), t.size, spacing(SURFACE_WEIGHT["table"]),
                                      wood_texture(rng, t.color), rng, faces=TABLE_FACES, **_ROOM_GRID)
        elif name == "gate":
            R = spec.gate.axes
            sp = spacing(SURFACE_WEIGHT["gate"])
            bars = []
            for k, (c, s) in enumerate(spec.gate.frame_boxes(spec.room.min[2])):
                # a post's length follows the gate's height, so each post draws from a stream of its own: one
                # post's Gaussian count does not change the other's tape bands (the bars keep the part's stream)
                box_rng = rng if k < GATE_BARS else np.random.default_rng([seed, index, k])
                long_axis = layout.gate.lateral if s[1] > s[2] else np.array([0.0, 0.0, 1.0])
                tex = _gate_texture_in_layout(banded_texture(box_rng, spec.gate.color, long_axis), spec.gate,
                                              layout.gate)
                bars.append(box_gaussians(c, R, s, sp, tex, box_rng, **_ROOM_GRID))
            out[name] = Gaussians.concatenate(bars)
        elif name == "object":
            out[name] = _penguin(spec, spacing(SURFACE_WEIGHT["object"]), rng)
        elif name == "bin":
            out[name] = _bin(spec, spacing(SURFACE_WEIGHT["bin"]), rng)
    return out


def build_room_splat(spec: SceneSpec, layout: SceneSpec | None = None) -> Gaussians:
    """The whole procedural room as one splat (world frame), about ``spec.splat.gaussians`` Gaussians,
    in spatial (Morton) order of the means (`airvla_synth.splats.order`: the parts are built surface by
    surface, so 256 consecutive Gaussians of a wall would otherwise span it and defeat the renderer's
    block cull); ``layout``: as in `build_room_parts`."""
    parts = build_room_parts(spec, layout)
    return in_spatial_order(Gaussians.concatenate([parts[name] for name in ROOM_PARTS]))
