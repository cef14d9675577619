"""`Gaussians`: a 3D Gaussian splat held in activated (physical) units.

means [N, 3] world metres; quats [N, 4] unit (w, x, y, z) rotating the Gaussian's local
axes to world; scales [N, 3] standard deviations in metres (not log); opacities [N] in
(0, 1) (not logit); sh [N, K, 3] real spherical-harmonic colour coefficients with
K = (degree + 1)^2, sh[:, 0] the DC term; colour = max(SH(dir) + 0.5, 0) as in 3DGS.
Arrays are float32 numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.splats.sh_rotation import rotate_sh

SH_C0 = 0.28209479177387814
"""Degree-0 real SH basis constant: rgb = SH_C0 * f_dc + 0.5."""


def rgb_to_sh_dc(rgb: np.ndarray) -> np.ndarray:
    """Linear colour in [0, 1] -> DC SH coefficient."""
    return (np.asarray(rgb, dtype=np.float32) - 0.5) / SH_C0


def sh_dc_to_rgb(dc: np.ndarray) -> np.ndarray:
    """DC SH coefficient -> view-independent colour."""
    return np.asarray(dc, dtype=np.float32) * SH_C0 + 0.5


@dataclass
class Gaussians:
    means: np.ndarray
    quats: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray

    def __post_init__(self) -> None:
        self.means = np.ascontiguousarray(self.means, dtype=np.float32).reshape(-1, 3)
        n = len(self.means)
        self.quats = np.ascontiguousarray(self.quats, dtype=np.float32).reshape(n, 4)
        self.scales = np.ascontiguousarray(self.scales, dtype=np.float32).reshape(n, 3)
        self.opacities = np.ascontiguousarray(self.opacities, dtype=np.float32).reshape(n)
        sh = np.asarray(self.sh, dtype=np.float32)
        if sh.ndim == 2:
            sh = sh[:, None, :]
        self.sh = np.ascontiguousarray(sh.reshape(n, -1, 3))
        k = self.sh.shape[1]
        if k not in (1, 4, 9, 16):
            raise ValueError(f"sh has {k} coefficients per channel; expected 1, 4, 9 or 16")

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        return int(round(np.sqrt(self.sh.shape[1]))) - 1

    @property
    def colors(self) -> np.ndarray:
        """View-independent (DC) colour [N, 3]."""
        return np.clip(sh_dc_to_rgb(self.sh[:, 0]), 0.0, None)

    @staticmethod
    def from_colors(means, quats, scales, opacities, colors) -> Gaussians:
        """Degree-0 splat from linear RGB colours in [0, 1]."""
        return Gaussians(means, quats, scales, opacities, rgb_to_sh_dc(colors)[:, None, :])

    def subset(self, index) -> Gaussians:
        return Gaussians(self.means[index], self.quats[index], self.scales[index],
                         self.opacities[index], self.sh[index])

    def transformed(self, T: np.ndarray) -> Gaussians:
        """The splat moved by rigid transform ``T`` (4x4, rotation block orthonormal): means and
        rotations moved, SH bands 1-3 rotated with it (`sh_rotation.rotate_sh`), so view-dependent
        colour is kept exactly; degree-0 splats (the drone, every frame) skip the SH work. For a
        similarity (with scale) use `airvla_synth.splats.transform.transform_gaussians`."""
        T = np.asarray(T, dtype=float)
        q = geo.rotmat_to_quat(T[:3, :3])
        sh = self.sh if self.sh.shape[1] == 1 else rotate_sh(self.sh, T[:3, :3])
        return Gaussians(geo.transform_points(T, self.means), geo.quat_multiply(q, self.quats),
                         self.scales, self.opacities, sh)

    @staticmethod
    def concatenate(parts: list[Gaussians]) -> Gaussians:
        """One splat from several; SH are padded to the highest degree among them."""
        k = max(p.sh.shape[1] for p in parts)
        shs = [np.concatenate([p.sh, np.zeros((len(p), k - p.sh.shape[1], 3), np.float32)], axis=1) for p in parts]
        return Gaussians(np.concatenate([p.means for p in parts]), np.concatenate([p.quats for p in parts]),
                         np.concatenate([p.scales for p in parts]), np.concatenate([p.opacities for p in parts]),
                         np.concatenate(shs))
