"""``airvla-synth gripper-library``: segment the gripper in downward frames and build its library.

Frames: ``compositing.frames_dir`` (real frames + apertures.csv) or generated over the scene's
procedural room. Writes ``<work>/gripper_library/`` (library.npz, previews, report.json); skipped
when unchanged. See `airvla_synth.stages.gripper_library`.
"""

from __future__ import annotations

from airvla_synth.stages.gripper_library import gripper_library_stage, summary_line


def add_arguments(parser) -> None:
    parser.add_argument("--force", action="store_true", help="rebuild even if the library is up to date")


def main(config, args) -> str:
    return summary_line(gripper_library_stage(config, force=bool(getattr(args, "force", False)), progress=True))
