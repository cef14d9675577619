"""Compositing speed: milliseconds per frame of the gripper composite and of segmentation.

Rows: `composite_episode` (vectorised over the episode) against a per-frame loop of
`GripperLibrary.lookup` + `composite` (the baseline, measured in the same run), at 64 and 256 px,
hard and feathered edges; `segment_frames` (temporal prior, GrabCut, clean-up, consistency check)
per frame against GrabCut from the box alone. Frames are synthetic (a gripper-shaped patch over a textured
floor) so the bench needs no scene or renderer.

    .venv/bin/python bench/compositing.py [--quick]
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import mean_ms  # bench/timing.py

from airvla_synth.compositing.composite import composite, composite_episode
from airvla_synth.compositing.library import GripperLibrary
from airvla_synth.compositing.segment import grabcut_mask, segment_frames
from airvla_synth.config import load_config


def synthetic_frames(n: int, res: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames [n, res, res, 3] uint8 with two dark fingers in the lower middle, masks, apertures."""
    yy, xx = np.mgrid[0:res, 0:res] / res
    apertures = np.linspace(0.0, 1.0, n)
    images = np.empty((n, res, res, 3), np.uint8)
    masks = np.zeros((n, res, res), bool)
    for k, a in enumerate(apertures):
        base = rng.uniform(0.3, 0.9, 3)
        tex = 0.08 * np.sin(2 * np.pi * (xx * rng.uniform(2, 6) + yy * rng.uniform(2, 6)))[..., None]
        img = np.clip(base + tex + rng.normal(0, 0.02, (res, res, 3)), 0, 1)
        gap = 0.03 + 0.07 * a
        fingers = (yy > 0.72) & (np.abs(np.abs(xx - 0.5) - gap - 0.04) < 0.04)
        bridge = (yy > 0.88) & (np.abs(xx - 0.5) < gap + 0.08)
        masks[k] = fingers | bridge
        img[masks[k]] = (0.12, 0.12, 0.14)
        images[k] = np.rint(img * 255)
    return images, masks, apertures




def composite_rows(res: int, T: int, reps: int, feather: float, rng: np.random.Generator) -> list[tuple]:
    """Composite ms/frame at ``res`` px: per-frame loop (baseline) vs `composite_episode`."""
    imgs, masks, aps = synthetic_frames(8, res, rng)
    lib = GripperLibrary(aps, imgs, masks.astype(np.float32))
    renders = rng.integers(0, 256, (T, res, res, 3), dtype=np.uint8)
    ap = rng.uniform(0, 1, T)

    def loop() -> np.ndarray:
        return np.stack([composite(r, *lib.lookup(a)) for r, a in zip(renders, ap, strict=True)])

    base = mean_ms(loop, reps) / T
    rows = [(f"per-frame loop (baseline) {res}px", base, 1.0)]
    for f in (0.0, feather):
        ms = mean_ms(lambda f=f: composite_episode(renders, ap, lib, feather=f), reps) / T
        rows.append((f"composite_episode {res}px feather={f:g}", ms, base / ms))
    return rows


def segmentation_rows(res: int, n: int, cfg, rng: np.random.Generator) -> list[tuple]:
    """Segmentation ms/frame at ``res`` px: GrabCut from the box (baseline) vs `segment_frames`
    (temporal prior, clean-up, consistency) over ``n`` frames in groups of 4 per aperture."""
    imgs, _, _ = synthetic_frames(n, res, rng)
    groups = np.arange(n) // 4

    def box_only() -> list:
        return [grabcut_mask(i, cfg.box, cfg.grabcut_iterations) for i in imgs]

    raw = mean_ms(box_only, 1) / n
    full = mean_ms(lambda: segment_frames(imgs, cfg, groups), 1) / n
    return [(f"grabcut from the box (baseline) {res}px", raw, 1.0),
            (f"segment_frames {res}px (prior + clean-up + check)", full, raw / full)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames and repetitions")
    args = parser.parse_args()
    cfg = load_config(None).compositing
    rng = np.random.default_rng(0)
    T, reps, n_seg = (10, 2, 4) if args.quick else (50, 5, 12)
    rows = []
    for res in (64, 256):
        rows += composite_rows(res, T, reps, cfg.feather_px, rng)
        rows += segmentation_rows(res, n_seg, cfg, rng)
    width = max(len(r[0]) for r in rows)
    print(f"{'case':<{width}}  {'ms/frame':>9}  {'speed vs baseline':>17}")
    for name, ms, ratio in rows:
        print(f"{name:<{width}}  {ms:9.3f}  {ratio:17.2f}")


if __name__ == "__main__":
    main()
