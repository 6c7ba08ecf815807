"""Overlap tracking against synthetic truth, hand-built cases and a contingency reference."""

import numpy as np
import pandas as pd
import pytest

from epitool.errors import InputError
from epitool.movie import FrameStack, Movie
from epitool.synthetic_motion import moving_tissue, score_tracking
from epitool.tracking import lineage, pair_counts, relabel, track, write_tracked_labels

MOTION = dict(noise=0.03, flow=0.03, drift=(0.01, 0.02), division_rate=0.01)


@pytest.fixture(scope="module")
def windowed_movies():
    return [moving_tissue((320, 320), 160, 30, seed=s, **MOTION) for s in (1, 2, 3)]


@pytest.fixture(scope="module")
def periodic_movies():
    return [moving_tissue((320, 320), 160, 30, seed=s, periodic=True, noise=0.04, flow=0.03,
                          division_rate=0.01) for s in (1, 2, 3)]


def pooled(movies, **kw):
    tot = np.zeros(6)
    for mt in movies:
        s = score_tracking(track(mt.labels, min_area=30, **kw), mt.truth, min_area=30)
        tot += [s["links_found"], s["links_true"], s["divisions_right"], s["divisions_true"],
                s["links_predicted"], s["divisions_predicted"]]
    return tot[0] / tot[1], tot[2] / tot[3], tot[0] / tot[4], tot[2] / max(tot[5], 1)


def test_pair_counts_matches_unique_of_pixel_pairs():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 7, (40, 50)) * 1000003          # large, sparse label values
    b = np.repeat(rng.integers(0, 5, (40, 10)), 5, axis=1)
    la, lb, n = pair_counts(a, b)
    keys, counts = np.unique(np.stack([a.ravel(), b.ravel()]), axis=1, return_counts=True)
    np.testing.assert_array_equal(la, keys[0])
    np.testing.assert_array_equal(lb, keys[1])
    np.testing.assert_array_equal(n, counts)
    assert n.sum() == a.size


@pytest.mark.parametrize("dtype", [np.uint16, np.int32, np.int64])
def test_pair_counts_compiled_path_equals_unique_of_pixel_pairs(dtype):
    """Small labels take the compiled lookup-table pass; it gives the arrays of the sorting
    path and of np.unique over the pixel pairs exactly (integer counts), a background that
    overlaps more cells than the inline slots hold included."""
    from epitool.synthetic import voronoi_tissue
    from epitool.tracking import _pair_counts_sort

    a = voronoi_tissue((120, 150), 80, seed=1).astype(dtype)
    b = np.roll(voronoi_tissue((120, 150), 90, seed=2), 7, axis=1).astype(dtype)
    a[:40] = 0                                         # background meeting > _SLOTS cells
    b[b == 5] = 77                                     # a label absent from one frame
    la, lb, n = pair_counts(a, b)
    keys, counts = np.unique(np.stack([a.ravel().astype(np.int64), b.ravel().astype(np.int64)]),
                             axis=1, return_counts=True)
    np.testing.assert_array_equal(la, keys[0])
    np.testing.assert_array_equal(lb, keys[1])
    np.testing.assert_array_equal(n, counts)
    ref = _pair_counts_sort(a.ravel(), b.ravel())
    for got, want in zip((la, lb, n), ref):
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("mode", ["greedy", "global"])
def test_accuracy_on_windowed_movies(windowed_movies, mode):
    link_recall, div_recall, link_precision, div_precision = pooled(windowed_movies, mode=mode)
    assert link_recall >= 0.995 and link_precision >= 0.995
    assert div_recall >= 0.95 and div_precision >= 0.95


ROUNDING = {"1 px/frame": MOTION,
            "2 px/frame": dict(noise=0.06, flow=0.06, drift=(0.02, 0.04), division_rate=0.01)}


@pytest.fixture(scope="module")
def rounding_movies():
    return {lvl: [moving_tissue((320, 320), 160, 30, seed=s, rounding=True, **kw) for s in (1, 2)]
            for lvl, kw in ROUNDING.items()}


def _pooled_rounding(movies, **kw):
    keys = ["links_found", "links_true", "divisions_right", "divisions_true",
            "divisions_observed_right", "divisions_observed", "divisions_predicted"]
    tot = dict.fromkeys(keys, 0)
    for mt in movies:
        s = score_tracking(track(mt.labels, min_area=30, **kw), mt.truth, min_area=30)
        for k in keys:
            tot[k] += s[k]
    return tot


