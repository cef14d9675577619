"""Gaussian splat training from a capture (3D Gaussian Splatting, Kerbl et al. 2023).

Inputs (the COLMAP stage's outputs, world frame = the metric mocap frame when aligned):
``<work>/colmap/transforms.json`` (nerfstudio, OpenGL camera->world) and
``<work>/colmap/points3D.ply`` (xyz, normals, rgb). Output: ``<work>/splat/splat.ply``
(standard 3DGS PLY through `airvla_synth.splats.ply.save_ply`) and ``train_report.json``.

The recipe is the 3DGS one, one view per iteration:

- init: one Gaussian per COLMAP point, colour from its rgb (SH DC), isotropic scale = mean
  distance to its ``init_neighbours`` nearest points, opacity ``init_opacity``, identity rotation;
- parameters in optimiser space: means (m), log-scales, raw quaternions (w, x, y, z; normalised
  by the renderer), opacity logits, SH DC and higher-order SH, each its own Adam group; the
  means' learning rate is ``lr.means x extent`` decaying exponentially to ``lr.means_final x extent``
  (extent = 1.1 x the largest camera distance from the cameras' centroid, as 3DGS);
- loss (1 - lambda) L1 + lambda D-SSIM; SH degree +1 every ``sh_increase_every`` iterations;
- densify / prune / opacity reset (`TrainDensify`). The densification statistic is the norm of
  d loss / d (2D mean) in NDC units, averaged over the iterations where the Gaussian was in the
  view frustum (the pixel gradient scaled by W / 2, H / 2, as 3DGS and gsplat). It is the exact
  gradient of the projected means: with gsplat ``meta["means2d"].grad``; with the torch backend
  the steps of `torch_raster.rasterize` are run here (`project`, `pixel_pairs`, `composite_pairs`)
  so that ``Projected.mean2d`` can keep its gradient.

Backends: "torch" = `airvla_synth.render.torch_raster.rasterize` (CPU or CUDA), "gsplat" =
``gsplat.rasterization`` (CUDA, optional), "auto" = gsplat when CUDA and gsplat are present.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from airvla_synth.errors import InputError
from airvla_synth.reconstruct.colmap import read_points_ply
from airvla_synth.reconstruct.config import TrainConfig
from airvla_synth.reconstruct.losses import photometric_loss, psnr, ssim
from airvla_synth.render.api import BACKENDS, TRAIN_AUTO_ORDER
from airvla_synth.render.torch_raster import quat_to_rotmat
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians, rgb_to_sh_dc

log = logging.getLogger(__name__)

TRANSFORMS_NAME = "transforms.json"
POINTS_NAME = "points3D.ply"
SPLAT_NAME = "splat.ply"
REPORT_NAME = "train_report.json"
PREVIEW_NAME = "holdout.png"


# ----------------------------------------------------------------------------- inputs
@dataclass
class TrainView:
    """One posed training image: ``camera`` at the training size (OpenCV, world frame) and
    ``image`` [H, W, 3] float32 linear RGB in [0, 1]."""

    name: str
    camera: Camera
    image: np.ndarray
    path: Path | None = None
    """The image file it was read from (None for images made in memory)."""


def load_image(path: Path, width: int, height: int) -> np.ndarray:
    """An image file as float32 RGB [height, width, 3] in [0, 1] (area-averaged when downscaled)."""

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError("cannot read image", path)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = img[:, :, :3][:, :, ::-1]
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    if img.shape[1] != width or img.shape[0] != height:
        interp = cv2.INTER_AREA if width < img.shape[1] else cv2.INTER_LINEAR
        img = cv2.resize(np.ascontiguousarray(img), (width, height), interpolation=interp)
    return np.ascontiguousarray(img, dtype=np.float32) / np.float32(scale)


def _resolve_image(file_path: str, bases: list[Path]) -> Path | None:
    p = Path(file_path)
    if p.is_absolute():
        return p if p.is_file() else None
    for base in bases:
        for cand in (base / p, base / p.name):
            if cand.is_file():
                return cand
    return None


def load_transforms_views(transforms_path: str | Path, image_dirs: list[Path] | tuple[Path, ...] = (),
                          resolution_scale: float = 1.0) -> list[TrainView]:
    """The posed images of a nerfstudio ``transforms.json`` at ``resolution_scale`` x their size.

    A frame's ``file_path`` is looked up relative to the file's folder, then in each of
    ``image_dirs`` (as given, then by file name). Frames come back in file-name order.
    Intrinsics are per frame or at the top level; distortion terms are ignored (pinhole).
    """
    transforms_path = Path(transforms_path)
    try:
        meta = json.loads(transforms_path.read_text())
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror}); run `airvla-synth colmap` first", transforms_path) from exc
    except ValueError as exc:
        raise InputError(f"invalid JSON: {exc}", transforms_path) from exc
    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise InputError("no frames", transforms_path, "frames")
    if any(abs(float(meta.get(k, 0.0))) > 1e-9 for k in ("k1", "k2", "k3", "p1", "p2")):
        log.warning("%s: lens distortion terms are ignored (training uses a pinhole model)", transforms_path)
    bases = [transforms_path.parent, *[Path(d) for d in image_dirs]]
    defaults = {k: meta[k] for k in ("fl_x", "fl_y", "cx", "cy", "w", "h") if k in meta}
    views = []
    for i, frame in enumerate(sorted(frames, key=lambda f: str(f.get("file_path", "")))):
        where = f"frames[{i}]"
        try:
            cam = Camera.from_nerfstudio_frame(frame, defaults)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"bad camera ({exc})", transforms_path, where) from exc
        path = _resolve_image(str(frame.get("file_path", "")), bases)
        if path is None:
            raise InputError(f"image {frame.get('file_path')!r} not found (looked in "
                             f"{', '.join(str(b) for b in bases)})", transforms_path, f"{where}.file_path")
        w = max(1, int(round(cam.width * resolution_scale)))
        h = max(1, int(round(cam.height * resolution_scale)))
        views.append(TrainView(path.stem, cam.scaled(w, h), load_image(path, w, h), path))
    return views


def read_point_colors(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The COLMAP stage's ``points3D.ply`` -> (xyz [N, 3] float64 world metres, rgb [N, 3] float32 in [0, 1])."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found; run `airvla-synth colmap` first", path)
    try:
        cols = read_points_ply(path)
        xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(float)
        rgb = np.stack([cols["red"], cols["green"], cols["blue"]], axis=1).astype(np.float32) / 255.0
    except (ValueError, KeyError, StopIteration, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the point cloud ({exc})", path) from exc
    if len(xyz) == 0:
        raise InputError("no points", path)
    return xyz, rgb


def init_gaussians_from_points(xyz: np.ndarray, rgb: np.ndarray, opacity: float, neighbours: int,
                               sh_degree: int = 0) -> Gaussians:
    """3DGS initialisation: a Gaussian per point, isotropic scale = mean distance (m) to the
    ``neighbours`` nearest other points, identity rotation, the point's colour as SH DC."""

    xyz = np.asarray(xyz, dtype=float)
    n = len(xyz)
    k = min(neighbours, n - 1)
    if k >= 1:
        dist, _ = cKDTree(xyz).query(xyz, k=k + 1)
        d = np.mean(dist[:, 1:], axis=1)
    else:
        d = np.full(n, 0.01)
    d = np.clip(d, 1e-4, None)
    sh = np.zeros((n, (sh_degree + 1) ** 2, 3), np.float32)
    sh[:, 0] = rgb_to_sh_dc(rgb)
    quats = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (n, 1))
    return Gaussians(xyz, quats, np.repeat(d[:, None], 3, axis=1), np.full(n, opacity), sh)


