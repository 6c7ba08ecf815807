"""Glassy-dynamics observables against analytic values and a NumPy twin."""

import numpy as np
import pandas as pd
import pytest
from scipy.special import j0

from epitool import dynamics as D
from epitool.errors import EpitoolWarning, InputError

from epitool._reference.dynamics import naive_lag_kernel, naive_msd_table, naive_structure_factor_2d


def table(pos, frames=None, ids=None):
    """Tracks table from a dense (T, N, 2) array; NaN rows dropped."""
    T, N, _ = pos.shape
    f, i = np.meshgrid(np.arange(T) if frames is None else frames,
                       np.arange(N) if ids is None else ids, indexing="ij")
    df = pd.DataFrame({"frame": f.ravel(), "track_id": i.ravel(),
                       "y": pos[..., 0].ravel(), "x": pos[..., 1].ravel()})
    return df[np.isfinite(df["y"])].reset_index(drop=True)


def brownian(n, T, Dc, seed, dt=1.0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, np.sqrt(2 * Dc * dt), (T, n, 2)), axis=0)


# ----------------------------------------------------------------- kernel vs NumPy twin
def test_j0_matches_scipy():
    x = np.linspace(0, 80, 200001)
    assert np.abs(D._j0_array(x) - j0(x)).max() < 2e-7
    tab = D._j0_table()
    looked = np.array([D._j0_lookup(v, tab) for v in x[::37]])
    assert np.abs(looked - j0(x[::37])).max() < 2e-7


@pytest.mark.parametrize("drift", [True, False])
def test_lag_kernel_matches_naive_twin(drift):
    rng = np.random.default_rng(3)
    pos = brownian(40, 30, 0.3, 4) + rng.normal(0, 5, (1, 40, 2))
    pos[rng.random((30, 40)) < 0.2] = np.nan   # gaps and short tracks
    pos[7] = np.nan                             # a frame with no cells
    lags = np.array([1, 2, 5, 9, 29])
    out = np.zeros((4, len(lags), 30))
    D._lag_kernel(pos, lags, 2, 25, 0.8, 1.3, drift, out, D._j0_table())
    ref = naive_lag_kernel(pos, lags, 2, 25, 0.8, 1.3, drift)
    np.testing.assert_allclose(out, ref, rtol=1e-10, atol=2e-7)


def test_msd_table_matches_merge_reference_on_unsorted_gappy_table():
    rng = np.random.default_rng(5)
    pos = brownian(30, 25, 0.5, 6)
    pos[rng.random((25, 30)) < 0.25] = np.nan
    df = table(pos)
    shuffled = df.sample(frac=1.0, random_state=1)
    lags = [1, 3, 7]
    got = D.msd(shuffled, lags=lags)
    ref = naive_msd_table(df, lags)
    np.testing.assert_allclose(got["msd"], ref[:, 1], rtol=1e-12)
    pd.testing.assert_frame_equal(got, D.msd(df, lags=lags))


# ----------------------------------------------------------------- analytic references
def test_brownian_msd_is_4Dt_within_2_percent():
    Dc, dt = 0.35, 2.5
    pos = brownian(2000, 200, Dc, 11, dt)
    df = table(pos)
    df["time"] = 100.0 + df["frame"] * dt     # the frame interval is read from the time column
    r = D.msd(df, lags=np.arange(1, 11))
    ratio = r["msd"] / (4 * Dc * r["lag_time"])
    assert np.all(np.abs(ratio - 1) < 0.02), ratio.tolist()
    assert np.allclose(r["lag_time"], r["lag"] * dt)