def test_rounding_generator_shrinks_mothers_and_splits_daughters(rounding_movies):
    """Mothers end at ~40-60 % of their area two frames earlier; the smaller daughter holds
    25-50 % of the pair; cells move 1 and 2 px per frame."""
    for lvl, movies in rounding_movies.items():
        shrink, split, step = [], [], []
        for mt in movies:
            tr = mt.truth
            for mo in set(tr.loc[tr.parent_id >= 0, "parent_id"]):
                g = tr[tr.cell_id == mo].sort_values("frame")
                d = tr[tr.parent_id == mo]
                d = d[d.frame == d.frame.min()]
                if len(g) < 4:         # a mother outside the field of view
                    continue
                inside = (g.y.iloc[-1] > 30) & (g.y.iloc[-1] < 290) & (g.x.iloc[-1] > 30) & (g.x.iloc[-1] < 290)
                if inside and len(d) == 2:
                    shrink.append(g.area.iloc[-1] / g.area.iloc[-4])
                    split.append(d.area.min() / d.area.sum())
            s = tr.sort_values(["cell_id", "frame"])
            dy, dx = s.groupby("cell_id").y.diff(), s.groupby("cell_id").x.diff()
            ok = (s.groupby("cell_id").frame.diff() == 1) & (s.area > 200)
            step.append(np.hypot(dy, dx)[ok])
        assert len(shrink) >= 30         # interior divisions in two movies
        assert 0.4 <= np.median(shrink) <= 0.6 and np.percentile(shrink, 90) < 0.7
        assert 0.22 <= np.percentile(split, 5) and np.percentile(split, 95) <= 0.5
        v = np.concatenate(step).mean()
        assert (0.8 < v < 1.3) if lvl == "1 px/frame" else (1.6 < v < 2.4), (lvl, v)


@pytest.mark.parametrize("mode", ["greedy", "global"])
def test_accuracy_with_mitotic_rounding(rounding_movies, mode):
    """The issue's bar: links >= 99.5 %, divisions (both daughters parented) >= 95 %; the
    TrackMate rule finds only about two thirds of these divisions."""
    slow = _pooled_rounding(rounding_movies["1 px/frame"], mode=mode)
    assert slow["links_found"] / slow["links_true"] >= 0.995
    assert slow["divisions_right"] / slow["divisions_true"] >= 0.95
    assert slow["divisions_right"] / slow["divisions_predicted"] >= 0.95
    old = _pooled_rounding(rounding_movies["1 px/frame"], mode=mode, divisions="iou")
    assert old["divisions_right"] / old["divisions_true"] < 0.75
    fast = _pooled_rounding(rounding_movies["2 px/frame"], mode=mode)
    # at 2 px/frame (rules R, N, C3, G): links 11144 / 11200 (the misses are at the window's
    # edge, cells sliding in and out); every division whose daughters are both in view is
    # found (60 / 60; the others have a daughter outside the field or under min_area)
    assert fast["links_found"] / fast["links_true"] >= 0.995
    assert fast["divisions_observed_right"] / fast["divisions_observed"] >= 0.97
    assert fast["divisions_right"] / fast["divisions_predicted"] >= 0.95


def test_rounded_division_with_a_small_daughter_is_reconciled():
    """A rounded mother (frame 1) splits into a big daughter (IoU 0.75 with it: the
    TrackMate rule continues the mother's track) and a small one (IoU 0.25: a new cell)."""
    f = np.zeros((3, 40, 40), np.int32)
    f[:, :, :] = 1                                # the surrounding tissue
    f[0, 10:30, 10:30] = 2                        # mother, 400 px
    f[1, 15:25, 10:30] = 3                        # rounded: 200 px, the tissue takes the rest
    f[2] = f[1]
    f[2, 15:25, 10:25] = 4                        # big daughter, 150 px
    f[2, 15:25, 25:30] = 5                        # small daughter, 50 px
    for mode in ("greedy", "global"):
        t = track(f, mode=mode).set_index(["frame", "label"])
        mother = t.loc[(1, 3), "track_id"]
        assert t.loc[(0, 2), "track_id"] == mother
        for d in (4, 5):
            assert t.loc[(2, d), "parent_track_id"] == mother and t.loc[(2, d), "generation"] == 1
        np.testing.assert_allclose(t.loc[(2, 5), "link_iou"], 0.25)
        old = track(f, mode=mode, divisions="iou").set_index(["frame", "label"])
        assert old.loc[(2, 4), "track_id"] == old.loc[(1, 3), "track_id"]
        assert old.loc[(2, 5), "parent_track_id"] == -1


