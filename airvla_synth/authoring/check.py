"""Does the scene spec agree with the splat? Depth, pixel by pixel, around every declared object.

For each object of ``scene.yaml`` (`CHECKED_OBJECTS`: the gate frame with its posts, the table, the
object, the bin) `object_views` places ``views`` cameras around it, looking at it from a ring of
directions at ``elevation_deg`` and at the distance where its bounding sphere fills the view. In each
view the splat is rendered (`airvla_synth.render.api.render_batch`: expected camera-z depth) and the
declared solids are ray-cast (`airvla_synth.authoring.declared`): a pixel belongs to the object where
the object's declared surface is the first declared surface along the ray (nearer than every other
declared solid) and the ray does not enter through one of its ``open_faces``. There the depth error is
``splat depth - declared depth`` (positive: the splat shows something behind the declared surface;
no splat there at all counts as infinitely far). An object passes when at least
``min_within_fraction`` of its pixels are within ``depth_tolerance_m`` (for the gate, also each bar and
post with at least ``min_part_pixels`` pixels).

Which field of ``scene.yaml`` is wrong: for each field of the object that places or sizes it
(`ADJUSTABLE`: ``gate.center``, ``gate.yaw_deg``, ``gate.opening``; ``table.center``, ``table.size``;
``object.base``, ``object.height``, ``object.radius``; ``bin.center``, ``bin.size``) a search (a coarse
grid for positions and the yaw, then a compass search) changes that field alone, within ``search_m`` /
``search_yaw_deg`` / ``search_size``, to minimise the mean of min(|depth error|, ``fit_cap_m``) over the
same views (the renders are reused; only the declared solids move). The field whose fit agrees best
names the culprit, positions before angles before sizes when fits agree as well (0.02 in fraction). An
object also fails when that best fit is further from the spec than ``max_offset_m`` / ``max_yaw_deg`` /
``max_size_m``, raises the agreeing fraction by at least ``min_fit_gain`` and at least halves the
disagreeing one (`FIT_MIN_DISAGREEMENT_DROP`), so that a table declared 0.15 m off, whose top still
mostly overlaps, is caught.

The floor: `airvla_synth.authoring.floor.fit_floor` on the splat's opaque centres over the open floor (inside
the walls by ``wall_clearance_m``, where the check's cameras are), refitted to the centre of the floor layer
(`FLOOR_LAYER_M`); it must be level within ``floor_warn_deg`` and at ``room.min[2]`` within
``floor_height_tolerance_m``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from airvla_synth import geometry as geo
from airvla_synth.authoring.config import CHECKED_OBJECTS, SceneCheckConfig
from airvla_synth.authoring.declared import face_code, first_hits, pixel_rays
from airvla_synth.authoring.floor import FloorFit, fit_floor
from airvla_synth.render.api import Render, render_batch
from airvla_synth.scene.cameras import Camera
from airvla_synth.scene.obstacles import Obstacle, scene_obstacles
from airvla_synth.scene.spec import SceneSpec
from airvla_synth.splats.gaussians import Gaussians

GATE_PART_NAMES = ("top bar", "bottom bar", "left bar", "right bar", "left post", "right post")
"""The gate's solids in `airvla_synth.scene.spec.Gate.frame_boxes` order."""
EXTRA_ELEVATIONS_DEG = (0.0, 25.0, 45.0)
"""A view direction is tried at ``elevation_deg`` plus each of these in turn (a high view fits between an
object and a near wall)."""
MAX_ELEVATION_DEG = 80.0
FIT_MIN_VIEWS = 3
"""With fewer views of an object, the offset fit only names a field of an object that already disagrees
(one view cannot tell a shift along its line of sight from a poorly reconstructed surface)."""
FIT_MIN_DISAGREEMENT_DROP = 0.5
"""A fit beyond the tolerance fails an object when it leaves at most this fraction of its disagreeing pixels."""
FLOOR_CEILING_MARGIN_M = 0.1
"""A view's camera stays this far above the floor and below the ceiling, m."""
SOLID_MARGIN_M = 0.05
"""... and this far from every declared solid."""
FLOOR_OPACITY = 0.5
"""Splat centres with at least this opacity are the points the floor is fitted to."""
FLOOR_LAYER_M = 0.15
"""The floor fit's biweight scale (`fit_floor`'s ``layer_m``), m: the height is the centre of the splat's floor
layer, not the densest 3 cm slab in it, which moved by up to 0.11 m with the RANSAC seed on ci_tiny's splats
(their floor Gaussians spread over ~30 cm); with it 100 seeds gave one height to the millimetre."""
FIT_STRIDE = 2
"""The offset fit compares every second pixel of every second row (4x fewer rays; a 128 px view still
puts two or three samples across a gate bar)."""
FIT_MIN_PIXELS = 0.7
"""A fitted change may not hide more than 30 % of the object's pixels (behind other solids, out of view):
the comparison only sees the declared surface, so hiding it would look like agreeing."""
FIT_MIN_IMPROVEMENT_M = 1e-4
"""A search step is taken when it lowers the mean capped |error| by more than this, m."""
BOUNDING_OBJECTS = ("object",)
"""Objects whose declared solid bounds an irregular shape (the object's vertical cylinder): the splat
agrees anywhere inside it."""
TIE_FRACTION = 0.02
"""Fits whose agreeing fractions differ by less than this are equally good (the simpler field wins)."""


