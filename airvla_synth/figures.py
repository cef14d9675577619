"""Filmstrip PNGs: a grid of rendered images, one row per camera, one column per pose/frame.

`write_filmstrip` is the one place such a picture is drawn (the ``render`` command's path
preview and the run report's episode strips use it). `course_poses` gives body poses along the
scene's nominal course (start -> gate centre -> after-gate point) for a preview without
trajectories.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.artifacts import atomic_write_bytes
from airvla_synth.scene.spec import SceneSpec


def write_filmstrip(images: dict[str, list[np.ndarray]], path: str | Path, titles: Sequence[str] | None = None,
                    suptitle: str | None = None, cell_inches: float = 2.0) -> Path:
    """Write a PNG grid: rows = ``images`` keys in order (labelled with the key), columns = the
    images of each row (float in [0, 1] or uint8, (H, W, 3) or (H, W)); ``titles`` label the
    columns. Rows may have different image sizes but must have equally many images. Written
    atomically; returns ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(images)
    if not rows:
        raise ValueError("write_filmstrip needs at least one row of images")
    ncols = len(images[rows[0]])
    if ncols == 0 or any(len(images[r]) != ncols for r in rows):
        raise ValueError(f"every row needs the same, non-zero number of images; got "
                         f"{ {r: len(images[r]) for r in rows} }")
    if titles is not None and len(titles) != ncols:
        raise ValueError(f"{len(titles)} column titles for {ncols} columns")
    fig, axes = plt.subplots(len(rows), ncols, figsize=(cell_inches * ncols, cell_inches * len(rows) + 0.4),
                             squeeze=False)
    for r, name in enumerate(rows):
        for c, img in enumerate(images[name]):
            ax = axes[r, c]
            img = np.asarray(img)
            if img.dtype != np.uint8:
                img = np.clip(img, 0.0, 1.0)
            ax.imshow(img, cmap="gray" if img.ndim == 2 else None, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(name, fontsize=10)
            if r == 0 and titles is not None:
                ax.set_title(str(titles[c]), fontsize=8)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def course_poses(spec: SceneSpec, n: int) -> np.ndarray:
    """``n`` body poses T_WB [n, 4, 4] evenly spaced (by arc length) on the straight segments
    start -> gate centre -> after-gate point, level, yaw facing along the segment."""
    pts = np.array([spec.course.start_position, spec.gate.center, spec.course.after_gate], dtype=float)
    seg = np.diff(pts, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    out = np.empty((n, 4, 4))
    for k, s in enumerate(np.linspace(0.0, cum[-1], n)):
        i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        p = pts[i] + seg[i] * (s - cum[i]) / max(lengths[i], 1e-12)
        yaw = np.arctan2(seg[i, 1], seg[i, 0])
        out[k] = geo.pose_to_transform(p, geo.quat_from_yaw(yaw))
    return out