def test_persistent_random_walk_matches_exact_discrete_msd():
    rng = np.random.default_rng(8)
    n, T, v, Dr = 1500, 120, 0.7, 0.1
    theta = rng.uniform(0, 2 * np.pi, n) + np.cumsum(rng.normal(0, np.sqrt(2 * Dr), (T, n)), axis=0)
    steps = v * np.stack([np.sin(theta), np.cos(theta)], axis=-1)
    pos = np.concatenate([np.zeros((1, n, 2)), np.cumsum(steps[:-1], axis=0)])
    r = D.msd(table(pos), lags=[1, 2, 5, 10, 20, 40])
    rho = np.exp(-Dr)
    exact = [v**2 * (m + 2 * sum((m - k) * rho**k for k in range(1, m))) for m in r["lag"]]
    # drift removal over N independent walkers scales the MSD by (1 - 1/N)
    np.testing.assert_allclose(r["msd"], np.array(exact) * (1 - 1 / n), rtol=0.03)
    # ballistic at short lags, diffusive (slope ~1) at long lags
    assert r["msd"].iloc[1] / r["msd"].iloc[0] > 3.8


def test_translating_tissue_has_zero_msd_after_drift_removal():
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 100, (1, 50, 2))
    pos = base + np.arange(40)[:, None, None] * np.array([0.3, -0.7])
    df = table(pos)
    r = D.lag_statistics(df, a=0.1, k=2.0)
    assert np.abs(r["msd"]).max() < 1e-20
    assert np.all(r["q"] == 1.0) and np.allclose(r["fs"], 1.0, atol=1e-7)
    raw = D.msd(df, remove_drift=False)
    np.testing.assert_allclose(raw["msd"], (0.3**2 + 0.7**2) * raw["lag"] ** 2, rtol=1e-9)


def test_frozen_tissue_has_q_one_for_all_lags():
    pos = np.repeat(np.random.default_rng(0).uniform(0, 50, (1, 30, 2)), 25, axis=0)
    r = D.overlap(table(pos), a=1e-6)
    assert len(r) == 24 and np.all(r["q"] == 1.0) and np.all(r["q_std"] == 0.0)
    assert np.all(r["msd"] == 0.0)


def test_fs_matches_gaussian_form_for_brownian_tracks():
    Dc, k = 0.2, 1.5
    r = D.self_intermediate(table(brownian(1500, 150, Dc, 21)), k=k, lags=np.arange(1, 16))
    expected = np.exp(-k**2 * Dc * r["lag"])
    assert np.abs(r["fs"] - expected).max() < 0.01
    # and the consistency relation Fs = exp(-k^2 MSD / 4) of a Gaussian process
    assert np.abs(r["fs"] - np.exp(-k**2 * r["msd"] / 4)).max() < 0.01


def test_structure_factor_peaks_at_cell_spacing():
    from epitool.synthetic import random_points

    frames = []
    for t in range(3):
        p = random_points((400, 400), 400, seed=t)
        frames.append(pd.DataFrame({"frame": t, "y": p[:, 0], "x": p[:, 1]}))
    s = D.structure_factor(pd.concat(frames), box=(400, 400))
    # jittered square grid of spacing 20: first Bragg peak at 2 pi / 20
    assert abs(s.k_peak / (2 * np.pi / 20) - 1) < 0.05
    assert s.spacing == pytest.approx(np.sqrt(400 * 400 / 400))
    assert s.table["s"].max() > 2


