"""The scene-check stage: ``<work>/scene_check/`` (report.json, one PNG per object, points.png) from the
scene spec and the run's splat (`airvla_synth.authoring.check`).

The stage is digested on the spec, the ``scene_check`` config section, the splat's bytes and the code,
so an unchanged scene costs nothing. Its folder is written whether the scene agrees or not (the
pictures are what tells the author how to fix it); `require_agreement` then raises the `InputError`
(exit status 2) naming ``scene.yaml`` and the field to fix. ``run`` calls both first, unless
``scene_check.enabled`` is false.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from airvla_synth.artifacts import StageInputs, StageResult, atomic_write_json, run_stage
from airvla_synth.authoring.check import ADJUSTABLE, SceneCheck, adjusted_spec, check_scene
from airvla_synth.authoring.config import CHECKED_OBJECTS
from airvla_synth.authoring.overlays import write_object_overlay, write_point_views
from airvla_synth.errors import InputError
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.splats.ply import load_ply
from airvla_synth.stages.splat import scene_splat_path

SCENE_CHECK_DIR = "scene_check"
REPORT_NAME = "report.json"
POINTS_PNG = "points.png"


def check_report(check: SceneCheck) -> dict:
    """The check as JSON values: per object the residuals, parts and fits; the floor; the failures."""
    floor = check.floor
    return {
        "passed": check.passed,
        "failures": [{"field": f, "message": m} for f, m in check.failures],
        "floor": {"passed": floor.passed, "field": floor.field, "message": floor.message,
                  "fit": None if floor.fit is None else {
                      "normal": floor.fit.normal, "tilt_deg": floor.fit.tilt_deg, "height_m": floor.fit.height_m,
                      "inliers": floor.fit.inliers, "points": floor.fit.points, "rms_m": floor.fit.rms_m}},
        "objects": {o.name: {"label": o.label, "passed": o.passed, "field": o.field, "message": o.message,
                             "views": o.views, "pixels": o.pixels, "median_abs_error_m": o.median_abs_m,
                             "signed_median_error_m": o.signed_median_m, "within_tolerance": o.within,
                             "parts": [vars(p) for p in o.parts], "fits": [vars(f) for f in o.fits]}
                    for o in check.objects},
    }


def fitted_specs(spec: SceneSpec, check: SceneCheck) -> dict[str, SceneSpec]:
    """Object name -> ``spec`` with the field the check named set to its fitted value (failed objects)."""
    out = {}
    for o in check.objects:
        if o.passed or o.field is None or o.name not in check.best_comparisons:
            continue
        fit = next(f for f in o.fits if f.field == o.field)
        adjustable = next(a for a in ADJUSTABLE[o.name] if a.field == o.field)
        out[o.name] = adjusted_spec(spec, adjustable, np.asarray(fit.delta))
    return out


def scene_check_stage(config, progress: bool = True, splat: Path | None = None) -> StageResult:
    """``<work>/scene_check`` for ``config``'s scene and splat (``splat``: that PLY instead of the splat
    stage's). The summary holds ``passed`` and the ``failures`` (field, message)."""
    spec = load_scene(config.scene)
    splat = Path(splat) if splat is not None else scene_splat_path(config, progress)
    cfg = config.scene_check

    def build(out: Path) -> dict:
        gaussians = load_ply(splat)
        check = check_scene(spec, gaussians, cfg, config.render.backend, config.render.background, config.seed,
                            progress)
        pngs = {name: str(write_object_overlay(check, name, cfg.depth_tolerance_m, out / f"{name}.png"))
                for name in CHECKED_OBJECTS if check.views.get(name)}
        pngs["points"] = str(write_point_views(spec, gaussians, check, fitted_specs(spec, check), out / POINTS_PNG,
                                               config.seed))
        report = check_report(check)
        atomic_write_json(out / REPORT_NAME, report)
        return {"passed": report["passed"], "failures": report["failures"],
                "objects": {k: {"within_tolerance": v["within_tolerance"],
                                "median_abs_error_m": v["median_abs_error_m"]} for k, v in report["objects"].items()},
                "pngs": sorted(Path(p).name for p in pngs.values())}

    inputs = StageInputs(values=(spec.values(), cfg, config.seed, config.render.background), files=(splat,),
                         code=("airvla_synth.authoring.check", "airvla_synth.authoring.overlays"))
    return run_stage("scene_check", config.work_path / SCENE_CHECK_DIR, inputs, build)


def summary_line(result: StageResult) -> str:
    objects = ", ".join(f"{name} {100 * v['within_tolerance']:.0f}% / {1000 * v['median_abs_error_m']:.0f} mm"
                        for name, v in result.summary["objects"].items())
    verdict = "agrees with the splat" if result.summary["passed"] else "DISAGREES with the splat"
    skipped = "" if result.ran else " (unchanged, skipped)"
    return (f"scene {verdict} (pixels within tolerance / median |depth error|: {objects}) -> {result.path}"
            f"{skipped}")


def require_agreement(config, result: StageResult) -> None:
    """Raise `InputError` naming ``scene.yaml`` and the first field to fix when the check failed."""
    if result.summary.get("passed", False):
        return
    spec = load_scene(config.scene)
    failures = result.summary["failures"]
    text = "; ".join(f"[{f['field']}] {f['message']}" for f in failures)
    raise InputError(f"the scene spec disagrees with the splat: {text}. Pictures: {result.path}/*.png "
                     "(scene_check.enabled=false skips this check in run)", spec.file, failures[0]["field"])
