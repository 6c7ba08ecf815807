"""TrackMate XML export (issue 16 part 4): epitool's tracks read back by epitool's TrackMate
reader, and the file shaped as TrackMate's own reader (TmXmlReader) expects it."""

import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from epitool import columns as C
from epitool.cli import main
from epitool.io import write_tiff
from epitool.movie import Movie
from epitool.stages import TrackSettings, run_track
from epitool.synthetic_motion import moving_tissue
from epitool.trackio import read_trackmate_xml
from epitool.trackmate_export import trackmate_tree, write_trackmate_xml

PX, DT = 0.5, 2.0


@pytest.fixture(scope="module")
def dividing():
    """A small dividing, drifting tissue tracked by epitool (about 90 tracks, 40 daughters)."""
    mt = moving_tissue((96, 96), n_cells=30, n_frames=12, seed=1, division_rate=0.05, min_cycle=3,
                       noise=0.03, flow=0.03, drift=(0.01, 0.02))
    movie = Movie(labels=mt.labels, pixel_size=PX, frame_interval=DT)
    tracks = run_track(movie, TrackSettings(max_gap=1)).tracks
    return movie, tracks


def _by_spot(read, tracks):
    """Rows of the read-back table in the order of the written spots (spot id = row of the
    written table sorted by frame, track_id)."""
    written = tracks.sort_values([C.FRAME, C.TRACK_ID], kind="stable", ignore_index=True)
    back = read.set_index("spot_id").loc[np.arange(len(written))].reset_index()
    return written, back


def test_round_trip_through_epitools_trackmate_reader(dividing, tmp_path):
    movie, tracks = dividing
    n_daughters = int((tracks.drop_duplicates(C.TRACK_ID)[C.PARENT_TRACK_ID] >= 0).sum())
    assert n_daughters >= 20          # the test has divisions to carry
    path = write_trackmate_xml(tracks, tmp_path / "tracks.xml", shape=movie.shape)
    back = read_trackmate_xml(path, include_untracked=True)
    assert len(back) == len(tracks)
    written, back = _by_spot(back, tracks)
    # positions (repr: exact), frames and areas come back unchanged
    np.testing.assert_array_equal(back[C.FRAME], written[C.FRAME])
    np.testing.assert_array_equal(back[C.Y], written[C.Y])
    np.testing.assert_array_equal(back[C.X], written[C.X])
    np.testing.assert_array_equal(back[C.AREA], written[C.AREA])
    # the track structure: one read track per written track (a bijection), the same parents
    pairs = pd.DataFrame({"w": written[C.TRACK_ID], "r": back[C.TRACK_ID]}).drop_duplicates()
    assert pairs["w"].is_unique and pairs["r"].is_unique
    assert len(pairs) == tracks[C.TRACK_ID].nunique()
    w2r = dict(zip(pairs["w"], pairs["r"]))
    w_par = written.drop_duplicates(C.TRACK_ID).set_index(C.TRACK_ID)[C.PARENT_TRACK_ID]
    r_par = back.drop_duplicates(C.TRACK_ID).set_index(C.TRACK_ID)[C.PARENT_TRACK_ID]
    for w, p in w_par.items():
        assert r_par[w2r[w]] == (w2r[p] if p >= 0 else -1)
    np.testing.assert_array_equal(back[C.GENERATION], written[C.GENERATION])
    # calibration travels in the file
    assert back.attrs["pixel_size"] == PX and back.attrs["frame_interval"] == DT
    assert back.attrs["space_unit"] == "µm" and back.attrs["time_unit"] == "min"
    np.testing.assert_allclose(back[C.TIME], written[C.FRAME] * DT)
    # the dynamics read the same displacements from the file as from the table
    from epitool.dynamics import lag_statistics

    a = lag_statistics(written, lags=[1, 3], remove_drift=False)
    b = lag_statistics(back, lags=[1, 3], remove_drift=False)
    np.testing.assert_array_equal(a["msd"], b["msd"])


