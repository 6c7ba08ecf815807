"""``epitool figure 6 --quick`` (the paper's Figure 6 g-l, e; SI S51) end to end: the files
it writes and its numbers against references computed here independently -- the ERK
ODE's limit-cycle period and the Brusselator's linear stability (SciPy, written in this
file), 1/A of the simulation's own cell table (rendering check)."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import solve_ivp

import epimodel as em
from epimodel.figures import fig6 as F6
from epitool.cli import main

# the calibrated Brusselator (epimodel.feedback.Mcfl2 defaults) and S51's coupling
A_, B_, C_, D0_, BETA = 1.12088, 3.0, 1.0, 0.1, 2.88


def _fixed_point(D):
    # M = a - D E from dM + dE = 0; E solves c D^2 E^3 - 2 a c D E^2 + (a^2 c + D (b+1)) E - a b = 0
    r = np.roots([C_ * D * D, -2 * A_ * C_ * D, A_ * A_ * C_ + D * (B_ + 1), -A_ * B_])
    E = min(x.real for x in r if abs(x.imag) < 1e-9 and 0 < x.real < A_ / D)
    return A_ - D * E, E


def _jacobian(D):
    M, E = _fixed_point(D)
    return np.array([[-(B_ + 1) + 2 * C_ * M * E, C_ * M * M], [B_ - 2 * C_ * M * E, -C_ * M * M - D]])


def _limit_cycle_period(D):
    """Period of E(t) from its peak times (parabolic refinement) of an LSODA solution: a
    different integrator and readout than epimodel.figures.fig6.ode_period."""
    M, E = _fixed_point(D)

    def f(t, y):
        q = C_ * y[0] ** 2 * y[1]
        return [A_ - (B_ + 1) * y[0] + q, B_ * y[0] - q - D * y[1]]

    h = 0.01
    t = np.arange(0.0, 300.0, h)
    s = solve_ivp(f, (0, 300.0), [M * 1.1, E], method="LSODA", rtol=1e-10, atol=1e-12, t_eval=t)
    keep = t > 100
    e, tt = s.y[1][keep], t[keep]
    pk = np.flatnonzero((e[1:-1] > e[:-2]) & (e[1:-1] >= e[2:])) + 1
    y0, y1, y2 = e[pk - 1], e[pk], e[pk + 1]
    tp = tt[pk] + 0.5 * h * (y0 - y2) / (y0 - 2 * y1 + y2)
    return float(np.diff(tp).mean())


@pytest.fixture(scope="module")
def fig6(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig6")
    # compile (or load) the steppers first: those the figure uses (Euler
    # without division: single, density; Heun with division: the crowding run)
    for method, extra in (("euler", {}), ("heun", {"division": {"every": 100}})):
        em.simulate(em.Scene.from_dict({
            "tissue": {"cells": 16, "initial": "hexagonal"}, "run": {"steps": 2, "method": method},
            "record": {"every": 2},
            "effects": {"mcfl1": {}, "mcfl2": {}, "motility_mcfl1": {}, **extra}}))
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["figure", "6", "--out", str(out), "--quick", "--workers", "0"])
    return {"rc": rc, "out": out, "printed": buf.getvalue(),
            "record": json.loads((out / "figure.json").read_text()),
            "cells": pd.read_parquet(out / "single_cells.parquet"),
            "density": pd.read_parquet(out / "density.parquet"),
            "time": pd.read_parquet(out / "time_course.parquet"),
            "death": pd.read_parquet(out / "death_ode.parquet")}


def test_files_protocol_and_time(fig6):
    assert fig6["rc"] == 0
    # the quick mode's time (the limit: 120 s wall) is measured by
    # benchmarks/bench_figures.py, not asserted here (a timed test fails on a loaded machine)
    for name in ("fig6g_single", "fig6_death_ode", "fig6hi_density", "fig6e_power", "fig6jkl_time"):
        data = (fig6["out"] / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    for t in ("single_cells", "single_tiles", "density", "density_tiles", "time_course", "death_ode"):
        assert len(pd.read_parquet(fig6["out"] / f"{t}.parquet")) > 0
    for s in ("single", "density", "division"):
        assert (fig6["out"] / f"sweep_{s}" / "sweep.parquet").exists()
    rec = fig6["record"]
    assert rec["protocol"] == json.loads(json.dumps(F6.PROTOCOL[True]))
    assert rec["calibration"] == {"minutes_per_unit": 2.0, "target_period": 9.0}
    assert "epitool figure 6: single:" in fig6["printed"]


def test_rendered_inv_area_is_the_simulated_one(fig6):
    for n, c in fig6["record"]["single"].items():
        # the tracked cells' mean inv_area over their pixels is 1/A of the simulation exactly;
        # the pixel-count area within rendering accuracy (8 px per unit, ~100 px per cell)
        assert c["inv_area_max_rel_error"] < 1e-12
        assert c["pixel_area_mean_abs_rel_error"] < 0.05
        assert c["pixel_area_max_rel_error"] < 0.2
        assert c["n_cells"] == 36  # every cell tracked through the whole window


def test_uncompressed_cell_period_is_the_calibrated_one(fig6):
    """n = 1 (mean area 1, D ~ D0): the tracked cells' 1/A period is 9 +- 0.5 time units
    (18 min) and matches the ERK limit cycle at each cell's own degrader level."""
    c = fig6["cells"]
    one = c[c.density == 1.0]
    T_ref = _limit_cycle_period(D0_)
    assert T_ref == pytest.approx(9.0, abs=0.02)  # the calibration, independently
    med = float(one.dominant_period.median())
    assert abs(med - 9.0) < 0.5, med
    # the figure's per-cell ODE reference against this file's integration
    d = float(one.D_mean.median())
    assert float(one.ode_period.median()) == pytest.approx(_limit_cycle_period(d), rel=2e-3)
    assert abs(med / _limit_cycle_period(d) - 1) < 0.05
    # most cells: a significant (AR(1), 95 %) ridge in the 4-20 band
    assert float(one.significant_fraction.median()) > 0.8


