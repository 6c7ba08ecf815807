"""``epitool bench``: the quick suite runs whole and writes its tables; failures are reported.

The quick suite is run once (a module-scoped fixture) in a child process, exactly as a
user types it; the checks look at what it wrote (the table records in results.json, the
report rendered from them, the plots), never at its timings. The records themselves
(:class:`epitool.bench.Table`: rendering, checks, round trip, plots) are tested on small
hand-made tables.
"""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path

import pytest

from epitool import bench
from epitool.bench import Column, Table
from epitool.cli import main


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "results"
    # every module but those whose quick runs are themselves the subject of their own tests
    # (tests/test_sweep.py starts a Dask cluster, tests/test_theory.py relaxes tissues,
    # tests/test_fuzz.py runs the mutation corpus, tests/test_bigmovie.py runs the bigmovie
    # benchmark's quick mode through the runner): the runner, the records and the report
    # are the same for every module
    proc = subprocess.run([sys.executable, "-m", "epitool", "bench", "all", "--quick", "--only",
                           ",".join(QUICK_MODULES), "--out", str(out)],
                          capture_output=True, text=True, timeout=900)
    return out, proc


QUICK_MODULES = [m for m in bench.MODULES if m not in ("sweep", "theory", "fuzz", "bigmovie", "figures")]


def test_quick_suite_finishes_with_every_module(quick_run):
    out, proc = quick_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    installed = [m for m in QUICK_MODULES if bench.import_benchmark(m) is not None]
    assert set(installed) >= {"measure", "segment", "render", "spatial", "tracking", "dynamics",
                              "oscillations", "model", "e2e"}
    assert list(res["modules"]) == QUICK_MODULES
    for name in installed:
        assert res["modules"][name]["status"] == "ok", (name, res["modules"][name])
    assert res["failed"] == []
    assert res["machine"]["cores"] >= 1 and "numpy" in res["machine"]["libraries"]


def _tables(res) -> list[Table]:
    return [Table.from_dict(t) for e in res["modules"].values() if e["status"] == "ok"
            for t in e["result"]["tables"]]


def test_quick_suite_writes_its_tables(quick_run):
    out, _ = quick_run
    report = (out / "BENCHMARKS.md").read_text()
    assert "Machine:" in report and "epitool bench all --quick" in report
    res = json.loads((out / "results.json").read_text())
    tables = _tables(res)
    titles = " ".join(t.title for t in tables).lower()
    heads = " ".join(c.name for t in tables for c in t.columns).lower()
    # the report holds each module's Markdown as rendered from its records, and the module's
    # own file is the same text
    for name, e in res["modules"].items():
        if e["status"] == "ok":
            assert e["result"]["tables"], name
            text = bench.render_markdown(e["result"])
            assert text in report, name
            assert text in "".join(p.read_text() for p in (out / name).glob("*.md")), name
    # every kind of table is there, and each names its plotted columns
    kinds = {t.kind for t in tables}
    assert {"accuracy_vs_time", "ratio", "scaling"} <= kinds
    # one module's own folder per benchmark, with its Markdown
    for name in ("measure", "spatial", "tracking", "oscillations", "model", "e2e"):
        assert list((out / name).glob("*.md")), name
    # speed against every peer, as ratios (the numbers themselves are not checked)
    for peer in ("tyssue", "esda", "pyboat", "laptrack", "skimage"):
        assert peer in heads or peer in titles or peer in report.lower(), peer
    assert "contact graph" in report.lower() and "rag" in report.lower()
    # accuracy versus time, every knob
    for knob in ("dt", "t1_threshold", "permutations", "n_periods", "ridge", "px per diameter",
                 "min_iou", "mode", "d / d_true", "merge cost", "h-minima h"):
        assert knob in heads, knob
    # the end-to-end split by stage and the fitted scaling exponents
    e2e = [t for t in tables if [c.name for c in t.columns[:2]] == ["stage", "seconds"]]
    assert e2e and {r[0] for r in e2e[0].rows} >= {"measure", "lisa", "dynamics", "oscillations"}
    expo = [t for t in tables if t.kind == "scaling" and t.rows[-1][0] == "**exponent b**"]
    assert {t.size for t in expo} >= {"cells", "frames"}
    e2e_res = res["modules"]["e2e"]["result"]
    assert set(e2e_res["e2e"]["per_stage_seconds"]) == {"measure", "lisa", "dynamics", "oscillations"}
    assert e2e_res["e2e"]["peak_rss_mb"] > 0
    # the headline: one line per ratio (not 1) of every ratio table, from the records
    assert "## Headline figures" in report
    assert "- tracking: Tracking speed" in report and "laptrack / this **" in report
    # PNG plots: accuracy versus time, peer ratios, scaling, and the end-to-end stages
    pngs = {p.name for p in (out / "plots").glob("*.png")}
    assert "e2e_stages.png" in pngs
    assert any(n.startswith("e2e_") and "scaling" in n for n in pngs)
    assert any(n.startswith("tracking_") for n in pngs) and any(n.startswith("spatial_") for n in pngs)
    listed = {Path(p).name for e in res["modules"].values() for p in e.get("plots", [])}
    assert listed == pngs and all(f"]({'plots/' + n})" in report for n in pngs)
    for p in (out / "plots").glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _knob_table(title="ok"):
    return Table(title, ["knob", Column("seconds", "s"), "error"], [[1, 0.1, 0.5], [2, 0.2, 0.25]],
                 kind="accuracy_vs_time", time=["seconds"], accuracy=["error"], labels=["knob"])


