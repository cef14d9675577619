"""Bringing a splat trained in another tool's frame into the mocap (world) frame.

A splat trained by nerfstudio (splatfacto, ``ns-export gaussian-splat``) or by gsplat's trainer lives
in that tool's normalized frame. A *splat transform file* says how that frame relates to the mocap
frame; `read_splat_transform` reads one and returns the `Similarity` that maps splat coordinates to
mocap coordinates, and `transform_gaussians` applies it (means, rotations, scales and SH bands 1-3).

Two file kinds, both JSON objects (other keys are ignored):

1. nerfstudio's ``dataparser_transforms.json`` (written next to the run's config.yml):
   ``"transform"`` 3x4 [R | t] (a 4x4 with last row 0 0 0 1 is accepted too) and ``"scale"`` s > 0,
   meaning p_ns = s (R p + t) for p in the frame of the poses nerfstudio was given (the frame of
   the transforms.json frames; the mocap frame when those came from ``airvla-synth colmap``).
   The splat (in p_ns) is brought back with p = R^T (p_ns / s - t).
2. A 4x4 similarity [[s R, t], [0, 0, 0, 1]] (row-major nested lists, s > 0, R a proper rotation)
   under exactly one of two keys named as the package's transforms are ("T_AB maps B to A"):
   ``"T_mocap_splat"``: p_mocap = s R p_splat + t; or ``"T_splat_mocap"``: p_splat = s R p_mocap + t
   (the direction of gsplat's ``Parser.transform`` and of nerfstudio's own transform).

Rotation blocks must be orthonormal to `ROTATION_TOLERANCE` (largest |R^T R - I| entry; float32
round-off in written files is ~1e-7) and are then snapped to the nearest rotation; a reflection
(det < 0), a singular or non-uniformly scaled block, a zero / negative / non-finite scale, a wrong
shape or a missing key is an `InputError` naming the file and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.splats.gaussians import Gaussians

ROTATION_TOLERANCE = 1e-4
"""Largest |R^T R - I| entry accepted for a rotation read from a file (after dividing out the scale)."""

BOTTOM_ROW_TOLERANCE = 1e-6
"""Largest deviation of a 4x4's last row from (0, 0, 0, 1)."""

NERFSTUDIO_KEYS = ("transform", "scale")
SIMILARITY_KEYS = ("T_mocap_splat", "T_splat_mocap")


