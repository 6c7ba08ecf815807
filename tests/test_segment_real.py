"""Segmentation F1 on a real epithelium movie against a curated reference (issue 15 point 1).

The data (``tests/data/real_epithelium/``, README there): an 11-frame junction-marker movie
(160 x 257 px, 0.2 µm/px) and the label movie that EpiCure, a tool for correcting
epithelial segmentations by hand, keeps for it; 902 reference cell instances (about 82 per
frame), median equivalent-circle diameter 20.2 px. The reference labels only the middle of
the field, and its cells are separated by 1-px lines of 0.

Scoring: every frame is segmented by :func:`epitool.segmentation.segment` (the library
function behind ``epitool segment``) with ``cell_diameter`` 0.75, 1 and 1.33 x the
reference's median diameter; predicted regions lying mostly (> 50 % of their pixels)
outside the annotated area (the reference cells and the lines between them) are left out,
since the reference says nothing about them; the rest are matched at IoU 0.5 by the
project's :func:`epitool.segmentation.match_scores`, and tp/fp/fn are pooled over the 11
frames (F1 = 2 tp / (2 tp + fp + fn)).

The numbers asserted are the ones measured (``docs/segmentation.md``, "Real image"). The
segmentation is deterministic, so they are reproduced exactly on one machine; the
tolerance (two cell decisions in 1 800: |F1 - F1_recorded| <= 0.0025, each count within
2) allows for floating-point differences between library versions flipping a merge whose
cost sits at the threshold, and nothing more. A change to the segmentation that moves
these numbers must update them here and in the docs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from epitool.io import read_movie
from epitool.segmentation import match_scores, segment

DATA = Path(__file__).parent / "data" / "real_epithelium"
PIXEL_SIZE = 0.2  # µm/px, from the file's ImageJ calibration (README)

#: measured pooled (tp, fp, fn, F1) over the 11 frames, per D / D_ref
RECORDED = {
    0.75: (856, 44, 46, 0.9501),
    1.0: (855, 45, 47, 0.9489),
    1.33: (856, 44, 46, 0.9501),
}
#: measured range of the per-frame F1, per D / D_ref
RECORDED_FRAMES = {0.75: (0.921, 0.988), 1.0: (0.917, 0.988), 1.33: (0.917, 0.988)}
#: measured error breakdown at D = D_ref (see :func:`breakdown`)
RECORDED_BREAKDOWN = {"merged": 34, "split": 8, "other": 5,
                      "fp_merge": 12, "fp_fragment": 31, "fp_other": 2}
#: of the merged cells, those inside a false region (the rest went into a matched one)
RECORDED_MERGED_INTO_FALSE = 26
#: at D = D_ref against the reference with its 1-px lines given to the nearest cell
#: (:func:`share_lines`; the watershed's regions tile the image, lines included)
RECORDED_SHARED = (860, 40, 42, 0.9545)
#: mean over the frames of the mean IoU of the matches at D = D_ref: as drawn, lines shared
RECORDED_MEAN_IOU = (0.880, 0.898)
F1_TOL = 0.0025
COUNT_TOL = 2


@pytest.fixture(scope="module")
def data():
    import tifffile

    movie = read_movie(DATA / "013_crop.tif", pixel_size=PIXEL_SIZE)
    ref = tifffile.imread(DATA / "013_crop_labels.tif").astype(np.int32)
    return movie, ref


def reference_diameter(ref: np.ndarray) -> float:
    """Median equivalent-circle diameter (px) of the reference cells, over all frames."""
    areas = np.concatenate([np.bincount(r.ravel())[1:] for r in ref])
    areas = areas[areas > 0]
    return float(np.median(np.sqrt(4.0 * areas / np.pi)))


def annotated_area(ref2d: np.ndarray) -> np.ndarray:
    """The reference cells and the 1-px lines between them (closed, holes filled)."""
    from scipy import ndimage

    fg = ref2d > 0
    closed = ndimage.binary_closing(fg, np.ones((3, 3), bool), border_value=0)
    return ndimage.binary_fill_holes(closed | fg)


def restrict(pred: np.ndarray, ref2d: np.ndarray) -> np.ndarray:
    """Zero the predicted regions with at most half of their pixels in the annotated area."""
    ann = annotated_area(ref2d).ravel()
    n = np.bincount(pred.ravel())
    inside = np.bincount(pred.ravel(), weights=ann, minlength=n.size)
    keep = inside > 0.5 * n
    keep[0] = False
    return np.where(keep[pred], pred, 0)


def share_lines(ref2d: np.ndarray) -> np.ndarray:
    """The reference with each line pixel of the annotated area given to its nearest cell."""
    from skimage.segmentation import expand_labels

    return np.where(annotated_area(ref2d), expand_labels(ref2d, 1), 0)


def _overlaps(pred, ref2d):
    ok = (pred > 0) & (ref2d > 0)
    pairs, cnt = np.unique(np.stack([pred[ok], ref2d[ok]]), axis=1, return_counts=True)
    return pairs[0], pairs[1], cnt, np.bincount(pred.ravel()), np.bincount(ref2d.ravel())


def breakdown(pred: np.ndarray, ref2d: np.ndarray) -> dict:
    """Why cells are missed (fn) and regions are false (fp) at IoU 0.5.

    A missed reference cell is *merged* when most of it lies in one predicted region that
    also holds most of another reference cell, *split* when most of two or more predicted
    regions lie in it, else *other* (a boundary misplaced, or a cell too small to find).
    A false region is a *merge* when it holds most of two or more reference cells, a
    *fragment* when it lies mostly in a reference cell that most of two or more regions lie
    in, else *other*.
    """
    lp, lt, c, ap, at = _overlaps(pred, ref2d)
    iou = c / (ap[lp] + at[lt] - c)
    matched_t, matched_p = set(lt[iou > 0.5]), set(lp[iou > 0.5])
    holds = c > 0.5 * at[lt]   # region lp holds most of cell lt
    inside = c > 0.5 * ap[lp]  # region lp lies mostly in cell lt
    n_held = np.bincount(lp[holds], minlength=ap.size)
    n_frag = np.bincount(lt[inside], minlength=at.size)
    out = dict.fromkeys(RECORDED_BREAKDOWN, 0)
    out["merged_into_false"] = 0  # of the merged: those whose region matches no cell
    for t in set(np.unique(ref2d[ref2d > 0]).tolist()) - matched_t:
        holder = lp[holds & (lt == t)]
        if holder.size and n_held[holder[0]] >= 2:
            out["merged"] += 1
            out["merged_into_false"] += int(holder[0] not in matched_p)
        elif n_frag[t] >= 2:
            out["split"] += 1
        else:
            out["other"] += 1
    for p in set(np.unique(pred[pred > 0]).tolist()) - matched_p:
        host = lt[inside & (lp == p)]
        if n_held[p] >= 2:
            out["fp_merge"] += 1
        elif host.size and n_frag[host[0]] >= 2:
            out["fp_fragment"] += 1
        else:
            out["fp_other"] += 1
    return out


@pytest.fixture(scope="module")
def results(data):
    movie, ref = data
    d_ref = reference_diameter(ref)
    out = {}
    for ratio in RECORDED:
        seg = segment(movie, ratio * d_ref * PIXEL_SIZE).labels
        preds = [restrict(np.asarray(seg[t]), ref[t]) for t in range(movie.n_frames)]
        scores = [match_scores(p, r) for p, r in zip(preds, ref)]
        out[ratio] = preds, scores
    return out


def test_reference_data(data):
    movie, ref = data
    assert movie.images["intensity"].shape == ref.shape == (11, 160, 257)
    n_cells = sum(int(np.count_nonzero(np.bincount(r.ravel())[1:])) for r in ref)
    assert n_cells == 902
    assert np.unique(ref[ref > 0]).size == 90  # tracked: the same cells over the frames
    assert reference_diameter(ref) == pytest.approx(20.217, abs=1e-3)
    assert reference_diameter(np.stack([share_lines(r) for r in ref])) == pytest.approx(21.110, abs=1e-3)
    # the reference cells never touch: 1-px lines of 0 between them
    for r in ref:
        for a, b in ((r[:, 1:], r[:, :-1]), (r[1:], r[:-1])):
            assert not np.any((a != b) & (a > 0) & (b > 0))


def test_match_scores_against_a_direct_count(data, results):
    """match_scores on the real frames equals a direct per-cell count of IoU > 0.5 pairs."""
    _, ref = data
    preds, scores = results[1.0]
    for t in (0, 5, 10):
        p, r = preds[t], ref[t]
        tp = 0
        for cell in np.unique(r[r > 0]):
            inside = r == cell
            regions, cnt = np.unique(p[inside & (p > 0)], return_counts=True)
            for reg, c in zip(regions, cnt):
                tp += c / (inside.sum() + (p == reg).sum() - c) > 0.5
        n_pred, n_true = np.unique(p[p > 0]).size, np.unique(r[r > 0]).size
        assert (scores[t]["tp"], scores[t]["fp"], scores[t]["fn"]) == (tp, n_pred - tp, n_true - tp)


@pytest.mark.parametrize("ratio", sorted(RECORDED))
def test_f1_on_the_real_movie(results, ratio):
    _, scores = results[ratio]
    tp, fp, fn = (sum(s[k] for s in scores) for k in ("tp", "fp", "fn"))
    f1 = 2 * tp / (2 * tp + fp + fn)
    rtp, rfp, rfn, rf1 = RECORDED[ratio]
    assert abs(f1 - rf1) <= F1_TOL, (ratio, f1, tp, fp, fn)
    assert abs(tp - rtp) <= COUNT_TOL and abs(fp - rfp) <= COUNT_TOL and abs(fn - rfn) <= COUNT_TOL
    per_frame = [s["f1"] for s in scores]
    # one cell decision in a frame of ~82 cells moves its F1 by ~0.012
    assert min(per_frame) == pytest.approx(RECORDED_FRAMES[ratio][0], abs=0.013)
    assert max(per_frame) == pytest.approx(RECORDED_FRAMES[ratio][1], abs=0.013)


def test_f1_hardly_depends_on_the_diameter(results):
    """The knob's claim on real data: the same cells for any D in 0.75-1.33 x D_ref."""
    f1 = []
    for _, scores in results.values():
        tp, fp, fn = (sum(s[k] for s in scores) for k in ("tp", "fp", "fn"))
        f1.append(2 * tp / (2 * tp + fp + fn))
    assert max(f1) - min(f1) <= 0.002


