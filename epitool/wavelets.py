"""Batched Morlet wavelet analysis with pyBOAT's conventions.

This module is the numerical core of :mod:`epitool.oscillations`: sinc-filter detrending,
amplitude-envelope normalisation, the continuous Morlet transform, ridge readout, cone of
influence, time-averaged spectra, significance tests and Fourier power. Every function works
on a whole batch of equally long signals ``(n_signals, n_times)`` at once.

Conventions (chosen to reproduce pyBOAT 1.1.1 numerically, see ``docs/oscillations.md``):

* Morlet wavelet with ω0 = 2π, ``ψ_s(t) = s^-1/2 π^-1/4 exp(iω0 t/s) exp(-t²/2s²)``, evaluated
  on pyBOAT's sample grid and clipped where its envelope falls below 1e-8 of its peak.
* Period ``T`` to scale (in samples) ``s = (ω0 + sqrt(2 + ω0²)) T / (4π dt)`` (the
  Torrence & Compo admissible conversion pyBOAT uses), so a pure sine peaks at its period.
* The transform is the ``"same"``-mode linear convolution of the mean-free signal with the
  sampled wavelet (zero padding outside the signal); power ``|W|² / var(signal)`` so white
  noise has mean power 1.
* Sinc detrending: Blackman-windowed sinc low-pass of cut-off period ``T_c``, filter length
  ``M + 1`` with ``M = min(n_times - 1, 2000)`` made even, reflected boundaries.

pyBOAT loops over signals and over periods with ``numpy.convolve``; here all signals and
all periods of the same FFT size are convolved at once (exact circular convolution of a
length that cannot wrap around), which agrees with pyBOAT to ~1e-13 of the peak power.
"""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass, field

import numba
import numpy as np
import pandas as pd
import scipy.fft as sfft

from . import columns as C
from .errors import EpitoolWarning, InputError

OMEGA0 = 2.0 * np.pi
#: Morlet support is clipped where the Gaussian envelope is 1/_PEAK_FRACTION of its peak
_PEAK_FRACTION = 1e8
#: longest sinc filter (pyBOAT's ``M_max``)
M_MAX = 2000
#: a signal whose analysed standard deviation is below this fraction of its largest
#: absolute raw value is treated as constant (its power would be round-off / round-off)
CONSTANT_RTOL = 1e-12
#: reassociation lets the power sums vectorise; NaN/inf semantics are kept (masked samples)
_FASTMATH = {"reassoc", "contract", "nsz", "arcp"}
#: the transform runs in blocks of at most this many periods x this many bytes of scratch
_BLOCK_PERIODS = 32
_BLOCK_BYTES = 2 * 2**20
#: signals of at most this many samples are transformed by direct convolution, as one
#: matrix product (BLAS) per chunk of signals: at such lengths n² multiply-adds per
#: period and signal at BLAS speed beat an FFT of n + L/2 points and its spectrum product
DIRECT_MAX_N = 128
_DIRECT_BYTES = 8 * 2**20


# --------------------------------------------------------------------------- validation

