"""Real-microscopy inputs (issue 14): Z stacks, colour and image folders, labels-or-images
from the content, folders with missing frames, cell tables checked against their movie, and
what the command line says (one line, CLI syntax, exit 2, no partial output).

Every file is made here, shaped as the real ones are: an ImageJ TZYX hyperstack of
membrane images with calibration, RGB PNG exports, label TIFFs without "mask" in the name,
TrackMate XML (current and pre-2.0), semicolon CSV tables.
"""

import json
import os
import stat

import cv2
import numpy as np
import pandas as pd
import pytest
import tifffile

from epitool import columns as C
from epitool.cli import main
from epitool.errors import InputError, opt
from epitool.io import content_kind, frame_numbers, labels_checksum, read_movie, write_tiff
from epitool import Movie
from epitool.segmentation import match_scores, segment
from epitool.synthetic import membrane_image, skeleton_image, voronoi_tissue
from epitool.synthetic_motion import moving_tissue


def cli(*args):
    return main([str(a) for a in args])


def one_line_error(capsys, fragment=None):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("epitool "), err
    if fragment is not None:
        assert fragment in err, err
    return err


def no_output_left(tmp_path, out):
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(f".{out.name}")]


# --------------------------------------------------------------------------- part 1: Z stacks
N_CELLS, SIDE, T, Z = 40, 128, 8, 3
PIXEL, INTERVAL = 0.5, 2.0


@pytest.fixture(scope="module")
def zstack(tmp_path_factory):
    """An ImageJ TZYX hyperstack (8 frames x 3 slices) of a moving tissue's membranes: the
    junctions are sharp in the middle slice and out of focus above and below, as in a
    confocal stack of a monolayer; 0.5 µm pixels, 2 min frames (ImageJ seconds)."""
    d = tmp_path_factory.mktemp("zstack")
    truth = moving_tissue((SIDE, SIDE), N_CELLS, T, seed=3, noise=0.03).labels
    stack = np.empty((T, Z, SIDE, SIDE), np.float32)
    for t in range(T):
        sharp = membrane_image(truth[t], width=2, blur=1.0, noise=0.05, seed=t)
        soft = membrane_image(truth[t], width=2, blur=4.0, noise=0.05, seed=100 + t)
        stack[t] = [0.5 * soft, sharp, 0.4 * soft]
    p = d / "wing_disc.tif"
    tifffile.imwrite(p, stack, imagej=True, resolution=(1 / PIXEL, 1 / PIXEL),
                     metadata={"axes": "TZYX", "unit": "um", "finterval": INTERVAL * 60})
    return p, truth, stack


