"""One episode from a flown trajectory: the states at the frame instants, the three camera
views rendered there, and the dataset frames (state, action, images).

The trajectory is the control-rate log of the closed loop (``t`` [T] s, ``x`` [T, 10] =
p, v, q_WB (w, x, y, z) in the world frame; gripper aperture and command [T]). Frames are
taken at ``t_k = t_0 + k / fps`` (k = 0 .. while t_k <= t_end): positions and apertures are
interpolated linearly, attitudes by normalized linear interpolation of neighbouring
quaternions (exact where a frame instant is a control instant, the usual case since
``control_hz`` is a multiple of ``fps``), the gripper command held from the last control
instant (zero-order hold, as the controls are).

Views: the body cameras (forward, downward) are placed by ``T_WB @ T_BC`` of the rig; the
external scene camera sees the scene with the drone drawn in at ``T_WB``; the downward view
gets the gripper composited for the frame's aperture.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.compositing.composite import composite_episode
from airvla_synth.compositing.config import CompositingConfig
from airvla_synth.compositing.external import render_external_episode
from airvla_synth.dynamics.state import ATTITUDE, POSITION
from airvla_synth.export import schema
from airvla_synth.export.lerobot import EpisodeData
from airvla_synth.pixels import to_uint8
from airvla_synth.render.api import Render, render_batch
from airvla_synth.render.config import RenderConfig
from airvla_synth.scene.cameras import CameraRig, ImageSize


@dataclass(frozen=True)
class FrameStates:
    """The flown state at each frame instant. World frame, metres, seconds from the episode start."""

    t: np.ndarray
    """[F] frame instants, s (0, 1/fps, ...)."""
    p: np.ndarray
    """[F, 3] positions."""
    q: np.ndarray
    """[F, 4] attitudes q_WB (w, x, y, z)."""
    aperture: np.ndarray
    """[F] gripper aperture in [0, 1] (1 = open)."""
    command: np.ndarray
    """[F] gripper command in [-1, 1] (+1 = close)."""
    setpoint: np.ndarray | None = None
    """[F, 4] the frame command executed from each frame to the next (x, y, z world m, yaw rad; the last frame's
    its own pose): what the dataset's action names; None: a log without commands (the next frame's state)."""
    last_commanded: bool = False
    """``setpoint[-1]`` is a command flown from the last frame (a DAgger label), not its own pose: the dataset's
    last action names it (`export.schema.actions_from_flown`'s ``hold_last``)."""

    def __len__(self) -> int:
        return len(self.t)

    @property
    def yaw(self) -> np.ndarray:
        return geo.yaw_from_quat(self.q)

    @property
    def T_WB(self) -> np.ndarray:
        """[F, 4, 4] body -> world."""
        return geo.pose_to_transform(self.p, self.q)


def frame_times(t: np.ndarray, fps: int) -> np.ndarray:
    """Frame instants k / fps (relative to ``t[0]``) covered by the log ``t``."""
    t = np.asarray(t, dtype=float)
    duration = t[-1] - t[0]
    n = int(np.floor(duration * fps + 1e-6)) + 1
    return np.arange(n) / fps


def sample_frames(t: np.ndarray, x: np.ndarray, aperture: np.ndarray, command: np.ndarray, fps: int,
                  setpoint: np.ndarray | None = None) -> FrameStates:
    """The states of a control-rate log (``t`` [T], ``x`` [T, 10]) at the frame instants; ``setpoint`` [T, 4]:
    the executed frame commands of the log (`dynamics.executor.fly_frames`), held like the gripper command."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    rel = t - t[0]
    tf = frame_times(t, fps)
    # segment index i with rel[i] <= tf < rel[i+1], and the fraction along it
    i = np.clip(np.searchsorted(rel, tf + 1e-9, side="right") - 1, 0, len(t) - 1)
    j = np.minimum(i + 1, len(t) - 1)
    span = np.where(j > i, rel[j] - rel[i], 1.0)
    s = np.clip((tf - rel[i]) / span, 0.0, 1.0)
    s[np.abs(tf - rel[i]) < 1e-9] = 0.0
    p = (1 - s)[:, None] * x[i, POSITION] + s[:, None] * x[j, POSITION]
    qa, qb = x[i, ATTITUDE], x[j, ATTITUDE]
    sign = np.where(np.sum(qa * qb, axis=1) < 0, -1.0, 1.0)[:, None]
    q = geo.quat_normalize((1 - s)[:, None] * qa + s[:, None] * sign * qb)
    ap = np.asarray(aperture, dtype=float)
    ap = (1 - s) * ap[i] + s * ap[j]
    cmd = np.asarray(command, dtype=float)[i]
    sp = None if setpoint is None else np.asarray(setpoint, dtype=float)[i]
    return FrameStates(t=tf, p=p, q=q, aperture=ap, command=cmd, setpoint=sp)


def dataset_episode(frames: FrameStates, images: dict[str, np.ndarray], task: str,
                    synthesis: dict | None = None, layout: schema.DatasetSchema | None = None) -> EpisodeData:
    """The dataset episode: state at each frame and the action naming the frame command executed from it
    (``frames.setpoint``), as ``layout`` defines them (`schema.DatasetSchema.state_and_action`; None: the default
    layout, delta)."""
    hold = not frames.last_commanded
    if layout is None:
        state, action = schema.state_and_action(frames.p, frames.q, frames.aperture, frames.command,
                                                setpoint=frames.setpoint, hold_last=hold)
    else:
        state, action = layout.state_and_action(frames.p, frames.q, frames.aperture, frames.command,
                                                setpoint=frames.setpoint, hold_last=hold)
    return EpisodeData(images=images, state=state, action=action, task=task, synthesis=dict(synthesis or {}))


@dataclass
class Views:
    """Rendered views of an episode: camera -> uint8 [F, H, W, 3], and seconds per step."""

    images: dict[str, np.ndarray]
    timings: dict[str, float] = field(default_factory=dict)


def _frames_uint8(renders: list[Render]) -> np.ndarray:
    """uint8 [F, H, W, 3] of the renders' rgb (`to_uint8` frame by frame, no float copy of the episode)."""
    out = np.empty((len(renders), *renders[0].rgb.shape), np.uint8)
    for k, r in enumerate(renders):
        out[k] = to_uint8(r.rgb)
    return out


def render_views(render: RenderConfig, compositing: CompositingConfig, spec, gaussians, frames: FrameStates,
                 library, sizes: dict[str, ImageSize],
                 on_view: Callable[[str, np.ndarray], None] | None = None,
                 sensor: Callable[[str, np.ndarray], np.ndarray] | None = None) -> Views:
    """Render external (drone drawn in), forward and downward (gripper composited) at every frame.

    ``render``: the backend and background; ``compositing``: the gripper layer's feather and lookup;
    ``spec``: the `SceneSpec` (camera rig); ``gaussians``: the scene splat; ``library``: the gripper
    `GripperLibrary`; ``sizes``: the cameras to render and the image size of each (a dataset schema's
    ``image_sizes``). ``on_view(camera, uint8 [F, H, W, 3])``
    is called as soon as a camera's images are final (forward, external, then downward after
    compositing), e.g. to start encoding it while the others render. ``sensor(camera, images) -> uint8``
    (the episode's look, `airvla_synth.appearance.look.Look.apply`) is applied to each camera's final
    images first (after the gripper is composited on the downward view).
    """
    rig = CameraRig.from_spec(spec.cameras)
    T_WB = frames.T_WB
    timings: dict[str, float] = {}
    images: dict[str, np.ndarray] = {}

    def final(cam: str, img: np.ndarray) -> None:
        if sensor is not None:
            img = sensor(cam, img)
        images[cam] = img if img.dtype == np.uint8 else to_uint8(img)
        if on_view is not None:
            on_view(cam, images[cam])

    background = tuple(render.background)
    start = time.perf_counter()
    for cam in (c for c in ("forward", "downward") if c in sizes):
        cams = rig.cameras_along(cam, T_WB, sizes[cam])
        renders = render_batch(gaussians, cams, backend=render.backend, background=background)
        if cam == "forward":   # final as rendered: straight to bytes, frame by frame (no float stack)
            final(cam, _frames_uint8(renders))
        else:                  # composited first, in float
            images[cam] = np.stack([r.rgb for r in renders], dtype=np.float32)
    external_start = time.perf_counter()
    if "external" in sizes:
        external = rig.camera("external", None, sizes["external"])
        renders = render_external_episode(gaussians, T_WB, frames.aperture, external, backend=render.backend,
                                          background=background)
        final("external", _frames_uint8(renders))
    timings["render"] = time.perf_counter() - start
    timings["render_external"] = time.perf_counter() - external_start  # part of "render"

    start = time.perf_counter()
    if "downward" in images:
        final("downward", composite_episode(images["downward"], frames.aperture, library,
                                            compositing.feather_px, mode=compositing.lookup))
    timings["composite"] = time.perf_counter() - start
    return Views(images=images, timings=timings)
