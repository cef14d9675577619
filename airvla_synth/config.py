"""Typed, layered configuration.

Layers, later wins: ``configs/default.yaml`` <- the ``--config`` file (``configs/<name>.yaml``
or any path) <- ``key=value`` arguments (dotted keys, YAML values). Every default lives in
``configs/default.yaml`` and nowhere else: the dataclasses below declare types and ranges
only. Unknown keys, wrong types and out-of-range values raise `InputError` naming the
file (or "command line") and the dotted field.

Section schemas live beside the stage that uses them (``dynamics/config.py`` ...) and
are composed into `Config` here.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import yaml

from airvla_synth.config_fields import bounded
from airvla_synth.errors import InputError

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "configs"
SCENES_DIR = REPO_ROOT / "scenes"
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"
COMMAND_LINE = "command line"


# ----------------------------------------------------------------------------- parsing
def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, where: str, source: str) -> Any:
    """Check and convert one YAML value to type ``tp``; raise InputError naming source/where."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where, source)
            except InputError as exc:
                errors.append(exc)
        raise errors[0] if len(errors) == 1 else InputError(
            f"expected {_type_name(tp)}, got {value!r}", source, where)
    if origin is Literal:
        if value not in get_args(tp):
            choices = ", ".join(repr(a) for a in get_args(tp))
            raise InputError(f"must be one of {choices}, got {value!r}", source, where)
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise InputError(f"expected a list, got {value!r}", source, where)
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise InputError(f"expected {len(args)} values, got {len(value)}", source, where)
            pairs = enumerate(zip(value, args, strict=True))
            return tuple(_convert(v, a, f"{where}[{i}]", source) for i, (v, a) in pairs)
        item = args[0] if args else Any
        out = [_convert(v, item, f"{where}[{i}]", source) for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise InputError(f"expected a mapping, got {value!r}", source, where)
        kt, vt = get_args(tp) or (Any, Any)
        return {_convert(k, kt, where, source): _convert(v, vt, f"{where}.{k}", source) for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise InputError(f"expected a mapping for {_type_name(tp)}, got {value!r}", source, where)
        return _build(tp, value, {}, where, source)
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(f"expected true/false, got {value!r}", source, where)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"expected an integer, got {value!r}", source, where)
        return value
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads 1e-4 (no dot) as a string; accept what Python reads as a number
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"expected a number, got {value!r}", source, where)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise InputError(f"expected a string, got {value!r}", source, where)
        return value
    if isinstance(tp, type):
        if not isinstance(value, tp):
            raise InputError(f"expected {_type_name(tp)}, got {value!r}", source, where)
        return value
    raise TypeError(f"unsupported config type {tp!r} at {where}")


def _check_range(value: Any, meta: typing.Mapping[str, Any], where: str, source: str) -> None:
    length = meta.get("length")
    if length is not None and isinstance(value, (list, tuple)) and len(value) != length:
        raise InputError(f"expected {length} values, got {len(value)}", source, where)
    items = value if isinstance(value, (list, tuple)) else [value]
    for v in items:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        for key, ok, text in (("ge", lambda a, b: a >= b, ">="), ("gt", lambda a, b: a > b, ">"),
                              ("le", lambda a, b: a <= b, "<="), ("lt", lambda a, b: a < b, "<")):
            bound = meta.get(key)
            if bound is not None and not ok(v, bound):
                raise InputError(f"must be {text} {bound}, got {v!r}", source, where)


def _build(cls: type, data: dict, origins: dict[str, str], prefix: str, default_source: str) -> Any:
    """Instantiate dataclass ``cls`` from ``data``; ``origins`` maps dotted keys to source files."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}

    def source_of(key: str) -> str:
        # the most specific origin recorded for this key or one of its parents
        k = key
        while k:
            if k in origins:
                return origins[k]
            k = k.rpartition(".")[0]
        return default_source

    for key in data:
        if key not in fields:
            dotted = f"{prefix}.{key}" if prefix else str(key)
            known = ", ".join(sorted(fields))
            raise InputError(f"unknown key (known keys: {known})", source_of(dotted), dotted)
    kwargs = {}
    for name, f in fields.items():
        dotted = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise InputError("missing required key", source_of(prefix) if prefix else default_source, dotted)
        tp = hints[name]
        value = data[name]
        src = source_of(dotted)
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            kwargs[name] = _build(tp, value, origins, dotted, src)
            continue
        converted = _convert(value, tp, dotted, src)
        _check_range(converted, f.metadata, dotted, src)
        kwargs[name] = converted
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        # validate(where) may raise InputError(msg, *where("field")): the file and dotted name
        validate(lambda name: (source_of(f"{prefix}.{name}" if prefix else name),
                               f"{prefix}.{name}" if prefix else name))
    return obj


def build_dataclass(cls: type, data: dict, source: str | Path, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from a plain mapping read from ``source`` (for error messages)."""
    return _build(cls, data, {}, prefix, str(source))


def read_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; a missing file or a YAML error raises InputError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise InputError(f"invalid YAML: {exc}", path) from exc
    if not isinstance(data, dict):
        raise InputError("expected a mapping at the top level", path)
    return data


