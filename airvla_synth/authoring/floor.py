"""The floor plane of a room, fitted to its points (COLMAP points or splat centres), and what it says
about the frame they are in.

The world frame is the mocap frame, z up (`docs/conventions.md`), so a correctly aligned room has a
level floor: its normal along +z. A floor tilted by a few degrees means a poor alignment; a floor at
90 deg from +z almost always means a mocap system with another axis convention (y up is common),
whose poses were taken as z-up ones.

`fit_floor` searches the lowest dense layer of points along an ``up`` direction that is *not* assumed
to be +z: the capture's own mocap attitudes say where up is (`up_from_body_poses`: a vehicle or
capture rig is mostly carried upright, its body z axis up), so a y-up capture shows its floor at
90 deg from +z instead of a wall passing for a level floor. Without a capture the direction is +z and
only a tilt short of a swapped axis is visible. RANSAC over plane candidates whose normal is within
`MAX_PRIOR_ANGLE_DEG` of ``up`` among the lowest `LOWEST_FRACTION` of the points, then a least-squares
refit on the inliers among all points. With ``layer_m``, a last refit weighs every point by Tukey's biweight
of its distance to the plane (scale ``layer_m``), iterated: the centre of a floor *layer* thicker than the
inlier distance, the same plane whichever slab of the layer RANSAC picked. A short splat training spreads its
floor Gaussians over ~30 cm in height (ci_tiny); there RANSAC's 3 cm slab with the most points moves with
its random seed (one splat: heights -0.06 to +0.05 m, tilts up to 20 deg over 100 seeds), the layer's centre
does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOWEST_FRACTION = 0.35
"""Fraction of the points (lowest along ``up``) the RANSAC candidates are drawn from."""
MAX_PRIOR_ANGLE_DEG = 45.0
"""A floor candidate's normal is within this of the ``up`` direction."""
RANSAC_ITERATIONS = 400
LAYER_ITERATIONS = 50
"""``layer_m`` refit: reweighting rounds at most (it stops once the plane moves less than 1e-9)."""
MAX_POINTS = 200_000
"""Points used at most (a seeded random subset beyond)."""


@dataclass(frozen=True)
class FloorFit:
    """A floor plane ``normal . p = offset`` (world metres; ``normal`` unit, pointing up, away from
    the room's underside), with ``tilt_deg`` (angle of the normal from world +z), ``height_m``
    (z of the plane above the points' horizontal centroid), ``inliers`` of ``points`` points used,
    ``rms_m`` (RMS distance of the inliers to the plane), and ``up_prior`` (the direction searched)."""

    normal: np.ndarray
    offset: float
    tilt_deg: float
    height_m: float
    inliers: int
    points: int
    rms_m: float
    up_prior: np.ndarray

    def describe(self) -> str:
        n = self.normal
        height = f"z = {self.height_m:.3f} m, " if abs(n[2]) > 0.5 else ""
        return (f"floor normal ({n[0]:+.3f}, {n[1]:+.3f}, {n[2]:+.3f}), {self.tilt_deg:.1f} deg from +z, {height}"
                f"{self.inliers}/{self.points} inlier points, RMS {1000 * self.rms_m:.1f} mm")

    def likely_axis_swap(self) -> str | None:
        """A name for the world axis the floor's normal lies along when that is x or y (a swapped axis
        convention, e.g. "y up"), else None."""
        k = int(np.argmax(np.abs(self.normal)))
        if k == 2 or abs(self.normal[k]) < np.cos(np.deg2rad(20.0)):
            return None
        return f"{'+' if self.normal[k] > 0 else '-'}{'xy'[k]} up"


def up_from_body_poses(T_WB: np.ndarray) -> np.ndarray:
    """Mean body z axis in the world of body poses T_WB [N, 4, 4]: where "up" is according to a capture's
    mocap (the vehicle or rig is carried mostly upright, body FLU), unit [3]."""
    z = np.asarray(T_WB, dtype=float)[..., :3, 2]
    m = z.reshape(-1, 3).mean(axis=0)
    return m / max(np.linalg.norm(m), 1e-12)


