"""``airvla-synth capture``: the capture folder ``<work>/capture`` (images/ + mocap.csv).

A given capture (``capture=<folder>``, or the scene's capture folder) is validated and copied;
otherwise a walk-through of the scene's splat is rendered with the forward camera
(`airvla_synth.stages.capture`).
"""

from __future__ import annotations

from airvla_synth.reconstruct.capture import load_capture
from airvla_synth.stages.capture import capture_stage


def main(config, args) -> str:
    result = capture_stage(config)
    capture = load_capture(result.path)
    kind = "mocap" if capture.has_mocap else "NO mocap (COLMAP frame only)"
    return f"{len(capture)} images, {kind} -> {result.path}" + ("" if result.ran else " (unchanged, skipped)")
