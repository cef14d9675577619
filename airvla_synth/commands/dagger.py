"""``airvla-synth dagger``: DAgger in the splat (`airvla_synth.stages.dagger`) -> ``<work>/dagger/round_<k>/dataset``
and ``dagger.json`` per round.

    airvla-synth dagger --config gate_left policy=outputs/train/act rounds=2 episodes=20 \\
        dagger.dataset=outputs/gate_left/dataset

``policy=``, ``rounds=`` and ``episodes=`` are short for ``dagger.policy=`` ... (`OVERRIDE_ALIASES`); the flights use
the evaluation's runtime (``evaluate.execution``, ``evaluate.latency_s``, ``evaluate.observation_codec``).
"""

from __future__ import annotations

from airvla_synth.stages.dagger import dagger_stage, one_line

OVERRIDE_ALIASES = {"policy": "dagger.policy", "rounds": "dagger.rounds", "episodes": "dagger.episodes"}
"""``key=value`` overrides this command reads as ``dagger.<key>=value``."""


def add_arguments(parser) -> None:
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def main(config, args) -> str:
    return one_line(dagger_stage(config, progress=not getattr(args, "no_progress", False)))
