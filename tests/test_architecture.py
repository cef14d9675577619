"""The package's structure, read from its source with ``ast`` (this file's own reader, independent of
the package's code digest):

- no import cycle between the package's modules, counting module-level *and* function-level
  imports (an import inside a function is a dependency all the same);
- an import inside a function is only for a heavy or optional third-party dependency (or a package
  module whose own module-level imports pull one in), and says why with a ``# lazy: <reason>`` comment;
- library packages never import the stages, the commands or the root config.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "airvla_synth"
HEAVY = {"torch", "gsplat", "ray", "segment_anything", "lerobot", "matplotlib", "av", "datasets", "pandas",
         "pycolmap", "torchvision", "gymnasium", "numba"}
"""Third-party packages slow to import or optional: the only ones a function may import."""
TOP_LAYERS = ("airvla_synth.stages", "airvla_synth.commands", "airvla_synth.cli", "airvla_synth.config")
"""What library code must not import: orchestration and the root config sit above it."""


def module_files() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        rel = path.relative_to(PACKAGE_DIR.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = module_files()


def resolve(name: str) -> str | None:
    """The package module an imported dotted name refers to (the longest existing prefix)."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        candidate = ".".join(parts[:k])
        if candidate in MODULES:
            return candidate
    return None


def imports_of(module: str) -> list[tuple[str, bool, int, str]]:
    """(imported name, inside a function?, line, source line) for every import of ``module``."""
    path = MODULES[module]
    source = path.read_text()
    lines = source.splitlines()
    tree = ast.parse(source)
    found = []

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for a in child.names:
                    found.append((a.name, in_function, child.lineno, lines[child.lineno - 1]))
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                    base = ".".join(anchor[:len(anchor) - child.level + 1] + ([base] if base else []))
                for a in child.names:
                    found.append((f"{base}.{a.name}" if resolve(f"{base}.{a.name}") not in (None, resolve(base))
                                  else base, in_function, child.lineno, lines[child.lineno - 1]))
            visit(child, nested)

    visit(tree, False)
    return found


def graph() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {m: set() for m in MODULES}
    for m in MODULES:
        for name, _, _, _ in imports_of(m):
            target = resolve(name)
            if target is not None and target != m:
                out[m].add(target)
    return out


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            strong(v)
    return out


def heavy_at_module_level(module: str, seen: set[str] | None = None) -> set[str]:
    """Heavy third-party packages ``module`` pulls in at import time (through package modules too)."""
    seen = set() if seen is None else seen
    if module in seen:
        return set()
    seen.add(module)
    out = set()
    for name, in_function, _, _ in imports_of(module):
        if in_function:
            continue
        top = name.split(".")[0]
        if top in HEAVY:
            out.add(top)
        target = resolve(name)
        if target is not None and target != module:
            out |= heavy_at_module_level(target, seen)
    return out


def test_the_reader_sees_the_package():
    assert len(MODULES) > 40 and "airvla_synth.render.api" in MODULES and "airvla_synth.stages.run" in MODULES
    g = graph()
    assert "airvla_synth.render.model" in g["airvla_synth.render.cpu"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycles():
    found = cycles(graph())
    assert not found, "import cycles (module- or function-level imports):\n" + "\n".join(" -> ".join(c) for c in found)


def test_function_level_imports_are_heavy_or_optional_and_say_why():
    bad = []
    for m in MODULES:
        for name, in_function, line, text in imports_of(m):
            if not in_function:
                continue
            where = f"{MODULES[m].relative_to(PACKAGE_DIR.parent)}:{line}: {text.strip()}"
            if "# lazy:" not in text:
                bad.append(f"{where}  (no '# lazy: <reason>' comment)")
                continue
            top = name.split(".")[0]
            target = resolve(name)
            if target is not None:
                if not heavy_at_module_level(target):
                    bad.append(f"{where}  ({target} pulls in no heavy dependency: import it at module level)")
            elif top not in HEAVY:
                bad.append(f"{where}  ({top} is not a heavy or optional dependency: import it at module level)")
    assert not bad, "function-level imports:\n" + "\n".join(bad)


def test_library_does_not_import_stages_commands_or_the_root_config():
    g = graph()
    bad = [f"{m} -> {t}" for m, targets in g.items() if not m.startswith(TOP_LAYERS)
           for t in targets if t.startswith(TOP_LAYERS)]
    assert not bad, "library modules importing orchestration:\n" + "\n".join(sorted(bad))
