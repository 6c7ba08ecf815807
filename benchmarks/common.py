"""Helpers shared by the benchmark scripts: timing, machine description, Markdown tables."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path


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


def md_table(headers, rows) -> str:
    """A Markdown table; floats are shown with 4 significant digits."""
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_report(out, name: str, text: str) -> None:
    print(text)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{name}.md").write_text(text)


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
