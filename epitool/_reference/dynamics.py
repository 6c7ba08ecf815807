"""Reference twin of the numba kernels of :mod:`epitool.dynamics` (plain NumPy).

A plain NumPy reference for the tests (``tests/test_dynamics.py``) and the benchmarks
(``bench_dynamics`` times the kernel against :func:`naive_lag_kernel`): loops over lags and
time origins, vectorised over cells, with scipy's J0. Not part of the public API.
"""

from __future__ import annotations

import numpy as np
from scipy.special import j0


def naive_lag_kernel(pos, lags, t_lo, t_hi, a, k, drift):
    """Same contract as ``epitool.dynamics._lag_kernel``: returns ``out`` (4, n_lags, T)
    with msd, q, fs, count per (lag, origin); loops over (lag, origin), vectorised over
    cells, with scipy's J0."""
    T = pos.shape[0]
    out = np.zeros((4, len(lags), T))
    for li, lag in enumerate(lags):
        for t in range(max(t_lo, 0), min(t_hi, T)):
            if t + lag >= T:
                continue
            d = pos[t + lag] - pos[t]
            ok = np.isfinite(d[:, 0])
            if not ok.any():
                continue
            d = d[ok]
            if drift:
                d = d - d.mean(axis=0)
            r = np.sqrt((d**2).sum(axis=1))
            out[0, li, t] = (r**2).mean()
            out[1, li, t] = (r <= a).mean() if a > 0 else 0.0
            out[2, li, t] = j0(k * r).mean() if k > 0 else 0.0
            out[3, li, t] = ok.sum()
    return out


def naive_msd_table(tracks, lags, remove_drift=True):
    """MSD per lag from a tracks table by explicit pandas merges (independent of _dense)."""
    res = []
    for lag in lags:
        a = tracks[["frame", "track_id", "y", "x"]]
        b = a.assign(frame=a["frame"] - lag)
        m = a.merge(b, on=["frame", "track_id"], suffixes=("0", "1"))
        if m.empty:
            continue
        m["dy"] = m["y1"] - m["y0"]
        m["dx"] = m["x1"] - m["x0"]
        if remove_drift:
            m["dy"] -= m.groupby("frame")["dy"].transform("mean")
            m["dx"] -= m.groupby("frame")["dx"].transform("mean")
        m["r2"] = m["dy"] ** 2 + m["dx"] ** 2
        res.append((lag, m.groupby("frame")["r2"].mean().mean()))
    return np.array(res)


def naive_structure_factor_2d(frames, box, k_max):
    """``S(k_y, k_x) = <|Σ_j exp(-i k·r_j)|²> / N`` on the grid ``2π (n / Ly, m / Lx)``,
    ``0 <= n <= ny``, ``-nx <= m <= nx``, by the direct sum over particles for every
    k-vector (complex exponentials, no factorisation): the twin of the real-arithmetic
    matrix product in :func:`epitool.dynamics.structure_factor`. ``frames`` is a list of
    ``(y, x)`` arrays. Returns ``(ky, kx, S)``."""
    Ly, Lx = box
    ny = int(np.floor(k_max * Ly / (2 * np.pi)))
    nx = int(np.floor(k_max * Lx / (2 * np.pi)))
    ky = 2 * np.pi * np.arange(0, ny + 1) / Ly
    kx = 2 * np.pi * np.arange(-nx, nx + 1) / Lx
    s = np.zeros((len(ky), len(kx)))
    for y, x in frames:
        for i, a in enumerate(ky):
            for j, b in enumerate(kx):
                rho = np.exp(-1j * (a * y + b * x)).sum()
                s[i, j] += abs(rho) ** 2 / len(y)
    return ky, kx, s / len(frames)
