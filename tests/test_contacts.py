"""epitool.contacts: contact tables of label images, against a NumPy twin and ground truth."""

import importlib
import numpy as np
import pandas as pd
import pytest

from epitool import InputError, Movie, contacts, to_weights
from epitool.synthetic import random_points, voronoi_labels, voronoi_tissue

from epitool._reference.spatial import naive_contacts


def _as_dict(df):
    return {(int(a), int(b)): float(l) for a, b, l in
            zip(df.focal, df.neighbor, df.length) if a < b}


def test_two_cells_known_length():
    lab = np.zeros((5, 6), np.int32)
    lab[:, :3] = 1
    lab[:, 3:] = 2
    df = contacts(lab, gap=0)
    assert df.to_dict("list") == {"frame": [0, 0], "focal": [1, 2], "neighbor": [2, 1],
                                  "length": [5.0, 5.0]}


def test_staircase_counts_both_edge_directions():
    # a diagonal boundary: every step contributes one horizontal and one vertical pixel edge
    lab = np.where(np.add.outer(np.arange(4), np.arange(4)) < 4, 1, 2).astype(np.int32)
    # row 0 is all 1; rows 1..3 cross once each (3 pairs); columns likewise (3 pairs)
    assert _as_dict(contacts(lab, gap=0)) == {(1, 2): 6.0}
    assert naive_contacts(lab, 0) == {(1, 2): 6}


@pytest.mark.parametrize("width,gap,expected", [(1, 0, None), (1, 1, 5.0), (2, 1, None),
                                                (2, 2, 5.0), (3, 2, None), (3, 3, 5.0),
                                                (4, 4, 5.0), (5, 4, None)])
def test_gap_bridges_straight_lines_up_to_gap(width, gap, expected):
    lab = np.zeros((5, 10), np.int32)
    lab[:, :3] = 1
    lab[:, 3 + width:] = 2
    d = _as_dict(contacts(lab, gap=gap))
    assert d.get((1, 2)) == expected


def test_same_label_across_gap_is_not_a_contact():
    lab = np.ones((6, 9), np.int32)
    lab[:, 4] = 0
    assert len(contacts(lab, gap=2)) == 0


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("line", [0, 1, 2, 3])
@pytest.mark.parametrize("gap", [0, 1, 2, 3, 4])
def test_kernel_matches_numpy_twin(line, gap, periodic):
    pts = random_points((90, 70), 25, seed=line + 10 * gap)
    lab = voronoi_labels((90, 70), pts, periodic=periodic, gap=line)
    got = _as_dict(contacts(lab, gap=gap, periodic=periodic))
    want = naive_contacts(lab, gap, periodic)
    assert got == {k: float(v) for k, v in want.items()}


def test_gapped_tissue_recovers_touching_contacts():
    """Ground truth: the same seeds rendered without lines (gap 0) give the true graph."""
    pts = random_points((200, 200), 80, seed=5)
    truth = _as_dict(contacts(voronoi_labels((200, 200), pts, gap=0), gap=0))
    for line in (1, 2):
        got = _as_dict(contacts(voronoi_labels((200, 200), pts, gap=line), gap=2))
        assert set(got) <= set(truth)
        missing = [truth[k] for k in truth if k not in got]
        # only contacts a couple of pixels long (near 4-cell junctions) may vanish
        assert len(missing) <= 3 and max(missing, default=0) <= 3
        ratio = np.array([got[k] / truth[k] for k in got if truth[k] >= 10])
        assert abs(np.median(ratio) - 1.0) < 0.05


def test_periodic_tissue_wraps():
    lab = voronoi_tissue((128, 128), 60, seed=2, periodic=True)
    flat = contacts(lab, periodic=False)
    wrap = contacts(lab, periodic=True)
    f, w = _as_dict(flat), _as_dict(wrap)
    assert set(f) <= set(w) and all(f[k] <= w[k] for k in f)
    assert sum(w.values()) > sum(f.values())
    stripes = np.repeat(np.array([1, 2, 3], np.int32), 4)[None].repeat(5, axis=0)
    assert _as_dict(contacts(stripes)) == {(1, 2): 5.0, (2, 3): 5.0}
    assert _as_dict(contacts(stripes, periodic=True)) == {(1, 2): 5.0, (1, 3): 5.0, (2, 3): 5.0}
    deg = wrap.groupby("focal").size()
    assert len(deg) == 60 and deg.min() >= 3
    # rolling a periodic image changes nothing
    rolled = contacts(np.roll(lab, (37, 51), axis=(0, 1)), periodic=True)
    pd.testing.assert_frame_equal(rolled, wrap)


def test_symmetric_sorted_and_dtypes():
    df = contacts(voronoi_tissue((100, 100), 40, seed=1))
    assert list(df.columns) == ["frame", "focal", "neighbor", "length"]
    assert df.frame.dtype == np.int64 and df.focal.dtype == np.int64
    assert df.length.dtype == np.float64
    fwd = df.set_index(["focal", "neighbor"]).length
    back = df.set_index(["neighbor", "focal"]).length
    back.index.names = ["focal", "neighbor"]
    pd.testing.assert_series_equal(fwd.sort_index(), back.sort_index())
    assert df.equals(df.sort_values(["frame", "focal", "neighbor"]).reset_index(drop=True))


