"""Untrusted input (issue 22): every reader fuzzed, memory checked before it is spent.

A fixed, seeded subset of the mutation corpus of :mod:`epitool.fuzz` (100 cases per reader,
in this process, each under a 10 s alarm) must end in a result or a one-line InputError;
hypothesis varies single values (TIFF tags, scene keys, TrackMate attributes, analysis
options, memory sizes) with a derandomised search; the corrupted-ImageLength file of the
issue is a regression test, on the command line too (exit 2, one line, no big allocation).
The benchmark (benchmarks/bench_fuzz.py) runs 500 cases per reader in child processes.
"""

from __future__ import annotations

import json
import math
import signal
import struct
import subprocess
import sys
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from epitool import limits
from epitool.errors import EpitoolWarning, InputError
from epitool.fuzz import (INTERESTING_TEXT, READERS, STRUCTURAL_TAGS, classify, make_case,
                          run_isolated, tiff_entries, trackmate_xml)

#: cases per reader in the default tests (the benchmark runs 500)
N_CASES = 100
SEED = 0
def HYP(max_examples: int = 100):
    """Hypothesis settings of these tests: derandomised (the same examples every run)."""
    return settings(derandomize=True, deadline=None, database=None, max_examples=max_examples,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


class _Hang(BaseException):
    pass


def _alarm(*_):
    raise _Hang("no answer within 10 s")


def _one_case(reader, path, work):
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(10)
    try:
        return classify(reader, path, work)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# --------------------------------------------------------------------------- the corpus
@pytest.mark.parametrize("name", sorted(READERS))
def test_every_mutated_input_ends_in_a_result_or_a_one_line_error(name, work):
    reader = READERS[name]
    counts = {"result": 0, "error": 0}
    for i in range(N_CASES):
        path = make_case(reader, i, work, SEED)
        try:
            status, message = _one_case(reader, path, work)
        except BaseException as exc:       # a traceback (or a hang) is the bug looked for
            pytest.fail(f"{name} case {i} ({path}): {type(exc).__name__}: {exc}")
        counts[status] += 1
        if status == "error":
            assert "\n" not in message and message
    # the corpus exercises both outcomes (a seed that always breaks tests nothing)
    assert counts["result"] >= 1 and counts["error"] >= 1, counts


def test_the_corpus_is_deterministic(work, tmp_path):
    reader = READERS["tiff_imagej_labels"]
    a = make_case(reader, 7, work, SEED).read_bytes()
    b = make_case(reader, 7, tmp_path, SEED).read_bytes()
    c = make_case(reader, 8, tmp_path, SEED).read_bytes()
    assert a == b and a != c


# --------------------------------------------------------------------------- the regression
def _imagej_mask(path: Path) -> Path:
    from epitool.io import write_tiff
    from epitool.synthetic import voronoi_tissue

    lab = np.stack([voronoi_tissue((96, 96), 20, seed=t) for t in range(3)])
    write_tiff(path, lab, kind="labels", pixel_size=0.5, frame_interval=2.0)
    return path


def _set_tag(data: bytes, tag: int, value: int, every_ifd: bool = False) -> bytes:
    bo, entries, _ = tiff_entries(data)
    b = bytearray(data)
    hits = [e for e in entries if e.tag == tag and (every_ifd or e.ifd == 0)]
    assert hits
    for e in hits:
        fmt = {3: "H", 4: "I"}[e.type]
        b[e.value_pos:e.value_pos + struct.calcsize(fmt)] = struct.pack(bo + fmt, value)
    return bytes(b)


@pytest.mark.parametrize("every_ifd", [False, True])
def test_corrupted_image_length_is_one_line_without_a_big_allocation(tmp_path, every_ifd):
    """Issue 22: a 55 KB ImageJ mask whose ImageLength says 4,980,832 asked for 7.13 GiB."""
    from epitool import measure_cells, read_movie

    good = _imagej_mask(tmp_path / "good.tif")
    assert 50_000 < good.stat().st_size < 60_000
    bad = tmp_path / "bad.tif"
    bad.write_bytes(_set_tag(good.read_bytes(), 257, 4_980_832, every_ifd))
    tracemalloc.start()
    with pytest.raises(InputError) as info:
        measure_cells(read_movie(bad))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    msg = str(info.value)
    assert "\n" not in msg and str(bad) in msg and "4980832 x 96" in msg
    # the file's own size against the declared 3 (or 1) x 4,980,832 x 96 x 2 B
    assert f"{bad.stat().st_size / 1000:.0f} KB" in msg
    assert ("2.67 GiB" if every_ifd else "912 MiB") in msg
    assert peak < 20e6                          # nothing near the declared size was allocated


def _cli_batch(args_list, tmp_path) -> list[dict]:
    """Run ``epitool`` command lines in one child interpreter: exit status, stderr lines,
    and whether a traceback escaped, per command line."""
    script = (
        "import contextlib, io, json, sys, traceback\n"
        "from epitool.cli import main\n"
        "for args in json.loads(sys.argv[1]):\n"
        "    err = io.StringIO()\n"
        "    try:\n"
        "        with contextlib.redirect_stderr(err):\n"
        "            rc = main(args)\n"
        "        tb = False\n"
        "    except SystemExit as e:\n"
        "        rc, tb = e.code, False\n"
        "    except BaseException:\n"
        "        rc, tb = None, traceback.format_exc()\n"
        "    print(json.dumps({'rc': rc, 'stderr': err.getvalue(), 'traceback': tb}), flush=True)\n")
    out = subprocess.run([sys.executable, "-c", script, json.dumps(args_list)], capture_output=True,
                         text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def test_the_command_line_gives_exit_2_and_one_line(tmp_path, work):
    good = _imagej_mask(tmp_path / "good.tif")
    bad = tmp_path / "bad.tif"
    bad.write_bytes(_set_tag(good.read_bytes(), 257, 4_980_832))
    runs = [["measure", str(bad), "--out", str(tmp_path / "o0")],
            ["measure", str(good), "--out", str(tmp_path / "o1"), "--max-memory", "100KB"],
            ["measure", str(good), "--out", str(tmp_path / "o2"), "--max-memory", "lots"]]
    # and mutated corpus files of the movie readers and of TrackMate (dynamics reads it)
    for name, cmd in (("tiff_imagej_labels", "measure"), ("mask_folder_png", "measure"),
                      ("trackmate_xml", "dynamics")):
        for i in range(1):
            runs.append([cmd, str(make_case(READERS[name], i, work, SEED)), "--out",
                         str(tmp_path / f"{name}{i}")])
    results = _cli_batch(runs, tmp_path)
    assert len(results) == len(runs)
    for args, r in zip(runs, results):
        assert r["traceback"] is False, (args, r["traceback"])
        lines = [ln for ln in r["stderr"].splitlines() if "warning:" not in ln]
        assert r["rc"] in (0, 2), (args, r)
        if r["rc"] == 2:
            assert len(lines) == 1 and "error:" in lines[0], (args, r["stderr"])
    first, budget, size = (r["stderr"].strip() for r in results[:3])
    assert results[0]["rc"] == 2 and "4980832 x 96" in first and "truncated" in first
    assert results[1]["rc"] == 2 and "memory budget of 100 KB (set by --max-memory)" in budget
    assert "--max-memory" in budget and "96 x 96" in budget
    assert results[2]["rc"] == 2 and "--max-memory" in size


# --------------------------------------------------------------------------- the budget
def test_sizes_and_fractions_are_read_as_documented():
    assert limits.parse_memory("4GiB") == ("bytes", 4 * 1024**3)
    assert limits.parse_memory("500MB") == ("bytes", 500e6)
    assert limits.parse_memory(" 2 kib ") == ("bytes", 2048)
    assert limits.parse_memory(0.25) == ("fraction", 0.25)
    assert limits.parse_memory("25%") == ("fraction", 0.25)
    assert limits.parse_memory("1") == ("fraction", 1.0)
    assert limits.parse_memory(3e9) == ("bytes", 3e9)
    for bad in ("0", "-1", "abc", "4XB", "0%", "150%", True, float("nan"), float("inf"), 0):
        with pytest.raises(ValueError):
            limits.parse_memory(bad)


@HYP(60)
@given(st.one_of(st.text(max_size=12), st.floats(), st.integers(-10, 10**13)))
def test_any_max_memory_is_a_budget_or_a_one_line_error(value):
    try:
        b = limits.memory_budget(value)
    except InputError as exc:
        assert "\n" not in str(exc) and "max_memory" in str(exc)
        return
    assert b.bytes >= 0


def test_the_default_budget_is_half_of_what_proc_meminfo_reports():
    """Independent reference: MemAvailable read here (psutil, when installed, reads the
    same field); memory moves between the two readings, hence the 10 % tolerance."""
    with open("/proc/meminfo") as fh:
        avail = next(int(ln.split()[1]) * 1024 for ln in fh if ln.startswith("MemAvailable:"))
    b = limits.memory_budget(None)
    assert b.bytes == pytest.approx(limits.DEFAULT_FRACTION * avail, rel=0.1)
    assert limits.memory_budget("3MiB").bytes == 3 * 1024**2


def test_the_budget_respects_an_address_space_limit():
    def child():
        b = limits.memory_budget(None)
        return "result", str(b.bytes)

    out = run_isolated(child, timeout=60, memory=256 * 1024**2)
    assert out.status == "result", out
    assert int(out.message) <= 0.5 * 256 * 1024**2 + 1


def test_run_isolated_counts_kills_timeouts_and_tracebacks():
    import os
    import time

    assert run_isolated(lambda: ("result", "ok"), timeout=30).status == "result"
    assert run_isolated(lambda: 1 / 0, timeout=30).status == "traceback"
    assert run_isolated(lambda: time.sleep(30), timeout=1).status == "timeout"
    assert run_isolated(lambda: os.kill(os.getpid(), signal.SIGKILL), timeout=30).status == "killed"
    big = run_isolated(lambda: ("result", str(np.ones(10**9).sum())), timeout=30, memory=512 * 1024**2)
    assert big.status == "traceback" and "MemoryError" in big.message


def test_budget_refuses_a_frame_too_large_for_the_stage(tmp_path):
    from epitool import read_movie

    good = _imagej_mask(tmp_path / "m.tif")
    with pytest.raises(InputError) as info:
        read_movie(good, max_memory="100KB")
    msg = str(info.value)
    # one frame of 96 x 96 uint16 with measure's 56 B/px of float64 work arrays: 535 KB
    assert "96 x 96" in msg and "535 KB" in msg and "100 KB" in msg and "max_memory" in msg
    assert read_movie(good, max_memory="1MB").shape == (3, 96, 96)


def test_max_memory_is_an_option_of_every_front_end(tmp_path):
    from epitool.pipeline import AnalysisConfig
    from epitool.stages import ReadSettings

    assert ReadSettings(max_memory="4GiB").max_memory == "4GiB"
    assert ReadSettings(max_memory=0.25).max_memory == 0.25
    cfg = AnalysisConfig.from_tables({"input": {"max_memory": "2GiB"}})
    assert cfg.input.max_memory == "2GiB"
    with pytest.raises(InputError, match=r"\[input\] max_memory"):
        AnalysisConfig.from_tables({"input": {"max_memory": "lots"}})


def test_labels_are_never_widened_to_float64(tmp_path):
    import tifffile

    from epitool import read_movie

    lab = np.stack([np.arange(64 * 64).reshape(64, 64) // 512 for _ in range(2)])
    tifffile.imwrite(tmp_path / "u16_masks.tif", lab.astype(np.uint16))
    tifffile.imwrite(tmp_path / "f32_masks.tif", lab.astype(np.float32))
    a = read_movie(tmp_path / "u16_masks.tif", kind="labels")
    b = read_movie(tmp_path / "f32_masks.tif", kind="labels")
    assert a.labels.dtype == np.uint16 and a.labels[0].dtype == np.uint16
    assert b.labels.dtype == np.int64 and b.labels[1].dtype == np.int64
    np.testing.assert_array_equal(b.labels[1], lab[1])


def test_npy_header_larger_than_the_file_is_refused_before_reading(tmp_path):
    import io

    from epitool import read_movie

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<i4", "fortran_order": False,
                                               "shape": (100_000, 10_000)})
    p = tmp_path / "forged_masks.npy"
    p.write_bytes(buf.getvalue() + np.zeros(64, np.int32).tobytes())
    tracemalloc.start()
    with pytest.raises(InputError) as info:
        read_movie(p, kind="labels")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    msg = str(info.value)
    assert "\n" not in msg and "100000 x 10000 int32" in msg and "256 B" in msg
    assert peak < 20e6          # the declared 4 GB was not allocated


# --------------------------------------------------------------------------- hypothesis
@pytest.fixture(scope="module")
def seed_tiff(work):
    from epitool.fuzz import make_seed

    return make_seed(READERS["tiff_imagej_labels"], work)


@HYP()
@given(tag=st.sampled_from([t for t in STRUCTURAL_TAGS if t != 270]),
       value=st.one_of(st.sampled_from([0, 1, 2, 3, 16, 255, 65535, 4_980_832, 2**31, 2**32 - 1]),
                       st.integers(0, 2**32 - 1)))
def test_any_value_of_a_structural_tiff_tag(seed_tiff, tmp_path_factory, tag, value):
    from epitool.fuzz import _run_movie

    data = seed_tiff.read_bytes()
    bo, entries, _ = tiff_entries(data)
    hits = [e for e in entries if e.tag == tag and e.ifd == 0]
    if not hits:
        return
    e = hits[0]
    b = bytearray(data)
    width = {3: 2, 4: 4}.get(e.type, 4)
    b[e.value_pos:e.value_pos + width] = struct.pack(bo + {2: "H", 4: "I"}[width], value & (2**(8 * width) - 1))
    p = tmp_path_factory.mktemp("tag") / "masks.tif"
    p.write_bytes(bytes(b))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EpitoolWarning)   # a valid outcome, one line on the CLI
        try:
            _run_movie()(p, p.parent)
        except InputError as exc:
            assert "\n" not in str(exc)


_SCENE_KEYS = [("tissue", k) for k in ("cells", "density", "aspect", "noise", "lloyd", "seed", "initial")] + \
    [("mechanics", k) for k in ("K", "Gamma", "A0", "p0", "zeta")] + \
    [("topology", k) for k in ("t1_threshold", "t1_length", "t1_every", "check_every")] + \
    [("run", k) for k in ("steps", "dt", "seed", "guard", "threads", "substeps", "method")] + \
    [("record", k) for k in ("every", "chunk", "polygons")]
_VALUES = st.one_of(st.floats(), st.integers(-2**70, 2**70), st.sampled_from(INTERESTING_TEXT),
                    st.booleans(), st.just(10_000_000), st.just(0), st.just(-1))


@HYP(300)
@given(key=st.sampled_from(_SCENE_KEYS), value=_VALUES)
def test_any_scene_value_is_a_scene_or_a_one_line_error(key, value):
    from epimodel.scene import Scene

    section, name = key
    try:
        s = Scene.from_dict({section: {name: value}})
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    # accepted: finite, in range, and small enough for the memory budget
    t, m, r = s.tissue, s.mechanics, s.run
    assert t.cells >= 4 and math.isfinite(m.K) and m.K >= 0 and r.dt > 0 and math.isfinite(r.dt)
    assert t.cells * 2048 <= limits.memory_budget(None).bytes


@pytest.mark.parametrize("override, expect", [
    ("tissue.cells=10000000", "estimated"),
    ("mechanics.K=nan", "mechanics.K"),
    ("mechanics.K=-1", "mechanics.K"),
    ("mechanics.zeta=0", "mechanics.zeta"),
    ("run.dt=nan", "run.dt"),
    ("tissue.aspect=1e-300", "less than 2 cells across"),
    ("tissue.density=1e6", "every edge would flip"),
    ("mechanics.K=1e300", "beyond float64"),
    ("run.seed=-1", "run.seed"),
    ("tissue.lloyd=100000", "tissue.lloyd"),
    ("run.threads=4096", "run.threads"),
])
def test_scene_values_beyond_their_limits_are_refused_before_the_run(override, expect):
    from epimodel.scene import Scene

    with pytest.raises(InputError, match=expect.replace(".", r"\.")) as info:
        Scene.from_dict({}, overrides=[override])
    assert "\n" not in str(info.value)


def test_huge_dt_stops_at_the_first_step_and_zero_moduli_run_stably():
    import importlib

    from epimodel.scene import Scene

    sim = importlib.import_module("epimodel.simulate")
    base = {"tissue": {"cells": 16, "seed": 1}, "run": {"steps": 30}, "effects": {"motility": {}}}
    s = Scene.from_dict(base, overrides=["run.dt=1e6"])
    st_ = sim.State(s)
    with pytest.raises(InputError, match="use run.dt <="):
        sim.advance(st_, s, 30)
    s = Scene.from_dict(base, overrides=["mechanics.K=0", "mechanics.Gamma=0"])
    st_ = sim.State(s)
    sim.advance(st_, s, 30)
    assert np.all(np.isfinite(st_.mesh.pos)) and st_.step == 30


_SPOT_KEYS = ("ID", "FRAME", "POSITION_X", "POSITION_Y", "AREA", "RADIUS")


@HYP(80)
@given(spot=st.integers(0, 20), key=st.sampled_from(_SPOT_KEYS + ("SPOT_SOURCE_ID", "TRACK_ID")),
       value=st.one_of(st.sampled_from(INTERESTING_TEXT), st.floats().map(repr),
                       st.integers(-2**70, 2**70).map(str), st.none()))
def test_any_trackmate_attribute(tmp_path_factory, spot, key, value):
    import re

    from epitool.trackio import read_trackmate_xml

    text = trackmate_xml()
    pattern = {"SPOT_SOURCE_ID": r'SPOT_SOURCE_ID="[^"]*"', "TRACK_ID": r' TRACK_ID="[^"]*"'}.get(
        key, rf'(?<=<Spot ID="{spot}" )|ID="{spot}" ')
    if key in _SPOT_KEYS:
        m = re.search(rf'<Spot ID="{spot}" [^>]*>', text)
        if m is None:
            return
        tag = m.group(0)
        if value is None:
            new = re.sub(rf' {key}="[^"]*"', "", tag)
        else:
            new = re.sub(rf'(?<= ){key}="[^"]*"', f'{key}="{value}"', tag)
        text = text.replace(tag, new)
    else:
        hits = list(re.finditer(pattern, text))
        m = hits[spot % len(hits)]
        text = text[:m.start()] + ("" if value is None else f' {key.strip()}="{value}"'.lstrip(
            " " if key == "SPOT_SOURCE_ID" else "")) + text[m.end():]
    p = tmp_path_factory.mktemp("tm") / "tracks.xml"
    p.write_text(text)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EpitoolWarning)
            df = read_trackmate_xml(p)
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    assert np.isfinite(df[["y", "x"]].to_numpy()).all()


