"""Scene specification: ``scenes/<name>/scene.yaml`` -> `SceneSpec`.

All positions are world-frame metres (z up, the mocap frame); angles in degrees in the
file. A scene fixes the room, the furniture, the gate, the course (start, gate, after-gate
point, object to hover over), the task prompts, the camera rig, the splat source and optionally
seed flights (real flights that replace the course as the nominal).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from airvla_synth.errors import InputError
from airvla_synth.typed_yaml import bounded, build_dataclass, read_yaml

SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"
"""The scene folders: ``scenes/<name>/scene.yaml``."""


def find_scene(scene: str) -> str | None:
    """The run config's ``scene`` as it is used: a folder holding ``scene.yaml`` relative to the current
    directory (returned as an absolute path) or absolute, else a folder under `SCENES_DIR` (returned as
    given); None when neither holds a ``scene.yaml``."""
    here = Path(scene)
    if (here / "scene.yaml").is_file():
        return scene if here.is_absolute() else str(here.resolve())
    return scene if (SCENES_DIR / scene / "scene.yaml").is_file() else None

GATE_SIDES = ("top", "bottom", "left", "right")
"""Sides of the gate opening (as seen flying along the gate normal)."""


@dataclass(frozen=True)
class Room:
    """Axis-aligned room interior: floor at min z, ceiling at max z."""

    min: list[float] = bounded(length=3)
    max: list[float] = bounded(length=3)

    def validate(self, where) -> None:
        if not all(a < b for a, b in zip(self.min, self.max, strict=True)):
            raise InputError("min must be below max on every axis", *where("min"))


@dataclass(frozen=True)
class Box:
    """An axis-aligned box (table, bin): ``center`` of the box, full ``size`` (x, y, z)."""

    center: list[float] = bounded(length=3)
    size: list[float] = bounded(length=3, gt=0)
    color: list[float] = bounded(length=3, ge=0, le=1)

    @property
    def min(self) -> np.ndarray:
        return np.asarray(self.center) - 0.5 * np.asarray(self.size)

    @property
    def max(self) -> np.ndarray:
        return np.asarray(self.center) + 0.5 * np.asarray(self.size)


GATE_BARS = 4
"""`Gate.frame_boxes` lists the frame's bars first, then the posts (whose length follows the gate's height)."""


@dataclass(frozen=True)
class Gate:
    """A rectangular gate frame standing vertically.

    ``center`` is the centre of the opening; the gate plane's normal is world x rotated
    by ``yaw_deg`` about z, and the course crosses it along +normal. ``opening`` is the
    clear inner (width, height); ``frame_width`` the bar width in the gate plane and
    ``frame_depth`` its thickness along the normal. The frame stands on two posts down
    to the floor. The methods below are the one definition of the gate's geometry (its axes, its
    sides, the boxes of its frame) for the procedural room, the collision checks and the plans.
    """

    center: list[float] = bounded(length=3)
    yaw_deg: float
    opening: list[float] = bounded(length=2, gt=0)
    frame_width: float = bounded(gt=0)
    frame_depth: float = bounded(gt=0)
    color: list[float] = bounded(length=3, ge=0, le=1)

    @property
    def normal(self) -> np.ndarray:
        """Unit normal of the gate plane, the direction of travel through it."""
        a = np.deg2rad(self.yaw_deg)
        return np.array([np.cos(a), np.sin(a), 0.0])

    @property
    def lateral(self) -> np.ndarray:
        """Unit in-plane horizontal axis, pointing to the left when flying along the normal."""
        a = np.deg2rad(self.yaw_deg)
        return np.array([-np.sin(a), np.cos(a), 0.0])

    @property
    def up(self) -> np.ndarray:
        """Unit in-plane vertical axis (world z)."""
        return np.array([0.0, 0.0, 1.0])

    @property
    def axes(self) -> np.ndarray:
        """Gate axes -> world, 3x3 with columns (normal, lateral, up)."""
        return np.stack([self.normal, self.lateral, self.up], axis=1)

    @property
    def half_width(self) -> float:
        """Half the clear opening along ``lateral``, m."""
        return 0.5 * float(self.opening[0])

    @property
    def half_height(self) -> float:
        """Half the clear opening along ``up``, m."""
        return 0.5 * float(self.opening[1])

    def to_gate(self, p: np.ndarray) -> np.ndarray:
        """World points [..., 3] -> gate coordinates [..., 3]: (along normal, along lateral, along up)
        from the centre of the opening, m."""
        return (np.asarray(p, dtype=float) - np.asarray(self.center, dtype=float)) @ self.axes

    def side_axis(self, side: str) -> tuple[np.ndarray, float]:
        """(unit in-plane direction from the centre towards the frame bar of ``side``, half-extent of
        the opening that way); ``side`` one of `GATE_SIDES`."""
        if side == "top":
            return self.up, self.half_height
        if side == "bottom":
            return -self.up, self.half_height
        if side == "left":
            return self.lateral, self.half_width
        if side == "right":
            return -self.lateral, self.half_width
        raise ValueError(f"unknown gate side {side!r} (sides: {', '.join(GATE_SIDES)})")

    def frame_boxes(self, floor_z: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """The gate as boxes (world centre, full size along (normal, lateral, up)): the top, bottom,
        left and right bars of width ``frame_width`` and depth ``frame_depth`` around the opening (the first
        `GATE_BARS`), and two posts under the side bars down to the floor at ``floor_z`` (when it is below the
        frame)."""
        c = np.asarray(self.center, dtype=float)
        w, h = self.opening
        fw, fd = self.frame_width, self.frame_depth
        lat, up = self.lateral, self.up
        boxes = [
            (c + (0.5 * h + 0.5 * fw) * up, np.array([fd, w + 2 * fw, fw])),  # top bar
            (c - (0.5 * h + 0.5 * fw) * up, np.array([fd, w + 2 * fw, fw])),  # bottom bar
            (c + (0.5 * w + 0.5 * fw) * lat, np.array([fd, fw, h])),  # left bar
            (c - (0.5 * w + 0.5 * fw) * lat, np.array([fd, fw, h])),  # right bar
        ]
        bottom = c[2] - 0.5 * h - fw
        if bottom - floor_z > 1e-3:
            for side in (1.0, -1.0):
                p = c + side * (0.5 * w + 0.5 * fw) * lat
                boxes.append((np.array([p[0], p[1], 0.5 * (floor_z + bottom)]), np.array([fd, fw, bottom - floor_z])))
        return boxes


@dataclass(frozen=True)
class SceneObject:
    """The object to hover over (a stuffed penguin), standing with its base at ``base``.

    ``goal_reference`` is the point p_obj the goal hovers above (p_goal = p_obj + (0, 0, h)): the
    object's ``base`` (its position as the mocap measures it: the paper's p_obj, the default), its
    ``center`` or its ``top``."""

    name: str
    base: list[float] = bounded(length=3)
    height: float = bounded(gt=0)
    radius: float = bounded(gt=0)
    goal_reference: Literal["base", "center", "top"] = "base"

    @property
    def top(self) -> np.ndarray:
        return np.asarray(self.base) + np.array([0.0, 0.0, self.height])

    @property
    def reference_point(self) -> np.ndarray:
        """p_obj, the point the goal is measured from (``goal_reference``), world metres."""
        fraction = {"base": 0.0, "center": 0.5, "top": 1.0}[self.goal_reference]
        return np.asarray(self.base, dtype=float) + np.array([0.0, 0.0, fraction * self.height])


@dataclass(frozen=True)
class Course:
    """Nominal course: start -> gate centre -> after-gate point -> hover over the object."""

    start_position: list[float] = bounded(length=3)
    start_yaw_deg: float
    after_gate: list[float] = bounded(length=3)


@dataclass(frozen=True)
class BodyCamera:
    """A camera fixed on the body. Its OpenCV axes in body FLU coordinates: ``optical_axis``
    (camera +z) and ``image_down`` (camera +y, orthogonalised against the axis)."""

    position: list[float] = bounded(length=3)
    optical_axis: list[float] = bounded(length=3)
    image_down: list[float] = bounded(length=3)
    hfov_deg: float = bounded(gt=1, lt=179)


@dataclass(frozen=True)
class SceneCamera:
    """A camera fixed in the world at ``position`` looking at ``look_at``; image up ~ world z."""

    position: list[float] = bounded(length=3)
    look_at: list[float] = bounded(length=3)
    hfov_deg: float = bounded(gt=1, lt=179)


@dataclass(frozen=True)
class CameraRigSpec:
    forward: BodyCamera
    downward: BodyCamera
    external: SceneCamera


@dataclass(frozen=True)
class SplatSource:
    """Where the room's splat comes from.

    ``procedural``: generated from this spec (``gaussians`` is the budget).
    ``ply``: ``path`` to an existing 3DGS PLY (relative to the scene folder).
    ``capture``: ``path`` to a capture folder (``images/`` + ``mocap.csv``), run through
    COLMAP and splat training; when absent the capture is rendered from the procedural splat.
    """

    kind: Literal["procedural", "ply", "capture"]
    path: str | None
    gaussians: int = bounded(ge=1000)
    texture_seed: int = bounded(ge=0)


@dataclass(frozen=True)
class SceneSpec:
    name: str
    room: Room
    table: Box
    gate: Gate
    object: SceneObject
    bin: Box
    course: Course
    tasks: list[str]
    cameras: CameraRigSpec
    splat: SplatSource
    seeds: list[str] = dataclasses.field(default_factory=list)
    """Seed flights (paths relative to the scene folder: mocap CSVs, folders of CSVs, LeRobot dataset roots)
    that replace the course as the nominal of the rollouts (`airvla_synth.randomize.seeds`); empty: the
    course. ``seeds=`` on the command line replaces this list."""
    directory: str = ""
    """Folder the spec was read from (filled in by `load_scene`)."""

    def validate(self, where) -> None:
        if not self.tasks:
            raise InputError("at least one task prompt is needed", *where("tasks"))
        lo, hi = np.asarray(self.room.min), np.asarray(self.room.max)
        for name, point in (("course.start_position", self.course.start_position),
                            ("course.after_gate", self.course.after_gate),
                            ("gate.center", self.gate.center)):
            if np.any(np.asarray(point) <= lo) or np.any(np.asarray(point) >= hi):
                raise InputError(f"{point} is outside the room", *where(name))

    @property
    def path(self) -> Path:
        return Path(self.directory)

    @property
    def file(self) -> Path:
        """The ``scene.yaml`` the spec was read from (errors about a field name it)."""
        return self.path / "scene.yaml"

    def values(self) -> dict:
        """The spec as plain values, without the folder it was read from (what outputs depend on)."""
        out = dataclasses.asdict(self)
        out.pop("directory", None)
        return out

    def resolve(self, relative: str) -> Path:
        """A path from the spec, relative to the scene folder."""
        p = Path(relative)
        return p if p.is_absolute() else self.path / p


UNFILLED = "TODO"
"""The value `airvla-synth scene init` writes for a field the author must fill in."""


def unfilled_fields(data, prefix: str = "") -> list[str]:
    """Dotted names of the fields of a raw scene mapping whose value is still `UNFILLED`."""
    if isinstance(data, str):
        return [prefix] if data.strip() == UNFILLED else []
    if isinstance(data, dict):
        return [f for k, v in data.items() for f in unfilled_fields(v, f"{prefix}.{k}" if prefix else str(k))]
    if isinstance(data, list):
        return [f for i, v in enumerate(data) for f in unfilled_fields(v, f"{prefix}[{i}]")]
    return []


def load_scene(name_or_path: str | Path) -> SceneSpec:
    """Read ``scenes/<name>/scene.yaml`` (or a scene.yaml / scene folder path). A spec with fields left
    ``TODO`` (as `airvla-synth scene init` writes them) is refused, naming them."""
    p = Path(name_or_path)
    if p.is_dir():
        p = p / "scene.yaml"
    elif not p.suffix:
        p = SCENES_DIR / str(name_or_path) / "scene.yaml"
    data = read_yaml(p)
    todo = unfilled_fields(data)
    if todo:
        raise InputError(f"{len(todo)} field(s) not filled in yet: {', '.join(todo)} (replace each {UNFILLED} "
                         "with its value, see the comment beside it)", p, todo[0])
    data.setdefault("directory", str(p.parent))
    return build_dataclass(SceneSpec, data, p)
