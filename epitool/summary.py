"""The numbers at the top of a report: one row per quantity, with its unit and definition.

Computed from the stage tables (in memory or read back from an analyze folder), so the
report of a cached stage shows the same numbers as when it was computed.

Definitions (stated in the table itself, column ``definition``):

- cells per frame: mean over frames of the number of cells in the cell table (min-max);
- density: cells per frame divided by the field of view (``Y x X x pixel size²``);
- shape index q = P / sqrt(A): mean over cells, then mean and SD over frames;
- Moran's I: mean over frames (min-max), from the LISA stage's global Moran table;
- HH / LL fractions: share of the valid cells (status ``ok``) classified HH / LL, pooled;
- MSD exponent: least-squares slope of log MSD against log lag over the lags
  ``MSD_LAGS`` (1 to 10 frames, or to the largest lag measured);
- tau_alpha: the lag where Q first falls to 1/e, interpolated linearly in log lag between the
  two lags around the crossing; "not reached" when Q stays above 1/e;
- dominant period per LISA class of the tiles: median of the tiles' dominant periods.
- speed by LISA class (:func:`speed_by_class`): the cells' drift-removed speed joined with
  their LISA class in the same frame; the paper's Fig. 2c-g comparison (slow jammed
  hotspots, fast coldspots).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import columns as C

#: lags (frames) of the MSD exponent in the summary
MSD_LAGS = (1, 10)


def msd_exponent(lag_statistics: pd.DataFrame, lags=MSD_LAGS) -> tuple[float, int, int]:
    """``(exponent, first lag, last lag)`` of log MSD against log lag over ``lags``."""
    s = lag_statistics[(lag_statistics[C.LAG] >= lags[0]) & (lag_statistics[C.LAG] <= lags[1])
                       & (lag_statistics[C.MSD] > 0)]
    if len(s) < 2:
        return float("nan"), int(lags[0]), int(lags[1])
    x, y = np.log(s[C.LAG_TIME].to_numpy()), np.log(s[C.MSD].to_numpy())
    slope = float(np.polyfit(x, y, 1)[0])
    return slope, int(s[C.LAG].min()), int(s[C.LAG].max())


def tau_alpha(lag_statistics: pd.DataFrame) -> float:
    """Lag time where Q first reaches 1/e (log-linear interpolation); NaN if never."""
    if C.Q not in lag_statistics.columns:
        return float("nan")
    s = lag_statistics.sort_values(C.LAG_TIME)
    t, q = s[C.LAG_TIME].to_numpy(), s[C.Q].to_numpy()
    below = np.flatnonzero(q <= np.exp(-1))
    if below.size == 0:
        return float("nan")
    j = int(below[0])
    if j == 0:
        return float(t[0])
    t0, t1, q0, q1 = np.log(t[j - 1]), np.log(t[j]), q[j - 1], q[j]
    w = (q0 - np.exp(-1)) / (q0 - q1) if q0 != q1 else 0.0
    return float(np.exp(t0 + w * (t1 - t0)))


def speed_by_class(velocities: pd.DataFrame, lisa: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Cell speeds with the LISA class of the same cell in the same frame.

    Returns ``(per_cell, per_class)``: the joined rows (``frame, label, speed, cluster``) and
    one row per class with ``n, mean, median, q1, q3`` of the speed."""
    v = velocities[[C.FRAME, C.LABEL, C.SPEED]]
    v = v[np.isfinite(v[C.SPEED].to_numpy())]
    lt = lisa[lisa[C.STATUS] == "ok"][[C.FRAME, C.LABEL, C.CLUSTER]]
    joined = v.merge(lt, on=[C.FRAME, C.LABEL], how="inner")
    rows = []
    for cl in ("HH", "LL", "HL", "LH", "NS"):
        x = joined.loc[joined[C.CLUSTER] == cl, C.SPEED].to_numpy()
        if x.size:
            rows.append({"class": cl, "n": int(x.size), "mean": float(x.mean()),
                         "median": float(np.median(x)), "q1": float(np.quantile(x, 0.25)),
                         "q3": float(np.quantile(x, 0.75))})
    return joined, pd.DataFrame(rows, columns=["class", "n", "mean", "median", "q1", "q3"])


def summary_table(*, movie_info: dict, cells=None, moran=None, lisa=None, lag_statistics=None,
                  tiles=None, speed_classes=None) -> pd.DataFrame:
    """The report's summary rows ``quantity, value, number, unit, definition`` from whatever
    tables exist (a skipped stage leaves its rows out); ``value`` is the text shown, ``number``
    its headline number (the mean, the fraction, the exponent) for tables across movies."""
    su = movie_info.get("space_unit", "px")
    tu = movie_info.get("time_unit", "frame")
    rows = []

    def add(q, v, unit, definition, number=float("nan")):
        rows.append({"quantity": q, "value": v, "number": float(number), "unit": unit,
                     "definition": definition})

    if cells is not None and len(cells):
        per = cells.groupby(C.FRAME).size()
        add("cells per frame", f"{per.mean():.1f} ({per.min()}-{per.max()})", "cells",
            f"mean (min-max) over {len(per)} frames", per.mean())
        shape = movie_info.get("shape")
        px = movie_info.get("pixel_size") or 1.0
        if shape:
            area = shape[1] * shape[2] * px * px
            add("density", f"{per.mean() / area:.4g}", f"cells per {su}²",
                "cells per frame / field of view", per.mean() / area)
        if C.SHAPE_INDEX in cells.columns:
            q = cells.groupby(C.FRAME)[C.SHAPE_INDEX].mean()
            add("mean shape index q", f"{q.mean():.3f} ± {q.std(ddof=0):.3f}", "",
                "P/sqrt(A) averaged over cells; mean ± SD over frames", q.mean())
    if moran is not None and len(moran):
        m = moran[C.MORAN_I]
        add("Moran's I", f"{m.mean():.3f} ({m.min():.3f} to {m.max():.3f})", "",
            "global Moran's I per frame: mean (min to max)", m.mean())
    if lisa is not None and len(lisa):
        ok = lisa[lisa[C.STATUS] == "ok"]
        for cl in ("HH", "LL"):
            frac = float((ok[C.CLUSTER] == cl).mean()) if len(ok) else float("nan")
            add(f"{cl} fraction", f"{frac:.3f}", "", f"share of valid cells in {cl} clusters, pooled", frac)
    if lag_statistics is not None and len(lag_statistics):
        e, lo, hi = msd_exponent(lag_statistics)
        add("MSD exponent", f"{e:.3f}", "", f"slope of log MSD vs log lag over lags {lo}-{hi} frames", e)
        ta = tau_alpha(lag_statistics)
        add("tau_alpha", "not reached" if not np.isfinite(ta) else f"{ta:.4g}", tu,
            "lag where Q(lag) first falls to 1/e", ta)
    if tiles is not None and "class" in tiles.columns:
        for cl, g in tiles.groupby("class"):
            p = g[C.DOMINANT_PERIOD].dropna()
            if len(p):
                add(f"dominant period, {cl} tiles", f"{p.median():.4g}", tu,
                    f"median over {len(p)} tiles of class {cl}", p.median())
    if speed_classes is not None and len(speed_classes):
        for _, r in speed_classes.iterrows():
            if r["class"] in ("HH", "LL"):
                add(f"speed of {r['class']} cells", f"{r['mean']:.4g}", f"{su}/{tu}",
                    "mean drift-removed cell speed in that LISA class", r["mean"])
    return pd.DataFrame(rows, columns=["quantity", "value", "number", "unit", "definition"])