def scene_extent(cameras: list[Camera]) -> float:
    """3DGS' scene scale, m: 1.1 x the largest distance of a camera centre from their centroid."""
    c = np.stack([cam.position for cam in cameras])
    r = float(np.max(np.linalg.norm(c - c.mean(axis=0), axis=1))) if len(c) > 1 else 0.0
    return 1.1 * max(r, 1e-3)


def split_holdout(views: list[TrainView], every: int) -> tuple[list[TrainView], list[TrainView]]:
    """(training views, held-out views): views 0, every, 2 every, ... are held out."""
    hold = [v for i, v in enumerate(views) if i % every == 0]
    train = [v for i, v in enumerate(views) if i % every != 0]
    return train, hold


# ----------------------------------------------------------------------------- rasterizer backends
def training_backend(name: str) -> tuple[str, str]:
    """(backend, torch device) for config value ``name`` ("auto" or a backend of
    `airvla_synth.render.api.BACKENDS` that trains: "torch", "gsplat")."""
    if name != "auto" and (name not in BACKENDS or BACKENDS[name].train is None):
        trains = [b for b, v in BACKENDS.items() if v.train is not None]
        raise InputError(f"backend {name!r} does not train splats (one of auto, {', '.join(trains)})", None,
                         "train.backend")
    if name == "auto":
        name = next(b for b in TRAIN_AUTO_ORDER if BACKENDS[b].missing() is None)
    why = BACKENDS[name].missing()
    if why is not None:
        raise InputError(f"backend {name!r} is not usable here ({why})", None, "train.backend")
    device = BACKENDS[name].device
    return name, ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device


