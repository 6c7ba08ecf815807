"""Parameter sweeps: one scene over the Cartesian product of overrides, on Dask workers.

:func:`sweep` runs every point of a grid of ``section.key=value`` overrides (the syntax of
``epitool simulate --set``) as a full :func:`epimodel.simulate` run folder and collects
one row per point into ``DIR/sweep.parquet``. Layout of a sweep folder::

    sweep.json                  the sweep's definition (grid, seeds, summaries, window, engine)
    scene.toml                  the base scene (before the points' overrides)
    sweep.parquet               one row per point (rewritten atomically as points finish)
    points/<id>/                one simulate folder per point (scene.toml, frames/, events/,
                                checkpoint.npz, run.json) plus sweep_point.json, the point's
                                row, written last: a point is finished when it exists

Point ids are a readable slug of the swept values and a short hash of them
(``p0_3.9-seed_0-1c9e0a2f``): the same overrides give the same folder in every run, so a
re-run skips the finished points, resumes the interrupted ones from their last checkpoint
(``simulate(resume=True)``; bit-identical to an uninterrupted run) and retries the failed
ones. A point that raises is recorded with its one-line error; the others go on.

Dask (``pip install 'epitool[dask]'``) is imported only inside the functions that need it,
so ``import epimodel`` works and stays fast without it; without Dask the points run one
after another in this process (and :func:`sweep` says so).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

try:
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib

from epitool.errors import InputError

#: the file in a point folder that marks it finished (its table row, as JSON)
MARKER = "sweep_point.json"

#: summary observables computed by default (columns of sweep.parquet)
DEFAULT_SUMMARIES = ("final_n_cells", "mean_shape_index", "pressure_fluctuation", "msd_exponent")

#: default MSD fit window, as fractions of the recorded duration (lag times)
MSD_WINDOW = (0.1, 0.5)

#: every summary observable :func:`sweep` knows, with what it is
SUMMARIES = {
    "final_n_cells": "number of cells in the last recorded frame",
    "mean_shape_index": "mean over cells of P/sqrt(A), averaged over the recorded frames of the "
                        "second half of the run (time >= t_end / 2)",
    "pressure_fluctuation": "standard deviation of the cell pressure over cells, averaged over "
                            "the frames of the second half of the run",
    "msd_exponent": "slope of log MSD against log lag time (drift removed, time-origin "
                    "averaged, epitool.dynamics.msd of the unwrapped centroids) over the lag "
                    "window (default 10 % to 50 % of the recorded duration)",
    "final_energy": "total vertex-model energy in the last recorded frame",
    "t1_rate": "T1 transitions per cell per unit model time over the whole run",
}

_STATUS = ("done", "failed", "pending", "interrupted")

#: how long to wait for a Dask scheduler given by address


# ---- grid ------------------------------------------------------------------------------

def _split_values(text: str) -> list[str]:
    """Split ``v1,v2,...`` on the commas outside brackets and quotes (TOML arrays and
    strings may contain commas)."""
    out, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = ""
            continue
        if ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def _toml_text(v) -> str:
    """A Python value as TOML value text (the inverse of the ``--set`` parser)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return v  # taken as TOML text, exactly as on the command line
    raise InputError(f"--grid value {v!r}: expected a number, bool or string")


def parse_grid(grid, seeds=None) -> list[tuple[str, list[str]]]:
    """Normalise ``grid`` to ``[(key, [value text, ...]), ...]`` in the given order.

    ``grid`` is a list of ``"key=v1,v2,..."`` strings (the CLI's ``--grid``) or a mapping
    ``key -> values`` (strings are TOML text as with ``--set``; numbers and bools are
    formatted). ``seeds=N`` appends ``run.seed = 0 .. N-1``.
    """
    items = []
    if isinstance(grid, dict):
        for k, vals in grid.items():
            if isinstance(vals, (str, bytes)) or not hasattr(vals, "__iter__"):
                vals = [vals]
            items.append((str(k).strip(), [_toml_text(v) for v in vals], f"{k}=..."))
    else:
        for g in grid or ():
            if not isinstance(g, str) or "=" not in g:
                raise InputError(f"--grid {g!r}: expected key=v1,v2,... (e.g. mechanics.p0=3.7,3.9)")
            k, text = g.split("=", 1)
            vals = _split_values(text) if text.strip() else []
            items.append((k.strip(), vals, g))
    out, seen = [], set()
    for k, vals, given in items:
        parts = k.split(".")
        if len(parts) < 2 or not all(p.strip() for p in parts):
            raise InputError(f"--grid {given}: the key must be section.key (e.g. mechanics.p0)")
        if not vals:
            raise InputError(f"--grid {given}: empty value list")
        if any(v == "" for v in vals):
            raise InputError(f"--grid {given}: empty value in the list")
        if k in seen:
            raise InputError(f"--grid {given}: {k} is swept twice")
        seen.add(k)
        out.append((k, list(vals)))
    if seeds is not None:
        if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
            raise InputError(f"--seeds {seeds!r}: expected a positive number of seeds")
        if "run.seed" in seen:
            raise InputError("--seeds: run.seed is already swept by --grid")
        out.append(("run.seed", [str(i) for i in range(int(seeds))]))
    if not out:
        raise InputError("--grid: nothing to sweep; give --grid key=v1,v2,... or --seeds N")
    return out


