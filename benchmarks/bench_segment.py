"""Segmentation accuracy versus the cell diameter given, the tissue, noise and settings
(F1 at IoU 0.5, and time).

    python benchmarks/bench_segment.py [--quick] [--out DIR]

Varied synthetic tissues (:func:`epitool.synthetic.varied_tissue`: power-diagram cells of
unequal size, 4-8 sides; :func:`epitool.synthetic.membrane_image` with junctions and
cytoplasm of unequal brightness, uneven illumination, bright debris spots, blur, noise)
are segmented by the built-in watershed, in the same run by the same watershed without the
last step (lines redrawn on the finer image and merged once more there, added when issue 15
point 1 was closed: "before redraw"), and by the peer: scikit-image's plain marker
watershed with seeds from the diameter (the minima of the image smoothed at d/5, at least
0.3 d apart; smoothing d/10 -- epitool's watershed before issue 15). F1 against the true
labels at IoU 0.5 (epitool.match_scores); ``D / D_true`` is the diameter given over the
true median equivalent-circle diameter (22 px). The calibration set is seeds 1 and 2 of
each tissue (:func:`calibration_cases`, also used by ``tests/test_segment.py``); seeds 3-6
were held out until session 7, which used them to diagnose the failures
(:func:`error_breakdown`); seeds 7-12 are the held-out set proper, never used to choose a
setting or to diagnose (seed 7 is also in ``tests/test_segment.py``).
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

#: the tissues (varied_tissue size_spread + membrane_image options)
CONDITIONS = {
    "plain": dict(size_spread=0.15, width=2, blur=1.5, noise=0.1),
    "size spread": dict(size_spread=0.35, width=2, blur=1.5, noise=0.15, junction_spread=0.4),
    "noisy": dict(size_spread=0.25, width=2, blur=1.5, noise=0.2, junction_spread=0.3),
    "blurred": dict(size_spread=0.25, width=3, blur=2.5, noise=0.15, junction_spread=0.3),
    "uneven light": dict(size_spread=0.25, width=2, blur=1.5, noise=0.1, illumination=0.5,
                         interior_spread=0.5, junction_spread=0.3),
    "debris": dict(size_spread=0.25, width=2, blur=1.5, noise=0.15, debris=12, junction_spread=0.3),
    "all of these": dict(size_spread=0.3, width=2, blur=2.0, noise=0.12, illumination=0.4,
                         interior_spread=0.4, junction_spread=0.3, debris=6),
}
D_TRUE = 22.0


def calibration_cases(names=None, seeds=(1, 2), size=320):
    """The calibration tissues: ``(name, labels, image, true median diameter)`` for each
    tissue of :data:`CONDITIONS` named (all by default) and each seed (tissue seed
    ``100 + s``, image seed ``200 + s``)."""
    from epitool.synthetic import equivalent_diameters, membrane_image, varied_tissue

    out = []
    for name in (list(CONDITIONS) if names is None else names):
        kw = dict(CONDITIONS[name])
        spread = kw.pop("size_spread")
        for s in seeds:
            n = int(round(size * size / (np.pi * D_TRUE ** 2 / 4)))
            lab = varied_tissue((size, size), n, size_spread=spread, seed=100 + s)
            img = membrane_image(lab, seed=200 + s, **kw)
            out.append((name, lab, img, float(np.median(equivalent_diameters(lab)))))
    return out


def plain_watershed(img, d):
    """The peer: scikit-image's marker watershed, seeds and smoothing from the diameter."""
    from scipy import ndimage
    from skimage.feature import peak_local_max
    from skimage.segmentation import watershed

    a = np.asarray(img, float)
    lo, hi = np.percentile(a, [0.5, 99.5])
    a = (a - lo) / (hi - lo)
    coarse = ndimage.gaussian_filter(a, max(1.0, d / 5))
    peaks = peak_local_max(-coarse, min_distance=max(1, int(round(0.3 * d))), exclude_border=False)
    markers = np.zeros(a.shape, np.int32)
    markers[tuple(peaks.T)] = np.arange(1, len(peaks) + 1)
    return watershed(ndimage.gaussian_filter(a, max(1.0, d / 10)), markers)


