"""Stage artifacts: written atomically, and redone exactly when what they depend on changed.

Every stage goes through `run_stage`: it digests the stage's inputs (config sections and other
values, the bytes of input files and folders, and the source of the code the stage runs), skips
the stage when the output folder's ``stage.json`` stamp holds the same digest, and otherwise
builds the output in a hidden sibling folder that replaces the old one only when complete, with
the stamp written last. A resumable stage (the episodes batch) is built in place instead: its
folder is wiped when the digest changed and its build function resumes from what it finds.

The code of a stage is the transitive closure of the package modules its entry modules import
(module-level and function-level imports, read with ``ast``, `code_digest`), so editing a
renderer, the compositor or the dataset schema redoes every stage that runs it, and nothing else.

Files appear under their final name only once complete (`atomic_write_bytes`: a temporary
sibling, then ``os.replace``); hidden ``.<name>.partial-<pid>`` / ``.<name>.old-<pid>`` siblings
left by a killed process are removed by `clean_partials`.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import hashlib
import io
import json
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

STAMP_NAME = "stage.json"
PACKAGE = "airvla_synth"
PACKAGE_DIR = Path(__file__).resolve().parent


# ----------------------------------------------------------------------------- atomic files
def partial_sibling(path: Path) -> Path:
    """The hidden sibling a file or folder is built in before it takes its final name."""
    return path.with_name(f".{path.name}.partial-{os.getpid()}")


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = partial_sibling(path)
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types from numpy arrays/scalars, dataclasses, enums, paths and tuples."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj))
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, sort_keys=False) + "\n")


def atomic_save_npz(path: str | Path, **arrays: np.ndarray) -> Path:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def _owner_alive(path: Path) -> bool:
    """Whether the process whose pid ends ``path``'s name (``...-<pid>``) still runs on this machine."""
    try:
        pid = int(path.name.rsplit("-", 1)[1])
    except (IndexError, ValueError):
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # it exists, owned by someone else
        return True
    return True


