import re

import numpy as np
import pytest

from epitool import InputError, Movie
from epitool.cli import main
from epitool.io import read_movie, write_tiff
from epitool.segmentation import (estimate_diameter, is_skeleton, match_scores, segment,
                                  skeleton_frame, watershed_frame)
from epitool.synthetic import (equivalent_diameters, membrane_image, skeleton_image, varied_tissue,
                               voronoi_tissue)


def tissue(seed, n=150, size=320):
    lab = voronoi_tissue((size, size), n, seed=seed)
    return lab, np.sqrt(size * size / n) * 1.1


def test_match_scores_exact_and_shifted():
    lab, _ = tissue(1, 60, 200)
    s = match_scores(lab, lab)
    assert (s["tp"], s["fp"], s["fn"], s["f1"], s["mean_iou"]) == (60, 0, 0, 1.0, 1.0)
    merged = lab.copy()
    merged[merged == 2] = 1  # one false merge: cell 1 may still match, 2 is missed
    s = match_scores(merged, lab)
    assert s["fn"] >= 1 and s["tp"] >= 58 and s["tp"] + s["fn"] == 60


@pytest.mark.parametrize("noise,f1_min", [(0.0, 0.97), (0.1, 0.97), (0.2, 0.95)])
def test_watershed_on_membrane_images(noise, f1_min):
    lab, d = tissue(11)
    img = membrane_image(lab, width=2, blur=1.5, noise=noise, seed=2)
    seg = watershed_frame(img, d)
    assert match_scores(seg, lab)["f1"] >= f1_min


def test_dark_boundaries_and_physical_units():
    lab, d = tissue(12)
    img = 1.0 - membrane_image(lab, width=2, blur=1.5, noise=0.05, seed=3)
    movie = Movie(images={"cyto": np.stack([img, img])}, pixel_size=0.5)
    out = segment(movie, d * 0.5, boundary="dark")
    assert out.labels.shape == (2, 320, 320) and out.pixel_size == 0.5
    assert match_scores(out.labels[1], lab)["f1"] >= 0.97
    assert out.source["segmentation"]["channel"] == "cyto"


def test_blank_frame_gives_no_cells():
    assert watershed_frame(np.zeros((50, 50)), 10).max() == 0


def test_segment_errors():
    movie = Movie(images={"a": np.zeros((1, 20, 20)), "b": np.zeros((1, 20, 20))})
    with pytest.raises(InputError, match="several channels"):
        segment(movie, 10)
    with pytest.raises(InputError, match="at least 3 pixels"):
        segment(movie, 1, channel="a")
    with pytest.raises(InputError, match="method must be"):
        segment(movie, 10, channel="a", method="magic")


def test_cellpose_missing_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "cellpose", None)  # as if the extra were not installed
    movie = Movie(images={"a": np.zeros((1, 20, 20))})
    with pytest.raises(InputError, match=r'pip install "epitool\[cellpose\]"'):
        segment(movie, 10, method="cellpose")


def test_segment_cli_round_trip(tmp_path):
    lab, d = tissue(13, 80, 240)
    img = membrane_image(lab, width=2, blur=1.2, noise=0.05, seed=4)
    p = write_tiff(tmp_path / "membrane.tif", np.stack([img, img]).astype(np.float32),
                   pixel_size=0.65, frame_interval=3.0)
    out = tmp_path / "seg"
    assert main(["segment", str(p), "--out", str(out), "--cell-diameter", str(d * 0.65)]) == 0
    m = read_movie(out / "masks.tif")
    assert m.pixel_size == pytest.approx(0.65, rel=1e-6) and m.frame_interval == pytest.approx(3.0)
    assert match_scores(m.labels[0], lab)["f1"] >= 0.97