def before_redraw(img, d):
    """epitool's watershed without the redraw and second merge on the finer image."""
    import epitool.segmentation as sg

    saved = sg._REFINE
    sg._REFINE = 0.0
    try:
        return sg.watershed_frame(img, d)
    finally:
        sg._REFINE = saved


def error_breakdown(img, lab, d_true, condition, image_seed):
    """F1, the F1 of the oracle merge, the false regions and the missed cells of the
    watershed at D = D_true by cause (invisible, no basin, merged, split / other); see the
    table's introduction in :func:`run`."""
    from scipy import ndimage
    from skimage.morphology import h_minima
    from skimage.segmentation import watershed

    import epitool.segmentation as sg
    from epitool.segmentation import match_scores
    from epitool.synthetic import membrane_image
    from epitool.tracking import pair_counts

    # the over-segmentation as watershed_frame makes it (checked: merged, it is the output
    # without the redraw)
    sigma, block, min_area = sg._params(d_true, None)
    a = np.asarray(img, float)
    lo, hi = np.percentile(a, [0.5, 99.5])
    a = (a - lo) / (hi - lo)
    sp = sg._spectral_diameter(a)
    if sp is not None:
        sigma, block, _ = sg._params(float(np.clip(sp, 0.5 * d_true, 2.0 * d_true)), None)
    smooth = ndimage.gaussian_filter(a, sigma)
    low, high = sg._local_levels(smooth, block)
    f = (smooth - low) / np.maximum(high - low, 1e-3)
    basins = watershed(f, ndimage.label(h_minima(f, sg._H_MIN).astype(bool))[0])
    merged = sg._merge_basins(basins, f, sg._MERGE_COST, min_area)
    from skimage.segmentation import relabel_sequential

    assert np.array_equal(relabel_sequential(merged.astype(np.int32))[0], before_redraw(img, d_true))
    seg = sg.watershed_frame(img, d_true)
    m = match_scores(seg, lab)
    at = np.bincount(lab.ravel())
    nb = int(basins.max())
    bp, bt, bc = pair_counts(basins, lab)
    owner = np.zeros(nb + 1, np.int64)
    best = np.zeros(nb + 1)
    for p_, t_, c_ in zip(bp, bt, bc):
        if t_ > 0 and c_ > best[p_]:
            best[p_], owner[p_] = c_, t_
    oracle = match_scores(owner[basins], lab)["f1"]
    has_basin = np.zeros(len(at), bool)
    ab = np.bincount(basins.ravel())
    has_basin[owner[np.flatnonzero(best > 0.5 * ab[: nb + 1])]] = True
    # invisible: tiny, or below half contrast without noise
    kw = {k: v for k, v in condition.items() if k != "size_spread"}
    clean = membrane_image(lab, seed=image_seed, **(kw | {"noise": 0.0}))
    idx = np.arange(1, lab.max() + 1)
    faint = ndimage.minimum(clean, lab, idx) > 0.5 * ndimage.maximum(clean, lab, idx)
    tiny = at[1:] < 0.1 * np.median(at[1:])
    sp_, st_, sc_ = pair_counts(seg, lab)
    aseg = np.bincount(seg.ravel())
    iou = sc_ / (aseg[sp_] + at[st_] - sc_)
    found = np.zeros(len(at), bool)
    found[st_[(iou > 0.5) & (st_ > 0) & (sp_ > 0)]] = True
    # merged: most of the cell lies in one region that is mostly other cells
    cover = np.zeros(len(at))
    share = np.zeros(len(at))
    for p_, t_, c_ in zip(sp_, st_, sc_):
        if t_ > 0 and p_ > 0 and c_ > cover[t_]:
            cover[t_], share[t_] = c_, c_ / aseg[p_]
    counts = dict(invisible=0, nobasin=0, merged=0, other=0)
    for t_ in idx[~found[1:]]:
        if faint[t_ - 1] or tiny[t_ - 1]:
            counts["invisible"] += 1
        elif not has_basin[t_]:
            counts["nobasin"] += 1
        elif cover[t_] > 0.5 * at[t_] and share[t_] <= 0.5:
            counts["merged"] += 1
        else:
            counts["other"] += 1
    return [m["f1"], oracle, m["fp"], m["fn"], counts["invisible"], counts["nobasin"],
            counts["merged"], counts["other"]]