def clean_partials(folder: str | Path) -> None:
    """Remove the hidden partial / old siblings (``.<name>.partial-<pid>``, ``.<name>.old-<pid>``)
    that killed processes left in ``folder``; those of a process that still runs (another command
    writing into the same folder now, e.g. two evaluations of one work folder) are left alone."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    for p in folder.glob(".*"):
        if (".partial-" in p.name or ".old-" in p.name) and not _owner_alive(p):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


@contextlib.contextmanager
def staged_directory(final: str | Path, create: bool = True) -> Iterator[Path]:
    """Build a folder at a hidden sibling; on success it replaces ``final`` whole.

    On an exception the partial folder is removed and ``final`` is left as it was.
    ``create=False`` hands out the sibling's path without making it, for writers that
    refuse an existing folder (LeRobot's ``create``/``aggregate``).
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = partial_sibling(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    if create:
        tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = final.with_name(f".{final.name}.old-{os.getpid()}")
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    if old.exists():
        shutil.rmtree(old, ignore_errors=True)


def read_tree(folder: str | Path) -> dict[str, bytes]:
    """Every file under ``folder``: its POSIX path relative to ``folder`` -> its bytes (a folder sent as a
    value, e.g. through Ray's object store; `write_tree` writes it back)."""
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _tree_path(root: Path, relative: str) -> Path:
    """``root / relative``; ValueError for a path that is absolute or climbs out of ``root``."""
    parts = Path(relative).parts
    if not parts or Path(relative).is_absolute() or ".." in parts:
        raise ValueError(f"not a path inside the folder: {relative!r}")
    return root.joinpath(*parts)


def write_tree(folder: str | Path, files: dict[str, bytes]) -> Path:
    """Write ``files`` (relative path -> bytes, as `read_tree` returns them) as the folder ``folder``,
    atomically (`staged_directory`: an existing folder is replaced whole)."""
    with staged_directory(folder) as tmp:
        for relative, data in files.items():
            path = _tree_path(tmp, relative)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
    return Path(folder)


def write_files(folder: str | Path, files: dict[str, bytes]) -> None:
    """Write each of ``files`` (relative path -> bytes) under ``folder`` atomically, one by one."""
    for relative, data in files.items():
        atomic_write_bytes(_tree_path(Path(folder), relative), data)


# ----------------------------------------------------------------------------- digests
def file_digest(path: str | Path) -> str:
    """sha256 of a file's bytes (or, for a folder, of its files' names and bytes in order)."""
    path = Path(path)
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        h.update(str(p.relative_to(path) if path.is_dir() else p.name).encode())
        with open(p, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def inputs_digest(*parts: Any) -> str:
    """A digest of plain values: config sections, scene specs, digests of other things."""
    text = json.dumps(to_jsonable(list(parts)), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def module_path(module: str) -> Path | None:
    """The source file of package module ``module`` (dotted), or None when it is not one."""
    if module != PACKAGE and not module.startswith(PACKAGE + "."):
        return None
    rel = Path(*module.split(".")[1:])
    for candidate in (PACKAGE_DIR / rel / "__init__.py", (PACKAGE_DIR / rel).with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def imported_modules(module: str) -> set[str]:
    """Package modules that ``module`` imports anywhere in its source (module and function level),
    with the package ``__init__`` modules Python runs on the way."""
    path = module_path(module)
    if path is None:
        return set()
    out: set[str] = set()
    is_package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                anchor = module.split(".") if is_package else module.split(".")[:-1]
                anchor = anchor[:len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        for name in names:
            parts = name.split(".")
            for k in range(1, len(parts) + 1):
                prefix = ".".join(parts[:k])
                if module_path(prefix) is not None:
                    out.add(prefix)
    out.discard(module)
    return out


@functools.cache
def code_closure(modules: tuple[str, ...]) -> tuple[str, ...]:
    """``modules`` and every package module they reach through imports, sorted."""
    seen: set[str] = set()
    todo = [m for m in modules if module_path(m) is not None]
    missing = [m for m in modules if module_path(m) is None]
    if missing:
        raise ValueError(f"not modules of {PACKAGE}: {missing}")
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        todo.extend(imported_modules(m) - seen)
    return tuple(sorted(seen))


def code_digest(*modules: str) -> str:
    """sha256 over the source of ``modules`` and of every package module they import, in order:
    the digest of the code a stage runs."""
    h = hashlib.sha256()
    for m in code_closure(tuple(sorted(modules))):
        h.update(m.encode())
        h.update(module_path(m).read_bytes())
    return h.hexdigest()


# ----------------------------------------------------------------------------- stamps
def read_stamp(out_dir: str | Path) -> dict:
    """The ``stage.json`` of a stage folder ({} when missing or unreadable)."""
    try:
        return json.loads((Path(out_dir) / STAMP_NAME).read_text())
    except (OSError, ValueError):
        return {}


def is_fresh(out_dir: str | Path, digest: str) -> bool:
    """True when ``out_dir`` holds a complete stage output made from inputs with ``digest``."""
    stamp = read_stamp(out_dir)
    return stamp.get("inputs") == digest and stamp.get("complete", True) is True


def write_stamp(out_dir: str | Path, digest: str, **info: Any) -> None:
    """Mark ``out_dir`` as made from inputs ``digest`` (write this last)."""
    atomic_write_json(Path(out_dir) / STAMP_NAME, {"inputs": digest, **info})


# ----------------------------------------------------------------------------- the stage helper
@dataclass(frozen=True)
class StageInputs:
    """What a stage's output depends on: ``values`` (config sections, scene spec, seeds: anything
    JSON-able), ``files`` (input files or folders, by content) and ``code`` (the package modules
    the stage runs; their import closure is digested)."""

    values: tuple[Any, ...] = ()
    files: tuple[Path, ...] = ()
    code: tuple[str, ...] = ()

    def digest(self, name: str) -> str:
        return inputs_digest(name, list(self.values), [file_digest(p) for p in self.files],
                             code_digest(*self.code) if self.code else None)


@dataclass(frozen=True)
class StageResult:
    """A stage's output folder ``path``, whether this call ``ran`` the stage (False: unchanged
    inputs, skipped) and its ``summary`` (JSON values the build returned, kept in the stamp)."""

    name: str
    path: Path
    ran: bool
    summary: dict = field(default_factory=dict)


def run_stage(name: str, out_dir: str | Path, inputs: StageInputs, build: Callable[[Path], dict | None],
              force: bool = False, resumable: bool = False, create: bool = True, goal: Any = None) -> StageResult:
    """Run stage ``name`` into ``out_dir`` unless its stamp says ``inputs`` are unchanged.

    ``build(folder) -> summary`` writes the stage's files into ``folder``. Normally that folder is a
    hidden sibling renamed over ``out_dir`` when ``build`` returns (``create=False``: not made
    beforehand); a failure leaves ``out_dir`` as it was. ``resumable=True`` builds in ``out_dir``
    itself and calls ``build`` whenever the stage is not complete for ``inputs``: the folder is
    emptied first only when the inputs changed, so ``build`` resumes what a killed run left (it
    must tolerate, and clean, partial files of its own). ``goal`` is what a resumable stage must
    reach (the episode count of a batch): a changed goal runs ``build`` again without emptying the
    folder. ``force`` rebuilds from scratch.
    """
    out_dir = Path(out_dir)
    digest = inputs.digest(name)
    goal = to_jsonable(goal)
    if not force and is_fresh(out_dir, digest) and read_stamp(out_dir).get("goal") == goal:
        return StageResult(name, out_dir, False, dict(read_stamp(out_dir).get("summary") or {}))
    clean_partials(out_dir.parent)
    if not resumable:
        with staged_directory(out_dir, create=create) as tmp:
            summary = dict(build(tmp) or {})
            Path(tmp).mkdir(parents=True, exist_ok=True)
            write_stamp(tmp, digest, stage=name, goal=goal, summary=summary)
        return StageResult(name, out_dir, True, summary)
    if force or read_stamp(out_dir).get("inputs") != digest:
        shutil.rmtree(out_dir, ignore_errors=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_stamp(out_dir, digest, stage=name, complete=False, goal=goal)
    summary = dict(build(out_dir) or {})
    write_stamp(out_dir, digest, stage=name, complete=True, goal=goal, summary=summary)
    return StageResult(name, out_dir, True, summary)
