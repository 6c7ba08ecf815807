"""Benchmark: epitool.wavelet against pyBOAT's per-signal loop, and accuracy versus time.

Run ``python benchmarks/bench_oscillations.py [--quick] [--out DIR]``.

Speed: the same analysis both ways in the same run -- sinc detrending (cut-off = the
duration), Morlet spectrum, maximum ridge readout (period, power, amplitude, phase) and
the time-averaged spectrum -- for 400 signals x 60 points x 200 periods and 1000 x 600 x 200.
pyBOAT runs its documented per-signal loop (``WAnalyzer.compute_spectrum`` +
``get_maxRidge`` + ``get_averaged_spectrum``); epitool runs ``wavelet(...)`` once over the
batch and builds the ridge table. Both are single threaded. pyBOAT is timed in short
slices of signals (best of repeats per slice, summed), epitool's batch between the slices
(best of the runs), after a warm-up (numba compilation and first touch of memory
excluded; the Morlet kernels are rebuilt in every timed call, the cache cleared). The
implementation before issue 21 (FFT path only, one thread; frozen in
``epitool._reference.wavelets``) is timed the same way (``epitool_before_s``). ``--quick`` uses fewer signals and times pyBOAT on a subset, scaled per signal
(its loop is linear).

Accuracy: sines of random period (and noisy sines with a linear trend, sigma = 0.5 of the
amplitude) at N = 60 and 600 samples; period grids of 25 / 50 / 200 / 1000 periods;
argmax versus parabolic sub-grid interpolation; error of the dominant period (time-averaged
spectrum outside the cone of influence) and of the ridge in the central half of the signal.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np

try:  # as the package module epitool.benchmarks.bench_oscillations
    from .common import Column, Table, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, report  # noqa: E402


def _best(f, repeat):
    best = np.inf
    out = None
    for _ in range(repeat):
        out = None          # release the previous result first (its memory is reused)
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def _pyboat_loop(X, dt, periods, T_c):
    import pyboat

    out = []
    for x in X:
        wa = pyboat.WAnalyzer(periods.copy(), dt)
        mod, _ = wa.compute_spectrum(x, T_c=T_c, do_plot=False)
        rd = wa.get_maxRidge()
        out.append((mod, rd, wa.get_averaged_spectrum(), wa.ana_signal))
    return out


def _ours(X, dt, periods, T_c, keep_modulus):
    from epitool.wavelets import clear_kernel_cache, wavelet

    clear_kernel_cache()            # cold: the kernels are built in every timed call
    r = wavelet(X, dt, periods, T_c=T_c, keep_modulus=keep_modulus)
    table = r.to_frame()
    return r, table


def _ours_before(X, dt, periods, T_c):
    """The implementation before issue 21: FFT path for every length, one thread (the frozen
    transform of ``epitool._reference.wavelets`` with its direct path switched off and
    ``workers=1``)."""
    import epitool._reference.wavelets as R

    saved = R.DIRECT_MAX_N
    R.DIRECT_MAX_N = 0
    try:
        r = R.wavelet_before(X, dt, periods, T_c=T_c, keep_modulus=False, workers=1)
        return r, r.to_frame()
    finally:
        R.DIRECT_MAX_N = saved


def speed(quick: bool) -> list[dict]:
    logging.getLogger("pyboat").setLevel(logging.ERROR)
    logging.disable(logging.WARNING)
    rng = np.random.default_rng(0)
    rows = []
    # --quick: the same two cases, fewer signals (keeps the suite's quick run short)
    for n, N in (((100, 60), (200, 600)) if quick else ((400, 60), (1000, 600))):
        periods = np.linspace(2, 30, 200)
        t = np.arange(N)
        X = (rng.standard_normal((n, N)) + np.sin(2 * np.pi * t / rng.uniform(4, 25, (n, 1)))
             + 0.01 * t)
        n_pb = n if not quick else min(n, 100 if N == 60 else 20)
        time_modulus = not (quick and N == 600)
        rep_pb = 2 if (quick or N == 600) else 3
        _ours(X[:8], 1.0, periods, N, False)                      # compile + warm up
        if not quick:
            _ours(X, 1.0, periods, N, True)                       # touch the big arrays once
        # The machine is shared: load comes and goes within a second. pyBOAT's loop is timed
        # in slices of ~0.1-0.2 s, each the best of `rep_pb` repeats, and summed; epitool's
        # whole batch (~0.1-1 s) is timed between slices, best of all runs. Both thus get
        # the same chance of a quiet window.
        slice_n = 25 if N == 60 else 10
        starts = list(range(0, n_pb, slice_n))
        every = max(1, len(starts) // 3)
        best_slice = [np.inf] * len(starts)
        pb = [None] * n_pb
        t_lean, t_mod, t_before = np.inf, np.inf, np.inf
        _ours_before(X[:8], 1.0, periods, N)
        for _ in range(rep_pb):
            for k, a in enumerate(starts):
                tp, res = _best(lambda: _pyboat_loop(X[a:a + slice_n], 1.0, periods, N), 1)
                best_slice[k] = min(best_slice[k], tp)
                pb[a:a + slice_n] = res
                if k % every == 0:
                    t_lean = min(t_lean, _best(lambda: _ours(X, 1.0, periods, N, False), 1)[0])
                    t_before = min(t_before, _best(lambda: _ours_before(X, 1.0, periods, N), 1)[0])
            if time_modulus:
                # back to back: the first run may pay the VM's first touch of ~1 GB
                tm = _best(lambda: _ours(X, 1.0, periods, N, True), 1 if quick else 2)[0]
                t_mod = min(t_mod, tm)
        t_pb = float(np.sum(best_slice))
        r, _ = _ours(X[:n_pb], 1.0, periods, N, True)              # for the agreement check
        if not time_modulus:
            t_mod = float("nan")                                  # not timed with --quick
        t_pb_full = t_pb * n / n_pb
        # what storing the modulus costs by itself on this machine: writing a fresh array of
        # its size (page faults of a VM's first touch dominate the stored-modulus timings)
        t_touch = _best(lambda: np.empty((n, periods.size, N)).fill(0.0), 2)[0]
        # agreement on the signals pyBOAT analysed
        e_mod = max(np.abs(r.modulus[i] - pb[i][0]).max() / pb[i][0].max() for i in range(n_pb))
        rid = r.ridge()
        e_per = max(np.abs(rid.period[i] - pb[i][1]["periods"].to_numpy()).max() for i in range(n_pb))
        e_pow = max((np.abs(rid.power[i] - pb[i][1]["power"].to_numpy())
                     / pb[i][1]["power"].to_numpy()).max() for i in range(n_pb))
        e_det = max(np.abs(r.signal[i] - pb[i][3]).max() / np.abs(pb[i][3]).max() for i in range(n_pb))
        rows.append(dict(case=f"{n} x {N} x {periods.size}", pyboat_s=t_pb_full,
                         pyboat_signals_timed=n_pb, epitool_before_s=t_before, epitool_s=t_lean,
                         epitool_modulus_s=t_mod, speedup_before=t_pb_full / t_before,
                         speedup=t_pb_full / t_lean, speedup_modulus=t_pb_full / t_mod,
                         touch_modulus_array_s=t_touch,
                         max_rel_modulus=e_mod, max_abs_ridge_period=e_per,
                         max_rel_ridge_power=e_pow, max_rel_detrended=e_det))
    return rows


def _sines(rng, n, N, noisy):
    t = np.arange(N, dtype=float)
    T = rng.uniform(4, 15, n) if N == 60 else rng.uniform(4, 25, n)
    x = np.sin(2 * np.pi * t[None] / T[:, None] + rng.uniform(0, 2 * np.pi, (n, 1)))
    if noisy:
        x = x + 0.5 * rng.standard_normal(x.shape) + rng.uniform(0.5, 2, (n, 1)) * t[None] / N
    return T, x


def accuracy(quick: bool) -> list[dict]:
    from epitool.wavelets import wavelet

    rng = np.random.default_rng(1)
    n = 30 if quick else 300
    rows = []
    for N in (60, 600):
        for noisy in (False, True):
            T, X = _sines(rng, n, N, noisy)
            for n_p in (25, 50, 200, 1000):
                if quick and n_p == 1000:
                    continue
                periods = np.linspace(2, 30, n_p)
                step = periods[1] - periods[0]
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    wavelet(X[:4], 1.0, periods, T_c=N if noisy else None, keep_modulus=False)
                    t0 = time.perf_counter()
                    r = wavelet(X, 1.0, periods, T_c=N if noisy else None, keep_modulus=False)
                    el = time.perf_counter() - t0
                c = slice(N // 4, 3 * N // 4)
                for interp in (False, True):
                    t1 = time.perf_counter()
                    dom = r.dominant_period(exclude_coi=True, interpolate=interp)
                    rp = r.ridge(interpolate=interp).period[:, c]
                    el2 = time.perf_counter() - t1
                    e_dom = np.abs(dom - T) / T
                    e_rid = np.abs(rp - T[:, None]) / T[:, None]
                    rows.append(dict(
                        N=N, signal="noisy+trend" if noisy else "pure", n_periods=n_p,
                        ridge="interpolated" if interp else "argmax",
                        dom_median_rel=float(np.median(e_dom)), dom_max_rel=float(np.max(e_dom)),
                        dom_frac_within_2pct=float(np.mean(e_dom < 0.02)),
                        ridge_max_err_steps=float(np.nanmax(np.abs(rp - T[:, None])) / step),
                        ridge_median_rel=float(np.nanmedian(e_rid)),
                        ridge_max_rel=float(np.nanmax(e_rid)),
                        time_s=el + el2))
    return rows


def _table(title, rows, fmt=None, **kw) -> Table:
    """A level-2 table of a list of dicts (one column per key of the first row); floats
    printed by ``fmt[key]`` or with 3 significant digits; a key ending in ``_s`` is seconds."""
    keys = list(rows[0]) if rows else []
    fmt = fmt or {}
    units = {k: "s" if k.endswith("_s") else "x" if k.startswith("speedup") else None for k in keys}
    cols = [Column(k, units[k], fmt.get(k, "{:.3g}")) for k in keys]
    return Table(title, cols, [[r[k] for k in keys] for r in rows], level=2, **kw)


def run(quick: bool = False, out: Path | None = None) -> dict:
    t0 = time.perf_counter()
    sp = speed(quick)
    acc = accuracy(quick)
    tables = [
        _table("Oscillations: epitool.wavelet vs pyBOAT per-signal loop (same run)", sp,
               {"pyboat_s": "{:.3f}", "epitool_before_s": "{:.3f}", "epitool_s": "{:.3f}",
                "epitool_modulus_s": "{:.3f}", "speedup_before": "{:.1f}", "speedup": "{:.1f}",
                "speedup_modulus": "{:.1f}"},
               kind="ratio", ratio=["speedup", "speedup_modulus"], labels=["case"],
               notes="epitool_before: the implementation before issue 21 (FFT path for every "
                     "length, one thread), timed in the same run between the same slices. Bars: "
                     "speedup >= 40x at 400 x 60 x 200, >= 25x at 1000 x 600 x 200."),
        _table("Accuracy versus time (period grid 2..30, dt = 1)", acc, {"time_s": "{:.3f}"},
               kind="accuracy_vs_time", time=["time_s"],
               accuracy=["dom_median_rel", "dom_max_rel", "dom_frac_within_2pct"],
               labels=["N", "signal", "n_periods"],
               notes="Recommended defaults: **ridge interpolation on** (the CLI's; --no-interpolate "
                     "turns it off) — parabolic interpolation of the ridge across the period grid cuts "
                     "the period error of a 25-point grid from a few % to well under 1 % at no extra "
                     "cost; **~50-200 periods** over the range of interest: beyond that the error is "
                     "set by the signal (noise, finite length), not the grid, while the time grows "
                     "linearly with the number of periods.")]
    return report({"speed": sp, "accuracy": acc, "tables": tables,
                   "outro": f"(total {time.perf_counter() - t0:.1f} s, quick={quick})"},
                  out, "bench_oscillations")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    run(a.quick, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
