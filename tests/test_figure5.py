"""``epitool figure 5 --quick`` (the paper's Figure 5, SI Fig. 10, SI T10-T13) end to end:
its files, its run time, and its numbers against references computed here independently
from the simulation's exact geometry -- polygon second moments (ellipse asphericity),
Moran's I in NumPy on the exact 1/A and exact contacts, the simulator's own pressures and
polygon counts -- plus the n_G definition on synthetic exponent sequences."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pandas as pd
import pytest

import epimodel as em
from epimodel.figures import fig5 as F5
from epimodel.render import true_contacts
from epitool.cli import main

HEXAGON_Q = float(np.sqrt(8 * np.sqrt(3)))   # shape index of a regular hexagon, 3.7224


@pytest.fixture(scope="module")
def fig5(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig5")
    # compile (or load) the steppers the figure uses first
    for eff in ({"mcfl1": {}, "motility_mcfl1": {}, "division": {"every": 100}},
                {"mcfl1": {"tau_A": 1.0, "tau_P": 1.0}}):
        em.simulate(em.Scene.from_dict({"tissue": {"cells": 16, "initial": "hexagonal"},
                                        "run": {"steps": 2}, "record": {"every": 2},
                                        "effects": eff}))
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["figure", "5", "--out", str(out), "--quick", "--workers", "0"])
    read = {name: pd.read_parquet(out / f"{name}.parquet") for name in (
        "runs", "frames", "bins", "windows", "n_G", "late_dynamics", "ageing",
        "structure_factor", "moran", "velocity_snapshots", "quasistatic")}
    return {"rc": rc, "out": out, "printed": buf.getvalue(),
            "record": json.loads((out / "figure.json").read_text()), **read}


def _traj(fig5, Ahat, r, seed=1):
    runs = pd.read_parquet(fig5["out"] / f"sweep_division_Ahat_{Ahat:g}" / "sweep.parquet")
    row = runs[np.isclose(runs["effects.division.r"], r) & (runs["run.seed"] == seed)].iloc[0]
    return em.Trajectory(fig5["out"] / f"sweep_division_Ahat_{Ahat:g}" / row.path)


def test_runs_quickly_and_writes_every_panel(fig5):
    assert fig5["rc"] == 0
    # the quick mode's time (the limit: 120 s wall) is measured by
    # benchmarks/bench_figures.py, not asserted here: CPU time too grows on a loaded machine
    # (69 s against 31 s idle, seen in a suite run next to two figure runs)
    rec = fig5["record"]
    for key in ("5ab", "SI10", "T10", "5gh", "5de", "5f", "3cd", "5i"):
        assert (fig5["out"] / rec["files"][key]).stat().st_size > 10_000
    assert "epitool figure 5: n_G:" in fig5["printed"]
    p = F5.PROTOCOL[True]["division"]
    runs = fig5["runs"]
    assert len(runs) == len(p["r"]) * len(p["seeds"]) + len(p["other_Ahat"])
    # no run stops on a crushed cell (T2 extrusion on); T2 counts are recorded
    assert (runs.status == "done").all() and rec["runs_failed"] == 0
    assert rec["t2_total"] == int(runs.t2.sum()) >= 0
    # crowding: every run ends at least 4x denser than it started
    assert (runs.density_end >= 4 * p["n0"]).all(), runs.density_end.tolist()


def test_pressure_fluctuation_is_the_simulators_and_finite(fig5):
    fr = fig5["frames"]
    traj = _traj(fig5, 1.5, 1e-3)
    f = fr[(fr.Ahat == 1.5) & np.isclose(fr.r, 1e-3)]
    # the simulator's own per-frame pressure std (model/simulate.py), and a NumPy twin
    np.testing.assert_allclose(f.pressure_fluctuation.to_numpy(), traj.frames.pressure_std.to_numpy(),
                               rtol=1e-9)
    c = traj.cells
    twin = np.array([np.std(c.pressure[c.frame == k].to_numpy()) for k in traj.frames.frame])
    np.testing.assert_allclose(f.pressure_fluctuation.to_numpy(), twin, rtol=1e-12)
    b = fig5["bins"]
    for col in ("pressure_fluctuation", "asphericity_model", "asphericity_image", "shape_index_image"):
        assert np.isfinite(b[col]).all() and (b[col] > 0).all(), col
    assert (b.asphericity_image < 1).all() and (b.asphericity_model < 1).all()


def _ellipse_kappa(poly):
    """S58 asphericity (a - b) / (a + b), semi-axes from the exact second area moments of
    the polygon (Green's theorem), not from pixels."""
    p = np.asarray(poly, float)
    x, y = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    A = c.sum() / 2
    cx, cy = ((x + x1) * c).sum() / (6 * A), ((y + y1) * c).sum() / (6 * A)
    xx = ((x * x + x * x1 + x1 * x1) * c).sum() / (12 * A) - cx * cx
    yy = ((y * y + y * y1 + y1 * y1) * c).sum() / (12 * A) - cy * cy
    xy = ((x * y1 + 2 * x * y + 2 * x1 * y1 + x1 * y) * c).sum() / (24 * A) - cx * cy
    lo, hi = np.linalg.eigvalsh(np.array([[xx, xy], [xy, yy]]))
    a, b = np.sqrt(hi), np.sqrt(max(lo, 0.0))
    return (a - b) / (a + b)


def test_image_asphericity_matches_the_exact_polygons(fig5):
    fr = fig5["frames"]
    for r in (2e-4, 1e-3):
        traj = _traj(fig5, 1.5, r)
        f = fr[(fr.Ahat == 1.5) & np.isclose(fr.r, r)].reset_index(drop=True)
        for k in (0, len(f) // 4, len(f) // 2, len(f) - 1):
            ids, polys = traj.polygons(int(traj.frames.frame.iloc[k]))
            ref = float(np.mean([_ellipse_kappa(p) for p in polys]))
            # measured 0.0005-0.010 apart (pixelisation of 27-px cells at n = 4.4, 12 px/unit)
            assert abs(f.asphericity_image[k] - ref) <= 0.015, (r, k, f.asphericity_image[k], ref)


def test_quasistatic_reference(fig5):
    q = fig5["quasistatic"]
    assert (q.status == "done").all()
    assert np.isfinite(q.pressure_std_cells).all() and np.isfinite(q.asphericity_image).all()
    # n = 1, Ahat = 1.5: the hexagonal start relaxes to (nearly) regular hexagons
    one = q[np.isclose(q.density, 1.0)].iloc[0]
    assert one.pressure_std_cells < 1e-4 and one.asphericity < 1e-3
    assert abs(one.shape_index_image - HEXAGON_Q) < 0.02
    # stated in docs/figure5.md: every division run's binned pressure fluctuation lies above
    # the constant-density (quasistatic) curve at the densities both have
    b = fig5["bins"]
    qs = q[q.Ahat == 1.5].set_index("density").pressure_std_cells
    for r, g in b[b.Ahat == 1.5].groupby("r"):
        ref = np.interp(g.density, qs.index.to_numpy(), qs.to_numpy(), left=np.nan, right=np.nan)
        ok = np.isfinite(ref)
        assert ok.sum() >= 3
        assert (g.pressure_fluctuation.to_numpy()[ok] > ref[ok]).all(), r


def test_faster_division_shapes_are_more_anisotropic_in_the_crowding_phase(fig5):
    # stated in docs/figure5.md (the paper: lower r -> lower <kappa> in the glassy phase):
    # between n = 1 and 3.5 the r = 1e-3 run's binned vertex-tensor asphericity exceeds the
    # r = 2e-4 run's in every bin
    b = fig5["bins"]
    b = b[(b.Ahat == 1.5) & (b.bin > 1.0) & (b.bin < 3.5)]
    fast = b[np.isclose(b.r, 1e-3)].set_index("bin").asphericity_model
    slow = b[np.isclose(b.r, 2e-4)].set_index("bin").asphericity_model
    common = fast.index.intersection(slow.index)
    assert len(common) >= 3
    assert (fast[common] > slow[common]).all()


def test_n_G_definition():
    # a clean crossing between windows 1 and 2, followed by another window below
    n = np.array([1.0, 2.0, 3.0, 4.0])
    a = np.array([1.3, 1.1, 0.9, 0.8])
    ng, st = F5.glass_density(n, a)
    assert st == "crossing" and ng == pytest.approx(2.5, abs=1e-12)
    # a single dip that comes back up is not a transition; the later one is
    ng, st = F5.glass_density(np.arange(6.0), np.array([1.2, 0.9, 1.1, 1.2, 0.5, 0.4]))
    assert st == "crossing" and ng == pytest.approx(3.0 + 0.2 / 0.7, abs=1e-12)
    assert F5.glass_density(n, np.array([0.9, 0.8, 0.7, 0.6])) == (1.0, "left_censored")
    ng, st = F5.glass_density(n, np.array([1.2, 1.1, 1.05, 0.9]))   # last window only
    assert np.isnan(ng) and st == "not_reached"
    # the exponent fit: exact on a power law
    t = np.arange(1.0, 30.0)
    assert F5.fit_exponent(t, 0.3 * t ** 0.7) == pytest.approx(0.7, abs=1e-12)


def test_n_G_is_defined_for_each_rate(fig5):
    ng, w = fig5["n_G"], fig5["windows"]
    p = F5.PROTOCOL[True]["division"]
    for r in p["r"]:
        for src in ("render", "exact"):
            rows = ng[(ng.Ahat == 1.5) & np.isclose(ng.r, r) & (ng.tracks == src)]
            assert len(rows) == len(p["seeds"])
            for z in rows.itertuples():
                assert z.status in ("crossing", "left_censored", "not_reached")
                ww = w[(w.Ahat == z.Ahat) & np.isclose(w.r, z.r) & (w.seed == z.seed)]
                col = ww.alpha if src == "render" else ww.alpha_exact
                # recompute from the stored windows: the same value
                again = F5.glass_density(ww.density.to_numpy(), col.to_numpy())
                assert again[1] == z.status
                if z.status == "not_reached":
                    assert np.isnan(z.n_G)
                else:
                    assert again[0] == pytest.approx(z.n_G, abs=1e-12)
                    assert ww.density.min() <= z.n_G <= ww.density.max()
    assert set(fig5["record"]["n_G"]) == {f"{r:g}" for r in p["r"]}


def test_msd_on_the_render_matches_the_exact_tracks(fig5):
    late = fig5["late_dynamics"]
    assert set(late.r.round(6)) >= {2e-4, 1e-3}
    for _, g in late.groupby(["Ahat", "r", "seed"]):
        # the render's centroids carry pixel noise (a constant floor, ~3e-5 measured at lag 1);
        # beyond lag 20 the MSDs agree within 10 %
        far = g[g.lag_time >= 20]
        assert len(far) >= 5
        np.testing.assert_allclose(far.msd, far.msd_exact, rtol=0.10)
        assert ((g.q >= 0) & (g.q <= 1)).all() and (g.fs <= 1 + 1e-12).all()


def test_ageing_and_structure_factor(fig5):
    ag, sk, runs = fig5["ageing"], fig5["structure_factor"], fig5["runs"]
    for (h, r, s), g in ag.groupby(["Ahat", "r", "seed"]):
        assert g.t_origin.nunique() == 3
        assert ((g.q >= 0) & (g.q <= 1)).all()
        k = float(runs[(runs.Ahat == h) & np.isclose(runs.r, r) & (runs.seed == s)].k_peak.iloc[0])
        table = sk[(sk.Ahat == h) & np.isclose(sk.r, r) & (sk.seed == s)]
        # k is the peak of the time-averaged S(k) beyond pi / spacing, a point of the table
        assert np.isclose(table.k, k, rtol=1e-12).any()
        assert 2 < k < 30


def _numpy_moran(values: dict, pairs: pd.DataFrame) -> float:
    """Global Moran's I with row-standardised binary weights, straight from the definition."""
    lab = np.array(sorted(values))
    x = np.array([values[v] for v in lab])
    z = x - x.mean()
    pos = {int(v): i for i, v in enumerate(lab)}
    nb = {i: [] for i in range(len(lab))}
    for a, b in zip(pairs.focal, pairs.neighbor):
        nb[pos[int(a)]].append(pos[int(b)])
    rows = [i for i in range(len(lab)) if nb[i]]
    num = sum(z[i] * np.mean(z[nb[i]]) for i in rows)    # sum_ij w_ij z_i z_j, w_ij = 1/k_i
    return float(len(lab) / len(rows) * num / (z @ z))   # n / S0, S0 = rows with neighbours


def test_moran_on_the_render_equals_the_exact_moran(fig5):
    mo = fig5["moran"]
    traj = _traj(fig5, 1.5, 1e-3)
    m = mo[(mo.Ahat == 1.5) & np.isclose(mo.r, 1e-3)]
    cells = traj.cells
    for f in m.frame.to_numpy()[[0, len(m) // 2, -1]]:
        tc = true_contacts(traj, frames=[int(f)])
        c = cells[cells.frame == traj.frames.frame.iloc[int(f)]]
        vals = dict(zip(c.label.to_numpy(), 1.0 / c.area.to_numpy()))
        ref = _numpy_moran(vals, tc)
        assert m.set_index("frame").I_exact.loc[f] == pytest.approx(ref, abs=1e-10)
    # the render's values are the exact 1/A (the painted channel): the render's I equals
    # the exact values' I on the render's contact graph
    np.testing.assert_allclose(mo.I, mo.I_exact_values_render_contacts, atol=1e-9)
    # where the render finds exactly the true contacts, the two I agree to rounding; the
    # other frames miss a few short edges at four-cell junctions (1-10 of 100-600
    # contacts): the stated tolerance there is 0.05 (0.041 measured)
    same = mo.n_contacts_render == mo.n_contacts_exact
    assert same.sum() >= len(mo) // 2
    np.testing.assert_allclose(mo.I[same], mo.I_exact[same], atol=1e-9)
    assert (mo.I - mo.I_exact).abs().max() <= 0.05
    assert ((mo.n_contacts_exact - mo.n_contacts_render) <= 0.03 * mo.n_contacts_exact).all()
    # LISA cluster sizes are counts consistent with each other
    for cl in ("HH", "LL"):
        assert (mo[f"max_cluster_{cl}"] <= mo[f"n_{cl}"]).all()
        assert ((mo[f"mean_cluster_{cl}"] <= mo[f"max_cluster_{cl}"] + 1e-12)).all()


def test_polygon_fractions(fig5):
    fr, b = fig5["frames"], fig5["bins"]
    img = fr[[f"img_p{s}" for s in range(3, 11)]].to_numpy()
    sim = fr[[f"sim_p{s}" for s in range(3, 11)]].to_numpy()
    np.testing.assert_allclose(img.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(sim.sum(axis=1), 1.0, atol=1e-9)
    # Euler: a periodic tiling with 3-valent vertices has exactly 6 sides per cell on average
    sides = np.arange(3, 11)
    np.testing.assert_allclose(fr[fr.sim_p10 == 0][[f"sim_p{s}" for s in sides]].to_numpy() @ sides,
                               6.0, atol=1e-9)
    # the render's n_neighbors misses contacts across edges shorter than ~1 px (new
    # vertices of divisions and T1s, in bursts of fast division): it never finds more than
    # 6 on average, and per density bin its fractions lie within 0.2 in L1 of the exact
    # ones (0.15 measured in a 240-time-unit quick run; first guess 0.1 was too tight for
    # the bursts, docs/figure5.md)
    bi = b[[f"img_p{s}" for s in sides]].to_numpy()
    bs = b[[f"sim_p{s}" for s in sides]].to_numpy()
    assert (fr[fr.img_p10 == 0][[f"img_p{s}" for s in sides]].to_numpy() @ sides <= 6.0 + 1e-9).all()
    assert (np.abs(bi - bs).sum(axis=1) <= 0.2).all(), np.abs(bi - bs).sum(axis=1).max()
    # the first frame is the hexagonal start (every cell 6-sided up to the noise's T1s)
    assert (fr[fr.frame == 0].sim_p6 > 0.6).all()


def test_line_tension_contractility_and_heterogeneity(fig5):
    fr = fig5["frames"]
    traj = _traj(fig5, 1.5, 2e-4)
    f = fr[(fr.Ahat == 1.5) & np.isclose(fr.r, 2e-4)].reset_index(drop=True)
    c = traj.cells
    k = len(f) - 1
    last = c[c.frame == traj.frames.frame.iloc[k]]
    assert f.line_tension[k] == pytest.approx(np.mean(-0.38 * last.P0 / (1.2 * last.A0 ** 1.5)), rel=1e-12)
    assert f.contractility[k] == pytest.approx(np.mean(0.38 / (1.2 * last.A0)), rel=1e-12)
    assert (f.line_tension < 0).all() and (f.contractility > 0).all()
    ok = f.xi_cells.notna()
    assert ok.sum() >= len(f) - 2
    assert ((f.xi_cells[ok] >= 0) & (f.xi_cells[ok] <= f.n_cells[ok])).all()
    v = fig5["velocity_snapshots"]
    assert v.frame.nunique() >= 2 and np.isfinite(v.speed).all()


def test_line_tension_colour_maps(fig5):
    out, rec = fig5["out"], fig5["record"]
    assert (out / rec["files"]["5i"]).stat().st_size > 20_000
    maps = pd.read_parquet(out / "line_tension_maps.parquet")
    p = F5.PROTOCOL[True]["division"]
    traj = _traj(fig5, 1.5, p["map_r"])
    dens = traj.frames.n_cells.to_numpy() / float(np.prod(traj.box))
    frames = F5.line_tension_frames(dens, p["n0"])
    assert sorted(maps.frame.unique()) == frames and len(frames) == 3
    # low / intermediate / high density
    d = maps.groupby("frame").density.first()
    assert d.iloc[0] < d.iloc[1] < d.iloc[2] and d.iloc[0] >= 1.5 * p["n0"] - 1e-12
    c = traj.cells
    for f in frames:
        # the values read back from the drawn polygons are the model's per-cell line tension
        # -Gamma P0 / (K A0^{3/2}) (the scene's K = 1.2, Gamma = 0.38), every cell once
        m = maps[maps.frame == f].set_index("cell_id")
        cf = c[c.frame == traj.frames.frame.iloc[f]].set_index("cell_id")
        assert sorted(m.index) == sorted(cf.index)
        ref = -0.38 * cf.P0 / (1.2 * cf.A0 ** 1.5)
        np.testing.assert_allclose(m.plotted.loc[ref.index], ref.to_numpy(), rtol=1e-12)
        assert m.copies_equal.all()
    # the map's mean is the frames table's line tension
    fr = fig5["frames"]
    f = fr[(fr.Ahat == 1.5) & np.isclose(fr.r, p["map_r"]) & (fr.seed == 1)].reset_index(drop=True)
    for k in frames:
        assert maps[maps.frame == k].plotted.mean() == pytest.approx(f.line_tension[k], rel=1e-12)


def test_xi_on_the_larger_box(fig5):
    out = fig5["out"]
    xf = pd.read_parquet(out / "xi_box_frames.parquet")
    xb = F5.PROTOCOL[True]["xi_box"]
    assert xf.seed.nunique() == len(xb["seeds"]) and set(xf.r.round(8)) == set(xb["r"])
    # the box holds xi_box cells at n0 (and is larger than the main runs')
    area = (xf.box_x * xf.box_y).iloc[0]
    assert xf.n_cells.iloc[0] == xb["cells"]
    assert area == pytest.approx(xb["cells"] / F5.PROTOCOL[True]["division"]["n0"], rel=1e-9)
    np.testing.assert_allclose(xf.density, xf.n_cells / area, rtol=1e-12)
    ok = xf.xi_cells.notna()
    assert ok.sum() >= len(xf) - 2
    assert ((xf.xi_cells[ok] >= 1) & (xf.xi_cells[ok] <= xf.n_cells[ok])).all()
    np.testing.assert_allclose(xf.xi_area[ok], xf.xi_cells[ok] / xf.density[ok], rtol=1e-12)
    assert (xf.grid == max(4, round(np.sqrt(area) / 0.8))).all()
    assert len(pd.read_parquet(out / "xi_box_bins.parquet")) >= 3


def test_slow_division_and_box_compression(fig5):
    out = fig5["out"]
    sf = pd.read_parquet(out / "slow_division_frames.parquet")
    sl = F5.PROTOCOL[True]["slow"]
    assert set(sf.r.round(10)) == set(sl["r"])
    # the slow rate is below every rate of the division sweep, and the run crowds
    assert max(sl["r"]) < min(F5.PROTOCOL[True]["division"]["r"])
    assert sf.density.iloc[-1] >= 2 * sf.density.iloc[0]
    # its pressure fluctuation is the simulator's own per-frame value
    runs = pd.read_parquet(out / "sweep_slow_division_Ahat_1.5" / "sweep.parquet")
    traj = em.Trajectory(out / "sweep_slow_division_Ahat_1.5" / runs.path.iloc[0])
    np.testing.assert_allclose(sf.pressure_fluctuation[sf.seed == runs["run.seed"].iloc[0]],
                               traj.frames.pressure_std.to_numpy(), rtol=1e-9)
    b = pd.read_parquet(out / "slow_division_bins.parquet")
    assert np.isfinite(b.asphericity_image).all() and (b.asphericity_model > 0).all()
    # box compression: one tissue compressed through the quasistatic densities, each
    # landed on exactly (N / box area) and measured
    comp = pd.read_parquet(out / "compression.parquet")
    q = F5.PROTOCOL[True]["quasistatic"]
    np.testing.assert_allclose(comp.density, q["density"], rtol=1e-12)
    np.testing.assert_allclose(comp.density_box, comp.density, rtol=1e-9)
    assert (np.diff(comp.step) > 0).all()
    # the relaxed low-density start is a regular hexagonal crystal and an affine
    # compression keeps it one: fluctuations at rounding level, hexagon shape index
    # (measured: pressure std <= 1e-11, asphericity <= 1e-8)
    assert (comp.pressure_std_cells < 1e-9).all() and (comp.asphericity < 1e-6).all()
    np.testing.assert_allclose(comp.shape_index, HEXAGON_Q, atol=1e-6)


def test_robust_exponent_on_synthetic_tracks():
    # diffusion (alpha = 1) seen through white localisation noise of variance sigma^2 per
    # coordinate: the pre-registered lags 2-10 exponent of the noisy tracks is biased low
    # (0.866 expected here), the ADDITIONAL robust one much less (0.946 expected: the 10 x
    # floor rule leaves ~5 % bias)
    rng = np.random.default_rng(3)
    n, T, dt, s, sig = 400, 120, 2.0, 0.005, 0.002
    steps = rng.normal(0, s, (T, n, 2))
    pos = np.cumsum(steps, axis=0)
    fr = np.repeat(np.arange(T), n)
    tid = np.tile(np.arange(n), T)
    exact = pd.DataFrame({"frame": fr, "track_id": tid, "y": pos[:, :, 0].ravel(), "x": pos[:, :, 1].ravel()})
    noisy = exact.assign(y=exact.y + rng.normal(0, sig, len(exact)), x=exact.x + rng.normal(0, sig, len(exact)))
    dens = np.full(T, 2.0)
    rob, F = F5.robust_exponents(noisy, exact, dt, dens)
    # the floor is the white noise's 4 sigma^2 (render minus exact at every lag)
    assert F == pytest.approx(4 * sig ** 2, rel=0.15)
    assert len(rob) >= 3 and rob.alpha_robust.notna().all()
    assert (rob.lag_lo >= 2).all() and np.allclose(rob.lag_hi, F5.ROBUST["span"] * rob.lag_lo)
    # expected: the least-squares slope of log(2 s^2 lag / dt + 4 sig^2) over the lags used
    lag = np.arange(dt, 101, dt)

    def expected(lo, hi):
        k = (lag >= lo) & (lag <= hi)
        return np.polyfit(np.log(lag[k]), np.log(2 * s ** 2 * lag[k] / dt + 4 * sig ** 2), 1)[0]

    want = np.array([expected(lo, hi) for lo, hi in zip(rob.lag_lo, rob.lag_hi)])
    assert 0.93 < want.min() and want.max() < 0.96   # the rule's residual bias at 10 x floor
    assert abs((rob.alpha_robust - want).mean()) < 0.03, (rob.alpha_robust.mean(), want.mean())
    assert abs(rob.alpha_robust_exact.mean() - 1.0) < 0.04
    pre = F5.sliding_exponents(noisy, dt, dens)
    assert abs(pre.alpha.mean() - expected(2, 10)) < 0.03 and expected(2, 10) < 0.88
    assert pre.alpha.mean() < rob.alpha_robust.mean() - 0.05    # the bias it removes
    # the stored lag-2 / lag-10 MSDs are the noisy and the clean ones
    np.testing.assert_allclose(rob.msd2 - rob.msd2_exact, 4 * sig ** 2, rtol=0.3)


def test_robust_n_G_recomputed_from_its_windows(fig5):
    out = fig5["out"]
    rb = pd.read_parquet(out / "windows_robust.parquet")
    ng = fig5["n_G"]
    for (h, r, seed), g in rb.groupby(["Ahat", "r", "seed"]):
        assert g.floor.nunique() == 1 and g.floor.iloc[0] > 0
        for src, col in (("render_robust", "alpha_robust"), ("exact_robust", "alpha_robust_exact")):
            z = ng[(ng.Ahat == h) & np.isclose(ng.r, r) & (ng.seed == seed) & (ng.tracks == src)].iloc[0]
            again = F5.glass_density(g.density.to_numpy(), g[col].to_numpy())
            assert again[1] == z.status
            assert (np.isnan(z.n_G) and np.isnan(again[0])) or again[0] == pytest.approx(z.n_G, abs=1e-12)
        ok = g.alpha_robust.notna()
        # at lags where the render's MSD is >= 10x its floor the render and exact exponents
        # agree (measured <= 0.07 in the full run's prototype)
        assert (g.alpha_robust[ok] - g.alpha_robust_exact[ok]).abs().max() <= 0.15
    assert set(fig5["record"]["n_G_robust_additional"]) == {f"{r:g}" for r in F5.PROTOCOL[True]["division"]["r"]}
