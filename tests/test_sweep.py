"""epimodel.sweep / ``epitool sweep``: a real dask.distributed scheduler with two worker
processes on localhost, against the serial run in this process (bit for bit), resume of an
interrupted point, a failing point, Ctrl-C, no Dask, bad input, and the summaries against
a NumPy twin."""

import json
import logging
import os
import sys

import numpy as np
import pandas as pd
import pytest
from distributed import Client, LocalCluster

import epimodel as em
from epimodel.sweep import MARKER, parse_grid, point_id
from epitool.cli import main as cli_main

SCENE = """\
[tissue]
cells = 16
[run]
steps = 200
dt = 0.01
[record]
every = 20
chunk = 4
[effects.motility]
v0 = 0.3
"""
GRID = ["mechanics.p0=3.7,3.95"]


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("sweep_scene") / "tiny.toml"
    p.write_text(SCENE)
    return p


@pytest.fixture(scope="module")
def cluster():
    """A scheduler and two single-threaded worker processes on 127.0.0.1."""
    cl = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,
                      env={"NUMBA_NUM_THREADS": "1"})
    client = Client(cl)
    client.wait_for_workers(2)
    yield cl.scheduler_address, sorted(client.scheduler_info()["workers"])
    client.close()
    cl.close()


@pytest.fixture(scope="module")
def serial(scene_file, tmp_path_factory):
    """The reference: the same 2 x 2 sweep run point after point in this process."""
    out = tmp_path_factory.mktemp("sweep_serial") / "serial"
    table = em.sweep(scene_file, GRID, seeds=2, out=out, workers=0, progress=False)
    return out, table


def _same_run(a, b):
    """Two point folders hold bit-identical runs (frames, cells, events, final state)."""
    ta, tb = em.Trajectory(a), em.Trajectory(b)
    for x, y in ((ta.frames, tb.frames), (ta.cells, tb.cells)):
        assert list(x.columns) == list(y.columns) and x.shape == y.shape
        np.testing.assert_array_equal(x.to_numpy(), y.to_numpy())
    assert ta.events.equals(tb.events)
    with np.load(a / "checkpoint.npz") as z1, np.load(b / "checkpoint.npz") as z2:
        assert z1.files == z2.files
        for k in z1.files:
            np.testing.assert_array_equal(z1[k], z2[k])


_TIMING = ("wall_seconds", "cpu_seconds", "worker")


def test_cluster_sweep_equals_serial_and_uses_both_workers(cluster, scene_file, serial, tmp_path):
    address, workers = cluster
    out = tmp_path / "dask"
    rc = cli_main(["sweep", str(scene_file), "--grid", GRID[0], "--seeds", "2", "--out", str(out),
                   "--scheduler", address, "--quiet"])
    assert rc == 0
    t = pd.read_parquet(out / "sweep.parquet")
    ref = serial[1]
    assert len(t) == 4 and (t.status == "done").all() and (ref.status == "done").all()
    assert list(t.columns[:3]) == ["point", "mechanics.p0", "run.seed"]
    assert sorted(zip(t["mechanics.p0"], t["run.seed"])) == [(3.7, 0), (3.7, 1), (3.95, 0), (3.95, 1)]
    # both worker processes ran points; the serial run says where it ran
    assert sorted(set(t.worker)) == workers
    assert set(ref.worker) == {"in-process"}
    assert (t.wall_seconds > 0).all() and (t.cpu_seconds > 0).all()
    # everything but the timings and the worker is identical, summaries included
    cols = [c for c in t.columns if c not in _TIMING]
    pd.testing.assert_frame_equal(t[cols], ref[cols].reset_index(drop=True), check_exact=True)
    for p in t.path:
        _same_run(out / p, serial[0] / p)
        # the folder is a full simulate run of the point's scene
        sc = em.Trajectory(out / p).scene
        row = t[t.path == p].iloc[0]
        assert (sc.mechanics.p0, sc.run.seed, sc.tissue_seed) == (row["mechanics.p0"], row["run.seed"],
                                                                   row["run.seed"])
        assert (out / p / "run.json").exists() and (out / p / MARKER).exists()
    # a re-run skips every finished point: no point folder is touched, the table is the same
    stamp = {p: os.stat(out / p / "checkpoint.npz").st_mtime_ns for p in t.path}
    rc = cli_main(["sweep", str(scene_file), "--grid", GRID[0], "--seeds", "2", "--out", str(out),
                   "--scheduler", address, "--quiet"])
    assert rc == 0
    pd.testing.assert_frame_equal(pd.read_parquet(out / "sweep.parquet"), t)
    assert stamp == {p: os.stat(out / p / "checkpoint.npz").st_mtime_ns for p in t.path}


