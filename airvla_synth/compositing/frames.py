"""Downward frames with the gripper in view, with ground-truth gripper masks.

Real users bring downward frames from their flights with the gripper aperture logged. For
procedural (or any splat) scenes these frames are made here: the downward camera
(``T_WC = T_WB @ T_BC['downward']``) renders the scene splat plus the gripper Gaussians of the
drone asset posed at ``T_WB``, over varied backgrounds (floor, table, bin, object; heights and
yaws drawn from a seeded generator) at known apertures in [0, 1]. The ground-truth mask is
where the gripper-only render is opaque (alpha > 0.5) and nearer than the scene. The body
cameras never see the drone body, only the gripper layer.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.render.api import render
from airvla_synth.scene.cameras import CameraRig, ImageSize
from airvla_synth.scene.spec import SceneSpec
from airvla_synth.splats.drone_asset import drone_splat
from airvla_synth.splats.gaussians import Gaussians

APERTURES_CSV = "apertures.csv"
"""The table of a folder of real downward frames: columns ``file,aperture``."""

TARGETS = ("floor", "table", "bin", "object")
"""What lies under the drone in generated frames, cycled frame by frame."""


@dataclass
class DownwardFrames:
    """Generated downward frames: ``images`` [N, H, W, 3] float32 RGB in [0, 1], ground-truth
    gripper ``masks`` [N, H, W] bool, ``apertures`` [N] in [0, 1], body poses ``T_WB`` [N, 4, 4],
    the background ``targets`` [N] (floor / table / bin / object) and ``occluded`` [N]: some scene
    Gaussian lies in front of the gripper (e.g. a gate post next to the camera)."""

    images: np.ndarray
    masks: np.ndarray
    apertures: np.ndarray
    T_WB: np.ndarray
    targets: list[str]
    occluded: np.ndarray

    def __len__(self) -> int:
        return len(self.images)


def sample_downward_poses(spec: SceneSpec, n: int, rng: np.random.Generator,
                          targets: Sequence[str] = TARGETS) -> tuple[np.ndarray, list[str]]:
    """``n`` body poses T_WB [n, 4, 4] hovering over the scene's floor, table, bin and object in turn.

    Heights above the surface below are 0.4-1.2 m (floor 0.6-1.6 m), clamped 0.25 m under the
    ceiling; floor points keep 0.3 m from the table and bin and 0.4 m from the gate; yaw is uniform,
    roll and pitch within +-5 deg. Returns the poses and each one's target.
    """
    lo, hi = np.asarray(spec.room.min, float), np.asarray(spec.room.max, float)
    table_lo, table_hi = spec.table.min, spec.table.max
    bin_lo, bin_hi = spec.bin.min, spec.bin.max
    poses, labels = [], []
    for k in range(n):
        target = targets[k % len(targets)]
        if target == "floor":
            for _ in range(100):
                xy = rng.uniform(lo[:2] + 0.5, hi[:2] - 0.5)
                clear = all(np.any(xy < blo[:2] - 0.3) or np.any(xy > bhi[:2] + 0.3)
                            for blo, bhi in ((table_lo, table_hi), (bin_lo, bin_hi)))
                if clear and not near_gate(spec, xy, 0.4):
                    break
            z = lo[2] + rng.uniform(0.6, 1.6)
        elif target == "table":
            xy = rng.uniform(table_lo[:2] + 0.1, table_hi[:2] - 0.1)
            z = table_hi[2] + rng.uniform(0.4, 1.2)
        elif target == "bin":
            xy = np.asarray(spec.bin.center[:2]) + rng.uniform(-0.05, 0.05, 2)
            z = bin_hi[2] + rng.uniform(0.4, 1.2)
        elif target == "object":
            xy = np.asarray(spec.object.base[:2]) + rng.uniform(-0.03, 0.03, 2)
            z = spec.object.top[2] + rng.uniform(0.4, 1.2)
        else:
            raise ValueError(f"unknown target {target!r} (known: {', '.join(TARGETS)})")
        z = min(z, hi[2] - 0.25)
        roll, pitch = np.deg2rad(rng.uniform(-5.0, 5.0, 2))
        yaw = rng.uniform(-np.pi, np.pi)
        q = geo.quat_from_euler_zyx(roll, pitch, yaw)
        poses.append(geo.pose_to_transform(np.array([xy[0], xy[1], z]), q))
        labels.append(target)
    return np.stack(poses), labels


def near_gate(spec: SceneSpec, xy: np.ndarray, margin: float) -> bool:
    """True when world point ``xy`` is within ``margin`` m of the gate's footprint (frame and posts)."""
    g = spec.gate
    d = np.asarray(xy, float) - np.asarray(g.center[:2], float)
    along = abs(float(d @ g.normal[:2]))
    across = abs(float(d @ g.lateral[:2]))
    return along < 0.5 * g.frame_depth + margin and across < 0.5 * g.opening[0] + g.frame_width + margin