def test_structure_factor_equals_the_direct_sum_over_particles():
    """The real-arithmetic product gives the binned S(k) of the direct complex sum over
    particles for every k-vector (an independent twin), and the same peak."""
    rng = np.random.default_rng(7)
    box = (120.0, 96.0)
    frames = [(rng.uniform(0, box[0], 90), rng.uniform(0, box[1], 90)) for _ in range(2)]
    df = pd.concat([pd.DataFrame({"frame": t, "y": y, "x": x}) for t, (y, x) in enumerate(frames)])
    got = D.structure_factor(df, box=box)
    ell = np.sqrt(box[0] * box[1] / 90)
    k_max = 3.2 * np.pi / ell
    ky, kx, s2d = naive_structure_factor_2d(frames, box, k_max)
    KY, KX = np.meshgrid(ky, kx, indexing="ij")
    kk = np.hypot(KY, KX)
    sel = ((KY > 0) | ((KY == 0) & (KX > 0))) & (kk <= k_max)
    dk = 2 * np.pi / max(box)
    bins = np.arange(0, k_max + dk, dk)
    which = np.digitize(kk[sel], bins) - 1
    n = len(bins) - 1
    cnt = np.bincount(which, minlength=n)[:n]
    ref = np.bincount(which, weights=s2d[sel], minlength=n)[:n][cnt > 0] / cnt[cnt > 0]
    np.testing.assert_allclose(got.table["s"], ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(got.table["n_modes"], cnt[cnt > 0])
    cand = got.table["k"] > np.pi / ell
    assert got.k_peak == got.table["k"][cand].to_numpy()[np.argmax(ref[cand.to_numpy()])]


def test_one_lag_table_serves_statistics_and_ageing_bit_for_bit():
    """epitool dynamics runs the lag kernel once: the statistics and the ageing windows
    reduced from one LagTable equal separate kernel runs (all origins; one window each)
    exactly, and validate_tracks returns the same table whether or not its input was
    already sorted."""
    pos = brownian(120, 45, 0.4, 21)
    df = table(pos)
    shuffled = df.sample(frac=1.0, random_state=3)
    pd.testing.assert_frame_equal(D.validate_tracks(shuffled), D.validate_tracks(df))
    tab = D.LagTable.from_tracks(df, a=0.5, k=1.3, lags=[1, 3, 10])
    pd.testing.assert_frame_equal(tab.statistics(), D.lag_statistics(df, a=0.5, k=1.3, lags=[1, 3, 10]),
                                  check_exact=True)
    via_table = D.ageing(df, windows=3, a=0.5, k=1.3, lags=[1, 3, 10], table=tab)
    for lo, hi in [(0, 15), (15, 30), (30, 45)]:
        sep = D.LagTable.from_tracks(df, a=0.5, k=1.3, lags=[1, 3, 10], origins=(lo, hi)).statistics()
        got = via_table[via_table["t_origin"] == lo].drop(columns=["t_origin", "t_origin_stop"])
        pd.testing.assert_frame_equal(got.reset_index(drop=True), sep, check_exact=True)


def test_ageing_windows_equal_origin_restricted_statistics():
    pos = brownian(200, 60, 0.3, 9)
    df = table(pos)
    ag = D.ageing(df, windows=3, a=0.5, k=1.0, lags=[1, 4])
    assert sorted(ag["t_origin"].unique()) == [0, 20, 40]
    for lo, hi in [(0, 20), (20, 40), (40, 60)]:
        ref = naive_lag_kernel(pos, np.array([1, 4]), lo, hi, 0.5, 1.0, True)
        n = (ref[3] > 0).sum(axis=1)
        got = ag[ag["t_origin"] == lo]
        np.testing.assert_allclose(got["q"], (ref[1] * (ref[3] > 0)).sum(axis=1) / n, rtol=1e-12)


def test_ageing_slowing_tissue_shows_rising_q():
    rng = np.random.default_rng(4)
    T, n = 90, 300
    sig = np.linspace(1.0, 0.2, T)[:, None, None]     # mobility decays: the tissue ages
    pos = np.cumsum(rng.normal(0, 1, (T, n, 2)) * sig, axis=0)
    ag = D.ageing(table(pos), windows=3, a=1.0, k=None, lags=[5])
    q = ag.sort_values("t_origin")["q"].to_numpy()
    assert q[0] < q[1] < q[2]


def test_periodic_box_unwrapping():
    L = 30.0
    pos = brownian(50, 40, 1.0, 12) + 15
    df = table(pos)
    wrapped = df.assign(y=np.mod(df["y"], L), x=np.mod(df["x"], L))
    np.testing.assert_allclose(D.msd(wrapped, box=(L, L))["msd"], D.msd(df)["msd"], rtol=1e-9)


def test_daughters_start_new_tracks_only_overlapping_pairs_count():
    # mother 1 in frames 0-4, daughters 2, 3 from frame 5; all still
    rows = [(f, 1, 0.0, 0.0) for f in range(5)] + [(f, d, 5.0 * d, 0.0) for f in range(5, 10) for d in (2, 3)]
    df = pd.DataFrame(rows, columns=["frame", "track_id", "y", "x"]).assign(parent_track_id=lambda d: np.where(d.track_id > 1, 1, -1))
    # the mother is alone in frames 0-4: its 4 + 3 + 2 + 1 = 10 (origin, lag) pairs keep the drift
    with pytest.warns(EpitoolWarning, match=r"drift removal skipped for 10 of 20 \(time origin, lag\)"):
        r = D.msd(df)
    got = dict(zip(r["lag"], r["n_pairs"]))
    assert got[1] == 4 + 2 * 4   # mother 4 pairs, each daughter 4 pairs; no pair crosses the division
    assert 5 not in got or got[5] == 0
    assert np.all(r["msd"] == 0)


def test_drift_removal_is_skipped_where_a_single_cell_is_tracked():
    """Issue 14: one track in a frame had zero velocity and zero displacement after the drift
    removal. A lone cell moving 1.5 px/frame in y keeps MSD = (1.5 lag)^2 (analytic) and its
    velocity; where two cells move, their common drift is still removed."""
    lone = [(f, 1, 1.5 * f, 0.0) for f in range(6)]                      # frames 0-5: alone
    pair = [(f, t, 1.5 * f + 10 * t, 0.5 * f * (t - 2.5)) for f in range(6, 10) for t in (2, 3)]
    df = pd.DataFrame(lone + pair, columns=["frame", "track_id", "y", "x"])
    # lags 1, 2, 5: 5 + 4 + 1 lone (origin, lag) pairs, 3 + 2 + 0 with both cells
    with pytest.warns(EpitoolWarning, match=r"drift removal skipped for 10 of 15 \(time origin"):
        r = D.lag_statistics(df, lags=[1, 2, 5])
    with pytest.warns(EpitoolWarning, match="drift removal skipped for 10 of 10"):
        alone = D.lag_statistics(df[df.frame < 6], lags=[1, 2, 5])
    np.testing.assert_allclose(alone["msd"], (1.5 * np.array([1, 2, 5])) ** 2, rtol=1e-12)
    # in frames 6-9 the two cells move apart along x at +-0.25 px/frame once their drift is gone
    both = D.lag_statistics(df[df.frame >= 6], lags=[1, 2])
    np.testing.assert_allclose(both["msd"], (0.25 * np.array([1, 2])) ** 2, rtol=1e-12)
    # the pooled table: each origin weighs equally (lag 1: 5 lone origins, 3 with the pair)
    np.testing.assert_allclose(r["msd"].iloc[0], (5 * 1.5**2 + 3 * 0.25**2) / 8, rtol=1e-12)
    with pytest.warns(EpitoolWarning, match=r"skipped in 6 frame\(s\) with a single cell velocity \(frame 0, 1"):
        v = D.velocities(df, remove_drift=True)
    np.testing.assert_allclose(v.loc[v.frame < 6, "vy"], 1.5, rtol=1e-12)
    np.testing.assert_allclose(v.loc[v.frame >= 6, "vy"], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(v.loc[v.frame >= 6, "vx"]), 0.25, rtol=1e-12)


# ----------------------------------------------------------------- velocities and DH size
def test_velocities_physical_units_with_gaps():
    df = pd.DataFrame({"frame": [0, 1, 3, 4, 0, 1], "track_id": [1, 1, 1, 1, 2, 2],
                       "y": [0.0, 2.0, 6.0, 8.0, 5.0, 5.0], "x": [0.0, -1.0, -3.0, -4.0, 0, 3.0]})
    v = D.velocities(df.iloc[::-1], frame_interval=2.0)
    t1 = v[v.track_id == 1]
    np.testing.assert_allclose(t1["vy"], 1.0)
    np.testing.assert_allclose(t1["vx"], -0.5)
    np.testing.assert_allclose(v[v.track_id == 2]["vx"], 1.5)
    with pytest.warns(EpitoolWarning, match=r"skipped in 2 frame\(s\) with a single cell velocity \(frame 3, 4\)"):
        d = D.velocities(df, frame_interval=2.0, remove_drift=True)
    np.testing.assert_allclose(d[d.frame == 0]["vx"].sum(), 0.0, atol=1e-12)
    np.testing.assert_allclose(d[d.frame >= 3][["vy", "vx"]], [[1.0, -0.5]] * 2)   # kept: alone
    single = pd.DataFrame({"frame": [0, 1], "track_id": [1, 2], "y": [0.0, 1.0], "x": [0.0, 0.0]})
    assert D.velocities(single)["speed"].isna().all()


def _grid_velocities(fast_boxes, grid=5, size=50.0):
    """One cell per box at its centre; unit speed in ``fast_boxes``, slow (0.1) elsewhere."""
    h = size / grid
    rows = []
    for gy in range(grid):
        for gx in range(grid):
            s = 1.0 if (gy, gx) in fast_boxes else 0.1 * (1 + 0.01 * (gy * grid + gx))
            rows.append((0, gy * grid + gx, (gy + 0.5) * h, (gx + 0.5) * h, s, 0.0))
    return pd.DataFrame(rows, columns=["frame", "track_id", "y", "x", "vy", "vx"])


def test_heterogeneity_size_largest_region_and_periodic_wrap():
    # top 20 % of 25 boxes = 5 boxes; 3 on the left edge + 2 on the right edge, same row
    fast = {(2, 0), (2, 1), (1, 0), (2, 4), (3, 4)}
    v = _grid_velocities(fast)
    flat = D.heterogeneity_size(v, grid=5, extent=(0, 50, 0, 50))
    wrap = D.heterogeneity_size(v, grid=5, extent=(0, 50, 0, 50), periodic=True)
    assert flat["n_boxes"].iloc[0] == 3 and wrap["n_boxes"].iloc[0] == 5
    assert wrap["n_cells"].iloc[0] == 5 and wrap["area"].iloc[0] == pytest.approx(5 * 100.0)
    f = D.velocity_field(v, grid=5, extent=(0, 50, 0, 50))
    assert len(f) == 25 and f["n"].eq(1).all()


# ----------------------------------------------------------------- bad input
def test_single_frame_is_a_clear_error():
    df = pd.DataFrame({"frame": [0, 0], "track_id": [1, 2], "y": [0.0, 1.0], "x": [0.0, 1.0]})
    with pytest.raises(InputError, match="at least 2 frames"):
        D.msd(df)


def test_missing_columns_named():
    with pytest.raises(InputError, match=r"lacks column\(s\) \['track_id'\]"):
        D.msd(pd.DataFrame({"frame": [0, 1], "y": [0.0, 1.0], "x": [0.0, 0.0]}))


def test_duplicate_rows_and_nan_positions_rejected():
    dup = pd.DataFrame({"frame": [0, 0, 1], "track_id": [1, 1, 1], "y": [0.0, 1, 2], "x": [0.0, 0, 0]})
    with pytest.raises(InputError, match="two rows in frame 0"):
        D.msd(dup)
    nan = pd.DataFrame({"frame": [0, 1], "track_id": [1, 1], "y": [0.0, np.nan], "x": [0.0, 0]})
    with pytest.raises(InputError, match="not finite in row 1"):
        D.msd(nan)
    with pytest.raises(InputError, match="integers"):
        D.msd(pd.DataFrame({"frame": [0, 0.5], "track_id": [1, 1], "y": [0.0, 1], "x": [0.0, 0]}))


def test_frames_without_cells_are_skipped_not_errors():
    pos = brownian(20, 12, 0.5, 3)
    pos[4:6] = np.nan
    r = D.msd(table(pos))
    ref = naive_msd_table(table(pos), list(r["lag"]))
    np.testing.assert_allclose(r["msd"], ref[:, 1], rtol=1e-12)
    assert r.loc[r.lag == 1, "n_origins"].item() == 11 - 3   # origins 3, 4, 5 have no pair


# ----------------------------------------------------------------- CLI and LISA of speed
def test_cli_dynamics_from_movie_and_from_tracks_table(tmp_path, capsys):
    from epitool.cli import main
    from epitool.io import write_tiff
    from epitool.synthetic_motion import moving_tissue

    mt = moving_tissue((128, 128), 30, 8, seed=2, noise=0.04)
    src = write_tiff(tmp_path / "m.tif", mt.labels, pixel_size=0.5, frame_interval=2.0, kind="labels")
    out = tmp_path / "dyn"
    assert main(["dynamics", str(src), "--out", str(out), "--a", "1.0", "--ageing-windows", "2"]) == 0
    for name in ("lag_statistics.parquet", "ageing.parquet", "velocities.parquet", "heterogeneity.parquet",
                 "velocity_field.parquet", "structure_factor.parquet", "msd.png", "q.png", "run.json"):
        assert (out / name).is_file(), name
    stats = pd.read_parquet(out / "lag_statistics.parquet")
    tracks = pd.read_parquet(out / "tracks.parquet")
    assert np.allclose(tracks["time"], tracks["frame"] * 2.0)
    import json

    k = json.loads((out / "run.json").read_text())["parameters"]["k"]
    assert k == pytest.approx(D.structure_factor(tracks, box=(64.0, 64.0)).k_peak)
    ref = D.lag_statistics(tracks, a=1.0, k=k)
    np.testing.assert_allclose(stats["msd"], ref["msd"], rtol=1e-12)
    np.testing.assert_allclose(stats["fs"], ref["fs"], rtol=1e-12)
    np.testing.assert_allclose(stats["q"], ref["q"], rtol=1e-12)
    assert np.allclose(stats["lag_time"], 2.0 * stats["lag"])
    # the same from the written tracks table (CSV), calibrated on the command line
    csv = tmp_path / "tracks.csv"
    tracks.to_csv(csv, index=False)
    out2 = tmp_path / "dyn2"
    assert main(["dynamics", str(csv), "--out", str(out2), "--a", "1.0", "--frame-interval", "2.0",
                 "--no-plots", "--ageing-windows", "0"]) == 0
    np.testing.assert_allclose(pd.read_parquet(out2 / "lag_statistics.parquet")["msd"], stats["msd"], rtol=1e-9)
    capsys.readouterr()


def test_cli_dynamics_bad_inputs(tmp_path, capsys):
    from epitool.cli import main
    from epitool.io import write_tiff
    from epitool.synthetic import voronoi_tissue

    one = write_tiff(tmp_path / "one.tif", voronoi_tissue((64, 64), 10)[None], kind="labels")
    assert main(["dynamics", str(one), "--out", str(tmp_path / "o1")]) == 2
    assert "single frame" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"frame": [0, 1], "y": [0.0, 1.0], "x": [0.0, 0.0]}).to_csv(bad, index=False)
    assert main(["dynamics", str(bad), "--out", str(tmp_path / "o2")]) == 2
    assert "no column for ['track_id']" in capsys.readouterr().err
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_speed_clusters_find_a_fast_patch():
    from epitool.contacts import contacts
    from epitool.synthetic import voronoi_labels, random_points

    pts = random_points((160, 160), 64, seed=1)
    lab = voronoi_labels((160, 160), pts)
    con = contacts(lab[None])
    fast = (pts[:, 0] < 60) & (pts[:, 1] < 60)
    rng = np.random.default_rng(0)
    speed = np.where(fast, 5.0, 1.0) + rng.normal(0, 0.1, len(pts))
    vel = pd.DataFrame({"frame": 0, "label": np.arange(1, 65), "speed": speed})
    res = D.speed_clusters(vel, con, permutations=199, seed=1)
    hh = set(res.loc[res["cluster"] == "HH", "label"])
    assert hh and hh <= set(np.flatnonzero(fast) + 1)


