"""``airvla-synth evaluate``: fly a policy closed loop in the run's splat from held-out starts
(`airvla_synth.stages.evaluate`) -> ``<work>/eval/<name>/eval.json``, ``paths.png``, ``videos/``.

    airvla-synth evaluate --config ci_tiny policy=oracle episodes=20
    airvla-synth evaluate --config gate_left policy=outputs/train/act/checkpoints/last/pretrained_model
    airvla-synth evaluate scenes=gate_left,gate_right work_dir=outputs/train_set policy=outputs/train/act

``policy=``, ``episodes=``, ``name=`` and ``scenes=`` are short for ``evaluate.policy=`` ... (`OVERRIDE_ALIASES`;
``scenes=gate_left,gate_right`` flies the policy in each scene); ``seed=``
is the run's seed, whose randomizer attempts ``evaluate.first_attempt``, ... are the starts.
"""

from __future__ import annotations

from airvla_synth.stages.evaluate import evaluate_stage, one_line

OVERRIDE_ALIASES = {"policy": "evaluate.policy", "episodes": "evaluate.episodes", "name": "evaluate.name",
                    "scenes": "evaluate.scenes"}
"""``key=value`` overrides this command reads as ``evaluate.<key>=value``."""


def add_arguments(parser) -> None:
    parser.add_argument("--force", action="store_true", help="fly again even when nothing changed")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(config, args) -> str:
    result = evaluate_stage(config, force=getattr(args, "force", False),
                            progress=not getattr(args, "no_progress", False))
    return one_line(result)
