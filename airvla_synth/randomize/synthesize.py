"""The trajectories stage: draw plans, fly them with the MPC, accept or reject, write the accepted ones.

`synthesize_episode(config, spec, attempt_index)` does one attempt with no file writes:
plan (draws from `episode_rng(seed, attempt_index)`) -> goal check -> reference
(`dynamics.reference.plan_reference`) -> geometric pre-check of the reference -> closed-loop
flight (`dynamics.simulate.fly`) -> acceptance of the flown rollout. `write_episode` writes an
accepted result as ``episode_NNNNNN.npz/json`` (DESIGN.md), `write_rejected` a rejected one's
record. `synthesize_trajectories` is the run loop on top: attempts 0, 1, 2, ... (in one or more
processes; the outcome does not depend on how many) until ``config.episodes`` are accepted,
dense episode ids 0..episodes-1 in attempt order, the summary, the pictures and the stage stamp.

Batch workers can split attempts deterministically: attempt k is the same wherever it runs, and
the accepted episodes of a run are the first ``episodes`` accepted attempts in attempt order.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import multiprocessing
import os
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from airvla_synth.artifacts import atomic_write_json, inputs_digest, is_fresh, staged_directory, write_stamp
from airvla_synth.errors import InputError
from airvla_synth.randomize.acceptance import Acceptance, check_goal, check_path, check_rollout
from airvla_synth.randomize.plans import EpisodePlan, check_course, draw_plan, episode_rng
from airvla_synth.scene.spec import SceneSpec, load_scene

STAGE_DIR = "trajectories"
SUMMARY_NAME = "summary.json"
STAGE_VERSION = 1
"""Bump when the stage's output format or logic changes (part of the inputs digest)."""

GRIPPER_OPEN = 1.0
"""Gripper aperture of navigation episodes (1 = open)."""
GRIPPER_COMMAND_OPEN = -1.0
"""Gripper command of navigation episodes in [-1, 1] (+1 = close)."""


@dataclass
class EpisodeResult:
    """One attempt: its plan, reference and rollout (None where it was rejected before them), the verdict."""

    plan: EpisodePlan
    reference: Any
    """`dynamics.reference.Reference` or None."""
    rollout: Any
    """`dynamics.simulate.Rollout` or None."""
    acceptance: Acceptance
    stage: str
    """Where the verdict was reached: 'plan', 'reference' or 'rollout'."""
    seconds: float

    @property
    def accepted(self) -> bool:
        return self.acceptance.accepted

    @property
    def reason(self) -> str:
        return self.acceptance.reason

    def positions(self) -> np.ndarray | None:
        """Flown positions [T, 3] (or the reference's when it was not flown), world m."""
        if self.rollout is not None:
            return np.asarray(self.rollout.x)[:, :3]
        if self.reference is not None:
            return np.asarray(self.reference.x)[:, :3]
        return None


def synthesize_episode(config, spec: SceneSpec, attempt_index: int, preflight: bool = True,
                       mpc=None) -> EpisodeResult:
    """Plan, fly and judge attempt ``attempt_index`` of the run (no file writes).

    ``preflight``: reject a reference whose path already collides or misses the gate without
    flying it (the flown rollout is judged by the same checks either way). ``mpc``: a
    `TrackingMPC` to reuse (default: the simulator's own cache). Raises InputError when the scene's
    course does not run through its gate (`check_course`).
    """
    start = time.perf_counter()
    check_course(spec, config.randomize)
    rng = episode_rng(config.seed, attempt_index)
    plan = draw_plan(spec, config.randomize, config.seed, attempt_index, rng=rng)
    result = evaluate_plan(config, spec, plan, rng, preflight=preflight, mpc=mpc)
    result.seconds = time.perf_counter() - start
    return result


