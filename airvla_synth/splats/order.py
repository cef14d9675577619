"""A spatially coherent order for a splat's Gaussians (Morton / Z-order of their means).

The cpu renderer culls blocks of 256 consecutive Gaussians by a bounding sphere before reading any of
them (`airvla_synth.render.cpu`); that only pays when consecutive Gaussians lie close together. A splat
trained by 3DGS, nerfstudio or our own trainer is stored in the order its points were made (SfM points,
then densification appends clones and splits anywhere), so its blocks span the room. The splat stage
therefore writes an imported PLY in Morton order of its means, and the procedural room is built in
it (`build_room_splat`: its parts are made surface by surface, so a block of a wall spans the wall).
The order is the data's: every backend renders the reordered file the same way (depth ties, if any,
break by the new index).
"""

from __future__ import annotations

import numpy as np

from airvla_synth.splats.gaussians import Gaussians

MORTON_BITS = 10
"""Bits per axis of the Morton code (1024 cells a side over the 0.5-99.5 % extent of the means)."""


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """The low 10 bits of ``v`` (uint64) spread to every third bit (bit k -> bit 3k)."""
    v = v & np.uint64(0x3FF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x030000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x0300F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x030C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x09249249)
    return v


def morton_codes(means: np.ndarray) -> np.ndarray:
    """Morton codes (uint64, 30 bits) of points [N, 3] (any frame, m): each axis quantized to
    `MORTON_BITS` bits over the points' 0.5-99.5 percentile range (points outside it clipped)."""
    means = np.asarray(means, np.float64).reshape(-1, 3)
    if len(means) == 0:
        return np.zeros(0, np.uint64)
    lo, hi = np.percentile(means, [0.5, 99.5], axis=0)
    cells = (1 << MORTON_BITS) - 1
    q = np.clip((means - lo) / np.maximum(hi - lo, 1e-12) * cells, 0, cells).astype(np.uint64)
    return _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | (_spread_bits(q[:, 2]) << np.uint64(2))


def spatial_order(means: np.ndarray) -> np.ndarray:
    """The permutation [N] that sorts points [N, 3] by Morton code (stable: equal codes keep their order)."""
    return np.argsort(morton_codes(means), kind="stable")


def in_spatial_order(g: Gaussians) -> Gaussians:
    """``g`` with its Gaussians reordered by `spatial_order` of their means (same splat, same images
    up to the order of exact depth ties)."""
    return g.subset(spatial_order(g.means))
