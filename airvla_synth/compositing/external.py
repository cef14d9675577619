"""The drone drawn into the external (fixed scene) camera's view.

A static room splat has no drone in it, but real external footage always shows the drone.
For the external camera only, the drone asset splat (body frame FLU, origin at the CoM, from
`airvla_synth.splats.drone_asset.drone_splat`) is posed at the episode's ``T_WB(t)`` with its
gripper at aperture ``a(t)`` and concatenated with the scene splat. Body cameras never render
it (they see only the composited gripper layer, see `composite`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians

DRONE_PARTS = ("body", "arms", "gripper")


def drone_at(T_WB: np.ndarray, aperture: float, parts: Sequence[str] = DRONE_PARTS) -> Gaussians:
    """The drone asset (``parts``) with the gripper at ``aperture`` in [0, 1], posed at T_WB (4x4, body -> world)."""
    from airvla_synth.splats.drone_asset import drone_splat

    return drone_splat(float(np.clip(aperture, 0.0, 1.0)), parts=tuple(parts)).transformed(np.asarray(T_WB, float))


def scene_with_drone(scene: Gaussians, T_WB: np.ndarray, aperture: float) -> Gaussians:
    """The scene splat plus the whole drone posed at ``T_WB`` with the gripper at ``aperture``
    (for the external camera only)."""
    return Gaussians.concatenate([scene, drone_at(T_WB, aperture)])


def render_external_episode(scene: Gaussians, T_WB: np.ndarray, apertures: np.ndarray, camera: Camera,
                            backend: str = "auto", background=None, progress: bool = False) -> list:
    """Render ``camera`` (the fixed external view) over an episode with the drone drawn in.

    ``T_WB`` [T, 4, 4] body poses, ``apertures`` [T] gripper apertures, ``background`` rgb as for
    `airvla_synth.render.api.render`; returns one `Render` (rgb, depth, alpha) per frame, each the
    render of `scene_with_drone`. On the cpu backend the scene's camera-independent data are prepared
    once per episode and only the drone's per frame (the same image, less work).
    """
    from airvla_synth.render.api import render, resolve_backend
    from airvla_synth.splats.drone_asset import drone_splat

    T_WB = np.asarray(T_WB, float).reshape(-1, 4, 4)
    apertures = np.asarray(apertures, float).reshape(-1)
    if len(apertures) != len(T_WB):
        raise ValueError(f"{len(apertures)} apertures for {len(T_WB)} poses")
    bodies: dict[float, Gaussians] = {}  # the asset per distinct aperture, built once
    frames = range(len(T_WB))
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="external view", unit="frame")
    cpu = resolve_backend(backend) == "cpu"
    static = _StaticScene(scene) if cpu else None
    out = []
    for t in frames:
        a = float(np.clip(apertures[t], 0.0, 1.0))
        if a not in bodies:
            bodies[a] = drone_splat(a, parts=DRONE_PARTS)
        drone = bodies[a].transformed(T_WB[t])
        if static is not None:
            out.append(static.render_with(drone, camera, background))
        else:
            out.append(render(Gaussians.concatenate([scene, drone]), camera, backend=backend, background=background))
    return out


class _StaticScene:
    """The cpu renderer's prepared data of a static scene, joined with a moving part per frame.

    Equal to preparing ``Gaussians.concatenate([scene, part])`` (same order, SH padded the same way).
    """

    def __init__(self, scene: Gaussians) -> None:
        from airvla_synth.render import cpu as render_cpu

        self.prep = render_cpu.prepare(scene)
        self.buffer = None

    def render_with(self, part: Gaussians, camera: Camera, background):
        from airvla_synth.render import cpu as render_cpu
        from airvla_synth.render.api import Render

        s, d = self.prep, render_cpu.prepare(part)
        n, m = len(s.means), len(d.means)
        k = max(s.sh.shape[1], d.sh.shape[1])
        buf = self.buffer
        if buf is None or len(buf.means) != n + m or buf.sh.shape[1] != k:
            sh = np.zeros((n + m, k, 3), np.float32)
            sh[:n, :s.sh.shape[1]] = s.sh
            buf = render_cpu.Prepared(np.concatenate([s.means, d.means]), np.concatenate([s.cov3d, d.cov3d]),
                                      np.concatenate([s.opacities, d.opacities]), sh, max(s.sh_degree, d.sh_degree))
            self.buffer = buf
        buf.means[n:], buf.cov3d[n:], buf.opacities[n:] = d.means, d.cov3d, d.opacities
        buf.sh[n:] = 0.0
        buf.sh[n:, :d.sh.shape[1]] = d.sh
        buf.sh_degree = max(s.sh_degree, d.sh_degree)
        bg = np.zeros(3) if background is None else np.broadcast_to(np.asarray(background, float).reshape(-1), 3)
        c = camera
        rgb, depth, alpha = render_cpu.render_prepared(buf, c.T_CW, c.fx, c.fy, c.cx, c.cy, c.width, c.height, bg)
        return Render(np.clip(rgb, 0.0, 1.0), depth, np.clip(alpha, 0.0, 1.0))
