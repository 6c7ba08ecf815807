"""The whole pipeline: ``epitool analyze`` (and the data behind ``epitool demo``).

``analyze`` runs the subcommands in order, each into its own subfolder of the output
folder, with exactly the options the subcommand has on the command line:

    segment (only when the input has no masks) -> measure -> lisa -> dynamics -> oscillations

and writes ``index.html`` linking every table and figure. Stage settings come from an
optional TOML file, one table per stage whose keys are the subcommand's long options
(``[lisa] value = "mean_actin"``, ``permutations = 999``; ``[oscillations] grid = [20]``;
``[segment] cell_diameter = 12.0``; a key ``skip = true`` leaves a stage out).

Re-runs: every stage records a key — a hash of the epitool version, the stage's options
and the checksums of its inputs — in ``stages.json``. A stage whose key is unchanged and
whose folder is complete is not recomputed. Every stage's options are parsed before any
stage runs; every stage writes atomically (a staging folder renamed into place). A first
run that fails removes its output folder; a failing re-run keeps the stages that were
already complete (they are valid) and reports the failing stage as ``[stage] message``.
Tracking is part of the ``dynamics`` stage (its ``tracks.parquet``).

Shared work: ``lisa`` and ``dynamics`` read the measure stage's ``cells`` table (their
``--cells`` option) instead of measuring every frame again, when their ``min_area`` (and,
for lisa, ``gap``) equal the measure stage's; the table's stage key is part of theirs.
Each stage's wall and CPU seconds are in ``analyze.json``.

Decisions: the default LISA value is ``mean_actin`` when an ``actin`` channel exists, else
the first channel's mean, else ``inv_area`` (1/A, the paper's actin proxy for simulations).
Oscillations use the same channel (or ``inv_area`` from the masks) on the paper's 20 x 20
grid, need at least 8 frames, and summarise each tile (dominant period, mean power) from
the points outside the cone of influence only (``exclude_coi``), so that edge effects of
long periods do not pass for oscillations; dynamics need at least 2 frames. Skipped stages are listed
in the report with the reason.
"""

from __future__ import annotations

import argparse
import hashlib
import html
import importlib
import json
import shutil
import sys
import time
from pathlib import Path

from .errors import InputError
from .output import check_output_dir, input_checksums, write_json

STAGES = ("segment", "measure", "lisa", "dynamics", "oscillations")
MIN_FRAMES = {"dynamics": 2, "oscillations": 8}
_STATE = "stages.json"


def load_config(path) -> dict:
    """Read a pipeline TOML file into ``{stage: {option: value}}`` (validated keys)."""
    if path is None:
        return {}
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: config file not found")
    try:
        cfg = tomllib.loads(p.read_text())
    except Exception as exc:
        raise InputError(f"{p}: not valid TOML ({exc})") from None
    for stage, table in cfg.items():
        if stage not in STAGES:
            raise InputError(f"{p}: unknown section [{stage}]; sections are {list(STAGES)}")
        if not isinstance(table, dict):
            raise InputError(f"{p}: [{stage}] must be a table of options")
    return cfg


def _to_argv(options: dict) -> list[str]:
    argv = []
    for key, val in options.items():
        if key == "skip":
            continue
        flag = "--" + key.replace("_", "-")
        if isinstance(val, bool):
            if val:
                argv.append(flag)
        elif isinstance(val, (list, tuple)):
            argv += [flag] + [str(v) for v in val]
        else:
            argv += [flag, str(val)]
    return argv


def _parse(stage: str, argv: list[str], where: str) -> argparse.Namespace:
    mod = importlib.import_module(f"epitool.commands.{stage}")
    p = argparse.ArgumentParser(prog=f"epitool analyze [{stage}]", add_help=False)
    mod.add_arguments(p)

    def fail(message):
        raise InputError(f"{where}: [{stage}] {message}")

    p.error = fail  # type: ignore[method-assign]
    ns = p.parse_args(argv)
    ns.command = stage
    return ns


