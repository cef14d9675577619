"""The trajectories stage: attempts flown until ``episodes`` are accepted -> ``<work>/trajectories/``.

Attempts 0, 1, 2, ... (`airvla_synth.randomize.attempt.fly_attempt`, around the scene's course or the
run's seed flights, `airvla_synth.randomize.seeds`) run over the attempt executor
(`airvla_synth.batch`, in the driver, ``--workers`` processes or Ray tasks, ``--ray ADDRESS``; the same
files for any count). A worker returns the flown attempt as a value and the driver writes every file, so
Ray workers need no folder of the driver's (the seed flights, loaded here, go with the tasks);
the folder holds the files of every attempt up to the last accepted one that is needed
(`airvla_synth.randomize.trajectory_files`: ``episode_<attempt>.npz/json``, ``rejected/``),
``summary.json`` (acceptance, rejection reasons, clearances, tracking error, the chosen attempts),
``trajectories.png`` (flown paths over the scene), ``draws.png`` (histograms of the draws) and ``recovery.png``
(the recovery content of the accepted rollouts: `airvla_synth.randomize.plots.plot_recovery`).
"""

from __future__ import annotations

import collections
import math
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import StageInputs, StageResult, atomic_write_json, run_stage
from airvla_synth.batch.executors import make_executor
from airvla_synth.batch.ordered import run_in_order
from airvla_synth.batch.plan import plan_workers
from airvla_synth.dynamics.simulate import mpc_for
from airvla_synth.errors import InputError
from airvla_synth.randomize.acceptance import reason_key
from airvla_synth.randomize.attempt import Attempt, fly_attempt
from airvla_synth.randomize.plans import check_course, placed_scene
from airvla_synth.randomize.plots import Track, plot_draws, plot_recovery, plot_trajectories
from airvla_synth.randomize.recovery import recovery_summary
from airvla_synth.randomize.seeds import SeedFlight, load_seed_flights, seed_sources
from airvla_synth.randomize.trajectory_files import write_attempt
from airvla_synth.scene.spec import SceneSpec, load_scene

STAGE_NAME = STAGE_DIR = "trajectories"
SUMMARY_NAME = "summary.json"
CODE = ("airvla_synth.randomize.attempt", "airvla_synth.randomize.trajectory_files")
"""The library the stage runs: its import closure is part of the stage's inputs."""
WORKER_PRELOAD = ("airvla_synth.randomize.attempt",)


def trajectory_inputs(config, spec: SceneSpec) -> StageInputs:
    """Everything a flown attempt depends on: seed, rates, the dynamics and randomization sections, the frame
    executor (``Config.execution``: fps, ``sim.setpoint_coast_s``, ``sim.command_limits``),
    the scene spec, the seed flights (their names, and their files by content) and the code."""
    sources = seed_sources(config.seeds, spec)
    return StageInputs(values=(config.seed, config.control_hz, config.vehicle, config.reference, config.mpc,
                               config.simulation, config.disturbances, config.randomize, config.execution,
                               spec.values(), [s.path.name for s in sources]),
                       files=tuple(f for s in sources for f in s.files()), code=CODE)


def trajectories_stage_inputs(config, spec: SceneSpec) -> StageInputs:
    """The stage's inputs: a flown attempt's (`trajectory_inputs`) and the episode count."""
    inputs = trajectory_inputs(config, spec)
    return StageInputs(inputs.values + (config.episodes,), files=inputs.files, code=inputs.code)


def trajectories_stage_digest(config, spec: SceneSpec) -> str:
    """The digest the stage's stamp holds when it is up to date for ``config``."""
    return trajectories_stage_inputs(config, spec).digest(STAGE_NAME)


def max_attempts(config) -> int:
    """The attempt cap: ``episodes x randomize.max_attempts_factor``."""
    return math.ceil(config.episodes * config.randomize.max_attempts_factor)


def collapse_error(config, reasons: collections.Counter, accepted: int, attempts: int) -> InputError:
    """The error of a run whose acceptance rate collapsed, naming the dominant rejection reason."""
    top, count = reasons.most_common(1)[0] if reasons else ("none", 0)
    layers = " <- ".join(str(s) for s in config.sources) or "defaults"
    return InputError(
        f"acceptance rate collapsed: {accepted} of {config.episodes} episodes accepted after {attempts} attempts "
        f"(cap = episodes x max_attempts_factor); dominant rejection reason {top!r} ({count} attempts); all: "
        f"{dict(reasons.most_common())}; config: {layers}", None, "randomize.max_attempts_factor")


def _fly(config, spec: SceneSpec, attempt_index: int, flights: tuple[SeedFlight, ...] | None = None) -> Attempt:
    mpc_for(config.vehicle, config.mpc)  # built once per worker process, before the first flight
    return fly_attempt(config.attempt, spec, attempt_index, flights=flights)


def _stats(values: list[float]) -> dict | None:
    if not values:
        return None
    v = np.asarray(values, dtype=float)
    return {"min": float(v.min()), "mean": float(v.mean()), "median": float(np.median(v)), "max": float(v.max())}