def evaluate_plan(config, spec: SceneSpec, plan: EpisodePlan, rng: np.random.Generator | None = None,
                  preflight: bool = True, mpc=None) -> EpisodeResult:
    """Judge a given plan: goal check -> reference -> (pre-flight path check) -> flight -> acceptance.

    ``rng`` continues the attempt's generator for the simulator's disturbances (when they are on).
    """
    from airvla_synth.dynamics.reference import plan_reference
    from airvla_synth.dynamics.simulate import fly

    start = time.perf_counter()

    def done(verdict: Acceptance, stage: str, reference=None, rollout=None) -> EpisodeResult:
        return EpisodeResult(plan, reference, rollout, verdict, stage, time.perf_counter() - start)

    verdict = check_goal(spec, plan.goal, config.vehicle.radius)
    if not verdict.accepted:
        return done(verdict, "plan")
    reference = plan_reference(plan.waypoints, plan.yaws, config, x0=plan.x0)
    if not reference.feasible:
        return done(Acceptance(False, "infeasible_reference", {"reference_reason": reference.reason}),
                    "reference", reference)
    if preflight:
        verdict = check_path(spec, reference.x[:, :3], config.vehicle, config.randomize)
        if not verdict.accepted:
            return done(verdict, "reference", reference)
    rollout = fly(plan.x0, reference, config, mpc=mpc, rng=rng)
    verdict = check_rollout(spec, rollout.t, rollout.x, rollout.u, plan.goal, config.vehicle, config.randomize,
                            status=rollout.status)
    if rollout.status != "ok":
        verdict.metrics["simulator_reason"] = rollout.reason
    else:
        verdict.metrics["tracking_rmse"] = float(rollout.metrics["position_rmse"])
    verdict.metrics["duration_s"] = float(rollout.t[-1] - rollout.t[0]) if len(rollout.t) else 0.0
    verdict.metrics["reference_retimes"] = int(getattr(reference, "retimes", 0))
    return done(verdict, "rollout", reference, rollout)


# ----------------------------------------------------------------------------- writing
def episode_stem(out_dir: str | Path, episode_index: int) -> Path:
    """``<out_dir>/episode_NNNNNN`` (the npz and json share it)."""
    return Path(out_dir) / f"episode_{episode_index:06d}"


def episode_meta(config, spec: SceneSpec, result: EpisodeResult, episode_index: int | None) -> dict:
    """The json record of an attempt: seed, indices, every draw, task, verdict and metrics."""
    plan = result.plan
    return {
        "scene": spec.name,
        "seed": config.seed,
        "episode_index": episode_index,
        "attempt_index": plan.attempt_index,
        "rng": {"seed_sequence": [config.seed, plan.attempt_index]},
        "kind": plan.kind,
        "task": plan.task,
        "draws": plan.draws(),
        "status": "accepted" if result.accepted else "rejected",
        "reason": result.reason,
        "rejected_at": None if result.accepted else result.stage,
        "acceptance": result.acceptance.metrics,
        "waypoint_times": None if result.reference is None else np.asarray(result.reference.waypoint_times).tolist(),
        "control_hz": config.control_hz,
        "simulation": dataclasses.asdict(config.simulation),
        "seconds": result.seconds,
    }


def write_episode(out_dir: str | Path, episode_index: int, result: EpisodeResult, config, spec: SceneSpec) -> Path:
    """Write an accepted attempt as ``episode_NNNNNN.npz/json`` in ``out_dir`` (npz + json, atomically each).

    Besides the simulator's arrays (t, x, u, reference, ...) the npz holds ``gripper_aperture`` [T]
    (1.0 = open) and ``gripper_command`` [T] (-1 = open; +1 would close): navigation keeps it open.
    """
    from airvla_synth.dynamics.simulate import write_trajectory

    if not result.accepted:
        raise ValueError(f"attempt {result.plan.attempt_index} was rejected ({result.reason}); not an episode")
    n = len(result.rollout.t)
    meta = episode_meta(config, spec, result, episode_index)
    meta["arrays"] = {"gripper_aperture": np.full(n, GRIPPER_OPEN), "gripper_command": np.full(n, GRIPPER_COMMAND_OPEN)}
    stem = episode_stem(out_dir, episode_index)
    write_trajectory(stem, result.rollout, meta)
    return stem


