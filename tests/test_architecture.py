"""The package's structure, read from its source with ``ast`` (this file's own reader, independent of
the package's code digest):

- no import cycle between the package's modules, counting module-level *and* function-level
  imports (an import inside a function is a dependency all the same);
- an import inside a function is only for a heavy or optional third-party dependency (or a package
  module whose own module-level imports pull one in), and says why with a ``# lazy: <reason>`` comment;
- library packages never import the stages, the commands or the root config;
- no library function takes the root config (`root_config_parameters`: a parameter annotated ``Config``, an
  unannotated ``config`` / ``cfg``, or an unannotated one read for two or more of the root config's attributes);
  the library takes typed sections or values, and the stages unpack the root config.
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


# ----------------------------------------------------------------------------- the root config stays above the library
LIBRARY_EXEMPT = ("airvla_synth.stages", "airvla_synth.commands", "airvla_synth.cli", "airvla_synth.config")
"""Where the root config may be taken: the stages and commands unpack it; cli.py and config.py make it."""
CONFIG_PARAM_NAMES = ("config", "cfg")
TAKES_ROOT_CONFIG_ALLOWED = {
    "airvla_synth.sim.env:AirvlaEnv.__init__":
        "env construction: gymnasium.make(ENV_ID, config=...) and the LeRobot env plugin hand the env a run config; "
        "the constructor unpacks it into the typed sections the episode reads, nothing after it reads the config",
}
"""Library functions that may take the root config, each with its reason."""


def root_config_names() -> set[str]:
    """The attribute names of the root `Config` (its fields and properties), read from config.py's source."""
    tree = ast.parse(MODULES["airvla_synth.config"].read_text())
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Config"]
    names = {n.target.id for n in cls.body if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)}
    names |= {n.name for n in cls.body if isinstance(n, ast.FunctionDef)
              and any(isinstance(d, ast.Name) and d.id == "property" for d in n.decorator_list)}
    return names


ROOT_CONFIG_NAMES = root_config_names()


def _names_root_config(annotation: ast.expr | None) -> bool:
    """The annotation is the root `Config` (a bare or dotted name, or the same as a string)."""
    if annotation is None:
        return False
    if isinstance(annotation, ast.Constant) and isinstance(annotation.value, str):
        try:
            annotation = ast.parse(annotation.value, mode="eval").body
        except SyntaxError:
            return False
    return any((isinstance(n, ast.Name) and n.id == "Config") or (isinstance(n, ast.Attribute) and n.attr == "Config")
               for n in ast.walk(annotation))


def root_config_parameters(module: str, source: str) -> list[tuple[str, str]]:
    """(``module:qualname``, why) for each parameter of a function in ``source`` that takes the root config:

    - annotated with the root ``Config``;
    - or unannotated and named ``config`` / ``cfg`` (a config parameter says which section it is);
    - or unannotated and read for two or more of the root config's own attributes (``p.vehicle``, ``p.mpc``,
      ``p.control_hz``: several sections of one object are the whole config, whatever the parameter's name).
    """
    found = []

    def visit(node, prefix: str):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                qual = f"{module}:{prefix}{child.name}"
                args = child.args
                for a in [*args.posonlyargs, *args.args, *args.kwonlyargs]:
                    if a.arg in ("self", "cls"):
                        continue
                    reads = {n.attr for n in ast.walk(child) if isinstance(n, ast.Attribute)
                             and isinstance(n.value, ast.Name) and n.value.id == a.arg} & ROOT_CONFIG_NAMES
                    if _names_root_config(a.annotation):
                        found.append((qual, f"parameter {a.arg!r} is annotated with the root Config"))
                    elif a.annotation is None and a.arg in CONFIG_PARAM_NAMES:
                        found.append((qual, f"parameter {a.arg!r} has no section type (reads {sorted(reads)})"))
                    elif a.annotation is None and len(reads) >= 2:
                        found.append((qual, f"parameter {a.arg!r} is read for root config attributes {sorted(reads)}"))
                visit(child, f"{prefix}{child.name}.")

    visit(ast.parse(source), "")
    return found


def test_the_root_config_rule_fires_on_a_planted_library_function():
    planted = '''
from airvla_synth.dynamics.config import DynamicsConfig


def fly(x0, config):
    return config.vehicle.mass * config.control_hz


def plan(x0, config: Config, dynamics: DynamicsConfig):
    return dynamics.vehicle, dynamics.mpc


def route(x0, cfg):
    return other(x0, cfg)


class Env:
    def __init__(self, run, n: int):
        self.rate = run.control_hz // run.fps


def typed(x0, dynamics: DynamicsConfig, vehicle_radius: float):
    return dynamics.vehicle, dynamics.mpc, dynamics.control_hz
'''
    found = root_config_parameters("planted", planted)
    assert [q for q, _ in found] == ["planted:fly", "planted:plan", "planted:route", "planted:Env.__init__"], found
    assert "annotated with the root Config" in dict(found)["planted:plan"]
    assert "['control_hz', 'fps']" in dict(found)["planted:Env.__init__"]


def test_library_functions_take_config_sections_not_the_root_config():
    bad, used = [], set()
    for m, path in MODULES.items():
        if m.startswith(LIBRARY_EXEMPT):
            continue
        for qual, why in root_config_parameters(m, path.read_text()):
            if qual in TAKES_ROOT_CONFIG_ALLOWED:
                used.add(qual)
                continue
            bad.append(f"{qual}: {why}")
    assert not bad, ("library functions taking the root config (take its typed sections or plain values; the "
                     "stages unpack the root config):\n" + "\n".join(bad))
    stale = set(TAKES_ROOT_CONFIG_ALLOWED) - used
    assert not stale, f"allow-list entries no longer needed: {sorted(stale)}"
