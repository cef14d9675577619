"""Gripper segmentation in downward frames from a fixed image-space box prompt.

The gripper is rigidly mounted under the body, so in every downward frame it lies inside the
same image box (``compositing.box``, fractions x0, y0, x1, y1 of the image). Backends:

- ``grabcut`` (default): OpenCV GrabCut initialised from the box (outside: background; inside:
  probable foreground), then a morphological open/close and removal of small components.
- ``sam``: segment-anything's ``SamPredictor`` with the box prompt; needs the ``sam`` extra and a
  local checkpoint (``compositing.sam_checkpoint``); nothing is ever downloaded.

Across frames, `check_consistency` compares each mask with the consensus (pixel majority) of
the frames at the same aperture: a rigid gripper at one aperture always covers the same pixels,
so a mask far from the consensus is an outlier; it is flagged and replaced by the consensus.
Masks are boolean [H, W] arrays in image pixels (row = y down, column = x right).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from airvla_synth.compositing.composite import to_uint8
from airvla_synth.compositing.config import CompositingConfig
from airvla_synth.errors import InputError

BACKENDS = ("grabcut", "sam")


def box_pixels(box: Sequence[float], width: int, height: int) -> tuple[int, int, int, int]:
    """Box fractions (x0, y0, x1, y1) -> integer pixel bounds (x0, y0, x1, y1), x1/y1 exclusive."""
    x0, y0, x1, y1 = (float(v) for v in box)
    px0, py0 = int(np.floor(x0 * width)), int(np.floor(y0 * height))
    px1, py1 = int(np.ceil(x1 * width)), int(np.ceil(y1 * height))
    px0, py0 = max(0, min(px0, width - 1)), max(0, min(py0, height - 1))
    px1, py1 = max(px0 + 1, min(px1, width)), max(py0 + 1, min(py1, height))
    return px0, py0, px1, py1


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def clean_mask(mask: np.ndarray, kernel: int, min_component_frac: float) -> np.ndarray:
    """Morphological open then close with a ``kernel`` x ``kernel`` square, then keep the
    connected components (8-connected) of at least ``min_component_frac`` of the largest one."""
    m = np.asarray(mask, bool).astype(np.uint8)
    if kernel > 1:
        k = np.ones((kernel, kernel), np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return m.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= min_component_frac * areas.max()) + 1
    return np.isin(labels, keep)


def grabcut_mask(image: np.ndarray, box: Sequence[float], iterations: int, seed: int = 0) -> np.ndarray:
    """Raw GrabCut foreground (definite + probable) of an RGB image, initialised from ``box``.

    GrabCut needs background samples, so the box must leave part of the image outside it.
    OpenCV's GMM initialisation draws from its global RNG; it is seeded for repeatability.
    """
    img = to_uint8(image)
    h, w = img.shape[:2]
    x0, y0, x1, y1 = box_pixels(box, w, h)
    if (x1 - x0) * (y1 - y0) >= h * w:
        raise InputError(f"the gripper box {list(box)} covers the whole image; GrabCut needs background outside it",
                         field="compositing.box")
    gc = np.zeros((h, w), np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(seed)
    cv2.grabCut(np.ascontiguousarray(img[..., ::-1]), gc, (x0, y0, x1 - x0, y1 - y0), bgd, fgd, iterations,
                cv2.GC_INIT_WITH_RECT)
    return (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)


@functools.lru_cache(maxsize=2)
def sam_predictor(checkpoint: str | None, model_type: str):
    """A segment-anything ``SamPredictor`` from a local checkpoint (cached; CUDA when available).

    Raises InputError naming the missing checkpoint file or the missing package; never downloads.
    """
    if not checkpoint:
        raise InputError("the sam backend needs a local checkpoint file; set compositing.sam_checkpoint",
                         field="compositing.sam_checkpoint")
    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise InputError("SAM checkpoint file not found (it is never downloaded)", path, "compositing.sam_checkpoint")
    try:
        from segment_anything import SamPredictor, sam_model_registry
    except ImportError as exc:
        raise InputError("the sam backend needs the segment-anything package: pip install 'airvla_synth[sam]'",
                         field="compositing.backend") from exc
    if model_type not in sam_model_registry:
        raise InputError(f"unknown SAM model type {model_type!r} (known: {sorted(sam_model_registry)})",
                         field="compositing.sam_model_type")
    import torch

    try:
        model = sam_model_registry[model_type](checkpoint=str(path))
    except Exception as exc:  # noqa: BLE001 - any failure to read the file is bad input
        raise InputError(f"cannot load a {model_type} SAM checkpoint: {exc}", path,
                         "compositing.sam_checkpoint") from exc
    model.to("cuda" if torch.cuda.is_available() else "cpu")
    return SamPredictor(model)


def sam_mask(image: np.ndarray, box: Sequence[float], checkpoint: str | None, model_type: str) -> np.ndarray:
    """SAM foreground for the box prompt (single-mask output) of an RGB image."""
    predictor = sam_predictor(None if checkpoint is None else str(checkpoint), model_type)
    img = to_uint8(image)
    h, w = img.shape[:2]
    x0, y0, x1, y1 = box_pixels(box, w, h)
    predictor.set_image(img)
    masks, _, _ = predictor.predict(box=np.array([x0, y0, x1, y1], dtype=np.float32), multimask_output=False)
    return np.asarray(masks[0], bool)


def segment_gripper(image: np.ndarray, box: Sequence[float], backend: str = "grabcut", *, iterations: int,
                    kernel: int, min_component_frac: float, sam_checkpoint: str | None = None,
                    sam_model_type: str = "vit_b") -> np.ndarray:
    """Boolean gripper mask [H, W] of one RGB frame (uint8, or float in [0, 1]) from the box prompt.

    ``box``: fractions (x0, y0, x1, y1); the mask is cleaned (`clean_mask`) and limited to the box.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an RGB image [H, W, 3], got shape {image.shape}")
    if backend == "grabcut":
        raw = grabcut_mask(image, box, iterations)
    elif backend == "sam":
        raw = sam_mask(image, box, sam_checkpoint, sam_model_type)
    else:
        raise InputError(f"unknown segmentation backend {backend!r} (known: {', '.join(BACKENDS)})",
                         field="compositing.backend")
    h, w = image.shape[:2]
    x0, y0, x1, y1 = box_pixels(box, w, h)
    inside = np.zeros((h, w), bool)
    inside[y0:y1, x0:x1] = True
    return clean_mask(raw & inside, kernel, min_component_frac)


