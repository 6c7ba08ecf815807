"""``epitool segment INPUT --out DIR --cell-diameter D``: label masks from images."""

from __future__ import annotations

from ._common import add_input_arguments, add_output_arguments, add_settings_arguments, from_namespace, run_stage

NAME = "segment"
HELP = "segment cell images (membrane/junction channel) into label masks (watershed or Cellpose)"


def add_arguments(p) -> None:
    from ..stages import SegmentSettings

    add_input_arguments(p)
    add_output_arguments(p, tables=False)
    # --cell-diameter is needed by the watershed and Cellpose (run_segment says so), not by skeletons
    add_settings_arguments(p, SegmentSettings, group_title="segmentation")


def run(args) -> int:
    from ..stages import SegmentSettings, run_segment, write_segment

    s = from_namespace(SegmentSettings, args)
    _, res = run_stage(NAME, args, s, lambda m: run_segment(m, s),
                       lambda r, f, m: write_segment(r, f))
    print(f"epitool segment: {res.movie.n_frames} frame(s), {sum(res.cells_per_frame)} cells "
          f"-> {args.out}/masks.tif")
    return 0
