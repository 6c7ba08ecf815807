import math
import warnings

import numpy as np
import pandas as pd
import pytest
from epitool._reference.measure import chain_counts_cv2, perimeter_cv2
from scipy import ndimage
from skimage.measure import regionprops_table

from epitool import EpitoolWarning, InputError, Movie
from epitool import columns as C
from epitool.measure import chain_perimeter_px, compact_labels, measure_cells
from epitool.synthetic import ellipse_mask, regular_hexagon_mask, voronoi_tissue


def perimeter_px(mask):
    compact, _ = compact_labels(mask.astype(np.int32))
    p, _ = chain_perimeter_px(compact, 1)
    return p[1]


def one_cell(mask, **kw):
    return measure_cells(mask.astype(np.int32), neighbors=False, **kw).iloc[0]


# ----------------------------------------------------------------- hand-made masks


@pytest.mark.parametrize("h,w", [(1, 1), (1, 2), (3, 5), (20, 20), (40, 7)])
def test_rectangle_area_and_perimeter_exact(h, w):
    m = np.zeros((50, 50), int)
    m[3:3 + h, 4:4 + w] = 1
    row = one_cell(m, pixel_size=0.5)
    assert row[C.AREA] == h * w * 0.25
    assert row[C.PERIMETER] == pytest.approx(2 * (h + w) * 0.5, rel=1e-12)
    assert row[C.Y] == pytest.approx((3 + (h - 1) / 2) * 0.5)
    assert row[C.X] == pytest.approx((4 + (w - 1) / 2) * 0.5)


@pytest.mark.parametrize("diameter,tol", [(30, 0.035), (100, 0.01), (300, 0.005)])
def test_disk_perimeter_and_area(diameter, tol):
    r = diameter / 2
    n = diameter + 9
    for off in np.linspace(0, 1, 6, endpoint=False):
        m = ellipse_mask(r, r, shape=(n, n), center=(r + 4 + off, r + 4 + 0.37 * off))
        assert perimeter_px(m) == pytest.approx(2 * math.pi * r, rel=tol)
        # pixel count: Gauss circle problem, error O(r^(2/3))
        assert m.sum() == pytest.approx(math.pi * r * r, rel=2.0 / r)


@pytest.mark.parametrize("diameter", [30, 60, 100, 300])
def test_hexagon_perimeter_and_shape_index(diameter):
    angles = np.linspace(0, np.pi / 3, 24, endpoint=False)
    q = []
    for a in angles:
        m = regular_hexagon_mask(diameter, angle=a, shape=(diameter + 9, diameter + 9))
        p = perimeter_px(m)
        assert p == pytest.approx(3 * diameter, rel=0.025)  # any orientation
        q.append(p / math.sqrt(m.sum()))
    # orientation-averaged shape index of a regular hexagon: sqrt(8 sqrt 3) = 3.7224
    assert np.mean(q) == pytest.approx(math.sqrt(8 * math.sqrt(3)), rel=0.005)


@pytest.mark.parametrize("ar", [1.0, 1.5, 2.0, 3.0])
@pytest.mark.parametrize("angle", [0.0, 0.4, -1.1])
def test_ellipse_axes_orientation_asphericity(ar, angle):
    b = 14.0
    a = ar * b
    m = ellipse_mask(a, b, shape=(int(2 * a) + 12,) * 2, angle=angle)
    row = one_cell(m)
    assert row[C.MAJOR_AXIS] == pytest.approx(2 * a, rel=0.01)
    assert row[C.MINOR_AXIS] == pytest.approx(2 * b, rel=0.01)
    assert row[C.ASPECT_RATIO] == pytest.approx(ar, rel=0.01)
    # the paper's SI eq. S58
    assert row[C.ASPHERICITY] == pytest.approx((ar - 1) / (ar + 1), abs=0.005)
    if ar > 1:
        d = (row[C.ORIENTATION] - angle + np.pi / 2) % np.pi - np.pi / 2
        assert abs(d) < 0.01


def test_single_pixel_and_line_cells():
    m = np.zeros((10, 10), int)
    m[2, 2] = 1
    m[5, 2:8] = 2
    df = measure_cells(m, neighbors=False).set_index(C.LABEL)
    assert df.loc[1, C.PERIMETER] == 4.0
    assert df.loc[2, C.PERIMETER] == pytest.approx(14.0)
    assert np.isfinite(df[C.ASPHERICITY]).all()


