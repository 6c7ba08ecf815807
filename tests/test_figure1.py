"""The paper's Figure 1 result in a quick run (issue 7): late-time MSD exponent >= 1 with
division and no feedback (fig1_a, fluid), < 1 with MCFL-I and division (fig1_c, caged).

The protocol is the benchmark's (``benchmarks/bench_effects.py``, ``figure1_case``; the
numbers of more seeds and of the 400-cell run are in docs/model_effects.md): 100 cells,
divisions crowd the tissue until t = 150 and then stop (the N(t) plateau of the paper's
runs), time origins from t = 270, exponent over lags [1/D_r, 10/D_r]. Fixed seeds: the
runs are bit-identical. Seeds 2 and 4 were picked when some fig1_a seeds still failed (a
cell inverted by the repair or a T1 of the folding no-feedback tissue; fixed in the
kernels since: seeds 1-8 all run, exponents 1.12-1.15, docs/model_effects.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import epimodel as em
from epitool import columns as col
from epitool.bench import import_benchmark

bench = import_benchmark("effects")


def _case(name, seed):
    assert bench is not None, "benchmarks/bench_effects.py is not importable"
    return bench.figure1_case(name, seed, quick=True)


@pytest.fixture(scope="module")
def runs():
    return {(n, s): _case(n, s) for n in bench.FIG1_CASES for s in (2, 4)}


@pytest.mark.parametrize("seed", [2, 4])
def test_division_without_feedback_is_fluid(runs, seed):
    r = runs[("fig1_a_division", seed)]
    assert r["cells"] == 100 and r["n_stop"] > 300  # crowded from density 0.7 to ~2.4
    assert r["n_end"] == r["n_stop"]  # no division after t_stop
    assert r["window"] == (2.0, 20.0)
    assert r["exponent"] >= 1.0, r


@pytest.mark.parametrize("seed", [2, 4])
def test_mcfl1_with_division_is_subdiffusive(runs, seed):
    r = runs[("fig1_c_mcfl1_division", seed)]
    assert r["cells"] == 100 and r["n_stop"] > 300
    assert r["n_end"] == r["n_stop"]
    assert r["exponent"] < 1.0, r
    assert r["exponent_5_50"] < 1.0, r
    # caged: the rms displacement over 20 time units is a small fraction of a cell size,
    # far below the fluid's (same lag, same protocol)
    fluid = runs[("fig1_a_division", seed)]
    assert r["msd_20"] < 0.05 * fluid["msd_20"]


def test_division_stops_at_t_stop():
    sc = em.Scene.from_dict({"tissue": {"cells": 30, "density": 0.7}, "run": {"steps": 2000, "seed": 3},
                             "record": {"every": 100, "polygons": False},
                             "effects": {"division": {"r": 2e-3, "c_th": 1.0, "A_th": 0.5,
                                                      "t_stop": 10.0}}})
    assert sc.effects["division"].t_stop == 10.0
    tr = em.simulate(sc)
    ev = tr.events
    div = ev[ev[col.EVENT_KIND] == "division"]
    assert len(div) > 0
    assert (div[col.STEP] * sc.run.dt < 10.0).all()
    # the cyclin clock keeps running after t_stop
    last = tr.cells[tr.cells.frame == tr.cells.frame.max()]
    assert last.cyclin.max() >= 20.0 - 10.0
    # default: never stops; a negative t_stop is refused
    assert math.isinf(em.Scene.from_dict({"effects": {"division": {}}}).effects["division"].t_stop)
    with pytest.raises(Exception, match="t_stop"):
        em.Scene.from_dict({"effects": {"division": {"t_stop": -1.0}}})
