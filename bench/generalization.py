"""Generalization in closed loop (issue 31): does a policy trained with a randomized world fly a held-out world
better than the same policy trained without it?

    .venv/bin/python bench/generalization.py --factor placement [--episodes 120] [--steps 1500] [--starts 20]
        [--held-out left] [--json bench/results/generalization_placement.json]
    .venv/bin/python bench/generalization.py --factor appearance ...

Two arms, the same policy type, training budget, training seed and data seed, gate_left at ``--resolution``:

- ``fixed``: ``airvla-synth run`` as it is (the gate where the capture saw it, every episode rendered alike);
- ``randomized``: the same run with the factor on: ``placement`` = ``randomize.gate_pose`` (``--train-position``
  half-widths along the gate's normal / lateral / up, ``--train-yaw``), ``appearance`` =
  ``randomize.appearance.enabled=true`` (the default look ranges).

``--both`` adds config overrides to both arms' data and to every evaluation, e.g. ``--both
randomize.gate_pose.enabled=true`` measures appearance randomization on policies that must find a moving gate in
their images (a fixed-gate policy can fly the course from its state alone).

Each arm's policy is trained by ``lerobot-train`` (`closed_loop.train`: resumed when interrupted) and flown by
``airvla-synth evaluate`` on the same ``--starts`` held-out disturbed starts under two conditions: ``in
distribution`` (the scene as captured, the renderer's look) and ``held out`` (``placement``: the gate drawn from
``randomize.gate_pose.region=<--held-out>``, a region outside the training half-widths; ``appearance``: one look
no episode was rendered with, ``--look``, default `HELD_OUT_LOOK`). Execution ``--execution`` at ``--latency`` s,
the dataset's codec on the observations. Printed and written (``--json``): per arm and condition the success, gate
passage, bypassed and collision counts with Wilson 95 % intervals, and per condition the exact McNemar test of
``randomized`` against ``fixed`` on the shared starts. Every step is cached (the product resumes a run and skips an
unchanged evaluation; a training resumes from its last checkpoint), so rerunning the same command goes on where it
stopped.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop import (  # noqa: E402
    REPO,
    Preset,
    Steps,
    checkpoint_step,
    cli,
    git_commit,
    last_match,
    slug,
    step_env,
    train,
)

from airvla_synth.evaluation.summary import paired_comparison, rate  # noqa: E402

ARMS = ("fixed", "randomized")
HELD_OUT_LOOK = (-1.0, 0.3, 0.03, 0.0)
"""The default held-out look (``--look``): -1 EV, a warm white balance (red x 2^0.3, blue x 2^-0.3) and sensor noise
0.03, no blur, outside the training ranges (exposure +-0.5 EV, white balance +-0.15, noise <= 0.02); mount and FOV
jitter as drawn."""


def look_overrides(look: tuple[float, float, float, float]) -> tuple[str, ...]:
    """The ``randomize.appearance`` overrides that render every episode with one look: (exposure EV, white balance,
    noise std, blur px), gamma 0."""
    ev, wb, noise, blur = look
    return ("randomize.appearance.enabled=true", f"randomize.appearance.exposure_ev=[{ev:g},{ev:g}]",
            f"randomize.appearance.white_balance=[{wb:g},{wb:g}]", "randomize.appearance.gamma=[0.0,0.0]",
            f"randomize.appearance.noise_std=[{noise:g},{noise:g}]",
            f"randomize.appearance.blur_px=[{blur:g},{blur:g}]")


def held_out_condition(args) -> str:
    """The held-out condition's name: ``held_out``, or for ``appearance`` with another ``--look`` than the default
    ``held_out_ev<ev>_wb<wb>_n<noise>_b<blur>`` (its own evaluation folder, beside the default one's)."""
    if args.factor == "appearance" and args.look != HELD_OUT_LOOK:
        ev, wb, noise, blur = args.look
        return f"held_out_ev{ev:g}_wb{wb:g}_n{noise:g}_b{blur:g}"
    return "held_out"


def parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--factor", choices=("placement", "appearance"), required=True)
    parser.add_argument("--out", type=Path, default=None, help="default outputs/bench_generalization_<factor>")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--scene", default="gate_left")
    parser.add_argument("--episodes", type=int, default=120, help="episodes per arm")
    parser.add_argument("--data-seed", type=int, default=29, help="run seed of both arms' data")
    parser.add_argument("--policy", default="airflow", help="lerobot-train policy type (closed_loop.POLICY_ARGS)")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--seed", type=int, default=1, help="training seed")
    parser.add_argument("--starts", type=int, default=20, help="held-out starts per condition")
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--latency", type=float, default=0.1)
    parser.add_argument("--execution", default="ensemble", choices=("ideal", "sync", "async", "ensemble", "rtc"))
    parser.add_argument("--max-episode-s", type=float, default=20.0)
    parser.add_argument("--train-position", default="0.2,0.5,0.1",
                        help="placement: training half-widths along the gate's (normal, lateral, up), m")
    parser.add_argument("--train-yaw", type=float, default=15.0, help="placement: training yaw half-width, deg")
    parser.add_argument("--held-out", default="left", help="placement: the held-out region (randomize.gate_pose)")
    parser.add_argument("--look", type=lambda text: tuple(float(v) for v in text.split(",")), default=HELD_OUT_LOOK,
                        help="appearance: the held-out look EV,WB,NOISE,BLUR (default -1,0.3,0.03,0)")
    parser.add_argument("--train-threads", type=int, default=2)
    parser.add_argument("--workers", default="0", help="data generation workers (0: auto)")
    parser.add_argument("--both", nargs="+", default=[], metavar="KEY=VALUE",
                        help="config overrides of both arms' data and of every evaluation (e.g. "
                             "randomize.gate_pose.enabled=true: the factor measured on a policy that must find the "
                             "gate in its images)")
    parser.add_argument("--evaluate-only", action="store_true",
                        help="fly the arms' existing datasets' trained policies under the conditions, without "
                             "re-running the data or the training (a changed product would redo the data, and "
                             "with it the training); exit 2 when an arm's dataset or finished training is missing")
    args = parser.parse_args()
    if args.out is None:
        args.out = REPO / "outputs" / f"bench_generalization_{args.factor}"
    return args


def missing(what: str) -> None:
    """Exit with status 2 naming what ``--evaluate-only`` needs and did not find."""
    print(f"generalization.py --evaluate-only: {what}", file=sys.stderr)
    sys.exit(2)


def factor_overrides(args) -> tuple[str, ...]:
    """The ``randomized`` arm's data overrides."""
    if args.factor == "placement":
        return ("randomize.gate_pose.enabled=true", f"randomize.gate_pose.position=[{args.train_position}]",
                f"randomize.gate_pose.yaw_deg={args.train_yaw}")
    return ("randomize.appearance.enabled=true",)


def held_out_overrides(args) -> tuple[str, ...]:
    if args.factor == "placement":
        return (f"randomize.gate_pose.region={args.held_out}",)
    return look_overrides(args.look)


def condition_summary(doc: dict) -> dict:
    """Success, gate passage, bypassed and collision counts (Wilson 95 %) of one ``eval.json``."""
    episodes = [{**e, "bypassed": e["outcome"] == "bypassed"} for e in doc["episodes"]]
    return {**{field: rate(episodes, field) for field in ("success", "gate_passed", "bypassed", "collision")},
            "outcomes": doc["outcomes"]}


def main() -> None:
    args = parse()
    out = args.out.resolve()
    steps = Steps(out, step_env())
    load_before = os.getloadavg()
    start = time.perf_counter()
    preset = Preset(demos=0, synthetic=args.episodes, curve=(), policies=(args.policy,), train_seeds=(args.seed,),
                    steps=args.steps, batch_size=args.batch_size, eval_starts=args.starts,
                    max_episode_s=args.max_episode_s, save_freq=max(1, args.steps // 3))
    data = {}
    for arm in ARMS:
        work = out / "data" / arm
        if args.evaluate_only:
            if not (work / "dataset" / "meta" / "info.json").is_file():
                missing(f"no dataset of the {arm} arm at {work / 'dataset'}")
            data[arm] = work
            continue
        extra = (*args.both, *(factor_overrides(args) if arm == "randomized" else ()))
        steps.run(f"data {arm}", cli("run", "--config", args.scene, f"episodes={args.episodes}",
                                     f"resolution={args.resolution}", f"seed={args.data_seed}", f"work_dir={work}",
                                     "--workers", args.workers, *extra),
                  progress=last_match("episodes:"))
        data[arm] = work
    conditions = {"in_distribution": (), held_out_condition(args): held_out_overrides(args)}
    evals: dict[str, dict[str, dict]] = {}
    work = data["fixed"]  # every evaluation flies in the captured room (a placement edits it per episode)
    for arm in ARMS:
        if args.evaluate_only:
            train_dir = out / "train" / slug(arm) / f"{args.policy}_s{args.seed}"
            if checkpoint_step(train_dir) != args.steps:
                missing(f"{train_dir} has no finished {args.steps}-step training")
        else:
            train_dir = train(steps, out, arm, args.policy, args.seed, data[arm] / "dataset", preset,
                              args.train_threads)
        for condition, overrides in conditions.items():
            name = f"gen_{args.factor}_{arm}_{condition}_{args.policy}_s{args.seed}_{args.execution}"
            steps.run(f"evaluate {name}", cli(
                "evaluate", "--config", args.scene, f"work_dir={work}", f"policy={train_dir}", f"name={name}",
                f"episodes={args.starts}", f"resolution={args.resolution}", f"seed={args.data_seed}",
                f"sim.max_episode_s={args.max_episode_s}", "evaluate.video=false", f"evaluate.latency_s={args.latency}",
                "evaluate.observation_codec=dataset", f"evaluate.execution={args.execution}", *args.both, *overrides),
                progress=last_match("evaluate "))
            evals.setdefault(arm, {})[condition] = json.loads((work / "eval" / name / "eval.json").read_text())

    summary = {arm: {c: condition_summary(d) for c, d in conds.items()} for arm, conds in evals.items()}
    paired = {c: {**paired_comparison({e["attempt"]: e["success"] for e in evals["randomized"][c]["episodes"]},
                                      {e["attempt"]: e["success"] for e in evals["fixed"][c]["episodes"]}),
                  "reading": "only_a: starts the randomized arm flew and the fixed arm did not"}
              for c in conditions}
    lines = [f"{args.factor}: {args.policy} {args.steps} steps on {args.episodes} {args.scene} episodes per arm, "
             f"{args.starts} starts per condition, {args.execution} at {args.latency} s",
             f"{'arm':<11} {'condition':<16} {'success':>22} {'gate passed':>12} {'bypassed':>9} {'collision':>10}"]
    for arm in ARMS:
        for c in conditions:
            s = summary[arm][c]
            lo, hi = s["success"]["ci95"]
            lines.append(f"{arm:<11} {c:<16} {s['success']['count']:>3}/{s['success']['n']:<3} ({lo:.2f}-{hi:.2f})"
                         f"{'':>5} {s['gate_passed']['count']:>12} {s['bypassed']['count']:>9} "
                         f"{s['collision']['count']:>10}")
    for c, p in paired.items():
        lines.append(f"paired, {c}: n {p['n']}, only randomized {p['only_a']}, only fixed {p['only_b']}, "
                     f"exact McNemar p = {p['mcnemar_p']:.4g}")
    report = "\n".join(lines)
    print("\n" + report)
    doc = {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "commit": git_commit(),
           "factor": args.factor, "scene": args.scene, "policy": args.policy, "steps": args.steps,
           "batch_size": args.batch_size, "train_seed": args.seed, "data_seed": args.data_seed,
           "episodes_per_arm": args.episodes, "starts": args.starts, "resolution": args.resolution,
           "execution": args.execution, "latency_s": args.latency, "observation_codec": "dataset",
           "both_overrides": list(args.both), "randomized_overrides": list(factor_overrides(args)),
           "held_out_overrides": list(held_out_overrides(args)),
           "arms": summary, "paired": paired, "table": report,
           "wall_time_s": round(time.perf_counter() - start, 1), "step_wall_time_s": steps.times,
           "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_average_before": load_before,
                       "load_average_after": os.getloadavg()}}
    for path in [out / "generalization.json"] + ([args.json] if args.json else []):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"-> {out / 'generalization.json'}")


if __name__ == "__main__":
    main()
