"""Differentiable 3DGS rasterizer in pure PyTorch (CPU or CUDA).

`rasterize` renders one camera and is differentiable with respect to the five Gaussian
tensors (means, quats, scales, opacities, sh), which is what splat training needs. The forward
model and its constants are those of `airvla_synth.render.api` / `render_model`, so this
backend renders the same image as the numba CPU kernel and gsplat.

How it works: `project` maps every Gaussian to the screen (mean, conic, depth, colour, opacity
and its exact 1/255 ellipse bounding box); `pixel_pairs` lists every (Gaussian, pixel) pair
inside those boxes, sorted by pixel and then by depth; `composite_pairs` evaluates alpha per
pair and composites front to back with a segmented cumulative sum of log(1 - alpha) (the early
stop at T < 1e-4 is a prefix mask of each pixel's list) and a scatter-add into the image. Work
and memory are proportional to the pixels the Gaussians actually cover, and every step is
plain autograd.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from airvla_synth.render import model as rm
from airvla_synth.render.sh import degree_of, eval_sh


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """[N, 4] quaternions (w, x, y, z), normalised here -> [N, 3, 3] rotations (local -> world).

    Same formula as `airvla_synth.geometry.quat_to_rotmat`, in torch for autograd."""
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(-1, 3, 3)


@dataclass
class Projected:
    """Per-Gaussian screen-space quantities of one camera (pixels, camera-z metres).

    ``mean2d`` [N, 2] (u, v) with pixel (i, j) centred at (j + 0.5, i + 0.5); ``conic`` [N, 3]
    (A, B, C) of the inverse 2D covariance, q = A dx^2 + 2 B dx dy + C dy^2; ``depth`` [N]
    camera z; ``color`` [N, 3] SH colour; ``opacity`` [N]; ``extent`` [N, 2] half-size (px) of
    the 1/255 ellipse box; ``valid`` [N] bool (in front of the near plane, alpha can reach
    1/255, box overlaps the image)."""

    mean2d: torch.Tensor
    conic: torch.Tensor
    depth: torch.Tensor
    color: torch.Tensor
    opacity: torch.Tensor
    extent: torch.Tensor
    valid: torch.Tensor


def project(means, quats, scales, opacities, sh, viewmat, K, width: int, height: int,
            sh_degree: int | None = None) -> Projected:
    """EWA projection of Gaussians (world frame, activated units) into a pinhole camera.

    ``viewmat`` [4, 4] world->camera (OpenCV), ``K`` [3, 3] intrinsics in pixels."""
    dtype = means.dtype
    viewmat = torch.as_tensor(viewmat, dtype=dtype, device=means.device)
    K = torch.as_tensor(K, dtype=dtype, device=means.device)
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    pc = means @ R.T + t
    x, y, z = pc.unbind(-1)
    in_front = z > rm.NEAR_PLANE
    zs = torch.where(in_front, z, torch.ones_like(z))

    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    lim_xp = (width - cx) / fx + rm.FOV_CLAMP_MARGIN * tan_x
    lim_xn = cx / fx + rm.FOV_CLAMP_MARGIN * tan_x
    lim_yp = (height - cy) / fy + rm.FOV_CLAMP_MARGIN * tan_y
    lim_yn = cy / fy + rm.FOV_CLAMP_MARGIN * tan_y
    tx = zs * torch.minimum(torch.maximum(x / zs, -lim_xn), lim_xp)
    ty = zs * torch.minimum(torch.maximum(y / zs, -lim_yn), lim_yp)
    zero = torch.zeros_like(zs)
    J = torch.stack([fx / zs, zero, -fx * tx / (zs * zs), zero, fy / zs, -fy * ty / (zs * zs)], -1).reshape(-1, 2, 3)

    M = quat_to_rotmat(quats) * scales[:, None, :]              # R S: columns are scaled local axes
    JW = J @ R                                                  # [N, 2, 3] world -> screen
    JM = JW @ M
    cov = JM @ JM.transpose(1, 2)                               # J W R S S^T R^T W^T J^T
    a = cov[:, 0, 0] + rm.LOWPASS_EPS2D
    b = cov[:, 0, 1]
    c = cov[:, 1, 1] + rm.LOWPASS_EPS2D
    det = a * c - b * b
    ok = in_front & (det > 0)
    det_s = torch.where(ok, det, torch.ones_like(det))
    conic = torch.stack([c / det_s, -b / det_s, a / det_s], -1)

    u = fx * x / zs + cx
    v = fy * y / zs + cy
    mean2d = torch.stack([u, v], -1)

    with torch.no_grad():
        o = opacities.detach()
        ok = ok & (o >= rm.ALPHA_MIN)
        r = torch.sqrt(2.0 * torch.log(torch.clamp(o / rm.ALPHA_MIN, min=1.0)))
        ext = torch.stack([r * torch.sqrt(a.detach().clamp_min(0)), r * torch.sqrt(c.detach().clamp_min(0))], -1)
        ud, vd = u.detach(), v.detach()
        ok = ok & (ud + ext[:, 0] > 0) & (ud - ext[:, 0] < width) & (vd + ext[:, 1] > 0) & (vd - ext[:, 1] < height)

    cam_pos = -R.T @ t
    dirs = means - cam_pos
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    deg = degree_of(sh.shape[1]) if sh_degree is None else min(int(sh_degree), degree_of(sh.shape[1]))
    color = torch.clamp_min(eval_sh(sh, dirs, deg) + 0.5, 0.0)
    return Projected(mean2d, conic, z, color, opacities, ext, ok)


@dataclass
class PixelPairs:
    """Every (Gaussian, pixel) pair with the pixel inside the Gaussian's 1/255 ellipse box, sorted
    by pixel and then front to back: ``gid`` [M] Gaussian index, ``pix`` [M] pixel index
    i * width + j, ``first`` [M] bool marking the first pair of each pixel's list."""

    gid: torch.Tensor
    pix: torch.Tensor
    first: torch.Tensor


