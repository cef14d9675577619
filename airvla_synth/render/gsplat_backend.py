"""CUDA rendering through gsplat (``pip install 'airvla_synth[gsplat]'``; gsplat 1.5 API).

Only imported when the "gsplat" backend is chosen (`airvla_synth.render.api.resolve_backend`
checks that gsplat is installed and CUDA is available first). One ``gsplat.rasterization`` call
renders all cameras of a batch.

Mapping onto the forward model of `airvla_synth.render.api`:

- pixel centres: gsplat evaluates pixel (i, j) at (j + 0.5, i + 0.5), the same convention as
  `Camera` (and COLMAP / 3DGS), so ``K`` is passed unchanged;
- ``eps2d=0.3`` low-pass, ``near_plane=0.01``, ``rasterize_mode="classic"`` (no opacity
  compensation), ``packed=False``, ``render_mode="RGB+ED"`` (expected camera-z depth,
  alpha-normalised), SH colour ``max(SH + 0.5, 0)`` of the view direction, as ours;
- gsplat clamps alpha at 0.999 where this package clamps at 0.99 (``ALPHA_MAX``): opacities are
  passed clamped to 0.99, which bounds alpha by 0.99 (it differs from min(0.99, o e) only where
  o > 0.99 at a Gaussian's very centre);
- depth is set to 0 where alpha < 1e-6 (gsplat divides by a clamped alpha instead).
"""

from __future__ import annotations

import numpy as np

from airvla_synth.render import model as rm
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians


def render_batch(gaussians: Gaussians, cameras: list[Camera], background: np.ndarray, sh_degree: int | None = None,
                 device: str = "cuda") -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(rgb [H, W, 3], depth [H, W], alpha [H, W]) numpy float32 per camera; all cameras must share
    one image size (batches of different sizes are split by the caller)."""
    import torch  # lazy: the gsplat backend is optional (CUDA only)
    from gsplat import rasterization  # lazy: optional extra, CUDA only

    sizes = {(c.width, c.height) for c in cameras}
    if len(sizes) > 1:
        out: list = []
        for c in cameras:
            out.extend(render_batch(gaussians, [c], background, sh_degree, device))
        return out
    (width, height), = sizes
    dev = torch.device(device)
    deg = gaussians.sh_degree if sh_degree is None else min(int(sh_degree), gaussians.sh_degree)
    means = torch.as_tensor(gaussians.means, device=dev)
    quats = torch.as_tensor(gaussians.quats, device=dev)
    quats = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    scales = torch.as_tensor(gaussians.scales, device=dev)
    opac = torch.as_tensor(gaussians.opacities, device=dev).clamp_max(rm.ALPHA_MAX)
    sh = torch.as_tensor(gaussians.sh, device=dev)
    viewmats = torch.as_tensor(np.stack([c.T_CW for c in cameras]), dtype=torch.float32, device=dev)
    Ks = torch.as_tensor(np.stack([c.K for c in cameras]), dtype=torch.float32, device=dev)
    bg = torch.as_tensor(np.broadcast_to(np.asarray(background, np.float32), (len(cameras), 3)).copy(), device=dev)
    with torch.no_grad():
        colors, alphas, _ = rasterization(
            means, quats, scales, opac, sh, viewmats, Ks, width, height,
            near_plane=rm.NEAR_PLANE, eps2d=rm.LOWPASS_EPS2D, sh_degree=deg, packed=False, tile_size=rm.TILE,
            backgrounds=bg, render_mode="RGB+ED", rasterize_mode="classic")
    colors = colors.float().cpu().numpy()
    alphas = alphas[..., 0].float().cpu().numpy()
    out = []
    for k in range(len(cameras)):
        a = alphas[k]
        depth = np.where(a >= rm.DEPTH_ALPHA_MIN, colors[k, ..., 3], 0.0).astype(np.float32)
        out.append((colors[k, ..., :3], depth, a))
    return out


def train_rasterize(means, quats, scales, opacities, sh, sh_degree: int, viewmat, K, width: int, height: int,
                    background):
    """The splat training's render on gsplat (`airvla_synth.render.api.Backend.train`; torch tensors on
    CUDA): (rgb [H, W, 3], alpha [H, W], (means2d [1, N, 2] px with its gradient kept, radii))."""
    from gsplat import rasterization  # lazy: optional extra, CUDA only

    colors, alphas, meta = rasterization(
        means, quats, scales, opacities, sh, viewmat[None], K[None], width, height,
        sh_degree=sh_degree, packed=False, backgrounds=background[None], render_mode="RGB")
    means2d = meta["means2d"]
    if means2d.requires_grad:
        means2d.retain_grad()
    return colors[0], alphas[0, ..., 0], (means2d, meta["radii"])
