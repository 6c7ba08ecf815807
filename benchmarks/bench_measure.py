"""Benchmarks of the foundation: measure_cells speed and accuracy, and movie reading.

    python benchmarks/bench_measure.py [--quick] [--out DIR]

Tables:
1. measure_cells on a 2048 x 2048 frame with ~10,000 cells, side by side with
   scikit-image's regionprops_table (same properties) in the same run: seconds and ratio.
2. Reading a 100-frame 1024 x 1024 uint16 stack frame by frame (memory-mapped
   uncompressed, and zlib-compressed page by page) against tifffile.imread of the whole
   stack: MB/s and ratio.
3. Peak memory of measuring a stack in a fresh process versus the stack's size (frames are
   read one at a time, so memory stays near one frame).
4. Accuracy versus cost of the perimeter/shape-index estimator against cell size in pixels:
   relative error of perimeter and area of disks and hexagons, and time per cell.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

try:  # as the package module epitool.benchmarks.bench_measure
    from .common import Column, Table, best_time, machine_md, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, best_time, machine_md, report  # noqa: E402


def bench_measure(quick: bool) -> tuple[Table, dict]:
    from skimage.measure import regionprops_table

    from epitool import Movie, measure_cells
    from epitool.synthetic import voronoi_tissue

    size, n = (1024, 2500) if quick else (2048, 10000)
    lab = voronoi_tissue((size, size), n, seed=1)
    img = np.random.default_rng(0).random(lab.shape)
    movie = Movie(labels=lab, images={"actin": img}, pixel_size=0.5)
    measure_cells(movie)  # compile / warm caches
    t_ours = best_time(lambda: measure_cells(movie), repeat=3)
    t_geom = best_time(lambda: measure_cells(movie, neighbors=False), repeat=3)
    props = ["label", "area", "perimeter", "centroid", "axis_major_length", "axis_minor_length",
             "orientation", "intensity_mean"]
    t_sk = best_time(lambda: regionprops_table(lab, intensity_image=img, properties=props), repeat=1)
    rows = [[f"{size}x{size}, {n} cells", "epitool measure_cells (all columns)", t_ours, t_sk / t_ours],
            ["", "epitool without n_neighbors", t_geom, t_sk / t_geom],
            ["", "skimage regionprops_table", t_sk, 1.0]]
    table = Table("measure_cells versus scikit-image (one frame)",
                  ["frame", "method", Column("seconds", "s"), Column("speed-up vs skimage", "x")], rows,
                  kind="ratio", ratio=["speed-up vs skimage"], labels=["frame", "method"],
                  notes=f"Bar: <= 1.5 s for 2048x2048 with 10,000 cells. Cells per second: {n / t_ours:.3g}.")
    return table, {"measure_s": t_ours, "skimage_s": t_sk, "cells": n, "size": size}


def bench_read(quick: bool) -> tuple[Table, dict]:
    import tifffile

    from epitool import read_movie
    from epitool.io import write_tiff

    t_frames, size = (20, 512) if quick else (100, 1024)
    rng = np.random.default_rng(0)
    stack = rng.integers(0, 4000, (t_frames, size, size), dtype=np.uint16)
    mb = stack.nbytes / 1e6
    rows, res = [], {}
    with tempfile.TemporaryDirectory() as d:
        for comp in (None, "zlib"):
            p = write_tiff(Path(d) / f"s_{comp}.tif", stack, pixel_size=0.5, frame_interval=1.0,
                           compression=comp)

            def ours():
                m = read_movie(p)
                s = 0
                for fr in m.images["intensity"]:
                    s += int(fr.max())  # touch every pixel
                return s

            def whole():
                a = tifffile.imread(p)
                return sum(int(fr.max()) for fr in a)

            t_o = best_time(ours, repeat=2)
            t_w = best_time(whole, repeat=2)
            name = "uncompressed (memory-mapped)" if comp is None else "zlib (page by page)"
            rows.append([name, mb / t_o, mb / t_w, t_w / t_o])
            res[str(comp)] = {"epitool_MBps": mb / t_o, "tifffile_MBps": mb / t_w}
    table = Table(f"Reading a {t_frames}-frame {size}x{size} uint16 stack ({mb:.0f} MB), frame by frame",
                  ["file", Column("epitool MB/s", "MB/s"), Column("tifffile.imread MB/s", "MB/s"),
                   Column("ratio", "x")], rows, kind="ratio", ratio=["ratio"], labels=["file"],
                  notes="Both read every pixel of every frame (max per frame); epitool reads one frame "
                        "at a time through `read_movie(...).images[...]`, tifffile.imread loads the "
                        "whole stack first. The file is in the page cache (warm read).")
    return table, res


_MEM_CHILD = r"""
import sys, json
import epitool

def status():
    out = {}
    for line in open("/proc/self/status"):
        k, _, v = line.partition(":")
        if k in ("VmHWM", "RssAnon", "RssFile"):
            out[k] = int(v.split()[0]) / 1024.0
    return out

m = epitool.read_movie(sys.argv[1])
peak_anon = 0.0
rows = 0
for t in range(m.n_frames):
    rows += len(epitool.measure_cells(m, frames=[t]))
    peak_anon = max(peak_anon, status()["RssAnon"])
s = status()
print(json.dumps({"peak_anon_mb": peak_anon, "hwm_mb": s["VmHWM"], "file_mb_mapped": s["RssFile"],
                  "rows": rows}))