@torch.no_grad()
def pixel_pairs(p: Projected, width: int, height: int) -> PixelPairs:
    """The sparse (Gaussian, pixel) list the compositing runs over (no gradient: pure indexing)."""
    device = p.mean2d.device
    idx = torch.nonzero(p.valid).squeeze(1)
    m, e = p.mean2d.detach()[idx], p.extent[idx]
    # pixel j is inside the box when |j + 0.5 - u| <= extent (a hair wider: the alpha test decides)
    j0 = torch.ceil(m[:, 0] - e[:, 0] - 0.5 - 1e-3).clamp(0, width - 1).long()
    j1 = torch.floor(m[:, 0] + e[:, 0] - 0.5 + 1e-3).clamp(0, width - 1).long()
    i0 = torch.ceil(m[:, 1] - e[:, 1] - 0.5 - 1e-3).clamp(0, height - 1).long()
    i1 = torch.floor(m[:, 1] + e[:, 1] - 0.5 + 1e-3).clamp(0, height - 1).long()
    nx, ny = (j1 - j0 + 1).clamp_min(0), (i1 - i0 + 1).clamp_min(0)
    counts = nx * ny
    g = torch.repeat_interleave(torch.arange(len(idx), device=device), counts)
    start = torch.cumsum(counts, 0) - counts
    k = torch.arange(len(g), device=device) - start[g]
    pix = (i0[g] + k // nx[g]) * width + j0[g] + k % nx[g]
    rank = torch.empty(len(idx), dtype=torch.long, device=device)
    rank[torch.argsort(p.depth.detach()[idx], stable=True)] = torch.arange(len(idx), device=device)
    order = torch.argsort(pix * max(len(idx), 1) + rank[g])
    pix = pix[order]
    first = torch.ones_like(pix, dtype=torch.bool)
    first[1:] = pix[1:] != pix[:-1]
    return PixelPairs(idx[g[order]], pix, first)


def composite_pairs(p: Projected, pairs: PixelPairs, width: int, height: int):
    """Front-to-back compositing over the sorted pairs (segmented by pixel).

    Returns (rgb [H, W, 3], depth_sum [H, W] = sum w z, alpha [H, W] = sum w)."""
    gid, pix = pairs.gid, pairs.pix
    dtype = p.mean2d.dtype
    cols = (pix % width).to(dtype) + 0.5
    rows = torch.div(pix, width, rounding_mode="floor").to(dtype) + 0.5
    mu = p.mean2d[gid]
    dx, dy = cols - mu[:, 0], rows - mu[:, 1]
    cn = p.conic[gid]
    q = cn[:, 0] * dx * dx + 2.0 * cn[:, 1] * dx * dy + cn[:, 2] * dy * dy
    alpha = torch.clamp_max(p.opacity[gid] * torch.exp(-0.5 * q), rm.ALPHA_MAX)
    alpha = torch.where(alpha >= rm.ALPHA_MIN, alpha, torch.zeros_like(alpha))
    log1m = torch.log1p(-alpha)
    # segmented inclusive cumsum of log(1 - alpha) per pixel, in float64 (one global cumsum
    # minus the running total at each pixel's start)
    cs = torch.cumsum(log1m.double(), 0)
    seg = torch.cumsum(pairs.first.long(), 0) - 1                 # segment (pixel list) id per pair
    starts = torch.nonzero(pairs.first).squeeze(1)
    before = torch.where(starts > 0, cs[(starts - 1).clamp_min(0)], torch.zeros_like(cs[starts]))
    log_t_incl = (cs - before[seg]).to(dtype)
    keep = torch.exp(log_t_incl) >= rm.T_MIN                      # a prefix of each pixel's list
    w = torch.where(keep, alpha * torch.exp(log_t_incl - log1m), torch.zeros_like(alpha))
    feat = torch.cat([p.color[gid], p.depth[gid, None], torch.ones_like(w)[:, None]], 1) * w[:, None]
    out = feat.new_zeros(width * height, 5).index_add(0, pix, feat).reshape(height, width, 5)
    return out[..., :3], out[..., 3], out[..., 4]


def rasterize(means, quats, scales, opacities, sh, viewmat, K, width: int, height: int,
              background=None, sh_degree: int | None = None):
    """Render one camera; differentiable w.r.t. means, quats, scales, opacities and sh.

    Inputs (torch tensors, same dtype/device): ``means`` [N, 3] world metres, ``quats`` [N, 4]
    (w, x, y, z) (normalised here), ``scales`` [N, 3] std-devs in metres, ``opacities`` [N] in
    (0, 1), ``sh`` [N, K, 3]; ``viewmat`` [4, 4] world->camera (OpenCV), ``K`` [3, 3] pixels;
    ``background`` [3] or None (black); ``sh_degree`` caps the SH degree used (None = all of K).
    Returns (rgb [H, W, 3], depth [H, W] alpha-normalised camera-z metres, 0 where alpha < 1e-6,
    alpha [H, W]).
    """
    p = project(means, quats, scales, opacities, sh, viewmat, K, width, height, sh_degree)
    rgb, depth_sum, alpha = composite_pairs(p, pixel_pairs(p, width, height), width, height)
    has = alpha >= rm.DEPTH_ALPHA_MIN
    depth = torch.where(has, depth_sum / torch.where(has, alpha, torch.ones_like(alpha)), torch.zeros_like(alpha))
    if background is not None:
        bg = torch.as_tensor(background, dtype=rgb.dtype, device=rgb.device)
        rgb = rgb + (1.0 - alpha)[..., None] * bg
    return rgb, depth, alpha


def train_rasterize(means, quats, scales, opacities, sh, sh_degree: int, viewmat, K, width: int, height: int,
                    background):
    """The splat training's render (`airvla_synth.render.api.Backend.train`): `rasterize`'s steps run
    here to keep the projected means' gradient (``mean2d.retain_grad()``; no depth). Returns (rgb [H, W, 3]
    with ``background`` composited, alpha [H, W], (mean2d [N, 2] px, valid [N] bool))."""
    p = project(means, quats, scales, opacities, sh, viewmat, K, width, height, sh_degree)
    if p.mean2d.requires_grad:
        p.mean2d.retain_grad()
    rgb, _, alpha = composite_pairs(p, pixel_pairs(p, width, height), width, height)
    rgb = rgb + (1.0 - alpha)[..., None] * background
    return rgb, alpha, (p.mean2d, p.valid)
