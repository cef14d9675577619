"""Config section of the export stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.errors import InputError
from airvla_synth.typed_yaml import bounded

CANONICAL_KEYS = ("observation.images.external", "observation.images.forward", "observation.images.downward",
                  "observation.state", "action")
"""The dataset keys of the "airvla" layout; ``export.keys`` may rename any of them."""


@dataclass(frozen=True)
class ExportConfig:
    """How episodes become a LeRobot dataset.

    ``layout``: "airvla" (the keys of docs/dataset.md) or "openpi" (cameras ``image`` = forward,
    ``wrist_image`` = downward, ``3pov_1`` = external). ``keys`` renames dataset keys after
    the layout (canonical airvla key -> dataset key). Video: ``vcodec`` (PyAV encoder name,
    libsvtav1 works on CPU), ``crf`` quality, ``gop`` keyframe interval (frames),
    ``streaming_encoding`` encodes while frames are added. ``min_frames``: shorter episodes
    are rejected (pi0 reads 50-step action chunks). ``decode_backend``: LeRobot video
    backend when reading back ("pyav" needs no system ffmpeg).
    """

    layout: Literal["airvla", "openpi"]
    repo_id: str
    robot_type: str
    keys: dict[str, str]
    vcodec: str
    crf: int = bounded(ge=0, le=63)
    gop: int = bounded(ge=1)
    streaming_encoding: bool
    min_frames: int = bounded(ge=2)
    decode_backend: Literal["pyav", "torchcodec"]

    def validate(self, where) -> None:
        for key in self.keys:
            if key not in CANONICAL_KEYS:
                raise InputError(f"unknown dataset key {key!r} (keys: {', '.join(CANONICAL_KEYS)})", *where("keys"))
        if len(set(self.keys.values())) != len(self.keys):
            raise InputError("two keys are renamed to the same name", *where("keys"))
        if "/" not in self.repo_id:
            raise InputError(f"expected 'owner/name', got {self.repo_id!r}", *where("repo_id"))
