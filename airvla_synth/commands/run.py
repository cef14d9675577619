"""``airvla-synth run``: every stage end to end (see `airvla_synth.stages.run`).

``--workers N`` spreads episode attempts over N local processes, ``--ray ADDRESS`` over a Ray
cluster ("local" starts one here); a rerun after an interruption resumes from the journal.
"""

from __future__ import annotations

from airvla_synth.errors import InputError
from airvla_synth.stages.run import run_pipeline


def add_arguments(parser) -> None:
    parser.add_argument("--workers", type=int, default=None, help="local worker processes (default: batch.workers)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS",
                        help='Ray cluster address, or "local" for ray.init() here (default: batch.ray_address)')
    parser.add_argument("--no-report", action="store_true", help="skip report.json and its PNGs")


def summary_line(result) -> str:
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(result.rejected.items())) or "none"
    skipped = f"; unchanged: {', '.join(result.skipped)}" if result.skipped else ""
    matched = f"; {result.schema}" if result.schema.startswith("schema of") else ""
    merged = f"; training set (real + synthetic) -> {result.training_set}" if result.training_set else ""
    report = f"; report {result.report}" if result.report is not None else ""
    return (f"{result.episodes} episodes ({result.frames} frames) -> {result.dataset}; {result.attempts} attempts, "
            f"rejected: {rejected}; {result.executor} x {result.workers}{skipped}{matched}{merged}{report}")


def main(config, args) -> str:
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise InputError(f"must be >= 1, got {workers}", "command line", "--workers")
    result = run_pipeline(config, workers=workers, ray_address=getattr(args, "ray", None),
                          report=not getattr(args, "no_report", False))
    return summary_line(result)
