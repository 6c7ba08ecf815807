"""epimodel benchmarks: speed against tyssue 1.1, scaling, accuracy versus time.

Run ``python benchmarks/bench_model.py [--quick] [--out DIR]``. Prints Markdown tables
and writes them (plus ``bench_model.json``) to ``--out``.

Tables
------
1. Speed, mechanics + T1 (Euler, dt = 0.01, T1 threshold 0.04, new edge 1.5 x threshold,
   no triangle removal), same initial mesh and energy for both codes: cell-steps per
   second at N = 100, 1,000 for epimodel and tyssue side by side (same process), and
   N = 10,000, 100,000 for epimodel alone; fitted exponent of cost per step versus N.
2. Overhead of the scene machinery: the generated mechanics-only stepper (T1 every step,
   the upkeep every ``check_every`` steps -- the knob, 25 ... 200 -- and the step-size guard)
   against a bare geometry + force + Euler loop (the separate ``_geometry`` and
   ``_vm_forces`` kernels), and against the same bare loop on the stepper's fused
   ``_geometry_forces`` kernel (the machinery alone), timed in turns; 2 threads vs 1.
3. Motility (the pluggable-effect example) cost.
4. Accuracy versus time: Euler and Heun at several dt against a Heun reference at
   dt_min / 16, after a fixed time (T1 off so trajectories are comparable): max vertex
   position error and relative energy error.
5. T1 threshold versus T1 rate in a motile tissue.
6. Long motile run (N = 400, 10^5 steps; 10^4 with --quick): invariants and NaN check.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import epimodel as em
from epimodel import kernels as K_
from epimodel.mechanics import mesh_arrays
from epimodel.simulate import State, advance

try:  # as the package module epitool.benchmarks.bench_model
    from .common import Column, Table, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, report  # noqa: E402


DT, THR = 0.01, 0.04


def _scene(n, p0=3.8, effects=None, **extra):
    d = {"tissue": {"cells": n, "lloyd": 2}, "mechanics": {"p0": p0},
         "topology": {"t1_threshold": THR}, "run": {"dt": DT, "seed": 1}}
    for k, v in extra.items():
        d.setdefault(k, {}).update(v)
    if effects:
        d["effects"] = effects
    return em.Scene.from_dict(d)


def _time_epimodel(n, steps, mesh=None, effects=None, warm=20, repeats=3, **extra):
    """Best of ``repeats`` consecutive timings of ``steps`` steps (the machine is shared)."""
    sc = _scene(n, effects=effects, **extra)
    st = State(sc, mesh.copy() if mesh is not None else None)
    advance(st, sc, warm)  # compile / cache load outside the timing
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        advance(st, sc, steps)
        best = min(best, time.perf_counter() - t0)
    return steps * st.mesh.n_cells / best, best / steps, st


def _time_tyssue(mesh, steps):
    """tyssue 1.1: explicit Euler on FaceAreaElasticity + PerimeterElasticity, T1 by
    ``type1_transition`` (multiplier 1.5, no triangle removal) on every edge shorter than
    the threshold after each step -- the same rule as epimodel."""
    from epimodel._reference import kernels as nm

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from tyssue.topology.sheet_topology import type1_transition

        sheet, geom, model = nm.tyssue_sheet(mesh, 1.2, 1.0, 0.38, 3.8 * 1.0)
        sheet.settings["threshold_length"] = THR
        coords = ["x", "y"]
        n_t1 = 0

        def step():
            nonlocal n_t1
            grad = model.compute_gradient(sheet).to_numpy()
            sheet.vert_df[coords] = sheet.vert_df[coords].to_numpy() - DT * grad
            geom.update_all(sheet)
            for _ in range(50):
                short = sheet.edge_df.index[sheet.edge_df["length"] < THR]
                if len(short) == 0:
                    break
                type1_transition(sheet, short[0], remove_tri_faces=False, multiplier=1.5)
                geom.update_all(sheet)
                n_t1 += 1

        for _ in range(3):
            step()
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        dt = time.perf_counter() - t0
    return steps * mesh.n_cells / dt, dt / steps, n_t1


from numba import njit  # noqa: E402


# not cached: this file is imported under several module names (script, epitool.benchmarks,
# tests), and numba's on-disk cache of one name fails to load under another
@njit
def _bare_loop(m, w, p, dt, nsteps):
    pos, F = m.pos, w.F
    for s in range(nsteps):
        K_._geometry(m, w)
        K_._vm_forces(m, w, p)
        for v in range(pos.shape[0]):
            pos[v, 0] += dt * F[v, 0]
            pos[v, 1] += dt * F[v, 1]


@njit
def _bare_fused_loop(m, w, p, dt, nsteps):
    pos, F = m.pos, w.F
    for s in range(nsteps):
        K_._geometry_forces(m, w, p)
        for v in range(pos.shape[0]):
            pos[v, 0] += dt * F[v, 0]
            pos[v, 1] += dt * F[v, 1]


def _bare_fused_runner(n):
    """The same bare loop with the stepper's fused geometry + force kernel: the floor that
    isolates the scene machinery from the kernel choice."""
    sc = _scene(n)
    st = State(sc)
    m, ws = st.mesh, st.ws
    args = (mesh_arrays(m), ws.arrays(), K_.CellParams(st.K, st.A0, st.G, st.P0), DT)
    _bare_fused_loop(*args, 20)
    return lambda k: _bare_fused_loop(*args, k)


def _bare_runner(n):
    """geometry + vertex-model forces + Euler, nothing else (the floor for table 2):
    returns ``run(k)`` advancing its own copy of the scene's initial mesh by k steps."""
    sc = _scene(n)
    st = State(sc)
    m, ws = st.mesh, st.ws
    args = (mesh_arrays(m), ws.arrays(), K_.CellParams(st.K, st.A0, st.G, st.P0), DT)
    _bare_loop(*args, 20)
    return lambda k: _bare_loop(*args, k)


