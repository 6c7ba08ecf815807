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
