"""``airvla-synth seeds``: the seed flights read, cleaned, cut and fitted, drawn over the scene.

Writes ``<work>/seeds/`` (seeds.png, seeds.json, stage.json; skipped when its inputs are unchanged) and
prints one line per seed flight: samples, duration, the gaps and outliers fixed, the segment kept, the
reference's largest deviation from the seed path, the re-timing.
"""

from __future__ import annotations

from airvla_synth.stages.seeds import one_line, seed_lines, seeds_stage


def add_arguments(parser) -> None:
    parser.add_argument("--force", action="store_true", help="rerun even when the inputs are unchanged")


def main(config, args) -> str:
    result = seeds_stage(config, force=getattr(args, "force", False))
    for line in seed_lines(result):
        print(line)
    return f"{one_line(result)} -> {result.path}"