def test_interrupted_point_resumes_from_its_checkpoint(cluster, scene_file, serial, tmp_path):
    address, _ = cluster
    out = tmp_path / "resume"
    values = {"mechanics.p0": 3.7, "run.seed": 1}
    pid = point_id(values)
    folder = out / "points" / pid
    # a point killed after its first chunk: a checkpoint at step 60, no marker, a half-written
    # second chunk's frames lost with the process
    sc = em.Scene.from_toml(scene_file, overrides=["mechanics.p0=3.7", "run.seed=1"])
    em.simulate(sc, out=folder, stop_after=100)
    with np.load(folder / "checkpoint.npz") as z:
        assert int(z["step"]) == 60
    (out / "sweep.json").write_text("{}")  # the sweep folder existed
    chunk0 = folder / "frames" / "chunk_000000.npz"
    before = os.stat(chunk0)
    rc = cli_main(["sweep", str(scene_file), "--grid", GRID[0], "--seeds", "2", "--out", str(out),
                   "--scheduler", address, "--quiet"])
    assert rc == 0
    t = pd.read_parquet(out / "sweep.parquet").set_index("point")
    assert (t.status == "done").all()
    assert t.loc[pid, "start_step"] == 60  # continued from the checkpoint ...
    assert (t.drop(index=pid).start_step == 0).all()
    after = os.stat(chunk0)  # ... keeping the frames written before it
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    # and the result is the uninterrupted run, bit for bit
    _same_run(folder, serial[0] / "points" / pid)
    ref = serial[1].set_index("point")
    cols = [c for c in t.columns if c not in _TIMING + ("start_step",)]
    pd.testing.assert_frame_equal(t[cols], ref.loc[t.index, cols], check_exact=True)


def test_failing_point_is_recorded_and_the_sweep_goes_on(cluster, scene_file, tmp_path, capsys):
    address, _ = cluster
    out = tmp_path / "fail"
    # dt = 5 moves a motile vertex 1.5 in one step, far beyond the guard (0.04)
    rc = cli_main(["sweep", str(scene_file), "--grid", "run.dt=5,0.01", "--grid", "mechanics.p0=3.8",
                   "--out", str(out), "--scheduler", address])
    assert rc == 1
    t = pd.read_parquet(out / "sweep.parquet").set_index("run.dt")
    bad, good = t.loc[5.0], t.loc[0.01]
    assert bad.status == "failed" and good.status == "done"
    assert bad.error.startswith("StepSizeError: ") and "use run.dt <=" in bad.error
    assert "\n" not in bad.error
    assert np.isnan(bad.mean_shape_index) and np.isfinite(good.mean_shape_index)
    assert good.error == "" and good.final_n_cells == 16
    row = json.loads((out / bad.path / MARKER).read_text())
    assert row["status"] == "failed" and row["error"] == bad.error
    err = capsys.readouterr().err
    assert "sweep: 1/2 done, 1 failed" in err and "ETA" in err


