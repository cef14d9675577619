"""The drone as a Gaussian splat: a Starling-2-class quadrotor with a two-finger gripper.

`drone_splat(aperture, parts)` is built in the BODY frame (FLU: x forward, y left, z up;
metres; origin at the centre of mass). Move it into the world with
``drone_splat(a).transformed(T_WB)``.

Geometry (X configuration): motors on the diagonals at ``MOTOR_RADIUS_M`` from the centre
(0.25 m motor to motor across), a dark body box, four arms, motor bells and translucent
rotor discs with two opaque blades each. The gripper hangs under the body: a servo housing,
a rail along body y and two light-grey fingers (``FINGER_LENGTH_M`` long, black grip stripes
and tip pads) that slide symmetrically in body y; the inner gap between them is
``CLOSED_GAP_M + aperture * (OPEN_GAP_M - CLOSED_GAP_M)`` (aperture 1 = open, 0 = closed).
Seen from the downward camera (body (0.05, 0, -0.04), looking along body -z, image top =
body +x, hfov 100) the fingers fill the lower middle of the image (see `gripper_image_box`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.procedural import (
    banded_texture,
    box_gaussians,
    disc_gaussians,
    ellipsoid_gaussians,
    solid_texture,
)

PARTS = ("body", "arms", "gripper")
"""Part names: ``body`` (centre box), ``arms`` (arms, motors, rotor discs), ``gripper``."""

MOTOR_RADIUS_M = 0.125
"""Centre to motor axis, m (0.25 m motor to motor across the diagonal)."""
ROTOR_RADIUS_M = 0.062
BODY_SIZE_M = (0.11, 0.07, 0.035)
BODY_CENTER_M = (0.0, 0.0, 0.004)

GRIPPER_X_M = -0.012
"""Body x of the gripper's finger plane."""
GRIPPER_TOP_Z_M = -0.0295
"""Body z of the top of the servo housing (just under the body)."""
HOUSING_SIZE_M = (0.045, 0.05, 0.022)
RAIL_SIZE_M = (0.014, 0.085, 0.007)
FINGER_LENGTH_M = 0.08
FINGER_WIDTH_M = 0.016
"""Finger size along body x."""
FINGER_THICKNESS_M = 0.006
"""Finger size along body y (the closing direction)."""
OPEN_GAP_M = 0.04
CLOSED_GAP_M = 0.01
"""Inner gap between the fingers at aperture 1 (open) and 0 (closed), m."""

DARK = np.array([0.09, 0.09, 0.1])
FINGER_GREY = np.array([0.82, 0.82, 0.8])
GRIP_BLACK = np.array([0.03, 0.03, 0.03])


def finger_gap(aperture: float) -> float:
    """Inner gap (m) between the two fingers at ``aperture`` in [0, 1] (1 = open)."""
    a = float(np.clip(aperture, 0.0, 1.0))
    return CLOSED_GAP_M + a * (OPEN_GAP_M - CLOSED_GAP_M)


def finger_centers(aperture: float) -> np.ndarray:
    """Body-frame centres [2, 3] of the left (+y) and right (-y) fingers."""
    y = 0.5 * finger_gap(aperture) + 0.5 * FINGER_THICKNESS_M
    z = _finger_top_z() - 0.5 * FINGER_LENGTH_M
    return np.array([[GRIPPER_X_M, y, z], [GRIPPER_X_M, -y, z]])


def _finger_top_z() -> float:
    return GRIPPER_TOP_Z_M - HOUSING_SIZE_M[2] - RAIL_SIZE_M[2]


def _rng(tag: int) -> np.random.Generator:
    return np.random.default_rng([20260, tag])


def _body() -> Gaussians:
    rng = _rng(0)
    logo = banded_texture(rng, DARK, (1.0, 0.0, 0.0), band=(0.3, 0.3, 0.34), widths=(0.004, 0.01),
                          gaps=(0.01, 0.03), noise_cell=0.01)
    shell = box_gaussians(BODY_CENTER_M, np.eye(3), BODY_SIZE_M, 0.004, solid_texture(DARK, rng, 0.25, 0.01), rng,
                          faces=("+x", "-x", "+y", "-y", "-z"))
    top_c = np.asarray(BODY_CENTER_M) + [0.0, 0.0, 0.5 * BODY_SIZE_M[2]]
    top = box_gaussians(top_c, np.eye(3), (BODY_SIZE_M[0], BODY_SIZE_M[1], 1e-4), 0.004, logo, rng, faces=("+z",))
    # the two cameras' housings at the front and underneath
    lens = ellipsoid_gaussians([0.5 * BODY_SIZE_M[0] + 0.004, 0.0, 0.01], np.eye(3), (0.005, 0.009, 0.009), 0.002,
                               solid_texture((0.02, 0.02, 0.05)))
    return Gaussians.concatenate([shell, top, lens])


