"""Several scenes from one config: the per-scene configs that ``evaluate scenes=...`` and ``train-set`` use.

`scene_configs(config, names, base)` gives, per scene name (or folder, resolved like ``scene``), the run's
config with that ``scene`` and the work folder ``<base>/<scene folder name>`` (None base: each scene's default,
``outputs/<scene>``). Everything else (seed, resolution, every section) is the run's, so the scenes differ in
their room, course and task texts alone.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from airvla_synth.errors import InputError
from airvla_synth.scene.spec import find_scene


def scene_names(text: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """A comma-separated string (``gate_left,gate_right``) or a sequence of names, as a tuple."""
    items = text.split(",") if isinstance(text, str) else list(text)
    return tuple(s.strip() for s in items if str(s).strip())


def scene_configs(config, names, base: str | Path | None, field: str) -> list:
    """One config per scene of ``names`` (module docstring); InputError naming ``field`` for an unknown scene or
    an empty list."""
    names = scene_names(names)
    if not names:
        raise InputError("expected at least one scene (e.g. gate_left,gate_right)", None, field)
    out = []
    for name in names:
        scene = find_scene(name)
        if scene is None:
            raise InputError(f"unknown scene {name!r} (no scene.yaml under scenes/{name} nor at {name})", None, field)
        work = str(Path(base) / Path(scene).name) if base is not None else None
        out.append(dataclasses.replace(config, scene=scene, work_dir=work))
    return out
