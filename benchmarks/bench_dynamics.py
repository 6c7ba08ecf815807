"""Benchmark: MSD + Q (+ Fs) for 2,000 tracks x 500 frames, against the NumPy reference.

    python benchmarks/bench_dynamics.py [--quick] [--out DIR]

Tables (Markdown, printed and written to ``DIR/bench_dynamics.md``):

1. Speed: ``lag_statistics`` (one numba pass: MSD and Q, then MSD, Q and Fs) over every lag
   of 2,000 Brownian tracks x 500 frames with 5 % of positions missing (quick: 500 x 200);
   the NumPy reference twin (``epitool._reference.dynamics``, vectorised over cells) on a subset
   of lags, with the kernel timed on the same subset for the ratio. Bar: <= 2 s.
2. Accuracy: MSD / 4DΔt and Fs against exp(-k²DΔt) on the same tracks.
3. S(k) peak vs ``max_frames`` (accuracy vs time of the Fs wavenumber).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from epitool import dynamics as D

from epitool._reference.dynamics import naive_lag_kernel

try:  # as the package module epitool.benchmarks.bench_dynamics
    from .common import Column, Table, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, report  # noqa: E402


def brownian_table(n, T, Dc=0.25, missing=0.05, seed=0):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, np.sqrt(2 * Dc), (T, n, 2)), axis=0)
    pos[rng.random((T, n)) < missing] = np.nan
    f, i = np.meshgrid(np.arange(T), np.arange(n), indexing="ij")
    df = pd.DataFrame({"frame": f.ravel(), "track_id": i.ravel(),
                       "y": pos[..., 0].ravel(), "x": pos[..., 1].ravel()})
    return df[np.isfinite(df["y"])].reset_index(drop=True), pos


def _best(fn, repeat):
    best, res = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    return best, res


def run(quick: bool = False, out: Path | None = None) -> dict:
    n, T = (500, 200) if quick else (2000, 500)
    Dc, k, a = 0.25, 1.0, 0.5
    df, pos = brownian_table(n, T, Dc)
    D.lag_statistics(df.iloc[:2000], a=a, k=k)                  # JIT / cache load
    rep = 2 if quick else 3
    t_mq, stats = _best(lambda: D.lag_statistics(df, a=a), rep)
    t_mqf, stats_f = _best(lambda: D.lag_statistics(df, a=a, k=k), rep)
    pos_d, _ = D._dense(D.validate_tracks(df))
    lags = np.arange(1, T)
    t_ref, ref = _best(lambda: naive_lag_kernel(pos_d, lags, 0, T, a, 0.0, True), 1)
    outk = np.zeros((4, len(lags), T))
    t_kern, _ = _best(lambda: D._lag_kernel(pos_d, lags, 0, T, a, 0.0, True, outk, D._j0_table()), rep)
    same = bool(np.allclose(outk[:2], ref[:2], rtol=1e-10, atol=1e-12))
    tables = [Table(f"MSD + Q speed: {n} tracks x {T} frames, 5 % positions missing, every lag "
                    f"(1..{T - 1})",
                    ["computation", "lags", Column("seconds", "s", "{:.3f}"),
                     Column("NumPy reference / this", "x", "{:.0f}x")],
                    [["lag_statistics: MSD + Q", T - 1, t_mq, None],
                     ["lag_statistics: MSD + Q + Fs (J0)", T - 1, t_mqf, None],
                     ["numba kernel alone: MSD + Q", T - 1, t_kern, t_ref / t_kern],
                     ["NumPy reference twin: MSD + Q", T - 1, t_ref, 1.0]],
                    kind="ratio", ratio=["NumPy reference / this"], labels=["computation"],
                    notes=f"lag_statistics / NumPy twin: {t_ref / t_mq:.0f}x faster (whole call incl. "
                          f"validation); kernel and twin agree: {same}.\n"
                          f"Bar: <= 2 s for MSD + Q at 2,000 x 500 (this run: {n} x {T}, {t_mq:.2f} s).")]
    short = stats_f[stats_f["lag"] <= 20]
    err_msd = float(np.abs(short["msd"] / (4 * Dc * short["lag"]) - 1).max())
    err_fs = float(np.abs(short["fs"] - np.exp(-k**2 * Dc * short["lag"])).max())
    tables.append(Table("Accuracy on the same tracks (lags 1..20)",
                        ["check", Column("max deviation", fmt="{:.4f}")],
                        [["MSD / 4DΔt - 1", err_msd], [f"Fs - exp(-k²DΔt), k = {k}", err_fs]]))
    # S(k) peak vs number of frames averaged, on a jittered-grid tissue of spacing 20
    from epitool.synthetic import random_points

    frames = [pd.DataFrame({"frame": t, **dict(zip(("y", "x"), random_points((600, 600), 900, seed=t).T))})
              for t in range(20)]
    cells = pd.concat(frames, ignore_index=True)
    k_true = 2 * np.pi / 20
    sk_rows = []
    for mf in (1, 5, 20):
        t_sk, sk = _best(lambda: D.structure_factor(cells, box=(600, 600), max_frames=mf), 1)
        sk_rows.append((mf, sk.k_peak / k_true, t_sk))
    tables.append(Table("S(k) peak vs frames averaged (900 centroids/frame, spacing 20, box known)",
                        ["max_frames", Column("k_peak / (2π/20)", fmt="{:.3f}"),
                         Column("seconds", "s", "{:.3f}")], sk_rows,
                        kind="accuracy_vs_time", time=["seconds"], accuracy=["k_peak / (2π/20)"],
                        labels=["max_frames"]))
    return report({"tables": tables, "n_tracks": n, "n_frames": T, "msd_q_seconds": t_mq, "msd_q_fs_seconds": t_mqf,
            "ratio_vs_numpy_reference": t_ref / t_mq, "kernel_matches_twin": same, "msd_max_rel_error": err_msd,
            "fs_max_abs_error": err_fs, "sk": sk_rows}, out, "bench_dynamics")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, < 30 s")
    ap.add_argument("--out", type=Path, default=None, help="folder for the Markdown table")
    a = ap.parse_args(argv)
    run(a.quick, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