def _as_signals(signals) -> np.ndarray:
    x = np.asarray(signals, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2:
        raise InputError(f"signals must be (n_signals, n_times) or (n_times,); got shape {x.shape}")
    if x.shape[1] < 4:
        raise InputError(f"signals need at least 4 time points; got {x.shape[1]}")
    if np.isinf(x).any():
        s, t = np.argwhere(np.isinf(x))[0]
        raise InputError(f"signal {s} has an infinite value at time index {t}; "
                         "replace it by NaN (missing) or a finite value")
    return x


def _check_dt(dt) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise InputError(f"dt must be a positive number (time between samples); got {dt!r}") from None
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be a positive number (time between samples); got {dt!r}")
    return dt


def parse_periods(spec) -> np.ndarray:
    """Period grid from ``"start:stop:count"`` (linearly spaced, as pyBOAT) or a sequence."""
    if isinstance(spec, str):
        parts = spec.split(":")
        if len(parts) != 3:
            raise InputError(f"periods must be 'start:stop:count', e.g. '2:30:200'; got {spec!r}")
        try:
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise InputError(f"periods must be 'start:stop:count', e.g. '2:30:200'; got {spec!r}") from None
        if n < 1:
            raise InputError(f"period count must be >= 1; got {n}")
        return np.linspace(lo, hi, n)
    return np.atleast_1d(np.asarray(spec, dtype=float))


def _check_periods(periods, dt: float, n_times: int, *, warn: bool = True) -> np.ndarray:
    p = parse_periods(periods)
    if p.ndim != 1 or p.size == 0:
        raise InputError("periods must be a non-empty 1-d sequence")
    if not np.isfinite(p).all():
        raise InputError("periods must be finite")
    if p.size > 1 and not (np.diff(p) > 0).all():
        raise InputError("periods must be strictly increasing")
    if p[0] < 2 * dt:
        raise InputError(f"smallest period {p[0]:g} is below the Nyquist limit 2*dt = {2 * dt:g}; "
                         f"start the period grid at {2 * dt:g} or more")
    duration = n_times * dt
    if warn and p[-1] > duration / 2:
        warnings.warn(
            f"the signals ({n_times} samples, duration {duration:g}) are shorter than two "
            f"periods for periods above {duration / 2:g} (largest requested {p[-1]:g}): that part "
            "of the spectrum lies entirely inside the cone of influence (edge effects)",
            EpitoolWarning, stacklevel=3)
    return p


# --------------------------------------------------------------------------- detrending

def sinc_filter(M: int, f_c: float) -> np.ndarray:
    """Blackman-windowed sinc low-pass filter of ``M + 1`` taps, normalised to unit sum.

    Parameters
    ----------
    M : int
        Even filter order.
    f_c : float
        Cut-off frequency in units of the sampling frequency (``dt / T_c``), at most 0.5.
    """
    if M % 2:
        raise InputError(f"sinc filter order M must be even; got {M}")
    x = np.arange(M + 1, dtype=float)
    d = x - M / 2
    res = np.empty(M + 1)
    nz = d != 0
    res[nz] = np.sin(2 * np.pi * f_c * d[nz]) / d[nz]
    res[nz] *= 0.42 - 0.5 * np.cos(2 * np.pi * x[nz] / M) + 0.08 * np.cos(4 * np.pi * x[nz] / M)
    res[~nz] = 2 * np.pi * f_c
    return res / res.sum()


def _sinc_order(n_times: int, M: int | None) -> int:
    if M is None:
        M = min(n_times - 1, M_MAX)
    M = min(int(M), n_times - 1)
    if M % 2:
        M -= 1
    if M < 2:
        raise InputError(f"sinc filter needs at least 3 samples; got {n_times}")
    return M


def _smoothing_matrix(w: np.ndarray, n: int) -> np.ndarray:
    """Matrix A with ``x @ A`` = pyBOAT's reflected 'valid' convolution of x with w."""
    L = w.size
    h = (L - 1) // 2
    nn = np.arange(n)[:, None]
    k = np.arange(L)[None, :]
    p = nn + h + L - 1 - k                      # index into the reflected, padded signal
    src = np.where(p < L - 1, L - 1 - p,
                   np.where(p < L - 1 + n, p - (L - 1), n - 1 - (p - (L - 1 + n))))
    flat = (src * n + nn).ravel()
    return np.bincount(flat, weights=np.broadcast_to(w[None, :], p.shape).ravel(),
                       minlength=n * n).reshape(n, n)


def sinc_trend(signals, dt: float, T_c: float, M: int | None = None) -> np.ndarray:
    """Low-frequency trend of each signal: sinc low-pass with cut-off period ``T_c``.

    Parameters
    ----------
    signals : array_like (n_signals, n_times) float, no NaN
    dt : float
        Sampling interval (time units).
    T_c : float
        Cut-off period (same units as ``dt``); periods longer than ``T_c`` form the trend.
        Must be at least ``2 * dt``.
    M : int, optional
        Filter order (even); default ``min(n_times - 1, 2000)`` as pyBOAT.

    Returns
    -------
    trend : ndarray (n_signals, n_times)
        Same as ``pyboat.sinc_smooth`` row by row (boundaries reflected).
    """
    x = _as_signals(signals)
    if np.isnan(x).any():
        raise InputError("sinc_trend needs signals without NaN; fill gaps first (see wavelet())")
    dt = _check_dt(dt)
    T_c = float(T_c)
    if not (np.isfinite(T_c) and T_c >= 2 * dt):
        raise InputError(f"cut-off period T_c must be >= 2*dt = {2 * dt:g}; got {T_c!r}")
    n = x.shape[1]
    M = _sinc_order(n, M)
    w = sinc_filter(M, dt / T_c)
    w = w / w.sum()
    if n <= 3000:
        return x @ _smoothing_matrix(w, n)
    from scipy.signal import oaconvolve

    L = w.size
    s = np.concatenate([x[:, L - 1:0:-1], x, x[:, -1:-L:-1]], axis=1)
    y = oaconvolve(s, w[None, :], mode="valid", axes=1)
    h = (L - 1) // 2
    return y[:, h:y.shape[1] - h]


def sinc_detrend(signals, dt: float, T_c: float | None = None, M: int | None = None) -> np.ndarray:
    """Signals minus their sinc trend (:func:`sinc_trend`).

    ``T_c=None`` uses the imaging duration ``n_times * dt`` as cut-off, as in the paper's
    Methods ("detrending period taken to be the imaging duration").
    """
    x = _as_signals(signals)
    if T_c is None:
        T_c = x.shape[1] * _check_dt(dt)
    return x - sinc_trend(x, dt, T_c, M)


def amplitude_envelope(signals, dt: float, window_size: float) -> np.ndarray:
    """Sliding-window (max - min) / 2 amplitude envelope, Savitzky-Golay smoothed (order 3).

    ``window_size`` is in time units; it is capped at ``(n_times - 1) * dt`` and converted
    to an odd number of samples as pyBOAT's ``sliding_window_amplitude`` does. Windows are
    truncated at the signal ends.
    """
    from scipy.ndimage import maximum_filter1d, minimum_filter1d
    from scipy.signal import savgol_filter

    x = _as_signals(signals)
    dt = _check_dt(dt)
    n = x.shape[1]
    window_size = float(window_size)
    if not (np.isfinite(window_size) and window_size > 0):
        raise InputError(f"amplitude window_size must be a positive time; got {window_size!r}")
    window_size = min(window_size, (n - 1) * dt)
    ws = int(window_size / dt)
    if ws % 2 != 1:
        ws += 1
    if ws <= 3:
        raise InputError(f"amplitude window of {ws} samples is too short for order-3 smoothing; "
                         f"use a window_size of at least {5 * dt:g}")
    if ws > n:
        ws -= 2
    amp = (maximum_filter1d(x, ws, axis=1, mode="nearest")
           - minimum_filter1d(x, ws, axis=1, mode="nearest")) / 2
    return savgol_filter(amp, window_length=ws, polyorder=3, axis=1)


def normalize_amplitude(signals, dt: float, window_size: float):
    """Divide each signal by its amplitude envelope (pyBOAT's ``normalize_with_envelope``).

    The envelope is estimated from the mean-subtracted signal; the signal itself is divided
    as given (pyBOAT's convention; detrend first). Returns ``(normalised, bad)`` where
    ``bad`` (bool, same shape) marks samples whose smoothed envelope is not positive (a
    constant stretch, or Savitzky-Golay undershoot); they are set to 0 there.
    """
    x = _as_signals(signals)
    env = amplitude_envelope(x - x.mean(axis=1, keepdims=True), dt, window_size)
    bad = ~(env > 0)
    out = np.zeros_like(x)
    np.divide(x, env, out=out, where=~bad)
    return out, bad


# --------------------------------------------------------------------------- transform

def scales_from_periods(periods, dt: float, omega0: float = OMEGA0) -> np.ndarray:
    """Morlet scales in samples for ``periods`` (pyBOAT / Torrence & Compo conversion)."""
    return (omega0 + np.sqrt(2 + omega0 ** 2)) * np.asarray(periods, float) * (1.0 / dt) / (4 * np.pi)


def coi_slope(omega0: float = OMEGA0) -> float:
    """Slope of the Morlet cone of influence in the (time, period) plane."""
    return 4 * np.pi / (np.sqrt(2) * (omega0 + np.sqrt(2 + omega0 ** 2)))


def cone_of_influence(n_times: int, dt: float) -> np.ndarray:
    """Largest period not affected by the signal edges at each time, ``(n_times,)``.

    pyBOAT's branches: ``m * t`` on the first ``n_times // 2`` samples, ``m * (t_end - t)``
    on the rest.
    """
    t = np.arange(n_times) * dt
    h = int(n_times / 2)
    m = coi_slope()
    return np.r_[m * t[:h], -m * (t[h:] - t[-1])]


@dataclass(frozen=True)
class _KernelGroup:
    index: np.ndarray      # period indices in this group (contiguous)
    nfft: int
    spectra: np.ndarray    # (n_group, nfft) complex: FFT of the circularly shifted kernels


def _fft_size(m: int) -> int:
    """Smallest 2^a 3^b 5^c >= m with c <= 1: the lengths pocketfft is fastest at (and few
    distinct sizes, so few batches)."""
    best = 1 << max(0, int(np.ceil(np.log2(max(m, 1)))))
    p5 = 1
    while p5 <= 5:
        p3 = p5
        while p3 < best:
            v = p3
            while v < m:
                v *= 2
            best = min(best, v)
            p3 *= 3
        p5 *= 5
    return best


def _morlet_lengths(periods: np.ndarray, dt: float, n: int):
    """Scales, clipped support lengths ``L`` and 'same'-mode offsets of the sampled wavelets."""
    scales = scales_from_periods(periods, dt)
    lengths = np.empty(scales.size, dtype=np.int64)
    for k, s in enumerate(scales):
        # same floating-point operations as pyBOAT so the clipping length is identical
        y0 = 1 / np.sqrt(s) * np.pi ** (-0.25) * np.exp(-0.5 * (0 / s) ** 2)
        a = np.pi ** (-0.25) * 1 / np.sqrt(s)
        x_max = int(s * np.sqrt(-2 * np.log((y0 / _PEAK_FRACTION) / a)))
        lengths[k] = n if 2 * x_max > n else 2 * x_max
    offs = (lengths - 1) // 2                 # numpy 'same' mode keeps full[off:off + n]
    return scales, lengths, offs


def _morlet_samples(scales: np.ndarray, L: int, n: int) -> np.ndarray:
    """(len(scales), L) sampled wavelets of support length L on pyBOAT's grid."""
    s = scales[:, None]
    # pyBOAT: full support arange(-n/2, n/2) (half-integers for odd n), else
    # arange(-x_max, x_max); both coincide when 2 * x_max == n
    vec = (np.arange(-n / 2, n / 2) if L == n else np.arange(-(L // 2), L // 2))[None, :]
    return 1 / np.sqrt(s) * (np.pi ** (-0.25) * np.exp(OMEGA0 * 1j * vec / s)
                             * np.exp(-0.5 * (vec / s) ** 2))


#: built kernels (FFT spectra or direct matrices) kept for repeated calls with the same
#: (n, periods, dt): a few entries, none above _CACHE_MAX_BYTES
_KERNEL_CACHE: dict = {}
_CACHE_ENTRIES = 4
_CACHE_MAX_BYTES = 64 * 2**20


def _cached(kind: str, periods: np.ndarray, dt: float, n: int, build):
    """``build(periods, dt, n)``, memoised on (kind, n, dt, periods) in :data:`_KERNEL_CACHE`.

    The cached arrays are read-only; :func:`clear_kernel_cache` empties the cache.
    """
    key = (kind, int(n), float(dt), periods.tobytes())
    hit = _KERNEL_CACHE.pop(key, None)
    if hit is None:
        hit = build(periods, dt, n)
        arrays = [g.spectra for g in hit] if isinstance(hit, list) else [hit]
        if sum(a.nbytes for a in arrays) > _CACHE_MAX_BYTES:
            return hit
        for a in arrays:
            a.flags.writeable = False
    _KERNEL_CACHE[key] = hit                  # most recently used last
    while len(_KERNEL_CACHE) > _CACHE_ENTRIES:
        del _KERNEL_CACHE[next(iter(_KERNEL_CACHE))]
    return hit


def clear_kernel_cache() -> None:
    """Forget the Morlet kernels built by earlier calls (benchmarks time cold calls)."""
    _KERNEL_CACHE.clear()


def _morlet_kernels(periods: np.ndarray, dt: float, n: int) -> list[_KernelGroup]:
    """Sampled, clipped Morlet wavelets on pyBOAT's grid, FFT'd in groups of equal size."""
    scales, lengths, offs = _morlet_lengths(periods, dt, n)
    nffts = np.array([_fft_size(int(v)) for v in n + lengths - 1 - offs])
    groups = []
    i = 0
    while i < scales.size:
        j = i
        # periods sharing an FFT size form one batch (sizes grow with the period)
        while j + 1 < scales.size and nffts[j + 1] == nffts[i]:
            j += 1
        nfft = int(nffts[i])
        spectra = np.zeros((j - i + 1, nfft), dtype=complex)
        for L in np.unique(lengths[i:j + 1]):
            rr = np.flatnonzero(lengths[i:j + 1] == L)
            w = _morlet_samples(scales[i + rr], int(L), n)
            pos = (np.arange(L) - (L - 1) // 2) % nfft
            spectra[rr[:, None], pos[None, :]] = w
        groups.append(_KernelGroup(np.arange(i, j + 1), nfft, sfft.fft(spectra, axis=1)))
        i = j + 1
    return groups


def _direct_matrix(periods: np.ndarray, dt: float, n: int) -> np.ndarray:
    """The whole transform of length-n signals as one real (n, 2 n_periods n) matrix.

    ``W[s, p, t] = Σ_u x[s, u] w_p[t + off_p - u]`` (the 'same' linear convolution, terms
    outside the support ``0 <= t + off_p - u < L_p`` are zero): column ``2 (p n + t)`` holds
    the real part and the next one the imaginary part of that coefficient, so ``x @ K``
    viewed as complex is the (n_signals, n_periods, n) transform. Row ``u`` of period p is a
    window of the zero-padded samples (the offset depends on the support length only), so
    each distinct length is one strided gather.
    """
    from numpy.lib.stride_tricks import sliding_window_view

    scales, lengths, offs = _morlet_lengths(periods, dt, n)
    K = np.empty((n, periods.size, n), dtype=complex)
    u = np.arange(n)
    for L in np.unique(lengths):
        rr = np.flatnonzero(lengths == L)
        L = int(L)
        # wpad[q, n + i] = w_q[i]: zeros cover every index outside the support
        wpad = np.zeros((rr.size, 2 * n + L), dtype=complex)
        wpad[:, n:n + L] = _morlet_samples(scales[rr], L, n)
        win = sliding_window_view(wpad, n, axis=1)          # win[q, a, t] = wpad[q, a + t]
        sel = win[:, n + (L - 1) // 2 - u]                   # (len(rr), n_u, n_t)
        if rr[-1] - rr[0] + 1 == rr.size:
            K[:, rr[0]:rr[-1] + 1, :] = sel.transpose(1, 0, 2)
        else:
            K[:, rr, :] = sel.transpose(1, 0, 2)
    return K.reshape(n, -1).view(np.float64)


@numba.njit(cache=True, fastmath=_FASTMATH, nogil=True, inline="always")
def _pw(w, iv):  # pragma: no cover - compiled
    return (w.real * w.real + w.imag * w.imag) * iv


@numba.njit(cache=True, fastmath=_FASTMATH, nogil=True)
def _fold_kernel(y, n, inv_var, p0, masked, t_lo, t_hi, keep, mod,
                 best, idx, z, nb, last, spec, spec_out):  # pragma: no cover - compiled
    """Fold one block of period rows into the running ridge and spectra.

    ``y`` (c, g, >= n) holds the complex transform of periods ``p0 .. p0 + g - 1``; blocks
    arrive in ascending period order. Power is ``|y|² * inv_var``. Per period row: the mean
    power over unmasked times (``spec``) and over the unmasked times [t_lo, t_hi) outside
    the cone of influence (``spec_out``), and the running first maximum over periods per
    time (``best``, ``idx``), written branch-free so the row loop vectorises. With ``keep``
    the power is also stored in ``mod[:, p0 + j]`` (NaN where masked).

    After the rows, one pass over the times whose maximum moved into this block reads the
    transform ``z`` there and the power of its period neighbours (``nb[:, 0]``, ``nb[:, 2]``;
    ``last`` carries the previous block's last row, and a maximum on a block's last row gets
    its upper neighbour from the next block's first row). Same readout as the reference
    kernel that updated the neighbours on every row (``epitool._reference.wavelets``).
    """
    c, g, _ = y.shape
    for s in range(c):
        iv = inv_var[s]
        any_mask = False
        for t in range(n):
            any_mask |= masked[s, t]
        bs = best[s]
        ix = idx[s]
        for j in range(g):
            p = p0 + j
            yr = y[s, j]
            lo = t_lo[p]
            hi = t_hi[p]
            acc = 0.0
            acc_o = 0.0
            if not any_mask:
                for t in range(n):
                    v = _pw(yr[t], iv)
                    acc += v
                    acc_o += v if (t >= lo) & (t < hi) else 0.0
                    b = bs[t]
                    up = v > b
                    bs[t] = v if up else b
                    ix[t] = p if up else ix[t]
                if keep:
                    for t in range(n):
                        mod[s, p, t] = _pw(yr[t], iv)
                cnt = n
                cnt_o = hi - lo
            else:
                cnt = 0
                cnt_o = 0
                for t in range(n):
                    if masked[s, t]:
                        if keep:
                            mod[s, p, t] = np.nan
                        continue
                    v = _pw(yr[t], iv)
                    if keep:
                        mod[s, p, t] = v
                    acc += v
                    cnt += 1
                    if t >= lo and t < hi:
                        acc_o += v
                        cnt_o += 1
                    if v > bs[t]:
                        bs[t] = v
                        ix[t] = p
            spec[s, p] = acc / cnt if cnt > 0 else np.nan
            spec_out[s, p] = acc_o / cnt_o if cnt_o > 0 else np.nan
        for t in range(n):
            i = ix[t]
            if i >= p0:
                jj = i - p0
                z[s, t] = y[s, jj, t]
                nb[s, 1, t] = bs[t]
                if jj > 0:
                    nb[s, 0, t] = _pw(y[s, jj - 1, t], iv)
                elif i > 0:
                    nb[s, 0, t] = last[s, t]
                else:
                    nb[s, 0, t] = bs[t]
                nb[s, 2, t] = _pw(y[s, jj + 1, t], iv) if jj + 1 < g else bs[t]
            elif p0 > 0 and i == p0 - 1:
                # the maximum is the previous block's last row: this block's first row is
                # its upper neighbour
                nb[s, 2, t] = _pw(y[s, 0, t], iv)
            last[s, t] = _pw(y[s, g - 1, t], iv)


def _coi_intervals(periods: np.ndarray, n: int, dt: float):
    """Times [t_lo, t_hi) outside the cone of influence for each period (an interval,
    since the cone is a tent)."""
    outside = cone_of_influence(n, dt)[None, :] > periods[:, None]
    any_ = outside.any(axis=1)
    t_lo = np.where(any_, np.argmax(outside, axis=1), 0)
    t_hi = np.where(any_, n - np.argmax(outside[:, ::-1], axis=1), 0)
    return t_lo.astype(np.int64), t_hi.astype(np.int64)


# --------------------------------------------------------------------------- results

@dataclass(frozen=True)
class Ridge:
    """Ridge readout: one value per signal and time point (NaN where masked/constant).

    Attributes
    ----------
    time : ndarray (n_times,)
    period, power, amplitude, phase : ndarray (n_signals, n_times) float
        Instantaneous period (time units), power (normalised by signal variance; white
        noise has mean 1), amplitude estimate (signal units, Lilly 2010 scaling as pyBOAT)
        and phase in [0, 2π).
    index : ndarray (n_signals, n_times) int
        Period-grid index of the maximum (-1 where masked).
    in_coi : ndarray (n_signals, n_times) bool
        True where the ridge lies inside the cone of influence (edge-affected).
    """

    time: np.ndarray
    period: np.ndarray
    power: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    index: np.ndarray
    in_coi: np.ndarray
    signal_ids: np.ndarray

    def to_frame(self, signal_column: str = "signal", dropna: bool = True) -> pd.DataFrame:
        """Tidy table: ``signal, frame, time, period, power, amplitude, phase, in_coi``."""
        ns, nt = self.period.shape
        df = pd.DataFrame({
            signal_column: np.repeat(self.signal_ids, nt),
            C.FRAME: np.tile(np.arange(nt), ns),
            C.TIME: np.tile(self.time, ns),
            C.PERIOD: self.period.ravel(),
            C.POWER: self.power.ravel(),
            C.AMPLITUDE: self.amplitude.ravel(),
            C.PHASE: self.phase.ravel(),
            C.IN_COI: self.in_coi.ravel(),
        })
        if dropna:
            df = df[np.isfinite(df[C.POWER].to_numpy())].reset_index(drop=True)
        return df


@dataclass(frozen=True)
class WaveletResult:
    """Batched Morlet wavelet analysis of ``n_signals`` signals (see :func:`wavelet`).

    Attributes
    ----------
    periods : ndarray (n_periods,)
    dt : float
    signal : ndarray (n_signals, n_times)
        The analysed signal: gaps filled, detrended (if ``T_c``), amplitude-normalised (if
        ``window_size``); NaN where ``masked``.
    trend : ndarray (n_signals, n_times) or None
        The sinc trend removed (None without ``T_c``).
    modulus : ndarray (n_signals, n_periods, n_times) or None
        Wavelet power ``|W|² / var(signal)``; NaN for constant signals and masked times.
        None with ``keep_modulus=False``.
    transform : complex ndarray (n_signals, n_periods, n_times) or None
        The complex transform (only with ``keep_transform=True``).
    variance : ndarray (n_signals,)
        Variance of the analysed signal (the power normalisation).
    constant : ndarray (n_signals,) bool
        Zero-variance signals: all powers NaN.
    masked : ndarray (n_signals, n_times) bool
        No usable data: before the first / after the last valid sample, or inside a gap
        longer than ``max_gap``.
    filled : ndarray (n_signals, n_times) bool
        Samples linearly interpolated across short gaps.
    spectrum : ndarray (n_signals, n_periods)
        Time-averaged wavelet power (pyBOAT's "Fourier estimate").
    T_c, window_size : float or None
    """

    periods: np.ndarray
    dt: float
    signal: np.ndarray
    trend: np.ndarray | None
    modulus: np.ndarray | None
    transform: np.ndarray | None
    variance: np.ndarray
    constant: np.ndarray
    masked: np.ndarray
    filled: np.ndarray
    spectrum: np.ndarray
    ridge_index: np.ndarray
    ridge_z: np.ndarray
    ridge_nb: np.ndarray = field(repr=False)   # (n_signals, 3, n_times) power at idx-1, idx, idx+1
    spectrum_outside_coi: np.ndarray = field(repr=False)
    T_c: float | None = None
    window_size: float | None = None
    signal_ids: np.ndarray | None = None
    span: np.ndarray | None = field(default=None, repr=False)   # (n_signals, 2) first, last valid

    @property
    def n_signals(self) -> int:
        return self.signal.shape[0]

    @property
    def n_times(self) -> int:
        return self.signal.shape[1]

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.n_times) * self.dt

    @property
    def coi(self) -> np.ndarray:
        """Largest edge-unaffected period per time point ``(n_times,)``."""
        return cone_of_influence(self.n_times, self.dt)

    def signal_coi(self) -> np.ndarray:
        """Cone of influence of each signal on its own valid span, ``(n_signals, n_times)``
        (NaN outside the span): signals with leading/trailing NaN have their own edges."""
        out = np.tile(self.coi, (self.n_signals, 1))
        if self.span is None:
            return out
        for (lo, hi) in {tuple(v) for v in self.span.tolist()}:
            rows = np.flatnonzero((self.span[:, 0] == lo) & (self.span[:, 1] == hi))
            if lo < 0:
                out[rows] = np.nan
                continue
            out[rows] = np.nan
            out[rows, lo:hi + 1] = cone_of_influence(hi - lo + 1, self.dt)
        return out

    @property
    def coi_mask(self) -> np.ndarray:
        """``(n_periods, n_times)`` bool, True inside the cone of influence (edge effects),
        for signals covering every time point (see :meth:`signal_coi` otherwise)."""
        return self.periods[:, None] >= self.coi[None, :]

    def ridge(self, interpolate: bool = False, power_thresh: float = 0.0) -> Ridge:
        """Maximum-power ridge per time point.

        Parameters
        ----------
        interpolate : bool
            Refine the period by the vertex of a parabola through the log-power at the
            maximum and its two grid neighbours (period axis); the power is the parabola's
            maximum. For a Morlet the log-power of a sine is close to a parabola in the
            period, so this removes most of the grid error. At the grid ends, and when the
            neighbours are not both lower, the grid value is kept. The phase is always read
            at the grid maximum.
        power_thresh : float
            Ridge points with power not above it are NaN (pyBOAT drops them).
        """
        idx = self.ridge_index
        valid = idx >= 0
        ii = np.where(valid, idx, 0)
        period = np.where(valid, self.periods[ii], np.nan)
        power = np.where(valid, self.ridge_nb[:, 1, :], np.nan)
        if interpolate and self.periods.size >= 3:
            period, power = _parabolic_refine(self.periods, ii, self.ridge_nb, valid, period, power)
        keep = valid & (power > power_thresh)
        period = np.where(keep, period, np.nan)
        power = np.where(keep, power, np.nan)
        std = np.sqrt(self.variance)[:, None]
        with np.errstate(invalid="ignore"):
            scales = scales_from_periods(np.where(keep, period, 1.0), self.dt)
            amplitude = np.where(keep, np.sqrt(np.where(keep, power, 0.0)) * (
                1 / np.sqrt(scales) * np.pi ** -0.25 * std * np.sqrt(2)), np.nan)
        phase = np.where(keep, np.angle(self.ridge_z) % (2 * np.pi), np.nan)
        with np.errstate(invalid="ignore"):
            in_coi = keep & ~(period < self.signal_coi())
        return Ridge(self.time, period, power, amplitude, phase,
                     np.where(keep, idx, -1), in_coi, self._ids())

    def _ids(self) -> np.ndarray:
        return np.arange(self.n_signals) if self.signal_ids is None else np.asarray(self.signal_ids)

    def averaged_spectrum(self, exclude_coi: bool = False) -> np.ndarray:
        """Time-averaged power ``(n_signals, n_periods)``; optionally only outside the COI."""
        return self.spectrum_outside_coi if exclude_coi else self.spectrum

    def dominant_period(self, exclude_coi: bool = False, interpolate: bool = True) -> np.ndarray:
        """Period of the maximum of the time-averaged spectrum, per signal ``(n_signals,)``.

        With ``interpolate`` the maximum is refined by a parabola through the log-power
        (as :meth:`ridge`). NaN for constant or fully masked signals.
        """
        return _spectrum_peak(self.periods, self.averaged_spectrum(exclude_coi), interpolate)

    def mean_power(self, exclude_coi: bool = False, power_thresh: float = 0.0) -> np.ndarray:
        """Ridge power summed over time / number of (unmasked) time points, per signal.

        pyBOAT's "rhythmicity" (``average_power_distribution``): the average is over the
        signal length, not the ridge length, so short strong ridges are penalised.
        """
        r = self.ridge(power_thresh=power_thresh)
        p = r.power
        if exclude_coi:
            p = np.where(r.in_coi, np.nan, p)
        n_valid = (~self.masked).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.nansum(p, axis=1) / n_valid
        out[self.constant | (n_valid == 0)] = np.nan
        return out

    def ar1_alpha(self) -> np.ndarray:
        """Lag-1 autocorrelation of each analysed signal (AR(1) background), ``(n_signals,)``."""
        return _lag1(self.signal, self.masked)

    def significance(self, noise: str = "white", confidence: float = 0.95,
                     alpha=None) -> np.ndarray:
        """Points of the spectrum whose power exceeds the noise model's quantile.

        A point is significant when ``power / background > chi2_2(confidence) / 2``
        (Torrence & Compo; pyBOAT's ``get_significant_regions`` with its rounded 5.99).

        Parameters
        ----------
        noise : {"white", "ar1"}
            White noise (background 1) or AR(1) with ``alpha`` per signal (default: the
            lag-1 autocorrelation of each analysed signal, clipped to [-0.99, 0.99]).
        confidence : float in (0, 1)

        Returns
        -------
        ndarray bool (n_signals, n_periods, n_times); False where the power is NaN.
        """
        from scipy.stats import chi2

        if self.modulus is None:
            raise InputError("significance needs the modulus; rerun wavelet(..., keep_modulus=True)")
        if not 0 < confidence < 1:
            raise InputError(f"confidence must be in (0, 1); got {confidence!r}")
        bg = self.background(noise, alpha)
        level = chi2.ppf(confidence, 2) / 2
        with np.errstate(invalid="ignore"):
            return self.modulus / bg[:, :, None] > level

    def background(self, noise: str = "white", alpha=None) -> np.ndarray:
        """Noise power spectrum ``(n_signals, n_periods)`` in the units of the modulus."""
        if noise == "white":
            return np.ones((self.n_signals, self.periods.size))
        if noise == "ar1":
            a = self.ar1_alpha() if alpha is None else np.broadcast_to(
                np.asarray(alpha, float), (self.n_signals,))
            a = np.clip(np.nan_to_num(a, nan=0.0), -0.99, 0.99)
            return ar1_spectrum(a[:, None], self.periods[None, :], self.dt)
        raise InputError(f"noise must be 'white' or 'ar1'; got {noise!r}")

    def to_frame(self, interpolate: bool = False, signal_column: str = "signal") -> pd.DataFrame:
        """The ridge readout as a tidy table (see :meth:`Ridge.to_frame`)."""
        return self.ridge(interpolate=interpolate).to_frame(signal_column)

    def spectra_frame(self, signal_column: str = "signal") -> pd.DataFrame:
        """Time-averaged spectra as a tidy table: ``signal, period, power, power_outside_coi``."""
        ns, npd = self.spectrum.shape
        return pd.DataFrame({
            signal_column: np.repeat(self._ids(), npd),
            C.PERIOD: np.tile(self.periods, ns),
            C.POWER: self.spectrum.ravel(),
            "power_outside_coi": self.spectrum_outside_coi.ravel(),
        })


def _parabolic_refine(periods, ii, nb, valid, period, power):
    n_p = periods.size
    inner = valid & (ii > 0) & (ii < n_p - 1)
    j = np.clip(ii, 1, n_p - 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        lp = np.log(nb)
        ok = inner & np.isfinite(lp).all(axis=1) & (lp[:, 0, :] <= lp[:, 1, :]) & (lp[:, 2, :] <= lp[:, 1, :])
        x0, x1, x2 = periods[j - 1], periods[j], periods[j + 1]
        y0, y1, y2 = lp[:, 0, :], lp[:, 1, :], lp[:, 2, :]
        xv, yv = _vertex(x0, x1, x2, y0, y1, y2)
        ok &= np.isfinite(xv) & (xv >= x0) & (xv <= x2)
    period = np.where(ok, xv, period)
    with np.errstate(over="ignore", invalid="ignore"):
        power = np.where(ok, np.exp(np.where(ok, yv, 0.0)), power)
    return period, power


def _vertex(x0, x1, x2, y0, y1, y2):
    """Vertex (x, y) of the parabola through three points (any spacing)."""
    d01 = (y1 - y0) / (x1 - x0)
    d12 = (y2 - y1) / (x2 - x1)
    a = (d12 - d01) / (x2 - x0)                 # second divided difference
    b = d01 - a * (x0 + x1)
    with np.errstate(divide="ignore", invalid="ignore"):
        xv = np.where(a < 0, -b / (2 * a), np.nan)
    yv = y1 + d01 * (xv - x1) + a * (xv - x0) * (xv - x1)
    return xv, yv


def _spectrum_peak(periods, spec, interpolate):
    ok = np.isfinite(spec).any(axis=1)
    filled = np.where(np.isfinite(spec), spec, -np.inf)
    ii = np.argmax(filled, axis=1)
    per = np.where(ok, periods[ii], np.nan)
    if interpolate and periods.size >= 3:
        j = np.clip(ii, 1, periods.size - 2)
        rows = np.arange(spec.shape[0])
        nb = np.stack([filled[rows, j - 1], filled[rows, j], filled[rows, j + 1]], axis=1)
        inner = ok & (ii > 0) & (ii < periods.size - 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            lp = np.log(nb)
            good = inner & np.isfinite(lp).all(axis=1)
            xv, _ = _vertex(periods[j - 1], periods[j], periods[j + 1], lp[:, 0], lp[:, 1], lp[:, 2])
            good &= np.isfinite(xv) & (xv >= periods[j - 1]) & (xv <= periods[j + 1])
        per = np.where(good, xv, per)
    return per


def _lag1(x, masked):
    x = np.where(masked, np.nan, x)
    x = x - np.nanmean(x, axis=1, keepdims=True) if x.size else x
    num = np.nansum(x[:, 1:] * x[:, :-1], axis=1)
    den = np.nansum(x * x, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def ar1_spectrum(alpha, periods, dt: float):
    """AR(1) power spectrum normalised to unit variance at ``periods`` (pyBOAT's formula)."""
    alpha = np.asarray(alpha, float)
    return (1 - alpha ** 2) / (1 + alpha ** 2 - 2 * alpha * np.cos(2 * np.pi * dt / np.asarray(periods)))


# --------------------------------------------------------------------------- gaps

def _runs(mask_row: np.ndarray):
    """(start, stop) of runs of True in a 1-d bool array."""
    d = np.diff(np.r_[0, mask_row.astype(np.int8), 0])
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def fill_gaps(signals, max_gap: int = 3):
    """Linearly interpolate NaN gaps; report what was filled and what is masked.

    Leading and trailing NaNs are not data: they are ``masked`` and the signal is analysed
    on its valid span only (as pyBOAT does). Interior gaps of up to ``max_gap`` samples are
    interpolated (``filled``). Longer interior gaps are interpolated too, so the transform
    can run, but their samples are ``masked``: every output there is NaN.

    Returns
    -------
    x : ndarray (n_signals, n_times), NaN only outside the valid span
    filled, masked : ndarray bool (n_signals, n_times)
    """
    x = np.array(_as_signals(signals), dtype=float)
    nan = np.isnan(x)
    filled = np.zeros_like(nan)
    masked = np.zeros_like(nan)
    for s in np.flatnonzero(nan.any(axis=1)):
        row = nan[s]
        good = np.flatnonzero(~row)
        if good.size == 0:
            masked[s] = True
            continue
        lo, hi = good[0], good[-1]
        masked[s, :lo] = True
        masked[s, hi + 1:] = True
        inner = row.copy()
        inner[:lo] = False
        inner[hi + 1:] = False
        if inner.any():
            t = np.flatnonzero(inner)
            x[s, t] = np.interp(t, good, x[s, good])
            for a, b in zip(*_runs(inner)):
                if b - a > max_gap:
                    masked[s, a:b] = True
                else:
                    filled[s, a:b] = True
    return x, filled, masked


# --------------------------------------------------------------------------- main entry

def wavelet(signals, dt: float, periods, T_c: float | None = None, *,
            window_size: float | None = None, M: int | None = None, max_gap: int = 3,
            keep_modulus: bool = True, keep_transform: bool = False,
            signal_ids=None, workers: int | None = None) -> WaveletResult:
    """Morlet wavelet spectra of many signals at once, with pyBOAT's conventions.

    Parameters
    ----------
    signals : array_like (n_signals, n_times) or (n_times,) float
        Equally sampled signals (e.g. :func:`epitool.grid_signals` tiles). NaN = missing.
    dt : float
        Sampling interval (e.g. minutes per frame).
    periods : array_like (n_periods,) or str ``"start:stop:count"``
        Strictly increasing periods (units of ``dt``), all >= the Nyquist limit ``2 * dt``
        (else :class:`InputError`).
    T_c : float, optional
        Sinc-detrend with this cut-off period first (as ``WAnalyzer.compute_spectrum``);
        ``None`` = no detrending. Use ``n_times * dt`` for the paper's choice (the duration).
    window_size : float, optional
        Amplitude normalisation window (time units), applied after detrending.
    M : int, optional
        Sinc filter order (default as pyBOAT).
    max_gap : int
        Longest interior NaN run (samples) that is interpolated and kept; longer runs are
        interpolated for the transform but masked in every output.
    keep_modulus, keep_transform : bool
        Store the ``(n_signals, n_periods, n_times)`` power (default) and/or complex
        transform. Without the modulus only ridge, spectra and dominant periods are kept
        (memory ~n_periods times smaller).
    signal_ids : sequence, optional
        Identifiers carried into tables (default 0..n-1).
    workers : int, optional
        Threads: chunks of signals are transformed in parallel (each chunk's FFTs and
        compiled passes release the GIL). Default ``numba.get_num_threads()`` (all cores,
        or ``NUMBA_NUM_THREADS``). The results do not depend on it: every chunk is computed
        by the same operations whichever thread runs it.

    Returns
    -------
    WaveletResult

    Notes
    -----
    Signals with different valid spans (leading/trailing NaN) are analysed on their own
    span, grouped by span, exactly as pyBOAT analyses each trimmed signal. A signal whose
    analysed variance is zero (up to round-off, :data:`CONSTANT_RTOL`) is flagged
    ``constant``; its power is NaN and an :class:`EpitoolWarning` is issued.
    """
    x_raw = _as_signals(signals)
    dt = _check_dt(dt)
    ns, nt = x_raw.shape
    p = _check_periods(periods, dt, nt)
    if signal_ids is not None and len(signal_ids) != ns:
        raise InputError(f"signal_ids has {len(signal_ids)} entries for {ns} signals")
    if T_c is not None:
        T_c = float(T_c)
        if not (np.isfinite(T_c) and T_c >= 2 * dt):
            raise InputError(f"cut-off period T_c must be >= 2*dt = {2 * dt:g}; got {T_c!r}")
    x, filled, masked = fill_gaps(x_raw, max_gap)
    n_p = p.size

    signal = np.full((ns, nt), np.nan)
    trend = np.full((ns, nt), np.nan) if T_c is not None else None
    # NaN wherever nothing is written; filling first also faults the pages in with one
    # bulk pass, cheaper than faulting them one by one from the transform's writes
    modulus = np.full((ns, n_p, nt), np.nan) if keep_modulus else None
    transform = np.full((ns, n_p, nt), np.nan + 0j) if keep_transform else None
    variance = np.full(ns, np.nan)
    constant = np.zeros(ns, dtype=bool)
    spectrum = np.full((ns, n_p), np.nan)
    spectrum_out = np.full((ns, n_p), np.nan)
    ridge_index = np.full((ns, nt), -1, dtype=np.intp)
    ridge_z = np.full((ns, nt), np.nan + 0j)
    ridge_nb = np.full((ns, 3, nt), np.nan)

    valid_any = ~np.isnan(x)
    has = valid_any.any(axis=1)
    first = np.where(has, np.argmax(valid_any, axis=1), -1)
    last = np.where(has, nt - 1 - np.argmax(valid_any[:, ::-1], axis=1), -1)
    spans = {}
    for s in np.flatnonzero(has):
        spans.setdefault((int(first[s]), int(last[s])), []).append(s)

    short = np.flatnonzero(~has).tolist()
    for (lo, hi), members in spans.items():
        members = np.asarray(members)
        n = hi - lo + 1
        if n < 4:
            short.extend(members.tolist())
            masked[members, lo:hi + 1] = True
            continue
        xs = x[members, lo:hi + 1]
        if T_c is not None:
            tr = sinc_trend(xs, dt, T_c, M)
            trend[members, lo:hi + 1] = tr
            xs = xs - tr
        if window_size is not None:
            xs, bad = normalize_amplitude(xs, dt, window_size)
            masked[members, lo:hi + 1] |= bad
        scale = np.max(np.abs(x[members, lo:hi + 1]), axis=1)
        xm = xs - xs.mean(axis=1, keepdims=True)
        var = np.var(xm, axis=1)
        const = ~(np.sqrt(var) > CONSTANT_RTOL * scale) | ~(var > 0)
        signal[members, lo:hi + 1] = xs
        variance[members] = np.where(const, 0.0, var)
        constant[members] = const
        live = members[~const]
        if live.size == 0:
            continue
        xm = xm[~const]
        var = var[~const]
        _transform_group(xm, var, p, dt, workers, live, lo, hi, nt,
                         modulus, transform, spectrum, spectrum_out,
                         ridge_index, ridge_z, ridge_nb, masked, keep_modulus)
    if short:
        warnings.warn(f"{len(short)} signal(s) have fewer than 4 valid samples; their outputs are NaN",
                      EpitoolWarning, stacklevel=2)
    if constant.any():
        warnings.warn(f"{int(constant.sum())} signal(s) are constant (zero variance after "
                      "preprocessing); their wavelet power is NaN and they are flagged "
                      "in WaveletResult.constant", EpitoolWarning, stacklevel=2)
    masked |= ~has[:, None]
    signal[masked] = np.nan
    return WaveletResult(p, dt, signal, trend, modulus, transform, variance, constant, masked,
                         filled, spectrum, ridge_index, ridge_z, ridge_nb, spectrum_out,
                         T_c, window_size, None if signal_ids is None else np.asarray(signal_ids),
                         np.stack([first, last], axis=1))


def _transform_group(xm, var, p, dt, workers, live, lo, hi, nt, modulus, transform,
                     spectrum, spectrum_out, ridge_index, ridge_z, ridge_nb, masked, keep_modulus):
    """Transform the live signals of one valid span [lo, hi] in cache-sized chunks.

    Signals of at most :data:`DIRECT_MAX_N` samples: direct convolution as one real matrix
    product per chunk (``x @ K``, :func:`_direct_matrix`), one BLAS thread per chunk (BLAS
    threads on top of ours, or on a busy machine, only contend for the same cores). Longer
    signals: per block of periods sharing an FFT size, product of the signal spectra with
    the kernel spectra and one batched inverse FFT in place. Either way one compiled pass
    (:func:`_fold_kernel`) folds each block into the running ridge and spectra (and the
    stored power). Chunks run on ``workers`` threads (default ``numba.get_num_threads()``);
    the chunking does not depend on it, so neither do the results.
    """
    n = hi - lo + 1
    n_p = p.size
    if n <= DIRECT_MAX_N:
        K = _cached("direct", p, dt, n, _direct_matrix)

        def fold(xc, c, scratch, st):
            y = np.matmul(xc, K, out=scratch[:c * n_p * n].view(np.float64).reshape(c, 2 * n_p * n))
            y = y.view(complex).reshape(c, n_p, n)
            st.fold(y, 0)

        return _run_transform(fold, n_p * n, _DIRECT_BYTES, True, xm, var, p, dt, workers,
                              live, lo, hi, nt, modulus, transform, spectrum, spectrum_out,
                              ridge_index, ridge_z, ridge_nb, masked, keep_modulus)
    groups = _cached("fft", p, dt, n, _morlet_kernels)
    blocks = []
    for g in groups:
        for k in range(0, g.index.size, _BLOCK_PERIODS):
            blocks.append((g, int(g.index[0]) + k, g.spectra[k:k + _BLOCK_PERIODS]))
    biggest = max(sp.size for _, _, sp in blocks)

    def fold(xc, c, scratch, st):
        xf, xf_n = None, -1
        for g, p0, sp in blocks:
            if g.nfft != xf_n:
                xf, xf_n = sfft.fft(xc, n=g.nfft, axis=1), g.nfft
            y = scratch[:c * sp.size].reshape(c, sp.shape[0], sp.shape[1])
            np.multiply(xf[:, None, :], sp[None], out=y)
            # in place for contiguous complex input; use the returned array regardless
            st.fold(sfft.ifft(y, axis=2, overwrite_x=True), p0)

    return _run_transform(fold, biggest, _BLOCK_BYTES, False, xm, var, p, dt, workers, live,
                          lo, hi, nt, modulus, transform, spectrum, spectrum_out, ridge_index,
                          ridge_z, ridge_nb, masked, keep_modulus)


class _ChunkState:
    """The running readout of one chunk of signals (rows ``rows`` of the outputs) and the
    fold of a block of transform rows into it."""

    def __init__(self, rows, n, n_p, iv, masked, t_lo, t_hi, mod, keep, transform, lo, hi):
        c = rows.size
        self.rows, self.n, self.iv, self.masked = rows, n, iv, masked
        self.t_lo, self.t_hi, self.mod, self.keep = t_lo, t_hi, mod, keep
        self.transform, self.lo, self.hi = transform, lo, hi
        self.best = np.full((c, n), -np.inf)
        self.idx = np.full((c, n), -1, dtype=np.int64)
        self.z = np.full((c, n), np.nan + 0j)
        self.nb = np.full((c, 3, n), np.nan)
        self.last = np.full((c, n), np.nan)
        self.spec = np.empty((c, n_p))
        self.spec_o = np.empty((c, n_p))

    def fold(self, y, p0):
        """Fold ``y`` (c, g, >= n), the transform of periods p0 .. p0 + g - 1."""
        _fold_kernel(y, self.n, self.iv, p0, self.masked, self.t_lo, self.t_hi, self.keep,
                     self.mod, self.best, self.idx, self.z, self.nb, self.last, self.spec,
                     self.spec_o)
        if self.transform is not None:
            self.transform[self.rows, p0:p0 + y.shape[1], self.lo:self.hi + 1] = y[:, :, :self.n]


def _run_transform(fold, scratch_per_signal, budget, one_blas, xm, var, p, dt, workers, live,
                   lo, hi, nt, modulus, transform, spectrum, spectrum_out, ridge_index, ridge_z,
                   ridge_nb, masked, keep_modulus):
    """The chunk loop shared by the direct and FFT paths.

    ``fold(x_chunk, c, scratch, state)`` transforms the ``c`` mean-free signals of a chunk
    and folds every block into ``state`` (a :class:`_ChunkState`); ``scratch`` is a complex
    buffer of ``chunk * scratch_per_signal`` elements, allocated once per thread. Chunks
    hold as many signals as fit ``budget`` bytes of scratch; they run on ``workers``
    threads and write disjoint rows of the outputs.
    """
    n = hi - lo + 1
    n_p = p.size
    t_lo, t_hi = _coi_intervals(p, n, dt)
    chunk = int(max(1, min(live.size, budget // (16 * scratch_per_signal))))
    full = lo == 0 and hi == nt - 1
    inv_var = 1.0 / var
    dummy = np.empty((1, 1, 1))
    if workers is None:
        workers = numba.get_num_threads()
    starts = list(range(0, live.size, chunk))
    threads = int(max(1, min(int(workers), len(starts))))
    local = threading.local()

    def one(a):
        scratch = getattr(local, "scratch", None)
        if scratch is None:
            scratch = local.scratch = np.empty(chunk * scratch_per_signal, dtype=complex)
        rows = live[a:a + chunk]
        c = rows.size
        contiguous = keep_modulus and full and rows[-1] - rows[0] + 1 == c
        if contiguous:
            mod = modulus[rows[0]:rows[-1] + 1]
        elif keep_modulus:
            mod = np.empty((c, n_p, n))
        else:
            mod = dummy
        st = _ChunkState(rows, n, n_p, inv_var[a:a + chunk],
                         np.ascontiguousarray(masked[rows, lo:hi + 1]), t_lo, t_hi, mod,
                         keep_modulus, transform, lo, hi)
        fold(xm[a:a + chunk], c, scratch, st)
        spectrum[rows] = st.spec
        spectrum_out[rows] = st.spec_o
        ridge_index[rows, lo:hi + 1] = st.idx
        ridge_z[rows, lo:hi + 1] = st.z
        ridge_nb[rows, :, lo:hi + 1] = st.nb
        if keep_modulus and not contiguous:
            modulus[rows, :, lo:hi + 1] = mod

    with _one_blas_thread(one_blas):
        _run_chunks(one, starts, threads)


def _run_chunks(one, starts, threads: int) -> None:
    """``one(start)`` for every chunk start, on ``threads`` threads (chunks write disjoint rows
    of the outputs, so the order does not matter and results equal the serial loop)."""
    if threads == 1:
        for a in starts:
            one(a)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(one, starts))


_BLAS_CONTROLLER = []


def _one_blas_thread(active: bool):
    """Context: BLAS on one thread while our own threads run (no-op without threadpoolctl).

    The controller (which scans the loaded libraries, ~ms) is created once per process.
    """
    import contextlib

    if active:
        if not _BLAS_CONTROLLER:
            try:
                from threadpoolctl import ThreadpoolController
            except ImportError:  # pragma: no cover - optional
                _BLAS_CONTROLLER.append(None)
            else:
                _BLAS_CONTROLLER.append(ThreadpoolController())
        if _BLAS_CONTROLLER[0] is not None:
            return _BLAS_CONTROLLER[0].limit(limits=1, user_api="blas")
    return contextlib.nullcontext()


# --------------------------------------------------------------------------- Fourier

def fourier_power(signals, dt: float):
    """Fourier power spectra normalised by the signal variance (pyBOAT's ``compute_fourier``).

    The mean is subtracted first (pyBOAT expects a detrended signal; with a mean-free input
    both agree exactly). Constant or NaN-containing rows give NaN.

    Returns
    -------
    freqs : ndarray (n_freqs,)
        ``rfftfreq(n_times, dt)``, cycles per time unit.
    power : ndarray (n_signals, n_freqs)
        ``|rfft(x, norm="ortho")|² / var(x)``; white noise has mean 1.
    """
    x = _as_signals(signals)
    dt = _check_dt(dt)
    x = x - x.mean(axis=1, keepdims=True)
    var = np.var(x, axis=1)
    f = np.abs(sfft.rfft(x, axis=1, norm="ortho")) ** 2
    ok = var > 0
    power = np.full_like(f, np.nan)
    power[ok] = f[ok] / var[ok, None]
    return sfft.rfftfreq(x.shape[1], d=dt), power


def fourier_peak_ratio(signals, dt: float, min_period: float | None = None,
                       max_period: float | None = None) -> np.ndarray:
    """Peak over mean Fourier power (excluding frequency 0) per signal: oscillation strength.

    ``min_period``/``max_period`` restrict the band searched and averaged.
    """
    freqs, power = fourier_power(signals, dt)
    sel = freqs > 0
    with np.errstate(divide="ignore"):
        per = np.where(freqs > 0, 1 / np.where(freqs > 0, freqs, 1), np.inf)
    if min_period is not None:
        sel &= per >= min_period
    if max_period is not None:
        sel &= per <= max_period
    if not sel.any():
        raise InputError("no Fourier frequency inside the requested period band")
    band = power[:, sel]
    return band.max(axis=1) / band.mean(axis=1)
