"""Motion-capture CSV logs: the one reader and writer of pose streams.

A mocap log is a CSV file with a header row; each data row is one pose sample of the body: time t (s),
position x, y, z (world = mocap frame, m) and attitude q_WB as qw, qx, qy, qz (unit, (w, x, y, z)).

- `read_mocap_csv(path)`: a capture's ``mocap.csv`` (strict: the header is exactly
  ``t,x,y,z,qw,qx,qy,qz``, times increase strictly);
- `read_mocap_log(path, names, ...)`: any log whose header *contains* those columns, under other names
  too (``names`` maps each canonical column to the file's name), in any order, with extra columns; times
  may be out of order (the caller sorts and reports), so seed flights logged by any mocap tool read in.

Blank rows are skipped; anything malformed raises `InputError` naming the file, the line and the column.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from airvla_synth.errors import InputError

MOCAP_COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")
"""The canonical columns of a mocap log, in the order of a capture's ``mocap.csv``."""


def read_csv_rows(path: str | Path, columns: tuple[str, ...], exact: bool = True,
                  hint: str = "") -> list[tuple[int, list[str]]]:
    """Rows (1-based line number, cells of ``columns`` in that order) of a CSV file with a header.

    ``exact``: the header must be ``columns`` (case-insensitive) and every row has that many cells;
    otherwise the header must contain each of ``columns`` (any order, extra columns allowed) and a row
    must reach the last one needed. ``hint`` is appended to a missing-column message.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", path) from exc
    rows = [(i + 1, row) for i, row in enumerate(csv.reader(text.splitlines())) if any(c.strip() for c in row)]
    if not rows:
        raise InputError(f"empty file; expected the header {','.join(columns)}", path)
    line, header = rows[0]
    header = [h.strip().lower() for h in header]
    if exact:
        if tuple(header) != tuple(c.lower() for c in columns):
            raise InputError(f"header must be {','.join(columns)}, got {','.join(header)}", path, f"line {line}")
        index = list(range(len(columns)))
        width = len(columns)
    else:
        missing = [c for c in columns if c.lower() not in header]
        if missing:
            raise InputError(f"missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)} (the header has "
                             f"{','.join(header)}){hint}", path, f"line {line}")
        index = [header.index(c.lower()) for c in columns]
        width = max(index) + 1
    out = []
    for line, row in rows[1:]:
        if (exact and len(row) != width) or len(row) < width:
            raise InputError(f"expected {len(header) if not exact else width} columns, got {len(row)}", path,
                             f"line {line}")
        out.append((line, [row[i].strip() for i in index]))
    if not out:
        raise InputError("no data rows after the header", path)
    return out


def parse_number(cell: str, path: str | Path, line: int, column: str) -> float:
    """A finite float from a CSV cell; InputError naming the file, line and column otherwise."""
    try:
        value = float(cell)
    except ValueError:
        raise InputError(f"not a number: {cell!r}", path, f"line {line}, column {column}") from None
    if not math.isfinite(value):
        raise InputError(f"not a finite number: {cell!r}", path, f"line {line}, column {column}")
    return value


@dataclass(frozen=True)
class MocapLog:
    """A pose stream as read, in file order: ``t`` [N] s, ``p`` [N, 3] world m, ``q`` [N, 4] unit q_WB
    (w, x, y, z), ``lines`` [N] the 1-based line of each row in its file."""

    path: Path
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    lines: np.ndarray


def read_mocap_log(path: str | Path, names: Mapping[str, str] | None = None, exact: bool = False,
                   increasing: bool = False, hint: str = "") -> MocapLog:
    """Read a mocap log. ``names`` maps canonical columns (`MOCAP_COLUMNS`) to the file's column names
    (unmapped ones keep their canonical name); ``exact`` demands the header ``t,x,y,z,qw,qx,qy,qz`` and
    nothing else; ``increasing`` demands strictly increasing times. Quaternions must be within 0.1 of unit
    norm (they are normalised). ``hint`` is appended to a missing-column message."""
    path = Path(path)
    names = dict(names or {})
    file_columns = tuple(names.get(c, c) for c in MOCAP_COLUMNS)
    rows = read_csv_rows(path, file_columns, exact=exact, hint=hint)
    data = np.array([[parse_number(c, path, line, col) for c, col in zip(cells, file_columns, strict=True)]
                     for line, cells in rows])
    lines = np.array([line for line, _ in rows], dtype=int)
    if increasing:
        for k in range(1, len(data)):
            if data[k, 0] <= data[k - 1, 0]:
                raise InputError(f"time {data[k, 0]} does not increase (previous row {data[k - 1, 0]})",
                                 path, f"line {lines[k]}, column {file_columns[0]}")
    q = data[:, 4:8]
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > 0.1)
    if len(bad):
        k = int(bad[0])
        raise InputError(f"quaternion ({', '.join(file_columns[4:])}) has norm {norms[k]:.3f}; expected a unit "
                         "quaternion", path, f"line {lines[k]}, column {file_columns[4]}")
    return MocapLog(path, data[:, 0], data[:, 1:4], q / norms[:, None], lines)


def read_mocap_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A capture's ``mocap.csv`` -> (t [M] s, p_WB [M, 3] m, q_WB [M, 4] unit (w, x, y, z)).

    The header must be exactly ``t,x,y,z,qw,qx,qy,qz``; times must increase strictly; quaternions must be
    non-degenerate (they are normalised).
    """
    log = read_mocap_log(path, exact=True, increasing=True)
    return log.t, log.p, log.q


def write_mocap_csv(path: str | Path, t: np.ndarray, p: np.ndarray, q: np.ndarray) -> None:
    """Write a mocap log (header t,x,y,z,qw,qx,qy,qz; 9 significant digits)."""
    lines = [",".join(MOCAP_COLUMNS)]
    lines += [",".join(f"{v:.9g}" for v in (ti, *pi, *qi)) for ti, pi, qi in zip(t, p, q, strict=True)]
    Path(path).write_text("\n".join(lines) + "\n")
