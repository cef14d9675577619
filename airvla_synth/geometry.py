"""Frame and rotation conventions, defined once for the whole package.

- World W: right-handed, z up, metres (the motion-capture frame); gravity (0, 0, -9.81).
- Body B: FLU (x forward, y left, z up), origin at the centre of mass.
- Quaternions: unit, (w, x, y, z), Hamilton product; ``q_WB`` maps body vectors to world.
- Camera C: OpenCV (x right, y down, z forward). ``T_BC`` maps camera to body,
  ``T_WC`` camera to world; all transforms are 4x4 homogeneous, "T_AB maps B to A".
- nerfstudio transforms.json: camera -> world in OpenGL (x right, y up, z back).
- COLMAP: world -> camera in OpenCV.
- Similarity transforms between frames (`Similarity`: p -> s R p + t): COLMAP's frame to the mocap
  frame, a splat trainer's normalized frame to the mocap frame.

All functions accept a single item or a leading batch dimension (``...``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81
"""Magnitude of gravity, m/s^2; the world gravity vector is (0, 0, -GRAVITY)."""

GRAVITY_W = np.array([0.0, 0.0, -GRAVITY])

OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiply a camera->world pose to switch its camera axes OpenCV <-> OpenGL."""


# ----------------------------------------------------------------------------- quaternions
def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) (w, x, y, z)."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R(q) [..., 3, 3]; for q_WB it maps body vectors to world."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(r.shape[:-1] + (3, 3))


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 for rotation matrices [..., 3, 3]."""
    R = np.asarray(R, dtype=float)
    batch = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    for i, r in enumerate(m):
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            out[i] = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif r[1, 1] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            out[i] = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            out[i] = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    out = quat_normalize(out)
    out[out[:, 0] < 0] *= -1.0
    return out.reshape(batch + (4,))


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Quaternion rotating by ``angle`` (rad) about unit ``axis``."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_from_yaw(yaw: np.ndarray | float) -> np.ndarray:
    """Quaternion of a pure rotation by ``yaw`` (rad) about world z."""
    half = 0.5 * np.asarray(yaw, dtype=float)
    zero = np.zeros_like(half)
    return np.stack([np.cos(half), zero, zero, np.sin(half)], axis=-1)


def quat_from_euler_zyx(roll, pitch, yaw) -> np.ndarray:
    """q = Rz(yaw) Ry(pitch) Rx(roll) (intrinsic z-y'-x''), angles in rad."""
    qx = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), roll)
    qy = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), pitch)
    qz = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    return quat_multiply(qz, quat_multiply(qy, qx))


def yaw_from_quat(q: np.ndarray) -> np.ndarray:
    """Heading (rad, in (-pi, pi]) of the body x axis projected on the world xy plane."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def euler_zyx_from_quat(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) in rad of attitude(s) ``q`` (w, x, y, z): the inverse of `quat_from_euler_zyx`,
    q = Rz(yaw) Ry(pitch) Rx(roll); roll and yaw in (-pi, pi], pitch in [-pi/2, pi/2]. Yaw equals
    `yaw_from_quat`."""
    q = quat_normalize(np.asarray(q, dtype=float))
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - x * z), -1.0, 1.0))
    return roll, pitch, yaw_from_quat(q)


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angle(s) wrapped into [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def quat_angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, [0, pi]) between two attitudes; sign-safe (q ~ -q)."""
    d = np.abs(np.sum(quat_normalize(a) * quat_normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


# ----------------------------------------------------------------------------- transforms
def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 transform [..., 4, 4] from rotation [..., 3, 3] and translation [..., 3]."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) [..., 4, 4]."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def pose_to_transform(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """T_WB [..., 4, 4] from position p [..., 3] and attitude q_WB [..., 4]."""
    return make_transform(quat_to_rotmat(q), p)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points [N, 3]."""
    T = np.asarray(T, dtype=float)
    return np.asarray(points, dtype=float) @ T[:3, :3].T + T[:3, 3]


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV camera->world T_WC at ``eye`` looking at ``target``; image up is along ``up``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=float)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), eye)


# ----------------------------------------------------------------------------- camera conventions
def opencv_to_opengl_c2w(T_WC: np.ndarray) -> np.ndarray:
    """OpenCV camera->world -> OpenGL/nerfstudio camera->world (flip camera y and z)."""
    return np.asarray(T_WC, dtype=float) @ OPENGL_FROM_OPENCV


def opengl_to_opencv_c2w(T_WC_gl: np.ndarray) -> np.ndarray:
    """OpenGL/nerfstudio camera->world -> OpenCV camera->world."""
    return np.asarray(T_WC_gl, dtype=float) @ OPENGL_FROM_OPENCV


def opencv_c2w_to_colmap(T_WC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV camera->world -> COLMAP world->camera as (qvec (w, x, y, z), tvec)."""
    T_CW = invert_transform(T_WC)
    return rotmat_to_quat(T_CW[..., :3, :3]), T_CW[..., :3, 3].copy()


def colmap_to_opencv_c2w(qvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """COLMAP world->camera (qvec (w, x, y, z), tvec) -> OpenCV camera->world."""
    return invert_transform(make_transform(quat_to_rotmat(qvec), tvec))


# ----------------------------------------------------------------------------- similarity transforms
ROTATION_TOLERANCE = 1e-4
"""Largest |R^T R - I| entry accepted for a rotation read from a file (after dividing out the scale)."""

BOTTOM_ROW_TOLERANCE = 1e-6
"""Largest deviation of a 4x4's last row from (0, 0, 0, 1)."""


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
        scale, rotation = scale_and_rotation(M[:3, :3], tolerance)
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


def scale_and_rotation(A: np.ndarray, tolerance: float) -> tuple[float, np.ndarray]:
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
