"""The paper's Figure 1 model runs at the paper's own protocol (``epitool figure 1``).

Three tissues of the active vertex model with coupled motility (v0 = 0.125, D_r = 0.5):

* (a) division without feedback (``motility`` + ``division``),
* (b) MCFL-I without division (``mcfl1`` + ``motility_mcfl1``),
* (c) MCFL-I with division (``mcfl1`` + ``motility_mcfl1`` + ``division``),

with the paper's division parameters (r = 5e-5 per 0.01 time units, c_th = 25, A_th = 0.3),
no division stop (``t_stop`` is not set: the tissue crowds until N(t) plateaus), T2
extrusion of crushed cells on (``mechanics.t2_area`` 0.05, the default with division), Heun
at dt = 0.005. The mean squared displacement and the overlap function Q (a = 0.1, the
paper's Methods for simulations) come from epitool's :func:`epitool.dynamics.lag_statistics`
on the unwrapped centroid tracks of the model (centre-of-mass drift removed per origin and
lag; only cells present at both ends, so a daughter is a new track -- the paper's Methods).

Protocol, fixed in this file before any full run was looked at (:data:`PROTOCOL`):

* ``cells`` initial cells (400; the density of the sample scenes: 0.7 for the division
  runs, 0.5 for MCFL-I alone), seeds 1-3, ``T`` = 3000 time units (100 h), a frame every
  200 steps (1 time unit).
* The plateau of N(t): the fit ``N(t) = N0 + A (1 - exp(-k t))`` (SI T17-T18) over the whole
  run; the plateau time is ``t95 = ln 20 / k``, where the fit reaches 95 % of its rise. Time
  origins of the MSD and Q are the frames from ``origin_from`` = 2500 on; a run whose
  ``t95`` exceeds ``origin_from`` is reported as *not on its plateau* (its exponents are
  still given, marked so). The MCFL-I-only runs have no N(t) and use the same window.
* MSD exponents: least-squares slopes of log MSD against log lag over the lag windows
  :data:`LAG_WINDOWS` = [1/D_r, 10/D_r] = 2-20 and 5-50 time units (chosen before looking:
  the decade after the polarity persistence time, and the decade above it, as in
  benchmarks/bench_effects.py's Figure 1 table); Q at lags 20 and 50. Mean and standard
  deviation over seeds.

The paper's Figure 1 states the outcome qualitatively: division without feedback fluidises
the crowded tissue, while with MCFL-I crowding by division gives glassy, subdiffusive
dynamics with dynamic heterogeneity. ``figure.json`` and ``docs/figure1.md`` say which of
these the runs reproduce.

Written into ``out``: ``runs.parquet`` (one row per case x seed), ``msd.parquet`` (lag
tables), ``n_t.parquet`` (N(t) of each run), ``fig1_msd_q.png``, ``fig1_n_t.png``,
``figure.json``, and the sweep folders ``sweep_<case>/``.
"""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

#: [1/D_r, 10/D_r] and the decade above, model time units (D_r = 0.5); fixed before looking
LAG_WINDOWS = ((2.0, 20.0), (5.0, 50.0))
#: overlap length of Q for simulations (the paper's Methods)
Q_A = 0.1
#: lags (time units) at which Q is reported
Q_LAGS = (20.0, 50.0)
DT = 0.005
#: full (False) and quick (True) protocol
PROTOCOL = {
    False: {"cells": 400, "seeds": (1, 2, 3), "T": 3000.0, "origin_from": 2500.0, "every": 200},
    True: {"cells": 40, "seeds": (1,), "T": 300.0, "origin_from": 200.0, "every": 200},
}
CASES = {
    "a": "division, no feedback",
    "b": "MCFL-I, no division",
    "c": "MCFL-I + division",
}