def _scene_runner(n, effects=None, **extra):
    """``run(k)``: the generated stepper of a scene on its own state (compiled outside)."""
    sc = _scene(n, effects=effects, **extra)
    st = State(sc)
    advance(st, sc, 20)
    return lambda k: advance(st, sc, k), st


def _interleaved_best(runners, k, rounds):
    """Best time of ``k`` steps per runner over ``rounds`` rounds, the runners taking turns
    within each round, so that a load change on the shared machine hits all of them alike
    and the minimum filters it out (a ratio of two separate best-of-3 timings drifted by
    +-5 % between runs here)."""
    best = {name: np.inf for name in runners}
    for _ in range(rounds):
        for name, run in runners.items():
            t0 = time.perf_counter()
            run(k)
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def speed_table(quick):
    rows = []
    sizes = [100, 1000, 10000] + ([] if quick else [100000])
    ep_steps = {100: 20000, 1000: 3000, 10000: 300, 100000: 30}
    ty_steps = {100: 20 if quick else 60, 1000: 2 if quick else 15}
    if quick:
        ep_steps = {100: 3000, 1000: 500, 10000: 50}
    costs = []
    for n in sizes:
        sc = _scene(n)
        st0 = State(sc)
        mesh = st0.mesh.copy()
        rate, per_step, st = _time_epimodel(n, ep_steps[n], mesh=mesh)
        costs.append((n, per_step))
        row = {"N": n, "epimodel cell-steps/s": rate, "epimodel T1s": int(st.counters[0])}
        if n in ty_steps:
            trate, tper, nt1 = _time_tyssue(mesh, ty_steps[n])
            row.update({"tyssue cell-steps/s": trate, "ratio epimodel/tyssue": rate / trate,
                        "tyssue T1s": nt1})
        rows.append(row)
    ns = np.array([c[0] for c in costs], float)
    ts = np.array([c[1] for c in costs])
    # fit over N >= 1000 (at N = 100 fixed per-call costs dominate)
    slope = float(np.polyfit(np.log(ns[1:]), np.log(ts[1:]), 1)[0]) if len(ns) > 2 else float("nan")
    return rows, slope