def _value_of(scene, key: str, fallback):
    """The value ``key`` has in the resolved scene (typed as the scene stores it)."""
    node = scene.to_dict()
    for p in key.split("."):
        if not isinstance(node, dict) or p not in node:
            return fallback
        node = node[p]
    return node


def _slug(key: str, value) -> str:
    v = re.sub(r"[^A-Za-z0-9.+]+", "_", str(value)).strip("_") or "x"
    return f"{key.split('.')[-1]}_{v}"


def point_id(values: dict) -> str:
    """Stable id of a point from its swept values: a readable slug (last key component and
    value, keys sorted) + 8 hex digits of a hash of the sorted ``key=value`` pairs, so the
    grid's order does not change it."""
    items = sorted(values.items())
    h = hashlib.sha1(json.dumps(items, default=str).encode()).hexdigest()[:8]
    slug = "-".join(_slug(k, v) for k, v in items)[:80].rstrip("-_")
    return f"{slug}-{h}"


# ---- the work of one point (runs on a worker) ---------------------------------------------

def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except Exception:
        return "in-process"


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _msd_exponent(traj, window):
    """(exponent, lag_lo, lag_hi) of the MSD over the lag-time ``window`` (absolute model
    time, or None for :data:`MSD_WINDOW` of the recorded duration)."""
    from epitool import columns as col
    from epitool.dynamics import msd

    fr = traj.frames
    every = traj.scene.record.every
    # the last frame of a run whose length is not a multiple of record.every is closer to
    # its predecessor: drop it so the frames are evenly spaced (the MSD needs that)
    keep = fr.loc[fr["step"] % every == 0, "frame"].to_numpy()
    nan = (float("nan"),) * 3
    if len(keep) < 3:
        return nan
    cells = traj.cells
    cells = cells[cells[col.FRAME].isin(keep)]
    tracks = cells[[col.FRAME, col.CELL_ID, "x_unwrapped", "y_unwrapped"]].rename(
        columns={col.CELL_ID: col.TRACK_ID, "x_unwrapped": col.X, "y_unwrapped": col.Y})
    dt_frame = every * traj.scene.run.dt
    duration = (len(keep) - 1) * dt_frame
    lo, hi = (MSD_WINDOW[0] * duration, MSD_WINDOW[1] * duration) if window is None else window
    m = msd(tracks, frame_interval=dt_frame)
    lag, val = m[col.LAG_TIME].to_numpy(), m[col.MSD].to_numpy()
    sel = (lag >= lo * (1 - 1e-12)) & (lag <= hi * (1 + 1e-12)) & (val > 0)
    if sel.sum() < 2:
        return nan
    slope = np.polyfit(np.log(lag[sel]), np.log(val[sel]), 1)[0]
    return float(slope), float(lag[sel].min()), float(lag[sel].max())


def compute_summaries(traj, names=DEFAULT_SUMMARIES, msd_window=None) -> dict:
    """The summary observables ``names`` (see :data:`SUMMARIES`) of a finished run.

    Returns a dict name -> float (NaN where the run is too short), plus ``msd_lag_lo`` and
    ``msd_lag_hi`` (the first and last lag time of the fit) when ``msd_exponent`` is asked.
    """
    fr = traj.frames
    t = fr["time"].to_numpy()
    late = t >= t[-1] / 2
    out = {}
    for name in names:
        if name == "final_n_cells":
            out[name] = float(fr["n_cells"].iloc[-1])
        elif name == "mean_shape_index":
            out[name] = float(fr["mean_shape_index"].to_numpy()[late].mean())
        elif name == "pressure_fluctuation":
            out[name] = float(fr["pressure_std"].to_numpy()[late].mean())
        elif name == "final_energy":
            out[name] = float(fr["energy"].iloc[-1])
        elif name == "t1_rate":
            out[name] = (float(fr["n_t1"].sum() / (fr["n_cells"].mean() * t[-1]))
                         if t[-1] > 0 else float("nan"))
        elif name == "msd_exponent":
            out[name], out["msd_lag_lo"], out["msd_lag_hi"] = _msd_exponent(traj, msd_window)
        else:
            raise InputError(f"--summary {name!r}: unknown; known: {sorted(SUMMARIES)}")
    return out