def test_entering_cell_sliver_and_merge_are_not_divisions():
    f = np.zeros((2, 30, 60), np.int32)
    f[0, :, :30] = 1
    f[0, :, 30:] = 2
    f[1] = f[0]
    f[1, :, 0:3] = 7          # a cell sliding in at the left edge takes a sliver of cell 1
    f[1, 0:4, 40:44] = 8      # a 16-px fragment cut off cell 2 (segmentation error)
    t = track(f).set_index(["frame", "label"])
    assert t.loc[(1, 1), "track_id"] == t.loc[(0, 1), "track_id"]
    assert t.loc[(1, 2), "track_id"] == t.loc[(0, 2), "track_id"]
    assert t.loc[(1, 7), "parent_track_id"] == -1 and t.loc[(1, 8), "parent_track_id"] == -1
    # at the edge, two comparable pieces of an edge cell with a poor share are not a division
    g = np.zeros((2, 30, 60), np.int32)
    g[0, :, :20] = 1
    g[0, :, 20:] = 2
    g[1, :, :12] = 5          # cell 1 leaving (share 1.0) ...
    g[1, :, 12:30] = 6        # ... and a cell entering with 8 of its 18 columns from cell 1
    g[1, :, 30:] = 2
    t = track(g).set_index(["frame", "label"])
    assert (t.xs(1)["parent_track_id"] == -1).all()
    # a merge keeps the best-overlapping track; the other ends
    h = np.zeros((2, 20, 40), np.int32)
    h[0, :, :25] = 1
    h[0, :, 25:] = 2
    h[1] = 3
    t = track(h, min_iou=0.1).set_index(["frame", "label"])
    assert t.loc[(1, 3), "track_id"] == t.loc[(0, 1), "track_id"]
    assert t.loc[(1, 3), "parent_track_id"] == -1


def test_lineage_takes_n_frames_as_an_argument_not_from_attrs():
    f = np.zeros((4, 10, 10), np.int32)
    f[:2, 2:8, 2:8] = 1                  # a cell seen in frames 0-1 of a 4-frame movie
    f[2:, 0:2, 0:2] = 0
    t = track(f)
    assert t.attrs["n_frames"] == 4      # metadata only
    assert lineage(t).fate.tolist() == ["end"]                   # last frame + 1 = 2
    assert lineage(t, n_frames=4).fate.tolist() == ["lost"]
    t.attrs["n_frames"] = 99             # never read back
    assert lineage(t).fate.tolist() == ["end"]
    with pytest.raises(InputError, match="n_frames"):
        lineage(t, n_frames=-1)


@pytest.mark.parametrize("mode", ["greedy", "global"])
def test_accuracy_on_periodic_movies(periodic_movies, mode):
    link_recall, div_recall, link_precision, div_precision = pooled(periodic_movies, mode=mode)
    assert link_recall >= 0.999 and link_precision >= 0.999
    assert div_recall >= 0.95 and div_precision >= 0.95


def _two_cells():
    """Frame 0: A (cols 0-9) and B (cols 10-19). Frame 1: A' inside A, X straddling A|B
    and overlapping A slightly better than B (IoU 0.294 vs 0.257)."""
    f0 = np.zeros((10, 20), np.int32)
    f0[:, :10] = 1
    f0[:, 10:] = 2
    f1 = np.zeros_like(f0)
    f1[:, :6] = 5
    f1[:, 6:10] = 7
    f1[:9, 10:14] = 7
    return np.stack([f0, f1])


def test_greedy_follows_trackmate_and_global_assigns_one_to_one():
    mov = _two_cells()
    g = track(mov, min_iou=0.2, mode="greedy", divisions="iou").set_index(["frame", "label"])
    # TrackMate rule: both targets pick A -> A divided; B is lost
    assert g.loc[(1, 5), "parent_track_id"] == g.loc[(0, 1), "track_id"]
    assert g.loc[(1, 7), "parent_track_id"] == g.loc[(0, 1), "track_id"]
    assert g.loc[(1, 7), "generation"] == 1
    # the overlap rule: X got only 53 % of its pixels from A (an edge cell): no division;
    # A' continues A and X starts a track of its own
    v = track(mov, min_iou=0.2, mode="greedy").set_index(["frame", "label"])
    assert v.loc[(1, 5), "track_id"] == v.loc[(0, 1), "track_id"]
    assert v.loc[(1, 7), "parent_track_id"] == -1 and (v["parent_track_id"] == -1).all()
    o = track(mov, min_iou=0.2, mode="global").set_index(["frame", "label"])
    assert o.loc[(1, 5), "track_id"] == o.loc[(0, 1), "track_id"]
    assert o.loc[(1, 7), "track_id"] == o.loc[(0, 2), "track_id"]
    assert (o["parent_track_id"] == -1).all()
    np.testing.assert_allclose(o.loc[(1, 7), "link_iou"], 36 / 140)