# ----------------------------------------------------------------- cell_diameter = true median
#: varied synthetic tissues (size spread, 4-8-sided cells, blur, noise, uneven illumination,
#: debris, junctions and cytoplasm of unequal brightness), each with its true labels
VARIED = {
    "spread": dict(size_spread=0.35, width=2, blur=1.5, noise=0.15, junction_spread=0.4),
    "blurred": dict(size_spread=0.25, width=3, blur=2.5, noise=0.15, junction_spread=0.3),
    "uneven": dict(size_spread=0.25, width=2, blur=1.5, noise=0.1, illumination=0.5,
                   interior_spread=0.5, junction_spread=0.3),
    "debris": dict(size_spread=0.25, width=2, blur=1.5, noise=0.2, debris=8, junction_spread=0.3),
}


def varied_case(name, seed=1, size=256, d_true=22.0):
    kw = dict(VARIED[name])
    spread = kw.pop("size_spread")
    n = int(round(size * size / (np.pi * d_true ** 2 / 4)))
    lab = varied_tissue((size, size), n, size_spread=spread, seed=100 + seed)
    img = membrane_image(lab, seed=200 + seed, **kw)
    return lab, img, float(np.median(equivalent_diameters(lab)))


def test_varied_tissue_is_varied():
    lab = varied_tissue((256, 256), 130, size_spread=0.35, seed=3)
    d = equivalent_diameters(lab)
    assert lab.max() >= 120 and 0.25 <= d.std() / d.mean() <= 0.45
    from epitool.contacts import contacts

    c = contacts(lab, gap=0)
    inner = np.setdiff1d(np.arange(1, lab.max() + 1),
                         np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])))
    sides = c[c["focal"].isin(inner)].groupby("focal").size()
    assert set(range(4, 9)) <= set(sides.unique())  # 4- to 8-sided cells all occur


@pytest.mark.parametrize("name", sorted(VARIED))
@pytest.mark.parametrize("ratio", [0.75, 1.0, 1.33])
def test_f1_over_the_diameter_range(name, ratio):
    """cell_diameter means the median equivalent diameter: anything within 0.75-1.33 x it
    gives F1 >= 0.95 (IoU 0.5) against the true labels."""
    lab, img, d_true = varied_case(name)
    seg = watershed_frame(img, ratio * d_true)
    assert match_scores(seg, lab)["f1"] >= 0.95


#: the diameters tried, over the true median: the range in which any D must do (issue 15)
D_GRID = (0.75, 0.9, 1.0, 1.15, 1.33)


@pytest.mark.parametrize("name", ["size spread", "all of these", "noisy", "debris", "blurred",
                                  "uneven light", "plain"])
def test_f1_over_the_diameter_grid_on_the_calibration_tissues(name):
    """Issue 15, point 1: on every tissue of the benchmark's calibration set (7 kinds x
    seeds 1, 2, 320 x 320 px, D_true = 22 px) any D in 0.75-1.33 x the true median diameter
    gives F1 >= 0.95 (IoU 0.5). The widest size spread and all effects at once were the
    last under the bar (0.946, 0.948) before the lines were redrawn on the finer image."""
    from epitool.benchmarks.bench_segment import calibration_cases

    worst = min(match_scores(watershed_frame(img, r * d_true), lab)["f1"]
                for _, lab, img, d_true in calibration_cases([name]) for r in D_GRID)
    assert worst >= 0.95


#: floors measured on held-out seed 7 (never used for a setting or a diagnosis) over D_GRID:
#: the bar 0.95 where it holds; "all of these" does not reach it (0.9396, issue 15 stays open)
HELD_OUT_FLOOR = {"size spread": 0.954, "noisy": 0.968, "all of these": 0.939}


@pytest.mark.parametrize("name", sorted(HELD_OUT_FLOOR))
def test_f1_over_the_diameter_grid_on_a_held_out_seed(name):
    """Held-out seed 7 of the benchmark's tissues (``bench_segment``: seeds 7-12 are the
    held-out set): the minimum F1 over D in 0.75-1.33 x D_true as measured when the code
    was fixed -- >= 0.95 on the widest size spread and the noisiest tissue; 0.94 with all
    effects at once, under the bar (docs/segmentation.md: invisible cells and merges)."""
    from epitool.benchmarks.bench_segment import calibration_cases

    (_, lab, img, d_true), = calibration_cases([name], (7,))
    worst = min(match_scores(watershed_frame(img, r * d_true), lab)["f1"] for r in D_GRID)
    assert worst >= HELD_OUT_FLOOR[name]
    if name != "all of these":
        assert worst >= 0.95


