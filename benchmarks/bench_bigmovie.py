"""One big movie frame-parallel: ``epitool analyze`` of a generated 2048 x 2048 movie with
~8,000 cells per frame on a local Dask cluster of 2 single-threaded worker processes
(issue 17 part 3; the bars are for 300 frames on 2 cores: <= 8 min, <= 4 GB).

    python benchmarks/bench_bigmovie.py [--quick] [--out DIR] [--frames 8,16,24] [--cells-series 2000,4000,8000] [--no-serial]

The full 300-frame run is ``python benchmarks/bench_bigmovie.py --frames 300 --cells-series none --no-serial``.

The movie: a moving, deforming Voronoi tissue seen through a window (cells enter and leave;
:func:`epitool.synthetic_motion.moving_tissue`, seed noise 0.04 spacings per frame plus a swirl
of 0.05 spacings per frame), of which ``BASE_FRAMES`` frames are generated once per cell count
(~4 s per 2048² frame, not counted) and played forwards and backwards (0, 1, ..., K-1, K-2,
..., 1, 0, 1, ...), so every frame follows from the previous one by a small continuous
motion and the tracks run through the whole movie, as in a real recording (until
2026-12-17 the frames alternated between two unrelated tissues, which broke every track at
every frame and made tracking and dynamics unrealistically cheap). Written frame by frame (a
lazy :class:`~epitool.FrameStack`, never the whole stack in memory) as a uint16 label TIFF in
a temporary folder; pixel size 0.5 µm, 5 min per frame. No image channel: LISA and the
oscillations use 1/area.

Each ``analyze`` runs in a child process of its own, which starts its ``LocalCluster``
(2 workers x 1 thread; its start-up and a warm-up analyze of a small movie through it --
worker imports and numba cache loading -- are timed apart, not in the run), so that the
memory figures are the run's: the peak, sampled every 0.2 s and attributed to the stage
running, of the summed *allocations* (``Pss_Anon + Pss_Shmem`` of /proc/PID/smaps_rollup)
of the child, its Dask nannies and workers -- the memory the run must hold -- and of the
summed PSS (the allocations plus file pages: shared libraries counted once, and the page
cache of the memory-mapped input TIFF, which the kernel reclaims when memory is short; VmRSS
counts both once per process, so it grows by ~8 MB per 2048² uint16 frame read in every
process that read it), and each process's own VmHWM. Reported per run: wall seconds and peak memory per stage;
the growth exponents ``t ∝ size^b`` (least squares in log-log over >= 3 sizes) with frames
(fixed cells) and with cells (fixed frames and frame size); and the extrapolation to 300
frames with the fitted exponents of each stage. The machine's load average is printed with
the numbers (``os.getloadavg``): other jobs on the machine slow every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

try:  # as the package module epitool.benchmarks.bench_bigmovie
    from .common import Column, Table, fit_exponent, machine_md, report, run_child
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, fit_exponent, machine_md, report, run_child  # noqa: E402

STAGES = ("measure", "lisa", "dynamics", "oscillations")
FULL = {"shape": (2048, 2048), "cells": 8000, "frames": [8, 16, 24], "cells_series": [2000, 4000, 8000],
        "cells_frames": 8}
QUICK = {"shape": (192, 192), "cells": 70, "frames": [4, 6, 8], "cells_series": [20, 40, 70],
         "cells_frames": 4}
#: --quick: the per-frame stages only, no figures, no warm-up (a smoke test of the machinery;
#: its seconds are mostly the cluster's start and the workers' first imports)
QUICK_CONFIG = {"lisa": {"maps": False}, "dynamics": {"skip": True}, "oscillations": {"skip": True}}
_BASES: dict = {}
#: frames generated per movie (then played back and forth); --quick sizes use fewer
BASE_FRAMES, BASE_FRAMES_QUICK = 24, 6
TARGET_FRAMES = 300
BAR_SECONDS, BAR_GB = 480.0, 4.0
WORKERS = 2


# --------------------------------------------------------------------------- movies
def _pingpong(t: int, k: int) -> int:
    """Frame ``t`` of the sequence 0, 1, ..., k-1, k-2, ..., 1, 0, 1, ... (k >= 2)."""
    i = t % (2 * k - 2)
    return i if i < k else 2 * k - 2 - i


def write_movie(path: Path, shape, n_cells: int, n_frames: int, seed: int = 0) -> Path:
    """The moving tissue of the module notes, played back and forth, as a uint16 label TIFF."""
    from epitool.io import write_tiff
    from epitool.movie import FrameStack
    from epitool.synthetic_motion import moving_tissue

    k = max(2, min(int(n_frames), BASE_FRAMES_QUICK if shape[0] <= 256 else BASE_FRAMES))
    key = (tuple(shape), int(n_cells), seed)
    if key not in _BASES or len(_BASES[key]) < k:
        mt = moving_tissue(tuple(shape), int(n_cells), k, seed=seed, noise=0.04, flow=0.05,
                           periodic=False, shuffle_labels=False)
        if mt.labels.max() >= 2 ** 16:
            raise ValueError("more labels than uint16 holds")
        _BASES[key] = [f.astype(np.uint16) for f in mt.labels]
    bases = _BASES[key]
    kk = len(bases)

    def frame(t):
        return bases[_pingpong(t, kk) if kk < n_frames else t]

    stack = FrameStack(n_frames, tuple(shape), np.uint16, frame)
    return write_tiff(path, stack, kind="labels", pixel_size=0.5, frame_interval=5.0)


# --------------------------------------------------------------------------- child process
def _status_kb(pid: int, key: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(key):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _tree(root: int) -> list[int]:
    """``root`` and its descendants (from /proc)."""
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    parent[int(d)] = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += [c for c, pp in parent.items() if pp == p]
    return out


def _pss_kb(pid: int) -> tuple[int, int]:
    """``(Pss_Anon + Pss_Shmem, Pss)`` of a process in kB (/proc/PID/smaps_rollup): its
    allocations, and everything it maps with shared pages (libraries, the page cache of a
    memory-mapped input) divided among the processes that share them."""
    anon = total = 0
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith(("Pss_Anon:", "Pss_Shmem:")):
                    anon += int(line.split()[1])
                elif line.startswith("Pss:"):
                    total = int(line.split()[1])
    except OSError:
        pass
    return anon, total


class _Sampler(threading.Thread):
    """Peaks of the summed memory of this process tree, per stage (``self.stage``):
    ``peak`` of the allocations (Pss_Anon + Pss_Shmem), ``peak_pss`` of the PSS."""

    def __init__(self):
        super().__init__(daemon=True)
        self.stage, self.peak, self.peak_pss, self.stop = "start", {}, {}, threading.Event()

    def run(self):
        me = os.getpid()
        pids, last = _tree(me), 0.0
        while not self.stop.is_set():
            if time.monotonic() - last > 2.0:     # workers may be restarted: refresh the tree
                pids, last = _tree(me), time.monotonic()
            anon = total = 0
            for p in pids:
                a, t = _pss_kb(p)
                anon, total = anon + a, total + t
            st = self.stage
            self.peak[st] = max(self.peak.get(st, 0.0), anon / 1024.0)
            self.peak_pss[st] = max(self.peak_pss.get(st, 0.0), total / 1024.0)
            self.stop.wait(0.2)


def _child(spec_path: str) -> int:
    """Run the spec's jobs in this process: one cluster (when a job has workers) and one
    warm-up for all of them, then each job in turn (``--quick``: all jobs in one child)."""
    import logging

    from epitool import pipeline
    from epitool.cluster import connect, import_distributed

    spec = json.loads(Path(spec_path).read_text())
    jobs = spec.get("jobs") or [{k: spec[k] for k in ("labels", "out", "workers")}]
    config = spec.get("config")
    sampler = _Sampler()
    original = pipeline._Runner.run
    held = {"client": None, "cpu": {}}

    def cpu_now() -> float:
        """CPU seconds of this process and of every worker process."""
        c = time.process_time()
        if held["client"] is not None:
            c += sum(held["client"].run(time.process_time).values())
        return c

    def run(self, stage, *a, **k):       # which stage the memory samples and CPU belong to
        sampler.stage = stage
        c0 = cpu_now()
        try:
            return original(self, stage, *a, **k)
        finally:
            held["cpu"][stage] = cpu_now() - c0
            sampler.stage = "between stages"

    pipeline._Runner.run = run
    logging.getLogger("distributed").setLevel(logging.ERROR)
    client = cluster = None
    t0 = time.perf_counter()
    if any(j["workers"] for j in jobs):
        client, cluster, _ = connect(import_distributed(), None, max(j["workers"] for j in jobs))
        held["client"] = client
    started = time.perf_counter() - t0
    warm = {}
    for w in sorted({bool(j["workers"]) for j in jobs}):
        warm[w] = 0.0
        if not spec["warmup"]:
            continue
        t0 = time.perf_counter()
        kw = {"scheduler": cluster.scheduler_address} if w else {}
        pipeline.analyze(spec["warmup"], jobs[0]["out"] + f"-warmup{int(w)}", quiet=True,
                         overwrite=True, **kw)
        warm[w] = time.perf_counter() - t0
    sampler.start()
    out = {}
    for job in jobs:
        held["cpu"].clear()
        out[job["out"]] = _job(pipeline, sampler, job, client, cluster, started, warm[bool(job["workers"])],
                               config)
        for st, c in held["cpu"].items():
            if st in out[job["out"]]["stages"]:
                out[job["out"]]["stages"][st]["cpu_all"] = c
    sampler.stop.set()
    sampler.join()
    if client is not None:
        client.close()
        cluster.close()
    Path(spec["result"]).write_text(json.dumps(out if spec.get("jobs") else out[jobs[0]["out"]]))
    return 0


def _job(pipeline, sampler, spec, client, cluster, started, warm, config) -> dict:
    res = {"load_before": os.getloadavg(), "cluster_start_seconds": started if spec["workers"] else 0.0,
           "warmup_seconds": warm}
    kw = {"scheduler": cluster.scheduler_address} if spec["workers"] else {}
    sampler.peak.clear()
    sampler.peak_pss.clear()
    t0 = time.perf_counter()
    a = pipeline.analyze(spec["labels"], spec["out"], config, quiet=True, overwrite=True, **kw)
    res["total"] = time.perf_counter() - t0
    sampler.stage = "after"
    res["stages"] = {st: {"seconds": a.stages.get(st, {}).get("seconds", float("nan")),
                          "cpu_seconds": a.stages.get(st, {}).get("cpu_seconds", float("nan")),
                          "status": a.stages.get(st, {}).get("status"),
                          "peak_mb": sampler.peak.get(st, float("nan"))} for st in STAGES}
    res["peak_total_mb"] = max(v for k, v in sampler.peak.items() if k != "after")
    res["peak_pss_mb"] = max(v for k, v in sampler.peak_pss.items() if k != "after")
    res["driver_vmhwm_mb"] = _status_kb(os.getpid(), "VmHWM") / 1024.0
    res["cells"] = int(len(a.cells)) if a.cells is not None else 0
    if spec["workers"]:
        res["worker_vmhwm_mb"] = sorted(v / 1024.0 for v in client.run(
            lambda: _status_kb(os.getpid(), "VmHWM")).values())
        res["engine"] = a.engine
    res["load_after"] = os.getloadavg()
    return res


def _run_child(jobs, warmup, workdir, config=None) -> dict:
    """Run ``jobs`` (``{"labels", "out", "workers"}``) in one child; ``{out: result}``."""
    spec = {"jobs": jobs, "warmup": str(warmup) if warmup else None, "config": config}
    return run_child(__file__, spec, workdir, tag="-" + Path(jobs[0]["out"]).name)


# --------------------------------------------------------------------------- report
def _same_tables(a: Path, b: Path) -> bool:
    import pandas as pd

    for t in ("measure/cells", "lisa/contacts", "lisa/lisa", "lisa/moran", "lisa/correlogram"):
        pd.testing.assert_frame_equal(pd.read_parquet(a / f"{t}.parquet"), pd.read_parquet(b / f"{t}.parquet"),
                                      check_exact=True)
    return True


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.1f} / {five:.1f} / {fifteen:.1f} (1 / 5 / 15 min) on {os.cpu_count()} cores"


def run(quick: bool = False, out: Path | None = None, frames=None, cells_series=None,
        serial: bool | None = None, workers: int | None = None) -> dict:
    cfg = dict(QUICK if quick else FULL)
    nw = WORKERS if workers is None else int(workers)   # 0: the serial engine (numba threads)
    if frames:
        cfg["frames"] = list(frames)
    if cells_series is not None:
        cfg["cells_series"] = list(cells_series)
    serial = (True if serial is None else serial) and nw > 0
    shape, n_main = cfg["shape"], cfg["cells"]
    results: dict = {"config": {**cfg, "shape": list(shape)}, "load_start": _load()}
    runs: dict = {}
    with tempfile.TemporaryDirectory(prefix="epitool-bench-bigmovie-") as tmp:
        tmp = Path(tmp)
        warm = write_movie(tmp / "warm.tif", (128, 128), 30, 8, seed=9)
        t0 = time.perf_counter()
        longest = max(cfg["frames"])
        main_path = write_movie(tmp / f"main_{longest}.tif", shape, n_main, longest, seed=0)
        results["movie_seconds"] = time.perf_counter() - t0
        jobs = {}      # name -> job; the same movie and settings are run once
        for nf in cfg["frames"]:
            p = main_path if nf == longest else write_movie(tmp / f"frames_{nf}.tif", shape, n_main, nf, seed=0)
            jobs[f"frames={nf}"] = {"labels": str(p), "out": str(tmp / f"out_f{nf}"), "workers": nw}
        for n in cfg["cells_series"]:
            if n == n_main and cfg["cells_frames"] in cfg["frames"]:
                continue
            p = write_movie(tmp / f"cells_{n}.tif", shape, n, cfg["cells_frames"], seed=3)
            jobs[f"cells={n}"] = {"labels": str(p), "out": str(tmp / f"out_c{n}"), "workers": nw}
        if serial:
            jobs["serial"] = {"labels": str(main_path), "out": str(tmp / "out_serial"), "workers": 0}
        if quick:   # one child, one cluster, one warm-up: seconds, memory figures upper bounds
            done = _run_child(list(jobs.values()), None, tmp, QUICK_CONFIG)
        else:       # a child per run: its memory is its own
            done = {}
            for job in jobs.values():
                done.update(_run_child([job], warm, tmp))
        runs = {name: done[job["out"]] for name, job in jobs.items()}
        for n in cfg["cells_series"]:
            runs.setdefault(f"cells={n}", runs.get(f"frames={cfg['cells_frames']}"))
        if serial:
            results["equal_to_serial"] = _same_tables(tmp / "out_serial", tmp / f"out_f{longest}")
    results["load_end"] = _load()
    results["runs"] = runs
    main = runs[f"frames={longest}"]
    cells_per_frame = main["cells"] / longest

    # ---- table 1: the main run, per stage
    rows = []
    for st in STAGES:
        r = main["stages"][st]
        if r["status"] not in ("computed", "cached"):
            continue
        row = [st, r["seconds"], r["seconds"] / longest, r["cpu_seconds"], r.get("cpu_all", float("nan")),
               r["peak_mb"], r["status"]]
        if serial:
            row.insert(2, runs["serial"]["stages"][st]["seconds"])
        rows.append(row)
    tot = ["**total (analyze)**", main["total"], main["total"] / longest,
           float(np.nansum([main["stages"][s]["cpu_seconds"] for s in STAGES])),
           float(np.nansum([main["stages"][s].get("cpu_all", np.nan) for s in STAGES])), main["peak_total_mb"], ""]
    if serial:
        tot.insert(2, runs["serial"]["total"])
    rows.append(tot)
    cols = ["stage", Column(f"seconds, {nw} workers" if nw else "seconds, serial engine", "s"), Column("seconds per frame", "s"),
            Column("driver CPU seconds", "s"), Column("CPU seconds, driver + workers", "s"),
            Column("peak allocations (all processes)", "MB"), "status"]
    if serial:
        cols.insert(2, Column("seconds, serial", "s"))
    notes = [f"Cluster start {main['cluster_start_seconds']:.1f} s and warm-up analyze "
             f"{main['warmup_seconds']:.1f} s (worker imports, numba caches) not in the run. "
             f"Peak PSS (allocations + file pages, all processes): {main.get('peak_pss_mb', float('nan')):.0f} MB. "
             f"Peak VmHWM: driver {main['driver_vmhwm_mb']:.0f} MB, workers "
             + ", ".join(f"{v:.0f}" for v in main.get("worker_vmhwm_mb", [])) + " MB.",
             f"Load during the run: {tuple(round(v, 1) for v in main['load_before'])} before, "
             f"{tuple(round(v, 1) for v in main['load_after'])} after (1/5/15-min averages, "
             f"{os.cpu_count()} cores).",
             "Driver CPU seconds are the analyze process's own: the frames' work is in the workers."]
    if serial:
        notes.append(f"Tables (cells, contacts, LISA, Moran, correlogram) of the frame-parallel run "
                     f"equal the serial run's bit for bit: **{results['equal_to_serial']}**. "
                     f"Speed-up of the whole analyze: {runs['serial']['total'] / main['total']:.2f}x.")
    tables = [Table(f"`epitool analyze --workers {nw}` of {longest} frames x ~{cells_per_frame:.0f} cells, "
                    f"{shape[0]}x{shape[1]} px", cols, rows, level=2,
                    intro=machine_md() + f"\nAt the start: {results['load_start']}; at the end: "
                    f"{results['load_end']}. Making the movie took {results['movie_seconds']:.1f} s (not counted)."
                    + (" --quick: small movies." if quick else ""), notes="\n\n".join(notes))]

    # ---- tables 2-3: growth with frames and with cells
    expo = {}
    for key, sizes, names in (("frames", cfg["frames"], [f"frames={n}" for n in cfg["frames"]]),
                              ("cells", cfg["cells_series"], [f"cells={n}" for n in cfg["cells_series"]])):
        if len(sizes) < 2:
            continue
        secs = {st: [runs[n]["stages"][st]["seconds"] for n in names] for st in STAGES
                if main["stages"][st]["status"] in ("computed", "cached")}
        secs["total"] = [runs[n]["total"] for n in names]
        mem = [runs[n]["peak_total_mb"] for n in names]
        expo[key] = {st: fit_exponent(sizes, v) for st, v in secs.items()}
        expo[key]["memory"] = fit_exponent(sizes, mem)
        trows = [[sz] + [secs[st][i] for st in secs] + [mem[i]] for i, sz in enumerate(sizes)]
        trows.append(["**exponent b**"] + [expo[key][st] for st in secs] + [expo[key]["memory"]])
        # the same fit on CPU seconds (driver + workers): what the run itself costs, much less
        # sensitive than the wall time to the other jobs sharing the cores
        cpu = {st: [runs[n]["stages"][st].get("cpu_all", np.nan) for n in names] for st in secs if st != "total"}
        cpu["total"] = [float(np.nansum([runs[n]["stages"][st].get("cpu_all", np.nan) for st in cpu]))
                        for n in names]
        expo[key]["cpu"] = {st: fit_exponent(sizes, v) for st, v in cpu.items()}
        trows.append(["**exponent b, CPU seconds**"] + [expo[key]["cpu"][st] for st in secs] + [float("nan")])
        intro = (f"{shape[0]}² px, ~{n_main} cells per frame, frames:" if key == "frames" else
                 f"{shape[0]}² px, {cfg['cells_frames']} frames, cells per frame:")
        tables.append(Table(f"Growth with {key} (power law t ∝ {key}^b)",
                            [key, *(Column(st, "s") for st in secs), Column("peak memory", "MB")], trows,
                            level=0, intro=intro, kind="scaling", size=key, time=list(secs)))
    results["exponents"] = expo

    # ---- table 4: extrapolation to 300 frames with the frames exponents
    if "frames" in expo and longest < TARGET_FRAMES:
        f = TARGET_FRAMES / longest
        names = [f"frames={n}" for n in cfg["frames"]]
        T = np.asarray(cfg["frames"], float)

        def linear(vals):   # t = alpha + beta T (a per-frame stage is linear by construction)
            v = np.asarray(vals, float)
            if not np.isfinite(v).all() or len(v) < 2:
                return float("nan")
            beta, alpha = np.polyfit(T, v, 1)
            return float(alpha + beta * TARGET_FRAMES)

        erows, tot = [], np.zeros(4)
        for st in STAGES:
            if main["stages"][st]["status"] not in ("computed", "cached"):
                continue
            b = expo["frames"][st]
            t_pow = main["stages"][st]["seconds"] * f ** b if np.isfinite(b) else float("nan")
            t_lin = linear([runs[n]["stages"][st]["seconds"] for n in names])
            c_lin = linear([runs[n]["stages"][st].get("cpu_all", np.nan) for n in names])
            # on 2 idle cores: the frame-parallel stages' CPU shared by the 2 workers, the
            # driver's stages (tracking, dynamics, oscillations) on one process
            idle = c_lin / ((nw or (os.cpu_count() or 1)) if st in ("measure", "lisa") else 1)
            erows.append([st, b, t_pow, t_lin, c_lin, idle])
            tot += np.array([t_pow, t_lin, c_lin, idle])
        bm = expo["frames"]["memory"]
        mem_lin = linear([runs[n]["peak_total_mb"] for n in names])
        erows.append(["**total**", expo["frames"]["total"], *tot])
        results["extrapolated"] = {"seconds_power": tot[0], "seconds_linear": tot[1], "cpu_seconds": tot[2],
                                   "idle_seconds": tot[3], "peak_mb_linear": mem_lin,
                                   "peak_mb_power": main["peak_total_mb"] * f ** bm}
        tables.append(Table(f"Extrapolated to {TARGET_FRAMES} frames (fits over {cfg['frames']} frames)",
                            ["stage", "exponent b", Column("wall, power law", "s"), Column("wall, linear", "s"),
                             Column("CPU, linear", "s"), Column("wall on 2 idle cores (from CPU)", "s")], erows,
                            level=0, notes=f"Peak allocations at {TARGET_FRAMES} frames: ~{mem_lin:.0f} MB "
                            f"(linear in frames; power law, exponent {bm:.2f}: "
                            f"~{results['extrapolated']['peak_mb_power']:.0f} MB). Wall times are measured under "
                            f"the load stated above (other jobs share the 2 cores); the CPU seconds (driver and "
                            f"workers) are what the run itself costs. Bars: ≤ {BAR_SECONDS:.0f} s and "
                            f"≤ {BAR_GB:.0f} GB on 2 cores. The full run: `python "
                            f"benchmarks/bench_bigmovie.py --frames {TARGET_FRAMES} --cells-series none --no-serial`."))
    results["tables"] = tables
    return report(results, out, "bench_bigmovie")


def _ints(text):
    return [] if text in ("none", "") else [int(v) for v in text.split(",")]


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(_child(sys.argv[2]))
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--frames", type=_ints, default=None, help="frame counts, e.g. 8,16,24")
    ap.add_argument("--cells-series", type=_ints, default=None, help="cells per frame, e.g. 2000,4000,8000 or none")
    ap.add_argument("--no-serial", action="store_true", help="leave out the serial run of the longest movie")
    ap.add_argument("--workers", type=int, default=None,
                    help=f"Dask workers of the runs (default {WORKERS}; 0: the serial engine, numba threads)")
    a = ap.parse_args()
    run(a.quick, a.out, frames=a.frames, cells_series=a.cells_series, serial=not a.no_serial,
        workers=a.workers)
