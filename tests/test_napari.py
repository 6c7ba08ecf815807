"""The napari plugin without a viewer: the manifest validates, the reader returns the layers
of an analyze folder with the right data."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile

ROOT = Path(__file__).resolve().parents[1]


def test_manifest_validates_and_points_at_real_functions():
    npe2 = pytest.importorskip("npe2")
    pm = npe2.PluginManifest.from_file(ROOT / "epitool" / "napari.yaml")
    assert pm.name == "epitool"
    import importlib

    for cmd in pm.contributions.commands:
        mod, fn = cmd.python_name.split(":")
        assert callable(getattr(importlib.import_module(mod), fn)), cmd.python_name
    assert pm.contributions.readers[0].accepts_directories


def test_reader_returns_the_layers_of_an_analysis(tmp_path):
    from epitool.io import write_tiff
    from epitool.napari_plugin import napari_get_reader
    from epitool.pipeline import analyze
    from epitool.plots import CLUSTER_COLORS
    from epitool.synthetic import voronoi_tissue
    from epitool.synthetic_motion import moving_tissue

    mt = moving_tissue((64, 64), 16, 6, seed=2)
    lab = np.asarray(mt.to_movie(pixel_size=0.5, frame_interval=2.0).labels[:])
    img = (lab % 7).astype(np.float32)
    masks = write_tiff(tmp_path / "n_masks.tif", lab, pixel_size=0.5, frame_interval=2.0, kind="labels")
    imgs = write_tiff(tmp_path / "n_img.tif", img, pixel_size=0.5, frame_interval=2.0, kind="images")
    out = tmp_path / "rep"
    analyze(masks, out, config={"input": {"images": str(imgs), "channel_names": ["actin"]},
                                "lisa": {"permutations": 19}, "oscillations": {"skip": True}})
    assert napari_get_reader(str(tmp_path)) is None
    reader = napari_get_reader(str(out / "index.html"))
    layers = {kw["name"]: (data, kw, kind) for data, kw, kind in reader(str(out))}
    assert set(layers) == {"actin", "tracked labels", "LISA classes", "tracks"}
    data, kw, kind = layers["actin"]
    assert kind == "image" and kw["scale"] == (1.0, 0.5, 0.5)
    np.testing.assert_array_equal(data, img)
    tracks = pd.read_parquet(out / "dynamics" / "tracks.parquet")
    data, kw, kind = layers["tracked labels"]
    assert kind == "labels" and data.shape == lab.shape
    for t in (0, 5):   # every labelled pixel carries its cell's track id
        tt = tracks[tracks["frame"] == t]
        m = dict(zip(tt["label"], tt["track_id"]))
        want = np.vectorize(lambda v: m.get(v, 0))(lab[t])
        np.testing.assert_array_equal(data[t], want)
    feats = kw["features"]
    assert (feats["index"] == feats["track_id"]).all()
    np.testing.assert_allclose(feats.set_index("track_id")["area"],
                               tracks.groupby("track_id")["area"].mean())
    data, kw, kind = layers["LISA classes"]
    np.testing.assert_array_equal(data, tifffile.imread(out / "lisa" / "cluster_codes.tif"))
    assert kw["colormap"][2] == CLUSTER_COLORS[2] and kw["colormap"][0] == "transparent"
    data, kw, kind = layers["tracks"]
    assert kind == "tracks" and data.shape == (len(tracks), 4)
    row = tracks.sort_values(["track_id", "frame"]).iloc[0]
    np.testing.assert_allclose(data[0], [row.track_id, row.frame, row.y / 0.5, row.x / 0.5])
    parents = tracks.groupby("track_id")["parent_track_id"].first()
    assert kw["graph"] == {int(t): [int(p)] for t, p in parents.items() if p >= 0}


def test_widget_runs_analyze_on_layers(tmp_path):
    from types import SimpleNamespace

    from epitool.napari_plugin import analyze_layers
    from epitool.synthetic import voronoi_tissue

    lab = np.stack([voronoi_tissue((48, 48), 9, seed=1)] * 2)
    layers = analyze_layers(SimpleNamespace(data=lab, name="masks"),
                            SimpleNamespace(data=(lab * 3.0), name="actin"), out=tmp_path / "w",
                            pixel_size=0.5, frame_interval=2.0)
    names = [kw["name"] for _, kw, _ in layers]
    assert names == ["actin", "tracked labels", "LISA classes", "tracks"]
    cells = pd.read_parquet(tmp_path / "w" / "measure" / "cells.parquet")
    assert len(cells) == 18 and cells["area"].sum() == pytest.approx(2 * 48 * 48 * 0.25)