def write_rejected(out_dir: str | Path, result: EpisodeResult, config, spec: SceneSpec) -> Path:
    """``<out_dir>/rejected/attempt_NNNNNN.json``: the draws and the reason of a rejected attempt."""
    path = Path(out_dir) / "rejected" / f"attempt_{result.plan.attempt_index:06d}.json"
    return atomic_write_json(path, episode_meta(config, spec, result, None))


# ----------------------------------------------------------------------------- the run
def stage_digest(config, spec: SceneSpec) -> str:
    """Digest of everything the stage's output depends on (config sections used + the scene spec)."""
    scene = dataclasses.asdict(spec)
    scene.pop("directory", None)
    return inputs_digest("trajectories", STAGE_VERSION, config.seed, config.episodes, config.control_hz,
                         config.vehicle, config.reference, config.mpc, config.simulation, config.randomize, scene)


def _attempt_worker(args: tuple) -> EpisodeResult:
    config, spec, index = args
    return synthesize_episode(config, spec, index)


def _init_worker(config) -> None:
    """Worker start-up: the MPC built before the first attempt arrives."""
    from airvla_synth.dynamics.simulate import mpc_for

    mpc_for(config)


def iterate_attempts(config, spec: SceneSpec, max_attempts: int, workers: int = 1):
    """Yield `EpisodeResult` for attempts 0, 1, ... < ``max_attempts`` in attempt order.

    With ``workers`` > 1, attempts run ahead in a process pool (2 per worker in flight); the caller
    may stop iterating at any point and the pool is shut down. The results do not depend on ``workers``.
    """
    if workers <= 1:
        for k in range(max_attempts):
            yield synthesize_episode(config, spec, k)
        return
    # one BLAS / OpenMP thread per worker (inherited by the spawned processes before they import numpy)
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(config,)) as pool:
        pending: collections.deque[Future] = collections.deque()
        nxt = 0
        try:
            while nxt < max_attempts or pending:
                while nxt < max_attempts and len(pending) < 2 * workers:
                    pending.append(pool.submit(_attempt_worker, (config, spec, nxt)))
                    nxt += 1
                yield pending.popleft().result()
        finally:
            for f in pending:
                f.cancel()


def _stats(values: list[float]) -> dict | None:
    if not values:
        return None
    v = np.asarray(values, dtype=float)
    return {"min": float(v.min()), "mean": float(v.mean()), "median": float(np.median(v)), "max": float(v.max())}


def _summary(config, spec: SceneSpec, results: list[EpisodeResult], accepted: list[EpisodeResult], seconds: float,
             workers: int) -> dict:
    rejected = collections.Counter(r.reason for r in results if not r.accepted)
    return {
        "scene": spec.name,
        "seed": config.seed,
        "episodes": config.episodes,
        "attempts": len(results),
        "accepted": len(accepted),
        "acceptance_rate": len(accepted) / max(len(results), 1),
        "rejected": dict(rejected.most_common()),
        "rejected_at": dict(collections.Counter(r.stage for r in results if not r.accepted)),
        "accepted_by_kind": dict(collections.Counter(r.plan.kind for r in accepted)),
        "accepted_by_side": dict(collections.Counter(r.plan.side for r in accepted if r.plan.side)),
        "gate_clearance_m": _stats([r.acceptance.metrics["gate_clearance"] for r in accepted]),
        "tracking_rmse_m": _stats([r.acceptance.metrics["tracking_rmse"] for r in accepted]),
        "final_goal_distance_m": _stats([r.acceptance.metrics["final_goal_distance"] for r in accepted]),
        "duration_s": _stats([r.acceptance.metrics["duration_s"] for r in accepted]),
        "vehicle_radius_m": config.vehicle.radius,
        "seconds": seconds,
        "workers": workers,
        "accepted_per_minute": 60.0 * len(accepted) / max(seconds, 1e-9),
        "episode_attempts": [r.plan.attempt_index for r in accepted],
    }


