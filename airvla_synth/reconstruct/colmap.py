"""COLMAP pose recovery of a capture (pycolmap 4.x, CPU) and metric Sim3 alignment into the mocap frame.

Steps (`reconstruct`): SIFT extraction into a database with ONE shared camera, sequential (with
wrap-around pairs for a closed loop) or exhaustive matching with two-view geometric verification,
incremental mapping (principal point refined; with mocap, the mocap camera centres as position
priors of the bundle adjustment), the model with the most registered images kept. With mocap the
two-view relative rotations are first checked against mocap's, independently of the priors.
`align_to_mocap` estimates the Sim3
taking COLMAP camera centres to the mocap camera centres (body poses composed with the forward
camera's T_BC) by LO-RANSAC (pycolmap) plus a least-squares (Umeyama) refit on the inliers, and
applies it to the model. `run_colmap` does it all into a staged output folder::

    sparse/0/          the COLMAP model (binary), in the mocap frame when aligned
    transforms.json    nerfstudio: OpenGL camera->world, intrinsics + distortion, identity
                       ``applied_transform``; ``file_path`` relative to this file's folder
    points3D.ply       x y z nx ny nz red green blue (float32 / uchar), as 3DGS loaders read it
    alignment.json     Sim3 (scale, rotation, translation), residuals, registration, reprojection

Degenerate captures fail loudly with `InputError` (exit 2) naming the cause and the capture
folder: too few images, no texture, near-duplicates, pure rotation (two-view geometry types and
camera-centre spread vs scene depth), an empty or partial reconstruction, an implausible focal
length, a large reprojection error, poses that disagree with mocap. pycolmap returns empty
results instead of raising on such input, so every check is explicit.

Frames: COLMAP poses are world->camera (OpenCV); converted once here with `geometry`.
"""

from __future__ import annotations

import os
import shutil
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from airvla_synth import geometry as geo
from airvla_synth.artifacts import atomic_write_json
from airvla_synth.errors import InputError
from airvla_synth.geometry import Similarity
from airvla_synth.reconstruct.capture import Capture
from airvla_synth.reconstruct.config import ColmapConfig
from airvla_synth.scene.cameras import Camera

DEFAULT_FOCAL_FACTOR = 1.2
"""COLMAP's prior focal length without calibration: this factor x the longest image side."""

ROTATION_ONLY_TYPES = ("PANORAMIC", "PLANAR_OR_PANORAMIC")


class ColmapFailure(InputError):
    """The capture cannot give trustworthy poses; the message names the cause and the capture folder."""

    def __init__(self, cause: str, message: str, folder: Path):
        self.cause = cause
        self.detail = message
        super().__init__(f"COLMAP failed ({cause}): {message}", folder)


# ----------------------------------------------------------------------------- Sim3
def umeyama(src: np.ndarray, tgt: np.ndarray) -> Similarity:
    """Least-squares similarity tgt ~ s R src + t (Umeyama 1991) for corresponding points [N, 3], N >= 3."""
    src = np.asarray(src, dtype=float)
    tgt = np.asarray(tgt, dtype=float)
    mu_s, mu_t = src.mean(0), tgt.mean(0)
    a, b = src - mu_s, tgt - mu_t
    cov = b.T @ a / len(src)
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    var_s = (a * a).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var_s) if var_s > 0 else 1.0
    return Similarity(s, R, mu_t - s * R @ mu_s)


