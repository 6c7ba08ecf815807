"""The benchmark runner behind ``epitool bench [accuracy|speed|all] [--quick] --out DIR``.

Each benchmark is a module of :mod:`epitool.benchmarks` (the repository's ``benchmarks/``
folder, installed as that subpackage) exposing ``run(quick: bool, out: Path) -> dict``
that prints Markdown and writes its tables into ``out``. The runner calls each selected
module in turn — in this process, one after the other, so timings are not disturbed by a
sibling — and writes into the output folder:

- ``BENCHMARKS.md``: the machine (CPU, cores, Python and library versions), a summary of
  every module (status, seconds), then each module's Markdown, in order;
- ``<module>/``: each module's own files (``*.md``, ``*.csv``, ``*.json``);
- ``plots/*.png``: for every Markdown table whose columns include a time and an accuracy
  measure (the accuracy-versus-time tables), accuracy against time, one point per row;
  for the tables of ratios against a peer library, the ratios as bars; for the end-to-end
  benchmark, the seconds per stage and the scaling with size on log-log axes;
- ``results.json``: the JSON-serialisable part of every module's returned dict, plus
  status and seconds.

A module that raises is reported as failed (with its traceback in ``BENCHMARKS.md``); the
others still run, and :func:`run_suite` reports the failure so the command exits non-zero.

Suites: ``speed`` holds the modules that time epitool against a peer library or measure
scaling (measure, spatial, tracking, dynamics, oscillations, model, e2e); ``accuracy``
those with accuracy-versus-time tables for user knobs (measure, render, segment, spatial,
tracking, oscillations, model, effects); ``all`` is their union. A module with both kinds of
table runs whole in either suite (its tables are not split).
"""

from __future__ import annotations

import importlib
import json
import math
import re
import time
import traceback
from pathlib import Path

#: every benchmark module, in the order of the report
MODULES = ("measure", "segment", "render", "spatial", "tracking", "dynamics", "oscillations",
           "model", "effects", "e2e")
SPEED = ("measure", "spatial", "tracking", "dynamics", "oscillations", "model", "e2e")
ACCURACY = ("measure", "render", "segment", "spatial", "tracking", "oscillations", "model", "effects")
SUITES = {"speed": SPEED, "accuracy": ACCURACY, "all": MODULES}

_RATIO_WORDS = ("speed-up", "speedup", "ratio", "/ this", "x faster")


def suite_modules(suite: str) -> tuple[str, ...]:
    """Module names of a suite (``accuracy``, ``speed`` or ``all``), in report order."""
    from .errors import InputError

    if suite not in SUITES:
        raise InputError(f"unknown benchmark suite {suite!r}; choose one of {sorted(SUITES)}")
    return tuple(m for m in MODULES if m in SUITES[suite])


