"""Capture folders: reading and validating them, and simulating one from a scene's splat.

A capture folder holds::

    images/NNNN.png|jpg     the walk-through frames; their sorted file-name order is the capture order
    mocap.csv               optional; header ``t,x,y,z,qw,qx,qy,qz``: time (s), BODY position (m) and
                            attitude q_WB (w, x, y, z) in the world = mocap frame (read and written by
                            `airvla_synth.mocap`, the one mocap CSV reader)
    images.csv              optional; header ``image,t``: the time stamp of each image (s)
    camera.json             optional; known pinhole intrinsics ``fx, fy, cx, cy, width, height`` (px)
    ground_truth.json       simulated captures only: the noise-free body and camera poses (for tests)

Association of mocap rows to images (decided here, once):

- without ``images.csv``, ``mocap.csv`` has exactly one row per image, row k belonging to the
  k-th image in sorted file-name order;
- with ``images.csv``, ``mocap.csv`` may be a mocap stream at any rate: each image's body pose is
  interpolated at its time stamp (linear in position, slerp in attitude); an image stamped
  outside the mocap time span is an error.

Anything malformed raises `InputError` naming the file, the line and the column.

`walkthrough_body_poses` plans the simulated loop (body poses T_WB, world frame, metres) and
`write_simulated_capture` renders it with the rig's forward camera (T_WC = T_WB @ T_BC).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp
from tqdm import tqdm

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.mocap import parse_number, read_csv_rows, read_mocap_csv, write_mocap_csv
from airvla_synth.pixels import to_uint8
from airvla_synth.reconstruct.config import WalkthroughConfig
from airvla_synth.scene.cameras import Camera
from airvla_synth.scene.obstacles import box_distance, footprint_boxes
from airvla_synth.scene.spec import SceneSpec

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
IMAGE_TIMES_COLUMNS = ("image", "t")


@dataclass(frozen=True)
class Capture:
    """A validated capture folder.

    ``names``: image file names (sorted, relative to ``image_dir``); ``T_WB``: [N, 4, 4] mocap
    body poses (world frame, metres), one per image, or None without ``mocap.csv``; ``times``: [N]
    seconds or None; ``intrinsics``: the known pinhole camera of ``camera.json`` or None.
    """

    folder: Path
    names: tuple[str, ...]
    T_WB: np.ndarray | None
    times: np.ndarray | None
    intrinsics: dict | None

    @property
    def image_dir(self) -> Path:
        return self.folder / "images"

    @property
    def has_mocap(self) -> bool:
        return self.T_WB is not None

    def __len__(self) -> int:
        return len(self.names)


# ----------------------------------------------------------------------------- reading
def list_images(image_dir: Path) -> list[str]:
    """Sorted image file names (png / jpg) in ``image_dir``."""
    return sorted(p.name for p in image_dir.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def read_image_times(path: str | Path, names: list[str]) -> np.ndarray:
    """``images.csv`` (image,t) -> time stamp [N] of each of ``names`` (every image listed once)."""
    path = Path(path)
    times: dict[str, float] = {}
    for line, (image, t) in read_csv_rows(path, IMAGE_TIMES_COLUMNS):
        if image in times:
            raise InputError(f"image {image!r} listed twice", path, f"line {line}, column image")
        if image not in names:
            raise InputError(f"no such image in images/: {image!r}", path, f"line {line}, column image")
        times[image] = parse_number(t, path, line, "t")
    missing = [n for n in names if n not in times]
    if missing:
        raise InputError(f"{len(missing)} images have no time stamp (first: {missing[0]})", path)
    return np.array([times[n] for n in names])


def interpolate_poses(t: np.ndarray, p: np.ndarray, q: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Body poses T_WB [K, 4, 4] at ``t_query`` from a pose stream: linear position, slerp attitude."""

    pos = np.stack([np.interp(t_query, t, p[:, i]) for i in range(3)], axis=1)
    rot = Slerp(t, Rotation.from_quat(q[:, [1, 2, 3, 0]]))(t_query)
    q_query = rot.as_quat()[:, [3, 0, 1, 2]]
    return geo.pose_to_transform(pos, q_query)


