"""The stage API: settings dataclasses, the front ends generated from them, analyze's cache.

References: the stage results are compared with direct calls of the analysis functions
(the stage adds no arithmetic of its own); cache behaviour is checked by which stages a
re-run recomputes.
"""

import argparse
import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

import epitool
from epitool import stages as S
from epitool.cli import build_parser, main
from epitool.io import write_tiff
from epitool.pipeline import Analysis, AnalysisConfig, analyze
from epitool.settings import SettingsError, from_mapping, settings_key
from epitool.synthetic import voronoi_tissue

SUBCOMMAND_SETTINGS = {"segment": S.SegmentSettings, "measure": S.MeasureSettings,
                       "lisa": S.LisaSettings, "track": S.TrackSettings,
                       "dynamics": S.DynamicsSettings, "oscillations": S.OscillationSettings}


@pytest.fixture(scope="module")
def movie_path(tmp_path_factory):
    d = tmp_path_factory.mktemp("movie")
    lab = np.stack([voronoi_tissue((64, 64), 16, seed=s % 2) for s in range(8)])
    return write_tiff(d / "t_masks.tif", lab, pixel_size=0.5, frame_interval=2.0, kind="labels")


def _subparser(name):
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


# --------------------------------------------------------------------------- one source of truth
@pytest.mark.parametrize("name", sorted(SUBCOMMAND_SETTINGS))
def test_every_setting_is_a_cli_option_with_its_default_in_the_help(name):
    cls = SUBCOMMAND_SETTINGS[name]
    p = _subparser(name)
    by_dest = {a.dest: a for a in p._actions}
    for f in dataclasses.fields(cls):
        assert f.name in by_dest, f"{name}: setting {f.name} has no command-line option"
        act = by_dest[f.name]
        assert act.default is None     # not given -> the dataclass default
        assert f.metadata["help"] in act.help
        if f.default not in (None, dataclasses.MISSING) and not isinstance(f.default, bool):
            shown = ",".join(map(str, f.default)) if isinstance(f.default, tuple) else str(f.default)
            assert f"(default {shown})" in act.help
    for f in dataclasses.fields(S.ReadSettings):
        assert f.name in by_dest


def test_defaults_are_stated_once():
    # the contact gap: one constant, used by every settings class and function signature
    import inspect

    from epitool.contacts import DEFAULT_GAP, contacts
    from epitool.measure import measure_cells

    assert S.MeasureSettings().gap == S.LisaSettings().gap == DEFAULT_GAP
    assert inspect.signature(contacts).parameters["gap"].default == DEFAULT_GAP
    assert inspect.signature(measure_cells).parameters["gap"].default == DEFAULT_GAP
    # the tracking fields of the dynamics stage are TrackSettings' own
    for name in ("min_iou", "mode", "max_gap", "min_area"):
        a = S.DynamicsSettings.__dataclass_fields__[name]
        b = S.TrackSettings.__dataclass_fields__[name]
        assert a.default == b.default and a.metadata["help"] == b.metadata["help"]


def test_bad_values_name_the_option_in_each_interface(movie_path, tmp_path, capsys):
    with pytest.raises(SettingsError, match=r"^min_iou: must be <= 1; got 2$"):
        S.TrackSettings(min_iou=2.0)
    with pytest.raises(epitool.InputError, match=r"\[lisa\] permutatons: unknown option; did you mean permutations"):
        from_mapping(S.LisaSettings, {"permutatons": 9}, section="lisa")
    with pytest.raises(epitool.InputError, match=r"\[lisa\] permutations: must be an integer; got 'lots'"):
        from_mapping(S.LisaSettings, {"permutations": "lots"}, section="lisa")
    # CLI: the flag; --set: the override as typed
    assert main(["track", str(movie_path), "--out", str(tmp_path / "t"), "--min-iou", "2"]) == 2
    assert "--min-iou: must be <= 1" in capsys.readouterr().err
    assert main(["analyze", str(movie_path), "--out", str(tmp_path / "a"),
                 "--set", "dynamics.min_iou=2"]) == 2
    err = capsys.readouterr().err
    assert "--set dynamics.min_iou=2: must be <= 1; got 2" in err
    assert not (tmp_path / "a").exists() and not (tmp_path / "t").exists()
    # a run-time settings error on the CLI names the flag too
    assert main(["lisa", str(movie_path), "--out", str(tmp_path / "l"), "--value", "nope"]) == 2
    assert "--value: 'nope' is no column" in capsys.readouterr().err
    # ... and in analyze it is the stage's TOML key after the stage, once
    assert main(["analyze", str(movie_path), "--out", str(tmp_path / "v"),
                 "--set", "lisa.value=nope"]) == 2
    err = capsys.readouterr().err
    assert "error: [lisa] value: 'nope' is no column" in err and "[lisa] [lisa]" not in err


