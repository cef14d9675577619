"""Every key of ``configs/default.yaml`` has its line in ``docs/configuration.md`` (and the page documents no key
that is gone), and every key is read by some code of the package.

"Read" is decided from the source with `ast`, without running anything: a key is a field of a typed section
(`airvla_synth.config.Config` and the section dataclasses it composes), and it is read when some code in
``airvla_synth/`` or the env plugin, outside the sections' own ``validate`` methods, reads that field as an
attribute of that section: ``config.train.threads``, ``cfg.threads`` with ``cfg: TrainConfig`` a parameter, or
``cc.backend`` after ``cc = config.compositing``. A field name that no other key has may be read from anything
(``x.qp_iter_max``); a section's own method (not ``validate``) reads its fields as ``self.<field>``. A key only
digested (``dataclasses.asdict(config.render)`` in a stage's inputs) or only checked is read by nothing.
"""

from __future__ import annotations

import ast
import dataclasses
import re
import typing
from collections import defaultdict
from pathlib import Path

import pytest

from airvla_synth.config import DEFAULT_CONFIG, Config
from airvla_synth.typed_yaml import read_yaml

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "configuration.md"
SOURCES = (REPO / "airvla_synth", REPO / "plugins" / "lerobot_env_airvla" / "lerobot_env_airvla")
DOC_KEY = re.compile(r"^\| `([a-z0-9_.]+)` \|", re.MULTILINE)
"""A key's line in docs/configuration.md: a table row whose first cell is the dotted key in backticks."""


def config_keys(cls: type = Config, data: dict | None = None, prefix: str = "") -> dict[str, tuple[str, ...]]:
    """Dotted key of every leaf of ``data`` (default.yaml) -> its path of field names. A field whose type is a
    dataclass is a section (recursed into); any other field is one key, whatever its value (a mapping such as
    ``export.keys`` included)."""
    data = read_yaml(DEFAULT_CONFIG) if data is None else data
    hints = typing.get_type_hints(cls)
    out: dict[str, tuple[str, ...]] = {}
    for name, value in data.items():
        dotted = f"{prefix}{name}"
        tp = hints[name]
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            for key, path in config_keys(tp, value, dotted + ".").items():
                out[key] = (name, *path)
        else:
            out[dotted] = (name,)
    return out


def documented_keys(text: str) -> set[str]:
    return set(DOC_KEY.findall(text))


ROOT = ""
"""The section name of the root config's own keys (``seed``, ``resolution``, ...)."""


def section_classes(cls: type = Config, name: str = ROOT) -> dict[str, str]:
    """Class name of every section dataclass (``ColmapConfig``) -> its key (``colmap``; nested: ``weights``)."""
    out = {cls.__name__: name}
    for field, tp in typing.get_type_hints(cls).items():
        if dataclasses.is_dataclass(tp):
            out.update(section_classes(tp, field))
    return out


def _annotation_names(node: ast.expr | None) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)} | {
        n.value for n in ast.walk(node) if isinstance(n, ast.Constant) and isinstance(n.value, str)} if node else set()


