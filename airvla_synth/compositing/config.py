"""Config section of the compositing stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.errors import InputError
from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class CompositingConfig:
    """Gripper segmentation, its appearance library and compositing on the downward view.

    ``box``: the fixed image-space prompt (x0, y0, x1, y1) as fractions of the image width/height
    that contains the gripper in every downward frame. Pixel sizes (``morph_kernel``,
    ``feather_px``) are at the image size being processed.
    """

    backend: Literal["grabcut", "sam"]
    """Segmentation backend: OpenCV GrabCut (default) or segment-anything (``sam`` extra + a local checkpoint)."""
    box: list[float] = bounded(length=4, ge=0, le=1)
    sam_checkpoint: str | None
    """Local path of a segment-anything checkpoint (never downloaded)."""
    sam_model_type: Literal["vit_h", "vit_l", "vit_b"]
    grabcut_iterations: int = bounded(ge=1, le=50)
    morph_kernel: int = bounded(ge=0, le=31)
    """Side of the square opening element, px, odd (0 or 1: none); enclosed holes are always filled."""
    min_component_frac: float = bounded(ge=0, le=1)
    """Connected mask components smaller than this fraction of the largest are dropped."""
    temporal_prior: bool
    """Initialise GrabCut from the multi-frame prior of each aperture group (see `segment.temporal_prior`)."""
    prior_sure: float = bounded(gt=0.5, le=1)
    """Prior above this: sure gripper; below 1 - this: sure background; between: GrabCut decides by colour."""
    consistency_iou: float = bounded(ge=0, le=1)
    """A frame whose mask has IoU below this with its aperture group's consensus mask is an outlier."""
    feather_px: float = bounded(ge=0)
    """Width of the soft inner edge of the composited mask, px (0: hard edge)."""
    lookup: Literal["nearest", "blend"]
    """Library lookup by aperture: the nearest entry, or a blend of the two neighbours."""
    apertures: list[float] = bounded(ge=0, le=1)
    """Gripper apertures (0 closed .. 1 open) the library holds when frames are generated."""
    frames: int = bounded(ge=1, le=10000)
    """Number of downward frames generated for the library (spread over ``apertures``)."""
    frames_dir: str | None
    """A folder of real downward frames + ``apertures.csv`` (file,aperture); null: generate frames."""

    def validate(self, where) -> None:
        x0, y0, x1, y1 = self.box
        if not (x0 < x1 and y0 < y1):
            raise InputError(f"box {self.box} must have x0 < x1 and y0 < y1", *where("box"))
        if self.morph_kernel > 1 and self.morph_kernel % 2 == 0:
            raise InputError(f"morph_kernel must be odd (a centred element), got {self.morph_kernel}",
                             *where("morph_kernel"))
        if not self.apertures:
            raise InputError("at least one aperture is needed", *where("apertures"))
        if self.frames < len(self.apertures):
            raise InputError(f"{self.frames} frames cannot cover {len(self.apertures)} apertures", *where("frames"))
