"""epitool analyze of several movies on a real dask.distributed cluster (two local worker
processes), against the serial run."""

import numpy as np
import pandas as pd
import pytest

from epitool.cli import main
from epitool.io import write_tiff
from epitool.pipeline import _movie_names, analyze_many
from epitool.synthetic_motion import moving_tissue

pytest.importorskip("distributed")
CFG = ["lisa.permutations=19", "lisa.maps=false", "dynamics.plots=false", "oscillations.skip=true"]


@pytest.fixture(scope="module")
def movies(tmp_path_factory):
    d = tmp_path_factory.mktemp("movies")
    paths = []
    for k, n in enumerate((12, 20)):
        mt = moving_tissue((64, 64), n, 4, seed=k)
        lab = np.asarray(mt.to_movie(pixel_size=0.5, frame_interval=2.0).labels[:])
        paths.append(write_tiff(d / f"well{k}_masks.tif", lab, pixel_size=0.5, frame_interval=2.0,
                                kind="labels"))
    bad = d / "broken_masks.tif"
    bad.write_bytes(b"not a tiff")
    return paths, bad


def test_names_are_unique():
    assert _movie_names(["a/x_masks.tif", "b/x_masks.tif", "y.tif"]) == ["x", "x-2", "y"]


def test_parallel_equals_serial_and_a_bad_movie_is_recorded(movies, tmp_path, capsys):
    paths, bad = movies
    serial = analyze_many(paths, tmp_path / "s", overrides=CFG, workers=0)
    assert list(serial["status"]) == ["done"] * 2
    # the headline numbers are each report's own: cells per frame from its cell table
    for r in serial.itertuples():
        cells = pd.read_parquet(tmp_path / "s" / r.movie / "measure" / "cells.parquet")
        assert serial.set_index("movie").loc[r.movie, "cells per frame"] == cells.groupby("frame").size().mean()
    rc = main(["analyze", *map(str, paths), str(bad), "--out", str(tmp_path / "p"), "--workers", "2",
               *sum((["--set", c] for c in CFG), [])])
    assert rc == 2   # one movie failed; the others are complete
    par = pd.read_parquet(tmp_path / "p" / "movies.parquet")
    assert list(par["status"]) == ["done"] * 2 + ["failed"]
    assert "broken_masks.tif" in par["error"].iloc[2]
    for name in ("well0", "well1"):
        for table in ("lisa/lisa.parquet", "lisa/moran.parquet", "dynamics/lag_statistics.parquet"):
            pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "s" / name / table),
                                          pd.read_parquet(tmp_path / "p" / name / table))
    page = (tmp_path / "p" / "index.html").read_text()
    assert "well1/index.html" in page and "LocalCluster (2 worker processes" in page
    assert "2 of 3 movies done" in capsys.readouterr().out