@dataclass(frozen=True)
class Adjustable:
    """A field of ``scene.yaml`` the offset fit may change: ``field`` (dotted), ``kind`` ("position",
    "yaw" or "size"; also the preference order when fits tie) and how many numbers it has."""

    field: str
    kind: str
    size: int


ADJUSTABLE: dict[str, tuple[Adjustable, ...]] = {
    "gate": (Adjustable("gate.center", "position", 3), Adjustable("gate.yaw_deg", "yaw", 1),
             Adjustable("gate.opening", "size", 2)),
    "table": (Adjustable("table.center", "position", 3), Adjustable("table.size", "size", 3)),
    "object": (Adjustable("object.base", "position", 3), Adjustable("object.height", "size", 1),
               Adjustable("object.radius", "size", 1)),
    "bin": (Adjustable("bin.center", "position", 3), Adjustable("bin.size", "size", 3)),
}
KIND_ORDER = ("position", "yaw", "size")


# ----------------------------------------------------------------------------- declared solids
def _belongs(solid: Obstacle, name: str) -> bool:
    return solid.shape == "cylinder" if name == "object" else (solid.name == name and solid.shape == "box")


def object_solids(spec: SceneSpec, name: str) -> list[Obstacle]:
    """The declared solids of object ``name`` (`CHECKED_OBJECTS`), from `scene_obstacles`."""
    return [s for s in scene_obstacles(spec) if _belongs(s, name)]


def other_solids(spec: SceneSpec, name: str) -> list[Obstacle]:
    """Every declared solid that is not part of object ``name`` (what may hide it)."""
    return [s for s in scene_obstacles(spec) if not _belongs(s, name)]


def part_names(name: str, count: int) -> list[str]:
    """Labels of an object's solids: the gate's bars and posts, else the object's name."""
    return list(GATE_PART_NAMES[:count]) if name == "gate" else [name] * count


def _corners(solid: Obstacle) -> np.ndarray:
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], dtype=float)
    return solid.center + (signs * solid.half) @ solid.axes.T


def bounding_sphere(solids: list[Obstacle]) -> tuple[np.ndarray, float]:
    """(centre, radius) of the box around the solids' corners."""
    pts = np.concatenate([_corners(s) for s in solids])
    lo, hi = pts.min(0), pts.max(0)
    return 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))


# ----------------------------------------------------------------------------- views
def _clear(spec: SceneSpec, eye: np.ndarray, solids: list[Obstacle], wall_clearance: float,
           own: list[Obstacle], own_clearance: float) -> bool:
    margin = np.array([wall_clearance, wall_clearance, FLOOR_CEILING_MARGIN_M])
    lo = np.asarray(spec.room.min, dtype=float) + margin
    hi = np.asarray(spec.room.max, dtype=float) - margin
    if np.any(eye < lo) or np.any(eye > hi):
        return False
    if any(float(s.distance(eye[None])[0]) <= own_clearance for s in own):
        return False
    return all(float(s.distance(eye[None])[0]) > SOLID_MARGIN_M for s in solids)


