"""napari plugin: open an ``epitool analyze`` folder as layers, run the analysis on layers.

Declared in ``epitool/napari.yaml`` (npe2 manifest, entry point ``napari.manifest``; install
with ``pip install "epitool[napari]"``). Nothing here imports napari: the reader returns
napari's *layer data tuples* ``(data, kwargs, layer_type)``, so it is tested without a
viewer, and the widget function is plain Python with annotations that napari's
``autogenerate`` turns into a form.

Layers of an analysis folder (decisions where napari leaves a choice):

- every image channel of the movie (``Image``), scaled to the pixel size;
- ``labels``: the masks (``Labels``); when tracking ran, the tracked labels (label = track
  id) with the tracks' time-mean measurements as layer ``features`` (one row per track id,
  ``index`` = the label value), since napari attaches features to label values, not to
  (frame, label) pairs;
- ``LISA classes``: ``cluster_codes.tif`` as a ``Labels`` layer coloured with the report's
  colours (code -> colour, 0 transparent);
- ``tracks``: a ``Tracks`` layer ``(track_id, t, y, x)`` in pixels with the division graph
  ``{daughter: [mother]}``.

Coordinates: napari's ``scale`` carries the pixel size (and 1 for time), so measurements in
the layer match the tables' physical units.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from . import columns as C


def _folder(path) -> Path | None:
    p = Path(path[0] if isinstance(path, (list, tuple)) else path)
    if p.is_file() and p.name in ("index.html", "analyze.json", "stages.json"):
        p = p.parent
    return p if p.is_dir() and (p / "stages.json").is_file() else None


def napari_get_reader(path):
    """npe2 reader hook: the reader for an epitool analyze folder, else ``None``."""
    return read_analysis if _folder(path) is not None else None


def _tracked_features(tracks: pd.DataFrame) -> pd.DataFrame:
    num = [c for c in tracks.columns if tracks[c].dtype.kind in "fi"
           and c not in (C.FRAME, C.LABEL, C.TRACK_ID, C.PARENT_TRACK_ID, C.GENERATION)]
    feats = tracks.groupby(C.TRACK_ID)[num].mean().reset_index()
    first = tracks.sort_values(C.FRAME).groupby(C.TRACK_ID)[[C.FRAME]].first()
    feats = feats.merge(first.rename(columns={C.FRAME: "first_frame"}), on=C.TRACK_ID)
    feats.insert(0, "index", feats[C.TRACK_ID].to_numpy())
    return feats


def tracks_layer_data(tracks: pd.DataFrame, pixel_size: float) -> tuple:
    """``(data (N, 4) [track_id, t, y, x] in pixels, graph {daughter: [mother]})``."""
    df = tracks.sort_values([C.TRACK_ID, C.FRAME])
    data = np.column_stack([df[C.TRACK_ID].to_numpy(float), df[C.FRAME].to_numpy(float),
                            df[C.Y].to_numpy(float) / pixel_size, df[C.X].to_numpy(float) / pixel_size])
    graph = {}
    if C.PARENT_TRACK_ID in df.columns:
        firsts = df.groupby(C.TRACK_ID)[C.PARENT_TRACK_ID].first()
        graph = {int(t): [int(p)] for t, p in firsts.items() if p >= 0}
    return data, graph


def read_analysis(path) -> list[tuple]:
    """Layer data tuples of an ``epitool analyze`` folder (see the module docstring)."""
    import tifffile

    from .plots import CLUSTER_COLORS
    from .stages import ReadSettings, read_input

    folder = _folder(path)
    if folder is None:
        from .errors import InputError

        raise InputError(f"{path}: not an epitool analyze folder (no stages.json)")
    record = json.loads((folder / "analyze.json").read_text()) if (folder / "analyze.json").is_file() else {}
    state = json.loads((folder / "stages.json").read_text())
    info = record.get("movie_info", {})
    px = float(info.get("pixel_size") or 1.0)
    scale = (1.0, px, px)
    layers = []
    src = record.get("input")
    movie = None
    if src and Path(src).exists():
        # the read settings of the input are recorded in every stage's run.json
        runs = [folder / s / "run.json" for s in state if (folder / s / "run.json").is_file()]
        read = json.loads(runs[0].read_text())["arguments"].get("read", {}) if runs else {}
        movie = read_input(src, ReadSettings(**{k: (tuple(v) if isinstance(v, list) else v)
                                                 for k, v in read.items()}))
        for name, stack in movie.images.items():
            layers.append((np.asarray(stack[:]), {"name": name, "scale": scale, "blending": "additive"},
                           "image"))
    tracked = folder / "dynamics" / "tracks.parquet"
    tracks = pd.read_parquet(tracked) if tracked.is_file() else None
    if movie is not None and movie.labels is not None:
        if tracks is not None:
            from .tracking import relabel

            lab = relabel(movie.labels, tracks)
            layers.append((lab, {"name": "tracked labels", "scale": scale,
                                 "features": _tracked_features(tracks)}, "labels"))
        else:
            layers.append((np.asarray(movie.labels[:]), {"name": "labels", "scale": scale}, "labels"))
    codes = folder / "lisa" / "cluster_codes.tif"
    if codes.is_file():
        cmap = {0: "transparent"}
        cmap.update({k: CLUSTER_COLORS[k] for k in range(1, len(CLUSTER_COLORS))})
        layers.append((tifffile.imread(codes), {"name": "LISA classes", "scale": scale,
                                                "colormap": cmap, "opacity": 0.6}, "labels"))
    if tracks is not None:
        data, graph = tracks_layer_data(tracks, px)
        layers.append((data, {"name": "tracks", "graph": graph, "scale": (1.0, px, px),
                              "tail_length": 10}, "tracks"))
    return layers


def analyze_layers(labels: "napari.layers.Labels", image: "napari.layers.Image | None" = None,
                   out: Path = Path("epitool-napari"), pixel_size: float = 1.0,
                   frame_interval: float = 1.0) -> list[tuple]:
    """Run ``epitool analyze`` on open layers (labels ``(T, Y, X)`` or ``(Y, X)``, an optional
    intensity image of the same shape) into ``out``; returns the result folder's layers.
    Shown as a widget by napari (``autogenerate``)."""
    from .io import write_tiff
    from .pipeline import analyze

    out = Path(out)
    src = out.parent / f".{out.name}-input"
    src.mkdir(parents=True, exist_ok=True)
    lab = np.asarray(labels.data)
    masks = write_tiff(src / "layer_masks.tif", lab if lab.ndim == 3 else lab[None], kind="labels",
                       pixel_size=pixel_size, frame_interval=frame_interval)
    config = {}
    if image is not None:
        img = np.asarray(image.data, dtype=np.float32)
        path = write_tiff(src / "layer_image.tif", img if img.ndim == 3 else img[None], kind="images",
                          pixel_size=pixel_size, frame_interval=frame_interval)
        config["input"] = {"images": str(path), "channel_names": [getattr(image, "name", "intensity")]}
    analyze(masks, out, config=config)
    return read_analysis(out)
