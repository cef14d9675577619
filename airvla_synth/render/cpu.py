"""Fast CPU 3DGS renderer: numba kernels, the per-Gaussian and per-tile phases parallel.

`prepare(g)` does the camera-independent work once per splat (`Prepared`): 3D covariances, the
1/255-ellipse size ``qmax = 2 ln(255 o)``, a world-space reach of that ellipsoid (``sqrt(qmax) *
max scale``), the degree-0 colours ``max(SH_C0 sh_0 + 0.5, 0)`` (view independent) and a bounding
sphere per block of 256 Gaussians. `render_prepared` then runs per camera:

1. `_project`: blocks whose sphere (grown by their reach) cannot reach the image are skipped
   unread; the Gaussians of the others are projected in a branch-free loop that LLVM vectorizes
   (inputs from one column array, `Prepared.columns`; values into one flat scratch array): the
   near-plane test, a cheap conservative cull from the reach, the EWA 2D covariance (clamped
   perspective Jacobian, 0.3 px low-pass), conic and exact 1/255 box, ANDed into a keep flag; the
   kept ones are then written compacted per block into one 64-byte record; SH colour only for
   degree >= 1.
2. `_gather_entries`: the survivors in index order as 64-bit entries ``z bits << 32 | slot`` (ordering
   them as integers is exactly the stable depth order of the forward model) with their tile ranges.
   Few survivors, or one thread: `_sort_all` sorts the whole list once (`_sort_range`: an LSD radix
   sort of the z bits less the smallest, in as few passes as their span needs). Many survivors on
   two threads or more: each tile's list is sorted by the rasterizer's threads instead (step 4),
   so that no phase runs in one thread (`_TILE_SORT_FROM`).
3. `_count_tiles`, `_tile_starts`, `_fill_tiles`: contiguous chunks of the list count the 16 px
   tiles they touch, a prefix sum over (tile, chunk) gives each chunk its ranges, and the chunks
   write their entries into the tile lists, which are then contiguous and in the list's order (in
   one thread below `_SERIAL_LISTS_BELOW` survivors, as is the gather: no parallel region to wake).
4. `_rasterize`: tiles, costliest first; each tile's list depth sorted first when step 2 left it
   to the tiles; the records read through the entries' slots, fetched a few pairs ahead; per
   Gaussian-tile pair each row of its box in the tile, a half row (8 pixels) at a time as one
   float32 vector (`_composite_half`: exp(-q/2) per pixel as 2^x by a branch-free polynomial, `_exp2_f32`;
   columns outside the box or stopped take nothing), a branch-free skip of alpha < 1/255, per-pixel
   early stop at T < 1e-4 and a tile stop when all have stopped. A bit mask per tile row of the
   pixels still running bounds the work once pixels have stopped: a half row with no running pixel
   of its box is skipped (so a Gaussian over stopped pixels only costs its rows' mask tests).

The parallel phases hand out their pieces (blocks, chunks, tiles) through an atomic work queue
(`_fetch_add`), so the threads stay busy however the work or the machine's load is spread. Scratch
arrays are kept per image size on the `Prepared` (``workspace``) and reused. The forward model and
constants are those of `airvla_synth.render.api` (see `airvla_synth.render.model`); the numba code
reads them as compile-time constants. Phases, reasons and measured numbers:
`airvla_synth/render/README.md`.
"""

from __future__ import annotations

import ctypes
import math
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.core import cgutils
from numba.cpython.unsafe.numbers import leading_zeros
from numba.extending import intrinsic
from numba.np.ufunc import parallel as numba_parallel

from airvla_synth.render import model as rm
from airvla_synth.render.sh import SH_C0, SH_C1, SH_C2, SH_C3
from airvla_synth.splats.gaussians import Gaussians


def _load_wheel_tbb() -> None:
    """Make the TBB runtime of the ``tbb`` wheel (a dependency on Linux x86-64) visible to numba, so
    that its parallel regions run on TBB's thread pool rather than GNU OpenMP's (`numba.threading_layer()`
    says which one runs).

    numba's default threading layer is the first of tbb, omp, workqueue that loads, and it looks for
    TBB as ``libtbb.so.12`` on the loader's search path, where pip does not put it (the wheel installs
    it into ``<prefix>/lib``, off that path in a virtual environment). Loading it here by full path,
    before numba starts its threads, lets numba's own lookup by name find it. Nothing is done where
    numba's threads already run, where ``NUMBA_THREADING_LAYER`` names omp or workqueue (the user's choice), or
    where no such file exists (numba then uses GNU OpenMP).

    Why TBB (``airvla_synth/render/README.md``, "Threads"): on a virtual machine a GNU OpenMP region
    under ``OMP_WAIT_POLICY=PASSIVE`` first wakes a sleeping thread (80-150 us here, twice per frame),
    and a region cannot end before every thread has run its share, so a thread the host has
    descheduled holds the caller up; TBB's threads stay awake briefly between regions and the caller
    takes the share of a thread that has not started."""
    if not sys.platform.startswith("linux") or str(numba.config.THREADING_LAYER).lower() in ("omp", "workqueue"):
        return
    if getattr(numba_parallel, "_is_initialized", False):   # numba's threads run: too late to choose
        return
    try:
        ctypes.CDLL("libtbb.so.12")
        return   # already on the search path: numba finds it itself
    except OSError:
        pass
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix)):
        path = Path(prefix) / "lib" / "libtbb.so.12"
        if path.is_file():
            try:
                ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
                return
            except OSError:
                pass   # not loadable here (another build): try the next prefix


_load_wheel_tbb()

_NEAR = rm.NEAR_PLANE
_MARGIN = rm.FOV_CLAMP_MARGIN
_EPS2D = rm.LOWPASS_EPS2D
_AMAX = rm.ALPHA_MAX
_AMIN = rm.ALPHA_MIN
_LOG_AMIN = math.log(rm.ALPHA_MIN)
_TMIN = rm.T_MIN
_DMIN = rm.DEPTH_ALPHA_MIN
_TILE = rm.TILE
_C0 = SH_C0
_C1 = SH_C1
_C2 = SH_C2
_C3 = SH_C3


_BLOCK = 256
"""Gaussians per block: the unit of the block cull (a bounding sphere per block, tested against the
frustum before any of its Gaussians is read), of the compact slots of `_project` and of its work
queue."""
_EDGE_PX = 3.0
"""Pixels added to each image edge by the block cull: covers the 0.3 px^2 low-pass (at most
sqrt(2 ln 255 * 0.3) = 1.83 px of box growth) and the pixel-centre rounding of the box."""
_CHUNKS_PER_THREAD = 8
"""Pieces per thread of the entry list in the binning phases (tile counts and fill; taken from a work
queue)."""
_PREFETCH_AHEAD = 8
"""Pairs of a tile's list whose records the rasterizer asks the cache for ahead of use."""
_MX, _MY, _MZ, _SXX, _SXY, _SXZ, _SYY, _SYZ, _SZZ, _REACH = range(10)
_N_COLUMNS = 10
"""Rows of `Prepared.columns`: the mean (m, world), the 3D covariance's upper triangle (m^2), the reach (m)."""
_KEEP, _U, _V, _CA, _CB, _CC, _Z, _J0, _J1, _I0, _I1 = range(11)
_N_BLOCK_VALUES = 11
"""Rows of `_project`'s per-block scratch (one flat array, row r at ``r * _BLOCK``): kept (1.0 / 0.0),
u v (px), conic A B C (1/px^2), camera z (m), pixel box j0 j1 i0 i1."""
_REACH_PAD = 1.0 + 1e-4
"""Relative slack of the cheap cull's bound (float32 covariances; the exact test follows)."""


@intrinsic
def _fetch_add(typingctx, counter, index, value):
    """Atomically ``counter[index] += value`` (int64 array); returns the value before. The work queue
    of the parallel phases: each thread takes the next piece when it is free, so a thread that the OS
    deschedules (a shared machine) or that drew costly pieces does not hold the others up, as a
    static split of a prange would."""
    sig = types.int64(counter, index, value)

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]])
        return builder.atomic_rmw("add", ptr, args[2], "monotonic")

    return sig, codegen


