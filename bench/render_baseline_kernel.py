"""FROZEN copy of the cpu renderer kernel before issue 13 (`airvla_synth/render/cpu.py` at commit bf9ee53),
kept only so `bench/render.py` can time the old kernel against the new one in the same run. Do not
edit or import it from the package; it is not maintained (bug fixes go to `airvla_synth/render/cpu.py`).

The original docstring follows.

Fast CPU 3DGS renderer: numba kernels, tiles rendered in parallel.

Pipeline per camera (all in numba, ``cache=True`` so only the very first run compiles):

1. `_preprocess` (prange over Gaussians): world->camera, near-plane cull, EWA 2D covariance
   with the clamped perspective Jacobian and the 0.3 px low-pass, conic, SH colour of the view
   direction, and the pixel rectangle of the exact 1/255 ellipse (``q <= 2 ln(255 o)``).
2. `_bin` : Gaussians in depth order (stable argsort) are appended to the 16x16 tiles their
   rectangle overlaps (a counting sort, so each tile's list is already front to back).
3. `_rasterize` (prange over tiles): per Gaussian, only the pixels of the tile inside its
   1/255 ellipse box are visited; exp(-q/2) over that box is advanced by exact multiplicative
   recurrences (q is quadratic in row and column), so a Gaussian-tile pair costs three exp calls
   and no per-pixel transcendental; per-pixel early stop at T < 1e-4; a tile stops when all its
   pixels have stopped.

The forward model and constants are those of `airvla_synth.render.api` (see
`render_model`); the numba code reads them as compile-time constants.
`prepare` computes the per-splat data that does not depend on the camera (3D covariances,
contiguous float32 arrays) once, so `render_prepared` over many cameras reuses it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange

from airvla_synth.render import model as rm
from airvla_synth.render.sh import SH_C0, SH_C1, SH_C2, SH_C3
from airvla_synth.splats.gaussians import Gaussians

_NEAR = rm.NEAR_PLANE
_MARGIN = rm.FOV_CLAMP_MARGIN
_EPS2D = rm.LOWPASS_EPS2D
_AMAX = rm.ALPHA_MAX
_AMIN = rm.ALPHA_MIN
_LOG_AMIN = math.log(rm.ALPHA_MIN)
_TMIN = rm.T_MIN
_DMIN = rm.DEPTH_ALPHA_MIN
_TILE = rm.TILE
_C0 = SH_C0
_C1 = SH_C1
_C2 = SH_C2
_C3 = SH_C3


@dataclass
class Prepared:
    """Camera-independent per-splat arrays: means [N, 3], cov3d [N, 6] (xx xy xz yy yz zz,
    world, m^2), opacities [N], sh [N, K, 3] (float32, contiguous) and the SH degree."""

    means: np.ndarray
    cov3d: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    sh_degree: int


@njit(parallel=True, cache=True)
def _cov3d(quats, scales, out):
    """out[n] = upper triangle (xx xy xz yy yz zz) of R S S^T R^T; R from the normalised (w, x, y, z)
    quaternion with the formula of `airvla_synth.geometry.quat_to_rotmat` (checked in the tests)."""
    for n in prange(quats.shape[0]):
        w, x, y, z = quats[n, 0], quats[n, 1], quats[n, 2], quats[n, 3]
        nrm = math.sqrt(w * w + x * x + y * y + z * z)
        if nrm > 0.0:
            w, x, y, z = w / nrm, x / nrm, y / nrm, z / nrm
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        sx, sy, sz = scales[n, 0] * scales[n, 0], scales[n, 1] * scales[n, 1], scales[n, 2] * scales[n, 2]
        out[n, 0] = r00 * r00 * sx + r01 * r01 * sy + r02 * r02 * sz
        out[n, 1] = r00 * r10 * sx + r01 * r11 * sy + r02 * r12 * sz
        out[n, 2] = r00 * r20 * sx + r01 * r21 * sy + r02 * r22 * sz
        out[n, 3] = r10 * r10 * sx + r11 * r11 * sy + r12 * r12 * sz
        out[n, 4] = r10 * r20 * sx + r11 * r21 * sy + r12 * r22 * sz
        out[n, 5] = r20 * r20 * sx + r21 * r21 * sy + r22 * r22 * sz


def prepare(g: Gaussians) -> Prepared:
    """3D covariances Sigma = R S S^T R^T (world) and contiguous float32 copies, done once per splat."""
    quats = np.ascontiguousarray(g.quats, np.float64)
    scales = np.ascontiguousarray(g.scales, np.float64)
    cov = np.empty((len(g), 6), np.float32)
    _cov3d(quats, scales, cov)
    return Prepared(np.ascontiguousarray(g.means, np.float32), cov,
                    np.ascontiguousarray(g.opacities, np.float32), np.ascontiguousarray(g.sh, np.float32),
                    g.sh_degree)


@njit(cache=True, inline="always")
def _sh_channel(sh, g, ch, deg, x, y, z):
    r = _C0 * sh[g, 0, ch]
    if deg > 0:
        r += -_C1 * y * sh[g, 1, ch] + _C1 * z * sh[g, 2, ch] - _C1 * x * sh[g, 3, ch]
        if deg > 1:
            xx, yy, zz = x * x, y * y, z * z
            r += (_C2[0] * x * y * sh[g, 4, ch] + _C2[1] * y * z * sh[g, 5, ch]
                  + _C2[2] * (2.0 * zz - xx - yy) * sh[g, 6, ch] + _C2[3] * x * z * sh[g, 7, ch]
                  + _C2[4] * (xx - yy) * sh[g, 8, ch])
            if deg > 2:
                r += (_C3[0] * y * (3.0 * xx - yy) * sh[g, 9, ch] + _C3[1] * x * y * z * sh[g, 10, ch]
                      + _C3[2] * y * (4.0 * zz - xx - yy) * sh[g, 11, ch]
                      + _C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[g, 12, ch]
                      + _C3[4] * x * (4.0 * zz - xx - yy) * sh[g, 13, ch] + _C3[5] * z * (xx - yy) * sh[g, 14, ch]
                      + _C3[6] * x * (xx - 3.0 * yy) * sh[g, 15, ch])
    return max(r + 0.5, 0.0)


@njit(parallel=True, cache=True)
def _preprocess(means, cov3d, opac, sh, deg, R, t, campos, fx, fy, cx, cy, W, H,
                uv, conic, steps, depth, rgb, rect, valid):
    """Per-Gaussian screen quantities; ``rect`` = inclusive pixel box (j0, j1, i0, i1); ``steps`` =
    exp(-conic) (the recurrence factors of `_rasterize`)."""
    n = means.shape[0]
    tan_x = 0.5 * W / fx
    tan_y = 0.5 * H / fy
    lxp = (W - cx) / fx + _MARGIN * tan_x
    lxn = cx / fx + _MARGIN * tan_x
    lyp = (H - cy) / fy + _MARGIN * tan_y
    lyn = cy / fy + _MARGIN * tan_y
    for g in prange(n):
        valid[g] = False
        o = opac[g]
        if not (o >= _AMIN):
            continue
        mx, my, mz = means[g, 0], means[g, 1], means[g, 2]
        x = R[0, 0] * mx + R[0, 1] * my + R[0, 2] * mz + t[0]
        y = R[1, 0] * mx + R[1, 1] * my + R[1, 2] * mz + t[1]
        z = R[2, 0] * mx + R[2, 1] * my + R[2, 2] * mz + t[2]
        if not (z > _NEAR):
            continue
        tx = z * min(max(x / z, -lxn), lxp)
        ty = z * min(max(y / z, -lyn), lyp)
        j00, j02 = fx / z, -fx * tx / (z * z)
        j11, j12 = fy / z, -fy * ty / (z * z)
        # T = J W (2x3)
        a0 = j00 * R[0, 0] + j02 * R[2, 0]
        a1 = j00 * R[0, 1] + j02 * R[2, 1]
        a2 = j00 * R[0, 2] + j02 * R[2, 2]
        b0 = j11 * R[1, 0] + j12 * R[2, 0]
        b1 = j11 * R[1, 1] + j12 * R[2, 1]
        b2 = j11 * R[1, 2] + j12 * R[2, 2]
        sxx, sxy, sxz = cov3d[g, 0], cov3d[g, 1], cov3d[g, 2]
        syy, syz, szz = cov3d[g, 3], cov3d[g, 4], cov3d[g, 5]
        # Sigma * a, Sigma * b
        pa0 = sxx * a0 + sxy * a1 + sxz * a2
        pa1 = sxy * a0 + syy * a1 + syz * a2
        pa2 = sxz * a0 + syz * a1 + szz * a2
        pb0 = sxx * b0 + sxy * b1 + sxz * b2
        pb1 = sxy * b0 + syy * b1 + syz * b2
        pb2 = sxz * b0 + syz * b1 + szz * b2
        ca = a0 * pa0 + a1 * pa1 + a2 * pa2 + _EPS2D
        cb = a0 * pb0 + a1 * pb1 + a2 * pb2
        cc = b0 * pb0 + b1 * pb1 + b2 * pb2 + _EPS2D
        det = ca * cc - cb * cb
        if not (det > 0.0):
            continue
        u = fx * x / z + cx
        v = fy * y / z + cy
        qm = 2.0 * (math.log(o) - _LOG_AMIN)
        r = math.sqrt(max(qm, 0.0))
        ex = r * math.sqrt(ca)
        ey = r * math.sqrt(cc)
        j0 = max(math.ceil(u - ex - 0.5), 0)
        j1 = min(math.floor(u + ex - 0.5), W - 1)
        i0 = max(math.ceil(v - ey - 0.5), 0)
        i1 = min(math.floor(v + ey - 0.5), H - 1)
        if j0 > j1 or i0 > i1:
            continue
        uv[g, 0] = u
        uv[g, 1] = v
        conic[g, 0] = cc / det
        conic[g, 1] = -cb / det
        conic[g, 2] = ca / det
        steps[g, 0] = math.exp(-conic[g, 0])   # from the stored (float32) conic the kernel uses
        steps[g, 1] = math.exp(-conic[g, 1])
        steps[g, 2] = math.exp(-conic[g, 2])
        depth[g] = z
        rect[g, 0] = j0
        rect[g, 1] = j1
        rect[g, 2] = i0
        rect[g, 3] = i1
        dx, dy, dz = mx - campos[0], my - campos[1], mz - campos[2]
        nrm = math.sqrt(dx * dx + dy * dy + dz * dz)
        if nrm > 0.0:
            dx, dy, dz = dx / nrm, dy / nrm, dz / nrm
        for ch in range(3):
            rgb[g, ch] = _sh_channel(sh, g, ch, deg, dx, dy, dz)
        valid[g] = True


@njit(cache=True)
def _bin(valid, depth, rect, ntx, nty):
    """Tile lists (``offsets`` [n_tiles + 1], ``ids``), each sorted front to back."""
    idx = np.nonzero(valid)[0]
    order = idx[np.argsort(depth[idx], kind="mergesort")]
    counts = np.zeros(ntx * nty + 1, np.int64)
    for g in order:
        for ty in range(rect[g, 2] // _TILE, rect[g, 3] // _TILE + 1):
            for tx in range(rect[g, 0] // _TILE, rect[g, 1] // _TILE + 1):
                counts[ty * ntx + tx + 1] += 1
    offsets = np.cumsum(counts)
    fill = offsets[:-1].copy()
    ids = np.empty(offsets[-1], np.int32)
    for g in order:
        for ty in range(rect[g, 2] // _TILE, rect[g, 3] // _TILE + 1):
            for tx in range(rect[g, 0] // _TILE, rect[g, 1] // _TILE + 1):
                k = ty * ntx + tx
                ids[fill[k]] = g
                fill[k] += 1
    return offsets, ids


@njit(parallel=True, cache=True, fastmath=True)
def _rasterize(offsets, ids, uv, conic, steps, opac, rgb, depth, rect, W, H, ntx, bg,
               out_rgb, out_depth, out_alpha):
    n_tiles = offsets.shape[0] - 1
    for tile in prange(n_tiles):
        ty = tile // ntx
        tx = tile - ty * ntx
        x0 = tx * _TILE
        y0 = ty * _TILE
        x1 = min(x0 + _TILE, W)
        y1 = min(y0 + _TILE, H)
        npix = (x1 - x0) * (y1 - y0)
        T = np.ones(_TILE * _TILE)
        acc = np.zeros((_TILE * _TILE, 4))
        done = np.zeros(_TILE * _TILE, np.bool_)
        ndone = 0
        for k in range(offsets[tile], offsets[tile + 1]):
            if ndone >= npix:
                break
            g = ids[k]
            gi0 = max(rect[g, 2], y0)
            gi1 = min(rect[g, 3], y1 - 1)
            gj0 = max(rect[g, 0], x0)
            gj1 = min(rect[g, 1], x1 - 1)
            u, v = uv[g, 0], uv[g, 1]
            A, B, C = conic[g, 0], conic[g, 1], conic[g, 2]
            o = opac[g]
            cr, cg, cb, cz = rgb[g, 0], rgb[g, 1], rgb[g, 2], depth[g]
            # exp(-q/2) over the Gaussian's box by exact multiplicative recurrences: q is
            # quadratic in the column and in the row, so stepping one pixel multiplies by a
            # factor that itself changes by a constant exp(-A), exp(-B), exp(-C) (precomputed per Gaussian):
            # 3 exp per Gaussian-tile pair, none per pixel
            ea, eb, ec = steps[g, 0], steps[g, 1], steps[g, 2]
            dx0 = gj0 + 0.5 - u
            dy = gi0 + 0.5 - v
            e_row = math.exp(-0.5 * (A * dx0 * dx0 + 2.0 * B * dx0 * dy + C * dy * dy))
            s_row = math.exp(-0.5 * (C * (2.0 * dy + 1.0) + 2.0 * B * dx0))
            r_row = math.exp(-0.5 * (A * (2.0 * dx0 + 1.0) + 2.0 * B * dy))
            for i in range(gi0, gi1 + 1):
                e = e_row
                r = r_row
                e_row *= s_row
                s_row *= ec
                r_row *= eb
                row = (i - y0) * _TILE - x0
                for j in range(gj0, gj1 + 1):
                    p = row + j
                    alpha = min(_AMAX, o * e)
                    e *= r
                    r *= ea
                    if done[p] or alpha < _AMIN:
                        continue
                    tp = T[p]
                    nt = tp * (1.0 - alpha)
                    if nt < _TMIN:
                        done[p] = True
                        ndone += 1
                        continue
                    w = alpha * tp
                    acc[p, 0] += w * cr
                    acc[p, 1] += w * cg
                    acc[p, 2] += w * cb
                    acc[p, 3] += w * cz
                    T[p] = nt
        for i in range(y0, y1):
            for j in range(x0, x1):
                p = (i - y0) * _TILE + (j - x0)
                a = 1.0 - T[p]
                out_rgb[i, j, 0] = acc[p, 0] + T[p] * bg[0]
                out_rgb[i, j, 1] = acc[p, 1] + T[p] * bg[1]
                out_rgb[i, j, 2] = acc[p, 2] + T[p] * bg[2]
                out_alpha[i, j] = a
                out_depth[i, j] = acc[p, 3] / a if a >= _DMIN else 0.0


def set_threads(threads: int) -> int:
    """Use ``threads`` numba threads (0 = all available); returns the number in use."""
    n = numba.config.NUMBA_NUM_THREADS if threads <= 0 else min(int(threads), numba.config.NUMBA_NUM_THREADS)
    numba.set_num_threads(n)
    return n


def render_prepared(prep: Prepared, T_CW: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                    width: int, height: int, background: np.ndarray, sh_degree: int | None = None):
    """Render one camera from prepared splat data. ``T_CW`` 4x4 world->camera (OpenCV).

    Returns (rgb [H, W, 3], depth [H, W], alpha [H, W]) float32 numpy arrays."""
    n = len(prep.means)
    T_CW = np.asarray(T_CW, dtype=np.float64)
    R = np.ascontiguousarray(T_CW[:3, :3])
    t = np.ascontiguousarray(T_CW[:3, 3])
    campos = -R.T @ t
    deg = prep.sh_degree if sh_degree is None else min(int(sh_degree), prep.sh_degree)
    W, H = int(width), int(height)
    uv = np.empty((n, 2), np.float32)
    conic = np.empty((n, 3), np.float32)
    steps = np.empty((n, 3), np.float64)
    depth = np.empty(n, np.float32)
    rgb = np.empty((n, 3), np.float32)
    rect = np.empty((n, 4), np.int32)
    valid = np.empty(n, np.bool_)
    _preprocess(prep.means, prep.cov3d, prep.opacities, prep.sh, deg, R, t, campos, float(fx), float(fy),
                float(cx), float(cy), W, H, uv, conic, steps, depth, rgb, rect, valid)
    ntx, nty = -(-W // rm.TILE), -(-H // rm.TILE)
    offsets, ids = _bin(valid, depth, rect, ntx, nty)
    out_rgb = np.empty((H, W, 3), np.float32)
    out_depth = np.empty((H, W), np.float32)
    out_alpha = np.empty((H, W), np.float32)
    bg = np.ascontiguousarray(background, dtype=np.float64).reshape(3)
    _rasterize(offsets, ids, uv, conic, steps, prep.opacities, rgb, depth, rect, W, H, ntx, bg,
               out_rgb, out_depth, out_alpha)
    return out_rgb, out_depth, out_alpha