def object_views(spec: SceneSpec, name: str, cfg: SceneCheckConfig) -> list[Camera]:
    """Cameras looking at object ``name`` from ``cfg.views`` directions around it (world z up in the
    image), at ``cfg.elevation_deg`` (or, where no spot is clear, higher: `EXTRA_ELEVATIONS_DEG`); each as
    far as fills the view (x ``view_margin``), pulled in (to half that) when the spot is closer than
    ``wall_clearance_m`` to the room's walls (or `FLOOR_CEILING_MARGIN_M` to its floor and ceiling) or
    inside a solid, left out when no spot is clear. A spot is never nearer to the object's own solids than
    ``search_m`` (or, for an object so small that the full distance is nearer, than the full distance leaves
    from its bounding sphere): the offset fit moves them by up to ``search_m``, and a camera that the moved
    object swallows (all its pixels hidden) vetoes the move (`FIT_MIN_PIXELS`). ci_tiny's table, 0.4 m from
    a wall, had a view pulled in to 0.18 m from its face whose 4096 pixels (the whole image) kept a table
    declared 0.3 m off from being fitted back, and counted as agreeing.
    The first direction faces the gate's front (looking along its normal), for the other objects it is
    from the room's centre."""
    centre, radius = bounding_sphere(object_solids(spec, name))
    distance = cfg.view_margin * radius / np.sin(np.deg2rad(0.5 * cfg.hfov_deg))
    if name == "gate":
        ref = -spec.gate.normal
    else:
        ref = 0.5 * (np.asarray(spec.room.min) + np.asarray(spec.room.max)) - centre
    az0 = float(np.arctan2(ref[1], ref[0])) if np.hypot(ref[0], ref[1]) > 1e-6 else 0.0
    elevations = [np.deg2rad(min(cfg.elevation_deg + extra, MAX_ELEVATION_DEG)) for extra in EXTRA_ELEVATIONS_DEG]
    everything = scene_obstacles(spec)
    own = object_solids(spec, name)
    own_clearance = min(cfg.search_m, distance - radius)
    cameras = []
    for k in range(cfg.views):
        az = az0 + 2.0 * np.pi * k / cfg.views
        eye = _first_clear_eye(spec, centre, distance, az, elevations, everything, cfg.wall_clearance_m, own,
                               own_clearance)
        if eye is not None:
            cameras.append(Camera.from_fov(geo.look_at(eye, centre), cfg.hfov_deg, cfg.image_size.width,
                                           cfg.image_size.height))
    return cameras


def _first_clear_eye(spec: SceneSpec, centre: np.ndarray, distance: float, az: float, elevations: list[float],
                     solids: list[Obstacle], wall_clearance: float, own: list[Obstacle],
                     own_clearance: float) -> np.ndarray | None:
    for el in elevations:
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        for scale in np.linspace(1.0, 0.5, 6):
            eye = centre + scale * distance * direction
            if _clear(spec, eye, solids, wall_clearance, own, own_clearance):
                return eye
    return None


# ----------------------------------------------------------------------------- comparing
@dataclass
class ViewData:
    """One check view of an object: its ``camera``, the splat's ``render``, and per pixel (row-major, [N]):
    the ray ``directions`` from ``origin`` (`pixel_rays`), ``splat_depth`` (camera z, m; inf where the
    splat's opacity is below ``min_alpha``) and ``occluder_depth`` (the nearest declared solid that is not
    the object's; inf: none)."""

    camera: Camera
    render: Render
    origin: np.ndarray
    directions: np.ndarray
    splat_depth: np.ndarray
    occluder_depth: np.ndarray

    def subsampled(self, step: int) -> ViewData:
        """Every ``step``-th pixel of every ``step``-th row (the offset fit's pixels)."""
        w, h = self.camera.width, self.camera.height
        idx = (np.arange(h)[::step, None] * w + np.arange(w)[None, ::step]).ravel()
        return ViewData(self.camera, self.render, self.origin, self.directions[idx], self.splat_depth[idx],
                        self.occluder_depth[idx])