def test_hopf_point_and_oscillation_death_of_one_cell(fig6):
    """The fixed-area ODE: the Hopf area from the trace of the Jacobian (computed here) and
    a vanishing late amplitude below it."""
    from scipy.optimize import brentq

    hopf = brentq(lambda A: np.trace(_jacobian(D0_ / (1 + BETA * (A - 1)))), 0.7, 1.0)
    rec = fig6["record"]
    assert rec["hopf_area"] == pytest.approx(hopf, rel=1e-8)
    assert np.trace(_jacobian(D0_)) > 0  # A = 1: unstable focus, limit cycle
    d = fig6["death"].set_index("area")
    assert d.loc[1.0, "E_late_amplitude"] > 1.0
    assert d.loc[0.85, "E_late_amplitude"] < 0.02  # 0.85 < hopf: decaying
    # the linear period at D0 (2 pi / Im lambda) from this file's Jacobian
    lam = np.linalg.eigvals(_jacobian(D0_))
    assert rec["linear_period_at_D0"] == pytest.approx(2 * np.pi / abs(lam.imag).max(), rel=1e-9)


def test_compressed_cells_erk_is_damped(fig6):
    """n = 1.5 (A = 0.67 < the Hopf area): the degrader is above the Hopf level and the
    simulated ERK amplitude is far below the uncompressed one (the measured 1/A: see
    docs/figure6.md -- the motility keeps the areas fluctuating)."""
    s = fig6["record"]["single"]
    from scipy.optimize import brentq

    D_hopf = brentq(lambda D: np.trace(_jacobian(D)), D0_, 0.5)
    assert s["1.5"]["D_mean_median"] > D_hopf
    assert s["1.5"]["sim_E_amplitude_median"] < 0.3 * s["1"]["sim_E_amplitude_median"]
    c = fig6["cells"]
    # no limit cycle at the compressed cells' D: the figure's ODE reference is NaN there
    assert c[c.density == 1.5].ode_period.isna().all()


def test_density_sweep_and_time_course_tables(fig6):
    d = fig6["density"]
    assert (d.status == "done").all(), d.error.tolist()
    assert set(d.density) == set(F6.PROTOCOL[True]["density"]["density"])
    assert ((d.oscillating_fraction >= 0) & (d.oscillating_fraction <= 1)).all()
    # the simulated ERK amplitude (truth) falls past the Hopf density 1/0.9116 = 1.097
    lo, hi = d[d.density == 1.0].iloc[0], d[d.density == 1.6].iloc[0]
    assert hi.sim_E_amplitude_median < lo.sim_E_amplitude_median
    t = fig6["time"]
    assert {"period_median", "period_q1", "period_q3", "amplitude_median", "power_median",
            "density"} <= set(t.columns)
    div = fig6["record"]["division"]["1"]
    assert div["status"] == "done" and div["n_cells_end"] > div["n_cells_start"]
    assert div["divisions"] > 0


