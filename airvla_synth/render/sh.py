"""Real spherical harmonics of degree 0-3 as used by 3D Gaussian Splatting.

The basis and sign convention are those of the INRIA 3DGS code (``computeColorFromSH``) and
gsplat: for a unit view direction d = (x, y, z) (world frame, from the camera centre to the
Gaussian) and coefficients ``sh[k]`` (k = 0 .. (degree + 1)^2 - 1, one RGB triple each)

    colour = max(sum_k c_k Y_k(d) sh[k] + 0.5, 0)

with Y_0 = 1, (Y_1, Y_2, Y_3) = (-y, z, -x), then the degree-2 and degree-3 products below.
The constants ``SH_C0 .. SH_C3`` are the only copy in the package; every renderer backend uses
them (the numba kernel reads them as compile-time constants).

`eval_sh` is written with plain arithmetic and indexing so that it runs unchanged on numpy
arrays and on torch tensors (differentiable).
"""

from __future__ import annotations

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)

MAX_DEGREE = 3


def num_coeffs(degree: int) -> int:
    """Coefficients per channel for SH ``degree``: (degree + 1)^2."""
    return (degree + 1) ** 2


def degree_of(num: int) -> int:
    """SH degree with ``num`` coefficients per channel (1, 4, 9 or 16)."""
    for d in range(MAX_DEGREE + 1):
        if num_coeffs(d) == num:
            return d
    raise ValueError(f"{num} SH coefficients per channel; expected 1, 4, 9 or 16")


def eval_sh(sh, dirs, degree: int):
    """SH colour before the +0.5 offset and clamp: ``sum_k c_k Y_k(d) sh[:, k]``.

    ``sh`` [N, K, 3] (numpy or torch), ``dirs`` [N, 3] unit directions in the world frame,
    ``degree`` <= the degree K holds. Returns [N, 3] of the same array type.
    """
    out = SH_C0 * sh[:, 0]
    if degree < 1:
        return out
    x, y, z = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
    out = out - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] - SH_C1 * x * sh[:, 3]
    if degree < 2:
        return out
    xx, yy, zz = x * x, y * y, z * z
    xy, yz, xz = x * y, y * z, x * z
    out = (out + SH_C2[0] * xy * sh[:, 4] + SH_C2[1] * yz * sh[:, 5] + SH_C2[2] * (2.0 * zz - xx - yy) * sh[:, 6]
           + SH_C2[3] * xz * sh[:, 7] + SH_C2[4] * (xx - yy) * sh[:, 8])
    if degree < 3:
        return out
    out = (out + SH_C3[0] * y * (3.0 * xx - yy) * sh[:, 9] + SH_C3[1] * xy * z * sh[:, 10]
           + SH_C3[2] * y * (4.0 * zz - xx - yy) * sh[:, 11]
           + SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[:, 12]
           + SH_C3[4] * x * (4.0 * zz - xx - yy) * sh[:, 13] + SH_C3[5] * z * (xx - yy) * sh[:, 14]
           + SH_C3[6] * x * (xx - 3.0 * yy) * sh[:, 15])
    return out
