import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from epitool import InputError
from epitool.cli import main
from epitool.io import write_tiff
from epitool.pipeline import analyze, load_config
from epitool.synthetic import membrane_image, voronoi_tissue

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"


def test_analyze_sample_and_cache(tmp_path):
    out = tmp_path / "rep"
    args = ["analyze", str(SAMPLE / "tissue_masks.tif"), "--images", str(SAMPLE / "tissue_actin.tif"),
            "--channel-names", "actin", "--out", str(out)]
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[lisa]\npermutations = 99\n[oscillations]\ngrid = [8]\n")
    assert main(args + ["--config", str(cfg)]) == 0
    st = json.loads((out / "analyze.json").read_text())["stages"]
    assert {k: v["status"] for k, v in st.items()} == {
        "measure": "computed", "lisa": "computed", "dynamics": "computed", "oscillations": "computed"}
    html = (out / "index.html").read_text()
    for ref in ("lisa/moran_scatter.png", "dynamics/msd.png", "dynamics/q.png", "lisa/maps/cluster_map_t0000.png"):
        assert ref in html and (out / ref).is_file()
    moran = pd.read_parquet(out / "lisa" / "moran.parquet")
    assert len(moran) == 12
    tiles = pd.read_parquet(out / "oscillations" / "tiles.parquet")
    assert len(tiles) == 64
    # unchanged settings: nothing recomputed; a changed stage recomputes only itself
    assert main(args + ["--config", str(cfg)]) == 0
    st = json.loads((out / "analyze.json").read_text())["stages"]
    assert {v["status"] for v in st.values()} == {"cached"}
    cfg.write_text("[lisa]\npermutations = 199\n[oscillations]\ngrid = [8]\n")
    assert main(args + ["--config", str(cfg)]) == 0
    st = json.loads((out / "analyze.json").read_text())["stages"]
    assert {k: v["status"] for k, v in st.items()} == {
        "measure": "cached", "lisa": "computed", "dynamics": "cached", "oscillations": "cached"}


def test_single_frame_skips_time_stages(tmp_path):
    lab = voronoi_tissue((80, 80), 20, seed=1)
    p = write_tiff(tmp_path / "one_masks.tif", lab[None], kind="labels")
    s = analyze(p, tmp_path / "o", config={"lisa": {"permutations": 99}}, quiet=True)
    assert s.stages["dynamics"]["status"] == "skipped"
    assert "at least 2 frames" in s.stages["dynamics"]["reason"]
    assert s.stages["lisa"]["status"] == "computed"


def test_images_only_input_is_segmented(tmp_path):
    lab = voronoi_tissue((160, 160), 40, seed=2)
    img = membrane_image(lab, width=2, blur=1.2, noise=0.02, seed=1)
    p = write_tiff(tmp_path / "membrane.tif", np.stack([img, img]).astype(np.float32), pixel_size=1.0)
    with pytest.raises(InputError, match="cell_diameter"):
        analyze(p, tmp_path / "o1", quiet=True)
    d = float(np.sqrt(160 * 160 / 40) * 1.1)
    s = analyze(p, tmp_path / "o2", config={"segment": {"cell_diameter": d}, "lisa": {"permutations": 99}},
                quiet=True)
    assert s.stages["segment"]["status"] == "computed"
    cells = pd.read_parquet(tmp_path / "o2" / "measure" / "cells.parquet")
    assert 35 <= cells.groupby("frame").size().iloc[0] <= 45


def test_refuses_foreign_folder_and_bad_config(tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "thesis.docx").write_text("precious")
    lab = voronoi_tissue((40, 40), 6, seed=1)
    p = write_tiff(tmp_path / "m_masks.tif", lab[None], kind="labels")
    with pytest.raises(InputError, match="not empty"):
        analyze(p, other, quiet=True)
    assert (other / "thesis.docx").read_text() == "precious"
    bad = tmp_path / "bad.toml"
    bad.write_text("[lsia]\nvalue = 1\n")
    with pytest.raises(InputError, match=r"unknown section \[lsia\]"):
        load_config(bad)
    bad.write_text("[lisa]\npermutatons = 9\n")
    with pytest.raises(InputError, match=r"\[lisa\]"):
        analyze(p, tmp_path / "o", config=load_config(bad), quiet=True)


