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
0. (first) the LISA stage per part at 2048 x 2048 / 8,000 cells, before and after issue 21
   (sparse-product rings and the one-permutation Moran loop kept as twins in
   epitool._reference.spatial), alternating turns, outputs checked equal bit for bit.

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
    """Context manager: moran/correlogram through the kernels they had before issue 21
    (sparse-product rings, one-permutation-at-a-time Moran loop, one task after another);
    the twins live in epitool._reference.spatial."""
    import contextlib

    from epitool import spatial as S
    from epitool._reference import spatial as R

    def run_old(tasks, permutations, rule):
        for t in tasks:
            sims = R.moran_sims_loop(t.z, t.indptr, t.indices, permutations, t.seed)
            ge, le = np.sum(sims >= t.num - t.tol), np.sum(sims <= t.num + t.tol)
            t.row["p_sim"] = float(S._p_from_counts(np.array([ge]), np.array([le]), permutations, rule)[0])
        tasks.clear()

    @contextlib.contextmanager
    def ctx():
        saved = S._order_rings, S._run_sims
        S._order_rings, S._run_sims = R.order_rings_sparse, run_old
        try:
            yield
        finally:
            S._order_rings, S._run_sims = saved

    return ctx()


def bench_stage(quick: bool) -> tuple[Table, dict]:
    """Per-part split of the LISA stage at the paper's scale (2048 x 2048, ~8,000 cells):
    contacts, LISA (999), global Moran (999), correlogram (order 6, 199 per order), before
    and after issue 21, in alternating turns (best of N) in the same run; the outputs of
    both paths are checked equal bit for bit."""
    from epitool import contacts, correlogram, lisa, moran
    from epitool import spatial as S
    from epitool._reference import spatial as R
    from epitool.synthetic import voronoi_tissue

    shape, n = ((1024, 1024), 2000) if quick else ((2048, 2048), 8000)
    reps = 2 if quick else 4
    lab = voronoi_tissue(shape, n, seed=3)
    vals = _structured_values(lab)
    _warm()
    ct = contacts(lab)
    a, b = S._edges(vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy())
    parts = {
        "contacts (gap 2)": (lambda: contacts(lab, gap=2), None),
        "LISA, 999 perm.": (lambda: lisa(vals, ct, permutations=999, seed=1), None),
        "global Moran, 999 perm.": (lambda: moran(vals, ct, permutations=999, seed=1), "swap"),
        "correlogram, order 6, 199 perm.": (lambda: correlogram(vals, ct, max_order=6, permutations=199,
                                                                seed=1), "swap"),
        "  of which neighbour-order rings": (lambda: S._order_rings(len(vals), a, b, 6),
                                             lambda: R.order_rings_sparse(len(vals), a, b, 6)),
    }
    best = {k: [np.inf, np.inf] for k in parts}
    outs = {}
    load0 = os.getloadavg()[0]
    for _ in range(reps):
        for k, (new, old) in parts.items():
            for side in ((0, 1) if old is not None else (0,)):
                if side == 0:
                    fn = new
                elif old == "swap":
                    def fn(new=new):
                        with _before_paths():
                            return new()
                else:
                    fn = old
                t, res = _best(fn, 1)
                best[k][side] = min(best[k][side], t)
                outs.setdefault((k, side), res)
    for k in ("global Moran, 999 perm.", "correlogram, order 6, 199 perm."):
        pd.testing.assert_frame_equal(outs[(k, 0)], outs[(k, 1)], check_exact=True)
    load1 = os.getloadavg()[0]
    rows, raw = [], {}
    for k, (t_new, t_old) in best.items():
        before = t_old if np.isfinite(t_old) else t_new    # unchanged parts: the same code
        rows.append([k, before, t_new, before / t_new])
        raw[k] = {"before_s": before, "after_s": t_new}
    total_new = sum(v[0] for k, v in best.items() if not k.startswith(" "))
    total_old = sum((v[1] if np.isfinite(v[1]) else v[0]) for k, v in best.items() if not k.startswith(" "))
    rows.append(["total (without maps)", total_old, total_new, total_old / total_new])
    raw.update(total_before_s=total_old, total_after_s=total_new, load_avg=(load0, load1),
               threads=S._n_threads())
    table = Table(f"LISA stage per part, {shape[0]}x{shape[1]}, {n} cells, one frame "
                  "(bar: the stage incl. maps <= 0.3 s per frame)",
                  ["part", _sec("before (s)"), _sec("after (s)"), Column("speed-up", "x", "{:.1f}x")],
                  rows, kind="ratio", ratio=["speed-up"], labels=["part"],
                  notes=f"Before = the kernels replaced in issue 21 (epitool._reference.spatial twins), "
                        f"run in the same process in alternating turns, best of {reps}; outputs equal "
                        f"bit for bit. Contacts and LISA are unchanged (same code both columns). "
                        f"{S._n_threads()} threads; load average {load0:.1f} -> {load1:.1f} on "
                        f"{os.cpu_count()} cores during the run.")
    return table, raw


def run(quick: bool = False, out: Path | None = None) -> dict:
    """Run every section; print and (with ``out``) write the Markdown and JSON results."""
    sections = [("stage", bench_stage), ("contacts", bench_contacts), ("rag", bench_rag), ("lisa", bench_lisa),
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
