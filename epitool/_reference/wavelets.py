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


# --------------------------------------------------------------------------- the transform before
# issue 21 point 2: frozen copy of epitool.wavelets' chunked transform as it was (FFT path with
# per-block spectrum product, inverse FFT and ridge fold; direct matrix-product path for short
# signals). ``transform_group_before`` has the signature of ``epitool.wavelets._transform_group``;
# the tests compare the new transform with it and the benchmark times it ("epitool_before").

import threading  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numba  # noqa: E402
import scipy.fft as sfft  # noqa: E402

from epitool.wavelets import (_FASTMATH, _coi_intervals, _fft_size, _morlet_lengths,  # noqa: E402
                              _morlet_samples)

DIRECT_MAX_N = 128
_BLOCK_PERIODS = 32
_BLOCK_BYTES = 2 * 2**20
_DIRECT_BYTES = 8 * 2**20


@dataclass(frozen=True)
class _KernelGroup:
    index: np.ndarray      # period indices in this group (contiguous)
    nfft: int
    spectra: np.ndarray    # (n_group, nfft) complex: FFT of the circularly shifted kernels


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
    viewed as complex is the (n_signals, n_periods, n) transform.
    """
    scales, lengths, offs = _morlet_lengths(periods, dt, n)
    K = np.zeros((n, periods.size, n), dtype=complex)
    u = np.arange(n)[:, None]
    t = np.arange(n)[None, :]
    for L in np.unique(lengths):
        rr = np.flatnonzero(lengths == L)
        w = _morlet_samples(scales[rr], int(L), n)
        for q, k in enumerate(rr):
            j = t + offs[k] - u
            inside = (j >= 0) & (j < L)
            K[:, k, :][inside] = w[q][j[inside]]
    return K.reshape(n, -1).view(np.float64)


@numba.njit(cache=True, nogil=True)
def _product_kernel(xf, sp, out):  # pragma: no cover - compiled
    """out[s, j, k] = xf[s, k] * sp[j, k] (signal spectra times kernel spectra)."""
    c, g, m = out.shape
    for s in range(c):
        for j in range(g):
            for k in range(m):
                out[s, j, k] = xf[s, k] * sp[j, k]


@numba.njit(cache=True, fastmath=_FASTMATH, nogil=True)
def _ridge_kernel(y, n, inv_var, p0, masked, t_lo, t_hi, keep, mod,
                  best, idx, z, nb, prev, spec, spec_out):  # pragma: no cover - compiled
    """Fold one block of period rows into the running ridge and spectra.

    ``y`` (c, g, >= n) holds the complex transform of periods ``p0 .. p0 + g - 1``; blocks
    arrive in ascending period order. Power is ``|y|² * inv_var``. Per time point the
    running first maximum over periods (``best``, ``idx``, transform ``z``) and the power of
    its two period neighbours (``nb[:, 0]``, ``nb[:, 2]``; ``prev`` holds the previous row)
    are updated; per period row the mean power over unmasked times (``spec``) and over the
    unmasked times [t_lo, t_hi) outside the cone of influence (``spec_out``) is written.
    With ``keep`` the power is also stored in ``mod[:, p0 + j]`` (NaN where masked).
    """
    c, g, _ = y.shape
    pw = np.empty(n)
    for s in range(c):
        iv = inv_var[s]
        any_mask = False
        for t in range(n):
            if masked[s, t]:
                any_mask = True
        for j in range(g):
            p = p0 + j
            for t in range(n):
                w = y[s, j, t]
                pw[t] = (w.real * w.real + w.imag * w.imag) * iv
            if any_mask:
                for t in range(n):
                    if masked[s, t]:
                        pw[t] = np.nan
            if keep:
                for t in range(n):
                    mod[s, p, t] = pw[t]
            lo = t_lo[p]
            hi = t_hi[p]
            if any_mask:
                acc = 0.0
                cnt = 0
                acc_o = 0.0
                cnt_o = 0
                for t in range(n):
                    v = pw[t]
                    if v == v:
                        acc += v
                        cnt += 1
                        if t >= lo and t < hi:
                            acc_o += v
                            cnt_o += 1
            else:
                acc = 0.0
                for t in range(n):
                    acc += pw[t]
                acc_o = 0.0
                for t in range(lo, hi):
                    acc_o += pw[t]
                cnt = n
                cnt_o = hi - lo
            spec[s, p] = acc / cnt if cnt > 0 else np.nan
            spec_out[s, p] = acc_o / cnt_o if cnt_o > 0 else np.nan
            for t in range(n):
                v = pw[t]
                # the row after the current maximum is its upper neighbour
                nb[s, 2, t] = v if idx[s, t] == p - 1 else nb[s, 2, t]
                if v > best[s, t]:
                    best[s, t] = v
                    idx[s, t] = p
                    z[s, t] = y[s, j, t]
                    nb[s, 0, t] = prev[s, t] if p > 0 else v
                    nb[s, 1, t] = v
                    nb[s, 2, t] = v
                prev[s, t] = v


def transform_group_before(xm, var, p, dt, workers, live, lo, hi, nt, modulus, transform,
                     spectrum, spectrum_out, ridge_index, ridge_z, ridge_nb, masked, keep_modulus):
    """Transform the live signals of one valid span [lo, hi] in cache-sized blocks.

    Per chunk of signals and block of periods sharing an FFT size: product of the signal
    spectra with the kernel spectra, one batched inverse FFT in place, then one compiled
    pass that folds the block into the running ridge and spectra (and the stored power).
    Chunks run on ``workers`` threads (default ``numba.get_num_threads()``); the chunking
    does not depend on it, so neither do the results.
    """
    n = hi - lo + 1
    n_p = p.size
    if n <= DIRECT_MAX_N:
        return _transform_direct(xm, var, p, dt, workers, live, lo, hi, nt, modulus, transform,
                                 spectrum, spectrum_out, ridge_index, ridge_z, ridge_nb, masked,
                                 keep_modulus)
    groups = _morlet_kernels(p, dt, n)
    blocks = []
    for g in groups:
        for k in range(0, g.index.size, _BLOCK_PERIODS):
            blocks.append((g, int(g.index[0]) + k, g.spectra[k:k + _BLOCK_PERIODS]))
    t_lo, t_hi = _coi_intervals(p, n, dt)
    biggest = max(sp.shape[0] * sp.shape[1] for _, _, sp in blocks) * 16
    chunk = int(max(1, min(live.size, _BLOCK_BYTES // biggest)))
    full = lo == 0 and hi == nt - 1
    inv_var = 1.0 / var
    dummy = np.empty((1, 1, 1))
    if workers is None:
        workers = numba.get_num_threads()
    starts = list(range(0, live.size, chunk))
    threads = int(max(1, min(int(workers), len(starts))))
    local = threading.local()

    def one(a):
        # the scratch buffer is allocated once per thread and reused
        scratch = getattr(local, "scratch", None)
        if scratch is None:
            scratch = local.scratch = np.empty(chunk * biggest // 16, dtype=complex)
        rows = live[a:a + chunk]
        c = rows.size
        contiguous = keep_modulus and full and rows[-1] - rows[0] + 1 == c
        if contiguous:
            mod = modulus[rows[0]:rows[-1] + 1]
        elif keep_modulus:
            mod = np.empty((c, n_p, n))
        else:
            mod = dummy
        xc = xm[a:a + chunk]
        m_rows = np.ascontiguousarray(masked[rows, lo:hi + 1])
        best = np.full((c, n), -np.inf)
        idx = np.full((c, n), -1, dtype=np.int64)
        z = np.full((c, n), np.nan + 0j)
        nb = np.full((c, 3, n), np.nan)
        prev = np.full((c, n), np.nan)
        spec = np.empty((c, n_p))
        spec_o = np.empty((c, n_p))
        iv = inv_var[a:a + chunk]
        xf, xf_n = None, -1
        for g, p0, sp in blocks:
            if g.nfft != xf_n:
                xf, xf_n = sfft.fft(xc, n=g.nfft, axis=1), g.nfft
            y = scratch[:c * sp.size].reshape(c, sp.shape[0], sp.shape[1])
            _product_kernel(xf, sp, y)
            # in place for contiguous complex input; use the returned array regardless
            y = sfft.ifft(y, axis=2, overwrite_x=True)
            _ridge_kernel(y, n, iv, p0, m_rows, t_lo, t_hi, keep_modulus, mod,
                          best, idx, z, nb, prev, spec, spec_o)
            if transform is not None:
                transform[rows, p0:p0 + sp.shape[0], lo:hi + 1] = y[:, :, :n]
        spectrum[rows] = spec
        spectrum_out[rows] = spec_o
        ridge_index[rows, lo:hi + 1] = idx
        ridge_z[rows, lo:hi + 1] = z
        ridge_nb[rows, :, lo:hi + 1] = nb
        if keep_modulus and not contiguous:
            modulus[rows, :, lo:hi + 1] = mod

    _run_chunks(one, starts, threads)


def _transform_direct(xm, var, p, dt, workers, live, lo, hi, nt, modulus, transform, spectrum,
                      spectrum_out, ridge_index, ridge_z, ridge_nb, masked, keep_modulus):
    """:func:`_transform_group` for short signals: direct convolution as one real matrix
    product per chunk of signals (``x @ K``, :func:`_direct_matrix`), then the same
    compiled ridge pass over all periods at once. Chunks run on ``workers`` threads, each
    product on one BLAS thread (when threadpoolctl is installed): BLAS threads on top of
    ours, or on a busy machine, only contend for the same cores (measured: 2 BLAS threads
    at half the rate of one on a loaded 2-core machine)."""
    n = hi - lo + 1
    n_p = p.size
    K = _direct_matrix(p, dt, n)
    t_lo, t_hi = _coi_intervals(p, n, dt)
    chunk = int(max(1, min(live.size, _DIRECT_BYTES // (16 * n_p * n))))
    full = lo == 0 and hi == nt - 1
    inv_var = 1.0 / var
    dummy = np.empty((1, 1, 1))
    if workers is None:
        workers = numba.get_num_threads()
    starts = list(range(0, live.size, chunk))
    threads = int(max(1, min(int(workers), len(starts))))
    local = threading.local()

    def one(a):
        buf = getattr(local, "buf", None)
        if buf is None:
            buf = local.buf = np.empty((chunk, 2 * n_p * n))
        rows = live[a:a + chunk]
        c = rows.size
        contiguous = keep_modulus and full and rows[-1] - rows[0] + 1 == c
        if contiguous:
            mod = modulus[rows[0]:rows[-1] + 1]
        elif keep_modulus:
            mod = np.empty((c, n_p, n))
        else:
            mod = dummy
        y = np.matmul(xm[a:a + chunk], K, out=buf[:c]).view(complex).reshape(c, n_p, n)
        best = np.full((c, n), -np.inf)
        idx = np.full((c, n), -1, dtype=np.int64)
        z = np.full((c, n), np.nan + 0j)
        nb = np.full((c, 3, n), np.nan)
        prev = np.full((c, n), np.nan)
        spec = np.empty((c, n_p))
        spec_o = np.empty((c, n_p))
        _ridge_kernel(y, n, inv_var[a:a + chunk], 0, np.ascontiguousarray(masked[rows, lo:hi + 1]),
                      t_lo, t_hi, keep_modulus, mod, best, idx, z, nb, prev, spec, spec_o)
        if transform is not None:
            transform[rows, :, lo:hi + 1] = y
        spectrum[rows] = spec
        spectrum_out[rows] = spec_o
        ridge_index[rows, lo:hi + 1] = idx
        ridge_z[rows, lo:hi + 1] = z
        ridge_nb[rows, :, lo:hi + 1] = nb
        if keep_modulus and not contiguous:
            modulus[rows, :, lo:hi + 1] = mod

    with _one_blas_thread(True):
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


def _one_blas_thread(active: bool):
    """Context: BLAS on one thread while our own threads run (no-op without threadpoolctl)."""
    import contextlib

    if active:
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:  # pragma: no cover - optional
            pass
        else:
            return threadpool_limits(1, user_api="blas")
    return contextlib.nullcontext()


def wavelet_before(*args, **kwargs):
    """:func:`epitool.wavelets.wavelet` with the transform before issue 21 point 2
    (:func:`transform_group_before`); same arguments and result type."""
    import epitool.wavelets as W

    saved = W._transform_group
    W._transform_group = transform_group_before
    try:
        return W.wavelet(*args, **kwargs)
    finally:
        W._transform_group = saved
