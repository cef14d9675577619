"""Rotating real spherical-harmonic colour coefficients with the splat (degree 0-3).

Basis and signs: those of the renderer (`airvla_synth.render.sh`, the INRIA 3DGS / gsplat
convention). Coefficient k = l^2 + l + m (m = -l .. l) of band l multiplies

    Y_k(d) = (-1)^m * y_lm(d),

where y_lm are the standard orthonormal real spherical harmonics without the Condon-Shortley phase
(y_1,-1 = c y, y_1,0 = c z, y_1,1 = c x, c = sqrt(3 / 4 pi); y_2,-2 ~ xy, ..., y_3,3 ~ x(x^2 - 3y^2)).
The renderer's band 1 is therefore (-c y, c z, -c x), as in its ``eval_sh``.

Rotating a splat by R (world directions d -> R d) must keep every Gaussian's colour seen from the
rotated direction: f'(R d) = f(d), i.e. f'(d) = f(R^T d). Each band l is closed under rotation, so
the new coefficients of band l are c'_l = D_l(R) c_l with D_l an orthogonal (2l+1) x (2l+1) matrix.
`band_rotations` builds D_l in the standard real basis with the recursion of Ivanic & Ruedenberg
(J. Phys. Chem. 100, 6342 (1996); corrections 102, 9099 (1998)), starting from D_1, which is R itself
with its rows and columns in the order (y, z, x), and then conjugates by diag((-1)^m) for the
renderer's signs. Everything is computed in float64 from R alone (no sampling), exact to rounding.
"""

from __future__ import annotations

import numpy as np

MAX_DEGREE = 3

_CHUNK = 1 << 18

ORTHONORMAL_TOLERANCE = 1e-6
"""Largest |R^T R - I| entry accepted as a rotation by `band_rotations` (a guard against passing
a scaled or sheared matrix; readers of user files check their own, looser tolerance and re-orthonormalize)."""


def _delta(a: int, b: int) -> float:
    return 1.0 if a == b else 0.0


class _Band:
    """A (2l+1) x (2l+1) matrix indexed by m, n in [-l, l]."""

    def __init__(self, matrix: np.ndarray):
        self.matrix = matrix
        self.l = (matrix.shape[0] - 1) // 2

    def __getitem__(self, mn: tuple[int, int]) -> float:
        m, n = mn
        return self.matrix[m + self.l, n + self.l]


def _p(i: int, a: int, b: int, l: int, r1: _Band, prev: _Band) -> float:
    """Ivanic & Ruedenberg's P^l_{i a b} from band 1 (``r1``) and band l - 1 (``prev``)."""
    if b == l:
        return r1[i, 1] * prev[a, l - 1] - r1[i, -1] * prev[a, -l + 1]
    if b == -l:
        return r1[i, 1] * prev[a, -l + 1] + r1[i, -1] * prev[a, l - 1]
    return r1[i, 0] * prev[a, b]


def _next_band(l: int, r1: _Band, prev: _Band) -> np.ndarray:
    """Band l's rotation in the standard real basis from band 1 and band l - 1."""
    out = np.zeros((2 * l + 1, 2 * l + 1))
    for m in range(-l, l + 1):
        am = abs(m)
        d0 = _delta(m, 0)
        for n in range(-l, l + 1):
            denom = float((l + n) * (l - n)) if abs(n) < l else float(2 * l * (2 * l - 1))
            u = np.sqrt((l + m) * (l - m) / denom)
            v = 0.5 * np.sqrt((1.0 + d0) * (l + am - 1) * (l + am) / denom) * (1.0 - 2.0 * d0)
            w = -0.5 * np.sqrt((l - am - 1) * (l - am) / denom) * (1.0 - d0)
            value = 0.0
            if u != 0.0:
                value += u * _p(0, m, n, l, r1, prev)
            if v != 0.0:
                if m == 0:
                    big_v = _p(1, 1, n, l, r1, prev) + _p(-1, -1, n, l, r1, prev)
                elif m > 0:
                    big_v = (_p(1, m - 1, n, l, r1, prev) * np.sqrt(1.0 + _delta(m, 1))
                             - _p(-1, -m + 1, n, l, r1, prev) * (1.0 - _delta(m, 1)))
                else:
                    big_v = (_p(1, m + 1, n, l, r1, prev) * (1.0 - _delta(m, -1))
                             + _p(-1, -m - 1, n, l, r1, prev) * np.sqrt(1.0 + _delta(m, -1)))
                value += v * big_v
            if w != 0.0:
                if m > 0:
                    big_w = _p(1, m + 1, n, l, r1, prev) + _p(-1, -m - 1, n, l, r1, prev)
                else:
                    big_w = _p(1, m - 1, n, l, r1, prev) - _p(-1, -m + 1, n, l, r1, prev)
                value += w * big_w
            out[m + l, n + l] = value
    return out


def band_rotations(R: np.ndarray, degree: int = MAX_DEGREE) -> list[np.ndarray]:
    """[D_0, D_1, ..., D_degree]: D_l (2l+1 x 2l+1, float64, orthogonal) rotates band l's coefficients
    (in the renderer's basis and order) for a splat rotated by ``R`` (3x3, proper, orthonormal):
    c'_l = D_l c_l gives f'(R d) = f(d) for every direction d."""
    R = np.asarray(R, dtype=float).reshape(3, 3)
    if not 0 <= degree <= MAX_DEGREE:
        raise ValueError(f"SH degree {degree} outside 0..{MAX_DEGREE}")
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    if not np.isfinite(off) or off > ORTHONORMAL_TOLERANCE or np.linalg.det(R) <= 0.0:
        raise ValueError(f"not a proper rotation matrix (|R^T R - I| = {off:.3g}, det = {np.linalg.det(R):.6g})")
    standard = [np.ones((1, 1))]
    if degree >= 1:
        yzx = [1, 2, 0]  # band 1's basis order (m = -1, 0, 1) is (y, z, x)
        r1 = _Band(R[np.ix_(yzx, yzx)])
        standard.append(r1.matrix)
        prev = r1
        for l in range(2, degree + 1):
            prev = _Band(_next_band(l, r1, prev))
            standard.append(prev.matrix)
    out = []
    for l, D in enumerate(standard):
        sign = (-1.0) ** np.arange(-l, l + 1)
        out.append(sign[:, None] * D * sign[None, :])
    return out


def rotate_sh(sh: np.ndarray, R: np.ndarray) -> np.ndarray:
    """SH coefficients ``sh`` [N, K, C] (K = 1, 4, 9 or 16, renderer basis) of a splat rotated by ``R``
    (3x3 proper rotation): each band l >= 1 multiplied by D_l(R), the DC term unchanged. Computed in
    float64, returned as a new array of ``sh``'s dtype."""
    sh = np.asarray(sh)
    k = sh.shape[1]
    degree = int(round(np.sqrt(k))) - 1
    if (degree + 1) ** 2 != k or degree > MAX_DEGREE:
        raise ValueError(f"sh has {k} coefficients per channel; expected 1, 4, 9 or 16")
    out = np.array(sh, copy=True)
    rotations = band_rotations(R, degree)
    for start in range(0, len(sh), _CHUNK):  # float64 work in chunks: bounded memory for multi-million splats
        rows = slice(start, start + _CHUNK)
        for l in range(1, degree + 1):
            band = slice(l * l, (l + 1) * (l + 1))
            out[rows, band] = rotations[l] @ sh[rows, band].astype(np.float64)
    return out
