"""End-to-end benchmark: ``epitool analyze`` on a synthetic movie, split by stage.

1. **The end-to-end figure**: a moving, deforming, dividing Voronoi tissue
   (:func:`epitool.synthetic_motion.moving_tissue`) of ~1,500 cells per frame at
   1024 x 1024 px, 100 frames, with an ``actin`` channel (a smooth field per cell plus
   noise, brighter junctions) — the label movie and the images as two TIFFs, as a user has
   them. ``epitool analyze`` runs on it in a *child* process, after a warm-up ``analyze`` of
   a small movie in the same process, so one-time Numba compilation (and cache loading)
   is excluded. Reported: seconds per stage (from each stage's ``run.json`` and the
   pipeline's own timer), seconds per frame per stage, total, and the child's peak
   resident memory (``VmHWM`` of the child — ``ru_maxrss`` of a child would inherit the
   parent's). Bar: total ≤ 60 s on the 2-core reference machine.
2. **Scaling** of each stage with the number of cells (fixed density, growing field of
   view, fixed frames) and with the number of frames (fixed field of view), with the
   exponent of a power-law fit ``t ∝ size^b`` per stage.

Run: ``python benchmarks/bench_e2e.py [--quick] [--out DIR]`` (``--quick`` shrinks every
movie; the numbers then say nothing about the 60 s bar).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

try:  # as the package module epitool.benchmarks.bench_e2e
    from .common import Column, Table, baseline_tree, fit_exponent, machine_md, report, run_child
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import (Column, Table, baseline_tree, fit_exponent, machine_md, report,  # noqa: E402
                        run_child)

STAGES = ("measure", "lisa", "dynamics", "oscillations")
#: the end-to-end figure (full run) and its quick stand-in
FULL = {"shape": (1024, 1024), "cells": 1500, "frames": 100}
QUICK = {"shape": (256, 256), "cells": 94, "frames": 12}
BAR_SECONDS = 60.0
#: issue 21's bar for the end-to-end figure (100 frames x ~1,500 cells)
BAR_21_SECONDS = 20.0
#: the implementation the "before" column runs (main when the issue-21 work of 2026-12-17
#: began): its epitool package is extracted from git and imported by a child process, so
#: before and after are timed in the same run on the same movie (skipped outside a checkout)
BASELINE_REV = "0306bd6"


# --------------------------------------------------------------------------- movies

def make_movie(folder, shape, n_cells, n_frames, seed=0):
    """Write ``labels.tif`` and ``images.tif`` (channel ``actin``) into ``folder``.

    Returns ``(labels_path, images_path, seconds_to_make)``. The actin intensity of a cell
    is a smooth random field (a few Fourier modes, drifting in time) at its centroid, times
    lognormal cell-to-cell noise, with junctions 1.5 x brighter and Poisson-like pixel noise.
    """
    from scipy import ndimage as ndi

    from epitool.io import write_tiff
    from epitool.synthetic_motion import moving_tissue

    t0 = time.perf_counter()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    mt = moving_tissue(tuple(shape), int(n_cells), int(n_frames), seed=seed, noise=0.04,
                       flow=0.05, division_rate=0.002)
    labels = mt.labels
    ny, nx = labels.shape[1:]
    k = rng.normal(0, 2 * np.pi / max(ny, nx) * 3, (4, 2))
    ph = rng.uniform(0, 2 * np.pi, 4)
    actin = np.empty(labels.shape, np.uint16)
    for t in range(labels.shape[0]):
        lab = labels[t]
        n = int(lab.max())
        idx = np.arange(1, n + 1)
        cy, cx = (np.asarray(c) for c in zip(*ndi.center_of_mass(np.ones_like(lab), lab, idx)))
        field = 1.0 + 0.3 * np.sin(np.outer(cy, k[:, 0]) + np.outer(cx, k[:, 1]) + ph + 0.05 * t).mean(1)
        level = np.zeros(n + 1)
        level[1:] = 1000.0 * field * rng.lognormal(0.0, 0.2, n)
        img = level[lab]
        edge = (lab != np.roll(lab, 1, 0)) | (lab != np.roll(lab, 1, 1))
        img[edge] *= 1.5
        img += rng.normal(0.0, 30.0, img.shape)
        actin[t] = np.clip(img, 0, 65535).astype(np.uint16)
    lp = write_tiff(folder / "labels.tif", labels, pixel_size=0.5, frame_interval=5.0, kind="labels")
    ip = write_tiff(folder / "images.tif", actin[:, None], pixel_size=0.5, frame_interval=5.0,
                    kind="images", channel_names=["actin"])
    return lp, ip, time.perf_counter() - t0


def truncate_movie(src_labels, src_images, folder, n_frames):
    """The first ``n_frames`` of a movie written by :func:`make_movie`, as new TIFFs."""
    import tifffile

    from epitool.io import write_tiff

    folder = Path(folder)
    lab = tifffile.imread(src_labels)[:n_frames]
    img = tifffile.imread(src_images)[:n_frames]
    lp = write_tiff(folder / "labels.tif", lab, pixel_size=0.5, frame_interval=5.0, kind="labels")
    ip = write_tiff(folder / "images.tif", img.reshape(lab.shape[0], 1, *lab.shape[1:]), pixel_size=0.5, frame_interval=5.0,
                    kind="images", channel_names=["actin"])
    return lp, ip


# --------------------------------------------------------------------------- child process

def _vmhwm_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _vmrss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _child(spec_path: str) -> int:
    """Run the jobs of a JSON spec in this process: warm-up first, then each job in turn."""
    from epitool.pipeline import analyze

    spec = json.loads(Path(spec_path).read_text())
    results = []
    w = spec["warmup"]
    t0 = time.perf_counter()
    config = spec.get("config") or {}
    analyze(w["labels"], w["out"], config={**config, "input": {"images": w["images"]}}, quiet=True,
            overwrite=True)
    warm = time.perf_counter() - t0
    rss_before = _vmrss_mb()
    for job in spec["jobs"]:
        t0 = time.perf_counter()
        summary = analyze(job["labels"], job["out"], config={**config, "input": {"images": job["images"]}},
                          quiet=True, overwrite=True)
        total = time.perf_counter() - t0
        stages = {}
        for st in STAGES:
            info = summary.stages.get(st, {})
            rj = Path(job["out"]) / st / "run.json"
            inner = json.loads(rj.read_text()).get("stages", {}) if rj.is_file() else {}
            stages[st] = {"seconds": info.get("seconds", float("nan")), "status": info.get("status"),
                          "cpu_seconds": info.get("cpu_seconds", float("nan")), "inner": inner}
        results.append({"name": job["name"], "total": total, "stages": stages,
                        "vmhwm_mb": _vmhwm_mb()})
    Path(spec["result"]).write_text(json.dumps({"warmup_seconds": warm, "rss_after_warmup_mb": rss_before,
                                                "results": results}))
    return 0


def _run_child(jobs, warmup, workdir, config=None, tag: str = "", env=None) -> dict:
    return run_child(__file__, {"warmup": warmup, "jobs": jobs, "config": config}, workdir, tag=tag, env=env)


# --------------------------------------------------------------------------- report

def _inner_rows(res) -> list:
    rows = []
    for st in STAGES:
        inner = res["stages"][st]["inner"]
        parts = ", ".join(f"{k} {v:.2f}" for k, v in inner.items())
        rows.append([st, parts or "-"])
    return rows


def _scaling_plan(quick):
    """(cell sizes [(side px, cells)], frames of the cell series, frame counts of the frame series)."""
    if quick:
        return [(128, 24), (181, 47)], 8, [8, 12]
    return [(362, 188), (512, 375), (724, 750), (1024, 1500)], 20, [25, 50, 100]


#: what a py-spy profile of the full run showed (``py-spy record`` on the analyze child)
PROFILE_NOTE = (
    "Profile (py-spy on the analyze process, 2026-12-17, after the issue-21 work): in lisa "
    "the permutations of the global Moran and of the six correlogram orders (a compiled Fis"
    "her-Yates per permutation, 16 permutations side by side) are ~40 % of the stage, the o"
    "rder-k rings (one breadth-first pass per frame) ~14 %, LISA's conditional-permutation "
    "tail counts ~13 % and the contact graph ~11 %; the cluster maps are painted from the c"
    "lass codes through a LUT (no matplotlib). measure is the per-pixel moments kernel and "
    "the contact scan for n_neighbors, frames on both cores, with the labels' checksum made"
    " on the way; lisa and dynamics read its cell table. dynamics is mostly the overlap tra"
    "cking (the next frame pair's overlaps counted on a second thread) and S(k); oscillatio"
    "ns is mostly the tile means of the images. Tables are written with dictionary encoding"
    " only on non-float columns (2.9x faster writes) and the stage figures with fixed margi"
    "ns.")

#: --quick leaves the PNG figures out (the full run draws them, as a user's analyze does)
QUICK_CONFIG = {"lisa": {"maps": False}, "dynamics": {"plots": False},
                "oscillations": {"figures": False}}


def run(quick: bool = False, out: Path | None = None) -> dict:
    cfg = QUICK if quick else FULL
    config = QUICK_CONFIG if quick else None
    results: dict = {"config": {**cfg, "shape": list(cfg["shape"])}}
    with tempfile.TemporaryDirectory(prefix="epitool-bench-e2e-") as tmp:
        tmp = Path(tmp)
        # warm-up movie: small, same kind (compiles / loads every kernel the stages use)
        wl, wi, _ = make_movie(tmp / "warm", (160, 160), 40, 10, seed=1)
        warm = {"labels": str(wl), "images": str(wi), "out": str(tmp / "warm_out")}
        lp, ip, t_make = make_movie(tmp / "main", cfg["shape"], cfg["cells"], cfg["frames"], seed=0)
        main_job = {"name": "main", "labels": str(lp), "images": str(ip), "out": str(tmp / "main_out")}

        cell_sizes, frames_sc, frame_counts = _scaling_plan(quick)
        jobs = []
        for side, n in cell_sizes:
            f = tmp / f"cells_{n}"
            a, b, _ = make_movie(f, (side, side), n, frames_sc, seed=2)
            jobs.append({"name": f"cells={n}", "labels": str(a), "images": str(b), "out": str(f / "out")})
        for nf in frame_counts:
            if nf == cfg["frames"]:
                continue  # the main run itself
            f = tmp / f"frames_{nf}"
            f.mkdir()
            a, b = truncate_movie(lp, ip, f, nf)
            jobs.append({"name": f"frames={nf}", "labels": str(a), "images": str(b), "out": str(f / "out")})
        if quick:  # one process for everything (the memory figure is then an upper bound)
            both = _run_child([main_job] + jobs, warm, tmp, config)
            main = {**both, "results": both["results"][:1]}
            sc = {**both, "results": both["results"][1:]}
        else:  # the main run alone in its process, so its VmHWM is its own
            base_tree = baseline_tree(BASELINE_REV, tmp / "baseline")
            before = None
            if base_tree is not None:
                bjob = {**main_job, "out": str(tmp / "main_out_before")}
                bwarm = {**warm, "out": str(tmp / "warm_out_before")}
                before = _run_child([bjob], bwarm, tmp, config, tag="_before",
                                    env={"PYTHONPATH": str(base_tree)})
            main = _run_child([main_job], warm, tmp, config)
            sc = _run_child(jobs, warm, tmp, config)
            if before is not None:
                results["before"] = {"rev": BASELINE_REV, "result": before["results"][0]}

        res = main["results"][0]
        T = cfg["frames"]
        rows = []
        for st in STAGES:
            sec = res["stages"][st]["seconds"]
            rows.append([st, sec, sec / T, res["stages"][st]["cpu_seconds"], res["stages"][st]["status"]])
        cpu_total = sum(res["stages"][st]["cpu_seconds"] for st in STAGES)
        rows.append(["**total (analyze)**", res["total"], res["total"] / T, cpu_total, ""])
        verdict = "meets" if res["total"] <= BAR_SECONDS else "MISSES"
        notes = [f"Peak resident memory of the analyze process (VmHWM): **{res['vmhwm_mb']:.0f} MB** "
                 f"(after warm-up: {main['rss_after_warmup_mb']:.0f} MB).",
                 "Seconds are wall time; CPU seconds are this process's (all threads), which "
                 "a loaded machine does not inflate the way it inflates wall time."]
        if not quick:
            notes.append(f"Bar: ≤ {BAR_SECONDS:.0f} s excluding compilation — **{verdict}** "
                         f"({res['total']:.1f} s wall, {cpu_total:.1f} s CPU).")
        notes.append("Split inside each stage (seconds, from each stage's run.json):")
        secs = [Column("seconds", "s"), Column("seconds per frame", "s"), Column("CPU seconds", "s")]
        tables = [Table(f"End-to-end: `epitool analyze`, {T} frames x ~{cfg['cells']} cells, "
                        f"{cfg['shape'][0]}x{cfg['shape'][1]} px, one `actin` channel",
                        ["stage", *secs, "status"], rows, level=2,
                        intro=machine_md() + "\n"
                        f"Warm-up analyze of a 10-frame 160x160 movie in the same process first "
                        f"({main['warmup_seconds']:.1f} s: compilation and cache loading) — excluded. "
                        f"Making the movie took {t_make:.1f} s (not counted)."
                        + (" --quick: figures off, one process for all runs." if quick else ""),
                        notes="\n\n".join(notes))]
        if "before" in results:
            b = results["before"]["result"]
            brows = []
            for st in STAGES + ("total",):
                bs = b["total"] if st == "total" else b["stages"][st]["seconds"]
                ns = res["total"] if st == "total" else res["stages"][st]["seconds"]
                bc = (sum(b["stages"][x]["cpu_seconds"] for x in STAGES) if st == "total"
                      else b["stages"][st]["cpu_seconds"])
                nc = cpu_total if st == "total" else res["stages"][st]["cpu_seconds"]
                brows.append([f"**{st}**" if st == "total" else st, bs, ns, bs / ns, bc, nc, bc / nc])
            tables.append(Table(f"Before and after (same run): {BASELINE_REV} against this tree",
                                ["stage", Column("before", "s"), Column("after", "s"), "speed-up",
                                 Column("CPU before", "s"), Column("CPU after", "s"), "CPU ratio"],
                                brows, level=0,
                                notes=f"The same movie analysed by the epitool package of commit "
                                      f"{BASELINE_REV} (extracted from git, imported by its own child "
                                      f"process, warm-up excluded) and by this tree, one after the other. "
                                      f"Issue 21's bar: ≤ {BAR_21_SECONDS:.0f} s wall for this movie — "
                                      f"**{'meets' if res['total'] <= BAR_21_SECONDS else 'MISSES'}** "
                                      f"({res['total']:.1f} s; {cpu_total:.1f} CPU s)."))
            results["e2e_before"] = {"rev": BASELINE_REV, "total_seconds": b["total"],
                                     "per_stage_seconds": {st: b["stages"][st]["seconds"] for st in STAGES}}
        slow = max(STAGES, key=lambda st: res["stages"][st]["seconds"])
        inner = res["stages"][slow]["inner"]
        top = sorted(((k, v) for k, v in inner.items() if k != "read"), key=lambda kv: -kv[1])[:3]
        tables.append(Table("Split inside each stage", ["stage", Column("sub-steps from run.json (s)", "s")],
                            _inner_rows(res), level=0,
                            notes=f"Slowest stage: **{slow}** ({res['stages'][slow]['seconds']:.1f} s; "
                                  + ", ".join(f"{k} {v:.1f} s" for k, v in top) + "). " + PROFILE_NOTE))
        results["e2e"] = {"total_seconds": res["total"], "per_stage_seconds":
                          {st: res["stages"][st]["seconds"] for st in STAGES},
                          "inner": {st: res["stages"][st]["inner"] for st in STAGES},
                          "peak_rss_mb": res["vmhwm_mb"], "warmup_seconds": main["warmup_seconds"],
                          "cpu_seconds": {st: res["stages"][st]["cpu_seconds"] for st in STAGES},
                          "movie_seconds": t_make, "meets_bar": res["total"] <= BAR_SECONDS}

        by = {r["name"]: r for r in sc["results"]}
        by[f"frames={cfg['frames']}"] = res
        results["scaling_seconds"] = {}
        # the cells series under the section's heading, the frames series below it
        layout = {"cells": dict(title="Scaling of each stage with size (power-law fit t ∝ size^b)", level=2,
                                intro=f"Cells per frame at fixed density (~1,500 cells per 1024² px, field of "
                                      f"view grown), {frames_sc} frames; seconds:"),
                  "frames": dict(title="Scaling with the number of frames", level=0,
                                 intro=f"Frames ({cfg['shape'][0]}² px, ~{cfg['cells']} cells; the end-to-end "
                                       f"movie cut to its first frames); seconds:",
                                 notes="Dynamics computes every lag up to T-1 (MSD, Q, Fs over all time "
                                       "origins), so its cost grows faster than linearly with the number of "
                                       "frames; oscillations needs at least 8 frames. Fixed costs (figures, "
                                       "start of each stage) flatten the exponents of small sizes.")}
        for key, sizes, names in (("cells", [n for _, n in cell_sizes], [f"cells={n}" for _, n in cell_sizes]),
                                  ("frames", frame_counts, [f"frames={nf}" for nf in frame_counts])):
            secs = {st: [by[nm]["stages"][st]["seconds"] for nm in names] for st in STAGES}
            secs["total"] = [by[nm]["total"] for nm in names]
            expo = {st: fit_exponent(sizes, v) for st, v in secs.items()}
            table_rows = [[sz] + [secs[st][i] for st in secs] for i, sz in enumerate(sizes)]
            table_rows.append(["**exponent b**"] + [expo[st] for st in secs])
            tables.append(Table(columns=[key, *(Column(st, "s") for st in secs)], rows=table_rows,
                                kind="scaling", size=key, time=list(secs), **layout[key]))
            results["scaling_seconds"][key] = {"sizes": sizes, "stages": secs}
            results.setdefault("scaling", {})[key] = {"sizes": sizes, "exponents": expo}
    results["tables"] = tables
    return report(results, out, "bench_e2e")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(_child(sys.argv[2]))
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.quick, a.out)