# ----------------------------------------------------------------- twins and peers


def random_blobs(rng, shape=(64, 64), n=12):
    lab = voronoi_tissue(shape, n, seed=int(rng.integers(1 << 30)))
    noise = ndimage.gaussian_filter(rng.normal(size=shape), 2) > 0.15
    lab = np.where(noise, 0, lab)
    return lab


def test_chain_kernel_matches_opencv_twin(rng):
    from epitool.measure import _chain_counts, _first_pixels

    for _ in range(15):
        lab = random_blobs(rng)
        compact, ids = compact_labels(lab)
        n = len(ids) - 1
        first = _first_pixels(compact.ravel(), n)
        ne, no, n45, turn, _ = _chain_counts(compact, first, n)
        for k in range(1, n + 1):
            ref = chain_counts_cv2(compact == k)
            assert (ne[k], no[k], n45[k]) == ref[:3], k
            assert turn[k] == pytest.approx(ref[3], abs=1e-12)


def test_perimeter_twin_on_tissue():
    lab = voronoi_tissue((96, 96), 30, seed=3)
    df = measure_cells(lab, neighbors=False)
    ref = [perimeter_cv2(lab == k) for k in df[C.LABEL]]
    np.testing.assert_allclose(df[C.PERIMETER], ref, rtol=1e-12)


def test_moments_match_skimage(rng):
    lab = voronoi_tissue((128, 160), 60, seed=5)
    img = rng.random(lab.shape)
    movie = Movie(labels=lab, images={"actin": img}, pixel_size=0.7)
    df = measure_cells(movie, neighbors=False)
    r = pd.DataFrame(regionprops_table(lab, intensity_image=img, properties=[
        "label", "area", "centroid", "inertia_tensor_eigvals", "intensity_mean"]))
    np.testing.assert_array_equal(df[C.LABEL], r["label"])
    np.testing.assert_allclose(df[C.AREA], r["area"] * 0.49, rtol=1e-12)
    np.testing.assert_allclose(df[C.Y], r["centroid-0"] * 0.7, rtol=1e-12)
    np.testing.assert_allclose(df[C.X], r["centroid-1"] * 0.7, rtol=1e-12)
    # epitool adds the 1/12 px^2 extent of each pixel to skimage's pixel-centre moments
    l1 = r["inertia_tensor_eigvals-0"] + 1 / 12
    l2 = r["inertia_tensor_eigvals-1"] + 1 / 12
    np.testing.assert_allclose(df[C.MAJOR_AXIS], 4 * np.sqrt(l1) * 0.7, rtol=1e-9)
    np.testing.assert_allclose(df[C.MINOR_AXIS], 4 * np.sqrt(l2) * 0.7, rtol=1e-9)
    np.testing.assert_allclose(df["mean_actin"], r["intensity_mean"], rtol=1e-12)


def test_neighbors_and_border():
    lab = np.array([[1, 1, 2, 2],
                    [1, 1, 2, 2],
                    [3, 3, 4, 4],
                    [3, 3, 4, 4]])
    big = np.kron(lab, np.ones((5, 5), int))
    big = np.pad(big, 3)
    big[11:15, 11:15] = 5  # a cell in the middle touching all four
    df = measure_cells(big).set_index(C.LABEL)
    assert df.loc[5, C.N_NEIGHBORS] == 4
    assert df.loc[1, C.N_NEIGHBORS] == 3  # 2, 3 and 5
    assert not df[C.TOUCHES_BORDER].any()
    df = measure_cells(lab).set_index(C.LABEL)
    assert df[C.TOUCHES_BORDER].all()


def test_periodic_movie_has_no_border_cells():
    lab = voronoi_tissue((64, 64), 16, seed=2, periodic=True)
    df = measure_cells(Movie(labels=lab, periodic=True))
    assert not df[C.TOUCHES_BORDER].any()


# ----------------------------------------------------------------- options and hard cases


def test_min_area_filter():
    lab = np.zeros((30, 30), int)
    lab[2:12, 2:12] = 1
    lab[20, 20] = 2  # a one-pixel spot
    lab[20:23, 2:5] = 3
    df = measure_cells(Movie(labels=lab, pixel_size=0.5), min_area=1.0)  # 1 µm² = 4 px
    assert df[C.LABEL].tolist() == [1, 3]


