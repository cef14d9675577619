"""The camera preview (``airvla-synth render``): the rig's three cameras along the scene's course.

`course_poses` places the drone at body poses along the nominal course (start -> gate centre ->
after-gate point, level, yaw along the path); `render_course_views` renders the external camera
(with the drone drawn in), the forward and the downward camera there; `preview_stage` writes
``<work>/filmstrip.png`` (rows: external, forward, downward; columns: poses).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.compositing.external import render_external_episode
from airvla_synth.figures import write_filmstrip
from airvla_synth.render.api import render_batch, resolve_backend
from airvla_synth.scene.cameras import CameraRig, ImageSize
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.stages.splat import load_scene_splat

FILMSTRIP_NAME = "filmstrip.png"


def course_poses(spec: SceneSpec, n: int) -> np.ndarray:
    """``n`` body poses T_WB [n, 4, 4] evenly spaced (by arc length) on the straight segments
    start -> gate centre -> after-gate point, level, yaw facing along the segment."""
    pts = np.array([spec.course.start_position, spec.gate.center, spec.course.after_gate], dtype=float)
    seg = np.diff(pts, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    out = np.empty((n, 4, 4))
    for k, s in enumerate(np.linspace(0.0, cum[-1], n)):
        i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        p = pts[i] + seg[i] * (s - cum[i]) / max(lengths[i], 1e-12)
        yaw = np.arctan2(seg[i, 1], seg[i, 0])
        out[k] = geo.pose_to_transform(p, geo.quat_from_yaw(yaw))
    return out


def render_course_views(gaussians: Gaussians, spec: SceneSpec, T_WB: np.ndarray, resolution: int | ImageSize,
                        backend: str, background, aperture: float = 1.0) -> dict[str, list[np.ndarray]]:
    """RGB images {external, forward, downward: [len(T_WB) x (H, W, 3)]} at body poses ``T_WB``
    (``resolution``: N px square or an `ImageSize`)."""
    resolution = ImageSize.parse(resolution)
    rig = CameraRig.from_spec(spec.cameras)
    ext = rig.camera("external", None, resolution)
    out = {"external": [r.rgb for r in render_external_episode(gaussians, T_WB, np.full(len(T_WB), aperture), ext,
                                                                backend, background)]}
    for name in ("forward", "downward"):
        out[name] = [r.rgb for r in render_batch(gaussians, rig.cameras_along(name, T_WB, resolution), backend,
                                                  background)]
    return out


def preview_stage(config, poses: int) -> tuple[Path, str]:
    """Render ``poses`` columns of the three cameras and write ``<work>/filmstrip.png``;
    returns (path, one-line summary)."""
    backend = resolve_backend(config.render.backend)
    spec = load_scene(config.scene)
    gaussians = load_scene_splat(config)
    T_WB = course_poses(spec, poses)
    start = time.perf_counter()
    images = render_course_views(gaussians, spec, T_WB, config.image_size, backend, config.render.background)
    elapsed = time.perf_counter() - start
    frames = sum(len(v) for v in images.values())
    titles = [f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})" for p in T_WB[:, :3, 3]]
    path = write_filmstrip(images, config.work_path / FILMSTRIP_NAME, titles,
                           suptitle=f"{spec.name}: {len(gaussians)} Gaussians, {config.resolution} px, {backend}")
    return path, (f"{frames} frames ({len(images)} cameras x {poses} poses) of {len(gaussians)} Gaussians at "
                  f"{config.resolution} px, backend {backend}, {frames / elapsed:.1f} fps -> {path}")
