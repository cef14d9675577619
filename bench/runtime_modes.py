"""Execution modes x inference latency on one policy: ``airvla-synth evaluate`` per (mode, latency), the same
held-out starts each, one table and one JSON.

    python bench/runtime_modes.py --policy oracle_chunks --json bench/results/runtime_modes_oracle.json \\
        --config gate_left resolution=64 work_dir=/tmp/gl
    python bench/runtime_modes.py --policy /tmp/train_act --json bench/results/runtime_modes_act.json \\
        --config gate_left resolution=64 work_dir=/tmp/gl --codec

Rows: ``ideal`` once (time stops, latency ignored), then ``--modes`` (sync, async, ensemble) at each of
``--latencies`` (s). ``--codec`` adds ``ideal`` with ``evaluate.observation_codec=raw`` beside the dataset
codec's row. ``--jobs`` evaluations run at once (processes). Every rate has its Wilson 95 % interval; wall
seconds are each evaluation's own (the machine's load is recorded: compare only rows of one run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RATES = (("success_rate", "success"), ("gate_passed_rate", "gate passed"),
         ("hover_given_gate_rate", "hover given gate"), ("collision_rate", "collision"))


def evaluate(args, name: str, overrides: list[str], log: Path) -> dict:
    command = [sys.executable, "-m", "airvla_synth.cli", "evaluate", "--config", args.config, *args.overrides,
               f"policy={args.policy}", f"episodes={args.starts}", f"name={name}", "evaluate.video=false",
               f"sim.max_episode_s={args.max_episode_s}", *overrides, "--force", "--no-progress"]
    start = time.perf_counter()
    with open(log, "w") as fh:
        rc = subprocess.run(command, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO).returncode
    if rc != 0:
        raise SystemExit(f"{name} failed (exit {rc}); see {log}")
    work = next(o.split("=", 1)[1] for o in args.overrides if o.startswith("work_dir="))
    doc = json.loads((Path(work) / "eval" / name / "eval.json").read_text())
    doc["bench_wall_s"] = round(time.perf_counter() - start, 1)
    return doc


def cell(doc: dict, key: str) -> str:
    if doc.get(key) is None:
        return "-"
    lo, hi = doc[f"{key}_ci95"]
    return f"{doc[key]:.2f} ({lo:.2f}-{hi:.2f})"


def tabulate(results) -> tuple[str, list[dict]]:
    """The markdown table and the JSON rows of ``results`` ([((mode, latency, codec), eval.json doc)])."""
    header = ("| execution | latency s | codec | " + " | ".join(label for _, label in RATES)
              + " | mean success time s | held frames | calls | s / call | wall s |")
    lines = [header, "|" + " --- |" * (header.count("|") - 1)]
    out = []
    for (mode, latency, codec), doc in results:
        inference = doc.get("inference") or {}
        t = doc.get("mean_success_time_s")
        lines.append(f"| {mode} | {latency:g} | {codec} | " + " | ".join(cell(doc, k) for k, _ in RATES)
                     + f" | {'-' if t is None else f'{t:.2f}'} | {inference.get('held_frames', '-')}"
                     + f" | {inference.get('calls', '-')} | {inference.get('wall_s_mean', '-')} | {doc['seconds']} |")
        out.append({"execution": mode, "latency_s": latency, "observation_codec": codec,
                    **{k: doc.get(k) for k, _ in RATES}, **{f"{k}_ci95": doc.get(f"{k}_ci95") for k, _ in RATES},
                    "mean_success_time_s": t, "outcomes": doc.get("outcomes"), "reasons": doc.get("reasons"),
                    "inference": inference, "episodes_flown": doc["episodes_flown"], "seconds": doc["seconds"]})
    return "\n".join(lines), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", required=True, help="oracle_chunks or a LeRobot checkpoint folder")
    parser.add_argument("--config", default="gate_left")
    parser.add_argument("--starts", type=int, default=20)
    parser.add_argument("--modes", default="sync,async,ensemble")
    parser.add_argument("--latencies", default="0,0.1,0.3")
    parser.add_argument("--max-episode-s", type=float, default=15.0)
    parser.add_argument("--codec", action="store_true", help="also ideal with observation_codec=raw")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="must include work_dir=")
    args = parser.parse_args()
    rows = [("ideal", 0.0, "dataset")]
    rows += [(m, float(s), "dataset") for m in args.modes.split(",") for s in args.latencies.split(",")]
    if args.codec:
        rows.append(("ideal", 0.0, "raw"))
    logs = args.json.with_suffix(".logs")
    logs.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()

    def run(row):
        mode, latency, codec = row
        name = f"bench_{mode}_{latency:g}_{codec}"
        overrides = [f"evaluate.execution={mode}", f"evaluate.latency_s={latency}",
                     f"evaluate.observation_codec={codec}"]
        return row, evaluate(args, name, overrides, logs / f"{name}.log")

    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(run, rows))
    table, out = tabulate(results)
    print(table)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    doc = {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "commit": commit or "unknown",
           "policy": args.policy, "config": args.config, "overrides": args.overrides, "starts": args.starts,
           "max_episode_s": args.max_episode_s, "rows": out, "table": table,
           "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_average_before": load_before,
                       "load_average_after": os.getloadavg(),
                       "note": "wall seconds are each evaluation's own under this load: compare rows of one run"}}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"-> {args.json}")


if __name__ == "__main__":
    main()
