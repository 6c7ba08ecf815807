"""``epitool measure INPUT --out DIR``: the cell table of a movie."""

from __future__ import annotations

import warnings

from ._common import add_input_arguments, add_output_arguments, read_movie_from_args, table_format

NAME = "measure"
HELP = "measure every cell (area, perimeter, shape index, ellipse, asphericity, intensities)"


def add_arguments(p) -> None:
    add_input_arguments(p)
    add_output_arguments(p)
    p.add_argument("--min-area", type=float, default=None, metavar="AREA",
                   help="drop cells smaller than AREA (µm², or px² when the pixel size is unknown)")
    p.add_argument("--gap", type=int, default=2, metavar="PX",
                   help="background gap (px) still counted as contact for n_neighbors (default 2)")


def run(args) -> int:
    from ..measure import measure_cells
    from ..output import RunRecord, check_output_dir, staged_output, write_table

    check_output_dir(args.out, args.overwrite)
    rec = RunRecord("measure", {k: v for k, v in vars(args).items() if not k.startswith("_")})
    with rec.stage("read"):
        movie = read_movie_from_args(args)
    rec.add_inputs([args.input, args.images])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with rec.stage("measure"):
            cells = measure_cells(movie, min_area=args.min_area, gap=args.gap)
    for w in caught:
        print(f"epitool measure: warning: {w.message}")
    rec.note_movie(movie)
    rec.note("warnings", [str(w.message) for w in caught])
    with staged_output(args.out, args.overwrite) as stage:
        path = write_table(cells, stage / "cells", table_format(args))
        rec.write(stage)
    print(f"epitool measure: {len(cells)} cells in {movie.n_frames} frame(s) -> "
          f"{args.out}/{path.name} (lengths in {movie.length_unit})")
    return 0
