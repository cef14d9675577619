"""``airvla-synth capture``: the capture folder ``<work>/capture`` (images/ + mocap.csv).

A given capture (``capture=<folder>``, or the scene's capture folder) is validated and copied;
otherwise a walk-through of the scene's splat is rendered with the forward camera
(`airvla_synth.reconstruct.capture.make_capture`).
"""

from __future__ import annotations


def main(config, args) -> str:
    from airvla_synth.reconstruct.capture import load_capture, make_capture

    folder, ran = make_capture(config)
    capture = load_capture(folder)
    kind = "mocap" if capture.has_mocap else "NO mocap (COLMAP frame only)"
    return f"{len(capture)} images, {kind} -> {folder}" + ("" if ran else " (unchanged, skipped)")
