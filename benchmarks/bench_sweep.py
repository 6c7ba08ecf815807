"""Parameter sweeps on Dask: a 16-point sweep run serially against 2 local worker processes.

    python benchmarks/bench_sweep.py [--quick] [--out DIR]

Tables
------
1. Speed-up: the same 16-point sweep (mechanics.p0 x effects.motility.v0 x 2 seeds of a
   motile tissue) run one point after another in this process (``workers=0``), on a
   ``LocalCluster`` of 2 single-threaded worker processes started beforehand (first sweep:
   cold workers that still import epimodel and load the numba caches; second sweep, new
   folder: warm workers), and end to end with ``workers=2`` (the cluster started and
   stopped by ``epimodel.sweep``). The tables of all runs must agree (summary columns
   identical).
2. Cost of scheduling per point: ``(parallel wall - serial wall / 2) / points`` on warm
   workers, for the full points and for zero-step points (``run.steps = 0``: the point's
   fixed cost -- mesh, frame 0, files, summaries -- plus Dask's, with no simulation).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

try:  # as the package module epitool.benchmarks.bench_sweep
    from .common import Column, Table, machine_md, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, machine_md, report  # noqa: E402

GRID = ["mechanics.p0=3.7,3.8,3.9,4.0", "effects.motility.v0=0.1,0.3"]
SEEDS = 2
_SAME = ("point", "mechanics.p0", "effects.motility.v0", "run.seed", "status", "final_n_cells",
         "mean_shape_index", "pressure_fluctuation", "msd_exponent")


def _scene(folder: Path, cells: int, steps: int) -> Path:
    p = folder / "bench_sweep.toml"
    p.write_text(f"""# bench_sweep: a motile tissue
