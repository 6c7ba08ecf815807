"""Helpers shared by the benchmark scripts: timing, machine description, the report.

The table records (:class:`~epitool.bench.Table`, :class:`~epitool.bench.Column`) and the
Markdown renderer live in :mod:`epitool.bench`; they are re-exported here for the scripts.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

from epitool.bench import Column, Table, render_markdown  # noqa: F401 - re-exported


def best_time(fn, repeat: int = 3, number: int = 1) -> float:
    """Best wall time of ``repeat`` runs of ``number`` calls, in seconds per call."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def machine() -> dict:
    """CPU, cores and library versions, for the header of every report."""
    import importlib.metadata as md

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    libs = {}
    for name in ("epitool", "numpy", "scipy", "scikit-image", "numba", "pandas", "tifffile",
                 "opencv-python-headless", "esda", "libpysal", "pyboat", "tyssue", "laptrack"):
        try:
            libs[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "libraries": libs}


def machine_md() -> str:
    m = machine()
    libs = ", ".join(f"{k} {v}" for k, v in m["libraries"].items())
    return f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; {libs}\n"


def report(result: dict, out, name: str) -> dict:
    """Print the Markdown of a benchmark's records and, with ``out``, write it to
    ``out/<name>.md``; returns ``result``.

    The Markdown is rendered from ``result["tables"]`` (and ``title``, ``intro``, ``outro``)
    by :func:`epitool.bench.render_markdown`, the function that makes the same module's
    section of ``BENCHMARKS.md``.
    """
    text = render_markdown(result)
    print(text, flush=True)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{name}.md").write_text(text)
    return result


def peak_rss_mb() -> float:
    """Peak resident memory of this process since exec (VmHWM), in MB.

    ``getrusage().ru_maxrss`` would include the parent's memory at fork time."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmHWM in /proc/self/status")


def scenes_dir() -> Path:
    """The example scenes (``sample_data/scenes/*.toml``): the repository's folder, or the
    copy an installed epitool ships as ``epitool/benchmarks/scenes/``."""
    here = Path(__file__).resolve().parent
    for folder in (here.parent / "sample_data" / "scenes", here / "scenes"):
        if folder.is_dir():
            return folder
    raise FileNotFoundError(f"no example scenes in {here.parent / 'sample_data' / 'scenes'} "
                            f"nor in {here / 'scenes'}")


def fit_exponent(x, y) -> float:
    """Exponent b of ``y ~ x**b`` (least squares in log-log) over the positive, finite
    points; NaN with fewer than two."""
    import numpy as np

    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def run_child(script, spec: dict, workdir, tag: str = "", env: dict | None = None) -> dict:
    """Run ``script --child SPEC`` in a fresh interpreter (its memory is its own) and return
    the JSON it wrote to ``spec["result"]`` (set here, under ``workdir``). ``env`` adds to the
    child's environment (e.g. ``PYTHONPATH`` of an earlier version, :func:`baseline_tree`)."""
    import json
    import os
    import subprocess
    import sys

    workdir = Path(workdir)
    spec = {**spec, "result": str(workdir / f"result{tag}.json")}
    sp = workdir / f"spec{tag}.json"
    sp.write_text(json.dumps(spec))
    proc = subprocess.run([sys.executable, str(Path(script).resolve()), "--child", str(sp)],
                          capture_output=True, text=True, env={**os.environ, **(env or {})})
    if proc.returncode != 0:
        raise RuntimeError(f"analyze child failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(Path(spec["result"]).read_text())


def baseline_tree(rev: str, dest) -> Path | None:
    """The ``epitool`` package of commit ``rev`` extracted under ``dest`` (``git archive``,
    no worktree registered), for a child process to import instead of the current one
    (``PYTHONPATH=dest``): benchmarks time the earlier implementation side by side with
    the current one in the same run. None when this is not a git checkout or ``rev`` is
    unknown (an installed epitool), so the benchmark reports the current code alone."""
    import shutil
    import subprocess

    root = Path(__file__).resolve().parents[1]
    if shutil.which("git") is None or not (root / ".git").exists():
        return None
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    arch = subprocess.run(["git", "-C", str(root), "archive", "--format=tar", rev, "epitool"],
                          capture_output=True)
    if arch.returncode != 0:
        return None
    subprocess.run(["tar", "-x", "-C", str(dest)], input=arch.stdout, check=True)
    return dest
