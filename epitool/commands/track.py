"""``epitool track INPUT --out DIR``: overlap tracking of a label movie."""

from __future__ import annotations

from ._common import add_input_arguments, add_output_arguments, read_movie_from_args, table_format

NAME = "track"
HELP = "track cells by mask overlap (IoU, TrackMate semantics) with divisions and gap closing"


def add_tracking_arguments(p) -> None:
    g = p.add_argument_group("tracking")
    g.add_argument("--min-iou", type=float, default=0.3,
                   help="link only overlaps with IoU above this (default 0.3, TrackMate's)")
    g.add_argument("--mode", choices=("greedy", "global"), default="greedy",
                   help="greedy: TrackMate's best-source rule; global: one-to-one assignment "
                        "per frame pair (divisions still found)")
    g.add_argument("--max-gap", type=int, default=0, metavar="FRAMES",
                   help="close gaps of up to FRAMES missing frames (default 0)")
    g.add_argument("--min-area", type=float, default=None, metavar="AREA",
                   help="ignore labels smaller than AREA (µm², or px² when the pixel size is unknown)")


def add_arguments(p) -> None:
    add_input_arguments(p)
    add_output_arguments(p)
    add_tracking_arguments(p)
    p.add_argument("--no-movie", action="store_true",
                   help="do not write the tracked-label movie (labels replaced by track ids)")


def run(args) -> int:
    from ..output import RunRecord, check_output_dir, staged_output, write_table
    from ..tracking import lineage, track_cells, write_tracked_labels

    check_output_dir(args.out, args.overwrite)
    rec = RunRecord("track", {k: v for k, v in vars(args).items() if not k.startswith("_")})
    with rec.stage("read"):
        movie = read_movie_from_args(args)
    rec.add_inputs([args.input, args.images])
    with rec.stage("track"):
        tracks = track_cells(movie, min_iou=args.min_iou, mode=args.mode, max_gap=args.max_gap,
                             min_area=args.min_area)
    lin = lineage(tracks, n_frames=movie.n_frames)
    n_div = int((lin["fate"] == "divided").sum())
    rec.note_movie(movie)
    rec.note("summary", {"cells": len(tracks), "tracks": len(lin), "divisions": n_div})
    with staged_output(args.out, args.overwrite) as stage:
        fmt = table_format(args)
        p1 = write_table(tracks, stage / "tracks", fmt)
        write_table(lin, stage / "lineage", fmt)
        if not args.no_movie:
            with rec.stage("write_movie"):
                write_tracked_labels(stage / "tracked_labels.tif", movie, tracks)
        rec.write(stage)
    print(f"epitool track: {len(lin)} tracks, {n_div} divisions over {movie.n_frames} frame(s) "
          f"-> {args.out}/{p1.name}")
    return 0
