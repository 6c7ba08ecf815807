"""The benchmark runner behind ``epitool bench [accuracy|speed|all] [--quick] --out DIR``.

Each benchmark is a module of :mod:`epitool.benchmarks` (the repository's ``benchmarks/``
folder, installed as that subpackage) exposing ``run(quick: bool, out: Path) -> dict``.
The dict holds the module's results as records: ``tables``, a list of :class:`Table`
(title, columns with units, rows as data, and the kind of table -- accuracy against time,
a speed ratio against a peer, or cost against size -- naming the columns each kind plots),
and optionally ``title``, ``intro`` and ``outro`` (the module's heading and prose), besides
any raw numbers. :func:`render_markdown` turns the records into Markdown: the module
prints it and writes it into ``out`` when run as a script, and the runner puts the same
text into the report. The runner calls each selected module in turn — in this process,
one after the other, so timings are not disturbed by a sibling — and writes into the
output folder:

- ``BENCHMARKS.md``: the machine (CPU, cores, Python and library versions), a summary of
  every module (status, seconds), the headline figures (every row of every ratio table,
  and the end-to-end run), then each module's Markdown, in order;
- ``<module>/``: each module's own files (``*.md``, ``*.csv``, ``*.json``);
- ``plots/*.png``, made from the records by :func:`plot_tables`: accuracy against time for
  the ``accuracy_vs_time`` tables (one point per row), the ratios as bars for the
  ``ratio`` tables, log-log lines for the ``scaling`` tables; and the seconds per stage of
  the end-to-end benchmark;
- ``results.json``: every module's returned dict (its tables as dicts, see
  :meth:`Table.to_dict`; the rest as far as it is JSON-serialisable), plus status and
  seconds. ``--merge`` rebuilds the report of the modules it does not re-run from it.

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
import numbers
import re
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: every benchmark module, in the order of the report
#: the peer libraries benchmarks compare with (the ``bench`` extra; not needed to analyse)
PEERS = ("esda", "libpysal", "pyboat", "tyssue", "laptrack", "dask", "distributed")

MODULES = ("measure", "segment", "render", "spatial", "tracking", "dynamics", "oscillations",
           "model", "effects", "e2e", "bigmovie", "sweep", "theory", "fuzz", "figures")
SPEED = ("measure", "spatial", "tracking", "dynamics", "oscillations", "model", "e2e", "bigmovie",
         "sweep", "figures")
ACCURACY = ("measure", "render", "segment", "spatial", "tracking", "oscillations", "model", "effects",
            "theory")
SUITES = {"speed": SPEED, "accuracy": ACCURACY, "all": MODULES}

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


# --------------------------------------------------------------------------- records

#: what a table measures, which decides its plot: accuracy against time (one point per row,
#: a knob setting each), a speed ratio against a peer (bars), cost against size (log-log)
KINDS = ("accuracy_vs_time", "ratio", "scaling")


@dataclass(frozen=True)
class Column:
    """One column of a benchmark table.

    Parameters
    ----------
    name : str
        The header, as printed (it may spell the unit too, e.g. ``"epitool (s)"``).
    unit : str, optional
        Unit of the values: ``"s"``, ``"ms"``, ``"%"``, ``"x"`` (a ratio), ``"MB"``, ...;
        None for labels and dimensionless numbers.
    fmt : str
        Format of a float cell (a :meth:`str.format` template; ``"{:.0f}x"`` prints a ratio
        as ``12x``). Integers, strings and booleans print as they are; None as an empty cell.
    """

    name: str
    unit: str | None = None
    fmt: str = "{:.4g}"


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _plain(v):
    """A cell as a JSON-able Python value (numpy scalars unwrapped)."""
    if isinstance(v, np.generic):
        v = v.item()
    if v is None or isinstance(v, (str, bool, int, float)):
        return v
    return str(v)


@dataclass(frozen=True)
class Table:
    """One benchmark table: what each ``benchmarks/bench_*.py`` returns, as data.

    The Markdown (:func:`render_markdown`), the plots (:func:`plot_tables`) and the headline
    figures (:func:`headline`) are all made from these records.

    Parameters
    ----------
    title : str
        The table's heading (also the title of its plot).
    columns : sequence of Column or str
        The columns, in order (a string is a column of that name with no unit).
    rows : sequence of sequences
        The cells, as data: numbers, strings (labels, or a note such as ``"-"``), booleans,
        None (empty).
    kind : {"accuracy_vs_time", "ratio", "scaling"}, optional
        What the table measures; None: a table only, not plotted.
    time : sequence of str
        ``accuracy_vs_time``: the one time column (the x axis); ``scaling``: the time
        columns (the y axes).
    accuracy : sequence of str
        ``accuracy_vs_time``: the accuracy columns (one panel each, up to three).
    ratio : sequence of str
        ``ratio``: the ratio columns (peer time / epitool time; 1 marks the peer's own row).
    size : str, optional
        ``scaling``: the size column (the x axis).
    labels : sequence of str
        The columns that name a row (the knobs, the case), for the plots' annotations and
        the headline; default: the first two columns that hold no number.
    level : int
        Heading level (``3`` prints ``### title``); 0 prints no heading: the table continues
        the section above it.
    intro, notes : str
        Prose between the heading and the table, and after the table.
    """

    title: str
    columns: tuple
    rows: tuple
    kind: str | None = None
    time: tuple = ()
    accuracy: tuple = ()
    ratio: tuple = ()
    size: str | None = None
    labels: tuple = ()
    level: int = 3
    intro: str = ""
    notes: str = ""

    def __post_init__(self):
        cols = tuple(c if isinstance(c, Column) else Column(**c) if isinstance(c, dict) else Column(str(c))
                     for c in self.columns)
        object.__setattr__(self, "columns", cols)
        object.__setattr__(self, "rows", tuple(tuple(r) for r in self.rows))
        for f in ("time", "accuracy", "ratio", "labels"):
            v = getattr(self, f)
            object.__setattr__(self, f, (v,) if isinstance(v, str) else tuple(v))
        names = [c.name for c in cols]
        for r in self.rows:
            if len(r) != len(cols):
                raise ValueError(f"table {self.title!r}: a row of {len(r)} cells for {len(cols)} columns")
        named = [*self.time, *self.accuracy, *self.ratio, *self.labels] + ([self.size] if self.size else [])
        unknown = [n for n in named if n not in names]
        if unknown:
            raise ValueError(f"table {self.title!r}: no column(s) {unknown} among {names}")
        need = {"accuracy_vs_time": len(self.time) == 1 and len(self.accuracy) >= 1,
                "ratio": len(self.ratio) >= 1,
                "scaling": self.size is not None and len(self.time) >= 1, None: True}
        if self.kind not in need:
            raise ValueError(f"table {self.title!r}: kind {self.kind!r} is not one of {KINDS}")
        if not need[self.kind]:
            raise ValueError(f"table {self.title!r}: a {self.kind} table names "
                             + {"accuracy_vs_time": "one time column and accuracy columns",
                                "ratio": "its ratio columns",
                                "scaling": "its size column and time columns"}[self.kind])

    # -- access
    def index(self, name: str) -> int:
        """Position of the column ``name``."""
        return [c.name for c in self.columns].index(name)

    def values(self, name: str) -> list:
        """The numbers of column ``name``, None where a cell holds no finite number."""
        j = self.index(name)
        return [float(r[j]) if _is_number(r[j]) and math.isfinite(r[j]) else None for r in self.rows]

    def cell(self, row, j: int) -> str:
        """Cell ``j`` of ``row`` as printed."""
        v, col = row[j], self.columns[j]
        if v is None:
            return ""
        if isinstance(v, (bool, np.bool_)):
            return str(bool(v))
        if isinstance(v, numbers.Integral):
            return str(int(v))
        if isinstance(v, numbers.Real):
            return col.fmt.format(float(v))
        return str(v)

    def label_columns(self) -> list[int]:
        if self.labels:
            return [self.index(n) for n in self.labels]
        text = [j for j in range(len(self.columns))
                if not any(_is_number(r[j]) for r in self.rows)]
        return text[:2]

    def row_label(self, row, width: int = 40) -> str:
        return " ".join(c for c in (self.cell(row, j) for j in self.label_columns()) if c)[:width]

    # -- (de)serialisation, for results.json and ``--merge``
    def to_dict(self) -> dict:
        """A JSON-able dict; a non-finite float is kept as its printed text."""
        def cell(row, j):
            v = row[j]
            if _is_number(v) and not math.isfinite(float(v)):
                return self.cell(row, j)
            return _plain(v)

        return {"title": self.title, "kind": self.kind,
                "columns": [{"name": c.name, "unit": c.unit, "fmt": c.fmt} for c in self.columns],
                "rows": [[cell(r, j) for j in range(len(r))] for r in self.rows],
                "time": list(self.time), "accuracy": list(self.accuracy), "ratio": list(self.ratio),
                "size": self.size, "labels": list(self.labels), "level": self.level,
                "intro": self.intro, "notes": self.notes}

    @classmethod
    def from_dict(cls, d: dict) -> "Table":
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


def as_table(t) -> Table:
    """A :class:`Table` from a Table or its :meth:`Table.to_dict`."""
    return t if isinstance(t, Table) else Table.from_dict(t)


def markdown_table(t: Table) -> str:
    """The pipe table of ``t`` alone (numeric columns right-aligned), ending in a newline."""
    def numberlike(v, col):  # a number, or a non-finite one as to_dict keeps it (text)
        return _is_number(v) or (isinstance(v, str) and v in
                                 {col.fmt.format(x) for x in (math.nan, math.inf, -math.inf)})

    numeric = [any(numberlike(r[j], c) for r in t.rows) and
               all(numberlike(r[j], c) or r[j] is None for r in t.rows) for j, c in enumerate(t.columns)]
    lines = ["| " + " | ".join(c.name for c in t.columns) + " |",
             "|" + "|".join("---:" if num else "---" for num in numeric) + "|"]
    lines += ["| " + " | ".join(t.cell(r, j) for j in range(len(r))) + " |" for r in t.rows]
    return "\n".join(lines) + "\n"


def render_table(t) -> str:
    """One table's section: heading (unless ``level`` is 0), intro, the table, notes."""
    t = as_table(t)
    parts = ([f"{'#' * t.level} {t.title}"] if t.level else []) + [t.intro, markdown_table(t), t.notes]
    return "\n\n".join(p.strip("\n") for p in parts if p and p.strip()) + "\n"


def render_markdown(result: dict) -> str:
    """The Markdown of one benchmark module, from the records it returned.

    ``result`` holds ``tables`` (a list of :class:`Table` or their dicts) and optionally
    ``title`` (printed as a ``##`` heading), ``intro`` (after the title) and ``outro`` (after
    the last table). This one function makes both what a benchmark script prints and the
    module's section of ``BENCHMARKS.md``.
    """
    parts = [f"## {result['title']}" if result.get("title") else "", result.get("intro") or ""]
    parts += [render_table(t) for t in result.get("tables", ())]
    parts.append(result.get("outro") or "")
    return "\n\n".join(p.strip("\n") for p in parts if p and p.strip()) + "\n"


# --------------------------------------------------------------------------- plots

def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:60] or "table"


def plot_tables(name: str, tables, folder: Path) -> list[Path]:
    """PNG plots of one module's tables, by their kind: accuracy against time, peer ratios
    as bars, cost against size on log-log axes. Tables of no kind, or with fewer than two
    plottable rows, are not plotted. Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for k, tab in enumerate(as_table(t) for t in tables):
        fig = None
        if tab.kind == "ratio":
            vals = tab.values(tab.ratio[0])
            keep = [(tab.row_label(r), v) for r, v in zip(tab.rows, vals) if v is not None and v > 0]
            if len(keep) >= 2:
                fig, ax = plt.subplots(figsize=(6, 3.2))
                ax.barh(range(len(keep)), [v for _, v in keep], color="#4a7")
                ax.set_yticks(range(len(keep)), [lab for lab, _ in keep], fontsize=7)
                ax.axvline(1.0, color="k", lw=0.8)
                ax.set_xlabel(tab.ratio[0])
                ax.set_xscale("log")
                ax.set_title(f"{name}: {tab.title[:70]}", fontsize=8)
        elif tab.kind == "accuracy_vs_time":
            tv = tab.values(tab.time[0])
            labels = [tab.row_label(r, 28) for r in tab.rows]
            panels = []
            for acc in tab.accuracy[:3]:
                av = tab.values(acc)
                pts = [(t, a, lab) for t, a, lab in zip(tv, av, labels) if t is not None and a is not None]
                if len(pts) >= 2:
                    panels.append((acc, pts))
            if panels:
                fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels) + 0.6, 3.4),
                                         squeeze=False)
                for ax, (acc, pts) in zip(axes[0], panels):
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
                    ax.set_xlabel(tab.time[0], fontsize=7)
                    ax.set_ylabel(acc, fontsize=7)
                    ax.tick_params(labelsize=6)
                knobs = [tab.columns[j].name for j in tab.label_columns()]
                fig.suptitle(f"{name}: {tab.title[:90]}" + ("" if len(labels) <= 16 else
                             f"  ({len(labels)} rows; knobs: {', '.join(knobs)})"), fontsize=7)
        elif tab.kind == "scaling":
            xs = tab.values(tab.size)
            lines = []
            for col in tab.time:
                pts = [(x, y) for x, y in zip(xs, tab.values(col)) if x and y and x > 0 and y > 0]
                if len(pts) >= 2:
                    lines.append((col, pts))
            if lines:
                fig, ax = plt.subplots(figsize=(4.6, 3.4))
                for col, pts in lines:
                    ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=col)
                ax.set_xlabel(tab.size)
                units = {tab.columns[tab.index(c)].unit for c, _ in lines}
                ax.set_ylabel(units.pop() if len(units) == 1 and None not in units else "")
                ax.legend(fontsize=7)
                ax.set_title(f"{name}: {tab.title[:70]}", fontsize=8)
        if fig is None:
            continue
        fig.tight_layout()
        path = folder / f"{name}_{k:02d}_{_slug(tab.title)}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def headline(name: str, tables) -> list[str]:
    """One line per row of every ratio table of a module (for the report's summary)."""
    lines = []
    for tab in (as_table(t) for t in tables):
        if tab.kind != "ratio":
            continue
        rj = [tab.index(c) for c in tab.ratio]
        for r in tab.rows:
            vals = [f"{tab.columns[j].name} **{tab.cell(r, j)}**" for j in rj
                    if _is_number(r[j]) and math.isfinite(r[j]) and r[j] != 1.0]  # 1 = the peer's own row
            if vals:
                label = " / ".join(c for c in (tab.cell(r, j) for j in tab.label_columns()) if c)
                lines.append(f"- {name}: {tab.title[:70]} — {label}: {', '.join(vals)}")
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
    """Seconds per stage of bench_e2e (bars), from its ``e2e`` record (its scaling tables
    are plotted by :func:`plot_tables`)."""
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
    from ._version import __version__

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
                result = records(mod.run(quick=quick, out=folder), name)
                entry = {"status": "ok", "result": result}
                try:
                    plots = plot_tables(name, result["tables"], out / "plots")
                    if name == "e2e":
                        plots += plot_e2e(result, out / "plots")
                    entry["plots"] = [p.relative_to(out).as_posix() for p in plots]
                except Exception as exc:  # a plot must not fail the benchmark
                    entry["plot_error"] = f"{type(exc).__name__}: {exc}"
                entry["headline"], sections[name] = _section(name, entry)
        except ModuleNotFoundError as exc:   # a peer library of the comparison is not installed
            if exc.name not in PEERS:
                raise
            entry = {"status": "missing", "error": f"needs the peer library {exc.name}: "
                                                   'pip install "epitool[bench]"'}
            sections[name] = f"## {name}\n\nNot run: {entry['error']}.\n"
            if not quiet:
                print(f"epitool bench: {name}: {entry['error']}", flush=True)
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
                if e.get("status") == "ok" and "tables" in (e.get("result") or {}):
                    e["headline"], sections[name] = _section(name, e)
                elif e.get("status") == "ok":  # an earlier run without records: its Markdown file
                    e["headline"] = []
                    texts = [f.read_text() for f in sorted((out / name).glob("*.md"))]
                    sections[name] = f"<!-- bench_{name} -->\n" + ("\n\n".join(texts) or "(no tables)\n")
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


def records(result, name: str = "benchmark") -> dict:
    """A module's returned dict with its tables checked and made JSON-able.

    ``result["tables"]`` (a list of :class:`Table` or their dicts) is required: the report,
    the plots and the headline are made from it. The other entries are kept as far as they
    are JSON-serialisable (for ``results.json``).
    """
    if not isinstance(result, dict) or not isinstance(result.get("tables"), (list, tuple)):
        raise TypeError(f"bench_{name}.run() must return a dict with a list of tables "
                        f"(epitool.bench.Table), got {type(result).__name__}")
    tables = [as_table(t).to_dict() for t in result["tables"]]
    return {**_jsonable({k: v for k, v in result.items() if k != "tables"}), "tables": tables}


def _section(name: str, entry: dict) -> tuple[list[str], str]:
    """(headline lines, report section) of a module's entry, from its records."""
    result = entry["result"]
    lines = headline(name, result["tables"]) + (_e2e_headline(result) if name == "e2e" else [])
    figs = "".join(f"\n![{Path(p).stem}]({p})\n" for p in entry.get("plots", []))
    return lines, f"<!-- bench_{name} -->\n" + render_markdown(result) + ("\n" + figs if figs else "")
