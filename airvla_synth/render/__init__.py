"""Rendering Gaussian splats from pinhole cameras: one forward model (`model`), three backends.

`render`, `render_batch`, `StaticScene` (a static room plus a moving part), `set_threads` and
`Render` live in `airvla_synth.render.api`; the numba kernel in `cpu`, the differentiable torch
rasterizer in `torch_raster`, gsplat in `gsplat_backend`, real spherical harmonics in `sh`
(README.md: the kernel's phases and measured numbers).
"""

from airvla_synth.render.api import Render, StaticScene, render, render_batch, resolve_backend, set_threads

__all__ = ["Render", "StaticScene", "render", "render_batch", "resolve_backend", "set_threads"]