@dataclass(frozen=True)
class Similarity:
    """x -> scale * rotation @ x + translation: ``scale`` > 0, ``rotation`` 3x3 proper orthonormal,
    ``translation`` [3] (in the target frame's units)."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=float).reshape(3, 3))
        object.__setattr__(self, "translation", np.asarray(self.translation, dtype=float).reshape(3))

    @staticmethod
    def identity() -> Similarity:
        return Similarity(1.0, np.eye(3), np.zeros(3))

    @staticmethod
    def from_matrix(M: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> Similarity:
        """The similarity of a 4x4 [[s R, t], [0, 0, 0, 1]]; raises ValueError (saying what is wrong)
        when it is not one within ``tolerance``."""
        M = np.asarray(M, dtype=float)
        if M.shape != (4, 4):
            raise ValueError(f"expected a 4x4 matrix, got shape {M.shape}")
        if not np.all(np.isfinite(M)):
            raise ValueError("has non-finite entries")
        bottom = float(np.abs(M[3] - np.array([0.0, 0.0, 0.0, 1.0])).max())
        if bottom > BOTTOM_ROW_TOLERANCE:
            raise ValueError(f"last row {M[3].tolist()} is not (0, 0, 0, 1): not an affine transform")
        scale, rotation = _scale_and_rotation(M[:3, :3], tolerance)
        return Similarity(scale, rotation, M[:3, 3])

    def matrix(self) -> np.ndarray:
        """4x4 [[s R, t], [0, 0, 0, 1]]."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.rotation
        M[:3, 3] = self.translation
        return M

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Points [..., 3] mapped: s R p + t."""
        return self.scale * np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def inverse(self) -> Similarity:
        """The map back: p = R^T (q - t) / s."""
        Rt = self.rotation.T
        return Similarity(1.0 / self.scale, Rt, -(Rt @ self.translation) / self.scale)

    def __matmul__(self, other: Similarity) -> Similarity:
        """Composition: (self @ other).apply(p) == self.apply(other.apply(p))."""
        return Similarity(self.scale * other.scale, self.rotation @ other.rotation,
                          self.scale * self.rotation @ other.translation + self.translation)

    def transform_pose(self, T_AX: np.ndarray) -> np.ndarray:
        """A pose [..., 4, 4] (X -> source frame, e.g. an OpenCV camera->world) moved into the target
        frame: rotation composed, origin mapped; the pose stays rigid (the scale moves only its origin)."""
        T_AX = np.asarray(T_AX, dtype=float)
        out = T_AX.copy()
        out[..., :3, :3] = self.rotation @ T_AX[..., :3, :3]
        out[..., :3, 3] = self.apply(T_AX[..., :3, 3])
        return out


def _scale_and_rotation(A: np.ndarray, tolerance: float) -> tuple[float, np.ndarray]:
    """(s, R) with A = s R, R snapped to the nearest rotation; ValueError for a reflection, a singular
    or a non-uniformly scaled / sheared A."""
    det = float(np.linalg.det(A))
    norm = float(np.linalg.norm(A))
    if not np.isfinite(det) or abs(det) <= 1e-12 * max(norm, 1e-300) ** 3:
        raise ValueError(f"is degenerate (singular, det = {det:.3g})")
    if det < 0.0:
        raise ValueError(f"is improper: a reflection (det = {det:.6g} < 0), not a rotation")
    scale = det ** (1.0 / 3.0)
    R = A / scale
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    if off > tolerance:
        sv = np.linalg.svd(A, compute_uv=False)
        raise ValueError(f"is not a scaled rotation: |R^T R - I| = {off:.3g} > {tolerance:g} "
                         f"(singular values {np.array2string(sv, precision=6)}; shear or non-uniform scale)")
    U, _, Vt = np.linalg.svd(R)
    return scale, U @ Vt


def _read_json(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("splat transform file not found", path) from None
    except OSError as exc:
        raise InputError(f"cannot read the splat transform file ({exc})", path) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc})", path) from None
    if not isinstance(data, dict):
        raise InputError(f"the top level must be a JSON object, got {type(data).__name__}", path)
    return data


def _number_array(value, path: Path, field: str, shapes: tuple[tuple[int, ...], ...]) -> np.ndarray:
    """``value`` as a float array of one of ``shapes``, finite; InputError naming ``field`` otherwise."""
    want = " or ".join("x".join(str(n) for n in s) for s in shapes)
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"must be a {want} array of numbers (nested lists), got {json.dumps(value)[:80]}",
                         path, field) from None
    if a.shape not in shapes:
        raise InputError(f"must be a {want} array of numbers, got shape {a.shape}", path, field)
    if not np.all(np.isfinite(a)):
        raise InputError("has non-finite entries (NaN or infinity)", path, field)
    return a


def _positive_scale(value, path: Path, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"must be a number, got {json.dumps(value)[:80]}", path, field)
    s = float(value)
    if not np.isfinite(s) or s <= 0.0:
        raise InputError(f"must be a finite number > 0, got {value}", path, field)
    return s


def similarity_from_dataparser_transforms(data: dict, path: str | Path) -> Similarity:
    """Splat (nerfstudio) frame -> original frame from the parsed ``dataparser_transforms.json`` ``data``:
    p = R^T (p_ns / s - t) for p_ns = s (R p + t)."""
    path = Path(path)
    for key in NERFSTUDIO_KEYS:
        if key not in data:
            raise InputError(f"missing; nerfstudio's dataparser_transforms.json holds {' and '.join(NERFSTUDIO_KEYS)}",
                             path, key)
    T = _number_array(data["transform"], path, "transform", ((3, 4), (4, 4)))
    if T.shape == (4, 4) and np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > BOTTOM_ROW_TOLERANCE:
        raise InputError(f"last row {T[3].tolist()} is not (0, 0, 0, 1)", path, "transform")
    scale = _positive_scale(data["scale"], path, "scale")
    try:
        s_rot, R = _scale_and_rotation(T[:3, :3], ROTATION_TOLERANCE)
    except ValueError as exc:
        raise InputError(f"rotation block {exc}", path, "transform") from None
    if abs(s_rot - 1.0) > ROTATION_TOLERANCE:
        raise InputError(f"rotation block is scaled by {s_rot:.6g} (det {s_rot ** 3:.6g}); nerfstudio's transform is "
                         "a rigid [R | t] and its scale goes in 'scale'", path, "transform")
    original_to_ns = Similarity(scale, R, scale * T[:3, 3])
    return original_to_ns.inverse()


def similarity_from_matrix_json(data: dict, path: str | Path) -> Similarity:
    """Splat frame -> mocap frame from the parsed 4x4 similarity file ``data`` (``T_mocap_splat`` as
    it is, ``T_splat_mocap`` inverted)."""
    path = Path(path)
    present = [k for k in SIMILARITY_KEYS if k in data]
    if len(present) != 1:
        raise InputError(f"give exactly one of {', '.join(SIMILARITY_KEYS)}"
                         + ("; found both" if present else ""), path, present[-1] if present else SIMILARITY_KEYS[0])
    key = present[0]
    M = _number_array(data[key], path, key, ((4, 4),))
    try:
        sim = Similarity.from_matrix(M)
    except ValueError as exc:
        raise InputError(f"{exc}", path, key) from None
    return sim if key == "T_mocap_splat" else sim.inverse()


def read_splat_transform(path: str | Path) -> Similarity:
    """The similarity mapping the splat's frame to the mocap frame, from a splat transform file:
    nerfstudio's ``dataparser_transforms.json`` (keys ``transform`` and ``scale``) or a 4x4 similarity
    (``T_mocap_splat`` or ``T_splat_mocap``); see the module docstring. Bad files -> `InputError`
    naming the file and the field."""
    path = Path(path)
    data = _read_json(path)
    has_ns = any(k in data for k in NERFSTUDIO_KEYS)
    has_matrix = any(k in data for k in SIMILARITY_KEYS)
    if has_ns and has_matrix:
        raise InputError(f"holds both nerfstudio's {' / '.join(NERFSTUDIO_KEYS)} and a 4x4 "
                         f"{' / '.join(k for k in SIMILARITY_KEYS if k in data)}; keep one", path,
                         next(k for k in SIMILARITY_KEYS if k in data))
    if has_ns:
        return similarity_from_dataparser_transforms(data, path)
    if has_matrix:
        return similarity_from_matrix_json(data, path)
    raise InputError(f"no splat transform: expected nerfstudio's 'transform' (3x4) and 'scale', or a 4x4 "
                     f"'T_mocap_splat' or 'T_splat_mocap'; the file has keys {sorted(data)}", path, "transform")


def transform_gaussians(gaussians: Gaussians, similarity: Similarity) -> Gaussians:
    """``gaussians`` moved by ``similarity`` (splat frame -> mocap frame): means s R p + t, rotations
    q_R * q, scales (standard deviations) x s, SH bands 1-3 rotated by R (`Gaussians.transformed`),
    opacities and the DC colour unchanged."""
    s = similarity.scale
    scaled = Gaussians(gaussians.means * s, gaussians.quats, gaussians.scales * s, gaussians.opacities, gaussians.sh)
    return scaled.transformed(geo.make_transform(similarity.rotation, similarity.translation))