def _source_benchmarks() -> None:
    """Run from a source checkout (``python -m epitool`` in the repository), the package
    ``epitool.benchmarks`` does not exist: it is the repository's ``benchmarks/`` folder,
    mapped into the package only when epitool is installed. Register that folder under the
    same name, so the same modules run in both layouts."""
    import importlib.util
    import sys

    if "epitool.benchmarks" in sys.modules:
        return
    try:
        importlib.import_module("epitool.benchmarks")
        return
    except ModuleNotFoundError as exc:
        if exc.name != "epitool.benchmarks":
            raise
    src = Path(__file__).resolve().parent.parent / "benchmarks"
    init = src / "__init__.py"
    if not init.is_file():
        return
    spec = importlib.util.spec_from_file_location("epitool.benchmarks", init,
                                                  submodule_search_locations=[str(src)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["epitool.benchmarks"] = mod
    spec.loader.exec_module(mod)


def import_benchmark(name: str):
    """The module ``epitool.benchmarks.bench_<name>``, or None if it is not installed."""
    _source_benchmarks()
    try:
        return importlib.import_module(f"epitool.benchmarks.bench_{name}")
    except ModuleNotFoundError as exc:
        if exc.name in (f"epitool.benchmarks.bench_{name}", "epitool.benchmarks"):
            return None
        raise


def _jsonable(obj, depth=0):
    if depth > 8:
        return None
    if isinstance(obj, dict):
        return {str(k): _jsonable(v, depth + 1) for k, v in obj.items()
                if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v, depth + 1) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    try:  # numpy scalars
        import numpy as np

        if isinstance(obj, np.generic):
            return _jsonable(obj.item(), depth + 1)
        if isinstance(obj, np.ndarray) and obj.size <= 10_000:
            return _jsonable(obj.tolist(), depth + 1)
    except ImportError:  # pragma: no cover
        pass
    return None


# --------------------------------------------------------------------------- Markdown tables

def parse_tables(markdown: str) -> list[dict]:
    """Every pipe table of a Markdown text: ``{"title", "headers", "rows"}`` (cells as text).

    The title is the nearest heading (``#`` line) above the table.
    """
    tables, title, lines = [], "", markdown.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        if line.startswith("#"):
            title = line.lstrip("#").strip()
        if (line.startswith("|") and i + 1 < len(lines)
                and re.fullmatch(r"\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*", lines[i + 1].strip())):
            headers = [h.strip() for h in line.strip("|").split("|")]
            rows = []
            i += 2
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            tables.append({"title": title, "headers": headers, "rows": rows})
            continue
        i += 1
    return tables


def _num(cell: str):
    s = cell.replace("*", "").replace(",", "").strip()
    s = re.sub(r"(x|%|s)$", "", s).strip()
    try:
        v = float(s)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _numeric_column(table, j):
    vals = [_num(r[j]) if j < len(r) else None for r in table["rows"]]
    return vals if sum(v is not None for v in vals) >= 2 else None


_TIME_RE = re.compile(r"\bseconds?\b|\(s\)|\btime[ _]s\b|(^|\s)s/frame|\b[mµu]s per\b|(^|\s)s per\b"
                      r"|_s$|\(ms\)")


def _is_time(h: str) -> bool:
    h = h.lower().strip()
    return bool(_TIME_RE.search(h)) and "err" not in h


def _is_ratio(h: str) -> bool:
    return any(w in h.lower() for w in _RATIO_WORDS)


_ACC_WORDS = ("err", "f1", "recall", "precision", "agreement", "rms", "rel", "accuracy",
              "deviation", "abs dr", "recovered", "frac", "missing", "extra", "k_peak", "diff",
              "corr.", "flagged")


def _is_accuracy(h: str) -> bool:
    h = h.lower()
    return any(w in h for w in _ACC_WORDS)


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:60] or "table"


def plot_tables(name: str, markdown: str, folder: Path) -> list[Path]:
    """PNG plots of the accuracy-versus-time and peer-ratio tables of one module's Markdown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for k, tab in enumerate(parse_tables(markdown)):
        heads = tab["headers"]
        if len(tab["rows"]) < 2 or any(len(r) != len(heads) for r in tab["rows"]):
            continue  # too short to plot, or a '|' inside a cell broke the columns
        ratio_j = [j for j, h in enumerate(heads) if _is_ratio(h) and _numeric_column(tab, j)]
        time_j = [j for j, h in enumerate(heads) if _is_time(h) and not _is_ratio(h)
                  and _numeric_column(tab, j)]
        title_l = tab["title"].lower()
        accuracy_table = ("accuracy" in title_l or "versus" in title_l or " vs " in f" {title_l} "
                          or "f1" in title_l or "error" in title_l)
        if ratio_j:
            fig, ax = plt.subplots(figsize=(6, 3.2))
            j = ratio_j[0]
            vals = _numeric_column(tab, j)
            labs = [" ".join(c for c in r[:2] if c)[:40] for r in tab["rows"]]
            keep = [(lab, v) for lab, v in zip(labs, vals) if v is not None]
            ax.barh(range(len(keep)), [v for _, v in keep], color="#4a7")
            ax.set_yticks(range(len(keep)), [lab for lab, _ in keep], fontsize=7)
            ax.axvline(1.0, color="k", lw=0.8)
            ax.set_xlabel(heads[j])
            ax.set_xscale("log")
            ax.set_title(f"{name}: {tab['title'][:70]}", fontsize=8)
        elif time_j and accuracy_table:
            tj = time_j[0]
            acc = [j for j, h in enumerate(heads) if j not in time_j and not _is_ratio(h)
                   and _is_accuracy(h) and _numeric_column(tab, j)]
            if not acc:
                continue
            knobs = [j for j in range(len(heads)) if j not in acc and j not in time_j
                     and not _is_ratio(heads[j])][:3]
            labels = [" ".join(r[j] for j in knobs if j < len(r))[:28] for r in tab["rows"]]
            fig, axes = plt.subplots(1, min(len(acc), 3), figsize=(3.6 * min(len(acc), 3) + 0.6, 3.4),
                                     squeeze=False)
            tv = _numeric_column(tab, tj)
            for ax, j in zip(axes[0], acc[:3]):
                av = _numeric_column(tab, j)
                pts = [(t, a, lab) for t, a, lab in zip(tv, av, labels) if t is not None and a is not None]
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o", ms=4)
                if len(pts) <= 16:
                    for t, a, lab in pts:
                        ax.annotate(lab, (t, a), fontsize=5.5, xytext=(2, 2), textcoords="offset points")
                pos_t = [p[0] for p in pts if p[0] > 0]
                if pos_t and max(pos_t) / min(pos_t) > 20:
                    ax.set_xscale("log")
                pos_a = [p[1] for p in pts if p[1] > 0]
                if pos_a and len(pos_a) == len(pts) and max(pos_a) / min(pos_a) > 100:
                    ax.set_yscale("log")
                ax.set_xlabel(heads[tj], fontsize=7)
                ax.set_ylabel(heads[j], fontsize=7)
                ax.tick_params(labelsize=6)
            fig.suptitle(f"{name}: {tab['title'][:90]}" + ("" if len(labels) <= 16 else
                         f"  ({len(labels)} rows; knobs: {', '.join(heads[j] for j in knobs)})"), fontsize=7)
        else:
            continue
        fig.tight_layout()
        path = folder / f"{name}_{k:02d}_{_slug(tab['title'])}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def headline(name: str, markdown: str) -> list[str]:
    """One line per row of every peer-ratio table of a module's Markdown (for the summary)."""
    lines = []
    for tab in parse_tables(markdown):
        heads = tab["headers"]
        rj = [j for j, h in enumerate(heads) if _is_ratio(h)]
        if not rj or any(len(r) != len(heads) for r in tab["rows"]):
            continue
        for r in tab["rows"]:
            vals = [f"{heads[j]} **{r[j]}**" for j in rj
                    if r[j].strip() and _num(r[j]) is not None and _num(r[j]) != 1.0]  # 1 = the peer's own row
            if vals:
                label = " / ".join(c for c in r[:2] if c and _num(c) is None) or r[0]
                lines.append(f"- {name}: {tab['title'][:70]} — {label}: {', '.join(vals)}")
    return lines


def _e2e_headline(result: dict) -> list[str]:
    e = result.get("e2e") if isinstance(result, dict) else None
    if not e:
        return []
    cfg = result.get("config", {})
    st = ", ".join(f"{k} {v:.1f} s" for k, v in e["per_stage_seconds"].items())
    cpu = e.get("cpu_seconds") or {}
    out = [f"- e2e: `epitool analyze`, {cfg.get('frames')} frames x ~{cfg.get('cells')} cells at "
           f"{'x'.join(str(v) for v in cfg.get('shape', []))} px: **{e['total_seconds']:.1f} s** wall "
           f"({st}); CPU {sum(v for v in cpu.values() if v):.1f} s; peak memory {e['peak_rss_mb']:.0f} MB"]
    for key, sc in (result.get("scaling") or {}).items():
        ex = ", ".join(f"{k} {v:.2f}" for k, v in sc["exponents"].items() if v is not None)
        out.append(f"- e2e: scaling exponent b (t ∝ {key}^b): {ex}")
    return out


def plot_e2e(result: dict, folder: Path) -> list[Path]:
    """Seconds per stage (bar) and scaling with cells and frames (log-log) of bench_e2e."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    e2e = result.get("e2e")
    if e2e:
        fig, ax = plt.subplots(figsize=(5, 3))
        st = list(e2e["per_stage_seconds"])
        ax.bar(st, [e2e["per_stage_seconds"][s] for s in st], color="#47a")
        ax.set_ylabel("seconds")
        ax.set_title(f"epitool analyze: {e2e['total_seconds']:.1f} s total", fontsize=9)
        fig.tight_layout()
        p = folder / "e2e_stages.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    sc = result.get("scaling_seconds")
    if sc:
        fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
        for ax, key in zip(axes, ("cells", "frames")):
            sizes = sc[key]["sizes"]
            for stage, secs in sc[key]["stages"].items():
                pts = [(x, y) for x, y in zip(sizes, secs) if y and y > 0]
                if pts:
                    ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=stage)
            ax.set_xlabel(key)
            ax.set_ylabel("seconds")
            ax.legend(fontsize=7)
        fig.tight_layout()
        p = folder / "e2e_scaling.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written


# --------------------------------------------------------------------------- runner

def run_suite(suite: str = "all", quick: bool = False, out="bench-results", *,
              modules=None, quiet: bool = False, report=None, command: str | None = None,
              merge: bool = False) -> dict:
    """Run the benchmark modules of ``suite`` into folder ``out``; returns the summary.

    Returns ``{"modules": {name: {"status": "ok"|"failed"|"missing", "seconds", ...}},
    "failed": [names], "report": path}``. ``modules`` (names) overrides the suite's list.
    ``report``: a second copy of ``BENCHMARKS.md`` at that path, its links to the plots
    made relative to it (``docs/BENCHMARKS.md``). ``command``: the command line to quote
    as the one that regenerates the report (default: built from the arguments).
    ``merge``: keep the other modules of an earlier run in ``out`` (its ``results.json`` and
    each module's Markdown in its folder) and rebuild the report with the re-run ones
    replaced — to re-run one benchmark without the whole suite.
    """
    from . import __version__

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = tuple(modules) if modules is not None else suite_modules(suite)
    _source_benchmarks()
    try:
        from .benchmarks.common import machine, machine_md
    except ImportError as exc:  # pragma: no cover - broken install
        raise RuntimeError("epitool.benchmarks is not installed with this epitool") from exc
    prev = None
    if merge and (out / "results.json").is_file():
        prev = json.loads((out / "results.json").read_text())
    summary = {"suite": suite, "quick": quick, "epitool": __version__, "machine": machine(),
               "modules": {}, "failed": []}
    sections: dict = {}
    t_all = time.perf_counter()
    for name in names:
        folder = out / name
        t0 = time.perf_counter()
        entry: dict = {}
        if not quiet:
            print(f"epitool bench: {name} ...", flush=True)
        try:
            mod = import_benchmark(name)
            if mod is None:
                entry = {"status": "missing"}
                sections[name] = f"## {name}\n\nNot installed (no module epitool.benchmarks.bench_{name}).\n"
            else:
                folder.mkdir(parents=True, exist_ok=True)
                result = mod.run(quick=quick, out=folder)
                text = _module_markdown(result, folder)
                entry = {"status": "ok", "result": _jsonable(result)}
                try:
                    plots = plot_tables(name, text, out / "plots")
                    if name == "e2e" and isinstance(result, dict):
                        plots += plot_e2e(result, out / "plots")
                    entry["plots"] = [p.relative_to(out).as_posix() for p in plots]
                except Exception as exc:  # a plot must not fail the benchmark
                    entry["plot_error"] = f"{type(exc).__name__}: {exc}"
                entry["headline"] = headline(name, text) + (_e2e_headline(result) if name == "e2e" else [])
                figs = "".join(f"\n![{Path(p).stem}]({p})\n" for p in entry.get("plots", []))
                sections[name] = f"<!-- bench_{name} -->\n" + text + ("\n" + figs if figs else "")
        except Exception as exc:  # noqa: BLE001 - a failing benchmark is reported, the rest run
            entry = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
            summary["failed"].append(name)
            sections[name] = f"## {name}: FAILED\n\n```\n{traceback.format_exc()[-4000:]}```\n"
            if not quiet:
                print(f"epitool bench: {name} FAILED: {type(exc).__name__}: {exc}", flush=True)
        entry["seconds"] = round(time.perf_counter() - t0, 2)
        summary["modules"][name] = entry
    summary["seconds"] = round(time.perf_counter() - t_all, 2)
    merged_note = ""
    if prev is not None:
        fresh = dict(summary["modules"])
        summary["modules"] = {}
        for name in MODULES:
            if name in fresh:
                summary["modules"][name] = fresh[name]
            elif name in prev.get("modules", {}):
                e = dict(prev["modules"][name])
                summary["modules"][name] = e
                if e.get("status") == "ok":
                    text = _module_markdown(None, out / name)
                    e["headline"] = headline(name, text) + (_e2e_headline(e.get("result") or {})
                                                            if name == "e2e" else [])
                    figs = "".join(f"\n![{Path(p).stem}]({p})\n" for p in e.get("plots", []))
                    sections[name] = f"<!-- bench_{name} -->\n" + text + ("\n" + figs if figs else "")
                else:
                    sections[name] = f"## {name}: {e.get('status')}\n\n{e.get('error', '')}\n"
                    if e.get("status") == "failed":
                        summary["failed"].append(name)
        summary["seconds"] = round(sum(e.get("seconds", 0) for e in summary["modules"].values()), 2)
        merged_note = (f"Re-run on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} and merged "
                       f"into the earlier results: {', '.join(fresh)}.\n\n")
        if command is None:
            command = prev.get("command") or (
                f"epitool bench {prev.get('suite', suite)}{' --quick' if prev.get('quick') else ''} "
                f"--out {out}" + (f" --report {report}" if report is not None else ""))
    sections = [sections[n] for n in summary["modules"] if n in sections]

    rows = "\n".join(f"| {n} | {e['status']} | {e['seconds']:.1f} |" for n, e in summary["modules"].items())
    plots = [p for e in summary["modules"].values() for p in e.get("plots", [])]
    if command is None:
        command = (f"epitool bench {suite}{' --quick' if quick else ''} --out {out}"
                   + (f" --only {','.join(modules)}" if modules is not None else "")
                   + (f" --report {report}" if report is not None else ""))
    summary["command"] = command
    head = (f"# epitool benchmarks ({suite}{', quick' if quick else ''})\n\n"
            f"Generated by `{command}` "
            f"(epitool {__version__}) on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
            f"{summary['seconds']:.0f} s in all.\n\n" + merged_note + machine_md() + "\n"
            "Every speed ratio is measured in this run against the installed peer library.\n\n"
            "| benchmark | status | seconds |\n|---|---|---|\n" + rows + "\n")
    if plots:
        head += f"\n{len(plots)} plots in `plots/`, shown after each benchmark's tables.\n"
    lines = [ln for e in summary["modules"].values() for ln in e.get("headline", [])]
    if lines:
        head += ("\n## Headline figures (collected from the tables below)\n\n"
                 "Speed ratios against the peers and the end-to-end analysis, all from this run:\n\n"
                 + "\n".join(lines) + "\n")
    text = head + "\n" + "\n\n".join(sections)
    main_report = out / "BENCHMARKS.md"
    main_report.write_text(text)
    summary["report"] = str(main_report)
    if report is not None:
        import os

        report = Path(report)
        rel = Path(os.path.relpath(out.resolve(), report.resolve().parent)).as_posix()
        copy = text
        copy = copy.replace("](plots/", f"]({rel}/plots/")
        report.parent.mkdir(parents=True, exist_ok=True)
        report.write_text(copy)
        summary["report_copy"] = str(report)
    (out / "results.json").write_text(json.dumps(_jsonable(summary), indent=1))
    return summary


def _module_markdown(result, folder: Path) -> str:
    """The Markdown a module produced: its returned ``markdown`` or its ``*.md`` files."""
    if isinstance(result, dict):
        for key in ("markdown", "md", "text", "report"):
            if isinstance(result.get(key), str) and "|" in result[key]:
                return result[key]
    texts = [p.read_text() for p in sorted(folder.glob("*.md"))]
    if texts:
        return "\n\n".join(texts)
    return "(no Markdown produced)\n"