@pytest.mark.parametrize("mode", ["greedy", "global"])
def test_division_parentage_generation_and_lineage(mode):
    f = np.zeros((4, 20, 20), np.int32)
    f[0, 2:18, 2:18] = 3
    f[1, 2:18, 2:18] = 4
    f[2, 2:18, 2:10] = 8          # the cell splits into two halves
    f[2, 2:18, 10:18] = 9
    f[3] = f[2]
    t = track(f, mode=mode)
    t0 = t.loc[t.frame == 0, "track_id"].item()
    assert t.loc[t.frame == 1, "track_id"].item() == t0
    d = t[t.frame == 2]
    assert (d["parent_track_id"] == t0).all() and (d["generation"] == 1).all()
    assert d["track_id"].nunique() == 2 and t0 not in set(d["track_id"])
    np.testing.assert_allclose(d["link_iou"], 0.5)
    lin = lineage(t).set_index("track_id")
    assert lin.loc[t0, "fate"] == "divided" and lin.loc[t0, "n_children"] == 2
    assert set(lin.loc[list(d["track_id"]), "fate"]) == {"end"}


def test_three_way_split_keeps_two_best_daughters():
    f = np.zeros((2, 10, 30), np.int32)
    f[0, :, :] = 1
    f[1, :, :12] = 2
    f[1, :, 12:23] = 3
    f[1, :, 23:] = 4
    t = track(f, min_iou=0.2).set_index(["frame", "label"])
    mother = t.loc[(0, 1), "track_id"]
    assert t.loc[(1, 2), "parent_track_id"] == mother == t.loc[(1, 3), "parent_track_id"]
    assert t.loc[(1, 4), "parent_track_id"] == -1


def test_gap_closing_across_an_empty_frame():
    mt = moving_tissue((128, 128), 30, 6, seed=4, periodic=True, noise=0.02)
    mov = mt.labels.copy()
    mov[3] = 0                     # a frame with no cells at all
    without = track(mov)
    assert without[without.frame == 4]["track_id"].min() > without[without.frame == 2]["track_id"].max()
    closed = track(mov, max_gap=1)
    assert 3 not in set(closed["frame"])
    ids2 = set(closed.loc[closed.frame == 2, "track_id"])
    ids4 = set(closed.loc[closed.frame == 4, "track_id"])
    assert ids4 == ids2
    s = score_tracking(closed, mt.truth[mt.truth.frame != 3])
    assert s["link_recall"] == 1.0 and s["link_precision"] == 1.0


def test_gap_closing_single_missing_cell_keeps_the_id_and_respects_max_gap():
    f = np.zeros((6, 20, 20), np.int32)
    for t in range(6):
        f[t, 2:10, 2:10] = 1 + t          # moves nowhere, new label every frame
    f[2] = 0
    f[3] = 0
    assert track(f, max_gap=2)["track_id"].nunique() == 1
    assert track(f, max_gap=1)["track_id"].nunique() == 2


def test_min_area_filter_drops_small_labels():
    f = np.zeros((2, 20, 20), np.int32)
    f[:, 2:12, 2:12] = 1
    f[:, 15:17, 15:17] = 2            # 4 px debris
    t = track(f, min_area=5)
    assert set(t["label"]) == {1} and t["track_id"].nunique() == 1
    mov = Movie(labels=f, pixel_size=0.5)       # physical area: debris is 1 µm²
    assert set(track(mov, min_area=1.5)["label"]) == {1}
    assert set(track(mov, min_area=0.5)["label"]) == {1, 2}


def test_lazy_stack_and_single_frame():
    mt = moving_tissue((96, 96), 20, 5, seed=2)
    lazy = FrameStack(5, (96, 96), np.int32, lambda t: mt.labels[t])
    pd.testing.assert_frame_equal(track(lazy), track(mt.labels))
    one = track(mt.labels[0])
    assert len(one) == len(np.unique(mt.labels[0])) and one["track_id"].is_unique


def test_relabel_and_tiff_writer_are_consistent(tmp_path):
    import tifffile

    mt = moving_tissue((96, 96), 20, 6, seed=7, periodic=True)
    t = track(mt.labels)
    rl = relabel(mt.labels, t)
    m = mt.truth.merge(t, on=["frame", "label"])
    # a track id maps to exactly one true cell in this easy movie, and back
    assert m.groupby("track_id")["cell_id"].nunique().max() == 1
    assert m.groupby("cell_id")["track_id"].nunique().max() == 1
    for f in (0, 5):
        g = m[m.frame == f]
        lut = dict(zip(g["label"], g["track_id"]))
        np.testing.assert_array_equal(rl[f], np.vectorize(lut.get)(mt.labels[f]))
    p = write_tracked_labels(tmp_path / "tracked.tif", mt.labels, t)
    np.testing.assert_array_equal(tifffile.imread(p), rl)


