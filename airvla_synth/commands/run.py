"""``airvla-synth run``: every stage end to end (see `airvla_synth.stages.run`).

``--workers N`` spreads episode attempts over N local processes, ``--ray ADDRESS`` over a Ray
cluster ("local" starts one here); a rerun after an interruption resumes from the journal.
"""

from __future__ import annotations

from airvla_synth.errors import InputError
from airvla_synth.stages.run import run_pipeline


def add_workers_argument(parser, what: str = "local worker processes") -> None:
    """``--workers N`` of every command that spreads attempts over processes: N >= 1, or 0 = auto (the
    cores, the memory and the splat's size decide: `airvla_synth.batch.plan.plan_workers`); default
    ``batch.workers``."""
    parser.add_argument("--workers", type=int, default=None, help=f"{what}, 0 = auto (default: batch.workers)")


def checked_workers(args) -> int | None:
    """``--workers`` as given (None: not given); InputError (exit 2) below 0."""
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 0:
        raise InputError(f"must be >= 0 (0 = auto), got {workers}", "command line", "--workers")
    return workers


def add_arguments(parser) -> None:
    add_workers_argument(parser)
    parser.add_argument("--ray", default=None, metavar="ADDRESS",
                        help='Ray cluster address, or "local" for ray.init() here (default: batch.ray_address)')
    parser.add_argument("--no-report", action="store_true", help="skip report.json and its PNGs")


def summary_line(result) -> str:
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(result.rejected.items())) or "none"
    skipped = f"; unchanged: {', '.join(result.skipped)}" if result.skipped else ""
    plan = f" [{result.plan}]" if result.plan else ""
    matched = f"; {result.schema}" if result.schema.startswith("schema of") else ""
    merged = f"; training set (real + synthetic) -> {result.training_set}" if result.training_set else ""
    report = f"; report {result.report}" if result.report is not None else ""
    return (f"{result.episodes} episodes ({result.frames} frames) -> {result.dataset}; {result.attempts} attempts, "
            f"rejected: {rejected}; {result.executor} x {result.workers}{plan}{skipped}{matched}{merged}{report}")


def main(config, args) -> str:
    result = run_pipeline(config, workers=checked_workers(args), ray_address=getattr(args, "ray", None),
                          report=not getattr(args, "no_report", False))
    return summary_line(result)
