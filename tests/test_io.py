
import cv2
import numpy as np
import pandas as pd
import pytest
import tifffile

from epitool import FrameStack, InputError, Movie
from epitool.io import natural_key, read_movie, write_tiff
from epitool.synthetic import voronoi_tissue


@pytest.fixture
def stack():
    return np.stack([voronoi_tissue((40, 48), 9, seed=s) for s in range(4)]).astype(np.uint16)


def test_imagej_round_trip(tmp_path, stack):
    p = write_tiff(tmp_path / "cells_masks.tif", stack, pixel_size=0.65, frame_interval=2.5, kind="labels")
    m = read_movie(p)
    assert m.pixel_size == pytest.approx(0.65, rel=1e-6)
    assert m.frame_interval == pytest.approx(2.5)
    assert m.source["pixel_size_from"] == "metadata"
    np.testing.assert_array_equal(np.asarray(m.labels), stack)
    assert m.source["memory_mapped"]


def test_imagej_seconds_and_hyperstack_channels(tmp_path):
    a = np.random.default_rng(0).integers(0, 4000, (3, 2, 16, 20), dtype=np.uint16)
    p = tmp_path / "movie.tif"
    tifffile.imwrite(p, a, imagej=True, resolution=(1 / 0.325, 1 / 0.325),
                     metadata={"axes": "TCYX", "unit": "micron", "finterval": 150.0})
    m = read_movie(p, channel_names=["actin", "nuclei"])
    assert m.labels is None and sorted(m.images) == ["actin", "nuclei"]
    assert m.pixel_size == pytest.approx(0.325, rel=1e-6)
    assert m.frame_interval == pytest.approx(2.5)  # 150 s (ImageJ's default unit)
    np.testing.assert_array_equal(m.images["nuclei"][2], a[2, 1])
    # explicit overrides win over the metadata
    m2 = read_movie(p, pixel_size=1.0, frame_interval=5.0)
    assert (m2.pixel_size, m2.frame_interval) == (1.0, 5.0)
    assert m2.source["pixel_size_from"] == "argument"


@pytest.mark.parametrize("unit", ["\\u00B5m", "\\u00b5m", "micron"])  # tifffile writes ASCII only
def test_imagej_micro_sign_escape_in_either_case(tmp_path, unit):
    # Fiji writes "\u00B5m" (upper-case hex) into the ImageJ description (EpiCure's movie
    # in tests/data/real_epithelium has it); the pixel size must not be lost to the case
    a = np.zeros((2, 8, 8), np.uint16)
    p = tmp_path / "fiji.tif"
    tifffile.imwrite(p, a, imagej=True, resolution=(5.0, 5.0), metadata={"axes": "TYX", "unit": unit})
    m = read_movie(p)
    assert m.pixel_size == pytest.approx(0.2, rel=1e-6)
    assert m.source["pixel_size_from"] == "metadata"


def test_the_real_epicure_movie_is_calibrated():
    from pathlib import Path

    m = read_movie(Path(__file__).parent / "data" / "real_epithelium" / "013_crop.tif")
    assert m.pixel_size == pytest.approx(0.2, rel=1e-6) and m.length_unit == "µm"


def test_ome_metadata(tmp_path):
    a = np.zeros((2, 12, 12), np.uint8)
    p = tmp_path / "x.ome.tif"
    tifffile.imwrite(p, a, ome=True, metadata={"axes": "TYX", "PhysicalSizeX": 650,
                                               "PhysicalSizeXUnit": "nm", "TimeIncrement": 30,
                                               "TimeIncrementUnit": "s"})
    m = read_movie(p)
    assert m.pixel_size == pytest.approx(0.65)
    assert m.frame_interval == pytest.approx(0.5)


def test_missing_calibration_is_unknown(tmp_path, stack):
    p = tmp_path / "labels.tif"
    tifffile.imwrite(p, stack, photometric="minisblack")
    m = read_movie(p, axes="TYX")
    assert m.pixel_size is None and m.frame_interval is None
    assert m.length_unit == "px" and m.source["pixel_size_from"] == "unknown"


def test_axes_override_and_2d(tmp_path):
    a = np.arange(2 * 3 * 8 * 9, dtype=np.uint16).reshape(3, 2, 8, 9)  # stored as C, T
    p = tmp_path / "img.tif"
    tifffile.imwrite(p, a)
    m = read_movie(p, axes="CTYX")
    assert m.shape == (2, 8, 9) and len(m.images) == 3
    np.testing.assert_array_equal(m.images["ch2"][1], a[2, 1])
    p2 = tmp_path / "one_mask.tif"
    tifffile.imwrite(p2, np.repeat(np.arange(1, 4, dtype=np.uint16), 3)[None].repeat(8, 0))
    assert read_movie(p2).shape == (1, 8, 9)


