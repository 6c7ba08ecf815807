"""Oscillation analysis of movies: grid / track signals -> wavelet ridge -> periods and power.

The paper's pipeline (Methods "Actin signals" and "Pyboat", SI IV.E): the field of view is
tiled into a grid (20 x 20, or tiles of about one cell, ~30 µm), the mean intensity (or a
per-cell value such as 1/A painted on the cell's pixels) of every tile is followed over
time, sinc-detrended with a cut-off at the imaging duration, and Morlet-analysed as pyBOAT
does. Per tile: dominant period and mean ridge power; over time: distributions of ridge
period and power; per class (LISA hotspot / coldspot / not significant): comparison with
Welch's t-test.

The numerics live in :mod:`epitool.wavelets`; this module turns movies and tables into
signals and results into tables and figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numba
import numpy as np
import pandas as pd

from . import columns as C
from .errors import InputError
from .wavelets import (  # noqa: F401  (re-exported)
    Ridge, WaveletResult, amplitude_envelope, ar1_spectrum, cone_of_influence, fill_gaps,
    fourier_peak_ratio, fourier_power, normalize_amplitude, parse_periods, sinc_detrend,
    sinc_trend, wavelet,
)

INV_AREA = "inv_area"


# --------------------------------------------------------------------------- signals

@dataclass(frozen=True)
class Signals:
    """Equally sampled signals with their identity.

    Attributes
    ----------
    values : ndarray (n_signals, n_frames) float
        NaN where there is no data (an empty tile in a frame, a track not yet born).
    ids : ndarray (n_signals,)
        Tile ids (row-major) or track ids.
    info : DataFrame
        One row per signal: for tiles ``tile, tile_row, tile_col, y, x`` (tile centre,
        physical units) and the pixel bounds ``y0, y1, x0, x1``; for tracks ``track_id,
        n_frames``.
    dt : float
        Time between frames (``movie.dt``).
    name : str
        What the values are (``mean_<channel>`` or the per-cell value column).
    time_unit, space_unit : str
    grid_shape : tuple of int or None
        ``(n_rows, n_cols)`` of a tile grid.
    """

    values: np.ndarray
    ids: np.ndarray
    info: pd.DataFrame
    dt: float
    name: str
    time_unit: str = "frame"
    space_unit: str = "px"
    grid_shape: tuple | None = None
    id_column: str = C.TILE

    @property
    def n_frames(self) -> int:
        return self.values.shape[1]

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.n_frames) * self.dt

    def to_frame(self) -> pd.DataFrame:
        """Tidy table ``<id>, frame, time, value``."""
        ns, nt = self.values.shape
        return pd.DataFrame({
            self.id_column: np.repeat(self.ids, nt),
            C.FRAME: np.tile(np.arange(nt), ns),
            C.TIME: np.tile(self.time, ns),
            C.VALUE: self.values.ravel(),
        })


def _tile_edges(extent: int, n: int | None, tile_px: float | None, axis: str) -> np.ndarray:
    if tile_px is not None:
        n = int(np.floor(extent / tile_px + 1e-9))
        if n < 1:
            raise InputError(f"tile size ({tile_px:g} px) is larger than the image {axis} extent "
                             f"({extent} px); choose a smaller tile_size")
        return np.round(np.arange(n + 1) * tile_px).astype(int)
    if not (1 <= n <= extent):
        raise InputError(f"grid of {n} tiles along {axis} does not fit {extent} px; "
                         f"use between 1 and {extent}")
    return np.round(np.linspace(0, extent, n + 1)).astype(int)


def _tile_sums(img: np.ndarray, ey: np.ndarray, ex: np.ndarray):
    """Sum and count of the finite pixels of every tile, ``(ny, nx)`` each.

    One compiled pass over the pixels in the image's own dtype (no float copy, no mask
    array; an integer image has no NaN). Integer images give exact sums (integers below
    2^53 in float64), so the result equals the NumPy reduction bit for bit; float images
    agree with it to rounding (the summation order differs).
    """
    img = np.asarray(img)
    if img.dtype == bool:
        img = img.view(np.uint8)
    elif img.dtype.kind not in "iuf":
        img = img.astype(float)
    ry = np.repeat(np.arange(ey.size - 1), np.diff(ey))
    cx = np.repeat(np.arange(ex.size - 1), np.diff(ex))
    return _tile_sums_kernel(img, ry, cx, ey.size - 1, ex.size - 1)


@numba.njit(cache=True, nogil=True)
def _tile_sums_kernel(img, ry, cx, ny, nx):  # pragma: no cover - compiled
    s = np.zeros((ny, nx))
    c = np.zeros((ny, nx), dtype=np.int64)
    row = np.zeros(nx)
    cnt = np.zeros(nx, dtype=np.int64)
    for y in range(ry.size):
        row[:] = 0.0
        cnt[:] = 0
        for x in range(cx.size):
            v = float(img[y, x])
            if v == v and abs(v) != np.inf:
                row[cx[x]] += v
                cnt[cx[x]] += 1
        r = ry[y]
        for j in range(nx):
            s[r, j] += row[j]
            c[r, j] += cnt[j]
    return s, c


def grid_signals(movie, grid=(20, 20), tile_size: float | None = None, channel: str | None = None,
                 value: str | None = None, cells: pd.DataFrame | None = None,
                 min_coverage: float = 0.0) -> Signals:
    """Mean of an image channel or a per-cell value per tile per frame.

    Parameters
    ----------
    movie : Movie
    grid : int or (int, int)
        Number of tiles ``(rows, cols)`` (ignored when ``tile_size`` is given). Tile edges
        are ``round(linspace(0, extent, n + 1))``: tiles differ by at most one pixel.
    tile_size : float, optional
        Tile side in physical units (``movie.pixel_size`` units; pixels if unknown), e.g.
        30 µm ~ one cell. Tiles of exactly this size start at the top-left corner; the
        remainder strip at the bottom/right (< one tile) is not used.
    channel : str, optional
        Image channel whose pixel mean is taken (default: the only channel).
    value : str, optional
        Instead of an image: a per-cell value painted on each cell's pixels and averaged
        over the cell pixels of the tile (background excluded), as the paper averages the
        rendered 1/A images of its simulations. ``"inv_area"`` without ``cells`` uses
        1 / (pixel count x pixel_size²) from the label masks; otherwise the column
        ``value`` of ``cells`` (a cell table with ``frame, label``).
    cells : DataFrame, optional
        Cell table (:func:`epitool.measure_cells`) providing ``value``.
    min_coverage : float in [0, 1]
        A tile-frame whose valid pixels (finite image / cell pixels) cover less than this
        fraction of the tile is NaN (missing; gaps are handled by :func:`wavelet`).

    Returns
    -------
    Signals
        ``values`` (n_rows * n_cols, n_frames), tiles in row-major order.
    """
    T, Y, X = movie.shape
    if isinstance(grid, (int, np.integer)):
        grid = (int(grid), int(grid))
    if tile_size is not None:
        tile_size = float(tile_size)
        if not (np.isfinite(tile_size) and tile_size > 0):
            raise InputError(f"tile_size must be a positive length; got {tile_size!r}")
        tpx = tile_size / movie.scale
        ey = _tile_edges(Y, None, tpx, "y")
        ex = _tile_edges(X, None, tpx, "x")
    else:
        if len(grid) != 2:
            raise InputError(f"grid must be an int or (rows, cols); got {grid!r}")
        ey = _tile_edges(Y, int(grid[0]), None, "y")
        ex = _tile_edges(X, int(grid[1]), None, "x")
    ny, nx = ey.size - 1, ex.size - 1
    area = np.diff(ey)[:, None] * np.diff(ex)[None, :]
    out = np.full((ny * nx, T), np.nan)

    if value is None:
        if channel is None:
            if len(movie.images) != 1:
                raise InputError(f"choose an image channel (channel=...) among {sorted(movie.images)}"
                                 if movie.images else "this movie has no image channel; "
                                 "pass value='inv_area' (or a cell-table column) instead")
            channel = next(iter(movie.images))
        name = C.mean_column(channel)
        for t in range(T):
            s, c = _tile_sums(movie.frame_image(channel, t), ey, ex)
            out[:, t] = _ratio(s, c, area, min_coverage).ravel()
    else:
        if movie.labels is None:
            raise InputError("per-cell values need label masks; this movie has none")
        name = value
        if cells is None and value != INV_AREA:
            raise InputError(f"value {value!r} needs a cell table (cells=...) with that column; "
                             f"only {INV_AREA!r} is computed from the masks alone")
        if cells is not None:
            for col in (C.FRAME, C.LABEL, value):
                if col not in cells.columns:
                    raise InputError(f"cell table has no column {col!r}")
            by_frame = {int(f): g for f, g in cells.groupby(C.FRAME)}
        for t in range(T):
            lab = movie.frame_labels(t)
            top = int(lab.max()) if lab.size else 0
            if cells is None:
                cnt = np.bincount(lab.ravel(), minlength=top + 1).astype(float)
                with np.errstate(divide="ignore"):
                    lut = np.where(cnt > 0, 1.0 / (cnt * movie.scale ** 2), np.nan)
            else:
                g = by_frame.get(t)
                lut = np.full(top + 1, np.nan)
                if g is not None:
                    lb = g[C.LABEL].to_numpy(dtype=np.int64)
                    ok = (lb >= 0) & (lb <= top)
                    lut[lb[ok]] = g[value].to_numpy(dtype=float)[ok]
            lut[0] = np.nan
            s, c = _tile_sums(lut[lab], ey, ex)
            out[:, t] = _ratio(s, c, area, min_coverage).ravel()

    rows, cols = np.divmod(np.arange(ny * nx), nx)
    info = pd.DataFrame({
        C.TILE: np.arange(ny * nx),
        C.TILE_ROW: rows,
        C.TILE_COL: cols,
        C.Y: (ey[rows] + ey[rows + 1]) / 2 * movie.scale,
        C.X: (ex[cols] + ex[cols + 1]) / 2 * movie.scale,
        "y0": ey[rows], "y1": ey[rows + 1], "x0": ex[cols], "x1": ex[cols + 1],
    })
    return Signals(out, np.arange(ny * nx), info, movie.dt, name, movie.duration_unit,
                   movie.length_unit, (ny, nx), C.TILE)


def _ratio(s, c, area, min_coverage):
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(c > 0, s / np.maximum(c, 1), np.nan)
    if min_coverage > 0:
        m = np.where(c >= min_coverage * area, m, np.nan)
    return m


def track_signals(cells: pd.DataFrame, value: str, dt: float = 1.0,
                  track_column: str = C.TRACK_ID, min_frames: int = 4,
                  time_unit: str = "frame") -> Signals:
    """One signal per track: ``value`` of the tracked cell in every frame (NaN if absent).

    Parameters
    ----------
    cells : DataFrame
        Cell table with ``frame``, ``track_column`` and ``value`` (e.g. ``mean_actin`` or
        ``area``; add ``1/area`` as a column for the paper's inverse area).
    value : str
    dt : float
        Time between frames.
    min_frames : int
        Tracks present in fewer frames are dropped.

    Returns
    -------
    Signals
        ``values`` (n_tracks, n_frames) over all frames of the table; a track's signal is
        NaN before its first and after its last frame (so :func:`wavelet` analyses it on
        its own span, as pyBOAT analyses each trimmed signal).
    """
    for col in (C.FRAME, track_column, value):
        if col not in cells.columns:
            raise InputError(f"cell table has no column {col!r}")
    df = cells[[C.FRAME, track_column, value]].dropna(subset=[track_column])
    if df.duplicated([C.FRAME, track_column]).any():
        bad = df[df.duplicated([C.FRAME, track_column], keep=False)].iloc[0]
        raise InputError(f"track {bad[track_column]} has two cells in frame {int(bad[C.FRAME])}")
    if df.empty:
        raise InputError("the cell table has no tracked cells")
    n_frames = int(cells[C.FRAME].max()) + 1
    counts = df.groupby(track_column)[C.FRAME].count()
    keep = counts.index[counts >= min_frames]
    df = df[df[track_column].isin(keep)]
    ids = np.sort(keep.to_numpy())
    out = np.full((ids.size, n_frames), np.nan)
    r = np.searchsorted(ids, df[track_column].to_numpy())
    out[r, df[C.FRAME].to_numpy(dtype=np.int64)] = df[value].to_numpy(dtype=float)
    info = pd.DataFrame({C.TRACK_ID: ids, "n_frames": counts.loc[ids].to_numpy()})
    return Signals(out, ids, info, float(dt), value, time_unit, "px", None, C.TRACK_ID)


def tile_values(signals: Signals, frame: int | None = None) -> pd.DataFrame:
    """Per-tile values as a one-frame "cell table" for spatial statistics on the grid.

    ``frame=None`` takes each tile's time mean (NaN ignored), the stable pattern whose
    hot- and coldspots the paper compares; otherwise the values of that frame. Returns
    ``frame`` (0), ``label`` (= tile id), ``y``, ``x``, ``value`` so that, with
    :func:`tile_contacts`, ``epitool.lisa(tile_values(s), tile_contacts(s), column="value")``
    classifies the tiles.
    """
    if frame is None:
        v = signals.values
        with np.errstate(invalid="ignore"):
            cnt = np.isfinite(v).sum(axis=1)
            vals = np.where(cnt > 0, np.nansum(v, axis=1) / np.maximum(cnt, 1), np.nan)
    else:
        if not 0 <= int(frame) < signals.n_frames:
            raise InputError(f"frame {frame} outside 0..{signals.n_frames - 1}")
        vals = signals.values[:, int(frame)]
    df = pd.DataFrame({C.FRAME: 0, C.LABEL: signals.ids, C.VALUE: vals})
    for col in (C.Y, C.X):
        if col in signals.info.columns:
            df.insert(len(df.columns) - 1, col, signals.info[col].to_numpy())
    return df


def tile_contacts(signals: Signals, diagonal: bool = False) -> pd.DataFrame:
    """Contact table of the tile grid: rook neighbours (queen with ``diagonal``).

    Same layout as :func:`epitool.contacts` (``frame, focal, neighbor, length``, symmetric,
    sorted; frame 0), labels = tile ids, ``length`` = the shared tile edge in pixels
    (0 for diagonal neighbours).
    """
    if signals.grid_shape is None:
        raise InputError("tile_contacts needs grid signals (epitool.grid_signals)")
    ny, nx = signals.grid_shape
    info = signals.info
    rows = info[C.TILE_ROW].to_numpy()
    cols = info[C.TILE_COL].to_numpy()
    ids = signals.ids
    where = -np.ones((ny, nx), dtype=np.int64)
    where[rows, cols] = np.arange(ids.size)
    steps = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    if diagonal:
        steps += [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    f, nb, ln = [], [], []
    h = (info["y1"] - info["y0"]).to_numpy()
    w = (info["x1"] - info["x0"]).to_numpy()
    for dy, dx in steps:
        r2, c2 = rows + dy, cols + dx
        ok = (r2 >= 0) & (r2 < ny) & (c2 >= 0) & (c2 < nx)
        j = where[r2[ok], c2[ok]]
        i = np.flatnonzero(ok)
        f.append(ids[i])
        nb.append(ids[j])
        ln.append(np.where(dy == 0, h[i], w[i]) if dy == 0 or dx == 0 else np.zeros(i.size))
    df = pd.DataFrame({C.FRAME: np.zeros(sum(map(len, f)), dtype=np.int64),
                       C.FOCAL: np.concatenate(f).astype(np.int64),
                       C.NEIGHBOR: np.concatenate(nb).astype(np.int64),
                       C.LENGTH: np.concatenate(ln).astype(float)})
    df = df.sort_values([C.FRAME, C.FOCAL, C.NEIGHBOR], ignore_index=True)
    df.attrs.update(gap=0, periodic=False, length_unit="px")
    return df


# --------------------------------------------------------------------------- summaries

def summarize(result: WaveletResult, info: pd.DataFrame | None = None, *,
              interpolate: bool = True, exclude_coi: bool = False,
              id_column: str = C.TILE) -> pd.DataFrame:
    """One row per signal: dominant period, mean ridge power, median ridge period, flags.

    ``dominant_period`` is the peak of the time-averaged wavelet spectrum (pyBOAT's
    "Fourier estimate"; parabolic refinement with ``interpolate``); ``mean_power`` the
    ridge power averaged over the signal length (pyBOAT's rhythmicity). With
    ``exclude_coi`` both use only points outside the cone of influence.
    """
    ridge = result.ridge(interpolate=interpolate)
    per = ridge.period
    if exclude_coi:
        per = np.where(ridge.in_coi, np.nan, per)
    ok = np.isfinite(per).any(axis=1)
    med = np.full(result.n_signals, np.nan)
    if ok.any():
        med[ok] = np.nanmedian(per[ok], axis=1)
    df = pd.DataFrame({
        id_column: result._ids(),
        C.DOMINANT_PERIOD: result.dominant_period(exclude_coi=exclude_coi, interpolate=interpolate),
        C.MEAN_POWER: result.mean_power(exclude_coi=exclude_coi),
        "median_period": med,
        C.CONSTANT: result.constant,
        C.N_MASKED: result.masked.sum(axis=1),
    })
    if info is not None:
        extra = info.drop(columns=[c for c in info.columns if c == id_column]).reset_index(drop=True)
        df = pd.concat([df.iloc[:, :1], extra, df.iloc[:, 1:]], axis=1)
    return df


def coverage(result: WaveletResult, dominant=None, *, exclude_coi: bool = True,
             time_unit: str = "", warn: bool = True) -> dict:
    """How much of the period grid and of the ridges the movie's length supports.

    The cone of influence of a Morlet transform of ``n`` samples ends at the period
    ``ceiling = max(cone_of_influence)`` (about 0.35 x the duration): a longer period is
    edge-affected at every time. Three numbers, each with an
    :class:`~epitool.errors.EpitoolWarning` when it says the result is mostly edge effect:

    - ``grid_fraction_in_coi``: the fraction of the grid's periods above the ceiling;
      warned when more than half (the movie is too short for its period grid);
    - ``tiles_at_ceiling``: signals whose ``dominant`` period (default: the peak of the
      spectrum, outside the cone with ``exclude_coi``) lies within one grid step of the
      longest period considered (the ceiling with ``exclude_coi``, else the end of the
      grid): their spectrum rises to the edge, a trend rather than a measured period;
      warned when a quarter or more of the signals with a period;
    - ``ridge_fraction_in_coi``: the fraction of ridge points inside the cone; warned when
      more than half.

    Returns the three numbers and the ceiling (``coi_ceiling``, time units).
    """
    import warnings

    from .errors import EpitoolWarning, opt

    p = result.periods
    dur = result.n_times * result.dt
    ceiling = float(np.max(result.coi)) if result.n_times else 0.0
    u = f" {time_unit}" if time_unit else ""
    span = f"{result.n_times} frames, {dur:g}{u}" if time_unit else f"{result.n_times} frames"
    out = {"coi_ceiling": ceiling}
    above = int(np.sum(p >= ceiling))
    out["grid_fraction_in_coi"] = above / p.size if p.size else float("nan")
    if warn and p.size and above > p.size / 2:
        warnings.warn(EpitoolWarning(
            f"the movie ({span}) is too short for its period grid "
            f"{p[0]:g}-{p[-1]:g}{u}: {above} of its {p.size} periods are longer than "
            f"{ceiling:.3g}{u}, the longest period outside the cone of influence, and are "
            f"edge-affected at every time; use a longer movie or a shorter period grid "
            f"({opt('periods', 'START:STOP:COUNT')})"),
            stacklevel=2)
    if dominant is None:
        dominant = result.dominant_period(exclude_coi=exclude_coi)
    dominant = np.asarray(dominant, float)
    top = ceiling if exclude_coi else float(p[-1])
    usable = p[p <= top]
    ok = np.isfinite(dominant)
    n_ok = int(ok.sum())
    at = 0
    if usable.size >= 2 and n_ok:
        at = int(np.sum(dominant[ok] >= usable[-2]))
    out["tiles_at_ceiling"] = at
    if warn and n_ok and at >= 0.25 * n_ok:
        where = ("the cone-of-influence ceiling" if exclude_coi else "the end of the period grid")
        warnings.warn(EpitoolWarning(
            f"{at} of {n_ok} signals have their dominant period at {where} ({top:.3g}{u}, the "
            f"longest period considered): their spectra rise to the edge -- a slow trend or a "
            f"period longer than the movie resolves, not a measured one; use a longer movie, or "
            f"detrend with a shorter cut-off ({opt('T_c')})"), stacklevel=2)
    r = result.ridge()
    valid = np.isfinite(r.period)
    frac = float(r.in_coi[valid].mean()) if valid.any() else float("nan")
    out["ridge_fraction_in_coi"] = frac
    if warn and valid.any() and frac > 0.5:
        warnings.warn(EpitoolWarning(
            f"{frac:.0%} of the ridge points lie inside the cone of influence (edge-affected): "
            f"the periods found are long for a movie of {span}"
            + (f"; they are left out of the per-tile summaries ({opt('exclude_coi')})"
               if exclude_coi else "")), stacklevel=2)
    return out


def _q(a, q):
    """Row quantiles of the non-NaN values of ``a`` (NaN for rows without a finite one), equal to
    ``np.nanquantile(row, q)`` ('linear' method) bit for bit: one sort of the whole array
    instead of NumPy's per-row loop for arrays with NaN."""
    a = np.asarray(a, dtype=float)
    out = np.full(a.shape[0], np.nan)
    k = (~np.isnan(a)).sum(axis=1)
    ok = np.isfinite(a).any(axis=1)
    if not ok.any():
        return out
    srt = np.sort(a[ok], axis=1)                # NaN sort last
    kk = k[ok]
    # NumPy's linear method: virtual index q (k - 1), neighbours floor / floor + 1 (clipped),
    # and its two-sided lerp (from the lower value below gamma 0.5, the upper one above)
    virtual = (kk - 1) * float(q)
    lo = np.floor(virtual)
    gamma = virtual - lo
    lo = lo.astype(np.int64)
    hi = np.minimum(lo + 1, kk - 1)
    rows = np.arange(kk.size)
    va, vb = srt[rows, lo], srt[rows, hi]
    diff = vb - va
    res = va + diff * gamma
    upper = gamma >= 0.5
    res[upper] = (vb - diff * (1 - gamma))[upper]
    out[ok] = res
    return out


def ensemble_dynamics(result: WaveletResult, window: int = 1, interpolate: bool = False,
                      exclude_coi: bool = False) -> pd.DataFrame:
    """Distributions of ridge period, power and amplitude over time windows.

    For each window of ``window`` frames, the median and quartiles (linear interpolation,
    as pandas/pyBOAT) over all signals and frames of the window, and the phase coherence
    ``R = |mean exp(i phase)|``. ``window=1`` reproduces pyBOAT's
    ``ensemble_measures.get_ensemble_dynamics`` (period, amplitude, power, phase R).

    Returns
    -------
    DataFrame with ``frame`` (first frame of the window), ``time`` (window centre),
    ``n``, and ``period_median, period_q1, period_q3`` (same for ``power``,
    ``amplitude``), ``phase_coherence``.
    """
    window = int(window)
    if window < 1:
        raise InputError(f"window must be >= 1 frame; got {window}")
    r = result.ridge(interpolate=interpolate)
    nt = result.n_times
    starts = np.arange(0, nt, window)
    data = {}
    mask = r.in_coi if exclude_coi else np.zeros_like(r.in_coi)
    for key, arr in ((C.PERIOD, r.period), (C.POWER, r.power), (C.AMPLITUDE, r.amplitude)):
        arr = np.where(mask, np.nan, arr)
        pooled = np.stack([np.pad(arr[:, s:s + window].ravel(),
                                  (0, window * arr.shape[0] - arr[:, s:s + window].size),
                                  constant_values=np.nan) for s in starts])
        data[f"{key}_median"] = _q(pooled, 0.5)
        data[f"{key}_q1"] = _q(pooled, 0.25)
        data[f"{key}_q3"] = _q(pooled, 0.75)
    ph = np.where(mask, np.nan, r.phase)
    coh, n = [], []
    for s in starts:
        v = ph[:, s:s + window].ravel()
        v = v[np.isfinite(v)]
        n.append(v.size)
        coh.append(np.abs(np.exp(1j * v).mean()) if v.size else np.nan)
    df = pd.DataFrame({C.FRAME: starts,
                       C.TIME: (starts + (np.minimum(starts + window, nt) - starts - 1) / 2) * result.dt,
                       "n": n, **data, "phase_coherence": coh})
    return df


def welch_ttest(a, b) -> tuple[float, float, float]:
    """Welch's unequal-variance t-test: ``(t, dof, two-sided p)``; NaN with < 2 values."""
    from scipy import stats

    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a = a[np.isfinite(a)]
    b = b[np.isfinite(b)]
    if a.size < 2 or b.size < 2:
        return np.nan, np.nan, np.nan
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    if va + vb == 0:
        return np.nan, np.nan, np.nan
    t = (a.mean() - b.mean()) / np.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1))
    p = 2 * stats.t.sf(abs(t), dof)
    return float(t), float(dof), float(p)