[tissue]
cells = {cells}
[mechanics]
p0 = 3.9
[effects.motility]
v0 = 0.3
Dr = 0.5
[run]
steps = {steps}
dt = 0.01
[record]
every = {max(1, steps // 20)}
chunk = 10
""")
    return p


def _timed(fn):
    t0 = time.perf_counter()
    res = fn()
    return res, time.perf_counter() - t0


def bench_many(quick: bool = False) -> Table:
    """``epitool analyze IN1 IN2 IN3 IN4`` (:func:`epitool.pipeline.analyze_many`) serially
    against a local cluster of 2 worker processes, in the same run: four moving-tissue label
    movies (:func:`epitool.synthetic_motion.moving_tissue`), one report each; the two
    ``movies.parquet`` tables are compared on every column that is not a timing."""
    from epitool.io import write_tiff
    from epitool.pipeline import analyze_many
    from epitool.synthetic_motion import moving_tissue

    side, cells, frames = (128, 40, 8) if quick else (512, 400, 30)
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench_many-"))
    try:
        paths = []
        for k in range(4):
            mt = moving_tissue((side, side), cells, frames, seed=k, noise=0.04, flow=0.05)
            paths.append(write_tiff(tmp / f"movie{k}.tif", mt.labels.astype("uint16"), kind="labels",
                                    pixel_size=0.5, frame_interval=5.0))
        analyze_many(paths[:1], tmp / "warm", workers=0)        # compile / load kernels here first
        ser, t_ser = _timed(lambda: analyze_many(paths, tmp / "serial", workers=0))
        par, t_par = _timed(lambda: analyze_many(paths, tmp / "parallel", workers=2))
        skip = ("second", "time", "wall", "cpu", "worker", "path", "out", "engine")
        cols = [c for c in ser.columns if not any(w in str(c).lower() for w in skip)]
        same = bool(ser[cols].reset_index(drop=True).equals(par[cols].reset_index(drop=True)))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rows = [["serial (workers=0)", 4, t_ser, t_ser / 4, 1.0],
            ["LocalCluster 2 x 1 thread (start and stop included)", 4, t_par, t_par / 4, t_ser / t_par]]
    return Table(f"`analyze` of four movies ({side}² px, ~{cells} cells, {frames} frames), serial vs 2 workers",
                 ["engine", "movies", Column("wall (s)", "s"), Column("wall per movie (s)", "s"),
                  Column("speed-up vs serial", "x", "{:.2f}")], rows,
                 kind="ratio", ratio=["speed-up vs serial"], labels=["engine"],
                 notes=f"Summary tables (movies.parquet, every non-timing column) equal: {same}. "
                       f"1-minute load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after; "
                       "the serial engine already runs a movie's per-frame stages on numba's threads.")


def run(quick: bool = False, out: Path | None = None) -> dict:
    import epimodel as em
    from distributed import Client, LocalCluster

    cells, steps = (200, 3000) if quick else (400, 6000)
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep-"))
    try:
        scene = _scene(tmp, cells, steps)
        kw = {"seeds": SEEDS, "progress": False}
        # compile / load the kernels in this process first (a one-point sweep)
        em.sweep(scene, ["mechanics.p0=3.9", "effects.motility.v0=0.3"], out=tmp / "warm", workers=0,
                 progress=False)
        serial, t_serial = _timed(lambda: em.sweep(scene, GRID, out=tmp / "serial", workers=0, **kw))
        n = len(serial)

        cl, t_start = _timed(lambda: LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                                  host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                                  silence_logs=logging.ERROR,
                                                  env={"NUMBA_NUM_THREADS": "1"}))
        client = Client(cl)
        client.wait_for_workers(2)
        try:
            addr = cl.scheduler_address
            cold, t_cold = _timed(lambda: em.sweep(scene, GRID, out=tmp / "cold", scheduler=addr, **kw))
            warm, t_warm = _timed(lambda: em.sweep(scene, GRID, out=tmp / "warm2", scheduler=addr, **kw))
            zero_grid = GRID + ["run.steps=0"]
            _, t_zero_p = _timed(lambda: em.sweep(scene, zero_grid, out=tmp / "zero_p", scheduler=addr, **kw))
        finally:
            client.close()
            cl.close()
        _, t_zero_s = _timed(lambda: em.sweep(scene, zero_grid, out=tmp / "zero_s", workers=0, **kw))
        e2e, t_e2e = _timed(lambda: em.sweep(scene, GRID, out=tmp / "e2e", workers=2, **kw))

        def same(t):
            return bool(t[list(_SAME)].equals(serial[list(_SAME)]))

        agree = all(same(t) for t in (cold, warm, e2e))
        cpu = {k: float(t["cpu_seconds"].mean()) for k, t in
               (("serial", serial), ("cold", cold), ("warm", warm), ("e2e", e2e))}
        per_point = float(serial["wall_seconds"].mean())
        workers_used = {k: int(t["worker"].nunique()) for k, t in (("cold", cold), ("warm", warm), ("e2e", e2e))}
        rows = [["serial, in this process (workers=0)", n, t_serial, t_serial / n, cpu["serial"], 1.0, "-"],
                ["LocalCluster 2 x 1 thread, cold workers", n, t_cold, t_cold / n, cpu["cold"],
                 t_serial / t_cold, workers_used["cold"]],
                ["LocalCluster 2 x 1 thread, warm workers", n, t_warm, t_warm / n, cpu["warm"],
                 t_serial / t_warm, workers_used["warm"]],
                ["workers=2 end to end (cluster start + stop)", n, t_e2e, t_e2e / n, cpu["e2e"],
                 t_serial / t_e2e, workers_used["e2e"]]]
        speed = Table(
            f"16-point sweep ({cells} cells, {steps} steps, motile), serial vs 2 local workers",
            ["engine", "points", Column("wall (s)", "s"), Column("wall per point (s)", "s"),
             Column("CPU per point (s)", "s"), Column("speed-up vs serial", "x", "{:.2f}"),
             "workers used"], rows,
            kind="ratio", ratio=["speed-up vs serial"], labels=["engine"],
            notes=f"One point alone: {per_point:.2f} s (mean of the serial points' own wall time). "
                  f"Starting the 2-worker LocalCluster took {t_start:.1f} s (not in the cold/warm rows). "
                  f"All tables agree with the serial one (summary columns identical): {agree}. "
                  f"The machine has {os.cpu_count()} cores: the ideal speed-up is 2; the 1-minute load "
                  f"average was {load0:.1f} before and {os.getloadavg()[0]:.1f} after (a load above 2 "
                  "means other processes shared the cores, and the speed-up is then bounded by the "
                  "cores' share the workers got; CPU per point, the points' own process time, shows "
                  "whether the work per point changed).")
        cost = (t_warm - t_serial / 2) / n
        cost0 = (t_zero_p - t_zero_s / 2) / n
        sched = Table(
            "Cost of scheduling per point, (parallel wall - serial wall / 2) / points, warm workers",
            ["points", "steps", Column("serial wall (s)", "s"), Column("2 workers wall (s)", "s"),
             Column("cost per point (ms)", "ms", "{:.1f}")],
            [["16 full", steps, t_serial, t_warm, 1e3 * cost],
             ["16 zero-step", 0, t_zero_s, t_zero_p, 1e3 * cost0]],
            notes="Zero-step points still build the mesh, record frame 0, write the folder and compute "
                  "the summaries; what the parallel run adds over half the serial time is Dask's "
                  "task round trip, the table rewrite after each point and the load imbalance of the "
                  "last points.")
        result = {"title": "Parameter sweeps on Dask (epimodel.sweep)", "intro": machine_md(),
                  "tables": [speed, sched, bench_many(quick)],
                  "outro": "Reproduce: `python benchmarks/bench_sweep.py` (`--quick`: 200 cells, 3000 steps).",
                  "points": n, "cells": cells, "steps": steps, "serial_s": t_serial, "cold_s": t_cold,
                  "warm_s": t_warm, "end_to_end_s": t_e2e, "cluster_start_s": t_start,
                  "speedup_warm": t_serial / t_warm, "speedup_end_to_end": t_serial / t_e2e,
                  "scheduling_cost_per_point_s": cost, "zero_step_cost_per_point_s": cost0,
                  "point_s": per_point, "cpu_per_point_s": cpu,
                  "load_average_before": load0, "results_agree": agree, "workers_used": workers_used}
        return report(result, out, "bench_sweep")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--only-many", action="store_true", help="only the four-movie analyze table")
    a = ap.parse_args()
    if a.only_many:
        from epitool.bench import render_markdown

        print(render_markdown({"title": "analyze of four movies", "tables": [bench_many(a.quick)]}))
    else:
        run(a.quick, a.out)