_DIVISION = """
[effects.division]
r = 5e-5
c_th = 25.0
A_th = 0.3
"""
_MCFL1 = """
[effects.mcfl1]
Ahat = 1.5
tau_A = 120.0
tau_P = 120.0

[effects.motility_mcfl1]
v0 = 0.125
Dr = 0.5
"""
_MOTILITY = """
[effects.motility]
v0 = 0.125
Dr = 0.5
"""
_SCENE = """# epitool figure 1, case ({case}): {what} (model/figures/fig1.py)
[tissue]
cells = {cells}
density = {density}
initial = "voronoi"
lloyd = 2
{effects}
[run]
steps = {steps}
dt = {dt}
method = "heun"
seed = 1

[record]
every = {every}
chunk = 100
polygons = false
"""


def scene_text(case: str, cells: int, steps: int, every: int) -> str:
    """The scene of ``case`` ("a", "b" or "c") as TOML text."""
    effects = {"a": _MOTILITY + _DIVISION, "b": _MCFL1, "c": _MCFL1 + _DIVISION}[case]
    density = 0.5 if case == "b" else 0.7
    return _SCENE.format(case=case, what=CASES[case], cells=int(cells), density=density,
                         effects=effects, steps=int(steps), dt=DT, every=int(every))


def fit_growth(t, n) -> dict:
    """Least-squares fit ``N(t) = N0 + A (1 - exp(-k t))`` (SI T17-T18); ``t95 = ln 20 / k``.

    Returns ``N0, A, k, t95`` and the rms residual; NaN when N did not grow or the fit
    fails (a run without divisions)."""
    from scipy.optimize import curve_fit

    t, n = np.asarray(t, float), np.asarray(n, float)
    nan = {"N0": float("nan"), "A": float("nan"), "k": float("nan"), "t95": float("nan"),
           "rms": float("nan")}
    if len(t) < 4 or n[-1] <= n[0]:
        return nan

    def model(x, n0, a, k):
        return n0 + a * (1.0 - np.exp(-k * x))

    p0 = (n[0], max(n[-1] - n[0], 1.0), 2.0 / max(t[-1], 1e-9))
    try:
        (n0, a, k), _ = curve_fit(model, t, n, p0=p0, maxfev=20000)
    except RuntimeError:
        return nan
    if not (k > 0 and a > 0):
        return nan
    rms = float(np.sqrt(np.mean((model(t, n0, a, k) - n) ** 2)))
    return {"N0": float(n0), "A": float(a), "k": float(k), "t95": float(math.log(20.0) / k), "rms": rms}


def lag_table(traj, origin_from: float) -> pd.DataFrame:
    """MSD and Q (a = :data:`Q_A`) of ``traj``'s unwrapped centroid tracks over time origins
    from ``origin_from`` on (only the frames from there are read)."""
    from epitool import columns as col
    from epitool.dynamics import lag_statistics

    fr = traj.frames
    every = traj.scene.record.every
    dt = every * traj.scene.run.dt
    keep = fr[(fr["step"] % every == 0) & (fr["time"] >= origin_from - 1e-9)]
    first = int(keep["frame"].iloc[0])
    cells = traj.read_cells(first, columns=["x_unwrapped", "y_unwrapped"])
    cells = cells[cells[col.FRAME].isin(keep["frame"].to_numpy())]
    tracks = cells[[col.FRAME, col.CELL_ID, "y_unwrapped", "x_unwrapped"]].rename(
        columns={col.CELL_ID: col.TRACK_ID, "y_unwrapped": col.Y, "x_unwrapped": col.X})
    return lag_statistics(tracks, a=Q_A, frame_interval=dt)


def exponent(m: pd.DataFrame, window) -> float:
    """Slope of log MSD against log lag time over ``window`` (inclusive)."""
    lo, hi = window
    lag, val = m["lag_time"].to_numpy(), m["msd"].to_numpy()
    sel = (lag >= lo * (1 - 1e-12)) & (lag <= hi * (1 + 1e-12)) & (val > 0)
    if sel.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(lag[sel]), np.log(val[sel]), 1)[0])


def _q_at(m: pd.DataFrame, lag: float) -> float:
    i = np.flatnonzero(np.isclose(m["lag_time"].to_numpy(), lag))
    return float(m["q"].iloc[i[0]]) if len(i) else float("nan")