"""


def bench_memory(quick: bool) -> tuple[Table, dict]:
    import tifffile

    from epitool.synthetic import voronoi_tissue

    lengths, size, n = ((4, 16), 512, 600) if quick else ((15, 60), 2048, 10000)
    frame = voronoi_tissue((size, size), n, seed=2).astype(np.uint16)
    rows, res = [], {}
    for t_frames in lengths:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "big_masks.tif"
            # written frame by frame, so the benchmark itself never holds the stack
            with tifffile.TiffWriter(p) as tw:
                for t in range(t_frames):
                    tw.write(np.roll(frame, t, axis=1), contiguous=True, photometric="minisblack")
            file_mb = p.stat().st_size / 1e6
            t0 = time.perf_counter()
            child = subprocess.run([sys.executable, "-c", _MEM_CHILD, str(p)], capture_output=True,
                                   text=True, check=True)
            elapsed = time.perf_counter() - t0
            got = json.loads(child.stdout.strip().splitlines()[-1])
        rows.append([f"{t_frames} x {size}x{size} uint16", file_mb, got["peak_anon_mb"],
                     got["file_mb_mapped"], got["hwm_mb"], elapsed / t_frames])
        res[t_frames] = {"file_mb": file_mb, **got}
    table = Table("Memory of `measure_cells` on stacks of two lengths (fresh process each)",
                  ["stack", Column("file MB", "MB"), Column("peak anonymous RSS MB", "MB"),
                   Column("mapped file pages MB", "MB"), Column("VmHWM MB", "MB"),
                   Column("s/frame (incl. start-up)", "s")], rows,
                  notes="Anonymous memory (what the process allocates) does not grow with the stack "
                        "length: frames are read one at a time. The memory-mapped file pages are clean "
                        "page cache, which the kernel drops under pressure, so a stack larger than half "
                        "the RAM is measured the same way.")
    return table, res


def bench_accuracy(quick: bool) -> tuple[Table, dict]:
    from epitool.measure import measure_cells
    from epitool.synthetic import ellipse_mask, regular_hexagon_mask

    diameters = [10, 20, 30, 60, 100] if quick else [8, 10, 15, 20, 30, 45, 60, 100, 200]
    n_orient = 6 if quick else 24
    rows, res = [], {}
    for d in diameters:
        err_p_hex, err_q, err_p_disk, err_a_disk = [], [], [], []
        for k in range(n_orient):
            a = k * (np.pi / 3) / n_orient
            hexm = regular_hexagon_mask(d, angle=a, shape=(d + 9, d + 9)).astype(np.int32)
            row = measure_cells(hexm, neighbors=False).iloc[0]
            err_p_hex.append(row["perimeter"] / (3 * d) - 1)
            err_q.append(row["shape_index"] / math.sqrt(8 * math.sqrt(3)) - 1)
            off = k / n_orient
            disk = ellipse_mask(d / 2, d / 2, shape=(d + 9, d + 9),
                                center=(d / 2 + 4 + off, d / 2 + 4 + 0.37 * off)).astype(np.int32)
            row = measure_cells(disk, neighbors=False).iloc[0]
            err_p_disk.append(row["perimeter"] / (math.pi * d) - 1)
            err_a_disk.append(row["area"] / (math.pi * d * d / 4) - 1)
        # cost per cell at this size: a tiling of such cells, ~2 Mpx
        from epitool.synthetic import voronoi_tissue

        n_cells = max(50, int(2e6 / (0.83 * d * d)))
        side = int(math.sqrt(n_cells * 0.83 * d * d))
        tissue = voronoi_tissue((side, side), n_cells, seed=3)
        measure_cells(tissue, neighbors=False)
        t = best_time(lambda: measure_cells(tissue, neighbors=False), repeat=2)
        rows.append([d, np.max(np.abs(err_p_hex)) * 100, np.mean(err_q) * 100,
                     np.max(np.abs(err_p_disk)) * 100, np.max(np.abs(err_a_disk)) * 100,
                     t / n_cells * 1e6])
        res[d] = rows[-1][1:]
    errs = ["hexagon P max abs err %", "hexagon q mean err %", "disk P max abs err %",
            "disk area max abs err %"]
    table = Table("Perimeter / shape-index accuracy versus cell size (pixels per diameter)",
                  [Column("diameter px", "px"), *(Column(e, "%") for e in errs), Column("µs per cell", "µs")],
                  rows, kind="accuracy_vs_time", time=["µs per cell"], accuracy=errs[:3],
                  labels=["diameter px"],
                  notes="Errors over orientations (hexagons) and sub-pixel offsets (disks). "
                        "Recommended: >= 30 px per cell diameter for shape indices within 0.5 % on "
                        "average (2.5 % for a single cell).")
    return table, res


def run(quick: bool = False, out: Path | None = None) -> dict:
    tables, results = [], {}
    for name, fn in (("measure", bench_measure), ("read", bench_read), ("memory", bench_memory),
                     ("accuracy", bench_accuracy)):
        table, res = fn(quick)
        tables.append(table)
        results[name] = res
    results.update(title="Foundation: measurement and reading", intro=machine_md(), tables=tables)
    return report(results, out, "bench_measure")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes (< 30 s)")
    ap.add_argument("--out", type=Path, default=None, help="write bench_measure.md here")
    a = ap.parse_args()
    run(a.quick, a.out)
