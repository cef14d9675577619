"""The drone drawn into the external (fixed scene) camera's view.

A static room splat has no drone in it, but real external footage always shows the drone.
For the external camera only, the drone asset splat (body frame FLU, origin at the CoM, from
`airvla_synth.scene.drone_asset.drone_splat`) is posed at the episode's ``T_WB(t)`` with its
gripper at aperture ``a(t)`` and concatenated with the scene splat. Body cameras never render
it (they see only the composited gripper layer, see `composite`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from airvla_synth.scene.cameras import Camera
from airvla_synth.scene.gaussians import Gaussians

DRONE_PARTS = ("body", "arms", "gripper")


def drone_at(T_WB: np.ndarray, aperture: float, parts: Sequence[str] = DRONE_PARTS) -> Gaussians:
    """The drone asset (``parts``) with the gripper at ``aperture`` in [0, 1], posed at T_WB (4x4, body -> world)."""
    from airvla_synth.scene.drone_asset import drone_splat

    return drone_splat(float(np.clip(aperture, 0.0, 1.0)), parts=tuple(parts)).transformed(np.asarray(T_WB, float))


def scene_with_drone(scene: Gaussians, T_WB: np.ndarray, aperture: float) -> Gaussians:
    """The scene splat plus the whole drone posed at ``T_WB`` with the gripper at ``aperture``
    (for the external camera only)."""
    return Gaussians.concatenate([scene, drone_at(T_WB, aperture)])


def render_external_episode(scene: Gaussians, T_WB: np.ndarray, apertures: np.ndarray, camera: Camera,
                            backend: str = "auto", background=None, progress: bool = False) -> list:
    """Render ``camera`` (the fixed external view) over an episode with the drone drawn in.

    ``T_WB`` [T, 4, 4] body poses, ``apertures`` [T] gripper apertures, ``background`` rgb as for
    `airvla_synth.scene.render.render`; returns one `Render` (rgb, depth, alpha) per frame.
    """
    from airvla_synth.scene.drone_asset import drone_splat
    from airvla_synth.scene.render import render

    T_WB = np.asarray(T_WB, float).reshape(-1, 4, 4)
    apertures = np.asarray(apertures, float).reshape(-1)
    if len(apertures) != len(T_WB):
        raise ValueError(f"{len(apertures)} apertures for {len(T_WB)} poses")
    bodies: dict[float, Gaussians] = {}  # the asset per distinct aperture, built once
    frames = range(len(T_WB))
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="external view", unit="frame")
    out = []
    for t in frames:
        a = float(np.clip(apertures[t], 0.0, 1.0))
        if a not in bodies:
            bodies[a] = drone_splat(a, parts=DRONE_PARTS)
        splat = Gaussians.concatenate([scene, bodies[a].transformed(T_WB[t])])
        out.append(render(splat, camera, backend=backend, background=background))
    return out
