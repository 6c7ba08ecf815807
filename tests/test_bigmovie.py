"""One movie frame-parallel on a real dask.distributed cluster (two local worker processes of
one thread each): ``epitool analyze --scheduler/--workers`` against the serial run, bit for bit
(epitool.frame_parallel's notes say why the bits agree)."""

import json
import logging

import numpy as np
import pandas as pd
import pytest
import tifffile

from epitool import stages as S
from epitool.cli import main
from epitool.errors import InputError
from epitool.io import write_tiff
from epitool.movie import Movie
from epitool.pipeline import analyze
from epitool.synthetic import voronoi_tissue

distributed = pytest.importorskip("distributed")

SKIP = {"dynamics": {"skip": True}, "oscillations": {"skip": True}}
TABLES = {"measure": ["cells"], "lisa": ["cells", "contacts", "lisa", "moran", "correlogram"]}


@pytest.fixture(scope="module")
def cluster():
    c = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                 dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,
                                 env={"NUMBA_NUM_THREADS": "1"})
    yield c
    c.close()


def _movie_files(folder, n_frames=5):
    """Labels (one frame all background, one with a cell in two pieces) and an actin channel."""
    labs = np.stack([voronoi_tissue((96, 96), 40, seed=s) for s in range(n_frames)]).astype(np.int32)
    labs[2] = 0                                   # a frame without cells: measure warns, LISA skips it
    labs[1][labs[1] == 5] = 7                     # label 7 in two pieces: measure warns
    rng = np.random.default_rng(1)
    actin = (200 + 50 * labs % 7 + rng.normal(0, 5, labs.shape)).clip(0).astype(np.uint16)
    lp = write_tiff(folder / "labels.tif", labs, kind="labels", pixel_size=0.5, frame_interval=5.0)
    ip = write_tiff(folder / "images.tif", actin[:, None], kind="images", channel_names=["actin"],
                    pixel_size=0.5, frame_interval=5.0)
    return lp, ip


def _same_tables(a, b):
    for stage, names in TABLES.items():
        for n in names:
            pd.testing.assert_frame_equal(pd.read_parquet(a / stage / f"{n}.parquet"),
                                          pd.read_parquet(b / stage / f"{n}.parquet"), check_exact=True)


def test_frame_parallel_analyze_equals_serial_bit_for_bit(cluster, tmp_path, capsys):
    lp, ip = _movie_files(tmp_path)
    cfg = {"input": {"images": str(ip)}, "lisa": {"permutations": 99, "map_frames": 0}, **SKIP}
    ser = analyze(lp, tmp_path / "s", cfg)
    rc = main(["analyze", str(lp), "--images", str(ip), "--out", str(tmp_path / "p"),
               "--scheduler", cluster.scheduler_address, "--set", "lisa.permutations=99",
               "--set", "lisa.map_frames=0", "--set", "dynamics.skip=true",
               "--set", "oscillations.skip=true"])
    assert rc == 0
    assert f"frames on Dask scheduler {cluster.scheduler_address}" in capsys.readouterr().out
    s, p = tmp_path / "s", tmp_path / "p"
    _same_tables(s, p)
    assert len(pd.read_parquet(p / "lisa" / "lisa.parquet")) == int(ser.cells.shape[0]) > 100
    # class codes of every frame (the empty frame all 0) and every cluster map, byte for byte
    np.testing.assert_array_equal(tifffile.imread(s / "lisa" / "cluster_codes.tif"),
                                  tifffile.imread(p / "lisa" / "cluster_codes.tif"))
    maps = sorted(f.name for f in (s / "lisa" / "maps").glob("cluster_map_t*.png"))
    assert maps == [f"cluster_map_t{t:04d}.png" for t in (0, 1, 3, 4)]
    for name in maps:
        assert (s / "lisa" / "maps" / name).read_bytes() == (p / "lisa" / "maps" / name).read_bytes()
    rs, rp = (json.loads((d / "analyze.json").read_text()) for d in (s, p))
    # the same warnings, in the same order (raised in the workers, raised again in the driver)
    for stage in ("measure", "lisa"):
        assert rs["stages"][stage]["warnings"] == rp["stages"][stage]["warnings"]
    assert any("without any cell" in w for w in rp["stages"]["measure"]["warnings"])
    assert any("disconnected pieces" in w for w in rp["stages"]["measure"]["warnings"])
    # both workers ran frames of every per-frame step; every frame ran once per step
    assert rs["engine"] == {"engine": "serial (this process)"}
    ran = rp["engine"]["frames_by_worker"]
    assert set(ran) == {"measure", "lisa: contacts", "lisa: statistics", "lisa: maps"}
    workers = set(cluster.scheduler_info["workers"])
    for step, by in ran.items():
        assert set(by) == workers, step
        assert sum(by.values()) == (4 if step in ("lisa: statistics", "lisa: maps") else 5)


