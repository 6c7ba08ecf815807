"""``epitool track INPUT --out DIR``: overlap tracking of a label movie."""

from __future__ import annotations

from ._common import add_input_arguments, add_output_arguments, add_settings_arguments, from_namespace, run_stage, table_format

NAME = "track"
HELP = "track cells by mask overlap (IoU, TrackMate semantics) with divisions and gap closing"


def add_arguments(p) -> None:
    from ..stages import TrackSettings

    add_input_arguments(p)
    add_output_arguments(p)
    add_settings_arguments(p, TrackSettings, group_title="tracking")


def run(args) -> int:
    from ..stages import TrackSettings, run_track, write_track

    s = from_namespace(TrackSettings, args)
    movie, res = run_stage(NAME, args, s, lambda m: run_track(m, s),
                           lambda r, f, m: write_track(r, f, movie=m, fmt=table_format(args)))
    lin = res.lineage
    print(f"epitool track: {len(lin)} tracks, {int((lin['fate'] == 'divided').sum())} divisions over "
          f"{movie.n_frames} frame(s) -> {args.out}/tracks.{table_format(args)}")
    return 0