def _scores(masks: np.ndarray, idx: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """IoU of masks[idx] with ``ref``; an empty mask scores 0 (the gripper is always in view)."""
    return np.array([mask_iou(masks[i], ref) if masks[i].any() else 0.0 for i in idx])


@dataclass
class Consistency:
    """Temporal consistency of per-frame masks: ``iou`` [N] of each mask with its group's consensus,
    ``outlier`` [N] (iou < threshold), ``masks`` [N, H, W] with outliers replaced by the consensus,
    ``consensus`` {group label -> [H, W] bool} from the inlier frames."""

    iou: np.ndarray
    outlier: np.ndarray
    masks: np.ndarray
    consensus: dict


def check_consistency(masks: np.ndarray, groups: Sequence | None, threshold: float) -> Consistency:
    """Flag and repair masks that disagree with the consensus of the frames in their group.

    ``groups``: a label per frame (the aperture: a rigid gripper at one aperture covers the same
    pixels in every frame); None puts all frames in one group. The consensus is the pixel majority of
    the group; it is recomputed from the inliers once, then every frame is re-scored against it.
    A group of one frame is its own consensus. An empty mask is always an outlier (the gripper is
    always in view).
    """
    masks = np.asarray(masks, bool)
    n = len(masks)
    labels = np.zeros(n, int) if groups is None else np.asarray(groups)
    iou = np.ones(n)
    outlier = np.zeros(n, bool)
    repaired = masks.copy()
    consensus = {}
    for g in np.unique(labels):
        idx = np.flatnonzero(labels == g)
        ref = masks[idx].mean(axis=0) >= 0.5
        scores = _scores(masks, idx, ref)
        inl = idx[scores >= threshold]
        if 0 < len(inl) < len(idx):
            ref = masks[inl].mean(axis=0) >= 0.5
            scores = _scores(masks, idx, ref)
        key = g.item() if hasattr(g, "item") else g
        consensus[key] = ref
        iou[idx] = scores
        bad = idx[scores < threshold]
        outlier[bad] = True
        repaired[bad] = ref
    return Consistency(iou, outlier, repaired, consensus)


@dataclass
class Segmentation:
    """Masks of a set of frames: ``raw`` [N, H, W] per-frame masks, ``masks`` after the consistency
    repair, and the `Consistency` check."""

    raw: np.ndarray
    masks: np.ndarray
    consistency: Consistency


def segment_frames(images: np.ndarray, config: CompositingConfig, groups: Sequence | None = None,
                   progress: bool = False) -> Segmentation:
    """Segment the gripper in frames [N, H, W, 3] with ``config``'s backend, box and clean-up, then
    check temporal consistency within ``groups`` (a label per frame, e.g. the aperture)."""
    frames = list(images)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="segment gripper", unit="frame")
    raw = np.stack([
        segment_gripper(img, config.box, config.backend, iterations=config.grabcut_iterations,
                        kernel=config.morph_kernel, min_component_frac=config.min_component_frac,
                        sam_checkpoint=config.sam_checkpoint, sam_model_type=config.sam_model_type)
        for img in frames
    ])
    cons = check_consistency(raw, groups, config.consistency_iou)
    return Segmentation(raw, cons.masks, cons)