def attribute_reads(sources=SOURCES, classes: dict[str, str] | None = None) -> set[tuple[str, str]]:
    """(section key, field) of every attribute read ``x.<field>`` in the sources, outside ``validate`` methods. The
    section is the one the receiver names: ``config.train.threads`` -> ``train``; a name bound in the function to
    a section (a parameter annotated ``cfg: TrainConfig``, or ``cc = config.compositing``) -> that section;
    anything else (``config.seed``, ``self.x``) -> `ROOT`."""
    classes = section_classes() if classes is None else classes
    sections = set(classes.values()) - {ROOT}
    reads: set[tuple[str, str]] = set()
    for root in sources:
        for path in sorted(root.rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            scopes = [tree, *(f for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)))]
            methods = {id(f): classes[c.name] for c in ast.walk(tree)
                       if isinstance(c, ast.ClassDef) and c.name in classes
                       for f in c.body if isinstance(f, ast.FunctionDef) and f.args.args}
            for scope in scopes:
                if getattr(scope, "name", None) == "validate":
                    continue
                bound: dict[str, str] = {}
                if id(scope) in methods:  # a section's own method (a property such as image_size): self is it
                    bound[scope.args.args[0].arg] = methods[id(scope)]
                if not isinstance(scope, ast.Module):
                    for arg in [*scope.args.posonlyargs, *scope.args.args, *scope.args.kwonlyargs]:
                        named = [classes[n] for n in _annotation_names(arg.annotation) if n in classes]
                        if named:
                            bound[arg.arg] = named[0]
                body = [n for stmt in scope.body for n in ast.walk(stmt)]
                for node in body:
                    if (isinstance(node, ast.Assign) and len(node.targets) == 1
                            and isinstance(node.targets[0], ast.Name)
                            and isinstance(node.value, ast.Attribute) and node.value.attr in sections):
                        bound[node.targets[0].id] = node.value.attr
                for node in body:
                    if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load):
                        receiver = node.value
                        if isinstance(receiver, ast.Attribute):
                            owner = receiver.attr if receiver.attr in sections else ROOT
                        elif isinstance(receiver, ast.Name):
                            owner = bound.get(receiver.id, ROOT)
                        else:
                            owner = ROOT
                        reads.add((owner, node.attr))
    return reads


def unread_keys(keys: dict[str, tuple[str, ...]], reads: set[tuple[str, str]]) -> list[str]:
    """The keys no code reads: a key is read when its field is read from its section (`attribute_reads`), or,
    for a field name no other key has, read as an attribute of anything."""
    count = defaultdict(int)
    for path in keys.values():
        count[path[-1]] += 1
    any_read = {field for _, field in reads}
    unread = []
    for key, path in keys.items():
        field, section = path[-1], (path[-2] if len(path) > 1 else ROOT)
        if (section, field) in reads or (count[field] == 1 and field in any_read):
            continue
        unread.append(key)
    return sorted(unread)


def test_every_key_of_default_yaml_has_a_line_in_configuration_md():
    keys = set(config_keys())
    documented = documented_keys(DOC.read_text())
    assert len(keys) > 150  # the walk found the sections
    assert not sorted(keys - documented), f"keys of {DEFAULT_CONFIG} without a line in {DOC}"
    assert not sorted(documented - keys), f"lines of {DOC} for keys {DEFAULT_CONFIG} does not have"


def test_every_key_of_default_yaml_is_read_by_the_package():
    assert unread_keys(config_keys(), attribute_reads()) == []


def _planted() -> tuple[type, dict]:
    """A root config class and default.yaml's values with a key ``render.planted_knob`` added (its field in the
    render section, its value in the yaml), as a new key is added: what the two tests above must catch."""
    from airvla_synth.render.config import RenderConfig

    render = dataclasses.make_dataclass("RenderConfig", [*typing.get_type_hints(RenderConfig).items(),
                                                         ("planted_knob", int)], frozen=True)
    root = dataclasses.make_dataclass("Config", [(name, render if name == "render" else tp)
                                                 for name, tp in typing.get_type_hints(Config).items()], frozen=True)
    data = read_yaml(DEFAULT_CONFIG)
    data["render"]["planted_knob"] = 3
    return root, data


@pytest.mark.parametrize("half", ["documented", "read"])
def test_a_planted_key_fails_both_halves(tmp_path, half):
    keys = config_keys(*_planted())
    assert keys["render.planted_knob"] == ("render", "planted_knob")
    if half == "documented":
        assert "render.planted_knob" not in documented_keys(DOC.read_text())
        assert "render.planted_knob" in documented_keys("| `render.planted_knob` | a knob |\n")
    else:
        reads = attribute_reads()
        assert "render.planted_knob" in unread_keys(keys, reads)
        module = tmp_path / "pkg" / "reader.py"  # once some code reads it, it is read
        module.parent.mkdir()
        module.write_text("def f(cfg: RenderConfig):\n    return cfg.planted_knob\n")
        assert "render.planted_knob" not in unread_keys(keys, reads | attribute_reads([module.parent]))
