"""ci_tiny end to end for many seeds, on the host CPU and on a baseline x86-64 target: does the scene check pass?

For each seed and CPU target it runs ``airvla-synth run --config ci_tiny seed=S episodes=E`` (a fresh work
folder each) and reads ``<work>/scene_check/report.json`` (written whether the check passed or not): the exit
status and, per checked object, the fraction of its pixels whose splat depth agrees with the declared
surface within ``scene_check.depth_tolerance_m`` and the median |depth error|. The targets: ``host`` (numba
and torch compile for this CPU) and ``generic`` (``NUMBA_CPU_NAME=generic ATEN_CPU_CAPABILITY=default``: a
baseline x86-64 that rounds like any other CPU would). Prints a table (one row per run, then the worst
fraction per object) and writes ``bench/results/ci_tiny_seeds.json`` (command, commit, machine, load
average before and after, per run the stage seconds and the process's CPU seconds).

Each run takes minutes: ``--jobs`` runs that many at once (default 1; use 1 for timings). On a loaded machine
the seeds can be measured over several invocations: ``--append`` keeps the runs already in the JSON (each
invocation's command, commit and load average are listed under ``invocations``).

    .venv/bin/python bench/ci_tiny_seeds.py [--seeds 0-9] [--targets host,generic] [--episodes 2] [--jobs 2]
        [--work DIR] [--append]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "ci_tiny_seeds.json"
TARGETS = {"host": {}, "generic": {"NUMBA_CPU_NAME": "generic", "ATEN_CPU_CAPABILITY": "default"}}
OBJECTS = ("gate", "table", "object", "bin")


def parse_seeds(text: str) -> list[int]:
    """"0-9" or "0,3,7" (or a mix: "0-3,9") -> sorted seeds."""
    out: set[int] = set()
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.update(range(int(lo), int(hi or lo) + 1))
    return sorted(out)


def git_commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=REPO, capture_output=True, text=True).stdout
        return sha.stdout.strip() + ("+dirty" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def run_one(seed: int, target: str, episodes: int, root: Path, overrides: list[str]) -> dict:
    """One ``run`` in ``root/<target>-<seed>``: exit status, seconds, the scene check's numbers."""
    work = root / f"{target}-{seed}"
    command = [sys.executable, "-m", "airvla_synth.cli", "run", "--config", "ci_tiny", f"seed={seed}",
               f"episodes={episodes}", f"work_dir={work}", *overrides]
    env = {**os.environ, **TARGETS[target]}
    log = root / f"{target}-{seed}.log"
    start = time.perf_counter()
    with log.open("w") as fh:
        proc = subprocess.Popen(command, cwd=REPO, env=env, stdout=fh, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    row = {"seed": seed, "target": target, "exit_status": os.waitstatus_to_exitcode(status),
           "wall_s": time.perf_counter() - start, "cpu_s": usage.ru_utime + usage.ru_stime,
           "command": " ".join(command[1:]), "log": str(log), "objects": {}, "floor": None}
    read_work(row, work)
    return row


def read_work(row: dict, work: Path) -> None:
    """Fill ``row`` from the run's work folder: the scene check's numbers (objects, gate parts, the floor fit's
    height and tilt), the stage seconds, the training report."""
    report = work / "scene_check" / "report.json"
    if report.is_file():
        doc = json.loads(report.read_text())
        row["scene_check_passed"] = doc["passed"]
        row["objects"] = {name: {"within": o["within_tolerance"], "median_abs_m": o["median_abs_error_m"],
                                 "signed_median_m": o["signed_median_error_m"], "passed": o["passed"],
                                 "parts": {p["name"]: {"pixels": p["pixels"], "within": p["within"]}
                                           for p in o["parts"]} if name == "gate" else None}
                          for name, o in doc["objects"].items()}
        fit = doc["floor"]["fit"]
        row["floor"] = {"passed": doc["floor"]["passed"], "tilt_deg": fit and fit["tilt_deg"],
                        "height_m": fit and fit["height_m"]}
        row["failures"] = doc["failures"]
    run_report = work / "report.json"
    if run_report.is_file():
        row["stage_seconds"] = json.loads(run_report.read_text()).get("stage_seconds")
    train_report = work / "splat" / "train_report.json"
    if train_report.is_file():
        tr = json.loads(train_report.read_text())
        row["train"] = {k: tr.get(k) for k in ("holdout_psnr", "train_psnr", "gaussians", "seconds", "resolution")}


def worst_gate_part(row: dict, min_pixels: int = 50) -> tuple[str, float] | None:
    """(name, fraction within) of the gate's worst bar or post among those the check judges alone (at least
    ``min_pixels`` pixels: ``scene_check.min_part_pixels``)."""
    parts = (row["objects"].get("gate") or {}).get("parts") or {}
    judged = [(name, p["within"]) for name, p in parts.items() if p["pixels"] >= min_pixels]
    return min(judged, key=lambda x: x[1]) if judged else None


def floor_cell(row: dict) -> str:
    """"+0.012m/0.3d" (the floor fit's height and tilt; "!" when the floor check failed), or "n/a"."""
    f = row.get("floor") or {}
    if f.get("height_m") is None:
        return "n/a"
    return f"{f['height_m']:+.3f}m/{f['tilt_deg']:.1f}d{'' if f['passed'] else '!'}"


def table(rows: list[dict]) -> str:
    head = (f"{'seed':>4} {'cpu':<8} {'exit':>4} " + " ".join(f"{o:>13}" for o in OBJECTS)
            + f" {'worst gate part':>18} {'floor z/tilt':>15} {'wall s':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = []
        for o in OBJECTS:
            v = r["objects"].get(o)
            cells.append(f"{'n/a':>13}" if v is None else
                         f"{100 * v['within']:5.1f}%/{1000 * v['median_abs_m']:4.0f}mm{'' if v['passed'] else '!'}"
                         .rjust(13))
        part = worst_gate_part(r)
        part_cell = f"{part[0]} {100 * part[1]:.0f}%" if part else "n/a"
        lines.append(f"{r['seed']:>4} {r['target']:<8} {r['exit_status']:>4} " + " ".join(cells)
                     + f" {part_cell:>18} {floor_cell(r):>15} {r['wall_s']:7.0f}")
    worst = []
    for o in OBJECTS:
        vals = [r["objects"][o]["within"] for r in rows if o in r["objects"]]
        worst.append(f"{100 * min(vals):12.1f}%" if vals else f"{'n/a':>13}")
    lines.append("-" * len(head))
    parts = [p for p in (worst_gate_part(r) for r in rows) if p]
    lines.append(f"{'worst':>4} {'':<8} {max(r['exit_status'] for r in rows):>4} " + " ".join(worst)
                 + (f" {min(parts, key=lambda x: x[1])[0]} {100 * min(p[1] for p in parts):.0f}%".rjust(19)
                    if parts else ""))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-9", help="e.g. 0-9 or 0,3,7")
    ap.add_argument("--targets", default="host,generic", help=f"comma-separated: {', '.join(TARGETS)}")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (1 for timings)")
    ap.add_argument("--work", type=Path, default=None, help="keep the work folders here (default: a temp dir)")
    ap.add_argument("--json", type=Path, default=RESULTS)
    ap.add_argument("--append", action="store_true",
                    help="keep the runs already in --json (other seeds or targets; a run of the same seed and target "
                         "is replaced) and add these: one table measured over several invocations")
    ap.add_argument("overrides", nargs="*", help="extra key=value overrides for every run")
    args = ap.parse_args()
    targets = args.targets.split(",")
    for t in targets:
        if t not in TARGETS:
            ap.error(f"--targets: unknown target {t!r} (known: {', '.join(TARGETS)})")
    root = args.work or Path(tempfile.mkdtemp(prefix="ci_tiny_seeds_"))
    root.mkdir(parents=True, exist_ok=True)
    cases = [(s, t) for s in parse_seeds(args.seeds) for t in targets]
    load_before = os.getloadavg()
    start = time.perf_counter()
    commit = git_commit()
    args.json.parent.mkdir(parents=True, exist_ok=True)
    command = " ".join([Path(sys.executable).name, *sys.argv])
    kept, earlier = [], []
    if args.append and args.json.is_file():
        old = json.loads(args.json.read_text())
        earlier = old.get("invocations") or [{k: old.get(k) for k in ("command", "commit", "machine", "jobs",
                                                                         "total_wall_s")}]
        for row in old["runs"]:
            if (row["seed"], row["target"]) in cases:
                continue
            work = Path(row["log"]).with_suffix("")
            if work.is_dir():  # re-read: columns added since are filled in
                read_work(row, work)
            kept.append(row)

    def ordered(rows: list[dict]) -> list[dict]:
        return sorted(kept + rows, key=lambda r: (r["seed"], list(TARGETS).index(r["target"])))

    def write(rows: list[dict], complete: bool) -> str:
        rows = ordered(rows)
        text = table(rows) if rows else ""
        this = {"command": command, "commit": commit,
                "machine": {"platform": platform.platform(), "cpu": cpu_name(), "cpus": os.cpu_count(),
                            "python": platform.python_version(), "load_average_before": load_before,
                            "load_average_now": os.getloadavg()},
                "jobs": args.jobs, "total_wall_s": time.perf_counter() - start}
        doc = {"command": command, "commit": commit, "invocations": [*earlier, this],
               "machine": {"platform": platform.platform(), "cpu": cpu_name(), "cpus": os.cpu_count(),
                           "python": platform.python_version(), "load_average_before": load_before,
                           "load_average_now": os.getloadavg()},
               "jobs": args.jobs, "episodes": args.episodes, "overrides": args.overrides, "complete": complete,
               "total_wall_s": time.perf_counter() - start, "runs": rows, "table": text}
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
        return text

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(run_one, s, t, args.episodes, root, args.overrides) for s, t in cases]
        rows = []
        for f in futures:  # in case order; the JSON is rewritten after each run (a partial table survives)
            rows.append(f.result())
            r = rows[-1]
            print(f"seed {r['seed']} {r['target']}: exit {r['exit_status']}, {r['wall_s']:.0f} s", flush=True)
            write(rows, complete=len(rows) == len(cases))
    print("\n" + write(rows, complete=True))
    print(f"-> {args.json}")
    if args.work is None:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
