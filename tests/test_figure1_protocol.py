"""``epitool figure 1`` (model/figures/fig1.py): the paper's Figure 1 cases at its protocol.

The quick mode runs the three cases at 40 cells for 300 time units; the tests check the
analysis against independent computations (the growth fit on an exact curve, the MSD
exponent refitted from the written lag table, the windowed cell reader against the whole
table) and the bookkeeping the protocol promises."""

import json

import numpy as np
import pandas as pd
import pytest

from epimodel.figures import fig1


def test_growth_fit_recovers_an_exact_saturating_curve():
    t = np.linspace(0, 3000, 301)
    n = 400 + 3600 * (1 - np.exp(-0.0012 * t))
    g = fig1.fit_growth(t, n)
    assert g["N0"] == pytest.approx(400, rel=1e-6)
    assert g["A"] == pytest.approx(3600, rel=1e-6)
    assert g["k"] == pytest.approx(0.0012, rel=1e-6)
    assert g["t95"] == pytest.approx(np.log(20) / 0.0012, rel=1e-6)
    assert np.isnan(fig1.fit_growth(t, np.full_like(t, 400.0))["k"])   # no growth: no fit


def test_lag_windows_and_overlap_length_are_the_stated_protocol():
    # fixed before any full run was looked at: [1/D_r, 10/D_r] for D_r = 0.5, the decade
    # above it, and the paper's a = 0.1 for simulations
    assert fig1.LAG_WINDOWS == ((2.0, 20.0), (5.0, 50.0))
    assert fig1.Q_A == 0.1
    full = fig1.PROTOCOL[False]
    assert full["cells"] >= 400 and len(full["seeds"]) >= 3
    for case in fig1.CASES:
        text = fig1.scene_text(case, 400, 1000, 200)
        assert "t_stop" not in text
        if case != "b":
            assert "r = 5e-5" in text and "c_th = 25.0" in text and "A_th = 0.3" in text


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig1")
    res = fig1.run(out, quick=True, workers=0)
    return out, res


def test_quick_figure_runs_every_case_and_records_it(quick):
    out, res = quick
    runs = pd.read_parquet(out / "runs.parquet")
    assert sorted(runs["case"]) == ["a", "b", "c"]
    assert (runs["status"] == "done").all(), runs[["case", "error"]]
    b = runs.set_index("case").loc["b"]
    assert b["n_end"] == b["n_start"] == 40 and b["on_plateau"]
    for case in ("a", "c"):
        r = runs.set_index("case").loc[case]
        assert r["n_end"] > r["n_start"] == 40
        # 300 time units are far from the plateau (t95 ~ 2500 at the paper's rate)
        assert not r["on_plateau"]
    assert json.loads((out / "figure.json").read_text())["summary"]["b"]["done"] == 1
    for f in res["files"].values():
        assert (out / f).stat().st_size > 10_000


def test_quick_exponents_and_q_follow_from_the_written_lag_tables(quick):
    out, _ = quick
    runs = pd.read_parquet(out / "runs.parquet").set_index("case")
    lags = pd.read_parquet(out / "msd.parquet")
    for case in fig1.CASES:
        m = lags[lags["case"] == case]
        for lo, hi in fig1.LAG_WINDOWS:
            sel = m[(m.lag_time >= lo - 1e-9) & (m.lag_time <= hi + 1e-9)]
            slope = np.polyfit(np.log(sel.lag_time), np.log(sel.msd), 1)[0]
            assert runs.loc[case, f"exponent_{lo:g}_{hi:g}"] == pytest.approx(slope, rel=1e-12)
        assert 0 <= runs.loc[case, "q_20"] <= 1 and 0 <= runs.loc[case, "q_50"] <= 1
        # Q is non-increasing from its first lag to lag 50 within sampling noise
        assert m[m.lag_time <= 50].q.iloc[-1] <= m.q.iloc[0] + 1e-12


def test_windowed_cell_reader_gives_the_late_rows_of_the_whole_table(quick):
    import epimodel as em
    from epitool.dynamics import lag_statistics

    out, _ = quick
    table = pd.read_parquet(out / "sweep_c" / "sweep.parquet")
    traj = em.Trajectory(out / "sweep_c" / table["path"].iloc[0])
    full = traj.cells
    first = int(traj.frames.frame[traj.frames.time >= 200 - 1e-9].iloc[0])
    late = traj.read_cells(first, columns=["x_unwrapped", "y_unwrapped"])
    ref = full[full.frame >= first][late.columns].reset_index(drop=True)
    pd.testing.assert_frame_equal(late, ref)
    # and the figure's lag table is epitool's lag_statistics of those tracks
    tracks = ref.rename(columns={"cell_id": "track_id", "x_unwrapped": "x", "y_unwrapped": "y"})
    want = lag_statistics(tracks[["frame", "track_id", "y", "x"]], a=fig1.Q_A,
                          frame_interval=traj.scene.record.every * traj.scene.run.dt)
    got = fig1.lag_table(traj, 200.0)
    pd.testing.assert_frame_equal(got, want)
