"""Reference twins of the numba kernels of :mod:`epitool.wavelets` (plain NumPy).

A plain NumPy reference for the tests (``tests/test_oscillations.py``) and the benchmarks:
the spectrum product and everything the ridge kernel accumulates, computed from the whole
transform at once. Not part of the public API.
"""

from __future__ import annotations

import numpy as np


def product_naive(xf: np.ndarray, sp: np.ndarray) -> np.ndarray:
    """(c, m) signal spectra times (g, m) kernel spectra -> (c, g, m)."""
    return xf[:, None, :] * sp[None, :, :]


def ridge_naive(y: np.ndarray, n: int, inv_var: np.ndarray, masked: np.ndarray,
                t_lo: np.ndarray, t_hi: np.ndarray):
    """Everything ``_ridge_kernel`` accumulates, computed from the whole transform at once.

    ``y`` is (c, n_periods, >= n) complex. Returns ``mod, idx, z, nb, spec, spec_out``.
    """
    c, n_p, _ = y.shape
    mod = np.abs(y[:, :, :n]) ** 2 * inv_var[:, None, None]
    mod = np.where(masked[:, None, :], np.nan, mod)
    spec = np.full((c, n_p), np.nan)
    spec_out = np.full((c, n_p), np.nan)
    for s in range(c):
        for p in range(n_p):
            row = mod[s, p]
            v = row[np.isfinite(row)]
            if v.size:
                spec[s, p] = v.mean()
            w = row[t_lo[p]:t_hi[p]]
            w = w[np.isfinite(w)]
            if w.size:
                spec_out[s, p] = w.mean()
    filled = np.where(np.isnan(mod), -np.inf, mod)
    idx = np.argmax(filled, axis=1)
    none = ~np.isfinite(filled).any(axis=1)
    idx = np.where(none, -1, idx)
    ii = np.clip(idx, 0, n_p - 1)
    rr = np.arange(c)[:, None]
    tt = np.arange(n)[None, :]
    z = np.where(none, np.nan + 0j, y[rr, ii, tt])
    nb = np.stack([mod[rr, np.clip(ii - 1, 0, n_p - 1), tt], mod[rr, ii, tt],
                   mod[rr, np.clip(ii + 1, 0, n_p - 1), tt]], axis=1)
    nb = np.where(none[:, None, :], np.nan, nb)
    return mod, idx, z, nb, spec, spec_out
