"""Differentiable 3DGS rasterizer in pure PyTorch (CPU or CUDA).

`rasterize` renders one camera and is differentiable with respect to the five Gaussian
tensors (means, quats, scales, opacities, sh), which is what splat training needs. The forward
model and its constants are those of `airvla_synth.scene.render` / `render_model`, so this
backend renders the same image as the numba CPU kernel and gsplat.

How it works: `project` maps every Gaussian to the screen (mean, conic, depth, colour, opacity
and its exact 1/255 ellipse bounding box); `bin_tiles` lists, per 16x16 tile, the Gaussians
whose box overlaps it, sorted by depth; `composite_tiles` then evaluates the padded
[tiles, gaussians-per-tile, 256 px] alpha block chunk by chunk and composites it front to back
with a cumulative product in log space (the early stop at T < 1e-4 is a prefix mask). Chunks
are recomputed in the backward pass (activation checkpointing) so memory stays bounded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.utils.checkpoint import checkpoint

from airvla_synth.scene import render_model as rm
from airvla_synth.scene.sh import degree_of, eval_sh

CHUNK_ELEMENTS = 1 << 22
"""Upper bound on (tiles x gaussians x pixels) evaluated at once in `composite_tiles`."""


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
class TileBins:
    """Gaussians per tile, sorted front to back: ``ids`` [M] Gaussian indices grouped by tile,
    ``offsets`` [n_tiles + 1] into ``ids``; tiles are row-major, ``tiles_x`` per row."""

    ids: torch.Tensor
    offsets: torch.Tensor
    tiles_x: int
    tiles_y: int


@torch.no_grad()
def bin_tiles(p: Projected, width: int, height: int) -> TileBins:
    """Tile lists from each valid Gaussian's ellipse box (conservative by one pixel)."""
    ntx, nty = math.ceil(width / rm.TILE), math.ceil(height / rm.TILE)
    device = p.mean2d.device
    idx = torch.nonzero(p.valid).squeeze(1)
    m, e = p.mean2d.detach()[idx], p.extent[idx]
    # pixel j is touched when |j + 0.5 - u| <= extent
    j0 = torch.floor(m[:, 0] - e[:, 0] - 0.5).clamp(0, width - 1).long() // rm.TILE
    j1 = torch.floor(m[:, 0] + e[:, 0] + 0.5).clamp(0, width - 1).long() // rm.TILE
    i0 = torch.floor(m[:, 1] - e[:, 1] - 0.5).clamp(0, height - 1).long() // rm.TILE
    i1 = torch.floor(m[:, 1] + e[:, 1] + 0.5).clamp(0, height - 1).long() // rm.TILE
    nx, ny = j1 - j0 + 1, i1 - i0 + 1
    counts = nx * ny
    g = torch.repeat_interleave(torch.arange(len(idx), device=device), counts)
    start = torch.cumsum(counts, 0) - counts
    k = torch.arange(len(g), device=device) - start[g]
    tile = (i0[g] + k // nx[g]) * ntx + j0[g] + k % nx[g]
    rank = torch.empty(len(idx), dtype=torch.long, device=device)
    rank[torch.argsort(p.depth.detach()[idx], stable=True)] = torch.arange(len(idx), device=device)
    order = torch.argsort(tile * max(len(idx), 1) + rank[g])
    per_tile = torch.bincount(tile, minlength=ntx * nty)
    offsets = torch.zeros(ntx * nty + 1, dtype=torch.long, device=device)
    offsets[1:] = torch.cumsum(per_tile, 0)
    return TileBins(idx[g[order]], offsets, ntx, nty)


def _composite_chunk(mean2d, conic, opacity, feat, pix, gid, gmask):
    """Front-to-back compositing of one chunk of tiles.

    ``gid`` [Tc, Kc] Gaussian indices (padded; ``gmask`` marks real ones), ``pix`` [Tc, P, 2]
    pixel centres, ``feat`` [N, F] the features to blend (colour and depth).
    Returns the blended features [Tc, P, F] and the accumulated alpha [Tc, P]."""
    d = pix[:, None, :, :] - mean2d[gid][:, :, None, :]         # [Tc, Kc, P, 2]
    cn = conic[gid]
    dx, dy = d[..., 0], d[..., 1]
    q = cn[..., 0:1] * dx * dx + 2.0 * cn[..., 1:2] * dx * dy + cn[..., 2:3] * dy * dy
    alpha = torch.clamp_max(opacity[gid][..., None] * torch.exp(-0.5 * q), rm.ALPHA_MAX)
    alpha = torch.where((alpha >= rm.ALPHA_MIN) & gmask[..., None], alpha, torch.zeros_like(alpha))
    log_t = torch.cumsum(torch.log1p(-alpha), dim=1)            # log T after each Gaussian
    t_incl = torch.exp(log_t)
    keep = t_incl >= rm.T_MIN                                   # a prefix along the sorted axis
    w = torch.where(keep, alpha * torch.exp(log_t - torch.log1p(-alpha)), torch.zeros_like(alpha))
    out = torch.einsum("tkp,tkf->tpf", w, feat[gid])
    return out, w.sum(1)


def composite_tiles(p: Projected, bins: TileBins, width: int, height: int):
    """Blend colour and depth per pixel; returns (rgb [H, W, 3], depth_sum [H, W], alpha [H, W])."""
    device, dtype = p.mean2d.device, p.mean2d.dtype
    n_tiles = bins.tiles_x * bins.tiles_y
    P = rm.TILE * rm.TILE
    feat = torch.cat([p.color, p.depth[:, None]], 1)
    counts = (bins.offsets[1:] - bins.offsets[:-1]).cpu()
    tiles = torch.nonzero(counts).squeeze(1)
    tiles = tiles[torch.argsort(counts[tiles], descending=True)]
    local = torch.arange(P, device=device)
    out_feat = feat.new_zeros(n_tiles, P, 4)
    out_alpha = feat.new_zeros(n_tiles, P)
    grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (p.mean2d, p.conic, p.opacity, feat))
    pieces, done = [], 0
    while done < len(tiles):
        kc = int(counts[tiles[done]])
        tc = max(1, min(len(tiles) - done, CHUNK_ELEMENTS // max(kc * P, 1)))
        chunk = tiles[done:done + tc].to(device)
        done += tc
        ar = torch.arange(kc, device=device)
        pos = bins.offsets[chunk][:, None] + ar[None, :]
        gmask = ar[None, :] < (bins.offsets[chunk + 1] - bins.offsets[chunk])[:, None]
        gid = bins.ids[torch.where(gmask, pos, torch.zeros_like(pos)).clamp_max(max(len(bins.ids) - 1, 0))]
        tx, ty = chunk % bins.tiles_x, chunk // bins.tiles_x
        px = (tx[:, None] * rm.TILE + local[None, :] % rm.TILE).to(dtype) + 0.5
        py = (ty[:, None] * rm.TILE + local[None, :] // rm.TILE).to(dtype) + 0.5
        pix = torch.stack([px, py], -1)
        args = (p.mean2d, p.conic, p.opacity, feat, pix, gid, gmask)
        res = checkpoint(_composite_chunk, *args, use_reentrant=False) if grad else _composite_chunk(*args)
        pieces.append((chunk, res))
    if pieces:
        ids = torch.cat([c for c, _ in pieces])
        out_feat = out_feat.index_put((ids,), torch.cat([r[0] for _, r in pieces]))
        out_alpha = out_alpha.index_put((ids,), torch.cat([r[1] for _, r in pieces]))

    def to_image(x):
        x = x.reshape(bins.tiles_y, bins.tiles_x, rm.TILE, rm.TILE, *x.shape[2:])
        x = x.transpose(1, 2).reshape(bins.tiles_y * rm.TILE, bins.tiles_x * rm.TILE, *x.shape[4:])
        return x[:height, :width]

    f = to_image(out_feat)
    return f[..., :3], f[..., 3], to_image(out_alpha)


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
    bins = bin_tiles(p, width, height)
    rgb, depth_sum, alpha = composite_tiles(p, bins, width, height)
    has = alpha >= rm.DEPTH_ALPHA_MIN
    depth = torch.where(has, depth_sum / torch.where(has, alpha, torch.ones_like(alpha)), torch.zeros_like(alpha))
    if background is not None:
        bg = torch.as_tensor(background, dtype=rgb.dtype, device=rgb.device)
        rgb = rgb + (1.0 - alpha)[..., None] * bg
    return rgb, depth, alpha
