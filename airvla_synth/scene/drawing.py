"""The scene as a picture: the room outline and every solid of a spec projected on a pair of world axes.

`draw_scene(ax, spec, view)` draws into a matplotlib axes (``view`` (0, 1): the top view, (0, 2): the
side view); the trajectory plots, the seed-flight plot, the scene check's top view and the evaluation's
flown paths all draw their lines over it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import ConvexHull

from airvla_synth.scene.obstacles import gate_obstacles, scene_obstacles
from airvla_synth.scene.spec import Gate, SceneSpec


def _box_outline(center: np.ndarray, axes: np.ndarray, half: np.ndarray, view: tuple[int, int]) -> np.ndarray:
    """Convex outline [K, 2] of a box's corners projected on world axes ``view``."""

    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], dtype=float)
    corners = center + (signs * half) @ axes.T
    pts = corners[:, list(view)]
    hull = ConvexHull(pts, qhull_options="QJ")
    return pts[hull.vertices]


def draw_gate(ax, spec: SceneSpec, gate: Gate, view: tuple[int, int], color, lw: float = 0.8) -> None:
    """``gate`` (bars and posts to ``spec``'s floor) as outlines in ``color`` on world axes ``view``."""
    from matplotlib.patches import Polygon  # lazy: matplotlib is slow to import and only pictures need it

    for ob in gate_obstacles(dataclasses.replace(spec, gate=gate)):
        ax.add_patch(Polygon(_box_outline(ob.center, ob.axes, ob.half, view), closed=True, fill=False, ec=color,
                             lw=lw, alpha=0.8))


def draw_scene(ax, spec: SceneSpec, view: tuple[int, int], gate_alpha: float | None = None) -> None:
    """Room outline and every obstacle of ``spec`` projected on world axes ``view`` ((0, 1) top, (0, 2) side);
    ``gate_alpha``: the gate's opacity (default 0.9)."""
    from matplotlib.patches import (  # lazy: matplotlib is slow to import and only pictures need it
        Circle,
        Polygon,
        Rectangle,
    )

    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    a, b = view
    ax.add_patch(Rectangle((lo[a], lo[b]), hi[a] - lo[a], hi[b] - lo[b], fill=False, lw=1.5, ec="k"))
    colors = {"table": spec.table.color, "bin": spec.bin.color, "gate": spec.gate.color}
    for ob in scene_obstacles(spec):
        color = colors.get(ob.name, (0.1, 0.1, 0.1))
        if ob.shape == "cylinder" and view == (0, 1):
            ax.add_patch(Circle((ob.center[0], ob.center[1]), ob.half[0], color=color, alpha=0.8))
            continue
        outline = _box_outline(ob.center, ob.axes, ob.half, view)
        alpha = 0.55 if ob.name != "gate" else (0.9 if gate_alpha is None else gate_alpha)
        ax.add_patch(Polygon(outline, closed=True, color=color, alpha=alpha))
    ax.set_xlim(lo[a] - 0.1, hi[a] + 0.1)
    ax.set_ylim(lo[b] - 0.1, hi[b] + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("xyz"[a] + " (m)")
    ax.set_ylabel("xyz"[b] + " (m)")