def test_in_memory_movie_and_constant_and_missing_values(cluster, tmp_path):
    """Frames shipped from the driver (a movie not read from a file); a frame whose values are
    constant (no draws for it), NaN values (islands), FDR and small permutation counts."""
    from epitool.frame_parallel import FrameEngine

    labs = np.stack([voronoi_tissue((80, 80), 30, seed=10 + s) for s in range(4)])
    movie = Movie(labels=labs, pixel_size=2.0)
    serial = S.run_measure(movie)
    client = distributed.Client(cluster)
    engine = FrameEngine(client, "test")
    try:
        par = S.run_measure(movie, engine=engine)
        pd.testing.assert_frame_equal(serial.cells, par.cells, check_exact=True)
        cells = serial.cells.copy()
        v = np.random.default_rng(3).normal(size=len(cells))
        v[cells["frame"].to_numpy() == 1] = 2.5                       # constant frame
        v[np.flatnonzero(cells["frame"].to_numpy() == 3)[:4]] = np.nan  # missing values
        cells["c"] = v
        s = S.LisaSettings(value="c", permutations=49, correlogram_permutations=9, fdr=True, seed=7,
                           max_order=4)
        a = S.run_lisa(movie, cells, s)                 # warnings are collected into the result
        b = S.run_lisa(movie, cells, s, engine=engine)
        for name in ("cells", "contacts", "lisa", "moran", "correlogram"):
            pd.testing.assert_frame_equal(getattr(a, name), getattr(b, name), check_exact=True)
        assert a.warnings == b.warnings and any("frame 1" in w for w in a.warnings)
        assert np.isnan(b.moran.set_index("frame").loc[1, "p_sim"])   # constant: no permutations
        assert (b.lisa["status"] == "missing").sum() == 4
        folder_a, folder_b = tmp_path / "a", tmp_path / "b"
        for f, e in ((folder_a, None), (folder_b, engine)):
            f.mkdir()
            S.write_lisa(a if e is None else b, f, movie=movie, engine=e)
        np.testing.assert_array_equal(tifffile.imread(folder_a / "cluster_codes.tif"),
                                      tifffile.imread(folder_b / "cluster_codes.tif"))
        assert sum(engine.ran["lisa: maps"].values()) == 4
        assert len(engine.ran["measure"]) == 2          # both workers measured frames
    finally:
        client.close()


def test_errors_of_a_frame_are_those_of_the_serial_run(cluster):
    from epitool.frame_parallel import FrameEngine

    labs = np.stack([voronoi_tissue((64, 64), 12, seed=1), np.where(voronoi_tissue((64, 64), 12, seed=2) < 3,
                                                                    voronoi_tissue((64, 64), 12, seed=2), 0)])
    movie = Movie(labels=labs)
    cells = S.run_measure(movie).cells
    with pytest.raises(InputError) as ser:
        S.run_lisa(movie, cells, S.LisaSettings(permutations=9))
    client = distributed.Client(cluster)
    try:
        with pytest.raises(InputError) as par:
            S.run_lisa(movie, cells, S.LisaSettings(permutations=9), engine=FrameEngine(client, "test"))
    finally:
        client.close()
    assert str(ser.value) == str(par.value) and "frame 1" in str(par.value)


def test_without_dask_it_runs_serially_and_says_so(tmp_path, monkeypatch, capsys):
    import epitool.cluster

    lp, ip = _movie_files(tmp_path, n_frames=3)
    monkeypatch.setattr(epitool.cluster, "import_distributed", lambda: None)
    cfg = {"lisa": {"skip": True}, **SKIP}
    a = analyze(lp, tmp_path / "o", cfg, workers=2, quiet=False)
    assert "dask.distributed is not installed" in capsys.readouterr().out
    assert "not installed" in json.loads((tmp_path / "o" / "analyze.json").read_text())["engine"]["engine"]
    assert a.stages["measure"]["status"] == "computed"
    with pytest.raises(InputError, match="--scheduler needs dask.distributed"):
        analyze(lp, tmp_path / "o2", cfg, scheduler="tcp://127.0.0.1:1")


def test_benchmark_quick_mode_through_the_bench_runner(tmp_path):
    """``epitool bench --quick --only bigmovie`` (the benchmark runs in the speed suite but not
    in test_bench's quick suite, which would wait for its cluster): every per-frame stage has a
    row, the frame-parallel tables equal the serial run's, the growth exponents and the
    300-frame extrapolation are reported."""
    import subprocess
    import sys

    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "epitool", "bench", "speed", "--quick", "--only",
                           "bigmovie", "--out", str(out)], capture_output=True, text=True, timeout=600,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    entry = json.loads((out / "results.json").read_text())["modules"]["bigmovie"]
    assert entry["status"] == "ok", entry
    res = entry["result"]
    assert res["equal_to_serial"] is True
    titles = [t["title"] for t in res["tables"]]
    assert any(t.startswith("Extrapolated to 300 frames") for t in titles)
    main_table = res["tables"][0]
    stages = [r[0] for r in main_table["rows"]]
    assert stages[:2] == ["measure", "lisa"] and stages[-1].startswith("**total")
    assert all(np.isfinite(r[1]) and r[1] > 0 for r in main_table["rows"])
    assert res["extrapolated"]["peak_mb_linear"] > 0
