"""Benchmark: overlap tracking speed vs laptrack's OverLapTrack, and accuracy vs time.

    python benchmarks/bench_tracking.py [--quick] [--out DIR]

Tables (Markdown, printed and written to ``DIR/bench_tracking.md``):

1. Speed on a synthetic tissue movie of ~1,500 cells per frame (quick: ~400): epitool's
   ``track`` (greedy and global) against laptrack's ``OverLapTrack`` configured to the same
   rule (cost 1 - IoU, cutoff 1 - min_iou, splitting allowed), on the same frames, in the
   same run; ratio and absolute ms per frame pair. laptrack is measured on fewer frames
   because it takes seconds per pair.
2. Accuracy vs time: link recall/precision and division recall against the synthetic truth
   for greedy vs global and ``min_iou`` in 0.1..0.5, at two motion levels.
3. laptrack's accuracy on the same small movie, for reference.
4. Accuracy with mitotic rounding (windowed and periodic, 1 and 2 px/frame): the overlap
   division rule against TrackMate's IoU rule, greedy and global.
5. Accuracy on rendered epimodel movies with divisions, plain and with the render's
   ``MitoticRounding`` option, against the model's lineage.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from epitool.synthetic_motion import moving_tissue, score_tracking
from epitool.tracking import track

try:  # as the package module epitool.benchmarks.bench_tracking
    from .common import Column, Table, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, report  # noqa: E402

MOTION = {"moderate": dict(noise=0.03, flow=0.03, drift=(0.01, 0.02), division_rate=0.01),
          "fast": dict(noise=0.06, flow=0.06, drift=(0.02, 0.04), division_rate=0.01),
          "very fast": dict(noise=0.10, flow=0.10, drift=(0.03, 0.06), division_rate=0.01)}


def _laptrack(labels, min_iou=0.3):
    """laptrack's overlap tracker set to TrackMate-like IoU linking; our table format."""
    from laptrack import OverLapTrack

    coefs = (1.0, 0.0, -1.0, 0.0, 0.0)            # distance = 1 - IoU
    lt = OverLapTrack(metric_coefs=coefs, cutoff=1 - min_iou, splitting_metric_coefs=coefs,
                      splitting_cutoff=1 - min_iou, gap_closing_cutoff=False, merging_cutoff=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tdf, sdf, _ = lt.predict_overlap_dataframe(np.asarray(labels))
    tdf = tdf.reset_index()
    par = dict(zip(sdf["child_track_id"], sdf["parent_track_id"])) if len(sdf) else {}
    tdf["parent_track_id"] = tdf["track_id"].map(lambda t: par.get(t, -1))
    return tdf[tdf["label"] > 0][["frame", "label", "track_id", "parent_track_id"]]


def _time(fn, repeat=1):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    return best, res


def speed_table(quick: bool):
    n_cells, shape = (400, (512, 512)) if quick else (1500, (992, 992))
    n_frames, n_lt = (4, 2) if quick else (8, 3)
    t0 = time.perf_counter()
    mt = moving_tissue(shape, n_cells, n_frames, seed=1, **MOTION["moderate"])
    gen = time.perf_counter() - t0
    cells = mt.truth.groupby("frame").size().mean()
    rows = []
    res = {}
    for mode in ("greedy", "global"):
        dt, tr = _time(lambda: track(mt.labels, mode=mode), repeat=2 if quick else 3)
        per = dt / (n_frames - 1)
        res[mode] = per
        rows.append((f"epitool track ({mode})", n_frames - 1, per * 1e3))
    try:
        dt_lt, _ = _time(lambda: _laptrack(mt.labels[:n_lt]))
        per_lt = dt_lt / (n_lt - 1)
        # our time on exactly the laptrack frames, for a same-frames ratio
        dt_same, _ = _time(lambda: track(mt.labels[:n_lt]), repeat=3)
        rows.append(("laptrack OverLapTrack", n_lt - 1, per_lt * 1e3))
        res["laptrack"] = per_lt
        res["ratio_same_frames"] = per_lt / (dt_same / (n_lt - 1))
    except ImportError:
        per_lt = None
    table = Table(f"Tracking speed: {cells:.0f} cells/frame, {shape[0]}x{shape[1]} px "
                  f"(movie generated in {gen:.1f} s)",
                  ["tracker", "frame pairs", Column("ms per pair", "ms", "{:.1f}"),
                   Column("laptrack / this", "x", "{:.0f}x")],
                  [[name, npairs, ms, None if per_lt is None else per_lt * 1e3 / ms] for name, npairs, ms in rows],
                  kind="ratio", ratio=["laptrack / this"], labels=["tracker"],
                  notes="" if "ratio_same_frames" not in res else
                  f"Same-frames ratio (laptrack / epitool greedy on the laptrack frames): "
                  f"{res['ratio_same_frames']:.0f}x. Bar: <= 50 ms per pair at ~1,500 cells.")
    res["cells_per_frame"] = float(cells)
    return table, res


def accuracy_table(quick: bool):
    seeds = (1,) if quick else (1, 2, 3)
    shape, n, T = ((256, 256), 100, 15) if quick else ((320, 320), 160, 30)
    movies = {lvl: [moving_tissue(shape, n, T, seed=s, **kw) for s in seeds] for lvl, kw in MOTION.items()}
    notes, out = [], []
    for lvl, mts in movies.items():
        for mode in ("greedy", "global"):
            for mi in (0.1, 0.2, 0.3, 0.4, 0.5):
                tot = np.zeros(6)
                el = 0.0
                for mt in mts:
                    dt, tr = _time(lambda: track(mt.labels, min_iou=mi, mode=mode, min_area=30))
                    el += dt / (T - 1)
                    s = score_tracking(tr, mt.truth, min_area=30)
                    tot += [s["links_found"], s["links_true"], s["links_predicted"],
                            s["divisions_right"], s["divisions_true"], s["divisions_predicted"]]
                r = dict(motion=lvl, mode=mode, min_iou=mi, link_recall=tot[0] / tot[1],
                         link_precision=tot[0] / max(tot[2], 1), division_recall=tot[3] / max(tot[4], 1),
                         division_precision=tot[3] / max(tot[5], 1), ms_per_pair=1e3 * el / len(mts))
                out.append(r)
    # laptrack accuracy on the first moderate movie, same rule at min_iou 0.3
    try:
        mt = movies["moderate"][0]
        keep = mt.truth["area"] >= 30
        lab = mt.labels.copy()
        small = mt.truth[~keep]
        for f, g in small.groupby("frame"):
            lab[f][np.isin(lab[f], g["label"].to_numpy())] = 0
        dt, lt = _time(lambda: _laptrack(lab))
        s = score_tracking(lt, mt.truth, min_area=30)
        notes.append(f"laptrack OverLapTrack (1 - IoU <= 0.7, splitting on) on moderate movie 1: "
                     f"link recall {s['link_recall']:.4f}, precision {s['link_precision']:.4f}, "
                     f"division recall {s['division_recall']:.3f}, {1e3 * dt / (T - 1):.0f} ms per pair.")
        out.append(dict(motion="moderate", mode="laptrack", min_iou=0.3, link_recall=s["link_recall"],
                        link_precision=s["link_precision"], division_recall=s["division_recall"],
                        division_precision=s["division_precision"], ms_per_pair=1e3 * dt / (T - 1)))
    except ImportError:
        pass
    notes.append("Recommended defaults: **mode greedy, min_iou 0.3** (the CLI's): link recall and "
                 "precision are at their best from 0.2 to 0.3 at every motion level and divisions "
                 "are found; from 0.4 up divisions are lost (a daughter overlaps its mother by "
                 "about half). global costs a little more time and changes links only where two "
                 "candidates compete; lower min_iou to 0.2 for very fast motion.")
    # the table holds the epitool rows; laptrack's (last, if it ran) is in the notes
    ours = [r for r in out if r["mode"] != "laptrack"]
    cols = [("link_recall", "link recall", "{:.4f}"), ("link_precision", "link precision", "{:.4f}"),
            ("division_recall", "division recall", "{:.3f}"),
            ("division_precision", "division precision", "{:.3f}")]
    table = Table(f"Accuracy vs time ({len(seeds)} movie(s) x {T} frames, ~{n} cells, windowed, "
                  f"min_area 30 px; pooled)",
                  ["motion", "mode", Column("min_iou", fmt="{:.1f}"), *(Column(h, fmt=f) for _, h, f in cols),
                   Column("ms per pair", "ms", "{:.1f}")],
                  [[r["motion"], r["mode"], r["min_iou"], *(r[k] for k, _, _ in cols), r["ms_per_pair"]]
                   for r in ours],
                  kind="accuracy_vs_time", time=["ms per pair"],
                  accuracy=["link recall", "link precision", "division recall"],
                  labels=["motion", "mode", "min_iou"], notes="\n\n".join(notes))
    return table, out


def rounding_table(quick: bool):
    """Accuracy with mitotic rounding (``moving_tissue(rounding=True)``): the overlap
    division rule (default) against TrackMate's IoU rule, per mode, at 1 and 2 px/frame."""
    seeds = (1,) if quick else (1, 2, 3)
    shape, n, T = ((256, 256), 100, 15) if quick else ((320, 320), 160, 30)
    levels = {"1 px/frame": MOTION["moderate"], "2 px/frame": MOTION["fast"]}
    rows, out = [], []
    keys = ["links_found", "links_true", "links_predicted", "divisions_right", "divisions_true",
            "divisions_observed_right", "divisions_observed", "divisions_predicted"]
    fields, modes = (("windowed",), ("greedy",)) if quick else (("windowed", "periodic"), ("greedy", "global"))
    for lvl, kw in levels.items():
        for field in fields:
            mts = [moving_tissue(shape, n, T, seed=s, rounding=True, periodic=field == "periodic", **kw)
                   for s in seeds]
            for mode in modes:
                for rule in ("overlap", "iou"):
                    tot = dict.fromkeys(keys, 0)
                    el = 0.0
                    for mt in mts:
                        # a periodic tissue goes in as a periodic Movie: as arrays the edge
                        # rule for cells entering the field of view would be applied to it
                        inp = mt.to_movie() if mt.periodic else mt.labels
                        dt, tr = _time(lambda: track(inp, mode=mode, min_area=30, divisions=rule))
                        el += dt / (T - 1)
                        sc = score_tracking(tr, mt.truth, min_area=30)
                        for k in keys:
                            tot[k] += sc[k]
                    r = dict(motion=lvl, field=field, mode=mode, divisions=rule,
                             link_recall=tot["links_found"] / tot["links_true"],
                             link_precision=tot["links_found"] / max(tot["links_predicted"], 1),
                             division_recall=tot["divisions_right"] / max(tot["divisions_true"], 1),
                             division_recall_observed=tot["divisions_observed_right"] / max(tot["divisions_observed"], 1),
                             division_precision=tot["divisions_right"] / max(tot["divisions_predicted"], 1),
                             n_divisions=tot["divisions_true"], ms_per_pair=1e3 * el / len(mts))
                    out.append(r)
                    rows.append([lvl, field, mode, rule, r["link_recall"], r["link_precision"],
                                 r["division_recall"], r["division_recall_observed"],
                                 r["division_precision"], tot["divisions_true"], r["ms_per_pair"]])
    table = Table(f"Accuracy with mitotic rounding ({len(seeds)} movie(s) x {T} frames, ~{n} cells, "
                  f"min_area 30 px, min_iou 0.3; pooled)",
                  ["motion", "field", "mode", "division rule", Column("link recall", fmt="{:.4f}"),
                   Column("link precision", fmt="{:.4f}"), Column("division recall", fmt="{:.3f}"),
                   Column("division recall (both daughters seen)", fmt="{:.3f}"),
                   Column("division precision", fmt="{:.3f}"), "true divisions",
                   Column("ms per pair", "ms", "{:.1f}")], rows,
                  kind="accuracy_vs_time", time=["ms per pair"],
                  accuracy=["link recall", "division recall"],
                  labels=["motion", "field", "mode", "division rule"],
                  notes="Mothers shrink to 40-60 % of their area over 2 frames; the daughters tile the "
                        "rounded footprint, split 25-75 %, and spread by 1.5x in area per frame. "
                        "'overlap' (default): divisions from each new cell's share of one mother; "
                        "'iou': TrackMate's rule (a source chosen by two targets above min_iou). "
                        "'both daughters seen' leaves out divisions at the edge of a windowed movie "
                        "whose second daughter enters the field of view frames later. Bar: links "
                        ">= 99.5 %, divisions >= 95 % at 1-2 px/frame.")
    return table, out


def _pixel_truth(movie, truth):
    """The render's truth with ``area`` in pixels (what ``score_tracking``'s min_area reads)."""
    px = [np.bincount(lab.ravel())[g["label"].to_numpy()]
          for (_, g), lab in zip(truth.groupby("frame", sort=True), movie.labels)]
    out = truth[["frame", "label", "cell_id", "parent_id"]].copy()
    out["area"] = np.concatenate(px).astype(float)
    return out


def epimodel_table(quick: bool, workdir: Path | None = None):
    """Tracking accuracy on rendered vertex-model movies with divisions, plain and with
    :class:`epimodel.render.MitoticRounding`, against the model's lineage."""
    import tempfile

    import epimodel as em
    from epimodel.render import MitoticRounding, render

    cells, steps = (100, 4000) if quick else (300, 16000)
    ppu = 24.0
    scene = em.Scene.from_dict({
        "tissue": {"cells": cells}, "run": {"steps": steps, "seed": 7},
        "record": {"every": 100, "chunk": 50},
        "effects": {"motility": {"v0": 0.2}, "division": {"r": 2e-4, "c_th": 20.0, "A_th": 0.6}}})
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        t0 = time.perf_counter()
        traj = em.simulate(scene, Path(tmp) / "run")
        t_sim = time.perf_counter() - t0
        rows, out = [], []
        for name, rnd in (("plain", None), ("mitotic rounding", MitoticRounding())):
            movie, truth, _ = render(traj, pixels_per_unit=ppu, channels=(), rounding=rnd)
            tt = _pixel_truth(movie, truth)
            s = truth.sort_values(["cell_id", "frame"])
            d = s.groupby("cell_id")[["x", "y"]].diff()
            for c, L in (("x", traj.box[0]), ("y", traj.box[1])):
                d[c] -= np.round(d[c] / L) * L
            step = float(np.hypot(d["x"], d["y"]).dropna().mean() * ppu)
            for mode in ("greedy", "global"):
                for rule in ("overlap", "iou"):
                    dt, tr = _time(lambda: track(movie, mode=mode, min_area=30 * movie.scale ** 2,
                                                 divisions=rule))
                    sc = score_tracking(tr, tt, min_area=30)
                    r = dict(render=name, mode=mode, divisions=rule, px_per_frame=step,
                             link_recall=sc["link_recall"], link_precision=sc["link_precision"],
                             division_recall=sc["division_recall"],
                             division_precision=sc["division_precision"],
                             n_divisions=sc["divisions_true"],
                             ms_per_pair=1e3 * dt / (movie.n_frames - 1))
                    out.append(r)
                    rows.append([name, mode, rule, step, r["link_recall"], r["link_precision"],
                                 r["division_recall"], r["division_precision"], r["n_divisions"],
                                 r["ms_per_pair"]])
        shape = movie.labels.shape
    table = Table(f"Accuracy on rendered epimodel movies with divisions ({cells} cells at start, "
                  f"{shape[0]} frames of {shape[1]}x{shape[2]} px, simulated in {t_sim:.0f} s; "
                  f"min_area 30 px, min_iou 0.3)",
                  ["render", "mode", "division rule", Column("motion", "px/frame", "{:.2f}"),
                   Column("link recall", fmt="{:.4f}"), Column("link precision", fmt="{:.4f}"),
                   Column("division recall", fmt="{:.3f}"), Column("division precision", fmt="{:.3f}"),
                   "true divisions", Column("ms per pair", "ms", "{:.1f}")], rows,
                  kind="accuracy_vs_time", time=["ms per pair"],
                  accuracy=["link recall", "division recall"],
                  labels=["render", "mode", "division rule"],
                  notes="Vertex model with motility (v0 0.2) and division (r 2e-4, c_th 20, A_th 0.6), "
                        "a frame every model time unit, 24 px per unit length; truth = the model's "
                        "cell ids and parent ids. 'mitotic rounding': epimodel.render.MitoticRounding() "
                        "(mothers shrink to 40-60 % over the 2 frames before the division, the "
                        "daughters start inside the rounded footprint and regrow over 2 frames).")
    return table, out


def run(quick: bool = False, out: Path | None = None) -> dict:
    t_speed, speed = speed_table(quick)
    t_acc, acc = accuracy_table(quick)
    t_round, rnd = rounding_table(quick)
    t_epi, epi = epimodel_table(quick, out)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(acc).to_csv(out / "bench_tracking_accuracy.csv", index=False)
        pd.DataFrame(rnd).to_csv(out / "bench_tracking_rounding.csv", index=False)
        pd.DataFrame(epi).to_csv(out / "bench_tracking_epimodel.csv", index=False)
    return report({"speed": speed, "accuracy": acc, "rounding": rnd, "epimodel": epi,
                   "tables": [t_speed, t_acc, t_round, t_epi]}, out, "bench_tracking")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, < 30 s")
    ap.add_argument("--out", type=Path, default=None, help="folder for the Markdown/CSV tables")
    a = ap.parse_args(argv)
    run(a.quick, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
