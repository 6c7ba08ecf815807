"""Closed-loop validation of rendering: resolution versus accuracy and time.

    python benchmarks/bench_render.py [--quick] [--out DIR]

Tables:
1. Contact graph of the rendered labels (periodic, 4-connectivity, no gap) against the mesh
   adjacency, versus pixels per cell diameter, for a solid hexagonal tissue (p0 = 3.6) and a
   disordered relaxed Voronoi tissue (p0 = 3.9): edges found, edges missing and the longest
   missing edge (px), extra pixel contacts (cells that meet across an edge shorter than a pixel).
2. Pixels per cell diameter versus the error of area, perimeter and centroid measured by
   epitool on the render against the exact polygons of the simulation, and the time to
   render and to measure one frame.
3. LISA of the rendered 1/A channel against LISA of the mesh's own 1/A on the same graph.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

try:  # as the package module epitool.benchmarks.bench_render
    from .common import Column, Table, machine_md, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, machine_md, report  # noqa: E402

DIAMETER = 2.0 / np.sqrt(np.pi)  # diameter of a disk of area 1 (a cell at density 1)


def relaxed(initial: str, p0: float, cells: int, steps: int, noise: float = 0.1, seed: int = 4):
    import epimodel

    tissue = {"cells": cells, "initial": initial}
    tissue.update({"noise": noise} if initial == "hexagonal" else {"lloyd": 3})
    sc = epimodel.Scene.from_dict({"tissue": tissue, "mechanics": {"p0": p0},
                                   "run": {"steps": steps, "seed": seed}, "record": {"every": steps}})
    tr = epimodel.simulate(sc)
    last = int(tr.frames["frame"].iloc[-1])
    ids, polys = tr.polygons(last)
    cells_t = tr.cells[tr.cells["frame"] == last].set_index("cell_id").loc[ids]
    return tr.box, ids, polys, cells_t


def mesh_pairs(ids, polys, box):
    """Adjacency of the polygons (shared edges) as a set of (label, label) pairs."""
    from epimodel.render import polygon_contacts

    con = polygon_contacts(ids, polys, box)
    return set(zip(con["focal"].tolist(), con["neighbor"].tolist()))


def edge_lengths(ids, polys):
    out = {}
    for cid, p in zip(ids, polys):
        d = np.diff(np.vstack([p, p[:1]]), axis=0)
        out[int(cid)] = np.hypot(d[:, 0], d[:, 1])
    return out


def adjacency_table(quick):
    from epimodel.render import rasterize

    from epitool.contacts import contacts
    from epitool.errors import InputError

    tissues = {"hexagonal p0=3.6": relaxed("hexagonal", 3.6, 100 if quick else 400, 1000 if quick else 3000),
               "Voronoi p0=3.9": relaxed("voronoi", 3.9, 100 if quick else 400, 1000 if quick else 3000)}
    ppds = [3, 6, 8, 12] if quick else [2, 3, 4, 6, 8, 12, 16, 24]
    rows, res = [], {}
    for name, (box, ids, polys, _) in tissues.items():
        from epimodel.render import polygon_contacts

        tc = polygon_contacts(ids, polys, box)
        pairs = list(zip(tc["focal"].tolist(), tc["neighbor"].tolist()))
        truth = set(pairs)
        pair_len = dict(zip(pairs, tc["length"].tolist()))
        for ppd in ppds:
            ppu = ppd / DIAMETER
            try:
                lab, ps, _ = rasterize(polys, ids + 1, box, ppu)
            except InputError as exc:  # no nearly square pixel grid at this resolution
                rows.append([name, ppd, len(truth) // 2, "-", "-", "-", f"not rendered: {str(exc)[:60]}"])
                continue
            con = contacts(lab, gap=0, periodic=True)
            found = set(zip(con["focal"].tolist(), con["neighbor"].tolist()))
            missing = truth - found
            extra = found - truth
            longest = max((pair_len[p] / ps for p in missing), default=0.0)
            rows.append([name, ppd, len(truth) // 2, (len(truth) - len(missing)) // 2, len(missing) // 2,
                         longest, len(extra) // 2])
            res[(name, ppd)] = {"missing": len(missing) // 2, "extra": len(extra) // 2}
    table = Table("Rendered contact graph versus mesh adjacency",
                  ["tissue", Column("px per diameter", "px"), "mesh edges", "found", "missing",
                   Column("longest missing (px)", "px"), "extra contacts"], rows,
                  notes="An edge vanishes from the pixel graph when it is shorter than about a pixel; "
                        "two cells meeting across such an edge may touch in pixels instead (extra "
                        "contacts). A solid tissue has no such edges: its graph is exact from about 8 px "
                        "per diameter; a disordered fluid tissue always has edges near the T1 threshold.")
    return table, res, tissues


def accuracy_table(quick, tissue):
    from epimodel.render import render_frames

    from epitool import measure_cells

    box, ids, polys, cells = tissue
    ppds = [4, 8, 12, 16] if quick else [4, 6, 8, 12, 16, 24, 32, 48]
    rows, res = [], {}
    render_frames([(ids, polys, cells["area"].to_numpy())], box, 4, channels=("inv_area",))  # compile
    for ppd in ppds:
        ppu = ppd / DIAMETER
        t0 = time.perf_counter()
        movie, truth, _ = render_frames([(ids, polys, cells["area"].to_numpy())], box, ppu,
                                        channels=("inv_area",))
        t_render = time.perf_counter() - t0
        t0 = time.perf_counter()
        m = measure_cells(movie).set_index("label").loc[ids + 1]
        t_meas = time.perf_counter() - t0
        ea = np.abs(m["area"].to_numpy() / cells["area"].to_numpy() - 1)
        ep = np.abs(m["perimeter"].to_numpy() / cells["perimeter"].to_numpy() - 1)
        dy = np.mod(m["y"].to_numpy() - cells["y"].to_numpy() + box[1] / 2, box[1]) - box[1] / 2
        dx = np.mod(m["x"].to_numpy() - cells["x"].to_numpy() + box[0] / 2, box[0]) - box[0] / 2
        ec = np.hypot(dx, dy) / DIAMETER
        rows.append([ppd, np.median(ea) * 100, np.percentile(ea, 95) * 100, np.median(ep) * 100,
                     np.percentile(ep, 95) * 100, np.percentile(ec, 95) * 100, t_render, t_meas])
        res[ppd] = rows[-1][1:]
    errs = ["area err median %", "area err p95 %", "perimeter err median %", "perimeter err p95 %",
            "centroid err p95 (% of diameter)"]
    table = Table("Pixels per cell diameter versus measurement error and time (Voronoi p0 = 3.9, "
                  f"{len(ids)} cells)",
                  [Column("px per diameter", "px"), *(Column(e, "%") for e in errs),
                   Column("render s/frame", "s"), Column("measure s/frame", "s")], rows,
                  kind="accuracy_vs_time", time=["render s/frame"], accuracy=errs[:3],
                  labels=["px per diameter"],
                  notes="Recommended: 10-16 px per cell diameter (areas within ~1-2 %, perimeters "
                        "within ~2-3 %); the demo renders at 10 px per length unit (~11 px per diameter).")
    return table, res


def lisa_table(tissue):
    from epimodel.render import render_frames

    from epitool import contacts, lisa, measure_cells

    box, ids, polys, cells = tissue
    movie, truth, _ = render_frames([(ids, polys, cells["area"].to_numpy())], box, 12 / DIAMETER,
                                    channels=("inv_area",))
    con = contacts(movie, gap=0)
    m = measure_cells(movie)
    rendered = m.set_index(["frame", "label"])["mean_inv_area"]
    true_inv = 1.0 / cells["area"].set_axis(ids + 1)
    exact = rendered.copy()
    exact[:] = true_inv.reindex(m["label"].to_numpy()).to_numpy()
    pix = 1.0 / m.set_index(["frame", "label"])["area"]
    a = lisa(rendered, con, permutations=999, seed=3).set_index("label")
    b = lisa(exact, con, permutations=999, seed=3).set_index("label")
    c = lisa(pix, con, permutations=999, seed=3).set_index("label")
    rows = [[name, float(np.max(np.abs(x["Ii"] - b["Ii"]))), float(np.corrcoef(x["Ii"], b["Ii"])[0, 1]),
             float(np.mean(x["cluster"] == b["cluster"]))]
            for name, x in (("mean of the rendered 1/A channel", a), ("1 / pixel-count area", c))]
    table = Table("LISA of the render against LISA of the mesh's exact 1/A (same graph, 999 "
                  "permutations, same seed, 12 px per diameter)",
                  ["value", "max abs diff of Ii", "corr. of Ii", "cluster agreement"], rows,
                  notes="The rendered 1/A channel is constant inside each cell, so its per-cell mean "
                        "is the exact 1/A and LISA agrees to rounding. 1 over the pixel-count area "
                        "carries the pixelisation error of the area (table above), which matters in a "
                        "relaxed tissue whose areas hardly vary.")
    return table, {"channel": rows[0][1:], "pixel_area": rows[1][1:]}


def interior(truth_labels, pred_labels):
    """Truth and prediction restricted to cells that do not touch the image border.

    A periodic render seen as a flat image cuts the cells on its border into pieces (the
    microscope's view); those partial cells are left out of the score on both sides, as is
    usual in segmentation benchmarks."""
    from skimage.measure import label as cc_label

    truth = cc_label(truth_labels, connectivity=1, background=-1)

    def drop_border(lab):
        edge = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
        return np.where(np.isin(lab, edge), 0, lab)

    return drop_border(truth), drop_border(pred_labels)


def segmentation_table(quick, tissue):
    from epimodel.render import render_frames

    from epitool import match_scores, segment

    box, ids, polys, cells = tissue
    noises = [0.0, 0.1, 0.2] if quick else [0.0, 0.05, 0.1, 0.15, 0.2, 0.3]
    ppds = [12, 16] if quick else [8, 12, 16, 24]
    rows, res = [], {}
    for ppd in ppds:
        for noise in noises:
            movie, _, _ = render_frames([(ids, polys, cells["area"].to_numpy())], box, ppd / DIAMETER,
                                        channels=("membrane",), effects={"blur": 1.2, "gaussian": noise},
                                        seed=3)
            t0 = time.perf_counter()
            seg = segment(movie, DIAMETER)
            dt = time.perf_counter() - t0
            truth, pred = interior(movie.labels[0], seg.labels[0])
            s = match_scores(pred, truth)
            rows.append([ppd, noise, s["precision"], s["recall"], s["f1"], dt])
            res[(ppd, noise)] = s["f1"]
    table = Table("Segmentation of rendered membrane images (PSF sigma 1.2 px, Gaussian noise; "
                  "membrane brightness 1, background 0.1) against the true labels, IoU 0.5",
                  [Column("px per diameter", "px"), "noise sd", "precision", "recall", "F1",
                   Column("s/frame", "s")], rows, kind="accuracy_vs_time", time=["s/frame"],
                  accuracy=["precision", "recall", "F1"], labels=["px per diameter", "noise sd"],
                  notes="Cells cut by the image border are left out on both sides (see `interior`).")
    return table, res


def run(quick: bool = False, out: Path | None = None) -> dict:
    t1, r1, tissues = adjacency_table(quick)
    vor = tissues["Voronoi p0=3.9"]
    t2, r2 = accuracy_table(quick, vor)
    t3, r3 = lisa_table(vor)
    t4, r4 = segmentation_table(quick, vor)
    return report({"adjacency": r1, "accuracy": r2, "lisa": r3, "segmentation": r4,
                   "title": "Rendering (closed loop)", "intro": machine_md(), "tables": [t1, t2, t3, t4]},
                  out, "bench_render")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.quick, a.out)
