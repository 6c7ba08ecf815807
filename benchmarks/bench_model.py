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
7. One thread vs two at N = 1,000 and 10^4 (mechanics + T1): the serial slot-table stepper
   and the previous serial stepper, the two-region threaded loop and the previous threaded
   stepper, in turns, wall and CPU time per step, load average.
8. The motile and mechanics sample scenes from the CLI at N = 1,000: cell-steps/s of the
   whole stage and of the stepping alone from the same initial state (current and previous
   serial stepper), load average.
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


from numba import njit, prange  # noqa: E402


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
    Also motility's cost (the threads: table 7)."""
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
    return row, rows


def _load():
    """The 1-minute load average (the machine is shared: a two-thread speed-up measured
    while other jobs hold the cores says little about the code)."""
    import os

    return os.getloadavg()[0]


def threads_table(quick):
    """Table 7: one thread against two (the two-region threaded Euler loop) and against the
    previous threaded stepper (the classic kernels, ~5 OpenMP regions per step; same
    trajectories for the mechanics, bit for bit) at N = 1,000 and 10^4, mechanics + T1 (the
    scene of table 1). Runners in turns (:func:`_interleaved_best`-style), best of several
    rounds, wall time and process CPU time (all threads) per step, and the 1-minute load
    average before and after each size."""
    import numba

    from epimodel.stepper import get_stepper

    rows = []
    plan = {1000: (200, 6 if quick else 25), 10000: (20, 4 if quick else 15)}
    for n, (k, rounds) in plan.items():
        runners = {}
        for name, threads, two, slots in (("1 thread", 1, True, True), ("1 thread, previous", 1, True, False),
                                          ("2 threads", 2, True, True), ("2 threads, previous", 2, False, True)):
            sc = _scene(n, run={"threads": threads})
            st = State(sc)
            stp = get_stepper(sc.run.method, [], threads, two, slots)
            advance(st, sc, 20, stepper=stp)
            runners[name] = (st, sc, stp)
        load0 = _load()
        wall = {name: np.inf for name in runners}
        cpu = {name: np.inf for name in runners}
        for _ in range(rounds):
            for name, (st, sc, stp) in runners.items():
                numba.set_num_threads(min(sc.run.threads, numba.config.NUMBA_NUM_THREADS))
                # libgomp's idle workers spin for a few ms after a parallel region
                # (GOMP_SPINCOUNT): without the pause that spinning is charged to the
                # one-thread runner that follows a two-thread one (measured: CPU 153 us
                # per step against 108 us of wall for the serial stepper, which opens no
                # region)
                time.sleep(0.02)
                t0, c0 = time.perf_counter(), time.process_time()
                advance(st, sc, k, stepper=stp)
                wall[name] = min(wall[name], time.perf_counter() - t0)
                cpu[name] = min(cpu[name], time.process_time() - c0)
        load1 = _load()
        region = _region_cost()
        ceiling = _machine_two_thread_ceiling(4_000_000 if quick else 20_000_000)
        for name in runners:
            rows.append({"N": n, "stepper": name, "cell-steps/s": k * n / wall[name],
                         "us per step": 1e6 * wall[name] / k, "CPU us per step": 1e6 * cpu[name] / k,
                         "speed-up vs 1 thread": wall["1 thread"] / wall[name],
                         "speed-up vs previous 1 thread": wall["1 thread, previous"] / wall[name],
                         "empty 2-thread region us": 1e6 * region,
                         "machine's 2-thread ceiling": ceiling,
                         "load before": load0, "load after": load1})
    return rows


@njit(parallel=True)
def _touch(x):
    for i in prange(x.shape[0]):
        x[i] += 1.0


def _region_cost(repeats=2000):
    """Best wall time of one OpenMP parallel region with two threads and no work (fork,
    two iterations, join): the price of each region of a threaded step."""
    import numba

    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    x = np.zeros(2)
    _touch(x)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        _touch(x)
        best = min(best, time.perf_counter() - t0)
    return best


@njit(parallel=True)
def _spin_two(n):
    s = np.zeros(2)
    for t in prange(2):
        x = 0.0
        for i in range(n):
            x += np.sin(i * 1e-9 + t)
        s[t] = x
    return s


@njit
def _spin_one(n):
    x = 0.0
    for i in range(n):
        x += np.sin(i * 1e-9)
    return x


def _machine_two_thread_ceiling(n=20_000_000, rounds=3):
    """Speed-up of two threads on an embarrassingly parallel loop (each thread the same
    compute-bound work as the one-thread loop, no memory traffic, one region): what this
    machine's two vCPUs give compute-bound work at the moment. Measured on the 2-core VM on
    2026-12-17 at load ~1 (nothing else running): 1.05-1.18x, while in the same minutes the
    previous threaded stepper reached 1.44x at N = 10^4 (its steps wait on memory more than on
    arithmetic): the probe is not a bound on the stepper, but it shows that this host's
    second vCPU does not double compute, which the issue's 1.3x / 1.7x bars assume."""
    import numba

    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    _spin_two(10)
    _spin_one(10)
    best1 = best2 = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        _spin_one(n)
        best1 = min(best1, time.perf_counter() - t0)
        t0 = time.perf_counter()
        _spin_two(n)
        best2 = min(best2, time.perf_counter() - t0)
    return 2 * best1 / best2