def robust_sim3(src: np.ndarray, tgt: np.ndarray, inlier_threshold: float, seed: int = 0,
                refits: int = 3) -> tuple[Similarity, np.ndarray]:
    """Sim3 tgt ~ s R src + t robust to outliers: pycolmap LO-RANSAC, then Umeyama refits on the
    points within ``inlier_threshold`` (tgt units). Returns (sim3, inlier mask [N])."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    src = np.asarray(src, dtype=float)
    tgt = np.asarray(tgt, dtype=float)
    opts = pycolmap.RANSACOptions()
    opts.max_error = float(inlier_threshold)
    opts.random_seed = int(seed)
    est = pycolmap.estimate_sim3d_robust(src, tgt, opts)
    # pycolmap 4.2 returns {"tgt_from_src": Sim3d, "num_inliers", "inlier_mask"} or None
    est = est.get("tgt_from_src") if isinstance(est, dict) else est
    if est is None:
        sim = umeyama(src, tgt)
    else:
        sim = Similarity(float(np.asarray(est.scale).reshape(-1)[0]), np.asarray(est.rotation.matrix()),
                   np.asarray(est.translation, dtype=float).reshape(3))
    inliers = np.linalg.norm(sim.apply(src) - tgt, axis=1) <= inlier_threshold
    for _ in range(refits):
        if inliers.sum() < 3:
            break
        sim = umeyama(src[inliers], tgt[inliers])
        new = np.linalg.norm(sim.apply(src) - tgt, axis=1) <= inlier_threshold
        if np.array_equal(new, inliers):
            break
        inliers = new
    return sim, inliers


# ----------------------------------------------------------------------------- model helpers
def camera_from_colmap(cam) -> tuple[Camera, str, dict]:
    """pycolmap camera -> (pinhole `Camera` with identity pose, model name, distortion dict)."""
    model = cam.model.name
    p = [float(v) for v in cam.params]
    dist: dict[str, float] = {}
    if model == "SIMPLE_PINHOLE":
        fx = fy = p[0]
        cx, cy = p[1:3]
    elif model == "PINHOLE":
        fx, fy, cx, cy = p[:4]
    elif model == "SIMPLE_RADIAL":
        fx = fy = p[0]
        cx, cy = p[1:3]
        dist = {"k1": p[3]}
    elif model == "OPENCV":
        fx, fy, cx, cy = p[:4]
        dist = dict(zip(("k1", "k2", "p1", "p2"), p[4:8], strict=True))
    else:
        raise ValueError(f"unsupported COLMAP camera model {model}")
    return Camera(np.eye(4), fx, fy, cx, cy, int(cam.width), int(cam.height)), model, dist


def image_poses(rec) -> dict[str, np.ndarray]:
    """Registered image name -> OpenCV camera->world T_WC [4, 4] of a pycolmap Reconstruction."""
    out = {}
    for image in rec.images.values():
        if not image.has_pose:
            continue
        cfw = image.cam_from_world()
        out[image.name] = geo.invert_transform(geo.make_transform(np.asarray(cfw.rotation.matrix()),
                                                                  np.asarray(cfw.translation, dtype=float)))
    return out


def point_cloud(rec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xyz [P, 3], rgb uint8 [P, 3], normals [P, 3], reprojection error [P]) of the model's 3D points.

    A point's normal is the unit vector towards the mean centre of the cameras that observe it.
    """
    centres = {iid: geo.invert_transform(geo.make_transform(np.asarray(im.cam_from_world().rotation.matrix()),
                                                            np.asarray(im.cam_from_world().translation)))[:3, 3]
               for iid, im in rec.images.items() if im.has_pose}
    xyz, rgb, normals, err = [], [], [], []
    for pt in rec.points3D.values():
        ids = {el.image_id for el in pt.track.elements}
        c = np.mean([centres[i] for i in ids if i in centres], axis=0)
        n = c - pt.xyz
        xyz.append(pt.xyz)
        rgb.append(pt.color)
        normals.append(n / max(np.linalg.norm(n), 1e-12))
        err.append(pt.error)
    if not xyz:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros((0, 3)), np.zeros(0)
    return np.array(xyz), np.array(rgb, dtype=np.uint8), np.array(normals), np.array(err)


def write_points_ply(path: Path, xyz: np.ndarray, normals: np.ndarray, rgb: np.ndarray) -> None:
    """Binary little-endian PLY with x y z nx ny nz (float32) and red green blue (uchar)."""
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
                      ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    arr = np.empty(len(xyz), dtype=dtype)
    for i, k in enumerate(("x", "y", "z")):
        arr[k] = xyz[:, i]
        arr["n" + k] = normals[:, i]
    for i, k in enumerate(("red", "green", "blue")):
        arr[k] = rgb[:, i]
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(arr)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    path.write_bytes(header.encode() + arr.tobytes())


