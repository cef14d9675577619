"""``airvla-synth render``: render the rig's cameras along the scene's course -> ``<work>/filmstrip.png``.

Loads the run's scene splat (`airvla_synth.stages.splat.load_scene_splat`), places the drone at
``--poses`` body poses along the nominal course (start -> gate centre -> after-gate point, yaw
along the path, `filmstrip.course_poses`), renders the external camera (with the drone drawn in),
the forward and the downward camera at ``resolution`` with ``render.backend``, and writes the
filmstrip (rows: external, forward, downward; columns: poses).
"""

from __future__ import annotations

import time

import numpy as np

DEFAULT_POSES = 6


def add_arguments(parser) -> None:
    parser.add_argument("--poses", type=int, default=DEFAULT_POSES, help="columns of the filmstrip (poses on the path)")


def render_course_views(gaussians, spec, T_WB: np.ndarray, resolution: int, backend: str, background,
                        aperture: float = 1.0) -> dict[str, list[np.ndarray]]:
    """RGB images {external, forward, downward: [len(T_WB) x (res, res, 3)]} at body poses ``T_WB``."""
    from airvla_synth.compositing.external import render_external_episode
    from airvla_synth.render.api import render_batch
    from airvla_synth.scene.cameras import CameraRig

    rig = CameraRig.from_spec(spec.cameras)
    ext = rig.camera("external", None, resolution)
    out = {"external": [r.rgb for r in render_external_episode(gaussians, T_WB, np.full(len(T_WB), aperture), ext,
                                                                backend, background)]}
    for name in ("forward", "downward"):
        out[name] = [r.rgb for r in render_batch(gaussians, rig.cameras_along(name, T_WB, resolution), backend,
                                                  background)]
    return out


def main(config, args) -> str:
    from airvla_synth.errors import InputError
    from airvla_synth.figures import course_poses, write_filmstrip
    from airvla_synth.render.api import resolve_backend, set_threads
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.stages.splat import load_scene_splat

    n = int(getattr(args, "poses", DEFAULT_POSES))
    if n < 1:
        raise InputError("--poses must be at least 1", None, "--poses")
    try:
        backend = resolve_backend(config.render.backend)
    except RuntimeError as exc:  # gsplat asked for on a machine without it / without CUDA
        raise InputError(str(exc), None, "render.backend") from exc
    spec = load_scene(config.scene)
    gaussians = load_scene_splat(config)
    if backend == "cpu":
        set_threads(config.render.threads)
    T_WB = course_poses(spec, n)
    start = time.perf_counter()
    images = render_course_views(gaussians, spec, T_WB, config.resolution, backend, config.render.background)
    elapsed = time.perf_counter() - start
    frames = sum(len(v) for v in images.values())
    titles = [f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})" for p in T_WB[:, :3, 3]]
    path = write_filmstrip(images, config.work_path / "filmstrip.png", titles,
                           suptitle=f"{spec.name}: {len(gaussians)} Gaussians, {config.resolution} px, {backend}")
    return (f"{frames} frames ({len(images)} cameras x {n} poses) of {len(gaussians)} Gaussians at "
            f"{config.resolution} px, backend {backend}, {frames / elapsed:.1f} fps -> {path}")