def gripper_layer(aperture: float, rig: CameraRig, resolution: int | ImageSize, backend: str = "auto"):
    """Render of the gripper alone (body frame) from the downward camera at ``aperture``.

    Camera and gripper are both fixed to the body, so this render is the same at every pose. It is
    rendered over black, so ``rgb`` is the premultiplied colour (sum of w_i c_i).
    """

    gripper = drone_splat(float(aperture), parts=("gripper",))
    return render(gripper, rig.camera("downward", np.eye(4), ImageSize.parse(resolution)), backend=backend)


OCCLUSION_TOL = 0.05
"""Max colour difference between the joint render and the gripper-in-front composite, per pixel."""


def gripper_mask_from_layers(gripper, scene, joint) -> np.ndarray:
    """Ground-truth gripper mask [H, W] from the gripper-only, scene-only and joint `Render`s of one view.

    The gripper layer is opaque (alpha > 0.5), nearer than the scene (expected depths), and the joint
    render equals the gripper-in-front composite rgb_g + (1 - alpha_g) rgb_scene there (within
    `OCCLUSION_TOL`); where a scene Gaussian is sorted in front of the gripper, that fails.
    """
    ga, gd = np.asarray(gripper.alpha), np.asarray(gripper.depth)
    near = (gd < np.asarray(scene.depth)) | (np.asarray(scene.alpha) <= 0.5)
    ideal = np.asarray(gripper.rgb) + (1.0 - ga[..., None]) * np.asarray(scene.rgb)
    clean = np.abs(np.asarray(joint.rgb) - np.clip(ideal, 0.0, 1.0)).max(axis=-1) <= OCCLUSION_TOL
    return (ga > 0.5) & near & clean


def render_downward_frames(scene: Gaussians, rig: CameraRig, T_WB: np.ndarray, apertures: np.ndarray,
                           resolution: int | ImageSize, backend: str = "auto", targets: Sequence[str] | None = None,
                           background=None, progress: bool = False) -> DownwardFrames:
    """Downward frames of ``scene`` + the gripper at ``apertures`` [N] for body poses ``T_WB`` [N, 4, 4]
    at ``resolution`` (N px square or an `ImageSize`; ``background`` rgb behind the splat), with
    ground-truth masks."""
    resolution = ImageSize.parse(resolution)

    T_WB = np.asarray(T_WB, float).reshape(-1, 4, 4)
    apertures = np.asarray(apertures, float).reshape(-1)
    if len(apertures) != len(T_WB):
        raise ValueError(f"{len(apertures)} apertures for {len(T_WB)} poses")
    layers, grippers = {}, {}
    images, masks, occluded = [], [], []
    frames = range(len(T_WB))
    if progress:

        frames = tqdm(frames, desc="downward frames", unit="frame")
    for k in frames:
        a = float(apertures[k])
        if a not in layers:
            grippers[a] = drone_splat(a, parts=("gripper",))
            layers[a] = gripper_layer(a, rig, resolution, backend)
        cam = rig.camera("downward", T_WB[k], resolution)
        frame = render(Gaussians.concatenate([scene, grippers[a].transformed(T_WB[k])]), cam, backend=backend,
                       background=background)
        back = render(scene, cam, backend=backend, background=background)
        g = layers[a]
        mask = gripper_mask_from_layers(g, back, frame)
        occluded.append(bool(np.any((np.asarray(g.alpha) > 0.5) & ~mask)))
        masks.append(mask)
        images.append(np.clip(np.asarray(frame.rgb, np.float32), 0.0, 1.0))
    labels = list(targets) if targets is not None else [""] * len(T_WB)
    return DownwardFrames(np.stack(images), np.stack(masks), apertures, T_WB, labels, np.array(occluded, bool))