def test_all_background_frame_warns_and_gives_no_rows():
    lab = np.zeros((3, 20, 20), int)
    lab[1, 5:10, 5:10] = 7
    with pytest.warns(EpitoolWarning, match=r"2 frame\(s\) without any cell: \[0, 2\]"):
        df = measure_cells(lab)
    assert df[C.FRAME].tolist() == [1]
    with pytest.warns(EpitoolWarning):
        empty = measure_cells(np.zeros((1, 8, 8), int))
    assert len(empty) == 0 and list(empty.columns)[:len(C.CELL_COLUMNS)] == list(C.CELL_COLUMNS)


def test_huge_label_values_are_kept():
    lab = np.zeros((20, 20), np.uint64)
    lab[:10] = 2**40 + 3
    lab[10:] = 2**62
    df = measure_cells(lab)
    assert df[C.LABEL].tolist() == [2**40 + 3, 2**62]
    assert df[C.LABEL].dtype == np.int64
    assert df[C.AREA].tolist() == [200.0, 200.0]
    assert df[C.N_NEIGHBORS].tolist() == [1, 1]


def test_label_errors():
    with pytest.raises(InputError, match="negative label -3"):
        measure_cells(np.array([[0, -3], [1, 1]]))
    with pytest.raises(InputError, match="non-integer value 1.5"):
        measure_cells(np.array([[0, 1.5], [1, 1]]))
    with pytest.raises(InputError, match=r"2\*\*63"):
        measure_cells(np.array([[0, 2**63], [1, 1]], dtype=np.uint64))
    with pytest.raises(InputError, match="shape"):
        measure_cells(np.zeros((2, 2, 2, 2), int))
    with pytest.raises(InputError, match="no label masks"):
        measure_cells(Movie(images={"actin": np.zeros((1, 4, 4))}))


def test_split_cell_warns():
    lab = np.zeros((20, 20), int)
    lab[2:6, 2:6] = 1
    lab[12:16, 12:16] = 1
    with pytest.warns(EpitoolWarning, match="disconnected pieces"):
        df = measure_cells(lab, neighbors=False)
    assert df[C.AREA].iloc[0] == 32


def test_float_masks_with_integer_values_are_accepted():
    lab = voronoi_tissue((40, 40), 6, seed=1)
    a = measure_cells(lab)
    b = measure_cells(lab.astype(np.float32))
    pd.testing.assert_frame_equal(a, b)


def test_deterministic_and_warning_free():
    lab = voronoi_tissue((80, 80), 20, seed=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = measure_cells(lab)
    pd.testing.assert_frame_equal(a, measure_cells(lab))


def test_periodic_cells_measured_whole():
    # the same tissue, shifted on the torus: every geometric quantity is shift-invariant
    lab = voronoi_tissue((96, 96), 30, seed=8, periodic=True)
    a = measure_cells(Movie(labels=lab, periodic=True)).set_index(C.LABEL)
    b = measure_cells(Movie(labels=np.roll(lab, (40, 17), axis=(0, 1)), periodic=True)).set_index(C.LABEL)
    for col in (C.AREA, C.PERIMETER, C.MAJOR_AXIS, C.MINOR_AXIS, C.ORIENTATION, C.N_NEIGHBORS):
        np.testing.assert_allclose(a[col], b[col], rtol=1e-12, atol=1e-12, err_msg=col)
    np.testing.assert_allclose(np.mod(a[C.Y] + 40, 96), b[C.Y], atol=1e-9)
    np.testing.assert_allclose(np.mod(a[C.X] + 17, 96), b[C.X], atol=1e-9)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(0, 3), flip=st.booleans())
def test_dihedral_invariance(seed, k, flip):
    """Rotating a label image by 90° or mirroring it maps the 8-chain of every cell onto an
    equivalent chain: areas, perimeters and axes are invariant exactly."""
    rng = np.random.default_rng(seed)
    lab = random_blobs(rng, shape=(40, 56), n=8)
    t = np.rot90(lab, k)
    if flip:
        t = t.T
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EpitoolWarning)  # split cells: traced piece may differ
        a = measure_cells(lab, neighbors=False).set_index(C.LABEL)
        b = measure_cells(np.ascontiguousarray(t), neighbors=False).set_index(C.LABEL).loc[a.index]
    whole = a[C.PERIMETER].index[_single_piece(lab, a.index)]
    np.testing.assert_allclose(a.loc[whole, C.PERIMETER], b.loc[whole, C.PERIMETER], rtol=1e-12)
    for col in (C.AREA, C.MAJOR_AXIS, C.MINOR_AXIS):
        np.testing.assert_allclose(a[col], b[col], rtol=1e-10)