def view_data(camera: Camera, render: Render, occluders: list[Obstacle], min_alpha: float) -> ViewData:
    origin, directions = pixel_rays(camera)
    d = render.depth.astype(float).ravel()
    splat = np.where((render.alpha.ravel() >= min_alpha) & (d > 0), d, np.inf)
    return ViewData(camera, render, origin, directions, splat, first_hits(occluders, origin, directions).depth)


@dataclass
class Comparison:
    """The declared object against the splat in its views: per view, ``visible`` [N] (the object's
    declared surface is what the ray sees first, not through an open face), ``error`` [N] (splat depth -
    declared depth, m; inf: no splat there; for a bounding solid 0 inside it), ``part`` [N] (index of the
    object's solid hit)."""

    visible: list[np.ndarray]
    error: list[np.ndarray]
    part: list[np.ndarray]

    def all_errors(self) -> np.ndarray:
        return np.concatenate([e[v] for e, v in zip(self.error, self.visible, strict=True)]) \
            if self.visible else np.zeros(0)


def compare(solids: list[Obstacle], open_faces: set[int], views: list[ViewData], bounding: bool = False) -> Comparison:
    """Ray-cast the object's ``solids`` in each view and compare with the splat's depth there. ``bounding``:
    the solids bound an irregular object (the declared object's cylinder), so a splat surface anywhere
    between where the ray enters and leaves the solid agrees (error 0)."""
    visible, error, part = [], [], []
    for v in views:
        hits = first_hits(solids, v.origin, v.directions)
        vis = np.isfinite(hits.depth) & (hits.depth < v.occluder_depth)
        if open_faces:
            vis &= ~np.isin(hits.face, list(open_faces))
        with np.errstate(invalid="ignore"):  # inf - inf where neither the splat nor the object is there
            e = v.splat_depth - hits.depth
            if bounding:
                e = np.where(e < 0, e, np.maximum(v.splat_depth - hits.exit, 0.0))
        visible.append(vis)
        error.append(np.where(vis, e, 0.0))
        part.append(hits.solid)
    return Comparison(visible, error, part)


def agreement(errors: np.ndarray, tolerance: float) -> tuple[float, float, float]:
    """(median |error|, signed median, fraction with |error| <= tolerance) of depth errors [N] (nan, nan, 0
    when empty)."""
    if errors.size == 0:
        return float("nan"), float("nan"), 0.0
    a = np.abs(errors)
    return float(np.median(a)), float(np.median(errors)), float(np.mean(a <= tolerance))


# ----------------------------------------------------------------------------- the offset fit
def adjusted_spec(spec: SceneSpec, adjustable: Adjustable, delta: np.ndarray) -> SceneSpec:
    """``spec`` with ``adjustable.field`` changed by ``delta`` (added: m or deg)."""
    section, key = adjustable.field.split(".")
    part = getattr(spec, section)
    value = getattr(part, key)
    if isinstance(value, list):
        new = [float(a) + float(b) for a, b in zip(value, delta, strict=True)]
    else:
        new = float(value) + float(delta[0])
    return dataclasses.replace(spec, **{section: dataclasses.replace(part, **{key: new})})


def field_value(spec: SceneSpec, dotted: str):
    section, key = dotted.split(".")
    return getattr(getattr(spec, section), key)


def _bounds(spec: SceneSpec, adjustable: Adjustable, cfg: SceneCheckConfig) -> np.ndarray:
    if adjustable.kind == "position":
        return np.full(adjustable.size, cfg.search_m)
    if adjustable.kind == "yaw":
        return np.array([cfg.search_yaw_deg])
    value = np.atleast_1d(np.asarray(field_value(spec, adjustable.field), dtype=float))
    return cfg.search_size * value


