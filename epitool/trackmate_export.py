"""Tracks as a TrackMate XML file (``File > Load a TrackMate file`` in Fiji).

epitool's tracks (one row per cell and frame; a daughter starts a new track whose
``parent_track_id`` is its mother's, :mod:`epitool.tracking`) become a TrackMate model:

- every row is a **spot**: ``POSITION_X, POSITION_Y`` = the centroid ``x, y`` in the
  tracks' length unit (µm, model units, or pixels), ``POSITION_Z = 0``, ``FRAME``,
  ``POSITION_T = frame x frame interval``, ``RADIUS`` = the equivalent-circle radius
  ``sqrt(area / pi)`` (when the table has ``area``), ``AREA``, ``QUALITY = 1``,
  ``VISIBILITY = 1`` and epitool's ``LABEL`` (the mask label) and ``EPITOOL_TRACK_ID``;
- consecutive spots of a track are linked by an **edge** (also across a closed gap; the
  track then counts a gap), and the last spot of a mother is linked to the first spot of
  each daughter (a split);
- a **TrackMate track** is a whole lineage tree (a root track and every descendant),
  ``TRACK_ID`` 0, 1, ... in the order of the roots' epitool track ids, all listed as
  filtered (visible). ``LINK_COST`` is ``1 - link_iou`` (the overlap of the two cells)
  where the tracker recorded it, else 0.

A track seen in a single frame with no daughter has no edge: TrackMate keeps it as a spot
that belongs to no track (:func:`epitool.read_trackmate_xml` returns it with
``include_untracked=True``). ``Settings`` describe the image (size, frames, calibration;
the input file when there is one, so TrackMate can open it beside the tracks), with
TrackMate's manual detector and tracker so that nothing is re-detected.

The file is written so that TrackMate's reader (``TmXmlReader``: every spot attribute but
``ID`` and ``name`` is a number, features are declared with their dimension, the filter
and analyser elements exist) and epitool's own :func:`epitool.read_trackmate_xml` read it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd

from . import columns as C
from .errors import InputError

__all__ = ["write_trackmate_xml", "trackmate_tree"]

#: TrackMate's version whose file layout this follows (TrackMate 7)
TRACKMATE_VERSION = "7.11.1"

# feature, name, short name, dimension, isint
_SPOT_FEATURES = (
    ("QUALITY", "Quality", "Quality", "QUALITY", False),
    ("POSITION_X", "X", "X", "POSITION", False),
    ("POSITION_Y", "Y", "Y", "POSITION", False),
    ("POSITION_Z", "Z", "Z", "POSITION", False),
    ("POSITION_T", "T", "T", "TIME", False),
    ("FRAME", "Frame", "Frame", "NONE", True),
    ("RADIUS", "Radius", "R", "LENGTH", False),
    ("VISIBILITY", "Visibility", "Visibility", "NONE", True),
    ("AREA", "Area", "Area", "AREA", False),
    ("LABEL", "Mask label (epitool)", "Label", "NONE", True),
    ("EPITOOL_TRACK_ID", "epitool track id", "epitool track", "NONE", True),
)
_EDGE_FEATURES = (
    ("SPOT_SOURCE_ID", "Source spot ID", "Source ID", "NONE", True),
    ("SPOT_TARGET_ID", "Target spot ID", "Target ID", "NONE", True),
    ("LINK_COST", "Edge cost", "Cost", "COST", False),
    ("EDGE_TIME", "Edge time", "Edge T", "TIME", False),
    ("EDGE_X_LOCATION", "Edge X", "Edge X", "POSITION", False),
    ("EDGE_Y_LOCATION", "Edge Y", "Edge Y", "POSITION", False),
    ("DISPLACEMENT", "Displacement", "Disp.", "LENGTH", False),
)
_TRACK_FEATURES = (
    ("TRACK_INDEX", "Track index", "Index", "NONE", True),
    ("TRACK_ID", "Track ID", "ID", "NONE", True),
    ("NUMBER_SPOTS", "Number of spots in track", "N spots", "NONE", True),
    ("NUMBER_GAPS", "Number of gaps", "N gaps", "NONE", True),
    ("NUMBER_SPLITS", "Number of split events", "N splits", "NONE", True),
    ("NUMBER_MERGES", "Number of merge events", "N merges", "NONE", True),
    ("NUMBER_COMPLEX", "Number of complex points", "N complex", "NONE", True),
    ("TRACK_START", "Track start", "Track start", "TIME", False),
    ("TRACK_STOP", "Track stop", "Track stop", "TIME", False),
    ("TRACK_DURATION", "Track duration", "Duration", "TIME", False),
    ("EPITOOL_ROOT_TRACK_ID", "epitool track id of the root", "epitool root", "NONE", True),
)


def _num(v) -> str:
    """A number as TrackMate reads it (Java ``Double.valueOf``): shortest round-trip repr."""
    v = float(v)
    if not math.isfinite(v):
        return "NaN"
    return repr(v)


def _unit(u) -> str:
    u = str(u or "")
    return {"": "pixel", "px": "pixel"}.get(u, u)


def trackmate_tree(tracks: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The spots and edges of ``tracks`` as TrackMate sees them.

    Returns
    -------
    spots : DataFrame
        The rows sorted by (frame, track_id), with ``spot_id`` (0, 1, ...) and
        ``tm_track`` (TrackMate track of the lineage tree; -1 for a lone spot).
    edges : DataFrame
        ``source, target`` (spot ids, earlier to later), ``kind`` ("link" or "split"),
        ``tm_track``.
    """
    need = [C.FRAME, C.TRACK_ID, C.Y, C.X]
    missing = [c for c in need if c not in tracks.columns]
    if missing:
        raise InputError(f"TrackMate export needs a tracks table with {need}; missing {missing}")
    df = tracks.sort_values([C.FRAME, C.TRACK_ID], kind="stable", ignore_index=True).copy()
    if df.duplicated([C.TRACK_ID, C.FRAME]).any():
        raise InputError("TrackMate export: a track has two rows in one frame")
    df["spot_id"] = np.arange(len(df), dtype=np.int64)
    parent = (df.drop_duplicates(C.TRACK_ID).set_index(C.TRACK_ID)[C.PARENT_TRACK_ID]
              .astype(np.int64).to_dict() if C.PARENT_TRACK_ID in df.columns else {})
    present = set(df[C.TRACK_ID].unique().tolist())

    def root(t):
        seen = set()
        while parent.get(t, -1) in present and t not in seen:   # a cycle cannot hang the loop
            seen.add(t)
            t = parent[t]
        return t

    by_track = df.groupby(C.TRACK_ID, sort=True)["spot_id"]
    first, last = by_track.first().to_dict(), by_track.last().to_dict()
    src, tgt, kind = [], [], []
    ids = df.sort_values([C.TRACK_ID, C.FRAME], kind="stable")
    sid, tid = ids["spot_id"].to_numpy(), ids[C.TRACK_ID].to_numpy()
    same = tid[1:] == tid[:-1]
    src += sid[:-1][same].tolist()
    tgt += sid[1:][same].tolist()
    kind += ["link"] * int(same.sum())
    for t in sorted(present):
        p = parent.get(t, -1)
        if p in present and p != t:
            src.append(last[p])
            tgt.append(first[t])
            kind.append("split")
    edges = pd.DataFrame({"source": np.asarray(src, np.int64), "target": np.asarray(tgt, np.int64),
                          "kind": kind})
    roots = {t: root(t) for t in present}
    df["root"] = df[C.TRACK_ID].map(roots)
    linked = set(edges["source"].tolist()) | set(edges["target"].tolist())
    tree_roots = sorted({r for r, s in zip(df["root"], df["spot_id"]) if s in linked})
    tm_of_root = {r: i for i, r in enumerate(tree_roots)}
    df["tm_track"] = [tm_of_root.get(r, -1) if s in linked else -1
                      for r, s in zip(df["root"], df["spot_id"])]
    edges["tm_track"] = df["tm_track"].to_numpy()[edges["source"].to_numpy()] if len(edges) else []
    return df, edges


