"""``airvla-synth render``: the rig's cameras along the scene's course -> ``<work>/filmstrip.png``
(`airvla_synth.stages.preview`): external (drone drawn in), forward and downward camera at
``resolution`` with ``render.backend``, ``--poses`` columns from the start to the after-gate point."""

from __future__ import annotations

from airvla_synth.errors import InputError
from airvla_synth.stages.preview import preview_stage

DEFAULT_POSES = 6


def add_arguments(parser) -> None:
    parser.add_argument("--poses", type=int, default=DEFAULT_POSES, help="columns of the filmstrip (poses on the path)")


def main(config, args) -> str:
    n = int(getattr(args, "poses", DEFAULT_POSES))
    if n < 1:
        raise InputError("--poses must be at least 1", None, "--poses")
    try:
        _, line = preview_stage(config, n)
    except RuntimeError as exc:  # gsplat asked for on a machine without it / without CUDA
        raise InputError(str(exc), None, "render.backend") from exc
    return line