def low_contrast_share(names, seeds, size):
    """Per tissue: the true cells, the share of cells below half contrast in the noise-free
    image (darkest pixel more than half the brightest: the membrane and PSF cover the
    interior), the share below 0.45 x the median diameter, and the F1 ceiling if exactly the
    low-contrast cells were missed (2 (n - k) / (2 n - k))."""
    from scipy import ndimage

    from epitool.synthetic import equivalent_diameters, membrane_image

    rows = []
    for name in names:
        kw = dict(CONDITIONS[name])
        kw.pop("size_spread")
        kw["noise"] = 0.0
        n = k = small = 0
        for s_ in seeds:
            (_, lab, _, d_true), = calibration_cases([name], (s_,), size)
            clean = membrane_image(lab, seed=200 + s_, **kw)
            idx = np.arange(1, lab.max() + 1)
            lo = ndimage.minimum(clean, lab, idx)
            hi = ndimage.maximum(clean, lab, idx)
            k += int(np.sum(lo > 0.5 * hi))
            small += int(np.sum(equivalent_diameters(lab) < 0.45 * d_true))
            n += len(idx)
        rows.append([name, n, 100.0 * k / n, 100.0 * small / n, 2 * (n - k) / (2 * n - k)])
    return rows


def _score(fn, cases, ratio):
    from epitool.segmentation import match_scores

    f1, t = [], 0.0
    for _, lab, img, d_true in cases:
        t0 = time.perf_counter()
        seg = fn(img, ratio * d_true)
        t += time.perf_counter() - t0
        f1.append(match_scores(seg, lab)["f1"])
    return f1, t / len(cases)


def _score_together(methods, cases, ratio):
    """F1 per case and mean time per image of each method, the methods taking turns image
    by image (a busy machine slows them alike)."""
    from epitool.segmentation import match_scores

    f1 = {k: [] for k in methods}
    t = dict.fromkeys(methods, 0.0)
    for _, lab, img, d_true in cases:
        for label, fn in methods.items():
            t0 = time.perf_counter()
            seg = fn(img, ratio * d_true)
            t[label] += time.perf_counter() - t0
            f1[label].append(match_scores(seg, lab)["f1"])
    return f1, {k: v / len(cases) for k, v in t.items()}


BAR = (0.75, 1.33)