def collapse_error(config, results: list[EpisodeResult], accepted: int) -> InputError:
    """The error of a run whose acceptance rate collapsed, naming the dominant rejection reason."""
    reasons = collections.Counter(r.reason for r in results if not r.accepted)
    top, count = reasons.most_common(1)[0] if reasons else ("none", 0)
    layers = " <- ".join(str(s) for s in config.sources) or "defaults"
    return InputError(
        f"acceptance rate collapsed: {accepted} of {config.episodes} episodes accepted after {len(results)} attempts "
        f"(cap = episodes x max_attempts_factor); dominant rejection reason {top!r} ({count} attempts); all: "
        f"{dict(reasons.most_common())}; config: {layers}", None, "randomize.max_attempts_factor")


def synthesize_trajectories(config, workers: int = 1, force: bool = False, progress: bool = True) -> dict:
    """Run the stage into ``<work>/trajectories/``; returns the summary (``skipped`` True when fresh).

    The folder is built beside its final place and renamed into it when complete, so an interrupted
    run leaves no half-written episode; a rerun with unchanged inputs is skipped.
    """
    from tqdm import tqdm

    from airvla_synth.randomize.plots import Track, plot_draws, plot_trajectories

    spec = load_scene(config.scene)
    check_course(spec, config.randomize)
    out = config.work_path / STAGE_DIR
    digest = stage_digest(config, spec)
    if not force and is_fresh(out, digest) and (out / SUMMARY_NAME).is_file():
        import json

        summary = json.loads((out / SUMMARY_NAME).read_text())
        summary["skipped"] = True
        return summary
    cap = math.ceil(config.episodes * config.randomize.max_attempts_factor)
    start = time.perf_counter()
    results: list[EpisodeResult] = []
    accepted: list[EpisodeResult] = []
    tracks: list[Track] = []
    with staged_directory(out) as tmp:
        bar = tqdm(total=config.episodes, desc="trajectories", unit="ep", disable=not progress, leave=False)
        attempts = iterate_attempts(config, spec, cap, workers)
        try:
            for result in attempts:
                results.append(result)
                if result.accepted:
                    write_episode(tmp, len(accepted), result, config, spec)
                    accepted.append(result)
                elif config.randomize.write_rejected:
                    write_rejected(tmp, result, config, spec)
                p = result.positions()
                if p is not None:
                    tracks.append(Track(p, result.plan.kind, result.accepted))
                bar.set_postfix(attempts=len(results), rejected=len(results) - len(accepted), refresh=False)
                bar.update(int(result.accepted))
                if len(accepted) >= config.episodes:
                    break
        finally:
            attempts.close()
            bar.close()
        if len(accepted) < config.episodes:
            raise collapse_error(config, results, len(accepted))
        seconds = time.perf_counter() - start
        summary = _summary(config, spec, results, accepted, seconds, workers)
        atomic_write_json(tmp / SUMMARY_NAME, summary)
        rate = f"{len(accepted)}/{len(results)} accepted"
        plot_trajectories(spec, tracks, tmp / "trajectories.png", title=f"{spec.name}: {rate}, seed {config.seed}")
        plot_draws([r.plan.draws() for r in results], tmp / "draws.png",
                   title=f"{spec.name}: draws of {len(results)} attempts (seed {config.seed})")
        write_stamp(tmp, digest, stage="trajectories", accepted=len(accepted), attempts=len(results))
    summary["skipped"] = False
    return summary


def one_line(summary: dict) -> str:
    """The command's one-line summary."""
    rej = ", ".join(f"{k} {v}" for k, v in summary["rejected"].items()) or "none"
    clear = summary.get("gate_clearance_m") or {}
    rmse = summary.get("tracking_rmse_m") or {}
    skipped = " (unchanged, skipped)" if summary.get("skipped") else ""
    return (f"{summary['accepted']} accepted of {summary['attempts']} attempts{skipped}; rejected: {rej}; "
            f"gate clearance min {clear.get('min', float('nan')):.3f} m; "
            f"tracking RMSE median {rmse.get('median', float('nan')):.3f} m")
