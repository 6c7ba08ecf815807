"""Spatial autocorrelation on contact graphs: global Moran's I, LISA, correlograms.

Every function takes per-cell ``values`` and a contact table (:func:`epitool.contacts`)
and works frame by frame when the contacts hold several frames (one compiled kernel,
reused for every frame).

Conventions (decisions recorded here, in one place)
---------------------------------------------------
Weights
    Binary contacts, row-standardised (spdep style ``"W"``): ``w_ij = 1/k_i`` for each of
    the ``k_i`` valid neighbours of cell ``i``. The contact table is symmetrised (an
    edge given one way is used both ways) and is never modified.
Which cells enter a statistic
    A cell whose value is not finite (NaN, inf) is *missing*; a cell with no neighbour
    that has a finite value is an *island*. Both are excluded from every sum (mean,
    variance, n) and flagged in the ``status`` column; they get no cluster. Excluding a
    missing cell can make a neighbour an island, never the other way round, so one pass
    suffices. Contacts to labels absent from ``values`` are ignored (such a cell is
    treated as not present). Fewer than 3 remaining cells is an :class:`InputError`.
Local Moran
    ``I_i = (n-1) z_i Σ_j w_ij z_j / Σ_k z_k²`` with ``z = x - mean(x)`` (the paper's
    formula; esda's ``Moran_Local.Is``; spdep ``localmoran(mlvar=FALSE)``. spdep's default
    ``mlvar=TRUE`` divides by ``n`` instead, i.e. its ``Ii`` is ``n/(n-1)`` times ours).
Analytic moments (``moments=``)
    ``EIi``, ``VIi`` are the exact mean and variance of ``I_i`` over permutations of the
    values: ``"conditional"`` (default; ``z_i`` fixed, the other ``n-1`` values permuted,
    the same null as ``p_sim``; Sokal et al. 1998 A7-A8, spdep's default since 2021) or
    ``"total"`` (all values permuted; Sokal A3-A4). Checked by enumerating every
    permutation of small graphs. The published formulas (esda ``EIc``/``VIc``,
    ``EI``/``VI``; spdep ``E.Ii``/``Var.Ii``) are the moments of the ``n``-scaled
    ``J_i = n/(n-1) I_i``, so ours are those times ``(n-1)/n`` (mean) and ``((n-1)/n)²``
    (variance), and ``ZIi = (Ii - EIi)/sqrt(VIi)`` is exactly spdep's default ``Z.Ii``
    (``mlvar=TRUE``; both settings of ``conditional``). spdep with ``mlvar=FALSE`` pairs the
    ``(n-1)``-scaled ``Ii`` with the ``n``-scaled moments (and, for ``conditional=FALSE``, an
    ``(n-1)``-based kurtosis), so its ``Z.Ii`` differs from ours by ``O(Z/n)``; esda reports
    no analytic local z. ``p_norm`` is two-sided (spdep's default ``alternative``).
    A cell touching every other cell, or at the mean, has conditional ``VIi = 0``: its
    ``ZIi`` and ``p_norm`` are NaN (never significant).
Permutation p (``p_sim``)
    Conditional permutation: for cell ``i`` its ``k_i`` neighbour values are replaced by
    ``k_i`` values drawn without replacement from the other ``n-1`` cells. With ``ge``,
    ``le`` the numbers of permutations whose ``I_i`` is >= / <= the observed one:
    ``rule="folded"`` (esda/spdep/GeoDa pseudo p) is ``(min(ge, le) + 1)/(P + 1)``, a
    one-sided p in the direction the observation lies, so under the null about ``2α`` of
    the cells have ``p < α`` (see docs/spatial.md for the measured rate);
    ``rule="two-sided"`` is ``min(1, 2 (min(ge, le) + 1)/(P + 1))`` and flags about ``α``.
    Ties (within rounding) count on both sides, so a cell at exactly the mean gets
    ``p = 1`` (esda counts only ``>=``, and reports such a cell as significant).
Permutation sampler
    For speed all cells of a frame draw from one pool of ``R`` (a prime >= 8 P, capped
    by memory) random neighbour sets; cell ``i`` uses ``P`` distinct pool rows chosen by
    its own random offset and stride modulo ``R``. Each cell's ``P`` draws are therefore
    independent, uniform conditional permutations (its p is exact in distribution);
    two cells share on average ``P²/R`` (~1/8 of) their draws, the same kind of
    cross-cell dependence esda has from its shared permutation matrix.
Clusters
    ``quadrant`` from the signs of ``z_i`` and its lag (``z > 0`` is High, as esda):
    HH, LH, LL, HL; ``cluster`` is the quadrant where the p used (``p_sim``, or its
    Benjamini-Hochberg adjustment ``q_sim`` with ``fdr=True``; ``p_norm``, from the
    ``moments=`` null, when ``permutations=0``) is < ``alpha``, else ``NS``. ``rim``: a
    cell not in an HH/LL core that touches one is its rim, "HH" or "LL" (or "mixed" if it touches both) — the paper's
    "darker shades" that show a cluster's full extent.
Constant values
    If the valid values of a frame are all equal (to rounding), local I is undefined:
    every statistic is NaN, every valid cell is NS, and an :class:`EpitoolWarning` says so.
Global permutations (``moran``, every ``correlogram`` order)
    ``p_sim`` counts ``P`` free permutations of the valid values (the randomisation null),
    each uniform on all ``n!`` rearrangements and independent of the others, with the
    folded / two-sided rule and the tie tolerance above. They are Fisher-Yates shuffles
    with exactly uniform indices (Lemire's nearly divisionless bounded integers, two
    indices from each 32 random bits below 65,536 cells), 16 permutations at a time in
    lockstep (the permuted values of a block sit side by side, one vector per row), and
    each chunk of 128 permutations has its own splitmix64 stream (so a task's chunks can
    run on any thread). Before issue 21 point 1 the permutations were one cumulative
    Fisher-Yates stream per statistic (53-bit float indices): the same null with other
    draws, so a ``p_sim`` differs from the earlier releases' by Monte Carlo error only
    (tested against that kernel, against esda and against exact enumeration).
Randomness
    ``seed`` (int or Generator) fixes every permutation: the same seed gives
    bit-identical results, whatever the number of threads.
"""

from __future__ import annotations

import contextlib
import math
import threading
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit, prange, types
from numba.core.extending import intrinsic
from scipy.special import ndtr

from . import columns as C
from .errors import EpitoolWarning, InputError

__all__ = ["moran", "lisa", "correlogram", "CLUSTER_CODES"]

#: integer codes of LISA classes in cluster-map images (0 = background)
CLUSTER_CODES = {"NS": 1, "HH": 2, "LL": 3, "LH": 4, "HL": 5, "excluded": 6,
                 "rim HH": 7, "rim LL": 8, "rim mixed": 9}

_STATUS = np.array(["ok", "missing", "island"], dtype=object)
_QUAD = np.array(["HH", "LH", "LL", "HL"], dtype=object)

_SINK = threading.local()


def _warn(message: str, stacklevel: int) -> None:
    """An :class:`EpitoolWarning`, or, inside :func:`collect_warnings` on this thread, one
    more message of its list (frame-parallel runs re-raise them in the serial order)."""
    sink = getattr(_SINK, "messages", None)
    if sink is not None:
        sink.append(EpitoolWarning(message))
    else:
        warnings.warn(message, EpitoolWarning, stacklevel=stacklevel + 1)


@contextlib.contextmanager
def collect_warnings():
    """Within the block, the statistics' warnings raised on *this thread* are appended to
    the list it yields instead of being raised (``warnings.catch_warnings`` is process-wide,
    so threads that compute frames side by side cannot use it)."""
    saved = getattr(_SINK, "messages", None)
    _SINK.messages = out = []
    try:
        yield out
    finally:
        _SINK.messages = saved


# --------------------------------------------------------------------------------------
# random numbers inside kernels: splitmix64, deterministic from one 63-bit seed
# --------------------------------------------------------------------------------------
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0


@njit(cache=True, inline="always")
def _next(state):
    state = state + _GOLDEN
    x = state
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    x = x ^ (x >> _S31)
    return state, x


@njit(cache=True, inline="always")
def _below(x, n):
    """Uniform integer in [0, n) from 64 random bits (53-bit float; bias < n / 2**53)."""
    return int(float(x >> _S11) * _INV53 * n)


# --------------------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _draw_pool(n, rows, width, seed):
    """``rows`` x ``width`` distinct uniform indices in [0, n) per row (width <= n)."""
    ids = np.empty((rows, width), dtype=np.int32)
    state = np.uint64(seed)
    for r in range(rows):
        m = 0
        while m < width:
            state, x = _next(state)
            j = _below(x, n)
            dup = False
            for t in range(m):
                if ids[r, t] == j:
                    dup = True
                    break
            if not dup:
                ids[r, m] = j
                m += 1
    return ids


@njit(cache=True, parallel=True, nogil=True)
def _lisa_counts(z, lagsum, deg, ids, prefix, offsets, strides, perms, tol):
    """Conditional-permutation counts ``ge``, ``le`` of every cell (see module notes).

    ``prefix[r, m]`` is the sum of ``z`` over the first ``m`` ids of pool row ``r``.
    Cell ``i`` with ``k`` neighbours uses rows ``(offsets[i] + p strides[i]) mod R``;
    if ``i`` itself is among the first ``k`` ids of a row, the ``k+1``-th id replaces it.
    Permuted and observed I_i share the factor ``(n-1) z_i / (k den)``, so the lag sums
    are compared directly (sign flipped for ``z_i < 0``); ``tol`` absorbs rounding.
    """
    n = z.shape[0]
    rows = ids.shape[0]
    ge = np.empty(n, dtype=np.int64)
    le = np.empty(n, dtype=np.int64)
    for i in prange(n):
        k = deg[i]
        zi = z[i]
        s_obs = lagsum[i]
        if zi == 0.0:
            ge[i] = perms
            le[i] = perms
            continue
        t_i = tol * (k + 2)
        r = offsets[i]
        st = strides[i]
        above = 0
        below = 0
        for p in range(perms):
            s = prefix[r, k]
            for t in range(k):
                if ids[r, t] == i:
                    s = prefix[r, k + 1] - zi
                    break
            d = s - s_obs
            if d >= -t_i:
                above += 1
            if d <= t_i:
                below += 1
            r += st
            if r >= rows:
                r -= rows
        if zi > 0.0:
            ge[i] = above
            le[i] = below
        else:
            ge[i] = below
            le[i] = above
    return ge, le


