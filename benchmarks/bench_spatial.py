"""Benchmarks of epitool.contacts and epitool.spatial, side by side with esda / NumPy.

    python benchmarks/bench_spatial.py [--quick] [--out DIR]

Tables (Markdown, printed and written to DIR/bench_spatial.md, raw numbers to
DIR/bench_spatial.json):

1. contacts of a 2048 x 2048 frame with ~10,000 cells (touching cells, and 2-px lines with
   gap=2), against a vectorised NumPy implementation of the same definition;
2. LISA (999 conditional permutations) and global Moran (999 permutations) at 10,000 cells,
   warm, against esda in the same process;
3. cold start: a fresh Python process that imports epitool, builds the contacts of a
   1,000-cell label image and computes LISA (kernels cached), and the same with esda;
4. accuracy versus time: 99 / 999 / 9,999 permutations against a 99,999 reference;
   (and, after table 1, the contact graph against scikit-image's region adjacency graph,
   ``skimage.graph.RAG``, on the same frames: same edges, time ratio);
5. null false-positive rates (random values on a real contact graph) of the folded and
   two-sided rules, with and without FDR, and of esda's p_sim;
6. LISA analytic moments (conditional and total) against esda: agreement and cost;
0. (first) the LISA stage per part and whole at 2048 x 2048 / 8,000 cells, as it was when
   issue 21 was filed, before the last step of its point 1, and now (twins in
   epitool._reference.spatial, private switches in epitool.spatial / epitool.stages,
   matplotlib maps), alternating turns, wall and CPU time, outputs checked equal (bit for
   bit, but the global Moran / correlogram p_sim of now: other draws of the same null,
   within Monte Carlo error);
0b. the permutations alone on one such frame: global Moran (now and previous) against
   LISA's conditional permutations, on numba's threads and on one.

Timings on a shared machine are noisy: each is the best of a few repeats, and speed is
always stated as a ratio to the peer measured in the same run. ``--quick`` (< 30 s) uses
smaller sizes and skips the esda cold start.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

try:  # as the package module epitool.benchmarks.bench_spatial
    from .common import Column, Table, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, report  # noqa: E402


def _sec(name, digits=3):
    """A column of seconds, printed with ``digits`` decimals."""
    return Column(name, "s", f"{{:.{digits}f}}")


def _best(fn, repeats=3):
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def numpy_contacts(lab: np.ndarray) -> pd.DataFrame:
    """Peer for gap=0: vectorised NumPy over horizontal and vertical pixel pairs."""
    a = np.concatenate([lab[:, :-1].ravel(), lab[:-1, :].ravel()]).astype(np.int64)
    b = np.concatenate([lab[:, 1:].ravel(), lab[1:, :].ravel()]).astype(np.int64)
    m = (a != b) & (a > 0) & (b > 0)
    a, b = a[m], b[m]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    base = int(hi.max()) + 1
    keys, cnt = np.unique(lo * base + hi, return_counts=True)
    lo, hi = np.divmod(keys, base)
    return pd.DataFrame({"focal": np.r_[lo, hi], "neighbor": np.r_[hi, lo], "length": np.r_[cnt, cnt]})


def numpy_contacts_gap2(lab: np.ndarray) -> pd.DataFrame:
    """Peer for gap=2: one dilation round with scipy.ndimage (max filter), then pairs.

    (Max-label dilation, not epitool's majority rule, so the lengths differ slightly; it
    is a timing peer only.)
    """
    from scipy import ndimage

    grown = np.where(lab > 0, lab, ndimage.maximum_filter(lab, size=3))
    return numpy_contacts(grown)


def _warm():
    """Load (or compile) epitool's kernels on a tiny tissue."""
    from epitool import contacts, correlogram, lisa, moran
    from epitool.synthetic import voronoi_tissue

    lab = voronoi_tissue((100, 100), 40, seed=0)
    ct = contacts(lab)
    v = pd.Series(np.random.default_rng(0).normal(size=40), index=np.arange(1, 41))
    lisa(v, ct, permutations=9)
    moran(v, ct, permutations=9)
    correlogram(v, ct, max_order=2, permutations=9)


def _structured_values(lab, seed=0, smooth=25.0, noise=0.3):
    from scipy import ndimage

    labels = np.unique(lab[lab > 0])
    rng = np.random.default_rng(seed)
    field = ndimage.gaussian_filter(rng.normal(size=lab.shape), smooth)
    x = ndimage.mean(field, lab, labels) / field.std() + noise * rng.normal(size=len(labels))
    return pd.Series(x, index=labels)