def _declarations(parent, tag, features):
    el = ET.SubElement(parent, tag)
    for feat, name, short, dim, isint in features:
        ET.SubElement(el, "Feature", feature=feat, name=name, shortname=short, dimension=dim,
                      isint="true" if isint else "false")


def write_trackmate_xml(tracks: pd.DataFrame, path, *, shape=None, pixel_size: float | None = None,
                        frame_interval: float | None = None, space_unit: str | None = None,
                        time_unit: str | None = None, image_path=None) -> Path:
    """Write ``tracks`` as a TrackMate XML file (module docstring), atomically.

    Parameters
    ----------
    tracks : DataFrame
        epitool tracks: ``frame, track_id, y, x`` (physical units), optionally
        ``parent_track_id``, ``label``, ``area``, ``link_iou``; ``attrs`` may carry
        ``pixel_size``, ``frame_interval``, ``space_unit``, ``time_unit``.
    path : str or Path
        The ``.xml`` to write.
    shape : (T, Y, X), optional
        The movie's shape (the image TrackMate shows the tracks on); default: frames and
        extent of the tracks.
    pixel_size, frame_interval, space_unit, time_unit : optional
        Calibration (default: from ``tracks.attrs``; a pixel size of 1 and a frame
        interval of 1 when unknown).
    image_path : str or Path, optional
        The movie file, recorded in ``Settings/ImageData`` so TrackMate opens it.

    Returns
    -------
    Path
    """
    from ._version import __version__
    from .output import atomic_write

    a = tracks.attrs
    ps = pixel_size if pixel_size is not None else a.get("pixel_size")
    fi = frame_interval if frame_interval is not None else a.get("frame_interval")
    ps = float(ps) if ps else 1.0
    fi = float(fi) if fi else 1.0
    su = _unit(space_unit if space_unit is not None else a.get("space_unit"))
    tu = _unit(time_unit if time_unit is not None else a.get("time_unit")) if (
        time_unit or a.get("time_unit")) else "frame"
    spots, edges = trackmate_tree(tracks)
    if shape is None:
        shape = (int(spots[C.FRAME].max()) + 1 if len(spots) else 1,
                 int(math.ceil(spots[C.Y].max() / ps)) + 1 if len(spots) else 1,
                 int(math.ceil(spots[C.X].max() / ps)) + 1 if len(spots) else 1)
    T, H, W = (int(v) for v in shape)

    root = ET.Element("TrackMate", version=TRACKMATE_VERSION)
    ET.SubElement(root, "Log").text = (f"Written by epitool {__version__} (epitool tracks: overlap "
                                       "tracking with divisions); spots are cell centroids.")
    model = ET.SubElement(root, "Model", spatialunits=su, timeunits=tu)
    decl = ET.SubElement(model, "FeatureDeclarations")
    _declarations(decl, "SpotFeatures", _SPOT_FEATURES)
    _declarations(decl, "EdgeFeatures", _EDGE_FEATURES)
    _declarations(decl, "TrackFeatures", _TRACK_FEATURES)

    has_area = C.AREA in spots.columns
    has_label = C.LABEL in spots.columns
    all_spots = ET.SubElement(model, "AllSpots", nspots=str(len(spots)))
    fr = spots[C.FRAME].to_numpy(np.int64)
    ys, xs = spots[C.Y].to_numpy(float), spots[C.X].to_numpy(float)
    area = spots[C.AREA].to_numpy(float) if has_area else np.full(len(spots), np.nan)
    radius = np.sqrt(np.where(area > 0, area, np.nan) / np.pi)
    lab = spots[C.LABEL].to_numpy(np.int64) if has_label else None
    tid = spots[C.TRACK_ID].to_numpy(np.int64)
    cuts = np.flatnonzero(np.diff(fr)) + 1
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(spots)]):
        frame_el = ET.SubElement(all_spots, "SpotsInFrame", frame=str(int(fr[lo])))
        for i in range(lo, hi):
            attrs = {"ID": str(i), "name": f"ID{i}", "QUALITY": "1.0",
                     "POSITION_X": _num(xs[i]), "POSITION_Y": _num(ys[i]), "POSITION_Z": "0.0",
                     "POSITION_T": _num(fr[i] * fi), "FRAME": str(int(fr[i])),
                     "RADIUS": _num(radius[i] if np.isfinite(radius[i]) else ps),
                     "VISIBILITY": "1", "EPITOOL_TRACK_ID": str(int(tid[i]))}
            if has_area:
                attrs["AREA"] = _num(area[i])
            if lab is not None:
                attrs["LABEL"] = str(int(lab[i]))
            ET.SubElement(frame_el, "Spot", attrs)
    if len(spots) == 0:
        ET.SubElement(all_spots, "SpotsInFrame", frame="0")

    iou = spots[C.LINK_IOU].to_numpy(float) if C.LINK_IOU in spots.columns else None
    all_tracks = ET.SubElement(model, "AllTracks")
    filtered = ET.SubElement(model, "FilteredTracks")
    e_src, e_tgt = edges["source"].to_numpy(np.int64), edges["target"].to_numpy(np.int64)
    e_tm = edges["tm_track"].to_numpy(np.int64) if len(edges) else np.zeros(0, np.int64)
    tm = spots["tm_track"].to_numpy(np.int64)
    roots = spots["root"].to_numpy(np.int64)
    for k in range(int(tm.max()) + 1 if len(tm) and tm.max() >= 0 else 0):
        members = np.flatnonzero(tm == k)
        mine = np.flatnonzero(e_tm == k)
        n_out = np.bincount(e_src[mine], minlength=len(spots))
        gaps = int(np.sum(fr[e_tgt[mine]] - fr[e_src[mine]] > 1))
        t0, t1 = fr[members].min() * fi, fr[members].max() * fi
        trk = ET.SubElement(all_tracks, "Track", {
            "name": f"Track_{k}", "TRACK_INDEX": str(k), "TRACK_ID": str(k),
            "NUMBER_SPOTS": str(len(members)), "NUMBER_GAPS": str(gaps),
            "NUMBER_SPLITS": str(int(np.sum(n_out > 1))), "NUMBER_MERGES": "0",
            "NUMBER_COMPLEX": "0", "TRACK_START": _num(t0), "TRACK_STOP": _num(t1),
            "TRACK_DURATION": _num(t1 - t0), "EPITOOL_ROOT_TRACK_ID": str(int(roots[members[0]]))})
        for j in mine:
            s, t = int(e_src[j]), int(e_tgt[j])
            cost = 0.0
            if iou is not None and edges["kind"].iat[j] == "link" and np.isfinite(iou[t]):
                cost = 1.0 - float(iou[t])
            ET.SubElement(trk, "Edge", {
                "SPOT_SOURCE_ID": str(s), "SPOT_TARGET_ID": str(t), "LINK_COST": _num(cost),
                "EDGE_TIME": _num(0.5 * (fr[s] + fr[t]) * fi),
                "EDGE_X_LOCATION": _num(0.5 * (xs[s] + xs[t])),
                "EDGE_Y_LOCATION": _num(0.5 * (ys[s] + ys[t])),
                "DISPLACEMENT": _num(math.hypot(xs[t] - xs[s], ys[t] - ys[s]))})
        ET.SubElement(filtered, "TrackID", TRACK_ID=str(k))

    settings = ET.SubElement(root, "Settings")
    img = Path(image_path).resolve() if image_path else None
    ET.SubElement(settings, "ImageData", filename=img.name if img else "",
                  folder=str(img.parent) if img else "", width=str(W), height=str(H),
                  nslices="1", nframes=str(T), pixelwidth=_num(ps), pixelheight=_num(ps),
                  voxeldepth="1.0", timeinterval=_num(fi))
    ET.SubElement(settings, "BasicSettings", xstart="0", xend=str(W - 1), ystart="0",
                  yend=str(H - 1), zstart="0", zend="0", tstart="0", tend=str(T - 1))
    rad = float(np.nanmedian(radius)) if np.isfinite(radius).any() else ps
    ET.SubElement(settings, "DetectorSettings", DETECTOR_NAME="MANUAL_DETECTOR", RADIUS=_num(rad))
    ET.SubElement(settings, "InitialSpotFilter", feature="QUALITY", value="0.0", isabove="true")
    ET.SubElement(settings, "SpotFilterCollection")
    ET.SubElement(settings, "TrackerSettings", TRACKER_NAME="MANUAL_TRACKER")
    ET.SubElement(settings, "TrackFilterCollection")
    an = ET.SubElement(settings, "AnalyzerCollection")
    for tag in ("SpotAnalyzers", "EdgeAnalyzers", "TrackAnalyzers"):
        ET.SubElement(an, tag)
    ET.SubElement(root, "GUIState", state="ConfigureViews")
    ET.indent(root, space="  ")
    path = Path(path)
    with atomic_write(path, "wb") as fh:
        ET.ElementTree(root).write(fh, encoding="UTF-8", xml_declaration=True)
    return path
