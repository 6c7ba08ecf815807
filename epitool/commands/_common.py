"""What every stage subcommand shares: the input and output options and the run wrapper.

A stage subcommand is a declaration: its options are generated from its settings dataclass
(:mod:`epitool.stages`), and :func:`run_stage` reads the movie, calls the library's
``run_<stage>``, writes through ``write_<stage>`` into a staging folder that becomes
``--out`` only when everything succeeded, and records ``run.json``.
"""

from __future__ import annotations

import argparse

from ..settings import to_dict
from ..stages import ReadSettings
from ._options import add_arguments as add_settings_arguments
from ._options import from_namespace


def add_input_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="INPUT",
                   help="TIFF stack/image (ImageJ/OME hyperstack), PNG, .npy, or a folder with one "
                        "frame per file (masks or images, TIFF/PNG/.npy, Cellpose *_masks; the "
                        "number in the names is the frame); labels or images is decided from the "
                        "content (--kind to say it)")
    add_settings_arguments(p, ReadSettings, group_title="input and calibration")


def add_output_arguments(p: argparse.ArgumentParser, tables: bool = True) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder")
    if tables:
        p.add_argument("--csv", action="store_true", help="write tables as CSV instead of parquet")


def read_settings(args) -> ReadSettings:
    return from_namespace(ReadSettings, args)


def read_movie_from_args(args):
    from ..stages import read_input

    return read_input(args.input, read_settings(args))


def table_format(args) -> str:
    return "csv" if getattr(args, "csv", False) else "parquet"


def _collecting():
    """Record every warning of a block (to print once, in one format, and keep in run.json)."""
    import warnings

    cm = warnings.catch_warnings(record=True)
    return cm


def _messages(caught) -> list[str]:
    from ..cli import warning_text

    return [warning_text(w.message) for w in caught]


def print_warnings(name: str, messages) -> None:
    """``epitool NAME: warning: ...`` on stderr, one line per warning."""
    import sys

    for msg in messages:
        print(f"epitool {name}: warning: {msg}", file=sys.stderr)


def run_stage(name: str, args, settings, compute, write, *, load=None, extra_inputs=()):
    """Read the movie (or ``load()`` the input), ``compute(movie) -> result``, then, in a staging folder,
    ``write(result, folder, movie) -> notes`` and ``run.json``; returns ``(movie, result)``.

    Warnings of reading and computing (those the stage collected in ``result.warnings`` and
    any other) are printed on stderr as ``epitool NAME: warning: ...`` and recorded in
    ``run.json`` (``warnings``)."""
    import warnings

    from ..output import RunRecord, check_output_dir, staged_output

    check_output_dir(args.out, args.overwrite)
    read = read_settings(args)
    rec = RunRecord(name, {"input": str(args.input), "read": to_dict(read), name: to_dict(settings)},
                    seed=getattr(settings, "seed", None))
    from ..movie import Movie
    from ..stages import read_input

    with _collecting() as caught:
        warnings.simplefilter("always")
        with rec.stage("read"):
            movie = load() if load is not None else read_input(args.input, read)
        rec.add_inputs([args.input, read.images, *extra_inputs])
        with rec.stage(name):
            result = compute(movie)
    messages = _messages(caught)
    from ..cli import warning_text   # the stage's own warnings, in command-line syntax too
    messages += [m for m in map(warning_text, getattr(result, "warnings", ())) if m not in messages]
    print_warnings(name, messages)
    if isinstance(movie, Movie):
        rec.note_movie(movie)
    rec.note("warnings", messages)
    with staged_output(args.out, args.overwrite) as stage:
        with rec.stage("write"):
            with _collecting() as caught:
                warnings.simplefilter("always")
                notes = write(result, stage, movie)
            later = _messages(caught)
            for k, v in notes.items():
                rec.note(k, v)
        if later:
            print_warnings(name, later)
            rec.note("warnings", messages + later)
        rec.write(stage)
    return movie, result
