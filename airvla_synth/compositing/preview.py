"""PNG previews people look at: an episode's downward view before/after compositing and the
external view with the drone; the segmentation of library frames against ground truth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from airvla_synth.figures import evenly_spaced, save_figure, subplots
from airvla_synth.pixels import to_uint8


def write_compositing_preview(path: str | Path, downward_before: np.ndarray, downward_after: np.ndarray,
                              external: np.ndarray | None = None, apertures: np.ndarray | None = None,
                              max_frames: int = 6, title: str | None = None) -> Path:
    """A PNG grid of up to ``max_frames`` evenly spaced frames of one episode: the downward render,
    the same frame with the gripper composited, and (if given) the external view with the drone.

    Images [T, H, W, 3] uint8 or float in [0, 1]; ``apertures`` [T] label the columns.
    """
    before, after = to_uint8(np.asarray(downward_before)), to_uint8(np.asarray(downward_after))
    rows = [("downward render", before), ("downward + gripper", after)]
    if external is not None:
        rows.append(("external + drone", to_uint8(np.asarray(external))))
    cols = evenly_spaced(len(before), max_frames)
    aspect = before.shape[1] / max(before.shape[2], 1)  # height / width
    fig, axes = subplots(len(rows), len(cols), figsize=(1.9 * len(cols), (1.9 * aspect + 0.1) * len(rows)), dpi=110,
                             squeeze=False)
    for r, (name, imgs) in enumerate(rows):
        for c, t in enumerate(cols):
            ax = axes[r, c]
            ax.imshow(imgs[t], interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                label = f"frame {t}" + (f", a={float(apertures[t]):.2f}" if apertures is not None else "")
                ax.set_title(label, fontsize=8)
            if c == 0:
                ax.set_ylabel(name, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, dpi=110, tight=True)


def write_segmentation_preview(path: str | Path, images: np.ndarray, masks: np.ndarray,
                               truth: np.ndarray | None = None, labels: list[str] | None = None,
                               max_frames: int = 8) -> Path:
    """A PNG of frames with the segmented gripper outlined (green) and the ground truth (magenta)."""
    images = to_uint8(np.asarray(images))
    cols = evenly_spaced(len(images), max_frames)
    fig, axes = subplots(1, len(cols), figsize=(2.0 * len(cols), 2.3), dpi=110, squeeze=False)
    for c, t in enumerate(cols):
        img = images[t].copy()
        for m, colour in ((truth[t] if truth is not None else None, (255, 0, 255)), (masks[t], (0, 255, 0))):
            if m is None:
                continue
            contours, _ = cv2.findContours(np.asarray(m, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(img, contours, -1, colour, 1)
        ax = axes[0, c]
        ax.imshow(img, interpolation="nearest")
        ax.axis("off")
        ax.set_title(labels[t] if labels else f"frame {t}", fontsize=7)
    fig.suptitle("gripper masks: green = segmented" + (", magenta = ground truth" if truth is not None else ""),
                 fontsize=9)
    return save_figure(fig, path, dpi=110, tight=True)
