"""Options and steps shared by the subcommands."""

from __future__ import annotations

import argparse

from ..errors import InputError


def add_input_arguments(p: argparse.ArgumentParser) -> None:
    """INPUT plus the calibration overrides every movie-reading command accepts."""
    p.add_argument("input", metavar="INPUT",
                   help="TIFF stack, mask folder (TIFF/PNG/.npy, Cellpose *_masks), or image file")
    g = p.add_argument_group("calibration (overrides the file's metadata)")
    g.add_argument("--pixel-size", type=float, default=None, metavar="UM",
                   help="pixel size in µm (default: from ImageJ/OME metadata, else unknown)")
    g.add_argument("--frame-interval", type=float, default=None, metavar="MIN",
                   help="time between frames in minutes (default: from metadata, else unknown)")
    g.add_argument("--axes", default=None,
                   help="axes of the TIFF, e.g. TYX, TCYX, TZCYX (default: from metadata)")
    g.add_argument("--kind", choices=("auto", "labels", "images"), default="auto",
                   help="what a TIFF INPUT holds (default auto: labels if written by epitool as "
                        "labels or named *mask*/*label*/*seg*, else images)")
    g.add_argument("--images", default=None, metavar="PATH",
                   help="intensity images paired with a mask folder (file or folder)")
    g.add_argument("--channel-names", default=None, metavar="A,B",
                   help="names of the intensity channels, comma separated")
    g.add_argument("--z-project", choices=("max", "mean"), default=None,
                   help="project a Z stack (TZYX/TZCYX) to 2-D by its maximum or mean")
    g.add_argument("--trust-pickle", action="store_true",
                   help="allow loading Cellpose *_seg.npy files (pickles: only from trusted sources)")


def add_output_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder")
    p.add_argument("--csv", action="store_true", help="write tables as CSV instead of parquet")


def read_movie_from_args(args):
    from ..io import read_movie

    names = None
    if args.channel_names:
        names = [s.strip() for s in args.channel_names.split(",") if s.strip()]
        if not names:
            raise InputError("--channel-names is empty")
    return read_movie(args.input, kind=getattr(args, "kind", "auto"), axes=args.axes,
                      pixel_size=args.pixel_size,
                      frame_interval=args.frame_interval, images=args.images,
                      channel_names=names, trust_pickle=args.trust_pickle,
                      z_project=getattr(args, "z_project", None))


def table_format(args) -> str:
    return "csv" if getattr(args, "csv", False) else "parquet"
