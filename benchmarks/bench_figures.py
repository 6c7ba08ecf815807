"""The quick modes of the paper's figures: ``epitool figure N --quick`` wall and CPU time.

    python benchmarks/bench_figures.py [--quick] [--out DIR] [--figures 1,4,5,6]

Each figure runs serially (``--workers 0``) in its own child process, one after the other,
as a user starts it from the shell: the wall time includes starting Python and loading the
compiled kernels from numba's cache (a first run on a fresh machine also compiles them and
is not what this measures: every figure is run once before it is timed). CPU seconds are
the child's (user + system, all threads; ``resource.RUSAGE_CHILDREN``). The issues' limit
for each quick mode is 120 s wall on the 2-core reference machine; the load average at the
start of each run is reported, since other jobs inflate wall time.

The tests run every quick mode once (tests/test_figure*.py) and check its numbers; they do
not time it (a timed test fails on a loaded machine for reasons that are not the code's):
the times are this benchmark's. ``--quick`` here skips the warm-up runs (the timings may
then include compilation).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

try:  # as the package module epitool.benchmarks.bench_figures
    from .common import Column, Table, machine_md, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, machine_md, report  # noqa: E402

FIGURES = (1, 4, 5, 6)
#: the issues' limit for a quick mode, seconds of wall time
BAR_SECONDS = 120.0


def time_figure(n: int, out: Path) -> dict:
    """Run ``epitool figure n --quick --workers 0 --out out`` in a child; wall, CPU, status."""
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "epitool", "figure", str(n), "--quick", "--workers", "0",
                           "--out", str(out)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    err = proc.stderr.strip().splitlines()[-1] if proc.returncode and proc.stderr.strip() else ""
    return {"figure": n, "wall": wall, "cpu": cpu, "rc": proc.returncode, "load": load, "error": err}


def figures_table(runs: list) -> Table:
    rows = []
    for r in runs:
        verdict = "error" if r["rc"] else ("meets" if r["wall"] <= BAR_SECONDS else "MISSES")
        rows.append([f"figure {r['figure']}", r["wall"], r["cpu"], r["load"], verdict])
    return Table("Quick modes of the figures (`epitool figure N --quick --workers 0`, one child each)",
                 ["figure", Column("wall seconds", "s"), Column("CPU seconds", "s"),
                  Column("load average at start"), f"wall <= {BAR_SECONDS:.0f} s"], rows,
                 notes="Serial runs: on an idle machine the wall time is about the CPU time plus "
                       "the start of the interpreter.")


def run(quick: bool = False, out: Path | None = None, figures=FIGURES) -> dict:
    runs = []
    with tempfile.TemporaryDirectory(prefix="epitool-bench-figures-") as tmp:
        for n in figures:
            if not quick:   # compile / load every kernel the figure uses; not timed
                time_figure(n, Path(tmp) / f"warm_{n}")
            r = time_figure(n, Path(tmp) / f"fig{n}")
            runs.append(r)
            if r["rc"]:
                print(f"bench_figures: figure {n} failed: {r['error']}", file=sys.stderr)
    result = {"title": "The figures' quick modes", "intro": machine_md(),
              "tables": [figures_table(runs)], "runs": runs,
              "outro": "Reproduce: `python benchmarks/bench_figures.py` (`--figures 5,6` for some)."}
    return report(result, out, "bench_figures")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--figures", default=",".join(map(str, FIGURES)))
    a = ap.parse_args()
    run(a.quick, a.out, tuple(int(x) for x in a.figures.split(",")))
