"""The gripper appearance library: {aperture -> (patch G_a, mask M_a)} in downward-image pixels.

Built from downward frames with a known gripper aperture (0 closed .. 1 open) and their
gripper masks: frames are binned to the nearest library aperture; per bin, the patch is the
per-pixel median of the frames where the pixel is masked (all of the bin's frames where it
never is), and the mask is the mean of the bin's masks (float in [0, 1], soft where frames
disagree). On disk: ``library.npz`` (arrays ``apertures`` [K], ``patches`` [K, H, W, 3] uint8,
``masks`` [K, H, W] float32, ``info`` JSON text) and one PNG preview per aperture.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from airvla_synth.artifacts import atomic_save_npz
from airvla_synth.errors import InputError
from airvla_synth.figures import save_figure, subplots
from airvla_synth.pixels import quantize, to_uint8

LIBRARY_FILE = "library.npz"


def feather_mask(mask: np.ndarray, feather: float) -> np.ndarray:
    """Mask weights [H, W] float32 in [0, 1] with a soft inner edge ``feather`` px wide.

    A pixel at (chamfer-exact L2) distance d >= 1 px from the nearest pixel with mask 0 keeps
    ``mask * min(1, d / feather)``; ``feather <= 1`` returns the mask unchanged. Zero stays zero.
    """
    m = np.asarray(mask, np.float32)
    if feather <= 1.0:
        return m.copy()
    inside = (m > 0).astype(np.uint8)
    # replicate the border so the image edge is not a mask edge: the gripper leaves the image there
    padded = cv2.copyMakeBorder(inside, 1, 1, 1, 1, cv2.BORDER_REPLICATE)
    d = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return m * np.clip(d / float(feather), 0.0, 1.0)


@dataclass
class GripperLibrary:
    """Gripper appearances sorted by aperture: ``apertures`` [K] ascending in [0, 1], ``patches``
    [K, H, W, 3] uint8 RGB, ``masks`` [K, H, W] float32 in [0, 1]; ``info`` free metadata."""

    apertures: np.ndarray
    patches: np.ndarray
    masks: np.ndarray
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.apertures = np.asarray(self.apertures, np.float64).reshape(-1)
        self.patches = to_uint8(self.patches)
        self.masks = np.asarray(self.masks, np.float32)
        k = len(self.apertures)
        if k == 0:
            raise ValueError("a gripper library needs at least one aperture")
        if self.patches.shape[0] != k or self.masks.shape[0] != k or self.patches.shape[1:3] != self.masks.shape[1:]:
            raise ValueError(f"inconsistent library shapes: apertures {self.apertures.shape}, "
                             f"patches {self.patches.shape}, masks {self.masks.shape}")
        order = np.argsort(self.apertures, kind="stable")
        self.apertures, self.patches, self.masks = self.apertures[order], self.patches[order], self.masks[order]
        self._cache: dict = {}  # resized copies and feathered masks, by size / feather width

    def __len__(self) -> int:
        return len(self.apertures)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the patches, px."""
        return int(self.patches.shape[2]), int(self.patches.shape[1])

    def nearest_index(self, aperture: np.ndarray | float) -> np.ndarray:
        """Index of the nearest library aperture for each aperture (ties go to the smaller one)."""
        a = np.asarray(aperture, float)
        return np.argmin(np.abs(a[..., None] - self.apertures), axis=-1)

    def lookup(self, aperture: float, mode: str = "nearest",
               size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(patch [H, W, 3] uint8, mask [H, W] float32) for one aperture, at ``size`` (w, h) if given."""
        lib = self if size is None else self.resized(*size)
        patches, masks = lib.lookup_batch(np.array([aperture]), mode)
        return patches[0], masks[0]

    def lookup_batch(self, apertures: np.ndarray, mode: str = "nearest") -> tuple[np.ndarray, np.ndarray]:
        """Patches [T, H, W, 3] uint8 and masks [T, H, W] float32 for apertures [T].

        ``nearest``: the closest entry. ``blend``: between the two neighbouring entries a_i <= a <= a_j
        with w = (a - a_i) / (a_j - a_i): M = (1 - w) M_i + w M_j and the patch is the mask-weighted
        mix of the two patches (clamped to the end entries outside their range).
        """
        a = np.asarray(apertures, float).reshape(-1)
        if mode == "nearest":
            idx = self.nearest_index(a)
            return self.patches[idx], self.masks[idx]
        if mode != "blend":
            raise ValueError(f"unknown lookup mode {mode!r} (nearest | blend)")
        if len(self) == 1:
            return self.patches[np.zeros(len(a), int)], self.masks[np.zeros(len(a), int)]
        ac = np.clip(a, self.apertures[0], self.apertures[-1])
        j = np.clip(np.searchsorted(self.apertures, ac, side="right"), 1, len(self) - 1)
        i = j - 1
        w = ((ac - self.apertures[i]) / (self.apertures[j] - self.apertures[i]))[:, None, None]
        mi, mj = self.masks[i] * (1 - w), self.masks[j] * w
        m = mi + mj
        gi, gj = self.patches[i].astype(np.float32), self.patches[j].astype(np.float32)
        with np.errstate(invalid="ignore", divide="ignore"):
            num = mi[..., None] * gi + mj[..., None] * gj
            g = np.where(m[..., None] > 0, num / m[..., None], (1 - w[..., None]) * gi + w[..., None] * gj)
        return quantize(g), m.astype(np.float32)

    def resized(self, width: int, height: int) -> GripperLibrary:
        """The library at another image size (area averaging when shrinking, bilinear when growing)."""
        if (width, height) == self.size:
            return self
        key = ("size", width, height)
        if key not in self._cache:
            self._cache[key] = self._resize(width, height)
        return self._cache[key]

    def feathered(self, feather: float) -> np.ndarray:
        """Masks [K, H, W] with the soft inner edge of `composite.feather_mask` (cached per width)."""
        key = ("feather", float(feather))
        if key not in self._cache:
            self._cache[key] = np.stack([feather_mask(m, feather) for m in self.masks])
        return self._cache[key]

    def _resize(self, width: int, height: int) -> GripperLibrary:
        interp = cv2.INTER_AREA if width <= self.size[0] and height <= self.size[1] else cv2.INTER_LINEAR
        patches = np.stack([cv2.resize(p, (width, height), interpolation=interp) for p in self.patches])
        masks = np.stack([cv2.resize(m, (width, height), interpolation=interp) for m in self.masks])
        return GripperLibrary(self.apertures, patches, np.clip(masks, 0.0, 1.0), dict(self.info))


def bin_apertures(apertures: np.ndarray, bins: Sequence[float]) -> np.ndarray:
    """Index of the nearest bin (library aperture) for each frame's aperture."""
    return np.argmin(np.abs(np.asarray(apertures, float)[:, None] - np.asarray(bins, float)[None]), axis=1)


def build_library(images: np.ndarray, masks: np.ndarray, apertures: np.ndarray, bins: Sequence[float],
                  exclude: np.ndarray | None = None) -> GripperLibrary:
    """Library from frames [N, H, W, 3] (uint8 or float in [0, 1]), gripper masks [N, H, W] (bool or
    float) and their apertures [N]; frames go to the nearest of ``bins``. ``exclude`` [N] bool drops
    frames (e.g. consistency outliers). Bins without frames are left out (listed in ``info``)."""
    images = to_uint8(np.asarray(images))
    masks = np.asarray(masks, np.float32)
    apertures = np.asarray(apertures, float).reshape(-1)
    if not (len(images) == len(masks) == len(apertures)):
        raise ValueError(f"{len(images)} images, {len(masks)} masks, {len(apertures)} apertures")
    keep = np.ones(len(images), bool) if exclude is None else ~np.asarray(exclude, bool)
    which = bin_apertures(apertures, bins)
    out_a, out_p, out_m, counts, empty = [], [], [], [], []
    for b, a in enumerate(bins):
        idx = np.flatnonzero((which == b) & keep)
        if len(idx) == 0:
            empty.append(float(a))
            continue
        imgs = images[idx].astype(np.float32)
        ms = masks[idx]
        masked = np.where((ms >= 0.5)[..., None], imgs, np.nan)
        with warnings.catch_warnings():  # all-NaN pixels (never masked) are filled below
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(masked, axis=0)
        patch = np.where(np.isnan(med), np.median(imgs, axis=0), med)
        out_a.append(float(a))
        out_p.append(patch)
        out_m.append(ms.mean(axis=0))
        counts.append(len(idx))
    if not out_a:
        raise ValueError("no frames left to build a gripper library from")
    info = {"frames_per_aperture": dict(zip([f"{a:g}" for a in out_a], counts, strict=True)), "empty_bins": empty}
    return GripperLibrary(np.array(out_a), quantize(np.stack(out_p)),
                          np.stack(out_m), info)


def _write_preview(path: Path, patch: np.ndarray, mask: np.ndarray, title: str) -> Path:
    checker = ((np.indices(mask.shape) // max(2, mask.shape[0] // 16)).sum(axis=0) % 2)[..., None]
    bg = np.where(checker, 0.8, 0.55) * np.array([1.0, 0.6, 1.0])
    over = mask[..., None] * patch / 255.0 + (1 - mask[..., None]) * bg
    fig, axes = subplots(1, 3, figsize=(7.5, 2.8), dpi=100)
    for ax, img, name in zip(axes, (patch, mask, over), ("patch G_a", "mask M_a", "G_a over checkerboard"),
                             strict=True):
        ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=1 if img.ndim == 2 else None,
                  interpolation="nearest")
        ax.set_title(name, fontsize=9)
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, tight=True)


def preview_name(aperture: float) -> str:
    return f"preview_aperture_{aperture:.3f}.png"


def save_library(library: GripperLibrary, out_dir: str | Path, previews: bool = True) -> Path:
    """Write ``out_dir/library.npz`` and (``previews``) a PNG per aperture, each file atomically."""
    out_dir = Path(out_dir)
    path = atomic_save_npz(out_dir / LIBRARY_FILE, apertures=library.apertures, patches=library.patches,
                           masks=library.masks, info=np.array(json.dumps(library.info)))
    if previews:
        for a, p, m in zip(library.apertures, library.patches, library.masks, strict=True):
            title = f"gripper aperture {a:.3f} (0 closed, 1 open), {library.size[0]}x{library.size[1]} px"
            _write_preview(out_dir / preview_name(a), p, m, title)
    return path


def load_library(path: str | Path) -> GripperLibrary:
    """Read a library from ``library.npz`` or the folder holding it; InputError naming a missing/bad file."""
    path = Path(path)
    if path.is_dir():
        path = path / LIBRARY_FILE
    if not path.is_file():
        raise InputError("gripper library not found (run `airvla-synth gripper-library`)", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            info = json.loads(str(z["info"])) if "info" in z.files else {}
            return GripperLibrary(z["apertures"], z["patches"], z["masks"], info)
    except (KeyError, ValueError, OSError) as exc:
        raise InputError(f"not a gripper library: {exc}", path) from exc
