"""Config section of the scene check (``scene_check:``; types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from airvla_synth.authoring.declared import FACE_NAMES
from airvla_synth.errors import InputError
from airvla_synth.scene.cameras import ImageSize, image_size_value
from airvla_synth.typed_yaml import bounded

CHECKED_OBJECTS = ("gate", "table", "object", "bin")
"""The declared objects the check compares with the splat (scene.yaml sections)."""


@dataclass(frozen=True)
class SceneCheckConfig:
    """``airvla-synth scene check`` (and the check ``run`` does first): how the splat is looked at around
    each declared object, when an object agrees with it, and how far the offset fit searches."""

    enabled: bool
    """``run`` checks the scene first (false: skip)."""
    views: int = bounded(ge=1, le=64)
    """Viewpoints around each object."""
    resolution: int | str = bounded(ge=16, le=1024, convert=image_size_value)
    """Image size of the check views, px: ``N`` (N x N) or ``"W x H"`` (`scene.cameras.image_size_value`; the
    ``hfov_deg`` spans the width)."""

    @property
    def image_size(self) -> ImageSize:
        """``resolution`` as width x height."""
        return ImageSize.parse(self.resolution)
    hfov_deg: float = bounded(gt=5, lt=170)
    elevation_deg: float = bounded(ge=-60, le=85)
    """The views look at the object from this far above the horizontal, deg."""
    view_margin: float = bounded(ge=1.0, le=4.0)
    """View distance / the distance at which the object's bounding sphere just fills the view."""
    wall_clearance_m: float = bounded(ge=0)
    """A view's camera stays this far from the room's walls, m (a splat is poor where the capture never
    looked from)."""
    min_alpha: float = bounded(ge=0, le=1)
    """A pixel where the splat's accumulated opacity is below this shows nothing (no depth)."""
    depth_tolerance_m: float = bounded(gt=0)
    """A pixel agrees when |splat depth - declared depth| <= this, m."""
    min_within_fraction: float = bounded(ge=0, le=1)
    """An object passes when at least this fraction of its visible pixels agree (and each gate part)."""
    min_part_pixels: int = bounded(ge=1)
    """A gate part (bar, post) is judged on its own when it covers at least this many pixels in all views."""
    open_faces: dict[str, list[str]]
    """Faces not compared, by object: rays entering through them see what is inside (the bin's open top;
    a table with open sides: [+x, -x, +y, -y]). Face names: +x -x +y -y +z -z (box axes), side (cylinder)."""
    search_m: float = bounded(gt=0)
    """The offset fit moves a position by up to this along each axis, m."""
    search_yaw_deg: float = bounded(gt=0, le=90)
    search_size: float = bounded(gt=0, lt=1)
    """The fit changes a size by up to this fraction of it."""
    max_offset_m: float = bounded(gt=0)
    """An object whose best-fitting position is further than this from the spec's fails, m."""
    max_yaw_deg: float = bounded(gt=0)
    max_size_m: float = bounded(gt=0)
    min_fit_gain: float = bounded(ge=0, le=1)
    """... when that fit raises the fraction of agreeing pixels by at least this (and at least halves the
    fraction that disagrees)."""
    fit_cap_m: float = bounded(gt=0)
    """The fit minimises the mean of min(|depth error|, this), m."""
    floor_inlier_m: float = bounded(gt=0)
    """Floor fit: RANSAC inlier distance, m."""
    floor_warn_deg: float = bounded(gt=0, lt=90)
    """A floor whose normal is further than this from +z gets a warning (scene init) / fails (scene check)."""
    floor_error_deg: float = bounded(gt=0, le=90)
    """scene init refuses a capture whose floor is further than this from level (a wrong mocap convention)."""
    floor_height_tolerance_m: float = bounded(gt=0)
    """scene check: the fitted floor must be within this of ``room.min[2]``, m."""

    def validate(self, where) -> None:
        for name, faces in self.open_faces.items():
            if name not in CHECKED_OBJECTS:
                raise InputError(f"unknown object {name!r} (objects: {', '.join(CHECKED_OBJECTS)})",
                                 *where(f"open_faces.{name}"))
            for face in faces:
                if face not in FACE_NAMES:
                    raise InputError(f"unknown face {face!r} (faces: {', '.join(FACE_NAMES)})",
                                     *where(f"open_faces.{name}"))
        if self.floor_error_deg < self.floor_warn_deg:
            raise InputError(f"must be >= floor_warn_deg ({self.floor_warn_deg})", *where("floor_error_deg"))
