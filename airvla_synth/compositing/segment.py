"""Gripper segmentation in downward frames from a fixed image-space box prompt.

The gripper is rigidly mounted under the body, so in every downward frame it lies inside the
same image box (``compositing.box``, fractions x0, y0, x1, y1 of the image). Backends:

- ``grabcut`` (default): OpenCV GrabCut initialised from the box (outside: background; inside:
  probable foreground) or, over several frames at one aperture, from the box plus a temporal prior
  (`temporal_prior`: the gripper is static in the image while the world moves), then a
  morphological opening, enclosed holes filled and small components removed (`clean_mask`).
- ``sam``: segment-anything's ``SamPredictor`` with the box prompt; needs the ``sam`` extra and a
  local checkpoint (``compositing.sam_checkpoint``); nothing is ever downloaded.

Across frames, `check_consistency` compares each mask with the consensus (pixel majority) of
the frames at the same aperture: a rigid gripper at one aperture always covers the same pixels,
so blobs the consensus does not share are dropped, and a mask far from the consensus is an
outlier; it is flagged and replaced by the consensus.
Masks are boolean [H, W] arrays in image pixels (row = y down, column = x right).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from airvla_synth.compositing.config import CompositingConfig
from airvla_synth.errors import InputError
from airvla_synth.pixels import to_uint8

BACKENDS = ("grabcut", "sam")
CROP_MARGIN = 0.15
"""GrabCut runs on the box plus a ring of this fraction of the image side around it."""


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


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` with its enclosed holes filled: background regions (4-connected) that do not touch
    the image border. The gap between open fingers reaches the border and stays open."""
    m = np.asarray(mask, bool)
    n, labels = cv2.connectedComponents((~m).astype(np.uint8), connectivity=4)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    holes = ~m & ~np.isin(labels, border)
    return m | holes


def clean_mask(mask: np.ndarray, kernel: int, min_component_frac: float) -> np.ndarray:
    """Morphological opening with a ``kernel`` x ``kernel`` square (removes specks and hairlines),
    enclosed holes filled (`fill_holes`; a closing would also bridge the gap between nearly closed
    fingers), then only the connected components (8-connected) of at least ``min_component_frac``
    of the largest one are kept."""
    m = np.asarray(mask, bool).astype(np.uint8)
    if kernel > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((kernel, kernel), np.uint8))
    m = fill_holes(m.astype(bool)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return m.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= min_component_frac * areas.max()) + 1
    return np.isin(labels, keep)


def temporal_prior(images: np.ndarray, box: Sequence[float], min_frames: int = 3) -> np.ndarray | None:
    """Per-pixel gripper prior [H, W] in [0, 1] from frames [N, H, W, 3] at one aperture, or None.

    The gripper is rigid in the downward image while the world moves under it, so at a pixel with
    gripper coverage alpha the colour is I_k = alpha g + (1 - alpha) B_k: its spread over the frames
    is (1 - alpha) times the background's. With s the rms colour deviation from the per-pixel median
    and s_bg the median of s outside the box (pure background), the prior is clip(1 - s / s_bg, 0, 1).
    None when there are fewer than ``min_frames`` frames or the background barely changes (s_bg < 0.02).
    """
    if len(images) < min_frames:
        return None
    imgs = np.asarray(images)
    imgs = imgs.astype(np.float32) / 255.0 if imgs.dtype == np.uint8 else imgs.astype(np.float32)
    med = np.median(imgs, axis=0)
    spread = np.sqrt(((imgs - med) ** 2).mean(axis=0).sum(axis=-1))
    h, w = spread.shape
    x0, y0, x1, y1 = box_pixels(box, w, h)
    outside = np.ones((h, w), bool)
    outside[y0:y1, x0:x1] = False
    s_bg = float(np.median(spread[outside]))
    if s_bg < 0.02:
        return None
    return np.clip(1.0 - spread / s_bg, 0.0, 1.0)


