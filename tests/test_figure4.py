"""``epitool figure 4 --quick`` (the paper's Figure 4 b-d, SI T7-T8) end to end: the numbers
it prints and writes against epimodel.theory."""

from __future__ import annotations

import contextlib
import io
import json
import time

import numpy as np
import pandas as pd
import pytest

import epimodel as em
import epimodel.theory as th
from epitool.cli import main


@pytest.fixture(scope="module")
def fig4(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig4")
    # compile (or load) the MCFL-I stepper first: the time limit is for the figure's work
    em.simulate(em.Scene.from_dict({"tissue": {"cells": 16, "initial": "hexagonal"},
                                    "run": {"steps": 2}, "record": {"every": 2},
                                    "effects": {"mcfl1": {"tau_A": 1.0, "tau_P": 1.0}}}))
    buf = io.StringIO()
    t0, c0 = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(buf):
        rc = main(["figure", "4", "--out", str(out), "--quick", "--workers", "0"])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    printed = {}
    for line in buf.getvalue().splitlines():
        assert line.startswith("epitool figure 4: ")
        k, v = line[len("epitool figure 4: "):].split(": ", 1)
        printed[k] = v
    return {"rc": rc, "out": out, "wall": wall, "cpu": cpu, "printed": printed,
            "record": json.loads((out / "figure.json").read_text()),
            "states": pd.read_parquet(out / "ground_states.parquet")}


def test_runs_quickly_and_writes_every_panel(fig4):
    assert fig4["rc"] == 0
    # serial (--workers 0): all the work is this process's. CPU <= 60 s (the limit,
    # ~18 s measured); wall <= 120 s (the lead's limit; 50 s measured at load average 8 on
    # the 2-core test machine)
    assert fig4["cpu"] <= 60.0, fig4["cpu"]
    assert fig4["wall"] <= 120.0, fig4["wall"]
    for name in ("T7_phase_diagram", "T7_phase_diagram_mech", "T8_moduli", "fig4b_pressure",
                 "fig4c_classes", "fig4d_G_at_nJ"):
        data = (fig4["out"] / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    for t in ("ground_states", "phase_diagram", "moduli", "simulated_moduli", "G_at_nJ"):
        assert len(pd.read_parquet(fig4["out"] / f"{t}.parquet")) > 0
    assert (fig4["out"] / "sweep" / "sweep.parquet").exists()


def test_printed_theory_numbers(fig4):
    p, rec = fig4["printed"], fig4["record"]
    assert float(p["Ahat_star"]) == th.critical_ahat()
    for k in ("G", "M", "B"):
        assert rec[f"marker_{k}"] == pytest.approx(list(th.zero_line_tip(k)), rel=1e-12)
    for h, v in rec["n_R"].items():
        assert v == float(th.rigidity_density(float(h)))
        assert rec["n_J"][h] == float(th.jamming_density(float(h)))
    worst = rec["simulated_moduli_worst_relative"]
    assert max(worst.values()) < 1e-6
    assert int(p["points"]) == 12 and rec["points_done"] + rec["points_failed"] == 12


def test_hexagonal_ground_states_follow_n_R_not_n_J(fig4):
    s = fig4["states"]
    hexa = s[(s.initial == "hexagonal") & (s.status == "done")]
    assert len(hexa) == 6
    assert (hexa.state == hexa.theory_n_R).all(), hexa[["density", "Ahat", "state", "perimeter_energy"]]
    # n_J < n = 1.23 < n_R at Ahat = 0.9: the paper's line says rigid, the tissue is floppy
    w = hexa[(hexa.density == 1.23) & (hexa.Ahat == 0.9)].iloc[0]
    assert w.n_J < 1.23 < w.n_R and w.theory_n_J == "rigid" and w.state == "floppy"
    assert w.perimeter_energy < 1e-8
    # rigid and floppy are far apart in the perimeter energy (threshold 1e-4 per cell)
    assert hexa[hexa.state == "rigid"].perimeter_energy.min() > 1e-2
    assert hexa[hexa.state == "floppy"].perimeter_energy.max() < 1e-8
    assert int(fig4["printed"]["agree_n_R"]) >= 6


def test_contractile_instability_where_m_mech_is_negative(fig4):
    """Hexagonal IC: the tissue splits into large and small cells (area CV > 0.1, large
    pressure fluctuations) exactly where the simulator's M_mech < 0 (region 4 with B_mech),
    also where the SI's M > 0 calls it a solid; elsewhere the areas stay equal (the 36-cell
    quick crystals relax defect-free; in the 100-cell full run the rigid states keep area
    heterogeneity from their defects and the instability shows as crushed cells:
    docs/theory.md)."""
    s = fig4["states"]
    hexa = s[(s.initial == "hexagonal") & (s.status == "done")]
    unstable = hexa.region_mech == 4
    assert unstable.any() and (hexa.region_T7[unstable] == 1).any()
    assert (hexa.area_cv[unstable] > 0.1).all()
    assert (hexa.pressure_fluctuation[unstable] > 0.1).all()
    assert (hexa.area_cv[~unstable] < 1e-3).all()
    # a failed run (a crushed cell) only where the contractile instability is predicted
    failed = s[s.status != "done"]
    assert (failed.region_mech == 4).all() and failed.error.str.contains("area").all()


def test_voronoi_floppy_below_n_J(fig4):
    s = fig4["states"]
    vor = s[(s.initial == "voronoi") & (s.status == "done")]
    low = vor[vor.density < vor.n_J]
    assert len(low) == 2 and (low.state == "floppy").all()
    assert np.all(vor[vor.density > vor.n_R].state == "rigid")
