"""Gripper segmentation, appearance library, compositing; the drone drawn into the external view."""