def test_settings_key_ignores_order_and_follows_values():
    a = from_mapping(S.LisaSettings, {"permutations": 99, "alpha": 0.01}, section="lisa")
    b = from_mapping(S.LisaSettings, {"alpha": 0.01, "permutations": 99}, section="lisa")
    assert a == b and settings_key(a) == settings_key(b)
    assert settings_key(a) != settings_key(dataclasses.replace(a, seed=1))
    # integer given for a float, list for a tuple: the same settings as the typed values
    assert from_mapping(S.LisaSettings, {"alpha": 1}, section="lisa").alpha == 1.0
    assert from_mapping(S.OscillationSettings, {"grid": [8, 4]}, section="o").grid == (8, 4)


def test_analyze_help_lists_every_config_key(capsys):
    with pytest.raises(SystemExit):
        main(["analyze", "--help"])
    out = capsys.readouterr().out
    for sec, cls in S.STAGE_SETTINGS.items():
        assert f"[{sec}]" in out
        for f in dataclasses.fields(cls):
            assert f"  {f.name} = " in out, (sec, f.name)


# --------------------------------------------------------------------------- library results
def test_run_functions_equal_direct_calls(movie_path):
    from epitool.contacts import contacts
    from epitool.dynamics import lag_statistics, structure_factor
    from epitool.measure import measure_cells
    from epitool.spatial import lisa

    movie = S.read_input(movie_path)
    m = S.run_measure(movie)
    pd.testing.assert_frame_equal(m.cells, measure_cells(movie))
    res = S.run_lisa(movie, m.cells, S.LisaSettings(permutations=99, seed=3))
    values = m.cells.assign(inv_area=1.0 / m.cells["area"]).set_index(["frame", "label"])["inv_area"]
    ref = lisa(values, contacts(movie), permutations=99, seed=np.random.default_rng(3))
    assert res.value == "inv_area"
    pd.testing.assert_frame_equal(res.lisa, ref)
    dyn = S.run_dynamics(movie, S.DynamicsSettings(ageing_windows=0))
    sk = structure_factor(dyn.tracks, box=(32.0, 32.0))
    assert dyn.k_peak == sk.k_peak and dyn.spacing == sk.spacing
    assert dyn.a == pytest.approx(0.3 * sk.spacing)
    ref = lag_statistics(dyn.tracks, a=dyn.a, k=dyn.k, frame_interval=2.0)
    pd.testing.assert_frame_equal(dyn.lag_statistics, ref)
    assert np.allclose(dyn.lag_statistics["lag_time"], 2.0 * dyn.lag_statistics["lag"])


def test_stage_min_area_may_only_drop_more_cells(movie_path):
    movie = S.read_input(movie_path)
    cells = S.run_measure(movie, S.MeasureSettings(min_area=5.0)).cells
    with pytest.raises(SettingsError, match="below the cell table's min_area 5"):
        S.run_lisa(movie, cells, S.LisaSettings(min_area=1.0, permutations=0), cells_min_area=5.0)
    big = S.run_lisa(movie, cells, S.LisaSettings(min_area=60.0, permutations=0), cells_min_area=5.0)
    assert big.cells["area"].min() >= 60.0 and len(big.cells) < len(cells)


# --------------------------------------------------------------------------- analyze
def _statuses(a: Analysis):
    return {k: v["status"] for k, v in a.stages.items()}


def test_analyze_returns_tables_and_recomputes_exactly_the_dependents(movie_path, tmp_path):
    out = tmp_path / "rep"
    cfg = tmp_path / "c.toml"
    cfg.write_text("[lisa]\npermutations = 19\nalpha = 0.1\n[oscillations]\ngrid = [4]\nfigures = false\n"
                   "[dynamics]\nageing_windows = 0\n")
    a = analyze(movie_path, out, config=cfg)
    assert isinstance(a, Analysis) and set(_statuses(a).values()) == {"computed"}
    on_disk = pd.read_parquet(out / "measure" / "cells.parquet")
    pd.testing.assert_frame_equal(a.cells, on_disk)
    pd.testing.assert_frame_equal(a.lisa.moran, pd.read_parquet(out / "lisa" / "moran.parquet"))
    assert len(a.oscillations.tiles) == 16 and a.dynamics.k_peak > 0
    # the same keys in another order: nothing recomputed, and the tables come back from disk
    cfg.write_text("[dynamics]\nageing_windows = 0\n[oscillations]\nfigures = false\ngrid = [4]\n"
                   "[lisa]\nalpha = 0.1\npermutations = 19\n")
    b = analyze(movie_path, out, config=cfg)
    assert set(_statuses(b).values()) == {"cached"}
    pd.testing.assert_frame_equal(b.lisa.lisa, a.lisa.lisa)
    pd.testing.assert_frame_equal(b.dynamics.lag_statistics, a.dynamics.lag_statistics)
    assert b.dynamics.a == a.dynamics.a and b.lisa.value == a.lisa.value
    # a LISA value: only lisa
    c = analyze(movie_path, out, config=cfg, overrides=["lisa.permutations=29"])
    assert _statuses(c) == {"measure": "cached", "lisa": "computed", "dynamics": "cached",
                            "oscillations": "cached"}
    # the measure stage feeds lisa and dynamics, not oscillations
    d = analyze(movie_path, out, config=cfg, overrides=["lisa.permutations=29", "measure.gap=1"])
    assert _statuses(d) == {"measure": "computed", "lisa": "computed", "dynamics": "computed",
                            "oscillations": "cached"}
    # the input's calibration feeds every stage
    e = analyze(movie_path, out, config=cfg, overrides=["lisa.permutations=29", "measure.gap=1",
                                                         "input.pixel_size=0.25"])
    assert set(_statuses(e).values()) == {"computed"}
    assert e.cells["area"].sum() == pytest.approx(a.cells["area"].sum() / 4)
    # an explicit default is the same setting as the default left out
    f = analyze(movie_path, out, config=cfg, overrides=["lisa.permutations=29", "measure.gap=1",
                                                         "input.pixel_size=0.25", "lisa.value=inv_area",
                                                         "lisa.seed=0"])
    assert set(_statuses(f).values()) == {"cached"}
    state = json.loads((out / "stages.json").read_text())
    assert state["lisa"]["settings"]["value"] == "inv_area"