@dataclass
class _ViewTensors:
    viewmat: Any
    K: Any
    image: Any
    width: int
    height: int


def _rasterize(backend: str, means, quats, scales, opacities, sh, sh_degree: int, v: _ViewTensors, background):
    """One render on ``backend``'s training rasterizer (`Backend.train`): (rgb [H, W, 3], alpha [H, W],
    (means2d, seen)). ``means2d`` ([N, 2] or [1, N, 2], pixels) has ``.grad`` filled by backward; ``seen``
    (bool [N] or radii [1, N(, 2)], > 0 = in view) marks the Gaussians the view rendered."""
    return BACKENDS[backend].train(means, quats, scales, opacities, sh, sh_degree, v.viewmat, v.K, v.width, v.height,
                                   background)


# ----------------------------------------------------------------------------- the trainable splat
_GROUPS = ("means", "scales", "quats", "opacities", "sh_dc", "sh_rest")


def _logit(p):
    p = torch.clamp(p, 1e-6, 1 - 1e-6)
    return torch.log(p / (1 - p))


class _SplatParams:
    """The splat in optimiser space with its Adam optimiser; densification edits both together."""

    def __init__(self, g: Gaussians, sh_degree: int, cfg: TrainConfig, extent: float, device: str):
        k = (sh_degree + 1) ** 2
        sh = np.zeros((len(g), k, 3), np.float32)
        kk = min(k, g.sh.shape[1])
        sh[:, :kk] = g.sh[:, :kk]

        def t(a):
            return torch.nn.Parameter(torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=device))

        self.p: dict[str, torch.nn.Parameter] = {
            "means": t(g.means),
            "scales": t(np.log(np.clip(g.scales, 1e-8, None))),
            "quats": t(g.quats),
            "opacities": t(np.log(np.clip(g.opacities, 1e-6, 1 - 1e-6) / (1 - np.clip(g.opacities, 1e-6, 1 - 1e-6)))),
            "sh_dc": t(sh[:, :1]),
            "sh_rest": t(sh[:, 1:]),
        }
        lr = cfg.lr
        self.lrs = {"means": lr.means * extent, "scales": lr.scales, "quats": lr.quats,
                    "opacities": lr.opacities, "sh_dc": lr.sh_dc, "sh_rest": lr.sh_rest}
        self.opt = torch.optim.Adam([{"params": [self.p[n]], "lr": self.lrs[n], "name": n} for n in _GROUPS],
                                    eps=1e-15)

    def __len__(self) -> int:
        return int(self.p["means"].shape[0])

    def set_lr(self, name: str, lr: float) -> None:
        for g in self.opt.param_groups:
            if g["name"] == name:
                g["lr"] = lr

    def activated(self, sh_degree: int):
        """(means, quats, scales, opacities, sh [N, (d+1)^2, 3]) in the renderer's units."""
        k = (sh_degree + 1) ** 2
        sh = self.p["sh_dc"] if k == 1 else torch.cat([self.p["sh_dc"], self.p["sh_rest"][:, : k - 1]], dim=1)
        quats = self.p["quats"] / self.p["quats"].norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return (self.p["means"], quats, torch.exp(self.p["scales"]),
                torch.sigmoid(self.p["opacities"]), sh)

    def _edit(self, fn_param: Callable, fn_state: Callable, names=_GROUPS) -> None:
        """Replace each named parameter by fn_param(old) and its Adam moments by fn_state(old)."""
        for group in self.opt.param_groups:
            name = group["name"]
            if name not in names:
                continue
            old = group["params"][0]
            new = torch.nn.Parameter(fn_param(name, old.detach()))
            state = self.opt.state.pop(old, None)
            if state:
                for key in ("exp_avg", "exp_avg_sq"):
                    if key in state:
                        state[key] = fn_state(name, state[key])
                self.opt.state[new] = state
            group["params"][0] = new
            self.p[name] = new

    def keep(self, mask) -> None:
        """Keep the Gaussians where ``mask`` (bool [N]) is true."""
        self._edit(lambda _, t: t[mask], lambda _, s: s[mask])

    def append(self, extra: dict) -> None:
        """Append Gaussians given in optimiser space (one tensor per group); new moments are zero."""
        self._edit(lambda n, t: torch.cat([t, extra[n].to(t)], dim=0),
                   lambda n, s: torch.cat([s, torch.zeros_like(extra[n]).to(s)], dim=0))

    def reset_opacity(self, value: float) -> None:
        cap = float(_logit(torch.tensor(value)))
        self._edit(lambda _, t: torch.clamp(t, max=cap), lambda _, s: torch.zeros_like(s), names=("opacities",))

    def to_gaussians(self, sh_degree: int) -> Gaussians:
        with torch.no_grad():
            means, quats, scales, opac, sh = (t.detach().cpu().numpy() for t in self.activated(sh_degree))
        return Gaussians(means, quats, scales, opac, sh)