def _arms() -> Gaussians:
    rng = _rng(1)
    parts = []
    for k, yaw in enumerate(np.deg2rad([45.0, 135.0, -135.0, -45.0])):
        R = geo.quat_to_rotmat(geo.quat_from_yaw(yaw))
        d = R[:, 0]
        motor = MOTOR_RADIUS_M * d
        parts.append(box_gaussians(0.5 * motor + [0, 0, 0.002], R, (MOTOR_RADIUS_M, 0.016, 0.01), 0.004,
                                   solid_texture(DARK * 1.3, rng, 0.2, 0.01), rng,
                                   faces=("+y", "-y", "+z", "-z")))
        parts.append(ellipsoid_gaussians(motor + [0, 0, 0.012], np.eye(3), (0.014, 0.014, 0.012), 0.003,
                                         solid_texture((0.35, 0.35, 0.38) if k < 2 else (0.6, 0.1, 0.1))))
        hub = motor + [0.0, 0.0, 0.027]
        parts.append(disc_gaussians(hub, (0, 0, 1), ROTOR_RADIUS_M, 0.008, solid_texture((0.2, 0.2, 0.22)),
                                    inner_radius=0.006, opacity=0.25))
        blade_dir = geo.quat_to_rotmat(geo.quat_from_yaw(yaw + 0.6 * k))
        parts.append(box_gaussians(hub + [0, 0, 0.001], blade_dir, (2 * ROTOR_RADIUS_M * 0.95, 0.012, 1e-4), 0.004,
                                   solid_texture((0.12, 0.12, 0.12)), rng, faces=("+z", "-z")))
    return Gaussians.concatenate(parts)


def _gripper(aperture: float) -> Gaussians:
    rng = _rng(2)
    x = GRIPPER_X_M
    housing_c = (x, 0.0, GRIPPER_TOP_Z_M - 0.5 * HOUSING_SIZE_M[2])
    rail_c = (x, 0.0, GRIPPER_TOP_Z_M - HOUSING_SIZE_M[2] - 0.5 * RAIL_SIZE_M[2])
    parts = [
        box_gaussians(housing_c, np.eye(3), HOUSING_SIZE_M, 0.003, solid_texture((0.2, 0.2, 0.22), rng, 0.25, 0.008),
                      rng, faces=("+x", "-x", "+y", "-y", "-z")),
        box_gaussians(rail_c, np.eye(3), RAIL_SIZE_M, 0.002, solid_texture((0.45, 0.45, 0.48)), rng,
                      faces=("+x", "-x", "+y", "-y", "-z")),
    ]
    stripes = banded_texture(rng, FINGER_GREY, (0.0, 0.0, 1.0), band=GRIP_BLACK, widths=(0.002, 0.005),
                             gaps=(0.005, 0.012), noise_cell=0.004)
    for side, c in zip((1.0, -1.0), finger_centers(aperture), strict=True):
        size = (FINGER_WIDTH_M, FINGER_THICKNESS_M, FINGER_LENGTH_M)
        parts.append(box_gaussians(c, np.eye(3), size, 0.002, stripes, rng))
        # rubber pad at the tip, on the inner face
        pad_c = c + np.array([0.0, -side * (0.5 * FINGER_THICKNESS_M + 0.0015), -0.5 * FINGER_LENGTH_M + 0.012])
        parts.append(box_gaussians(pad_c, np.eye(3), (FINGER_WIDTH_M, 0.003, 0.02), 0.002, solid_texture(GRIP_BLACK),
                                   rng, faces=("+x", "-x", "+y", "-y", "-z")))
    return Gaussians.concatenate(parts)


@lru_cache(maxsize=8)
def _static_part(name: str) -> Gaussians:
    return _body() if name == "body" else _arms()


def drone_splat(aperture: float, parts: Sequence[str] = PARTS) -> Gaussians:
    """The drone splat in the BODY frame (FLU, metres, origin at the CoM) with the gripper at ``aperture``.

    ``aperture`` in [0, 1] (1 = open, clipped); ``parts`` any of `PARTS` (``("gripper",)`` gives
    the gripper alone, e.g. for ground-truth masks). Deterministic.
    """
    parts = tuple(parts)
    unknown = [p for p in parts if p not in PARTS]
    if unknown or not parts:
        raise ValueError(f"unknown drone parts {unknown}; choose from {PARTS}")
    out = []
    for name in PARTS:
        if name not in parts:
            continue
        out.append(_gripper(aperture) if name == "gripper" else _static_part(name).subset(slice(None)))
    return Gaussians.concatenate(out)


def gripper_image_box(aperture: float, T_BC: np.ndarray, hfov_deg: float, size: int = 256) -> np.ndarray:
    """Normalised image box (x0, y0, x1, y1) in [0, 1] of the gripper's visible Gaussian means
    (body camera ``T_BC``, square image, centred principal point); NaN when none is in view."""

    g = drone_splat(aperture, parts=("gripper",))
    cam = Camera.from_fov(T_BC, hfov_deg, size, size)  # body frame as the world
    uv, z = cam.project(g.means)
    seen = (z > 0.01) & (uv[:, 0] >= 0) & (uv[:, 0] < size) & (uv[:, 1] >= 0) & (uv[:, 1] < size)
    if not seen.any():
        return np.full(4, np.nan)
    uv = uv[seen] / size
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
