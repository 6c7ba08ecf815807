"""``epitool measure INPUT --out DIR``: the cell table of a movie."""

from __future__ import annotations

from ._common import add_input_arguments, add_output_arguments, add_settings_arguments, from_namespace, run_stage, table_format

NAME = "measure"
HELP = "measure every cell (area, perimeter, shape index, ellipse, asphericity, intensities)"


def add_arguments(p) -> None:
    from ..stages import MeasureSettings

    add_input_arguments(p)
    add_output_arguments(p)
    add_settings_arguments(p, MeasureSettings, group_title="measure")


def run(args) -> int:
    from ..stages import MeasureSettings, run_measure, write_measure

    s = from_namespace(MeasureSettings, args)
    movie, res = run_stage(NAME, args, s, lambda m: run_measure(m, s),
                           lambda r, f, m: write_measure(r, f, table_format(args)))
    print(f"epitool measure: {len(res.cells)} cells in {movie.n_frames} frame(s) -> "
          f"{args.out}/cells.{table_format(args)} (lengths in {movie.length_unit})")
    return 0
