"""Reconstruction of a real room: capture folders, COLMAP pose recovery and metric alignment, splat training."""
