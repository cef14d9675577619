"""Render a Gaussian splat from a pinhole camera: `render`, `render_batch`, backend choice.

Forward model (standard 3DGS EWA splatting; every backend implements exactly this, constants in
`airvla_synth.render.model`):

- world -> camera with ``T_CW`` (OpenCV); Gaussians with camera z < ``NEAR_PLANE`` = 0.01 m are
  culled;
- 2D covariance Sigma' = J W Sigma W^T J^T + 0.3 I (``LOWPASS_EPS2D``, px^2), Sigma = R S S^T R^T,
  J the perspective Jacobian at the mean with x/z, y/z clamped to the image edges plus
  0.3 tan(half-FOV) (1.3x the FOV for a centred principal point, as 3DGS/gsplat);
- mean at (fx x/z + cx, fy y/z + cy); pixel (i, j) is evaluated at its centre (j + 0.5, i + 0.5);
- alpha = min(0.99, opacity exp(-d^T Sigma'^-1 d / 2)); alpha < 1/255 is skipped; the screen
  extent of a Gaussian is the exact box of its 1/255 ellipse, so nothing with alpha >= 1/255 is
  ever cut off;
- front to back by camera z of the mean; a pixel stops before the Gaussian that would bring
  transmittance T below 1e-4;
- colour = max(SH(view direction) + 0.5, 0), view direction = mean - camera centre (world),
  SH degree 0-3 (`airvla_synth.render.sh`);
- rgb = sum w_i c_i + T_final * background, alpha = 1 - T_final = sum w_i,
  depth = sum w_i z_i / alpha (camera z, metres), 0 where alpha < 1e-6.

Backends are entries of one registry, `BACKENDS` (name -> `Backend`): "cpu" (numba kernel,
`render_cpu`), "torch" (differentiable, CPU or CUDA, `render_torch`), "gsplat" (CUDA,
`render_gsplat`); "auto" is the first of `AUTO_ORDER` usable here. Each entry says how it renders a
batch, whether it is usable here (and why not), and the rasterizer splat training runs on it, if any.
On the cpu backend a splat's camera-independent data are kept between calls on the same unchanged
`Gaussians` object (`render_cache.PreparedCache`), so `render` in a loop costs what `render_batch` does.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from airvla_synth.pixels import to_uint8
from airvla_synth.render import gsplat_backend as render_gsplat
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians


@dataclass
class Render:
    """One rendered view: ``rgb`` (H, W, 3) float32 in [0, 1] (background composited),
    ``depth`` (H, W) float32 expected camera-z depth in metres (0 where nothing was hit),
    ``alpha`` (H, W) float32 accumulated opacity in [0, 1]."""

    rgb: np.ndarray
    depth: np.ndarray
    alpha: np.ndarray

    def to_uint8(self) -> np.ndarray:
        """The colour image as uint8 (H, W, 3)."""
        return to_uint8(self.rgb)


@lru_cache(maxsize=1)
def _cuda_missing() -> str | None:
    """None when torch sees a CUDA device, else why not."""
    if importlib.util.find_spec("torch") is None:
        return "torch is not installed"
    import torch  # lazy: torch is heavy and only needed to ask for CUDA

    return None if torch.cuda.is_available() else "CUDA is not available"


@lru_cache(maxsize=1)
def _gsplat_missing() -> str | None:
    """None when gsplat is installed and torch sees a CUDA device, else why not."""
    if importlib.util.find_spec("gsplat") is None:
        return ("it needs a CUDA device and the gsplat package, which is not installed "
                "(pip install 'airvla_synth[gsplat]')")
    cuda = _cuda_missing()
    return None if cuda is None else f"it needs a CUDA device and the gsplat package: {cuda}"


def _render_cpu(gaussians: Gaussians, cameras: list[Camera], bg: np.ndarray, sh_degree: int | None,
                device: str | None) -> list[tuple]:
    from airvla_synth.render import cpu as render_cpu  # lazy: numba compiles on import

    with prepared_cpu(gaussians) as prep:
        return [render_cpu.render_prepared(prep, c.T_CW, c.fx, c.fy, c.cx, c.cy, c.width, c.height, bg, sh_degree)
                for c in cameras]


def _render_torch(gaussians: Gaussians, cameras: list[Camera], bg: np.ndarray, sh_degree: int | None,
                  device: str | None) -> list[tuple]:
    import torch  # lazy: the torch backend is optional at run time

    from airvla_synth.render import torch_raster as render_torch  # lazy: imports torch

    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    t = [torch.as_tensor(a, device=dev) for a in (gaussians.means, gaussians.quats, gaussians.scales,
                                                   gaussians.opacities, gaussians.sh)]
    out = []
    with torch.no_grad():
        for c in cameras:
            viewmat = torch.as_tensor(c.T_CW, dtype=torch.float32, device=dev)
            K = torch.as_tensor(c.K, dtype=torch.float32, device=dev)
            rgb, depth, alpha = render_torch.rasterize(*t, viewmat, K, c.width, c.height, bg, sh_degree)
            out.append((rgb.cpu().numpy(), depth.cpu().numpy(), alpha.cpu().numpy()))
    return out


def _render_gsplat(gaussians: Gaussians, cameras: list[Camera], bg: np.ndarray, sh_degree: int | None,
                   device: str | None) -> list[tuple]:
    return render_gsplat.render_batch(gaussians, cameras, bg, sh_degree)


def _train_torch(*args):
    from airvla_synth.render import torch_raster as render_torch  # lazy: imports torch

    return render_torch.train_rasterize(*args)


def _train_gsplat(*args):
    return render_gsplat.train_rasterize(*args)


@dataclass(frozen=True)
class Backend:
    """One render backend, the only place it is defined.

    ``render(gaussians, cameras, background [3], sh_degree, device) -> [(rgb, depth, alpha)]`` (numpy,
    one per camera, the forward model above); ``missing()``: None when usable here, else why not (one
    line); ``device``: where splat training on it runs ("cuda", or "auto": CUDA when present, else
    CPU); ``train(means, quats, scales, opacities, sh, sh_degree, viewmat, K, width, height, background)
    -> (rgb [H, W, 3], alpha [H, W], (means2d, seen))``: its differentiable rasterizer for splat
    training (torch tensors; None: this backend does not train)."""

    name: str
    render: Callable[..., list[tuple]]
    missing: Callable[[], str | None] = lambda: None
    device: str = "auto"
    train: Callable | None = None


BACKENDS: dict[str, Backend] = {b.name: b for b in (
    Backend("cpu", _render_cpu),
    Backend("torch", _render_torch, train=_train_torch),
    Backend("gsplat", _render_gsplat, _gsplat_missing, device="cuda", train=_train_gsplat),
)}
"""Every render backend by name (the config's ``render.backend`` and ``train.backend`` take these or
"auto"). To add one: an entry here, its name in `RenderConfig.backend` (a test checks they agree), and
its column in the tests' backend loops."""

