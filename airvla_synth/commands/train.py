"""``airvla-synth train``: make the scene's splat (`airvla_synth.stages.splat`).

For every splat kind: a capture is trained (`airvla_synth.reconstruct.train`), a PLY is imported,
a procedural room is built. Writes ``<work>/splat/splat.ply`` (+ ``train_report.json`` and
``holdout.png`` when trained) and prints the held-out PSNR when trained.
"""

from __future__ import annotations

import json

from airvla_synth.reconstruct.train import REPORT_NAME
from airvla_synth.splats.ply import load_ply
from airvla_synth.stages.splat import SPLAT_NAME, splat_stage


def main(config, args) -> str:
    result = splat_stage(config)
    path = result.path / SPLAT_NAME
    skipped = "" if result.ran else " (unchanged, skipped)"
    if result.summary.get("source") != "capture":
        return f"{len(load_ply(path))} Gaussians -> {path}{skipped}"
    report = json.loads((result.path / REPORT_NAME).read_text())
    held = report["holdout_psnr"]
    held_text = "n/a" if held is None else f"{held:.2f} dB"
    return (f"trained {report['gaussians']} Gaussians ({report['iterations']} it, "
            f"{report['iterations_per_s']:.1f} it/s, {report['backend']}/{report['device']}), "
            f"held-out PSNR {held_text} on {report['holdout_views']} views, train PSNR {report['train_psnr']:.2f} dB"
            f" -> {path}{skipped}")
