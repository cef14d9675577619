"""Pictures of the scene check: per object, the check views with the declared object drawn over the
splat's renders and its depth errors; and the splat's points seen from above and from the side with
the declared solids outlined.

Colours of the depth-error rows (exact, so a picture can be measured): green (0, 255, 0) where the
splat's depth is within the tolerance of the declared surface, red (255, 0, 0) where the splat shows a
surface in front of it, blue (0, 0, 255) where the splat shows something behind it or nothing; elsewhere
the render in grey. The declared object's outline on the renders is magenta (255, 0, 255).
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from airvla_synth.authoring.check import Comparison, SceneCheck, ViewData, bounding_sphere, object_solids
from airvla_synth.authoring.config import CHECKED_OBJECTS
from airvla_synth.figures import save_figure, subplots, write_filmstrip
from airvla_synth.pixels import to_uint8
from airvla_synth.scene.drawing import draw_scene
from airvla_synth.scene.spec import SceneSpec
from airvla_synth.splats.gaussians import Gaussians, sh_dc_to_rgb

AGREE_RGB = (0, 255, 0)
NEARER_RGB = (255, 0, 0)
FARTHER_RGB = (0, 0, 255)
OUTLINE_RGB = (255, 0, 255)
SHELL_MARGIN_M = 0.15
"""The point views leave out splat centres this close to the room's floor, ceiling and walls."""
MAX_POINTS = 60_000


def _outline(mask: np.ndarray) -> np.ndarray:
    """Pixels of ``mask`` [H, W] with a 4-neighbour outside it."""
    inner = mask.copy()
    inner[1:, :] &= mask[:-1, :]
    inner[:-1, :] &= mask[1:, :]
    inner[:, 1:] &= mask[:, :-1]
    inner[:, :-1] &= mask[:, 1:]
    return mask & ~inner


def outlined_render(view: ViewData, visible: np.ndarray) -> np.ndarray:
    """The view's render (uint8 [H, W, 3]) with the declared object's visible outline in magenta."""
    img = to_uint8(view.render.rgb).copy()
    h, w = img.shape[:2]
    img[_outline(visible.reshape(h, w))] = OUTLINE_RGB
    return img


def error_map(view: ViewData, visible: np.ndarray, error: np.ndarray, tolerance: float) -> np.ndarray:
    """The render in grey with the declared object's pixels coloured by depth error (module doc)."""
    h, w = view.camera.height, view.camera.width
    grey = to_uint8(0.25 + 0.5 * view.render.rgb.mean(axis=2))
    img = np.repeat(grey[:, :, None], 3, axis=2)
    vis = visible.reshape(h, w)
    e = error.reshape(h, w)
    img[vis & (np.abs(e) <= tolerance)] = AGREE_RGB
    img[vis & (e < -tolerance)] = NEARER_RGB
    img[vis & (e > tolerance)] = FARTHER_RGB
    return img


def _view_fraction(comp: Comparison, k: int, tolerance: float) -> str:
    e = comp.error[k][comp.visible[k]]
    return f"{100 * np.mean(np.abs(e) <= tolerance):.0f}% of {e.size} px" if e.size else "not visible"


def write_object_overlay(check: SceneCheck, name: str, tolerance: float, path: str | Path) -> Path:
    """``path``: the object's check views, rows "splat + declared" (outline), "depth error", and, when the
    object failed and a fit explains it, "after fit" (the error map with the fitted field)."""
    views = check.views[name]
    comp = check.comparisons[name]
    result = next(o for o in check.objects if o.name == name)
    rows = {"splat + declared": [outlined_render(v, comp.visible[k]) for k, v in enumerate(views)],
            "depth error": [error_map(v, comp.visible[k], comp.error[k], tolerance) for k, v in enumerate(views)]}
    best = check.best_comparisons.get(name)
    if best is not None:
        rows[f"{result.field} fitted"] = [error_map(v, best.visible[k], best.error[k], tolerance)
                                          for k, v in enumerate(views)]
    titles = [f"view {k}: {_view_fraction(comp, k, tolerance)}" for k in range(len(views))]
    verdict = "PASS" if result.passed else f"FAIL: {result.field}"
    summary = (f"{result.label}: {verdict}; {100 * result.within:.0f}% of pixels within {tolerance:.2f} m, "
               f"median |error| {result.median_abs_m:.3f} m (green: within, red: splat in front, blue: behind / none)")
    return write_filmstrip(rows, path, titles=titles, suptitle=textwrap.fill(summary, max(60, 32 * len(views))))


