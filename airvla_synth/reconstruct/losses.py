"""Image losses and metrics for splat training (torch): L1, SSIM / D-SSIM, PSNR.

Images are float tensors [H, W, 3] (or [B, H, W, 3]) with values in [0, 1]. SSIM uses the
usual 11 x 11 Gaussian window (sigma 1.5) with constants (0.01)^2 and (0.03)^2 of a unit
dynamic range, evaluated on the "valid" part of the image (no padding), as in 3DGS' metric.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
_C1 = 0.01**2
_C2 = 0.03**2


def _as_nchw(img: torch.Tensor) -> torch.Tensor:
    if img.ndim == 3:
        img = img[None]
    return img.permute(0, 3, 1, 2)


def _gaussian_window(size: int, sigma: float, channels: int, like: torch.Tensor) -> torch.Tensor:
    x = torch.arange(size, dtype=like.dtype, device=like.device) - (size - 1) / 2.0
    g = torch.exp(-(x**2) / (2.0 * sigma**2))
    g = g / g.sum()
    return g[None, None, :].expand(channels, 1, size).contiguous()


def _blur(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian filter, valid region only; x [B, C, H, W], g [C, 1, size]."""
    c = x.shape[1]
    x = F.conv2d(x, g[:, :, None, :], groups=c)
    return F.conv2d(x, g[:, :, :, None], groups=c)


def ssim(a: torch.Tensor, b: torch.Tensor, window: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> torch.Tensor:
    """Mean structural similarity of two images [.., H, W, 3] in [0, 1] (1 = identical).

    Images smaller than the window use a window of the largest odd size that fits.
    """
    x, y = _as_nchw(a), _as_nchw(b)
    size = min(window, x.shape[-1] - (1 - x.shape[-1] % 2), x.shape[-2] - (1 - x.shape[-2] % 2))
    g = _gaussian_window(max(size, 1), sigma, x.shape[1], x)
    mu_x, mu_y = _blur(x, g), _blur(y, g)
    sxx = _blur(x * x, g) - mu_x**2
    syy = _blur(y * y, g) - mu_y**2
    sxy = _blur(x * y, g) - mu_x * mu_y
    num = (2.0 * mu_x * mu_y + _C1) * (2.0 * sxy + _C2)
    den = (mu_x**2 + mu_y**2 + _C1) * (sxx + syy + _C2)
    return (num / den).mean()


def l1_loss(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference."""
    return (a - b).abs().mean()


def photometric_loss(render: torch.Tensor, target: torch.Tensor, lambda_dssim: float) -> torch.Tensor:
    """The 3DGS training loss (1 - lambda) L1 + lambda (1 - SSIM)."""
    loss = (1.0 - lambda_dssim) * l1_loss(render, target)
    if lambda_dssim > 0:
        loss = loss + lambda_dssim * (1.0 - ssim(render, target))
    return loss


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    """Peak signal-to-noise ratio in dB for images in [0, 1] (inf for identical images)."""
    mse = float(((a.detach() - b.detach()) ** 2).mean())
    return math.inf if mse == 0.0 else -10.0 * math.log10(mse)