def cli_table(quick):
    """Table 8: the sample scenes from the CLI (``epitool simulate``, in this process, the
    stepper loaded from the cache by a first run): the motile scene
    (sample_data/scenes/motile.toml, v0 = 0.125, D_r = 0.5, p0 = 3.9) and the mechanics
    scene at N = 1,000, 10^4 steps, recording as in the scene files. Cell-steps per second
    of the whole stage (initial Lloyd mesh, stepping, recording, checkpoints) and of the
    stepping alone (``advance`` on the same scene), best of a few runs in turns, with the
    load average."""
    import tempfile

    from epitool.cli import main

    rows = []
    steps = 2000 if quick else 10000
    rounds = 2 if quick else 3
    scenes = {"motile": "motile.toml", "mechanics": "mechanics.toml"}
    with tempfile.TemporaryDirectory() as tmp:
        args = {name: ["simulate", str(_scenes() / f), "--out", f"{tmp}/{name}", "--overwrite", "--quiet",
                       "--set", "tissue.cells=1000", "--set", f"run.steps={steps}"]
                for name, f in scenes.items()}
        from epimodel.stepper import get_stepper

        steppers = {}
        for name, a in args.items():
            main(a)  # compile / cache load
            sc = em.Scene.from_toml(_scenes() / scenes[name], overrides=["tissue.cells=1000"])
            effs = list(sc.effects.values())
            prev = get_stepper(sc.run.method, effs, 1, slots=False)
            advance(State(sc), sc, 20, stepper=prev)
            steppers[name] = (sc, get_stepper(sc.run.method, effs, 1), prev)
        load0 = _load()
        best = {name: [np.inf] * 5 for name in args}
        for _ in range(rounds):
            for name, a in args.items():
                t0, c0 = time.perf_counter(), time.process_time()
                main(a)
                best[name][0] = min(best[name][0], time.perf_counter() - t0)
                best[name][1] = min(best[name][1], time.process_time() - c0)
                # the stepping alone from the scene's initial state, as the CLI runs it
                # (a relaxed tissue has fewer T1s: stepping it is faster), in one block
                # per record.every steps as the CLI
                sc, new, prev = steppers[name]
                for j, stp in ((2, new), (3, prev)):
                    st = State(sc)
                    t0, c0 = time.perf_counter(), time.process_time()
                    while st.step < steps:
                        advance(st, sc, min(sc.record.every, steps - st.step), stepper=stp)
                    best[name][j] = min(best[name][j], time.perf_counter() - t0)
                    if j == 2:
                        best[name][4] = min(best[name][4], time.process_time() - c0)
        load1 = _load()
    for name, (w, c, a, ap, ac) in best.items():
        rows.append({"scene (N = 1000)": name, "CLI cell-steps/s": steps * 1000 / w,
                     "CLI cell-steps per CPU s": steps * 1000 / c, "stepping alone cell-steps/s": steps * 1000 / a,
                     "stepping alone per CPU s": steps * 1000 / ac,
                     "stepping alone, previous stepper cell-steps/s": steps * 1000 / ap,
                     "load before": load0, "load after": load1})
    return rows


def _scenes():
    try:
        from .common import scenes_dir
    except ImportError:
        from common import scenes_dir
    return Path(scenes_dir())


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


def run(quick: bool = False, out: Path | None = None, only=None) -> dict:
    """Run the tables (``only``: a set of names among speed, overhead, accuracy, t1,
    threads, cli, long; None: all)."""
    res, tables = {}, []
    t0 = time.perf_counter()

    def lap(name):
        print(f"[{name}: {time.perf_counter() - t0:.1f} s]", file=sys.stderr)

    if only is None or "speed" in only:
        rows, slope = speed_table(quick)
        lap("speed")
        res["speed"], res["cost_exponent"] = rows, slope
        tables.append(_table("Speed: mechanics + T1, Euler dt=0.01 (single thread)", rows,
                             kind="ratio", ratio=["ratio epimodel/tyssue"], labels=["N"],
                             notes=f"fitted exponent of cost per step vs N (N >= 1000): **{slope:.3f}**"))
    if only is None or "overhead" in only:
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
    if only is None or "accuracy" in only:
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
    if only is None or "t1" in only:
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
    if only is None or "threads" in only:
        th = threads_table(quick)
        lap("threads")
        res["threads"] = th
        tables.append(_table("One thread vs two: mechanics + T1 at N = 1,000 and 10^4 (Euler dt = 0.01), "
                             "the two-region threaded loop and the previous threaded stepper", th,
                             notes="Runners in turns, best of several rounds; CPU time is the process's (both "
                                   "threads). The machine is shared: with a load average above the core count "
                                   "a two-thread speed-up measures the other jobs, not the code (see the load "
                                   "columns). The machine's 2-thread ceiling: two threads on an embarrassingly "
                                   "parallel, compute-bound loop against one (_machine_two_thread_ceiling), "
                                   "measured after each size: what the two vCPUs give compute-bound work at "
                                   "that moment."))
    if only is None or "cli" in only:
        cl = cli_table(quick)
        lap("cli")
        res["cli"] = cl
        tables.append(_table("Sample scenes from the CLI (`epitool simulate`, N = 1,000, one thread)", cl,
                             notes="The CLI figure includes the initial Lloyd-relaxed Voronoi mesh, the "
                                   "recording and the checkpoints; 'stepping alone' is `advance` on the same "
                                   "scene from its initial state, in blocks of `record.every` steps (the "
                                   "previous stepper: the serial half-edge walk, `slots=False`)."))
    if only is None or "long" in only:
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
    ap.add_argument("--only", default=None,
                    help="comma-separated tables: speed, overhead, accuracy, t1, threads, cli, long")
    a = ap.parse_args()
    run(a.quick, a.out, set(a.only.split(",")) if a.only else None)