@njit(cache=True, nogil=True)
def _pool_hits(ids, n):  # pragma: no cover - compiled
    """Where each cell sits in the pool: ``start[i]:start[i+1]`` of ``hit_row`` / ``hit_pos``
    are the rows ``r`` and positions ``t`` with ``ids[r, t] == i`` (one counting sort)."""
    rows, width = ids.shape
    start = np.zeros(n + 1, dtype=np.int64)
    for r in range(rows):
        for t in range(width):
            start[ids[r, t] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    hit_row = np.empty(rows * width, dtype=np.int64)
    hit_pos = np.empty(rows * width, dtype=np.int64)
    for r in range(rows):
        for t in range(width):
            i = ids[r, t]
            hit_row[fill[i]] = r
            hit_pos[fill[i]] = t
            fill[i] += 1
    return start, hit_row, hit_pos


@njit(cache=True, parallel=True, nogil=True)
def _lisa_counts_marked(z, lagsum, deg, prefix_t, start, hit_row, hit_pos, offsets, strides,
                        perms, tol):  # pragma: no cover - compiled
    """:func:`_lisa_counts` with the same comparisons in a cache-friendlier layout (equal
    counts): ``prefix_t[m, r]`` is ``prefix[r, m]`` (the cells of one degree read one
    contiguous row of it), and instead of scanning the first ``k`` ids of every drawn row for
    cell ``i``, the rows where ``i`` is among them are marked beforehand (from the pool's
    inverted index ``start``/``hit_row``/``hit_pos``, :func:`_pool_hits`) in a byte per row."""
    n = z.shape[0]
    rows = prefix_t.shape[1]
    ge = np.empty(n, dtype=np.int64)
    le = np.empty(n, dtype=np.int64)
    nchunk = min(n, 64)
    for c in prange(nchunk):
        mark = np.zeros(rows, dtype=np.uint8)
        for i in range(c * n // nchunk, (c + 1) * n // nchunk):
            k = deg[i]
            zi = z[i]
            s_obs = lagsum[i]
            if zi == 0.0:
                ge[i] = perms
                le[i] = perms
                continue
            for h in range(start[i], start[i + 1]):
                if hit_pos[h] < k:
                    mark[hit_row[h]] = 1
            t_i = tol * (k + 2)
            base = prefix_t[k]
            alt = prefix_t[k + 1]
            r = offsets[i]
            st = strides[i]
            above = 0
            below = 0
            for p in range(perms):
                if mark[r]:
                    s = alt[r] - zi
                else:
                    s = base[r]
                d = s - s_obs
                if d >= -t_i:
                    above += 1
                if d <= t_i:
                    below += 1
                r += st
                if r >= rows:
                    r -= rows
            for h in range(start[i], start[i + 1]):
                mark[hit_row[h]] = 0
            if zi > 0.0:
                ge[i] = above
                le[i] = below
            else:
                ge[i] = below
                le[i] = above
    return ge, le


#: permutations evaluated together by the global Moran kernel: the permuted values of a
#: batch sit side by side in memory, so an edge loads one short contiguous row
_SIM_LANES = 16


@njit(cache=True, nogil=True)
def _bfs_order(indptr, indices):  # pragma: no cover - compiled
    """Breadth-first visiting order of a CSR graph (every component): ``pos[i]`` is the
    rank of cell ``i``. Cells that are close in the graph get close ranks."""
    n = indptr.shape[0] - 1
    pos = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    tail = 0
    for r in range(n):
        if pos[r] >= 0:
            continue
        pos[r] = tail
        queue[tail] = r
        head = tail
        tail += 1
        while head < tail:
            u = queue[head]
            head += 1
            for e in range(indptr[u], indptr[u + 1]):
                v = indices[e]
                if pos[v] < 0:
                    pos[v] = tail
                    queue[tail] = v
                    tail += 1
    return pos


@njit(cache=True, nogil=True)
def _renumber(indptr, indices):  # pragma: no cover - compiled
    """The graph renumbered by breadth-first rank: ``pos`` (cell -> rank), ``inv`` (rank ->
    cell) and the CSR ``ptr``, ``nbr`` over ranks, each row's edges in their original order."""
    n = indptr.shape[0] - 1
    pos = _bfs_order(indptr, indices)
    inv = np.empty(n, dtype=np.int64)
    for i in range(n):
        inv[pos[i]] = i
    ptr = np.empty(n + 1, dtype=np.int64)
    nbr = np.empty(indices.shape[0], dtype=np.int64)
    ptr[0] = 0
    for r in range(n):
        i = inv[r]
        o = ptr[r]
        for e in range(indptr[i], indptr[i + 1]):
            nbr[o] = pos[indices[e]]
            o += 1
        ptr[r + 1] = o
    return pos, inv, ptr, nbr


@njit(cache=True, nogil=True)
def _moran_sims_into(z, indptr, indices, perms, seed, lanes, out):  # pragma: no cover - compiled
    """Global Moran numerators ``Σ_i z_i lag_i`` of ``perms`` total permutations of z.

    The permutations are cumulative Fisher-Yates shuffles of one copy of ``z`` driven by
    splitmix64 from ``seed`` (the stream of every epitool release), and the numerators are
    bit-identical to the one-permutation-at-a-time loop that defines them
    (``epitool._reference.spatial.moran_sims_loop``): ``lanes`` successive shuffles are
    copied into the columns of an (n, lanes) block, and every lane repeats exactly that
    loop's operations in its order (edge sums from 0 in CSR order, then
    ``zp_i * acc / k_i`` added over i in order), so the lanes vectorise (a run-time lane
    count keeps LLVM's loop vectoriser on) without any change of rounding. The block's rows
    are stored, and the cell terms computed, in breadth-first order of the graph (the rows
    a cell reads were mostly read by the cells just before it); the terms are then added
    in cell order.
    """
    n = z.shape[0]
    pos, inv, ptr, nbr = _renumber(indptr, indices)
    contrib = np.empty((n, lanes), dtype=np.float64)
    zp = z.copy()
    block = np.zeros((n, lanes), dtype=np.float64)
    acc = np.empty(lanes, dtype=np.float64)
    num = np.empty(lanes, dtype=np.float64)
    state = np.uint64(seed)
    for p0 in range(0, perms, lanes):
        nb = min(lanes, perms - p0)
        for c in range(nb):
            for a in range(n - 1, 0, -1):
                state, x = _next(state)
                b = _below(x, a + 1)
                t = zp[a]
                zp[a] = zp[b]
                zp[b] = t
            for r in range(n):
                block[r, c] = zp[inv[r]]
        # cell terms in rank order (neighbouring rows stay in cache) ...
        for r in range(n):
            for c in range(nb):
                acc[c] = 0.0
            for e in range(ptr[r], ptr[r + 1]):
                row = block[nbr[e]]
                for c in range(nb):
                    acc[c] += row[c]
            d = ptr[r + 1] - ptr[r]
            me = block[r]
            cr = contrib[r]
            for c in range(nb):
                cr[c] = me[c] * acc[c] / d
        # ... summed in cell order, as the loop does
        for c in range(nb):
            num[c] = 0.0
        for i in range(n):
            cr = contrib[pos[i]]
            for c in range(nb):
                num[c] += cr[c]
        for c in range(nb):
            out[p0 + c] = num[c]


@njit(cache=True, nogil=True)
def _moran_sims_pairs_into(z, indptr, indices, perms, seed, lanes, out):  # pragma: no cover - compiled
    """Global Moran numerators of ``perms`` total permutations of z, each unordered edge
    once: ``Σ_{i<j} zp_i zp_j (1/k_i + 1/k_j)``, which is ``Σ_i zp_i lag_i`` in exact
    arithmetic (row-standardised weights on a symmetric graph).

    The permutations are the very ones of :func:`_moran_sims_into` (the same cumulative
    Fisher-Yates shuffles of the same splitmix64 stream, ``lanes`` at a time in a block
    stored in breadth-first order), but each unordered edge is read once (half the loads
    of the block, which is larger than the L2 cache at 8,000 cells) and the sum is made in
    another order: the numerators differ from the cell-order loop's in the last bits
    (relative differences of order 1e-15, tested to 1e-12). ``p_sim`` counts the numerators
    at or beyond the observed one with a tolerance of 64 ulp of the sums' magnitude
    (:func:`_global_moran`), far above those differences, so a count changes only if a
    permuted numerator falls within rounding distance of that tolerance's edge: the test
    data's ``p_sim`` are identical, and no such case is known.
    """
    n = z.shape[0]
    _, inv, ptr, nbr = _renumber(indptr, indices)
    # the upper half of the graph over ranks, each edge's weight 1/k_r + 1/k_v
    uptr = np.zeros(n + 1, dtype=np.int64)
    for r in range(n):
        c = 0
        for e in range(ptr[r], ptr[r + 1]):
            c += nbr[e] > r
        uptr[r + 1] = uptr[r] + c
    unbr = np.empty(uptr[n], dtype=np.int64)
    uw = np.empty(uptr[n], dtype=np.float64)
    for r in range(n):
        o = uptr[r]
        wr = 1.0 / (ptr[r + 1] - ptr[r])
        for e in range(ptr[r], ptr[r + 1]):
            v = nbr[e]
            if v > r:
                unbr[o] = v
                uw[o] = wr + 1.0 / (ptr[v + 1] - ptr[v])
                o += 1
    zp = z.copy()
    block = np.zeros((n, lanes), dtype=np.float64)
    acc = np.empty(lanes, dtype=np.float64)
    num = np.empty(lanes, dtype=np.float64)
    state = np.uint64(seed)
    for p0 in range(0, perms, lanes):
        nb = min(lanes, perms - p0)
        for c in range(nb):
            for a in range(n - 1, 0, -1):
                state, x = _next(state)
                b = _below(x, a + 1)
                t = zp[a]
                zp[a] = zp[b]
                zp[b] = t
            for r in range(n):
                block[r, c] = zp[inv[r]]
        for c in range(nb):
            num[c] = 0.0
        for r in range(n):
            for c in range(nb):
                acc[c] = 0.0
            for e in range(uptr[r], uptr[r + 1]):
                row = block[unbr[e]]
                w = uw[e]
                for c in range(nb):
                    acc[c] += w * row[c]
            me = block[r]
            for c in range(nb):
                num[c] += me[c] * acc[c]
        for c in range(nb):
            out[p0 + c] = num[c]


# --------------------------------------------------------------------------------------
# global Moran permutations in lanes (issue 21 point 1: well below the LISA's cost)
# --------------------------------------------------------------------------------------
#: doubles per vector register (AVX2) and vectors per block: a block holds the permuted
#: values of _LANES permutations, sub-block s (an (n, _LANE_W) array) lanes s*_LANE_W..
_LANE_W = 4
_LANE_SUBS = 4
_LANES = _LANE_W * _LANE_SUBS
#: permutations per random stream: the unit of work a thread takes (results do not
#: depend on the number of threads)
_CHUNK_PERMS = 8 * _LANES
#: largest bound for which two indices come from 32 random bits (s * s < 2**32)
_PAIR_MAX = 65535
_M32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_TWO32 = np.uint64(1 << 32)


@njit(cache=True, inline="always")
def _pair_below(state, w, s):
    """Two independent uniform integers in [0, s) from 32 random bits ``w`` (s <= 65535).

    Lemire's nearly divisionless bounded integer for the bound ``s*s``, its value read as two
    digits base ``s``: ``w s^2 = (i s + j) 2^32 + l`` with ``i = (w s) >> 32`` and
    ``j = ((w s mod 2^32) s) >> 32``. It is exactly uniform on [0, s^2) when ``l`` is at
    least ``2^32 mod s^2`` (the modulo is computed only when ``l < s^2``, rarely); otherwise
    the low 32 bits of the stream's next number replace ``w``."""
    ss = s * s
    while True:
        m = w * s
        i = m >> _S32
        m = (m & _M32) * s
        lo = m & _M32
        if lo >= ss or lo >= (_TWO32 - ss) % ss:
            return state, np.int64(i), np.int64(m >> _S32)
        state, x = _next(state)
        w = x & _M32


@njit(cache=True, inline="always")
def _pair_fast(state, w, s, ss):
    """:func:`_pair_below` (the same numbers) with its usual case inline: the product's low
    word is at least ``s*s`` (so at least ``2^32 mod s^2``: accepted) all but a fraction
    ``s^2 / 2^32`` of the time; the rest goes through the loop."""
    m = w * s
    i = m >> _S32
    m = (m & _M32) * s
    if (m & _M32) >= ss:
        return state, np.int64(i), np.int64(m >> _S32)
    return _pair_below(state, w, s)


@njit(cache=True, inline="always")
def _one_below(state, w, s):
    """One uniform integer in [0, s) from 32 random bits (Lemire; s < 2^32), as
    :func:`_pair_below` for one digit."""
    while True:
        m = w * s
        lo = m & _M32
        if lo >= s or lo >= (_TWO32 - s) % s:
            return state, np.int64(m >> _S32)
        state, x = _next(state)
        w = x & _M32


@njit(cache=True, inline="always")
def _draw4(state, s):
    """Four independent uniform integers in [0, s) (one per lane of a vector): one 64-bit
    number of the stream for s <= 65535 (a pair from each 32-bit half), two above."""
    state, x = _next(state)
    if s <= _PAIR_MAX:
        ss = s * s
        state, i0, i1 = _pair_fast(state, x & _M32, s, ss)
        state, i2, i3 = _pair_fast(state, x >> _S32, s, ss)
    else:
        state, i0 = _one_below(state, x & _M32, s)
        state, i1 = _one_below(state, x >> _S32, s)
        state, x = _next(state)
        state, i2 = _one_below(state, x & _M32, s)
        state, i3 = _one_below(state, x >> _S32, s)
    return state, i0, i1, i2, i3


@njit(cache=True, nogil=True)
def _draw4_seq(seed, bounds):  # pragma: no cover - compiled
    """The indices :func:`_draw4` gives for ``bounds`` in turn from ``seed`` (tests)."""
    out = np.empty((bounds.shape[0], 4), dtype=np.int64)
    state = np.uint64(seed)
    for k in range(bounds.shape[0]):
        state, i0, i1, i2, i3 = _draw4(state, np.uint64(bounds[k]))
        out[k, 0] = i0
        out[k, 1] = i1
        out[k, 2] = i2
        out[k, 3] = i3
    return out


@njit(cache=True, nogil=True)
def _lane_shuffle(blk, state):  # pragma: no cover - compiled
    """One Fisher-Yates shuffle of each of the 4 columns of ``blk`` (n, 4), in lockstep: at
    step ``a = n-1 .. 1`` row ``a`` of column ``c`` swaps with row ``i_c`` (:func:`_draw4`,
    bound ``a + 1``). The columns stay in one array, so the numerators read each row as one
    vector and no copy is made."""
    n = blk.shape[0]
    for a in range(n - 1, 0, -1):
        state, i0, i1, i2, i3 = _draw4(state, np.uint64(a + 1))
        t = blk[a, 0]
        blk[a, 0] = blk[i0, 0]
        blk[i0, 0] = t
        t = blk[a, 1]
        blk[a, 1] = blk[i1, 1]
        blk[i1, 1] = t
        t = blk[a, 2]
        blk[a, 2] = blk[i2, 2]
        blk[i2, 2] = t
        t = blk[a, 3]
        blk[a, 3] = blk[i3, 3]
        blk[i3, 3] = t
    return state


@intrinsic
def _lane_numerators(typingctx, block, uptr, unbr, uw):
    """``Σ_r b_r (Σ_e uw[e] b_{unbr[e]})`` over rows ``r`` and their edges ``uptr[r]:uptr[r+1]``
    for every lane of ``block`` (``(_LANE_SUBS, n, _LANE_W)`` float64, C order), as a tuple of
    ``_LANES`` floats.

    The loop is written in LLVM IR with one ``<_LANE_W x double>`` accumulator per
    sub-block, so the sums stay in vector registers (numba's loop vectoriser keeps such
    accumulators in memory, and its SLP vectoriser is off by default). Each lane's
    arithmetic is the scalar loop's, in its order: ``acc = 0; acc += w * b_v`` over a row's
    edges, then ``num += b_r * acc`` (separate multiply and add, no fused or reassociated
    operation), so every lane is bit for bit that loop on its column (tested against a plain
    Python twin).
    """
    f64, i64, i32 = types.float64, types.int64, types.int32
    want = ((block, f64, 3), (uptr, i64, 1), (unbr, i32, 1), (uw, f64, 1))
    if not all(isinstance(a, types.Array) and a.dtype == d and a.ndim == k and a.layout == "C"
               for a, d, k in want):
        return None
    sig = types.UniTuple(f64, _LANES)(block, uptr, unbr, uw)

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        bty, pty, nty, wty = signature.args
        blk = context.make_array(bty)(context, builder, value=args[0])
        ptr = context.make_array(pty)(context, builder, value=args[1]).data
        nbr = context.make_array(nty)(context, builder, value=args[2]).data
        wts = context.make_array(wty)(context, builder, value=args[3]).data
        data = blk.data
        I64 = ir.IntType(64)
        I32 = ir.IntType(32)
        vty = ir.VectorType(ir.DoubleType(), _LANE_W)
        zero = ir.Constant(vty, [0.0] * _LANE_W)
        one = ir.Constant(I64, 1)
        width = ir.Constant(I64, _LANE_W)
        n = builder.extract_value(blk.shape, 1)
        sub = builder.mul(n, width)                       # doubles per sub-block

        def vload(row, s):
            off = builder.add(builder.mul(ir.Constant(I64, s), sub), builder.mul(row, width))
            return builder.load(builder.bitcast(builder.gep(data, [off]), vty.as_pointer()), align=8)

        fn = builder.function
        entry = builder.block
        row_head, row_body, edge_head, edge_body, row_end, done = (
            fn.append_basic_block(f"lane_{k}") for k in
            ("row_head", "row_body", "edge_head", "edge_body", "row_end", "done"))
        builder.branch(row_head)

        builder.position_at_end(row_head)
        r = builder.phi(I64)
        r.add_incoming(ir.Constant(I64, 0), entry)
        num = []
        for _ in range(_LANE_SUBS):
            p = builder.phi(vty)
            p.add_incoming(zero, entry)
            num.append(p)
        builder.cbranch(builder.icmp_signed("<", r, n), row_body, done)

        builder.position_at_end(row_body)
        e0 = builder.load(builder.gep(ptr, [r]))
        e1 = builder.load(builder.gep(ptr, [builder.add(r, one)]))
        builder.branch(edge_head)

        builder.position_at_end(edge_head)
        e = builder.phi(I64)
        e.add_incoming(e0, row_body)
        acc = []
        for _ in range(_LANE_SUBS):
            p = builder.phi(vty)
            p.add_incoming(zero, row_body)
            acc.append(p)
        builder.cbranch(builder.icmp_signed("<", e, e1), edge_body, row_end)

        builder.position_at_end(edge_body)
        v = builder.sext(builder.load(builder.gep(nbr, [e])), I64)
        w = builder.load(builder.gep(wts, [e]))
        wv = builder.insert_element(ir.Constant(vty, ir.Undefined), w, ir.Constant(I32, 0))
        wv = builder.shuffle_vector(wv, ir.Constant(vty, ir.Undefined),
                                    ir.Constant(ir.VectorType(I32, _LANE_W), [0] * _LANE_W))
        for s in range(_LANE_SUBS):
            acc[s].add_incoming(builder.fadd(acc[s], builder.fmul(wv, vload(v, s))), edge_body)
        e.add_incoming(builder.add(e, one), edge_body)
        builder.branch(edge_head)

        builder.position_at_end(row_end)
        for s in range(_LANE_SUBS):
            num[s].add_incoming(builder.fadd(num[s], builder.fmul(vload(r, s), acc[s])), row_end)
        r.add_incoming(builder.add(r, one), row_end)
        builder.branch(row_head)

        builder.position_at_end(done)
        vals = [builder.extract_element(num[s], ir.Constant(I32, c))
                for s in range(_LANE_SUBS) for c in range(_LANE_W)]
        return context.make_tuple(builder, signature.return_type, vals)

    return sig, codegen


@njit(cache=True, nogil=True)
def _lane_graph(indptr, indices):  # pragma: no cover - compiled
    """The graph of :func:`_lane_sims_into`: cells renumbered by breadth-first rank
    (``inv``: rank -> cell, as :func:`_renumber`), each unordered edge once, in the row of
    its lower rank, in the row's CSR order (``uptr``, ``unbr`` as int32), with weight
    ``1/k_r + 1/k_v``. One branch-free pass over the edges (every edge is written, the
    write position advances for the upper ones: the test would be mispredicted half the
    time)."""
    n = indptr.shape[0] - 1
    pos = _bfs_order(indptr, indices)
    inv = np.empty(n, dtype=np.int64)
    for i in range(n):
        inv[pos[i]] = i
    invk = np.empty(n, dtype=np.float64)
    for i in range(n):
        invk[i] = 1.0 / (indptr[i + 1] - indptr[i])
    uptr = np.zeros(n + 1, dtype=np.int64)
    unbr = np.empty(indices.shape[0] + 1, dtype=np.int32)
    uw = np.empty(indices.shape[0] + 1, dtype=np.float64)
    o = 0
    for r in range(n):
        i = inv[r]
        wr = invk[i]
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            v = pos[j]
            unbr[o] = v
            uw[o] = wr + invk[j]
            o += v > r
        uptr[r + 1] = o
    return inv, uptr, unbr[:o], uw[:o]


@njit(cache=True, inline="always")
def _chunk_state(seed, chunk):
    """The first state of chunk ``chunk``'s stream: number ``chunk + 1`` of the splitmix64
    stream of ``seed`` (so each chunk starts at an unrelated point of the generator's
    sequence; two chunks' draws overlap with probability ~1e-13)."""
    _, x = _next(np.uint64(seed) + np.uint64(chunk) * _GOLDEN)
    return x


@njit(cache=True, nogil=True)
def _lane_sims_into(z, inv, uptr, unbr, uw, perms, seed, chunk_lo, chunk_hi, out):  # pragma: no cover - compiled
    """Global Moran numerators ``Σ_i zp_i lag_i`` of permutations ``[chunk_lo * _CHUNK_PERMS,
    min(perms, chunk_hi * _CHUNK_PERMS))`` of z into ``out`` (the graph of :func:`_lane_graph`).

    Chunk ``c`` (``_CHUNK_PERMS`` permutations) has its own splitmix64 stream
    (:func:`_chunk_state`) and starts from z in rank order in every lane; each block of
    ``_LANES`` permutations shuffles sub-block 0, 1, ... in turn (:func:`_lane_shuffle`, the
    lanes' previous arrangements onwards), then sums every lane's numerator
    (:func:`_lane_numerators`; lane ``s * _LANE_W + c`` is permutation ``p0 + s*_LANE_W + c``).
    Past ``perms`` a block's last lanes are computed and dropped. Every permutation is a
    Fisher-Yates shuffle with exactly uniform indices, so each is uniform on all
    permutations and independent of the others (module notes).
    """
    n = z.shape[0]
    block = np.empty((_LANE_SUBS, n, _LANE_W), dtype=np.float64)
    for chunk in range(chunk_lo, chunk_hi):
        state = _chunk_state(seed, chunk)
        for r in range(n):
            zr = z[inv[r]]
            for s in range(_LANE_SUBS):
                for c in range(_LANE_W):
                    block[s, r, c] = zr
        p_lo = chunk * _CHUNK_PERMS
        p_hi = min(perms, p_lo + _CHUNK_PERMS)
        for p0 in range(p_lo, p_hi, _LANES):
            for s in range(_LANE_SUBS):
                state = _lane_shuffle(block[s], state)
            t = _lane_numerators(block, uptr, unbr, uw)
            for c in range(min(_LANES, p_hi - p0)):
                out[p0 + c] = t[c]


def _lane_chunks(perms: int) -> int:
    return -(-int(perms) // _CHUNK_PERMS)


#: the global Moran permutations through :func:`_moran_sims_into` (every directed edge,
#: the numerators bit for bit the cell-order loop's; the path before this kernel) instead
#: of :func:`_moran_sims_pairs_into` (tests and benchmark)
_CELL_ORDER_SIMS = False


#: the global Moran permutations as they were before the lanes (issue 21 point 1): one
#: cumulative Fisher-Yates stream per task through :func:`_moran_sims_pairs_into` (or
#: :func:`_moran_sims_into` with ``_CELL_ORDER_SIMS``) -- other draws of the same null
#: (tests and benchmark)
_FISHER_YATES_SIMS = False


def _lanes_on() -> bool:
    return not (_FISHER_YATES_SIMS or _CELL_ORDER_SIMS)


def _sims_kernel():
    return _moran_sims_into if _CELL_ORDER_SIMS else _moran_sims_pairs_into


def _moran_sims(z, indptr, indices, perms, seed):
    """Global Moran numerators of ``perms`` total permutations of z (one task, see
    :func:`_lane_sims_into`; with ``_FISHER_YATES_SIMS`` :func:`_moran_sims_pairs_into`,
    with ``_CELL_ORDER_SIMS`` :func:`_moran_sims_into`)."""
    out = np.empty(int(perms), dtype=np.float64)
    z = np.ascontiguousarray(z, dtype=np.float64)
    indptr, indices = np.asarray(indptr, np.int64), np.asarray(indices, np.int64)
    if _lanes_on():
        inv, uptr, unbr, uw = _lane_graph(indptr, indices)
        _lane_sims_into(z, inv, uptr, unbr, uw, int(perms), int(seed), 0, _lane_chunks(perms), out)
    else:
        _sims_kernel()(z, indptr, indices, int(perms), int(seed), _SIM_LANES, out)
    return out


@njit(cache=True, nogil=True)
def _ring_pass(ptr, nbr, inv, max_order, src_lo, src_hi, mark, queue, counts, offsets,
               out_col, fill):  # pragma: no cover - compiled
    """Breadth-first search to depth ``max_order`` from the sources of rank [src_lo, src_hi).

    The graph is given renumbered by breadth-first rank (``ptr``, ``nbr``; ``inv`` maps a
    rank back to its cell), so consecutive sources explore overlapping, cached parts of it.
    ``counts[i, k-1]`` receives the number of cells at exact distance ``k`` from cell
    ``i``; with ``fill`` those cells (their own numbers, sorted) are written to ``out_col``
    from ``offsets[i, k-1]`` on. ``mark`` (one int per rank, -1 initially) stamps the ranks
    seen from the current source, so it is never cleared.
    """
    for r in range(src_lo, src_hi):
        i = inv[r]
        mark[r] = r
        queue[0] = r
        head = 0
        tail = 1
        for k in range(max_order):
            level_start = tail
            for q in range(head, level_start):
                u = queue[q]
                for e in range(ptr[u], ptr[u + 1]):
                    # branch-free (a cell is reached from several parents: the test would
                    # be mispredicted about half the time); queue has room for one more
                    v = nbr[e]
                    new = mark[v] != r
                    queue[tail] = v
                    mark[v] = r
                    tail += new
            head = level_start
            m = tail - level_start
            counts[i, k] = m
            if fill and m:
                o = offsets[i, k]
                # insertion sort of one (small) level, by cell number, into its slot
                for q in range(m):
                    v = inv[queue[level_start + q]]
                    t = o + q
                    while t > o and out_col[t - 1] > v:
                        out_col[t] = out_col[t - 1]
                        t -= 1
                    out_col[t] = v
            if m == 0:
                for kk in range(k + 1, max_order):
                    counts[i, kk] = 0
                break


@njit(cache=True, nogil=True)
def _ring_single(ptr, nbr, inv, max_order):  # pragma: no cover - compiled
    """:func:`_ring_pass`'s counting and filling in one search per source (one thread):
    each level, sorted by cell number as there, goes to a growing buffer in visiting order
    and is copied to its place once all sizes are known. Returns ``(counts, col, base)``
    of :func:`_order_rings_csr`, the same arrays."""
    n = inv.shape[0]
    counts = np.zeros((n, max_order), dtype=np.int64)
    start = np.zeros((n, max_order), dtype=np.int64)
    buf = np.empty(max(16, 32 * n), dtype=np.int64)
    mark = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n + 1, dtype=np.int64)
    t = 0
    for r in range(n):
        i = inv[r]
        mark[r] = r
        queue[0] = r
        head = 0
        tail = 1
        for k in range(max_order):
            level_start = tail
            for q in range(head, level_start):
                u = queue[q]
                for e in range(ptr[u], ptr[u + 1]):
                    v = nbr[e]
                    new = mark[v] != r
                    queue[tail] = v
                    mark[v] = r
                    tail += new
            head = level_start
            m = tail - level_start
            if m == 0:
                break
            counts[i, k] = m
            start[i, k] = t
            if t + m > buf.shape[0]:
                grown = np.empty(2 * buf.shape[0] + m, dtype=np.int64)
                grown[:t] = buf[:t]
                buf = grown
            for q in range(m):   # insertion sort of the level by cell number
                v = inv[queue[level_start + q]]
                w = t + q
                while w > t and buf[w - 1] > v:
                    buf[w] = buf[w - 1]
                    w -= 1
                buf[w] = v
            t += m
    base = np.zeros(max_order + 1, dtype=np.int64)
    for k in range(max_order):
        acc = 0
        for i in range(n):
            acc += counts[i, k]
        base[k + 1] = base[k] + acc
    col = np.empty(base[max_order], dtype=np.int64)
    for k in range(max_order):
        o = base[k]
        for i in range(n):
            m = counts[i, k]
            s0 = start[i, k]
            for q in range(m):
                col[o + q] = buf[s0 + q]
            o += m
    return counts, col, base


@njit(cache=True, nogil=True)
def _ring_cells(ptr, nbr, inv, max_order):  # pragma: no cover - compiled
    """:func:`_ring_single`'s arrays from one search per source with the sources taken in
    cell order: each level, sorted by cell number, is appended to its order's buffer, which
    then already is that order's column array (rows in cell order), so nothing is copied
    into place. A level is sorted by counting, for each member, the members below it
    (branch-free comparisons over a short array, which the compiler vectorises) instead of
    by insertion (a mispredicted branch per move). ``ptr``, ``nbr``, ``inv`` as
    :func:`_ring_pass`; the searches run over ranks (neighbouring rows stay cached)."""
    n = inv.shape[0]
    pos = np.empty(n, dtype=np.int64)
    for r in range(n):
        pos[inv[r]] = r
    counts = np.zeros((n, max_order), dtype=np.int64)
    cap = np.empty(max_order, dtype=np.int64)
    lens = np.zeros(max_order, dtype=np.int64)
    bufs = []
    for k in range(max_order):
        cap[k] = 6 * (k + 1) * n + 16   # about a Voronoi tissue's ring size; grown if short
        bufs.append(np.empty(cap[k], dtype=np.int64))
    mark = np.full(n, -1, dtype=np.int32)
    queue = np.empty(n + 1, dtype=np.int32)
    level = np.empty(n + 1, dtype=np.int32)
    for i in range(n):
        stamp = np.int32(i)
        r = pos[i]
        mark[r] = stamp
        queue[0] = r
        head = 0
        tail = 1
        for k in range(max_order):
            level_start = tail
            for q in range(head, level_start):
                u = queue[q]
                for e in range(ptr[u], ptr[u + 1]):
                    # branch-free, as in _ring_pass; queue has room for one more
                    v = nbr[e]
                    new = mark[v] != stamp
                    queue[tail] = v
                    mark[v] = stamp
                    tail += new
            head = level_start
            m = tail - level_start
            if m == 0:
                break
            counts[i, k] = m
            o = lens[k]
            if o + m > cap[k]:
                grown = np.empty(2 * cap[k] + m, dtype=np.int64)
                grown[:o] = bufs[k][:o]
                bufs[k] = grown
                cap[k] = grown.shape[0]
            out = bufs[k]
            for q in range(m):
                level[q] = inv[queue[level_start + q]]
            for q in range(m):   # the members are distinct: their ranks are a permutation
                v = level[q]
                below = 0
                for t in range(m):
                    below += level[t] < v
                out[o + below] = v
            lens[k] = o + m
    base = np.zeros(max_order + 1, dtype=np.int64)
    for k in range(max_order):
        base[k + 1] = base[k] + lens[k]
    col = np.empty(base[max_order], dtype=np.int64)
    for k in range(max_order):
        col[base[k]:base[k + 1]] = bufs[k][:lens[k]]
    return counts, col, base


# --------------------------------------------------------------------------------------
# graph preparation
# --------------------------------------------------------------------------------------
@dataclass
class _Graph:
    """Valid cells of one frame and their row-standardised CSR adjacency."""

    valid: np.ndarray      # indices (into the frame's cell arrays) of cells in the statistic
    indptr: np.ndarray     # CSR over compact indices 0..len(valid)-1
    indices: np.ndarray
    deg: np.ndarray        # number of valid neighbours of each valid cell
    status: np.ndarray     # per frame cell: 0 ok, 1 missing, 2 island
    n_valid_nb: np.ndarray  # per frame cell: number of finite-valued neighbours


def _graph(n_cells: int, a: np.ndarray, b: np.ndarray, finite: np.ndarray) -> _Graph:
    """``a -> b`` directed, symmetric, unique, sorted by (a, b) edges over frame cells."""
    ok = finite[a] & finite[b]
    a, b = a[ok], b[ok]
    nvn = np.bincount(a, minlength=n_cells).astype(np.int64)
    status = np.zeros(n_cells, dtype=np.int8)
    status[~finite] = 1
    status[finite & (nvn == 0)] = 2
    valid = np.flatnonzero(status == 0)
    cmap = np.full(n_cells, -1, dtype=np.int64)
    cmap[valid] = np.arange(len(valid))
    cb = cmap[b]
    deg = nvn[valid]
    indptr = np.zeros(len(valid) + 1, dtype=np.int64)
    np.cumsum(deg, out=indptr[1:])
    return _Graph(valid, indptr, cb.astype(np.int64), deg, status, nvn)


@njit(cache=True, nogil=True)
def _edges_kernel(labels, foc, nei):  # pragma: no cover - compiled
    """Symmetric unique edges ``a -> b`` sorted by (a, b) over positions in sorted ``labels``.

    One counting sort by row over both directions of every kept contact, then each (short)
    row sorted and its repeats dropped: O(m) where ``np.unique`` of packed keys sorts all
    2m keys. The same arrays as :func:`_edges_unique`.
    """
    n = labels.shape[0]
    m = foc.shape[0]
    pi = np.empty(m, dtype=np.int64)
    pj = np.empty(m, dtype=np.int64)
    kept = 0
    cnt = np.zeros(n + 1, dtype=np.int64)
    # label -> position through a table when the labels are small (they are, for label
    # images: a few times the cell count), else by binary search
    top = labels[n - 1]
    use_lut = labels[0] >= 0 and top <= 4 * n + (1 << 20)
    lut = np.full(top + 1 if use_lut else 1, -1, dtype=np.int64)
    if use_lut:
        for r in range(n):
            lut[labels[r]] = r
    for e in range(m):
        f = foc[e]
        g = nei[e]
        if f == g:
            continue
        if use_lut:
            if f < 0 or f > top or g < 0 or g > top:
                continue
            i = lut[f]
            j = lut[g]
            if i < 0 or j < 0:
                continue
        else:
            i = np.searchsorted(labels, f)
            if i >= n or labels[i] != f:
                continue
            j = np.searchsorted(labels, g)
            if j >= n or labels[j] != g:
                continue
        pi[kept] = i
        pj[kept] = j
        kept += 1
        cnt[i + 1] += 1
        cnt[j + 1] += 1
    for r in range(n):
        cnt[r + 1] += cnt[r]
    col = np.empty(cnt[n], dtype=np.int64)
    fill = cnt[:n].copy()
    for e in range(kept):
        i = pi[e]
        j = pj[e]
        col[fill[i]] = j
        fill[i] += 1
        col[fill[j]] = i
        fill[j] += 1
    a = np.empty(cnt[n], dtype=np.int64)
    out = 0
    for r in range(n):
        lo = cnt[r]
        hi = cnt[r + 1]
        if hi - lo > 32:
            col[lo:hi] = np.sort(col[lo:hi])
        else:
            for q in range(lo + 1, hi):
                v = col[q]
                t = q
                while t > lo and col[t - 1] > v:
                    col[t] = col[t - 1]
                    t -= 1
                col[t] = v
        last = -1
        for q in range(lo, hi):
            v = col[q]
            if v != last:
                a[out] = r
                col[out] = v     # out <= q: compaction in place never overtakes the reads
                out += 1
                last = v
    return a[:out].copy(), col[:out].copy()


_MEMO = threading.local()


@contextlib.contextmanager
def reuse_edges():
    """Within this block (this thread), :func:`_edges` of inputs equal to those of an
    earlier call returns that call's arrays instead of computing them again (LISA, Moran
    and the correlogram of one frame each map the same contacts). The inputs are compared
    by value (O(m), ~1 % of the computation), so a changed input is never served stale."""
    prev = getattr(_MEMO, "edges", None)
    _MEMO.edges = []
    try:
        yield
    finally:
        _MEMO.edges = prev


def _edges(labels: np.ndarray, foc: np.ndarray, nei: np.ndarray):
    """Map contact labels to positions in sorted ``labels``; symmetric unique edges
    ``a -> b`` sorted by (a, b) (compiled; equal to :func:`_edges_unique`)."""
    if len(labels) == 0 or len(foc) == 0:
        e = np.empty(0, dtype=np.int64)
        return e, e
    args = (np.ascontiguousarray(labels, dtype=np.int64), np.ascontiguousarray(foc, dtype=np.int64),
            np.ascontiguousarray(nei, dtype=np.int64))
    memo = getattr(_MEMO, "edges", None)
    if memo is not None:
        for key, out in memo:
            if all(k.shape == v.shape and np.array_equal(k, v) for k, v in zip(key, args)):
                return out
    out = _edges_kernel(*args)
    if memo is not None:
        memo[:] = [(tuple(a.copy() for a in args), out)]   # one frame at a time: one entry
    return out


def _edges_unique(labels: np.ndarray, foc: np.ndarray, nei: np.ndarray):
    """The NumPy definition of :func:`_edges` (``np.unique`` of packed keys; the path before
    issue 21 point 1, kept as the reference of its test and benchmark)."""
    n = len(labels)
    if n == 0 or len(foc) == 0:
        e = np.empty(0, dtype=np.int64)
        return e, e
    pf = np.searchsorted(labels, foc)
    pn = np.searchsorted(labels, nei)
    pf_c = np.minimum(pf, n - 1)
    pn_c = np.minimum(pn, n - 1)
    keep = (labels[pf_c] == foc) & (labels[pn_c] == nei) & (foc != nei)
    i, j = pf_c[keep], pn_c[keep]
    key = np.unique(np.concatenate([i * n + j, j * n + i]))
    return key // n, key % n


def _frame_values(values, column):
    """Split ``values`` into ``{frame or None: (labels sorted, x)}``."""
    if isinstance(values, pd.DataFrame):
        if column is None:
            raise InputError("values is a table; pass column= (e.g. 'mean_actin')")
        if column not in values.columns:
            raise InputError(f"no column {column!r} in the cell table; columns: {list(values.columns)}")
        if C.LABEL not in values.columns:
            raise InputError(f"the cell table needs a {C.LABEL!r} column")
        idx = [C.FRAME, C.LABEL] if C.FRAME in values.columns else [C.LABEL]
        values = values.set_index(idx)[column]
    if not isinstance(values, pd.Series):
        raise InputError("values must be a pandas Series indexed by cell label (or by "
                         "(frame, label)), or a cell table with column=")
    try:
        x_all = values.to_numpy(dtype=np.float64, na_value=np.nan)
    except (TypeError, ValueError) as exc:
        raise InputError(f"values must be numeric; got dtype {values.dtype}") from exc
    index = values.index
    out = {}
    if isinstance(index, pd.MultiIndex):
        if index.nlevels != 2:
            raise InputError("a MultiIndex of values must be (frame, label)")
        fr = np.asarray(index.get_level_values(0), dtype=np.int64)
        lab = np.asarray(index.get_level_values(1), dtype=np.int64)
        order = np.lexsort((lab, fr))
        fr, lab, x_all = fr[order], lab[order], x_all[order]
        bounds = np.flatnonzero(np.diff(fr)) + 1
        for s, e in zip(np.r_[0, bounds], np.r_[bounds, len(fr)]):
            out[int(fr[s])] = (lab[s:e], x_all[s:e])
    else:
        try:
            lab = np.asarray(index, dtype=np.int64)
        except (TypeError, ValueError) as exc:
            raise InputError("values must be indexed by integer cell labels") from exc
        order = np.argsort(lab, kind="stable")
        out[None] = (lab[order], x_all[order])
    for f, (lab, _) in out.items():
        dup = lab[1:][np.diff(lab) == 0]
        if len(dup):
            where = "" if f is None else f" in frame {f}"
            raise InputError(f"label {int(dup[0])} appears more than once{where} in values")
    return out


def _contact_frames(contacts):
    """``{frame: (focal, neighbor)}`` from a contact table or a libpysal W."""
    if not isinstance(contacts, pd.DataFrame):
        adj = getattr(contacts, "to_adjlist", None)
        if adj is None:
            raise InputError("contacts must be a contact table (epitool.contacts) or a libpysal W")
        # structure only: weights are re-derived (binary, row-standardised); W is not changed
        df = adj(remove_symmetric=False, drop_islands=True)
        foc = np.asarray(df["focal"], dtype=np.int64)
        nei = np.asarray(df["neighbor"], dtype=np.int64)
        return {0: (foc, nei)}, True
    for c in (C.FOCAL, C.NEIGHBOR):
        if c not in contacts.columns:
            raise InputError(f"not a contact table: missing column {c!r}; use epitool.contacts")
    foc = contacts[C.FOCAL].to_numpy(dtype=np.int64)
    nei = contacts[C.NEIGHBOR].to_numpy(dtype=np.int64)
    if C.FRAME not in contacts.columns:
        return {0: (foc, nei)}, True
    fr = contacts[C.FRAME].to_numpy(dtype=np.int64)
    order = np.argsort(fr, kind="stable")
    fr, foc, nei = fr[order], foc[order], nei[order]
    out = {}
    bounds = np.flatnonzero(np.diff(fr)) + 1
    for s, e in zip(np.r_[0, bounds], np.r_[bounds, len(fr)]):
        if e > s:
            out[int(fr[s])] = (foc[s:e], nei[s:e])
    return out, False


def _pairs(values, contacts, column):
    """Yield ``(frame, labels, x, (a, b))`` per frame of ``values``."""
    vals = _frame_values(values, column)
    cfr, single = _contact_frames(contacts)
    empty = (np.empty(0, np.int64), np.empty(0, np.int64))
    if None in vals or single:
        if len(vals) > 1:
            raise InputError("values hold several frames but the contacts have no frame column")
        if len(cfr) > 1:
            raise InputError(f"the contacts hold {len(cfr)} frames but values has no frame: "
                             "index values by (frame, label), or pass one frame of contacts")
        frame_v, (lab, x) = next(iter(vals.items()))
        frame = frame_v if frame_v is not None else (next(iter(cfr)) if cfr else 0)
        pair = next(iter(cfr.values())) if cfr else empty
        yield frame, lab, x, _edges(lab, *pair)
        return
    for frame, (lab, x) in vals.items():
        yield frame, lab, x, _edges(lab, *cfr.get(frame, empty))


#: the one call that draws a kernel's 63-bit seed: ``rng.integers(0, 2**63 - 1)``
_SEED_CALL = (0, 2**63 - 1, None)


def _draw(rng, call):
    """``rng.integers(low, high[, size])`` for ``call = (low, high, size)``: every draw of
    the statistics goes through here, so a frame's draws can be listed before they are made
    (:func:`frame_draw_plan`) and made elsewhere in the same order (:class:`Replay`)."""
    low, high, size = call
    return rng.integers(low, high) if size is None else rng.integers(low, high, size=size)


class Replay:
    """Stand-in for a :class:`numpy.random.Generator` that hands out numbers drawn before.

    Frame-parallel runs (:mod:`epitool.frame_parallel`): the driver makes every frame's draws
    from the one seeded generator, in the serial order (:func:`frame_draw_plan` lists them),
    and a worker computes the frame with ``Replay(draws)`` as its ``seed`` -- so its results
    are bit-identical to the serial run's. ``draws`` is a list of ``(call, value)``; a call
    that is not the next one listed is an internal error (the plan is out of step).
    """

    def __init__(self, draws):
        self._draws = list(draws)
        self._next = 0

    def integers(self, low, high=None, size=None):
        if self._next >= len(self._draws):
            raise RuntimeError("frame-parallel draw plan: more draws than planned")
        call, value = self._draws[self._next]
        if tuple(call) != (low, high, size):
            raise RuntimeError(f"frame-parallel draw plan out of step: planned {call}, "
                               f"drawn {(low, high, size)}")
        self._next += 1
        return value

    @property
    def exhausted(self) -> bool:
        return self._next == len(self._draws)


def make_draws(rng, calls) -> list:
    """``[(call, value), ...]``: the draws of ``calls`` from ``rng``, in order (for :class:`Replay`)."""
    return [(call, _draw(rng, call)) for call in calls]


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, (np.random.Generator, Replay)):
        return seed
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError) as exc:
        raise InputError(f"seed must be an int or a numpy Generator; got {seed!r}") from exc