def test_bad_input():
    with pytest.raises(InputError, match="non-integer value 0.5"):
        track(np.full((2, 5, 5), 0.5))
    bad = np.zeros((2, 5, 5), np.int32)
    bad[1, 0, 0] = -3
    with pytest.raises(InputError, match="frame 1: negative label -3"):
        track(bad)
    with pytest.raises(InputError, match="mode"):
        track(np.zeros((2, 5, 5), np.int32), mode="hungarian")
    with pytest.raises(InputError, match="min_iou"):
        track(np.zeros((2, 5, 5), np.int32), min_iou=1.5)
    with pytest.raises(InputError, match="max_gap"):
        track(np.zeros((2, 5, 5), np.int32), max_gap=-1)
    empty = track(np.zeros((3, 5, 5), np.int32))
    assert empty.empty and list(empty.columns)[:5] == ["frame", "label", "track_id", "parent_track_id", "generation"]


# ----------------------------------------------------------------- import of foreign tracks
TRACKMATE_XML = """<?xml version="1.0" encoding="UTF-8"?>
<TrackMate version="7.11.1">
  <Model spatialunits="micron" timeunits="min">
    <AllSpots nspots="10">
      <SpotsInFrame frame="0">
        <Spot ID="1" FRAME="0" POSITION_X="10.0" POSITION_Y="20.0" AREA="50.0" RADIUS="4.0" />
        <Spot ID="10" FRAME="0" POSITION_X="40.0" POSITION_Y="5.0" AREA="51.0" RADIUS="4.0" />
        <Spot ID="99" FRAME="0" POSITION_X="80.0" POSITION_Y="80.0" AREA="9.0" RADIUS="1.0" />
      </SpotsInFrame>
      <SpotsInFrame frame="1">
        <Spot ID="2" FRAME="1" POSITION_X="11.0" POSITION_Y="20.5" AREA="52.0" RADIUS="4.0" />
        <Spot ID="11" FRAME="1" POSITION_X="41.0" POSITION_Y="5.0" AREA="50.0" RADIUS="4.0" />
      </SpotsInFrame>
      <SpotsInFrame frame="2">
        <Spot ID="3" FRAME="2" POSITION_X="9.0" POSITION_Y="18.0" AREA="26.0" RADIUS="3.0" />
        <Spot ID="4" FRAME="2" POSITION_X="13.0" POSITION_Y="23.0" AREA="25.0" RADIUS="3.0" />
      </SpotsInFrame>
      <SpotsInFrame frame="3">
        <Spot ID="5" FRAME="3" POSITION_X="8.5" POSITION_Y="17.0" AREA="27.0" RADIUS="3.0" />
        <Spot ID="6" FRAME="3" POSITION_X="14.0" POSITION_Y="24.0" AREA="27.0" RADIUS="3.0" />
        <Spot ID="12" FRAME="3" POSITION_X="43.0" POSITION_Y="5.0" AREA="50.0" RADIUS="4.0" />
      </SpotsInFrame>
    </AllSpots>
    <AllTracks>
      <Track name="Track_0" TRACK_ID="0">
        <Edge SPOT_SOURCE_ID="1" SPOT_TARGET_ID="2" />
        <Edge SPOT_SOURCE_ID="2" SPOT_TARGET_ID="3" />
        <Edge SPOT_SOURCE_ID="4" SPOT_TARGET_ID="2" />
        <Edge SPOT_SOURCE_ID="3" SPOT_TARGET_ID="5" />
        <Edge SPOT_SOURCE_ID="4" SPOT_TARGET_ID="6" />
      </Track>
      <Track name="Track_1" TRACK_ID="1">
        <Edge SPOT_SOURCE_ID="10" SPOT_TARGET_ID="11" />
        <Edge SPOT_SOURCE_ID="11" SPOT_TARGET_ID="12" />
      </Track>
    </AllTracks>
    <FilteredTracks><TrackID TRACK_ID="0" /><TrackID TRACK_ID="1" /></FilteredTracks>
  </Model>
  <Settings><ImageData filename="x.tif" pixelwidth="0.5" pixelheight="0.5" timeinterval="2.5" /></Settings>
</TrackMate>
"""


def test_read_trackmate_xml_splits_lineage_into_segments(tmp_path):
    from epitool.trackio import read_trackmate_xml

    p = tmp_path / "tm.xml"
    p.write_text(TRACKMATE_XML)
    t = read_trackmate_xml(p)
    assert 99 not in set(t["spot_id"])
    by = t.set_index("spot_id")
    mother = by.loc[1, "track_id"]
    assert by.loc[2, "track_id"] == mother and by.loc[1, "parent_track_id"] == -1
    d3, d4 = by.loc[3], by.loc[4]       # the edge 4 -> 2 points backwards in the file
    assert d3["track_id"] != d4["track_id"] and {d3["parent_track_id"], d4["parent_track_id"]} == {mother}
    assert by.loc[5, "track_id"] == d3["track_id"] and by.loc[6, "track_id"] == d4["track_id"]
    assert (by.loc[[3, 4, 5, 6], "generation"] == 1).all()
    assert by.loc[12, "track_id"] == by.loc[10, "track_id"]      # gap kept in one track
    assert by.loc[4, "y"] == 23.0 and by.loc[4, "x"] == 13.0 and by.loc[4, "area"] == 25.0
    assert t.attrs["frame_interval"] == 2.5 and t.attrs["space_unit"] == "micron"
    assert len(read_trackmate_xml(p, include_untracked=True)) == len(t) + 1
    from epitool import dynamics as D
    r = D.msd(t, lags=[1])
    assert r["n_pairs"].item() == 1 + 1 + 2      # 1->2, 10->11, 3->5, 4->6 (no pair over the split)


