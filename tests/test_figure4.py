"""``epitool figure 4 --quick`` (the paper's Figure 4 b-e, SI T7-T9) end to end: the numbers
it prints and writes against epimodel.theory, and the MCFL-II (4e) and motility (T9) panels
against runs without the extra effect."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pandas as pd
import pytest

import epimodel as em
import epimodel.theory as th
from epimodel.feedback import mcfl1_targets
from epimodel.figures import fig4 as F4
from epitool.cli import main

try:
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib


@pytest.fixture(scope="module")
def fig4(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig4")
    # compile (or load) the steppers the figure uses first (the MCFL-I stepper, and those
    # with MCFL-II and with the coupled motility of 4e, T9)
    for extra in ({}, {"mcfl2": {}}, {"motility_mcfl1": {}}):
        em.simulate(em.Scene.from_dict({"tissue": {"cells": 16, "initial": "hexagonal"},
                                        "run": {"steps": 2}, "record": {"every": 2},
                                        "effects": {"mcfl1": {"tau_A": 1.0, "tau_P": 1.0},
                                                    **extra}}))
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["figure", "4", "--out", str(out), "--quick", "--workers", "0"])
    printed = {}
    for line in buf.getvalue().splitlines():
        assert line.startswith("epitool figure 4: ")
        k, v = line[len("epitool figure 4: "):].split(": ", 1)
        printed[k] = v
    return {"rc": rc, "out": out, "printed": printed,
            "record": json.loads((out / "figure.json").read_text()),
            "states": pd.read_parquet(out / "ground_states.parquet"),
            "e": pd.read_parquet(out / "fig4e_mcfl2.parquet"),
            "t9": pd.read_parquet(out / "T9_motility.parquet")}


def test_runs_quickly_and_writes_every_panel(fig4):
    assert fig4["rc"] == 0
    # the quick mode's time (the limit: 120 s) is benchmarks/bench_figures.py's, not
    # a test's: a loaded machine would fail a timed test for reasons that are not the code's
    for name in ("T7_phase_diagram", "T7_phase_diagram_mech", "T8_moduli", "fig4b_pressure",
                 "fig4c_classes", "fig4d_G_at_nJ", "fig4e_mcfl2", "T9_motility"):
        data = (fig4["out"] / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    for t in ("ground_states", "phase_diagram", "moduli", "simulated_moduli", "G_at_nJ",
              "fig4e_mcfl2", "T9_motility"):
        assert len(pd.read_parquet(fig4["out"] / f"{t}.parquet")) > 0
    assert (fig4["out"] / "sweep" / "sweep.parquet").exists()
    # 4e and T9 ran on the sweep engine too
    assert (fig4["out"] / "sweep_4e" / "sweep.parquet").exists()
    assert (fig4["out"] / "sweep_T9" / "Ahat_0.9" / "sweep.parquet").exists()
    rec = fig4["record"]
    assert rec["protocol"]["4e"] == F4.FIG4E[True] and rec["protocol"]["T9"]["v0"] == F4.T9[True]["v0"]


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


# ---- Figure 4e: MCFL-II at Ahat = 0.9 above n_J -----------------------------------------

def test_4e_protocol_and_grid(fig4):
    e, p = fig4["e"], F4.FIG4E[True]
    assert len(e) == len(p["density"]) * len(p["alpha"]) * len(p["seeds"]) == 2
    assert (e.status == "done").all(), e.error.tolist()
    assert set(e.alpha) == {0.0, 2.25} and (e.Ahat == 0.9).all()
    # the whole quick range lies above n_J(0.9) = 1.146, inside the G < 0 window (< n_R)
    assert (e.density > th.jamming_density(0.9)).all() and (e.density < th.rigidity_density(0.9)).all()
    assert (e.t_end == p["steps"] * 0.01).all() and (e.window_frames == 11).all()
    sc = tomllib.loads((fig4["out"] / "fig4e_scene.toml").read_text())
    assert sc["effects"]["mcfl1"]["tau_A"] == sc["effects"]["mcfl1"]["tau_P"] == 120.0
    assert sc["effects"]["mcfl2"] == {"alpha": 2.25, "beta": 2.88, "tau_D": 120.0}
    assert list(sc["effects"]) == ["mcfl1", "mcfl2"]


def test_4e_mcfl2_off_is_mcfl1_bit_for_bit(fig4):
    """The alpha = 0 point (ERK decoupled) against the same scene without [effects.mcfl2],
    run here: every recorded cell quantity identical."""
    e = fig4["e"]
    row = e[e.alpha == 0.0].iloc[0]
    folder = fig4["out"] / "sweep_4e" / row.path
    d = tomllib.loads((folder / "scene.toml").read_text())
    assert d["effects"]["mcfl2"]["alpha"] == 0.0
    del d["effects"]["mcfl2"]
    ref = em.simulate(em.Scene.from_dict(d)).cells
    got = em.Trajectory(folder).cells
    assert len(ref) == len(got) > 0
    for col in ("x", "y", "area", "perimeter", "pressure", "A0", "P0", "asphericity"):
        assert np.array_equal(ref[col].to_numpy(), got[col].to_numpy()), col


def test_4e_mcfl2_anomalous_shape_and_pressure_fluctuations(fig4):
    e = fig4["e"].set_index("alpha")
    one, two = e.loc[0.0], e.loc[2.25]
    # the sweep's summary (frame pressure_std of the simulator) = recomputed from the cells
    for r in (one, two):
        assert r.pressure_std_cells == pytest.approx(r.pressure_fluctuation, rel=1e-9)
    # measured at n = 1.2 (36 cells, t = 200-400): pressure fluctuation 9.4e-5 -> 9.0e-3,
    # shape-index spread 4.5e-4 -> 0.157, area CV 3e-5 -> 0.17; mean asphericity 0.269 ->
    # 0.214 and mean shape index 3.975 -> 3.855 (MCFL-II rounds the cells on average)
    assert two.pressure_fluctuation > 30 * one.pressure_fluctuation
    assert two.shape_index_std > 100 * one.shape_index_std
    assert two.area_cv > 0.05 > 1e-3 > one.area_cv
    assert two.asphericity < one.asphericity and two.mean_shape_index < one.mean_shape_index
    # the MCFL-I tissue is floppy here (P = P0), as n < n_R predicts; A0 moves from the
    # MCFL-I value towards the uniform MCFL-II steady state (D relaxes over tau_D / k ~ 230)
    assert one.perimeter_energy < 1e-6
    st = th.mcfl2_steady_state(1.2, 0.9)
    a0_one = float(mcfl1_targets(1 / 1.2, 0.9)[0])
    assert one.A0_mean == pytest.approx(a0_one, rel=1e-2)
    assert float(st.A0) < two.A0_mean < one.A0_mean


# ---- SI T9: pressure fluctuations with motility -------------------------------------------

def test_t9_without_motility_is_figure_4b(fig4):
    """v0 = 0 reproduces the 4b (MCFL-I, hexagonal IC) point of the same n, Ahat, seeds."""
    m, s = fig4["t9"], fig4["states"]
    assert (m.status == "done").all(), m.error.tolist()
    zero = m[m.v0 == 0.0]
    assert len(zero) == 2
    for r in zero.itertuples():
        b = s[(s.initial == "hexagonal") & (s.density == r.density) & (s.Ahat == r.Ahat)].iloc[0]
        assert r.pressure_fluctuation == b.pressure_fluctuation
        assert r.mean_shape_index == b.mean_shape_index


def test_t9_pressure_fluctuations_grow_with_motility(fig4):
    m = fig4["t9"]
    for n, g in m.groupby("density"):
        g = g.sort_values("v0")
        pf = g.pressure_fluctuation.to_numpy()
        assert np.all(np.diff(pf) > 0), (n, pf)
        assert pf[1] > 1e-3  # v0 = 0.03: 0.016 (n = 0.75), 0.013 (n = 1.23)
    # the relaxed floppy state without motility: 8.4e-8 (frame average over t = 30-60)
    assert m[(m.v0 == 0) & (m.density == 0.75)].pressure_fluctuation.iloc[0] < 1e-6


def test_t9_exact_hexagon_has_no_pressure_fluctuation_without_motility():
    """The regular honeycomb (noise 0) is a stationary state: every cell the same pressure
    to rounding, at any density; the coupled motility makes the pressures differ, more for
    a larger v0."""
    sc = tomllib.loads(F4._scene_text(36, 2000, 500, 0.9, extra=F4.MOTILITY_SCENE.format(Dr=0.5)))
    sc["tissue"]["noise"] = 0.0
    out = {}
    for n in (0.75, 1.23):
        for v0 in (0.0, 0.03, 0.1):
            sc["tissue"]["density"] = n
            sc["effects"]["motility_mcfl1"]["v0"] = v0
            fr = em.simulate(em.Scene.from_dict(sc)).frames
            out[n, v0] = float(fr.pressure_std.max())
    for n in (0.75, 1.23):
        assert out[n, 0.0] < 1e-12, out
        assert 1e-4 < out[n, 0.03] < out[n, 0.1], out