def pattern_search(cost: Callable[[np.ndarray], float], bounds: np.ndarray, step_min: np.ndarray,
                   grid: int = 0) -> tuple[np.ndarray, float]:
    """Minimise ``cost`` over deltas within +-``bounds`` from 0: with ``grid`` > 0 first the best of a grid
    of 2 ``grid`` + 1 values per number (0 first: ties keep it), then compass search from there, steps
    halving from half the grid spacing (or half the bounds) down to ``step_min``. Returns (delta, cost)."""
    bounds = np.asarray(bounds, dtype=float)
    x = np.zeros(len(bounds))
    best = cost(x)
    if grid > 0:
        axes = [np.linspace(-b, b, 2 * grid + 1) for b in bounds]
        for point in np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(bounds)):
            if np.any(point != 0.0):
                c = cost(point)
                if c < best - FIT_MIN_IMPROVEMENT_M:
                    x, best = point, c
    step = 0.5 * bounds / max(grid, 1)
    while np.any(step >= step_min):
        improved = False
        for k in range(len(x)):
            if step[k] < step_min[k]:
                continue
            for sign in (1.0, -1.0):
                y = x.copy()
                y[k] = np.clip(y[k] + sign * step[k], -bounds[k], bounds[k])
                if y[k] == x[k]:
                    continue
                c = cost(y)
                if c < best - FIT_MIN_IMPROVEMENT_M:
                    x, best, improved = y, c, True
                    break
        if not improved:
            step = 0.5 * step
    return x, best


@dataclass
class FitResult:
    """The best change of one field: ``delta`` (m or deg, per number), ``value`` (the field then),
    ``within`` (agreeing fraction then), ``cost`` (mean capped |error|, m), and whether the change is
    beyond the tolerance of its kind (``significant``)."""

    field: str
    kind: str
    delta: list[float]
    value: list[float] | float
    within: float
    cost: float
    significant: bool = False


def fit_field(spec: SceneSpec, name: str, adjustable: Adjustable, views: list[ViewData], cfg: SceneCheckConfig,
              open_faces: set[int]) -> FitResult:
    """The change of ``adjustable`` alone that agrees best with the splat in ``views`` (see the module doc)."""
    views = [v.subsampled(FIT_STRIDE) for v in views]
    bounding = name in BOUNDING_OBJECTS
    declared = compare(object_solids(spec, name), open_faces, views, bounding)
    reference_pixels = max(1, sum(int(v.sum()) for v in declared.visible))

    def evaluate(delta: np.ndarray) -> tuple[float, float]:
        c = compare(object_solids(adjusted_spec(spec, adjustable, delta), name), open_faces, views, bounding)
        e = c.all_errors()
        if e.size < FIT_MIN_PIXELS * reference_pixels:
            return cfg.fit_cap_m, 0.0
        return float(np.mean(np.minimum(np.abs(e), cfg.fit_cap_m))), float(np.mean(np.abs(e) <= cfg.depth_tolerance_m))

    bounds = _bounds(spec, adjustable, cfg)
    step_min = np.full(len(bounds), {"position": 0.01, "yaw": 0.5, "size": 0.01}[adjustable.kind])
    grid = {"position": 2, "yaw": 4, "size": 0}[adjustable.kind]
    delta, cost = pattern_search(lambda d: evaluate(d)[0], bounds, step_min, grid)
    _, within = evaluate(delta)
    limit = {"position": cfg.max_offset_m, "yaw": cfg.max_yaw_deg, "size": cfg.max_size_m}[adjustable.kind]
    value = field_value(adjusted_spec(spec, adjustable, delta), adjustable.field)
    return FitResult(adjustable.field, adjustable.kind, [float(d) for d in delta], value, within, cost,
                     significant=bool(np.max(np.abs(delta)) > limit))


# ----------------------------------------------------------------------------- results
@dataclass
class PartResult:
    name: str
    pixels: int
    median_abs_m: float
    within: float


@dataclass
class ObjectResult:
    """One object's verdict: pixels compared, ``median_abs_m`` (median |depth error|), ``signed_median_m``,
    ``within`` (fraction within the tolerance), per part, the fits, and, when it fails, the ``field`` of
    scene.yaml to fix and a ``message`` saying how."""

    name: str
    label: str
    views: int
    pixels: int
    median_abs_m: float
    signed_median_m: float
    within: float
    parts: list[PartResult]
    fits: list[FitResult]
    passed: bool
    field: str | None
    message: str


