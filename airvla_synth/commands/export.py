"""``airvla-synth export``: the trajectories stage's accepted episodes rendered, composited and
written as the LeRobot dataset ``<work>/dataset`` (no new flights; run ``airvla-synth
trajectories`` first). The same path as ``run``, resumable, over ``--workers`` processes."""

from __future__ import annotations

from airvla_synth.commands.run import add_workers_argument, checked_workers, summary_line
from airvla_synth.stages.episodes import require_trajectories
from airvla_synth.stages.run import run_pipeline


def add_arguments(parser) -> None:
    add_workers_argument(parser)


def main(config, args) -> str:
    require_trajectories(config)
    return summary_line(run_pipeline(config, workers=checked_workers(args), report=False))
