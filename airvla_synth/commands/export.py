"""``airvla-synth export``: the trajectories stage's accepted episodes rendered, composited and
written as the LeRobot dataset ``<work>/dataset`` (no new flights; run ``airvla-synth
trajectories`` first). The same path as ``run``, resumable, over ``--workers`` processes."""

from __future__ import annotations


def add_arguments(parser) -> None:
    parser.add_argument("--workers", type=int, default=None, help="local worker processes (default: batch.workers)")


def main(config, args) -> str:
    from airvla_synth.artifacts import is_fresh
    from airvla_synth.commands.run import summary_line
    from airvla_synth.errors import InputError
    from airvla_synth.randomize.synthesize import STAGE_DIR, stage_digest
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.stages.run import run_pipeline

    stage = config.work_path / STAGE_DIR
    if not is_fresh(stage, stage_digest(config, load_scene(config.scene_dir))):
        raise InputError("no up-to-date trajectories for this config: run `airvla-synth trajectories` first "
                         "(or `airvla-synth run` for every stage)", stage)
    result = run_pipeline(config, workers=getattr(args, "workers", None), report=False)
    return summary_line(result)