@dataclass
class FloorResult:
    fit: FloorFit | None
    passed: bool
    field: str | None
    message: str


@dataclass
class SceneCheck:
    """The whole check: the objects in `CHECKED_OBJECTS` order, the floor, and the views and comparisons
    (for the overlays: ``views[name]``, ``comparisons[name]``, ``best_comparisons[name]`` with the best fit
    applied, when the object failed)."""

    objects: list[ObjectResult]
    floor: FloorResult
    views: dict[str, list[ViewData]] = field(default_factory=dict)
    comparisons: dict[str, Comparison] = field(default_factory=dict)
    best_comparisons: dict[str, Comparison] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.floor.passed and all(o.passed for o in self.objects)

    @property
    def failures(self) -> list[tuple[str, str]]:
        """(field, message) of everything that failed, the floor first."""
        out = [] if self.floor.passed else [(self.floor.field or "room.min", self.floor.message)]
        return out + [(o.field or o.name, o.message) for o in self.objects if not o.passed]


def _fmt(values) -> str:
    v = np.atleast_1d(np.asarray(values, dtype=float))
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]" if v.size > 1 else f"{float(v[0]):.3f}"


def judge_object(spec: SceneSpec, name: str, views: list[ViewData], cfg: SceneCheckConfig) -> tuple[
        ObjectResult, Comparison, Comparison | None]:
    """Compare object ``name`` in its ``views``, fit its fields, decide (see the module doc)."""
    solids = object_solids(spec, name)
    open_faces = {face_code(f) for f in cfg.open_faces.get(name, [])}
    comp = compare(solids, open_faces, views, name in BOUNDING_OBJECTS)
    errors = comp.all_errors()
    median, signed, within = agreement(errors, cfg.depth_tolerance_m)
    labels = part_names(name, len(solids))
    parts = []
    for k, label in enumerate(labels):
        e = np.concatenate([err[vis & (p == k)] for err, vis, p in zip(comp.error, comp.visible, comp.part,
                                                                       strict=True)]) if views else np.zeros(0)
        m, _, w = agreement(e, cfg.depth_tolerance_m)
        parts.append(PartResult(label, int(e.size), m, w))
    fits = [fit_field(spec, name, a, views, cfg, open_faces) for a in ADJUSTABLE[name]]
    label = f"object ({spec.object.name})" if name == "object" else name
    weak_parts = [p for p in parts if p.pixels >= cfg.min_part_pixels and p.within < cfg.min_within_fraction]
    disagrees = errors.size == 0 or within < cfg.min_within_fraction or bool(weak_parts)
    best = max(fits, key=lambda f: (round(f.within / TIE_FRACTION), -KIND_ORDER.index(f.kind)))
    gain = best.within - within
    halves = (1.0 - best.within) <= FIT_MIN_DISAGREEMENT_DROP * (1.0 - within)
    offset = best.significant and gain >= cfg.min_fit_gain and halves and len(views) >= FIT_MIN_VIEWS
    passed = not (disagrees or offset)
    field_name, best_comp = None, None
    how = f"{100 * within:.0f}% of {errors.size} pixels within {cfg.depth_tolerance_m:.2f} m, median |error| " \
          f"{median:.3f} m"
    if passed:
        message = f"{label}: agrees with the splat ({how})"
    else:
        if errors.size == 0:
            why = "not visible in any check view"
        elif weak_parts and within >= cfg.min_within_fraction:
            why = "disagrees with the splat at its " + ", ".join(
                f"{p.name} ({100 * p.within:.0f}% within)" for p in weak_parts) + f" ({how})"
        else:
            why = f"disagrees with the splat ({how})"
        if gain >= cfg.min_fit_gain or best.significant:
            field_name = best.field
            unit = "deg" if best.kind == "yaw" else "m"
            message = (f"{label} {why}: the splat agrees best with {best.field} = {_fmt(best.value)} (changed by "
                       f"{_fmt(best.delta)} {unit} from {_fmt(field_value(spec, best.field))}; then "
                       f"{100 * best.within:.0f}% within)")
            adjustable = next(a for a in ADJUSTABLE[name] if a.field == best.field)
            fitted = adjusted_spec(spec, adjustable, np.asarray(best.delta))
            best_comp = compare(object_solids(fitted, name), open_faces, views, name in BOUNDING_OBJECTS)
        else:
            field_name = ADJUSTABLE[name][0].field
            message = (f"{label} {why}, and no change of one field within the search range explains it: check "
                       f"{field_name} and the object's size (is it in the splat where scene.yaml says?)")
    result = ObjectResult(name, label, len(views), int(errors.size), median, signed, within, parts, fits, passed,
                          field_name, message)
    return result, comp, best_comp