def test_demo_quick_closed_loop(tmp_path):
    from epitool.demo import run_demo

    out = tmp_path / "demo"
    s = run_demo(out, quick=True, quiet=True)
    assert {v["status"] for v in s["stages"].values()} == {"computed"}
    assert (out / "index.html").is_file() and (out / "movie" / "labels.tif").is_file()
    # rendered labels are the true ids: the cell table matches the ground truth exactly in count
    truth = pd.read_parquet(out / "movie" / "truth.parquet")
    cells = pd.read_parquet(out / "measure" / "cells.parquet")
    assert len(cells) == len(truth)
    merged = cells.merge(truth, on=["frame", "label"], suffixes=("", "_true"))
    # pixel areas against exact polygon areas at 10 px per unit
    assert np.median(np.abs(merged["area"] / merged["area_true"] - 1)) < 0.03
    # the report as a browser shows it: every image decodes, every link resolves
    import re

    import browser

    html = (out / "index.html").read_text()
    for link in re.findall(r"(?:src|href)='([^'#]+)'", html):
        assert (out / link).is_file(), link
    if browser.chromium():
        status = browser.image_status(out / "index.html")
        assert len(status) == html.count("<img ") and len(status) > 20
        assert all(ok for _, ok in status), [s for s, ok in status if not ok]
    # a second demo run replaces the first
    run_demo(out, quick=True, quiet=True)
    other = tmp_path / "mine"
    other.mkdir()
    (other / "x.txt").write_text("keep")
    with pytest.raises(InputError, match="not an epitool demo folder"):
        run_demo(other, quick=True, quiet=True)


