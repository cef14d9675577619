"""The vocabulary of state and action dimensions: a dataset's per-dimension names -> what each one holds.

A dimension holds one *quantity*:

- ``x``, ``y``, ``z``: world position, m;
- ``roll``, ``pitch``, ``yaw``: ZYX Euler angles of the attitude q_WB, rad (`geometry.euler_zyx_from_quat`);
- ``gripper``: the gripper (aperture in a state; in an action the command of a "delta" action, the
  next aperture of an "absolute" one);
- ``pad``: always 0.

A name is read case-insensitively as: an entry of ``export.names`` (dataset name -> quantity, for
names of the user's own), the quantity itself, an alias (`ALIASES`), a padding name (``pad``,
``padding``, ``unused``, ``zero``, optionally followed by ``_N`` or ``N``), or a motion quantity with a
difference prefix (``dx``, ``d_yaw``, ``delta_z``: an action's meaning is set apart, by
``export.action``). Each quantity but ``pad`` appears at most once in a vector.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from airvla_synth.errors import InputError

MOTION = ("x", "y", "z", "roll", "pitch", "yaw")
"""Quantities of the flown pose."""
ANGLES = ("roll", "pitch", "yaw")
"""Motion quantities that are angles (differences are wrapped into [-pi, pi))."""
QUANTITIES = (*MOTION, "gripper", "pad")
ALIASES = {
    "heading": "yaw", "psi": "yaw", "phi": "roll", "theta": "pitch",
    "aperture": "gripper", "gripper_aperture": "gripper", "gripper_command": "gripper", "gripper_state": "gripper",
    "gripper_position": "gripper", "gripper_pos": "gripper", "gripper_open": "gripper", "grip": "gripper",
    "claw": "gripper",
}
"""Other names of a quantity (lower case)."""
_PAD = re.compile(r"^(pad|padding|unused|zero)(_?\d+)?$")
_DIFFERENCE = re.compile(r"^(delta_|delta|d_|d)(.+)$")


def quantity_of(name: str, names: Mapping[str, str] | None = None) -> str | None:
    """The quantity dimension ``name`` holds, or None when the vocabulary does not know it.
    ``names``: the user's mapping (dataset name -> quantity), looked up first (exact, then lower case)."""
    names = dict(names or {})
    lowered = {str(k).lower(): v for k, v in names.items()}
    if name in names:
        return names[name]
    key = str(name).strip().lower()
    if key in lowered:
        return lowered[key]
    if key in QUANTITIES:
        return key
    if key in ALIASES:
        return ALIASES[key]
    if _PAD.match(key):
        return "pad"
    m = _DIFFERENCE.match(key)
    if m:
        base = ALIASES.get(m.group(2), m.group(2))
        if base in MOTION:
            return base
    return None


def map_names(names: Sequence[str], user_names: Mapping[str, str] | None, what: str,
              path: str | Path | None, field: str) -> tuple[str, ...]:
    """The quantity of every dimension name of vector ``what`` (e.g. "observation.state").

    Raises InputError (``path``, ``field``) listing every name the vocabulary cannot map, or the
    quantities that appear twice."""
    quantities = [quantity_of(n, user_names) for n in names]
    unknown = [n for n, q in zip(names, quantities, strict=True) if q is None]
    if unknown:
        raise InputError(
            f"{what}: cannot map the dimension names {unknown} to the vocabulary ({', '.join(QUANTITIES)}; "
            f"aliases {', '.join(sorted(ALIASES))}; d<x> / delta_<x> for differences); say what each holds with "
            f"export.names: {{<name>: <{'|'.join(QUANTITIES)}>}}", path, field)
    seen: dict[str, list[str]] = {}
    for n, q in zip(names, quantities, strict=True):
        if q != "pad":
            seen.setdefault(q, []).append(n)
    twice = {q: ns for q, ns in seen.items() if len(ns) > 1}
    if twice:
        raise InputError(f"{what}: dimensions {twice} hold the same quantity; a quantity may appear once "
                         f"(map one of them elsewhere with export.names)", path, field)
    return tuple(quantities)