def _sweep_case(out: Path, case: str, P: dict, scheduler, workers):
    import epimodel as em

    steps = int(round(P["T"] / DT))
    path = out / f"case_{case}_scene.toml"
    path.write_text(scene_text(case, P["cells"], steps, P["every"]))
    return em.sweep(path, {"run.seed": list(P["seeds"])}, out=out / f"sweep_{case}",
                    scheduler=scheduler, workers=workers, summaries=["final_n_cells"],
                    progress=False)


def _analyse(out: Path, case: str, table: pd.DataFrame, P: dict):
    import epimodel as em

    rows, lags, nts = [], [], []
    for d in table.to_dict("records"):
        row = {"case": case, "what": CASES[case], "seed": int(d["run.seed"]), "status": d["status"],
               "error": d["error"], "wall_seconds": d["wall_seconds"], "cpu_seconds": d["cpu_seconds"]}
        if d["status"] == "done":
            traj = em.Trajectory(out / f"sweep_{case}" / d["path"])
            fr = traj.frames
            nts.append(pd.DataFrame({"case": case, "seed": row["seed"], "time": fr["time"],
                                     "n_cells": fr["n_cells"], "n_t2": fr["n_t2"]}))
            g = fit_growth(fr["time"], fr["n_cells"]) if case != "b" else fit_growth([], [])
            m = lag_table(traj, P["origin_from"])
            lags.append(m.assign(case=case, seed=row["seed"]))
            row.update({"n_start": int(fr["n_cells"].iloc[0]), "n_end": int(fr["n_cells"].iloc[-1]),
                        "n_t2": int(fr["n_t2"].sum()), **{f"fit_{k}": v for k, v in g.items()},
                        "on_plateau": bool(case == "b" or (np.isfinite(g["t95"]) and g["t95"] <= P["origin_from"])),
                        **{f"exponent_{lo:g}_{hi:g}": exponent(m, (lo, hi)) for lo, hi in LAG_WINDOWS},
                        **{f"q_{lag:g}": _q_at(m, lag) for lag in Q_LAGS}})
        rows.append(row)
    return rows, lags, nts


def _plots(runs: pd.DataFrame, lags: pd.DataFrame, nts: pd.DataFrame, out: Path) -> dict:
    from epitool import plots

    files = {}
    fig, (a1, a2) = plots.figure((10.0, 4.0), 1, 2)
    for case, colour in zip(CASES, ("C3", "C0", "C2")):
        m = lags[lags["case"] == case]
        if not len(m):
            continue
        g = m.groupby("lag_time")
        lt = np.asarray(list(g.groups))
        for ax, q in ((a1, "msd"), (a2, "q")):
            mean, sd = g[q].mean().to_numpy(), g[q].std().fillna(0).to_numpy()
            ax.plot(lt, mean, color=colour, label=f"({case}) {CASES[case]}")
            ax.fill_between(lt, mean - sd, mean + sd, color=colour, alpha=0.2, lw=0)
    for lo, hi in LAG_WINDOWS[:1]:
        a1.axvspan(lo, hi, color="0.9", zorder=0)
    a1.set(xscale="log", yscale="log", xlabel="lag (model time)", ylabel="MSD (model length²)")
    a2.set(xscale="log", xlabel="lag (model time)", ylabel=f"Q(Δt), a = {Q_A:g}")
    a1.legend(fontsize=7, frameon=False)
    files["msd_q"] = str(plots.save(fig, out / "fig1_msd_q.png", dpi=130).name)
    fig, ax = plots.figure((5.5, 4.0))
    for (case, seed), g in nts.groupby(["case", "seed"]):
        ax.plot(g["time"], g["n_cells"], color={"a": "C3", "b": "C0", "c": "C2"}[case], lw=0.8,
                label=f"({case}) seed {seed}")
    ax.set(xlabel="time (model units)", ylabel="N(t)")
    ax.legend(fontsize=6, frameon=False, ncol=2)
    files["n_t"] = str(plots.save(fig, out / "fig1_n_t.png", dpi=130).name)
    return files


