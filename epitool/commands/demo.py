"""``epitool demo [--out DIR]``: simulate, render and analyse a small tissue (the README's main job)."""

from __future__ import annotations

NAME = "demo"
HELP = ("simulate a small active vertex-model tissue, render it to a movie and run the whole "
        "analysis on it; writes the report to ./epitool-demo/index.html")


def add_arguments(p) -> None:
    p.add_argument("--out", default="epitool-demo", metavar="DIR",
                   help="output folder (default ./epitool-demo; a previous demo there is replaced)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-demo folder")
    p.add_argument("--quick", action="store_true", help="a tiny run (64 cells, 31 frames) for tests")


def run(args) -> int:
    from ..demo import main_demo

    return main_demo(args)