def _summary(config, spec: SceneSpec, results: list[Attempt], chosen: list[int], workers: int) -> dict:
    accepted = [r for r in results if r.accepted]
    rejected = collections.Counter(r.reason for r in results if not r.accepted)
    return {
        "scene": spec.name, "seed": config.seed, "episodes": config.episodes,
        "attempts": len(results), "accepted": len(accepted),
        "acceptance_rate": len(accepted) / max(len(results), 1),
        "rejected": dict(rejected.most_common()),
        "rejected_at": dict(collections.Counter(r.stage for r in results if not r.accepted)),
        "accepted_by_kind": dict(collections.Counter(r.plan.kind for r in accepted)),
        "accepted_by_side": dict(collections.Counter(r.plan.side for r in accepted if r.plan.side)),
        "accepted_by_seed": dict(collections.Counter(r.plan.seed_flight["name"] for r in accepted
                                                     if r.plan.seed_flight)),
        "gate_clearance_m": _stats([r.acceptance.metrics["gate_clearance"] for r in accepted]),
        "tracking_rmse_m": _stats([r.acceptance.metrics["tracking_rmse"] for r in accepted]),
        "recovery": recovery_summary([{**r.acceptance.metrics["recovery"], "kind": r.plan.kind} for r in accepted]),
        "final_goal_distance_m": _stats([r.acceptance.metrics["final_goal_distance"] for r in accepted]),
        "duration_s": _stats([r.acceptance.metrics["duration_s"] for r in accepted]),
        "vehicle_radius_m": config.vehicle.radius,
        "seconds": sum(r.seconds for r in results),
        "workers": workers,
        "episode_attempts": chosen,
    }


def trajectories_stage(config, workers: int = 1, force: bool = False, progress: bool = True,
                       ray_address: str | None = None) -> StageResult:
    """Run the stage into ``<work>/trajectories/`` (skipped when its inputs are unchanged) over ``workers``
    local processes (0 = auto: one per core, `plan_workers`; flights hold no splat); ``ray_address``: fly
    the attempts as Ray tasks (``workers`` at once, 0 = every CPU of the cluster) instead of locally."""
    spec = load_scene(config.scene)
    # seed flights are read and fitted here, so bad ones fail first
    flights = load_seed_flights(config.seeds, spec, config.randomize, config.dynamics)
    if not flights:
        check_course(spec, config.randomize, config.vehicle.radius)
    cap = max_attempts(config)

    def build(out: Path) -> dict:
        env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        local = workers if ray_address else plan_workers(workers, 1, 0).processes
        executor = make_executor(_fly, local, ray_address, env, preload=WORKER_PRELOAD)
        task_args = (lambda k: (config, spec, k, flights)) if ray_address else (lambda k: (config, spec, k))
        try:
            run = run_in_order(executor, task_args, config.episodes, cap,
                               accepted=lambda r: r.accepted, progress=progress, desc="trajectories")
        finally:
            executor.close()
        if run.chosen is None:
            reasons = collections.Counter(reason_key(r.reason) for r in run.outcomes.values() if not r.accepted)
            accepted = sum(r.accepted for r in run.outcomes.values())
            raise collapse_error(config, reasons, accepted, len(run.outcomes))
        results = [run.outcomes[k] for k in range(run.chosen[-1] + 1)]  # the same for any worker count
        for r in results:
            write_attempt(out, r, config.attempt, spec, rejected=config.randomize.write_rejected)
        summary = _summary(config, spec, results, run.chosen, executor.workers)
        atomic_write_json(out / SUMMARY_NAME, summary)
        tracks = [Track(p, r.plan.kind, r.accepted, placed_scene(spec, r.plan.gate_pose).gate if r.plan.gate_pose
                        else None) for r in results if (p := r.positions()) is not None]
        rate = f"{len(run.chosen)}/{len(results)} accepted"
        plot_trajectories(spec, tracks, out / "trajectories.png", title=f"{spec.name}: {rate}, seed {config.seed}")
        plot_draws([r.plan.draws() for r in results], out / "draws.png",
                   title=f"{spec.name}: draws of {len(results)} attempts (seed {config.seed})")
        plot_recovery([{**r.acceptance.metrics["recovery"], "kind": r.plan.kind} for r in results if r.accepted],
                      spec, config.vehicle.radius, out / "recovery.png",
                      title=f"{spec.name}: recovery content of {len(run.chosen)} accepted rollouts")
        return summary

    return run_stage(STAGE_NAME, config.work_path / STAGE_DIR, trajectories_stage_inputs(config, spec), build,
                     force=force)


def one_line(result: StageResult) -> str:
    """The command's one-line summary."""
    summary = result.summary
    rej = ", ".join(f"{k} {v}" for k, v in summary["rejected"].items()) or "none"
    clear = summary.get("gate_clearance_m") or {}
    rmse = summary.get("tracking_rmse_m") or {}
    skipped = "" if result.ran else " (unchanged, skipped)"
    return (f"{summary['accepted']} accepted of {summary['attempts']} attempts{skipped}; rejected: {rej}; "
            f"gate clearance min {clear.get('min', float('nan')):.3f} m; "
            f"tracking RMSE median {rmse.get('median', float('nan')):.3f} m")