def _summary(runs: pd.DataFrame) -> dict:
    out = {}
    cols = [c for c in runs.columns if c.startswith(("exponent_", "q_"))]
    for case, g in runs.groupby("case"):
        ok = g[g["status"] == "done"]
        s = {"runs": int(len(g)), "done": int(len(ok)),
             "on_plateau": int(ok["on_plateau"].sum()) if len(ok) else 0,
             "n_end": [int(v) for v in ok["n_end"]] if len(ok) else []}
        for c in cols:
            v = ok[c].to_numpy(float)
            s[c] = {"mean": float(np.nanmean(v)) if len(v) else float("nan"),
                    "std": float(np.nanstd(v, ddof=1)) if len(v) > 1 else float("nan")}
        for c in ("fit_t95", "fit_A", "fit_k"):
            if c in ok:
                s[c] = [float(v) for v in ok[c]]
        out[case] = s
    return out


def run(out, *, quick: bool = False, scheduler=None, workers=None) -> dict:
    """Run the three Figure 1 cases (module docstring) into ``out`` and analyse them.

    Parameters
    ----------
    out : path
        Output folder (created; re-running continues the sweeps: finished runs are kept).
    quick : bool
        The small version the tests run (:data:`PROTOCOL` ``[True]``: 40 cells, one seed,
        300 time units; the tissue does not reach its plateau, which is reported).
    scheduler, workers
        Where the simulations run (:func:`epimodel.sweep`): the three cases' sweeps are
        submitted together to one cluster, so all runs share its workers.

    Returns
    -------
    dict
        The summary written to ``figure.json``.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    P = PROTOCOL[bool(quick)]
    client = cluster = None
    engine = "serial (this process)"
    if scheduler is None and workers != 0:
        from epitool.cluster import connect, import_distributed

        try:
            distributed = import_distributed()
        except Exception:   # no dask: the sweeps run serially, as epimodel.sweep does
            distributed = None
        if distributed is not None:
            client, cluster, engine = connect(distributed, None, workers)
            scheduler = cluster.scheduler_address
    elif scheduler is not None:
        engine = f"Dask scheduler {scheduler}"
    try:
        if scheduler is not None:
            with ThreadPoolExecutor(len(CASES)) as pool:
                futs = {c: pool.submit(_sweep_case, out, c, P, scheduler, None) for c in CASES}
                tables = {c: f.result() for c, f in futs.items()}
        else:
            tables = {c: _sweep_case(out, c, P, None, 0) for c in CASES}
    finally:
        if client is not None:
            from epitool.cluster import close

            close(client, cluster)
    t_sim = time.perf_counter() - t0
    rows, lags, nts = [], [], []
    for case in CASES:
        r, m, n = _analyse(out, case, tables[case], P)
        rows += r
        lags += m
        nts += n
    runs = pd.DataFrame(rows)
    lags = pd.concat(lags, ignore_index=True) if lags else pd.DataFrame()
    nts = pd.concat(nts, ignore_index=True) if nts else pd.DataFrame()
    runs.to_parquet(out / "runs.parquet")
    lags.to_parquet(out / "msd.parquet")
    nts.to_parquet(out / "n_t.parquet")
    files = _plots(runs, lags, nts, out) if len(lags) else {}
    result = {"figure": 1, "quick": bool(quick), "protocol": {**P, "seeds": list(P["seeds"])},
              "lag_windows": [list(w) for w in LAG_WINDOWS], "q_a": Q_A, "engine": engine,
              "cases": CASES, "summary": _summary(runs), "files": files,
              "seconds": {"simulations": round(t_sim, 1), "total": round(time.perf_counter() - t0, 1)},
              "cpu_seconds_here": round(time.process_time() - c0, 1),
              "simulation_cpu_seconds": float(runs["cpu_seconds"].fillna(0).sum())}
    (out / "figure.json").write_text(json.dumps(result, indent=2, default=float))
    return result
