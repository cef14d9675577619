"""Pinhole cameras and the drone's camera rig.

`Camera` holds an OpenCV camera->world pose ``T_WC`` and pinhole intrinsics in pixels.
Pixel convention (as COLMAP, nerfstudio, 3DGS and gsplat): the top-left pixel covers
[0, 1) x [0, 1) and its centre is (0.5, 0.5), so a centred principal point is (W/2, H/2).

`CameraRig` is the one definition of where the cameras are: body cameras fixed by
``T_BC`` (forward, downward) and scene cameras fixed in the world (external). Every stage
asks the rig for its cameras.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.scene.spec import BodyCamera, CameraRigSpec, SceneCamera

BODY_CAMERAS = ("forward", "downward")
SCENE_CAMERAS = ("external",)
CAMERA_NAMES = ("external", "forward", "downward")


MIN_SIDE, MAX_SIDE = 16, 4096
"""Range of an image side, px."""
_SIZE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


@dataclass(frozen=True)
class ImageSize:
    """An image size in pixels: ``width`` x ``height`` (arrays are [height, width, 3])."""

    width: int
    height: int

    @staticmethod
    def parse(value: int | str | tuple[int, int] | ImageSize) -> ImageSize:
        """``N`` (square), ``"W x H"`` / ``"WxH"`` (e.g. ``"96x72"``: 96 wide, 72 high), (W, H) or an ImageSize.
        Raises ValueError with a message saying what was expected."""
        if isinstance(value, ImageSize):
            return value
        if isinstance(value, (tuple, list)) and len(value) == 2:
            w, h = value
        elif isinstance(value, int) and not isinstance(value, bool):
            w = h = value
        elif isinstance(value, str) and value.strip().isdigit():
            w = h = int(value)
        elif isinstance(value, str) and _SIZE.match(value):
            w, h = (int(g) for g in _SIZE.match(value).groups())
        else:
            raise ValueError(f"expected an integer N (N x N px) or a size W x H such as 96x72, got {value!r}")
        for side, name in ((w, "width "), (h, "height ")) if w != h else ((w, ""),):
            if not isinstance(side, (int, np.integer)) or not MIN_SIDE <= side <= MAX_SIDE:
                raise ValueError(f"{name}must be >= {MIN_SIDE} and <= {MAX_SIDE} px, got {side!r}")
        return ImageSize(int(w), int(h))

    @property
    def shape(self) -> tuple[int, int, int]:
        """(height, width, 3) of an RGB image of this size."""
        return (self.height, self.width, 3)

    def __str__(self) -> str:
        return f"{self.width}x{self.height}"


def image_size_value(value: Any) -> int | str:
    """A config value naming an image size (``resolution``, ``walkthrough.resolution``,
    ``scene_check.resolution``), checked by `ImageSize.parse` (ValueError saying what is wrong) and normalised:
    ``N`` when square, else ``"WxH"``. The one convention for image sizes in the config (`bounded`'s
    ``convert``)."""
    size = ImageSize.parse(value)
    return size.width if size.width == size.height else str(size)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera. ``T_WC``: 4x4 camera->world, OpenCV axes; intrinsics in pixels."""

    T_WC: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_WC", np.asarray(self.T_WC, dtype=float).reshape(4, 4))

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def T_CW(self) -> np.ndarray:
        """World->camera (the "viewmat" of gsplat)."""
        return geo.invert_transform(self.T_WC)

    @property
    def position(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return self.T_WC[:3, 3].copy()

    def project(self, points_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points [N, 3] -> (pixel coordinates [N, 2], camera-z depth [N])."""
        pc = geo.transform_points(self.T_CW, np.atleast_2d(points_W))
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * pc[:, 0] / z + self.cx, self.fy * pc[:, 1] / z + self.cy], axis=1)
        return uv, z

    def with_pose(self, T_WC: np.ndarray) -> Camera:
        return Camera(T_WC, self.fx, self.fy, self.cx, self.cy, self.width, self.height)

    def scaled(self, width: int, height: int) -> Camera:
        """The same camera at another image size (intrinsics scaled)."""
        sx, sy = width / self.width, height / self.height
        return Camera(self.T_WC, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height)

    @staticmethod
    def from_fov(T_WC: np.ndarray, hfov_deg: float, width: int, height: int) -> Camera:
        """Square-pixel camera with horizontal field of view ``hfov_deg`` and centred principal point."""
        f = 0.5 * width / np.tan(0.5 * np.deg2rad(hfov_deg))
        return Camera(T_WC, f, f, 0.5 * width, 0.5 * height, width, height)

    # -- nerfstudio (OpenGL camera->world) -------------------------------------------
    def to_nerfstudio_frame(self, file_path: str) -> dict:
        """A ``frames`` entry of nerfstudio's transforms.json (per-frame intrinsics)."""
        return {
            "file_path": file_path,
            "transform_matrix": geo.opencv_to_opengl_c2w(self.T_WC).tolist(),
            "fl_x": self.fx, "fl_y": self.fy, "cx": self.cx, "cy": self.cy,
            "w": self.width, "h": self.height,
        }

    @staticmethod
    def from_nerfstudio_frame(frame: dict, defaults: dict | None = None) -> Camera:
        """Camera from a transforms.json frame; intrinsics from the frame or the file's top level."""
        d = dict(defaults or {})
        d.update(frame)
        T_WC = geo.opengl_to_opencv_c2w(np.asarray(d["transform_matrix"], dtype=float))
        return Camera(T_WC, float(d["fl_x"]), float(d["fl_y"]), float(d["cx"]), float(d["cy"]),
                      int(d["w"]), int(d["h"]))

    # -- COLMAP (world->camera, OpenCV) ----------------------------------------------
    def to_colmap(self) -> tuple[np.ndarray, np.ndarray, list[float]]:
        """(qvec (w, x, y, z), tvec, PINHOLE params [fx, fy, cx, cy]) of COLMAP's images/cameras."""
        q, t = geo.opencv_c2w_to_colmap(self.T_WC)
        return q, t, [self.fx, self.fy, self.cx, self.cy]

    @staticmethod
    def from_colmap(qvec: np.ndarray, tvec: np.ndarray, params: list[float], width: int, height: int) -> Camera:
        """Camera from COLMAP world->camera pose and PINHOLE params [fx, fy, cx, cy]."""
        fx, fy, cx, cy = (float(v) for v in params[:4])
        return Camera(geo.colmap_to_opencv_c2w(qvec, tvec), fx, fy, cx, cy, int(width), int(height))


def body_camera_transform(spec: BodyCamera) -> np.ndarray:
    """T_BC (camera -> body) of a body camera from its optical axis and image-down direction."""
    z = np.asarray(spec.optical_axis, dtype=float)
    z = z / np.linalg.norm(z)
    y = np.asarray(spec.image_down, dtype=float)
    y = y - np.dot(y, z) * z
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    return geo.make_transform(np.stack([x, y, z], axis=1), spec.position)


@dataclass(frozen=True)
class CameraRig:
    """The drone's body cameras (``T_BC`` each) and the scene's fixed cameras (``T_WC`` each),
    with their horizontal fields of view. Image size is chosen per call."""

    T_BC: dict[str, np.ndarray]
    T_WC_scene: dict[str, np.ndarray]
    hfov_deg: dict[str, float]

    @staticmethod
    def from_spec(spec: CameraRigSpec) -> CameraRig:
        body = {"forward": spec.forward, "downward": spec.downward}
        scene: dict[str, SceneCamera] = {"external": spec.external}
        return CameraRig(
            T_BC={k: body_camera_transform(v) for k, v in body.items()},
            T_WC_scene={k: geo.look_at(v.position, v.look_at) for k, v in scene.items()},
            hfov_deg={**{k: v.hfov_deg for k, v in body.items()}, **{k: v.hfov_deg for k, v in scene.items()}},
        )

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.T_WC_scene) + tuple(self.T_BC)

    def camera(self, name: str, T_WB: np.ndarray | None, width: int | ImageSize, height: int | None = None) -> Camera:
        """Camera ``name`` for body pose ``T_WB`` (ignored for scene cameras) at ``width`` x ``height``
        (``height`` None: square, or ``width`` is an `ImageSize`). Square pixels: the rig's horizontal
        field of view spans the width, the vertical one follows from the aspect."""
        if isinstance(width, ImageSize):
            width, height = width.width, width.height
        height = width if height is None else height
        if name in self.T_WC_scene:
            T_WC = self.T_WC_scene[name]
        elif name in self.T_BC:
            if T_WB is None:
                raise ValueError(f"body camera {name!r} needs a body pose T_WB")
            T_WC = np.asarray(T_WB, dtype=float) @ self.T_BC[name]
        else:
            raise KeyError(f"unknown camera {name!r}; rig has {self.names}")
        return Camera.from_fov(T_WC, self.hfov_deg[name], width, height)

    def cameras_along(self, name: str, T_WB: np.ndarray, width: int | ImageSize,
                      height: int | None = None) -> list[Camera]:
        """Camera ``name`` for each body pose in ``T_WB`` [T, 4, 4]."""
        return [self.camera(name, T, width, height) for T in np.asarray(T_WB)]
