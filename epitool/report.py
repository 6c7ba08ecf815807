"""``index.html``: the report of an ``epitool analyze`` folder.

Rendered from what is on disk and from the record of the run that writes it: each stage's
section lists every figure of its folder, in order (numbered files in numeric order), with
a caption saying what it shows, and links every table with its row count and the units of
its columns. A stage that was not computed in this run is labelled for what it is: read back
from an earlier run (with that run's date and time), skipped (with the reason; an earlier
run's folder is not shown), failed, or not run because an earlier stage failed or the run
was interrupted. The warnings of reading the input and of each stage (for a stage read back,
those of the run that computed it) are listed with it, and counted in the stage table. The summary table at the top is :func:`epitool.summary.summary_table` of
the tables on disk.
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path

#: what each figure shows, by file name pattern (first match)
CAPTIONS = (
    (r"cluster_map_t(\d+)\.png", "LISA cluster map of frame {0}: HH hotspots (red), LL coldspots "
                                 "(blue), HL/LH outliers, their rims in darker shades, NS grey"),
    (r"legend\.png", "colour key of the cluster maps and the cluster movie"),
    (r"cluster_movie\.gif", "LISA classes of every cell over time (animated; colours as in the maps)"),
    (r"moran_scatter\.png", "Moran scatter plot: standardised value against the mean of its "
                            "neighbours; the slope is Moran's I"),
    (r"msd\.png", "mean squared displacement against lag (drift removed), with slopes 1 "
                  "(diffusive) and 2 (ballistic)"),
    (r"q\.png", "overlap function Q(lag) for all time origins and for ageing windows; "
                "the dotted line is 1/e (tau_alpha)"),
    (r"velocity_field\.png", "box-mean cell velocities of the middle frame, coloured by speed"),
    (r"tracks\.png", "cell trajectories; + marks where a daughter track starts (division)"),
    (r"wavelet_tile(\d+)\.png", "wavelet power spectrum of tile {0} (normalised by the signal "
                                "variance) with its ridge (red) and the cone of influence (pale)"),
    (r"period_map\.png", "dominant period of each tile on the grid"),
    (r"power_over_time\.png", "median and quartiles of ridge power and period over time"),
    (r"period_by_class\.png", "dominant period of the tiles by LISA class of their time-mean value"),
    (r"power_by_class\.png", "mean ridge power of the tiles by LISA class"),
    (r"speed_by_class\.png", "cell speed by LISA class of the same cell in the same frame "
                             "(the paper's Fig. 2c-g: slow jammed hotspots, fast coldspots)"),
)

#: what each table holds
TABLE_NOTES = {
    "cells": "one row per cell and frame: position, area, perimeter, shape, intensities",
    "contacts": "contact graph: pairs of touching cells and their shared boundary length",
    "lisa": "local Moran's I of every cell with its class, p values and rim",
    "moran": "global Moran's I per frame",
    "correlogram": "Moran's I at neighbour order k per frame",
    "lag_statistics": "MSD, Q and Fs per lag",
    "ageing": "Q and Fs per window of time origins",
    "structure_factor": "static structure factor S(k)",
    "velocities": "cell velocities",
    "velocity_field": "box-mean velocities per frame",
    "heterogeneity": "dynamic-heterogeneity size per frame",
    "speed_clusters": "LISA of cell speed",
    "tracks": "tracks: one row per cell and frame with track ids and parents",
    "tiles": "dominant period and power per tile",
    "ridge": "ridge period, power, amplitude and phase per tile and frame",
    "spectra": "time-averaged wavelet spectrum per tile",
    "signals": "raw and detrended tile signals",
    "dynamics": "period and power distributions over time",
    "class_comparison": "Welch t-tests between tile classes",
    "summary": "the summary table above",
    "speed_by_class": "cell speed per LISA class",
}

SECTIONS = (("segment", "Segmentation"), ("measure", "Cells"),
            ("lisa", "Spatial statistics (Moran's I, LISA)"), ("dynamics", "Glassy dynamics"),
            ("oscillations", "Oscillations"), ("summary", "Speed by LISA class"))


def column_units(space_unit: str, time_unit: str) -> dict:
    """Unit of every column with one (for table headers)."""
    su, tu = space_unit, time_unit
    L = {c: su for c in ("y", "x", "perimeter", "major_axis", "minor_axis", "length", "a")}
    L.update({"area": f"{su}²", "time": tu, "lag_time": tu, "msd": f"{su}²", "msd_std": f"{su}²",
              "vy": f"{su}/{tu}", "vx": f"{su}/{tu}", "speed": f"{su}/{tu}", "mean": f"{su}/{tu}",
              "median": f"{su}/{tu}", "k": f"rad/{su}", "period": tu, "dominant_period": tu,
              "median_period": tu, "orientation": "rad", "lag": "frames"})
    return L


def _natural(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def _caption(name: str) -> str:
    for pattern, text in CAPTIONS:
        m = re.fullmatch(pattern, name)
        if m:
            return text.format(*[str(int(g)) for g in m.groups()])
    return name


def _table_html(df, units: dict, max_rows: int = 8) -> str:
    head = df.head(max_rows).copy()
    head.columns = [f"{c} ({units[c]})" if c in units and units[c] else c for c in head.columns]
    return head.to_html(index=False, float_format=lambda v: f"{v:.4g}", border=0, classes="tbl")


def _read(p: Path):
    import pandas as pd

    return pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)


def _n_rows(p: Path) -> int:
    """Rows of a written table without reading it (parquet metadata; a CSV's lines): the
    report lists every table of a stage, and reading a 300-frame movie's tables back only to
    count them cost more memory than the analysis itself."""
    if p.suffix == ".parquet":
        import pyarrow.parquet as pq

        return int(pq.ParquetFile(p).metadata.num_rows)
    with open(p, "rb") as fh:
        return max(sum(1 for _ in fh) - 1, 0)


def _head(p: Path, n: int = 8):
    """The first ``n`` rows of a written table, reading only its first row group."""
    import pandas as pd

    if p.suffix == ".parquet":
        import pyarrow.parquet as pq

        f = pq.ParquetFile(p)
        batch = next(f.iter_batches(batch_size=n), None)
        if batch is None:
            return f.schema_arrow.empty_table().to_pandas()
        return batch.to_pandas()
    return pd.read_csv(p, nrows=n)


def _duration(seconds: float) -> str:
    """A wall time a reader can use: milliseconds below 0.1 s (never a bare "0.0 s")."""
    if seconds < 0.0995:
        return f"{max(seconds, 0.0) * 1e3:.0f} ms" if seconds >= 0.0005 else "< 1 ms"
    return f"{seconds:.1f} s"


def _stage_label(stage: str, rec: dict, out: Path) -> str:
    st = rec.get("status", "not run")
    if st == "computed":
        return f"computed in this run ({_duration(rec.get('seconds', 0))})"
    if st == "cached":
        earlier = rec.get("earlier", {})
        when = earlier.get("finished", "an earlier run")
        secs = earlier.get("seconds")
        return (f"unchanged: read back from the run of {when}"
                + (f" (computed in {_duration(secs)})" if secs is not None else ""))
    if st == "skipped":
        return f"skipped: {rec.get('reason', '')}"
    if st == "failed":
        return f"failed: {rec.get('error', '')}"
    return st


def _warnings_html(messages, title: str) -> str:
    """A stage's (or the input's) warnings: a titled list, one item each."""
    items = "".join(f"<li>{html.escape(str(m))}</li>" for m in messages)
    return f"<div class='warn'><b>{html.escape(title)}</b><ul>{items}</ul></div>"


def _movie_text(movie: dict) -> str:
    if not movie:
        return ""
    T, Y, X = movie.get("shape", (0, 0, 0))
    ps = movie.get("pixel_size")
    fi = movie.get("frame_interval")
    cal = (f"{ps:g} {movie.get('space_unit')} per pixel" if ps else "pixel size unknown (lengths in px)")
    cal += ", " + (f"{fi:g} {movie.get('time_unit')} per frame" if fi else "frame interval unknown (times in frames)")
    ch = movie.get("channels")
    chs = f"; channels {', '.join(ch)}" if ch else ""
    per = "; periodic box" if movie.get("periodic") else ""
    return f"{T} frame(s) of {Y} x {X} pixels; {cal}{chs}{per}"


def write_report(out: Path, summary: dict) -> Path:
    """Write ``out/index.html`` from the folder's contents and ``summary`` (the run record:
    ``input``, ``movie`` (dict), ``stages`` {stage: record}, ``state`` (complete, failed,
    interrupted), optional ``error``)."""
    from ._version import __version__
    from .output import atomic_write

    out = Path(out)
    movie = summary.get("movie_info", {})
    units = column_units(movie.get("length_unit", "px"), movie.get("duration_unit", "frame"))
    state = summary.get("state", "complete")
    parts = ["<h1>epitool report</h1>",
             f"<p>Input: <code>{html.escape(str(summary['input']))}</code><br>"
             f"{html.escape(_movie_text(movie))}<br>epitool {__version__}, "
             f"{html.escape(summary.get('finished', ''))}</p>"]
    if summary.get("input_warnings"):
        parts.append(_warnings_html(summary["input_warnings"], "Reading the input"))
    if state != "complete":
        parts.append(f"<p class='banner'>This run {html.escape(state)}"
                     + (f": {html.escape(summary.get('error', ''))}" if summary.get("error") else "")
                     + ". Sections below show only the stages that completed.</p>")
    summ = out / "summary" / "summary.parquet"
    if summ.is_file():
        df = _read(summ)
        rows = "".join(f"<tr><td>{html.escape(r.quantity)}</td><td>{html.escape(str(r.value))}</td>"
                       f"<td>{html.escape(str(r.unit))}</td><td class='def'>{html.escape(r.definition)}</td></tr>"
                       for r in df.itertuples())
        parts.append("<h2>Summary</h2><table class='tbl'><tr><th>quantity</th><th>value</th>"
                     f"<th>unit</th><th>definition</th></tr>{rows}</table>")
    rows = "".join(f"<tr><td><a href='#{s}'>{s}</a></td><td>{html.escape(_stage_label(s, r, out))}</td>"
                   f"<td>{len(r.get('warnings') or []) or ''}</td></tr>"
                   for s, r in summary["stages"].items())
    parts.append("<h2>Stages</h2><table class='tbl'><tr><th>stage</th><th>status</th><th>warnings</th>"
                 f"</tr>{rows}</table>")
    shown = {s for s, r in summary["stages"].items() if r.get("status") in ("computed", "cached")}
    if state == "complete":
        shown.add("summary")
    for folder, title in SECTIONS:
        f = out / folder
        if folder not in shown or not f.is_dir():
            continue
        parts.append(f"<h2 id='{folder}'>{html.escape(title)}</h2>")
        rec = summary["stages"].get(folder, {})
        if rec.get("warnings"):
            parts.append(_warnings_html(rec["warnings"], "Warnings" + (
                " (of the run that computed this stage)" if rec.get("status") == "cached" else "")))
        tables = sorted([p for p in f.iterdir() if p.suffix in (".parquet", ".csv")], key=_natural)
        if tables:
            items = []
            for p in tables:
                note = TABLE_NOTES.get(p.stem, "")
                items.append(f"<li><a href='{folder}/{p.name}'>{p.name}</a>: {html.escape(note)} "
                             f"({_n_rows(p)} rows)</li>")
            parts.append("<ul class='tables'>" + "".join(items) + "</ul>")
            main = {"measure": "cells", "lisa": "lisa", "dynamics": "lag_statistics",
                    "oscillations": "tiles", "segment": None}.get(folder)
            first = next((p for p in tables if p.stem == main), None)
            if first is not None and folder != "summary":
                parts.append(f"<details><summary>first rows of {first.name}</summary>"
                             + _table_html(_head(first), units) + "</details>")
        others = [p for p in sorted(f.rglob("*"), key=_natural)
                  if p.is_file() and p.suffix in (".tif",)]
        if others:
            parts.append("<p>Images for Fiji/napari: " + ", ".join(
                f"<a href='{p.relative_to(out).as_posix()}'>{p.name}</a>" for p in others) + "</p>")
        figs = [p for p in f.rglob("*") if p.suffix in (".png", ".gif")]
        figs.sort(key=lambda p: (p.parent != f, [_natural(x) for x in [p.parent]], _natural(p)))
        for img in figs:
            rel = img.relative_to(out).as_posix()
            parts.append(f"<figure><a href='{rel}'><img src='{rel}' alt='{html.escape(_caption(img.name))}'>"
                         f"</a><figcaption>{html.escape(_caption(img.name))}</figcaption></figure>")
    doc = ("<!doctype html><html><head><meta charset='utf-8'><title>epitool report</title><style>"
           "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
           "img{max-width:100%;border:1px solid #ddd} img[src$='.gif']{width:100%;image-rendering:pixelated} figure{display:inline-block;width:48%;margin:0.5%;"
           "vertical-align:top} figcaption{font-size:12px;color:#333}"
           ".tbl{border-collapse:collapse;font-size:12px} .tbl td,.tbl th{padding:2px 6px;border-bottom:1px solid #eee}"
           ".def{color:#555} .banner{background:#fee;border:1px solid #c66;padding:0.5em}"
           ".warn{background:#fff8e1;border:1px solid #e0b040;padding:0.3em 0.6em;font-size:13px}"
           "</style></head><body>" + "\n".join(parts) + "</body></html>\n")
    path = out / "index.html"
    with atomic_write(path, "w") as fh:
        fh.write(doc)
    return path


def write_movies_page(out: Path, table, engine: str = "") -> Path:
    """``out/index.html`` of :func:`epitool.pipeline.analyze_many`: one row per movie with
    its status, a link to its report and the headline number of every summary quantity."""
    from ._version import __version__
    from .output import atomic_write

    out = Path(out)
    fixed = ["movie", "status", "seconds"]
    quantities = [c for c in table.columns if c not in fixed + ["input", "error", "stages", "cpu_seconds"]]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in fixed + quantities)
    rows = []
    for r in table.to_dict("records"):
        name = html.escape(str(r["movie"]))
        link = f"<a href='{name}/index.html'>{name}</a>" if r["status"] == "done" else name
        status = r["status"] if r["status"] == "done" else f"{r['status']}: {r.get('error', '')}"
        cells = [link, html.escape(str(status)), f"{r['seconds']:.1f}"]
        cells += [("" if r.get(q) is None or r.get(q) != r.get(q) else f"{r[q]:.4g}") for q in quantities]
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    doc = ("<!doctype html><html><head><meta charset='utf-8'><title>epitool: movies</title><style>"
           "body{font-family:sans-serif;margin:2em} .tbl{border-collapse:collapse;font-size:12px}"
           ".tbl td,.tbl th{padding:2px 6px;border-bottom:1px solid #eee}</style></head><body>"
           f"<h1>epitool: {len(table)} movies</h1><p>epitool {__version__}; ran on {html.escape(engine)}; "
           "numbers are the headline value of each report's summary (units and definitions in "
           "each report); table: <a href='movies.parquet'>movies.parquet</a></p>"
           f"<table class='tbl'><tr>{head}</tr>{''.join(rows)}</table></body></html>\n")
    path = out / "index.html"
    with atomic_write(path, "w") as fh:
        fh.write(doc)
    return path


def read_json(p: Path) -> dict:
    return json.loads(Path(p).read_text()) if Path(p).is_file() else {}
