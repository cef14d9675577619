"""Config section of the export stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.errors import InputError
from airvla_synth.export.names import QUANTITIES
from airvla_synth.scene.cameras import CAMERA_NAMES
from airvla_synth.typed_yaml import bounded

CANONICAL_KEYS = (*(f"observation.images.{c}" for c in CAMERA_NAMES), "observation.state", "action")
"""The dataset keys of the "airvla" layout (a camera's: ``observation.images.<camera>``); ``export.keys`` may
rename any of them."""

LAYOUTS: dict[str, dict[str, str]] = {
    "airvla": {},
    "openpi": {"observation.images.forward": "image", "observation.images.downward": "wrist_image",
               "observation.images.external": "3pov_1"},
}
"""Each layout as the canonical keys it renames (canonical key -> its key), applied as ``export.keys`` is
(before it). "openpi": pi0's LeRobot recipes call the main view ``image`` (here the forward camera the drone
flies by), the manipulator view ``wrist_image`` (the downward camera that sees the gripper) and a
third-person view ``3pov_1`` (the fixed external camera)."""


@dataclass(frozen=True)
class ExportConfig:
    """How episodes become a LeRobot dataset.

    ``layout``: a name of `LAYOUTS`, "airvla" (the keys of docs/dataset.md) or "openpi" (cameras
    ``image`` = forward, ``wrist_image`` = downward, ``3pov_1`` = external). ``keys`` renames dataset
    keys after the layout (canonical airvla key -> dataset key). Video: ``vcodec`` (PyAV encoder name:
    libsvtav1 or h264, both CPU encoders LeRobot's pyav and torchcodec backends decode), ``crf``
    quality, ``gop`` keyframe interval (frames), ``preset`` the encoder's speed preset (None:
    LeRobot's default, 12 for SVT-AV1, x264's "medium" for h264). ``min_frames``: shorter episodes
    are rejected (pi0 reads 50-step action chunks). ``decode_backend``: LeRobot video
    backend when reading back ("pyav" needs no system ffmpeg).

    Matching another dataset (`airvla_synth.export.schema`): ``match`` is a LeRobot dataset root
    whose schema the export takes (fps, image keys and sizes, state / action names and dtypes,
    codec, pixel format, robot type); ``cameras`` maps a rig camera to a dataset image key (null:
    not written; applied after ``layout`` and ``keys``); ``names`` maps a dataset's dimension names
    to the vocabulary (`airvla_synth.export.names`); ``action`` is the action meaning ("auto": the
    matched dataset's data decide, "delta" without one); ``action_ratio`` how much better one
    meaning must fit for "auto" to pick it; ``merge_with`` a (real) dataset that ``run`` merges
    with the synthetic one into ``<work>/training_set``.
    """

    layout: str
    repo_id: str
    robot_type: str | None
    keys: dict[str, str]
    match: str | None
    cameras: dict[str, str | None]
    names: dict[str, str]
    action: Literal["delta", "absolute", "auto"]
    action_ratio: float = bounded(gt=1)
    merge_with: str | None
    vcodec: str
    pix_fmt: str
    crf: int = bounded(ge=0, le=63)
    gop: int = bounded(ge=1)
    preset: int | str | None
    min_frames: int = bounded(ge=2)
    decode_backend: Literal["pyav", "torchcodec"]

    def validate(self, where) -> None:
        if self.layout not in LAYOUTS:
            raise InputError(f"unknown layout {self.layout!r} (layouts: {', '.join(LAYOUTS)})", *where("layout"))
        for key in self.keys:
            if key not in CANONICAL_KEYS:
                raise InputError(f"unknown dataset key {key!r} (keys: {', '.join(CANONICAL_KEYS)})",
                                 *where(f"keys.{key}"))
        if len(set(self.keys.values())) != len(self.keys):
            raise InputError("two keys are renamed to the same name", *where("keys"))
        for cam in self.cameras:
            if cam not in CAMERA_NAMES:
                raise InputError(f"unknown camera {cam!r} (cameras: {', '.join(CAMERA_NAMES)})",
                                 *where(f"cameras.{cam}"))
        named = [k for k in self.cameras.values() if k is not None]
        if len(set(named)) != len(named):
            raise InputError(f"two cameras are mapped to the same key: {self.cameras}", *where("cameras"))
        for name, quantity in self.names.items():
            if quantity not in QUANTITIES:
                raise InputError(f"{name!r}: unknown quantity {quantity!r} (quantities: {', '.join(QUANTITIES)})",
                                 *where(f"names.{name}"))
        if "/" not in self.repo_id:
            raise InputError(f"expected 'owner/name', got {self.repo_id!r}", *where("repo_id"))