# ----------------------------------------------------------------------------- sections
def bench_contacts(quick: bool) -> tuple[Table, dict]:
    from epitool import contacts
    from epitool.synthetic import random_points, voronoi_labels

    shape, n = ((1024, 1024), 2500) if quick else ((2048, 2048), 10_000)
    pts = random_points(shape, n, seed=1)
    rows, raw = [], {}
    for line, gap, peer in ((0, 0, numpy_contacts), (2, 2, numpy_contacts_gap2)):
        lab = voronoi_labels(shape, pts, gap=line)
        contacts(lab[:64, :64], gap=gap)  # load the cached kernels
        t_ours, df = _best(lambda: contacts(lab, gap=gap))
        t_peer, dp = _best(lambda: peer(lab))
        pairs = len(df) // 2
        rows.append([f"{shape[0]}x{shape[1]}, {n} cells, lines {line} px", gap, pairs,
                     t_ours, t_peer, t_peer / t_ours])
        raw[f"line{line}_gap{gap}"] = {"epitool_s": t_ours, "numpy_s": t_peer, "pairs": pairs,
                                       "peer_pairs": len(dp) // 2}
    table = Table("Contacts (bar: <= 0.3 s at 2048x2048, 10,000 cells)",
                  ["image", "gap", "contact pairs", _sec("epitool (s)"), _sec("NumPy peer (s)"),
                   Column("speed-up", "x", "{:.1f}x")], rows, kind="ratio", ratio=["speed-up"],
                  labels=["image"])
    return table, raw


def bench_rag(quick: bool) -> tuple[Table, dict]:
    """Contact graph versus scikit-image's region adjacency graph (``skimage.graph.RAG``).

    Touching cells (no lines, gap 0), 4-connectivity: both give the pairs of labels that
    share a pixel edge, so the edge sets must be equal; epitool also counts each contact's
    length. Timed on the same frame in the same run.
    """
    from skimage.graph import RAG

    from epitool import contacts
    from epitool.synthetic import voronoi_tissue

    sizes = [((256, 256), 150)] if quick else [((512, 512), 600), ((1024, 1024), 2500)]
    rows, raw = [], {}
    for shape, n in sizes:
        lab = voronoi_tissue(shape, n, seed=3)
        contacts(lab[:64, :64], gap=0)  # load the cached kernels
        t_ours, df = _best(lambda: contacts(lab, gap=0))
        t_rag, g = _best(lambda: RAG(lab, connectivity=1), 1 if not quick else 2)
        ours = set(zip(df["focal"][df["focal"] < df["neighbor"]].tolist(),
                       df["neighbor"][df["focal"] < df["neighbor"]].tolist()))
        theirs = {tuple(sorted(e)) for e in g.edges()}
        rows.append([f"{shape[0]}x{shape[1]}, {n} cells", len(ours), len(theirs), ours == theirs,
                     t_ours, t_rag, t_rag / t_ours])
        raw[f"{shape[0]}x{shape[1]}"] = {"epitool_s": t_ours, "skimage_rag_s": t_rag,
                                         "pairs": len(ours), "rag_pairs": len(theirs),
                                         "identical": ours == theirs}
    table = Table("Contact graph versus scikit-image RAG (touching cells, 4-connectivity)",
                  ["image", "epitool pairs", "RAG pairs", "same edges", _sec("epitool contacts (s)", 4),
                   _sec("skimage.graph.RAG (s)"), Column("speed-up", "x", "{:.0f}x")], rows,
                  kind="ratio", ratio=["speed-up"], labels=["image"],
                  notes="Both in this run; epitool's table also carries each contact's length (pixel edges).")
    return table, raw


def bench_lisa(quick: bool) -> tuple[Table, dict]:
    from epitool import contacts, lisa, moran, to_weights
    from epitool.synthetic import voronoi_tissue

    shape, n = ((700, 700), 3000) if quick else ((1200, 1200), 10_000)
    lab = voronoi_tissue(shape, n, seed=3)
    ct = contacts(lab)
    vals = _structured_values(lab)
    w = to_weights(ct, ids=vals.index, transform="r")
    y = vals.to_numpy()
    _warm()
    t_ours, lo = _best(lambda: lisa(vals, ct, permutations=999, seed=1))
    t_moran, _ = _best(lambda: moran(vals, ct, permutations=999, seed=1))
    columns = ["task", _sec("epitool (s)"), _sec("esda 2.9 (s, n_jobs=1)"), Column("speed-up", "x", "{:.1f}x")]
    if quick:  # esda's ~20 s JIT alone would exceed the quick budget
        rows = [[f"LISA, {n} cells, 999 perm.", t_ours, "(full run only)", "-"],
                [f"global Moran, {n} cells, 999 perm.", t_moran, "(full run only)", "-"]]
        table = Table("LISA and Moran, warm", columns, rows, kind="ratio", ratio=["speed-up"], labels=["task"])
        return table, {"n": n, "lisa_s": t_ours, "moran_s": t_moran}
    import esda

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        esda.Moran_Local(y[:200], to_weights(ct, ids=vals.index[:200], transform="r"),
                         permutations=99, seed=1)
        t_jit = time.perf_counter() - t0
        reps = 1 if quick else 2
        t_esda, ml = _best(lambda: esda.Moran_Local(y, w, permutations=999, seed=1, n_jobs=1),
                           reps)
        t_esda_m, _ = _best(lambda: esda.Moran(y, w, permutations=999), reps)
    agree = float(np.mean((lo.p_sim.to_numpy() < 0.05) == (ml.p_sim < 0.05)))
    rows = [[f"LISA, {n} cells, 999 perm.", t_ours, t_esda, t_esda / t_ours],
            [f"global Moran, {n} cells, 999 perm.", t_moran, t_esda_m, t_esda_m / t_moran]]
    table = Table("LISA and Moran, warm (bar: LISA <= 0.15 s at 10,000 cells and faster than esda)",
                  columns, rows, kind="ratio", ratio=["speed-up"], labels=["task"],
                  notes=f"esda first call in this process (JIT, 200 cells): {t_jit:.1f} s. "
                        f"Cells on the same side of p = 0.05 in both: {agree:.3f}.")
    return table, {"n": n, "lisa_s": t_ours, "esda_lisa_s": t_esda, "moran_s": t_moran,
                "esda_moran_s": t_esda_m, "esda_jit_s": t_jit, "same_side_0.05": agree}


_COLD = textwrap.dedent("""
    import sys, time
    t0 = time.perf_counter()
    import numpy as np, pandas as pd
    {imports}
    lab = np.load(sys.argv[1])
    x = np.load(sys.argv[2])
    {body}
    print(time.perf_counter() - t0)
""")


def bench_cold(quick: bool) -> tuple[Table, dict]:
    from epitool.synthetic import voronoi_tissue

    lab = voronoi_tissue((320, 320), 1000, seed=5)
    labels = np.unique(lab[lab > 0])
    x = np.random.default_rng(0).normal(size=len(labels))
    ours = _COLD.format(imports="import epitool",
                        body="ct = epitool.contacts(lab)\n"
                             "lo = epitool.lisa(pd.Series(x, index=np.arange(1, len(x) + 1)), ct)")
    theirs = _COLD.format(
        imports="import esda\nfrom epitool.contacts import contacts, to_weights",
        body="ct = contacts(lab)\nw = to_weights(ct, ids=np.arange(1, len(x) + 1), transform='r')\n"
             "ml = esda.Moran_Local(x, w, permutations=999, seed=1)")
    rows, raw = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        lp, xp = Path(tmp) / "lab.npy", Path(tmp) / "x.npy"
        np.save(lp, lab)
        np.save(xp, x)
        env = dict(os.environ, PYTHONWARNINGS="ignore")
        cases = [("epitool (kernels cached)", ours)]
        if not quick:
            cases.append(("esda 2.9", theirs))
        for name, code in cases:
            times = []
            for _ in range(2 if name.startswith("epitool") and not quick else 1):
                t0 = time.perf_counter()
                res = subprocess.run([sys.executable, "-c", code, str(lp), str(xp)], env=env,
                                     capture_output=True, text=True, check=True)
                times.append(time.perf_counter() - t0)
                inner = float(res.stdout.strip().splitlines()[-1])
            total = times[-1]
            raw[name] = {"wall_s": total, "after_start_s": inner, "all_runs_s": times}
            rows.append([name, total, inner])
    table = Table("Cold start: fresh process, import + contacts + LISA (999 perm.) on 1,000 cells "
                  "(bar: <= 3 s)", ["library", _sec("wall time incl. interpreter (s)", 2),
                                   _sec("after interpreter start (s)", 2)], rows,
                  notes="(epitool: kernels in numba's on-disk cache, filled by this process or the "
                        "first of two runs; esda has no cache and compiles on every start.)")
    return table, raw


def bench_accuracy(quick: bool) -> tuple[Table, dict]:
    from epitool import contacts, lisa
    from epitool.synthetic import voronoi_tissue

    n = 300 if quick else 2000
    ref_p = 99_999
    lab = voronoi_tissue((int(20 * np.sqrt(n)),) * 2, n, seed=9)
    ct = contacts(lab)
    vals = _structured_values(lab, seed=2, smooth=18.0, noise=0.8)
    _warm()
    t_ref, ref = _best(lambda: lisa(vals, ct, permutations=ref_p, seed=123), 1)
    rows, raw = [], {}
    for perms in (99, 999, 9999):
        t, lo = _best(lambda: lisa(vals, ct, permutations=perms, seed=perms), 3 if perms < 9999 else 1)
        err = lo.p_sim.to_numpy() - ref.p_sim.to_numpy()
        rms = float(np.sqrt(np.mean(err ** 2)))
        agree = float(np.mean(lo.cluster.to_numpy() == ref.cluster.to_numpy()))
        sig_ref = ref.cluster != "NS"
        recall = float(np.mean((lo.cluster == ref.cluster)[sig_ref]))
        rows.append([perms, t, rms, float(np.abs(err).max()), agree, recall,
                     int((lo.cluster != "NS").sum())])
        raw[perms] = {"time_s": t, "rms_p_error": rms, "max_p_error": float(np.abs(err).max()),
                      "cluster_agreement": agree, "ref_clusters_recovered": recall}
    rows.append([f"{ref_p} (reference)", t_ref, "-", "-", "1", "1",
                 int((ref.cluster != "NS").sum())])
    acc = ["RMS error of p_sim", "max abs error", "cluster agreement (all cells)"]
    table = Table(f"Accuracy versus time: LISA permutations on {n} cells (structured values)",
                  ["permutations", _sec("time (s)"), Column(acc[0], fmt="{:.4f}"),
                   Column(acc[1], fmt="{:.4f}"), Column(acc[2], fmt="{:.4f}"),
                   Column("reference clusters recovered", fmt="{:.3f}"), "significant cells"], rows,
                  kind="accuracy_vs_time", time=["time (s)"], accuracy=acc, labels=["permutations"],
                  notes="Error and agreement against a 99,999-permutation reference (different seed). "
                        "Recommended default: **999** permutations (the CLI's): p_sim within about "
                        "0.01 RMS and ~98 % cluster agreement at a few ms per frame; 9,999 when "
                        "single-cell p-values near alpha matter (FDR), at ~10x the time; 99 only for "
                        "previews.")
    return table, raw


def bench_null(quick: bool) -> tuple[Table, dict]:
    from epitool import contacts, lisa, to_weights
    from epitool.synthetic import voronoi_tissue

    n, reps = (1500, 2) if quick else (10_000, 5)
    lab = voronoi_tissue((int(12 * np.sqrt(n)),) * 2, n, seed=31)
    ct = contacts(lab)
    labels = np.unique(lab[lab > 0])
    rng = np.random.default_rng(77)
    flags = {k: [] for k in ("folded", "two-sided", "folded+FDR", "two-sided+FDR",
                             "folded a=0.01", "two-sided a=0.01", "esda p_sim (folded)")}
    w = None if quick else to_weights(ct, ids=labels, transform="r")
    for rep in range(reps):
        vals = pd.Series(rng.normal(size=len(labels)), index=labels)
        f = lisa(vals, ct, seed=rep)
        t = lisa(vals, ct, seed=rep, rule="two-sided")
        flags["folded"].append(f.p_sim < 0.05)
        flags["two-sided"].append(t.p_sim < 0.05)
        flags["folded a=0.01"].append(f.p_sim < 0.01)
        flags["two-sided a=0.01"].append(t.p_sim < 0.01)
        flags["folded+FDR"].append(lisa(vals, ct, seed=rep, fdr=True).cluster != "NS")
        flags["two-sided+FDR"].append(lisa(vals, ct, seed=rep, fdr=True, rule="two-sided").cluster != "NS")
        if w is not None and rep < 2:
            import esda

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ml = esda.Moran_Local(vals.to_numpy(), w, permutations=999, seed=rep)
            flags["esda p_sim (folded)"].append(pd.Series(ml.p_sim < 0.05))
    rows, raw = [], {}
    for k, v in flags.items():
        if not v:
            continue
        allf = np.concatenate([np.asarray(s) for s in v])
        rate = float(np.mean(allf))
        rows.append([k, len(allf), rate])
        raw[k] = rate
    table = Table(f"Null false-positive rate: random normal values on a real contact graph "
                  f"({n} cells, 999 permutations)",
                  ["rule (alpha = 0.05 unless stated)", "cell tests", Column("fraction flagged", fmt="{:.4f}")],
                  rows, notes="Expected with 999 permutations: folded 2*49/1000 = 0.098 at 0.05 "
                              "(0.018 at 0.01), two-sided 0.048 (0.008).")
    return table, raw


def bench_moments(quick: bool) -> tuple[Table, dict]:
    """Analytic local moments (``lisa(moments=...)``, ``permutations=0``) against esda's
    ``EIc``/``VIc`` and ``EI``/``VI`` (times (n-1)/n, ((n-1)/n)²: esda's are the moments of
    the n-scaled I_i; docs/spatial.md); agreement and cost in the same run."""
    import esda

    from epitool import contacts, lisa, to_weights
    from epitool.synthetic import voronoi_tissue

    n = 2000 if quick else 10_000
    lab = voronoi_tissue((int(12 * np.sqrt(n)),) * 2, n, seed=41)
    ct = contacts(lab)
    vals = np.exp(_structured_values(lab, seed=4))       # skewed: the kurtosis term matters
    w = to_weights(ct, ids=vals.index, transform="r")
    y = vals.to_numpy()
    c = (len(y) - 1) / len(y)
    _warm()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_esda, ml = _best(lambda: esda.Moran_Local(y, w, permutations=0))
    rows, raw = [], {}
    for moments, (e, v) in {"conditional": (ml.EIc, ml.VIc), "total": (ml.EI, ml.VI)}.items():
        t, lo = _best(lambda: lisa(vals, ct, permutations=0, moments=moments))
        de = float(np.max(np.abs(lo.EIi.to_numpy() - c * e) / np.abs(c * e)))
        dv = float(np.max(np.abs(lo.VIi.to_numpy() - c * c * v) / (c * c * v)))
        dz = float(np.max(np.abs(lo.ZIi.to_numpy() - (ml.Is / c - e) / np.sqrt(v))))
        rows.append([moments, n, de, dv, dz, t, t_esda])
        raw[moments] = {"max_rel_EIi": de, "max_rel_VIi": dv, "max_abs_ZIi": dz, "lisa_s": t,
                        "esda_s": t_esda}
    lc = lisa(vals, ct, permutations=0)
    lt = lisa(vals, ct, permutations=0, moments="total")
    raw["cluster_changes_at_perm0"] = int((lc.cluster != lt.cluster).sum())
    table = Table("LISA moments: conditional vs total against esda (permutations=0)",
                  ["moments", "cells", Column("max rel. diff EIi", fmt="{:.1e}"),
                   Column("max rel. diff VIi", fmt="{:.1e}"), Column("max abs. diff ZIi", fmt="{:.1e}"),
                   _sec("epitool lisa (s)", 4), _sec("esda Moran_Local (s)", 4)], rows,
                  labels=["moments"],
                  notes=f"Cells whose cluster (p_norm < 0.05) differs between the two nulls: "
                        f"{raw['cluster_changes_at_perm0']} of {n}. spdep 1.2-7 agreement (Z.Ii, p "
                        f"to <= 4e-15) is in tests/test_spatial.py (recorded figures).")
    return table, raw


def _before_paths():
    """Context manager: the LISA stage through the code it had when issue 21 was filed:
    ``np.unique`` edges, sparse-product rings listed and re-graphed per order, NumPy Moran
    edge terms, the one-permutation-at-a-time Moran loop (one task after another), the LISA
    kernel that scans every drawn row's ids, and frames one after another. The twins live in
    epitool._reference.spatial and as private switches of epitool.spatial / epitool.stages."""
    import contextlib

    from epitool import spatial as S
    from epitool import stages
    from epitool._reference import spatial as R

    def run_old(tasks, permutations, rule):
        for t in tasks:
            sims = R.moran_sims_loop(t.z, t.indptr, t.indices, permutations, t.seed)
            ge, le = np.sum(sims >= t.num - t.tol), np.sum(sims <= t.num + t.tol)
            t.row["p_sim"] = float(S._p_from_counts(np.array([ge]), np.array([le]), permutations, rule)[0])
        tasks.clear()

    import importlib

    from epitool import plots

    C = importlib.import_module("epitool.contacts")   # the module (epitool.contacts is the function)

    @contextlib.contextmanager
    def ctx():
        saved = (S._order_rings, S._run_sims, S._edges, S._LIST_RINGS, S._NUMPY_MORAN_TERMS,
                 S._SCAN_POOL_ROWS, C._SORT_PAIRS, stages.LISA_FRAME_THREADS, plots.write_cluster_png,
                 plots.cluster_legend, plots.moran_scatter)
        S._order_rings, S._run_sims, S._edges = R.order_rings_sparse, run_old, S._edges_unique
        S._LIST_RINGS = S._NUMPY_MORAN_TERMS = S._SCAN_POOL_ROWS = C._SORT_PAIRS = True
        stages.LISA_FRAME_THREADS = 1
        plots.write_cluster_png, plots.cluster_legend = _matplotlib_map, _matplotlib_legend
        plots.moran_scatter = _scatter_before
        try:
            yield
        finally:
            (S._order_rings, S._run_sims, S._edges, S._LIST_RINGS, S._NUMPY_MORAN_TERMS,
             S._SCAN_POOL_ROWS, C._SORT_PAIRS, stages.LISA_FRAME_THREADS, plots.write_cluster_png,
             plots.cluster_legend, plots.moran_scatter) = saved

    return ctx()


def _previous_paths():
    """Context manager: the LISA stage as it was before issue 21 point 1's last step
    (session 7): global Moran / correlogram permutations as one cumulative Fisher-Yates
    stream per task (``spatial._FISHER_YATES_SIMS``: other draws of the same null) and the
    single-thread rings with sources in rank order, levels sorted by insertion
    (``spatial._INSERTION_RINGS``: the same arrays)."""
    import contextlib

    from epitool import spatial as S

    @contextlib.contextmanager
    def ctx():
        saved = (S._FISHER_YATES_SIMS, S._INSERTION_RINGS)
        S._FISHER_YATES_SIMS = S._INSERTION_RINGS = True
        try:
            yield
        finally:
            S._FISHER_YATES_SIMS, S._INSERTION_RINGS = saved

    return ctx()


def _scatter_before(lisa_table, ax=None, title=None, max_points=None):
    """Stand-in of ``plots.moran_scatter`` as when issue 21 was filed: one scatter of every
    point with a colour string per point (its drawing; the slope as the plot's)."""
    from epitool import columns as Cn
    from epitool import plots

    ok = (lisa_table[Cn.STATUS] == "ok").to_numpy() & np.isfinite(lisa_table[Cn.Z].to_numpy())
    df = lisa_table[ok]
    ax = plots._axes(ax, (5.5, 5.0))
    z, lag = df[Cn.Z].to_numpy(), df[Cn.LAG].to_numpy()
    sd = df.groupby(Cn.FRAME)[Cn.Z].transform(lambda s: np.sqrt(np.mean(s ** 2))).to_numpy()
    sd = np.where(sd > 0, sd, 1.0)
    zs, ls = z / sd, lag / sd
    ax.scatter(zs, ls, c=np.array(plots.CLUSTER_COLORS)[plots.cell_codes(df)], s=9, edgecolors="none")
    ax.axhline(0, color="0.5", lw=0.8)
    ax.axvline(0, color="0.5", lw=0.8)
    if len(zs) and np.sum(zs ** 2) > 0:
        slope = float(np.sum(zs * ls) / np.sum(zs ** 2))
        xx = np.array([zs.min(), zs.max()])
        ax.plot(xx, slope * xx, color="k", lw=1.2, label=f"slope (Moran's I) = {slope:.3f}")
        ax.legend(loc="upper left", frameon=False, fontsize=8)
    ax.set_xlabel("standardised value z")
    ax.set_ylabel("spatial lag of z (mean of neighbours)")
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def _matplotlib_map(path, labels, codes, *, scale=1.0, unit="px", title=""):
    """Stand-in of ``plots.write_cluster_png`` drawing the map as when issue 21 was filed
    (matplotlib, as :func:`epitool.plots.cluster_map`, from the class codes; 120 dpi)."""
    from epitool import plots

    plots.save(_codes_map(labels, codes, scale, unit, title), path)
    return path


def _matplotlib_legend(path):
    """Stand-in of ``plots.cluster_legend`` as when issue 21 was filed (matplotlib)."""
    from matplotlib.patches import Patch

    from epitool import plots

    fig, ax = plots.figure((2.2, 2.6))
    ax.axis("off")
    ax.legend(handles=[Patch(color=plots.CLUSTER_COLORS[c], label=plots.CLUSTER_NAMES[c])
                       for c in range(1, len(plots.CLUSTER_COLORS))], loc="center", frameon=False, fontsize=9)
    return plots.save(ax, path)


def _codes_map(labels, codes, scale, unit, title):
    """:func:`epitool.plots.cluster_map`'s drawing, from the class codes."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from epitool import plots

    h, w = codes.shape
    ax = plots.figure((7.5, 6.5 * h / max(w, 1) + 0.5))[1]
    extent = (0, w * scale, h * scale, 0)
    ax.imshow(codes, cmap=ListedColormap(plots.CLUSTER_COLORS), vmin=-0.5,
              vmax=len(plots.CLUSTER_COLORS) - 0.5, interpolation="nearest", extent=extent)
    lab = np.asarray(labels)
    edge = np.zeros(lab.shape, bool)
    edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    edge[1:, :] |= lab[1:, :] != lab[:-1, :]
    ax.imshow(np.ma.masked_where(~edge, edge), cmap=ListedColormap(["#404040"]),
              interpolation="nearest", alpha=0.6, extent=extent)
    present = sorted(set(np.unique(codes).tolist()) - {0})
    ax.legend(handles=[Patch(color=plots.CLUSTER_COLORS[c], label=plots.CLUSTER_NAMES[c]) for c in present],
              loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, fontsize=8)
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    ax.set_title(title, fontsize=10)
    return ax


def _timed(fn):
    """``(wall s, CPU s of the process (all threads), result)`` of one call."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def _stage_movie(shape, n, frames):
    """A periodic Voronoi tissue drifting by (3, 2) px per frame (as bench_bigmovie), in memory."""
    from epitool.movie import Movie
    from epitool.synthetic import voronoi_tissue

    base = voronoi_tissue(shape, n, seed=3, periodic=True).astype(np.uint16)
    stack = np.stack([np.roll(base, (3 * t, 2 * t), axis=(0, 1)) for t in range(frames)])
    return Movie(labels=stack, pixel_size=0.5, frame_interval=5.0, periodic=True)


def _same_null(new: pd.DataFrame, old: pd.DataFrame, perms: int, rule: str = "folded") -> None:
    """Permutation tables of the same null with other draws: every column but ``p_sim``
    equal bit for bit, ``p_sim`` within Monte Carlo error (|difference| <= 4.5 sd of the
    difference of two independent estimates + 2/(P+1))."""
    pd.testing.assert_frame_equal(new.drop(columns="p_sim"), old.drop(columns="p_sim"),
                                  check_exact=True)
    f = 2.0 if rule == "two-sided" else 1.0
    q = old["p_sim"].to_numpy() / f
    sd = np.sqrt(2 * q * (1 - q) / perms)
    diff = np.abs(new["p_sim"].to_numpy() - old["p_sim"].to_numpy())
    assert np.all(diff <= f * (4.5 * sd + 2.0 / (perms + 1))), (new["p_sim"], old["p_sim"])


def bench_stage(quick: bool) -> tuple[Table, dict]:
    """The LISA stage at the paper's scale (2048 x 2048, ~8,000 cells), per part and whole,
    as it was when issue 21 was filed (:func:`_before_paths`, matplotlib maps), before the
    last step of its point 1 (:func:`_previous_paths`) and now, in alternating turns in the
    same run (best of N). Parts on one frame: contacts (gap 2), LISA (999), global Moran
    (999), correlogram (order 6, 199 per order), a cluster map (class-code image + PNG).
    Whole stage: ``run_lisa`` + ``write_lisa`` of a movie (cell table given, as in
    ``analyze``; every frame's map drawn), per frame. Outputs are checked: before and
    previous equal bit for bit, now equal to them bit for bit but for the global Moran /
    correlogram ``p_sim`` (other permutations of the same null: within Monte Carlo error),
    class codes equal."""
    from scipy import ndimage

    from epitool import contacts, correlogram, lisa, moran, plots
    from epitool import spatial as S
    from epitool.measure import measure_cells
    from epitool.stages import LisaSettings, run_lisa, write_lisa

    shape, n, frames = ((1024, 1024), 2000, 4) if quick else ((2048, 2048), 8000, 6)
    reps = 1 if quick else 3      # quick: one turn (the "before" stage alone is ~10 s)
    movie = _stage_movie(shape, n, frames)
    lab = np.asarray(movie.frame_labels(0))
    labels = np.unique(lab[lab > 0])
    vals = pd.Series(1.0 / ndimage.sum(np.ones(lab.shape), lab, labels), index=labels)
    _warm()
    ct = contacts(lab, gap=2)
    lt = lisa(vals, ct, permutations=999, seed=1)
    tmp = Path(tempfile.mkdtemp(prefix="bench-stage-"))

    def new_map():
        codes = plots.cluster_code_image(lab, lt)
        plots.write_cluster_png(tmp / "new.png", lab, codes, scale=0.5, unit="µm", title="t")
        return codes

    def old_map():   # as when issue 21 was filed: matplotlib per frame
        plots.save(plots.cluster_map(lab, lt, title="t", scale=0.5, unit="µm"), tmp / "old.png")

    # part: (now, before, previous differs) -- before "swap" = now's code under _before_paths
    parts = {
        "contacts (gap 2)": (lambda: contacts(lab, gap=2), "swap", False),
        "LISA, 999 perm.": (lambda: lisa(vals, ct, permutations=999, seed=1), "swap", False),
        "global Moran, 999 perm.": (lambda: moran(vals, ct, permutations=999, seed=1), "swap", True),
        "correlogram, order 6, 199 perm.": (lambda: correlogram(vals, ct, max_order=6, permutations=199,
                                                                seed=1), "swap", True),
        "cluster map (codes + PNG)": (new_map, old_map, False),
    }
    cells = measure_cells(movie)
    settings = LisaSettings(map_frames=0)

    def stage():
        res = run_lisa(movie, cells, settings)
        out = tmp / f"stage{time.perf_counter_ns()}"
        out.mkdir()
        write_lisa(res, out, movie=movie)
        codes = __import__("tifffile").imread(out / "cluster_codes.tif")
        __import__("shutil").rmtree(out)
        return res, codes

    res_all = run_lisa(movie, cells, settings)   # the stage's tables, for the write-out parts

    def scatter(fn):
        def go():
            ax = fn(res_all.lisa, title="t")
            plots.save(ax, tmp / "scatter.png")
            __import__("matplotlib.pyplot").pyplot.close(ax.figure)
        return go

    def tables():
        from epitool.output import write_table

        out = tmp / f"tables{time.perf_counter_ns()}"
        out.mkdir()
        for name in ("cells", "contacts", "lisa", "moran", "correlogram"):
            write_table(getattr(res_all, name), out / name, "parquet")
        __import__("shutil").rmtree(out)

    parts[f"Moran scatter, {frames} frames pooled, per frame"] = (scatter(plots.moran_scatter),
                                                                 scatter(_scatter_before), False)
    parts[f"tables to parquet, {frames} frames, per frame"] = (tables, None, False)
    parts[f"whole stage, {frames} frames, per frame"] = (stage, "swap", True)
    # sides: 0 now, 1 before (issue filed), 2 previous (before the last step)
    best = {k: [[np.inf, np.inf] for _ in range(3)] for k in parts}
    outs = {}
    load0 = os.getloadavg()[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(reps):
            for k, (new, old, prev) in parts.items():
                sides = (0,) + ((1,) if old is not None else ()) + ((2,) if prev else ())
                for side in sides:
                    if side == 0:
                        fn = new
                    elif side == 2:
                        def fn(new=new):
                            with _previous_paths():
                                return new()
                    elif old == "swap":
                        def fn(new=new):
                            with _before_paths():
                                return new()
                    else:
                        fn = old
                    wall, cpu, res = _timed(fn)
                    per = frames if "per frame" in k else 1
                    best[k][side][0] = min(best[k][side][0], wall / per)
                    best[k][side][1] = min(best[k][side][1], cpu / per)
                    outs.setdefault((k, side), res)
    load1 = os.getloadavg()[0]
    for k in ("contacts (gap 2)", "LISA, 999 perm."):
        pd.testing.assert_frame_equal(outs[(k, 0)], outs[(k, 1)], check_exact=True)
    for k, perms in (("global Moran, 999 perm.", 999), ("correlogram, order 6, 199 perm.", 199)):
        pd.testing.assert_frame_equal(outs[(k, 2)], outs[(k, 1)], check_exact=True)
        _same_null(outs[(k, 0)], outs[(k, 1)], perms)
    whole = f"whole stage, {frames} frames, per frame"
    (r0, c0), (r1, c1), (r2, c2) = outs[(whole, 0)], outs[(whole, 1)], outs[(whole, 2)]
    for name in ("contacts", "lisa", "moran", "correlogram"):
        pd.testing.assert_frame_equal(getattr(r2, name), getattr(r1, name), check_exact=True)
        if name in ("contacts", "lisa"):
            pd.testing.assert_frame_equal(getattr(r0, name), getattr(r1, name), check_exact=True)
        else:
            perms = settings.permutations if name == "moran" else settings.correlogram_permutations
            _same_null(getattr(r0, name), getattr(r1, name), perms, settings.rule)
    np.testing.assert_array_equal(c2, c1)
    # the class codes depend on LISA only (its p_sim, not Moran's): equal
    np.testing.assert_array_equal(c0, c1)
    __import__("shutil").rmtree(tmp, ignore_errors=True)
    rows, raw = [], {}
    for k, sides in best.items():
        (w_new, c_new), (w_old, c_old), (w_prev, c_prev) = sides
        if not np.isfinite(w_old):        # unchanged part: the same code in every column
            w_old, c_old = w_new, c_new
        if not np.isfinite(w_prev):       # unchanged since the previous step
            w_prev, c_prev = w_new, c_new
        rows.append([k, w_old, w_prev, w_new, w_prev / w_new, c_old, c_prev, c_new, c_prev / c_new,
                     c_old / c_new])
        raw[k] = {"before_wall_s": w_old, "previous_wall_s": w_prev, "after_wall_s": w_new,
                  "before_cpu_s": c_old, "previous_cpu_s": c_prev, "after_cpu_s": c_new}
    pk = [k for k in parts if not k.startswith("whole")]   # the write-out parts counted per frame
    sums = {f"{side}_{m}": sum(raw[k][f"{side}_{m}_s"] for k in pk)
            for side in ("before", "previous", "after") for m in ("wall", "cpu")}
    rows.insert(len(pk), ["sum of the parts, per frame", sums["before_wall"], sums["previous_wall"],
                          sums["after_wall"], sums["previous_wall"] / sums["after_wall"],
                          sums["before_cpu"], sums["previous_cpu"], sums["after_cpu"],
                          sums["previous_cpu"] / sums["after_cpu"], sums["before_cpu"] / sums["after_cpu"]])
    idle = raw[whole]["after_cpu_s"] / S._n_threads()
    idle_prev = raw[whole]["previous_cpu_s"] / S._n_threads()
    raw.update(parts_before_wall_s=sums["before_wall"], parts_after_wall_s=sums["after_wall"],
               parts_previous_wall_s=sums["previous_wall"], load_avg=(load0, load1),
               threads=S._n_threads(), frames=frames, cells=n, idle_estimate_s_per_frame=idle,
               idle_estimate_previous_s_per_frame=idle_prev)
    table = Table(f"LISA stage at {shape[0]}x{shape[1]}, {n} cells: when issue 21 was filed, before "
                  "its last step, now (bar: <= 0.3 s per frame, all parts)",
                  ["part", _sec("before wall (s)"), _sec("previous wall (s)"), _sec("now wall (s)"),
                   Column("wall ratio prev./now", "x", "{:.2f}x"), _sec("before CPU (s)"),
                   _sec("previous CPU (s)"), _sec("now CPU (s)"), Column("CPU ratio prev./now", "x", "{:.2f}x"),
                   Column("CPU ratio before/now", "x", "{:.1f}x")],
                  rows, kind="ratio", ratio=["wall ratio prev./now"], labels=["part"],
                  notes=f"Before = the code when issue 21 was filed (matplotlib map per frame, Moran "
                        f"scatter of every point with a colour per point, np.unique contacts and "
                        f"edges, sparse-product rings, NumPy Moran terms, one-permutation Moran loop, "
                        f"row-scanning LISA kernel, frames one after another; twins in "
                        f"epitool._reference.spatial, private switches, stand-ins here). Previous = "
                        f"before the last step (global Moran / correlogram permutations as one "
                        f"cumulative Fisher-Yates stream per task, rings sorted by insertion: "
                        f"spatial._FISHER_YATES_SIMS, spatial._INSERTION_RINGS). Alternating turns in "
                        f"the same process, best of {reps}; before and previous tables equal bit for "
                        f"bit; now equal to them bit for bit except the global Moran and correlogram "
                        f"p_sim (other draws of the same null), within Monte Carlo error; class codes "
                        f"equal. CPU = process CPU time (all threads). Whole stage: run_lisa (cell "
                        f"table given) + write_lisa with every frame's map, divided by {frames} frames. "
                        f"{S._n_threads()} threads; load average {load0:.1f} -> {load1:.1f} on "
                        f"{os.cpu_count()} cores during the run. Idle-machine estimate of the whole "
                        f"stage (CPU per frame / {S._n_threads()} threads): {idle:.3f} s per frame "
                        f"(previous {idle_prev:.3f}).")
    return table, raw


def bench_permutations(quick: bool) -> tuple[Table, dict]:
    """Permutations alone, one frame of the stage movie (2048 x 2048, ~8,000 cells; 999
    each): LISA's conditional permutations (:func:`epitool.spatial._lisa_tail_counts`: pool
    draws, prefix sums, counts) against the global Moran's (``_run_sims`` of one task, as
    ``moran`` runs it: graph preparation and chunks), now (lanes) and previous (one
    cumulative Fisher-Yates stream, ``_FISHER_YATES_SIMS``), on numba's threads and on one,
    in alternating turns, best of N. Issue 21: Moran's well below LISA's."""
    import numba
    from scipy import ndimage

    from epitool import contacts
    from epitool import spatial as S

    shape, n = ((1024, 1024), 2000) if quick else ((2048, 2048), 8000)
    reps = 3 if quick else 5
    lab = np.asarray(_stage_movie(shape, n, 1).frame_labels(0))
    labels = np.unique(lab[lab > 0])
    x = 1.0 / ndimage.sum(np.ones(lab.shape), lab, labels)
    ct = contacts(lab, gap=2)
    a, b = S._edges(labels, ct.focal.to_numpy(), ct.neighbor.to_numpy())
    g = S._graph(len(labels), a, b, np.isfinite(x))
    z = x[g.valid] - x[g.valid].mean()
    lagsum = np.bincount(np.repeat(np.arange(len(z)), g.deg), weights=z[g.indices], minlength=len(z))
    P = 999

    def lisa_perms():
        return S._lisa_tail_counts(z, lagsum, g.deg, P, np.random.default_rng(1))

    def moran_perms():
        tasks = []
        row = S._global_moran(x, g, P, np.random.default_rng(1), "folded", 0, tasks)
        S._run_sims(tasks, P, "folded")
        return row["p_sim"]

    def previous():
        with _previous_paths():
            return moran_perms()

    cases = {"LISA conditional permutations": lisa_perms, "global Moran permutations, now (lanes)":
             moran_perms, "global Moran permutations, previous (one Fisher-Yates stream)": previous}
    for fn in cases.values():
        fn()
    threads = numba.get_num_threads()
    best = {k: [np.inf] * 4 for k in cases}    # wall, CPU on all threads; wall, CPU on one
    for _ in range(reps):
        for k, fn in cases.items():
            for t, (iw, ic) in ((threads, (0, 1)), (1, (2, 3))):
                numba.set_num_threads(t)
                try:
                    wall, cpu, _ = _timed(fn)
                finally:
                    numba.set_num_threads(threads)
                best[k][iw] = min(best[k][iw], wall)
                best[k][ic] = min(best[k][ic], cpu)
    ref = best["LISA conditional permutations"]
    rows, raw = [], {}
    for k, (w, c, w1, c1) in best.items():
        rows.append([k, w, c, w1, c1, w / ref[0], c1 / ref[3]])
        raw[k] = {"wall_s": w, "cpu_s": c, "one_thread_wall_s": w1, "one_thread_cpu_s": c1}
    raw.update(cells=len(z), threads=threads, permutations=P)
    table = Table(f"Permutations of one frame ({len(z)} cells, {P} each): global Moran against LISA "
                  "(issue 21: Moran's well below LISA's)",
                  ["permutations", _sec(f"wall, {threads} threads (s)", 4), _sec(f"CPU, {threads} threads (s)", 4),
                   _sec("wall, 1 thread (s)", 4), _sec("CPU, 1 thread (s)", 4),
                   Column("wall / LISA's", "x", "{:.2f}"), Column("1-thread CPU / LISA's", "x", "{:.2f}")],
                  rows, labels=["permutations"],
                  notes=f"Same frame, alternating turns, best of {reps}. LISA: the pool's draws, "
                        f"prefix sums and the counting kernel (prange over cells); global Moran: "
                        f"one task through _run_sims as moran() runs it (graph in breadth-first "
                        f"order, chunks of 128 permutations split over the threads). The p_sim of "
                        f"now and previous differ by Monte Carlo error only (other draws of the "
                        f"same null; tests/test_spatial.py).")
    return table, raw


def run(quick: bool = False, out: Path | None = None) -> dict:
    """Run every section; print and (with ``out``) write the Markdown and JSON results."""
    sections = [("stage", bench_stage), ("permutations", bench_permutations),
                ("contacts", bench_contacts), ("rag", bench_rag), ("lisa", bench_lisa),
                ("cold_start", bench_cold),
                ("accuracy", bench_accuracy), ("null", bench_null), ("moments", bench_moments)]
    results, tables = {}, []
    t0 = time.perf_counter()
    for name, fn in sections:
        table, raw = fn(quick)
        tables.append(table)
        results[name] = raw
    results["total_s"] = time.perf_counter() - t0
    results["quick"] = quick
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_spatial.json").write_text(json.dumps(results, indent=2, default=str) + "\n")
    return report({**results, "tables": tables}, out, "bench_spatial")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes (< 30 s)")
    p.add_argument("--out", type=Path, default=None, help="folder for the Markdown/JSON tables")
    a = p.parse_args(argv)
    run(a.quick, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