def run_point(task: dict) -> dict:
    """Run (or resume) one point and write its row to ``<folder>/sweep_point.json``.

    ``task``: ``id``, ``folder``, ``scene`` (TOML text of the point's scene), ``source``,
    ``values``, ``summaries``, ``msd_window``. A folder with a checkpoint but no marker is
    resumed from the checkpoint, any other existing folder is started afresh. Any
    exception of the run becomes ``status = "failed"`` with its one-line ``error``
    (KeyboardInterrupt is not caught: the point stays resumable).
    """
    from .scene import Scene
    from .simulate import simulate

    wall0, cpu0 = time.perf_counter(), time.process_time()
    folder = Path(task["folder"])
    row = {"point": task["id"], **task["values"], "status": "failed", "error": "",
           "worker": _worker_address(), "start_step": 0}
    try:
        scene = Scene.from_dict(tomllib.loads(task["scene"]), source=task["source"])
        ck = folder / "checkpoint.npz"
        resume = ck.exists()
        if resume:
            with np.load(ck) as z:
                row["start_step"] = int(z["step"])
        (folder / MARKER).unlink(missing_ok=True)
        traj = simulate(scene, out=folder, resume=resume, overwrite=not resume)
        try:
            from epitool.output import RunRecord

            rec = RunRecord("simulate", {"sweep_point": task["id"], "values": task["values"],
                                         "out": str(folder), "resume": resume}, seed=scene.run.seed)
            rec.note("frames", int(len(traj.frames)))
            rec.write(folder)
        except ImportError:  # pragma: no cover - epitool is installed with epimodel
            pass
        row.update(compute_summaries(traj, task["summaries"], task["msd_window"]))
        row["status"] = "done"
    except Exception as exc:  # recorded, the sweep goes on
        row["error"] = _one_line(exc)
    row["wall_seconds"] = time.perf_counter() - wall0
    row["cpu_seconds"] = time.process_time() - cpu0
    folder.mkdir(parents=True, exist_ok=True)
    _atomic_text(folder / MARKER, json.dumps(row, default=float) + "\n")
    return row


# ---- the table -------------------------------------------------------------------------

class _Table:
    """Rows of the sweep, in point order; written to sweep.parquet atomically."""

    def __init__(self, path: Path, points: list, keys: list, summaries):
        self.path, self.keys = path, keys
        self.summaries = list(summaries) + (["msd_lag_lo", "msd_lag_hi"]
                                            if "msd_exponent" in summaries else [])
        self.rows = {p["id"]: {"point": p["id"], **p["values"], "status": "pending", "error": "",
                               "worker": "", "start_step": None, "wall_seconds": float("nan"),
                               "cpu_seconds": float("nan"),
                               **{s: float("nan") for s in self.summaries},
                               "path": f"points/{p['id']}"} for p in points}

    def update(self, row: dict) -> None:
        r = self.rows[row["point"]]
        r.update({k: v for k, v in row.items() if k in r})

    def counts(self) -> dict:
        c = dict.fromkeys(_STATUS, 0)
        for r in self.rows.values():
            c[r["status"]] += 1
        return c

    def frame(self):
        import pandas as pd

        cols = (["point"] + self.keys + ["status", "error", "wall_seconds", "cpu_seconds", "worker",
                                         "start_step"] + self.summaries + ["path"])
        df = pd.DataFrame([self.rows[k] for k in self.rows], columns=cols)
        df["start_step"] = df["start_step"].astype("Int64")
        if "final_n_cells" in df:
            df["final_n_cells"] = df["final_n_cells"].round().astype("Int64")
        for c in ("wall_seconds", "cpu_seconds", *[s for s in self.summaries if s != "final_n_cells"]):
            df[c] = df[c].astype(float)
        return df

    def write(self):
        df = self.frame()
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        df.to_parquet(tmp, index=False)
        os.replace(tmp, self.path)
        return df