def test_velocities_from_a_translating_movie_in_physical_units():
    from epitool.synthetic_motion import moving_tissue
    from epitool.tracking import track_cells

    mt = moving_tissue((128, 128), 30, 6, seed=1, periodic=True, drift=(0.1, -0.05),
                       noise=0.0, relax=0.0)
    tr = track_cells(mt.to_movie(pixel_size=0.5, frame_interval=2.0))
    v = D.velocities(tr, box=(tr.attrs["box_y"], tr.attrs["box_x"]))
    step_px = np.array([0.1, -0.05]) * mt.spacing
    # centroids of a rigidly translated Voronoi cell move with it (up to pixel rounding)
    np.testing.assert_allclose(v["vy"].median(), step_px[0] * 0.5 / 2.0, rtol=0.02)
    np.testing.assert_allclose(v["vx"].median(), step_px[1] * 0.5 / 2.0, rtol=0.02)
    r = D.msd(tr, box=(tr.attrs["box_y"], tr.attrs["box_x"]))
    assert r["msd"].max() < 0.05 * (np.hypot(*step_px) * 0.5) ** 2    # drift removed


def test_cli_speed_clusters(tmp_path, capsys):
    from epitool.cli import main
    from epitool.io import write_tiff
    from epitool.synthetic_motion import moving_tissue

    mt = moving_tissue((128, 128), 30, 5, seed=2, noise=0.04)
    src = write_tiff(tmp_path / "m.tif", mt.labels, kind="labels")
    out = tmp_path / "d"
    assert main(["dynamics", str(src), "--out", str(out), "--speed-clusters", "--permutations", "99",
                 "--no-plots", "--ageing-windows", "0"]) == 0
    c = pd.read_parquet(out / "speed_clusters.parquet")
    v = pd.read_parquet(out / "velocities.parquet")
    assert len(c) == len(v) and set(c["cluster"].dropna()) <= {"HH", "LL", "HL", "LH", "NS"}
    np.testing.assert_allclose(c.sort_values(["frame", "label"])["value"].to_numpy(),
                               v.sort_values(["frame", "label"])["speed"].to_numpy())
    capsys.readouterr()