def test_bad_stage_options_are_caught_before_anything_runs(tmp_path, capsys):
    lab = np.stack([voronoi_tissue((60, 60), 10, seed=s) for s in range(3)])
    p = write_tiff(tmp_path / "m_masks.tif", lab, kind="labels")
    cfg = tmp_path / "c.toml"
    cfg.write_text("[dynamics]\nmin_iou = 2.0\n")  # parses, fails inside the stage
    out = tmp_path / "o"
    assert main(["analyze", str(p), "--out", str(out), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "[dynamics]" in err and "min_iou" in err
    assert not out.exists()  # a failed first run leaves nothing
    cfg.write_text("[lisa]\npermutations = \"lots\"\n")  # not a number: nothing runs
    assert main(["analyze", str(p), "--out", str(out), "--config", str(cfg)]) == 2
    assert "[lisa]" in capsys.readouterr().err and not out.exists()


def test_z_stack_from_the_cli(tmp_path):
    import tifffile

    lab = voronoi_tissue((40, 40), 8, seed=3).astype(np.uint16)
    z = np.stack([np.stack([lab, lab])] * 2)  # T=2, Z=2
    p = tmp_path / "tz_masks.tif"
    tifffile.imwrite(p, z, imagej=True, metadata={"axes": "TZYX"})
    assert main(["measure", str(p), "--out", str(tmp_path / "a")]) == 2
    # labels of different slices cannot be merged: a label Z stack is refused (issue 14)
    assert main(["measure", str(p), "--z-project", "max", "--out", str(tmp_path / "b")]) == 2


def test_warnings_are_recorded_per_stage_shown_in_the_report_and_printed_once(tmp_path, capsys):
    """Issue 14: warnings of reading and of the stages go to stderr once each, in the one format
    (``epitool analyze: warning: [stage] ...``, stage options as --set), into analyze.json (per
    stage; a cached stage keeps those of the run that computed it) and into the report."""
    import tifffile

    from epitool.synthetic_motion import moving_tissue

    folder = tmp_path / "masks"
    folder.mkdir()
    mt = moving_tissue((64, 64), 12, 11, seed=5, noise=0.02, shuffle_labels=False)
    for k in [1, 2, 3, 4, 6, 7, 8, 9, 10, 11]:             # frame_005 is missing
        tifffile.imwrite(folder / f"frame_{k:03d}_masks.tif", mt.labels[k - 1].astype(np.uint16))
    out = tmp_path / "rep"
    args = ["analyze", str(folder), "--out", str(out), "--set", "lisa.skip=true",
            "--set", "dynamics.skip=true", "--set", "oscillations.grid=[2]",
            "--set", "oscillations.figures=false"]
    assert main(args) == 0
    err = capsys.readouterr().err.splitlines()
    warned = [ln for ln in err if "warning" in ln]
    assert all(ln.startswith("epitool analyze: warning: ") for ln in warned), warned
    gap = [ln for ln in warned if "have no file" in ln]
    short = [ln for ln in warned if "too short for its period grid" in ln]
    assert len(gap) == 1 and "frame number(s) 5 have no file" in gap[0]
    assert len(short) == 1 and short[0].startswith("epitool analyze: warning: [oscillations] the movie (11 frames")
    assert "--set oscillations.periods=START:STOP:COUNT" in short[0]
    rec = json.loads((out / "analyze.json").read_text())
    assert any("have no file" in w for w in rec["input_warnings"])
    osc = rec["stages"]["oscillations"]["warnings"]
    assert sum("too short" in w for w in osc) == 1 and "periods='START:STOP:COUNT'" in osc[0]
    # the missing frame is an empty frame of the movie: the measure stage says so, once
    assert rec["stages"]["measure"]["warnings"] == ["1 frame(s) without any cell: [4]"]
    assert [ln for ln in warned if "without any cell" in ln] == [
        "epitool analyze: warning: [measure] 1 frame(s) without any cell: [4]"]
    html = (out / "index.html").read_text()
    assert "Reading the input" in html and "frame number(s) 5 have no file" in html
    assert html.count("too short for its period grid") == 1
    # re-run: nothing recomputed, nothing printed again, the record and the report keep them
    assert main(args) == 0
    err = capsys.readouterr().err
    assert err.count("have no file") == 1 and "too short" not in err   # read again; stage cached
    rec = json.loads((out / "analyze.json").read_text())
    assert rec["stages"]["oscillations"]["status"] == "cached"
    assert sum("too short" in w for w in rec["stages"]["oscillations"]["warnings"]) == 1
    assert "(of the run that computed this stage)" in (out / "index.html").read_text()


def test_written_tables_no_later_stage_needs_leave_memory_and_read_back_equal(tmp_path):
    """After the lisa and dynamics stages are written, their contacts / cells / tracks tables
    are dropped from memory and read back from the parquet files on access: the same
    DataFrames, not held through the rest of a long movie's analysis."""
    import dataclasses

    import pandas as pd

    from epitool.io import write_tiff
    from epitool.synthetic import voronoi_tissue

    labs = np.stack([np.roll(voronoi_tissue((96, 96), 40, seed=1), t, axis=1) for t in range(10)])
    p = write_tiff(tmp_path / "l.tif", labs.astype(np.int32), kind="labels", pixel_size=0.5,
                   frame_interval=5.0)
    a = analyze(p, tmp_path / "out")
    for res, name, folder in ((a.lisa, "contacts", "lisa"), (a.lisa, "cells", "lisa"),
                              (a.dynamics, "tracks", "dynamics")):
        assert name not in res.__dict__
        pd.testing.assert_frame_equal(getattr(res, name),
                                      pd.read_parquet(tmp_path / "out" / folder / f"{name}.parquet"))
    assert dataclasses.replace(a.lisa).contacts.shape == a.lisa.contacts.shape
    assert "lisa" in a.lisa.__dict__ and "velocities" in a.dynamics.__dict__   # the summary's
    with pytest.raises(AttributeError):
        a.lisa.no_such_table
