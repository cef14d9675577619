"""YAML -> checked, typed dataclasses: the loader every config section and scene spec is built with.

`read_yaml` reads a mapping (a missing file or a YAML error names the file); `build_dataclass`
builds a dataclass from a mapping, converting and checking every value against the field's type
hint and its `bounded` range; `merge_layers` / `parse_override` layer mappings and ``key=value``
overrides while remembering which file each key came from, so that an `InputError` names the file
(or "command line") and the dotted field. Nothing here knows a particular section: the root
`airvla_synth.config.Config` and `airvla_synth.scene.spec.SceneSpec` are built with it.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import yaml

from airvla_synth.errors import InputError

COMMAND_LINE = "command line"


def bounded(*, ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None, length: int | None = None,
            convert: typing.Callable[[Any], Any] | None = None) -> Any:
    """A dataclass field (no default) with a numeric range and/or a fixed sequence length.

    Ranges apply to a number, or to every element of a list of numbers. ``convert(value) -> value``
    checks (and may normalize) the YAML value first; its ValueError becomes an InputError naming the
    file and field.
    """
    return field(metadata={"ge": ge, "gt": gt, "le": le, "lt": lt, "length": length, "convert": convert})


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
        return build_checked(tp, value, {}, where, source)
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


def build_checked(cls: type, data: dict, origins: dict[str, str], prefix: str, default_source: str) -> Any:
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
            kwargs[name] = build_checked(tp, value, origins, dotted, src)
            continue
        convert = f.metadata.get("convert")
        if convert is not None:
            try:
                value = convert(value)
            except ValueError as exc:
                raise InputError(str(exc), src, dotted) from None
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
    return build_checked(cls, data, {}, prefix, str(source))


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


def merge_layers(base: dict, layer: dict, origins: dict[str, str], source: str, prefix: str = "") -> dict:
    out = dict(base)
    for key, value in layer.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_layers(out[key], value, origins, source, dotted)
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


def nest_key(dotted: str, value: Any) -> dict:
    out: Any = value
    for part in reversed(dotted.split(".")):
        out = {part: out}
    return out