def _check_common(permutations, alpha, rule):
    if isinstance(permutations, bool) or not isinstance(permutations, (int, np.integer)) or permutations < 0:
        raise InputError(f"permutations must be an integer >= 0; got {permutations!r}")
    if not (0.0 < float(alpha) < 1.0):
        raise InputError(f"alpha must be in (0, 1); got {alpha!r}")
    if rule not in ("folded", "two-sided"):
        raise InputError(f"rule must be 'folded' or 'two-sided'; got {rule!r}")


def _too_few(frame, n):
    raise InputError(f"frame {frame}: only {n} cell(s) have a finite value and a neighbour "
                     "with one; Moran/LISA need at least 3 (check the value column, the "
                     "contacts' gap, or drop this frame)")


def _is_constant(x: np.ndarray) -> bool:
    span = float(np.ptp(x))
    return span <= 8 * np.finfo(float).eps * max(float(np.max(np.abs(x))), np.finfo(float).tiny)


def _p_from_counts(ge, le, perms, rule):
    m = np.minimum(ge, le).astype(np.float64)
    p = (m + 1.0) / (perms + 1.0)
    if rule == "two-sided":
        p = np.minimum(1.0, 2.0 * p)
    return p


def _pool_rows(perms: int, width: int) -> int:
    target = max(perms + 1, min(8 * perms, 4_000_000 // max(width, 1)), 64)
    r = target | 1
    while True:
        if r > 2 and all(r % d for d in range(3, int(math.isqrt(r)) + 1, 2)):
            return r
        r += 2


def _bh(p: np.ndarray) -> np.ndarray:
    """Benjamini-Hochberg adjusted p-values (NaN-free input)."""
    n = len(p)
    order = np.argsort(p, kind="stable")
    q = p[order] * n / np.arange(1, n + 1)
    q = np.minimum.accumulate(q[::-1])[::-1]
    out = np.empty(n)
    out[order] = np.minimum(q, 1.0)
    return out


# --------------------------------------------------------------------------------------
# global Moran
# --------------------------------------------------------------------------------------
def _global_moran(x: np.ndarray, g: _Graph, permutations: int, rng, rule: str, frame,
                  tasks: list | None = None) -> dict:
    """One global Moran row. Its permutation seed is drawn from ``rng`` here (so the order
    of draws is the order of calls); with ``tasks`` the permutations themselves are only
    queued (``_run_sims`` fills ``p_sim`` in later, on several threads)."""
    xv = x[g.valid]
    n = len(xv)
    if n < 3:
        _too_few(frame, n)
    row = {C.FRAME: frame, C.N_CELLS: n, C.N_ISLANDS: int(np.sum(g.status == 2)),
           C.N_MISSING: int(np.sum(g.status == 1))}
    ei = -1.0 / (n - 1)
    if _is_constant(xv):
        _warn(f"frame {frame}: the values of all {n} cells are equal; Moran's I is "
              "undefined (reported as NaN)", stacklevel=3)
        nan = float("nan")
        row.update({C.MORAN_I: nan, C.MORAN_EI: ei, C.VI_NORM: nan, C.VI_RAND: nan,
                    C.Z_NORM: nan, C.Z_RAND: nan, C.P_NORM: nan, C.P_RAND: nan, C.P_SIM: nan})
        return row
    z = xv - xv.mean()
    den = float(z @ z)
    deg = g.deg.astype(np.float64)
    inv = 1.0 / deg
    if _NUMPY_MORAN_TERMS:
        src = np.repeat(np.arange(n), g.deg)
        lagsum = np.bincount(src, weights=z[g.indices], minlength=n)
        pair2 = (inv[src] + inv[g.indices]) ** 2
        colsum = np.bincount(g.indices, weights=inv[src], minlength=n)
    else:
        lagsum, pair2, colsum = _moran_terms(g.indptr, g.indices, z, inv)
    lag = lagsum / deg
    num = float(z @ lag)
    s0 = float(n)
    s1 = 0.5 * float(np.sum(pair2))
    s2 = float(np.sum((1.0 + colsum) ** 2))
    i_stat = n / s0 * num / den
    n2, s02 = n * n, s0 * s0
    vi_norm = (n2 * s1 - n * s2 + 3 * s02) / ((n - 1) * (n + 1) * s02) - ei * ei
    kurt = (np.sum(z ** 4) / n) / (den / n) ** 2
    if n > 3:
        a_ = n * ((n2 - 3 * n + 3) * s1 - n * s2 + 3 * s02)
        b_ = kurt * ((n2 - n) * s1 - 2 * n * s2 + 6 * s02)
        vi_rand = (a_ - b_) / ((n - 1) * (n - 2) * (n - 3) * s02) - ei * ei
    else:
        vi_rand = float("nan")
    with np.errstate(invalid="ignore", divide="ignore"):
        z_norm = (i_stat - ei) / math.sqrt(vi_norm) if vi_norm > 0 else float("nan")
        z_rand = (i_stat - ei) / math.sqrt(vi_rand) if vi_rand > 0 else float("nan")
    p_norm = 2.0 * float(ndtr(-abs(z_norm))) if np.isfinite(z_norm) else float("nan")
    p_rand = 2.0 * float(ndtr(-abs(z_rand))) if np.isfinite(z_rand) else float("nan")
    row.update({C.MORAN_I: i_stat, C.MORAN_EI: ei, C.VI_NORM: vi_norm, C.VI_RAND: vi_rand,
                C.Z_NORM: z_norm, C.Z_RAND: z_rand, C.P_NORM: p_norm, C.P_RAND: p_rand,
                C.P_SIM: float("nan")})
    if permutations:
        seed = int(_draw(rng, _SEED_CALL))
        tol = 64 * np.finfo(float).eps * (abs(num) + float(np.sum(np.abs(z) * np.abs(lag))) + den)
        task = _SimTask(row, z, g.indptr, g.indices, seed, num, tol)
        if tasks is None:
            _run_sims([task], permutations, rule)
        else:
            tasks.append(task)
    return row


#: compute the global Moran edge terms with NumPy (repeat / bincount) instead of the
#: compiled :func:`_moran_terms` (the path before issue 21 point 1; tests and benchmark)
_NUMPY_MORAN_TERMS = False


@njit(cache=True, nogil=True)
def _moran_terms(indptr, indices, z, inv):  # pragma: no cover - compiled
    """Edge terms of one global Moran, in one pass over the CSR graph: the lag sums
    ``Σ_j z_j`` per row, ``(1/k_i + 1/k_j)²`` per edge (in edge order) and the column sums
    ``Σ_i 1/k_i`` per cell. Each sum is made in edge order from 0, the order of
    ``np.bincount``, and the squares as ``x * x`` (NumPy's ``** 2``), so the results are
    bit-identical to the NumPy expressions they replace."""
    n = indptr.shape[0] - 1
    lagsum = np.empty(n, dtype=np.float64)
    pair2 = np.empty(indices.shape[0], dtype=np.float64)
    colsum = np.zeros(n, dtype=np.float64)
    for i in range(n):
        acc = 0.0
        wi = inv[i]
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            acc += z[j]
            t = wi + inv[j]
            pair2[e] = t * t
            colsum[j] += wi
        lagsum[i] = acc
    return lagsum, pair2, colsum


@dataclass
class _SimTask:
    """Queued permutations of one global Moran (see :func:`_run_sims`)."""

    row: dict
    z: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    seed: int
    num: float
    tol: float
    sims: np.ndarray | None = None     # the permuted numerators, filled by _run_sims
    graph: tuple | None = None         # _lane_graph of (indptr, indices)


#: queue permutation tasks up to about this many edge visits before running them
_TASK_BUDGET = 2_000_000


def _n_threads() -> int:
    """Threads for independent tasks: numba's setting (NUMBA_NUM_THREADS / set_num_threads)."""
    import numba

    return max(1, int(numba.get_num_threads()))


def _run_sims(tasks: list, permutations: int, rule: str) -> None:
    """Run queued global Moran permutations and write each task's ``p_sim`` into its row.

    Each task's permutations are chunks with their own random streams
    (:func:`_lane_sims_into`), so its numerators do not depend on which thread runs which
    chunk or when. On ``numba.get_num_threads()`` threads each task is split into up to
    that many runs of consecutive chunks (one frame's Moran uses every thread), and the
    runs of all tasks (frames, correlogram orders) go to the threads largest first; each
    run is one compiled, GIL-free call. The list is emptied.
    """
    if not tasks:
        return
    perms = int(permutations)
    threads = _n_threads()
    lanes = _lanes_on()
    kernel = _sims_kernel()
    n_chunks = _lane_chunks(perms) if lanes else 1
    for t in tasks:
        t.z = np.ascontiguousarray(t.z, dtype=np.float64)
        t.sims = np.empty(perms, dtype=np.float64)

    def prep(t):
        t.graph = _lane_graph(t.indptr, t.indices)

    def run(job):
        t, lo, hi = job
        if lanes:
            _lane_sims_into(t.z, *t.graph, perms, t.seed, lo, hi, t.sims)
        else:
            kernel(t.z, t.indptr, t.indices, perms, t.seed, _SIM_LANES, t.sims)

    splits = min(threads, n_chunks)
    jobs = []
    for t in sorted(tasks, key=lambda t: -(len(t.indices) + len(t.z))):
        cuts = np.linspace(0, n_chunks, splits + 1).round().astype(int)
        jobs += [(t, int(lo), int(hi)) for lo, hi in zip(cuts[:-1], cuts[1:]) if hi > lo]
    if threads == 1 or len(jobs) == 1:
        for t in tasks:
            if lanes:
                prep(t)
        for j in jobs:
            run(j)
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(threads, len(jobs))) as pool:
            if lanes:
                list(pool.map(prep, tasks))
            list(pool.map(run, jobs))
    for t in tasks:
        ge = int(np.sum(t.sims >= t.num - t.tol))
        le = int(np.sum(t.sims <= t.num + t.tol))
        t.row[C.P_SIM] = float(_p_from_counts(np.array([ge]), np.array([le]), perms, rule)[0])
        t.sims = t.graph = None
    tasks.clear()


def _task_cost(tasks: list) -> int:
    return sum(len(t.indices) + len(t.z) for t in tasks)


def moran(values, contacts, permutations: int = 999, seed=0, rule: str = "folded",
          column: str | None = None) -> pd.DataFrame:
    """Global Moran's I of per-cell values on a contact graph, frame by frame.

    Parameters
    ----------
    values : Series or DataFrame
        Per-cell values indexed by label (one frame) or by ``(frame, label)``; or a
        cell table with ``frame``/``label`` columns and ``column=``.
    contacts : DataFrame or libpysal.weights.W
        Contact table (:func:`epitool.contacts`) or a W (structure only, not modified).
    permutations : int, default 999
        Total (free) permutations for ``p_sim``; 0 skips them.
    seed : int or numpy.random.Generator, default 0
    rule : {"folded", "two-sided"}
        Permutation p rule (module notes); esda's is "folded".
    column : str, optional
        Value column when ``values`` is a table.

    Returns
    -------
    DataFrame, one row per frame
        ``frame, n, n_islands, n_missing, I, EI, VI_norm, VI_rand, z_norm, z_rand,
        p_norm, p_rand, p_sim`` (analytic p two-sided, as esda's default).
    """
    _check_common(permutations, 0.05, rule)
    rng = _rng(seed)
    rows, tasks = [], []
    for frame, lab, x, (a, b) in _pairs(values, contacts, column):
        g = _graph(len(lab), a, b, np.isfinite(x))
        rows.append(_global_moran(x, g, permutations, rng, rule, frame, tasks))
        if _task_cost(tasks) > _TASK_BUDGET:
            _run_sims(tasks, permutations, rule)
    _run_sims(tasks, permutations, rule)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------
# LISA
# --------------------------------------------------------------------------------------
def _lisa_frame(frame, lab, x, a, b, permutations, rng, alpha, rule, fdr, moments):
    ncell = len(lab)
    finite = np.isfinite(x)
    g = _graph(ncell, a, b, finite)
    n = len(g.valid)
    if n < 3:
        _too_few(frame, n)
    nan = np.full(ncell, np.nan)
    out = {C.FRAME: np.full(ncell, frame, dtype=np.int64), C.LABEL: lab, C.VALUE: x,
           C.Z: nan.copy(), C.LAG: nan.copy(), C.N_VALID_NEIGHBORS: g.n_valid_nb,
           C.II: nan.copy(), C.EII: nan.copy(), C.VII: nan.copy(), C.ZII: nan.copy(),
           C.P_NORM: nan.copy(), C.P_SIM: nan.copy()}
    if fdr:
        out[C.Q_SIM] = nan.copy()
    quadrant = np.full(ncell, None, dtype=object)
    cluster = np.full(ncell, None, dtype=object)
    xv = x[g.valid]
    v = g.valid
    if _is_constant(xv):
        _warn(f"frame {frame}: the values of all {n} valid cells are equal; local "
              "Moran is undefined, no cell is in a cluster", stacklevel=3)
        cluster[v] = "NS"
        if moments == "total":  # the only moment that does not depend on the values
            out[C.EII][v] = -1.0 / n
    else:
        z = xv - xv.mean()
        den = float(z @ z)
        src = np.repeat(np.arange(n), g.deg)
        lagsum = np.bincount(src, weights=z[g.indices], minlength=n)
        deg = g.deg.astype(np.float64)
        lag = lagsum / deg
        ii = (n - 1) * z * lag / den
        ei, vi = _local_moments(z, deg, moments)
        with np.errstate(invalid="ignore", divide="ignore"):
            zi = np.where(vi > 0, (ii - ei) / np.sqrt(np.where(vi > 0, vi, 1.0)), np.nan)
        p_norm = 2.0 * ndtr(-np.abs(zi))
        out[C.Z][v] = z
        out[C.LAG][v] = lag
        out[C.II][v] = ii
        out[C.EII][v] = ei
        out[C.VII][v] = vi
        out[C.ZII][v] = zi
        out[C.P_NORM][v] = p_norm
        q = np.where(z > 0, np.where(lag > 0, 0, 3), np.where(lag > 0, 1, 2))
        quadrant[v] = _QUAD[q]
        if permutations:
            p_sim = _lisa_pvalues(z, lagsum, g.deg, permutations, rng, rule)
            out[C.P_SIM][v] = p_sim
            p_use = p_sim
        else:
            p_use = p_norm
        if fdr:
            p_use = _bh(np.where(np.isfinite(p_use), p_use, 1.0))
            out[C.Q_SIM][v] = p_use
        sig = p_use < alpha
        cluster[v] = np.where(sig, _QUAD[q], "NS")
    # rim: non-core valid cells touching an HH / LL core
    rim = np.full(ncell, None, dtype=object)
    cv = cluster[v]
    core_hh = (cv == "HH")
    core_ll = (cv == "LL")
    if core_hh.any() or core_ll.any():
        src = np.repeat(np.arange(n), g.deg)
        t_hh = np.bincount(src, weights=core_hh[g.indices].astype(float), minlength=n) > 0
        t_ll = np.bincount(src, weights=core_ll[g.indices].astype(float), minlength=n) > 0
        noncore = ~(core_hh | core_ll)
        r = np.full(n, None, dtype=object)
        r[noncore & t_hh & ~t_ll] = "HH"
        r[noncore & t_ll & ~t_hh] = "LL"
        r[noncore & t_ll & t_hh] = "mixed"
        rim[v] = r
    out[C.QUADRANT] = quadrant
    out[C.CLUSTER] = cluster
    out[C.RIM] = rim
    out[C.STATUS] = _STATUS[g.status]
    return pd.DataFrame(out)


def _local_moments(z: np.ndarray, deg: np.ndarray, moments: str):
    """Exact permutation mean and variance of ``I_i = (n-1) z_i lag_i / Σ z²``.

    Binary row-standardised weights: ``w_i = Σ_j w_ij = 1`` and ``w_i2 = Σ_j w_ij² = 1/k_i``.
    Writing ``I_i = c J_i`` with ``c = (n-1)/n`` and ``J_i = z_i lag_i / m2``, ``m2 = Σz²/n``
    (spdep's default ``mlvar=TRUE`` statistic), the textbook formulas (Sokal et al. 1998,
    A3-A4 and A7-A8; esda ``EI``/``VI``, ``EIc``/``VIc``; spdep ``E.Ii``/``Var.Ii``) are the
    moments of ``J_i``; ours are ``c E[J_i]`` and ``c² Var[J_i]``, so ``ZIi`` is scale free.

    conditional (``z_i`` fixed, the other ``n-1`` values permuted): the ``k`` neighbour
    values are a sample without replacement from the other values, whose mean is
    ``-z_i/(n-1)`` and whose sum of squares is ``n m2 - z_i²``, hence
    ``E[J_i] = -z_i² / ((n-1) m2)`` and
    ``Var[J_i] = (z_i/m2)² n/(n-2) (w_i2 - 1/(n-1)) (m2 - z_i²/(n-1))``.
    total (all ``n`` values permuted): ``E[J_i] = -1/(n-1)`` and
    ``Var[J_i] = w_i2 (n-b2)/(n-1) + (1-w_i2)(2 b2-n)/((n-1)(n-2)) - 1/(n-1)²`` with the
    kurtosis ``b2 = m4/m2²``.
    """
    n = len(z)
    n1 = n - 1
    c = n1 / n
    m2 = float(z @ z) / n
    wi2 = 1.0 / deg
    if moments == "conditional":
        z2 = z * z
        ej = -z2 / (n1 * m2)
        # both factors vanish exactly in theory in degenerate cases (a cell touching every
        # other cell; all other values equal): keep rounding from making them positive
        f_w = wi2 - 1.0 / n1
        f_w = np.where(f_w > 64 * np.finfo(float).eps * wi2, f_w, 0.0)
        f_z = m2 - z2 / n1
        f_z = np.where(f_z > 64 * np.finfo(float).eps * m2, f_z, 0.0)
        vj = (z / m2) ** 2 * (n / (n - 2)) * f_w * f_z
    else:
        b2 = (float(np.sum(z ** 4)) / n) / (m2 * m2)
        ej = np.full(n, -1.0 / n1)
        vj = wi2 * (n - b2) / n1 + (1.0 - wi2) * (2 * b2 - n) / (n1 * (n - 2)) - ej * ej
    return c * ej, c * c * vj


def _lisa_pvalues(z, lagsum, deg, permutations, rng, rule):
    ge, le = _lisa_tail_counts(z, lagsum, deg, permutations, rng)
    return _p_from_counts(ge, le, permutations, rule)


def _lisa_draw_calls(n: int, deg: np.ndarray, permutations: int) -> tuple[int, int, list]:
    """``(width, rows, calls)`` of one frame's conditional permutations: the pool's row width
    and number of rows and the draws made for them (pool seed, per-cell offsets and strides)."""
    width = int(deg.max()) + 1  # <= n: ids of a row are distinct; id k+1 replaces i if drawn
    rows = _pool_rows(int(permutations), width + 1)
    return width, rows, [_SEED_CALL, (0, rows, n), (1, rows, n)]


def _lisa_tail_counts(z, lagsum, deg, permutations, rng):
    """Numbers of conditional permutations with I_i >= / <= the observed I_i, per cell."""
    n = len(z)
    width, rows, calls = _lisa_draw_calls(n, deg, permutations)
    seed = int(_draw(rng, calls[0]))
    offsets = _draw(rng, calls[1]).astype(np.int64)
    strides = _draw(rng, calls[2]).astype(np.int64)
    ids = _draw_pool(n, rows, width, seed)
    prefix = np.zeros((rows, width + 1), dtype=np.float64)
    np.cumsum(z[ids], axis=1, out=prefix[:, 1:])
    tol = 64 * np.finfo(float).eps * float(np.max(np.abs(z)))
    if _SCAN_POOL_ROWS:
        return _lisa_counts(z, lagsum, deg.astype(np.int64), ids, prefix, offsets, strides,
                            int(permutations), tol)
    start, hit_row, hit_pos = _pool_hits(ids, n)
    return _lisa_counts_marked(z, lagsum, deg.astype(np.int64), np.ascontiguousarray(prefix.T),
                               start, hit_row, hit_pos, offsets, strides, int(permutations), tol)


#: LISA tail counts with :func:`_lisa_counts` (scan each drawn row's ids; the kernel before
#: issue 21 point 1, tests and benchmark) instead of :func:`_lisa_counts_marked`
_SCAN_POOL_ROWS = False


def lisa(values, contacts, permutations: int = 999, seed=0, alpha: float = 0.05,
         rule: str = "folded", fdr: bool = False, column: str | None = None,
         moments: str = "conditional") -> pd.DataFrame:
    """Local Moran's I (LISA) of every cell, with clusters and their rims, frame by frame.

    Parameters
    ----------
    values : Series or DataFrame
        Per-cell values indexed by label (one frame) or ``(frame, label)``; or a cell
        table with ``frame``/``label`` columns and ``column=``.
    contacts : DataFrame or libpysal.weights.W
        Contact table (:func:`epitool.contacts`), or a W (its structure only; not modified).
    permutations : int, default 999
        Conditional permutations per cell for ``p_sim`` (0: clusters from ``p_norm``).
    seed : int or numpy.random.Generator, default 0
        Same seed, bit-identical output.
    alpha : float, default 0.05
        Significance level for ``cluster``.
    rule : {"folded", "two-sided"}
        Permutation p rule; "folded" is esda/spdep's pseudo p (flags ~2α under the null).
    fdr : bool
        Decide clusters on Benjamini-Hochberg adjusted ``p_sim`` (column ``q_sim``),
        per frame.
    column : str, optional
        Value column when ``values`` is a table.
    moments : {"conditional", "total"}, default "conditional"
        Null of the analytic ``EIi``, ``VIi``, ``ZIi`` and ``p_norm``: ``"conditional"``
        randomisation (``z_i`` fixed, the other ``n-1`` values permuted; the null of
        ``p_sim``, and spdep's default ``localmoran(conditional=TRUE)`` since 2021) or
        ``"total"`` randomisation (all ``n`` values permuted; spdep
        ``conditional=FALSE``). Both are the exact permutation moments of ``Ii``;
        ``ZIi`` and ``p_norm`` equal spdep's default (``mlvar=TRUE``,
        ``alternative="two.sided"``) ``Z.Ii`` and p to rounding; ``EIi``/``VIi`` are
        esda's ``EIc``/``VIc`` (or ``EI``/``VI``) times ``(n-1)/n`` and ``((n-1)/n)²``,
        because esda's and spdep's moments are those of the ``n``-scaled ``I_i``
        (module notes). ``p_norm`` always uses these moments; so do the clusters when
        ``permutations=0``.

    Returns
    -------
    DataFrame, one row per cell (every cell of ``values``, in label order per frame)
        ``frame, label, value, z, lag, n_valid_neighbors, Ii, EIi, VIi, ZIi, p_norm,
        p_sim[, q_sim], quadrant, cluster, rim, status``. Excluded cells
        (``status`` "missing" or "island") have NaN statistics and no quadrant/cluster.
        See the module docstring for every convention.
    """
    _check_common(permutations, alpha, rule)
    if moments not in ("conditional", "total"):
        raise InputError(f"moments must be 'conditional' or 'total'; got {moments!r}")
    rng = _rng(seed)
    parts = [_lisa_frame(frame, lab, x, a, b, permutations, rng, alpha, rule, fdr, moments)
             for frame, lab, x, (a, b) in _pairs(values, contacts, column)]
    if not parts:
        raise InputError("values are empty")
    df = pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0]
    df.attrs.update(permutations=int(permutations), alpha=float(alpha), rule=rule, fdr=bool(fdr),
                    moments=moments)
    return df