def test_histogram_quantiles_are_continuous():
    """The merge costs are quantiles of 64-bin histograms (0.039 wide). Interpolated within
    the bin they follow np.quantile of the raw values (to 0.005 for values spread evenly in
    their bins; within a bin otherwise) and move smoothly with the data: with bin centres a
    cost jumped by a whole bin, and a threshold step flipped many merges at once."""
    from epitool.segmentation import _HI, _LO, _NBINS, _hist_quantile

    rng = np.random.default_rng(0)
    w = (_HI - _LO) / _NBINS
    for v in (rng.uniform(_LO, _HI, 100_000), rng.normal(0.4, 0.2, 5_000)):
        b = np.clip(((v - _LO) / w).astype(np.int64), 0, _NBINS - 1)
        h = np.bincount(b, minlength=_NBINS)
        for q in (0.2, 0.5, 0.8):
            ref = np.quantile(v, q)
            tol = 0.005 if len(v) == 100_000 else w
            assert _hist_quantile(h, q, _LO, _HI) == pytest.approx(ref, abs=tol)
    # one more value in a bin moves the median by a fraction of the bin, not a bin
    h = np.zeros(_NBINS, np.int64)
    h[10], h[11] = 50, 50
    m0 = _hist_quantile(h, 0.5, _LO, _HI)
    h[11] += 1
    assert 0 < _hist_quantile(h, 0.5, _LO, _HI) - m0 < 0.05 * w


def test_redrawn_lines_keep_the_regions():
    """The redraw moves only the lines between the merged regions: the same labels in the
    same places (each region's IoU with itself before the redraw > 0.8), each in one
    piece, and the lines no farther from the true ones (mean distance within 0.05 px)."""
    import epitool.segmentation as sg
    from scipy import ndimage

    from epitool.tracking import pair_counts

    lab, img, d_true = varied_case("spread", seed=2)
    saved = sg._REFINE, sg._MERGE_COST_FINE
    try:
        sg._REFINE = 0.0
        coarse = watershed_frame(img, d_true)
        sg._REFINE, sg._MERGE_COST_FINE = saved[0], 0.0
        redrawn = watershed_frame(img, d_true)
    finally:
        sg._REFINE, sg._MERGE_COST_FINE = saved
    assert redrawn.max() == coarse.max()
    assert all(ndimage.label(redrawn[sl] == i)[1] == 1
               for i, sl in enumerate(ndimage.find_objects(redrawn), 1))
    lp, lc, n = pair_counts(redrawn, coarse)
    same = lp == lc
    area_r, area_c = np.bincount(redrawn.ravel()), np.bincount(coarse.ravel())
    iou = n[same] / (area_r[lp[same]] + area_c[lc[same]] - n[same])
    assert len(iou) == coarse.max() and iou.min() > 0.8

    def line_distance(pred):
        def edges(x):
            e = np.zeros(x.shape, bool)
            e[:, :-1] |= x[:, :-1] != x[:, 1:]
            e[:-1, :] |= x[:-1, :] != x[1:, :]
            return e
        return ndimage.distance_transform_edt(~edges(lab))[edges(pred)].mean()

    assert line_distance(redrawn) < line_distance(coarse) + 0.05


def test_auto_diameter_estimate_and_record():
    lab, img, d_true = varied_case("spread", seed=2)
    assert estimate_diameter(img) == pytest.approx(d_true, rel=0.1)
    movie = Movie(images={"membrane": img[None]}, pixel_size=0.5)
    out = segment(movie, "auto")
    rec = out.source["segmentation"]
    assert rec["cell_diameter"] == "auto"
    assert rec["cell_diameter_estimate"] == pytest.approx(0.5 * d_true, rel=0.1)
    assert match_scores(out.labels[0], lab)["f1"] >= 0.95
    with pytest.raises(InputError, match="number or 'auto'"):
        segment(movie, "large")