def test_z_stack_needs_projection(tmp_path):
    a = np.random.default_rng(1).random((2, 3, 8, 8)).astype(np.float32)
    p = tmp_path / "z.tif"
    tifffile.imwrite(p, a, imagej=True, metadata={"axes": "TZYX"})
    with pytest.raises(InputError, match="3 Z slices; pass z_project"):
        read_movie(p)
    m = read_movie(p, z_project="max")
    np.testing.assert_allclose(m.images["intensity"][1], a[1].max(axis=0))


def test_five_d_without_axes_is_an_error(tmp_path):
    p = tmp_path / "five.tif"
    tifffile.imwrite(p, np.zeros((2, 3, 2, 8, 8), np.uint8))
    with pytest.raises(InputError, match="five.tif: 5-D TIFF .* without axes metadata; pass axes="):
        read_movie(p)
    assert read_movie(p, axes="TZCYX", z_project="mean").shape == (2, 8, 8)


def test_corrupt_and_truncated_tiff(tmp_path, stack):
    bad = tmp_path / "garbage.tif"
    bad.write_bytes(b"this is not a tiff at all" * 10)
    with pytest.raises(InputError, match="garbage.tif: not a readable TIFF"):
        read_movie(bad)
    good = tmp_path / "movie_masks.tif"
    tifffile.imwrite(good, stack, compression="zlib", photometric="minisblack")
    raw = good.read_bytes()
    trunc = tmp_path / "trunc_masks.tif"
    trunc.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError, match="trunc_masks.tif"):
        m = read_movie(trunc)
        np.asarray(m.labels)


def test_missing_path(tmp_path):
    with pytest.raises(InputError, match="no such file or folder"):
        read_movie(tmp_path / "nope.tif")


def test_natural_order(tmp_path):
    names = ["frame_10.png", "frame_8.png", "frame_11.png", "frame_9.png"]
    for i, n in enumerate(names):
        a = np.full((6, 6), int(n.split("_")[1].split(".")[0]), np.uint16)
        cv2.imwrite(str(tmp_path / n), a)
    m = read_movie(tmp_path)
    assert m.source["files"] == ["frame_8.png", "frame_9.png", "frame_10.png", "frame_11.png"]
    assert [int(m.labels[t][0, 0]) for t in range(4)] == [8, 9, 10, 11]
    assert sorted(["a10", "a9", "b1", "a100"], key=natural_key) == ["a9", "a10", "a100", "b1"]


def test_npy_folder_and_lazy_reading(tmp_path, stack):
    for t, f in enumerate(stack):
        np.save(tmp_path / f"t{t}.npy", f)
    m = read_movie(tmp_path)
    assert isinstance(m.labels, FrameStack)
    np.testing.assert_array_equal(m.labels[3], stack[3])


def test_cellpose_folder_pairs_images(tmp_path, stack):
    for t, f in enumerate(stack):
        cv2.imwrite(str(tmp_path / f"img_{t}_cp_masks.png"), f)
        tifffile.imwrite(tmp_path / f"img_{t}.tif", (f * 3).astype(np.uint16))
    m = read_movie(tmp_path)
    assert m.source["files"][0] == "img_0_cp_masks.png"
    np.testing.assert_array_equal(m.images["intensity"][2], stack[2] * 3)


def test_cellpose_seg_npy_needs_trust(tmp_path, stack):
    for t, f in enumerate(stack[:2]):
        np.save(tmp_path / f"img{t}_seg.npy", {"masks": f, "outlines": None}, allow_pickle=True)
    with pytest.raises(InputError, match="pickles.*trust_pickle=True"):
        read_movie(tmp_path)
    m = read_movie(tmp_path, trust_pickle=True)
    np.testing.assert_array_equal(m.labels[1], stack[1])


def test_plain_npy_pickle_refused(tmp_path):
    p = tmp_path / "evil.npy"
    np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="evil.npy: .npy holds Python objects"):
        read_movie(tmp_path)


def test_folder_errors(tmp_path, stack):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no mask files"):
        read_movie(empty)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    np.save(mixed / "f1.npy", stack[0])
    np.save(mixed / "f2.npy", stack[1][:-3])
    with pytest.raises(InputError, match=r"f2.npy: frame shape \(37, 48\) differs from \(40, 48\)"):
        read_movie(mixed)
    fl = tmp_path / "float"
    fl.mkdir()
    np.save(fl / "f1.npy", stack[0].astype(float))
    np.save(fl / "f2.npy", stack[1] + 0.5)
    m = read_movie(fl)
    m.labels[0]
    with pytest.raises(InputError, match="f2.npy: float label mask with non-integer value"):
        m.labels[1]
    neg = tmp_path / "neg"
    neg.mkdir()
    np.save(neg / "f1.npy", stack[0].astype(np.int32) - 2)
    with pytest.raises(InputError, match="f1.npy: negative label -1"):
        read_movie(neg, kind="labels").labels[0]
    assert read_movie(neg).labels is None     # negative values: an intensity image


