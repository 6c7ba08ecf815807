"""Glassy-dynamics observables from cell tracks.

Every function takes a *tracks table*: one row per (frame, track_id) with the centroid
``y, x`` in physical units (µm, model units, or pixels when the scale is unknown),
optionally ``parent_track_id``. It may come from :func:`epitool.track` joined to
:func:`epitool.measure_cells`, or be imported (:mod:`epitool.trackio`). Rows may be in
any order; tracks may have gaps (missing frames).

Definitions (docs/design.md §4, the paper's Methods and SI IV)
--------------------------------------------------------
* Displacements ``d_i = r_i(t + Δ) - r_i(t)`` use only tracks present at both ``t`` and
  ``t + Δ`` (a daughter starts a new track, so no displacement crosses a division).
* Centre-of-mass drift: for each (t, Δ) the mean displacement of those same cells is
  subtracted, ``d_i - <d>``. This removes any uniform translation exactly; for N cells
  moving independently it lowers the MSD by the factor ``1 - 1/N`` (0.1 % at N = 1,000).
  Where a single cell is present (N = 1) the removal would set its displacement to zero:
  there it is skipped, with an :class:`~epitool.errors.EpitoolWarning` (the same for
  the velocities of a frame with one cell, :func:`velocities`).
* Time-origin average: a statistic is computed per origin ``t`` (an average over the
  cells), then averaged over origins with equal weight; ``*_std`` is the population
  standard deviation over origins.
* ``MSD(Δ) = <|d_i|²>``; ``Q(Δ) = <(1/N) Σ_i Θ(a - |d_i|)>`` with ``Θ(0) = 1`` (a cell
  that moved exactly ``a`` still overlaps); ``Fs(k, Δ) = <(1/N) Σ_i J0(k |d_i|)>``, the
  isotropic (angle-averaged) 2-D form of ``<cos(k·d)>``. For Brownian motion
  ``Fs = exp(-k² MSD / 4)``.
* ``k`` defaults to the peak of the static structure factor ``S(k)`` of the centroids
  (:func:`structure_factor`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numba
import numpy as np
import pandas as pd

from . import columns as C
from .errors import EpitoolWarning, InputError

TRACK_COLUMNS = (C.FRAME, C.TRACK_ID, C.Y, C.X)


# --------------------------------------------------------------------------- validation
def validate_tracks(tracks: pd.DataFrame, what: str = "tracks table", min_frames: int = 2
                    ) -> pd.DataFrame:
    """Check a tracks table once, at the boundary; return a clean sorted copy.

    Requires columns ``frame, track_id, y, x`` (integer frames and ids, finite
    positions), at most one row per (track_id, frame) and at least ``min_frames``
    distinct frames. The copy is sorted by (track_id, frame) and keeps ``attrs``.

    Raises
    ------
    InputError
        Naming the missing columns, the first duplicated or non-finite row, or the
        number of frames found.
    """
    if not isinstance(tracks, pd.DataFrame):
        raise InputError(f"{what} must be a pandas DataFrame; got {type(tracks).__name__}")
    missing = [c for c in TRACK_COLUMNS if c not in tracks.columns]
    if missing:
        raise InputError(f"{what} lacks column(s) {missing} (needs {list(TRACK_COLUMNS)}); "
                         f"it has {list(tracks.columns)}")
    df = tracks.copy()
    df.attrs = dict(tracks.attrs)
    for c in (C.FRAME, C.TRACK_ID):
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(v) | (v != np.round(v))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{what}: column {c!r} must hold integers; row {i} has {df[c].iloc[i]!r}")
        df[c] = v.astype(np.int64)
    for c in (C.Y, C.X):
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{what}: {c!r} is missing or not finite in row {i} "
                             f"(frame {df[C.FRAME].iloc[i]}, track {df[C.TRACK_ID].iloc[i]}); "
                             f"drop such rows or fill them")
        df[c] = v
    tid, fr = df[C.TRACK_ID].to_numpy(), df[C.FRAME].to_numpy()
    dt_, df_ = np.diff(tid), np.diff(fr)
    if np.all((dt_ > 0) | ((dt_ == 0) & (df_ >= 0))):
        # already in (track_id, frame) order (tables made by epitool are): a stable sort
        # would return the same rows, at ~1 s per million rows
        df = df.reset_index(drop=True)
    else:
        df = df.sort_values([C.TRACK_ID, C.FRAME], kind="stable", ignore_index=True)
    dup = (np.diff(df[C.TRACK_ID].to_numpy()) == 0) & (np.diff(df[C.FRAME].to_numpy()) == 0)
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise InputError(f"{what}: track {df[C.TRACK_ID].iloc[i]} has two rows in frame "
                         f"{df[C.FRAME].iloc[i]}; a track is one cell per frame")
    n = df[C.FRAME].nunique()
    if n < min_frames:
        raise InputError(f"{what} spans {n} frame(s); dynamics need at least {min_frames} "
                         f"frames (a single image has no motion)")
    return df


def _dt(tracks, frame_interval):
    """Time per frame: ``frame_interval`` when given, else read from the table's ``time``
    column (``time = t0 + frame x interval``, as :func:`epitool.track_cells` and the
    :mod:`epitool.trackio` readers write it), else 1 (times in frames)."""
    if frame_interval is None:
        frame_interval = _dt_from_time(tracks)
    frame_interval = float(frame_interval)
    if not (np.isfinite(frame_interval) and frame_interval > 0):
        raise InputError(f"frame_interval must be positive; got {frame_interval!r}")
    return frame_interval


def _dt_from_time(tracks) -> float:
    if C.TIME not in tracks.columns or len(tracks) == 0:
        return 1.0
    f = tracks[C.FRAME].to_numpy(dtype=float)
    t = pd.to_numeric(tracks[C.TIME], errors="coerce").to_numpy(dtype=float)
    i0, i1 = int(np.argmin(f)), int(np.argmax(f))
    if f[i1] == f[i0]:
        return 1.0
    dt = (t[i1] - t[i0]) / (f[i1] - f[i0])
    resid = np.abs(t - (t[i0] + (f - f[i0]) * dt))
    if not (np.isfinite(dt) and dt > 0) or not np.all(resid <= 1e-6 * max(abs(dt), 1e-300) * max(f[i1] - f[i0], 1)):
        raise InputError(f"the tracks' {C.TIME!r} column is not frame x a constant interval; "
                         "pass frame_interval explicitly")
    return float(dt)


def _unwrap(df: pd.DataFrame, box) -> pd.DataFrame:
    """Undo periodic wrapping: steps between consecutive rows of a track are taken as the
    minimum image in a box ``(Ly, Lx)``; ``df`` sorted by (track_id, frame)."""
    if box is None:
        return df
    box = np.asarray(box, float)
    if box.shape != (2,) or not np.all(box > 0):
        raise InputError(f"box must be (Ly, Lx) > 0 in the tracks' length unit; got {box}")
    tid = df[C.TRACK_ID].to_numpy()
    start = np.r_[True, tid[1:] != tid[:-1]]
    out = df.copy()
    for c, L in ((C.Y, box[0]), (C.X, box[1])):
        v = df[c].to_numpy()
        step = np.diff(v, prepend=v[0])
        step -= np.round(step / L) * L
        step[start] = v[start]
        # cumulative sum restarted at every track start
        cs = np.cumsum(step)
        base = np.maximum.accumulate(np.where(start, np.arange(len(v)), 0))
        out[c] = cs - (cs[base] - v[base])
    return out


def _dense(df: pd.DataFrame):
    """Positions (T, N, 2) float64, NaN where a track is absent; frames relative to the first."""
    f = df[C.FRAME].to_numpy()
    f0 = int(f.min())
    T = int(f.max()) - f0 + 1
    ids, ti = np.unique(df[C.TRACK_ID].to_numpy(), return_inverse=True)
    pos = np.full((T, len(ids), 2), np.nan)
    pos[f - f0, ti, 0] = df[C.Y].to_numpy()
    pos[f - f0, ti, 1] = df[C.X].to_numpy()
    return pos, f0


# --------------------------------------------------------------------------- kernels
@numba.njit(cache=True, inline="always")
def _j0(x):
    """Bessel J0 (Abramowitz & Stegun 9.4.1 / 9.4.3; |error| < 1e-7)."""
    ax = abs(x)
    if ax <= 3.0:
        y = (ax / 3.0) ** 2
        return (1.0 + y * (-2.2499997 + y * (1.2656208 + y * (-0.3163866 + y * (
            0.0444479 + y * (-0.0039444 + y * 0.0002100))))))
    z = 3.0 / ax
    f0 = 0.79788456 + z * (-0.00000077 + z * (-0.00552740 + z * (-0.00009512 + z * (
        0.00137237 + z * (-0.00072805 + z * 0.00014476)))))
    th = ax - 0.78539816 + z * (-0.04166397 + z * (-0.00003954 + z * (0.00262573 + z * (
        -0.00054125 + z * (-0.00029333 + z * 0.00013558)))))
    return f0 * math.cos(th) / math.sqrt(ax)


@numba.njit(cache=True)
def _j0_array(x):
    out = np.empty_like(x)
    for i in range(x.size):
        out.flat[i] = _j0(x.flat[i])
    return out


#: J0 is tabulated on [0, _J0_XMAX] with step 1/_J0_INV and interpolated linearly
#: (error < 1e-7 on top of the polynomial's); beyond, the polynomial is evaluated.
_J0_INV = 2048.0
_J0_XMAX = 64.0
_J0_TABLE = None


def _j0_table():
    global _J0_TABLE
    if _J0_TABLE is None:
        _J0_TABLE = _j0_array(np.arange(0.0, _J0_XMAX + 2.0 / _J0_INV, 1.0 / _J0_INV))
    return _J0_TABLE


@numba.njit(cache=True, inline="always")
def _j0_lookup(x, tab):
    if x < _J0_XMAX:
        u = x * _J0_INV
        i = int(u)
        f = u - i
        return tab[i] + f * (tab[i + 1] - tab[i])
    return _j0(x)


@numba.njit(parallel=True, cache=True)
def _lag_kernel(pos, lags, t_lo, t_hi, a, k, drift, out, tab):
    """Per (lag, origin) statistics. ``out`` (4, n_lags, T): msd, q, fs, count.

    Each (lag, origin) is one prange iteration writing its own slots: no shared scatter.
    ``a <= 0`` skips Q, ``k <= 0`` skips Fs; ``tab`` is :func:`_j0_table`.
    """
    T, N = pos.shape[0], pos.shape[1]
    nl = lags.shape[0]
    a2 = a * a
    for job in numba.prange(nl * T):
        li = job // T
        t = job % T
        lag = lags[li]
        if t < t_lo or t >= t_hi or t + lag >= T:
            continue
        p0 = pos[t]
        p1 = pos[t + lag]
        sy = 0.0
        sx = 0.0
        cnt = 0
        for i in range(N):
            y0 = p0[i, 0]
            y1 = p1[i, 0]
            if y0 == y0 and y1 == y1:
                sy += y1 - y0
                sx += p1[i, 1] - p0[i, 1]
                cnt += 1
        if cnt == 0:
            continue
        my = sy / cnt if drift else 0.0
        mx = sx / cnt if drift else 0.0
        s2 = 0.0
        sq = 0.0
        sf = 0.0
        for i in range(N):
            y0 = p0[i, 0]
            y1 = p1[i, 0]
            if y0 == y0 and y1 == y1:
                dy = y1 - y0 - my
                dx = p1[i, 1] - p0[i, 1] - mx
                r2 = dy * dy + dx * dx
                s2 += r2
                if a > 0.0 and r2 <= a2:
                    sq += 1.0
                if k > 0.0:
                    sf += _j0_lookup(k * math.sqrt(r2), tab)
        out[0, li, t] = s2 / cnt
        out[1, li, t] = sq / cnt
        out[2, li, t] = sf / cnt
        out[3, li, t] = cnt


def _default_lags(T, lags):
    if lags is None:
        return np.arange(1, T, dtype=np.int64)
    lags = np.unique(np.asarray(lags, dtype=np.int64).ravel())
    if len(lags) == 0 or lags.min() < 1:
        raise InputError(f"lags must be positive frame counts; got {lags}")
    return lags[lags < T]


class LagTable:
    """Per (lag, time origin) MSD, Q, Fs and counts from one pass of the lag kernel; the
    statistics over any window of origins are sums over its columns.

    :func:`lag_statistics` (all origins or one window) and :func:`ageing` (several windows)
    are reductions of one table, so ``epitool dynamics`` runs the kernel once for both (it
    ran it once for the statistics and once more for the ageing windows, whose origins add up
    to the same work). A window's numbers equal a kernel run restricted to it bit for bit:
    each (lag, origin) is computed on its own and the other origins enter the sums as zeros,
    as they did there.

    Build it with :meth:`from_tracks`; ``out`` is ``(4, n_lags, T)``: msd, q, fs, count.
    """

    def __init__(self, out, lags, f0, dt, a, k):
        self.out, self.lags, self.f0, self.dt, self.a, self.k = out, lags, int(f0), dt, a, k

    @classmethod
    def from_tracks(cls, tracks: pd.DataFrame, a: float | None = None, k: float | str | None = None,
                    lags=None, frame_interval: float | None = None, remove_drift: bool = True,
                    box=None, origins: tuple[int, int] | None = None, stacklevel: int = 2) -> "LagTable":
        """The table of ``tracks`` (parameters as :func:`lag_statistics`; ``origins``
        restricts the kernel to those origins)."""
        df = _unwrap(validate_tracks(tracks), box)
        dt = _dt(tracks, frame_interval)
        if a is not None and not (np.isfinite(a) and a > 0):
            raise InputError(f"overlap length a must be positive; got {a!r}")
        if isinstance(k, str):
            if k != "peak":
                raise InputError(f"k must be a number, 'peak' or None; got {k!r}")
            k = structure_factor(df, box=box).k_peak   # box-grid k: unwrapping is harmless
        if k is not None and not (np.isfinite(k) and k > 0):
            raise InputError(f"wavenumber k must be positive; got {k!r}")
        pos, f0 = _dense(df)
        T = pos.shape[0]
        lg = _default_lags(T, lags)
        t_lo, t_hi = 0, T
        if origins is not None:
            t_lo, t_hi = int(origins[0]) - f0, int(origins[1]) - f0
        out = np.zeros((4, len(lg), T))
        args = (max(t_lo, 0), min(t_hi, T), 0.0 if a is None else float(a), 0.0 if k is None else float(k))
        _lag_kernel(pos, lg, *args, bool(remove_drift), out, _j0_table())
        if remove_drift:
            single = out[3] == 1
            if single.any():
                # the mean displacement of one cell is its own: removing it would make the cell
                # stand still (MSD 0, Q 1); those (origin, lag) pairs keep the drift
                raw = np.zeros_like(out)
                _lag_kernel(pos, lg, *args, False, raw, _j0_table())
                out[:, single] = raw[:, single]
                n_pairs = int((out[3] > 0).sum())
                warnings.warn(EpitoolWarning(
                    f"drift removal skipped for {int(single.sum())} of {n_pairs} (time origin, lag) "
                    "pairs that hold a single tracked cell (removing the mean motion of one cell sets "
                    "its displacement to 0); their MSD, Q and Fs keep the drift"), stacklevel=stacklevel + 1)
        return cls(out, lg, f0, dt, a, k)

    def statistics(self, origins: tuple[int, int] | None = None) -> pd.DataFrame:
        """The :func:`lag_statistics` table over the origins ``start <= frame < stop``
        (absolute frame numbers; default all)."""
        out = self.out
        if origins is not None:
            T = out.shape[2]
            lo = min(max(int(origins[0]) - self.f0, 0), T)
            hi = min(max(int(origins[1]) - self.f0, lo), T)
            if lo > 0 or hi < T:
                out = np.zeros_like(self.out)
                out[:, :, lo:hi] = self.out[:, :, lo:hi]
        return _aggregate(out, self.lags, self.dt, self.a, self.k)


def lag_statistics(tracks: pd.DataFrame, a: float | None = None, k: float | str | None = None,
                   lags=None, frame_interval: float | None = None, remove_drift: bool = True,
                   box=None, origins: tuple[int, int] | None = None) -> pd.DataFrame:
    """MSD, overlap Q and Fs against lag, in one pass over the displacements.

    Parameters
    ----------
    tracks : DataFrame
        Tracks table (``frame, track_id, y, x``), positions in physical units.
    a : float, optional
        Overlap length for Q, same unit as ``y, x`` (the paper uses 3.25 µm or 10 µm for
        MDCK, 0.1 for the model). ``None`` skips Q.
    k : float or "peak", optional
        Wavenumber for Fs (radians per length unit); ``"peak"`` = the peak of
        :func:`structure_factor`; ``None`` skips Fs.
    lags : array of int, optional
        Lags in frames (default every lag ``1 .. T-1``).
    frame_interval : float, optional
        Time per frame (default: from the ``time`` column, else 1).
    remove_drift : bool
        Subtract the centre-of-mass displacement per (origin, lag) (default True).
    box : (float, float), optional
        ``(Ly, Lx)`` of a periodic box: positions are unwrapped first.
    origins : (int, int), optional
        Only time origins with ``start <= frame < stop`` (absolute frame numbers); used
        for ageing.

    Returns
    -------
    DataFrame
        ``lag, lag_time, msd, msd_std, [q, q_std], [fs, fs_std], n_origins, n_pairs``;
        lags without any valid displacement are dropped. ``attrs`` has ``k``, ``a``.
    """
    return LagTable.from_tracks(tracks, a=a, k=k, lags=lags, frame_interval=frame_interval,
                                remove_drift=remove_drift, box=box, origins=origins).statistics()


def _aggregate(out, lg, dt, a, k):
    cnt = out[3]
    valid = cnt > 0
    n_orig = valid.sum(axis=1)
    keep = n_orig > 0
    res = {C.LAG: lg[keep], C.LAG_TIME: lg[keep] * dt}
    names = [(C.MSD, C.MSD_STD, 0)]
    if a is not None:
        names.append((C.Q, C.Q_STD, 1))
    if k is not None:
        names.append((C.FS, C.FS_STD, 2))
    for name, sname, j in names:
        v = np.where(valid, out[j], 0.0)
        m = v.sum(axis=1)[keep] / n_orig[keep]
        var = (np.where(valid, out[j] ** 2, 0.0).sum(axis=1)[keep] / n_orig[keep]) - m**2
        res[name] = m
        res[sname] = np.sqrt(np.maximum(var, 0.0))
    res[C.N_ORIGINS] = n_orig[keep]
    res[C.N_PAIRS] = cnt.sum(axis=1)[keep].astype(np.int64)
    df = pd.DataFrame(res)
    df.attrs.update({"a": a, "k": k, "frame_interval": dt})
    return df


def msd(tracks: pd.DataFrame, lags=None, frame_interval=None, remove_drift: bool = True,
        box=None) -> pd.DataFrame:
    """Mean squared displacement ``<|r_i(t+Δ) - r_i(t)|²>`` (drift removed), averaged over
    time origins. See :func:`lag_statistics` for parameters; returns ``lag, lag_time,
    msd, msd_std, n_origins, n_pairs`` (msd in length unit²)."""
    return lag_statistics(tracks, lags=lags, frame_interval=frame_interval,
                          remove_drift=remove_drift, box=box)


def overlap(tracks: pd.DataFrame, a: float, lags=None, frame_interval=None,
            remove_drift: bool = True, box=None) -> pd.DataFrame:
    """Overlap function ``Q(Δ) = <(1/N) Σ_i Θ(a - |Δr_i|)>`` with overlap length ``a``
    (physical units). Returns ``lag, lag_time, msd, msd_std, q, q_std, n_origins,
    n_pairs``. See :func:`lag_statistics`."""
    return lag_statistics(tracks, a=a, lags=lags, frame_interval=frame_interval,
                          remove_drift=remove_drift, box=box)


def self_intermediate(tracks: pd.DataFrame, k="peak", lags=None, frame_interval=None,
                      remove_drift: bool = True, box=None) -> pd.DataFrame:
    """Self-intermediate scattering function ``Fs(k, Δ) = <(1/N) Σ_i J0(k |Δr_i|)>`` at
    wavenumber ``k`` (default: the peak of S(k)). Returns ``lag, lag_time, msd, msd_std,
    fs, fs_std, n_origins, n_pairs``; ``attrs["k"]`` is the k used."""
    return lag_statistics(tracks, k=k, lags=lags, frame_interval=frame_interval,
                          remove_drift=remove_drift, box=box)


def ageing(tracks: pd.DataFrame, windows=3, a: float | None = None, k="peak", lags=None,
           frame_interval=None, remove_drift: bool = True, box=None, table: LagTable | None = None
           ) -> pd.DataFrame:
    """Q(Δ) and Fs(k, Δ) for separate windows of time origins (the paper's ageing test).

    Parameters
    ----------
    windows : int or sequence of (start, stop)
        Number of equal windows splitting the frames, or explicit ``[start, stop)``
        frame ranges of time origins.
    a, k, lags, frame_interval, remove_drift, box
        As :func:`lag_statistics` (``k`` is fixed once, from all frames, so windows are
        comparable).
    table : LagTable, optional
        The kernel's table of these tracks with these parameters, when the caller has it
        (``epitool dynamics`` makes one for the statistics and the windows); the windows
        are sums over its origins.

    Returns
    -------
    DataFrame
        The :func:`lag_statistics` columns plus ``t_origin`` (first frame of the window)
        and ``t_origin_stop``.
    """
    df = validate_tracks(tracks)
    f0, f1 = int(df[C.FRAME].min()), int(df[C.FRAME].max()) + 1
    if isinstance(windows, (int, np.integer)):
        if windows < 1:
            raise InputError(f"windows must be >= 1; got {windows}")
        edges = np.linspace(f0, f1, int(windows) + 1).round().astype(int)
        windows = list(zip(edges[:-1], edges[1:]))
    if isinstance(k, str):
        if k != "peak":
            raise InputError(f"k must be a number, 'peak' or None; got {k!r}")
        k = structure_factor(df, box=box).k_peak
    if table is None:
        table = LagTable.from_tracks(df, a=a, k=k, lags=lags, frame_interval=frame_interval,
                                     remove_drift=remove_drift, box=box)
    return ageing_windows(table, windows)


def ageing_windows(table: LagTable, windows) -> pd.DataFrame:
    """The :func:`ageing` table of ``windows`` (``[(start, stop), ...]``, absolute frames)
    from one :class:`LagTable`."""
    parts = []
    for lo, hi in windows:
        r = table.statistics(origins=(lo, hi))
        r.insert(0, C.T_ORIGIN, int(lo))
        r.insert(1, "t_origin_stop", int(hi))
        parts.append(r)
    out = pd.concat(parts, ignore_index=True)
    out.attrs.update({"a": table.a, "k": table.k})
    return out


# --------------------------------------------------------------------------- S(k)
@dataclass(frozen=True)
class StructureFactor:
    """Angle-averaged static structure factor and the two numbers read off it."""

    table: pd.DataFrame
    k_peak: float
    spacing: float

    def to_frame(self) -> pd.DataFrame:
        return self.table


def structure_factor(tracks: pd.DataFrame, box=None, max_frames: int = 10,
                     k_max: float | None = None, n_bins: int | None = None) -> pd.DataFrame:
    """Static structure factor ``S(k) = <|Σ_j exp(-i k·r_j)|²> / N`` of the centroids,
    angle-averaged, and the wavenumber of its peak.

    Parameters
    ----------
    tracks : DataFrame
        Needs ``frame, y, x`` (any cell table works; track ids are not used).
    box : (float, float), optional
        ``(Ly, Lx)`` of the field (periodic box for simulations). Default: the extent
        of the centroids.
    max_frames : int
        Average over at most this many frames, evenly spaced.
    k_max : float, optional
        Largest wavenumber (default ``3.2 π / l``, l = sqrt(area per cell)).
    n_bins : int, optional
        Radial bins (default: bin width ``2π / max(Ly, Lx)``).

    Returns
    -------
    StructureFactor
        ``table`` (DataFrame ``k, s, n_modes``), ``k_peak`` (the k of the largest S beyond
        ``π / l``: the low-k region of a finite window is excluded from the peak search; NaN
        when there is none) and ``spacing`` (``l``, the square root of the area per cell).

    Notes
    -----
    k-vectors lie on the grid ``2π (n / Ly, m / Lx)`` of the box; the sum over particles
    separates, ``Σ_j e^{-i k_y y_j} e^{-i k_x x_j}``, so each frame is one complex matrix
    product.
    """
    if not isinstance(tracks, pd.DataFrame) or any(c not in tracks.columns for c in (C.FRAME, C.Y, C.X)):
        raise InputError("structure_factor needs a table with columns frame, y, x")
    fr = np.unique(tracks[C.FRAME].to_numpy())
    if len(fr) == 0:
        raise InputError("structure_factor: the table has no rows")
    use = fr[np.unique(np.linspace(0, len(fr) - 1, min(max_frames, len(fr))).round().astype(int))]
    y_all, x_all = tracks[C.Y].to_numpy(float), tracks[C.X].to_numpy(float)
    if box is None:
        y0, x0 = y_all.min(), x_all.min()
        Ly, Lx = np.ptp(y_all), np.ptp(x_all)
    else:
        (Ly, Lx), y0, x0 = np.asarray(box, float), 0.0, 0.0
    if not (Ly > 0 and Lx > 0):
        raise InputError("structure_factor: the centroids span no area")
    n_mean = len(tracks) / len(fr)
    ell = np.sqrt(Ly * Lx / n_mean)
    k_max = 3.2 * np.pi / ell if k_max is None else float(k_max)
    ny = int(np.floor(k_max * Ly / (2 * np.pi)))
    nx = int(np.floor(k_max * Lx / (2 * np.pi)))
    ky = 2 * np.pi * np.arange(0, ny + 1) / Ly          # half plane: S(k) = S(-k)
    kx = 2 * np.pi * np.arange(-nx, nx + 1) / Lx
    KY, KX = np.meshgrid(ky, kx, indexing="ij")
    kk = np.hypot(KY, KX)
    half = (KY > 0) | ((KY == 0) & (KX > 0))
    sel = half & (kk <= k_max)
    acc = np.zeros(kk.shape)
    f_all = tracks[C.FRAME].to_numpy()
    kxp = kx[nx:]                                       # kx >= 0; kx < 0 by symmetry below
    for f in use:
        m = f_all == f
        y, x = y_all[m] - y0, x_all[m] - x0
        # rho(ky, ±kx) = Σ (cy - i sy)(cx ∓ i sx) in real arithmetic: one real product of
        # [cos; sin](ky y) with [cos; sin](kx x) for kx >= 0 gives all four sums, half the
        # operations of the complex product over every kx (which it replaced; equal to
        # ~1e-13 relative, tests/test_dynamics.py)
        py, px = np.outer(ky, y), np.outer(kxp, x)
        a = np.concatenate([np.cos(py), np.sin(py)])
        b = np.concatenate([np.cos(px), np.sin(px)])
        p = a @ b.T
        n1 = ny + 1
        cc, cs = p[:n1, :nx + 1], p[:n1, nx + 1:]        # Σ cy cx, Σ cy sx
        sc, ss = p[n1:, :nx + 1], p[n1:, nx + 1:]        # Σ sy cx, Σ sy sx
        s_pos = (cc - ss) ** 2 + (sc + cs) ** 2           # kx >= 0
        s_neg = (cc + ss) ** 2 + (sc - cs) ** 2           # -kx
        inv_n = 1.0 / max(m.sum(), 1)
        acc[:, nx:] += s_pos * inv_n
        acc[:, :nx] += s_neg[:, :0:-1] * inv_n
    s2d = acc / len(use)
    dk = 2 * np.pi / max(Ly, Lx)
    bins = np.arange(0, k_max + dk, dk) if n_bins is None else np.linspace(0, k_max, n_bins + 1)
    which = np.digitize(kk[sel], bins) - 1
    nb = len(bins) - 1
    cnt = np.bincount(which, minlength=nb)[:nb]
    ssum = np.bincount(which, weights=s2d[sel], minlength=nb)[:nb]
    ksum = np.bincount(which, weights=kk[sel], minlength=nb)[:nb]
    ok = cnt > 0
    out = pd.DataFrame({"k": ksum[ok] / cnt[ok], "s": ssum[ok] / cnt[ok], "n_modes": cnt[ok]})
    cand = out[out["k"] > np.pi / ell]
    k_peak = float(cand["k"].iloc[int(np.argmax(cand["s"].to_numpy()))]) if len(cand) else float("nan")
    return StructureFactor(out, k_peak, float(ell))


# --------------------------------------------------------------------------- velocities
def velocities(tracks: pd.DataFrame, frame_interval=None, remove_drift: bool = False,
               box=None) -> pd.DataFrame:
    """Cell velocities in physical units (length unit per time unit).

    Central differences between the previous and next observation of the track
    (``(r_next - r_prev) / (t_next - t_prev)``, so gaps are bridged); one-sided at the
    two ends of a track; NaN for a track seen once. ``remove_drift`` subtracts the mean
    velocity of each frame.

    Returns
    -------
    DataFrame
        The tracks table (sorted by track_id, frame; positions as given, i.e. still
        wrapped in a periodic ``box``) plus ``vy, vx, speed``.
    """
    raw = validate_tracks(tracks)
    df = _unwrap(raw, box)
    dt = _dt(tracks, frame_interval)
    tid = df[C.TRACK_ID].to_numpy()
    f = df[C.FRAME].to_numpy().astype(float)
    n = len(df)
    has_prev = np.r_[False, tid[1:] == tid[:-1]]
    has_next = np.r_[tid[:-1] == tid[1:], False]
    i = np.arange(n)
    ip = np.where(has_prev, i - 1, i)
    inext = np.where(has_next, np.minimum(i + 1, n - 1), i)
    span = (f[inext] - f[ip]) * dt
    out = raw.copy()          # positions as given (wrapped), velocities from unwrapped steps
    for c, vc in ((C.Y, C.VY), (C.X, C.VX)):
        v = df[c].to_numpy()
        with np.errstate(invalid="ignore", divide="ignore"):
            out[vc] = np.where(span > 0, (v[inext] - v[ip]) / np.where(span > 0, span, 1.0), np.nan)
    if remove_drift:
        finite = np.isfinite(out[C.VY].to_numpy())
        n_in_frame = pd.Series(finite).groupby(out[C.FRAME].to_numpy()).transform("sum").to_numpy()
        lone = finite & (n_in_frame == 1)
        for vc in (C.VY, C.VX):
            mean = out.groupby(C.FRAME)[vc].transform("mean").to_numpy()
            # a frame with one velocity keeps it: its mean is the cell's own velocity
            out[vc] = out[vc].to_numpy() - np.where(lone, 0.0, mean)
        if lone.any():
            frames = np.unique(out[C.FRAME].to_numpy()[lone])
            shown = ", ".join(str(int(f)) for f in frames[:10]) + (" ..." if len(frames) > 10 else "")
            warnings.warn(EpitoolWarning(
                f"drift removal skipped in {len(frames)} frame(s) with a single cell velocity "
                f"(frame {shown}): removing the mean velocity of one cell would set it to 0"),
                stacklevel=2)
    out[C.SPEED] = np.hypot(out[C.VY], out[C.VX])
    out.attrs.update(tracks.attrs)
    return out


def _extent(df, extent):
    if extent is None:
        return (df[C.Y].min(), df[C.Y].max(), df[C.X].min(), df[C.X].max())
    return tuple(float(v) for v in extent)


def _boxes(df, grid, extent):
    gy, gx = (grid, grid) if np.isscalar(grid) else grid
    y0, y1, x0, x1 = _extent(df, extent)
    hy = max(y1 - y0, 1e-12) / gy
    hx = max(x1 - x0, 1e-12) / gx
    iy = np.clip(np.floor((df[C.Y].to_numpy() - y0) / hy).astype(np.int64), 0, gy - 1)
    ix = np.clip(np.floor((df[C.X].to_numpy() - x0) / hx).astype(np.int64), 0, gx - 1)
    return int(gy), int(gx), iy, ix, (y0, x0, hy, hx)


def velocity_field(vel: pd.DataFrame, grid=25, extent=None) -> pd.DataFrame:
    """Mean cell velocity per box of a ``grid`` x ``grid`` tiling, per frame.

    Parameters
    ----------
    vel : DataFrame
        Output of :func:`velocities` (``frame, y, x, vy, vx``).
    grid : int or (int, int)
        Boxes along y and x (the paper: 25 x 25).
    extent : (y0, y1, x0, x1), optional
        Field covered by the grid (default: the centroids' extent over all frames).

    Returns
    -------
    DataFrame ``frame, gy, gx, y, x, vy, vx, speed, n`` for non-empty boxes (``y, x`` =
    box centre; ``speed`` = magnitude of the box-mean velocity).
    """
    need = [C.FRAME, C.Y, C.X, C.VY, C.VX]
    if any(c not in vel.columns for c in need):
        raise InputError(f"velocity_field needs columns {need}; run epitool.velocities first")
    v = vel[np.isfinite(vel[C.VY]) & np.isfinite(vel[C.VX])]
    gy, gx, iy, ix, (y0, x0, hy, hx) = _boxes(v, grid, extent)
    key = pd.DataFrame({C.FRAME: v[C.FRAME].to_numpy(), "gy": iy, "gx": ix,
                        C.VY: v[C.VY].to_numpy(), C.VX: v[C.VX].to_numpy()})
    g = key.groupby([C.FRAME, "gy", "gx"], sort=True)
    out = g[[C.VY, C.VX]].mean()
    out["n"] = g.size()
    out = out.reset_index()
    out.insert(3, C.Y, y0 + (out["gy"] + 0.5) * hy)
    out.insert(4, C.X, x0 + (out["gx"] + 0.5) * hx)
    out[C.SPEED] = np.hypot(out[C.VY], out[C.VX])
    return out


def _largest_region(mask: np.ndarray, periodic: bool) -> np.ndarray:
    """Boolean mask of the largest 4-connected region (wrapping if periodic)."""
    from scipy import ndimage

    lab, n = ndimage.label(mask)
    if n == 0:
        return np.zeros_like(mask)
    if periodic:
        parent = np.arange(n + 1)

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for a, b in list(zip(lab[0], lab[-1])) + list(zip(lab[:, 0], lab[:, -1])):
            if a and b:
                ra, rb = find(a), find(b)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
        roots = np.array([find(i) for i in range(n + 1)])
        lab = roots[lab]
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return lab == int(np.argmax(sizes))


def heterogeneity_size(vel: pd.DataFrame, grid=25, top: float = 0.2, periodic: bool = False,
                       extent=None) -> pd.DataFrame:
    """Dynamic-heterogeneity size per frame (the paper's SI IV.D).

    The field is tiled ``grid`` x ``grid``; per box the cell velocities are averaged
    (use drift-removed velocities: ``velocities(..., remove_drift=True)``); the boxes
    whose mean-velocity magnitude is in the top ``top`` fraction of the non-empty boxes
    (``round(top * n)`` boxes, at least one) are marked; the size is the largest
    4-connected region of marked boxes (wrapping across the edges if ``periodic``).

    Returns
    -------
    DataFrame ``frame, n_boxes, n_cells, area, n_marked, n_nonempty``: boxes in the largest
    region, cells whose centroid lies in it (the paper's ξ_cells), its area (length
    unit²), and the totals.
    """
    fld = velocity_field(vel, grid=grid, extent=extent)
    gy, gx = (grid, grid) if np.isscalar(grid) else grid
    y0, y1, x0, x1 = _extent(vel[np.isfinite(vel[C.VY])], extent)
    box_area = (y1 - y0) / gy * (x1 - x0) / gx
    if not 0 < top <= 1:
        raise InputError(f"top must be in (0, 1]; got {top}")
    rows = []
    for f, g in fld.groupby(C.FRAME, sort=True):
        n_ne = len(g)
        k = max(1, int(round(top * n_ne)))
        order = np.lexsort((g["gx"].to_numpy(), g["gy"].to_numpy(), -g[C.SPEED].to_numpy()))[:k]
        mask = np.zeros((gy, gx), bool)
        mask[g["gy"].to_numpy()[order], g["gx"].to_numpy()[order]] = True
        region = _largest_region(mask, periodic)
        ncell = int(g["n"].to_numpy()[region[g["gy"].to_numpy(), g["gx"].to_numpy()]].sum())
        nb = int(region.sum())
        rows.append((int(f), nb, ncell, nb * box_area, k, n_ne))
    return pd.DataFrame(rows, columns=[C.FRAME, "n_boxes", "n_cells", "area", "n_marked", "n_nonempty"])


# --------------------------------------------------------------------------- LISA of speed
def speed_clusters(vel: pd.DataFrame, contacts: pd.DataFrame, permutations: int = 999,
                   seed=0, alpha: float = 0.05, **kwargs) -> pd.DataFrame:
    """Fast (HH) and slow (LL) clusters: local Moran (LISA) of cell speed, per frame.

    A thin call to :func:`epitool.spatial.lisa` with ``column="speed"`` (the paper's
    "Dynamic heterogeneity domains": HH = fast, LL = slow regions). ``vel`` needs
    ``frame, label, speed`` (:func:`velocities` of a tracks table that has labels);
    ``contacts`` is :func:`epitool.contacts` of the same movie. Cells without a speed
    (a track seen once) are excluded by ``lisa`` as missing values.
    """
    try:
        from .spatial import lisa
    except ImportError:  # pragma: no cover - spatial is part of epitool
        raise InputError("speed clusters need epitool.spatial.lisa, which is not available") from None
    need = [C.FRAME, C.LABEL, C.SPEED]
    if any(c not in vel.columns for c in need):
        raise InputError(f"speed_clusters needs columns {need} (velocities of a tracks table "
                         f"with labels); got {list(vel.columns)}")
    return lisa(vel[need], contacts, permutations=permutations, seed=seed, alpha=alpha,
                column=C.SPEED, **kwargs)