# ---- progress --------------------------------------------------------------------------

class _Printer:
    """``sweep: 3/16 done, 1 failed, 2 running, 10 pending | 12 s, ETA 41 s`` on stderr."""

    def __init__(self, stream=None):
        self.stream = stream

    def __call__(self, p: dict) -> None:
        s = self.stream or sys.stderr
        eta = "?" if p["eta"] is None else f"{p['eta']:.0f} s"
        s.write(f"sweep: {p['done']}/{p['total']} done, {p['failed']} failed, {p['running']} running, "
                f"{p['pending']} pending | {p['elapsed']:.1f} s, ETA {eta}\n")
        s.flush()


# ---- the sweep -------------------------------------------------------------------------

# the Dask connection is epitool's (epitool/cluster.py), shared with `epitool analyze IN1 IN2`
from epitool.cluster import check_address as _check_address  # noqa: E402
from epitool.cluster import close as _close  # noqa: E402
from epitool.cluster import connect as _connect  # noqa: E402
from epitool.cluster import import_distributed as _import_distributed  # noqa: E402


def _load_base(scene):
    """(Scene, TOML text, [sweep] table) of a Scene or a scene file; a ``[sweep]`` table
    in the file (``summaries = [...]``, ``msd_window = [lo, hi]``) is read here and not
    passed to the scene."""
    from .scene import Scene, read_scene_table

    if isinstance(scene, Scene):
        return scene, {}
    path = Path(scene)
    d = read_scene_table(path)
    opts = d.pop("sweep", {}) or {}
    if not isinstance(opts, dict) or set(opts) - {"summaries", "msd_window"}:
        raise InputError(f"{path}: [sweep] may hold summaries = [...] and msd_window = [lo, hi] only")
    return Scene.from_dict(d, source=str(path)), opts


def _points(base, grid) -> list[dict]:
    """Every point of the grid, validated (one InputError naming the flag, before anything
    runs or is written)."""
    for key, vals in grid:
        for v in vals:
            try:
                base.with_overrides(f"{key}={v}")
            except InputError as exc:
                raise InputError(f"--grid {key}={v}: {exc}") from None
    points, ids = [], {}
    for combo in itertools.product(*[vals for _, vals in grid]):
        ovs = [f"{k}={v}" for (k, _), v in zip(grid, combo)]
        try:
            sc = base.with_overrides(*ovs)
        except InputError as exc:
            raise InputError(f"--grid point {' '.join(ovs)}: {exc}") from None
        values = {k: _value_of(sc, k, v) for (k, _), v in zip(grid, combo)}
        pid = point_id(values)
        if pid in ids:
            raise InputError(f"--grid: {' '.join(ovs)} and {ids[pid]} are the same point")
        ids[pid] = " ".join(ovs)
        points.append({"id": pid, "values": values, "overrides": ovs, "scene": sc.to_toml()})
    return points