def test_analyze_config_object_and_skip(movie_path, tmp_path):
    cfg = AnalysisConfig(lisa=S.LisaSettings(permutations=0), skip=frozenset({"dynamics", "oscillations"}))
    a = analyze(movie_path, tmp_path / "o", config=cfg)
    assert _statuses(a) == {"measure": "computed", "lisa": "computed", "dynamics": "skipped",
                            "oscillations": "skipped"}
    assert a.dynamics is None and a.stages["dynamics"]["reason"] == "skip = true in the config"
    assert AnalysisConfig.from_tables(cfg.tables()) == cfg


def _parquet(df):
    import io

    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return pd.read_parquet(buf)


def test_analyze_reuses_the_cell_table_with_the_standalone_results(tmp_path):
    """lisa and dynamics inside analyze use the measure stage's table: the same tables as the
    subcommands give alone; a larger lisa min_area filters that table (same LISA as
    `epitool lisa --min-area`)."""
    from epitool.benchmarks.bench_e2e import make_movie

    lab, img, _ = make_movie(tmp_path / "m", (96, 96), 20, 4, seed=3)
    lab, img = str(lab), str(img)
    cfg = {"input": {"images": img}, "lisa": {"permutations": 99, "maps": False},
           "dynamics": {"plots": False}, "oscillations": {"skip": True}}
    a = analyze(lab, tmp_path / "a", config=cfg)
    state = json.loads((tmp_path / "a" / "stages.json").read_text())
    assert state["lisa"]["settings"]["value"] == "mean_actin"
    assert main(["lisa", lab, "--images", img, "--value", "mean_actin", "--permutations", "99",
                 "--no-maps", "--out", str(tmp_path / "l")]) == 0
    assert main(["dynamics", lab, "--images", img, "--no-plots", "--out", str(tmp_path / "d")]) == 0
    for name in ("cells", "lisa", "moran", "correlogram"):
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a" / "lisa" / f"{name}.parquet"),
                                      pd.read_parquet(tmp_path / "l" / f"{name}.parquet"))
    for name in ("tracks", "lag_statistics", "velocities"):
        x = pd.read_parquet(tmp_path / "a" / "dynamics" / f"{name}.parquet")
        y = pd.read_parquet(tmp_path / "d" / f"{name}.parquet")
        pd.testing.assert_frame_equal(x, y)
    # in memory against disk, through the same parquet round trip (string dtype, missing = NaN)
    pd.testing.assert_frame_equal(_parquet(a.lisa.lisa), pd.read_parquet(tmp_path / "l" / "lisa.parquet"))
    # a larger min_area in lisa than in measure: the measure table, filtered
    cfg2 = {**cfg, "lisa": {**cfg["lisa"], "min_area": 40.0}}
    b = analyze(lab, tmp_path / "a2", config=cfg2)
    assert main(["lisa", lab, "--images", img, "--value", "mean_actin", "--permutations", "99",
                 "--no-maps", "--min-area", "40", "--out", str(tmp_path / "l2")]) == 0
    assert b.lisa.cells["area"].min() >= 40.0 and len(b.lisa.cells) < len(a.cells)
    for name in ("lisa", "moran", "correlogram"):
        pd.testing.assert_frame_equal(_parquet(getattr(b.lisa, name)),
                                      pd.read_parquet(tmp_path / "l2" / f"{name}.parquet"))


def test_an_input_warning_names_a_stage_option_as_that_stages_set():
    from epitool.errors import EpitoolWarning, opt
    from epitool.pipeline import warning_line

    w = S.StageWarning(EpitoolWarning(f"frames 3-4 are missing; {opt('max_gap', 1)} closes gaps; "
                                      f"or {opt('kind', 'labels')}"))
    assert str(w) == "frames 3-4 are missing; max_gap=1 closes gaps; or kind='labels'"
    assert w.render("cli") == "frames 3-4 are missing; --max-gap 1 closes gaps; or --kind labels"
    # epitool analyze: the reading warning has no stage; max_gap is the dynamics stage's
    assert warning_line(w) == ("frames 3-4 are missing; --set dynamics.max_gap=1 closes gaps; "
                               "or --kind labels")
    assert warning_line(w, "dynamics").startswith("[dynamics] frames 3-4")
