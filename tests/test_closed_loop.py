"""Simulation -> render -> the epitool pipeline, checked against the simulation's ground truth."""

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from epimodel.render import render, render_frames
from epitool import contacts, lisa, match_scores, measure_cells, segment, track_cells
from epitool.synthetic_motion import score_tracking

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_render as br  # noqa: E402


@pytest.fixture(scope="module")
def hexagonal():
    return br.relaxed("hexagonal", 3.6, 100, 600)


@pytest.fixture(scope="module")
def voronoi():
    return br.relaxed("voronoi", 3.9, 100, 600)


def test_contact_graph_equals_mesh_adjacency(hexagonal, voronoi):
    from epimodel.render import rasterize

    for (box, ids, polys, _), exact_from in ((hexagonal, 8), (voronoi, None)):
        truth = br.mesh_pairs(ids, polys, box)
        assert len(truth) == 2 * 3 * len(ids)  # 3-valent: E = 3 N on the torus
        for ppd in (8, 12):
            lab, ps, _ = rasterize(polys, ids + 1, box, ppd / br.DIAMETER)
            con = contacts(lab, gap=0, periodic=True)
            found = set(zip(con["focal"].tolist(), con["neighbor"].tolist()))
            if exact_from is not None:
                assert found == truth
            else:  # only edges shorter than ~a pixel may vanish in a disordered tissue
                lengths = br.edge_lengths(ids, polys)
                shortest = min(float(v.min()) for v in lengths.values()) / ps
                missing = truth - found
                assert len(missing) <= 2 * 3 or shortest < 1.0


def test_lisa_of_rendered_inverse_area_is_the_mesh_lisa(voronoi):
    box, ids, polys, cells = voronoi
    movie, truth, _ = render_frames([(ids, polys, cells["area"].to_numpy())], box, 12 / br.DIAMETER)
    con = contacts(movie, gap=0)
    m = measure_cells(movie)
    rendered = m.set_index(["frame", "label"])["mean_inv_area"]
    exact = pd.Series((1.0 / cells["area"].set_axis(ids + 1)).reindex(m["label"]).to_numpy(),
                      index=rendered.index)
    a = lisa(rendered, con, permutations=199, seed=1)
    b = lisa(exact, con, permutations=199, seed=1)
    np.testing.assert_allclose(a["Ii"], b["Ii"], rtol=1e-10, atol=1e-12)
    assert (a["cluster"] == b["cluster"]).all()


def test_segmentation_of_rendered_membrane(voronoi):
    box, ids, polys, cells = voronoi
    frames = [(ids, polys, cells["area"].to_numpy())]
    for noise, f1_min in ((0.05, 0.97), (0.15, 0.95)):
        movie, _, _ = render_frames(frames, box, 16 / br.DIAMETER, channels=("membrane",),
                                    effects={"blur": 1.2, "gaussian": noise}, seed=3)
        seg = segment(movie, br.DIAMETER)
        truth, pred = br.interior(movie.labels[0], seg.labels[0])
        assert match_scores(pred, truth)["f1"] >= f1_min


def test_tracking_rendered_motile_tissue(tmp_path):
    import epimodel

    sc = epimodel.Scene.from_toml(Path(__file__).resolve().parents[1] / "sample_data" / "scenes" / "motile.toml",
                                  overrides=["tissue.cells=64", "run.steps=1500", "record.every=50"])
    tr = epimodel.simulate(sc, out=tmp_path / "sim")
    movie, truth, _ = render(tr, pixels_per_unit=10)
    tracks = track_cells(movie)
    truth = truth.assign(parent_id=-1)
    s = score_tracking(tracks, truth)
    assert s["link_recall"] == 1.0 and s["link_precision"] == 1.0


# a sliver of a cell thinner than a pixel renders as a separate piece; measure_cells says so
@pytest.mark.filterwarnings("ignore:.*disconnected pieces:epitool.errors.EpitoolWarning")
def test_tracking_rendered_dividing_motile_tissue(tmp_path):
    import epimodel

    sc = epimodel.Scene.from_dict({
        "tissue": {"cells": 64, "initial": "voronoi", "lloyd": 2},
        "effects": {"motility": {"v0": 0.125, "Dr": 0.5},
                    "division": {"r": 3e-4, "c_th": 5.0, "A_th": 0.3}},
        "run": {"steps": 3000, "dt": 0.01, "seed": 5, "method": "heun"},
        "record": {"every": 25}})
    tr = epimodel.simulate(sc, out=tmp_path / "sim")
    movie, truth, _ = render(tr, pixels_per_unit=12)
    n_div = int((truth.drop_duplicates("cell_id")["parent_id"] >= 0).sum() // 2)
    assert n_div >= 10
    tracks = track_cells(movie)
    s = score_tracking(tracks, truth)
    assert s["link_recall"] >= 0.995 and s["link_precision"] >= 0.995
    assert s["division_recall"] >= 0.95
