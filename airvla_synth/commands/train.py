"""``airvla-synth train``: make the scene's splat (`airvla_synth.stages.splat.scene_splat_path`).

For every splat kind: a capture is trained (`airvla_synth.reconstruct.train.train_splat_from_capture`),
a PLY is imported, a procedural room is built. Writes ``<work>/splat/splat.ply`` (+
``train_report.json`` and ``holdout.png`` when trained) and prints the held-out PSNR when trained.
"""

from __future__ import annotations


def main(config, args) -> str:
    from airvla_synth.reconstruct.train import REPORT_NAME, read_train_report
    from airvla_synth.stages.splat import scene_splat_path

    report_path = config.work_path / "splat" / REPORT_NAME
    before = report_path.stat().st_mtime_ns if report_path.is_file() else None
    path = scene_splat_path(config)
    report = read_train_report(path) if path.resolve() == (config.work_path / "splat" / path.name).resolve() else None
    if report is None:
        from airvla_synth.splats.ply import load_ply

        return f"{len(load_ply(path))} Gaussians -> {path}"
    skipped = before is not None and report_path.stat().st_mtime_ns == before
    held = report["holdout_psnr"]
    held_text = "n/a" if held is None else f"{held:.2f} dB"
    return (f"trained {report['gaussians']} Gaussians ({report['iterations']} it, "
            f"{report['iterations_per_s']:.1f} it/s, {report['backend']}/{report['device']}), "
            f"held-out PSNR {held_text} on {report['holdout_views']} views, train PSNR {report['train_psnr']:.2f} dB"
            f" -> {path}" + (" (unchanged, skipped)" if skipped else ""))