def test_analyze_a_tzyx_stack_with_z_projection_writes_a_complete_report(zstack, tmp_path, capsys):
    path, truth, stack = zstack
    d = round(float(np.sqrt(SIDE * SIDE / N_CELLS) * PIXEL), 3)     # µm
    out = tmp_path / "r"
    code = cli("analyze", path, "--z-project", "max", "--cell-diameter", d, "--out", out,
               "--set", "lisa.permutations=99", "--set", "lisa.correlogram_permutations=19",
               "--set", "lisa.map_frames=2", "--set", "oscillations.grid=[4]")
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "analyze.json").read_text())
    assert summary["state"] == "complete"
    assert {s: v["status"] for s, v in summary["stages"].items()} == {
        "segment": "computed", "measure": "computed", "lisa": "computed",
        "dynamics": "computed", "oscillations": "computed"}
    html = (out / "index.html").read_text()
    for stage in ("segment", "measure", "lisa", "dynamics", "oscillations"):
        assert stage in html
    # the masks are 2-D per frame (TYX), calibrated like the stack, and find the cells
    masks = read_movie(out / "segment" / "masks.tif")
    assert masks.shape == (T, SIDE, SIDE)
    assert masks.pixel_size == pytest.approx(PIXEL, rel=1e-6)
    assert masks.frame_interval == pytest.approx(INTERVAL)
    f1 = [match_scores(masks.labels[t], truth[t])["f1"] for t in range(T)]
    assert min(f1) >= 0.8, f1      # 40 cells on 128 px: a third of them touch the border
    # ... and are those of the max projection segmented directly (the projection is the input)
    proj = stack.max(axis=1)
    twin = segment(Movie(images={"intensity": proj}, pixel_size=PIXEL), d)
    np.testing.assert_array_equal(np.asarray(masks.labels), np.asarray(twin.labels))
    cells = pd.read_parquet(out / "measure" / "cells.parquet")
    assert cells[C.FRAME].nunique() == T
    # the measured intensity is that of the max projection the stack was segmented from
    row = cells.iloc[len(cells) // 2]
    lab = masks.labels[int(row[C.FRAME])]
    assert row["mean_intensity"] == pytest.approx(proj[int(row[C.FRAME])][lab == row[C.LABEL]].mean(),
                                                  rel=1e-5)
    tracks = pd.read_parquet(out / "dynamics" / "tracks.parquet")
    np.testing.assert_allclose(tracks[C.TIME], tracks[C.FRAME] * INTERVAL)
    # a stage run alone reads the TYX masks with their own axes and the images with the
    # user's projection
    capsys.readouterr()
    assert cli("measure", out / "segment" / "masks.tif", "--images", path, "--z-project", "max",
               "--out", tmp_path / "m") == 0, capsys.readouterr().err
    again = pd.read_parquet(tmp_path / "m" / "cells.parquet")
    np.testing.assert_allclose(again["mean_intensity"], cells["mean_intensity"], rtol=1e-6)
    assert cli("measure", out / "segment" / "masks.tif", "--images", path, "--out", tmp_path / "m2") == 2
    one_line_error(capsys, "wing_disc.tif: the stack has 3 Z slices; pass --z-project max or mean")
    no_output_left(tmp_path, tmp_path / "m2")


def test_a_label_stack_with_z_slices_is_refused(tmp_path, capsys):
    lab = np.stack([voronoi_tissue((32, 32), 6, seed=s) for s in range(2)]).astype(np.uint16)
    p = tmp_path / "z_masks.tif"
    tifffile.imwrite(p, np.stack([lab, lab], axis=1), imagej=True, metadata={"axes": "TZYX"})
    assert cli("measure", p, "--z-project", "max", "--out", tmp_path / "o") == 2
    one_line_error(capsys, "a label stack cannot have Z slices")
    no_output_left(tmp_path, tmp_path / "o")


# --------------------------------------------------------------------------- part 2: image folders
def _rgb_png_folder(folder, frames, colour=False):
    """Membrane images exported as 8-bit RGB PNGs (as Fiji's 'Save as PNG' of an RGB stack):
    grey in every channel, or (``colour``) the membrane in green over a red background."""
    folder.mkdir()
    for t, lab in enumerate(frames):
        g = (255 * np.clip(membrane_image(lab, width=2, blur=1.0, noise=0.03, seed=t), 0, 1)).astype(np.uint8)
        rgb = np.stack([g, g, g], axis=-1)
        if colour:
            rgb = np.stack([np.full_like(g, 40), g, np.zeros_like(g)], axis=-1)
        cv2.imwrite(str(folder / f"frame_{t:03d}.png"), rgb[..., ::-1])   # OpenCV writes BGR
    return folder


def test_a_folder_of_rgb_images_is_segmented_with_kind_images(tmp_path, capsys):
    truth = [voronoi_tissue((96, 120), 24, seed=s) for s in range(2)]
    grey = _rgb_png_folder(tmp_path / "grey", truth)
    d = float(np.sqrt(96 * 120 / 24))
    for kind in ("images", "auto"):      # colour files are images without being told
        m = read_movie(grey, kind=kind)
        assert m.labels is None and sorted(m.images) == ["intensity"]    # grey saved as RGB
        assert m.images["intensity"].shape == (2, 96, 120)
    out = tmp_path / "seg"
    assert cli("segment", grey, "--kind", "images", "--cell-diameter", d, "--out", out) == 0
    masks = read_movie(out / "masks.tif")
    assert min(match_scores(masks.labels[t], truth[t])["f1"] for t in range(2)) >= 0.9
    # a colour export: three channels in RGB order, whichever order OpenCV uses
    col = read_movie(_rgb_png_folder(tmp_path / "colour", truth, colour=True))
    assert sorted(col.images) == ["blue", "green", "red"]
    assert int(col.images["red"][0].max()) == 40 and int(col.images["blue"][1].max()) == 0
    assert cli("segment", tmp_path / "colour", "--channel", "green", "--cell-diameter", d,
               "--out", tmp_path / "seg2") == 0
    # a folder read as masks (kind labels) still says what is wrong with a colour file
    assert cli("measure", grey, "--kind", "labels", "--out", tmp_path / "bad") == 2
    one_line_error(capsys, "mask file has shape (96, 120, 3); one 2-D frame per file expected; it is "
                           "a colour image: pass --kind images")
    no_output_left(tmp_path, tmp_path / "bad")


def test_a_single_colour_tiff_and_png_are_channels(tmp_path):
    lab = voronoi_tissue((40, 50), 8, seed=1)
    g = (200 * membrane_image(lab, width=2, seed=0)).astype(np.uint8)
    rgb = np.stack([g, g // 2, np.zeros_like(g)], axis=-1)
    tifffile.imwrite(tmp_path / "cells_rgb.tif", rgb, photometric="rgb")
    cv2.imwrite(str(tmp_path / "cells_rgb.png"), rgb[..., ::-1])
    for name in ("cells_rgb.tif", "cells_rgb.png"):
        m = read_movie(tmp_path / name)
        assert sorted(m.images) == ["blue", "green", "red"], name
        np.testing.assert_array_equal(m.images["green"][0], g // 2)


# --------------------------------------------------------------------------- part 3: kind detection
def test_content_kind_tells_labels_from_images():
    lab = voronoi_tissue((200, 200), 60, seed=4)
    assert content_kind(lab)[0] == "labels"
    assert content_kind(lab.astype(np.float32))[0] == "labels"          # whole-number floats
    memb = membrane_image(lab, width=2, blur=1.0, noise=0.05, seed=1)
    assert content_kind(memb)[0] == "images"
    assert content_kind((memb * 4000).astype(np.uint16))[0] == "images"  # integer intensities
    assert content_kind((memb * 255).astype(np.uint8))[0] == "images"
    assert content_kind(skeleton_image(lab).astype(np.uint8) * 255)[0] == "images"  # 1-px lines
    assert content_kind(np.zeros((20, 20), np.uint16))[0] is None        # empty: cannot tell


def test_an_unnamed_label_tiff_is_not_resegmented_and_a_named_image_is_refused(tmp_path, capsys):
    st = np.stack([voronoi_tissue((64, 64), 12, seed=s) for s in range(2)]).astype(np.uint16)
    p = tmp_path / "frames.tif"                 # a label TIFF without mask/label/seg in its name
    tifffile.imwrite(p, st, imagej=True, metadata={"axes": "TYX"})
    out = tmp_path / "r"
    assert cli("analyze", p, "--cell-diameter", 20, "--out", out, "--set", "lisa.permutations=9",
               "--set", "lisa.correlogram_permutations=9", "--set", "lisa.maps=false",
               "--set", "dynamics.plots=false") == 0, capsys.readouterr().err
    stages = json.loads((out / "analyze.json").read_text())["stages"]
    assert "segment" not in stages or stages["segment"]["status"] == "skipped"
    cells = pd.read_parquet(out / "measure" / "cells.parquet")
    assert len(cells) == 24                      # the 12 labels of each frame, not re-segmented
    # an intensity image named like masks: refused, the message says how to decide
    img = (4000 * membrane_image(st[0], width=2, noise=0.05, seed=2)).astype(np.uint16)
    q = tmp_path / "actin_mask.tif"
    tifffile.imwrite(q, img)
    capsys.readouterr()
    assert cli("measure", q, "--out", tmp_path / "o") == 2
    one_line_error(capsys, "actin_mask.tif: named like label masks but holds an intensity image")
    no_output_left(tmp_path, tmp_path / "o")
    with pytest.raises(InputError, match="pass kind='images' to analyse it as an image, or "
                                         "kind='labels' if it does hold labels"):
        read_movie(q)
    assert read_movie(q, kind="images").labels is None
    assert cli("measure", q, "--kind", "images", "--out", tmp_path / "o2") == 2
    one_line_error(capsys, "no label masks: it was read as images; pass --kind labels if it holds masks")


# --------------------------------------------------------------------------- part 5: frame numbers
def _mask_folder_with_gap(folder, numbers=(1, 2, 3, 5)):
    """A Cellpose-style export missing one file: frame_001, 002, 003, 005."""
    folder.mkdir()
    mt = moving_tissue((64, 64), 10, max(numbers), seed=5, noise=0.02, shuffle_labels=False)
    for k in numbers:
        tifffile.imwrite(folder / f"frame_{k:03d}_masks.tif", mt.labels[k - 1].astype(np.uint16))
    return folder, mt


def test_frame_numbers_from_file_names(tmp_path):
    def names(*ns, fmt="exp2_t{:03d}.tif"):
        return [tmp_path / fmt.format(n) for n in ns]

    assert frame_numbers(names(1, 2, 3, 5))[0] == [0, 1, 2, 4]          # exp2 is the same in all
    pos, info = frame_numbers(names(0, 10, 20, 40))
    assert pos == [0, 1, 2, 4] and info["step"] == 10 and info["missing_numbers"] == [30]
    assert frame_numbers(names(1, 2, fmt="p{0}_t{0}.tif"))[1]["frame_numbers"].startswith("name order")
    assert frame_numbers([tmp_path / "a.tif", tmp_path / "b.tif"])[0] == [0, 1]
    with pytest.raises(InputError, match="has frame number 1, as t1.tif has"):
        frame_numbers([tmp_path / "t1.tif", tmp_path / "t01.tif"])


def test_a_mask_folder_with_a_missing_frame_keeps_its_frame_numbers(tmp_path, capsys):
    folder, mt = _mask_folder_with_gap(tmp_path / "masks")
    with pytest.warns(Warning, match=r"frame number\(s\) 4 have no file"):
        m = read_movie(folder, frame_interval=INTERVAL)
    assert m.n_frames == 5 and m.source["missing_numbers"] == [4]
    assert int(m.labels[3].max()) == 0                        # the missing frame has no cell
    np.testing.assert_array_equal(m.labels[4], mt.labels[4])  # frame_005 is frame 4
    out = tmp_path / "dyn"
    assert cli("dynamics", folder, "--frame-interval", INTERVAL, "--max-gap", 1, "--out", out,
               "--no-plots") == 0
    err = capsys.readouterr().err
    # one warning line, in the one format, also in run.json
    assert [ln for ln in err.splitlines() if "no file" in ln] == [
        ln for ln in err.splitlines() if ln.startswith("epitool dynamics: warning: ")
        and "no file" in ln]
    assert "frame number(s) 4 have no file" in err and "--max-gap 1" in err
    rec = json.loads((out / "run.json").read_text())
    assert any("frame number(s) 4 have no file" in w for w in rec["warnings"])
    tracks = pd.read_parquet(out / "tracks.parquet")
    assert sorted(tracks[C.FRAME].unique()) == [0, 1, 2, 4]
    np.testing.assert_allclose(tracks[C.TIME], tracks[C.FRAME] * INTERVAL)
    # lag times keep the real spacing: the lag from frame 2 to frame 4 is 2 intervals
    lags = pd.read_parquet(out / "lag_statistics.parquet")
    assert set(np.round(lags["lag_time"], 9)) == {2.0, 4.0, 6.0, 8.0}
    # an image folder with a missing frame is refused (there is nothing to segment there)
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for k in (1, 2, 4):
        tifffile.imwrite(imgs / f"img_{k}.tif", membrane_image(mt.labels[k - 1], seed=k).astype(np.float32))
    assert cli("segment", imgs, "--cell-diameter", 20, "--out", tmp_path / "s") == 2
    one_line_error(capsys, "frame number(s) 3 are missing between the image files")
    no_output_left(tmp_path, tmp_path / "s")


# --------------------------------------------------------------------------- part 6: --cells tables
@pytest.fixture
def two_movies(tmp_path):
    a = moving_tissue((64, 64), 12, 3, seed=1, noise=0.02).labels
    b = moving_tissue((64, 64), 12, 3, seed=2, noise=0.02).labels   # same shape, other cells
    pa = write_tiff(tmp_path / "a_masks.tif", a, pixel_size=0.5, frame_interval=2.0, kind="labels")
    pb = write_tiff(tmp_path / "b_masks.tif", b, pixel_size=0.5, frame_interval=2.0, kind="labels")
    pc = write_tiff(tmp_path / "c_masks.tif", a[:2], pixel_size=0.5, frame_interval=2.0, kind="labels")
    return pa, pb, pc


def test_measure_makes_the_labels_checksum_on_the_way(two_movies):
    # measure_cells hashes the frames it reads (in frame order, on one or two threads); the
    # digest equals an independent SHA-256 of the int64 frames, and a subset of frames
    # leaves nothing remembered
    import hashlib

    import numba

    from epitool.measure import measure_cells
    from epitool.movie import known_labels_checksum

    pa = two_movies[0]
    labels = np.asarray(read_movie(pa).labels)
    h = hashlib.sha256(repr(labels.shape).encode())
    for f in labels:
        h.update(f.astype("<i8").tobytes())
    old = numba.get_num_threads()
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            mv = read_movie(pa)
            measure_cells(mv, frames=[0, 1])
            assert known_labels_checksum(mv) is None
            measure_cells(mv)
            assert known_labels_checksum(mv) == f"sha256:{h.hexdigest()}"
    finally:
        numba.set_num_threads(old)


def test_a_cell_table_records_its_movie_and_another_movies_table_is_refused(tmp_path, two_movies, capsys):
    pa, pb, pc = two_movies
    assert cli("measure", pa, "--out", tmp_path / "ma") == 0
    assert cli("measure", pa, "--csv", "--out", tmp_path / "mc") == 0
    table = tmp_path / "ma" / "cells.parquet"
    cells = pd.read_parquet(table)
    # the record: the movie's shape and the SHA-256 of its labels (independent twin below)
    import hashlib

    labels = np.asarray(read_movie(pa).labels)
    h = hashlib.sha256(repr(labels.shape).encode())
    for f in labels:
        h.update(f.astype("<i8").tobytes())
    assert cells.attrs["labels_checksum"] == f"sha256:{h.hexdigest()}"
    assert cells.attrs["input_shape"] == "3,64,64"
    assert labels_checksum(read_movie(pa)) == cells.attrs["labels_checksum"]
    rec = json.loads((tmp_path / "ma" / "run.json").read_text())
    assert rec["movie"]["labels_checksum"] == cells.attrs["labels_checksum"]
    capsys.readouterr()
    # the movie's own table is accepted, parquet and CSV
    for t in (table, tmp_path / "mc" / "cells.csv"):
        assert cli("lisa", pa, "--cells", t, "--permutations", 9, "--correlogram-permutations", 9,
                   "--no-maps", "--out", tmp_path / f"ok_{t.suffix[1:]}") == 0, capsys.readouterr().err
    capsys.readouterr()
    cases = [(pb, table, "this table was measured from other masks"),
             (pc, table, "measured from a movie of shape 3 x 64 x 64"),
             (pb, tmp_path / "mc" / "cells.csv", "has no cell labelled"),
             (pc, tmp_path / "mc" / "cells.csv", "frames 0..2 do not fit the movie's 2 frames (INPUT")]
    for i, (movie, t, fragment) in enumerate(cases):
        out = tmp_path / f"bad{i}"
        assert cli("dynamics", movie, "--cells", t, "--no-plots", "--out", out) == 2, fragment
        err = one_line_error(capsys, fragment)
        assert f"--cells {t}:" in err and f"INPUT {movie}" in err    # the table and the movie
        no_output_left(tmp_path, out)


def test_a_semicolon_csv_gets_a_delimiter_hint(tmp_path, two_movies, capsys):
    pa = two_movies[0]
    assert cli("measure", pa, "--csv", "--out", tmp_path / "m") == 0
    semi = tmp_path / "cells_excel.csv"
    pd.read_csv(tmp_path / "m" / "cells.csv").to_csv(semi, sep=";", index=False, decimal=",")
    capsys.readouterr()
    assert cli("dynamics", pa, "--cells", semi, "--out", tmp_path / "o") == 2
    one_line_error(capsys, "the columns are separated by semicolons, not commas")
    tracks = tmp_path / "tracks.csv"
    tracks.write_text("frame;track_id;y;x\n0;1;2,5;3,0\n1;1;2,7;3,1\n")
    assert cli("dynamics", tracks, "--out", tmp_path / "o") == 2
    one_line_error(capsys, "tracks.csv (tracks table): the columns are separated by semicolons")
    no_output_left(tmp_path, tmp_path / "o")


# --------------------------------------------------------------------------- part 7: messages, files
def test_errors_name_options_in_the_syntax_of_the_front_end():
    exc = InputError(f"x.tif: pass {opt('z_project', 'max', 'mean')} or {opt('kind', 'images')}; "
                     f"{opt('trust_pickle', True)}, {opt('axes', '')}")
    assert str(exc) == "x.tif: pass z_project='max' or 'mean' or kind='images'; trust_pickle=True, axes="
    assert exc.render("cli") == "x.tif: pass --z-project max or mean or --kind images; --trust-pickle, --axes"
    staged = InputError(f"several channels; choose one with {opt('channel', 'actin')}").in_stage("segment")
    assert str(staged) == "[segment] several channels; choose one with channel='actin'"
    assert staged.render("set") == "[segment] several channels; choose one with --set segment.channel=actin"


def test_unknown_axes_say_which_axes_to_pass(tmp_path, capsys):
    p = tmp_path / "stack.tif"
    tifffile.imwrite(p, np.zeros((2, 3, 16, 16), np.uint16), photometric="minisblack")  # axes QQYX
    assert cli("measure", p, "--out", tmp_path / "o") == 2
    one_line_error(capsys, "cannot tell what the dimensions of axes 'QQYX' (shape (2, 3, 16, 16)) are; "
                           "pass --axes TZYX or TCYX")
    with pytest.raises(InputError, match=r"pass axes='TZYX' or 'TCYX'"):
        read_movie(p)


def test_analyze_explains_where_stage_options_go(tmp_path, two_movies, capsys):
    assert cli("analyze", two_movies[0], "--out", tmp_path / "r", "--min-area", 20) == 2
    err = one_line_error(capsys, "--min-area is an option of the stages segment, measure, lisa, "
                                 "dynamics: in analyze give it as --set segment.min_area=20 or "
                                 "--set measure.min_area=20 or")
    assert "[segment] table of --config" in err
    no_output_left(tmp_path, tmp_path / "r")
    assert cli("measure", two_movies[0], "--out", tmp_path / "m", "--bogus") == 2
    one_line_error(capsys, "epitool measure: error: unrecognized arguments: --bogus")


def test_out_pointing_at_a_file_is_one_line_and_exit_2(tmp_path, two_movies, capsys):
    f = tmp_path / "results.txt"
    f.write_text("keep me")
    for cmd in (["measure"], ["analyze"]):
        assert cli(*cmd, two_movies[0], "--out", f) == 2, cmd
        one_line_error(capsys, f"{f}")
        assert f.read_text() == "keep me"


@pytest.mark.parametrize("umask,file_mode,dir_mode", [(0o022, 0o644, 0o755), (0o077, 0o600, 0o700)])
def test_outputs_respect_the_umask(tmp_path, two_movies, umask, file_mode, dir_mode):
    old = os.umask(umask)
    try:
        assert cli("measure", two_movies[0], "--out", tmp_path / "o") == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "o").stat().st_mode) == dir_mode
    for name in ("cells.parquet", "run.json"):
        assert stat.S_IMODE((tmp_path / "o" / name).stat().st_mode) == file_mode, name


_TRACKMATE_SPOTS = """<?xml version="1.0" encoding="UTF-8"?>
<TrackMate version="7.11.1">
  <Model spatialunits="micron" timeunits="min">
    <AllSpots nspots="3">
      <SpotsInFrame frame="0">
        <Spot ID="1" FRAME="0" POSITION_X="10.0" POSITION_Y="12.0" POSITION_T="0.0" RADIUS="3.0" />
        <Spot ID="2" FRAME="0" POSITION_X="30.0" POSITION_Y="12.5" POSITION_T="0.0" RADIUS="3.0" />
      </SpotsInFrame>
      <SpotsInFrame frame="1">
        <Spot ID="3" FRAME="1" POSITION_X="10.5" POSITION_Y="12.2" POSITION_T="2.0" RADIUS="3.0" />
      </SpotsInFrame>
    </AllSpots>
    <AllTracks />
    <FilteredTracks />
  </Model>
  <Settings><ImageData filename="movie.tif" pixelwidth="0.5" timeinterval="2.0" /></Settings>
</TrackMate>
"""

_TRACKMATE_V12 = """<?xml version="1.0" encoding="UTF-8"?>
<TrackMate version="1.2">
  <AllSpots>
    <SpotsInFrame frame="0"><Spot ID="1" name="ID1" POSITION_X="1.0" POSITION_Y="2.0" FRAME="0" /></SpotsInFrame>
  </AllSpots>
  <TrackCollection />
</TrackMate>
"""


def test_trackmate_files_without_tracks_or_in_an_old_format(tmp_path, capsys):
    from epitool.trackio import read_trackmate_xml

    spots = tmp_path / "spots_only.xml"
    spots.write_text(_TRACKMATE_SPOTS)
    assert cli("dynamics", spots, "--out", tmp_path / "o") == 2
    one_line_error(capsys, "spots_only.xml: 3 spots but it has no tracks: link them in TrackMate")
    with pytest.raises(InputError, match=r"include_untracked=True"):
        read_trackmate_xml(spots)
    assert len(read_trackmate_xml(spots, include_untracked=True)) == 3
    old = tmp_path / "old.xml"
    old.write_text(_TRACKMATE_V12)
    assert cli("dynamics", old, "--out", tmp_path / "o") == 2
    one_line_error(capsys, "old.xml: a TrackMate file in an old format (version 1.2, no <Model>)")
    no_output_left(tmp_path, tmp_path / "o")


def test_analyze_shows_a_stage_error_with_its_stage_and_option(tmp_path, two_movies, capsys):
    out = tmp_path / "r"
    assert cli("analyze", two_movies[0], "--set", "lisa.value=nope", "--out", out) == 2
    err = one_line_error(capsys, "epitool analyze: error: [lisa] value: 'nope' is no column of the "
                                 "cell table")
    assert "--value" not in err          # not a flag of analyze: the [lisa] key is named
    # the stages computed before the failure are kept only on a re-run; a first run leaves nothing
    no_output_left(tmp_path, out)