def _solid_outline(solid, view: tuple[int, int]) -> np.ndarray:
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], dtype=float)
    corners = solid.center + (signs * solid.half) @ solid.axes.T
    pts = corners[:, list(view)]
    return pts[ConvexHull(pts, qhull_options="QJ").vertices]


def write_point_views(spec: SceneSpec, gaussians: Gaussians, check: SceneCheck, fitted: dict[str, SceneSpec],
                      path: str | Path, seed: int = 0) -> Path:
    """``path``: the splat's opaque centres (away from the room shell) in their colours, with the declared
    solids outlined (`draw_scene`) and, dashed red, where the fit puts each failed object (``fitted``: object
    name -> the spec with its fitted field): the room from above (x-y) and from the side (x-z), and below
    them each object from above, zoomed in."""
    from matplotlib.patches import Polygon  # lazy: matplotlib is slow to import and only pictures need it

    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    p = gaussians.means.astype(float)
    keep = (gaussians.opacities >= 0.5) & np.all(p > lo + SHELL_MARGIN_M, axis=1) & np.all(p < hi - SHELL_MARGIN_M,
                                                                                              axis=1)
    idx = np.flatnonzero(keep)
    if len(idx) > MAX_POINTS:
        idx = np.sort(np.random.default_rng(seed).choice(idx, MAX_POINTS, replace=False))
    colors = np.clip(sh_dc_to_rgb(gaussians.sh[idx, 0]), 0.0, 1.0)
    fig, grid = subplots(2, 4, figsize=(16, 9), gridspec_kw={"height_ratios": [1.3, 1.0]})
    gs = grid[0, 0].get_gridspec()
    for ax in grid[0]:
        ax.remove()
    panels = [(fig.add_subplot(gs[0, :2]), (0, 1), "room from above (x-y)", None),
              (fig.add_subplot(gs[0, 2:]), (0, 2), "room from the side (x-z)", None)]
    panels += [(grid[1, k], (0, 1), f"{name} from above", name) for k, name in enumerate(CHECKED_OBJECTS)]
    for ax, view, title, zoom in panels:
        draw_scene(ax, spec, view)
        for patch in ax.patches:
            patch.set_facecolor("none")
            patch.set_linewidth(1.2)
            patch.set_zorder(4)
        ax.scatter(p[idx, view[0]], p[idx, view[1]], s=1.0 if zoom is None else 3.0, c=colors, alpha=0.6,
                   linewidths=0, zorder=3)
        for name, moved in fitted.items():
            for solid in object_solids(moved, name):
                ax.add_patch(Polygon(_solid_outline(solid, view), closed=True, fill=False, ec="red", ls="--",
                                     lw=1.2, zorder=5))
        if zoom is not None:
            centre, radius = bounding_sphere(object_solids(spec, zoom))
            half = radius + 0.25
            ax.set_xlim(centre[view[0]] - half, centre[view[0]] + half)
            ax.set_ylim(centre[view[1]] - half, centre[view[1]] + half)
        ax.set_title(title, fontsize=10)
    failed = ", ".join(f"{o.label} -> {o.field}" for o in check.objects if not o.passed) or "none"
    fig.suptitle(f"{spec.name}: splat centres (dots) and the declared solids (outlines); failed: {failed} "
                 "(red dashed: where the fit puts it)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    return save_figure(fig, path)