@dataclass
class DensifyStats:
    """What adaptive density control did over a run (counts of Gaussians)."""

    cloned: int = 0
    split: int = 0
    pruned: int = 0
    resets: int = 0
    history: list[dict] = field(default_factory=list)


def _densify_and_prune(sp: _SplatParams, grad2d, cfg: TrainConfig, extent: float, prune_large: bool,
                       gen, stats: DensifyStats, step: int) -> None:
    """One 3DGS refinement: clone small / split large high-gradient Gaussians, then prune."""

    d = cfg.densify
    n0 = len(sp)
    with torch.no_grad():
        max_scale = torch.exp(sp.p["scales"]).max(dim=-1).values
        high = grad2d > d.grad_threshold
        budget = max(0, d.max_gaussians - n0)
        if int(high.sum()) > budget:  # keep the strongest candidates within the budget (a split adds one net)
            order = torch.argsort(torch.where(high, grad2d, torch.full_like(grad2d, -1.0)), descending=True)
            high = torch.zeros_like(high)
            high[order[:budget]] = True
        small = max_scale <= d.size_threshold * extent
        clone, split = high & small, high & ~small
        n_clone, n_split = int(clone.sum()), int(split.sum())
        # clone: an identical copy (the two then separate under the gradient)
        if n_clone:
            sp.append({n: sp.p[n].detach()[clone] for n in _GROUPS})
        # split: two children sampled from the parent Gaussian, scales / 1.6, the parent removed
        if n_split:
            split_full = torch.cat([split, torch.zeros(n_clone, dtype=torch.bool, device=split.device)])
            src = {n: sp.p[n].detach()[split_full] for n in _GROUPS}
            scales = torch.exp(src["scales"])
            R = quat_to_rotmat(src["quats"])
            children = {}
            for n in _GROUPS:
                children[n] = torch.cat([src[n], src[n]], dim=0)
            noise = torch.randn((2 * n_split, 3), generator=gen, device="cpu").to(scales)
            offs = torch.einsum("nij,nj->ni", torch.cat([R, R]), noise * torch.cat([scales, scales]))
            children["means"] = children["means"] + offs
            children["scales"] = torch.log(torch.cat([scales, scales]) / 1.6)
            sp.append(children)
            sp.keep(~torch.cat([split_full, torch.zeros(2 * n_split, dtype=torch.bool, device=split.device)]))
        # prune: transparent, and (after an opacity reset) huge in world units
        opac = torch.sigmoid(sp.p["opacities"])
        drop = opac < d.prune_opacity
        if prune_large:
            drop |= torch.exp(sp.p["scales"]).max(dim=-1).values > d.prune_size * extent
        if bool(drop.all()):
            drop[torch.argmax(opac)] = False  # never remove the whole splat
        n_prune = int(drop.sum())
        if n_prune:
            sp.keep(~drop)
    stats.cloned += n_clone
    stats.split += n_split
    stats.pruned += n_prune
    stats.history.append({"iteration": step, "before": n0, "cloned": n_clone, "split": n_split,
                          "pruned": n_prune, "after": len(sp)})


def _view_tensors(views: list[TrainView], device: str) -> list[_ViewTensors]:
    out = []
    for v in views:
        out.append(_ViewTensors(
            viewmat=torch.as_tensor(v.camera.T_CW, dtype=torch.float32, device=device),
            K=torch.as_tensor(v.camera.K, dtype=torch.float32, device=device),
            image=None if v.image is None else torch.as_tensor(v.image, dtype=torch.float32, device=device),
            width=v.camera.width, height=v.camera.height))
    return out