# --------------------------------------------------------------------------------------
# correlogram
# --------------------------------------------------------------------------------------
def _order_rings(n: int, a: np.ndarray, b: np.ndarray, max_order: int, counts_only: bool = False):
    """Directed edge lists of cell pairs at exact shortest-path distance k = 1..max_order
    (``[(row, col), ...]``; the list view of :func:`_order_rings_csr`), or with
    ``counts_only`` the ``(n, max_order)`` ring sizes."""
    if counts_only:
        return _order_rings_csr(n, a, b, max_order, counts_only=True)
    counts, col, base = _order_rings_csr(n, a, b, max_order)
    cells = np.arange(n, dtype=np.int64)
    return [(np.repeat(cells, counts[:, o]), col[base[o]:base[o + 1]]) for o in range(int(max_order))]


def _order_rings_csr(n: int, a: np.ndarray, b: np.ndarray, max_order: int, counts_only: bool = False):
    """Directed edge lists of cell pairs at exact shortest-path distance k = 1..max_order.

    With ``counts_only``: the ``(n, max_order)`` numbers of cells at each exact distance
    from each cell (the counting pass alone, half the work).

    One breadth-first search to depth ``max_order`` from every cell (compiled; a counting
    pass, then a filling pass into exactly sized arrays), on the graph renumbered by
    breadth-first rank for locality, sources split over threads.
    ``a -> b`` are symmetric edges sorted by (a, b). Returns ``(counts, col, base)``: order
    ``k``'s pairs are, row by row in cell order, ``counts[i, k-1]`` columns of cell ``i``
    (sorted) in ``col[base[k-1]:base[k]]`` -- the pairs of
    ``epitool._reference.spatial.order_rings_sparse``, sorted by (row, col).
    """
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(a, minlength=n), out=indptr[1:])
    _, inv, ptr, nbr = _renumber(indptr, b)
    k = int(max_order)
    counts = np.zeros((n, k), dtype=np.int64)
    threads = min(_n_threads(), max(1, n // 2000))
    cuts = np.linspace(0, n, threads + 1).astype(np.int64)

    def run(offsets, out, fill):
        def part(t):
            lo, hi = int(cuts[t]), int(cuts[t + 1])
            mark = np.full(n, -1, dtype=np.int64)
            queue = np.empty(n + 1, dtype=np.int64)
            _ring_pass(ptr, nbr, inv, k, lo, hi, mark, queue, counts, offsets, out, fill)
        if threads == 1:
            part(0)
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(part, range(threads)))

    if threads == 1 and not counts_only and not _TWO_PASS_RINGS:
        return (_ring_single if _INSERTION_RINGS else _ring_cells)(ptr, nbr, inv, k)
    dummy = np.empty((1, 1), dtype=np.int64)
    run(dummy, np.empty(0, dtype=np.int64), False)
    if counts_only:
        return counts
    per_order = counts.sum(axis=0)
    base = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(per_order, out=base[1:])
    offsets = np.empty((n, k), dtype=np.int64)
    if n:
        offsets[0] = base[:k]
        np.cumsum(counts[:-1], axis=0, out=offsets[1:])
        offsets[1:] += base[:k]
    col = np.empty(int(base[k]), dtype=np.int64)
    run(offsets, col, True)
    return counts, col, base


@njit(cache=True, nogil=True)
def _reach_kernel(indptr, indices, max_order):  # pragma: no cover - compiled
    """``min(eccentricity, max_order)`` of every cell of a CSR graph: a cell has partners
    at exact distance k (k <= max_order) iff this is >= k, since the distances along a
    shortest path to its farthest cell take every value up to its eccentricity.

    Per component: breadth-first distances from a root and from the cell farthest from it;
    a cell at distance >= ``max_order`` from either has reach ``max_order``. Only the
    others (none in a component of diameter >= 2 ``max_order``) get a breadth-first search
    of their own, to depth ``max_order``.
    """
    n = indptr.shape[0] - 1
    reach = np.zeros(n, dtype=np.int64)
    d1 = np.full(n, -1, dtype=np.int64)
    d2 = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    q2 = np.empty(n, dtype=np.int64)
    mark = np.full(n, -1, dtype=np.int64)
    for root in range(n):
        if d1[root] >= 0:
            continue
        lo = 0
        d1[root] = 0
        queue[0] = root
        tail = 1
        head = 0
        while head < tail:
            u = queue[head]
            head += 1
            for e in range(indptr[u], indptr[u + 1]):
                v = indices[e]
                if d1[v] < 0:
                    d1[v] = d1[u] + 1
                    queue[tail] = v
                    tail += 1
        far = queue[tail - 1]
        d2[far] = 0
        q2[0] = far
        t2 = 1
        h2 = 0
        while h2 < t2:
            u = q2[h2]
            h2 += 1
            for e in range(indptr[u], indptr[u + 1]):
                v = indices[e]
                if d2[v] < 0:
                    d2[v] = d2[u] + 1
                    q2[t2] = v
                    t2 += 1
        for q in range(lo, tail):
            i = queue[q]
            lb = max(d1[i], d2[i])
            if lb >= max_order:
                reach[i] = max_order
                continue
            # a search of its own, to depth max_order (q2 is free again)
            mark[i] = i
            q2[0] = i
            h = 0
            t = 1
            depth = 0
            while depth < max_order:
                level_end = t
                for qq in range(h, level_end):
                    u = q2[qq]
                    for e in range(indptr[u], indptr[u + 1]):
                        v = indices[e]
                        if mark[v] != i:
                            mark[v] = i
                            q2[t] = v
                            t += 1
                h = level_end
                if t == level_end:
                    break
                depth += 1
            reach[i] = depth
    return reach


def _ring_reach(n: int, a: np.ndarray, b: np.ndarray, max_order: int) -> np.ndarray:
    """``min(eccentricity, max_order)`` per cell of the graph of edges ``a -> b``
    (symmetric, sorted by a): ``reach > k`` iff ``_order_rings(..., counts_only=True)[:, k]
    > 0``, without the breadth-first search from every cell."""
    a = np.asarray(a, dtype=np.int64)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(a, minlength=n), out=indptr[1:])
    return _reach_kernel(indptr, np.asarray(b, dtype=np.int64), int(max_order))


