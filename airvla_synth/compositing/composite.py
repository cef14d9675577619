"""Compositing the gripper layer onto downward renders: I = (1 - M) * render + M * G_a.

``M`` is the library mask for the frame's aperture, optionally feathered: its weight ramps
linearly from the mask boundary to 1 over ``feather`` px *inside* the mask, so pixels outside
the mask are always the render, bit for bit. Images are [.., H, W, 3], uint8 (0..255) or float
in [0, 1]; the output has the renders' dtype.
"""

from __future__ import annotations

import numpy as np

from airvla_synth.compositing.library import GripperLibrary, feather_mask
from airvla_synth.pixels import quantize, to_uint8


def composite(render: np.ndarray, patch: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(1 - mask) * render + mask * patch for image(s) [..., H, W, 3] and mask(s) [..., H, W].

    ``patch`` may be uint8 or float in [0, 1] whatever the render's dtype; the result has the render's
    dtype (uint8 results are rounded).
    """
    render = np.asarray(render)
    m = np.asarray(mask, np.float32)[..., None]
    if render.dtype == np.uint8:
        g = to_uint8(patch).astype(np.float32)
        out = (1.0 - m) * render.astype(np.float32) + m * g
        return quantize(out)
    patch = np.asarray(patch)
    g = patch.astype(np.float32) / 255.0 if patch.dtype == np.uint8 else patch.astype(np.float32)
    out = (1.0 - m) * render.astype(np.float32) + m * g
    return out.astype(render.dtype if np.issubdtype(render.dtype, np.floating) else np.float32)


def composite_episode(renders: np.ndarray, apertures: np.ndarray, library: GripperLibrary, feather: float,
                      mode: str = "nearest") -> np.ndarray:
    """Composite the gripper onto an episode's downward renders [T, H, W, 3].

    ``apertures`` [T] in [0, 1] (1 = open) is the gripper state at each frame; the library patch and
    mask for it (``mode`` "nearest" or "blend", resized to H x W) are feathered by ``feather`` px and
    blended in, all frames at once. Only the bounding box of the library's masks is computed; the rest
    of every frame is copied from the render.
    """
    renders = np.asarray(renders)
    apertures = np.asarray(apertures, float).reshape(-1)
    if renders.ndim != 4 or renders.shape[-1] != 3:
        raise ValueError(f"expected renders [T, H, W, 3], got shape {renders.shape}")
    if len(apertures) != len(renders):
        raise ValueError(f"{len(apertures)} apertures for {len(renders)} frames")
    h, w = renders.shape[1:3]
    lib = library.resized(w, h)
    feathered = lib.feathered(feather)
    rows, cols = np.flatnonzero(feathered.any(axis=(0, 2))), np.flatnonzero(feathered.any(axis=(0, 1)))
    out = renders.copy()
    if len(rows) == 0:
        return out
    crop = (slice(None), slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    if mode == "nearest":
        idx = lib.nearest_index(apertures)
        out[crop] = composite(renders[crop], lib.patches[idx][crop], feathered[idx][crop])
        return out
    patches, masks = lib.lookup_batch(apertures, mode=mode)
    masks = np.stack([feather_mask(m, feather) for m in masks])
    out[crop] = composite(renders[crop], patches[crop], masks[crop])
    return out
