"""Config sections of reconstruction: the simulated walk-through, COLMAP, splat training (types and
ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.scene.cameras import ImageSize, image_size_value
from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class WalkthroughConfig:
    """The simulated capture walk-through made by ``airvla-synth capture``."""

    frames: int = bounded(ge=3, le=2000)
    """Images in the loop around the room."""
    resolution: int | str = bounded(ge=32, le=4096, convert=image_size_value)
    """Capture image size, px: ``N`` (N x N) or ``"W x H"`` (`scene.cameras.image_size_value`; the forward
    camera's hfov spans the width and fixes the focal length)."""

    @property
    def image_size(self) -> ImageSize:
        """``resolution`` as width x height."""
        return ImageSize.parse(self.resolution)
    position_noise_m: float = bounded(ge=0)
    """Std of the mocap position noise per axis, m."""
    rotation_noise_deg: float = bounded(ge=0)
    """Std of the mocap attitude noise per axis (small rotation vector), deg."""
    inset: float = bounded(gt=0, lt=1)
    """Loop semi-axes as a fraction of the room's half extents (x, y)."""
    height_range: list[float] = bounded(length=2, ge=0, le=1)
    """Loop heights (min, max) as fractions of the room height; the height varies twice per loop."""
    look_offset: float = bounded(ge=0)
    """Amplitude (m) of the look-at target's sway around the room centre (varies the view direction)."""
    look_ahead_deg: float = bounded(ge=0, lt=90)
    """The heading turns this far from "at the target" towards the direction of travel, so that what
    stands in the middle of the room (the gate) is never passed at arm's length dead ahead (``look_at: room``)."""
    look_at: Literal["room", "objects"]
    """What the heading faces: ``room`` (the swaying target around the room centre, turned ``look_ahead_deg``)
    or ``objects`` (the scene's declared objects in turn, ``look_dwell_frames`` frames each: gate, table
    top, object, bin, again and again around the loop, so each is seen from several sides of the room)."""
    look_dwell_frames: int = bounded(ge=1)
    """``look_at: objects``: frames the heading stays on one object before it turns to the next."""
    clearance_m: float = bounded(ge=0)
    """Minimum distance of the path from the furniture boxes and the gate, m (the loop shrinks until met)."""


@dataclass(frozen=True)
class ColmapConfig:
    """COLMAP pose recovery."""

    matcher: Literal["sequential", "exhaustive"]
    """sequential: each image with its next ``overlap`` images (+ wrap-around when ``loop``); exhaustive: all pairs."""
    overlap: int = bounded(ge=1)
    """Sequential matching: neighbours per image."""
    loop: bool | Literal["auto"]
    """Sequential matching: also pair the last images with the first ones (a capture that closes a loop);
    auto: when mocap shows the last camera back within ``overlap`` steps of the first one."""
    max_image_size: int = bounded(ge=64)
    """SIFT runs on images downscaled to this longest side, px."""
    max_num_features: int = bounded(ge=100)
    """SIFT features per image at most."""
    peak_threshold: float = bounded(gt=0)
    """SIFT detector contrast threshold (COLMAP's 0.0067; lower finds more features on soft, small images)."""
    init_min_num_inliers: int = bounded(ge=8)
    """Mapper: verified matches an initial image pair needs."""
    init_min_tri_angle_deg: float = bounded(gt=0)
    """Mapper: triangulation angle an initial image pair needs, deg."""
    abs_pose_min_num_inliers: int = bounded(ge=6)
    """Mapper: 2D-3D inliers an image needs to be registered."""
    filter_max_reproj_error_px: float = bounded(gt=0)
    """Mapper: observations reprojecting worse than this (px) are dropped (also the triangulator's
    merge / complete threshold); small images want less than COLMAP's 4 px, occlusion-edge features
    that are no 3D point otherwise bend the model."""
    camera_model: Literal["auto", "SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "OPENCV"]
    """One shared camera; auto: SIMPLE_PINHOLE when the capture has camera.json (square-pixel renders), else OPENCV."""
    threads: int = bounded(ge=0)
    """CPU threads for extraction, matching and mapping; 0 = all cores."""
    mocap_priors: bool
    """With mocap: give the mapper the mocap camera centres as position priors (pose-prior bundle
    adjustment, robust loss), so the model is built in the metric mocap frame; the Sim3 check follows."""
    prior_position_std_m: float = bounded(gt=0)
    """Std of a mocap position prior, m (the mocap's accuracy)."""
    min_images: int = bounded(ge=3)
    """Fewer images than this -> InputError (too few images)."""
    min_features: int = bounded(ge=0)
    """Median SIFT features per image below this -> InputError (no texture)."""
    duplicate_px: float = bounded(ge=0)
    """A verified pair whose median feature displacement is below this (px) is a near-duplicate."""
    max_duplicate_ratio: float = bounded(ge=0, le=1)
    """More near-duplicate sequential pairs than this fraction -> InputError (near-duplicates)."""
    max_rotation_only_ratio: float = bounded(ge=0, le=1)
    """More rotation-only verified pairs than this fraction -> InputError (pure rotation). A pair is
    rotation-only when typed PANORAMIC / PLANAR_OR_PANORAMIC, or when its inlier homography H is a
    rotation: the singular values of K^-1 H K agree within ``rotation_only_tolerance``."""
    rotation_only_tolerance: float = bounded(ge=0, lt=1)
    """1 - s_min / s_max of K^-1 H K below this: the pair's views differ by a rotation only."""
    min_baseline_ratio: float = bounded(ge=0)
    """RMS spread of the registered camera centres / median point depth below this -> InputError (pure rotation)."""
    min_registered_ratio: float = bounded(ge=0, le=1)
    """Registered / input images below this -> InputError."""
    focal_ratio_range: list[float] = bounded(length=2, gt=0)
    """Plausible focal length / the prior (camera.json, or 1.2 x longest side without one); outside -> InputError."""
    max_reprojection_px: float = bounded(gt=0)
    """Mean reprojection error above this (px) -> InputError."""
    max_pair_rotation_error_deg: float = bounded(gt=0)
    """With mocap: median over verified pairs of the angle between the two-view relative rotation (from
    the images alone) and the mocap one above this -> InputError (poses disagree with mocap). Checked
    before mapping, independent of the position priors."""
    sim3_inlier_m: float = bounded(gt=0)
    """Robust Sim3: a camera centre within this distance of its mocap centre (m) after alignment is an inlier."""
    min_sim3_inlier_ratio: float = bounded(ge=0, le=1)
    """Sim3 inliers / registered images below this -> InputError (poses disagree with mocap)."""
    max_sim3_rmse_m: float = bounded(gt=0)
    """Sim3 residual RMSE over the inliers above this (m) -> InputError."""


@dataclass(frozen=True)
class TrainLearningRates:
    """Adam learning rates per parameter group (3DGS). ``means`` / ``means_final`` are multiplied by
    the scene extent (m) and decay exponentially from one to the other over the run; scales act
    on log-scales, opacities on logits, SH on the raw coefficients."""

    means: float = bounded(gt=0)
    means_final: float = bounded(gt=0)
    scales: float = bounded(gt=0)
    quats: float = bounded(gt=0)
    opacities: float = bounded(gt=0)
    sh_dc: float = bounded(gt=0)
    sh_rest: float = bounded(gt=0)


@dataclass(frozen=True)
class TrainDensify:
    """Adaptive density control (3DGS): every ``every`` iterations in [``start``, ``stop``), Gaussians
    whose mean view-space positional gradient (NDC units) exceeds ``grad_threshold`` are cloned
    (max scale <= ``size_threshold`` x extent) or split in two (larger); Gaussians with opacity
    below ``prune_opacity`` are removed, and after the first opacity reset also those larger than
    ``prune_size`` x extent. Every ``reset_every`` iterations (0 = never) opacities are clamped to
    ``reset_value``. The count never exceeds ``max_gaussians``."""

    start: int = bounded(ge=0)
    stop: int = bounded(ge=0)
    every: int = bounded(ge=1)
    grad_threshold: float = bounded(gt=0)
    size_threshold: float = bounded(gt=0)
    prune_opacity: float = bounded(ge=0, lt=1)
    prune_size: float = bounded(gt=0)
    reset_every: int = bounded(ge=0)
    reset_value: float = bounded(gt=0, lt=1)
    max_gaussians: int = bounded(ge=1)


@dataclass(frozen=True)
class TrainConfig:
    """Splat training from a capture (``airvla_synth.reconstruct.train``).

    ``resolution_scale`` scales the capture images (and intrinsics) to the training size;
    ``background`` "random" draws a colour per iteration (pushes the splat to be opaque),
    "fixed" uses ``background_color``; evaluation always uses ``background_color``.
    ``threads`` 0 = all cores (torch CPU threads)."""

    backend: Literal["auto", "torch", "gsplat"]
    iterations: int = bounded(ge=1)
    holdout_every: int = bounded(ge=2)
    resolution_scale: float = bounded(gt=0, le=1)
    threads: int = bounded(ge=0)
    sh_degree: int = bounded(ge=0, le=3)
    sh_increase_every: int = bounded(ge=1)
    lambda_dssim: float = bounded(ge=0, le=1)
    background: Literal["random", "fixed"]
    background_color: list[float] = bounded(length=3, ge=0, le=1)
    init_opacity: float = bounded(gt=0, lt=1)
    init_neighbours: int = bounded(ge=1)
    lr: TrainLearningRates
    densify: TrainDensify