AUTO_ORDER = ("gsplat", "cpu")
"""Rendering's "auto": the first usable of these (fastest first)."""
TRAIN_AUTO_ORDER = ("gsplat", "torch")
"""Splat training's "auto": the first usable of these."""
BACKEND_NAMES = ("auto", *BACKENDS)


def gsplat_available() -> bool:
    """True when gsplat is installed and torch sees a CUDA device."""
    return BACKENDS["gsplat"].missing() is None


def backend_missing(name: str) -> str | None:
    """None when backend ``name`` is usable here, else why not (ValueError for an unknown name)."""
    if name not in BACKENDS:
        raise ValueError(f"unknown render backend {name!r}; expected one of {BACKEND_NAMES}")
    return BACKENDS[name].missing()


def resolve_backend(backend: str, auto: tuple[str, ...] = AUTO_ORDER) -> str:
    """The concrete backend for ``backend`` ("auto" -> the first usable of ``auto``); RuntimeError
    when the named one is not usable here, ValueError for an unknown name."""
    if backend not in BACKEND_NAMES:
        raise ValueError(f"unknown render backend {backend!r}; expected one of {BACKEND_NAMES}")
    if backend == "auto":
        return next(name for name in auto if BACKENDS[name].missing() is None)
    why = BACKENDS[backend].missing()
    if why is not None:
        raise RuntimeError(f"render backend {backend!r} is not usable here: {why}; use backend 'cpu' or 'torch'")
    return backend


def set_threads(threads: int) -> int:
    """CPU threads for the cpu backend (0 = all cores); returns the number in use."""
    from airvla_synth.render import cpu as render_cpu  # lazy: numba compiles on import

    return render_cpu.set_threads(threads)


_PREPARED = None


def prepared_cache():
    """The process's one `render_cache.PreparedCache` (made on first use), which the cpu backend's
    `render` and `render_batch` take a splat's prepared data from."""
    global _PREPARED
    from airvla_synth.render import cache as render_cache  # lazy: numba compiles on import

    if _PREPARED is None:
        _PREPARED = render_cache.PreparedCache()
    return _PREPARED


def prepared_cpu(gaussians: Gaussians):
    """``with prepared_cpu(g) as prep``: ``g``'s cpu-kernel data from `prepared_cache` (kept between
    calls while ``g`` is unchanged; see `render_cache.PreparedCache`)."""
    return prepared_cache().prepared(gaussians)


def _background(background) -> np.ndarray:
    bg = np.zeros(3) if background is None else np.asarray(background, dtype=np.float64).reshape(-1)
    if bg.size == 1:
        bg = np.repeat(bg, 3)
    if bg.shape != (3,):
        raise ValueError(f"background must be 3 values (rgb in [0, 1]), got shape {bg.shape}")
    return bg