def generate_downward_frames(spec: SceneSpec, scene: Gaussians, n: int, apertures: Sequence[float],
                             resolution: int | ImageSize, rng: np.random.Generator, backend: str = "auto",
                             background=None, progress: bool = False, max_redraws: int = 5) -> DownwardFrames:
    """``n`` downward frames over the scene's varied backgrounds; frame k has aperture
    ``apertures[k % len(apertures)]`` and target ``TARGETS[k % 4]``. A frame whose gripper is
    occluded by the scene is redrawn (new pose, same target and aperture) up to ``max_redraws`` times."""
    rig = CameraRig.from_spec(spec.cameras)
    T_WB, labels = sample_downward_poses(spec, n, rng)
    a = np.asarray([apertures[k % len(apertures)] for k in range(n)], float)
    frames = render_downward_frames(scene, rig, T_WB, a, resolution, backend, labels, background, progress)
    for _ in range(max_redraws):
        bad = np.flatnonzero(frames.occluded)
        if len(bad) == 0:
            break
        for k in bad:
            T_new, _ = sample_downward_poses(spec, 1, rng, targets=(labels[k],))
            again = render_downward_frames(scene, rig, T_new, a[k:k + 1], resolution, backend, background=background)
            frames.images[k], frames.masks[k], frames.T_WB[k] = again.images[0], again.masks[0], again.T_WB[0]
            frames.occluded[k] = again.occluded[0]
    return frames


def read_frames_dir(folder: str | Path, resolution: int | ImageSize) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Real downward frames of ``folder``/apertures.csv (``file,aperture``) -> (images [N, H, W, 3]
    uint8 RGB resized to ``resolution`` (N px square or an `ImageSize`), apertures [N], file names).
    Bad input raises InputError naming the file and field."""
    folder = Path(folder)
    size = ImageSize.parse(resolution)
    table = folder / APERTURES_CSV
    if not folder.is_dir():
        raise InputError("frames folder not found", folder, "compositing.frames_dir")
    if not table.is_file():
        raise InputError(f"{APERTURES_CSV} (columns file,aperture) not found in the frames folder", table)
    with open(table, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not {"file", "aperture"} <= set(rows[0]):
        raise InputError("expected a header with columns file,aperture and at least one row", table)
    images, apertures, names = [], [], []
    for i, row in enumerate(rows, start=2):
        try:
            a = float(row["aperture"])
        except (TypeError, ValueError):
            raise InputError(f"line {i}: aperture {row['aperture']!r} is not a number", table, "aperture") from None
        if not 0.0 <= a <= 1.0:
            raise InputError(f"line {i}: aperture {a} is outside [0, 1]", table, "aperture")
        path = folder / row["file"]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"line {i}: cannot read image", path, "file")
        img = cv2.resize(img, (size.width, size.height), interpolation=cv2.INTER_AREA)
        images.append(img[..., ::-1])
        apertures.append(a)
        names.append(row["file"])
    return np.stack(images), np.asarray(apertures), names
