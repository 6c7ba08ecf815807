"""Bring tracks made elsewhere: TrackMate XML, generic CSV tables, laptrack centroid linking.

Every reader returns the tracks table the dynamics functions take: one row per
(frame, track_id) with ``y, x`` in physical units, ``parent_track_id`` (-1 = none) and
``generation``; units travel in ``df.attrs`` (``space_unit``, ``time_unit``,
``frame_interval``, ``pixel_size``).

Division convention (as :func:`epitool.track`): a mother's track ends at the division
and each daughter starts a new track whose ``parent_track_id`` is the mother's. A
TrackMate track (a whole lineage tree) is therefore cut into segments at every split. At a
*merge* (two spots linking into one, which segmentation errors produce) the incoming
segments end and an unparented segment starts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from . import columns as C
from .errors import InputError, opt


def _segments(frames: np.ndarray, src: np.ndarray, tgt: np.ndarray):
    """Cut a link graph into division-free segments.

    Parameters
    ----------
    frames : (n,) int, frame of each node (nodes are 0..n-1)
    src, tgt : (m,) int, directed links from earlier to later nodes

    Returns
    -------
    seg : (n,) segment id per node (0..), parent : (n_seg,) parent segment (-1), generation.
    """
    n = len(frames)
    n_out = np.bincount(src, minlength=n)
    n_in = np.bincount(tgt, minlength=n)
    pred = np.full(n, -1, np.int64)
    one_in = n_in[tgt] == 1
    pred[tgt[one_in]] = src[one_in]
    seg = np.full(n, -1, np.int64)
    parent: list[int] = []
    gen: list[int] = []
    for i in np.argsort(frames, kind="stable"):
        p = pred[i]
        if p >= 0 and n_out[p] == 1:
            seg[i] = seg[p]
            continue
        seg[i] = len(parent)
        if p >= 0:            # p split: i is a daughter
            parent.append(int(seg[p]))
            gen.append(gen[seg[p]] + 1)
        else:
            parent.append(-1)
            gen.append(0)
    return seg, np.asarray(parent, np.int64), np.asarray(gen, np.int64)


def _finish(df: pd.DataFrame, attrs: dict) -> pd.DataFrame:
    from .dynamics import validate_tracks

    df = validate_tracks(df, what=attrs.get("source", "tracks table"), min_frames=1)
    df = df.sort_values([C.FRAME, C.TRACK_ID], ignore_index=True)
    if C.TIME not in df.columns:   # the dynamics read the frame interval from it
        df.insert(df.columns.get_loc(C.FRAME) + 1, C.TIME,
                  df[C.FRAME].to_numpy() * float(attrs.get("frame_interval") or 1.0))
    df.attrs.update({k: v for k, v in attrs.items() if v is not None})
    return df


def read_trackmate_xml(path, include_untracked: bool = False) -> pd.DataFrame:
    """Read spots and tracks of a TrackMate XML file.

    Parameters
    ----------
    path : str or Path
        A TrackMate ``.xml`` (``File > Save`` in TrackMate).
    include_untracked : bool
        Also return spots that belong to no (filtered) track, each as its own track.

    Returns
    -------
    DataFrame
        ``frame, track_id, y, x, parent_track_id, generation, spot_id,
        trackmate_track_id`` plus ``area`` and ``radius`` when TrackMate computed them.
        ``y, x`` are TrackMate's ``POSITION_Y, POSITION_X`` (physical units);
        ``attrs`` carry ``space_unit``, ``time_unit``, ``frame_interval``, ``pixel_size``
        from the file.

    Raises
    ------
    InputError
        Not a TrackMate XML file, or spots without positions.
    """
    import xml.etree.ElementTree as ET

    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError, LookupError, UnicodeError, ValueError) as exc:
        # LookupError: an unknown encoding in the XML declaration
        raise InputError(f"{path}: cannot read as XML ({' '.join(str(exc).split())[:200]})") from None
    model = root.find("Model")
    if root.tag == "Tracks" and root.find("particle") is not None:
        raise InputError(f"{path}: a TrackMate 'Export tracks to XML' file (<Tracks> of <particle>), "
                         "which has no spot ids or divisions; save the session with TrackMate's "
                         "File > Save (root <TrackMate>) or export the spots as CSV")
    if root.tag == "TrackMate" and model is None and (root.find("AllSpots") is not None
                                                      or root.find("TrackCollection") is not None
                                                      or root.find("SpotCollection") is not None):
        raise InputError(f"{path}: a TrackMate file in an old format (version "
                         f"{root.get('version', 'before 2.0')}, no <Model>), which epitool does not "
                         "read; open it in a current TrackMate and save it again")
    if root.tag != "TrackMate" or model is None:
        raise InputError(f"{path}: not a TrackMate XML file (root <{root.tag}>, no <Model>)")
    spots = model.findall("./AllSpots/SpotsInFrame/Spot")
    if not spots:
        raise InputError(f"{path}: the TrackMate model has no spots")
    def integer(el, key, what, default=None):
        """An integer attribute (ids, frames: within int64), one-line error otherwise."""
        v = el.get(key)
        if v is None and default is not None:
            return default
        try:
            f = float(v)
            if not (np.isfinite(f) and f == round(f) and abs(f) < 2**62):
                raise ValueError
            return int(f) if abs(f) < 2**53 else int(v)
        except (TypeError, ValueError):
            raise InputError(f"{path}: {what} has {key}={v!r}; an integer expected") from None

    def number(el, key, what, default="nan"):
        v = el.get(key, default)
        try:
            return float(v)
        except (TypeError, ValueError):
            raise InputError(f"{path}: {what} has {key}={v!r}; a number expected") from None

    ids, fr, ys, xs, area, radius = [], [], [], [], [], []
    for s in spots:
        a = s.attrib
        what = f"spot {a.get('ID', '?')}"
        if any(k not in a for k in ("ID", "FRAME", "POSITION_X", "POSITION_Y")):
            raise InputError(f"{path}: {what} lacks ID/FRAME/POSITION_X/POSITION_Y")
        ids.append(integer(s, "ID", what))
        fr.append(integer(s, "FRAME", what))
        ys.append(number(s, "POSITION_Y", what))
        xs.append(number(s, "POSITION_X", what))
        area.append(number(s, "AREA", what))
        radius.append(number(s, "RADIUS", what))
    ids = np.asarray(ids, np.int64)
    order = np.argsort(ids, kind="stable")
    dup = np.flatnonzero(np.diff(ids[order]) == 0)
    if dup.size:
        raise InputError(f"{path}: spot ID {int(ids[order][dup[0]])} is used by more than one spot; "
                         "spot IDs must be unique")
    sorted_ids = ids[order]

    def idx_of(v, what):
        v = np.atleast_1d(np.asarray(v, np.int64))
        k = np.minimum(np.searchsorted(sorted_ids, v), len(sorted_ids) - 1)
        bad = sorted_ids[k] != v
        if bad.any():
            raise InputError(f"{path}: {what} links spot ID {int(v[bad][0])}, which is not among "
                             "the spots")
        return order[k]

    filtered = {integer(e, "TRACK_ID", "a FilteredTracks/TrackID")
                for e in model.findall("./FilteredTracks/TrackID")}
    src, tgt, tm_track = [], [], np.full(len(ids), -1, np.int64)
    for trk in model.findall("./AllTracks/Track"):
        tmid = integer(trk, "TRACK_ID", f"track {trk.get('name', '?')}", default=-1)
        if filtered and tmid not in filtered:
            continue
        edges = trk.findall("Edge")
        for e in edges:
            what = f"an edge of track {tmid}"
            a_, b_ = integer(e, "SPOT_SOURCE_ID", what), integer(e, "SPOT_TARGET_ID", what)
            src.append(a_)
            tgt.append(b_)
            tm_track[idx_of(a_, what)] = tmid
            tm_track[idx_of(b_, what)] = tmid
    fr = np.asarray(fr, np.int64)
    if src:
        s_i, t_i = idx_of(src, "an edge"), idx_of(tgt, "an edge")
        flip = fr[s_i] > fr[t_i]                 # TrackMate edges may point backwards
        s_i, t_i = np.where(flip, t_i, s_i), np.where(flip, s_i, t_i)
    else:
        s_i = t_i = np.zeros(0, np.int64)
    keep = tm_track >= 0 if not include_untracked else np.ones(len(ids), bool)
    if not keep.any():
        n_tracks = len(model.findall("./AllTracks/Track"))
        why = ("it has no tracks" if n_tracks == 0 else
               f"none of its {n_tracks} tracks passed TrackMate's track filters")
        raise InputError(f"{path}: {len(ids)} spots but {why}: link them in TrackMate (LAP or "
                         f"overlap tracker) and save again, or pass {opt('include_untracked', True)} "
                         "(epitool.read_trackmate_xml) to take every spot as a track of its own")
    seg, par, gen = _segments(fr, s_i, t_i)
    df = pd.DataFrame({C.FRAME: fr, C.TRACK_ID: seg + 1, C.Y: ys, C.X: xs,
                       C.PARENT_TRACK_ID: np.where(par[seg] >= 0, par[seg] + 1, -1),
                       C.GENERATION: gen[seg], "spot_id": ids, "trackmate_track_id": tm_track,
                       C.AREA: area, "radius": radius})[keep]
    df = df.dropna(axis=1, how="all")
    img = root.find("./Settings/ImageData")
    attrs = {"source": str(path), "space_unit": model.get("spatialunits"),
             "time_unit": model.get("timeunits")}
    if img is not None:
        for key, name in (("pixelwidth", "pixel_size"), ("timeinterval", "frame_interval")):
            if img.get(key) is not None:
                v = number(img, key, "Settings/ImageData")
                if not (np.isfinite(v) and v > 0):
                    raise InputError(f"{path}: Settings/ImageData has {key}={img.get(key)!r}; a "
                                     "number > 0 expected")
                attrs[name] = v
    return _finish(df, attrs)


#: accepted spellings of each column in :func:`read_tracks_csv` (case-insensitive)
ALIASES = {
    C.FRAME: ("frame", "t", "time_point", "timepoint", "FRAME", "frame_number"),
    C.TRACK_ID: ("track_id", "TRACK_ID", "particle", "track", "trackid", "cell_id", "id"),
    C.Y: ("y", "POSITION_Y", "centroid_y", "centroid-0", "y_um", "y (um)"),
    C.X: ("x", "POSITION_X", "centroid_x", "centroid-1", "x_um", "x (um)"),
    C.PARENT_TRACK_ID: ("parent_track_id", "parent", "parent_id", "parent_track"),
}


def read_tracks_csv(path, columns: dict | None = None, frame_interval: float | None = None,
                    space_unit: str | None = None, time_unit: str | None = None) -> pd.DataFrame:
    """Read a tracks table from CSV (or parquet by suffix).

    Columns are found by name (see :data:`ALIASES`: e.g. trackpy's ``particle``,
    TrackMate's ``TRACK_ID, POSITION_X``), or given explicitly with ``columns``
    (``{"frame": "Slice", "y": "Y", ...}``). TrackMate's spot CSV export, whose header is
    followed by three rows of descriptions and units, is recognised: rows whose frame is
    not a number are dropped.

    Returns
    -------
    DataFrame ``frame, track_id, y, x, parent_track_id, generation`` plus every other
    column of the file; ``parent_track_id`` is -1 when the file has none.

    Raises
    ------
    InputError
        A required column is not found (the message lists the columns seen), or values
        are not numbers.
    """
    from .io import read_table_file

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such tracks table")
    raw = read_table_file(path, f"{path} (tracks table)")
    lower = {str(c).lower(): c for c in raw.columns}
    found = {}
    for name, al in ALIASES.items():
        if columns and name in columns:
            if columns[name] not in raw.columns:
                raise InputError(f"{path}: column {columns[name]!r} (given for {name}) not found; "
                                 f"columns are {list(raw.columns)}")
            found[name] = columns[name]
            continue
        for a in al:
            if a.lower() in lower:
                found[name] = lower[a.lower()]
                break
    missing = [n for n in (C.FRAME, C.TRACK_ID, C.Y, C.X) if n not in found]
    if missing:
        raise InputError(f"{path}: no column for {missing}; columns are {list(raw.columns)}. "
                         f"Name them with {opt('columns', missing[0] + '=COLUMN')}")
    df = raw.rename(columns={v: k for k, v in found.items()})
    f = pd.to_numeric(df[C.FRAME], errors="coerce")
    df = df[f.notna()].copy()          # TrackMate's description/unit rows
    for c in (C.FRAME, C.TRACK_ID, C.Y, C.X) + ((C.PARENT_TRACK_ID,) if C.PARENT_TRACK_ID in found else ()):
        df[c] = pd.to_numeric(df[c], errors="coerce")
    if C.PARENT_TRACK_ID not in df.columns:
        df[C.PARENT_TRACK_ID] = -1
    df[C.PARENT_TRACK_ID] = df[C.PARENT_TRACK_ID].fillna(-1).astype(np.int64)
    df = df.dropna(subset=[C.TRACK_ID])   # TrackMate: spots in no track
    if C.GENERATION not in df.columns:
        df[C.GENERATION] = _generations(df)
    attrs = {"source": str(path), "frame_interval": frame_interval, "space_unit": space_unit,
             "time_unit": time_unit}
    return _finish(df, attrs)


def _generations(df: pd.DataFrame) -> np.ndarray:
    par = df.drop_duplicates(C.TRACK_ID).set_index(C.TRACK_ID)[C.PARENT_TRACK_ID].to_dict()
    memo: dict = {}

    def g(t, depth=0):
        if t in memo:
            return memo[t]
        p = par.get(t, -1)
        memo[t] = 0 if (p < 0 or p not in par or depth > 10000) else g(p, depth + 1) + 1
        return memo[t]

    return df[C.TRACK_ID].map(lambda t: g(t)).to_numpy(np.int64)


def link_centroids(cells: pd.DataFrame, max_distance: float, max_gap: int = 0,
                   divisions: bool = True, split_distance: float | None = None) -> pd.DataFrame:
    """Link cell centroids into tracks with laptrack's LAP tracker (optional extra).

    Parameters
    ----------
    cells : DataFrame
        Cell table with ``frame, label, y, x`` (e.g. :func:`epitool.measure_cells`).
    max_distance : float
        Largest frame-to-frame displacement linked, same unit as ``y, x``.
    max_gap : int
        Missing frames bridged (0 = none).
    divisions : bool
        Allow a track to split in two (distance cutoff ``split_distance``, default
        ``max_distance``).

    Returns
    -------
    DataFrame ``frame, label, track_id, parent_track_id, generation, y, x`` (track ids
    start at 1).

    Raises
    ------
    InputError
        laptrack is not installed (``pip install epitool[laptrack]``), or columns missing.
    """
    try:
        from laptrack import LapTrack
    except ImportError:
        raise InputError("centroid linking needs laptrack: pip install 'epitool[laptrack]'") from None
    need = [C.FRAME, C.LABEL, C.Y, C.X]
    if any(c not in cells.columns for c in need):
        raise InputError(f"link_centroids needs columns {need}; got {list(cells.columns)}")
    c2 = max_distance**2
    sc = (split_distance or max_distance) ** 2
    lt = LapTrack(cutoff=c2, gap_closing_cutoff=c2 if max_gap > 0 else False,
                  gap_closing_max_frame_count=max(int(max_gap) + 1, 1),
                  splitting_cutoff=sc if divisions else False, merging_cutoff=False)
    df = cells[need].sort_values([C.FRAME, C.LABEL], ignore_index=True)
    track_df, split_df, _ = lt.predict_dataframe(df, [C.Y, C.X], frame_col=C.FRAME,
                                                 only_coordinate_cols=False)
    track_df = track_df.reset_index(drop=True)
    par = dict(zip(split_df["child_track_id"], split_df["parent_track_id"])) if len(split_df) else {}
    out = pd.DataFrame({C.FRAME: track_df[C.FRAME].to_numpy(), C.LABEL: track_df[C.LABEL].to_numpy(),
                        C.TRACK_ID: track_df["track_id"].to_numpy() + 1})
    out[C.PARENT_TRACK_ID] = track_df["track_id"].map(lambda t: par.get(t, -2) + 1).to_numpy()
    out.loc[out[C.PARENT_TRACK_ID] < 1, C.PARENT_TRACK_ID] = -1
    out[C.GENERATION] = _generations(out)
    out[C.Y] = track_df[C.Y].to_numpy()
    out[C.X] = track_df[C.X].to_numpy()
    out = out.sort_values([C.FRAME, C.LABEL], ignore_index=True)
    out.attrs.update(cells.attrs)
    return out
