"""Segmentation accuracy versus noise and versus settings (F1 at IoU 0.5, and time).

    python benchmarks/bench_segment.py [--quick] [--out DIR]

Synthetic membrane images (epitool.synthetic.membrane_image: 2-px outlines of a Voronoi
tissue, Gaussian PSF sigma 1.5 px, Gaussian noise of sd ``noise`` relative to the outline
brightness 1) are segmented by the built-in watershed; F1 against the true labels at
IoU 0.5 (epitool.match_scores).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

try:  # as the package module epitool.benchmarks.bench_segment
    from .common import Column, Table, machine_md, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, machine_md, report  # noqa: E402


def _case(seed, size, n):
    from epitool.synthetic import voronoi_tissue

    lab = voronoi_tissue((size, size), n, seed=seed)
    return lab, np.sqrt(size * size / n) * 1.1


def run(quick: bool = False, out: Path | None = None) -> dict:
    import epitool.segmentation as sg
    from epitool.synthetic import membrane_image

    size, n = (256, 100) if quick else (768, 900)
    seeds = [21] if quick else [21, 22, 23]
    noises = [0.0, 0.1, 0.2, 0.3, 0.5] if not quick else [0.0, 0.2, 0.4]
    cases = [_case(s, size, n) for s in seeds]
    rows, res = [], {"noise": {}, "settings": {}}
    def score(noise):
        """F1 of every case at ``noise`` and the total segmentation time."""
        f1, t = [], 0.0
        for lab, d in cases:
            img = membrane_image(lab, width=2, blur=1.5, noise=noise, seed=1)
            t0 = time.perf_counter()
            seg = sg.watershed_frame(img, d)
            t += time.perf_counter() - t0
            f1.append(sg.match_scores(seg, lab)["f1"])
        return f1, t

    for noise in noises:
        f1, t = score(noise)
        rows.append([noise, float(np.mean(f1)), float(np.min(f1)), t / len(cases)])
        res["noise"][noise] = rows[-1][1:]
    tables = [Table(f"Watershed F1 (IoU 0.5) versus noise, {size}x{size} px, {n} cells, cell diameter "
                    f"~{cases[0][1]:.0f} px", ["noise sd", "F1 mean", "F1 min", Column("s/frame", "s")], rows,
                    kind="accuracy_vs_time", time=["s/frame"], accuracy=["F1 mean", "F1 min"],
                    labels=["noise sd"])]

    # settings: smoothing and seed spacing factors versus F1 and time, at noise 0.2
    orig = sg._params
    grid = [(16, 5, 0.4), (10, 5, 0.3), (10, 6, 0.3), (7, 5, 0.25), (10, 4, 0.3), (10, 8, 0.3)]
    if quick:
        grid = grid[:3]
    srows = []
    try:
        for fs, fseed, fmd in grid:
            def params(d_px, m, fs=fs, fseed=fseed, fmd=fmd):
                return (max(1.0, d_px / fs), max(1.0, d_px / fseed), max(1, int(round(fmd * d_px))),
                        0.15 * np.pi * d_px ** 2 / 4 if m is None else m)

            sg._params = params
            (f1a, ta), (f1b, tb) = score(0.2), score(0.3)
            f1, t = f1a + f1b, ta + tb
            default = (fs, fseed, fmd) == (10, 5, 0.3)
            srows.append([f"d/{fs}", f"d/{fseed}", f"{fmd} d", float(np.mean(f1)), t / len(f1),
                          "default" if default else ""])
            res["settings"][f"{fs},{fseed},{fmd}"] = srows[-1][3:5]
    finally:
        sg._params = orig
    tables.append(Table("Watershed settings versus F1 (noise 0.2 and 0.3) and time",
                        ["smoothing sigma", "seed smoothing", "seed spacing", "F1 mean",
                         Column("s/frame", "s"), ""], srows, kind="accuracy_vs_time", time=["s/frame"],
                        accuracy=["F1 mean"], labels=["smoothing sigma", "seed smoothing", "seed spacing"]))
    res.update(title="Segmentation", intro=machine_md(), tables=tables)
    return report(res, out, "bench_segment")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.quick, a.out)