def _plane_through(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    n = np.cross(p[1] - p[0], p[2] - p[0])
    norm = np.linalg.norm(n)
    if norm < 1e-9:
        return None
    n = n / norm
    return n, float(n @ p[0])


def _least_squares_plane(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    c = (w[:, None] * p).sum(0) / w.sum()
    _, _, vt = np.linalg.svd((p - c) * np.sqrt(w)[:, None], full_matrices=False)
    n = vt[-1]
    return n, float(n @ c)


def _layer_refit(p: np.ndarray, w: np.ndarray, n: np.ndarray, off: float, u: np.ndarray,
                 layer_m: float) -> tuple[np.ndarray, float]:
    """Iteratively reweighted least squares from the plane (n, off): weights ``w`` x Tukey's biweight
    (1 - (d / layer_m)^2)^2 of each point's distance d to the current plane (0 beyond ``layer_m``)."""
    for _ in range(LAYER_ITERATIONS):
        d = p @ n - off
        ww = w * np.clip(1.0 - (d / layer_m) ** 2, 0.0, None) ** 2
        keep = ww > 0
        if keep.sum() < 3:
            break
        n_new, off_new = _least_squares_plane(p[keep], ww[keep])
        if n_new @ u < 0:
            n_new, off_new = -n_new, -off_new
        moved = np.abs(n_new - n).max() + abs(off_new - off)
        n, off = n_new, off_new
        if moved < 1e-9:
            break
    return n, off


def fit_floor(points: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0), weights: np.ndarray | None = None,
              inlier_m: float = 0.03, seed: int = 0, layer_m: float | None = None) -> FloorFit:
    """The floor plane of ``points`` [N, 3] (world metres), searched below the others along ``up``.

    ``weights`` [N] (e.g. splat opacities) weight the refit; ``inlier_m`` is the RANSAC inlier distance;
    ``layer_m`` (m, or None: no such refit) the scale of the last, biweight refit (the module doc): the
    centre of a floor layer up to about twice that thick. Raises ValueError when there are too few points
    or no plane is found."""
    if layer_m is not None and not layer_m > 0:
        raise ValueError(f"layer_m must be > 0, got {layer_m}")
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    keep = np.all(np.isfinite(p), axis=1) & np.isfinite(w) & (w > 0)
    p, w = p[keep], w[keep]
    if len(p) < 30:
        raise ValueError(f"only {len(p)} points: too few to fit a floor")
    rng = np.random.default_rng(seed)
    if len(p) > MAX_POINTS:
        pick = rng.choice(len(p), MAX_POINTS, replace=False)
        p, w = p[pick], w[pick]
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    h = p @ u
    low = p[h <= np.quantile(h, LOWEST_FRACTION)]
    cos_max = np.cos(np.deg2rad(MAX_PRIOR_ANGLE_DEG))
    best: tuple[int, float, np.ndarray, float] | None = None
    for _ in range(RANSAC_ITERATIONS):
        plane = _plane_through(low[rng.choice(len(low), 3, replace=False)])
        if plane is None:
            continue
        n, off = plane
        if n @ u < 0:
            n, off = -n, -off
        if n @ u < cos_max:
            continue
        count = int((np.abs(low @ n - off) < inlier_m).sum())
        # more inliers wins; between planes as good, the lower one (a floor, not a low shelf)
        if best is None or count > best[0] or (count == best[0] and off < best[1]):
            best = (count, off, n, off)
    if best is None or best[0] < 10:
        raise ValueError("no floor plane found among the lowest points")
    n, off = best[2], best[3]
    for _ in range(3):  # refit on the inliers among all points (a tilted floor extends beyond the lowest layer)
        inl = np.abs(p @ n - off) < inlier_m
        n, off = _least_squares_plane(p[inl], w[inl])
        if n @ u < 0:
            n, off = -n, -off
    if layer_m is not None:
        n, off = _layer_refit(p, w, n, off, u, layer_m)
    inl = np.abs(p @ n - off) < inlier_m
    rms = float(np.sqrt(np.mean((p[inl] @ n - off) ** 2)))
    tilt = float(np.degrees(np.arccos(np.clip(n[2], -1.0, 1.0))))
    cxy = p[:, :2].mean(axis=0)
    height = (off - n[0] * cxy[0] - n[1] * cxy[1]) / n[2] if abs(n[2]) > 1e-6 else float("nan")
    return FloorFit(normal=n, offset=off, tilt_deg=tilt, height_m=float(height), inliers=int(inl.sum()),
                    points=len(p), rms_m=rms, up_prior=u)
