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
import os
import time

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
    # no division after t_stop: the count falls by exactly the cells T2 extrusion (on by
    # default with division, issue 19) removed after it
    assert r["n_stop"] - r["n_end"] == r["t2_after_stop"]
    assert r["window"] == (2.0, 20.0)
    assert r["exponent"] >= 1.0, r


@pytest.mark.parametrize("seed", [2, 4])
def test_mcfl1_with_division_is_subdiffusive(runs, seed):
    r = runs[("fig1_c_mcfl1_division", seed)]
    assert r["cells"] == 100 and r["n_stop"] > 300
    assert r["n_stop"] - r["n_end"] == r["t2_after_stop"]  # no division after t_stop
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


# ---- the crowded no-feedback tissue survives with T2 extrusion (issue 19) ----------------

def crowded(seed: int, cells: int = 400, A_th: float | None = None, t2_area: float | None = None) -> dict:
    """fig1_a (division, no feedback) by the protocol of ``bench_effects.figure1_case``
    (84,000 Heun steps, divisions stop at t = 150) with ``cells`` cells, the division area
    threshold ``A_th`` (default: the protocol's 0.5; the paper's is 0.3) and
    ``mechanics.t2_area`` (default: 0.05, on for division scenes). Before T2 the 400-cell run
    stopped with a crushed cell for seed 3 (of 1-3), and with the paper's A_th = 0.3 every
    100-cell run (seeds 1-4) did. Raises SimulationError if the run stops; else returns its
    numbers."""
    sc = em.Scene.from_toml(bench.SCENES / "fig1_a_division.toml")
    pr = bench.FIG1_PROTOCOL
    steps = int(round(pr["T"] / sc.run.dt))
    over = [f"tissue.cells={cells}", f"run.steps={steps}", f"run.seed={seed}", "record.polygons=false",
            *bench.QUICK_FIG1, f"effects.division.t_stop={pr['t_stop']}"]
    if A_th is not None:
        over.append(f"effects.division.A_th={A_th}")
    if t2_area is not None:
        over.append(f"mechanics.t2_area={t2_area}")
    sc = sc.with_overrides(*over)
    t0 = time.perf_counter()
    tr = em.simulate(sc)
    wall = time.perf_counter() - t0
    fr, ev = tr.frames, tr.events
    t2 = ev[ev[col.EVENT_KIND] == "t2"]
    stop = pr["t_stop"] / sc.run.dt
    half = int(np.searchsorted(fr.step.to_numpy(), stop))
    a, _ = bench._msd_exponent(tr, 2.0, 20.0, origin_from=pr["origin_from"])
    return {"seed": seed, "cells": cells, "steps": int(fr.step.iloc[-1]),
            "n_stop": int(fr.n_cells.iloc[half]), "n_end": int(fr.n_cells.iloc[-1]), "t2": len(t2),
            # T2s recorded in the frames after the one at t_stop (a T2 logged at the stop step
            # itself may fall before or after that frame's record)
            "t2_after_stop": int(fr.n_t2.iloc[half + 1:].sum()), "t2_frames": int(fr.n_t2.sum()),
            "divisions": int((ev[col.EVENT_KIND] == "division").sum()), "exponent": a,
            "wall": wall, "min_area": float(tr.cells.area.min())}


def crowded_400(seed: int) -> dict:
    """:func:`crowded` at 400 cells (the larger run of docs/model_effects.md)."""
    return crowded(seed, 400)


def _check_crowded(r):
    assert r["steps"] == 84000  # the run completed
    assert r["t2"] > 0 and r["t2_frames"] == r["t2"]  # per-frame counts add up to the event log
    # no division after t_stop: the cells lost after it are exactly the T2s after it
    assert r["n_stop"] - r["n_end"] == r["t2_after_stop"]
    assert r["n_end"] == r["cells"] + r["divisions"] - r["t2"]
    assert r["min_area"] > 0
    assert r["exponent"] >= 1.0, r  # the fluid of Figure 1a


@pytest.mark.parametrize("seed", [1, 2])
def test_crowded_no_feedback_with_the_papers_area_threshold_survives_with_t2(seed):
    # 100 cells, the paper's A_th = 0.3: crowded further than the quick protocol; without
    # T2 every seed 1-4 stopped with a crushed cell (steps 23,800-26,100)
    _check_crowded(crowded(seed, 100, A_th=0.3))


def test_crowded_no_feedback_without_t2_stops_with_a_crushed_cell():
    with pytest.raises(em.SimulationError, match=r"cell id \d+ has area .*mechanics.t2_area"):
        crowded(4, 100, A_th=0.3, t2_area=0.0)


@pytest.mark.skipif(os.environ.get("EPIMODEL_SLOW") != "1",
                    reason="10 runs of 400 -> ~1,300 cells (~5 min on a quiet machine); opt in with "
                           "EPIMODEL_SLOW=1 pytest tests/test_figure1.py -k ten_seeds")
def test_crowded_no_feedback_400_cells_ten_seeds():
    # the acceptance run: 400 cells, seeds 1-10 (seed 3 stopped before T2)
    rows = [crowded_400(seed) for seed in range(1, 11)]
    for r in rows:
        print(r)
    for r in rows:
        _check_crowded(r)