def _stage_key(stage, argv, inputs) -> str:
    from . import __version__

    h = hashlib.sha256()
    h.update(json.dumps({"version": __version__, "stage": stage, "argv": argv,
                         "inputs": inputs}, sort_keys=True).encode())
    return h.hexdigest()


def _default_value(movie) -> str:
    if "actin" in movie.images:
        return "mean_actin"
    if "inv_area" in movie.images:
        return "mean_inv_area"
    if movie.images:
        return "mean_" + next(iter(movie.images))
    return "inv_area"


def _osc_source(movie) -> list[str]:
    for ch in ("actin", "inv_area"):
        if ch in movie.images:
            return ["--channel", ch]
    if len(movie.images) == 1:
        return ["--channel", next(iter(movie.images))]
    return ["--value", "inv_area"]


def analyze(input_path, out, *, config=None, overwrite: bool = False, calibration=None,
            quiet: bool = False, adopt: bool = False) -> dict:
    """Run the pipeline on ``input_path`` into folder ``out``; returns the stage summary.

    ``calibration`` holds the shared input options (``pixel_size``, ``frame_interval``,
    ``axes``, ``images``, ``channel_names``, ``trust_pickle``) as on the command line.
    ``adopt=True`` writes into a non-empty folder that is not (yet) an analyze folder
    (``epitool demo`` puts its simulation and movie there first).
    """
    from .io import read_movie

    out = Path(out)
    cfg = load_config(config) if not isinstance(config, dict) else config
    calibration = {k: v for k, v in (calibration or {}).items() if v not in (None, False)}
    state_path = out / _STATE
    fresh = not (out.exists() and any(out.iterdir()))
    if not fresh and not overwrite and not state_path.is_file() and not adopt:
        check_output_dir(out, overwrite)  # raises: not an analyze folder

    read_opts = dict(calibration)
    if isinstance(read_opts.get("channel_names"), str):
        read_opts["channel_names"] = [c.strip() for c in read_opts["channel_names"].split(",") if c.strip()]
    movie = read_movie(input_path, **read_opts)
    plan = _plan(input_path, out, movie, cfg, calibration)
    # every stage's options are checked before anything runs or is written
    for stage, argv in plan:
        _parse(stage, argv + ["--out", str(out / stage), "--overwrite"], "analyze config")

    if not fresh and overwrite and not adopt:
        shutil.rmtree(out)
        fresh = True
    out.mkdir(parents=True, exist_ok=True)
    try:
        return _run_plan(input_path, out, movie, cfg, calibration, plan, quiet)
    except BaseException:
        if fresh:  # a first run that failed leaves nothing behind
            shutil.rmtree(out, ignore_errors=True)
        raise


def _plan(input_path, out, movie, cfg, calibration) -> list:
    common = [str(input_path)] + _to_argv(calibration)
    plan = []
    if movie.labels is None:
        seg = dict(cfg.get("segment", {}))
        if "cell_diameter" not in seg:
            raise InputError(f"{input_path}: the movie has no masks; give [segment] cell_diameter "
                             "in --config (or --cell-diameter) so it can be segmented")
        plan.append(("segment", common + _to_argv(seg)))
        masks = out / "segment" / "masks.tif"
        # later stages read the masks, with the images of the original input paired
        common = [str(masks), "--images", str(input_path)] + _to_argv(
            {k: v for k, v in calibration.items() if k not in ("images", "z_project", "kind")})
    meas = cfg.get("measure", {})
    plan.append(("measure", common + _to_argv(meas)))
    # later stages reuse the measure stage's cell table when they would measure alike
    cells_file = None
    if not meas.get("skip"):
        cells_file = str(out / "measure" / ("cells.csv" if meas.get("csv") else "cells.parquet"))
    lisa_opts = {"value": _default_value(movie), **cfg.get("lisa", {})}
    if (cells_file and "cells" not in lisa_opts and lisa_opts.get("min_area") == meas.get("min_area")
            and lisa_opts.get("gap", 2) == meas.get("gap", 2)):
        lisa_opts["cells"] = cells_file
    plan.append(("lisa", common + _to_argv(lisa_opts)))
    dyn = dict(cfg.get("dynamics", {}))
    if movie.periodic and "periodic" not in dyn:
        dyn["periodic"] = True
    if cells_file and "cells" not in dyn and dyn.get("min_area") == meas.get("min_area"):
        dyn["cells"] = cells_file
    plan.append(("dynamics", common + _to_argv(dyn)))
    osc = {"exclude_coi": True, **cfg.get("oscillations", {})}
    osc_argv = _to_argv(osc)
    if "channel" not in osc and "value" not in osc:
        osc_argv = _osc_source(movie) + osc_argv
    plan.append(("oscillations", common + osc_argv))
    return plan


