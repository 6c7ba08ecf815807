"""``epitool segment INPUT --out DIR --cell-diameter D``: label masks from images."""

from __future__ import annotations

from ._common import add_input_arguments, read_movie_from_args

NAME = "segment"
HELP = "segment cell images (membrane/junction channel) into label masks (watershed or Cellpose)"


def add_arguments(p) -> None:
    add_input_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder")
    p.add_argument("--cell-diameter", type=float, required=True, metavar="D",
                   help="expected cell diameter (µm; px when the pixel size is unknown)")
    p.add_argument("--channel", default=None, help="channel to segment (default: membrane, or the only one)")
    p.add_argument("--method", choices=("watershed", "cellpose"), default="watershed",
                   help="built-in watershed (default) or Cellpose (optional extra: "
                        'pip install "epitool[cellpose]")')
    p.add_argument("--boundary", choices=("bright", "dark"), default="bright",
                   help="cell outlines are bright lines (membrane, default) or dark gaps")
    p.add_argument("--foreground", choices=("all", "otsu"), default="all",
                   help="'all' for confluent tissue, 'otsu' to leave dark background unlabelled")
    p.add_argument("--min-area", type=float, default=None,
                   help="smallest cell kept (µm²; default 15%% of a disk of the cell diameter)")


def run(args) -> int:
    from ..io import write_tiff
    from ..output import RunRecord, check_output_dir, staged_output
    from ..segmentation import segment

    check_output_dir(args.out, args.overwrite)
    rec = RunRecord("segment", {k: v for k, v in vars(args).items() if not k.startswith("_")})
    with rec.stage("read"):
        movie = read_movie_from_args(args)
    rec.add_inputs([args.input, args.images])
    with rec.stage("segment"):
        seg = segment(movie, args.cell_diameter, channel=args.channel, method=args.method,
                      boundary=args.boundary, foreground=args.foreground, min_area=args.min_area)
    counts = [int(len(set(map(int, (seg.labels[t].ravel()))) - {0})) for t in range(seg.n_frames)]
    rec.note("cells_per_frame", counts)
    with staged_output(args.out, args.overwrite) as stage:
        write_tiff(stage / "masks.tif", seg.labels, pixel_size=movie.pixel_size,
                   frame_interval=movie.frame_interval, kind="labels", compression="zlib")
        rec.write(stage)
    print(f"epitool segment: {seg.n_frames} frame(s), {sum(counts)} cells -> {args.out}/masks.tif")
    return 0
