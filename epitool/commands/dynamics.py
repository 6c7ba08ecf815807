"""``epitool dynamics INPUT --out DIR``: MSD, Q, Fs, ageing, velocities, DH size."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ._common import (add_input_arguments, add_output_arguments, add_settings_arguments, from_namespace,
                      read_settings, run_stage, table_format)

NAME = "dynamics"
HELP = ("glassy dynamics from a label movie or a tracks table (CSV/parquet/TrackMate XML): "
        "MSD, overlap Q, Fs at the S(k) peak, ageing, velocity field, heterogeneity size")

TABLE_SUFFIXES = (".csv", ".parquet", ".xml")


def add_arguments(p) -> None:
    from ..stages import DynamicsSettings

    add_input_arguments(p)
    add_output_arguments(p)
    p.epilog = ("INPUT may also be a tracks table (.csv, .parquet: frame, track_id, y, x; or a "
                "TrackMate .xml). For a table, --pixel-size converts pixel coordinates to µm "
                "and --frame-interval sets the time per frame; the tracking options apply to "
                "movies only.")
    add_settings_arguments(p, DynamicsSettings, group_title="tracking and dynamics")
    p.add_argument("--columns", default=None, metavar="NAME=COL,...",
                   help="column names of a tracks CSV, e.g. frame=t,track_id=particle")
    p.add_argument("--cells", default=None, metavar="TABLE",
                   help="cell table of INPUT from `epitool measure` (.parquet/.csv) for the tracks' "
                        "measurements instead of measuring again (same --min-area; movie input only)")


def _is_table(path) -> bool:
    p = Path(path)
    return p.suffix.lower() in TABLE_SUFFIXES and p.is_file()


def _read_tracks_table(args):
    from ..trackio import read_tracks_csv, read_trackmate_xml

    path = Path(args.input)
    if path.suffix.lower() == ".xml":
        return read_trackmate_xml(path)
    cols = None
    if args.columns:
        try:
            cols = dict(kv.split("=", 1) for kv in args.columns.split(",") if kv)
        except ValueError:
            raise InputError(f"--columns must be NAME=COL pairs; got {args.columns!r}") from None
    return read_tracks_csv(path, columns=cols)


def run(args) -> int:
    from ..stages import DynamicsSettings, read_cells_table, run_dynamics, write_dynamics

    s = from_namespace(DynamicsSettings, args)
    read = read_settings(args)
    table = _is_table(args.input)
    if table and args.cells:
        raise InputError("--cells needs a label movie as INPUT, not a tracks table")

    def compute(obj):
        if not table:
            cells = read_cells_table(args.cells, obj) if args.cells else None
            return run_dynamics(obj, s, cells=cells)
        tracks = obj
        su = None
        if read.pixel_size is not None:      # a table in pixels, calibrated here
            tracks = tracks.copy()
            for c in ("y", "x"):
                tracks[c] = tracks[c] * read.pixel_size
            su = "µm"
        return run_dynamics(tracks, s, frame_interval=read.frame_interval, space_unit=su)

    _, res = run_stage(NAME, args, s, compute,
                       lambda r, f, m: write_dynamics(r, f, fmt=table_format(args)),
                       load=(lambda: _read_tracks_table(args)) if table else None,
                       extra_inputs=[args.cells])
    k = res.k
    print(f"epitool dynamics: {res.tracks['track_id'].nunique()} tracks, {len(res.lag_statistics)} lags, "
          f"a = {res.a:.4g} {res.space_unit}, k = {k if k is None else round(k, 4)} -> {args.out}")
    return 0