def test_failing_benchmark_is_reported_and_others_run(tmp_path, monkeypatch):
    def ok_run(quick, out):
        return {"value": 1.5, "array": [1, 2], "title": "ok", "tables": [_knob_table()]}

    def bad_run(quick, out):
        raise RuntimeError("deliberate failure")

    def no_records(quick, out):
        return {"value": 1.0}

    fakes = {"good": types.SimpleNamespace(run=ok_run), "bad": types.SimpleNamespace(run=bad_run),
             "bare": types.SimpleNamespace(run=no_records)}
    monkeypatch.setattr(bench, "import_benchmark", lambda name: fakes.get(name))
    monkeypatch.setattr(bench, "MODULES", ("bad", "good", "bare", "absent"))
    summary = bench.run_suite("all", quick=True, out=tmp_path / "r",
                              modules=("bad", "good", "bare", "absent"), quiet=True)
    assert summary["failed"] == ["bad", "bare"]
    assert summary["modules"]["good"]["status"] == "ok"
    result = summary["modules"]["good"]["result"]
    assert result["value"] == 1.5 and result["array"] == [1, 2]
    assert result["tables"] == [_knob_table().to_dict()]
    assert summary["modules"]["good"]["plots"] == ["plots/good_00_ok.png"]
    assert "must return a dict with a list of tables" in summary["modules"]["bare"]["error"]
    assert summary["modules"]["absent"]["status"] == "missing"
    report = (tmp_path / "r" / "BENCHMARKS.md").read_text()
    assert "bad: FAILED" in report and "deliberate failure" in report
    assert "## ok\n\n### ok\n\n| knob | seconds | error |\n|---:|---:|---:|\n| 1 | 0.1 | 0.5 |" in report
    # the CLI exits non-zero when a benchmark failed
    assert main(["bench", "--only", "bad,good", "--out", str(tmp_path / "c")]) == 1


