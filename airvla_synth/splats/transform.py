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
from pathlib import Path

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.geometry import BOTTOM_ROW_TOLERANCE, ROTATION_TOLERANCE, Similarity, scale_and_rotation
from airvla_synth.splats.gaussians import Gaussians

NERFSTUDIO_KEYS = ("transform", "scale")
SIMILARITY_KEYS = ("T_mocap_splat", "T_splat_mocap")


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
        s_rot, R = scale_and_rotation(T[:3, :3], ROTATION_TOLERANCE)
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
