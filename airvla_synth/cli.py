"""The ``airvla-synth`` command line: one subcommand per stage, and ``run`` for all.

Every subcommand takes ``--config`` (a path or a name under configs/) and ``key=value``
overrides, prints one summary line, and exits 0 on success, 2 on bad input (the message
names the file and field), 1 on an internal failure.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
import traceback

from airvla_synth import __version__
from airvla_synth.config import load_config
from airvla_synth.errors import InputError

# name -> (module under airvla_synth.commands, one-line help). Each module defines
# ``main(config, args) -> str`` (the summary line), optionally ``add_arguments(parser)`` and
# ``OVERRIDE_ALIASES`` ({"policy": "evaluate.policy"}: short override keys of that command), or, for a
# command with sub-commands, ``add_subcommands(parser, add_common)`` (``add_common(p)`` gives a
# sub-command parser ``--config`` and the ``key=value`` overrides).
COMMANDS: dict[str, tuple[str, str]] = {
    "capture": ("capture", "render a simulated walk-through capture (images + mocap.csv) of the scene"),
    "colmap": ("colmap", "COLMAP pose recovery of the capture and metric Sim3 alignment to mocap"),
    "train": ("train", "train (or import) the scene's Gaussian splat"),
    "seeds": ("seeds", "seed flights (mocap CSVs, LeRobot episodes) cleaned and fitted -> seeds.png, seeds.json"),
    "trajectories": ("trajectories", "randomized episode plans flown by the MPC; accepted/rejected rollouts"),
    "render": ("render", "render the three cameras along the scene's nominal course -> filmstrip.png"),
    "gripper-library": ("gripper_library", "segment the gripper in downward frames and build its library"),
    "export": ("export", "write the rendered episodes as a LeRobot dataset"),
    "run": ("run", "all stages end to end (batch over processes or Ray, resumable)"),
    "merge": ("merge", "merge a (real) LeRobot dataset and a synthetic one into one training set"),
    "train-set": ("train_set", "run several scenes and merge their datasets into one training set"),
    "evaluate": ("evaluate", "fly a policy (oracle | hover | LeRobot checkpoint) closed loop in the splat"),
    "dagger": ("dagger", "DAgger in the splat: fly a policy, label its states with the expert, merge, retrain"),
    "scene": ("scene", "author a scene from your room: scene init (write scene.yaml), scene check (against the splat), "
                       "scene edit (move an object in the splat)"),
}


def _limit_thread_spin() -> None:
    # torch's and numba's OpenMP pools spin against each other unless told to sleep.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ.setdefault("KMP_BLOCKTIME", "0")


def expand_aliases(overrides: list[str], aliases: dict[str, str]) -> list[str]:
    """``key=value`` overrides with a command's short keys replaced by the dotted keys they stand for."""
    out = []
    for text in overrides:
        key, sep, value = text.partition("=")
        out.append(f"{aliases[key.strip()]}={value}" if sep and key.strip() in aliases else text)
    return out


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser; only the chosen command's module is imported (for its extra flags)."""
    chosen = next((a for a in argv if a in COMMANDS), None)
    parser = argparse.ArgumentParser(
        prog="airvla-synth",
        description="Synthetic LeRobot episodes for aerial manipulators from Gaussian splats.",
        epilog="Config: configs/default.yaml <- --config <- key=value (dotted keys, e.g. mpc.horizon=40).",
    )
    parser.add_argument("--version", action="version", version=f"airvla-synth {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        mod = importlib.import_module(f"airvla_synth.commands.{module}") if name == chosen else None
        if mod is not None and hasattr(mod, "add_subcommands"):
            mod.add_subcommands(p, _add_common)
            continue
        # a command's own arguments before the overrides, so that its positional arguments come first
        _add_common(p, before_overrides=getattr(mod, "add_arguments", None))
    return parser


def _add_common(p: argparse.ArgumentParser, before_overrides=None) -> None:
    """``--config`` and the ``key=value`` overrides; ``before_overrides(p)`` adds a command's own arguments
    in between."""
    p.set_defaults(_parser=p)  # the parser whose usage this command's errors print
    p.add_argument("--config", default=None,
                   help="config file or name under configs/, or a scene's name or folder with no config of its own "
                        "(that scene with the defaults; default: configs/default.yaml only)")
    if before_overrides is not None:
        before_overrides(p)
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")


def main(argv: list[str] | None = None) -> int:
    _limit_thread_spin()

    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    try:
        # key=value overrides may also follow the options (argparse takes positionals in one run only)
        args, extra = parser.parse_known_args(argv)
        unknown = [a for a in extra if a.startswith("-") or "=" not in a]
        if unknown:  # the subcommand's usage, not the top level's
            getattr(args, "_parser", parser).error(f"unrecognized arguments: {' '.join(unknown)}")
    except SystemExit as exc:  # argparse's --help, --version (0) and usage errors (2)
        return exc.code if isinstance(exc.code, int) else 2
    args.overrides = [*getattr(args, "overrides", []), *extra]
    start = time.perf_counter()
    label = " ".join([args.command, *([args.action] if getattr(args, "action", None) else [])])
    try:
        mod = importlib.import_module(f"airvla_synth.commands.{args._module}")
        config = load_config(args.config, expand_aliases(args.overrides, getattr(mod, "OVERRIDE_ALIASES", {})))
        summary = mod.main(config, args)
    except InputError as exc:
        print(f"airvla-synth {label}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"airvla-synth {label}: interrupted", file=sys.stderr)
        return 130
    except Exception:  # noqa: BLE001 - the CLI's last line of defence: report and exit 1
        traceback.print_exc()
        print(f"airvla-synth {label}: internal error (see traceback above)", file=sys.stderr)
        return 1
    print(f"{label}: {summary} ({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