#: list the rings by a counting and a filling search from every cell (sources split over
#: threads) even on one thread, instead of :func:`_ring_cells` (tests)
_TWO_PASS_RINGS = False

#: on one thread, the rings through :func:`_ring_single` (sources in rank order, levels
#: sorted by insertion, copied into place; the path before :func:`_ring_cells`; tests and
#: benchmark)
_INSERTION_RINGS = False


def _order_graphs(n_cells: int, a: np.ndarray, b: np.ndarray, finite: np.ndarray, max_order: int):
    """``[(graph, directed pairs), ...]`` of orders 1..max_order: the :class:`_Graph` that
    ``_graph(n_cells, row, col, finite)`` makes of each order's ring pairs (the correlogram
    before issue 21 point 1, ``_order_rings`` then ``_graph``), built from the compact ring
    arrays without listing the pairs twice. Ring cells all have finite values, so each
    order's valid cells are those with a partner at that distance."""
    ok = finite[a] & finite[b]
    if _LIST_RINGS:   # the path before issue 21 point 1 (tests and benchmark)
        return [(_graph(n_cells, ra, rb, finite), len(ra))
                for ra, rb in _order_rings(n_cells, a[ok], b[ok], max_order)]
    counts, col, base = _order_rings_csr(n_cells, a[ok], b[ok], max_order)
    out = []
    for o in range(max_order):
        nvn = counts[:, o]
        status = np.zeros(n_cells, dtype=np.int8)
        status[~finite] = 1
        status[finite & (nvn == 0)] = 2
        valid = np.flatnonzero(status == 0)
        cmap = np.full(n_cells, -1, dtype=np.int64)
        cmap[valid] = np.arange(len(valid))
        deg = nvn[valid]
        indptr = np.zeros(len(valid) + 1, dtype=np.int64)
        np.cumsum(deg, out=indptr[1:])
        ring = col[base[o]:base[o + 1]]
        out.append((_Graph(valid, indptr, cmap[ring], deg, status, nvn), len(ring)))
    return out


