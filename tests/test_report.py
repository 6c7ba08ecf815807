"""The report: summary numbers against independent values, every figure and link present,
stale and partial runs labelled for what they are."""

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from epitool import stages as S
from epitool.io import write_tiff
from epitool.pipeline import analyze
from epitool.summary import msd_exponent, tau_alpha
from epitool.synthetic import voronoi_tissue


def test_msd_exponent_and_tau_alpha_against_analytic_curves():
    lag = np.arange(1, 30)
    dt = 2.0
    for power in (1.0, 1.5, 2.0):
        t = pd.DataFrame({"lag": lag, "lag_time": lag * dt, "msd": 0.3 * (lag * dt) ** power})
        e, lo, hi = msd_exponent(t)
        assert e == pytest.approx(power, abs=1e-12) and (lo, hi) == (1, 10)
    tau = 13.0
    tab = pd.DataFrame({"lag": lag, "lag_time": lag * dt, "q": np.exp(-(lag * dt / tau) ** 1.0)})
    # log-linear interpolation between the two lags around the crossing: exact for Q linear
    # in log t; here within the curvature of exp over one lag
    assert tau_alpha(tab) == pytest.approx(tau, rel=0.02)
    assert np.isnan(tau_alpha(tab.assign(q=0.9)))


@pytest.fixture(scope="module")
def movie_path(tmp_path_factory):
    d = tmp_path_factory.mktemp("m")
    lab = np.stack([voronoi_tissue((64, 64), 16, seed=s % 3) for s in range(9)])
    return write_tiff(d / "r_masks.tif", lab, pixel_size=0.5, frame_interval=2.0, kind="labels")


QUICK = ["lisa.permutations=19", "oscillations.grid=[4]", "dynamics.ageing_windows=0",
         "oscillations.example_tiles=3"]


def _links(html_text):
    return re.findall(r"(?:src|href)='([^'#]+)'", html_text)


def test_report_shows_every_figure_and_every_link_resolves(movie_path, tmp_path):
    out = tmp_path / "rep"
    analyze(movie_path, out, overrides=QUICK)
    text = (out / "index.html").read_text()
    on_disk = sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                     if p.suffix in (".png", ".gif"))
    for rel in on_disk:
        assert f"src='{rel}'" in text, rel
    for link in _links(text):
        assert (out / link).is_file(), link
    for table in out.rglob("*.parquet"):
        assert f"href='{table.relative_to(out).as_posix()}'" in text or table.parent.name == "figures"
    # captions say what is shown, not the path; wavelet figures in numeric order
    assert "LISA cluster map of frame 0" in text and "wavelet power spectrum of tile" in text
    tiles = [int(m) for m in re.findall(r"wavelet_tile(\d+)\.png' alt", text)]
    assert tiles == sorted(tiles) and len(tiles) == 3
    # the summary table at the top
    summ = pd.read_parquet(out / "summary" / "summary.parquet")
    cells = pd.read_parquet(out / "measure" / "cells.parquet")
    row = summ.set_index("quantity").loc["cells per frame"]
    assert row["value"].startswith(f"{cells.groupby('frame').size().mean():.1f}")
    moran = pd.read_parquet(out / "lisa" / "moran.parquet")
    assert summ.set_index("quantity").loc["Moran's I", "value"].startswith(f"{moran['I'].mean():.3f}")
    assert "Summary" in text and "tau_alpha" in text and "speed by lisa class" in text.lower()
    # row counts from the parquet metadata (tables are not read back): those of the tables
    for table in out.rglob("*.parquet"):
        rel = table.relative_to(out).as_posix()
        if f"href='{rel}'" in text:
            assert f"{table.name}</a>" in text
            n = len(pd.read_parquet(table))
            assert re.search(re.escape(f"href='{rel}'>{table.name}</a>") + r"[^<]*\(" + str(n) + r" rows\)", text), rel
    # the first rows shown are the table's first rows
    first = pd.read_parquet(out / "measure" / "cells.parquet").head(8)
    assert f"{first['area'].iloc[0]:.4g}" in text


