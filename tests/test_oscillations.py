"""Oscillation analysis: epitool.wavelet against pyBOAT 1.1.1 run side by side, synthetic
ground truth (sines of known period), hard inputs, grid/track signals and the CLI."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import pytest

import epitool
from epitool import columns as C
from epitool.errors import EpitoolWarning, InputError
from epitool.movie import Movie
from epitool.oscillations import (compare_classes, ensemble_dynamics, grid_signals, summarize,
                                  track_signals, welch_ttest)
from epitool.wavelets import (_coi_intervals, _fold_kernel, amplitude_envelope,
                              cone_of_influence, fourier_peak_ratio, fourier_power,
                              normalize_amplitude, sinc_detrend,
                              sinc_trend, wavelet)

from epitool._reference.wavelets import ridge_naive, wavelet_before

import pyboat  # noqa: E402  (test dependency: the reference implementation)
import pyboat.core as pbcore  # noqa: E402
from pyboat import ensemble_measures as pbem  # noqa: E402

logging.getLogger("pyboat").setLevel(logging.ERROR)
logging.getLogger("pyboat.api").setLevel(logging.ERROR)

RTOL = 1e-9


def _pb(x, dt, periods, T_c=None, window_size=None):
    wa = pyboat.WAnalyzer(np.array(periods, float), dt)
    mod, tr = wa.compute_spectrum(x, T_c=T_c, window_size=window_size, do_plot=False)
    rd = wa.get_maxRidge()
    return wa, mod, tr, rd


def _signals(rng, n, N, kind):
    t = np.arange(N)
    if kind == "random":
        return rng.standard_normal((n, N))
    if kind == "walk":
        return rng.standard_normal((n, N)).cumsum(axis=1)
    # synthetic: chirp-free sines + trend + noise, different periods
    T = rng.uniform(3, N / 4, (n, 1))
    return (2 * np.sin(2 * np.pi * t / T + rng.uniform(0, 6, (n, 1))) + 0.02 * t
            + 0.3 * rng.standard_normal((n, N)) + 5)


# --------------------------------------------------------------------------- pyBOAT agreement

@pytest.mark.parametrize("N,dt,kind,T_c", [
    (60, 1.0, "random", None), (61, 0.5, "walk", 30.5), (200, 2.0, "synthetic", 400.0),
    (97, 1.0, "synthetic", 20.0),
])
def test_modulus_ridge_detrend_match_pyboat(rng, N, dt, kind, T_c):
    X = _signals(rng, 4, N, kind)
    periods = np.linspace(2 * dt, N * dt / 2, 41)
    r = wavelet(X, dt, periods, T_c=T_c, keep_transform=True)
    rid = r.ridge()
    for i, x in enumerate(X):
        wa, mod, tr, rd = _pb(x, dt, periods, T_c)
        np.testing.assert_allclose(r.modulus[i], mod, rtol=RTOL, atol=RTOL * mod.max())
        np.testing.assert_allclose(r.transform[i], tr, rtol=RTOL, atol=RTOL * np.abs(tr).max())
        # the modulus agrees elementwise wherever it is above round-off of its peak
        big = mod > 1e-6 * mod.max()
        assert np.max(np.abs(r.modulus[i][big] / mod[big] - 1)) < RTOL
        np.testing.assert_array_equal(rid.period[i], rd["periods"].to_numpy())
        np.testing.assert_allclose(rid.power[i], rd["power"].to_numpy(), rtol=RTOL)
        np.testing.assert_allclose(rid.amplitude[i], rd["amplitude"].to_numpy(), rtol=RTOL)
        dphi = np.angle(np.exp(1j * (rid.phase[i] - rd["phase"].to_numpy())))
        assert np.abs(dphi).max() < 1e-9
        np.testing.assert_allclose(r.spectrum[i], wa.get_averaged_spectrum(), rtol=RTOL)
        np.testing.assert_allclose(r.signal[i], wa.ana_signal, rtol=0,
                                   atol=RTOL * np.abs(wa.ana_signal).max())
    if T_c is not None:
        d = np.array([pyboat.WAnalyzer(periods.copy(), dt).sinc_detrend(x, T_c) for x in X])
        np.testing.assert_allclose(sinc_detrend(X, dt, T_c), d, rtol=0, atol=RTOL * np.abs(d).max())


@pytest.mark.parametrize("N,M", [(50, None), (51, None), (300, 100), (2501, None)])
def test_sinc_trend_matches_pyboat(rng, N, M):
    X = rng.standard_normal((2, N)).cumsum(axis=1)
    T_c = N / 3
    ours = sinc_trend(X, 1.0, T_c, M=M)
    for i, x in enumerate(X):
        ref = pbcore.sinc_smooth(x, T_c, 1.0, M=None if M is None else M)
        np.testing.assert_allclose(ours[i], ref, rtol=0, atol=RTOL * np.abs(ref).max())


def test_default_cutoff_is_the_duration(rng):
    X = rng.standard_normal((2, 40)).cumsum(axis=1)
    np.testing.assert_array_equal(sinc_detrend(X, 0.5), sinc_detrend(X, 0.5, T_c=20.0))


def test_amplitude_normalisation_matches_pyboat(rng):
    N, dt = 120, 1.0
    t = np.arange(N)
    X = (1 + t / 40) * np.sin(2 * np.pi * t / 9) + 0.1 * rng.standard_normal((3, N))
    env = amplitude_envelope(X, dt, 15)
    out, bad = normalize_amplitude(X, dt, 15)
    assert not bad.any()
    for i, x in enumerate(X):
        ref_env = pbcore.sliding_window_amplitude(x, 15, dt)
        np.testing.assert_allclose(env[i], ref_env, rtol=RTOL, atol=1e-12)
        np.testing.assert_allclose(out[i], pbcore.normalize_with_envelope(x, 15, dt), rtol=RTOL)
    # and inside wavelet(), after detrending, as WAnalyzer.compute_spectrum(T_c, window_size)
    periods = np.linspace(2, 40, 30)
    r = wavelet(X, dt, periods, T_c=60, window_size=15)
    for i, x in enumerate(X):
        _, mod, _, _ = _pb(x, dt, periods, T_c=60, window_size=15)
        np.testing.assert_allclose(r.modulus[i], mod, rtol=RTOL, atol=RTOL * mod.max())


# pyBOAT's average_power_distribution uses sort_values(inplace=True), deprecated in pandas 3.1
@pytest.mark.filterwarnings("ignore:The inplace keyword")
def test_coi_fourier_significance_ensemble_match_pyboat(rng):
    from scipy.stats import chi2

    N, dt = 90, 1.0
    X = _signals(rng, 5, N, "synthetic")
    periods = np.linspace(2, 45, 50)
    r = wavelet(X, dt, periods, T_c=N)
    coi, _ = pbcore.get_COI_branches(np.arange(N) * dt)
    np.testing.assert_allclose(cone_of_influence(N, dt), coi, rtol=1e-15)
    conf = chi2.ppf(0.95, 2)
    sig_white = r.significance("white", 0.95)
    sig_ar1 = r.significance("ar1", 0.95, alpha=0.4)
    rds = []
    for i in range(5):
        wa, mod, _, rd = _pb(X[i], dt, periods, T_c=N)
        rds.append(rd)
        ref = pbcore.get_significant_regions(mod, np.ones(periods.size), confidence=conf)
        np.testing.assert_array_equal(sig_white[i], ref)
        bg = pbcore.ar1_powerspec(0.4, periods, dt)
        np.testing.assert_array_equal(sig_ar1[i], pbcore.get_significant_regions(mod, bg, conf))
        f_ref, p_ref = pbcore.compute_fourier(wa.ana_signal - wa.ana_signal.mean(), dt)
        f, p = fourier_power(wa.ana_signal[None], dt)
        np.testing.assert_allclose(f, f_ref)
        np.testing.assert_allclose(p[0], p_ref, rtol=1e-12, atol=1e-12)
        assert fourier_peak_ratio(wa.ana_signal[None], dt)[0] == pytest.approx(
            p_ref[1:].max() / p_ref[1:].mean(), rel=1e-12)
    # ensemble dynamics (window of one frame) and rhythmicity, as pyBOAT's ensemble measures
    per, amp, pw, ph = pbem.get_ensemble_dynamics(rds)
    d = ensemble_dynamics(r)
    np.testing.assert_allclose(d["period_median"], per["median"], rtol=RTOL)
    np.testing.assert_allclose(d["period_q1"], per["Q1"], rtol=RTOL)
    np.testing.assert_allclose(d["power_q3"], pw["Q3"], rtol=RTOL)
    np.testing.assert_allclose(d["amplitude_median"], amp["median"], rtol=RTOL)
    np.testing.assert_allclose(d["phase_coherence"], ph["R"], rtol=1e-9, atol=1e-12)
    ap = pbem.average_power_distribution(rds).sort_index()
    np.testing.assert_allclose(r.mean_power(), ap.to_numpy(), rtol=RTOL)
    # the AR(1) alpha estimate is the lag-1 autocorrelation of the analysed signal
    x = r.signal[0] - r.signal[0].mean()
    assert r.ar1_alpha()[0] == pytest.approx(np.dot(x[1:], x[:-1]) / np.dot(x, x), rel=1e-12)


def test_lean_mode_and_chunking_give_identical_readouts(rng, monkeypatch):
    import epitool.wavelets as W

    X = _signals(rng, 9, 80, "synthetic")
    periods = np.linspace(2, 40, 70)
    full = wavelet(X, 1.0, periods, T_c=80)
    monkeypatch.setattr(W, "_BLOCK_BYTES", 4096)      # one signal per chunk, many blocks
    monkeypatch.setattr(W, "_BLOCK_PERIODS", 7)
    lean = W.wavelet(X, 1.0, periods, T_c=80, keep_modulus=False)
    assert lean.modulus is None
    a, b = full.ridge(interpolate=True), lean.ridge(interpolate=True)
    for k in ("period", "power", "amplitude", "phase"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-12)
    np.testing.assert_allclose(full.spectrum, lean.spectrum, rtol=1e-12)
    np.testing.assert_allclose(full.spectrum_outside_coi, lean.spectrum_outside_coi, rtol=1e-12)
    # the outside-COI spectrum is the time mean over points outside the cone
    outside = ~full.coi_mask[None]
    cnt = outside.sum(axis=2)
    ref = np.where(outside, full.modulus, 0.0).sum(axis=2) / np.where(cnt > 0, cnt, 1)
    ref[np.broadcast_to(cnt == 0, ref.shape)] = np.nan
    np.testing.assert_allclose(full.spectrum_outside_coi, ref, rtol=1e-12)


@pytest.mark.parametrize("N", [60, 97, 128])
def test_direct_convolution_matches_fft_path(rng, N, monkeypatch):
    """Short signals take the direct (matrix product) path: same transform as the FFT path
    to 1e-12 of its peak, same ridge, with gaps, leading NaN and a constant signal."""
    import epitool.wavelets as W

    X = _signals(rng, 7, N, "synthetic")
    X[2, 10:12] = np.nan
    X[3, :9] = np.nan
    X[4] = 3.0
    periods = np.linspace(2, N / 2, 53)
    with pytest.warns(EpitoolWarning):
        d = W.wavelet(X, 1.0, periods, T_c=N, keep_transform=True)
    monkeypatch.setattr(W, "DIRECT_MAX_N", 0)
    with pytest.warns(EpitoolWarning):
        f = W.wavelet(X, 1.0, periods, T_c=N, keep_transform=True)
    live = ~f.constant
    peak = np.nanmax(np.abs(f.transform[live]), axis=(1, 2))
    err = np.nanmax(np.abs(d.transform[live] - f.transform[live]), axis=(1, 2))
    assert np.all(err < 1e-12 * peak)
    np.testing.assert_array_equal(np.isnan(d.modulus), np.isnan(f.modulus))
    np.testing.assert_array_equal(d.ridge_index, f.ridge_index)
    np.testing.assert_allclose(d.spectrum[live], f.spectrum[live], rtol=1e-12)


@pytest.mark.parametrize("N", [60, 200])
def test_threads_give_bit_identical_results(rng, N, monkeypatch):
    """Chunks on 1 or 3 threads (direct and FFT paths): every output array equal."""
    import epitool.wavelets as W

    monkeypatch.setattr(W, "_BLOCK_BYTES", 64 * 1024)   # several chunks
    monkeypatch.setattr(W, "_DIRECT_BYTES", 64 * 1024)
    X = _signals(rng, 23, N, "synthetic")
    X[5, 20:22] = np.nan
    periods = np.linspace(2, 30, 40)
    one = W.wavelet(X, 1.0, periods, T_c=N, keep_transform=True, workers=1)
    three = W.wavelet(X, 1.0, periods, T_c=N, keep_transform=True, workers=3)
    for k in ("modulus", "transform", "spectrum", "spectrum_outside_coi", "ridge_index",
              "ridge_z", "ridge_nb", "signal"):
        assert np.array_equal(getattr(one, k), getattr(three, k), equal_nan=True), k


@pytest.mark.parametrize("N", [60, 97, 200, 601])
def test_transform_matches_the_implementation_before(rng, N):
    """The transform of issue 21 (shared chunk loop, branch-free fold, cached kernels, threads)
    against the frozen implementation before it (``epitool._reference.wavelets``): modulus to
    1e-12 of each signal's peak, same ridge grid indices and NaN pattern, ridge readout and
    spectra to 1e-12, with gaps, leading NaN, a long masked gap and a constant signal."""
    X = _signals(rng, 11, N, "synthetic")
    X[2, 10:12] = np.nan
    X[3, :9] = np.nan
    X[4] = 3.0
    X[5, 20:30] = np.nan
    periods = np.linspace(2, min(30, N / 2), 57)
    with pytest.warns(EpitoolWarning):
        new = wavelet(X, 1.0, periods, T_c=N, keep_transform=True, workers=2)
    with pytest.warns(EpitoolWarning):
        old = wavelet_before(X, 1.0, periods, T_c=N, keep_transform=True, workers=1)
    live = ~old.constant
    peak = np.nanmax(old.modulus[live], axis=(1, 2))
    err = np.nanmax(np.abs(new.modulus[live] - old.modulus[live]), axis=(1, 2))
    assert np.all(err <= 1e-12 * peak)
    np.testing.assert_array_equal(np.isnan(new.modulus), np.isnan(old.modulus))
    np.testing.assert_array_equal(new.ridge_index, old.ridge_index)
    np.testing.assert_array_equal(np.isnan(new.ridge_nb), np.isnan(old.ridge_nb))
    a, b = new.ridge(interpolate=True), old.ridge(interpolate=True)
    for k in ("period", "power", "amplitude", "phase"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-12, atol=0, err_msg=k)
    for k in ("spectrum", "spectrum_outside_coi"):
        np.testing.assert_allclose(getattr(new, k), getattr(old, k), rtol=1e-12, err_msg=k)
    np.testing.assert_allclose(new.dominant_period(exclude_coi=True),
                               old.dominant_period(exclude_coi=True), rtol=1e-12)


@pytest.mark.parametrize("N", [60, 300])
def test_batch_size_does_not_change_results(rng, N):
    """A signal analysed alone, in a small batch or in a large one: the same readout to 1e-12
    (chunks differ, so the matrix products may round differently: tolerances, not bits)."""
    X = _signals(rng, 40, N, "synthetic")
    periods = np.linspace(2, 30, 64)
    big = wavelet(X, 1.0, periods, T_c=N)
    for rows in (slice(0, 1), slice(7, 10)):
        small = wavelet(X[rows], 1.0, periods, T_c=N)
        # relative to each signal's peak power (elementwise, tiny powers are round-off)
        peak = big.modulus[rows].max(axis=(1, 2))
        assert np.all(np.abs(small.modulus - big.modulus[rows]).max(axis=(1, 2)) <= 1e-12 * peak)
        np.testing.assert_array_equal(small.ridge_index, big.ridge_index[rows])
        np.testing.assert_allclose(small.spectrum, big.spectrum[rows], rtol=1e-12)


# --------------------------------------------------------------------------- kernels vs naive

def test_kernels_match_naive_twins(rng):
    c, n_p, n, nfft = 3, 11, 17, 25
    y = rng.standard_normal((c, n_p, nfft)) + 1j * rng.standard_normal((c, n_p, nfft))
    y[0, 4] = y[0, 3]                       # exact tie: the first maximum wins
    inv_var = rng.uniform(0.5, 2, c)
    masked = np.zeros((c, n), bool)
    masked[1, 3:6] = True
    masked[2, :] = True                     # a fully masked signal
    periods = np.linspace(2, 9, n_p)
    t_lo, t_hi = _coi_intervals(periods, n, 1.0)
    mod = np.empty((c, n_p, n))
    best = np.full((c, n), -np.inf)
    idx = np.full((c, n), -1, dtype=np.int64)
    z = np.full((c, n), np.nan + 0j)
    nb = np.full((c, 3, n), np.nan)
    last = np.full((c, n), np.nan)
    spec = np.empty((c, n_p))
    spec_o = np.empty((c, n_p))
    # blocks in ascending period order; one-row blocks and maxima on block edges included
    for p0, p1 in ((0, 4), (4, 5), (5, 6), (6, 11)):
        _fold_kernel(np.ascontiguousarray(y[:, p0:p1]), n, inv_var, p0, masked, t_lo, t_hi,
                     True, mod, best, idx, z, nb, last, spec, spec_o)
    r_mod, r_idx, r_z, r_nb, r_spec, r_spec_o = ridge_naive(y, n, inv_var, masked, t_lo, t_hi)
    np.testing.assert_allclose(mod, r_mod, rtol=1e-14)
    np.testing.assert_array_equal(idx, r_idx)
    np.testing.assert_array_equal(z, r_z)
    np.testing.assert_allclose(nb, r_nb, rtol=1e-14)
    np.testing.assert_allclose(spec, r_spec, rtol=1e-13)
    np.testing.assert_allclose(spec_o, r_spec_o, rtol=1e-13)


# --------------------------------------------------------------------------- ground truth

def _sines(rng, n, N, lo, hi):
    T = rng.uniform(lo, hi, n)
    t = np.arange(N)
    return T, np.sin(2 * np.pi * t[None] / T[:, None] + rng.uniform(0, 2 * np.pi, (n, 1)))


def test_pure_sines_argmax_within_half_grid_step(rng):
    T, X = _sines(rng, 60, 600, 4, 20)
    periods = np.linspace(2, 30, 50)
    step = periods[1] - periods[0]
    r = wavelet(X, 1.0, periods)
    central = r.ridge().period[:, 150:450]
    assert np.abs(central - T[:, None]).max() <= 0.5 * step


@pytest.mark.parametrize("N,hi", [(600, 20), (60, 15)])
def test_pure_sines_interpolated_below_half_percent(rng, N, hi):
    T, X = _sines(rng, 60, N, 4, hi)
    r = wavelet(X, 1.0, np.linspace(2, 30, 50))
    dom = r.dominant_period(exclude_coi=True, interpolate=True)
    assert np.max(np.abs(dom - T) / T) < 0.005
    if N == 600:
        central = r.ridge(interpolate=True).period[:, 150:450]
        assert np.max(np.abs(central - T[:, None]) / T[:, None]) < 0.005
    # the interpolated power of a unit sine is its peak power; amplitude ~1 in the centre
    amp = r.ridge(interpolate=True).amplitude[:, N // 4:3 * N // 4]
    assert np.median(amp) == pytest.approx(1.0, abs=0.02)


def test_noisy_sines_with_trend_within_two_percent(rng):
    N = 60
    t = np.arange(N)
    periods = np.linspace(2, 30, 200)
    for T in (6.0, 8.0, 10.0, 12.0):
        X = (np.sin(2 * np.pi * t / T + rng.uniform(0, 2 * np.pi, (80, 1)))
             + 0.5 * rng.standard_normal((80, N)) + rng.uniform(0.5, 2, (80, 1)) * t / N * 3)
        r = wavelet(X, 1.0, periods, T_c=N)
        dom = r.dominant_period(exclude_coi=True, interpolate=True)
        assert abs(np.median(dom) - T) / T < 0.02
        assert np.median(np.abs(dom - T) / T) < 0.02


def test_interpolation_keeps_grid_value_at_the_ends(rng):
    t = np.arange(200)
    x = np.sin(2 * np.pi * t / 3.0)
    r = wavelet(x, 1.0, np.linspace(4, 30, 20))        # true period below the grid
    rd = r.ridge(interpolate=True)
    assert np.all(rd.period[0, 50:150] == 4.0)


# --------------------------------------------------------------------------- hard inputs

def test_constant_signal_is_flagged_with_nan_power(rng, strict_numpy):
    X = _signals(rng, 3, 64, "synthetic")
    X[1] = 7.25
    periods = np.linspace(2, 30, 25)
    with pytest.warns(EpitoolWarning, match="constant"):
        r = wavelet(X, 1.0, periods, T_c=64)
    assert r.constant.tolist() == [False, True, False]
    assert np.isnan(r.modulus[1]).all() and not np.isinf(r.modulus).any()
    rd = r.ridge(interpolate=True)
    for k in ("period", "power", "amplitude", "phase"):
        assert np.isnan(getattr(rd, k)[1]).all()
        assert np.isfinite(getattr(rd, k)[[0, 2]]).all()
    assert np.isnan(r.dominant_period()[1]) and np.isnan(r.mean_power()[1])
    assert not r.significance()[1].any()
    ref = wavelet(X[[0, 2]], 1.0, periods, T_c=64)
    # a batch of 3 and of 2 take different SIMD/FFT paths: equal to rounding, not bit for bit
    np.testing.assert_allclose(r.modulus[[0, 2]], ref.modulus, rtol=1e-12, atol=1e-12 * np.abs(ref.modulus).max())
    # an all-zero signal and Fourier power of a constant
    with pytest.warns(EpitoolWarning, match="constant"):
        z = wavelet(np.zeros((1, 30)), 1.0, np.linspace(2, 15, 5))
    assert z.constant[0] and np.isnan(z.spectrum).all()
    assert np.isnan(fourier_power(np.ones((1, 16)), 1.0)[1]).all()
    assert summarize(r)[C.CONSTANT].tolist() == [False, True, False]


def test_nan_gaps_interpolated_up_to_the_limit_masked_beyond(rng):
    N = 80
    x = _signals(rng, 1, N, "synthetic")[0]
    periods = np.linspace(2, 40, 30)
    short = x.copy()
    short[20:23] = np.nan                                  # 3 samples <= max_gap
    r = wavelet(short, 1.0, periods, T_c=N, max_gap=3)
    assert r.filled[0, 20:23].all() and not r.masked.any()
    _, mod, _, _ = _pb(pyboat.interpolate_NaNs(short), 1.0, periods, T_c=N)
    np.testing.assert_allclose(r.modulus[0], mod, rtol=RTOL, atol=RTOL * mod.max())

    long_ = x.copy()
    long_[30:40] = np.nan                                  # 10 samples > max_gap
    r = wavelet(long_, 1.0, periods, T_c=N, max_gap=3)
    assert r.masked[0, 30:40].all() and r.masked[0].sum() == 10
    assert np.isnan(r.modulus[0][:, 30:40]).all() and np.isfinite(r.modulus[0][:, :30]).all()
    rd = r.ridge()
    assert np.isnan(rd.period[0, 30:40]).all() and np.isfinite(rd.period[0, :30]).all()
    assert np.isfinite(r.spectrum).all()
    # away from the gap the values are those of the interpolated signal
    _, mod, _, _ = _pb(pyboat.interpolate_NaNs(long_), 1.0, periods, T_c=N)
    np.testing.assert_allclose(r.modulus[0][:, :30], mod[:, :30], rtol=RTOL, atol=RTOL * mod.max())

    # leading / trailing NaN: the signal is analysed on its own span (pyBOAT trims)
    lead = x.copy()
    lead[:7] = np.nan
    lead[-5:] = np.nan
    r = wavelet(np.vstack([x, lead]), 1.0, periods, T_c=N)
    _, mod, _, _ = _pb(x[7:-5], 1.0, periods, T_c=N)
    np.testing.assert_allclose(r.modulus[1][:, 7:-5], mod, rtol=RTOL, atol=RTOL * mod.max())
    assert np.isnan(r.modulus[1][:, :7]).all() and r.masked[1, -5:].all()
    rd = r.ridge()
    coi_span = cone_of_influence(N - 12, 1.0)
    np.testing.assert_array_equal(rd.in_coi[1, 7:-5], rd.period[1, 7:-5] >= coi_span)
    assert not rd.in_coi[1, :7].any()
    # all-NaN row
    with pytest.warns(EpitoolWarning, match="fewer than 4"):
        r = wavelet(np.vstack([x, np.full(N, np.nan)]), 1.0, periods)
    assert np.isnan(r.modulus[1]).all() and np.isfinite(r.modulus[0]).all()


def test_signal_shorter_than_two_periods_warns_about_coi(rng):
    x = rng.standard_normal(20)
    with pytest.warns(EpitoolWarning, match="cone of influence"):
        r = wavelet(x, 1.0, np.linspace(2, 15, 10))
    assert r.coi_mask[-1].all()          # period 15 > duration/2: all inside the cone


def test_input_errors():
    x = np.sin(np.arange(50.0))
    with pytest.raises(InputError, match="Nyquist"):
        wavelet(x, 1.0, np.linspace(1.5, 20, 10))
    with pytest.raises(InputError, match="Nyquist"):
        wavelet(x, 2.0, "3:20:10")
    with pytest.raises(InputError, match="increasing"):
        wavelet(x, 1.0, [5.0, 4.0, 6.0])
    with pytest.raises(InputError, match="dt"):
        wavelet(x, 0.0, [4.0])
    with pytest.raises(InputError, match="T_c"):
        wavelet(x, 1.0, [4.0], T_c=1.0)
    with pytest.raises(InputError, match="infinite"):
        wavelet(np.r_[x[:-1], np.inf], 1.0, [4.0])
    with pytest.raises(InputError, match="start:stop:count"):
        wavelet(x, 1.0, "2:30")
    with pytest.raises(InputError, match="signal_ids"):
        wavelet(x, 1.0, [4.0], signal_ids=[1, 2])


# --------------------------------------------------------------------------- signals

def test_grid_signals_image_tiles(rng):
    imgs = rng.random((4, 40, 60))
    imgs[2, 0, 0] = np.nan                         # a NaN pixel is ignored
    m = Movie(images={"actin": imgs}, pixel_size=2.0, frame_interval=30.0)
    s = grid_signals(m, grid=(4, 6))
    assert s.values.shape == (24, 4) and s.grid_shape == (4, 6) and s.dt == 30.0
    assert s.name == "mean_actin"
    np.testing.assert_allclose(s.values[7], imgs[:, 10:20, 10:20].mean(axis=(1, 2)))
    np.testing.assert_allclose(s.values[0, 2], np.nanmean(imgs[2, :10, :10]))
    assert s.info.loc[7, [C.TILE_ROW, C.TILE_COL]].tolist() == [1, 1]
    assert s.info.loc[7, C.Y] == 30.0 and s.info.loc[7, C.X] == 30.0     # µm
    # tiles of 30 µm = 15 px; the remainder strip (10 px of 40) is not used
    t = grid_signals(m, tile_size=30.0)
    assert t.grid_shape == (2, 4)
    np.testing.assert_allclose(t.values[5], imgs[:, 15:30, 15:30].mean(axis=(1, 2)))
    with pytest.raises(InputError, match="larger than"):
        grid_signals(m, tile_size=500.0)
    df = s.to_frame()
    assert list(df.columns) == [C.TILE, C.FRAME, C.TIME, C.VALUE] and len(df) == 96


def test_grid_signals_inverse_area_painted_on_cells():
    from epitool.synthetic import voronoi_tissue

    lab = np.stack([voronoi_tissue((48, 48), 20, seed=s) for s in (1, 2, 3)])
    m = Movie(labels=lab, pixel_size=0.5)
    s = grid_signals(m, grid=2, value="inv_area")
    for t in range(3):
        cnt = np.bincount(lab[t].ravel())
        inv = np.where(cnt > 0, 1 / np.maximum(cnt * 0.25, 1e-300), np.nan)
        tile = lab[t, 24:, :24]
        vals = inv[tile[tile > 0]]
        assert s.values[2, t] == pytest.approx(vals.mean(), rel=1e-12)
    # the same through a cell table column
    rows = []
    for t in range(3):
        cnt = np.bincount(lab[t].ravel())
        for lb in np.flatnonzero(cnt[1:]) + 1:
            rows.append({C.FRAME: t, C.LABEL: lb, "inv": 1 / (cnt[lb] * 0.25)})
    s2 = grid_signals(m, grid=2, value="inv", cells=pd.DataFrame(rows))
    np.testing.assert_allclose(s2.values, s.values, rtol=1e-12)
    with pytest.raises(InputError, match="cell table"):
        grid_signals(m, grid=2, value="mean_actin")


def test_track_signals():
    cells = pd.DataFrame({C.FRAME: [0, 1, 2, 3, 4, 1, 2, 0, 1, 2, 3],
                          C.TRACK_ID: [5, 5, 5, 5, 5, 9, 9, 2, 2, 2, 2],
                          "a": np.arange(11.0)})
    s = track_signals(cells, "a", dt=2.0, min_frames=4)
    assert s.ids.tolist() == [2, 5] and s.values.shape == (2, 5)
    np.testing.assert_array_equal(s.values[0], [7, 8, 9, 10, np.nan])
    assert s.dt == 2.0 and s.info["n_frames"].tolist() == [4, 5]
    bad = pd.concat([cells, cells.iloc[:1]])
    with pytest.raises(InputError, match="two cells"):
        track_signals(bad, "a")


# --------------------------------------------------------------------------- comparisons

def test_compare_classes_welch_matches_scipy(rng):
    from scipy import stats

    v = np.r_[rng.normal(10, 1, 12), rng.normal(4, 2, 9), rng.normal(7, 1.5, 20), np.nan]
    cl = np.r_[["HH"] * 12, ["LL"] * 9, ["NS"] * 20, ["NS"]]
    summary, tests = compare_classes(v, cl)
    assert summary["class"].tolist() == ["HH", "LL", "NS"] and summary["n"].tolist() == [12, 9, 20]
    for _, row in tests.iterrows():
        a, b = v[cl == row["class_a"]], v[cl == row["class_b"]]
        ref = stats.ttest_ind(a[np.isfinite(a)], b[np.isfinite(b)], equal_var=False)
        assert row["t"] == pytest.approx(ref.statistic, rel=1e-12)
        assert row["p"] == pytest.approx(ref.pvalue, rel=1e-9)
        assert row["dof"] == pytest.approx(ref.df, rel=1e-12)
    assert np.isnan(welch_ttest([1.0], [2.0, 3.0])[2])


def test_summarize_table(rng):
    X = _signals(rng, 5, 90, "synthetic")
    r = wavelet(X, 1.0, np.linspace(2, 45, 40), T_c=90, signal_ids=[10, 11, 12, 13, 14])
    info = pd.DataFrame({C.TILE: [10, 11, 12, 13, 14], C.Y: np.arange(5.0)})
    df = summarize(r, info)
    assert df[C.TILE].tolist() == [10, 11, 12, 13, 14]
    np.testing.assert_allclose(df[C.DOMINANT_PERIOD], r.dominant_period())
    np.testing.assert_allclose(df[C.MEAN_POWER], r.mean_power())
    ridge = r.to_frame(signal_column=C.TILE)
    assert set(ridge[C.TILE]) == {10, 11, 12, 13, 14} and len(ridge) == 5 * 90
    assert epitool.wavelet is wavelet


# --------------------------------------------------------------------------- CLI

def test_cli_oscillations(tmp_path):
    import tifffile

    from epitool.cli import main

    rng = np.random.default_rng(7)
    T, Y, X = 40, 40, 80
    t = np.arange(T)[:, None, None]
    xx = np.arange(X)[None, None, :]
    period = np.where(xx < X // 2, 6.0, 12.0)
    img = (50 + 0.3 * t + 5 * np.sin(2 * np.pi * t / period)
           + rng.normal(0, 0.5, (T, Y, X))).astype(np.float32)
    path = tmp_path / "movie.tif"
    tifffile.imwrite(path, img, imagej=True, metadata={"axes": "TYX"})
    classes = tmp_path / "classes.csv"
    pd.DataFrame({"tile": np.arange(8), "class": ["HH", "HH", "LL", "LL"] * 2}).to_csv(classes, index=False)
    out = tmp_path / "out"
    rc = main(["oscillations", str(path), "--grid", "2", "4", "--frame-interval", "1",
               "--periods", "2:20:60", "--classes", str(classes), "--out", str(out)])
    assert rc == 0
    tiles = pd.read_parquet(out / "tiles.parquet")
    ridge = pd.read_parquet(out / "ridge.parquet")
    for f in ("spectra.parquet", "signals.parquet", "dynamics.parquet", "class_comparison.parquet",
              "run.json", "figures/period_map.png", "figures/power_over_time.png",
              "figures/period_by_class.png"):
        assert (out / f).exists(), f
    assert len(list((out / "figures").glob("wavelet_tile*.png"))) == 4
    truth = np.where(tiles[C.TILE_COL] < 2, 6.0, 12.0)
    assert np.max(np.abs(tiles[C.DOMINANT_PERIOD] - truth) / truth) < 0.03
    assert list(ridge.columns[:8]) == [C.TILE, C.FRAME, C.TIME, C.PERIOD, C.POWER, C.AMPLITUDE,
                                       C.PHASE, C.IN_COI]
    assert (tiles["fourier_peak_ratio"] > 5).all()
    comp = pd.read_parquet(out / "class_comparison.parquet")
    assert comp.loc[comp["quantity"] == C.DOMINANT_PERIOD, "p"].iloc[0] < 1e-6
    # below Nyquist: one line on stderr, exit status 2, no output folder
    rc = main(["oscillations", str(path), "--frame-interval", "1", "--periods", "1:20:10",
               "--out", str(tmp_path / "bad"), "--no-figures"])
    assert rc == 2 and not (tmp_path / "bad").exists()


def test_tile_values_and_contacts_for_grid_lisa(rng):
    from epitool.oscillations import tile_contacts, tile_values

    imgs = rng.random((3, 30, 40))
    s = grid_signals(Movie(images={"a": imgs}), grid=(3, 4))
    tv = tile_values(s)
    np.testing.assert_allclose(tv[C.VALUE], s.values.mean(axis=1))
    assert tv[C.LABEL].tolist() == list(range(12)) and (tv[C.FRAME] == 0).all()
    np.testing.assert_allclose(tile_values(s, frame=2)[C.VALUE], s.values[:, 2])
    tc = tile_contacts(s)
    # rook grid 3 x 4: 2 * (3*3 + 2*4) = 34 directed edges; symmetric; tile 5 has 4 neighbours
    assert len(tc) == 34
    pairs = set(zip(tc[C.FOCAL], tc[C.NEIGHBOR]))
    assert all((b, a) in pairs for a, b in pairs)
    assert sorted(tc.loc[tc[C.FOCAL] == 5, C.NEIGHBOR]) == [1, 4, 6, 9]
    assert tc.loc[(tc[C.FOCAL] == 5) & (tc[C.NEIGHBOR] == 6), C.LENGTH].item() == 10.0
    assert len(tile_contacts(s, diagonal=True)) == 34 + 4 * 6
    with pytest.raises(InputError, match="frame"):
        tile_values(s, frame=5)


def test_random_shapes_match_pyboat():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=25, deadline=None, derandomize=True)
    @given(N=st.integers(8, 130), dt=st.sampled_from([0.25, 1.0, 3.0]),
           n_p=st.integers(1, 40), top=st.floats(0.05, 0.5), seed=st.integers(0, 2**31))
    def check(N, dt, n_p, top, seed):
        g = np.random.default_rng(seed)
        x = g.standard_normal((2, N)).cumsum(axis=1)
        periods = np.linspace(2 * dt, max(2 * dt, top * N * dt), n_p)
        if n_p > 1 and periods[1] <= periods[0]:
            return
        r = wavelet(x, dt, periods, T_c=N * dt)
        for i in range(2):
            _, mod, _, rd = _pb(x[i], dt, periods, T_c=N * dt)
            np.testing.assert_allclose(r.modulus[i], mod, rtol=RTOL, atol=RTOL * mod.max())
            np.testing.assert_array_equal(r.ridge().period[i], rd["periods"].to_numpy())

    check()


# ----------------------------------------------------------------- coverage warnings (issue 14)
def test_coverage_ceiling_grid_and_ridge_fractions(rng):
    """The COI ceiling is the analytic m * dt * max(h - 1, n - 1 - h), h = n // 2 (pyBOAT's two
    branches); a short movie, a trend and a well-sampled sine give the warnings they should."""
    from epitool.oscillations import coverage
    from epitool.wavelets import coi_slope

    w0 = 2 * np.pi
    m = 4 * np.pi / (np.sqrt(2) * (w0 + np.sqrt(2 + w0 ** 2)))
    assert coi_slope() == pytest.approx(m, rel=1e-15)
    # 16 frames, dt = 1.5, periods 3-11: the ceiling is 0.698 x 10.5 = 7.33
    x = np.sin(2 * np.pi * np.arange(16) / 5.0) + 0.1 * rng.standard_normal(16)
    periods = np.linspace(3, 11, 40)
    res = wavelet(x[None], 1.5, periods, keep_modulus=False)
    ceiling = m * 1.5 * 7
    with pytest.warns(EpitoolWarning) as got:
        cov = coverage(res, time_unit="min")
    assert cov["coi_ceiling"] == pytest.approx(ceiling, rel=1e-12)
    above = int(np.sum(periods >= ceiling))
    assert above == 18 and cov["grid_fraction_in_coi"] == pytest.approx(above / 40)
    text = [str(w.message) for w in got]
    assert not any("too short" in t for t in text)             # 18 of 40: not most of the grid
    # a grid reaching twice as far: most of it is inside the cone everywhere
    with pytest.warns(EpitoolWarning) as got:
        wide = wavelet(x[None], 1.5, np.linspace(3, 20, 40), keep_modulus=False)
        cov = coverage(wide, time_unit="min")
    msg = next(str(w.message) for w in got if "too short" in str(w.message))
    n_above = int(np.sum(np.linspace(3, 20, 40) >= ceiling))
    assert n_above > 20 and f"{n_above} of its 40 periods are longer than {ceiling:.3g} min" in msg
    assert "periods='START:STOP:COUNT'" in msg
    # a slow trend: 50 tiles of noisy ramps peak at the ceiling of the periods outside the cone
    t = np.arange(40.0)
    ramps = t[None] * rng.uniform(0.5, 1.5, (50, 1)) + 0.2 * rng.standard_normal((50, 40))
    res = wavelet(ramps, 1.0, np.linspace(2, 20, 60), T_c=None, keep_modulus=False)
    dom = res.dominant_period(exclude_coi=True)
    with pytest.warns(EpitoolWarning) as got:
        cov = coverage(res, dom, exclude_coi=True)
    assert any("signals have their dominant period at the cone-of-influence ceiling (13.3"
               in str(w.message) for w in got), [str(w.message) for w in got]
    usable = np.linspace(2, 20, 60)[np.linspace(2, 20, 60) <= cov["coi_ceiling"]]
    assert cov["tiles_at_ceiling"] == int(np.sum(dom >= usable[-2])) >= 40
    # a sine of period 10 over 200 samples: nothing to warn about
    sines = np.sin(2 * np.pi * np.arange(200) / 10.0)[None] + 0.05 * rng.standard_normal((3, 200))
    res = wavelet(sines, 1.0, np.linspace(2, 60, 80), keep_modulus=False)
    cov = coverage(res)                        # filterwarnings = error: a warning would fail
    assert cov["grid_fraction_in_coi"] == 0 and cov["tiles_at_ceiling"] == 0
    # the cone ends at P = m t: the points within 10 / m samples of either end are inside
    assert cov["ridge_fraction_in_coi"] == pytest.approx(2 * np.ceil(10 / m) / 200, abs=0.02)


def test_oscillations_cli_warns_once_in_cli_syntax(tmp_path, capsys):
    import json

    from epitool.cli import main
    from epitool.io import write_tiff

    rng = np.random.default_rng(4)
    t = np.arange(10)
    img = (np.sin(2 * np.pi * t / 4.0)[:, None, None] + 0.1 * rng.standard_normal((10, 32, 32)))
    src = write_tiff(tmp_path / "short.tif", img.astype(np.float32), frame_interval=1.0)
    out = tmp_path / "osc"
    assert main(["oscillations", str(src), "--grid", "2", "--periods", "2:9:30", "--no-lisa",
                 "--no-figures", "--out", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    short = [ln for ln in err if "too short for its period grid" in ln]
    assert len(short) == 1 and short[0].startswith("epitool oscillations: warning: the movie (10 frames")
    assert "--periods START:STOP:COUNT" in short[0]
    rec = json.loads((out / "run.json").read_text())
    assert sum("too short" in w for w in rec["warnings"]) == 1
    a = rec["analysis"]
    assert a["coi_ceiling"] == pytest.approx(0.6981 * 4, rel=1e-3)   # m dt max(h - 1, n - 1 - h), h = 5
    assert a["grid_fraction_in_coi"] > 0.5


def test_tile_sums_kernel_matches_numpy_reduction(rng):
    """The compiled tile sums against NumPy's reduceat: bit for bit for integer images (exact
    sums), to rounding for float images with NaN and inf (not counted)."""
    from epitool.oscillations import _tile_sums

    def naive(img, ey, ex):
        sub = np.asarray(img, float)[:ey[-1], :ex[-1]]
        good = np.isfinite(sub)
        s = np.add.reduceat(np.add.reduceat(np.where(good, sub, 0.0), ey[:-1], axis=0), ex[:-1], axis=1)
        c = np.add.reduceat(np.add.reduceat(good.astype(np.int64), ey[:-1], axis=0), ex[:-1], axis=1)
        return s, c

    ey = np.round(np.linspace(0, 97, 6)).astype(int)
    ex = np.array([0, 3, 30, 31, 80])              # uneven tiles; the last columns are dropped
    u16 = rng.integers(0, 65535, (101, 90)).astype(np.uint16)
    f = rng.standard_normal((101, 90))
    f[rng.random(f.shape) < 0.2] = np.nan
    f[5, 5], f[60, 40] = np.inf, -np.inf
    for img in (u16, u16.astype(np.int32), u16 > 30000):
        s, c = _tile_sums(img, ey, ex)
        rs, rc = naive(img, ey, ex)
        np.testing.assert_array_equal(s, rs)
        np.testing.assert_array_equal(c, rc)
    for img in (f, f.astype(np.float32)):
        s, c = _tile_sums(img, ey, ex)
        rs, rc = naive(img, ey, ex)
        np.testing.assert_allclose(s, rs, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(c, rc)


def test_row_quantiles_equal_numpy_nanquantile(rng):
    """The vectorised quantiles of ensemble_dynamics equal np.nanquantile bit for bit."""
    from epitool.oscillations import _q

    for trial in range(40):
        a = rng.standard_normal((int(rng.integers(1, 20)), int(rng.integers(1, 40))))
        a[rng.random(a.shape) < rng.uniform(0, 0.9)] = np.nan
        a[0] = np.nan if trial % 3 == 0 else a[0]
        if trial % 4 == 0:
            a[rng.random(a.shape) < 0.05] = np.inf
        for q in (0.0, 0.25, 0.5, 0.75, 0.9, 1.0):
            ok = np.isfinite(a).any(axis=1)
            ref = np.full(a.shape[0], np.nan)
            with np.errstate(invalid="ignore"):
                if ok.any():
                    ref[ok] = np.nanquantile(a[ok], q, axis=1)
                got = _q(a, q)
            np.testing.assert_array_equal(got, ref)