#: list every ring's pairs and build its graph with :func:`_graph` (the path before issue
#: 21 point 1; tests and benchmark)
_LIST_RINGS = False


def correlogram(values, contacts, max_order: int = 6, permutations: int = 999, seed=0,
                rule: str = "folded", column: str | None = None) -> pd.DataFrame:
    """Global Moran's I at exact neighbour order k = 1..max_order, frame by frame.

    Order ``k`` pairs are cells at shortest-path distance exactly ``k`` in the contact
    graph of the cells with finite values. Each order is a global Moran's I with binary
    row-standardised weights over those pairs; cells without an order-``k`` partner are
    left out of that order (its ``n``). Order 1 equals :func:`moran`.

    Parameters
    ----------
    values, contacts, permutations, seed, rule, column
        As :func:`moran`.
    max_order : int, default 6

    Returns
    -------
    DataFrame
        ``frame, order, n, n_pairs (unordered pairs), I, EI, VI_norm, VI_rand, z_norm,
        p_norm, p_sim``. An order with fewer than 3 cells gets NaN statistics.
    """
    if isinstance(max_order, bool) or not isinstance(max_order, (int, np.integer)) or max_order < 1:
        raise InputError(f"max_order must be an integer >= 1; got {max_order!r}")
    _check_common(permutations, 0.05, rule)
    rng = _rng(seed)
    rows, tasks, results = [], [], []
    keys = [C.N_CELLS, C.MORAN_I, C.MORAN_EI, C.VI_NORM, C.VI_RAND, C.Z_NORM, C.P_NORM, C.P_SIM]
    for frame, lab, x, (a, b) in _pairs(values, contacts, column):
        finite = np.isfinite(x)
        g1 = _graph(len(lab), a, b, finite)
        if len(g1.valid) < 3:
            _too_few(frame, len(g1.valid))
        for k, (g, n_dir) in enumerate(_order_graphs(len(lab), a, b, finite, int(max_order)), 1):
            row = {C.FRAME: frame, C.ORDER: k, C.N_PAIRS: n_dir // 2}
            if len(g.valid) < 3:
                row.update({key: float("nan") for key in keys})
                row[C.N_CELLS] = len(g.valid)
            else:
                results.append((row, _global_moran(x, g, permutations, rng, rule, frame, tasks)))
            rows.append(row)
        if _task_cost(tasks) > _TASK_BUDGET:
            _run_sims(tasks, permutations, rule)
    _run_sims(tasks, permutations, rule)
    for row, res in results:  # p_sim is known now
        row.update({key: res[key] for key in keys})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------
# the draws of one frame (frame-parallel runs)
# --------------------------------------------------------------------------------------
def frame_draw_plan(lab, x, foc, nei, *, frame, permutations: int, correlogram_permutations: int,
                    max_order: int) -> dict:
    """The random draws :func:`lisa`, :func:`moran` and :func:`correlogram` make for one
    frame, without making them: ``{"lisa": calls, "moran": calls, "correlogram": calls}``,
    each call ``(low, high, size)`` of ``Generator.integers``.

    ``lab`` (sorted labels) and ``x`` are the frame's values, ``foc``/``nei`` its contacts
    (labels). A frame draws only where the statistic permutes: LISA and Moran unless the
    valid values are constant, the correlogram once per order with >= 3 cells and
    non-constant values (the ring counts decide, without listing the rings). The same
    checks as the statistics raise the same errors (fewer than 3 valid cells).
    """
    lab = np.asarray(lab, dtype=np.int64)
    x = np.asarray(x, dtype=np.float64)
    a, b = _edges(lab, np.asarray(foc, dtype=np.int64), np.asarray(nei, dtype=np.int64))
    finite = np.isfinite(x)
    g = _graph(len(lab), a, b, finite)
    n = len(g.valid)
    if n < 3:
        _too_few(frame, n)
    const = _is_constant(x[g.valid])
    plan = {"lisa": [], "moran": [], "correlogram": []}
    if permutations and not const:
        plan["lisa"] = _lisa_draw_calls(n, g.deg, permutations)[2]
        plan["moran"] = [_SEED_CALL]
    if correlogram_permutations:
        ok = finite[a] & finite[b]
        # the farthest ring each cell has (not the rings: the correlogram lists them)
        reach = _ring_reach(len(lab), a[ok], b[ok], int(max_order))
        for k in range(int(max_order)):
            # ring cells all have finite values: the order-k graph's valid cells are those
            # with a partner at distance k (as _graph finds them in correlogram)
            valid = np.flatnonzero(reach > k)
            if len(valid) >= 3 and not _is_constant(x[valid]):
                plan["correlogram"].append(_SEED_CALL)
    return plan