def read_camera_json(path: Path) -> dict:
    """``camera.json`` -> dict(fx, fy, cx, cy, width, height) with positive numbers."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read JSON: {exc}", path) from exc
    out = {}
    for key in ("fx", "fy", "cx", "cy", "width", "height"):
        value = data.get(key) if isinstance(data, dict) else None
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
            raise InputError(f"expected a positive number, got {value!r}", path, key)
        out[key] = int(value) if key in ("width", "height") else float(value)
    return out


def load_capture(folder: str | Path) -> Capture:
    """Read and validate a capture folder (see the module docstring for the layout)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("capture folder not found", folder)
    image_dir = folder / "images"
    if not image_dir.is_dir():
        raise InputError("capture has no images/ folder", folder)
    names = list_images(image_dir)
    if not names:
        raise InputError(f"no images (*{', *'.join(IMAGE_SUFFIXES)}) in the capture", image_dir)
    mocap_path = folder / "mocap.csv"
    times_path = folder / "images.csv"
    T_WB = times = None
    if mocap_path.is_file():
        t, p, q = read_mocap_csv(mocap_path)
        if times_path.is_file():
            times = read_image_times(times_path, names)
            outside = np.flatnonzero((times < t[0]) | (times > t[-1]))
            if len(outside):
                k = int(outside[0])
                raise InputError(f"image {names[k]} at t={times[k]} is outside the mocap time span "
                                 f"[{t[0]}, {t[-1]}] of {mocap_path}", times_path, "t")
            T_WB = interpolate_poses(t, p, q, times)
        else:
            if len(t) != len(names):
                raise InputError(f"has {len(t)} rows but the capture has {len(names)} images; without "
                                 f"images.csv (image,t) mocap.csv needs one row per image in sorted file-name order",
                                 mocap_path)
            times = t
            T_WB = geo.pose_to_transform(p, q)
    camera_path = folder / "camera.json"
    intrinsics = read_camera_json(camera_path) if camera_path.is_file() else None
    return Capture(folder, tuple(names), T_WB, times, intrinsics)


def copy_capture(capture: Capture, out_dir: Path) -> None:
    """Copy a capture's files (images/, mocap.csv, images.csv, camera.json, ground_truth.json) into ``out_dir``."""
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    for name in capture.names:
        shutil.copy2(capture.image_dir / name, out_dir / "images" / name)
    for extra in ("mocap.csv", "images.csv", "camera.json", "ground_truth.json"):
        if (capture.folder / extra).is_file():
            shutil.copy2(capture.folder / extra, out_dir / extra)


# ----------------------------------------------------------------------------- simulated walk-through
def walkthrough_body_poses(spec: SceneSpec, cfg: WalkthroughConfig) -> np.ndarray:
    """Noise-free body poses T_WB [frames, 4, 4] (world frame, m) of one loop around the room.

    The body flies an ellipse about the room centre (semi-axes ``inset`` x the room's half
    extents, shrunk until it keeps ``clearance_m`` from the furniture and the gate), its height
    swinging twice per loop within ``height_range`` of the room height, and yaws to face a
    look-at target that sways by ``look_offset`` around the room centre, turned ``look_ahead_deg``
    towards the direction of travel: inward views of the furniture and gate with real parallax
    (translation along the loop), body level (roll = pitch = 0). With ``look_at: objects`` the heading
    instead faces the declared objects in turn (`object_headings`), each from several places on the loop.
    """
    lo, hi = np.asarray(spec.room.min, dtype=float), np.asarray(spec.room.max, dtype=float)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    n = cfg.frames
    s = np.arange(n) / n * 2.0 * np.pi
    h_lo, h_hi = (lo[2] + f * (hi[2] - lo[2]) for f in cfg.height_range)
    z = 0.5 * (h_lo + h_hi) + 0.5 * (h_hi - h_lo) * np.sin(2.0 * s + 0.3)
    boxes = footprint_boxes(spec)
    inset = cfg.inset
    for _ in range(60):
        p = np.stack([centre[0] + inset * half[0] * np.cos(s), centre[1] + inset * half[1] * np.sin(s), z], axis=1)
        clear = min(box_distance(p, blo, bhi).min() for blo, bhi in boxes)
        wall = np.min(np.minimum(p - lo, hi - p))
        if clear >= cfg.clearance_m and wall >= cfg.clearance_m:
            break
        inset *= 0.95
    else:
        raise InputError(f"no walk-through loop keeps {cfg.clearance_m} m from the furniture and walls",
                         spec.path / "scene.yaml", "room")
    if cfg.look_at == "objects":
        return geo.pose_to_transform(p, geo.quat_from_yaw(object_headings(spec, p, cfg.look_dwell_frames)))
    target = np.stack([centre[0] + cfg.look_offset * np.cos(3.0 * s + 1.0),
                       centre[1] + cfg.look_offset * np.sin(2.0 * s),
                       np.full(n, lo[2] + 0.35 * (hi[2] - lo[2]))], axis=1)
    d = target - p
    # the loop runs counter-clockwise (seen from above): travel is to the left of "inward"
    yaw = np.arctan2(d[:, 1], d[:, 0]) - np.deg2rad(cfg.look_ahead_deg)
    return geo.pose_to_transform(p, geo.quat_from_yaw(yaw))


HEADING_SMOOTHING_FRAMES = 3
"""``look_at: objects``: the heading is the circular mean over this many consecutive frames, so that a turn
from one object to the next spreads over neighbouring frames (at most ~40 deg per frame on ci_tiny's loop,
where COLMAP's sequential matching still links the frames)."""