@intrinsic
def _prefetch_row(typingctx, array, row):
    """Hint the CPU to fetch row ``row`` of a 2-D C-contiguous ``array`` into the cache (LLVM's
    ``llvm.prefetch``, read, high locality); no effect on values. The rasterizer reads the projected
    records in depth order, i.e. at random: fetching a few Gaussians ahead hides that latency."""
    sig = types.void(array, row)

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        index = context.cast(builder, args[1], signature.args[1], types.intp)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [index, context.get_constant(types.intp, 0)])
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        builder.call(fn, [builder.bitcast(ptr, i8p), ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen



@intrinsic
def _as_float32(typingctx, bits):
    """The float32 whose IEEE-754 bits are the int32 ``bits`` (a bit cast, no conversion)."""
    sig = types.float32(types.int32)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.FloatType())

    return sig, codegen


_NEG_HALF_LOG2E = -0.5 / math.log(2.0)
"""exp(-q/2) = 2^(q * this): the rasterizer scales each conic by it once per pair (float64)."""
_F_EXP2_FLOOR = np.float32(-125.0)
"""`_exp2_f32` clamps its argument here: 2^-125 = 2.4e-38, above the smallest normal float32 (1.2e-38)."""
_F_EXP2_POLY = tuple(np.float32(c) for c in (1.00000008, 0.693147207, 0.240221074, 0.0555032721, 0.0096760371,
                                             0.00134004322))
"""2^r on |r| <= 1/2, coefficients of r^0 .. r^5: the least-squares fit of 2^r at 64 Chebyshev nodes
of that interval (numpy's polyfit), within 1.1e-7 relative of 2^r there."""


@njit(nogil=True, cache=True, fastmath=True, inline="always")
def _exp2_f32(x):
    """2^x in float32 for x <= 0, without a call or a branch (so that the rasterizer's pixel loop,
    which evaluates it per pixel, vectorizes): x = k + r with k an integer and |r| <= 1/2, 2^r by a
    degree-5 polynomial (`_F_EXP2_POLY`), times 2^k built from its bits. Within 3e-7 relative of
    numpy's float64 exp2 over [-125, 0]; x below -125 gives 2^-125 (x above 127 would overflow the
    exponent field: the rasterizer's x is <= 0 up to rounding)."""
    x = max(x, _F_EXP2_FLOOR)
    k = np.floor(x + np.float32(0.5))
    r = x - k
    c0, c1, c2, c3, c4, c5 = _F_EXP2_POLY
    p = c5
    p = p * r + c4
    p = p * r + c3
    p = p * r + c2
    p = p * r + c1
    p = p * r + c0
    return p * _as_float32((np.int32(k) + np.int32(127)) << np.int32(23))


@dataclass(eq=False)
class Prepared:
    """Camera-independent per-splat arrays (float32 unless noted): means [N, 3],
    cov3d [N, 6] (xx xy xz yy yz zz, world, m^2), opacities [N], sh [N, K, 3], the SH degree,
    qmax [N] float64 (2 ln(255 o), the squared Mahalanobis radius of the 1/255 ellipse; -1 where
    o < 1/255), reach [N] (sqrt(qmax) * largest scale, m: no part of the Gaussian with alpha >= 1/255
    is farther than this from its mean) and colors0 [N, 3] (the degree-0 colour
    max(SH_C0 sh_0 + 0.5, 0)); per block of `_BLOCK` consecutive Gaussians a bounding sphere of the
    means (block_centre [B, 3], block_radius [B], m) and the largest reach (block_reach [B], m), for
    the block cull. ``columns`` [`_N_COLUMNS`, N] float32 holds the per-Gaussian inputs of the
    projection one quantity per row (means x y z, cov3d xx xy xz yy yz zz, reach: the rows named
    `_MX` .. `_REACH`), so that its per-block loop reads them as vectors; once it is built, ``means``,
    ``cov3d`` and ``reach`` are views of it (strided, not contiguous), so each is stored once. ``workspace`` holds the
    renderer's scratch arrays (reused)."""

    means: np.ndarray
    cov3d: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    sh_degree: int
    qmax: np.ndarray
    reach: np.ndarray
    colors0: np.ndarray
    block_centre: np.ndarray = None
    block_radius: np.ndarray = None
    block_reach: np.ndarray = None
    columns: np.ndarray = None
    workspace: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.columns is None:   # means, cov3d and reach are then kept once, as views of the columns
            c = np.empty((_N_COLUMNS, len(self.means)), np.float32)
            c[_MX:_MZ + 1], c[_SXX:_SZZ + 1], c[_REACH] = self.means.T, self.cov3d.T, self.reach
            self.columns = c
            self.means, self.cov3d, self.reach = c[_MX:_MZ + 1].T, c[_SXX:_SZZ + 1].T, c[_REACH]
        if self.block_centre is None:
            nb = -(-len(self.means) // _BLOCK)
            self.block_centre, self.block_radius, self.block_reach = np.empty((nb, 3)), np.empty(nb), np.empty(nb)
            _block_bounds(self.means, self.reach, 0, self.block_centre, self.block_radius, self.block_reach)

    def moved(self, T: np.ndarray) -> Prepared:
        """This splat moved by the rigid transform ``T`` (4x4, its frame -> world, rotation block
        orthonormal): means ``R m + t`` and covariances ``R Sigma R^T`` (in float64, stored float32 as
        `prepare` stores them); opacities, qmax, reach and degree-0 colours do not change under a rigid
        motion and are shared, not copied (the blocks' bounding spheres are moved, not recomputed), and
        so are the scratch arrays (``workspace``: render one of this splat and its moved copies at a
        time), so a moved copy per frame allocates nothing but its columns and block centres. Equals
        ``prepare(g.transformed(T))`` to float32 rounding (there the covariance is built from the
        rotated quaternion) at a fraction of its cost: the moving drone
        of the external view, prepared once in its body frame, per frame. Degree 0 only (ValueError
        otherwise: view-dependent colour would need its SH rotated, see `Gaussians.transformed`)."""
        if self.sh_degree != 0:
            raise ValueError(f"Prepared.moved needs a degree-0 splat (view-independent colour), got degree "
                             f"{self.sh_degree}: use prepare(gaussians.transformed(T))")
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T must be a 4x4 rigid transform, got shape {T.shape}")
        columns = np.empty_like(self.columns)
        R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
        _move_columns(self.columns, R, t, columns)
        # the blocks' bounding spheres move with their Gaussians (radius and reach unchanged)
        return Prepared(columns[_MX:_MZ + 1].T, columns[_SXX:_SZZ + 1].T, self.opacities, self.sh, 0, self.qmax,
                        columns[_REACH], self.colors0, block_centre=self.block_centre @ R.T + t,
                        block_radius=self.block_radius, block_reach=self.block_reach, columns=columns,
                        workspace=self.workspace)


@njit(nogil=True, cache=True)
def _move_columns(columns, R, t, out):
    """`Prepared.moved`'s columns: means R m + t, covariances R Sigma R^T (upper triangle), reach
    copied."""
    p = np.empty((3, 3))
    for g in range(columns.shape[1]):
        mx, my, mz = columns[_MX, g], columns[_MY, g], columns[_MZ, g]
        for i in range(3):
            out[_MX + i, g] = R[i, 0] * mx + R[i, 1] * my + R[i, 2] * mz + t[i]
        sxx, sxy, sxz = np.float64(columns[_SXX, g]), np.float64(columns[_SXY, g]), np.float64(columns[_SXZ, g])
        syy, syz, szz = np.float64(columns[_SYY, g]), np.float64(columns[_SYZ, g]), np.float64(columns[_SZZ, g])
        # P = R Sigma (rows), then the upper triangle of P R^T
        for i in range(3):
            p[i, 0] = R[i, 0] * sxx + R[i, 1] * sxy + R[i, 2] * sxz
            p[i, 1] = R[i, 0] * sxy + R[i, 1] * syy + R[i, 2] * syz
            p[i, 2] = R[i, 0] * sxz + R[i, 1] * syz + R[i, 2] * szz
        k = _SXX
        for i in range(3):
            for j in range(i, 3):
                out[k, g] = p[i, 0] * R[j, 0] + p[i, 1] * R[j, 1] + p[i, 2] * R[j, 2]
                k += 1
        out[_REACH, g] = columns[_REACH, g]


PER_SPLAT_ARRAYS = ("means", "cov3d", "opacities", "qmax", "reach", "colors0")
"""The `Prepared` arrays with one row per Gaussian besides ``sh`` (joined by `StaticPrepared`)."""


@njit(parallel=True, nogil=True, cache=True)
def _cov3d(quats, scales, out):
    """out[n] = upper triangle (xx xy xz yy yz zz) of R S S^T R^T; R from the normalised (w, x, y, z)
    quaternion with the formula of `airvla_synth.geometry.quat_to_rotmat` (checked in the tests)."""
    for n in prange(quats.shape[0]):
        w, x, y, z = quats[n, 0], quats[n, 1], quats[n, 2], quats[n, 3]
        nrm = math.sqrt(w * w + x * x + y * y + z * z)
        if nrm > 0.0:
            w, x, y, z = w / nrm, x / nrm, y / nrm, z / nrm
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        sx, sy, sz = scales[n, 0] * scales[n, 0], scales[n, 1] * scales[n, 1], scales[n, 2] * scales[n, 2]
        out[n, 0] = r00 * r00 * sx + r01 * r01 * sy + r02 * r02 * sz
        out[n, 1] = r00 * r10 * sx + r01 * r11 * sy + r02 * r12 * sz
        out[n, 2] = r00 * r20 * sx + r01 * r21 * sy + r02 * r22 * sz
        out[n, 3] = r10 * r10 * sx + r11 * r11 * sy + r12 * r12 * sz
        out[n, 4] = r10 * r20 * sx + r11 * r21 * sy + r12 * r22 * sz
        out[n, 5] = r20 * r20 * sx + r21 * r21 * sy + r22 * r22 * sz


@njit(parallel=True, nogil=True, cache=True)
def _per_splat(scales, opac, sh, qmax, reach, colors0):
    """qmax, reach and colors0 of `Prepared` (same float64 arithmetic as the per-camera kernel)."""
    for n in prange(opac.shape[0]):
        o = opac[n]
        if o >= _AMIN:
            qm = 2.0 * (math.log(o) - _LOG_AMIN)
            qmax[n] = qm
            s = max(abs(scales[n, 0]), abs(scales[n, 1]), abs(scales[n, 2]))
            reach[n] = math.sqrt(max(qm, 0.0)) * s * _REACH_PAD
        else:
            qmax[n] = -1.0
            reach[n] = 0.0
        for ch in range(3):
            colors0[n, ch] = max(_C0 * sh[n, 0, ch] + 0.5, 0.0)


@njit(nogil=True, cache=True)
def _block_bounds(means, reach, b0, centre, radius, block_reach):
    """Bounding spheres (centre, radius, m) and largest reach of blocks b0.. of ``means``."""
    n = means.shape[0]
    for b in range(b0, centre.shape[0]):
        lo, hi = b * _BLOCK, min(n, (b + 1) * _BLOCK)
        cx = cy = cz = 0.0
        for g in range(lo, hi):
            cx += means[g, 0]
            cy += means[g, 1]
            cz += means[g, 2]
        cx, cy, cz = cx / (hi - lo), cy / (hi - lo), cz / (hi - lo)
        r2 = 0.0
        rho = 0.0
        for g in range(lo, hi):
            dx, dy, dz = means[g, 0] - cx, means[g, 1] - cy, means[g, 2] - cz
            r2 = max(r2, dx * dx + dy * dy + dz * dz)
            rho = max(rho, reach[g])
        centre[b, 0], centre[b, 1], centre[b, 2] = cx, cy, cz
        radius[b] = math.sqrt(r2) * (1.0 + 1e-6) + 1e-6
        block_reach[b] = rho


def prepare(g: Gaussians) -> Prepared:
    """The camera-independent data of ``g`` (see `Prepared`), computed once per splat."""
    quats = np.ascontiguousarray(g.quats, np.float64)
    scales = np.ascontiguousarray(g.scales, np.float64)
    n = len(g)
    cov = np.empty((n, 6), np.float32)
    _cov3d(quats, scales, cov)
    opac = np.ascontiguousarray(g.opacities, np.float32)
    sh = np.ascontiguousarray(g.sh, np.float32)
    qmax, reach, colors0 = np.empty(n), np.empty(n, np.float32), np.empty((n, 3), np.float32)
    _per_splat(scales, opac, sh, qmax, reach, colors0)
    return Prepared(np.ascontiguousarray(g.means, np.float32), cov, opac, sh, g.sh_degree, qmax, reach, colors0)


@njit(nogil=True, cache=True, inline="always")
def _sh_channel(sh, g, ch, deg, x, y, z):
    r = _C0 * sh[g, 0, ch]
    if deg > 0:
        r += -_C1 * y * sh[g, 1, ch] + _C1 * z * sh[g, 2, ch] - _C1 * x * sh[g, 3, ch]
        if deg > 1:
            xx, yy, zz = x * x, y * y, z * z
            r += (_C2[0] * x * y * sh[g, 4, ch] + _C2[1] * y * z * sh[g, 5, ch]
                  + _C2[2] * (2.0 * zz - xx - yy) * sh[g, 6, ch] + _C2[3] * x * z * sh[g, 7, ch]
                  + _C2[4] * (xx - yy) * sh[g, 8, ch])
            if deg > 2:
                r += (_C3[0] * y * (3.0 * xx - yy) * sh[g, 9, ch] + _C3[1] * x * y * z * sh[g, 10, ch]
                      + _C3[2] * y * (4.0 * zz - xx - yy) * sh[g, 11, ch]
                      + _C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[g, 12, ch]
                      + _C3[4] * x * (4.0 * zz - xx - yy) * sh[g, 13, ch] + _C3[5] * z * (xx - yy) * sh[g, 14, ch]
                      + _C3[6] * x * (xx - 3.0 * yy) * sh[g, 15, ch])
    return max(r + 0.5, 0.0)


@njit(parallel=True, nogil=True, cache=True, fastmath={"arcp", "contract"}, error_model="numpy")
def _project(columns, opac, qmax, colors0, sh, deg, R, t, campos, fx, fy, cx, cy, W, H, window, nthreads,
             block_centre, block_radius, block_reach, rec, zkey, trange, vcount):
    """Screen records of the Gaussians that reach the image, compacted per block: the k-th such
    Gaussian of block b is written at slot ``b * _BLOCK + k`` (so slots increase with the Gaussian's
    index) and ``vcount[b]`` counts them. ``rec`` [N, 16] float32, one 64-byte line per Gaussian:
    u, v (px), conic A B C (1/px^2), opacity, r g b, camera z (m), the inclusive pixel box j0 j1 i0 i1
    (float32); ``zkey``:
    camera z as float32, the sort key; ``trange``: the box's
    tile range packed as tx0 | tx1 << 16 | ty0 << 32 | ty1 << 48. ``window`` (X0, X1, Y0, Y1): only
    Gaussians reaching pixel columns [X0, X1) and rows [Y0, Y1) are kept, their boxes clipped to it
    (the whole image: (0, W, 0, H)); everything else is the whole image's. Per block the Gaussians
    are first all projected in a loop without branches (vectorized; the tests are ANDed into a keep
    flag) into one flat scratch array (rows `_KEEP` .. `_I1`), then the kept ones are compacted. For
    LLVM to vectorize that loop it reads one input array (``columns``, see `Prepared`) besides
    ``qmax``, writes one (the scratch: the rows' distances are compile-time constants, so no runtime
    overlap checks are needed between them), takes the camera as scalars, and divides without
    Python's zero-division check (``error_model="numpy"``: a division by 0 gives inf or NaN, which the
    keep flag then rejects). Compiled with reciprocal division and fused multiply-add allowed
    (``arcp``, ``contract``: within an ulp of each step; the culls' bounds carry a relative slack of
    1e-4), not with the other fast-math licences (no NaN assumptions: a NaN must fail the comparisons
    it meets)."""
    n = columns.shape[1]
    nblocks = (n + _BLOCK - 1) // _BLOCK
    tan_x = 0.5 * W / fx
    tan_y = 0.5 * H / fy
    lxp = (W - cx) / fx + _MARGIN * tan_x
    lxn = cx / fx + _MARGIN * tan_x
    lyp = (H - cy) / fy + _MARGIN * tan_y
    lyn = cy / fy + _MARGIN * tan_y
    X0, X1, Y0, Y1 = window[0], window[1], window[2], window[3]
    # block cull: a Gaussian at camera (x, y, z), z > 0, with reach rho can reach the image only if
    # x + kxn z + rho sx >= 0 (left edge; kxn = (cx + edge) / fx, sx = sqrt(1 + clamp^2) bounds the
    # Jacobian's row norm z |a| / fx), and likewise for the other three edges; over a block's sphere
    # (centre c, radius r) the left side is at most its value at c + r sqrt(1 + kxn^2)
    kxn, kxp = (cx - X0 + _EDGE_PX) / fx, (X1 - cx + _EDGE_PX) / fx
    kyn, kyp = (cy - Y0 + _EDGE_PX) / fy, (Y1 - cy + _EDGE_PX) / fy
    sx = math.sqrt(1.0 + max(lxn, lxp) ** 2) * _REACH_PAD
    sy = math.sqrt(1.0 + max(lyn, lyp) ** 2) * _REACH_PAD
    nxn, nxp = math.sqrt(1.0 + kxn * kxn), math.sqrt(1.0 + kxp * kxp)
    nyn, nyp = math.sqrt(1.0 + kyn * kyn), math.sqrt(1.0 + kyp * kyp)
    queue = np.zeros(1, np.int64)
    X0f, X1f, Y0f, Y1f = float(X0), float(X1 - 1), float(Y0), float(Y1 - 1)
    r00, r01, r02, t0 = R[0, 0], R[0, 1], R[0, 2], t[0]
    r10, r11, r12, t1 = R[1, 0], R[1, 1], R[1, 2], t[1]
    r20, r21, r22, t2 = R[2, 0], R[2, 1], R[2, 2], t[2]
    for _w in prange(nthreads):
        # one block's values, row by row in one array: the first loop over a block has no branch and
        # no compaction, so LLVM vectorizes it; the second copies the kept Gaussians' into the records
        vals = np.empty(_N_BLOCK_VALUES * _BLOCK)
        while True:
            b = _fetch_add(queue, 0, 1)
            if b >= nblocks:
                break
            s = b * _BLOCK
            ox, oy, oz = block_centre[b, 0], block_centre[b, 1], block_centre[b, 2]
            zc = r20 * ox + r21 * oy + r22 * oz + t2
            xc = r00 * ox + r01 * oy + r02 * oz + t0
            yc = r10 * ox + r11 * oy + r12 * oz + t1
            rb, rr = block_radius[b], block_reach[b]
            if (zc + rb <= _NEAR or xc + kxn * zc + rb * nxn + rr * sx < 0.0
                    or -xc + kxp * zc + rb * nxp + rr * sx < 0.0
                    or yc + kyn * zc + rb * nyn + rr * sy < 0.0
                    or -yc + kyp * zc + rb * nyp + rr * sy < 0.0):
                vcount[b] = 0
                continue
            lo = b * _BLOCK
            m = min(n, lo + _BLOCK) - lo
            for k in range(m):
                g = lo + k
                qm = qmax[g]
                mx, my, mz = columns[_MX, g], columns[_MY, g], columns[_MZ, g]
                z = r20 * mx + r21 * my + r22 * mz + t2
                front = z > _NEAR
                z = z if front else 1.0     # behind the near plane: dropped below, but no division by <= 0
                x = r00 * mx + r01 * my + r02 * mz + t0
                y = r10 * mx + r11 * my + r12 * mz + t1
                tx = z * min(max(x / z, -lxn), lxp)
                ty = z * min(max(y / z, -lyn), lyp)
                u = fx * x / z + cx
                v = fy * y / z + cy
                # cheap cull: the box half-width r sqrt(a^T Sigma a + eps) <= sqrt(reach^2 |a|^2 + qm eps)
                # with |a|^2 = (fx/z)^2 (1 + (tx/z)^2) (a = row of J W, W a rotation)
                rho = columns[_REACH, g]
                qe = qm * _EPS2D
                kx = rho * fx / z
                wx = tx / z
                bx = math.sqrt(kx * kx * (1.0 + wx * wx) + qe) * _REACH_PAD + 1e-3
                ky = rho * fy / z
                wy = ty / z
                by = math.sqrt(ky * ky * (1.0 + wy * wy) + qe) * _REACH_PAD + 1e-3
                near_window = ((u + bx >= X0 + 0.5) & (u - bx <= X1 - 0.5) & (v + by >= Y0 + 0.5)
                               & (v - by <= Y1 - 0.5))
                j00, j02 = fx / z, -fx * tx / (z * z)
                j11, j12 = fy / z, -fy * ty / (z * z)
                # T = J W (2x3)
                a0 = j00 * r00 + j02 * r20
                a1 = j00 * r01 + j02 * r21
                a2 = j00 * r02 + j02 * r22
                b0 = j11 * r10 + j12 * r20
                b1 = j11 * r11 + j12 * r21
                b2 = j11 * r12 + j12 * r22
                sxx, sxy, sxz = columns[_SXX, g], columns[_SXY, g], columns[_SXZ, g]
                syy, syz, szz = columns[_SYY, g], columns[_SYZ, g], columns[_SZZ, g]
                pa0 = sxx * a0 + sxy * a1 + sxz * a2
                pa1 = sxy * a0 + syy * a1 + syz * a2
                pa2 = sxz * a0 + syz * a1 + szz * a2
                pb0 = sxx * b0 + sxy * b1 + sxz * b2
                pb1 = sxy * b0 + syy * b1 + syz * b2
                pb2 = sxz * b0 + syz * b1 + szz * b2
                ca = a0 * pa0 + a1 * pa1 + a2 * pa2 + _EPS2D
                cb = a0 * pb0 + a1 * pb1 + a2 * pb2
                cc = b0 * pb0 + b1 * pb1 + b2 * pb2 + _EPS2D
                det = ca * cc - cb * cb
                r = math.sqrt(max(qm, 0.0))
                ex = r * math.sqrt(ca)
                ey = r * math.sqrt(cc)
                fj0 = max(np.ceil(u - ex - 0.5), X0f)
                fj1 = min(np.floor(u + ex - 0.5), X1f)
                fi0 = max(np.ceil(v - ey - 0.5), Y0f)
                fi1 = min(np.floor(v + ey - 0.5), Y1f)
                # a NaN anywhere fails one of these comparisons, so such a Gaussian is dropped
                ok = (qm >= 0.0) & front & near_window & (det > 0.0) & (fj0 <= fj1) & (fi0 <= fi1)
                vals[_KEEP * _BLOCK + k] = 1.0 if ok else 0.0
                vals[_U * _BLOCK + k] = u
                vals[_V * _BLOCK + k] = v
                vals[_CA * _BLOCK + k] = cc / det
                vals[_CB * _BLOCK + k] = -cb / det
                vals[_CC * _BLOCK + k] = ca / det
                vals[_Z * _BLOCK + k] = z
                vals[_J0 * _BLOCK + k] = fj0
                vals[_J1 * _BLOCK + k] = fj1
                vals[_I0 * _BLOCK + k] = fi0
                vals[_I1 * _BLOCK + k] = fi1
            for k in range(m):
                if vals[_KEEP * _BLOCK + k] == 0.0:
                    continue
                g = lo + k
                j0, j1 = int(vals[_J0 * _BLOCK + k]), int(vals[_J1 * _BLOCK + k])
                i0, i1 = int(vals[_I0 * _BLOCK + k]), int(vals[_I1 * _BLOCK + k])
                z = vals[_Z * _BLOCK + k]
                rec[s, 0] = vals[_U * _BLOCK + k]
                rec[s, 1] = vals[_V * _BLOCK + k]
                rec[s, 2] = vals[_CA * _BLOCK + k]
                rec[s, 3] = vals[_CB * _BLOCK + k]
                rec[s, 4] = vals[_CC * _BLOCK + k]
                rec[s, 5] = opac[g]
                rec[s, 9] = z
                rec[s, 10] = j0
                rec[s, 11] = j1
                rec[s, 12] = i0
                rec[s, 13] = i1
                zkey[s] = z
                trange[s] = ((j0 // _TILE) | ((j1 // _TILE) << 16) | ((i0 // _TILE) << 32)
                             | ((i1 // _TILE) << 48))
                if deg == 0:
                    rec[s, 6] = colors0[g, 0]
                    rec[s, 7] = colors0[g, 1]
                    rec[s, 8] = colors0[g, 2]
                else:
                    dx = columns[_MX, g] - campos[0]
                    dy = columns[_MY, g] - campos[1]
                    dz = columns[_MZ, g] - campos[2]
                    nrm = math.sqrt(dx * dx + dy * dy + dz * dz)
                    if nrm > 0.0:
                        dx, dy, dz = dx / nrm, dy / nrm, dz / nrm
                    for ch in range(3):
                        rec[s, 6 + ch] = _sh_channel(sh, g, ch, deg, dx, dy, dz)
                s += 1
            vcount[b] = s - b * _BLOCK


_SLOT_BITS = np.uint64(32)
"""A depth-sort entry is ``z bits << 32 | slot``: the float32 bits of camera z (z > 0, so the bits
order as the values) above the record's slot; ordering entries as integers orders by z, ties by
slot (= by Gaussian index), the stable depth order of the forward model."""
_SLOT_MASK = np.uint64(0xFFFFFFFF)
"""The slot bits of an entry."""
_MAX_DIGIT_BITS = 11
"""Widest radix digit (2048 buckets): keys spanning b bits take at least ceil(b / 11) passes of
equal digits (z from 0.5 to 20 m: 26 bits); `_sort_range` picks the count by cost."""
_INSERTION_SORT_BELOW = 48
"""Lists shorter than this are insertion sorted (whole entries are distinct: no stability needed);
longer ones radix sorted."""
_TILE_SORT_FROM = 32_768
"""From this many survivors on, with two threads or more, each tile's list is depth sorted by the
rasterizer's threads (`_sort_range` per tile, in parallel) instead of the whole list once in one
thread before binning (`_sort_all`). Measured on 2 cores, renders of both ways taking turns (ms per
frame, whole list / per tile): 2 threads, the ~1M room 38.6 / 33.8, the donut (44k survivors) 23.6 /
21.7, the guitar (90k) 21.9 / 21.5, the procedural room (8k) 9.98 / 10.1; one thread, where the
procedural room is 7 % slower per tile (its large Gaussians touch 3-4 tiles each: more to sort), the
whole list is always sorted once."""


@njit(parallel=True, nogil=True, cache=True)
def _gather_entries(vcount, zkey, trange, entries, tiles, with_tiles):
    """The valid slots (see `_project`) in slot order (= Gaussian index order) as depth-sort entries
    (`_SLOT_BITS`), and, when ``with_tiles``, their packed tile ranges in ``tiles``; returns their
    count."""
    nb = vcount.shape[0]
    base = np.empty(nb + 1, np.int64)
    base[0] = 0
    for b in range(nb):
        base[b + 1] = base[b] + vcount[b]
    zbits = zkey.view(np.int32)
    for b in prange(nb):
        for k in range(vcount[b]):
            slot = b * _BLOCK + k
            q = base[b] + k
            entries[q] = (np.uint64(zbits[slot]) << _SLOT_BITS) | np.uint64(slot)
            if with_tiles:
                tiles[q] = trange[slot]
    return base[nb]


@njit(nogil=True, cache=True)
def _sort_range(pairs, lo, hi, tmp, hist):
    """Sort ``pairs[lo:hi]`` (entries, `_SLOT_BITS`, in slot order) front to back: by z, ties by slot.
    Short lists by insertion; longer ones by a stable LSD radix sort of the key less the list's
    smallest, in as few passes of at most `_MAX_DIGIT_BITS` bits as its span needs (none when all
    depths are equal), using ``tmp`` (>= hi - lo entries) and ``hist`` (>= 2049). Afterwards only the
    low 32 bits (the slots) are meaningful."""
    m = hi - lo
    if m < _INSERTION_SORT_BELOW:
        for a in range(lo + 1, hi):
            x = pairs[a]
            c = a - 1
            while c >= lo and pairs[c] > x:
                pairs[c + 1] = pairs[c]
                c -= 1
            pairs[c + 1] = x
        return
    kmin = pairs[lo] >> _SLOT_BITS
    kmax = kmin
    for a in range(lo + 1, hi):
        key = pairs[a] >> _SLOT_BITS
        kmin = min(kmin, key)
        kmax = max(kmax, key)
    span = kmax - kmin
    if span == 0:
        return
    nbits = 64 - leading_zeros(span)
    # passes of equal digits, as many as make the cheapest sort: a pass reads and writes the m entries
    # and clears and sums its 2^digit histogram, so a short list takes narrower digits
    npass = (nbits + _MAX_DIGIT_BITS - 1) // _MAX_DIGIT_BITS
    best = npass * (2 * m + 2 * (1 << ((nbits + npass - 1) // npass)))
    for q in range(npass + 1, nbits + 1):
        cost = q * (2 * m + 2 * (1 << ((nbits + q - 1) // q)))
        if cost < best:
            best, npass = cost, q
    dbits = (nbits + npass - 1) // npass
    nd = 1 << dbits
    mask = np.uint64(nd - 1)
    base = kmin << _SLOT_BITS
    src = pairs[lo:hi]
    dst = tmp[:m]
    for a in range(m):
        src[a] -= base
    for p in range(npass):
        sh = np.uint64(_SLOT_BITS + p * dbits)
        for d in range(nd + 1):
            hist[d] = 0
        for a in range(m):
            hist[((src[a] >> sh) & mask) + 1] += 1
        for d in range(nd):
            hist[d + 1] += hist[d]
        for a in range(m):
            x = src[a]
            d = (x >> sh) & mask
            j = hist[d]
            dst[j] = x
            hist[d] = j + 1
        src, dst = dst, src
    if npass % 2 == 1:
        for a in range(m):
            pairs[lo + a] = src[a]


@njit(nogil=True, cache=True)
def _sort_all(entries, n, spare, hist, trange, tiles):
    """The first n entries sorted front to back (`_sort_range`) and ``tiles`` their packed tile ranges
    in that order, in one thread."""
    _sort_range(entries, 0, n, spare, hist)
    for q in range(n):
        tiles[q] = trange[np.int64(entries[q] & _SLOT_MASK)]


@njit(nogil=True, cache=True, inline="always")
def _count_chunk(tiles, lo, hi, ntx, cnt):
    """``cnt[tile]`` = boxes touching the tile among entries lo..hi-1."""
    cnt[:] = 0
    for k in range(lo, hi):
        tr = tiles[k]
        tx0, tx1, ty0, ty1 = tr & 0xFFFF, (tr >> 16) & 0xFFFF, (tr >> 32) & 0xFFFF, (tr >> 48) & 0xFFFF
        for tyy in range(ty0, ty1 + 1):
            for txx in range(tx0, tx1 + 1):
                cnt[tyy * ntx + txx] += 1


@njit(nogil=True, cache=True, inline="always")
def _fill_chunk(entries, tiles, lo, hi, ntx, pos, pairs):
    """Entries lo..hi-1 written into the tile lists at ``pos[tile]`` (advanced)."""
    for k in range(lo, hi):
        s = entries[k]
        tr = tiles[k]
        tx0, tx1, ty0, ty1 = tr & 0xFFFF, (tr >> 16) & 0xFFFF, (tr >> 32) & 0xFFFF, (tr >> 48) & 0xFFFF
        for tyy in range(ty0, ty1 + 1):
            for txx in range(tx0, tx1 + 1):
                t = tyy * ntx + txx
                q = pos[t]
                pos[t] = q + 1
                pairs[q] = s


@njit(parallel=True, nogil=True, cache=True)
def _count_tiles(tiles, n, ntx, counts, nthreads):
    """``counts[c, tile]``: boxes touching the tile among the c-th contiguous chunk of the entries."""
    nchunks = counts.shape[0]
    queue = np.zeros(1, np.int64)
    for _w in prange(nthreads):
        while True:
            c = _fetch_add(queue, 0, 1)
            if c >= nchunks:
                break
            _count_chunk(tiles, c * n // nchunks, (c + 1) * n // nchunks, ntx, counts[c])


@njit(nogil=True, cache=True)
def _tile_starts(counts, starts, offsets):
    """``offsets`` [n_tiles + 1]: tile lists' bounds; ``starts[c, tile]``: where chunk c writes in it
    (chunks in order, so each list keeps the sorted order)."""
    nchunks, n_tiles = counts.shape
    total = 0
    for tile in range(n_tiles):
        offsets[tile] = total
        for c in range(nchunks):
            starts[c, tile] = total
            total += counts[c, tile]
    offsets[n_tiles] = total
    return total


@njit(parallel=True, nogil=True, cache=True)
def _fill_tiles(entries, tiles, n, ntx, starts, pairs, nthreads):
    """Write each entry (`_gather_entries`, in slot order) into the lists of the tiles its box touches:
    ``pairs`` (uint64, one per Gaussian-tile pair), each chunk in its own ranges (``starts`` is
    advanced). A tile's entries are then contiguous and in slot order; binned from the depth-sorted
    whole list (`_sort_all`), each tile's list is in depth order too; otherwise the rasterizer sorts
    each tile's list before drawing it (`_sort_range`)."""
    nchunks = starts.shape[0]
    queue = np.zeros(1, np.int64)
    for _w in prange(nthreads):
        while True:
            c = _fetch_add(queue, 0, 1)
            if c >= nchunks:
                break
            _fill_chunk(entries, tiles, c * n // nchunks, (c + 1) * n // nchunks, ntx, starts[c], pairs)


_SERIAL_LISTS_BELOW = {"tbb": 4_096, "omp": 16_384, "workqueue": 16_384}
"""Per numba threading layer: with fewer survivors than this, the entries' gather and the binning
(`_gather_entries`, `_count_tiles`, `_fill_tiles`) run in the calling thread alone (`_numba_threads(1)`:
no parallel region, so no other thread to wake). What a two-thread region costs before its work
decides it (2 vCPUs here): under GNU OpenMP with ``OMP_WAIT_POLICY=PASSIVE`` the other thread is
asleep and takes 70-150 us to wake (more when the machine is loaded), more than the procedural room's
5-13k survivors take to gather (0.02-0.03 ms) and bin (0.1-0.15 ms) in one thread; TBB's threads stay
awake a little while between regions (4-30 us a region within a frame), and the parallel lists made
that room's two-thread frames 1.02-1.05x faster (three runs, 2026-12-21). The real splats' 44k-90k
survivors go faster on two under either."""


@contextmanager
def _numba_threads(threads: int):
    """Run numba's parallel regions of the block on ``threads`` threads (restored afterwards); with one,
    a parallel function runs in the calling thread (about 2 us, against 4-150 us to start another: see
    `_SERIAL_LISTS_BELOW`)."""
    before = numba.get_num_threads()
    if threads == before:
        yield
        return
    set_threads(threads)
    try:
        yield
    finally:
        set_threads(before)


@njit(nogil=True, cache=True)
def _tile_order(offsets, order):
    """Tiles by decreasing pair count: the order the threads take them in, so the costly tiles start
    first and the cheap ones fill the gaps at the end. Returns the longest tile list's length."""
    cost = offsets[1:] - offsets[:-1]
    order[:] = np.argsort(-cost, kind="mergesort")
    return cost.max()


_TILE_PIX = _TILE * _TILE
_HALF = _TILE // 2
"""The pixel loop runs over half a tile row at a time: 8 float32 lanes, one 256-bit vector."""
# A tile's pixel state, one flat float32 array (so that LLVM sees every access as one base plus a
# compile-time offset and vectorizes without runtime alias checks): per pixel, row-major in the tile,
# the transmittance T (> 0 while the pixel runs; once it has stopped, minus the T it stopped at) and
# the sums of w r, w g, w b and w z.
_S_T, _S_R, _S_G, _S_B, _S_Z = (np.uint64(k * _TILE_PIX) for k in range(5))
_S_SIZE = 5 * _TILE_PIX


@njit(nogil=True, cache=True, fastmath=True, inline="always")
def _composite_half(s, row, c0, cols, qa, qb, qc, o, cr, cg, cb, cz):
    """One Gaussian over columns ``c0 .. c0 + 7`` of one tile row (a loop LLVM turns into one pass of
    8-lane float32 vector instructions, no branch): alpha = min(0.99, o exp(-q/2)) = min(0.99, o 2^x)
    with x at tile column c ``(qa c + qb) c + qc`` (the row's quadratic in the column, already
    scaled by -log2(e)/2 and made in float64 by the caller, relative to the tile: the float32 terms
    are those of the tile's 16 columns, not of distances to a mean that may lie far outside it; the
    conic is positive definite, so x <= 0 up to rounding), 0 where
    the column is not in ``cols`` (bit c: column c of the tile in the box and still running) or
    alpha < 1/255; a pixel the Gaussian would bring below T = 1e-4 stops before it. ``s`` is the
    tile's state (`_S_T` ...), ``row`` the row's first pixel there. Returns how many pixels it
    stopped."""
    nstop = 0
    for c in range(c0, c0 + _HALF):
        cf = np.float32(c)
        alpha = min(np.float32(_AMAX), o * _exp2_f32((qa * cf + qb) * cf + qc))
        on = ((cols >> c) & 1) != 0
        alpha = alpha if (on and alpha >= np.float32(_AMIN)) else np.float32(0.0)
        p = np.uint64(row + c)   # unsigned: no negative-index wraparound, so LLVM sees the offsets
        tp = s[_S_T + p]
        nt = tp * (np.float32(1.0) - alpha)
        stop = nt < np.float32(_TMIN)   # stopped before (T < 0), or this Gaussian stops it
        first = stop and tp > np.float32(0.0)
        w = np.float32(0.0) if stop else alpha * tp
        s[_S_R + p] += w * cr
        s[_S_G + p] += w * cg
        s[_S_B + p] += w * cb
        s[_S_Z + p] += w * cz
        # a stopped pixel keeps minus the T it stopped at: -|tp| is -tp when this Gaussian stops it and tp
        # when it had stopped before; one select, so every lane is stored (written as tp for those lanes,
        # LLVM made it a masked store, which the next Gaussian's load of the same pixels waits on: 1.01-1.12x
        # on the rasterizer without it, bench/render.py's rows)
        s[_S_T + p] = -abs(tp) if stop else nt
        nstop += 1 if first else 0
    return nstop


@njit(parallel=True, nogil=True, cache=True, fastmath=True)
def _rasterize(offsets, pairs, rec, W, H, ntx, bg, order, out_rgb, out_depth, out_alpha, nthreads, sort_tiles,
               longest):
    queue = np.zeros(1, np.int64)
    n_tiles = order.shape[0]
    for _w in prange(nthreads):
        live = np.zeros(_TILE, np.int64)    # per tile row: bit c set while pixel (row, x0 + c) runs
        sort_tmp = np.empty(longest if sort_tiles else 0, np.uint64)
        sort_hist = np.empty((1 << _MAX_DIGIT_BITS) + 1, np.int64)
        s = np.empty(_S_SIZE, np.float32)
        while True:
            kt = _fetch_add(queue, 0, 1)
            if kt >= n_tiles:
                break
            tile = order[kt]
            ty = tile // ntx
            tx = tile - ty * ntx
            x0 = tx * _TILE
            y0 = ty * _TILE
            x1 = min(x0 + _TILE, W)
            y1 = min(y0 + _TILE, H)
            npix = (x1 - x0) * (y1 - y0)
            s[:_TILE_PIX] = 1.0    # T
            s[_TILE_PIX:] = 0.0    # the sums
            for rr in range(y1 - y0):
                live[rr] = (1 << (x1 - x0)) - 1
            ndone = 0
            k_end = offsets[tile + 1]
            if sort_tiles:   # else the lists were binned from the sorted whole list
                _sort_range(pairs, offsets[tile], k_end, sort_tmp, sort_hist)
            for k in range(offsets[tile], k_end):
                if ndone >= npix:
                    break
                if k + _PREFETCH_AHEAD < k_end:   # the records are read in depth order: at random
                    _prefetch_row(rec, np.int64(pairs[k + _PREFETCH_AHEAD] & _SLOT_MASK))
                g = np.int64(pairs[k] & _SLOT_MASK)
                gi0 = max(int(rec[g, 12]), y0)
                gi1 = min(int(rec[g, 13]), y1 - 1)
                gj0 = max(int(rec[g, 10]), x0)
                gj1 = min(int(rec[g, 11]), x1 - 1)
                # no test of the whole box before the rows: a Gaussian over stopped pixels only is passed
                # over row by row below (each row's running columns are 0), and the row loop costs what
                # that test would (dropping the test: 1.01-1.35x on the rasterizer, bench/render.py rows)
                box_cols = ((1 << (gj1 - gj0 + 1)) - 1) << (gj0 - x0)
                A = _NEG_HALF_LOG2E * np.float64(rec[g, 2])   # the conic scaled: 2^x = exp(-q/2)
                B = _NEG_HALF_LOG2E * np.float64(rec[g, 3])
                C = _NEG_HALF_LOG2E * np.float64(rec[g, 4])
                o = rec[g, 5]
                cr, cg, cb, cz = rec[g, 6], rec[g, 7], rec[g, 8], rec[g, 9]
                dx = x0 + 0.5 - np.float64(rec[g, 0])   # px, from the mean to the tile's first column
                v = np.float64(rec[g, 1])
                qa = np.float32(A)
                for i in range(gi0, gi1 + 1):
                    # each half of the row that holds running pixels of the box, as one vector
                    cols = live[i - y0] & box_cols
                    if cols == 0:
                        continue
                    dy = i + 0.5 - v
                    qb = np.float32(2.0 * (A * dx + B * dy))
                    qc = np.float32((A * dx + 2.0 * B * dy) * dx + C * dy * dy)
                    row = (i - y0) * _TILE
                    nstop = 0
                    if cols & ((1 << _HALF) - 1):
                        nstop += _composite_half(s, row, 0, cols, qa, qb, qc, o, cr, cg, cb, cz)
                    if cols >> _HALF:
                        nstop += _composite_half(s, row, _HALF, cols, qa, qb, qc, o, cr, cg, cb, cz)
                    if nstop > 0:
                        ndone += nstop
                        for c in range(x1 - x0):
                            if s[_S_T + np.uint64(row + c)] < 0.0:
                                live[i - y0] &= ~(1 << c)
            for i in range(y0, y1):
                for j in range(x0, x1):
                    p = np.uint64((i - y0) * _TILE + (j - x0))
                    tf = abs(s[_S_T + p])
                    a = 1.0 - tf
                    out_rgb[i, j, 0] = s[_S_R + p] + tf * bg[0]
                    out_rgb[i, j, 1] = s[_S_G + p] + tf * bg[1]
                    out_rgb[i, j, 2] = s[_S_B + p] + tf * bg[2]
                    out_alpha[i, j] = a
                    out_depth[i, j] = s[_S_Z + p] / a if a >= _DMIN else 0.0


class StaticPrepared:
    """A static scene's `Prepared` data joined with a moving part per frame, in one reused buffer.

    `with_part(part)` equals ``prepare(Gaussians.concatenate([scene, part]))`` (same order, SH padded
    the same way) but prepares only the part: the scene's per-splat data (covariances, degree-0
    colours, cull reach) are computed once.
    """

    def __init__(self, scene: Prepared) -> None:
        self.scene = scene
        self._buffer: Prepared | None = None
        self._seen: set[tuple] = set()
        self._alone: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def render_with_part(self, part: Prepared, T_CW: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                         width: int, height: int, background: np.ndarray, sh_degree: int | None = None):
        """`render_prepared` of `with_part(part)`, faster for a camera that stays put (the external view).

        From the second render through the same camera on, the scene alone is rendered once and kept;
        each frame then projects the part alone to find the pixels it can reach (`pixel_reach`: the
        union of its Gaussians' 1/255 boxes), and renders the scene plus the part only in the tiles
        holding them (with the whole image's forward model: see `render_prepared`), pasted into the
        kept image. A pixel outside every box of the part composites exactly the scene's Gaussians, so
        the image is bit for bit the whole render's."""
        T_CW = np.asarray(T_CW, dtype=np.float64)
        bg = np.ascontiguousarray(background, dtype=np.float64).reshape(3)
        view = (T_CW.tobytes(), float(fx), float(fy), float(cx), float(cy), int(width), int(height), bg.tobytes(),
                sh_degree)
        args = (T_CW, fx, fy, cx, cy, width, height, bg, sh_degree)
        if view not in self._alone:
            if view not in self._seen:
                self._seen.add(view)
                return render_prepared(self.with_part(part), *args)
            self._alone[view] = render_prepared(self.scene, *args)
        rgb, depth, alpha = (a.copy() for a in self._alone[view])
        box = pixel_reach(part, T_CW, fx, fy, cx, cy, width, height)
        if box is None:
            return rgb, depth, alpha
        T, W, H = rm.TILE, int(width), int(height)   # the window: the tiles holding those pixels
        j0, i0 = box[0] // T * T, box[2] // T * T
        j1, i1 = min(-(-(box[1] + 1) // T) * T, W), min(-(-(box[3] + 1) // T) * T, H)
        w_rgb, w_depth, w_alpha = render_prepared(self.with_part(part), *args, window=(j0, i0, j1 - j0, i1 - i0))
        rgb[i0:i1, j0:j1], depth[i0:i1, j0:j1], alpha[i0:i1, j0:j1] = w_rgb, w_depth, w_alpha
        return rgb, depth, alpha

    def with_part(self, part: Prepared) -> Prepared:
        """The scene followed by ``part``; the returned arrays are overwritten by the next call."""
        s, d = self.scene, part
        n, m = len(s.means), len(d.means)
        k = max(s.sh.shape[1], d.sh.shape[1])
        buf = self._buffer
        if buf is None or len(buf.means) != n + m or buf.sh.shape[1] != k:
            sh = np.zeros((n + m, k, 3), np.float32)
            sh[:n, :s.sh.shape[1]] = s.sh
            joined = {name: np.concatenate([getattr(s, name), getattr(d, name)]) for name in PER_SPLAT_ARRAYS}
            buf = Prepared(sh=sh, sh_degree=max(s.sh_degree, d.sh_degree), **joined)
            self._buffer = buf
        for name in PER_SPLAT_ARRAYS:   # means, cov3d, reach: into the projection's columns
            getattr(buf, name)[n:] = getattr(d, name)
        # the scene's whole blocks keep their bounds; the blocks holding the part are recomputed
        _block_bounds(buf.means, buf.reach, n // _BLOCK, buf.block_centre, buf.block_radius, buf.block_reach)
        buf.sh[n:] = 0.0
        buf.sh[n:, :d.sh.shape[1]] = d.sh
        buf.sh_degree = max(s.sh_degree, d.sh_degree)
        return buf


@njit(nogil=True, cache=True)
def _box_union(rec, vcount):
    """(j0, j1, i0, i1): the union of the pixel boxes of `_project`'s valid records (j0 > j1 when
    there are none)."""
    j0, j1, i0, i1 = 1 << 30, -1, 1 << 30, -1
    for b in range(vcount.shape[0]):
        for s in range(b * _BLOCK, b * _BLOCK + vcount[b]):
            j0, j1 = min(j0, int(rec[s, 10])), max(j1, int(rec[s, 11]))
            i0, i1 = min(i0, int(rec[s, 12])), max(i1, int(rec[s, 13]))
    return j0, j1, i0, i1


def pixel_reach(prep: Prepared, T_CW: np.ndarray, fx: float, fy: float, cx: float, cy: float, width: int,
                height: int) -> tuple[int, int, int, int] | None:
    """The inclusive pixel box (j0, j1, i0, i1) (columns, rows) holding every pixel a Gaussian of
    ``prep`` can reach from the camera (``T_CW`` world->camera, OpenCV), i.e. the union of the 1/255
    boxes `render_prepared` would draw them in; None when none reaches the image. Projection only: no
    sort, binning or rasterization."""
    W, H = int(width), int(height)
    ws = _project_view(prep, T_CW, fx, fy, cx, cy, W, H, np.array([0, W, 0, H], np.int64), 0)
    j0, j1, i0, i1 = _box_union(ws["rec"], ws["vcount"])
    return None if j0 > j1 else (int(j0), int(j1), int(i0), int(i1))


def set_threads(threads: int) -> int:
    """Use ``threads`` numba threads (0 = all available); returns the number in use."""
    n = numba.config.NUMBA_NUM_THREADS if threads <= 0 else min(int(threads), numba.config.NUMBA_NUM_THREADS)
    numba.set_num_threads(n)
    return n


def _cache_aligned(shape: tuple[int, ...], dtype) -> np.ndarray:
    """An empty C-contiguous array starting on a 64-byte cache line. numpy aligns only to 16 bytes, so
    a 64-byte record would otherwise straddle two lines (two fetches per record, one prefetched)."""
    dtype = np.dtype(dtype)
    count = int(np.prod(shape))
    raw = np.empty(count * dtype.itemsize + 64, np.uint8)
    start = -raw.ctypes.data % 64
    return raw[start:start + count * dtype.itemsize].view(dtype).reshape(shape)


def _scratch(prep: Prepared, W: int, H: int, nworkers: int) -> dict:
    """The per-Gaussian and per-tile scratch arrays of a render, reused while N and the thread count
    (per-Gaussian arrays) and the image size (per-tile arrays) stay the same, so a long episode of
    renders, windows of varying size included, allocates nothing but its images."""
    n = len(prep.means)
    key = (n, nworkers)
    ws = prep.workspace
    nchunks = nworkers * _CHUNKS_PER_THREAD
    if ws.get("key") != key:
        nblocks = -(-n // _BLOCK)
        ws.clear()
        ws.update(key=key, nthreads=nworkers, nchunks=nchunks, rec=_cache_aligned((n, 16), np.float32),
                  zkey=np.empty(n, np.float32),
                  vcount=np.empty(nblocks, np.int64),
                  trange=np.empty(n, np.int64), tiles=np.empty(n, np.int64), entries=np.empty(n, np.uint64),
                  spare=np.empty(n, np.uint64), hist=np.empty((1 << _MAX_DIGIT_BITS) + 1, np.int64),
                  capacity=0, pairs=np.empty(0, np.uint64))
    if ws.get("size") != (W, H):
        ntx, nty = -(-W // rm.TILE), -(-H // rm.TILE)
        ws.update(size=(W, H), ntx=ntx, counts=np.empty((nchunks, ntx * nty), np.int64),
                  starts=np.empty((nchunks, ntx * nty), np.int64), offsets=np.empty(ntx * nty + 1, np.int64),
                  order=np.empty(ntx * nty, np.int64))
    return ws


def _project_view(prep: Prepared, T_CW: np.ndarray, fx: float, fy: float, cx: float, cy: float, W: int, H: int,
                  bounds: np.ndarray, deg: int) -> dict:
    """Run `_project` for one camera (``T_CW`` 4x4 world->camera, OpenCV) into ``prep``'s scratch arrays
    for a W x H image, keeping Gaussians that reach pixel ``bounds`` (X0, X1, Y0, Y1); returns the
    scratch dict (records, z keys, tile ranges, per-block counts)."""
    T_CW = np.asarray(T_CW, dtype=np.float64)
    R = np.ascontiguousarray(T_CW[:3, :3])
    t = np.ascontiguousarray(T_CW[:3, 3])
    nworkers = numba.get_num_threads()
    ws = _scratch(prep, W, H, nworkers)
    _project(prep.columns, prep.opacities, prep.qmax, prep.colors0, prep.sh, deg, R, t, -R.T @ t,
             float(fx), float(fy), float(cx), float(cy), W, H, bounds, nworkers, prep.block_centre, prep.block_radius,
             prep.block_reach, ws["rec"], ws["zkey"], ws["trange"], ws["vcount"])
    return ws


PHASES = ("project", "sort", "count", "bin", "rasterize")
"""The phases `render_prepared` reports in ``phase_seconds`` (see the module docstring)."""


def render_prepared(prep: Prepared, T_CW: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                    width: int, height: int, background: np.ndarray, sh_degree: int | None = None,
                    window: tuple[int, int, int, int] | None = None, phase_seconds: dict | None = None):
    """Render one camera from prepared splat data. ``T_CW`` 4x4 world->camera (OpenCV).

    ``window`` = (x0, y0, w, h), a multiple of the 16-px tile (or reaching the image's edge), renders
    only pixels [y0, y0 + h) x [x0, x0 + w): the tiles inside it, each with the same Gaussians in the
    same order as in the whole image, so those pixels are bit for bit the whole render's. Returns
    (rgb [h, w, 3], depth [h, w], alpha [h, w]) float32 numpy arrays (new arrays; the scratch arrays in
    ``prep.workspace`` are reused, so one `Prepared` renders one camera at a time). ``phase_seconds``,
    when given, has each phase's wall time (s) of this render added to its entry (`PHASES`), for
    profiling (`bench/render.py --phases`)."""
    clock = [time.perf_counter()] if phase_seconds is not None else None

    def lap(name: str) -> None:
        if clock is not None:
            now = time.perf_counter()
            phase_seconds[name] = phase_seconds.get(name, 0.0) + now - clock[0]
            clock[0] = now

    deg = prep.sh_degree if sh_degree is None else min(int(sh_degree), prep.sh_degree)
    W, H = int(width), int(height)
    x0, y0, w, h = (0, 0, W, H) if window is None else (int(v) for v in window)
    T = rm.TILE
    if not (0 <= x0 and 0 <= y0 and w > 0 and h > 0 and x0 + w <= W and y0 + h <= H and x0 % T == 0
            and y0 % T == 0 and ((x0 + w) % T == 0 or x0 + w == W) and ((y0 + h) % T == 0 or y0 + h == H)):
        raise ValueError(f"window {window} is not a whole number of {T}-px tiles inside the {W} x {H} image")
    ws = _project_view(prep, T_CW, fx, fy, cx, cy, W, H, np.array([x0, x0 + w, y0, y0 + h], np.int64), deg)
    lap("project")
    ntx, nworkers = ws["ntx"], ws["nthreads"]
    survivors = int(ws["vcount"].sum())
    sort_tiles = nworkers > 1 and survivors >= _TILE_SORT_FROM
    list_threads = 1 if survivors < _SERIAL_LISTS_BELOW[numba.threading_layer()] else nworkers
    with _numba_threads(list_threads):
        # the tile ranges in index order for per-tile sorting; else `_sort_all` gathers them in depth order
        n = _gather_entries(ws["vcount"], ws["zkey"], ws["trange"], ws["entries"], ws["tiles"], sort_tiles)
        if not sort_tiles:
            _sort_all(ws["entries"], n, ws["spare"], ws["hist"], ws["trange"], ws["tiles"])
        lap("sort")
        _count_tiles(ws["tiles"], n, ntx, ws["counts"], list_threads)
        total = _tile_starts(ws["counts"], ws["starts"], ws["offsets"])
        lap("count")
        if ws["capacity"] < total:   # the Gaussian-tile pairs' entries, grown by 25 % steps
            cap = int(total * 1.25) + 1024
            ws.update(capacity=cap, pairs=np.empty(cap, np.uint64))
        _fill_tiles(ws["entries"], ws["tiles"], n, ntx, ws["starts"], ws["pairs"], list_threads)
        longest = _tile_order(ws["offsets"], ws["order"])
        lap("bin")
    order = ws["order"]
    if window is not None:   # the window's tiles only, still costly first
        ty, tx = np.divmod(order, ntx)
        order = order[(tx >= x0 // T) & (tx * T < x0 + w) & (ty >= y0 // T) & (ty * T < y0 + h)]
    out_rgb = np.empty((H, W, 3), np.float32)
    out_depth = np.empty((H, W), np.float32)
    out_alpha = np.empty((H, W), np.float32)
    bg = np.ascontiguousarray(background, dtype=np.float64).reshape(3)
    _rasterize(ws["offsets"], ws["pairs"], ws["rec"], W, H, ntx, bg, order, out_rgb, out_depth, out_alpha,
               nworkers, sort_tiles, longest)
    lap("rasterize")
    if window is not None:
        return (out_rgb[y0:y0 + h, x0:x0 + w].copy(), out_depth[y0:y0 + h, x0:x0 + w].copy(),
                out_alpha[y0:y0 + h, x0:x0 + w].copy())
    return out_rgb, out_depth, out_alpha