def test_read_trackmate_xml_bad_files(tmp_path):
    from epitool.trackio import read_trackmate_xml

    p = tmp_path / "x.xml"
    p.write_text("<Other/>")
    with pytest.raises(InputError, match="not a TrackMate XML"):
        read_trackmate_xml(p)
    p.write_text("<TrackMate")
    with pytest.raises(InputError, match="cannot read as XML"):
        read_trackmate_xml(p)


def test_read_tracks_csv_aliases_trackmate_rows_and_missing_columns(tmp_path):
    from epitool.trackio import read_tracks_csv

    p = tmp_path / "tp.csv"
    pd.DataFrame({"frame": [1, 0, 1, 0], "particle": [7, 7, 8, 8], "y": [1.0, 0, 5, 5],
                  "x": [0.0, 0, 1, 0], "mass": [1, 2, 3, 4]}).to_csv(p, index=False)
    t = read_tracks_csv(p, frame_interval=3.0)
    assert list(t["track_id"]) == [7, 8, 7, 8] and "mass" in t.columns
    assert (t["parent_track_id"] == -1).all() and t.attrs["frame_interval"] == 3.0
    tm = tmp_path / "spots.csv"
    tm.write_text("LABEL,ID,TRACK_ID,POSITION_X,POSITION_Y,FRAME\n"
                  "Label,Spot ID,Track ID,X,Y,Frame\nLabel,Spot ID,Track ID,X,Y,Frame\n"
                  ",,,(micron),(micron),\n"
                  "ID1,1,0,3.0,4.0,0\nID2,2,0,3.5,4.0,1\nID3,3,,9.0,9.0,1\n")
    t = read_tracks_csv(tm)
    assert len(t) == 2 and list(t["x"]) == [3.0, 3.5] and list(t["y"]) == [4.0, 4.0]
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"frame": [0], "y": [0.0], "x": [0.0], "Nucleus": [4]}).to_csv(bad, index=False)
    with pytest.raises(InputError, match=r"no column for \['track_id'\]"):
        read_tracks_csv(bad)
    assert read_tracks_csv(bad, columns={"track_id": "Nucleus"})["track_id"].tolist() == [4]
    with pytest.raises(InputError, match="'Cell' .* not found"):
        read_tracks_csv(bad, columns={"track_id": "Cell"})


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::FutureWarning")
def test_laptrack_centroid_linking_on_truth_centroids():
    from epitool.trackio import link_centroids

    mt = moving_tissue((160, 160), 40, 8, seed=5, periodic=False, noise=0.03)
    cells = mt.truth[mt.truth["area"] >= 30]
    t = link_centroids(cells, max_distance=0.4 * mt.spacing, divisions=False)
    s = score_tracking(t, mt.truth, min_area=30)
    o = score_tracking(track(mt.labels, min_area=30), mt.truth, min_area=30)
    assert s["link_recall"] >= 0.97 and o["link_recall"] >= s["link_recall"] - 1e-12


# ----------------------------------------------------------------- measure join and CLI
def test_track_cells_centroids_match_truth_in_physical_units():
    from epitool.tracking import track_cells

    mt = moving_tissue((128, 128), 30, 4, seed=1, periodic=True)
    t = track_cells(mt.to_movie(pixel_size=0.5, frame_interval=2.0))
    m = t.merge(mt.truth, on=["frame", "label"], suffixes=("", "_true"))
    assert len(m) == len(mt.truth)
    d = np.abs(m["y"] / 0.5 - m["y_true"])
    assert np.minimum(d, 128 - d).max() < 0.1          # circular centroids of wrapping cells
    assert t.attrs["frame_interval"] == 2.0 and t.attrs["box_y"] == 64.0


