"""Gaussian splats as data: `Gaussians` (activated units), PLY files, the procedural room, the drone asset."""

from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.ply import load_ply, save_ply

__all__ = ["Gaussians", "load_ply", "save_ply"]