def render_training_views(gaussians: Gaussians, cameras: list[Camera], background, backend: str = "torch",
                 device: str = "cpu") -> list[np.ndarray]:
    """Render ``gaussians`` from each camera with the training rasterizer: RGB [H, W, 3] in [0, 1] each."""
    bg = torch.as_tensor(np.asarray(background, np.float32), device=device)
    args = [torch.as_tensor(a, device=device) for a in (gaussians.means, gaussians.quats, gaussians.scales,
                                                           gaussians.opacities, gaussians.sh)]
    out = []
    with torch.no_grad():
        for v in _view_tensors([TrainView("", c, None) for c in cameras], device):
            rgb, _, _ = _rasterize(backend, *args, gaussians.sh_degree, v, bg)
            out.append(rgb.clamp(0, 1).cpu().numpy())
    return out


def evaluate(gaussians: Gaussians, views: list[TrainView], background, backend: str = "torch",
             device: str = "cpu") -> dict:
    """PSNR (dB) and SSIM of ``gaussians`` rendered against each view's image (fixed background)."""

    if not views:
        return {"psnr": None, "ssim": None, "views": []}
    renders = render_training_views(gaussians, [v.camera for v in views], background, backend, device)
    per = []
    for v, img in zip(views, renders, strict=True):
        a, b = torch.as_tensor(img), torch.as_tensor(v.image)
        per.append({"name": v.name, "psnr": psnr(a, b), "ssim": float(ssim(a, b))})
    return {"psnr": float(np.mean([p["psnr"] for p in per])), "ssim": float(np.mean([p["ssim"] for p in per])),
            "views": per}


@dataclass
class TrainResult:
    """A trained splat (activated units, world frame) and the run's numbers."""

    gaussians: Gaussians
    iterations: int
    seconds: float
    sh_degree: int
    initial_gaussians: int
    densify: DensifyStats
    backend: str
    device: str
    losses: list[float]