def overhead_table(quick):
    """Table 2: the mechanics-only scene (Euler, T1 every step, the upkeep every
    ``check_every`` steps, the step-size guard) against the bare loop, N = 1,000, timed in
    turns (:func:`_interleaved_best`); the upkeep interval is the knob, so it is a column.
    Also motility's cost and the threads."""
    n = 1000
    k, rounds = (200, 4) if quick else (1000, 12)
    runners = {"bare": _bare_runner(n), "bare fused": _bare_fused_runner(n)}
    states = {}
    for ce in (25, 50, 100, 200, 0):
        runners[f"check {ce}"], states[ce] = _scene_runner(n, topology={"check_every": ce})
    runners["no T1, no upkeep"], _ = _scene_runner(n, topology={"check_every": 0, "t1_every": 0})
    runners["motility"], _ = _scene_runner(n, effects={"motility": {"v0": 0.125, "Dr": 0.5}})
    best = _interleaved_best(runners, k, rounds)
    rate = {name: k * n / t for name, t in best.items()}
    default = em.Scene.from_dict({}).topology.check_every
    rows = []
    for name in runners:
        if name in ("bare", "bare fused", "motility"):
            continue
        ce = int(name.split()[1]) if name.startswith("check") else None
        st = states.get(ce)
        rows.append({"scene": (f"mechanics + T1, upkeep every {ce} steps" if ce else
                               "mechanics + T1, no upkeep" if ce == 0 else "mechanics only, no T1, no upkeep")
                     + (" (default)" if ce == default else ""),
                     "cell-steps/s": rate[name], "bare loop cell-steps/s": rate["bare"],
                     "overhead %": 100 * (best[name] / best["bare"] - 1),
                     "vs bare loop with the fused kernel %": 100 * (best[name] / best["bare fused"] - 1),
                     "node switches": int(st.counters[1]) if st is not None else "-",
                     "T1s": int(st.counters[0]) if st is not None else "-"})
    row = {"N": n, "bare force+Euler loop": rate["bare"], f"scene (default upkeep every {default})":
           rate[f"check {default}"], "overhead %": 100 * (best[f"check {default}"] / best["bare"] - 1),
           "bare loop, fused kernel": rate["bare fused"],
           "overhead vs fused bare loop %": 100 * (best[f"check {default}"] / best["bare fused"] - 1),
           "with motility": rate["motility"],
           "motility cost %": 100 * (best["motility"] / best[f"check {default}"] - 1)}
    if not quick:  # threads: slow to compile, and meaningless on an oversubscribed machine
        steps = 4000
        scene_rate, _, _ = _time_epimodel(n, steps)
        thr_rate, _, _ = _time_epimodel(n, steps, run={"threads": 2})
        row.update({"2 threads": thr_rate, "2 threads / 1": thr_rate / scene_rate})
        n2, s2 = 10000, steps // 10
        ser2, _, _ = _time_epimodel(n2, s2)
        thr2, _, _ = _time_epimodel(n2, s2, run={"threads": 2})
        row["2 threads / 1 at N=10^4"] = thr2 / ser2
    return row, rows


def accuracy_table(quick):
    # a smooth trajectory: a disordered honeycomb relaxing at p0 = 3.6 (no edge collapses
    # through zero length, where |d| is not differentiable and every scheme drops to first
    # order -- measured: Heun on a raw Voronoi start at p0 = 3.8 converges only as dt^1)
    n, T = 100, 2.0
    dts = [0.04, 0.02, 0.01, 0.005] if not quick else [0.02, 0.01, 0.005]
    base = _scene(n, p0=3.6, topology={"t1_every": 0, "check_every": 0},
                  run={"guard": 100.0, "seed": 0}, tissue={"initial": "hexagonal", "noise": 0.15})
    mesh = State(base).mesh

    def run(method, dt):
        sc = base.with_overrides(f"run.dt={dt}", f'run.method="{method}"')
        st = State(sc, mesh.copy())
        advance(st, sc, 2)  # compile / cache load outside the timing
        st = State(sc, mesh.copy())
        t0 = time.perf_counter()
        advance(st, sc, int(round(T / dt)))
        el = time.perf_counter() - t0
        lmin = float(np.linalg.norm(st.mesh.edge_vectors(), axis=1).min())
        return st.mesh.pos.copy(), em.energy(st.mesh, st.K, st.A0, st.G, st.P0), lmin, el

    ref_pos, ref_e, _, _ = run("heun", min(dts) / 16)
    rows = []
    for method in ("euler", "heun"):
        for dt in dts:
            pos, e, lmin, el = run(method, dt)
            rows.append({"method": method, "dt": dt, "max abs dr": float(np.abs(pos - ref_pos).max()),
                         "rel. energy error": abs(e - ref_e) / ref_e, "shortest edge": lmin,
                         "seconds to t=T": el})
    return rows, {"T": T, "reference": f"heun dt={min(dts) / 16}", "E_ref": ref_e}


def t1_rate_table(quick):
    n, steps = 400, 2000 if quick else 10000
    rows = []
    for thr in (0.01, 0.02, 0.04, 0.08):
        sc = _scene(n, p0=3.8, effects={"motility": {"v0": 0.3, "Dr": 0.5}},
                    topology={"t1_threshold": thr}, run={"dt": 0.005, "guard": 4.0})
        st = State(sc)
        advance(st, sc, 2)  # compile / cache load outside the timing
        st = State(sc)
        t0 = time.perf_counter()
        advance(st, sc, steps)
        el = time.perf_counter() - t0
        t = steps * sc.run.dt
        rows.append({"t1_threshold": thr, "T1 per cell per time": st.counters[0] / n / t,
                     "node switches per cell per time": st.counters[1] / n / t,
                     "seconds": el})
    return rows