def test_stack_and_movie_match_frames_and_scale():
    frames = [voronoi_tissue((80, 80), 20, seed=s) for s in range(3)]
    stack = np.stack(frames).astype(np.uint16)
    df = contacts(stack)
    for t, f in enumerate(frames):
        one = contacts(f)
        sub = df[df.frame == t].drop(columns="frame").reset_index(drop=True)
        pd.testing.assert_frame_equal(sub, one.drop(columns="frame"))
    mv = Movie(labels=stack, pixel_size=0.5)
    dm = contacts(mv)
    np.testing.assert_array_equal(dm.length.to_numpy(), 0.5 * df.length.to_numpy())
    assert dm.attrs["length_unit"] == "µm" and df.attrs["length_unit"] == "px"
    per = Movie(labels=voronoi_tissue((64, 64), 20, seed=4, periodic=True), periodic=True)
    assert contacts(per).attrs["periodic"] is True
    assert contacts(per, periodic=False).attrs["periodic"] is False


def test_huge_label_values():
    lab = np.zeros((4, 6), np.int64)
    lab[:, :3] = 2**40
    lab[:, 3:] = 2**40 + 7
    df = contacts(lab)
    assert df.focal.tolist() == [2**40, 2**40 + 7] and df.length.tolist() == [4.0, 4.0]


def test_empty_frame_and_single_cell():
    assert len(contacts(np.zeros((10, 10), np.int32))) == 0
    assert len(contacts(np.ones((10, 10), np.int32))) == 0
    stack = np.zeros((2, 10, 10), np.int32)
    stack[1, :, :5] = 1
    stack[1, :, 5:] = 2
    df = contacts(stack)
    assert df.frame.tolist() == [1, 1]


@pytest.mark.parametrize("bad,match", [
    (np.zeros((4, 4), float), "integers"),
    (np.zeros((4, 4), bool), "integers"),
    (-np.ones((4, 4), np.int32), ">= 0"),
    (np.zeros((2, 2, 2, 2), np.int32), "dimensions"),
])
def test_bad_labels(bad, match):
    with pytest.raises(InputError, match=match):
        contacts(bad)


@pytest.mark.parametrize("gap", [-1, 1.5, True])
def test_bad_gap(gap):
    with pytest.raises(InputError, match="gap"):
        contacts(np.zeros((4, 4), np.int32), gap=gap)


def test_to_weights_matches_table_and_keeps_islands():
    lab = voronoi_tissue((100, 100), 30, seed=3)
    df = contacts(lab)
    before = df.copy()
    ids = list(range(1, 31)) + [99]  # 99: a cell of the cell table without contacts
    w = to_weights(df, ids=ids)
    assert w.islands == [99]
    for a, b in zip(df.focal, df.neighbor):
        assert b in w.neighbors[a]
    assert sum(len(v) for v in w.neighbors.values()) == len(df)
    wr = to_weights(df, transform="r")
    assert all(abs(sum(v) - 1) < 1e-12 for v in wr.weights.values())
    wl = to_weights(df, weighted=True)
    assert wl.weights[1] == df[df.focal == 1].length.tolist()
    pd.testing.assert_frame_equal(df, before)
    stack = contacts(np.stack([lab, lab]))
    with pytest.raises(InputError, match="frame"):
        to_weights(stack)
    assert to_weights(stack, frame=1).n == 30


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(lab=arrays(np.int32, st.tuples(st.integers(1, 9), st.integers(1, 9)),
                  elements=st.integers(0, 4)),
       gap=st.integers(0, 4), periodic=st.booleans())
def test_random_label_images_match_numpy_twin(lab, gap, periodic):
    """Noisy images (many background pixels, split cells, 1-px images) vs the twin."""
    got = _as_dict(contacts(lab, gap=gap, periodic=periodic))
    assert got == {k: float(v) for k, v in naive_contacts(lab, gap, periodic).items()}


def _both_paths(lab, gap, periodic, monkeypatch):
    M = importlib.import_module("epitool.contacts")

    new = M.frame_contacts(lab, gap, periodic)
    monkeypatch.setattr(M, "_SORT_PAIRS", True)
    old = M.frame_contacts(lab, gap, periodic)
    monkeypatch.setattr(M, "_SORT_PAIRS", False)
    return new, old


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("gap", [0, 1, 2, 3])
@pytest.mark.parametrize("dtype", [np.uint16, np.int32, np.int64])
def test_row_slots_equal_sorting_path(gap, periodic, dtype, monkeypatch):
    """Contact rows counted in per-cell slots (one pixel pass) = pixel pairs listed, np.unique,
    mirrored and lexsorted: the same arrays and dtypes, gapped tissue with holes too."""
    lab = voronoi_tissue((150, 170), 120, seed=gap + 7, gap=1 if gap else 0, periodic=periodic)
    lab = lab.astype(dtype)
    lab[(lab % 11) == 0] = 0          # holes: background regions wider than any gap
    for img in (lab, lab[:, :1], lab[:1, :], lab[:2, :3]):
        new, old = _both_paths(img, gap, periodic, monkeypatch)
        for u, v in zip(new, old):
            assert u.dtype == v.dtype and np.array_equal(u, v)


def test_cell_with_more_partners_than_slots_takes_sorting_path(monkeypatch):
    """A cell touching more than _ROW_SLOTS cells (a ring of 40 small cells around it)."""
    M = importlib.import_module("epitool.contacts")

    lab = np.zeros((60, 60), np.int32)
    lab[20:40, 20:40] = 1
    ring = [(y, x) for y in range(18, 42) for x in range(18, 42) if lab[y, x] == 0]
    for k, (y, x) in enumerate(ring):
        lab[y, x] = 2 + k // 2                       # 48 cells of 2 pixels
    assert M._contact_rows(lab, 0, False, int(lab.max()), M._ROW_SLOTS)[0] is False
    new, old = _both_paths(lab, 0, False, monkeypatch)
    for u, v in zip(new, old):
        assert np.array_equal(u, v)
    assert np.sum(new[0] == 1) > M._ROW_SLOTS