def test_integrator_rule():
    """Heun at dt = 0.005 for the division run and densities >= heun_from (where Euler at
    0.01 diverged in the first full run), Euler at 0.01 elsewhere."""
    for quick in (True, False):
        P = F6.PROTOCOL[quick]
        assert F6.integration(P["division"]) == ("heun", 0.005)
        assert F6.integration(P["density"], 2.0) == ("heun", 0.005)
        assert F6.integration(P["density"], 1.75) == ("euler", 0.01)
        assert F6.integration(P["single"], 1.5) == ("euler", 0.01)
    assert F6.integration(F6.PROTOCOL[False]["density"], 2.5)[0] == "heun"


def test_erk_periods_of_known_signals():
    t = np.arange(0.0, 200.0, 0.25)
    E = np.column_stack([np.sin(2 * np.pi * t / 9.0) + 2.0, 1.0 + 0.5 * np.cos(2 * np.pi * t / 7.3),
                         np.full(t.size, 3.0)])
    p = F6.erk_periods(t, E)
    assert p[0] == pytest.approx(9.0, rel=1e-3)
    assert p[1] == pytest.approx(7.3, rel=1e-3)
    assert np.isnan(p[2])  # flat: no oscillation


def test_quick_division_run_is_heun_and_gives_the_jkl_tables(fig6):
    """The crowding run with division (Fig. 6j-l) runs with Heun at dt = 0.005 (frames and
    division checks at the same model times as the Euler runs), does not diverge, and gives
    the amplitude, period and period-spread time courses over the whole window."""
    import tomllib

    out = fig6["out"]
    sc = tomllib.loads((out / "division_scene.toml").read_text())
    p = F6.PROTOCOL[True]["division"]
    assert sc["run"]["method"] == "heun" and sc["run"]["dt"] == 0.005
    assert sc["run"]["steps"] * sc["run"]["dt"] == pytest.approx(p["settle"] + p["window"])
    assert sc["record"]["every"] * sc["run"]["dt"] == pytest.approx(p["every"] * F6.DT)  # 1.5 units
    assert sc["effects"]["division"]["every"] * sc["run"]["dt"] == pytest.approx(1.0)
    sw = pd.read_parquet(out / "sweep_division" / "sweep.parquet")
    assert (sw.status == "done").all(), sw.error.tolist()
    div = fig6["record"]["division"]["1"]
    assert div["status"] == "done"
    # crowding: the density at least doubles from n0 = 0.8 within the 8-h window
    assert div["density_start"] == pytest.approx(0.8, abs=0.05)
    assert div["density_end"] > 1.6
    t = fig6["time"]
    cols = ["amplitude_median", "amplitude_q1", "amplitude_q3", "period_median", "period_q1",
            "period_q3", "power_median", "density", "time_since_start"]
    assert np.isfinite(t[cols].to_numpy()).all()
    assert (t.period_q1 <= t.period_median).all() and (t.period_median <= t.period_q3).all()
    # the windows cover the analysed window (frames every 1.5 units, windows of 20 frames)
    span = t.time_since_start.max() - t.time_since_start.min()
    assert span > 0.8 * p["window"] - p["time_window"] * 1.5
    for k in ("amplitude_early", "amplitude_late", "period_early", "period_late",
              "period_iqr_early", "period_iqr_late"):
        assert np.isfinite(div[k]) and div[k] > 0, k


def test_late_erk_reference_and_stability_margin(fig6):
    """The density table's end-of-run ERK numbers against a pivot of the simulation's own
    cell table, and D dt well below the explicit steppers' limit 2 in every quick run."""
    d = fig6["density"].set_index("density")
    sw = pd.read_parquet(fig6["out"] / "sweep_density" / "sweep.parquet")
    for n in (1.0, 1.6):
        path = sw[sw["tissue.density"] == n].path.iloc[0]
        traj = em.Trajectory(fig6["out"] / "sweep_density" / path)
        t = traj.frames.set_index("frame").time
        E = traj.cells.pivot(index="frame", columns="cell_id", values="E")
        E = E[t.loc[E.index].to_numpy() >= t.max() - 100.0 - 1e-9]
        assert d.loc[n, "sim_E_late_amplitude_median"] == pytest.approx(
            float(np.median(E.max() - E.min())), rel=1e-12)
    # ERK keeps its limit cycle at n = 1 and is damped past the Hopf density (1.097)
    assert d.loc[1.0, "sim_E_late_amplitude_median"] > 1.0
    assert d.loc[1.6, "sim_E_late_amplitude_median"] < 0.3 * d.loc[1.0, "sim_E_late_amplitude_median"]
    assert (d.sim_D_max_end_x_dt < 0.5).all()
    assert fig6["record"]["division"]["1"]["sim_D_max_end_x_dt"] < 0.5