def long_run(quick):
    steps = 10000 if quick else 100000
    sc = _scene(400, p0=3.9, effects={"motility": {"v0": 0.125, "Dr": 0.5}},
                topology={"check_every": 10})
    st = State(sc)
    t0 = time.perf_counter()
    advance(st, sc, steps)
    el = time.perf_counter() - t0
    inv = em.check_invariants(st.mesh)
    return {"steps": steps, "N": 400, "seconds": el, "T1s": int(st.counters[0]),
            "node switches": int(st.counters[1]), "finite": bool(np.isfinite(st.mesh.pos).all()),
            "min area": inv["min_area"], "area sum - box": inv["area_sum"] - float(st.mesh.box.prod())}


def _unit(key):
    return ("cell-steps/s" if "cell-steps/s" in key else "%" if key.endswith("%") else
            "s" if key.startswith("seconds") else "x" if key.startswith("ratio") or " / 1" in key else None)


def _table(title, rows, level=2, **kw) -> Table:
    """A table of a dict or a list of dicts: one column per key (in order of appearance),
    an empty cell where a row lacks the key, floats with 3 significant digits."""
    if isinstance(rows, dict):
        rows = [rows]
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return Table(title, [Column(k, _unit(k), "{:.3g}") for k in keys],
                 [[r.get(k) for k in keys] for r in rows], level=level, **kw)


def run(quick: bool = False, out: Path | None = None) -> dict:
    res, tables = {}, []
    t0 = time.perf_counter()

    def lap(name):
        print(f"[{name}: {time.perf_counter() - t0:.1f} s]", file=sys.stderr)

    rows, slope = speed_table(quick)
    lap("speed")
    res["speed"], res["cost_exponent"] = rows, slope
    tables.append(_table("Speed: mechanics + T1, Euler dt=0.01 (single thread)", rows,
                         kind="ratio", ratio=["ratio epimodel/tyssue"], labels=["N"],
                         notes=f"fitted exponent of cost per step vs N (N >= 1000): **{slope:.3f}**"))
    oh, knob = overhead_table(quick)
    lap("overhead")
    res["overhead"], res["overhead_check_every"] = oh, knob
    tables.append(_table("Scene overhead and motility cost (N = 1000)", oh))
    tables.append(_table("Upkeep interval `topology.check_every` (node-switch repair of folds, cheap "
                         "invariants, re-wrap, centroid tracking), same runs", knob, level=3,
                         notes="The upkeep is what `check_every` trades: a fold not made by a T1 (those "
                               "are repaired at once) persists at most `check_every` steps, an invariant "
                               "violation is reported at most that late, and cells must move less than "
                               "half a box in that time. Node switches counted over the whole timing run."))
    acc, meta = accuracy_table(quick)
    lap("accuracy")
    res["accuracy"], res["accuracy_meta"] = acc, meta
    tables.append(_table(f"Accuracy vs dt after t = {meta['T']} (N = 100 disordered honeycomb, p0 = 3.6; "
                         f"reference {meta['reference']}, T1 off)", acc,
                         kind="accuracy_vs_time", time=["seconds to t=T"],
                         accuracy=["max abs dr", "rel. energy error"], labels=["method", "dt"],
                         notes="Recommended default: **Euler, dt = 0.01** (the scene default): position "
                               "error ~2e-4 of a cell size after t = 2, far below the T1 threshold 0.04; "
                               "Heun costs two force evaluations per step and reaches 1e-6 at the same "
                               "dt: use it (or halve dt) when trajectories, not statistics, are compared. "
                               "The guard refuses a dt at which a vertex would jump more than guard x "
                               "t1_threshold."))
    t1 = t1_rate_table(quick)
    lap("t1 rate")
    res["t1_rate"] = t1
    tables.append(_table("T1 threshold vs T1 rate (N = 400, v0 = 0.3, p0 = 3.8, dt = 0.005)", t1,
                         notes="The T1 rate is a physical output, so the threshold is a modelling choice "
                               "rather than an accuracy knob: it must stay well below the mean edge length "
                               "(~0.6) and above the distance a vertex moves in one step. Recommended "
                               "default: **0.04** (the scene default, as in the paper); at 0.01-0.02 more "
                               "rearrangements pass through four-fold vertices (node switches) instead of "
                               "T1s, at 0.08 the T1 rate nearly doubles; the time hardly depends on it."))
    lr = long_run(quick)
    lap("long run")
    res["long_run"] = lr
    tables.append(_table("Long motile run (N = 400, v0 = 0.125, p0 = 3.9)", lr))
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_model.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    return report({**res, "tables": tables}, out, "bench_model")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.quick, a.out)
