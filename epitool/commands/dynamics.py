"""``epitool dynamics INPUT --out DIR``: MSD, Q, Fs, ageing, velocities, DH size."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ._common import add_input_arguments, add_output_arguments, read_movie_from_args, table_format

NAME = "dynamics"
HELP = ("glassy dynamics from a label movie or a tracks table (CSV/parquet/TrackMate XML): "
        "MSD, overlap Q, Fs at the S(k) peak, ageing, velocity field, heterogeneity size")

TABLE_SUFFIXES = (".csv", ".parquet", ".xml")


def add_arguments(p) -> None:
    from .track import add_tracking_arguments

    add_input_arguments(p)
    add_output_arguments(p)
    add_tracking_arguments(p)
    p.epilog = ("INPUT may also be a tracks table (.csv, .parquet: frame, track_id, y, x; or a "
                "TrackMate .xml). For a table, --pixel-size converts pixel coordinates to µm "
                "and --frame-interval sets the time per frame; the tracking options apply to "
                "movies only.")
    g = p.add_argument_group("dynamics")
    g.add_argument("--a", type=float, default=None, metavar="LENGTH",
                   help="overlap length for Q in the tracks' length unit (the paper: 3.25 or 10 µm; "
                        "default 0.3 x the mean cell spacing)")
    g.add_argument("--k", type=float, default=None,
                   help="wavenumber for Fs, rad per length unit (default: peak of S(k))")
    g.add_argument("--max-lag", type=int, default=None, metavar="FRAMES",
                   help="largest lag (default: every lag up to the movie length - 1)")
    g.add_argument("--ageing-windows", type=int, default=3, metavar="N",
                   help="number of time-origin windows for ageing (default 3; 0 = skip)")
    g.add_argument("--grid", type=int, default=25, help="boxes per side for the velocity field (25)")
    g.add_argument("--top", type=float, default=0.2,
                   help="fraction of fastest boxes for the heterogeneity size (0.2)")
    g.add_argument("--periodic", action="store_true",
                   help="periodic field: heterogeneity regions wrap (set for periodic movies)")
    g.add_argument("--box", default=None, metavar="LY,LX",
                   help="periodic box size (length unit) to unwrap tracks crossing the edges")
    g.add_argument("--no-drift-removal", action="store_true",
                   help="keep the centre-of-mass drift in MSD, Q and Fs")
    g.add_argument("--columns", default=None, metavar="NAME=COL,...",
                   help="column names of a tracks CSV, e.g. frame=t,track_id=particle")
    g.add_argument("--cells", default=None, metavar="TABLE",
                   help="cell table of INPUT from `epitool measure` (.parquet/.csv) for the tracks' "
                        "measurements instead of measuring again (same --min-area; movie input "
                        "only; `epitool analyze` passes its measure stage's table)")
    g.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    g.add_argument("--speed-clusters", action="store_true",
                   help="fast (HH) / slow (LL) clusters: LISA of cell speed over the contact "
                        "graph (movie input only)")
    g.add_argument("--permutations", type=int, default=999,
                   help="LISA permutations for --speed-clusters (default 999)")
    g.add_argument("--seed", type=int, default=0, help="seed of the LISA permutations (0)")


def _read_tracks(args, rec):
    from ..trackio import read_tracks_csv, read_trackmate_xml
    from ..tracking import track_cells

    path = Path(args.input)
    if path.suffix.lower() in TABLE_SUFFIXES and path.is_file():
        if path.suffix.lower() == ".xml":
            tracks = read_trackmate_xml(path)
        else:
            cols = None
            if args.columns:
                try:
                    cols = dict(kv.split("=", 1) for kv in args.columns.split(",") if kv)
                except ValueError:
                    raise InputError(f"--columns must be NAME=COL pairs; got {args.columns!r}") from None
            tracks = read_tracks_csv(path, columns=cols)
        if args.frame_interval is not None:
            tracks.attrs["frame_interval"] = args.frame_interval
        if args.pixel_size is not None:      # a table in pixels, calibrated here
            for c in ("y", "x"):
                tracks[c] = tracks[c] * args.pixel_size
            tracks.attrs["space_unit"] = "µm"
        return tracks, None
    movie = read_movie_from_args(args)
    rec.note_movie(movie)
    if movie.n_frames < 2:
        raise InputError(f"{path}: the movie has a single frame; dynamics need at least 2 frames")
    cells = None
    if getattr(args, "cells", None):
        from .. import columns as C
        from .lisa import read_cells_table

        cells = read_cells_table(args.cells, movie)
        if C.N_NEIGHBORS in cells.columns:  # as track_cells measures it: without neighbours
            cells = cells.drop(columns=[C.N_NEIGHBORS])
    with rec.stage("track"):
        tracks = track_cells(movie, min_iou=args.min_iou, mode=args.mode,
                             max_gap=args.max_gap, min_area=args.min_area, cells=cells)
    return tracks, movie


def run(args) -> int:
    from .. import dynamics as D
    from ..output import RunRecord, check_output_dir, staged_output, write_table

    check_output_dir(args.out, args.overwrite)
    rec = RunRecord("dynamics", {k: v for k, v in vars(args).items() if not k.startswith("_")})
    with rec.stage("read"):
        tracks, movie = _read_tracks(args, rec)
    rec.add_inputs([args.input, args.images, getattr(args, "cells", None)])
    tracks = D.validate_tracks(tracks, what=str(args.input))
    su = tracks.attrs.get("space_unit", "")
    tu = tracks.attrs.get("time_unit", "")
    box = None
    if args.box:
        try:
            box = tuple(float(v) for v in args.box.split(","))
        except ValueError:
            raise InputError(f"--box must be LY,LX; got {args.box!r}") from None
    elif movie is not None and movie.periodic:
        box = (tracks.attrs["box_y"], tracks.attrs["box_x"])
    periodic = args.periodic or (movie is not None and movie.periodic)
    T = int(tracks["frame"].max() - tracks["frame"].min() + 1)
    lags = None if args.max_lag is None else np.arange(1, min(args.max_lag, T - 1) + 1)
    sk_box = box
    if sk_box is None and movie is not None:     # the field of view: k on its grid
        sk_box = (movie.shape[1] * movie.scale, movie.shape[2] * movie.scale)
    with rec.stage("structure_factor"):
        sk = D.structure_factor(tracks, box=sk_box)
    k = args.k if args.k is not None else sk.attrs["k_peak"]
    a = args.a if args.a is not None else 0.3 * sk.attrs["spacing"]
    if not np.isfinite(k):
        k = None
    drift = not args.no_drift_removal
    with rec.stage("lag_statistics"):
        stats = D.lag_statistics(tracks, a=a, k=k, lags=lags, remove_drift=drift, box=box)
    ag = None
    if args.ageing_windows > 0:
        with rec.stage("ageing"):
            ag = D.ageing(tracks, windows=args.ageing_windows, a=a, k=k, lags=lags,
                          remove_drift=drift, box=box)
    with rec.stage("velocities"):
        vel = D.velocities(tracks, remove_drift=True, box=box)
        # the grid covers the field of view (movie) or periodic box, else the centroids
        extent = None
        if box is not None:
            extent = (0.0, box[0], 0.0, box[1])
        elif movie is not None:
            extent = (0.0, movie.shape[1] * movie.scale, 0.0, movie.shape[2] * movie.scale)
        fld = D.velocity_field(vel, grid=args.grid, extent=extent)
        dh = D.heterogeneity_size(vel, grid=args.grid, top=args.top, periodic=periodic,
                                  extent=extent)
    clusters = None
    if args.speed_clusters:
        if movie is None:
            raise InputError("--speed-clusters needs a label movie as INPUT (contacts come "
                             "from the masks), not a tracks table")
        from ..contacts import contacts

        with rec.stage("speed_clusters"):
            con = contacts(movie)
            clusters = D.speed_clusters(vel, con, permutations=args.permutations, seed=args.seed)
        rec.data["seed"] = args.seed
    rec.note("parameters", {"a": a, "k": k, "k_source": "argument" if args.k else "S(k) peak",
                            "a_source": "argument" if args.a else "0.3 x mean cell spacing",
                            "mean_cell_spacing": sk.attrs["spacing"], "box": box,
                            "drift_removed": drift, "space_unit": su, "time_unit": tu,
                            "grid_extent": extent})
    rec.note("summary", {"tracks": int(tracks["track_id"].nunique()),
                         "mean_heterogeneity_boxes": float(dh["n_boxes"].mean()) if len(dh) else None,
                         "mean_heterogeneity_cells": float(dh["n_cells"].mean()) if len(dh) else None})
    with staged_output(args.out, args.overwrite) as stage:
        fmt = table_format(args)
        write_table(stats, stage / "lag_statistics", fmt)
        write_table(sk, stage / "structure_factor", fmt)
        if ag is not None:
            write_table(ag, stage / "ageing", fmt)
        write_table(vel, stage / "velocities", fmt)
        write_table(fld, stage / "velocity_field", fmt)
        write_table(dh, stage / "heterogeneity", fmt)
        if clusters is not None:
            write_table(clusters, stage / "speed_clusters", fmt)
        if movie is not None:
            write_table(tracks, stage / "tracks", fmt)
        if not args.no_plots:
            with rec.stage("plots"):
                D.plot_msd(stats, stage / "msd.png", su, tu)
                D.plot_q(stats, stage / "q.png", ag, tu)
        rec.write(stage)
    print(f"epitool dynamics: {tracks['track_id'].nunique()} tracks, {len(stats)} lags, "
          f"a = {a:.4g} {su}, k = {k if k is None else round(k, 4)} -> {args.out}")
    return 0