def test_huge_labels_read(tmp_path):
    a = np.zeros((8, 8), np.int64)
    a[:4] = 2**33
    a[4:] = 5
    np.save(tmp_path / "m.npy", a)
    m = read_movie(tmp_path)
    assert m.labels[0].max() == 2**33


def test_write_tiff_rejects_huge_labels(tmp_path):
    with pytest.raises(InputError, match=r"\[0, 2\*\*24\)"):
        write_tiff(tmp_path / "x.tif", np.full((1, 4, 4), 2**40), kind="labels")
    assert list(tmp_path.iterdir()) == []


def test_movie_validation():
    with pytest.raises(InputError, match="differ in shape"):
        Movie(labels=np.zeros((2, 4, 4), int), images={"a": np.zeros((3, 4, 4))})
    with pytest.raises(InputError, match="pixel_size must be a positive number"):
        Movie(labels=np.zeros((4, 4), int), pixel_size=-1)
    m = Movie(labels=np.zeros((4, 5), int))
    assert m.shape == (1, 4, 5) and "unknown" in repr(m)


def test_model_units_periodic_and_channel_names_round_trip(tmp_path):
    a = np.random.default_rng(0).random((3, 2, 10, 12)).astype(np.float32)
    p = write_tiff(tmp_path / "render.tif", a, pixel_size=0.125, frame_interval=2.0,
                   space_unit="model length", time_unit="model time", periodic=True,
                   channel_names=["inv_area", "membrane"])
    m = read_movie(p)
    assert (m.pixel_size, m.frame_interval) == (0.125, 2.0)
    assert (m.space_unit, m.time_unit, m.periodic) == ("model length", "model time", True)
    assert sorted(m.images) == ["inv_area", "membrane"]
    np.testing.assert_array_equal(m.images["membrane"][2], a[2, 1])
    # a foreign file with an unknown unit stays uncalibrated rather than guessed
    q = tmp_path / "foreign.tif"
    tifffile.imwrite(q, a[:, 0], imagej=True, resolution=(8, 8), metadata={"axes": "TYX", "unit": "furlong"})
    assert read_movie(q).pixel_size is None


def test_write_tiff_frame_by_frame(tmp_path, stack):
    reads = []

    def read(t):
        reads.append(t)
        return stack[t]

    fs = FrameStack(len(stack), stack.shape[1:], stack.dtype, read)
    p = write_tiff(tmp_path / "lazy_masks.tif", fs, pixel_size=0.5, kind="labels")
    assert reads == [0, 1, 2, 3] * 2  # the label-range pass and the write pass
    m = read_movie(p)
    np.testing.assert_array_equal(np.asarray(m.labels), stack)
    bad = FrameStack(2, (4, 4), np.int64, lambda t: np.full((4, 4), 2**40 if t else 1))
    with pytest.raises(InputError, match=r"\[0, 2\*\*24\)"):
        write_tiff(tmp_path / "bad.tif", bad, kind="labels")
    assert not (tmp_path / "bad.tif").exists()
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".bad.tif")]


def test_large_labels_round_trip_as_float32(tmp_path):
    a = np.zeros((2, 6, 6), np.int64)
    a[:, :3] = 70000
    a[:, 3:] = 2**24 - 1
    p = write_tiff(tmp_path / "big_masks.tif", a, kind="labels")
    back = read_movie(p).labels
    assert back.dtype == np.int64
    np.testing.assert_array_equal(back[1], a[1])


def test_parquet_tables_round_trip_with_dictionary_encoding_only_where_it_pays(tmp_path):
    # write_table dictionary-encodes only non-float columns (pyarrow's default tries every
    # column and gives up on float columns of distinct values at 4x the write time): the
    # values, dtypes and attrs come back exactly, and the float columns are stored plain
    import pyarrow.parquet as pq

    from epitool.output import write_table

    rng = np.random.default_rng(3)
    df = pd.DataFrame({"frame": np.repeat(np.arange(50), 40), "x": rng.normal(size=2000),
                       "area": rng.uniform(1, 2, 2000).astype(np.float32), "ok": rng.random(2000) > 0.5,
                       "cluster": rng.choice(["HH", "LL", "NS"], 2000), "nan": np.full(2000, np.nan)})
    df.attrs = {"space_unit": "µm", "labels_checksum": "sha256:00", "n": 3}
    p = write_table(df, tmp_path / "t")
    back = pd.read_parquet(p)
    pd.testing.assert_frame_equal(back, df, check_exact=True)
    assert back.attrs == df.attrs
    meta = pq.ParquetFile(p).metadata.row_group(0)
    enc = {meta.column(i).path_in_schema: meta.column(i).encodings for i in range(meta.num_columns)}
    assert not any("DICTIONARY" in e for e in enc["x"]) and not any("DICTIONARY" in e for e in enc["area"])
    assert any("DICTIONARY" in e for e in enc["cluster"]) and any("DICTIONARY" in e for e in enc["frame"])