def test_far_diameter_warns_with_the_estimate(tmp_path, capsys):
    """Issue 14: a diameter far off the cells is warned about, with the diameter the image
    suggests (estimate_diameter) and the option to set -- also at 0-2 cells per frame."""
    import json

    from epitool.cli import main
    from epitool.errors import EpitoolWarning
    from epitool.io import write_tiff

    lab, img, d_true = varied_case("spread", size=128)
    with pytest.warns(EpitoolWarning, match=r"cells of median diameter .* with the given cell "
                                            r"diameter 86.5 px.*pass cell_diameter=(\d+\.?\d*) or 'auto'"):
        segment(Movie(images={"m": img[None]}), 4 * d_true)
    src = write_tiff(tmp_path / "m.tif", img[None], pixel_size=0.5)
    out = tmp_path / "seg"
    assert main(["segment", str(src), "--cell-diameter", str(10 * 0.5 * d_true), "--out", str(out)]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert len(err) == 1 and err[0].startswith("epitool segment: warning: segmentation found ")
    m = re.search(r"found (\d+) cell\(s\) per frame .* suggests about ([\d.]+) µm: pass "
                  r"--cell-diameter ([\d.]+) or auto", err[0])
    assert m and int(m.group(1)) <= 2, err[0]
    assert float(m.group(3)) == pytest.approx(0.5 * d_true, rel=0.25)    # the true median diameter
    rec = json.loads((out / "run.json").read_text())
    assert rec["warnings"] == [err[0][len("epitool segment: warning: "):]]


def test_settings_accept_auto_and_numbers():
    from epitool.settings import SettingsError, build
    from epitool.stages import SegmentSettings

    assert SegmentSettings(cell_diameter="auto").cell_diameter == "auto"
    assert SegmentSettings(cell_diameter=12).cell_diameter == 12.0
    with pytest.raises(SettingsError, match="auto"):
        SegmentSettings(cell_diameter="big")
    with pytest.raises(SettingsError, match="> 0"):
        SegmentSettings(cell_diameter=-1.0)
    assert build(SegmentSettings, {"method": "skeleton"}).method == "skeleton"


# ----------------------------------------------------------------- skeleton images
def _area_of(lab):
    return np.bincount(lab.ravel())


def test_skeleton_route_against_voronoi_truth():
    truth = voronoi_tissue((200, 200), 60, seed=5)
    # a tissue patch inside an outer background: the whole cells within a circle, outside = 0
    yy, xx = np.mgrid[0:200, 0:200]
    outside = np.unique(truth[(yy - 100) ** 2 + (xx - 100) ** 2 >= 85 ** 2])
    truth = np.where(np.isin(truth, outside), 0, truth)
    from skimage.segmentation import relabel_sequential

    truth = relabel_sequential(truth)[0]
    skel = skeleton_image(truth)
    assert skel.dtype == np.uint8 and set(np.unique(skel)) == {0, 255} and is_skeleton(skel)
    assert not is_skeleton(membrane_image(truth, width=2, blur=1.0, noise=0.05))
    lab = skeleton_frame(skel)
    assert lab.max() == truth.max()  # every enclosed cell, nothing of the outside
    assert np.all(lab[truth == 0][skel[truth == 0] == 0] == 0)  # outer background unlabelled
    s = match_scores(lab, truth)
    # a line pixel lies between two cells and goes to one of them: the share of pixels on
    # lines (8 % here) bounds what the IoU can lose
    line_share = np.count_nonzero(skel) / np.count_nonzero(lab)
    assert s["tp"] == truth.max() and s["mean_iou"] >= 1 - 1.1 * line_share
    # areas: the line pixels go to the neighbours, so each area is within the pixels of
    # its own outline (4 sqrt(A) is more than a convex polygon's perimeter) of the true one
    from epitool.tracking import pair_counts

    lp, lt, c = pair_counts(lab, truth)
    ok = (lp > 0) & (lt > 0) & (c > 0.5 * _area_of(truth)[lt])
    a_seg, a_true = _area_of(lab)[lp[ok]], _area_of(truth)[lt[ok]]
    perim = 4 * np.sqrt(a_true)
    assert np.all(np.abs(a_seg - a_true) <= perim)
    assert np.median(np.abs(a_seg - a_true) / a_true) < 0.08
    # the lines on the patch's outer edge lie outside the true cells and are given to them
    assert 0 <= a_seg.sum() - a_true.sum() < 2 * np.pi * 85


def test_skeleton_contacts_across_the_lines():
    """Neighbours across a 1-px line: with the lines given to the cells and also with the
    lines left as 0 (the default contact gap of 2 px bridges them)."""
    from scipy import ndimage

    from epitool.contacts import contacts

    truth = voronoi_tissue((160, 160), 40, seed=7)
    skel = skeleton_image(truth)
    pairs = lambda df: set(map(tuple, np.sort(df[["focal", "neighbor"]].to_numpy(), axis=1)))
    lab = skeleton_frame(skel)
    lp, lt, c = __import__("epitool.tracking", fromlist=["pair_counts"]).pair_counts(lab, truth)
    best = {}
    for p_, t_, n_ in zip(lp, lt, c):
        if p_ > 0 and t_ > 0 and n_ > best.get(p_, (0, 0))[1]:
            best[p_] = (t_, n_)
    to_truth = np.zeros(lab.max() + 1, int)
    for p_, (t_, _) in best.items():
        to_truth[p_] = t_
    want = pairs(contacts(truth, gap=0))
    got = {tuple(sorted((to_truth[a], to_truth[b]))) for a, b in pairs(contacts(lab))}
    assert got == want
    enclosed, _ = ndimage.label(skel == 0, structure=ndimage.generate_binary_structure(2, 1))
    got0 = {tuple(sorted((to_truth[lab[enclosed == a][0]], to_truth[lab[enclosed == b][0]])))
            for a, b in pairs(contacts(enclosed))}  # default gap, lines as 0
    assert got0 == want


def test_watershed_on_a_skeleton_uses_the_skeleton_route():
    truth = voronoi_tissue((120, 120), 25, seed=2)
    movie = Movie(images={"skeleton": skeleton_image(truth)[None]})
    with pytest.warns(UserWarning, match="skeleton"):
        out = segment(movie, 20.0)
    assert out.labels.max() == 25 and out.source["segmentation"]["method"] == "skeleton"
    assert segment(movie, method="skeleton").labels.max() == 25  # no diameter needed
    with pytest.raises(InputError, match="two values"):
        skeleton_frame(np.arange(100).reshape(10, 10))


def test_analyze_reports_the_enclosed_cells_of_a_skeleton_folder(tmp_path):
    import pandas as pd

    from epitool.synthetic_motion import moving_tissue

    mt = moving_tissue((160, 160), 40, 3, seed=4, noise=0.03)
    folder = tmp_path / "skeletons"
    folder.mkdir()
    enclosed = []
    for t in range(3):
        skel = skeleton_image(mt.labels[t])
        write_tiff(folder / f"frame_{t:03d}.tif", skel[None])
        # the cells the skeleton encloses: slivers at the image border narrower than the
        # lines (under 5 px off the lines) vanish into them
        inside = np.bincount(mt.labels[t][skel == 0], minlength=mt.labels[t].max() + 1)
        enclosed.append(np.flatnonzero(inside >= 5))
    out = tmp_path / "rep"
    assert main(["analyze", str(folder), "--out", str(out), "--cell-diameter", "20",
                 "--set", "segment.method=skeleton", "--set", "lisa.permutations=99",
                 "--set", "oscillations.grid=[4]"]) == 0
    cells = pd.read_parquet(out / "measure" / "cells.parquet")
    for t in range(3):
        truth = mt.truth[(mt.truth["frame"] == t) & mt.truth["label"].isin(enclosed[t])]
        got = cells[cells["frame"] == t]
        assert len(got) == len(truth) and len(truth) >= 45
        assert np.sort(got["area"].to_numpy()) == pytest.approx(np.sort(truth["area"].to_numpy()),
                                                               rel=0.25, abs=30)
        whole = mt.truth[mt.truth["frame"] == t]["area"].sum()  # every pixel is some cell's
        assert got["area"].sum() == pytest.approx(whole, rel=0.01)