def judge_floor(spec: SceneSpec, gaussians: Gaussians, cfg: SceneCheckConfig, seed: int = 0) -> FloorResult:
    """The splat's floor (opaque centres over the open floor: inside the walls by ``wall_clearance_m``, weighted
    by opacity, the layer's centre: `FLOOR_LAYER_M`) against ``room.min[2]``; level within ``floor_warn_deg``.
    Walls and what stands against them stay out of the fit (their lowest centres are a step up from the floor)."""
    lo, hi = np.asarray(spec.room.min, dtype=float), np.asarray(spec.room.max, dtype=float)
    margin = np.minimum(cfg.wall_clearance_m, 0.25 * (hi[:2] - lo[:2]))
    xy = gaussians.means[:, :2]
    keep = ((gaussians.opacities >= FLOOR_OPACITY) & np.all(xy >= lo[:2] + margin, axis=1)
            & np.all(xy <= hi[:2] - margin, axis=1))
    try:
        fit = fit_floor(gaussians.means[keep], weights=gaussians.opacities[keep], inlier_m=cfg.floor_inlier_m,
                        seed=seed, layer_m=FLOOR_LAYER_M)
    except ValueError as exc:
        return FloorResult(None, False, "splat", f"no floor found in the splat (opaque centres inside the walls by "
                           f"{margin.min():.2f} m): {exc}")
    floor_z = float(spec.room.min[2])
    if fit.tilt_deg > cfg.floor_warn_deg:
        return FloorResult(fit, False, "splat", f"the splat's floor is not level: {fit.describe()}; the splat is not "
                           "in the mocap frame (z up): check the capture's alignment or the splat transform")
    if abs(fit.height_m - floor_z) > cfg.floor_height_tolerance_m:
        return FloorResult(fit, False, "room.min", f"the splat's floor is at z = {fit.height_m:.3f} m, room.min[2] "
                           f"says {floor_z:.3f} m")
    return FloorResult(fit, True, None, f"floor level ({fit.tilt_deg:.1f} deg) at z = {fit.height_m:.3f} m")


def check_scene(spec: SceneSpec, gaussians: Gaussians, cfg: SceneCheckConfig, backend: str = "auto",
                background=None, seed: int = 0, progress: bool = True) -> SceneCheck:
    """The scene check of ``spec`` against the splat ``gaussians`` (world = mocap frame)."""
    cameras = {name: object_views(spec, name, cfg) for name in CHECKED_OBJECTS}
    flat = [c for name in CHECKED_OBJECTS for c in cameras[name]]
    renders = render_batch(gaussians, flat, backend, background) if flat else []
    out = SceneCheck(objects=[], floor=judge_floor(spec, gaussians, cfg, seed))
    k = 0
    for name in tqdm(CHECKED_OBJECTS, desc="scene check", unit="object", disable=not progress):
        others = other_solids(spec, name)
        views = []
        for cam in cameras[name]:
            views.append(view_data(cam, renders[k], others, cfg.min_alpha))
            k += 1
        result, comp, best = judge_object(spec, name, views, cfg)
        out.objects.append(result)
        out.views[name] = views
        out.comparisons[name] = comp
        if best is not None:
            out.best_comparisons[name] = best
    return out