def look_targets(spec: SceneSpec) -> np.ndarray:
    """The points a ``look_at: objects`` walk-through faces in turn (world, m): the gate's centre, the
    table top's centre, the object's middle and the bin's centre."""
    table_top = np.asarray(spec.table.center, dtype=float) + [0.0, 0.0, 0.5 * spec.table.size[2]]
    obj = np.asarray(spec.object.base, dtype=float) + [0.0, 0.0, 0.5 * spec.object.height]
    return np.stack([np.asarray(spec.gate.center, dtype=float), table_top, obj,
                     np.asarray(spec.bin.center, dtype=float)])


def object_headings(spec: SceneSpec, positions: np.ndarray, dwell: int) -> np.ndarray:
    """Yaw [N] (rad, world) of a body at ``positions`` [N, 3] facing `look_targets` in turn, ``dwell``
    frames each, smoothed over `HEADING_SMOOTHING_FRAMES` (circularly: the loop closes)."""
    targets = look_targets(spec)
    n = len(positions)
    d = targets[(np.arange(n) // dwell) % len(targets)] - positions
    heading = np.exp(1j * np.arctan2(d[:, 1], d[:, 0]))
    w = HEADING_SMOOTHING_FRAMES
    half = w // 2
    padded = np.concatenate([heading[n - half:], heading, heading[:w - 1 - half]]) if n > w else heading
    smooth = np.convolve(padded, np.ones(w) / w, mode="valid") if n > w else heading
    return np.angle(smooth)


def mocap_noise(T_WB: np.ndarray, position_noise_m: float, rotation_noise_deg: float,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Noisy mocap readings (p [N, 3] m, q_WB [N, 4]) of body poses: Gaussian position noise and a
    Gaussian small rotation (std per axis) applied in the body frame."""
    n = len(T_WB)
    p = T_WB[:, :3, 3] + rng.normal(0.0, position_noise_m, (n, 3))
    rotvec = rng.normal(0.0, np.deg2rad(rotation_noise_deg), (n, 3))
    angle = np.linalg.norm(rotvec, axis=1)
    axis = np.where(angle[:, None] > 0, rotvec / np.maximum(angle, 1e-300)[:, None], [1.0, 0.0, 0.0])
    dq = geo.quat_from_axis_angle(axis, angle)
    q = geo.quat_multiply(geo.rotmat_to_quat(T_WB[:, :3, :3]), dq)
    return p, geo.quat_normalize(q)


def write_simulated_capture(out_dir: Path, T_WB: np.ndarray, T_BC: np.ndarray, camera: Camera,
                            render_rgb: Callable[[list[Camera]], list[np.ndarray]], cfg: WalkthroughConfig,
                            rng: np.random.Generator, frame_dt: float = 0.1, chunk: int = 8,
                            progress: bool = True) -> None:
    """Render a walk-through into ``out_dir`` (images/NNNN.png, mocap.csv, camera.json, ground_truth.json).

    ``camera`` gives the intrinsics (its pose is replaced per frame by T_WC = T_WB @ T_BC);
    ``render_rgb(cameras) -> [(H, W, 3) float in [0, 1], ...]`` renders ``chunk`` cameras per call.
    Frames are ``frame_dt`` s apart; mocap.csv holds the body poses with `mocap_noise`.
    """

    image_dir = out_dir / "images"
    image_dir.mkdir(parents=True, exist_ok=True)
    T_WC = T_WB @ T_BC
    names = [f"{k:04d}.png" for k in range(len(T_WB))]
    with tqdm(total=len(T_WB), desc="capture: render", unit="img", disable=not progress) as bar:
        for start in range(0, len(T_WB), chunk):
            cams = [camera.with_pose(T) for T in T_WC[start:start + chunk]]
            for name, rgb in zip(names[start:start + chunk], render_rgb(cams), strict=True):
                img = to_uint8(rgb)
                if not cv2.imwrite(str(image_dir / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                    raise OSError(f"cannot write {image_dir / name}")
                bar.update()
    t = np.arange(len(T_WB)) * frame_dt
    p, q = mocap_noise(T_WB, cfg.position_noise_m, cfg.rotation_noise_deg, rng)
    write_mocap_csv(out_dir / "mocap.csv", t, p, q)
    intr = {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
            "width": camera.width, "height": camera.height, "model": "PINHOLE"}
    (out_dir / "camera.json").write_text(json.dumps(intr, indent=2) + "\n")
    truth = {"names": names, "t": t.tolist(), "T_WB": T_WB.tolist(), "T_BC": np.asarray(T_BC).tolist(),
             "T_WC": T_WC.tolist(), "camera": intr,
             "noise": {"position_noise_m": cfg.position_noise_m, "rotation_noise_deg": cfg.rotation_noise_deg}}
    (out_dir / "ground_truth.json").write_text(json.dumps(truth) + "\n")
