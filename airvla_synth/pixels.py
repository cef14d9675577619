"""Pixel values, defined once: float RGB in [0, 1] <-> uint8 0..255.

Renders are float32 RGB in [0, 1]; images that are stored, encoded or composited as bytes are
uint8. The one rounding rule between them is `to_uint8`: scale by 255, round half to even
(``np.rint``), clip to 0..255 (`quantize` is that rule for values already on the 0..255 scale,
e.g. blends of uint8 images). `to_float` is its inverse on the uint8 grid.
"""

from __future__ import annotations

import numpy as np


def quantize(values: np.ndarray, scratch: np.ndarray | None = None) -> np.ndarray:
    """uint8 from values on the 0..255 scale: rounded half to even, clipped. ``scratch`` (float, the
    shape of ``values``; may be ``values`` itself) takes the rounded values instead of a new array."""
    return np.clip(np.rint(values, out=scratch), 0, 255, out=scratch).astype(np.uint8)


_CHUNK = 1 << 18
"""Values converted at a time by `to_uint8` (1 MiB of float32: the scratch stays in the core's cache)."""


def to_uint8(image: np.ndarray) -> np.ndarray:
    """uint8 image(s) from uint8 (returned as is) or float in [0, 1] (x 255 in float32, then
    `quantize`), converted in cache-sized pieces through one scratch buffer
    (an episode's frames are ~100 MB of float32; whole-array temporaries cost more than the math)."""
    image = np.asarray(image)
    if image.dtype == np.uint8:
        return image
    src = np.ascontiguousarray(image, np.float32).reshape(-1)
    out = np.empty(image.shape, np.uint8)
    flat = out.reshape(-1)
    scratch = np.empty(min(_CHUNK, src.size), np.float32)
    for start in range(0, src.size, _CHUNK):
        piece = scratch[:min(_CHUNK, src.size - start)]
        np.multiply(src[start:start + len(piece)], np.float32(255.0), out=piece)
        flat[start:start + len(piece)] = quantize(piece, scratch=piece)
    return out


def to_float(image: np.ndarray) -> np.ndarray:
    """float32 image(s) in [0, 1] from uint8 (/ 255) or float (returned as float32)."""
    image = np.asarray(image)
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    return image.astype(np.float32)
