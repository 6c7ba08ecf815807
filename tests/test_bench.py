"""``epitool bench``: the quick suite runs whole and writes its tables; failures are reported.

The quick suite is run once (a module-scoped fixture) in a child process, exactly as a
user types it; the checks look at what it wrote (tables, plots, results.json), never at
its timings.
"""

from __future__ import annotations

import json
import subprocess
import sys
import types

import pytest

from epitool import bench
from epitool.cli import main


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "results"
    proc = subprocess.run([sys.executable, "-m", "epitool", "bench", "all", "--quick", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    return out, proc


def test_quick_suite_finishes_with_every_module(quick_run):
    out, proc = quick_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    installed = [m for m in bench.MODULES if bench.import_benchmark(m) is not None]
    assert set(installed) >= {"measure", "segment", "render", "spatial", "tracking", "dynamics",
                              "oscillations", "model", "e2e"}
    assert list(res["modules"]) == list(bench.MODULES)
    for name in installed:
        assert res["modules"][name]["status"] == "ok", (name, res["modules"][name])
    assert res["failed"] == []
    assert res["machine"]["cores"] >= 1 and "numpy" in res["machine"]["libraries"]


def test_quick_suite_writes_its_tables(quick_run):
    out, _ = quick_run
    report = (out / "BENCHMARKS.md").read_text()
    assert "Machine:" in report and "epitool bench all --quick" in report
    tables = bench.parse_tables(report)
    titles = " ".join(t["title"] for t in tables).lower()
    heads = " ".join(" ".join(t["headers"]) for t in tables).lower()
    # one module's own folder per benchmark, with its Markdown
    for name in ("measure", "spatial", "tracking", "oscillations", "model", "e2e"):
        assert list((out / name).glob("*.md")), name
    # speed against every peer, as ratios (the numbers themselves are not checked)
    for peer in ("tyssue", "esda", "pyboat", "laptrack", "skimage"):
        assert peer in heads or peer in titles or peer in report.lower(), peer
    assert "contact graph" in report.lower() and "rag" in report.lower()
    # accuracy versus time, every knob
    for knob in ("dt", "t1_threshold", "permutations", "n_periods", "ridge", "px per diameter",
                 "min_iou", "mode", "smoothing sigma"):
        assert knob in heads, knob
    # the end-to-end split by stage and the fitted scaling exponents
    e2e = [t for t in tables if t["headers"][:2] == ["stage", "seconds"]]
    assert e2e and {r[0] for r in e2e[0]["rows"]} >= {"measure", "lisa", "dynamics", "oscillations"}
    expo = [t for t in tables if t["rows"] and t["rows"][-1][0] == "**exponent b**"]
    assert {t["headers"][0] for t in expo} >= {"cells", "frames"}
    res = json.loads((out / "results.json").read_text())
    e2e_res = res["modules"]["e2e"]["result"]
    assert set(e2e_res["e2e"]["per_stage_seconds"]) == {"measure", "lisa", "dynamics", "oscillations"}
    assert e2e_res["e2e"]["peak_rss_mb"] > 0
    # PNG plots: accuracy versus time, peer ratios, and the end-to-end figures
    pngs = {p.name for p in (out / "plots").glob("*.png")}
    assert {"e2e_stages.png", "e2e_scaling.png"} <= pngs
    assert any(n.startswith("tracking_") for n in pngs) and any(n.startswith("spatial_") for n in pngs)
    for p in (out / "plots").glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_failing_benchmark_is_reported_and_others_run(tmp_path, monkeypatch):
    def ok_run(quick, out):
        (out / "bench_fake_ok.md").write_text("## ok\n\n| knob | seconds | error |\n|---|---|---|\n"
                                              "| 1 | 0.1 | 0.5 |\n| 2 | 0.2 | 0.25 |\n")
        return {"value": 1.5, "array": [1, 2]}

    def bad_run(quick, out):
        raise RuntimeError("deliberate failure")

    fakes = {"good": types.SimpleNamespace(run=ok_run), "bad": types.SimpleNamespace(run=bad_run)}
    monkeypatch.setattr(bench, "import_benchmark", lambda name: fakes.get(name))
    monkeypatch.setattr(bench, "MODULES", ("bad", "good", "absent"))
    summary = bench.run_suite("all", quick=True, out=tmp_path / "r", modules=("bad", "good", "absent"),
                              quiet=True)
    assert summary["failed"] == ["bad"]
    assert summary["modules"]["good"]["status"] == "ok"
    assert summary["modules"]["good"]["result"] == {"value": 1.5, "array": [1, 2]}
    assert summary["modules"]["absent"]["status"] == "missing"
    report = (tmp_path / "r" / "BENCHMARKS.md").read_text()
    assert "bad: FAILED" in report and "deliberate failure" in report and "| knob | seconds |" in report
    # the CLI exits non-zero when a benchmark failed
    assert main(["bench", "--only", "bad,good", "--out", str(tmp_path / "c")]) == 1


def test_unknown_module_is_an_input_error(tmp_path, capsys):
    assert main(["bench", "--only", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown benchmark" in capsys.readouterr().err


def test_parse_tables_and_plot(tmp_path):
    md = ("# A\n\n### Accuracy versus time: knob\n\n| knob | time (s) | error |\n|---|---:|---:|\n"
          "| 1 | 0.5 | 0.1 |\n| 2 | 1.0 | 0.05 |\n\ntext\n\n## Speed\n\n| case | ours (s) | speed-up |\n"
          "|---|---|---|\n| a | 0.1 | 12x |\n| b | 0.2 | 3.5x |\n")
    tabs = bench.parse_tables(md)
    assert [t["title"] for t in tabs] == ["Accuracy versus time: knob", "Speed"]
    assert tabs[0]["headers"] == ["knob", "time (s)", "error"] and tabs[0]["rows"][1] == ["2", "1.0", "0.05"]
    paths = bench.plot_tables("x", md, tmp_path)
    assert len(paths) == 2 and all(p.is_file() for p in paths)


def _small_movie(folder):
    from epitool.benchmarks.bench_e2e import make_movie

    lab, img, _ = make_movie(folder, (96, 96), 20, 4, seed=3)
    return str(lab), str(img)


def test_analyze_reuses_the_cell_table_with_identical_results(tmp_path):
    """lisa and dynamics inside analyze read measure's table (--cells): same tables as alone."""
    import pandas as pd

    from epitool.pipeline import analyze

    lab, img = _small_movie(tmp_path / "m")
    cfg = {"lisa": {"permutations": 99, "no_maps": True}, "dynamics": {"no_plots": True},
           "oscillations": {"skip": True}}
    analyze(lab, tmp_path / "a", config=cfg, calibration={"images": img}, quiet=True)
    state = json.loads((tmp_path / "a" / "stages.json").read_text())
    assert "--cells" in state["lisa"]["argv"] and "--cells" in state["dynamics"]["argv"]
    assert main(["lisa", lab, "--images", img, "--value", "mean_actin", "--permutations", "99",
                 "--no-maps", "--out", str(tmp_path / "l")]) == 0
    assert main(["dynamics", lab, "--images", img, "--no-plots", "--out", str(tmp_path / "d")]) == 0
    for name in ("cells", "lisa", "moran", "correlogram"):
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a" / "lisa" / f"{name}.parquet"),
                                      pd.read_parquet(tmp_path / "l" / f"{name}.parquet"))
    for name in ("tracks", "lag_statistics", "velocities"):
        a = pd.read_parquet(tmp_path / "a" / "dynamics" / f"{name}.parquet")
        b = pd.read_parquet(tmp_path / "d" / f"{name}.parquet")
        pd.testing.assert_frame_equal(a, b)
        assert a.attrs == b.attrs
    # a different min_area in lisa than in measure: lisa measures for itself
    cfg2 = {**cfg, "lisa": {**cfg["lisa"], "min_area": 5.0}}
    analyze(lab, tmp_path / "a2", config=cfg2, calibration={"images": img}, quiet=True)
    state = json.loads((tmp_path / "a2" / "stages.json").read_text())
    assert "--cells" not in state["lisa"]["argv"] and "--cells" in state["dynamics"]["argv"]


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
            (out / f"bench_{tag}.md").write_text(f"## {tag} v{len(calls)}\n\n| case | speed-up |\n"
                                                 f"|---|---|\n| a | {len(calls)}0x |\n| b | 2x |\n")
            return {}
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
