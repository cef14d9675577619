"""The paper's data experiment in simulation: does training on recovery data beat nominal-only data closed loop?

    .venv/bin/python bench/closed_loop.py [--out outputs/bench_closed_loop] [--episodes 30] [--steps 1500]
        [--eval-episodes 30] [--resolution 64] [--workers 2] [--smoke] [key=value ...]

On ``--scene`` (gate_left) at ``--resolution`` px, two datasets of ``--episodes`` accepted episodes each:

- (a) ``nominal``: unperturbed starts only (``randomize.x0_* = 0``, no recovery waypoints, no disturbances:
  ``NOMINAL_OVERRIDES``); the gate crossing point, the after-gate point and the goal height are still drawn;
- (b) ``full``: the defaults (perturbed starts, recovery waypoints with ``randomize.recovery_prob``, plant
  and disturbance draws).

The same LeRobot policy (``--policy-type act`` without pretrained weights, ``--policy-args``; by default the
small ACT the team timed at 0.87 s per step at 64 px, batch 8, 2 cores) is trained on each with
``lerobot-train`` for ``--steps`` steps, then both are flown by ``airvla-synth evaluate`` on the same
``--eval-episodes`` held-out starts of the full config (perturbed starts, disturbances on; attempts from
``evaluate.first_attempt``), with the oracle and hover bounds on those starts for scale. Printed: a table of
success, gate passage, collisions (rates with Wilson 95 % intervals) and the mean minimum frame clearance
(t interval) per policy, and the wall time of each part; written: ``<out>/closed_loop.json`` and
``closed_loop.png``. Extra ``key=value`` arguments go to every ``airvla-synth`` call (both datasets and
the evaluations). ``--smoke``: 2 episodes, 2 steps, 2 evaluation starts, 2 s episodes, to check the chain.

Not in CI. Sizing on 2 cores (measured by a ``--smoke`` run on a loaded machine): data ~100 accepted gate_left
episodes per hour per arm with 2 workers (~120 frames each); training ~0.9-1.5 s per step (64 px, batch 8,
the small ACT) plus ~40 s start-up; evaluation ~0.19 s per frame for a checkpoint (three renders + the
policy), up to ``--max-episode-s`` x 10 frames per start (~80 for a success), ~25 s start-up per call. The
defaults (30 episodes, 1500 steps, 30 starts) come to ~1.5-2 h. Measured (quiet, after the faster renderer):
``--episodes 20 --steps 400 --eval-episodes 10`` took 13.6 min: data 53 + 57 s, training 250 + 211 s,
evaluation 11 / 23 / 78 / 79 s (oracle, hover, nominal, full).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

from airvla_synth.figures import save_figure, subplots  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
NOMINAL_OVERRIDES = ["randomize.x0_position=[0,0,0]", "randomize.x0_velocity=[0,0,0]", "randomize.x0_yaw_deg=0",
                     "randomize.x0_tilt_deg=0", "randomize.recovery_prob=0", "disturbances.enabled=false"]
"""Config overrides of arm (a): the nominal start, no recovery waypoint, a nominal plant with no disturbances."""
SMALL_ACT = ["--policy.dim_model=128", "--policy.dim_feedforward=512", "--policy.n_heads=4",
             "--policy.n_encoder_layers=2", "--policy.n_decoder_layers=1", "--policy.chunk_size=20",
             "--policy.n_action_steps=10", "--policy.use_vae=false"]
"""The ACT the team timed at 0.87 s per step (64 px, batch 8, 2 cores; the default ACT: 1.8 s)."""
SHARED_STAGES = ("procedural", "splat", "gripper_library")
"""Stage folders of arm (b) that arm (a) reuses (their inputs do not include what the arms change)."""
ROWS = ("oracle", "hover", "nominal", "full")
METRICS = (("success_rate", "success"), ("gate_passed_rate", "gate passed"), ("collision_rate", "collisions"))


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "airvla_synth.cli", *args]


def script(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def timed(label: str, command: list[str], log: Path, env: dict, times: dict) -> None:
    """Run ``command`` (its output to ``log``), record its wall time under ``label``; exit on failure."""
    print(f"[{label}] {' '.join(command)}", flush=True)
    start = time.perf_counter()
    with open(log, "w") as fh:
        rc = subprocess.run(command, stdout=fh, stderr=subprocess.STDOUT, env=env, cwd=REPO).returncode
    times[label] = round(time.perf_counter() - start, 1)
    print(f"[{label}] {times[label]:.1f} s (log {log})", flush=True)
    if rc != 0:
        print(open(log).read()[-4000:], file=sys.stderr)
        raise SystemExit(f"{label} failed with exit status {rc}")


def interval(lo, hi) -> str:
    return "n/a" if lo is None or hi is None else f"[{lo:.2f}, {hi:.2f}]"


def table(results: dict[str, dict]) -> str:
    head = f"{'policy':<9} {'n':>3}  " + "  ".join(f"{name:<20}" for _, name in METRICS) + "  mean clearance (m)"
    lines = [head, "-" * len(head)]
    for row, doc in results.items():
        cells = [f"{doc[key]:.2f} {interval(*doc[key + '_ci95'])}" for key, _ in METRICS]
        mean = doc["mean_min_frame_clearance_m"]
        clearance = "n/a" if mean is None else f"{mean:.3f} {interval(*doc['mean_min_frame_clearance_ci95'])}"
        lines.append(f"{row:<9} {doc['episodes_flown']:>3}  " + "  ".join(f"{c:<20}" for c in cells) + "  " + clearance)
    return "\n".join(lines)


def plot(results: dict[str, dict], path: Path, title: str) -> None:
    fig, axes = subplots(1, 4, figsize=(15, 3.8))
    rows = list(results)
    x = np.arange(len(rows))
    colors = {"oracle": "0.55", "hover": "0.75", "nominal": "tab:blue", "full": "tab:orange"}
    for ax, (key, name) in zip(axes[:3], METRICS, strict=True):
        values = np.array([results[r][key] for r in rows])
        lo = np.array([results[r][key + "_ci95"][0] for r in rows])
        hi = np.array([results[r][key + "_ci95"][1] for r in rows])
        ax.bar(x, values, color=[colors.get(r, "k") for r in rows], yerr=np.clip([values - lo, hi - values], 0.0, None),
               capsize=4)  # clipped: a Wilson bound equal to the rate can round past it
        ax.set_xticks(x, rows)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{name} (95 % Wilson)")
    ax = axes[3]
    means = [results[r]["mean_min_frame_clearance_m"] for r in rows]
    for i, r in enumerate(rows):
        m = means[i]
        if m is None:
            continue
        lo, hi = results[r]["mean_min_frame_clearance_ci95"]
        err = None if lo is None else [[m - lo], [hi - m]]
        ax.bar(i, m, color=colors.get(r, "k"), yerr=err, capsize=4)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(x, rows)
    ax.set_title("mean min frame clearance (m, 95 % t)")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "bench_closed_loop")
    parser.add_argument("--scene", default="gate_left")
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=30, help="accepted episodes per dataset")
    parser.add_argument("--workers", type=int, default=2, help="data generation worker processes")
    parser.add_argument("--steps", type=int, default=1500, help="lerobot-train steps per policy")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--policy-type", default="act")
    parser.add_argument("--policy-args", nargs="*", default=None,
                        help=f"lerobot-train --policy.* flags (default: {' '.join(SMALL_ACT)})")
    parser.add_argument("--train-threads", type=int, default=2, help="OMP threads of lerobot-train")
    parser.add_argument("--eval-episodes", type=int, default=30, help="held-out evaluation starts")
    parser.add_argument("--max-episode-s", type=float, default=20.0, help="evaluation timeout, s (sim.max_episode_s)")
    parser.add_argument("--video", action="store_true", help="an MP4 per evaluation episode (renders cost time)")
    parser.add_argument("--seed", type=int, default=1000, help="lerobot-train seed (both policies)")
    parser.add_argument("--smoke", action="store_true", help="2 episodes, 2 steps, 2 starts, 2 s episodes")
    parser.add_argument("--keep", action="store_true", help="reuse what an earlier run left in --out")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="airvla-synth config overrides")
    args = parser.parse_args()
    if args.smoke:
        args.episodes, args.steps, args.eval_episodes, args.max_episode_s = 2, 2, 2, 2.0
    policy_args = SMALL_ACT if args.policy_args is None else args.policy_args

    out = args.out.resolve()
    if out.exists() and not args.keep:
        shutil.rmtree(out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}".rstrip(os.pathsep),
           "HF_HUB_OFFLINE": "1"}
    train_env = {**env, "OMP_NUM_THREADS": str(args.train_threads), "MKL_NUM_THREADS": str(args.train_threads)}
    base = ["--config", args.scene, f"resolution={args.resolution}", *args.overrides]
    works = {arm: out / arm for arm in ("full", "nominal")}
    times: dict[str, float] = {}
    load_before = os.getloadavg()

    # 1. data: (b) first (it builds the splat and gripper library), then (a) on the same room and gripper
    timed("generate full", cli("run", *base, f"episodes={args.episodes}", f"work_dir={works['full']}",
                               "--workers", str(args.workers)), out / "logs" / "generate_full.log", env, times)
    works["nominal"].mkdir(parents=True, exist_ok=True)
    for name in SHARED_STAGES:
        if (works["full"] / name).is_dir() and not (works["nominal"] / name).exists():
            shutil.copytree(works["full"] / name, works["nominal"] / name)
    timed("generate nominal", cli("run", *base, *NOMINAL_OVERRIDES, f"episodes={args.episodes}",
                                  f"work_dir={works['nominal']}", "--workers", str(args.workers)),
          out / "logs" / "generate_nominal.log", env, times)

    # 2. the same policy trained on each
    for arm in ("nominal", "full"):
        train_dir = out / "train" / arm
        if train_dir.exists():
            shutil.rmtree(train_dir)
        timed(f"train {arm}", [
            script("lerobot-train"), "--dataset.repo_id=airvla_synth/synthetic",
            f"--dataset.root={works[arm] / 'dataset'}", "--dataset.video_backend=pyav",
            f"--policy.type={args.policy_type}", "--policy.device=cpu", "--policy.push_to_hub=false",
            *(["--policy.pretrained_backbone_weights=null"] if args.policy_type == "act" else []), *policy_args,
            f"--output_dir={train_dir}", f"--steps={args.steps}", f"--batch_size={args.batch_size}",
            "--num_workers=0", f"--save_freq={args.steps}", f"--log_freq={max(1, args.steps // 20)}",
            "--wandb.enable=false", f"--seed={args.seed}",
        ], out / "logs" / f"train_{arm}.log", train_env, times)

    # 3. every policy on the same held-out perturbed, disturbed starts of the full config
    evaluate = [*base, f"work_dir={works['full']}", f"episodes={args.eval_episodes}",
                f"sim.max_episode_s={args.max_episode_s}"]
    policies = {"oracle": "oracle", "hover": "hover", "nominal": str(out / "train" / "nominal"),
                "full": str(out / "train" / "full")}
    results = {}
    for row in ROWS:
        video = "true" if args.video and row in ("nominal", "full") else "false"
        command = cli("evaluate", *evaluate, f"policy={policies[row]}", f"name=bench_{row}", f"evaluate.video={video}",
                      "--force", "--no-progress")  # options after the key=value overrides
        timed(f"evaluate {row}", command, out / "logs" / f"evaluate_{row}.log", train_env, times)
        results[row] = json.loads((works["full"] / "eval" / f"bench_{row}" / "eval.json").read_text())

    text = table(results)
    print("\n" + text)
    print("\nwall time (s): " + ", ".join(f"{k} {v:.1f}" for k, v in times.items()))
    machine = {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
               "load_average_before": load_before, "load_average_after": os.getloadavg()}
    keys = ("episodes_flown", "success_rate", "success_rate_ci95", "gate_passed_rate", "gate_passed_rate_ci95",
            "collision_rate", "collision_rate_ci95", "mean_min_frame_clearance_m", "mean_min_frame_clearance_ci95",
            "reasons", "seconds", "seconds_per_frame")
    doc = {"scene": args.scene, "resolution": args.resolution, "episodes_per_dataset": args.episodes,
           "policy_type": args.policy_type, "policy_args": policy_args, "train_steps": args.steps,
           "batch_size": args.batch_size, "eval_episodes": args.eval_episodes, "max_episode_s": args.max_episode_s,
           "nominal_overrides": NOMINAL_OVERRIDES, "overrides": args.overrides, "smoke": args.smoke,
           "results": {row: {k: results[row][k] for k in keys} for row in results}, "table": text,
           "wall_time_s": times, "machine": machine}
    (out / "closed_loop.json").write_text(json.dumps(doc, indent=2) + "\n")
    plot(results, out / "closed_loop.png",
         f"{args.scene} {args.resolution} px: {args.policy_type} trained {args.steps} steps on {args.episodes} "
         f"nominal vs full episodes, {args.eval_episodes} held-out disturbed starts")
    print(f"-> {out / 'closed_loop.json'}, {out / 'closed_loop.png'}")


if __name__ == "__main__":
    main()
