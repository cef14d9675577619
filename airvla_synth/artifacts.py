"""Writing stage artifacts safely, and knowing when a stage's inputs are unchanged.

A stage writes every artifact through these helpers: files appear under their final name
only once complete (write to a temporary sibling, then ``os.replace``), and a folder is
built beside its final place and renamed into it. A stage's output folder carries a
``stage.json`` stamp with the digest of its inputs; `is_fresh` tells a later run that it may
skip the stage.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

STAMP_NAME = "stage.json"


def _tmp_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}.partial-{os.getpid()}")


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(path)
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types from numpy arrays/scalars, dataclasses, paths and tuples."""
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


@contextlib.contextmanager
def staged_directory(final: str | Path, create: bool = True) -> Iterator[Path]:
    """Build a folder at a temporary sibling; on success it replaces ``final`` whole.

    On an exception the partial folder is removed and ``final`` is left as it was.
    ``create=False`` hands out the sibling's path without making it, for writers that
    refuse an existing folder (LeRobot's ``create``/``aggregate``).
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(final)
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
    """A digest of a stage's inputs: config sections, scene specs, digests of upstream files."""
    text = json.dumps(to_jsonable(list(parts)), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def is_fresh(out_dir: str | Path, digest: str) -> bool:
    """True when ``out_dir`` holds a complete stage output made from inputs with ``digest``."""
    stamp = Path(out_dir) / STAMP_NAME
    try:
        return json.loads(stamp.read_text()).get("inputs") == digest
    except (OSError, ValueError):
        return False


def write_stamp(out_dir: str | Path, digest: str, **info: Any) -> None:
    """Mark ``out_dir`` complete for inputs ``digest`` (write this last)."""
    atomic_write_json(Path(out_dir) / STAMP_NAME, {"inputs": digest, **info})