def test_file_has_what_trackmates_reader_needs(dividing, tmp_path):
    movie, tracks = dividing
    path = write_trackmate_xml(tracks, tmp_path / "t.xml", shape=movie.shape, image_path=None)
    root = ET.parse(path).getroot()
    assert root.tag == "TrackMate" and root.get("version")
    model = root.find("Model")
    assert model.get("spatialunits") == "µm" and model.get("timeunits") == "min"
    decl = model.find("FeatureDeclarations")
    dims = {"NONE", "QUALITY", "COST", "INTENSITY", "POSITION", "VELOCITY", "LENGTH", "AREA", "TIME", "ANGLE"}
    declared = {}
    for group in ("SpotFeatures", "EdgeFeatures", "TrackFeatures"):
        feats = decl.find(group).findall("Feature")
        for f in feats:
            assert set(f.attrib) == {"feature", "name", "shortname", "dimension", "isint"}
            assert f.get("dimension") in dims and f.get("isint") in ("true", "false")
        declared[group] = {f.get("feature"): f.get("isint") == "true" for f in feats}
    spots = model.findall("./AllSpots/SpotsInFrame/Spot")
    assert int(model.find("AllSpots").get("nspots")) == len(spots) == len(tracks)
    ids = set()
    for frame_el in model.findall("./AllSpots/SpotsInFrame"):
        f = int(frame_el.get("frame"))
        for sp in frame_el.findall("Spot"):
            assert int(sp.get("FRAME")) == f
            for k, v in sp.attrib.items():      # TmXmlReader: every feature is a Double
                if k in ("ID", "name"):
                    continue
                assert k in declared["SpotFeatures"]
                float(v)
            ids.add(int(sp.get("ID")))
    edges = model.findall("./AllTracks/Track/Edge")
    # one link per consecutive pair in a track, one per daughter: rows - tracks + daughters
    n_tracks = tracks[C.TRACK_ID].nunique()
    n_daughters = int((tracks.drop_duplicates(C.TRACK_ID)[C.PARENT_TRACK_ID] >= 0).sum())
    assert len(edges) == len(tracks) - n_tracks + n_daughters
    for e in edges:
        s, t = int(e.get("SPOT_SOURCE_ID")), int(e.get("SPOT_TARGET_ID"))
        assert s in ids and t in ids and s != t
        assert set(e.attrib) <= set(declared["EdgeFeatures"])
    tm_ids = [int(t.get("TRACK_ID")) for t in model.findall("./AllTracks/Track")]
    assert tm_ids == list(range(len(tm_ids)))
    assert [int(t.get("TRACK_ID")) for t in model.findall("./FilteredTracks/TrackID")] == tm_ids
    # a TrackMate track is a lineage tree: its splits are the mothers with daughters in it
    splits = sum(int(t.get("NUMBER_SPLITS")) for t in model.findall("./AllTracks/Track"))
    mothers = tracks.drop_duplicates(C.TRACK_ID)
    mothers = mothers.loc[mothers[C.PARENT_TRACK_ID] >= 0, C.PARENT_TRACK_ID].value_counts()
    assert splits == int((mothers >= 2).sum())
    spots_in_tracks = sum(int(t.get("NUMBER_SPOTS")) for t in model.findall("./AllTracks/Track"))
    lone = tracks.groupby(C.TRACK_ID).size()
    lone = set(lone[lone == 1].index) - set(tracks[C.PARENT_TRACK_ID]) - set(
        tracks.loc[tracks[C.PARENT_TRACK_ID] >= 0, C.TRACK_ID])
    assert spots_in_tracks == len(tracks) - len(lone)
    settings = root.find("Settings")
    img = settings.find("ImageData")
    assert (int(img.get("width")), int(img.get("height")), int(img.get("nframes"))) == (96, 96, 12)
    assert float(img.get("pixelwidth")) == PX and float(img.get("timeinterval")) == DT
    for tag in ("BasicSettings", "DetectorSettings", "InitialSpotFilter", "SpotFilterCollection",
                "TrackerSettings", "TrackFilterCollection", "AnalyzerCollection"):
        assert settings.find(tag) is not None, tag
    assert settings.find("DetectorSettings").get("DETECTOR_NAME") == "MANUAL_DETECTOR"
    assert float(settings.find("DetectorSettings").get("RADIUS")) > 0


def test_lone_spots_and_a_hand_made_lineage():
    """A mother (3 frames) with two daughters, a gap-closed track and a cell seen once."""
    tr = pd.DataFrame({
        C.FRAME: [0, 1, 2, 3, 4, 3, 4, 0, 2, 5],
        C.TRACK_ID: [1, 1, 1, 2, 2, 3, 3, 4, 4, 5],
        C.PARENT_TRACK_ID: [-1, -1, -1, 1, 1, 1, 1, -1, -1, -1],
        C.Y: [1.0, 1.5, 2.0, 1.0, 1.0, 3.0, 3.5, 9.0, 9.5, 4.0],
        C.X: [1.0, 1.0, 1.0, 0.5, 0.0, 1.5, 2.0, 9.0, 9.0, 4.0]})
    spots, edges = trackmate_tree(tr)
    link = edges[edges["kind"] == "link"]
    split = edges[edges["kind"] == "split"]
    assert len(link) == 2 + 1 + 1 + 1 and len(split) == 2
    last_mother = spots.loc[(spots[C.TRACK_ID] == 1) & (spots[C.FRAME] == 2), "spot_id"].item()
    assert set(split["source"]) == {last_mother}
    assert sorted(spots.groupby(C.TRACK_ID)["tm_track"].first().tolist()) == [-1, 0, 0, 0, 1]


def test_cli_track_and_analyze_write_tracks_xml(dividing, tmp_path):
    movie, tracks = dividing
    src = write_tiff(tmp_path / "labels.tif", movie.labels, pixel_size=PX, frame_interval=DT,
                     kind="labels")
    assert main(["track", str(src), "--out", str(tmp_path / "tr"), "--max-gap", "1", "--trackmate-xml",
                 "--no-movie"]) == 0
    xml = tmp_path / "tr" / "tracks.xml"
    img = ET.parse(xml).getroot().find("./Settings/ImageData")
    assert img.get("filename") == "labels.tif" and img.get("folder") == str(tmp_path.resolve())
    back = read_trackmate_xml(xml, include_untracked=True)
    table = pd.read_parquet(tmp_path / "tr" / "tracks.parquet")
    assert len(back) == len(table) and back[C.TRACK_ID].nunique() == table[C.TRACK_ID].nunique()
    assert main(["track", str(src), "--out", str(tmp_path / "tr2"), "--no-movie"]) == 0
    assert not (tmp_path / "tr2" / "tracks.xml").exists()      # off by default
    out = tmp_path / "an"
    assert main(["analyze", str(src), "--out", str(out), "--trackmate-xml", "--set", "lisa.skip=true",
                 "--set", "oscillations.skip=true", "--set", "dynamics.plots=false",
                 "--set", "dynamics.ageing_windows=0"]) == 0
    back = read_trackmate_xml(out / "dynamics" / "tracks.xml", include_untracked=True)
    dyn = pd.read_parquet(out / "dynamics" / "tracks.parquet")
    assert len(back) == len(dyn)
    np.testing.assert_array_equal(np.sort(back[C.Y].to_numpy()), np.sort(dyn[C.Y].to_numpy()))