def _run_plan(input_path, out, movie, cfg, calibration, plan, quiet) -> dict:
    state_path = out / _STATE
    state = json.loads(state_path.read_text()) if state_path.is_file() else {}
    base_inputs = input_checksums(input_path)
    if calibration.get("images"):
        base_inputs = {**base_inputs, **{f"images/{k}": v for k, v in input_checksums(calibration["images"]).items()}}
    summary = {"input": str(input_path), "stages": {}, "movie": repr(movie)}
    for stage, argv in plan:
        folder = out / stage
        if cfg.get(stage, {}).get("skip"):
            summary["stages"][stage] = {"status": "skipped", "reason": "skip = true in the config"}
            continue
        need = MIN_FRAMES.get(stage, 1)
        if movie.n_frames < need:
            summary["stages"][stage] = {"status": "skipped",
                                        "reason": f"needs at least {need} frames; the movie has {movie.n_frames}"}
            continue
        inputs = dict(base_inputs)
        if stage != "segment" and movie.labels is None:
            inputs["masks"] = state.get("segment", {}).get("key")
        if stage != "measure" and "--cells" in argv:  # the measure stage's table
            inputs["cells"] = state.get("measure", {}).get("key")
        key = _stage_key(stage, argv, inputs)
        if state.get(stage, {}).get("key") == key and (folder / "run.json").is_file():
            summary["stages"][stage] = {"status": "cached", "seconds": 0.0}
            if not quiet:
                print(f"epitool analyze: {stage}: unchanged, not recomputed")
            continue
        ns = _parse(stage, argv + ["--out", str(folder), "--overwrite"], "analyze config")
        mod = importlib.import_module(f"epitool.commands.{stage}")
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            mod.run(ns)
        except InputError as exc:
            raise InputError(f"[{stage}] {exc}") from None
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        state[stage] = {"key": key, "argv": argv, "seconds": round(dt, 3)}
        write_json(state, state_path)
        summary["stages"][stage] = {"status": "computed", "seconds": round(dt, 3),
                                    "cpu_seconds": round(cpu, 3)}
    write_report(out, summary)
    write_json(summary, out / "analyze.json")
    return summary


# --------------------------------------------------------------------------- report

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


def main_analyze(args) -> int:
    cal = {"pixel_size": args.pixel_size, "frame_interval": args.frame_interval, "axes": args.axes,
           "images": args.images, "channel_names": args.channel_names, "trust_pickle": args.trust_pickle,
           "z_project": args.z_project, "kind": None if args.kind == "auto" else args.kind}
    cfg = load_config(args.config)
    if args.cell_diameter is not None:
        cfg.setdefault("segment", {})["cell_diameter"] = args.cell_diameter
    summary = analyze(args.input, args.out, config=cfg, overwrite=args.overwrite, calibration=cal)
    done = ", ".join(f"{s} {v['status']}" for s, v in summary["stages"].items())
    print(f"epitool analyze: {done} -> {Path(args.out) / 'index.html'}", file=sys.stdout)
    return 0
