"""``epitool sweep SCENE --grid key=v1,v2 [--grid ...] [--seeds N] --out DIR``: a parameter sweep."""

from __future__ import annotations

import sys

NAME = "sweep"
HELP = ("Run a vertex-model scene at every point of a grid of overrides (and seeds) on Dask "
        "workers: one simulate folder per point, one row per point in DIR/sweep.parquet; "
        "re-running resumes. See docs/sweep.md.")


def _window(text):
    import argparse

    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI (two lag times), got {text!r}") from None
    return lo, hi


def add_arguments(p) -> None:
    p.add_argument("scene", metavar="SCENE", help="scene file (TOML); see docs/model.md")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a swept scene field and its values, e.g. --grid mechanics.p0=3.7,3.8,3.9 "
                        "(repeatable: the Cartesian product is run; values are TOML as with "
                        "simulate --set)")
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="also sweep run.seed = 0 .. N-1")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="sweep folder (points/<id>/ and sweep.parquet); an existing sweep is continued")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run on an existing Dask cluster, e.g. tcp://scheduler-host:8786 "
                            "(dask-jobqueue for SLURM/PBS: docs/sweep.md)")
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="local Dask worker processes (default: the number of cores; "
                            "0 = one after another in this process)")
    p.add_argument("--summary", action="append", default=None, metavar="NAME",
                   help="summary observable column (repeatable; default final_n_cells, "
                        "mean_shape_index, pressure_fluctuation, msd_exponent; also "
                        "final_energy, t1_rate)")
    p.add_argument("--msd-window", type=_window, default=None, metavar="LO,HI",
                   help="lag-time window (model time) of the MSD exponent fit "
                        "(default 10%%-50%% of the recorded duration)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args) -> int:
    import epimodel

    try:
        table = epimodel.sweep(args.scene, args.grid, seeds=args.seeds, out=args.out,
                               scheduler=args.scheduler, workers=args.workers,
                               summaries=args.summary, msd_window=args.msd_window,
                               progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"epitool sweep: interrupted; the finished points are kept in {args.out} "
              "(sweep.parquet is up to date); re-run the same command to resume", file=sys.stderr)
        return 130
    counts = table["status"].value_counts().to_dict()
    import json
    from pathlib import Path

    record = Path(args.out) / "sweep.json"   # where the points ran, as the sweep recorded it
    engine = json.loads(record.read_text()).get("engine", "") if record.is_file() else ""
    print(f"{len(table)} points: {counts.get('done', 0)} done, {counts.get('failed', 0)} failed "
          f"({engine}); table {args.out}/sweep.parquet")
    show = [c for c in table.columns if c not in ("path", "worker", "cpu_seconds", "start_step")]
    with __import__("pandas").option_context("display.width", 200, "display.max_columns", 30,
                                             "display.max_colwidth", 60):
        print(table[show].to_string(index=False, max_rows=60))
    return 1 if counts.get("failed", 0) else 0