def grabcut_mask(image: np.ndarray, box: Sequence[float], iterations: int, prior: np.ndarray | None = None,
                 sure: float = 0.75, seed: int = 0) -> np.ndarray:
    """Raw GrabCut foreground (definite + probable) of an RGB image, initialised from ``box``.

    Without a ``prior``: GC_INIT_WITH_RECT (outside the box: background, inside: probable gripper).
    With a prior [H, W] in [0, 1] (`temporal_prior`): GC_INIT_WITH_MASK, outside the box and prior
    < 1 - ``sure`` background, prior > ``sure`` gripper, between probable gripper / probable background
    by prior >= 0.5; GrabCut then decides the uncertain band by colour. GrabCut needs background
    samples, so the box must leave part of the image outside it. OpenCV's GMM initialisation draws
    from its global RNG; it is seeded for repeatability.
    """
    img = to_uint8(image)
    h, w = img.shape[:2]
    x0, y0, x1, y1 = box_pixels(box, w, h)
    if (x1 - x0) * (y1 - y0) >= h * w:
        raise InputError(f"the gripper box {list(box)} covers the whole image; GrabCut needs background outside it",
                         field="compositing.box")
    # work on the box plus a background ring (CROP_MARGIN of the image side): everything further out
    # is sure background either way, and the nearby background is the one GrabCut must tell apart
    m = max(4, int(round(CROP_MARGIN * min(h, w))))
    cx0, cy0, cx1, cy1 = max(0, x0 - m), max(0, y0 - m), min(w, x1 + m), min(h, y1 + m)
    if (cx1 - cx0) * (cy1 - cy0) <= (x1 - x0) * (y1 - y0):  # the box reaches every edge: no ring
        cx0, cy0, cx1, cy1 = 0, 0, w, h
    bgr = np.ascontiguousarray(img[cy0:cy1, cx0:cx1, ::-1])
    bx0, by0, bx1, by1 = x0 - cx0, y0 - cy0, x1 - cx0, y1 - cy0
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(seed)
    gc = np.zeros(bgr.shape[:2], np.uint8)
    out = np.zeros((h, w), bool)
    if prior is not None:
        p = np.asarray(prior, np.float32)
        gc[:] = cv2.GC_BGD
        inside = gc[by0:by1, bx0:bx1]
        pb = p[y0:y1, x0:x1]
        inside[:] = np.where(pb >= 0.5, cv2.GC_PR_FGD, cv2.GC_PR_BGD)
        inside[pb > sure] = cv2.GC_FGD
        inside[pb < 1.0 - sure] = cv2.GC_BGD
        if np.any((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)) and np.any(gc == cv2.GC_BGD):
            cv2.grabCut(bgr, gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
            out[cy0:cy1, cx0:cx1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
            return out
        gc[:] = 0  # an empty prior carries no gripper: fall back to the box alone
    cv2.grabCut(bgr, gc, (bx0, by0, bx1 - bx0, by1 - by0), bgd, fgd, iterations, cv2.GC_INIT_WITH_RECT)
    out[cy0:cy1, cx0:cx1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return out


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
        from segment_anything import (  # lazy: segment-anything is optional (the [sam] extra)
            SamPredictor,
            sam_model_registry,
        )
    except ImportError as exc:
        raise InputError("the sam backend needs the segment-anything package: pip install 'airvla_synth[sam]'",
                         field="compositing.backend") from exc
    if model_type not in sam_model_registry:
        raise InputError(f"unknown SAM model type {model_type!r} (known: {sorted(sam_model_registry)})",
                         field="compositing.sam_model_type")
    import torch  # lazy: torch is slow to import and only this path needs it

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
                    kernel: int, min_component_frac: float, prior: np.ndarray | None = None, prior_sure: float = 0.75,
                    sam_checkpoint: str | None = None, sam_model_type: str = "vit_b") -> np.ndarray:
    """Boolean gripper mask [H, W] of one RGB frame (uint8, or float in [0, 1]) from the box prompt.

    ``box``: fractions (x0, y0, x1, y1); ``prior``: an optional `temporal_prior` for GrabCut (the SAM
    backend uses the box only). The mask is cleaned (`clean_mask`) and limited to the box.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an RGB image [H, W, 3], got shape {image.shape}")
    if backend == "grabcut":
        raw = grabcut_mask(image, box, iterations, prior, prior_sure)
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


def prune_components(mask: np.ndarray, reference: np.ndarray, min_overlap: float = 0.5) -> np.ndarray:
    """``mask`` without its 8-connected components that lie mostly (more than 1 - ``min_overlap`` of
    their pixels) outside ``reference``: a blob that the other frames of the group do not share."""
    m = np.asarray(mask, bool)
    n, labels = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    if n <= 2:
        return m
    ref = np.asarray(reference, bool)
    inside = np.bincount(labels[ref], minlength=n) / np.maximum(np.bincount(labels.ravel(), minlength=n), 1)
    keep = np.flatnonzero(inside >= min_overlap)
    return np.isin(labels, keep[keep > 0])


def check_consistency(masks: np.ndarray, groups: Sequence | None, threshold: float,
                      prune: bool = True) -> Consistency:
    """Flag and repair masks that disagree with the consensus of the frames in their group.

    ``groups``: a label per frame (the aperture: a rigid gripper at one aperture covers the same
    pixels in every frame); None puts all frames in one group. The consensus is the pixel majority of
    the group; it is recomputed from the inliers once. With ``prune`` (groups of 3 or more frames),
    each mask first loses the components the consensus does not share (`prune_components`). Then every
    frame is scored (IoU) against the consensus; below ``threshold`` it is an outlier and replaced by
    the consensus. A group of one frame is its own consensus. An empty mask is always an outlier (the
    gripper is always in view).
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
        if prune and len(idx) >= 3:
            for i in idx:
                repaired[i] = prune_components(masks[i], ref)
        scores = _scores(repaired, idx, ref)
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
    repair, the `Consistency` check and the temporal ``priors`` used {group label -> [H, W] or None}."""

    raw: np.ndarray
    masks: np.ndarray
    consistency: Consistency
    priors: dict


def segment_frames(images: np.ndarray, config: CompositingConfig, groups: Sequence | None = None,
                   progress: bool = False) -> Segmentation:
    """Segment the gripper in frames [N, H, W, 3] with ``config``'s backend, box and clean-up, then
    check temporal consistency within ``groups`` (a label per frame, e.g. the aperture bin).

    With ``config.temporal_prior`` (GrabCut only), each group of at least 3 frames gets a
    `temporal_prior` that initialises GrabCut; smaller groups use the box alone.
    """
    images = np.asarray(images)
    labels = np.zeros(len(images), int) if groups is None else np.asarray(groups)
    priors: dict = {}
    for g in np.unique(labels):
        key = g.item() if hasattr(g, "item") else g
        use = config.temporal_prior and config.backend == "grabcut"
        priors[key] = temporal_prior(images[labels == g], config.box) if use else None
    frames = range(len(images))
    if progress:

        frames = tqdm(frames, desc="segment gripper", unit="frame")
    raw = np.stack([
        segment_gripper(images[k], config.box, config.backend, iterations=config.grabcut_iterations,
                        kernel=config.morph_kernel, min_component_frac=config.min_component_frac,
                        prior=priors[labels[k].item() if hasattr(labels[k], "item") else labels[k]],
                        prior_sure=config.prior_sure, sam_checkpoint=config.sam_checkpoint,
                        sam_model_type=config.sam_model_type)
        for k in frames
    ])
    cons = check_consistency(raw, labels, config.consistency_iou)
    return Segmentation(raw, cons.masks, cons, priors)


def segmentation_scores(seg: Segmentation, apertures: np.ndarray, backgrounds: Sequence[str],
                        truth: np.ndarray | None, box: Sequence[float]) -> tuple[list[dict], dict]:
    """How good ``seg``'s masks are, as JSON values: one row per frame (aperture, background, IoU with its
    group's consensus, outlier; with ``truth`` [N, H, W] the IoU of the raw and repaired masks against it)
    and, with ``truth``, the totals: mean / min IoU (raw and repaired), frames with IoU >= 0.9 and
    ``truth_outside_box``, the share of the true gripper pixels outside the ``box`` prompt (fractions x0, y0,
    x1, y1: the prompt must hold the gripper). ``truth`` None: the totals are empty."""
    per_frame = []
    for k in range(len(seg.masks)):
        row = {"frame": k, "aperture": float(apertures[k]), "background": backgrounds[k],
               "consistency_iou": float(seg.consistency.iou[k]), "outlier": bool(seg.consistency.outlier[k])}
        if truth is not None:
            row["iou_raw"] = mask_iou(seg.raw[k], truth[k])
            row["iou"] = mask_iou(seg.masks[k], truth[k])
        per_frame.append(row)
    if truth is None:
        return per_frame, {}
    height, width = truth.shape[1:3]
    x0, y0, x1, y1 = box_pixels(box, width, height)
    inside = np.zeros((height, width), bool)
    inside[y0:y1, x0:x1] = True
    ious = np.array([r["iou"] for r in per_frame])
    raw = np.array([r["iou_raw"] for r in per_frame])
    return per_frame, {"truth_outside_box": float((truth & ~inside).sum() / max(1, truth.sum())),
                       "iou_mean": float(ious.mean()), "iou_min": float(ious.min()),
                       "iou_raw_mean": float(raw.mean()), "iou_raw_min": float(raw.min()),
                       "frames_iou_ge_0.9": int((ious >= 0.9).sum())}