def test_velocities_keep_wrapped_positions_in_a_periodic_box():
    L = 20.0
    df = pd.DataFrame({"frame": [0, 1, 2], "track_id": 1, "y": [19.0, 0.5, 2.0], "x": [5.0, 5.0, 5.0]})
    v = D.velocities(df, box=(L, L))
    np.testing.assert_allclose(v["vy"], [1.5, 1.5, 1.5])
    np.testing.assert_allclose(v["y"], df["y"])           # still inside the box for gridding


@pytest.mark.filterwarnings("ignore:drift removal skipped")   # lone cells: tested above
def test_no_floating_point_errors_on_hard_tables(strict_numpy):
    # gaps, a one-row track, an empty origin, a frozen cell: nothing may divide by zero
    df = pd.DataFrame({"frame": [0, 1, 3, 0, 5, 2, 3], "track_id": [1, 1, 1, 2, 3, 4, 4],
                       "y": [0.0, 1, 2, 5, 5, 7, 7], "x": [0.0, 0, 1, 5, 5, 1, 1]})
    r = D.lag_statistics(df, a=0.5, k=1.0)
    assert np.isfinite(r[["msd", "q", "fs", "msd_std"]].to_numpy()).all()
    v = D.velocities(df, remove_drift=True)
    D.heterogeneity_size(v, grid=3)
    D.ageing(df, windows=2, a=0.5, k=1.0)
    D.structure_factor(df)


def test_plots_of_a_frozen_tissue(tmp_path):
    """A tissue that does not move has MSD 0 and Q 1: the plots still render, without warnings."""
    from epitool import plots
    from epitool.dynamics import lag_statistics

    tr = pd.DataFrame({"frame": np.repeat([0, 1, 2], 4), "track_id": np.tile(np.arange(4), 3),
                       "y": np.tile([0.0, 1.0, 2.0, 3.0], 3), "x": np.tile([1.0, 0.0, 2.0, 5.0], 3)})
    st = lag_statistics(tr, a=0.3)
    assert (st["msd"] == 0).all() and (st["q"] == 1).all()
    plots.save(plots.msd(st), tmp_path / "msd.png")
    plots.save(plots.overlap(st), tmp_path / "q.png")
    assert (tmp_path / "msd.png").stat().st_size > 0 and (tmp_path / "q.png").stat().st_size > 0
