"""Reading and writing Gaussian splats as PLY files.

`load_ply` reads

- the standard INRIA 3DGS / splatfacto layout: element ``vertex`` with ``x y z`` and
  optionally ``nx ny nz``, ``f_dc_0..2`` (or ``red green blue``), ``f_rest_*``
  (channel-major: all R coefficients, then G, then B), ``opacity`` (logit), ``scale_0..2``
  (log standard deviations) and ``rot_0..3`` (quaternion w, x, y, z, any norm), in any
  order, as float, double or integer properties, binary little- or big-endian;
- the SuperSplat / PlayCanvas *compressed* PLY: element ``chunk`` (per 256 vertices: min/max
  position, min/max log scale, optionally min/max colour) and element ``vertex`` with uint32
  ``packed_position`` (11-10-11 bits of x-y-z within the chunk bounds), ``packed_rotation``
  (2-bit index of the largest component, then three 10-bit components, "smallest three"),
  ``packed_scale`` (11-10-11, log scale within the chunk bounds) and ``packed_color``
  (8-8-8-8 R G B A; colour -> DC SH, alpha -> opacity); optional element ``sh`` with uint8
  ``f_rest_*`` quantised to [-4, 4].

`save_ply` writes the standard binary little-endian float32 layout
(x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3).

All values come back as a `Gaussians` in activated units (see `airvla_synth.splats.gaussians`). Every
malformed file raises `InputError` naming the file and, where it applies, the property.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import atomic_write_bytes
from airvla_synth.errors import InputError
from airvla_synth.splats.gaussians import SH_C0, Gaussians

PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
"""PLY scalar type names -> numpy type codes (byte order added per file)."""

CHUNK_SIZE = 256
"""Vertices per chunk of the compressed PLY."""

MAX_HEADER_BYTES = 1 << 20
_LOGIT_EPS = 1e-7


@dataclass
class PlyElement:
    """One element of a PLY header: its name, row count and per-row properties."""

    name: str
    count: int
    properties: list[tuple[str, str]]
    """(property name, numpy type code) in file order; a list property has type "list"."""

    def dtype(self, byte_order: str) -> np.dtype | None:
        """Structured row dtype, or None when the element has a list property (variable size)."""
        if any(t == "list" for _, t in self.properties):
            return None
        return np.dtype([(n, byte_order + t) for n, t in self.properties])

    def names(self) -> list[str]:
        return [n for n, _ in self.properties]


@dataclass
class PlyHeader:
    """A parsed PLY header."""

    byte_order: str
    """"<" (binary_little_endian) or ">" (binary_big_endian)."""
    elements: list[PlyElement]
    data_offset: int
    """Byte offset of the first element's data."""

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


