"""One episode's look: drawn from its own random stream, applied to the cameras' poses and pixels.

`draw_look(cfg, seed, attempt)` draws a `Look` from `stream_rng(seed, APPEARANCE, attempt)` (its own
stream: the flight's draws are the same with appearance on or off). `Look.rig_spec(spec)` is the scene
spec with every camera's mount moved (a few mm and degrees) and its field of view changed, so the renders
see from there; `Look.apply(images, rng)` is the sensor: float [F, H, W, 3] linear in [0, 1] (or uint8) ->
exposure gain 2^ev, white-balance gains (2^t, 1, 2^-t), gamma (value^gamma), Gaussian blur, then Gaussian noise,
clipped and quantized to uint8. The episodes stage applies it to every camera after the gripper is
composited on the downward view (the gripper is seen by the same sensor) and logs `Look.record()` with
the episode. Image frame: OpenCV pixels; the mount offsets are in the body frame (FLU) for the body
cameras and in the world for the external one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.appearance.config import AppearanceConfig
from airvla_synth.pixels import to_float, to_uint8
from airvla_synth.randomness import APPEARANCE, stream_rng
from airvla_synth.scene.spec import SceneSpec

CAMERAS = ("forward", "downward", "external")
MIN_BLUR_PX = 0.3
"""A blur sigma below this is no blur."""


@dataclass(frozen=True)
class CameraMount:
    """One camera's mount jitter: ``offset_m`` [3] (body frame for body cameras, world for the external
    one), ``rotation_deg`` [3] (a rotation vector in the camera's own axes, deg), ``hfov_deg`` added."""

    offset_m: tuple[float, float, float]
    rotation_deg: tuple[float, float, float]
    hfov_deg: float


@dataclass(frozen=True)
class Look:
    """One episode's sensor and mounts (see the module docstring)."""

    exposure_ev: float
    white_balance: tuple[float, float, float]
    gamma: float
    noise_std: float
    blur_px: float
    mounts: dict[str, CameraMount]

    def record(self) -> dict:
        """The draws as flat JSON values (``appearance.*`` keys of the episode's synthesis record)."""
        out = {"appearance.exposure_ev": self.exposure_ev, "appearance.white_balance": list(self.white_balance),
               "appearance.gamma": self.gamma, "appearance.noise_std": self.noise_std,
               "appearance.blur_px": self.blur_px}
        for cam, m in self.mounts.items():
            out[f"appearance.{cam}.offset_m"] = list(m.offset_m)
            out[f"appearance.{cam}.rotation_deg"] = list(m.rotation_deg)
            out[f"appearance.{cam}.hfov_deg"] = m.hfov_deg
        return out

    def rig_spec(self, spec: SceneSpec) -> SceneSpec:
        """``spec`` with each camera of the rig moved by its mount jitter and its hfov changed."""
        cams = spec.cameras
        new = {}
        for cam in CAMERAS:
            c = getattr(cams, cam)
            m = self.mounts.get(cam)
            if m is None:
                new[cam] = c
                continue
            hfov = float(np.clip(c.hfov_deg + m.hfov_deg, 5.0, 170.0))
            if cam == "external":
                axis = np.asarray(c.look_at, float) - np.asarray(c.position, float)
                R_WC = geo.look_at(np.asarray(c.position, float), np.asarray(c.look_at, float))[:3, :3]
                R = _rotation(R_WC, m.rotation_deg)
                pos = np.asarray(c.position, float) + np.asarray(m.offset_m)
                new[cam] = dataclasses.replace(c, position=_floats(pos), look_at=_floats(pos + R @ axis),
                                               hfov_deg=hfov)
            else:
                z = np.asarray(c.optical_axis, float)
                z /= np.linalg.norm(z)
                y = np.asarray(c.image_down, float)
                y = y - (y @ z) * z
                y /= np.linalg.norm(y)
                R = _rotation(np.stack([np.cross(y, z), y, z], axis=1), m.rotation_deg)
                new[cam] = dataclasses.replace(c, position=_floats(np.asarray(c.position, float) + m.offset_m),
                                               optical_axis=_floats(R @ z), image_down=_floats(R @ y),
                                               hfov_deg=hfov)
        return dataclasses.replace(spec, cameras=dataclasses.replace(cams, **new))

    def apply(self, images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The sensor applied to frames [F, H, W, 3] (uint8, or float in [0, 1]) -> uint8 (frame by frame, in
        place on a float32 copy of one frame at a time)."""
        images = np.asarray(images)
        out = np.empty(images.shape, np.uint8)
        gain = np.float32(2.0 ** self.exposure_ev) * np.asarray(self.white_balance, np.float32)
        gamma = np.float32(self.gamma)
        for k in range(len(images)):
            x = to_float(images[k]) if images.dtype == np.uint8 else np.array(images[k], dtype=np.float32)
            x *= gain
            np.clip(x, 0.0, 1.0, out=x)
            if gamma != 1.0:
                np.power(x, gamma, out=x)
            if self.blur_px >= MIN_BLUR_PX:
                x = _blur(x, self.blur_px)
            if self.noise_std > 0:
                x += np.float32(self.noise_std) * rng.standard_normal(x.shape, dtype=np.float32)
            out[k] = to_uint8(np.clip(x, 0.0, 1.0, out=x))
        return out


def _floats(v) -> list[float]:
    return [float(a) for a in v]


def _rotation(R_frame: np.ndarray, rotation_deg) -> np.ndarray:
    """World rotation of a rotation vector ``rotation_deg`` given in the frame whose axes are R_frame's columns."""
    rv = np.deg2rad(np.asarray(rotation_deg, dtype=float))
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.eye(3)
    local = geo.quat_to_rotmat(geo.quat_from_axis_angle(rv / angle, angle))
    return R_frame @ local @ R_frame.T


def _blur(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of one frame [H, W, 3] (kernel to 3 sigma, separable), edges replicated."""
    r = max(1, int(np.ceil(3.0 * sigma)))
    return cv2.GaussianBlur(x, (2 * r + 1, 2 * r + 1), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REPLICATE)


def neutral_look() -> Look:
    """The look that changes nothing but quantization (no jitter, unit gains, no noise or blur)."""
    return Look(0.0, (1.0, 1.0, 1.0), 1.0, 0.0, 0.0, {})


def draw_look(cfg: AppearanceConfig, seed: int, attempt: int) -> Look:
    """Episode ``attempt``'s look in a run with ``seed`` (its own random stream)."""
    rng = stream_rng(seed, APPEARANCE, attempt)
    ev = float(rng.uniform(*cfg.exposure_ev))
    t = float(rng.uniform(*cfg.white_balance))
    r, b = 2.0 ** t, 2.0 ** -t
    gamma = float(2.0 ** rng.uniform(*cfg.gamma))
    noise = float(rng.uniform(*cfg.noise_std))
    blur = float(rng.uniform(*cfg.blur_px))
    mounts = {}
    for cam in CAMERAS:
        mounts[cam] = CameraMount(tuple(float(v) for v in 1e-3 * rng.uniform(-cfg.mount_mm, cfg.mount_mm, 3)),
                                  tuple(float(v) for v in rng.uniform(-cfg.mount_deg, cfg.mount_deg, 3)),
                                  float(rng.uniform(-cfg.hfov_deg, cfg.hfov_deg)))
    return Look(ev, (float(r), 1.0, float(b)), gamma, noise, blur, mounts)


def noise_rng(seed: int, attempt: int, camera: str) -> np.random.Generator:
    """The sensor-noise generator of one camera of episode ``attempt`` (a stream apart from the look's draws)."""
    return np.random.default_rng([int(seed), int(attempt), APPEARANCE, 1 + CAMERAS.index(camera)])
