"""``airvla-synth trajectories``: randomized episode plans flown by the MPC; accepted episodes written.

Writes ``<work>/trajectories/`` (episode_NNNNNN.npz/json by attempt index, rejected/attempt_NNNNNN.json,
summary.json, trajectories.png, draws.png, stage.json); skipped when its inputs are unchanged.
"""

from __future__ import annotations

from airvla_synth.commands.run import add_workers_argument, checked_workers
from airvla_synth.stages.trajectories import one_line, trajectories_stage


def add_arguments(parser) -> None:
    add_workers_argument(parser, "processes flying attempts (same result for any count)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS",
                        help='fly the attempts as tasks on this Ray cluster ("local": ray.init() here); no folder '
                             "is shared with its workers (default: local processes)")
    parser.add_argument("--force", action="store_true", help="rerun even when the inputs are unchanged")


def main(config, args) -> str:
    ray_address = getattr(args, "ray", None)
    workers = checked_workers(args)
    result = trajectories_stage(config, workers=config.batch.workers if workers is None else workers,
                                force=getattr(args, "force", False), ray_address=ray_address)
    return f"{one_line(result)} -> {result.path}"