def _same_toml(a, b) -> bool:
    """Two parsed scenes are the same, NaN equal to NaN (a scene may hold ``nan``, e.g. an
    unset ERK start value; ``==`` on the dicts would call every such point changed)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_toml(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_toml(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return a == b


def _check_out(out: Path, points) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: is a file")
    if out.is_dir() and any(out.iterdir()) and not (out / "sweep.json").exists():
        raise InputError(f"--out {out}: not empty and not a sweep folder (no sweep.json); "
                         "choose a new folder")
    for p in points:
        f = out / "points" / p["id"] / "scene.toml"
        if f.exists():
            text = f.read_text()
            try:
                same = text == p["scene"] or _same_toml(tomllib.loads(text), tomllib.loads(p["scene"]))
            except tomllib.TOMLDecodeError:
                same = False
            if not same:
                raise InputError(f"--out {out}: point {p['id']} was run with a different scene "
                                 "(the base scene changed?); choose a new --out")


def _status_of(folder: Path):
    """The finished row of a point folder, or None (not run, interrupted)."""
    f = folder / MARKER
    if not f.exists():
        return None
    try:
        return json.loads(f.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def sweep(scene, grid, *, seeds=None, out, scheduler=None, workers=None, summaries=None,
          msd_window=None, progress=True):
    """Run ``scene`` at every point of the Cartesian product of ``grid`` (and seeds).

    Each point is a full :func:`epimodel.simulate` folder ``out/points/<id>/`` with its
    scene (overrides applied); ``out/sweep.parquet`` has one row per point and is rewritten
    atomically whenever a point finishes, so an interrupted sweep (Ctrl-C, a killed job)
    leaves every finished point usable; re-running the same call skips the finished
    points, resumes the interrupted ones from their checkpoints and retries failed ones.

    Parameters
    ----------
    scene : Scene or path
        The base scene. A scene file may hold a ``[sweep]`` table naming its summaries
        (``summaries = ["final_n_cells", "msd_exponent"]``, ``msd_window = [lo, hi]``);
        the keyword arguments take precedence.
    grid : list of str or dict
        ``["mechanics.p0=3.7,3.8,3.9", "effects.motility.v0=0.1,0.3"]`` (the values are
        TOML text, as with ``simulate --set``; commas inside ``[...]`` or quotes do not
        split) or ``{"mechanics.p0": [3.7, 3.8, 3.9]}``. The first key varies slowest.
    seeds : int, optional
        Add ``run.seed = 0 .. seeds-1`` as the last swept key (the tissue seed follows
        ``run.seed`` unless the scene sets ``tissue.seed``).
    out : path
        The sweep folder (created; an existing sweep folder is continued).
    scheduler : str, optional
        Address of a running Dask scheduler (``"tcp://host:port"``): the points run on its
        workers, which must import ``epimodel`` and see ``out`` at the same path (a shared
        file system). Start the workers with one thread each and ``NUMBA_NUM_THREADS=1``.
        On SLURM/PBS, ``dask-jobqueue`` starts such a cluster::

            from dask_jobqueue import SLURMCluster
            cluster = SLURMCluster(cores=1, processes=1, memory="4GB", walltime="02:00:00",
                                   job_script_prologue=["export NUMBA_NUM_THREADS=1"])
            cluster.scale(jobs=32)
            epimodel.sweep(scene, grid, out=..., scheduler=cluster.scheduler_address)

        (``PBSCluster`` alike; see docs/sweep.md).
    workers : int, optional
        Without ``scheduler``: a ``dask.distributed.LocalCluster`` of this many worker
        processes (one thread each, ``NUMBA_NUM_THREADS=1``; they share numba's on-disk
        caches, so a kernel compiled once loads in every worker) on this machine; default
        ``os.cpu_count()``. ``workers=0`` runs the points one after another in this
        process (what happens when Dask is not installed).
    summaries : list of str, optional
        Summary observables (table columns; :data:`SUMMARIES`), default
        :data:`DEFAULT_SUMMARIES`: final_n_cells, mean_shape_index, pressure_fluctuation,
        msd_exponent.
    msd_window : (float, float), optional
        Lag-time window (model time) of the MSD exponent fit; default 10 % to 50 % of each
        point's recorded duration. The table's ``msd_lag_lo``/``msd_lag_hi`` give the
        lags used.
    progress : bool or callable
        True: one line per finished point on stderr (done / failed / running / pending,
        elapsed, ETA); a callable gets the same counts as a dict; False: silent.

    Returns
    -------
    DataFrame
        The table written to ``out/sweep.parquet``: ``point``, one column per swept key
        (named as the key, e.g. ``mechanics.p0``, ``run.seed``), ``status`` (done, failed,
        pending, interrupted), ``error`` (one line), ``wall_seconds``, ``cpu_seconds`` (of
        the attempt that finished the point), ``worker`` (the Dask worker's address),
        ``start_step`` (0, or the checkpoint step a resumed point started from), the
        summaries, ``path``. ``DIR/sweep.json`` says where the points ran (``engine``;
        also in ``attrs`` as metadata).
    """
    base, opts = _load_base(scene)
    grid = parse_grid(grid, seeds)
    names = summaries if summaries is not None else opts.get("summaries", DEFAULT_SUMMARIES)
    names = [names] if isinstance(names, str) else list(names)
    for n in names:
        if n not in SUMMARIES:
            raise InputError(f"--summary {n!r}: unknown summary; known: {sorted(SUMMARIES)}")
    win = msd_window if msd_window is not None else opts.get("msd_window")
    if win is not None:
        try:
            if len(win) != 2:
                raise ValueError
            win = (float(win[0]), float(win[1]))
            if not (0 <= win[0] < win[1] and math.isfinite(win[1])):
                raise ValueError
        except (TypeError, ValueError, IndexError):
            raise InputError(f"--msd-window {msd_window!r}: expected two lag times 0 <= lo < hi") from None
    if scheduler is not None and workers is not None:
        raise InputError("--scheduler and --workers exclude each other")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 0):
        raise InputError(f"--workers {workers!r}: expected a number of worker processes >= 0")
    if scheduler is not None:
        scheduler = _check_address(scheduler)
    out = Path(out).absolute()
    points = _points(base, grid)
    _check_out(out, points)

    say = (lambda msg: print(msg, file=sys.stderr)) if progress else (lambda msg: None)
    report = _Printer() if progress is True else (progress if callable(progress) else None)
    distributed = None
    if workers != 0:
        distributed = _import_distributed()
        if distributed is None:
            if scheduler is not None:
                raise InputError(f"--scheduler {scheduler}: Dask is not installed "
                                 "(pip install 'epitool[dask]')")
            say("sweep: dask.distributed is not installed: running the points one after "
                "another in this process (pip install 'epitool[dask]' for parallel workers)")
    table, todo = _plan(out, base, grid, points, names, win)
    client = cluster = None
    if not todo:
        engine = "nothing to run (every point finished)"
    elif distributed is not None:
        client, cluster, engine = _connect(distributed, scheduler, workers)
    else:
        engine = "serial (in this process)"
    try:
        return _run(out, base, grid, points, names, win, engine, client, distributed, report,
                    table, todo)
    except KeyboardInterrupt:
        # stop the workers first, then record what finished meanwhile (a point that ended
        # between the interrupt and the shutdown has written its marker)
        _close(client, cluster)
        client = cluster = None
        for pid, row in table.rows.items():
            if row["status"] in ("pending", "interrupted"):
                prev = _status_of(out / "points" / pid)
                if prev is not None:
                    table.update(prev)
        if (out / "sweep.json").exists():
            table.write()
        raise
    finally:
        _close(client, cluster)


def _plan(out, base, grid, points, names, win):
    """The table as the point folders say (nothing written) and the points still to run."""
    table = _Table(out / "sweep.parquet", points, [k for k, _ in grid], names)
    todo = []
    for p in points:
        prev = _status_of(out / "points" / p["id"])
        if prev is not None and prev.get("status") == "done" and \
                all(s in prev for s in table.summaries):
            table.update(prev)
        else:
            if prev is not None:
                table.update({**prev, "status": "pending"})
            todo.append({"id": p["id"], "folder": str(out / "points" / p["id"]), "scene": p["scene"],
                         "source": base.source, "values": p["values"], "summaries": names,
                         "msd_window": win})
    return table, todo


def _run(out, base, grid, points, names, win, engine, client, distributed, report, table, todo):
    (out / "points").mkdir(parents=True, exist_ok=True)
    _atomic_text(out / "scene.toml", base.to_toml())
    _atomic_text(out / "sweep.json", json.dumps(
        {"grid": {k: v for k, v in grid}, "summaries": names, "msd_window": win,
         "default_msd_window_fraction": list(MSD_WINDOW), "engine": engine,
         "points": [{"id": p["id"], "overrides": p["overrides"]} for p in points]}, indent=1) + "\n")
    table.write()
    t0 = time.perf_counter()
    finished = 0
    slots = 1 if client is None else max(1, sum(client.nthreads().values()))

    def tick():
        if report is None:
            return
        c = table.counts()
        left = c["pending"] + c["interrupted"]
        el = time.perf_counter() - t0
        report({"done": c["done"], "failed": c["failed"], "running": min(left, slots),
                "pending": left - min(left, slots), "total": len(points), "elapsed": el,
                "eta": el / finished * left if finished else (0.0 if not left else None)})

    tick()
    pending = {t["id"] for t in todo}
    futs = {}
    try:
        if client is None:
            for t in todo:
                row = run_point(t)
                pending.discard(t["id"])
                table.update(row)
                table.write()
                finished += 1
                tick()
        else:
            futs = {client.submit(run_point, t, pure=False, key=f"sweep-{t['id']}-{os.urandom(4).hex()}"): t
                    for t in todo}
            for fut in distributed.as_completed(list(futs)):
                t = futs[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # the task itself died (e.g. KilledWorker)
                    row = {"point": t["id"], "status": "failed", "error": _one_line(exc)}
                pending.discard(t["id"])
                table.update(row)
                table.write()
                finished += 1
                tick()
    except KeyboardInterrupt:
        if futs:
            client.cancel(list(futs))
        for pid in pending:
            table.update({"point": pid, "status": "interrupted"})
        raise
    df = table.frame()
    df.attrs["engine"] = engine
    return df