def test_cli_track_writes_tables_and_tracked_movie(tmp_path, capsys):
    import tifffile

    from epitool.cli import main
    from epitool.io import write_tiff

    mt = moving_tissue((128, 128), 30, 6, seed=3, division_rate=0.02)
    src = write_tiff(tmp_path / "m.tif", mt.labels, pixel_size=0.5, frame_interval=2.0, kind="labels")
    out = tmp_path / "out"
    assert main(["track", str(src), "--out", str(out), "--min-area", "5"]) == 0
    t = pd.read_parquet(out / "tracks.parquet")
    np.testing.assert_array_equal(t[["frame", "label", "track_id"]],
                                  track(mt.labels, min_area=20)[["frame", "label", "track_id"]])
    lin = pd.read_parquet(out / "lineage.parquet")
    assert set(lin["track_id"]) == set(t["track_id"])
    np.testing.assert_array_equal(tifffile.imread(out / "tracked_labels.tif"), relabel(mt.labels, t))
    assert "tracks" in capsys.readouterr().out
    assert main(["track", str(src), "--out", str(out)]) == 2       # not empty, no --overwrite


def test_generator_is_bit_identical_for_a_seed():
    a = moving_tissue((96, 96), 20, 4, seed=11, division_rate=0.05, flow=0.05)
    b = moving_tissue((96, 96), 20, 4, seed=np.random.default_rng(11), division_rate=0.05, flow=0.05)
    np.testing.assert_array_equal(a.labels, b.labels)
    pd.testing.assert_frame_equal(a.truth, b.truth)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::FutureWarning")
def test_same_links_and_divisions_as_laptrack_overlap_tracker():
    from laptrack import OverLapTrack

    mt = moving_tissue((160, 160), 40, 8, seed=6, periodic=True, noise=0.04, division_rate=0.06)
    coefs = (1.0, 0.0, -1.0, 0.0, 0.0)            # cost 1 - IoU, as TrackMate's IoU rule
    lt = OverLapTrack(metric_coefs=coefs, cutoff=0.7, splitting_metric_coefs=coefs,
                      splitting_cutoff=0.7, gap_closing_cutoff=False, merging_cutoff=False)
    tdf, sdf, _ = lt.predict_overlap_dataframe(mt.labels)
    tdf = tdf.reset_index()
    par = dict(zip(sdf["child_track_id"], sdf["parent_track_id"]))
    tdf["parent_track_id"] = tdf["track_id"].map(lambda t: par.get(t, -1))
    peer_t = tdf[tdf["label"] > 0]
    ours_t = track(mt.labels, divisions="iou")      # TrackMate's rule, as laptrack's
    peer = score_tracking(peer_t, mt.truth)
    assert peer["divisions_true"] >= 5 and peer["divisions_right"] >= 5
    assert _edges(ours_t) == _edges(peer_t)


def _edges(t):
    """Every link and mother->daughter edge as ((frame, label), (frame, label))."""
    t = t.sort_values(["track_id", "frame"])
    key = list(zip(t["frame"], t["label"]))
    tid = t["track_id"].to_numpy()
    edges = {(key[i], key[i + 1]) for i in range(len(t) - 1) if tid[i] == tid[i + 1]}
    first = t.drop_duplicates("track_id", keep="first")
    last = t.drop_duplicates("track_id", keep="last").set_index("track_id")
    for _, r in first[first["parent_track_id"] >= 0].iterrows():
        m = last.loc[r["parent_track_id"]]
        edges.add(((m["frame"], m["label"]), (r["frame"], r["label"])))
    return edges


# ----------------------------------------------------------------- invariants (hypothesis)
from hypothesis import given, settings, strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(mov=arrays(np.int32, st.tuples(st.integers(1, 5), st.integers(2, 7), st.integers(2, 7)),
                  elements=st.integers(0, 5)),
       mode=st.sampled_from(["greedy", "global"]), max_gap=st.integers(0, 2),
       min_iou=st.sampled_from([0.0, 0.1, 0.3]), divisions=st.sampled_from(["overlap", "iou"]))
def test_tracking_invariants(mov, mode, max_gap, min_iou, divisions):
    t = track(mov, min_iou=min_iou, mode=mode, max_gap=max_gap, divisions=divisions)
    expect = {(f, int(l)) for f in range(len(mov)) for l in np.unique(mov[f]) if l > 0}
    assert set(zip(t["frame"], t["label"])) == expect and len(t) == len(expect)
    assert not t.duplicated(["frame", "track_id"]).any()
    if divisions == "iou":   # "overlap" divisions and rule C2 links are not IoU-gated
        assert (t["link_iou"].dropna() > min_iou).all()
    else:
        assert (t["link_iou"].dropna() > 0).all()
    g = t.groupby("track_id")
    first, last = g["frame"].min(), g["frame"].max()
    par = g["parent_track_id"].first()
    assert (g["parent_track_id"].nunique() == 1).all() and (g["generation"].nunique() == 1).all()
    kids = par[par >= 0]
    assert (kids.value_counts() <= 2).all()
    for child, mother in kids.items():
        assert last[mother] + 1 == first[child]
        assert t.loc[t.track_id == child, "generation"].iloc[0] == t.loc[t.track_id == mother, "generation"].iloc[0] + 1
    # a track never skips more than max_gap frames
    gaps = g["frame"].apply(lambda f: np.diff(np.sort(f.to_numpy())).max(initial=1))
    assert (gaps <= max_gap + 1).all()