def read_points_ply(path: Path) -> dict[str, np.ndarray]:
    """Read back a PLY written by `write_points_ply` (x..blue columns)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    n = int(next(line.split()[2] for line in header.splitlines() if line.startswith("element vertex")))
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
                      ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    arr = np.frombuffer(data[end:end + n * dtype.itemsize], dtype=dtype)
    return {k: np.array(arr[k]) for k in dtype.names}


def transforms_json(rec, images_rel: str, mocap_frame: bool) -> dict:
    """nerfstudio transforms.json of a model: one shared camera, OpenGL camera->world per frame.

    ``images_rel``: the images folder relative to the folder the file is written in.
    ``applied_transform`` is the identity: the poses are the model's (mocap frame when aligned).
    """
    (cam_obj,) = rec.cameras.values()
    cam, model, dist = camera_from_colmap(cam_obj)
    poses = image_poses(rec)
    name_to_id = {im.name: iid for iid, im in rec.images.items()}
    frames = []
    for name in sorted(poses):
        frame = cam.with_pose(poses[name]).to_nerfstudio_frame(f"{images_rel}/{name}")
        frame["colmap_im_id"] = int(name_to_id[name])
        frames.append(frame)
    out = {"camera_model": "OPENCV" if model in ("OPENCV", "SIMPLE_RADIAL") else "PINHOLE",
           "fl_x": cam.fx, "fl_y": cam.fy, "cx": cam.cx, "cy": cam.cy, "w": cam.width, "h": cam.height,
           "k1": dist.get("k1", 0.0), "k2": dist.get("k2", 0.0), "p1": dist.get("p1", 0.0), "p2": dist.get("p2", 0.0),
           "applied_transform": np.eye(4)[:3].tolist(),
           "world_frame": "mocap (metres, z up)" if mocap_frame else "colmap (arbitrary frame and scale)",
           "ply_file_path": "points3D.ply",
           "frames": frames}
    return out


# ----------------------------------------------------------------------------- SfM
@dataclass
class SfmReport:
    """What the SfM steps saw; times in seconds."""

    num_images: int
    features: list[int]
    pairs_matched: int
    pairs_verified: int
    pair_types: dict[str, int]
    duplicate_pairs: int
    sequential_pairs: int
    pair_rotation_error_median_deg: float | None = None
    num_models: int = 0
    registered: int = 0
    seconds: dict[str, float] = field(default_factory=dict)


def _threads(cfg: ColmapConfig) -> int:
    return cfg.threads if cfg.threads > 0 else -1


def closes_loop(centres: np.ndarray, overlap: int) -> bool:
    """True when a capture's camera centres [N, 3] (capture order) end within ``overlap`` median steps
    of where they started."""
    if len(centres) < 3:
        return False
    step = float(np.median(np.linalg.norm(np.diff(centres, axis=0), axis=1)))
    return bool(np.linalg.norm(centres[-1] - centres[0]) <= overlap * step)


def image_pairs(names: list[str], cfg: ColmapConfig, loop: bool) -> list[tuple[str, str]]:
    """Pairs to match: every image with its next ``overlap`` images (wrapping round when ``loop``)."""
    n = len(names)
    pairs = set()
    for i in range(n):
        for k in range(1, cfg.overlap + 1):
            j = i + k
            if j >= n:
                if not loop or n <= cfg.overlap + 1:
                    continue
                j -= n
            if i != j:
                pairs.add((min(i, j), max(i, j)))
    return [(names[i], names[j]) for i, j in sorted(pairs)]


def _camera_setup(capture: Capture, cfg: ColmapConfig) -> tuple[str, str]:
    """(COLMAP camera model, params string or "" for COLMAP's own prior) of the one shared camera."""
    model = cfg.camera_model
    if model == "auto":
        model = "SIMPLE_PINHOLE" if capture.intrinsics else "OPENCV"
    if not capture.intrinsics:
        return model, ""
    k = capture.intrinsics
    f = 0.5 * (k["fx"] + k["fy"])
    params = {"SIMPLE_PINHOLE": [f, k["cx"], k["cy"]], "PINHOLE": [k["fx"], k["fy"], k["cx"], k["cy"]],
              "SIMPLE_RADIAL": [f, k["cx"], k["cy"], 0.0],
              "OPENCV": [k["fx"], k["fy"], k["cx"], k["cy"], 0.0, 0.0, 0.0, 0.0]}[model]
    return model, ",".join(f"{v:.10g}" for v in params)


@dataclass(frozen=True)
class MatchedPair:
    """One image pair as COLMAP's two-view verification left it in the database."""

    name1: str
    name2: str
    kind: str
    """The two-view geometry's configuration name (``CALIBRATED``, ``PLANAR``, ``DEGENERATE``, ...)."""
    matches: np.ndarray
    """[K, 2] inlier matches (keypoint indices in image 1, image 2)."""
    ids: tuple[int, int]
    """(image_id1, image_id2) in the database."""
    geometry: object
    """The `pycolmap.TwoViewGeometry` (``cam2_from_cam1``: the relative pose from the images alone)."""

    @property
    def verified(self) -> bool:
        """Inliers survived and the geometry is a usable one."""
        return len(self.matches) > 0 and self.kind not in ("UNDEFINED", "DEGENERATE", "WATERMARK")


def _read_pairs(db, names_by_id: dict[int, str]) -> list[MatchedPair]:
    """Every matched pair of the database."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    out = []
    pair_ids, geoms = db.read_two_view_geometries()
    for pid, g in zip(pair_ids, geoms, strict=True):
        i1, i2 = pycolmap.pair_id_to_image_pair(pid)
        kind = pycolmap.TwoViewGeometryConfiguration(g.config).name
        out.append(MatchedPair(names_by_id[i1], names_by_id[i2], kind, np.asarray(g.inlier_matches), (i1, i2), g))
    return out


def _median_displacement(db, ids: tuple[int, int], matches: np.ndarray) -> float:
    if len(matches) == 0:
        matches = np.asarray(db.read_matches(*ids))
    if len(matches) == 0:
        return float("inf")
    k1 = np.asarray(db.read_keypoints(ids[0]))[:, :2]
    k2 = np.asarray(db.read_keypoints(ids[1]))[:, :2]
    return float(np.median(np.linalg.norm(k1[matches[:, 0]] - k2[matches[:, 1]], axis=1)))


def _write_position_priors(db_path: Path, centres: dict[str, np.ndarray], std_m: float) -> None:
    """Store a position prior (world = mocap frame, m; isotropic ``std_m``) for each image in the database."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    cov = np.eye(3) * std_m ** 2
    with pycolmap.Database.open(db_path) as db:
        for im in db.read_all_images():
            prior = pycolmap.PosePrior()
            prior.corr_data_id = im.data_id
            prior.position = np.asarray(centres[im.name], dtype=float)
            prior.position_covariance = cov
            prior.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
            db.write_pose_prior(prior)


def homography_rotation_gap(db, ids: tuple[int, int], matches: np.ndarray, K: np.ndarray) -> float:
    """1 - s_min / s_max of K^-1 H K for the homography H fitted to a pair's inlier matches: ~0 when the
    two views differ by a pure rotation (H = K R K^-1), larger with baseline; inf when no H fits."""

    if len(matches) < 8:
        return float("inf")
    k1 = np.asarray(db.read_keypoints(ids[0]))[:, :2]
    k2 = np.asarray(db.read_keypoints(ids[1]))[:, :2]
    H, _mask = cv2.findHomography(k1[matches[:, 0]], k2[matches[:, 1]], cv2.RANSAC, 2.0)
    if H is None:
        return float("inf")
    sv = np.linalg.svd(np.linalg.inv(K) @ H @ K, compute_uv=False)
    return float(1.0 - sv[-1] / sv[0])


def pair_rotation_errors(pairs: list[MatchedPair], mocap_T_WC: dict[str, np.ndarray]) -> np.ndarray:
    """Angle (deg) between each verified pair's two-view relative rotation (images only) and the mocap one."""
    out = []
    for pair in pairs:
        rel = pair.geometry.cam2_from_cam1
        if rel is None:
            continue
        R_img = np.asarray(rel.rotation.matrix())
        R_moc = mocap_T_WC[pair.name2][:3, :3].T @ mocap_T_WC[pair.name1][:3, :3]
        cos = 0.5 * (np.trace(R_img.T @ R_moc) - 1.0)
        out.append(np.rad2deg(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.array(out)


def _extract(capture: Capture, db_path: Path, cfg: ColmapConfig) -> tuple[str, dict[int, str], list[int]]:
    """SIFT features of every image into a new database, one shared camera. Returns (the camera model,
    image id -> name, features per image in name order); `ColmapFailure` on unreadable or textureless images."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    names = list(capture.names)
    model, params = _camera_setup(capture, cfg)
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = model
    reader.camera_params = params
    ext = pycolmap.FeatureExtractionOptions()
    ext.max_image_size = cfg.max_image_size
    ext.num_threads = _threads(cfg)
    ext.sift.max_num_features = cfg.max_num_features
    ext.sift.peak_threshold = cfg.peak_threshold
    pycolmap.extract_features(db_path, capture.image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
    with pycolmap.Database.open(db_path) as db:
        images = db.read_all_images()
        names_by_id = {im.image_id: im.name for im in images}
        features = [db.num_keypoints_for_image(im.image_id) for im in sorted(images, key=lambda im: im.name)]
    if len(images) != len(names):
        raise ColmapFailure("unreadable images", f"COLMAP read {len(images)} of {len(names)} images", capture.folder)
    if np.median(features) < cfg.min_features:
        raise ColmapFailure("no texture", f"median {np.median(features):.0f} SIFT features per image (min "
                            f"{min(features)}), below colmap.min_features={cfg.min_features}: the images are "
                            "(nearly) textureless", capture.folder)
    return model, names_by_id, features


def _match(names: list[str], work: Path, db_path: Path, cfg: ColmapConfig, seed: int,
           mocap_T_WC: dict[str, np.ndarray] | None) -> list[tuple[str, str]]:
    """Match features and verify each pair's two-view geometry (into the database): every pair
    (``matcher: exhaustive``) or each image with its next ``overlap`` (wrapping round when the capture closes a
    loop, `closes_loop` on the mocap centres). Returns the pairs tried."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    mopts = pycolmap.FeatureMatchingOptions()
    mopts.num_threads = _threads(cfg)
    verify = pycolmap.TwoViewGeometryOptions()
    verify.compute_relative_pose = True
    verify.ransac.random_seed = int(seed)
    n = len(names)
    if cfg.matcher == "exhaustive":
        pycolmap.match_exhaustive(db_path, matching_options=mopts, verification_options=verify,
                                  device=pycolmap.Device.cpu)
        return [(names[i], names[j]) for i in range(n) for j in range(i + 1, n)]
    loop = cfg.loop
    if loop == "auto":
        loop = mocap_T_WC is not None and closes_loop(np.array([mocap_T_WC[k][:3, 3] for k in names]), cfg.overlap)
    pairs = image_pairs(names, cfg, bool(loop))
    pair_file = work / "pairs.txt"
    pair_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    popts = pycolmap.ImportedPairingOptions()
    popts.match_list_path = pair_file
    pycolmap.match_image_pairs(db_path, matching_options=mopts, pairing_options=popts,
                               verification_options=verify, device=pycolmap.Device.cpu)
    return pairs


@dataclass(frozen=True)
class PairCensus:
    """What the verified pairs say about a capture before mapping."""

    matched: list[MatchedPair]
    verified: list[MatchedPair]
    types: dict[str, int]
    """Verified pairs per two-view configuration."""
    duplicates: int
    """Neighbours in capture order whose features did not move (median < ``duplicate_px``)."""
    sequential: int
    """Matched neighbour pairs in capture order."""
    rotation_only: int
    """Verified pairs explained by a rotation (their type, or `homography_rotation_gap`)."""


def _census(capture: Capture, db_path: Path, names_by_id: dict[int, str], cfg: ColmapConfig) -> PairCensus:
    """Read the matched pairs back and count the verified, near-duplicate and rotation-only ones."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    order = {name: i for i, name in enumerate(capture.names)}
    with pycolmap.Database.open(db_path) as db:
        matched = _read_pairs(db, names_by_id)
        verified = [m for m in matched if m.verified]
        seq = [m for m in matched if abs(order[m.name1] - order[m.name2]) == 1]
        dup = sum(_median_displacement(db, m.ids, m.matches) < cfg.duplicate_px for m in seq)
        (cam_db,) = db.read_all_cameras()
        if capture.intrinsics:
            k = capture.intrinsics
            K = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
        else:
            f = DEFAULT_FOCAL_FACTOR * max(cam_db.width, cam_db.height)
            K = np.array([[f, 0, 0.5 * cam_db.width], [0, f, 0.5 * cam_db.height], [0, 0, 1.0]])
        rot_only = sum(m.kind in ROTATION_ONLY_TYPES
                       or homography_rotation_gap(db, m.ids, m.matches, K) < cfg.rotation_only_tolerance
                       for m in verified)
    return PairCensus(matched, verified, dict(Counter(m.kind for m in verified)), dup, len(seq), rot_only)


def _check_pairs(census: PairCensus, n: int, pairs: int, cfg: ColmapConfig, folder: Path,
                 mocap_T_WC: dict[str, np.ndarray] | None) -> float | None:
    """`ColmapFailure` when the verified pairs cannot make a model: near-duplicate images, no verified pair,
    pure rotation, relative rotations that disagree with mocap. Returns the median pair rotation error
    against mocap (deg; None without mocap or rotations)."""
    dup, verified, types = census.duplicates, census.verified, census.types
    if n > 1 and dup / (n - 1) > cfg.max_duplicate_ratio:
        raise ColmapFailure("near-duplicate images", f"{dup} of {n - 1} consecutive image pairs show (nearly) the "
                            f"same view (median feature motion < {cfg.duplicate_px} px): no baseline to "
                            "triangulate from", folder)
    if not verified:
        raise ColmapFailure("no verified image pairs", f"none of {pairs} image pairs passed two-view "
                            "geometric verification (too little overlap or texture)", folder)
    if census.rotation_only / len(verified) > cfg.max_rotation_only_ratio:
        raise ColmapFailure("pure rotation", f"{census.rotation_only} of {len(verified)} verified pairs are explained "
                            f"by a rotation-only homography (pair types {types}): the camera turned in place; a "
                            "capture needs translation (parallax)", folder)
    if mocap_T_WC is None:
        return None
    rot_err = pair_rotation_errors(verified, mocap_T_WC)
    if len(rot_err) and np.median(rot_err) > cfg.max_pair_rotation_error_deg:
        raise ColmapFailure("poses disagree with mocap", f"the relative rotations of {len(rot_err)} verified "
                            f"image pairs differ from mocap's by {np.median(rot_err):.1f} deg (median) > "
                            f"colmap.max_pair_rotation_error_deg={cfg.max_pair_rotation_error_deg}: mocap.csv "
                            "does not belong to these images (order, time stamps or body frame)", folder)
    return float(np.median(rot_err)) if len(rot_err) else None


def _map(capture: Capture, work: Path, db_path: Path, model: str, cfg: ColmapConfig, seed: int,
         priors: dict[str, np.ndarray] | None) -> dict:
    """Incremental mapping into ``work/sparse``; returns COLMAP's models (index -> Reconstruction).
    ``priors``: image name -> camera centre (world = mocap frame, m) given to the mapper as position priors."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    sparse = work / "sparse"
    sparse.mkdir(exist_ok=True)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = _threads(cfg)
    opts.random_seed = int(seed)
    opts.ba_refine_principal_point = True
    opts.ba_refine_focal_length = True
    opts.ba_refine_extra_params = model not in ("PINHOLE", "SIMPLE_PINHOLE")
    opts.multiple_models = True
    opts.extract_colors = True
    if priors is not None:
        _write_position_priors(db_path, priors, cfg.prior_position_std_m)
        opts.use_prior_position = True
        opts.use_robust_loss_on_prior_position = False
    opts.mapper.init_min_num_inliers = cfg.init_min_num_inliers
    opts.mapper.init_min_tri_angle = cfg.init_min_tri_angle_deg
    opts.mapper.abs_pose_min_num_inliers = cfg.abs_pose_min_num_inliers
    opts.mapper.filter_max_reproj_error = cfg.filter_max_reproj_error_px
    opts.triangulation.merge_max_reproj_error = cfg.filter_max_reproj_error_px
    opts.triangulation.complete_max_reproj_error = cfg.filter_max_reproj_error_px
    return pycolmap.incremental_mapping(db_path, capture.image_dir, sparse, opts)


def reconstruct(capture: Capture, work: Path, cfg: ColmapConfig, seed: int = 0, progress: bool = True,
                mocap_T_WC: dict[str, np.ndarray] | None = None,
                use_priors: bool = False) -> tuple[object, SfmReport]:
    """Extract, match and map ``capture`` in scratch folder ``work``; return (the model with the most
    registered images, report). ``mocap_T_WC``: image name -> mocap camera pose (world = mocap frame, m),
    checked against the two-view geometries and, with ``use_priors``, given to the mapper as position
    priors. Raises `ColmapFailure` on degenerate input (see the module docstring).

    Steps: `_extract` (features), `_match` (matching and two-view verification), `_census` + `_check_pairs`
    (what the verified pairs say, and the failures they show before mapping), `_map` (incremental mapping)."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    folder = capture.folder
    names = list(capture.names)
    n = len(names)
    if n < cfg.min_images:
        raise ColmapFailure("too few images", f"{n} images; at least colmap.min_images={cfg.min_images} are needed "
                            "for a reconstruction and a checked Sim3", folder)
    pycolmap.set_random_seed(int(seed))
    pycolmap.logging.minloglevel = max(int(pycolmap.logging.minloglevel), 1)  # warnings and errors only
    work.mkdir(parents=True, exist_ok=True)
    db_path = work / "database.db"
    if db_path.exists():
        db_path.unlink()
    seconds: dict[str, float] = {}
    bar = tqdm(total=4, desc="colmap", unit="step", disable=not progress)

    t0 = time.perf_counter()
    bar.set_postfix_str("extract")
    model, names_by_id, features = _extract(capture, db_path, cfg)
    seconds["extract"] = time.perf_counter() - t0
    bar.update()

    t0 = time.perf_counter()
    bar.set_postfix_str("match")
    pairs = _match(names, work, db_path, cfg, seed, mocap_T_WC)
    seconds["match"] = time.perf_counter() - t0
    bar.update()
    census = _census(capture, db_path, names_by_id, cfg)
    report = SfmReport(n, features, len(pairs), len(census.verified), census.types, census.duplicates,
                       max(census.sequential, 1), seconds=seconds)
    report.pair_rotation_error_median_deg = _check_pairs(census, n, len(pairs), cfg, folder, mocap_T_WC)

    t0 = time.perf_counter()
    bar.set_postfix_str("map")
    priors = {k: T[:3, 3] for k, T in mocap_T_WC.items()} if mocap_T_WC is not None and use_priors else None
    recs = _map(capture, work, db_path, model, cfg, seed, priors)
    seconds["map"] = time.perf_counter() - t0
    bar.update()
    bar.close()
    report.num_models = len(recs)
    if not recs:
        hint = f"; verified pair types {census.types}" if census.types else ""
        raise ColmapFailure("empty reconstruction", f"incremental mapping registered no images (no initial pair "
                            f"with enough triangulation angle{hint})", folder)
    best = max(recs.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))
    report.registered = best.num_reg_images()
    return best, report


def check_model(rec, capture: Capture, cfg: ColmapConfig) -> dict:
    """Registration ratio, focal length, reprojection error and baseline checks of a model; returns
    its statistics or raises `ColmapFailure`."""
    folder = capture.folder
    n = len(capture)
    reg = rec.num_reg_images()
    ratio = reg / n
    if ratio < cfg.min_registered_ratio:
        raise ColmapFailure("too few registered images", f"{reg} of {n} images registered ({ratio:.0%}), below "
                            f"colmap.min_registered_ratio={cfg.min_registered_ratio:.0%}", folder)
    if rec.num_cameras() != 1:
        raise RuntimeError(f"expected one shared camera, the model has {rec.num_cameras()}")
    (cam_obj,) = rec.cameras.values()
    cam, _model, _dist = camera_from_colmap(cam_obj)
    if capture.intrinsics:
        prior = 0.5 * (capture.intrinsics["fx"] + capture.intrinsics["fy"])
    else:
        prior = DEFAULT_FOCAL_FACTOR * max(cam.width, cam.height)
    f = 0.5 * (cam.fx + cam.fy)
    lo, hi = cfg.focal_ratio_range
    if not (lo <= f / prior <= hi) or not (0.8 < cam.fx / cam.fy < 1.25):
        raise ColmapFailure("implausible focal length", f"estimated fx={cam.fx:.1f}, fy={cam.fy:.1f} px vs the "
                            f"prior {prior:.1f} px (ratio {f / prior:.2f}, allowed {lo}..{hi}): the geometry is "
                            "degenerate (e.g. pure rotation)", folder)
    reproj = float(rec.compute_mean_reprojection_error())
    if not reproj <= cfg.max_reprojection_px:
        raise ColmapFailure("large reprojection error", f"mean reprojection error {reproj:.2f} px > "
                            f"colmap.max_reprojection_px={cfg.max_reprojection_px}", folder)
    poses = image_poses(rec)
    centres = np.array([T[:3, 3] for T in poses.values()])
    spread = float(np.sqrt(np.mean(np.sum((centres - centres.mean(0)) ** 2, axis=1))))
    depths = []
    for im in rec.images.values():
        if not im.has_pose:
            continue
        cfw = im.cam_from_world()
        R, t = np.asarray(cfw.rotation.matrix()), np.asarray(cfw.translation)
        xyz = np.array([rec.points3D[p.point3D_id].xyz for p in im.points2D if p.has_point3D()])
        if len(xyz):
            depths.append(np.median(xyz @ R[2] + t[2]))
    depth = float(np.median(depths)) if depths else float("nan")
    if not spread / depth >= cfg.min_baseline_ratio:
        raise ColmapFailure("pure rotation", f"the camera centres spread {spread:.3g} (RMS) against a median scene "
                            f"depth of {depth:.3g} (ratio {spread / depth:.3g} < colmap.min_baseline_ratio="
                            f"{cfg.min_baseline_ratio}): no parallax, the model cannot be trusted", folder)
    return {"registered": reg, "images": n, "registered_ratio": ratio, "points3D": rec.num_points3D(),
            "mean_reprojection_error_px": reproj, "focal_px": [cam.fx, cam.fy], "focal_prior_px": prior,
            "principal_point_px": [cam.cx, cam.cy], "camera_spread": spread, "median_depth": depth,
            "baseline_ratio": spread / depth, "mean_track_length": float(rec.compute_mean_track_length())}


def mocap_camera_poses(capture: Capture, T_BC: np.ndarray) -> dict[str, np.ndarray]:
    """Image name -> mocap camera pose T_WC = T_WB @ T_BC (world = mocap frame, metres)."""
    assert capture.T_WB is not None
    return {name: T @ T_BC for name, T in zip(capture.names, capture.T_WB, strict=True)}


def align_to_mocap(rec, capture: Capture, T_BC: np.ndarray, cfg: ColmapConfig, seed: int = 0) -> dict:
    """Estimate the Sim3 from COLMAP camera centres to the mocap camera centres, apply it to ``rec`` in
    place, and return the alignment statistics; raises `ColmapFailure` when the residual is too large."""
    import pycolmap  # lazy: pycolmap is slow to import and only COLMAP needs it

    folder = capture.folder
    poses = image_poses(rec)
    mocap = mocap_camera_poses(capture, T_BC)
    names = sorted(poses)
    src = np.array([poses[k][:3, 3] for k in names])
    tgt = np.array([mocap[k][:3, 3] for k in names])
    sim, inliers = robust_sim3(src, tgt, cfg.sim3_inlier_m, seed)
    res = np.linalg.norm(sim.apply(src) - tgt, axis=1)
    n_in = int(inliers.sum())
    rmse_in = float(np.sqrt(np.mean(res[inliers] ** 2))) if n_in else float("inf")
    rot_err = np.array([np.rad2deg(geo.quat_angle_between(geo.rotmat_to_quat(sim.transform_pose(poses[k])[:3, :3]),
                                                          geo.rotmat_to_quat(mocap[k][:3, :3]))) for k in names])
    stats = {"scale": sim.scale, "rotation": sim.rotation, "translation": sim.translation,
             "matrix": sim.matrix(), "inliers": n_in, "inlier_ratio": n_in / len(names),
             "inlier_threshold_m": cfg.sim3_inlier_m,
             "residual_rmse_m": float(np.sqrt(np.mean(res ** 2))), "residual_inlier_rmse_m": rmse_in,
             "residual_median_m": float(np.median(res)), "residual_max_m": float(res.max()),
             "rotation_error_mean_deg": float(rot_err.mean()), "rotation_error_median_deg": float(np.median(rot_err)),
             "rotation_error_max_deg": float(rot_err.max()),
             "per_image": {k: {"residual_m": float(r), "rotation_error_deg": float(a), "inlier": bool(i)}
                           for k, r, a, i in zip(names, res, rot_err, inliers, strict=True)}}
    if n_in / len(names) < cfg.min_sim3_inlier_ratio or n_in < 3:
        raise ColmapFailure("poses disagree with mocap", f"only {n_in} of {len(names)} camera centres lie within "
                            f"{cfg.sim3_inlier_m} m of mocap after the best Sim3 (median residual "
                            f"{stats['residual_median_m']:.3g} m): a wrong model or a wrong mocap.csv", folder)
    if rmse_in > cfg.max_sim3_rmse_m:
        raise ColmapFailure("poses disagree with mocap", f"Sim3 residual RMSE {rmse_in:.4f} m > "
                            f"colmap.max_sim3_rmse_m={cfg.max_sim3_rmse_m}", folder)
    rec.transform(pycolmap.Sim3d(sim.scale, pycolmap.Rotation3d(sim.rotation), sim.translation))
    return stats


def run_colmap(capture: Capture, out_dir: Path, cfg: ColmapConfig, T_BC: np.ndarray, seed: int = 0,
               progress: bool = True) -> dict:
    """The whole stage into ``out_dir`` (a staging folder): model, transforms.json, points3D.ply,
    alignment.json. Returns the alignment.json content. Without mocap the COLMAP frame and scale
    are kept, with a warning."""

    scratch = out_dir / "_work"
    mocap = mocap_camera_poses(capture, T_BC) if capture.has_mocap else None
    rec, report = reconstruct(capture, scratch, cfg, seed, progress, mocap, cfg.mocap_priors)
    t0 = time.perf_counter()
    if capture.has_mocap:
        # first: a mocap.csv that contradicts the images is the cause to name, before what it led to
        alignment = align_to_mocap(rec, capture, T_BC, cfg, seed)
        frame = "mocap"
    else:
        warnings.warn(f"{capture.folder} has no mocap.csv: poses stay in COLMAP's own frame and scale "
                      "(not metric)", stacklevel=2)
        alignment = None
        frame = "colmap"
    report.seconds["align"] = time.perf_counter() - t0
    stats = check_model(rec, capture, cfg)
    model_dir = out_dir / "sparse" / "0"
    model_dir.mkdir(parents=True)
    rec.write(model_dir)
    xyz, rgb, normals, _err = point_cloud(rec)
    write_points_ply(out_dir / "points3D.ply", xyz, normals, rgb)
    # the staging folder is a sibling of the final one, so the relative path holds for both
    images_rel = os.path.relpath(capture.image_dir.resolve(), out_dir.resolve())
    atomic_write_json(out_dir / "transforms.json", transforms_json(rec, Path(images_rel).as_posix(), frame == "mocap"))
    doc = {"frame": frame, "metric": frame == "mocap", "capture": str(capture.folder),
           **stats, "models": report.num_models, "features_median": float(np.median(report.features)),
           "features_min": int(min(report.features)), "pairs_matched": report.pairs_matched,
           "pairs_verified": report.pairs_verified, "pair_types": report.pair_types,
           "duplicate_pairs": report.duplicate_pairs,
           "pair_rotation_error_median_deg": report.pair_rotation_error_median_deg,
           "mocap_priors": bool(capture.has_mocap and cfg.mocap_priors), "seconds": report.seconds,
           "seconds_per_image": {k: v / len(capture) for k, v in report.seconds.items()},
           "sim3": alignment}
    atomic_write_json(out_dir / "alignment.json", doc)

    shutil.rmtree(scratch, ignore_errors=True)
    return doc
