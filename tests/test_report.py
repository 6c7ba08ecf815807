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
