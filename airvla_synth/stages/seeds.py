"""The seeds stage: the run's seed flights read, cleaned, cut and fitted -> ``<work>/seeds/``.

`airvla_synth.randomize.seeds.load_seed_flights` does the work (the trajectories stage does the same on its
own, so this stage is for looking at the seed flights, not a step the others need). The folder holds
``seeds.png`` (every seed flight and its fitted reference over the scene's top and side views),
``seeds.json`` (one report per seed flight: samples, rate, duration, what the cleaning fixed, the kept
segment, the gate crossing, the fit's waypoints, deviation and re-timing) and ``stage.json``.
"""

from __future__ import annotations

from pathlib import Path

from airvla_synth.artifacts import StageInputs, StageResult, atomic_write_json, run_stage
from airvla_synth.errors import InputError
from airvla_synth.randomize.plots import plot_seed_flights
from airvla_synth.randomize.seeds import load_seed_flights, seed_report_line, seed_sources, seed_summary
from airvla_synth.scene.spec import SceneSpec, load_scene

STAGE_NAME = STAGE_DIR = "seeds"
CODE = ("airvla_synth.randomize.seeds", "airvla_synth.randomize.plots")


def seeds_stage_inputs(config, spec: SceneSpec) -> StageInputs:
    """What the seed flights' fits depend on: rates, vehicle, reference and randomization sections, the scene,
    the seed flights' names and files (by content) and the code."""
    sources = seed_sources(config.seeds, spec)
    return StageInputs(values=(config.control_hz, config.vehicle, config.reference, config.randomize, spec.values(),
                               [s.path.name for s in sources]),
                       files=tuple(f for s in sources for f in s.files()), code=CODE)


def seeds_stage(config, force: bool = False) -> StageResult:
    """Run the stage into ``<work>/seeds/`` (skipped when its inputs are unchanged); InputError when the run has
    no seed flights or one of them is bad (naming its file)."""
    spec = load_scene(config.scene)
    if not seed_sources(config.seeds, spec):
        raise InputError("no seed flights: set seeds=<mocap CSV | folder of CSVs | LeRobot dataset>[,...] or the "
                         "scene's seeds:", spec.file, "seeds")

    def build(out: Path) -> dict:
        flights = load_seed_flights(config.seeds, spec, config.randomize, config.dynamics)
        plot_seed_flights(spec, list(flights), out / "seeds.png",
                          title=f"{spec.name}: {len(flights)} seed flight(s) and the references fitted to them")
        reports = seed_summary(flights)
        atomic_write_json(out / "seeds.json", {"scene": spec.name, "seeds": reports})
        return {"seeds": reports}

    return run_stage(STAGE_NAME, config.work_path / STAGE_DIR, seeds_stage_inputs(config, spec), build, force=force)


def seed_lines(result: StageResult) -> list[str]:
    """One line per seed flight (`randomize.seeds.seed_report_line`)."""
    return [seed_report_line(r) for r in result.summary.get("seeds", [])]


def one_line(result: StageResult) -> str:
    """The command's one-line summary."""
    reports = result.summary.get("seeds", [])
    worst = max((r["max_deviation_m"] for r in reports), default=float("nan"))
    skipped = "" if result.ran else " (unchanged, skipped)"
    return (f"{len(reports)} seed flight(s){skipped}; references within {worst:.3f} m of their seed paths, "
            f"{sum(r['retimes'] for r in reports)} re-timings")