def _merge(base: dict, layer: dict, origins: dict[str, str], source: str, prefix: str = "") -> dict:
    out = dict(base)
    for key, value in layer.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value, origins, source, dotted)
        else:
            out[key] = value
            origins[dotted] = source
            for k in [k for k in origins if k.startswith(dotted + ".")]:
                origins[k] = source
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """``a.b=value`` -> ("a.b", YAML-parsed value)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise InputError(f"expected key=value, got {text!r}", COMMAND_LINE)
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise InputError(f"cannot parse value {raw!r}: {exc}", COMMAND_LINE, key) from exc
    return key.strip(), value


def _nest(dotted: str, value: Any) -> dict:
    out: Any = value
    for part in reversed(dotted.split(".")):
        out = {part: out}
    return out


def resolve_config_path(config: str | Path | None) -> Path | None:
    """A ``--config`` argument: a path, or a name under ``configs/`` (``gate_left``)."""
    if config is None:
        return None
    path = Path(config)
    if path.is_file():
        return path
    named = CONFIG_DIR / f"{config}.yaml"
    if named.is_file():
        return named
    raise InputError("config file not found", path)


# ----------------------------------------------------------------------------- the root config
from airvla_synth.compositing.config import CompositingConfig  # noqa: E402
from airvla_synth.dynamics.config import MPCConfig, ReferenceConfig, SimulationConfig, VehicleConfig  # noqa: E402
from airvla_synth.export.config import ExportConfig  # noqa: E402
from airvla_synth.pipeline.config import BatchConfig  # noqa: E402
from airvla_synth.randomize.config import RandomizeConfig  # noqa: E402
from airvla_synth.scene.config import ColmapConfig, RenderConfig, TrainConfig, WalkthroughConfig  # noqa: E402


@dataclass(frozen=True)
class Config:
    """Everything a run needs. Defaults: ``configs/default.yaml``."""

    scene: str
    """Folder name under ``scenes/``."""
    seed: int = bounded(ge=0)
    """Run seed; episode k draws from numpy Generator seeded by (seed, k)."""
    episodes: int = bounded(ge=1)
    """Number of accepted episodes to produce."""
    work_dir: str | None
    """Output folder; null -> ``outputs/<scene>``."""
    resolution: int = bounded(ge=16, le=4096)
    """Square render and dataset image size, px."""
    splat: str | None
    """A PLY path that replaces the scene's splat source."""
    capture: str | None
    """A folder with ``images/`` (+ optional ``mocap.csv``) that replaces the scene's capture."""
    fps: int = bounded(ge=1, le=120)
    """Dataset frame rate, Hz."""
    control_hz: int = bounded(ge=1, le=1000)
    """Simulation / MPC rate, Hz; a multiple of ``fps``."""
    render: RenderConfig
    walkthrough: WalkthroughConfig
    colmap: ColmapConfig
    train: TrainConfig
    vehicle: VehicleConfig
    reference: ReferenceConfig
    mpc: MPCConfig
    simulation: SimulationConfig
    randomize: RandomizeConfig
    compositing: CompositingConfig
    export: ExportConfig
    batch: BatchConfig
    sources: tuple[str, ...] = ()
    """Files the config was layered from (for the report)."""

    def validate(self, where) -> None:
        if self.control_hz % self.fps:
            raise InputError(f"control_hz ({self.control_hz}) must be a multiple of fps ({self.fps})",
                             *where("fps"))

    @property
    def work_path(self) -> Path:
        """The run's output folder."""
        return Path(self.work_dir) if self.work_dir else Path("outputs") / self.scene

    @property
    def scene_dir(self) -> Path:
        return SCENES_DIR / self.scene

    def replace(self, **changes: Any) -> Config:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("sources", None)
        return d


def load_config(config: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Config:
    """Layer default.yaml <- ``config`` <- ``key=value`` overrides into a checked `Config`."""
    origins: dict[str, str] = {}
    merged = _merge({}, read_yaml(DEFAULT_CONFIG), origins, str(DEFAULT_CONFIG))
    sources = [str(DEFAULT_CONFIG)]
    path = resolve_config_path(config)
    if path is not None:
        merged = _merge(merged, read_yaml(path), origins, str(path))
        sources.append(str(path))
    for text in overrides:
        key, value = parse_override(text)
        merged = _merge(merged, _nest(key, value), origins, COMMAND_LINE)
    if overrides:
        sources.append(COMMAND_LINE)
    cfg = _build(Config, merged, origins, "", str(path or DEFAULT_CONFIG))
    if not (SCENES_DIR / cfg.scene / "scene.yaml").is_file():
        known = ", ".join(sorted(p.name for p in SCENES_DIR.iterdir() if (p / "scene.yaml").is_file()))
        raise InputError(f"unknown scene {cfg.scene!r} (scenes: {known})", origins.get("scene", str(DEFAULT_CONFIG)),
                         "scene")
    return dataclasses.replace(cfg, sources=tuple(sources))