# ----------------------------------------------------------------------------- header
def read_header(path: str | Path) -> PlyHeader:
    """Parse the header of the PLY file at ``path``; InputError for anything that is not binary PLY."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path)
    with open(path, "rb") as fh:
        head = fh.read(MAX_HEADER_BYTES)
    if not head.startswith(b"ply"):
        raise InputError("not a PLY file (it does not start with 'ply')", path)
    end = head.find(b"end_header")
    if end < 0:
        raise InputError("PLY header has no 'end_header' line (truncated or not a PLY file)", path)
    line_end = head.find(b"\n", end)
    if line_end < 0:
        raise InputError("PLY header is truncated after 'end_header'", path)
    try:
        text = head[:end].decode("ascii")
    except UnicodeDecodeError as exc:
        raise InputError("PLY header is not ASCII text", path) from exc

    byte_order = None
    elements: list[PlyElement] = []
    for number, raw in enumerate(text.splitlines()[1:], start=2):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        keyword = words[0]
        if keyword == "format":
            fmt = words[1] if len(words) > 1 else ""
            if fmt == "binary_little_endian":
                byte_order = "<"
            elif fmt == "binary_big_endian":
                byte_order = ">"
            elif fmt == "ascii":
                raise InputError("ASCII PLY is not supported; convert it to binary_little_endian", path, "format")
            else:
                raise InputError(f"unknown PLY format {fmt!r}", path, "format")
        elif keyword == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise InputError(f"bad element line {raw!r} (header line {number})", path)
            elements.append(PlyElement(words[1], int(words[2]), []))
        elif keyword == "property":
            if not elements:
                raise InputError(f"property before any element (header line {number})", path)
            if len(words) == 5 and words[1] == "list":
                elements[-1].properties.append((words[4], "list"))
                continue
            if len(words) != 3:
                raise InputError(f"bad property line {raw!r} (header line {number})", path)
            if words[1] not in PLY_TYPES:
                raise InputError(f"unknown property type {words[1]!r}", path, f"{elements[-1].name}.{words[2]}")
            elements[-1].properties.append((words[2], PLY_TYPES[words[1]]))
        else:
            raise InputError(f"unknown PLY header keyword {keyword!r} (header line {number})", path)
    if byte_order is None:
        raise InputError("PLY header has no 'format' line", path, "format")
    return PlyHeader(byte_order, elements, line_end + 1)


def read_elements(path: str | Path, names: tuple[str, ...]) -> tuple[PlyHeader, dict[str, np.ndarray]]:
    """Memory-map the structured arrays of elements ``names`` (those present) of a binary PLY."""
    path = Path(path)
    header = read_header(path)
    size = path.stat().st_size
    offset = header.data_offset
    out: dict[str, np.ndarray] = {}
    for element in header.elements:
        dtype = element.dtype(header.byte_order)
        if dtype is None:
            if any(n not in out for n in names if header.element(n) is not None):
                raise InputError(f"element {element.name!r} has list properties and comes before the splat data",
                                 path, element.name)
            break
        nbytes = dtype.itemsize * element.count
        if offset + nbytes > size:
            raise InputError(f"file is truncated: element {element.name!r} needs {nbytes} bytes at offset {offset}, "
                             f"the file has {size - offset}", path, element.name)
        if element.name in names:
            out[element.name] = (np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(element.count,))
                                 if element.count else np.zeros(0, dtype))
        offset += nbytes
    return header, out


# ----------------------------------------------------------------------------- load
def _column(rows: np.ndarray, name: str, path: Path, element: str = "vertex") -> np.ndarray:
    if rows.dtype.names is None or name not in rows.dtype.names:
        raise InputError("missing property", path, f"{element}.{name}")
    return np.asarray(rows[name], dtype=np.float64)


def _finite(values: np.ndarray, path: Path, field: str) -> np.ndarray:
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise InputError(f"{int(bad.sum())} non-finite value(s) (first at row {row})", path, field)
    return values


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def _normalized_quats(q: np.ndarray, path: Path, field: str) -> np.ndarray:
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(norm <= 1e-12):
        row = int(np.argwhere(norm[:, 0] <= 1e-12)[0][0])
        raise InputError(f"zero-length rotation quaternion at row {row}", path, field)
    return q / norm


def _f_rest_count(names: list[str], path: Path, element: str) -> int:
    rest = sorted(int(n[7:]) for n in names if n.startswith("f_rest_") and n[7:].isdigit())
    if rest != list(range(len(rest))):
        raise InputError("f_rest_* properties are not numbered 0..M-1", path, f"{element}.f_rest_*")
    if len(rest) not in (0, 9, 24, 45):
        raise InputError(f"{len(rest)} f_rest_* properties; expected 0, 9, 24 or 45 (SH degree 0-3)",
                         path, f"{element}.f_rest_*")
    return len(rest)


def _rest_to_sh(rest: np.ndarray) -> np.ndarray:
    """f_rest [N, 3*(K-1)] channel-major -> [N, K-1, 3]."""
    n = rest.shape[0]
    return rest.reshape(n, 3, -1).transpose(0, 2, 1)


def _matrix(rows: np.ndarray, names: list[str], path: Path, element: str = "vertex") -> np.ndarray:
    """Columns ``names`` of a structured array as one float32 matrix [N, len(names)]; non-finite -> InputError."""
    all_names = list(rows.dtype.names or ())
    types = {rows.dtype[name] for name in all_names}
    if len(types) == 1 and rows.dtype.itemsize == len(all_names) * next(iter(types)).itemsize and len(rows):
        # one scalar type, packed rows (the usual all-float file): a single row-major pass
        flat = rows.view(next(iter(types))).reshape(len(rows), len(all_names))
        out = flat[:, [all_names.index(name) for name in names]].astype(np.float32)
    else:
        out = np.empty((len(rows), len(names)), dtype=np.float32)
        for i, name in enumerate(names):
            out[:, i] = rows[name]
    bad = ~np.isfinite(out)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        count = int(bad[:, col].sum())
        raise InputError(f"{count} non-finite value(s) (first at row {row})", path, f"{element}.{names[col]}")
    return out


def _load_standard(path: Path, rows: np.ndarray) -> Gaussians:
    names = list(rows.dtype.names or ())
    for name in ["opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]:
        if name not in names:
            raise InputError("missing property", path, f"vertex.{name}")
    if all(f"f_dc_{i}" in names for i in range(3)):
        color_names, color_scale = [f"f_dc_{i}" for i in range(3)], None
    elif all(c in names for c in ("red", "green", "blue")):
        color_names = ["red", "green", "blue"]
        color_scale = 255.0 if rows.dtype["red"].kind in "ui" else 1.0
    else:
        raise InputError("missing property (no f_dc_0..2 nor red/green/blue colour)", path, "vertex.f_dc_0")
    n_rest = _f_rest_count(names, path, "vertex")
    used = (["x", "y", "z"] + color_names + [f"f_rest_{i}" for i in range(n_rest)] + ["opacity"]
            + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])
    m = _matrix(rows, used, path)
    means, dc = m[:, 0:3], m[:, 3:6]
    if color_scale is not None:
        dc = (dc / color_scale - 0.5) / SH_C0
    sh = dc[:, None, :]
    if n_rest:
        sh = np.concatenate([sh, _rest_to_sh(m[:, 6:6 + n_rest])], axis=1)
    k = 6 + n_rest
    logit, log_scales, quats = m[:, k], m[:, k + 1:k + 4], m[:, k + 4:k + 8]
    with np.errstate(over="ignore"):
        scales = _finite(np.exp(log_scales), path, "vertex.scale_*")
    opacities = _sigmoid(logit.astype(np.float64))
    return Gaussians(means, _normalized_quats(quats, path, "vertex.rot_*"), scales, opacities, sh)


def _unorm(bits: np.ndarray, shift: int, width: int) -> np.ndarray:
    mask = (1 << width) - 1
    return ((bits >> np.uint32(shift)) & np.uint32(mask)).astype(np.float64) / mask


def _chunk_column(chunks: np.ndarray, name: str, path: Path, index: np.ndarray) -> np.ndarray:
    return _finite(_column(chunks, name, path, "chunk"), path, f"chunk.{name}")[index]


def _load_compressed(path: Path, header: PlyHeader, data: dict[str, np.ndarray]) -> Gaussians:
    vertex = data["vertex"]
    if "chunk" not in data:
        raise InputError("compressed PLY without a 'chunk' element", path, "chunk")
    chunks = data["chunk"]
    n = len(vertex)
    if len(chunks) != -(-n // CHUNK_SIZE):
        raise InputError(f"{len(chunks)} chunks for {n} vertices; expected {-(-n // CHUNK_SIZE)}", path, "chunk")
    for name in ("packed_position", "packed_rotation", "packed_scale", "packed_color"):
        if name not in (vertex.dtype.names or ()):
            raise InputError("missing property", path, f"vertex.{name}")
        if vertex.dtype[name] != np.dtype(header.byte_order + "u4"):
            raise InputError("packed property must be uint", path, f"vertex.{name}")
    ci = np.arange(n) // CHUNK_SIZE

    def lerp(lo: str, hi: str, t: np.ndarray) -> np.ndarray:
        a = _chunk_column(chunks, lo, path, ci)
        b = _chunk_column(chunks, hi, path, ci)
        return a + (b - a) * t

    pos = np.asarray(vertex["packed_position"], dtype=np.uint32)
    means = np.stack([lerp("min_x", "max_x", _unorm(pos, 21, 11)),
                      lerp("min_y", "max_y", _unorm(pos, 11, 10)),
                      lerp("min_z", "max_z", _unorm(pos, 0, 11))], axis=1)

    sc = np.asarray(vertex["packed_scale"], dtype=np.uint32)
    log_scales = np.stack([lerp("min_scale_x", "max_scale_x", _unorm(sc, 21, 11)),
                           lerp("min_scale_y", "max_scale_y", _unorm(sc, 11, 10)),
                           lerp("min_scale_z", "max_scale_z", _unorm(sc, 0, 11))], axis=1)
    with np.errstate(over="ignore"):
        scales = _finite(np.exp(log_scales), path, "vertex.packed_scale")

    # smallest three: the largest component (index in the top 2 bits) is dropped and rebuilt
    rot = np.asarray(vertex["packed_rotation"], dtype=np.uint32)
    norm = np.sqrt(2.0)
    abc = np.stack([(_unorm(rot, s, 10) - 0.5) * norm for s in (20, 10, 0)], axis=1)
    largest = np.sqrt(np.maximum(0.0, 1.0 - np.sum(abc * abc, axis=1)))
    which = (rot >> np.uint32(30)).astype(np.int64)
    quats = np.empty((n, 4))
    for k in range(4):
        sel = which == k
        others = [i for i in range(4) if i != k]
        quats[np.ix_(sel, others)] = abc[sel]
        quats[sel, k] = largest[sel]

    col = np.asarray(vertex["packed_color"], dtype=np.uint32)
    rgba = np.stack([_unorm(col, s, 8) for s in (24, 16, 8, 0)], axis=1)
    rgb = rgba[:, :3]
    if "min_r" in (chunks.dtype.names or ()):
        rgb = np.stack([lerp(f"min_{c}", f"max_{c}", rgb[:, i]) for i, c in enumerate("rgb")], axis=1)
    sh = ((rgb - 0.5) / SH_C0)[:, None, :]
    if "sh" in data:
        sh_rows = data["sh"]
        if len(sh_rows) != n:
            raise InputError(f"{len(sh_rows)} sh rows for {n} vertices", path, "sh")
        n_rest = _f_rest_count(list(sh_rows.dtype.names or ()), path, "sh")
        if n_rest:
            q = np.stack([_column(sh_rows, f"f_rest_{i}", path, "sh") for i in range(n_rest)], axis=1)
            t = np.where(q == 0, 0.0, np.where(q == 255, 1.0, (q + 0.5) / 256.0))
            sh = np.concatenate([sh, _rest_to_sh((t - 0.5) * 8.0)], axis=1)
    opacities = np.clip(rgba[:, 3], _LOGIT_EPS, 1.0 - _LOGIT_EPS)
    return Gaussians(means, _normalized_quats(quats, path, "vertex.packed_rotation"), scales, opacities, sh)


def load_ply(path: str | Path) -> Gaussians:
    """Read a 3DGS PLY (standard or SuperSplat-compressed) into activated-unit `Gaussians`.

    Raises `InputError` naming the file (and property) for a file that is missing, not a
    binary PLY, truncated, lacks x/y/z (or another needed property) or holds NaN/inf.
    """
    path = Path(path)
    header, data = read_elements(path, ("vertex", "chunk", "sh"))
    if "vertex" not in data:
        raise InputError("PLY has no 'vertex' element", path, "vertex")
    vertex = data["vertex"]
    names = vertex.dtype.names or ()
    if "packed_position" in names:
        return _load_compressed(path, header, data)
    for c in "xyz":
        if c not in names:
            raise InputError("missing property", path, f"vertex.{c}")
    return _load_standard(path, vertex)


# ----------------------------------------------------------------------------- save
def ply_property_names(sh_degree: int, normals: bool = True) -> list[str]:
    """Vertex property names of the standard layout for SH degree ``sh_degree``."""
    k = (sh_degree + 1) ** 2
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals else [])
    names += [f"f_dc_{i}" for i in range(3)] + [f"f_rest_{i}" for i in range(3 * (k - 1))]
    return names + ["opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]


def encode_ply(gaussians: Gaussians) -> bytes:
    """The bytes of a standard binary little-endian float32 3DGS PLY of ``gaussians``."""
    g = gaussians
    n = len(g)
    names = ply_property_names(g.sh_degree)
    rest = g.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, -1)  # channel-major
    op = np.clip(g.opacities.astype(np.float64), _LOGIT_EPS, 1.0 - _LOGIT_EPS)
    logit = (np.log(op) - np.log1p(-op))[:, None]
    log_scales = np.log(np.maximum(g.scales.astype(np.float64), 1e-30))
    # every property is a little-endian float32, so the rows are one [N, P] float32 matrix
    rows = np.concatenate([g.means, np.zeros((n, 3)), g.sh[:, 0, :], rest, logit, log_scales, g.quats],
                          axis=1).astype("<f4")
    assert rows.shape[1] == len(names)
    header = ["ply", "format binary_little_endian 1.0", "comment written by airvla_synth",
              f"element vertex {n}", *[f"property float {name}" for name in names], "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + np.ascontiguousarray(rows).tobytes()


def save_ply(gaussians: Gaussians, path: str | Path) -> Path:
    """Write ``gaussians`` as a standard 3DGS PLY at ``path`` (atomically: complete or absent)."""
    return atomic_write_bytes(path, encode_ply(gaussians))
