"""``epitool figure N --out DIR [--quick] [--scheduler ADDRESS | --workers N]``: regenerate
one of the paper's model figures.

Each figure is a function ``run(out: Path, *, quick: bool, scheduler: str | None,
workers: int | None) -> dict`` in a module of :mod:`epimodel.figures` (``fig4``, ``fig5``,
``fig6``); it writes its tables, figures and a ``figure.json`` record into ``out`` and
returns a summary this command prints. ``--quick`` is the small version the tests run.
"""

from __future__ import annotations

import importlib

NAME = "figure"
HELP = "regenerate one of the paper's model figures (1, 4, 5, 6) from simulations and the epitool pipeline"

#: figure number -> module of epimodel.figures
FIGURES = {"1": "fig1", "4": "fig4", "5": "fig5", "6": "fig6"}


def add_arguments(p) -> None:
    p.add_argument("number", metavar="N", help=f"figure number ({', '.join(FIGURES)})")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quick", action="store_true", help="small, fast version (the tests run it)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the simulations on an existing Dask scheduler (tcp://host:port)")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local Dask worker processes (default: the cores; 0 = serial)")


def run(args) -> int:
    from pathlib import Path

    from ..errors import InputError

    if args.number not in FIGURES:
        raise InputError(f"N {args.number!r}: no such figure; choose one of {', '.join(FIGURES)}")
    try:
        mod = importlib.import_module(f"epimodel.figures.{FIGURES[args.number]}")
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("epimodel.figures"):
            raise InputError(f"figure {args.number} is not available in this version") from None
        raise
    summary = mod.run(Path(args.out), quick=args.quick, scheduler=args.scheduler, workers=args.workers)
    for k, v in summary.items():
        print(f"epitool figure {args.number}: {k}: {v}")
    return 0
