"""Reference twins of :mod:`epitool.contacts` and :mod:`epitool.spatial` (plain NumPy).

A plain NumPy reference for the tests (``tests/test_spatial.py``, ``tests/test_contacts.py``)
and the benchmarks, written for clarity, not speed: dense matrices, explicit loops,
exhaustive enumeration. Not part of the public API.
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit
from scipy.sparse.csgraph import shortest_path

from epitool.spatial import _below, _next


def naive_close(labels: np.ndarray, periodic: bool = False) -> np.ndarray:
    """One round of label dilation into background, pixel by pixel (contacts' rule)."""
    lab = np.asarray(labels)
    ny, nx = lab.shape
    out = lab.copy()
    for y, x in zip(*np.nonzero(lab == 0)):
        for ring in ([(-1, 0), (1, 0), (0, -1), (0, 1)], [(-1, -1), (-1, 1), (1, -1), (1, 1)]):
            vals = []
            for dy, dx in ring:
                yy, xx = y + dy, x + dx
                if periodic:
                    yy, xx = yy % ny, xx % nx
                elif not (0 <= yy < ny and 0 <= xx < nx):
                    continue
                if lab[yy, xx]:
                    vals.append(int(lab[yy, xx]))
            if vals:
                counts = {v: vals.count(v) for v in vals}
                top = max(counts.values())
                out[y, x] = min(v for v, c in counts.items() if c == top)
                break
    return out


def naive_contacts(labels: np.ndarray, gap: int = 0, periodic: bool = False) -> dict:
    """``{(a, b): length}`` with a < b: ``gap // 2`` closing rounds, then image shifts.

    After closing, a pair at distance k = 1..(gap % 2)+1 along an axis counts when both
    ends are labelled, differ, and the k-1 pixels between them are background.
    """
    lab = np.asarray(labels)
    for _ in range(gap // 2):
        lab = naive_close(lab, periodic)
    gap = gap % 2
    out: dict = {}
    for axis in (0, 1):
        m = lab.shape[axis]
        for k in range(1, gap + 2):
            if k >= m:
                break
            if periodic:
                a = lab
                b = np.roll(lab, -k, axis=axis)
                between = np.ones(lab.shape, bool)
                for t in range(1, k):
                    between &= np.roll(lab, -t, axis=axis) == 0
            else:
                sl_a = [slice(None)] * 2
                sl_b = [slice(None)] * 2
                sl_a[axis] = slice(0, m - k)
                sl_b[axis] = slice(k, m)
                a = lab[tuple(sl_a)]
                b = lab[tuple(sl_b)]
                between = np.ones(a.shape, bool)
                for t in range(1, k):
                    sl_t = [slice(None)] * 2
                    sl_t[axis] = slice(t, m - k + t)
                    between &= lab[tuple(sl_t)] == 0
            hit = (a > 0) & (b > 0) & (a != b) & between
            for p, q in zip(a[hit].tolist(), b[hit].tolist()):
                key = (min(p, q), max(p, q))
                out[key] = out.get(key, 0) + 1
    return out


def dense_weights(labels_order, focal, neighbor) -> np.ndarray:
    """Binary symmetric adjacency (n, n) in the order of ``labels_order``."""
    pos = {int(l): i for i, l in enumerate(labels_order)}
    n = len(pos)
    a = np.zeros((n, n))
    for f, g in zip(np.asarray(focal).tolist(), np.asarray(neighbor).tolist()):
        if f in pos and g in pos and f != g:
            a[pos[f], pos[g]] = 1.0
            a[pos[g], pos[f]] = 1.0
    return a


def row_standardise(a: np.ndarray) -> np.ndarray:
    return a / a.sum(axis=1, keepdims=True)


def naive_global_moran(x: np.ndarray, w: np.ndarray) -> dict:
    """Global Moran's I and its moments (Cliff & Ord), dense ``w`` (row-standardised)."""
    n = len(x)
    z = x - x.mean()
    s0 = w.sum()
    s1 = 0.5 * ((w + w.T) ** 2).sum()
    s2 = ((w.sum(1) + w.sum(0)) ** 2).sum()
    i_stat = n / s0 * (z @ w @ z) / (z @ z)
    ei = -1.0 / (n - 1)
    vn = (n * n * s1 - n * s2 + 3 * s0 * s0) / ((n * n - 1) * s0 * s0) - ei ** 2
    b2 = n * (z ** 4).sum() / ((z ** 2).sum() ** 2)
    vr = (n * ((n * n - 3 * n + 3) * s1 - n * s2 + 3 * s0 ** 2)
          - b2 * ((n * n - n) * s1 - 2 * n * s2 + 6 * s0 ** 2)) / (
        (n - 1) * (n - 2) * (n - 3) * s0 ** 2) - ei ** 2
    return {"I": i_stat, "EI": ei, "VI_norm": vn, "VI_rand": vr}


def naive_local_moran(x: np.ndarray, w: np.ndarray) -> dict:
    """Local Moran I_i, E[I_i], Var[I_i] (total randomisation, Sokal 1998 A3-A4), dense w."""
    n = len(x)
    z = x - x.mean()
    m2 = (z ** 2).sum() / n
    ii = z / ((z ** 2).sum() / (n - 1)) * (w @ z)
    b2 = ((z ** 4).sum() / n) / m2 ** 2
    wi = w.sum(1)
    wi2 = (w ** 2).sum(1)
    ei = -wi / (n - 1)
    # Σ_{k≠h} w_ik w_ih = wi² - wi2
    vi = (wi2 * (n - b2) / (n - 1) + (wi ** 2 - wi2) * (2 * b2 - n) / ((n - 1) * (n - 2))
          - ei ** 2)
    return {"Ii": ii, "EIi": ei, "VIi": vi, "ZIi": (ii - ei) / np.sqrt(vi)}


def exact_conditional_tails(x: np.ndarray, adj: np.ndarray, i: int) -> tuple[float, float]:
    """Exact P(I_i^perm >= I_i), P(I_i^perm <= I_i) under conditional permutation.

    Enumerates every k_i-subset of the other n-1 values (binary row-standardised weights),
    so only for small n.
    """
    z = x - x.mean()
    nb = np.flatnonzero(adj[i])
    k = len(nb)
    others = np.delete(z, i)
    s_obs = z[nb].sum()
    combos = np.array(list(itertools.combinations(range(len(others)), k)))
    sums = others[combos].sum(axis=1)
    sign = np.sign(z[i])
    tol = 1e-12 * max(1.0, np.abs(z).max()) * (k + 2)
    d = sign * (sums - s_obs)
    return float(np.mean(d >= -tol)), float(np.mean(d <= tol))


def naive_conditional_p(x: np.ndarray, adj: np.ndarray, permutations: int, rng) -> np.ndarray:
    """Folded pseudo p by explicit conditional permutation (rng.choice per cell)."""
    n = len(x)
    z = x - x.mean()
    p = np.empty(n)
    for i in range(n):
        nb = np.flatnonzero(adj[i])
        k = len(nb)
        others = np.delete(z, i)
        s_obs = z[nb].sum()
        sims = np.array([others[rng.choice(n - 1, k, replace=False)].sum()
                         for _ in range(permutations)])
        d = np.sign(z[i]) * (sims - s_obs)
        ge, le = np.sum(d >= 0), np.sum(d <= 0)
        p[i] = (min(ge, le) + 1) / (permutations + 1)
    return p


def exact_order_adjacency(adj: np.ndarray, k: int) -> np.ndarray:
    """Binary matrix of pairs at shortest-path distance exactly k."""
    d = shortest_path(adj, unweighted=True, directed=False)
    return (d == k).astype(float)


# ------------------------------------------------------------------------------------
# "before" twins: the implementations the compiled paths replaced (issue 21), kept as the
# reference of bit-identity tests and as the "before" column of benchmarks/bench_spatial.py
# ------------------------------------------------------------------------------------
def order_rings_sparse(n: int, a: np.ndarray, b: np.ndarray, max_order: int):
    """Pairs at exact shortest-path distance k = 1..max_order by sparse matrix products.

    The correlogram's ring builder before issue 21: one boolean sparse product per order,
    minus the pairs seen at lower orders. Returns ``[(row, col), ...]`` sorted by (row, col).
    """
    from scipy import sparse

    adj = sparse.csr_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
    adj.data[:] = 1
    seen = (adj + sparse.identity(n, dtype=np.int8, format="csr")).astype(bool).tocsr()
    ring = adj.astype(bool).tocsr()
    rings = [ring]
    for _ in range(2, max_order + 1):
        nxt = (ring.astype(np.int32) @ adj.astype(np.int32)).astype(bool).tocsr()
        nxt = (nxt > seen).tocsr()  # reached now, not before
        nxt.eliminate_zeros()
        if nxt.nnz:
            seen = (seen + nxt).astype(bool).tocsr()
        rings.append(nxt)
        ring = nxt
    out = []
    for r in rings:
        coo = r.tocoo()
        order = np.lexsort((coo.col, coo.row))
        out.append((coo.row[order].astype(np.int64), coo.col[order].astype(np.int64)))
    return out


@njit(cache=True)
def _moran_sims_loop(z, indptr, indices, perms, seed):  # pragma: no cover - compiled
    """Global Moran numerators of ``perms`` cumulative Fisher-Yates shuffles of ``z``, one
    permutation at a time (the kernel before issue 21; splitmix64 stream of epitool.spatial)."""
    n = z.shape[0]
    zp = z.copy()
    out = np.empty(perms, dtype=np.float64)
    state = np.uint64(seed)
    for p in range(perms):
        for a in range(n - 1, 0, -1):
            state, x = _next(state)
            b = _below(x, a + 1)
            tmp = zp[a]
            zp[a] = zp[b]
            zp[b] = tmp
        num = 0.0
        for i in range(n):
            lo = indptr[i]
            hi = indptr[i + 1]
            acc = 0.0
            for e in range(lo, hi):
                acc += zp[indices[e]]
            num += zp[i] * acc / (hi - lo)
        out[p] = num
    return out


def moran_sims_loop(z, indptr, indices, perms, seed):
    """The "before" global Moran permutation kernel (compiled, one permutation at a time)."""
    return _moran_sims_loop(np.asarray(z, np.float64), np.asarray(indptr, np.int64),
                            np.asarray(indices, np.int64), int(perms), int(seed))
