"""``epitool bench [accuracy|speed|all] [--quick] --out DIR``: the benchmark suite."""

from __future__ import annotations

NAME = "bench"
HELP = ("run the benchmarks (accuracy versus time for every knob, speed against the peer "
        "libraries in the same run, the end-to-end analysis) into Markdown tables and PNG plots")


def add_arguments(p) -> None:
    p.add_argument("suite", nargs="?", default="all", choices=("accuracy", "speed", "all"),
                   help="which benchmarks: accuracy-versus-time tables, speed against peers and "
                        "scaling, or all (default)")
    p.add_argument("--quick", action="store_true",
                   help="small sizes (about 2 minutes in all; checks that everything runs, the "
                        "numbers are not the reference figures)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder: BENCHMARKS.md, results.json, plots/, one folder per module")
    p.add_argument("--report", default=None, metavar="FILE",
                   help="also write the report to FILE, its plot links relative to it "
                        "(docs/BENCHMARKS.md is made this way)")
    p.add_argument("--merge", action="store_true",
                   help="with --only: keep the other benchmarks of an earlier run in DIR and "
                        "rebuild the report with these re-run")
    p.add_argument("--only", default=None, metavar="NAME,NAME",
                   help="run only these modules (e.g. spatial,e2e) instead of the whole suite")
    p.epilog = ("Speed claims are ratios against the peer library (tyssue, esda, pyBOAT, laptrack, "
                "scikit-image) measured in the same run; absolute seconds depend on the machine "
                "and its load. A failing benchmark is reported in BENCHMARKS.md, the others still "
                "run, and the command exits with status 1.")


def run(args) -> int:
    from ..bench import MODULES, run_suite
    from ..errors import InputError

    modules = None
    if args.only:
        modules = [m.strip() for m in args.only.split(",") if m.strip()]
        bad = [m for m in modules if m not in MODULES]
        if bad or not modules:
            raise InputError(f"--only: unknown benchmark(s) {bad}; choose from {list(MODULES)}")
    summary = run_suite(args.suite, quick=args.quick, out=args.out, modules=modules,
                        report=args.report, merge=args.merge)
    failed = summary["failed"]
    missing = [n for n, e in summary["modules"].items() if e["status"] == "missing"]
    msg = f"epitool bench: {len(summary['modules'])} benchmark(s) in {summary['seconds']:.0f} s -> {summary['report']}"
    if missing:
        msg += f"; not installed: {', '.join(missing)}"
    if failed:
        msg += f"; FAILED: {', '.join(failed)}"
    print(msg)
    return 1 if failed else 0
