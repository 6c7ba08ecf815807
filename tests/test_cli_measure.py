import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import tifffile

import epitool
from epitool import columns as C
from epitool.cli import main
from epitool.io import write_tiff
from epitool.synthetic import voronoi_tissue


@pytest.fixture
def masks(tmp_path):
    st = np.stack([voronoi_tissue((48, 64), 12, seed=s) for s in range(3)])
    return write_tiff(tmp_path / "tissue_masks.tif", st, pixel_size=0.5, frame_interval=2.0, kind="labels")


def run_cli(*args):
    return main([str(a) for a in args])


def test_help_and_version(capsys):
    with pytest.raises(SystemExit) as e:
        run_cli("--version")
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"epitool {epitool.__version__}"
    with pytest.raises(SystemExit):
        run_cli("--help")
    assert "measure" in capsys.readouterr().out


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "epitool", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("epitool ")


def test_measure_writes_table_and_record(tmp_path, masks):
    out = tmp_path / "out"
    assert run_cli("measure", masks, "--out", out) == 0
    cells = pd.read_parquet(out / "cells.parquet")
    assert list(cells.columns[:len(C.CELL_COLUMNS)]) == list(C.CELL_COLUMNS)
    assert cells[C.FRAME].nunique() == 3 and len(cells) == 36
    np.testing.assert_allclose(cells[C.AREA].groupby(cells[C.FRAME]).sum(), 48 * 64 * 0.25)
    rec = json.loads((out / "run.json").read_text())
    assert rec["version"] == epitool.__version__ and rec["command"] == "measure"
    assert rec["inputs"][str(masks)]["tissue_masks.tif"].startswith("sha256:")
    assert set(rec["stages"]) >= {"read", "measure"}
    assert rec["movie"]["pixel_size"] == pytest.approx(0.5)
    # refuses to overwrite, then overwrites on request
    assert run_cli("measure", masks, "--out", out) == 2
    assert run_cli("measure", masks, "--out", out, "--overwrite", "--csv", "--pixel-size", "1") == 0
    assert sorted(p.name for p in out.iterdir()) == ["cells.csv", "run.json"]
    csv = pd.read_csv(out / "cells.csv")
    np.testing.assert_allclose(csv[C.AREA].to_numpy(), cells[C.AREA].to_numpy() * 4)


def _bad_inputs(tmp_path):
    """(name, input path, expected message fragment) for every bad input of issue 2."""
    cases = []
    garbage = tmp_path / "corrupt.tif"
    garbage.write_bytes(b"\x00" * 100)
    cases.append(("corrupt", garbage, "corrupt.tif: not a readable TIFF"))
    good = tmp_path / "g_masks.tif"
    tifffile.imwrite(good, np.ones((4, 32, 32), np.uint16), compression="zlib", photometric="minisblack")
    raw = good.read_bytes()
    trunc = tmp_path / "truncated_masks.tif"
    trunc.write_bytes(raw[: int(len(raw) * 0.6)])
    cases.append(("truncated", trunc, "truncated_masks.tif"))
    five = tmp_path / "five.tif"
    tifffile.imwrite(five, np.zeros((2, 2, 2, 8, 8), np.uint8))
    cases.append(("5-D", five, "without axes metadata; pass --axes TZCYX"))
    shapes = tmp_path / "shapes"
    shapes.mkdir()
    np.save(shapes / "m_1.npy", np.ones((8, 8), np.int32))
    np.save(shapes / "m_2.npy", np.ones((8, 9), np.int32))
    cases.append(("shapes", shapes, "m_2.npy: frame shape (8, 9) differs from (8, 8)"))
    fl = tmp_path / "float"
    fl.mkdir()
    np.save(fl / "m_1.npy", np.full((8, 8), 2.5))
    cases.append(("float", fl, "no label masks: it was read as images because it has non-integer "
                               "values; pass --kind labels if it holds masks"))
    fl_labels = tmp_path / "float_masks"
    fl_labels.mkdir()
    np.save(fl_labels / "m_1_mask.npy", np.full((8, 8), 2.5))
    cases.append(("float-named", fl_labels, "named like label masks but holds an intensity image "
                                            "(it has non-integer values); pass --kind images"))
    neg = tmp_path / "neg"
    neg.mkdir()
    np.save(neg / "m_1_masks.npy", np.full((8, 8), -4, np.int16))
    cases.append(("negative", neg, "m_1_masks.npy: named like label masks but holds an intensity "
                                   "image (it has negative values)"))
    empty = tmp_path / "empty"
    empty.mkdir()
    cases.append(("empty", empty, "no mask files"))
    cases.append(("missing", tmp_path / "missing.tif", "missing.tif: no such file or folder"))
    return cases


def test_bad_inputs_one_line_exit_2_no_output(tmp_path, capsys):
    for name, path, fragment in _bad_inputs(tmp_path):
        out = tmp_path / f"out_{name}"
        code = run_cli("measure", path, "--out", out)
        err = capsys.readouterr().err
        assert code == 2, name
        assert fragment in err, (name, err)
        assert err.count("\n") == 1 and "Traceback" not in err, name
        assert not out.exists(), name
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(f".out_{name}")], name


def test_all_background_frame_is_allowed(tmp_path, capsys):
    st = np.zeros((2, 16, 16), np.uint16)
    st[1, 2:8, 2:8] = 3
    p = write_tiff(tmp_path / "bg_masks.tif", st, kind="labels")
    assert run_cli("measure", p, "--out", tmp_path / "o") == 0
    assert "epitool measure: warning: 1 frame(s) without any cell: [0]" in capsys.readouterr().err
    cells = pd.read_parquet(tmp_path / "o" / "cells.parquet")
    assert cells[C.LABEL].tolist() == [3]


def test_huge_labels_via_cli(tmp_path):
    d = tmp_path / "big"
    d.mkdir()
    a = np.zeros((10, 10), np.int64)
    a[:5] = 2**31 + 7
    a[5:] = 2**45
    np.save(d / "f_0.npy", a)
    assert run_cli("measure", d, "--out", tmp_path / "o") == 0
    cells = pd.read_parquet(tmp_path / "o" / "cells.parquet")
    assert cells[C.LABEL].tolist() == [2**31 + 7, 2**45]


def test_interrupted_run_leaves_nothing(tmp_path, masks, monkeypatch):
    import epitool.output as output

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(output.RunRecord, "write", boom)
    out = tmp_path / "o"
    assert run_cli("measure", masks, "--out", out) == 130
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == [masks.name]


def test_unnamed_label_tiff_is_read_as_labels_by_its_content(tmp_path, capsys):
    st = np.stack([voronoi_tissue((32, 32), 5, seed=s) for s in range(2)]).astype(np.uint16)
    p = tmp_path / "frames.tif"  # no mask/label/seg in the name: the content says labels
    tifffile.imwrite(p, st, photometric="minisblack")
    assert run_cli("measure", p, "--axes", "TYX", "--out", tmp_path / "a") == 0
    assert len(pd.read_parquet(tmp_path / "a" / "cells.parquet")) == 10
    assert json.loads((tmp_path / "a" / "run.json").read_text())["movie"]["source"]["kind"] == "labels"
    assert run_cli("measure", p, "--axes", "TYX", "--kind", "labels", "--out", tmp_path / "b") == 0
    assert len(pd.read_parquet(tmp_path / "b" / "cells.parquet")) == 10