def _single_piece(lab, ids):
    out = []
    for k in ids:
        n = ndimage.label(lab == k, structure=np.ones((3, 3)))[1]
        out.append(n == 1)
    return np.array(out, bool)


@pytest.mark.parametrize("shape, n", [((128, 160), 60), ((301, 257), 400)])
def test_moment_kernel_equals_the_bincount_reference(shape, n):
    """The one-pass-per-moment kernel adds in raster order like ``bincount``, with the same
    IEEE operations per pixel, so its sums are the reference's bit for bit (no tolerance:
    neither numba without fastmath nor ``bincount`` reorders the additions)."""
    from epitool.measure import _moments, _moments_reference, compact_labels

    lab = voronoi_tissue(shape, n, seed=3)
    lab[:7] = 0                                  # background and an empty label id
    compact, ids = compact_labels(lab)
    got = _moments(compact, len(ids) - 1)
    ref = _moments_reference(compact, len(ids) - 1)
    for g, r in zip(got, ref):
        np.testing.assert_array_equal(g, r)


def test_frames_on_threads_give_the_serial_table_warnings_and_first_error():
    """measure_cells measures frames side by side on numba's thread count: the same table
    bit for bit, the frames' warnings in frame order, and the error of the first bad frame
    (the serial loop's), whatever finishes first."""
    import numba

    labs = np.stack([voronoi_tissue((90, 110), 30, seed=s) for s in range(7)]).astype(np.int32)
    for t in (1, 4):
        labs[t][labs[t] == 3] = 9                 # label 9 in two pieces: a warning per frame
    movie = Movie(labels=labs, pixel_size=0.5)
    old = numba.get_num_threads()
    try:
        got = {}
        for n in (1, 2):
            numba.set_num_threads(n)
            with warnings.catch_warnings(record=True) as w:
                warnings.simplefilter("always")
                df = measure_cells(movie)
            got[n] = (df, [str(x.message) for x in w if issubclass(x.category, EpitoolWarning)])
        pd.testing.assert_frame_equal(got[1][0], got[2][0], check_exact=True)
        assert got[1][1] == got[2][1] and len(got[2][1]) == 2
        assert got[2][1][0].startswith("frame 1") and got[2][1][1].startswith("frame 4")
        bad = labs.astype(np.int64)
        bad[5, 3, 3] = -4                         # a negative label in frame 5
        bad[2, 0, 0] = -1                         # ... and in frame 2: frame 2's error wins
        errs = {}
        for n in (1, 2):
            numba.set_num_threads(n)
            with warnings.catch_warnings(), pytest.raises(InputError) as e:
                warnings.simplefilter("ignore", EpitoolWarning)
                measure_cells(Movie(labels=bad, pixel_size=0.5))
            errs[n] = str(e.value)
        assert errs[1] == errs[2] and "frame 2" in errs[2]
    finally:
        numba.set_num_threads(old)


def test_frames_on_threads_read_compressed_tiffs_safely(tmp_path):
    """Frames measured side by side from zlib-compressed TIFFs (labels and an image channel):
    the threads share the files' handles, so reading a frame holds a lock; the tables of
    repeated threaded runs equal the serial one (a run of the suite once failed with 'Error -3
    while decompressing data' in a compressed channel before the lock; the race is rare and
    this test does not force it)."""
    import numba
    import tifffile

    from epitool import read_movie

    labs = np.stack([voronoi_tissue((160, 160), 60, seed=t) for t in range(16)]).astype(np.uint16)
    img = (labs.astype(np.float32) * 7 % 255).astype(np.uint16)
    tifffile.imwrite(tmp_path / "labels.tif", labs, compression="zlib", imagej=False)
    tifffile.imwrite(tmp_path / "images.tif", img, compression="zlib", imagej=False)
    old = numba.get_num_threads()
    try:
        tables = []
        for n in (1, 2, 2, 2):
            numba.set_num_threads(n)
            movie = read_movie(tmp_path / "labels.tif", images=tmp_path / "images.tif")
            tables.append(measure_cells(movie))
        for t in tables[1:]:
            pd.testing.assert_frame_equal(tables[0], t, check_exact=True)
    finally:
        numba.set_num_threads(old)