def _finish(rgb, depth, alpha) -> Render:
    return Render(np.clip(np.asarray(rgb, dtype=np.float32), 0.0, 1.0), np.asarray(depth, dtype=np.float32),
                  np.clip(np.asarray(alpha, dtype=np.float32), 0.0, 1.0))


def render(gaussians: Gaussians, camera: Camera, backend: str = "auto", background=None,
           sh_degree: int | None = None) -> Render:
    """Render ``gaussians`` (world frame) from ``camera``; ``background`` rgb (default black);
    ``sh_degree`` caps the SH degree used (None = all the splat has). Called in a loop on the same
    unchanged splat, the cpu backend prepares it once (`prepared_cpu`)."""
    return render_batch(gaussians, [camera], backend, background, sh_degree)[0]


def render_batch(gaussians: Gaussians, cameras: list[Camera], backend: str = "auto", background=None,
                 sh_degree: int | None = None, device: str | None = None) -> list[Render]:
    """Render many cameras of one splat; per-splat work (covariances, uploads) is done once.

    ``device`` is the torch device of the "torch" backend (default: CUDA if available, else CPU)."""
    backend = resolve_backend(backend)
    bg = _background(background)
    cameras = list(cameras)
    if not cameras:
        return []
    return [_finish(*r) for r in BACKENDS[backend].render(gaussians, cameras, bg, sh_degree, device)]


POSED_PARTS_KEPT = 16
"""`StaticScene` keeps the prepared data of this many posed parts (the drone at the last apertures
seen; about 0.8 MB each), the oldest dropped first."""


class StaticScene:
    """A static splat prepared once, rendered with a moving part (e.g. the drone) added per frame.

    ``StaticScene(scene, backend).render(part, cameras)`` gives the images of
    ``render_batch(Gaussians.concatenate([scene, part]), cameras)``; on the cpu backend the scene's
    camera-independent data (3D covariances, contiguous copies) are prepared once, only the part's per
    call (with ``pose``, only moved per call), and through a camera seen before (a fixed external view)
    the scene alone is kept and only the window the part reaches is rendered again
    (`render_cpu.StaticPrepared.render_with_part`). Other backends concatenate (their per-splat work is
    on the device).
    """

    def __init__(self, scene: Gaussians, backend: str = "auto") -> None:
        self.scene = scene
        self.backend = resolve_backend(backend)
        self._cpu = None
        self._parts: dict[int, tuple[Gaussians, object]] = {}   # id(part) -> (part, its cpu Prepared)
        if self.backend == "cpu":
            from airvla_synth.render import cpu as render_cpu  # lazy: numba compiles on import

            self._cpu = render_cpu.StaticPrepared(render_cpu.prepare(scene))

    def render(self, part: Gaussians | None, cameras: list[Camera], background=None,
               sh_degree: int | None = None, pose: np.ndarray | None = None) -> list[Render]:
        """Render ``cameras`` of the scene plus ``part`` (world frame; None = the scene alone).

        ``pose`` (4x4 rigid, the part's frame -> world): ``part`` is then given in its own frame and
        rendered at ``pose``, as ``part.transformed(pose)`` would be. On the cpu backend a degree-0
        part (the drone) is then prepared once per part object and moved per call
        (`render_cpu.Prepared.moved`; equal to preparing the moved splat to float32 rounding), the
        cheap path for one asset flown through many frames; keep passing the same object."""
        if pose is not None and part is not None and (self._cpu is None or part.sh_degree != 0):
            part, pose = part.transformed(pose), None
        if self._cpu is None:
            g = self.scene if part is None else Gaussians.concatenate([self.scene, part])
            return render_batch(g, cameras, self.backend, background, sh_degree)
        from airvla_synth.render import cpu as render_cpu  # lazy: numba compiles on import

        bg = _background(background)
        if part is None:
            return [_finish(*render_cpu.render_prepared(self._cpu.scene, c.T_CW, c.fx, c.fy, c.cx, c.cy, c.width,
                                                         c.height, bg, sh_degree)) for c in cameras]
        if pose is None:
            prep = render_cpu.prepare(part)
        else:
            if id(part) not in self._parts:   # the part is held, so its id stays its own
                if len(self._parts) >= POSED_PARTS_KEPT:
                    del self._parts[next(iter(self._parts))]   # the oldest
                self._parts[id(part)] = (part, render_cpu.prepare(part))
            prep = self._parts[id(part)][1].moved(pose)
        return [_finish(*self._cpu.render_with_part(prep, c.T_CW, c.fx, c.fy, c.cx, c.cy, c.width, c.height, bg,
                                                    sh_degree)) for c in cameras]
