"""``epitool analyze INPUT --out DIR [--config FILE] [--set stage.option=value]``: the whole
pipeline and its report."""

from __future__ import annotations

import argparse

from ._common import add_input_arguments

NAME = "analyze"
HELP = ("the whole pipeline (segment if needed, measure, LISA, tracking and dynamics, "
        "oscillations) with an index.html report; unchanged stages are not recomputed")


def add_arguments(p) -> None:
    from ..pipeline import config_help

    add_input_arguments(p)
    p.add_argument("more", nargs="*", metavar="INPUT2", help="more movies: one report each in "
                   "DIR/<movie>/, in parallel on Dask, and a table of all (DIR/movies.parquet)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (re-run to update)")
    p.add_argument("--overwrite", action="store_true",
                   help="start from scratch (delete DIR first); needed for a non-analyze folder")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="TOML with one table per stage ([input], [segment], [measure], [lisa], "
                        "[dynamics], [oscillations]); keys below")
    p.add_argument("--set", action="append", default=[], metavar="STAGE.OPTION=VALUE", dest="overrides",
                   help="override one config key, e.g. --set lisa.permutations=99 (repeatable; "
                        "applied after --config; values are TOML, bare words are strings)")
    p.add_argument("--cell-diameter", default=None, metavar="D",
                   help="the same as --set segment.cell_diameter=D (for inputs without masks; "
                        "a number or auto)")
    p.add_argument("--trackmate-xml", action="store_true",
                   help="the same as --set dynamics.trackmate_xml=true: also write dynamics/tracks.xml "
                        "for TrackMate")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask scheduler (tcp://host:port): several movies one "
                        "per task; one movie frame-parallel (measure, LISA, cluster maps)")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local Dask worker processes: several movies in parallel (default: the "
                        "cores); one movie frame-parallel (default: serial); 0 = serial")
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = "config keys (TOML tables, or --set TABLE.KEY=VALUE):\n" + config_help()


def run(args) -> int:
    from pathlib import Path

    from ..pipeline import analyze, load_config
    from ..settings import to_dict
    from ._common import read_settings

    tables = load_config(args.config)
    # the input options given on the command line take precedence over [input]
    given = {k: v for k, v in to_dict(read_settings(args)).items()
             if getattr(args, k, None) is not None}
    tables = {**tables, "input": {**tables.get("input", {}), **given}}
    overrides = list(args.overrides)
    if args.cell_diameter is not None:
        overrides.append(f"segment.cell_diameter={args.cell_diameter}")
    if args.trackmate_xml:
        overrides.append("dynamics.trackmate_xml=true")
    if args.more:
        from ..errors import InputError
        from ..pipeline import analyze_many

        if args.images:   # one --images cannot belong to several movies
            raise InputError("--images applies to one INPUT; with several, give movies that hold "
                             "their images (TIFF channels, or images beside Cellpose masks)")

        table = analyze_many([args.input, *args.more], args.out, config=tables, overrides=overrides,
                             scheduler=args.scheduler, workers=args.workers, overwrite=args.overwrite,
                             quiet=False)
        failed = int((table["status"] != "done").sum())
        print(f"epitool analyze: {len(table) - failed} of {len(table)} movies done -> "
              f"{Path(args.out) / 'index.html'}")
        return 2 if failed else 0
    if args.workers is not None and args.workers < 0:
        from ..errors import InputError

        raise InputError(f"--workers {args.workers}: give a number of worker processes >= 0")
    res = analyze(args.input, args.out, config=tables, overrides=overrides, overwrite=args.overwrite,
                  quiet=False, scheduler=args.scheduler, workers=args.workers)
    done = ", ".join(f"{s} {v['status']}" for s, v in res.stages.items())
    print(f"epitool analyze: {done} -> {Path(args.out) / 'index.html'}")
    return 0