def test_entity_expansion_stays_refused(tmp_path):
    from epitool.fuzz import ENTITY_BOMB
    from epitool.trackio import read_trackmate_xml

    body = trackmate_xml().split("?>", 1)[1].replace('spatialunits="', 'spatialunits="&i;', 1)
    p = tmp_path / "bomb.xml"
    p.write_text(ENTITY_BOMB + body)
    tracemalloc.start()
    with pytest.raises(InputError, match="cannot read as XML"):
        read_trackmate_xml(p)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50e6       # 10**9 characters if expanded


_ANALYSIS_KEYS = [("input", "kind"), ("input", "pixel_size"), ("input", "max_memory"),
                  ("input", "axes"), ("measure", "min_area"), ("lisa", "permutations"),
                  ("lisa", "alpha"), ("dynamics", "max_disp"), ("oscillations", "skip"),
                  ("segment", "cell_diameter"), ("nosuch", "x"), ("lisa", "nosuch")]


@HYP(150)
@given(key=st.sampled_from(_ANALYSIS_KEYS), value=_VALUES)
def test_any_analysis_option_is_a_config_or_a_one_line_error(key, value):
    from epitool.pipeline import AnalysisConfig

    try:
        AnalysisConfig.from_tables({key[0]: {key[1]: value}})
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc)
