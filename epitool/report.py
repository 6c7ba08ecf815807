"""``index.html``: the report of an ``epitool analyze`` folder.

Rendered from what is on disk: each stage's section shows the tables and figures of its
folder, linked relatively, so the folder can be moved or served as it is.
"""

from __future__ import annotations

import html
from pathlib import Path

def _table_html(df, max_rows: int = 12) -> str:
    return df.head(max_rows).to_html(index=False, float_format=lambda v: f"{v:.4g}", border=0,
                                     classes="tbl")


def write_report(out: Path, summary: dict) -> Path:
    """``index.html``: what ran, key numbers and every figure, linked relatively."""
    import pandas as pd

    from . import __version__

    out = Path(out)
    parts = [f"<h1>epitool report</h1><p>Input: <code>{html.escape(summary['input'])}</code><br>"
             f"{html.escape(summary['movie'])}<br>epitool {__version__}</p>"]
    rows = "".join(f"<tr><td>{s}</td><td>{html.escape(str(v.get('status')))}</td>"
                   f"<td>{html.escape(str(v.get('seconds', v.get('reason', ''))))}</td></tr>"
                   for s, v in summary["stages"].items())
    parts.append(f"<h2>Stages</h2><table class='tbl'><tr><th>stage</th><th>status</th>"
                 f"<th>seconds / reason</th></tr>{rows}</table>")

    def section(title, folder, tables=(), images=()):
        f = out / folder
        if not f.is_dir():
            return
        parts.append(f"<h2>{title}</h2>")
        for name, note in tables:
            p = f / name
            if p.is_file():
                df = pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)
                parts.append(f"<h3>{html.escape(note)} (<a href='{folder}/{name}'>{name}</a>, "
                             f"{len(df)} rows)</h3>" + _table_html(df))
        for pattern in images:
            for img in sorted(f.glob(pattern))[:6]:
                rel = img.relative_to(out).as_posix()
                parts.append(f"<figure><img src='{rel}' alt='{rel}'><figcaption>{rel}</figcaption></figure>")

    section("Segmentation", "segment", images=())
    section("Cells", "measure", [("cells.parquet", "cell table")])
    section("Spatial statistics (Moran's I, LISA)", "lisa",
            [("moran.parquet", "global Moran's I per frame"), ("correlogram.parquet", "correlogram")],
            ["maps/*.png", "moran_scatter.png"])
    section("Glassy dynamics", "dynamics", [("lag_statistics.parquet", "MSD, Q, Fs per lag"),
                                            ("heterogeneity.parquet", "dynamic-heterogeneity size")],
            ["msd.png", "q.png"])
    section("Oscillations", "oscillations", [("tiles.parquet", "dominant period and power per tile")],
            ["figures/*.png"])
    doc = ("<!doctype html><html><head><meta charset='utf-8'><title>epitool report</title><style>"
           "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
           "img{max-width:100%;border:1px solid #ddd} figure{display:inline-block;width:48%;margin:0.5%}"
           ".tbl{border-collapse:collapse;font-size:12px} .tbl td,.tbl th{padding:2px 6px;border-bottom:1px solid #eee}"
           "</style></head><body>" + "\n".join(parts) + "</body></html>\n")
    from .output import atomic_write

    path = out / "index.html"
    with atomic_write(path, "w") as fh:
        fh.write(doc)
    return path
