"""The one figure writer: matplotlib figures (Agg) saved as PNG atomically, and image grids.

`subplots` opens a figure on the Agg backend (no screen needed); `save_figure` writes it as PNG
through `artifacts.atomic_write_bytes` and closes it. `write_filmstrip` is the one picture of
rendered images: one row per camera, one column per pose or frame (the ``render`` command's
preview, the run report's episode strip, the training hold-out views). `evenly_spaced` picks the
frames such pictures show.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import atomic_write_bytes


def subplots(*args, **kwargs):
    """``matplotlib.pyplot.subplots`` on the Agg backend: (figure, axes)."""
    import matplotlib  # lazy: matplotlib is slow to import and only pictures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: as above

    return plt.subplots(*args, **kwargs)


def save_figure(fig, path: str | Path, dpi: int = 100, tight: bool = False) -> Path:
    """Write ``fig`` as a PNG at ``path`` (atomically), close it, return ``path``."""
    import matplotlib.pyplot as plt  # lazy: matplotlib is slow to import and only pictures need it

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def evenly_spaced(n: int, k: int) -> np.ndarray:
    """Up to ``k`` distinct indices spread evenly over 0 .. n - 1 (first and last included)."""
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int))


def write_filmstrip(images: dict[str, Sequence[np.ndarray]], path: str | Path, titles: Sequence[str] | None = None,
                    suptitle: str | None = None, cell_inches: float = 2.0) -> Path:
    """Write a PNG grid: rows = ``images`` keys in order (labelled with the key), columns = the
    images of each row (float in [0, 1] or uint8, (H, W, 3) or (H, W)); ``titles`` label the
    columns. Rows may have different image sizes but must have equally many images. Returns ``path``."""
    rows = list(images)
    if not rows:
        raise ValueError("write_filmstrip needs at least one row of images")
    ncols = len(images[rows[0]])
    if ncols == 0 or any(len(images[r]) != ncols for r in rows):
        raise ValueError(f"every row needs the same, non-zero number of images; got "
                         f"{ {r: len(images[r]) for r in rows} }")
    if titles is not None and len(titles) != ncols:
        raise ValueError(f"{len(titles)} column titles for {ncols} columns")
    first = np.asarray(images[rows[0]][0])
    aspect = first.shape[0] / max(first.shape[1], 1)
    fig, axes = subplots(len(rows), ncols, figsize=(cell_inches * ncols, cell_inches * aspect * len(rows) + 0.4),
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
    return save_figure(fig, path)