def test_ctrl_c_keeps_finished_points_and_rerun_completes(scene_file, serial, tmp_path):
    out = tmp_path / "ctrlc"
    seen = []

    def progress(p):
        seen.append(dict(p))
        if p["done"] == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        em.sweep(scene_file, GRID, seeds=2, out=out, workers=0, progress=progress)
    t = pd.read_parquet(out / "sweep.parquet")
    assert sorted(t.status) == ["done", "interrupted", "interrupted", "interrupted"]
    assert seen[0]["eta"] is None and seen[-1]["done"] == 1 and seen[-1]["eta"] > 0
    done = t[t.status == "done"].iloc[0]
    _same_run(out / done.path, serial[0] / done.path)
    again = em.sweep(scene_file, GRID, seeds=2, out=out, workers=0, progress=False)
    assert (again.status == "done").all()
    assert again.set_index("point").loc[done.point, "wall_seconds"] == done.wall_seconds  # kept
    for p in again.path:
        _same_run(out / p, serial[0] / p)


def test_without_dask_runs_serially_and_says_so(scene_file, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` fails
    out = tmp_path / "nodask"
    rc = cli_main(["sweep", str(scene_file), "--grid", "mechanics.p0=3.7", "--seeds", "2",
                   "--out", str(out)])
    assert rc == 0
    err = capsys.readouterr().err
    assert "dask.distributed is not installed: running the points one after another" in err
    t = pd.read_parquet(out / "sweep.parquet")
    assert (t.status == "done").all() and set(t.worker) == {"in-process"}
    assert json.loads((out / "sweep.json").read_text())["engine"] == "serial (in this process)"
    rc = cli_main(["sweep", str(scene_file), "--grid", "mechanics.p0=3.8", "--out", str(tmp_path / "x"),
                   "--scheduler", "tcp://127.0.0.1:8786"])
    assert rc == 2 and "Dask is not installed" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("args,flag,words", [
    (["--grid", "mechanics.p00=1,2"], "--grid mechanics.p00=1", "unknown key"),
    (["--grid", "mechanics.p0="], "--grid mechanics.p0=", "empty value list"),
    (["--grid", "mechanics.p0=3.7,,3.8"], "--grid mechanics.p0=3.7,,3.8", "empty value"),
    (["--grid", "mechanics.p0=3.7,abc"], "--grid mechanics.p0=abc", "wrong type"),
    (["--grid", "p0=3.7"], "--grid p0=3.7", "section.key"),
    (["--grid", "mechanics.p0=3.7,3.70"], "--grid", "same point"),
    (["--grid", "run.seed=1,2", "--seeds", "2"], "--seeds", "already swept"),
    (["--seeds", "0"], "--seeds", "positive"),
    (["--grid", "mechanics.p0=3.7", "--scheduler", "nohost"], "--scheduler 'nohost'", "tcp://host:port"),
    (["--grid", "mechanics.p0=3.7", "--scheduler", "tcp://127.0.0.1:99999"], "--scheduler", "host:port"),
    (["--grid", "mechanics.p0=3.7", "--summary", "nope"], "--summary 'nope'", "unknown summary"),
    (["--grid", "mechanics.p0=3.7", "--workers", "-1"], "--workers -1", ">= 0"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(scene_file, tmp_path, capsys, args, flag, words):
    out = tmp_path / "never"
    rc = cli_main(["sweep", str(scene_file), "--out", str(out), *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("epitool sweep: error: ")
    assert flag in err and words in err
    assert not out.exists()


def test_unreachable_scheduler_is_an_input_error(scene_file, tmp_path, capsys, monkeypatch):
    import epimodel.sweep as _  # noqa: F401

    monkeypatch.setattr(sys.modules["epitool.cluster"], "CONNECT_TIMEOUT", "1s")
    out = tmp_path / "never"
    rc = cli_main(["sweep", str(scene_file), "--grid", "mechanics.p0=3.7", "--out", str(out),
                   "--scheduler", "tcp://127.0.0.1:9"])  # the discard port: nobody listens
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "--scheduler tcp://127.0.0.1:9: no Dask scheduler answered" in err
    assert not out.exists()


def test_grid_parsing_and_point_ids():
    assert parse_grid(["effects.x.v=[1, 2],[3,4]", 'run.method="euler",heun']) == [
        ("effects.x.v", ["[1, 2]", "[3,4]"]), ("run.method", ['"euler"', "heun"])]
    assert parse_grid({"mechanics.p0": [3.7, 4]}, seeds=3) == [
        ("mechanics.p0", ["3.7", "4"]), ("run.seed", ["0", "1", "2"])]
    # stable and independent of the grid's order; readable
    a = point_id({"mechanics.p0": 3.9, "run.seed": 0})
    assert a == point_id({"run.seed": 0, "mechanics.p0": 3.9})
    assert a.startswith("p0_3.9-seed_0-") and len(a.rsplit("-", 1)[1]) == 8
    assert a != point_id({"mechanics.p0": 3.9, "run.seed": 1})


def _msd_twin(traj, lo_frac=0.1, hi_frac=0.5):
    """MSD exponent by plain NumPy: centroids (T, N, 2) unwrapped, drift removed per
    (origin, lag), averaged over cells then over origins, log-log fit over the window."""
    c = traj.cells.sort_values(["frame", "cell_id"])
    T = c.frame.nunique()
    N = len(c) // T
    pos = c[["y_unwrapped", "x_unwrapped"]].to_numpy().reshape(T, N, 2)
    dt = traj.scene.record.every * traj.scene.run.dt
    lags, msd = [], []
    for lag in range(1, T):
        d = pos[lag:] - pos[:-lag]
        d = d - d.mean(axis=1, keepdims=True)
        lags.append(lag * dt)
        msd.append(((d ** 2).sum(axis=2).mean(axis=1)).mean())
    lags, msd = np.array(lags), np.array(msd)
    dur = (T - 1) * dt
    sel = (lags >= lo_frac * dur - 1e-12) & (lags <= hi_frac * dur + 1e-12)
    return np.polyfit(np.log(lags[sel]), np.log(msd[sel]), 1)[0], lags[sel].min(), lags[sel].max()


def test_summaries_against_a_numpy_twin(serial):
    out, table = serial
    for _, row in table.iterrows():
        tr = em.Trajectory(out / row.path)
        c = tr.cells
        times = c.frame.map(dict(zip(tr.frames.frame, tr.frames.time)))
        late = c[times >= times.max() / 2]
        assert row.final_n_cells == (c.frame == c.frame.max()).sum()
        q = late.groupby("frame").shape_index.mean().mean()
        pstd = late.groupby("frame").pressure.std(ddof=0).mean()
        np.testing.assert_allclose(row.mean_shape_index, q, rtol=1e-12)
        np.testing.assert_allclose(row.pressure_fluctuation, pstd, rtol=1e-10)
        alpha, lo, hi = _msd_twin(tr)
        np.testing.assert_allclose(row.msd_exponent, alpha, rtol=1e-9)
        assert (row.msd_lag_lo, row.msd_lag_hi) == pytest.approx((lo, hi), rel=1e-12)
        assert (lo, hi) == pytest.approx((0.2, 1.0))  # 10 % and 50 % of the 2.0 recorded


def test_sigint_to_the_command_exits_130_with_finished_points_kept(scene_file, tmp_path):
    """A real Ctrl-C (SIGINT to the process group) of ``epitool sweep``."""
    import signal
    import subprocess
    import time

    out = tmp_path / "sigint"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen(
        [sys.executable, "-m", "epitool", "sweep", str(scene_file), "--grid", "run.steps=200,400000",
         "--grid", "record.every=200", "--out", str(out), "--workers", "0", "--quiet"], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.monotonic()
    marker = None
    while time.monotonic() - t0 < 60 and proc.poll() is None:
        done = list((out / "points").glob(f"*/{MARKER}")) if (out / "points").exists() else []
        if done:
            marker = done[0]
            break
        time.sleep(0.05)
    time.sleep(0.5)  # well inside the 400,000-step point (seconds at full speed)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert marker is not None and proc.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("epitool sweep: interrupted; the finished points are kept")
    t = pd.read_parquet(out / "sweep.parquet").set_index("run.steps")
    assert t.loc[200, "status"] == "done" and t.loc[400000, "status"] == "interrupted"
    assert em.Trajectory(out / t.loc[200, "path"]).frames["step"].iloc[-1] == 200


def test_scene_names_its_summaries_and_out_must_be_a_sweep_folder(tmp_path, capsys):
    scene = tmp_path / "named.toml"
    scene.write_text(SCENE + '[sweep]\nsummaries = ["final_n_cells", "t1_rate", "msd_exponent"]\n'
                             'msd_window = [0.4, 1.2]\n')
    t = em.sweep(scene, ["mechanics.p0=3.8"], out=tmp_path / "named", workers=0, progress=False)
    assert [c for c in t.columns if c not in ("point", "mechanics.p0", "status", "error", "wall_seconds",
                                              "cpu_seconds", "worker", "start_step", "path")] == [
        "final_n_cells", "t1_rate", "msd_exponent", "msd_lag_lo", "msd_lag_hi"]
    assert (t.msd_lag_lo.iloc[0], t.msd_lag_hi.iloc[0]) == pytest.approx((0.4, 1.2))
    tr = em.Trajectory(tmp_path / "named" / t.path.iloc[0])
    fr = tr.frames
    assert t.t1_rate.iloc[0] == pytest.approx(fr.n_t1.sum() / (fr.n_cells.mean() * fr.time.iloc[-1]), rel=1e-12)
    # the point's scene.toml is a plain scene (no [sweep] table): simulate reads it
    assert "[sweep]" not in (tmp_path / "named" / t.path.iloc[0] / "scene.toml").read_text()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    rc = cli_main(["sweep", str(scene), "--grid", "mechanics.p0=3.8", "--out", str(other), "--workers", "0"])
    assert rc == 2 and "--out" in capsys.readouterr().err and sorted(os.listdir(other)) == ["notes.txt"]
    # a sweep folder whose point was run with another base scene is refused, untouched
    scene.write_text(SCENE.replace("v0 = 0.3", "v0 = 0.2"))
    rc = cli_main(["sweep", str(scene), "--grid", "mechanics.p0=3.8", "--out", str(tmp_path / "named"),
                   "--workers", "0"])
    assert rc == 2 and "different scene" in capsys.readouterr().err
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "named" / "sweep.parquet"), t)


def test_a_point_whose_scene_holds_nan_is_the_same_point(tmp_path):
    # a scene with nan (e.g. an unset ERK start value) was "run with a different scene" on
    # every re-run, since nan != nan: compared NaN-aware (and as text first), it is reused;
    # a changed value is still refused
    import tomllib

    from epimodel.sweep import _check_out, _same_toml
    from epitool.errors import InputError

    text = "[effects.mcfl2]\nE0 = nan\nalpha = 2.25\n[run]\nsteps = [1, 2.5]\n"
    assert tomllib.loads(text) != tomllib.loads(text)          # why the old check failed
    assert _same_toml(tomllib.loads(text), tomllib.loads(text.replace("2.25", "2.250")))
    assert not _same_toml(tomllib.loads(text), tomllib.loads(text.replace("2.25", "2.3")))
    assert not _same_toml(tomllib.loads(text), tomllib.loads(text.replace("E0 = nan", "E0 = 1.0")))
    point = tmp_path / "points" / "p1"
    point.mkdir(parents=True)
    (point / "scene.toml").write_text(text)
    (tmp_path / "sweep.json").write_text("{}")
    _check_out(tmp_path, [{"id": "p1", "scene": text.replace("alpha = 2.25", "alpha = 2.250")}])
    with pytest.raises(InputError, match="different scene"):
        _check_out(tmp_path, [{"id": "p1", "scene": text.replace("2.25", "2.5")}])
