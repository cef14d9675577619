"""Tracking-MPC cost: Gauss-Newton SQP-RTI + HPIPM against IPOPT solving the same OCP, N = 20 and 40.

    .venv/bin/python bench/mpc.py [--quick] [--horizons 20 40]

For each horizon, both controllers fly the same closed loop (the gate_left nominal reference from a
perturbed start, 0.3 m / 0.3 m/s / 10 deg off, the MPC at control_hz over the RK4 plant) for 10 s
(2 s with --quick). "iters": mean HPIPM interior-point iterations per step (RTI) or IPOPT
iterations per step. Per-step solve times (median / p95 / max, wall clock; "CPU med": the median
process CPU time per step, which a loaded machine inflates less) and the process CPU time of
the whole trajectory (MPC + simulation) are printed with the ratio IPOPT / RTI measured in this run,
and the closed-loop position RMSE of both against the resynchronised reference (to show the cheap
solver is not less accurate). One thread: OPENBLAS_NUM_THREADS / OMP_NUM_THREADS are set to 1 before
anything imports numpy or casadi.
Targets: >= 6x faster than IPOPT and <= 1.0 ms median per step at N = 20 on one core.

    .venv/bin/python bench/mpc.py --disturbances 20

instead prints closed-loop tracking with the per-rollout disturbance draw (configs/default.yaml
``disturbances:``) off and on, over 20 draws: on the gate_left nominal course (start -> gate centre ->
after-gate -> 1.25 m above the object, unperturbed start, `draw_plan` with the perturbations zeroed) and
on the trajectories stage's own randomized plans (attempts 0..19 of seed 0, re-planned from the
perturbed x0). Each attempt draws its plan, then its `Disturbances`, then the rollout's gusts and
noise from `episode_rng(seed, attempt)`. Columns: position RMSE and max deviation from the tracked
(resynchronised) reference, the final position error, rollouts that ended "diverged" /
"solver_failure", and (randomized plans) how many the acceptance checks accept.
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402


def closed_loop(mpc, reference, x0, steps: int, config) -> dict:
    """Fly ``steps`` control steps with ``mpc``; per-step solve times (s), CPU time (s), position RMSE (m)."""
    from airvla_synth.dynamics.quadrotor import Quadrotor

    quad = Quadrotor(config.vehicle)
    dt = 1.0 / config.control_hz
    mpc.reset()
    x = np.asarray(x0, float).copy()
    solve, solve_cpu, err, iters = [], [], [], []
    cpu0 = time.process_time()
    for k in range(steps):
        t = k / config.control_hz
        tic, tic_cpu = time.perf_counter(), time.process_time()
        u, tau = mpc.track(x, reference, t)
        solve.append(time.perf_counter() - tic)
        solve_cpu.append(time.process_time() - tic_cpu)
        iters.append(getattr(mpc, "last_iterations", None) or mpc.last_qp_iterations)
        if mpc.last_status != "ok":
            raise RuntimeError(f"{type(mpc).__name__} failed at step {k}: {mpc.last_status}")
        err.append(np.linalg.norm(x[:3] - reference.x[int(round(tau / reference.dt)), :3]))
        x = quad.step(x, u, dt, config.simulation.substeps)
    cpu = time.process_time() - cpu0
    s = np.array(solve[1:]) * 1e3  # the first (cold, several SQP iterations) solve is reported apart
    return {"median": np.median(s),
            "cpu_median": np.median(solve_cpu[1:]) * 1e3,
            "p95": np.percentile(s, 95), "max": s.max(), "cold": solve[0] * 1e3,
            "cpu": cpu, "rmse": float(np.sqrt(np.mean(np.square(err)))), "iters": float(np.mean(iters[1:]))}


def disturbance_table(draws: int) -> None:
    """Tracking with disturbances off vs on over ``draws`` attempts (see the module docstring)."""
    from airvla_synth.config import load_config
    from airvla_synth.dynamics.disturbances import Disturbances
    from airvla_synth.dynamics.reference import plan_reference
    from airvla_synth.dynamics.simulate import fly, mpc_for
    from airvla_synth.randomize.acceptance import check_rollout
    from airvla_synth.randomize.plans import draw_plan
    from airvla_synth.randomness import episode_rng
    from airvla_synth.scene.spec import load_scene

    spec = load_scene("gate_left")
    fixed = ["randomize.x0_position=[0,0,0]", "randomize.x0_velocity=[0,0,0]", "randomize.x0_yaw_deg=0",
             "randomize.recovery_prob=0", "randomize.after_gate_radius=0", "randomize.goal_height=[1.25,1.25]"]
    courses = {"nominal course": load_config(overrides=["scene=gate_left", *fixed]),
               "randomized plans": load_config(overrides=["scene=gate_left"])}
    gain = courses["nominal course"].simulation.disturbance_observer_gain
    print(f"closed-loop tracking on gate_left, {draws} attempts per row (seed 0), disturbances off vs on "
          f"(configs/default.yaml disturbances:), disturbance observer gain {gain} unless 'no observer'")
    print(f"{'plans':<17} {'disturbances':<16} {'RMSE mm med':>11} {'RMSE mm max':>11} {'max dev mm med':>14} "
          f"{'max dev mm max':>14} {'final mm max':>12} {'diverged':>8} {'QP fail':>7} {'accepted':>8} {'s':>6}")
    for name, config in courses.items():
        mpc = mpc_for(config.vehicle, config.mpc)
        no_observer = config.replace(simulation=dataclasses.replace(config.simulation, disturbance_observer_gain=0.0))
        for mode, on, flown_config in (("off", False, config), ("on", True, config),
                                       ("on, no observer", True, no_observer)):
            rmse, dev, final, diverged, failed, accepted = [], [], [], 0, 0, 0
            tic = time.perf_counter()
            for k in range(draws):
                rng = episode_rng(config.seed, k)
                plan = draw_plan(spec, config.randomize, config.seed, k, config.vehicle.radius, rng=rng)
                reference = plan_reference(plan.waypoints, plan.yaws, config.dynamics, x0=plan.x0)
                drawn = Disturbances.draw(rng, config.disturbances)
                ro = fly(plan.x0, reference, flown_config.dynamics, mpc=mpc, rng=rng,
                         disturbances=drawn if on else None)
                diverged += ro.status == "diverged"
                failed += ro.status == "solver_failure"
                m = ro.metrics
                rmse.append(m["position_rmse"])
                dev.append(m["position_error_max"])
                final.append(m["final_position_error"])
                verdict = check_rollout(spec, ro.t, ro.x, ro.u, plan.goal, config.vehicle, config.randomize,
                                        status=ro.status)
                accepted += verdict.accepted
            seconds = time.perf_counter() - tic
            mm = lambda v, f: 1e3 * f(v)  # noqa: E731
            print(f"{name:<17} {mode:<16} {mm(rmse, np.median):>11.2f} {mm(rmse, np.max):>11.2f} "
                  f"{mm(dev, np.median):>14.2f} {mm(dev, np.max):>14.2f} {mm(final, np.max):>12.2f} "
                  f"{diverged:>8d} {failed:>7d} {accepted:>5d}/{draws:<2d} {seconds:>6.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 s trajectories instead of 10 s")
    parser.add_argument("--horizons", type=int, nargs="+", default=[20, 40])
    parser.add_argument("--codegen", action="store_true",
                        help="also time the RTI with the QP-building function compiled (mpc.codegen=true; "
                             "the first run compiles, ~30-60 s per horizon)")
    parser.add_argument("--disturbances", type=int, metavar="DRAWS", default=0,
                        help="print tracking with disturbances off vs on over DRAWS attempts instead of timings")
    args = parser.parse_args()
    if args.disturbances:
        disturbance_table(args.disturbances)
        return

    from airvla_synth.config import load_config
    from airvla_synth.dynamics.mpc import IpoptTrackingMPC, TrackingMPC
    from airvla_synth.dynamics.reference import plan_reference
    from airvla_synth.geometry import quat_from_euler_zyx
    from airvla_synth.scene.spec import load_scene

    seconds = 2.0 if args.quick else 10.0
    scene = load_scene("gate_left")
    goal = np.asarray(scene.object.top) + np.array([0.0, 0.0, 1.2])
    wps = np.array([scene.course.start_position, scene.gate.center, scene.course.after_gate, goal])
    rows = []
    for horizon in args.horizons:
        config = load_config(overrides=["scene=gate_left", f"mpc.horizon={horizon}"])
        reference = plan_reference(wps, np.zeros(len(wps)), config.dynamics)
        steps = int(round(seconds * config.control_hz))
        x0 = reference.x[0].copy()
        x0[:3] += [0.3, -0.3, 0.2]
        x0[3:6] += [-0.3, 0.3, 0.0]
        x0[6:10] = quat_from_euler_zyx(*np.radians([10.0, -10.0, 10.0]))
        m = config.mpc
        tic = time.perf_counter()
        rti = TrackingMPC.from_config(config.vehicle, config.mpc)
        build_rti = time.perf_counter() - tic
        tic = time.perf_counter()
        ipopt = IpoptTrackingMPC(config.vehicle, m.horizon, m.dt, m.weights, m)
        build_ipopt = time.perf_counter() - tic
        closed_loop(rti, reference, x0, 5, config)  # warm caches once
        candidates = [("RTI + HPIPM", rti, build_rti)]
        if args.codegen:
            tic = time.perf_counter()
            compiled = TrackingMPC(config.vehicle, m.horizon, m.dt, m.weights, replace(m, codegen=True))
            candidates.append(("RTI codegen", compiled, time.perf_counter() - tic))
        for name, mpc, build in [*candidates, ("IPOPT", ipopt, build_ipopt)]:
            rows.append((horizon, name, build, closed_loop(mpc, reference, x0, steps, config)))
    print(f"tracking MPC per control step ({seconds:.0f} s closed loop at 50 Hz from a perturbed start, "
          f"gate_left reference, one thread, cpu count {os.cpu_count()})")
    print(f"{'N':>3} {'solver':<12} {'build s':>8} {'cold ms':>8} {'median ms':>10} {'p95 ms':>8} {'max ms':>8} "
          f"{'CPU med ms':>10} {'traj CPU s':>10} {'RMSE cm':>8} {'iters':>6} {'x faster':>9}")
    for horizon in args.horizons:
        mine = [r for r in rows if r[0] == horizon]
        base = mine[-1][3]  # IPOPT of the same horizon, this run
        for _, name, build, r in mine:
            ratio = base["median"] / r["median"]
            print(f"{horizon:>3} {name:<12} {build:>8.2f} {r['cold']:>8.2f} {r['median']:>10.3f} {r['p95']:>8.3f} "
                  f"{r['max']:>8.2f} {r['cpu_median']:>10.3f} {r['cpu']:>10.2f} {100 * r['rmse']:>8.2f} "
                  f"{r['iters']:>6.1f} {ratio:>8.1f}x")
    n20 = [r for r in rows if r[0] == 20]
    if n20:
        rti, ipopt = n20[0][3], n20[-1][3]
        print(f"N = 20: RTI median {rti['median']:.3f} ms wall / {rti['cpu_median']:.3f} ms CPU (target <= 1.0); "
              f"IPOPT / RTI = {ipopt['median'] / rti['median']:.1f}x per step wall, "
              f"{ipopt['cpu_median'] / rti['cpu_median']:.1f}x CPU (target >= 6), "
              f"{ipopt['cpu'] / rti['cpu']:.1f}x trajectory CPU")


if __name__ == "__main__":
    main()