def run(quick: bool = False, out: Path | None = None) -> dict:
    import epitool.segmentation as sg

    size = 192 if quick else 320
    seeds = [1] if quick else [1, 2]
    names = ["size spread", "noisy", "all of these"] if quick else list(CONDITIONS)
    ratios = [0.5, 1.0, 1.5] if quick else [0.5, 0.75, 0.9, 1.0, 1.15, 1.33, 1.5]
    cases = calibration_cases(names, seeds, size)
    sg.watershed_frame(cases[0][2][:64, :64], 20.0)  # compile the numba helper first
    res = {"ratio": {}, "conditions": {}, "noise": {}, "settings": {}, "held_out": {}, "contrast": {}}
    methods = {"epitool watershed": sg.watershed_frame, "before redraw": before_redraw,
               "plain watershed (peer)": plain_watershed}

    rows = []
    per_case = {}  # (method, ratio) -> F1 per case
    for r in ratios:
        f1, t = _score_together(methods, cases, r)
        for label in methods:
            per_case[label, r] = f1[label]
            rows.append([r, label, float(np.mean(f1[label])), float(np.min(f1[label])), t[label]])
            res["ratio"][f"{label}@{r}"] = rows[-1][2:]
    in_bar = [r for r in ratios if BAR[0] <= r <= BAR[1]]
    tables = [Table(
        f"F1 (IoU 0.5) versus the diameter given, D / D_true, {size}x{size} px, "
        f"{len(names)} tissues x {len(seeds)} seeds", ["D / D_true", "method", "F1 mean", "F1 min",
                                                       Column("s/frame", "s")], rows,
        kind="accuracy_vs_time", time=["s/frame"], accuracy=["F1 mean", "F1 min"],
        labels=["D / D_true", "method"],
        intro=("D_true = the true median equivalent-circle diameter; the bar is F1 >= 0.95 "
               "for D within 0.75-1.33 x D_true on every tissue. Tissues: " + ", ".join(names)
               + ". The three methods take turns image by image, so their times compare "
                 "within the run."))]

    crow = []
    for name in names:
        idx = [i for i, c in enumerate(cases) if c[0] == name]
        for label in methods:
            at1 = min(per_case[label, 1.0][i] for i in idx)
            worst = min(per_case[label, r][i] for r in in_bar for i in idx) if in_bar else float("nan")
            crow.append([name, label, at1, worst])
            res["conditions"][f"{label}@{name}"] = crow[-1][2:]
    tables.append(Table("F1 per tissue (minimum over seeds) at D = D_true and over D = 0.75-1.33 x D_true",
                        ["tissue", "method", "F1 min at D_true", "F1 min over the D range"], crow,
                        labels=["tissue", "method"]))

    # seeds beyond the calibration set: 3-6 were held out until session 7, then used to
    # diagnose the failures (error_breakdown); 7-12 were never looked at before the code of
    # this version was fixed -- the held-out set proper
    for kind, held_seeds in (("diagnosis", [3] if quick else [3, 4, 5, 6]),
                             ("held out", [7] if quick else [7, 8, 9, 10, 11, 12])):
        held = calibration_cases(names, held_seeds, size)
        hr = [r for r in ratios if BAR[0] <= r <= BAR[1]] or [1.0]
        f1 = {k: [] for k in ("epitool watershed", "before redraw")}
        for r in hr:
            fr, _ = _score_together({k: methods[k] for k in f1}, held, r)
            for k in f1:
                f1[k].append(fr[k])
        hrow = []
        for name in names + ["all"]:
            idx = [i for i, c in enumerate(held) if name in ("all", c[0])]
            for label in f1:
                v = np.array([[f1[label][j][i] for i in idx] for j in range(len(hr))])  # D x image
                worst = v.min(axis=0)  # per image, the minimum over the D range
                hrow.append([name, label, float(v.min()), float(v.mean()), int(np.sum(worst < 0.95))])
                res["held_out"][f"{kind}:{label}@{name}"] = hrow[-1][2:]
        which = (f"seeds {held_seeds[0]}-{held_seeds[-1]}" if len(held_seeds) > 1
                 else f"seed {held_seeds[0]}")
        tables.append(Table(f"{kind.capitalize()} {which}, "
                            f"D = {hr[0]}-{hr[-1]} x D_true",
                            ["tissue", "method", "F1 min", "F1 mean", "images under 0.95 (at some D)"],
                            hrow, labels=["tissue", "method"],
                            intro=("Seeds 3-6: held out until session 7, then used to diagnose the "
                                   "failures (next table); seeds 7-12: never used for any setting "
                                   "or diagnosis." if kind == "diagnosis" else
                                   "Never used for any setting or diagnosis.")))

    brow = []
    for name in ("all of these", "size spread"):
        if name not in names:
            continue
        for s_ in ([3] if quick else [3, 4, 5, 6]):
            (_, lab, img, d_true), = calibration_cases([name], (s_,), size)
            brow.append([f"{name} #{s_}", *error_breakdown(img, lab, d_true, CONDITIONS[name], 200 + s_)])
    res["breakdown"] = {r_[0]: r_[1:] for r_ in brow}
    tables.append(Table(
        "Where the errors come from (diagnosis seeds, D = D_true)",
        ["image", "F1", "F1 oracle merge", "false regions", "missed", "missed: invisible",
         "missed: no basin", "missed: merged", "missed: split / other"], brow, labels=["image"],
        intro=("Missed cells by cause. Invisible: under 0.1 x the median area or below half "
               "contrast in the noise-free image. No basin: no basin of the over-segmentation "
               "lies mostly in the cell (no minimum in it at the merging scale). Merged: the cell "
               "had its own basin and was merged across its boundary. F1 oracle merge: the "
               "over-segmentation's basins given to the true cell holding most of each -- the "
               "best any merging could do.")))

    # what step 6 changes at D = D_true: errors, overlap of the matches, line placement
    from scipy import ndimage

    from epitool.segmentation import match_scores

    def lines(x):
        e = np.zeros(x.shape, bool)
        e[:, :-1] |= x[:, :-1] != x[:, 1:]
        e[:-1, :] |= x[:-1, :] != x[1:, :]
        return e

    erows = []
    for label in ("epitool watershed", "before redraw"):
        tp = fp = fn = 0
        iou, dist = [], []
        for _, lab, img, d_true in cases:
            seg = methods[label](img, d_true)
            m = match_scores(seg, lab)
            tp, fp, fn = tp + m["tp"], fp + m["fp"], fn + m["fn"]
            iou.append(m["mean_iou"])
            dist.append(float(ndimage.distance_transform_edt(~lines(lab))[lines(seg)].mean()))
        erows.append([label, tp, fp, fn, float(np.mean(iou)), float(np.mean(dist))])
        res["errors"] = res.get("errors", {}) | {label: erows[-1][1:]}
    tables.append(Table(f"Errors and line placement at D = D_true ({len(cases)} calibration images)",
                        ["method", "matched", "false regions", "missed cells", "mean IoU of matches",
                         Column("line distance to the truth", "px")], erows, labels=["method"],
                        intro=("Line distance: mean distance of a found line pixel to the nearest "
                               "true line pixel.")))

    # peak memory of one 1024 x 1024 float32 frame (limits.SEGMENT_BYTES_PER_PIXEL budgets it)
    import tracemalloc

    from epitool.synthetic import membrane_image as _mi, varied_tissue as _vt

    big_lab = _vt((1024, 1024), 2700, size_spread=0.3, seed=5)
    big = _mi(big_lab, width=2, blur=1.5, noise=0.15, junction_spread=0.3, seed=6).astype(np.float32)
    mrows = []
    for label in ("epitool watershed", "before redraw"):
        tracemalloc.start()
        methods[label](big, 22.0)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        mrows.append([label, peak / big.size])
        res["memory"] = res.get("memory", {}) | {label: peak / big.size}
    tables.append(Table("Peak traced memory of one 1024 x 1024 float32 frame (tracemalloc)",
                        ["method", Column("bytes per pixel", "B/px")], mrows, labels=["method"],
                        intro="The budget `epitool.limits.SEGMENT_BYTES_PER_PIXEL` is 180 B/px."))

    crows = low_contrast_share(names, seeds, size)
    for r_ in crows:
        res["contrast"][r_[0]] = r_[1:]
    tables.append(Table("Cells the noise-free image hardly shows (calibration seeds)",
                        ["tissue", "true cells", Column("below half contrast", "%"),
                         Column("under 0.45 x median diameter", "%"), "F1 if just those are missed"],
                        crows, labels=["tissue"],
                        intro=("Below half contrast: the cell's darkest pixel in the noise-free "
                               "image is more than half its brightest (membrane and PSF cover its "
                               "interior).")))

    # noise beyond the tissues above (the limit of the method), D = D_true
    from epitool.synthetic import equivalent_diameters, membrane_image, varied_tissue

    nrows = []
    n = int(round(size * size / (np.pi * D_TRUE ** 2 / 4)))
    for noise in ([0.1, 0.3] if quick else [0.1, 0.2, 0.3, 0.4]):
        ncases = []
        for s in seeds:
            lab = varied_tissue((size, size), n, size_spread=0.25, seed=300 + s)
            img = membrane_image(lab, width=2, blur=1.5, noise=noise, junction_spread=0.3, seed=400 + s)
            ncases.append(("noise", lab, img, float(np.median(equivalent_diameters(lab)))))
        f1, t = _score_together(methods, ncases, 1.0)
        for label in methods:
            nrows.append([noise, label, float(np.min(f1[label])), t[label]])
            res["noise"][f"{label}@{noise}"] = nrows[-1][2:]
    tables.append(Table("F1 versus noise (sd relative to the membrane brightness 1; junctions "
                        "0.7-1.3, PSF sigma 1.5 px), D = D_true",
                        ["noise sd", "method", "F1 min", Column("s/frame", "s")], nrows,
                        kind="accuracy_vs_time", time=["s/frame"], accuracy=["F1 min"],
                        labels=["noise sd", "method"]))

    # the knobs: merging threshold, the h of the over-segmentation's minima, the finer
    # scale of the redraw (x sigma; 0 = no redraw) and the second merge's threshold
    default = (0.30, 0.05, sg._REFINE, sg._MERGE_COST_FINE)
    grid = [default, (0.25, 0.05, 0.6, 0.38), (0.35, 0.05, 0.6, 0.38), (0.30, 0.02, 0.6, 0.38),
            (0.30, 0.10, 0.6, 0.38), (0.30, 0.05, 0.0, 0.38), (0.30, 0.05, 0.5, 0.38),
            (0.30, 0.05, 0.7, 0.38), (0.30, 0.05, 0.6, 0.0), (0.30, 0.05, 0.6, 0.32),
            (0.30, 0.05, 0.6, 0.42), (0.30, 0.05, 0.6, 0.45)]
    if quick:
        grid = grid[:3]
    sub = [c for c in cases if c[0] in ("size spread", "noisy", "all of these")]
    srows = []
    saved = sg._MERGE_COST, sg._H_MIN, sg._REFINE, sg._MERGE_COST_FINE
    try:
        for knobs in grid:
            sg._MERGE_COST, sg._H_MIN, sg._REFINE, sg._MERGE_COST_FINE = knobs
            f1 = []
            t = 0.0
            for r in BAR:
                f, tt = _score(sg.watershed_frame, sub, r)
                f1 += f
                t += tt / len(BAR)
            srows.append([*knobs, float(np.min(f1)), float(np.mean(f1)), t,
                          "default" if knobs == default else ""])
            res["settings"][",".join(map(str, knobs))] = srows[-1][4:7]
    finally:
        sg._MERGE_COST, sg._H_MIN, sg._REFINE, sg._MERGE_COST_FINE = saved
    tables.append(Table("Watershed settings versus F1 (D = 0.75 and 1.33 x D_true; size spread, "
                        "noisy, all of these; calibration seeds) and time",
                        ["merge cost", "h-minima h", "redraw scale (x sigma)", "second merge cost",
                         "F1 min", "F1 mean", Column("s/frame", "s"), ""],
                        srows, kind="accuracy_vs_time", time=["s/frame"], accuracy=["F1 min", "F1 mean"],
                        labels=["merge cost", "h-minima h", "redraw scale (x sigma)", "second merge cost"]))
    res.update(title="Segmentation", intro=machine_md(), tables=tables)
    return report(res, out, "bench_segment")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.quick, a.out)
