"""Trajectory synthesis: throughput, rejection rate by reason, and the recovery content of the rollouts.

    .venv/bin/python bench/trajectories.py [--quick] [--scene gate_left] [--attempts 200] [--workers 2]
                                           [key=value ...]

Two rows fly the same attempts 0..N-1 (plan -> reference -> MPC closed loop -> acceptance,
`airvla_synth.randomize.attempt.fly_attempt`) over the attempt executor the trajectories stage uses
(`airvla_synth.batch`), in the same run:

- ``before``: ``randomize.rollout=replan disturbances.enabled=false`` (the wave-1 mode: the reference
  re-planned from the perturbed start, an undisturbed nominal plant; the crossing point and the
  recovery waypoints are drawn as now);
- ``after``: the defaults (the MPC tracks the nominal from the perturbed start, plant and disturbance
  draws on).

For each: accepted rollouts per minute, the rejection rate by reason, and over the accepted
rollouts the recovery content (`airvla_synth.randomize.recovery`): the spread of the gate-plane
crossing offsets, the share of recovery rollouts that come within 0.15 m of the frame (clearance =
distance to the nearest bar minus the vehicle radius), the smallest clearance, and the share of
rollouts that leave the nominal path by more than 0.10 m and are back within 0.05 m before the gate.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import collections  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from airvla_synth.batch.executors import make_executor  # noqa: E402
from airvla_synth.batch.ordered import run_in_order  # noqa: E402
from airvla_synth.config import load_config  # noqa: E402
from airvla_synth.randomize.acceptance import reason_key  # noqa: E402
from airvla_synth.randomize.attempt import fly_attempt  # noqa: E402
from airvla_synth.scene.spec import load_scene  # noqa: E402

MODES = {"before": ["randomize.rollout=replan", "disturbances.enabled=false"], "after": []}


def fly_all(config, spec, attempts: int, workers: int):
    """(attempts in index order, wall seconds) flown over the executor."""
    executor = make_executor(fly_attempt, workers, None, {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"},
                             preload=("airvla_synth.randomize.attempt",))
    start = time.perf_counter()
    try:
        run = run_in_order(executor, lambda k: (config.attempt, spec, k), attempts, attempts, accepted=lambda r: True,
                           progress=False)
    finally:
        executor.close()
    return [run.outcomes[k] for k in range(attempts)], time.perf_counter() - start


def content(results) -> dict:
    accepted = [r for r in results if r.accepted]
    rec = [r.acceptance.metrics["recovery"] for r in accepted]
    recovery = [r.acceptance.metrics["recovery"] for r in accepted if r.plan.kind == "recovery"]
    lat = [m["crossing_lateral"] for m in rec if m["crossing_lateral"] is not None]
    ver = [m["crossing_vertical"] for m in rec if m["crossing_vertical"] is not None]
    return {
        "accepted": len(accepted),
        "std_lateral": float(np.std(lat)) if lat else float("nan"),
        "std_vertical": float(np.std(ver)) if ver else float("nan"),
        "recovery_near_frame": float(np.mean([m["min_frame_clearance"] < 0.15 for m in recovery])) if recovery
        else float("nan"),
        "recovery_n": len(recovery),
        "min_clearance": min((m["min_frame_clearance"] for m in rec), default=float("nan")),
        "deviate_and_back": float(np.mean([m["max_deviation"] > 0.10 and m["reconverged_before_gate"] for m in rec]))
        if rec else float("nan"),
        "max_deviation_median": float(np.median([m["max_deviation"] for m in rec])) if rec else float("nan"),
        "tracking_rmse_median": float(np.median([m["tracking_rmse"] for m in rec])) if rec else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="ci_tiny, 12 attempts")
    parser.add_argument("--scene", default=None, help="scene (default gate_left; ci_tiny with --quick)")
    parser.add_argument("--attempts", type=int, default=None, help="attempts per row (default 200; 12 with --quick)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides for both rows")
    args = parser.parse_args()

    scene = args.scene or ("ci_tiny" if args.quick else "gate_left")
    attempts = args.attempts or (12 if args.quick else 200)
    spec = load_scene(scene)
    rows = {}
    for name, extra in MODES.items():
        config = load_config(scene, [*args.overrides, *extra])
        results, seconds = fly_all(config, spec, attempts, args.workers)
        reasons = collections.Counter(reason_key(r.reason) for r in results if not r.accepted)
        rows[name] = {"seconds": seconds, "per_min": 60.0 * sum(r.accepted for r in results) / seconds,
                      "reasons": reasons, **content(results)}

    print(f"trajectory synthesis: scene {scene}, {attempts} attempts per row, {args.workers} processes, "
          f"cpu count {os.cpu_count()}, overrides {args.overrides or 'none'}")
    base = rows["before"]["per_min"]
    print(f"{'row':>7} {'wall s':>7} {'accepted':>8} {'acc/min':>8} {'ratio':>6} {'std lat':>8} {'std ver':>8} "
          f"{'rec<0.15':>9} {'min clr':>8} {'dev&back':>8} {'dev med':>8} {'rmse med':>9}")
    for name, r in rows.items():
        print(f"{name:>7} {r['seconds']:>7.1f} {r['accepted']:>8d} {r['per_min']:>8.1f} {r['per_min'] / base:>6.2f} "
              f"{r['std_lateral']:>8.3f} {r['std_vertical']:>8.3f} {r['recovery_near_frame']:>8.0%} "
              f"{r['min_clearance']:>8.4f} {r['deviate_and_back']:>8.0%} {r['max_deviation_median']:>8.3f} "
              f"{r['tracking_rmse_median']:>9.4f}")
    print("std lat / ver: crossing offsets in the gate plane (m); rec<0.15: recovery rollouts within 0.15 m of the "
          "frame; min clr: smallest frame clearance of an accepted rollout (m); dev&back: left the nominal path by "
          "> 0.10 m and back within 0.05 m before the gate")
    print(f"\n{'rejected (share of attempts)':>30} " + " ".join(f"{n:>8}" for n in rows))
    for reason in sorted(set().union(*(r["reasons"] for r in rows.values()))):
        print(f"{reason:>30} " + " ".join(f"{r['reasons'][reason] / attempts:>8.1%}" for r in rows.values()))
    print(f"{'total':>30} " + " ".join(f"{sum(r['reasons'].values()) / attempts:>8.1%}" for r in rows.values()))


if __name__ == "__main__":
    main()