def test_stale_and_partial_runs_are_labelled(movie_path, tmp_path, monkeypatch):
    out = tmp_path / "rep"
    analyze(movie_path, out, overrides=QUICK)
    # re-run with oscillations skipped: its old section is not shown
    analyze(movie_path, out, overrides=QUICK + ["oscillations.skip=true"])
    text = (out / "index.html").read_text()
    assert "id='oscillations'" not in text and "skipped: skip = true" in text
    assert "unchanged: read back from the run of" in text and "0.0 s" not in text
    # a failing re-run: the report says so and shows only what completed
    def boom(*a, **k):
        raise S.InputError("synthetic failure")
    monkeypatch.setattr(S, "run_dynamics", boom)
    with pytest.raises(S.InputError, match=r"\[dynamics\] synthetic failure"):
        analyze(movie_path, out, overrides=QUICK + ["dynamics.grid=5"])
    text = (out / "index.html").read_text()
    rec = json.loads((out / "analyze.json").read_text())
    assert rec["state"] == "failed" and rec["stages"]["dynamics"]["status"] == "failed"
    assert rec["stages"]["oscillations"]["status"] == "not run"
    assert "This run failed" in text and "id='dynamics'" not in text and "id='lisa'" in text
    monkeypatch.undo()


def test_interrupted_first_run_keeps_finished_stages(movie_path, tmp_path, monkeypatch):
    out = tmp_path / "rep"

    def interrupt(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(S, "run_oscillations", interrupt)
    with pytest.raises(KeyboardInterrupt):
        analyze(movie_path, out, overrides=QUICK)
    assert (out / "lisa" / "lisa.parquet").is_file() and (out / "dynamics" / "run.json").is_file()
    rec = json.loads((out / "analyze.json").read_text())
    assert rec["state"] == "was interrupted"
    monkeypatch.undo()
    again = analyze(movie_path, out, overrides=QUICK)   # the finished stages are reused
    assert {k: v["status"] for k, v in again.stages.items()} == {
        "measure": "cached", "lisa": "cached", "dynamics": "cached", "oscillations": "computed"}


def test_cluster_codes_tif_opens_calibrated_with_the_report_colours(movie_path, tmp_path):
    import tifffile

    from epitool import plots
    from epitool.spatial import CLUSTER_CODES

    out = tmp_path / "rep"
    analyze(movie_path, out, overrides=QUICK + ["dynamics.skip=true", "oscillations.skip=true"])
    with tifffile.TiffFile(out / "lisa" / "cluster_codes.tif") as tf:
        ij = tf.imagej_metadata
        codes = tf.asarray()
        xres = tf.pages[0].tags["XResolution"].value
    assert codes.shape == (9, 64, 64) and codes.dtype == np.uint8
    assert ij["unit"] == "um" and ij["finterval"] == pytest.approx(2.0)
    assert xres[0] / xres[1] == pytest.approx(1 / 0.5)
    lut = np.asarray(ij["LUTs"]).reshape(-1, 3, 256)[0]   # tifffile returns one LUT unwrapped
    assert lut.shape == (3, 256)
    hh = CLUSTER_CODES["HH"]
    assert tuple(lut[:, hh]) == tuple(int(plots.CLUSTER_COLORS[hh][i:i + 2], 16) for i in (1, 3, 5))
    assert tuple(ij["Ranges"]) == (0.0, 255.0)
    # the codes equal the LISA table's classes, cell by cell
    lisa = pd.read_parquet(out / "lisa" / "lisa.parquet")
    lab = tifffile.imread(movie_path)
    for t in (0, 4):
        want = plots.cluster_code_image(lab[t], lisa[lisa["frame"] == t])
        np.testing.assert_array_equal(codes[t], want)


def test_map_rendering_leaves_the_codes_alone():
    from epitool import plots
    from epitool.synthetic import voronoi_tissue

    lab = voronoi_tissue((40, 40), 6, seed=2)
    codes = (lab % 5 + 1).astype(np.uint8)
    before = codes.copy()
    idx = plots.cluster_indexed(lab, codes, 1)
    np.testing.assert_array_equal(codes, before)
    assert set(np.unique(idx)) <= set(range(1, 6)) | set(range(17, 22))


# ----------------------------------------------------------------- Fiji: label LUT, channel names
def test_label_lut_is_categorical_and_deterministic():
    """label 0 black, 256 distinct colours picked farthest-first in CIE L*a*b* (our sRGB ->
    Lab against scikit-image's), so any few labels are far apart."""
    from skimage.color import rgb2lab

    from epitool.output import _srgb_to_lab, label_lut

    lut = label_lut()
    assert lut.shape == (3, 256) and lut.dtype == np.uint8
    assert tuple(lut[:, 0]) == (0, 0, 0)
    assert len({tuple(c) for c in lut.T}) == 256
    np.testing.assert_array_equal(label_lut(), lut)                 # deterministic
    lab = _srgb_to_lab(lut.T)
    np.testing.assert_allclose(lab, rgb2lab(lut.T[None] / 255.0)[0], atol=1e-3)
    d = np.linalg.norm(lab[:, None] - lab[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    # farthest-point order: each colour's distance to those before it never grows
    nearest_earlier = np.array([d[i, :i].min() for i in range(1, 256)])
    assert np.all(np.diff(nearest_earlier) <= 1e-9)
    # measured: the first 16 colours are >= 51 apart, all 256 >= 14 (a just-noticeable step ~2.3)
    assert d[:16, :16].min() > 50 and d.min() > 14


def test_label_tiffs_carry_the_lut_units_and_channel_names(tmp_path):
    """Issue 14 (masks.tif keeps the input's units and periodic flag) and issue 16 (label
    TIFFs with a categorical LUT; channel names as ImageJ labels), read back with tifffile."""
    import tifffile

    from epitool.cli import main
    from epitool.io import read_movie
    from epitool.output import label_display_range, label_lut
    from epitool.synthetic import membrane_image

    lab = voronoi_tissue((64, 64), 16, seed=1)
    img = np.stack([membrane_image(lab, seed=s) for s in (1, 2)])
    src = write_tiff(tmp_path / "sim.tif", img, pixel_size=0.25, frame_interval=0.5,
                     space_unit="model length", time_unit="model time", periodic=True)
    assert main(["segment", str(src), "--cell-diameter", "4", "--out", str(tmp_path / "seg")]) == 0
    masks = tmp_path / "seg" / "masks.tif"
    with tifffile.TiffFile(masks) as tf:
        ij = tf.imagej_metadata
        xres = tf.pages[0].tags["XResolution"].value
        n = int(tf.asarray().max())
    assert ij["unit"] == "model length" and ij["tunit"] == "model time"
    assert ij["finterval"] == pytest.approx(0.5) and xres[0] / xres[1] == pytest.approx(4.0)
    assert str(ij["epitool_periodic"]).lower() == "true"
    np.testing.assert_array_equal(np.asarray(ij["LUTs"]).reshape(-1, 3, 256)[0], label_lut())
    assert 10 <= n <= 255 and tuple(ij["Ranges"]) == (0.0, 255.0)    # label v -> LUT entry v
    back = read_movie(masks)
    assert (back.pixel_size, back.frame_interval) == (0.25, 0.5)
    assert (back.space_unit, back.time_unit, back.periodic) == ("model length", "model time", True)
    # more than 255 labels: m = 2 consecutive labels per LUT entry, ImageJ's
    # index = round(v * 256 / (max - min + 1)) = round(v / 2)
    assert label_display_range(255) == (0.0, 255.0) and label_display_range(300) == (0.0, 511.0)
    big = np.arange(300, dtype=np.int32).reshape(1, 15, 20)
    write_tiff(tmp_path / "big.tif", big, kind="labels")
    with tifffile.TiffFile(tmp_path / "big.tif") as tf:
        lo, hi = tf.imagej_metadata["Ranges"]
    index = np.minimum(np.floor(big.ravel() * 256.0 / (hi - lo + 1) + 0.5), 255).astype(int)
    np.testing.assert_array_equal(index[:8], [0, 1, 1, 2, 2, 3, 3, 4])
    # tracked labels are label TIFFs too
    tracks = S.run_track(back, S.TrackSettings()).tracks
    S.write_track(S.TrackResult(tracks, pd.DataFrame({"fate": []}), S.TrackSettings()),
                  tmp_path / "tr", movie=back)
    with tifffile.TiffFile(tmp_path / "tr" / "tracked_labels.tif") as tf:
        np.testing.assert_array_equal(np.asarray(tf.imagej_metadata["LUTs"]).reshape(-1, 3, 256)[0],
                                      label_lut())
    # channel names of a multichannel TIFF: one ImageJ label per plane, channel fastest
    write_tiff(tmp_path / "ch.tif", np.zeros((3, 2, 8, 8), np.float32), channel_names=["actin", "membrane"])
    with tifffile.TiffFile(tmp_path / "ch.tif") as tf:
        assert tf.imagej_metadata["Labels"] == ["actin", "membrane"] * 3
        assert tf.imagej_metadata["channels"] == 2
    assert sorted(read_movie(tmp_path / "ch.tif", kind="images").images) == ["actin", "membrane"]


def test_a_new_memory_budget_keeps_finished_stages(movie_path, tmp_path):
    # max_memory decides whether a stage may run, not what it computes
    out = tmp_path / "mem"
    quick = QUICK + ["dynamics.skip=true", "oscillations.skip=true"]
    analyze(movie_path, out, overrides=quick + ["input.max_memory=8GiB"])
    again = analyze(movie_path, out, overrides=quick + ["input.max_memory=4GiB"])
    assert {k: v["status"] for k, v in again.stages.items()
            if k in ("measure", "lisa")} == {"measure": "cached", "lisa": "cached"}