def train_gaussians(init: Gaussians, views: list[TrainView], cfg: TrainConfig, seed: int = 0,
                    extent: float | None = None, progress: bool = True, device: str | None = None) -> TrainResult:
    """Fit a splat to posed ``views`` starting from ``init`` with the 3DGS recipe (see module doc).

    ``extent`` (m) scales the means' learning rate and the size thresholds; default `scene_extent`.
    ``device`` forces the torch device of the "torch" backend (default: CUDA when present).
    """

    if not views:
        raise InputError("no training views", None, "train.holdout_every")
    backend, auto_device = training_backend(cfg.backend)
    device = auto_device if device is None or backend == "gsplat" else device
    threads_before = torch.get_num_threads()
    if device == "cpu":
        torch.set_num_threads(cfg.threads or os.cpu_count() or 1)
    try:
        extent = scene_extent([v.camera for v in views]) if extent is None else float(extent)
        gen = torch.Generator().manual_seed(int(seed))
        rng = np.random.default_rng(seed)
        sp = _SplatParams(init, cfg.sh_degree, cfg, extent, device)
        vts = _view_tensors(views, device)
        n_init = len(sp)
        d = cfg.densify
        grad_acc = torch.zeros(n_init, device=device)
        count = torch.zeros(n_init, device=device)
        fixed_bg = torch.as_tensor(np.asarray(cfg.background_color, np.float32), device=device)
        stats = DensifyStats()
        losses: list[float] = []
        order = rng.permutation(len(vts))
        t0 = time.perf_counter()
        bar = tqdm(range(1, cfg.iterations + 1), desc="train splat", unit="it", disable=not progress,
                   mininterval=0.5, leave=False)
        lr0, lr1 = sp.lrs["means"], cfg.lr.means_final * extent
        degree = 0
        for step in bar:
            frac = (step - 1) / max(cfg.iterations - 1, 1)
            sp.set_lr("means", math.exp((1 - frac) * math.log(lr0) + frac * math.log(lr1)))
            degree = min(cfg.sh_degree, (step - 1) // cfg.sh_increase_every)
            k = (step - 1) % len(vts)
            if k == 0 and step > 1:
                order = rng.permutation(len(vts))
            v = vts[order[k]]
            if cfg.background == "random":
                bg = torch.rand(3, generator=gen).to(device)
            else:
                bg = fixed_bg
            means, quats, scales, opac, sh = sp.activated(degree)
            rgb, _, screen = _rasterize(backend, means, quats, scales, opac, sh, degree, v, bg)
            loss = photometric_loss(rgb, v.image, cfg.lambda_dssim)
            loss.backward()
            with torch.no_grad():
                if d.start <= step < d.stop:
                    means2d, seen = screen
                    n = len(sp)
                    g2 = means2d.grad.reshape(n, 2) if means2d.grad is not None else means2d.new_zeros(n, 2)
                    gn = torch.sqrt((g2[:, 0] * (0.5 * v.width)) ** 2 + (g2[:, 1] * (0.5 * v.height)) ** 2)
                    seen = seen.reshape(n, -1).float().amax(dim=-1) > 0
                    grad_acc += torch.where(seen, gn, torch.zeros_like(gn))
                    count += seen.float()
            sp.opt.step()
            sp.opt.zero_grad(set_to_none=True)
            losses.append(loss.item())
            if d.start <= step < d.stop and step % d.every == 0 and step > d.start:
                grad2d = grad_acc / count.clamp_min(1.0)
                prune_large = d.reset_every > 0 and step > d.reset_every
                _densify_and_prune(sp, grad2d, cfg, extent, prune_large, gen, stats, step)
                grad_acc = torch.zeros(len(sp), device=device)
                count = torch.zeros(len(sp), device=device)
            if d.reset_every and step % d.reset_every == 0 and step < d.stop:
                sp.reset_opacity(d.reset_value)
                stats.resets += 1
            if step % 10 == 0:
                bar.set_postfix(loss=f"{np.mean(losses[-10:]):.4f}", n=len(sp), sh=degree, refresh=False)
        bar.close()
        seconds = time.perf_counter() - t0
        return TrainResult(sp.to_gaussians(degree), cfg.iterations, seconds, degree, n_init, stats,
                           backend, device, losses)
    finally:
        torch.set_num_threads(threads_before)


# ----------------------------------------------------------------------------- from COLMAP to a splat
@dataclass
class TrainedSplat:
    """A splat trained from posed views: the Gaussians (world frame), the report (held-out and
    training PSNR / SSIM, counts, timings), and up to six held-out views with their renders."""

    gaussians: Gaussians
    report: dict
    holdout: list[TrainView]
    holdout_renders: list[np.ndarray]


def train_splat(views: list[TrainView], points_path: Path, cfg: TrainConfig, seed: int = 0,
                progress: bool = True) -> TrainedSplat:
    """Train a splat on ``views`` from the COLMAP point cloud at ``points_path`` (3DGS recipe):
    views 0, k, 2k, ... (k = ``cfg.holdout_every``) are held out and evaluated."""
    t_stage = time.perf_counter()
    xyz, rgb = read_point_colors(points_path)
    train_views, hold_views = split_holdout(views, cfg.holdout_every)
    init = init_gaussians_from_points(xyz, rgb, cfg.init_opacity, cfg.init_neighbours)
    result = train_gaussians(init, train_views, cfg, seed=seed, progress=progress)
    eval_bg = cfg.background_color
    held = evaluate(result.gaussians, hold_views, eval_bg, result.backend, result.device)
    seen = evaluate(result.gaussians, train_views, eval_bg, result.backend, result.device)
    h, w = views[0].image.shape[:2]
    report = {
        "holdout_psnr": held["psnr"], "holdout_ssim": held["ssim"],
        "train_psnr": seen["psnr"], "train_ssim": seen["ssim"],
        "iterations": result.iterations, "seconds": result.seconds,
        "stage_seconds": time.perf_counter() - t_stage,
        "iterations_per_s": result.iterations / max(result.seconds, 1e-9),
        "gaussians": len(result.gaussians), "initial_gaussians": result.initial_gaussians,
        "sh_degree": result.sh_degree, "backend": result.backend, "device": result.device,
        "resolution": [w, h], "train_views": len(train_views), "holdout_views": len(hold_views),
        "holdout_every": cfg.holdout_every,
        "scene_extent_m": scene_extent([v.camera for v in train_views]),
        "densify": {"cloned": result.densify.cloned, "split": result.densify.split,
                    "pruned": result.densify.pruned, "opacity_resets": result.densify.resets,
                    "steps": result.densify.history},
        "loss_first_last": [float(np.mean(result.losses[:20])), float(np.mean(result.losses[-20:]))],
        "holdout_views_detail": held["views"],
        "inputs": {"points": str(points_path), "points_count": len(xyz)},
    }
    shown = hold_views[:6]
    renders = render_training_views(result.gaussians, [v.camera for v in shown], eval_bg, result.backend,
                                    result.device) if shown else []
    return TrainedSplat(result.gaussians, report, shown, renders)
