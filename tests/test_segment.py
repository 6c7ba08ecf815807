import numpy as np
import pytest

from epitool import InputError, Movie
from epitool.cli import main
from epitool.io import read_movie, write_tiff
from epitool.segmentation import match_scores, segment, watershed_frame
from epitool.synthetic import membrane_image, voronoi_tissue


def tissue(seed, n=150, size=320):
    lab = voronoi_tissue((size, size), n, seed=seed)
    return lab, np.sqrt(size * size / n) * 1.1


def test_match_scores_exact_and_shifted():
    lab, _ = tissue(1, 60, 200)
    s = match_scores(lab, lab)
    assert (s["tp"], s["fp"], s["fn"], s["f1"], s["mean_iou"]) == (60, 0, 0, 1.0, 1.0)
    merged = lab.copy()
    merged[merged == 2] = 1  # one false merge: cell 1 may still match, 2 is missed
    s = match_scores(merged, lab)
    assert s["fn"] >= 1 and s["tp"] >= 58 and s["tp"] + s["fn"] == 60


@pytest.mark.parametrize("noise,f1_min", [(0.0, 0.97), (0.1, 0.97), (0.2, 0.95)])
def test_watershed_on_membrane_images(noise, f1_min):
    lab, d = tissue(11)
    img = membrane_image(lab, width=2, blur=1.5, noise=noise, seed=2)
    seg = watershed_frame(img, d)
    assert match_scores(seg, lab)["f1"] >= f1_min


def test_dark_boundaries_and_physical_units():
    lab, d = tissue(12)
    img = 1.0 - membrane_image(lab, width=2, blur=1.5, noise=0.05, seed=3)
    movie = Movie(images={"cyto": np.stack([img, img])}, pixel_size=0.5)
    out = segment(movie, d * 0.5, boundary="dark")
    assert out.labels.shape == (2, 320, 320) and out.pixel_size == 0.5
    assert match_scores(out.labels[1], lab)["f1"] >= 0.97
    assert out.source["segmentation"]["channel"] == "cyto"


def test_blank_frame_gives_no_cells():
    assert watershed_frame(np.zeros((50, 50)), 10).max() == 0


def test_segment_errors():
    movie = Movie(images={"a": np.zeros((1, 20, 20)), "b": np.zeros((1, 20, 20))})
    with pytest.raises(InputError, match="several channels"):
        segment(movie, 10)
    with pytest.raises(InputError, match="at least 3 pixels"):
        segment(movie, 1, channel="a")
    with pytest.raises(InputError, match="method must be"):
        segment(movie, 10, channel="a", method="magic")


def test_cellpose_missing_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "cellpose", None)  # as if the extra were not installed
    movie = Movie(images={"a": np.zeros((1, 20, 20))})
    with pytest.raises(InputError, match=r'pip install "epitool\[cellpose\]"'):
        segment(movie, 10, method="cellpose")


def test_segment_cli_round_trip(tmp_path):
    lab, d = tissue(13, 80, 240)
    img = membrane_image(lab, width=2, blur=1.2, noise=0.05, seed=4)
    p = write_tiff(tmp_path / "membrane.tif", np.stack([img, img]).astype(np.float32),
                   pixel_size=0.65, frame_interval=3.0)
    out = tmp_path / "seg"
    assert main(["segment", str(p), "--out", str(out), "--cell-diameter", str(d * 0.65)]) == 0
    m = read_movie(out / "masks.tif")
    assert m.pixel_size == pytest.approx(0.65, rel=1e-6) and m.frame_interval == pytest.approx(3.0)
    assert match_scores(m.labels[0], lab)["f1"] >= 0.97
