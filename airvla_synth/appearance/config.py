"""Config section ``randomize.appearance`` (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from airvla_synth.errors import InputError
from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class AppearanceConfig:
    """How each episode's cameras see: drawn once per episode (`airvla_synth.appearance.look.draw_look`),
    the same sensor model for the three cameras. A [lo, hi] pair means U(lo, hi) (lo = hi: that value, e.g.
    a held-out look for an evaluation); a half-width ``d`` means U(-d, d)."""

    enabled: bool
    """Draw a look per episode (false: every episode is rendered as the renderer makes it)."""
    exposure_ev: list[float] = bounded(length=2, ge=-4, le=4)
    """Range of the exposure change, EV (intensity x 2^ev)."""
    white_balance: list[float] = bounded(length=2, ge=-1, le=1)
    """Range of the colour temperature shift t: red gain 2^t, blue gain 2^-t, green 1 (t > 0: warmer)."""
    gamma: list[float] = bounded(length=2, ge=-1, le=1)
    """Range of the gamma exponent's log2 g: pixel value^(2^g)."""
    noise_std: list[float] = bounded(length=2, ge=0, le=0.2)
    """Range of the sensor noise's standard deviation (per pixel and channel, on [0, 1] values)."""
    blur_px: list[float] = bounded(length=2, ge=0, le=5)
    """Range of the Gaussian blur's standard deviation, px (below 0.3 px: none)."""
    mount_mm: float = bounded(ge=0, le=50)
    """Half-width of each camera's mount offset along each axis (body cameras in the body frame, the
    external camera in the world), mm."""
    mount_deg: float = bounded(ge=0, le=10)
    """Half-width of each camera's mount rotation about each of its axes, deg."""
    hfov_deg: float = bounded(ge=0, le=20)
    """Half-width of each camera's horizontal field-of-view change, deg."""

    def validate(self, where) -> None:
        for name in ("exposure_ev", "white_balance", "gamma", "noise_std", "blur_px"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise InputError(f"must be [lo, hi] with lo <= hi, got {[lo, hi]}", *where(name))