def test_unknown_module_is_an_input_error(tmp_path, capsys):
    assert main(["bench", "--only", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown benchmark" in capsys.readouterr().err


def _records():
    acc = Table("Accuracy versus time: knob", ["knob", Column("time (s)", "s", "{:.2f}"), "error"],
                [[1, 0.5, 0.1], [2, 1.0, 0.05], ["ref", 9.0, None]], kind="accuracy_vs_time",
                time="time (s)", accuracy=["error"], notes="text")
    speed = Table("Speed", ["case", Column("ours (s)", "s"), Column("speed-up", "x", "{:.1f}x")],
                  [["a", 0.1, 12.0], ["b", 0.2, 3.5], ["peer", 0.7, 1.0]], kind="ratio",
                  ratio=["speed-up"], level=2)
    size = Table("Scaling", ["cells", Column("measure", "s"), Column("total", "s")],
                 [[100, 0.5, 1.0], [400, 2.0, 4.1], ["**exponent b**", 1.0, 1.01]], kind="scaling",
                 size="cells", time=["measure", "total"], level=0, intro="seconds:")
    plain = Table("Checks", ["check", Column("max deviation", fmt="{:.4f}"), "ok"],
                  [["MSD", float("nan"), True], ["Fs", 0.00123, False]])
    return {"title": "A", "intro": "Machine: x", "tables": [acc, speed, size, plain], "outro": "(total 1 s)"}


def test_records_render_markdown():
    md = bench.render_markdown(_records())
    assert md == ("## A\n\nMachine: x\n\n"
                  "### Accuracy versus time: knob\n\n| knob | time (s) | error |\n|---|---:|---:|\n"
                  "| 1 | 0.50 | 0.1 |\n| 2 | 1.00 | 0.05 |\n| ref | 9.00 |  |\n\ntext\n\n"
                  "## Speed\n\n| case | ours (s) | speed-up |\n|---|---:|---:|\n| a | 0.1 | 12.0x |\n"
                  "| b | 0.2 | 3.5x |\n| peer | 0.7 | 1.0x |\n\n"
                  "seconds:\n\n| cells | measure | total |\n|---|---:|---:|\n| 100 | 0.5 | 1 |\n"
                  "| 400 | 2 | 4.1 |\n| **exponent b** | 1 | 1.01 |\n\n"
                  "### Checks\n\n| check | max deviation | ok |\n|---|---:|---|\n| MSD | nan | True |\n"
                  "| Fs | 0.0012 | False |\n\n(total 1 s)\n")
    # the headline: every ratio but the peer's own 1
    assert bench.headline("x", _records()["tables"]) == ["- x: Speed — a: speed-up **12.0x**",
                                                         "- x: Speed — b: speed-up **3.5x**"]


def test_records_round_trip_through_json():
    rec = _records()
    back = json.loads(json.dumps(bench.records(rec), allow_nan=False))
    assert back["tables"][3]["rows"][0] == ["MSD", "nan", True]
    assert bench.render_markdown(back) == bench.render_markdown(rec)
    assert [Table.from_dict(t) for t in back["tables"][:3]] == rec["tables"][:3]


def test_records_are_checked():
    with pytest.raises(ValueError, match="row of 2 cells for 3 columns"):
        Table("t", ["a", "b", "c"], [[1, 2]])
    with pytest.raises(ValueError, match="no column"):
        Table("t", ["a", "b"], [[1, 2]], kind="ratio", ratio=["c"])
    with pytest.raises(ValueError, match="one time column and accuracy columns"):
        Table("t", ["a", "b"], [[1, 2]], kind="accuracy_vs_time", time=["a"])
    with pytest.raises(ValueError, match="size column"):
        Table("t", ["a", "b"], [[1, 2]], kind="scaling", time=["b"])
    with pytest.raises(ValueError, match="not one of"):
        Table("t", ["a"], [[1]], kind="speed")


def test_plots_come_from_the_records(tmp_path):
    paths = bench.plot_tables("x", _records()["tables"], tmp_path)
    assert [p.name for p in paths] == ["x_00_accuracy_versus_time_knob.png", "x_01_speed.png",
                                       "x_02_scaling.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)


def _small_movie(folder):
    from epitool.benchmarks.bench_e2e import make_movie

    lab, img, _ = make_movie(folder, (96, 96), 20, 4, seed=3)
    return str(lab), str(img)


def test_cells_option_rejects_a_foreign_table(tmp_path, capsys):
    import pandas as pd

    lab, img = _small_movie(tmp_path / "m")
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"frame": [0, 9], "label": [1, 2], "area": [3.0, 4.0]}).to_csv(bad, index=False)
    assert main(["lisa", lab, "--value", "inv_area", "--cells", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "do not fit the movie's 4 frames" in capsys.readouterr().err
    pd.DataFrame({"frame": [0], "y": [1.0]}).to_csv(bad, index=False)
    assert main(["dynamics", lab, "--cells", str(bad), "--out", str(tmp_path / "y")]) == 2
    assert "missing column(s)" in capsys.readouterr().err
    assert main(["lisa", lab, "--value", "inv_area", "--cells", str(tmp_path / "none.parquet"),
                 "--out", str(tmp_path / "z")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_merge_reruns_one_module_and_keeps_the_others(tmp_path, monkeypatch):
    calls = []

    def make(tag):
        def run(quick, out):
            calls.append(tag)
            return {"title": f"{tag} v{len(calls)}",
                    "tables": [Table("speed", ["case", Column("speed-up", "x", "{:.0f}x")],
                                     [["a", 10.0 * len(calls)], ["b", 2.0]], kind="ratio",
                                     ratio=["speed-up"])]}
        return types.SimpleNamespace(run=run)

    fakes = {"one": make("one"), "two": make("two")}
    monkeypatch.setattr(bench, "import_benchmark", lambda name: fakes.get(name))
    monkeypatch.setattr(bench, "MODULES", ("one", "two"))
    out = tmp_path / "r"
    bench.run_suite("all", out=out, modules=("one", "two"), quiet=True, command="first command")
    bench.run_suite("all", out=out, modules=("two",), quiet=True, merge=True, report=tmp_path / "doc.md")
    report = (out / "BENCHMARKS.md").read_text()
    assert calls == ["one", "two", "two"]
    assert "## one v1" in report and "## two v3" in report and "## two v2" not in report
    assert report.index("## one v1") < report.index("## two v3")
    assert "`first command`" in report and "merged into the earlier results: two" in report
    assert "speed-up **30x**" in report and "speed-up **10x**" in report
    doc = (tmp_path / "doc.md").read_text()
    assert "r/plots/" in doc and "](plots/" not in doc


def test_merge_keeps_a_module_of_an_earlier_run_without_records(tmp_path, monkeypatch):
    """A results.json written before the records existed: its module's Markdown file is kept."""
    out = tmp_path / "r"
    (out / "old").mkdir(parents=True)
    (out / "old" / "bench_old.md").write_text("## old module\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    (out / "results.json").write_text(json.dumps(
        {"suite": "all", "quick": True, "command": "old command",
         "modules": {"old": {"status": "ok", "result": {"x": 1}, "seconds": 3.0}}}))
    new = types.SimpleNamespace(run=lambda quick, out: {"tables": [_knob_table("new")]})
    monkeypatch.setattr(bench, "import_benchmark", lambda name: new if name == "new" else None)
    monkeypatch.setattr(bench, "MODULES", ("old", "new"))
    summary = bench.run_suite("all", out=out, modules=("new",), quiet=True, merge=True)
    report = (out / "BENCHMARKS.md").read_text()
    assert summary["failed"] == [] and list(summary["modules"]) == ["old", "new"]
    assert "## old module\n\n| a | b |" in report and "### new\n\n| knob |" in report
    assert report.index("## old module") < report.index("### new") and "`old command`" in report


def test_figures_benchmark_times_a_child_and_reports_failures(tmp_path):
    # the quick figures' times are the benchmark's (the tests do not time them): a child
    # per figure, its CPU from RUSAGE_CHILDREN; a figure that fails is reported as such
    bf = bench.import_benchmark("figures")
    r = bf.time_figure(99, tmp_path / "no_such_figure")
    assert r["rc"] == 2 and "99" in r["error"] and r["wall"] > 0 and r["cpu"] >= 0
    t = bf.figures_table([r, {"figure": 4, "wall": 50.0, "cpu": 30.0, "rc": 0, "load": 1.0, "error": ""},
                          {"figure": 6, "wall": 130.0, "cpu": 60.0, "rc": 0, "load": 1.0, "error": ""}])
    assert [row[-1] for row in t.rows] == ["error", "meets", "MISSES"]