def compare_classes(values, classes, order=None, pairs=None):
    """Per-class summary of a per-signal value and pairwise Welch t-tests (the paper's statistic).

    Parameters
    ----------
    values : array_like (n,) or Series
        E.g. ``dominant_period`` or ``mean_power`` per tile.
    classes : array_like (n,) or Series
        Class of each signal, e.g. the LISA cluster of each tile (``HH`` hotspot, ``LL``
        coldspot, ``NS``); missing classes (None/NaN) are dropped, as are NaN values.
    order : sequence, optional
        Class order in the outputs (default: sorted).
    pairs : sequence of (a, b), optional
        Pairs to test (default: all pairs in ``order``).

    Returns
    -------
    summary : DataFrame ``class, n, mean, std, median, q1, q3``
    tests : DataFrame ``class_a, class_b, n_a, n_b, mean_diff, t, dof, p`` (Welch)
    """
    v = np.asarray(values, dtype=float).ravel()
    cl = pd.Series(np.asarray(classes, dtype=object).ravel())
    if v.size != cl.size:
        raise InputError(f"values ({v.size}) and classes ({cl.size}) differ in length")
    ok = np.isfinite(v) & cl.notna().to_numpy()
    v, cl = v[ok], cl[ok].astype(str).to_numpy()
    if order is None:
        order = sorted(set(cl.tolist()))
    rows = []
    for k in order:
        x = v[cl == k]
        rows.append({"class": k, "n": x.size,
                     "mean": x.mean() if x.size else np.nan,
                     "std": x.std(ddof=1) if x.size > 1 else np.nan,
                     "median": np.median(x) if x.size else np.nan,
                     "q1": np.quantile(x, 0.25) if x.size else np.nan,
                     "q3": np.quantile(x, 0.75) if x.size else np.nan})
    if pairs is None:
        pairs = list(combinations(order, 2))
    tests = []
    for a, b in pairs:
        xa, xb = v[cl == a], v[cl == b]
        t, dof, p = welch_ttest(xa, xb)
        tests.append({"class_a": a, "class_b": b, "n_a": xa.size, "n_b": xb.size,
                      "mean_diff": (xa.mean() - xb.mean()) if xa.size and xb.size else np.nan,
                      "t": t, "dof": dof, "p": p})
    return pd.DataFrame(rows), pd.DataFrame(tests, columns=["class_a", "class_b", "n_a", "n_b",
                                                            "mean_diff", "t", "dof", "p"])
