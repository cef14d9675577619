"""``airvla-synth colmap``: COLMAP pose recovery of the capture and metric Sim3 alignment to mocap
(`airvla_synth.stages.colmap`); writes ``<work>/colmap/``."""

from __future__ import annotations

from airvla_synth.stages.colmap import colmap_stage


def main(config, args) -> str:
    result = colmap_stage(config)
    doc = result.summary
    line = (f"{doc['registered']}/{doc['images']} images registered, {doc['points3D']} points, "
            f"reprojection {doc['mean_reprojection_error_px']:.2f} px")
    if doc["sim3"]:
        s = doc["sim3"]
        line += (f", Sim3 to mocap: scale {s['scale']:.4g}, residual RMSE {1000 * s['residual_inlier_rmse_m']:.1f} mm, "
                 f"{s['inliers']} inliers")
    else:
        line += ", NOT metric (no mocap: COLMAP frame and scale)"
    return line + f" -> {result.path}" + ("" if result.ran else " (unchanged, skipped)")
