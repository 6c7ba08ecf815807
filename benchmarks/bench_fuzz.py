"""Fuzzing every reader of untrusted input (issue 22).

    python benchmarks/bench_fuzz.py [--quick] [--out DIR] [--cases N]

For each reader of :data:`epitool.fuzz.READERS` (ImageJ and OME TIFF, PNG/TIFF/npy mask
folders, Cellpose ``_seg.npy``, TrackMate XML, scene and analysis TOML, ``--cells`` CSV and
parquet), 500 deterministic mutations of a small valid seed (``--quick``: 20) are run one by
one in a forked child process under an address-space limit (``RLIMIT_AS`` = what the
parent maps + 2 GiB) and a 30 s wall-time limit (:func:`epitool.fuzz.run_isolated`), so a
kill or a hang is counted, not suffered. Each case goes through the library call of a user's
input (``read_movie`` with every frame read and ``measure_cells`` for movies). Counted per
reader: results, clear one-line errors, tracebacks (any other exception), kills (a
signal) and time-outs -- the goal is 0, 0, 0 for the last three -- with the slowest case
and the peak resident memory of the worst case (above what the child shares with the
parent at fork).

Tables:
1. Outcomes per reader (counts, seconds, worst peak memory).
2. The corrupted-ImageLength regression case of issue 22 in a child with the same limits.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

try:  # as the package module epitool.benchmarks.bench_fuzz
    from .common import Column, Table, machine_md, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, machine_md, report  # noqa: E402

#: files per reader in the full run (the issue's bar: >= 500)
CASES = 500
QUICK_CASES = 20
TIMEOUT_S = 30.0
MEMORY = 2 * 1024**3
STATUSES = ("result", "error", "traceback", "killed", "timeout")


def _warm_up(work: Path) -> None:
    """Compile and import in the parent, so the children do not each pay the JIT."""
    from epitool.fuzz import READERS, classify, make_seed

    for reader in READERS.values():
        classify(reader, make_seed(reader, work), work)


def bench_readers(n_cases: int, work: Path) -> tuple[Table, dict]:
    from epitool.fuzz import READERS, classify, make_case, run_isolated

    rows, raw, examples = [], {}, {}
    for name, reader in READERS.items():
        counts = dict.fromkeys(STATUSES, 0)
        worst_mb, worst_case, slowest = 0.0, None, 0.0
        bad = []
        t0 = time.perf_counter()
        for i in range(n_cases):
            path = make_case(reader, i, work)
            out = run_isolated(lambda: classify(reader, path, work), timeout=TIMEOUT_S, memory=MEMORY)
            counts[out.status] += 1
            slowest = max(slowest, out.seconds)
            if out.peak_mb is not None and out.peak_mb > worst_mb:
                worst_mb, worst_case = out.peak_mb, i
            if out.status in ("traceback", "killed", "timeout"):
                bad.append({"case": i, "status": out.status, "message": out.message})
        seconds = time.perf_counter() - t0
        raw[name] = {**counts, "seconds": seconds, "worst_peak_mb": worst_mb,
                     "worst_case": worst_case, "slowest_s": slowest, "failures": bad[:20]}
        examples[name] = bad[:3]
        rows.append([name, n_cases, *[counts[s] for s in STATUSES], worst_mb, worst_case,
                     slowest, seconds])
    total = {s: sum(raw[n][s] for n in raw) for s in STATUSES}
    notes = (f"Totals: {sum(total.values())} cases, {total['result']} results, {total['error']} "
             f"clear errors, {total['traceback']} tracebacks, {total['killed']} kills, "
             f"{total['timeout']} time-outs (goal 0, 0, 0). Each case in a forked child with "
             f"RLIMIT_AS = parent's mapping + {MEMORY / 1024**3:g} GiB and a {TIMEOUT_S:g} s limit; "
             "peak memory is the child's VmHWM above its RSS at fork (the peak reset through "
             "/proc/self/clear_refs). Cases are `epitool.fuzz.make_case(reader, i, seed=0)`.")
    bad_lines = [f"{n} case {b['case']}: {b['status']}: {b['message']}" for n, v in examples.items()
                 for b in v]
    if bad_lines:
        notes += "\n\nFirst failures:\n\n" + "\n".join(f"- {x}" for x in bad_lines)
    table = Table("Mutated inputs per reader: outcomes", [
        "reader", "cases", "results", "clear errors", "tracebacks", "kills", "time-outs",
        Column("worst peak memory", "MB", "{:.1f}"), "worst case", Column("slowest case", "s", "{:.2f}"),
        Column("total", "s", "{:.1f}")], rows, labels=["reader"], notes=notes)
    return table, {"readers": raw, "totals": total}


def bench_regression(work: Path) -> tuple[Table, dict]:
    """The issue's case: a 55 KB ImageJ mask whose ImageLength declares 4,980,832 rows."""
    import struct

    import numpy as np

    from epitool import measure_cells, read_movie
    from epitool.errors import InputError
    from epitool.fuzz import run_isolated, tiff_entries
    from epitool.io import write_tiff
    from epitool.synthetic import voronoi_tissue

    good = work / "regression_good.tif"
    write_tiff(good, np.stack([voronoi_tissue((96, 96), 20, seed=t) for t in range(3)]),
               kind="labels", pixel_size=0.5, frame_interval=2.0)
    data = bytearray(good.read_bytes())
    bo, entries, _ = tiff_entries(bytes(data))
    e = next(x for x in entries if x.tag == 257 and x.ifd == 0)
    data[e.value_pos:e.value_pos + 4] = struct.pack(bo + "I", 4_980_832)
    bad = work / "regression_bad.tif"
    bad.write_bytes(bytes(data))

    def case():
        try:
            measure_cells(read_movie(bad))
            return "result", "measured"
        except InputError as exc:
            return "error", str(exc)

    out = run_isolated(case, timeout=TIMEOUT_S, memory=MEMORY)
    rows = [["ImageLength 96 -> 4,980,832", good.stat().st_size / 1000, out.status,
             out.peak_mb, out.seconds, out.message]]
    table = Table("Corrupted ImageLength (issue 22 regression)", [
        "case", Column("file", "KB", "{:.0f}"), "outcome", Column("peak memory", "MB", "{:.1f}"),
        Column("seconds", "s", "{:.2f}"), "message"], rows, labels=["case"],
        notes="Before: the kernel killed `epitool measure` (exit -9) or, with a 6 GB limit, a "
              "numpy._ArrayMemoryError traceback after asking for 7.13 GiB of float64.")
    return table, {"status": out.status, "peak_mb": out.peak_mb, "message": out.message}


def run(quick: bool = False, out: Path | None = None, cases: int | None = None) -> dict:
    n = cases or (QUICK_CASES if quick else CASES)
    with tempfile.TemporaryDirectory(prefix="bench_fuzz_") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        _warm_up(work)
        warm = time.perf_counter() - t0
        t1, r1 = bench_readers(n, work)
        t2, r2 = bench_regression(work)
    results = {"readers": r1, "regression": r2, "cases_per_reader": n, "warm_up_s": warm,
               "title": "Untrusted input: every reader fuzzed",
               "intro": machine_md() + f"\n{n} mutated files per reader (`--quick`: "
                                       f"{QUICK_CASES}; full: {CASES}).\n",
               "tables": [t1, t2]}
    return report(results, out, "bench_fuzz")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_CASES} cases per reader")
    ap.add_argument("--cases", type=int, default=None, help="cases per reader (overrides --quick)")
    ap.add_argument("--out", type=Path, default=None, help="write bench_fuzz.md here")
    a = ap.parse_args()
    run(a.quick, a.out, a.cases)
