"""The constants of the 3DGS forward model, shared by every renderer backend.

One copy: `render_cpu` (numba), `render_torch` and `render_gsplat` read them from here, and the
tests' reference renderer does too. See `airvla_synth.render.api` for the model they define.
"""

from __future__ import annotations

NEAR_PLANE = 0.01
"""Gaussians whose mean has camera z below this (metres) are culled."""

FOV_CLAMP_MARGIN = 0.3
"""x/z and y/z are clamped to the image edge plus 0.3 tan(half-FOV) (1.3x FOV for a centred
principal point) before the perspective Jacobian is evaluated (3DGS / gsplat)."""

LOWPASS_EPS2D = 0.3
"""Added to the diagonal of the 2D covariance, px^2 (gsplat ``eps2d``)."""

ALPHA_MAX = 0.99
"""Per-Gaussian alpha is clamped to this."""

ALPHA_MIN = 1.0 / 255.0
"""A Gaussian with alpha below this at a pixel is skipped there; its screen extent is the exact
bounding box of the ellipse where opacity * exp(-q / 2) = ALPHA_MIN."""

T_MIN = 1e-4
"""Compositing at a pixel stops before the Gaussian that would bring transmittance below this."""

DEPTH_ALPHA_MIN = 1e-6
"""Expected depth is 0 where the accumulated alpha is below this."""

TILE = 16
"""Square screen tile, px, used for binning (cpu, torch, gsplat)."""
