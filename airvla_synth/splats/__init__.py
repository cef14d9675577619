"""Gaussian splats as data: `Gaussians` (activated units), PLY files, the procedural room, the drone asset,
splat transforms into the mocap frame."""

from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.ply import load_ply, save_ply
from airvla_synth.splats.transform import read_splat_transform, transform_gaussians

__all__ = ["Gaussians", "load_ply", "read_splat_transform", "save_ply", "transform_gaussians"]
