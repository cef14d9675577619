"""A splat's cpu-kernel data kept between renders: `PreparedCache` (what `render` on the cpu backend
uses, `airvla_synth.render.api.prepared_cache`), and the digest that notices a changed splat."""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from airvla_synth.render.cpu import Prepared, prepare
from airvla_synth.splats.gaussians import Gaussians

_DIGEST_MUL = np.uint64(0x9E3779B97F4A7C15)
"""Odd multiplier of `_digest_words` (the 64-bit golden ratio)."""


_DIGEST_POS = np.uint64(0xD6E8FEB86659FD93)
"""Odd multiplier spreading a word's position over all 64 bits in `_digest_words`."""


@njit(parallel=True, nogil=True, cache=True)
def _digest_words(words):
    """A 64-bit digest of ``words`` (uint64): the wrapping sum over i of mix(w_i xor i * `_DIGEST_POS`),
    mix(x) = y xor (y >> 32) with y = x * `_DIGEST_MUL`. For a fixed position the word's term is a
    bijection of the word (xor, times an odd number, an xorshift: each invertible), so changing any one
    word always changes the digest; the mix is not linear, so values swapped or shifted between
    positions change it too (short of a 1-in-2^64 coincidence). One streaming read of the array on
    numba's threads."""
    acc = np.uint64(0)
    for i in prange(words.shape[0]):
        y = (words[i] ^ (np.uint64(i) * _DIGEST_POS)) * _DIGEST_MUL
        acc += y ^ (y >> np.uint64(32))
    return acc


def splat_digest(g: Gaussians) -> tuple:
    """What `PreparedCache` compares to notice a changed splat: per array of ``g`` (means, quats,
    scales, opacities, sh) its identity, shape, dtype and data address, and a digest of its bytes
    (`_digest_words`: any changed value changes it).

    Why every byte is read on every call (one streaming read, 56 bytes per Gaussian at degree 0:
    1.2-3.5 ms at 1M Gaussians on two threads of the development machine, 3-11 % of a frame of the
    ~1M rooms, `docs/benchmarks.md`) and not something cheaper: each cheaper check misses a change a
    user can make. A digest of a strided sample misses a value changed between the samples (one
    Gaussian moved: `test_a_changed_array_is_noticed_by_the_next_render` fails with one word in 16).
    Making the arrays read-only while kept and trusting them until writing is enabled again misses
    writes through a view made before (``v = g.means[:, 2]`` stays writeable) or through memory shared
    by another library (``torch.from_numpy`` of a read-only array only warns), and turns a user's
    ``g.means += t`` into a ValueError. Version counters need every write to go through code that
    counts, which numpy's in-place operations on the arrays do not. Identity and address alone (the
    arrays' objects) miss every in-place change."""
    out = []
    for a in (g.means, g.quats, g.scales, g.opacities, g.sh):
        raw = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
        n8 = raw.size // 8
        out.append((id(a), a.shape, a.dtype.str, a.__array_interface__["data"][0],
                    int(_digest_words(raw[:n8 * 8].view(np.uint64))), raw[n8 * 8:].tobytes()))
    return tuple(out)


PREPARED_KEPT = 2
"""`PreparedCache` keeps the prepared data of this many splats (the most recently rendered): at 1M
Gaussians about 60 MB each plus its renderer's scratch arrays (about 100 MB at 256 px, two threads)."""


@dataclass(eq=False)
class _CacheEntry:
    ref: weakref.ref
    digest: tuple
    prep: Prepared
    busy: threading.Lock = field(default_factory=threading.Lock)


class PreparedCache:
    """`prepare(g)` kept between calls on the same unchanged `Gaussians` object (what makes a loop of
    single `render` calls as fast per frame as one `render_batch`).

    ``with cache.prepared(g) as prep:`` gives ``g``'s `Prepared`: the kept one when ``g`` is the object
    it was made from and `splat_digest` finds every array the same (same objects, same bytes: a value
    changed in place, or an array replaced, is noticed and ``g`` prepared again), else a new one, then
    kept. At most ``size`` splats are kept (least recently used dropped first), and an entry goes when
    its `Gaussians` object is garbage collected (a weak reference: the cache never keeps a splat alive).
    Thread-safe: a kept `Prepared` (whose scratch arrays one render uses at a time) serves one caller at
    a time; a second thread rendering the same splat meanwhile gets a private `prepare(g)`, not kept."""

    def __init__(self, size: int = PREPARED_KEPT) -> None:
        self.size = int(size)
        self._lock = threading.RLock()
        self._entries: OrderedDict[int, _CacheEntry] = OrderedDict()
        self.prepares = 0   # how many times a splat was prepared (kept or private): for tests and benches

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        """Drop every kept entry."""
        with self._lock:
            self._entries.clear()

    def _forget(self, key: int, ref: weakref.ref) -> None:
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and entry.ref is ref:
                del self._entries[key]

    def _prepare(self, g: Gaussians) -> Prepared:
        self.prepares += 1
        return prepare(g)

    @contextmanager
    def prepared(self, g: Gaussians) -> Iterator[Prepared]:
        """``g``'s `Prepared` for the duration of the block (see the class)."""
        key = id(g)
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and entry.ref() is not g:   # a dead object's id, reused
                del self._entries[key]
                entry = None
            if entry is not None:
                if not entry.busy.acquire(blocking=False):   # another thread renders this splat now
                    entry = None
                    private = True
                else:
                    private = False
                    self._entries.move_to_end(key)
            else:
                private = False
        if private:
            yield self._prepare(g)
            return
        digest = splat_digest(g)
        if entry is None:
            entry = _CacheEntry(weakref.ref(g, lambda ref, key=key: self._forget(key, ref)), digest,
                                self._prepare(g))
            entry.busy.acquire()
            with self._lock:
                self._entries[key] = entry
                for k in [k for k, e in self._entries.items() if k != key][:max(0, len(self._entries) - self.size)]:
                    del self._entries[k]   # the oldest first (an entry in use stays valid for its user)
        elif entry.digest != digest:
            entry.prep, entry.digest = self._prepare(g), digest
        try:
            yield entry.prep
        finally:
            entry.busy.release()
