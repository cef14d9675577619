"""Throughput of trajectory synthesis: accepted trajectories per minute with 1 and 2 processes, and the
acceptance rate per rejection reason.

    .venv/bin/python bench/trajectories.py [--quick] [--scene gate_left] [--attempts N] [key=value ...]

(``key=value``: config overrides, e.g. ``disturbances.wind_mean_n=[1.0,1.0,0.2]`` to see rejections, once the
trajectories stage draws `Disturbances` per attempt.)

Each row flies the same attempts 0..N-1 (plan -> reference -> MPC closed loop -> acceptance,
`airvla_synth.randomize.attempt.fly_attempt`) over the attempt executor the trajectories stage uses
(`airvla_synth.batch`); the 2-process row includes the worker start-up.
Ratios are against the 1-process row measured in the same run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import collections  # noqa: E402
import time  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="ci_tiny, 6 attempts")
    parser.add_argument("--scene", default=None, help="scene (default gate_left; ci_tiny with --quick)")
    parser.add_argument("--attempts", type=int, default=None, help="attempts per row (default 24; 6 with --quick)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")
    args = parser.parse_args()

    from airvla_synth.batch.executors import make_executor
    from airvla_synth.batch.ordered import run_in_order
    from airvla_synth.config import load_config
    from airvla_synth.randomize.attempt import fly_attempt
    from airvla_synth.scene.spec import load_scene

    scene = args.scene or ("ci_tiny" if args.quick else "gate_left")
    attempts = args.attempts or (6 if args.quick else 24)
    config = load_config(scene, args.overrides)
    spec = load_scene(config.scene)
    rows = []
    reasons: collections.Counter = collections.Counter()
    reference_attempts = None
    for workers in args.workers:
        start = time.perf_counter()
        stamps: list[float] = []
        executor = make_executor(fly_attempt, workers, None, {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"},
                                 preload=("airvla_synth.randomize.attempt",))
        try:
            run = run_in_order(executor, lambda k: (config, spec, k), attempts, attempts, accepted=lambda r: True,
                               on_result=lambda k, r, s=stamps: s.append(time.perf_counter()),
                               progress=False)
        finally:
            executor.close()
        results = [run.outcomes[k] for k in range(attempts)]
        first = stamps[0]
        seconds = time.perf_counter() - start
        steady = (time.perf_counter() - first) / max(attempts - 1, 1) * attempts
        accepted = sum(r.accepted for r in results)
        order = [(r.plan.attempt_index, r.accepted, r.reason) for r in results]
        if reference_attempts is None:
            reference_attempts = order
            reasons.update(r.reason or "accepted" for r in results)
            per_attempt = [r.seconds for r in results]
        assert order == reference_attempts, "results depend on the worker count"
        rows.append((workers, seconds, steady, accepted, 60.0 * accepted / seconds))
    base = rows[0][4]
    print(f"trajectory synthesis: scene {scene}, {attempts} attempts per row, control_hz {config.control_hz}, "
          f"MPC horizon {config.mpc.horizon}, cpu count {os.cpu_count()}, overrides {args.overrides or 'none'}")
    print(f"{'processes':>9} {'wall s':>8} {'steady s':>8} {'accepted':>8} {'accepted/min':>12} {'ratio':>6}")
    for workers, seconds, steady, accepted, per_min in rows:
        print(f"{workers:>9d} {seconds:>8.1f} {steady:>8.1f} {accepted:>8d} {per_min:>12.1f} {per_min / base:>6.2f}")
    print("wall s: all attempts incl. worker start-up; steady s: the same count at the rate after the first result")
    print(f"one attempt (1 process): median {sorted(per_attempt)[len(per_attempt) // 2]:.2f} s, "
          f"max {max(per_attempt):.2f} s")
    print(f"{'outcome':>28} {'count':>6} {'rate':>6}")
    for reason, count in reasons.most_common():
        print(f"{reason:>28} {count:>6d} {count / attempts:>6.1%}")


if __name__ == "__main__":
    main()
