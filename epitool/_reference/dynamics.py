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
