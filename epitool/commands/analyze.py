"""``epitool analyze INPUT --out DIR [--config FILE]``: the whole pipeline and its report."""

from __future__ import annotations

from ._common import add_input_arguments

NAME = "analyze"
HELP = ("the whole pipeline (segment if needed, measure, LISA, tracking and dynamics, "
        "oscillations) with an index.html report; unchanged stages are not recomputed")


def add_arguments(p) -> None:
    add_input_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (re-run to update)")
    p.add_argument("--overwrite", action="store_true",
                   help="start from scratch (delete DIR first); needed for a non-analyze folder")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="TOML with one table per stage ([measure], [lisa], [dynamics], "
                        "[oscillations], [segment]) of that subcommand's options")
    p.add_argument("--cell-diameter", type=float, default=None, metavar="D",
                   help="expected cell diameter for segmentation when INPUT has no masks")


def run(args) -> int:
    from ..pipeline import main_analyze

    return main_analyze(args)