def test_error_breakdown_at_the_reference_diameter(data, results):
    _, ref = data
    preds, scores = results[1.0]
    total = dict.fromkeys(RECORDED_BREAKDOWN, 0) | {"merged_into_false": 0}
    for p, r in zip(preds, ref):
        for k, v in breakdown(p, r).items():
            total[k] += v
    assert abs(total["merged_into_false"] - RECORDED_MERGED_INTO_FALSE) <= COUNT_TOL
    assert np.mean([s["mean_iou"] for s in scores]) == pytest.approx(RECORDED_MEAN_IOU[0], abs=0.002)
    # the causes add up to the misses and false regions
    assert total["merged"] + total["split"] + total["other"] == sum(s["fn"] for s in scores)
    assert total["fp_merge"] + total["fp_fragment"] + total["fp_other"] == sum(s["fp"] for s in scores)
    for k, v in RECORDED_BREAKDOWN.items():
        assert abs(total[k] - v) <= COUNT_TOL, (k, total)


def test_f1_with_the_lines_shared(data, results):
    """Giving the reference's 1-px lines to its cells (as the watershed's regions include
    them) raises the IoU of the matches and turns a few borderline ones into hits."""
    _, ref = data
    preds, _ = results[1.0]
    shared = [share_lines(r) for r in ref]
    assert all(not np.any((s == 0) & annotated_area(r)) for s, r in zip(shared, ref))
    scores = [match_scores(p, s) for p, s in zip(preds, shared)]
    tp, fp, fn = (sum(s[k] for s in scores) for k in ("tp", "fp", "fn"))
    rtp, rfp, rfn, rf1 = RECORDED_SHARED
    assert abs(2 * tp / (2 * tp + fp + fn) - rf1) <= F1_TOL
    assert np.mean([s["mean_iou"] for s in scores]) == pytest.approx(RECORDED_MEAN_IOU[1], abs=0.002)
    assert abs(tp - rtp) <= COUNT_TOL and abs(fp - rfp) <= COUNT_TOL and abs(fn - rfn) <= COUNT_TOL