@settings(max_examples=50, deadline=None)
@given(a=arrays(np.int64, st.tuples(st.integers(1, 9), st.integers(1, 9)), elements=st.integers(0, 2**40)),
       seed=st.integers(0, 100))
def test_pair_counts_property(a, seed):
    b = np.random.default_rng(seed).permutation(a.ravel()).reshape(a.shape)
    la, lb, n = pair_counts(a, b)
    keys, counts = np.unique(np.stack([a.ravel(), b.ravel()]), axis=1, return_counts=True)
    np.testing.assert_array_equal(np.stack([la, lb]), keys)
    np.testing.assert_array_equal(n, counts)


def _grid_tissue(n_frames, size=40, block=10):
    """Frames of a tissue of ``block``-px square cells labelled 10, 11, ... (a 4 x 4 grid)."""
    yy, xx = np.mgrid[0:size, 0:size]
    return np.repeat((10 + (yy // block) * (size // block) + xx // block)[None], n_frames, 0).astype(np.int32)


def test_rounded_mother_whose_small_daughter_left_the_footprint_divides():
    """Rule R: the mother shrinks 400 -> 256 -> 144 px; the small daughter has only half
    its pixels from her (rule D needs more), a sizable share, and nobody else's IoU link."""
    f = np.ones((4, 40, 40), np.int32)
    f[0, 10:30, 10:30] = 2
    f[1, 12:28, 12:28] = 2
    f[2, 14:26, 14:26] = 2
    f[3, 14:26, 14:23] = 4                         # big daughter, inside the footprint
    f[3, 14:26, 23:29] = 5                         # small daughter: 36 of 72 px from the mother
    for mode in ("greedy", "global"):
        t = track(f, mode=mode).set_index(["frame", "label"])
        mother = t.loc[(2, 2), "track_id"]
        assert t.loc[(0, 2), "track_id"] == mother
        assert t.loc[(3, 4), "parent_track_id"] == mother and t.loc[(3, 5), "parent_track_id"] == mother
        np.testing.assert_allclose(t.loc[(3, 5), "link_iou"], 36 / (72 + 144 - 36))
    # the same last two frames without the rounding history: no division (a neighbour
    # could have slid into the footprint)
    g = f.copy()
    g[0], g[1] = g[2], g[2]
    t = track(g).set_index(["frame", "label"])
    assert t.loc[(3, 5), "parent_track_id"] == -1
    assert t.loc[(3, 4), "track_id"] == t.loc[(2, 2), "track_id"]


def test_sister_sliding_over_its_sister_is_no_second_division():
    """Rule N and C3: a day-old daughter B slides 5 px over its sister A (IoU with itself
    0.28 < min_iou, 56 % of its pixels from A). Rule D alone would call A a mother again."""
    f = np.ones((3, 40, 40), np.int32)
    f[0, 10:30, 10:30] = 2
    f[1, 10:30, 10:30] = 3                        # sister A, 256 px
    f[1, 18:30, 10:22] = 4                        # sister B, 144 px
    f[2, 10:30, 10:30] = 5                        # A
    f[2, 13:25, 13:25] = 6                        # B moved by (-5, +3)
    for mode in ("greedy", "global"):
        t = track(f, mode=mode).set_index(["frame", "label"])
        a, b = t.loc[(1, 3), "track_id"], t.loc[(1, 4), "track_id"]
        assert t.loc[(1, 3), "parent_track_id"] == t.loc[(0, 2), "track_id"]
        assert t.loc[(2, 5), "track_id"] == a and t.loc[(2, 6), "track_id"] == b
    # the tissue, the mother (two children), A and B
    assert sorted(lineage(track(f))["n_children"].tolist()) == [0, 0, 0, 2]


def test_daughters_that_outgrew_the_mother_are_a_division():
    """Rule G: each daughter (448 px) got 45 % of its pixels from the mother (400 px), its
    largest source; together they cover her and split her in halves."""
    f = _grid_tissue(3)
    f[:2, 10:30, 10:30] = 2
    f[2, 6:34, 4:20] = 3
    f[2, 6:34, 20:36] = 4
    for mode in ("greedy", "global"):
        t = track(f, mode=mode).set_index(["frame", "label"])
        mother = t.loc[(1, 2), "track_id"]
        assert t.loc[(2, 3), "parent_track_id"] == mother and t.loc[(2, 4), "parent_track_id"] == mother
