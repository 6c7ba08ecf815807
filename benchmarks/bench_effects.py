"""epimodel effects benchmark: cost per cell-step, ODE accuracy versus dt, polarity
autocorrelation, the quasistatic floppy-to-rigid jump, N(t) growth fit, Figure 1 MSD.

Run ``python benchmarks/bench_effects.py [--quick] [--out DIR]``; prints Markdown tables and
writes ``bench_effects.md`` / ``bench_effects.json`` to ``--out``.

Tables
------
1. Cost of each effect: (a) the effect kernel alone on N = 1,000 cells against its NumPy
   twin (epimodel._reference.effects) in the same process (ns per cell-step, ratio);
   (b) the whole generated stepper (mechanics + T1 every step, checks every 50) with each
   effect set, N = 1,000, single thread: cell-steps per second and the extra ns per
   cell-step over the mechanics-only stepper (an absent effect generates no code).
2. ODE accuracy versus dt at fixed area: MCFL-I (exact step) and MCFL-I + II against scipy
   ``solve_ivp`` (DOP853, rtol 1e-12), max error per variable and observed order.
3. Polarity autocorrelation <cos(theta(t) - theta(0))> against exp(-D_r t).
4. Quasistatic ground states with MCFL-I (no motility, no division, disordered hexagonal
   initial condition, tau = 1): pressure fluctuations, perimeter energy and shape indices
   versus density for two values of Ahat, with n_J = 1.0315 / Ahat (q0 = P0/sqrt(A0) = 3.722)
   and n_R (P0(A)/sqrt(A) = 3.722, the hexagon's own shape index at the actual area).
5. N(t) of the division scene (MCFL-I, r = 5e-5, c_th = 25, A_th = 0.3, Ahat = 1.5),
   fitted by N(t) = A (1 - exp(-k t)) + N0 (SI Fig. T17-T18).
6. Figure 1 (seed): late-time MSD exponent with division and no feedback (fig1_a) and
   with MCFL-I and division (fig1_c): divisions crowd the tissue in the first half and stop
   at half the run; MSD (``epitool.dynamics.lag_statistics``) from time origins in the
   second half, exponent over lags [1/D_r, 10/D_r] (and 5-50); see ``figure1_case``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import epimodel as em
from epimodel import effects as eff_mod
from epimodel import feedback as fb
from epimodel.simulate import State, advance

from epimodel._reference import effects as naive

try:
    from .common import Column, Table, machine_md, render_markdown, report, scenes_dir
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, machine_md, render_markdown, report, scenes_dir  # noqa: E402

SCENES = scenes_dir()  # sample_data/scenes, or the copy an installed epitool ships


def _best(fn, repeat=5):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _t(title, columns, rows, level=2, **kw) -> Table:
    """A level-2 table; a column is a name or (name, unit); floats with 4 significant digits."""
    cols = [Column(c) if isinstance(c, str) else Column(*c) for c in columns]
    return Table(title, cols, rows, level=level, **kw)


# ---- 1. cost --------------------------------------------------------------------------

def kernel_costs(quick):
    C = 1000
    rng = np.random.default_rng(0)
    area = rng.uniform(0.5, 1.5, C)
    A0, P0 = np.ones(C), np.full(C, 3.9)
    M, E, D = rng.uniform(0.5, 1, C), rng.uniform(2, 4, C), np.full(C, 0.1)
    theta = rng.uniform(0, 6.28, C)
    noise = rng.standard_normal((C, 1))
    p2 = fb.Mcfl2().params()
    p2 = p2[:-2] + (120.0, 120.0)
    reps = 200 if quick else 2000
    m = em.voronoi_mesh(C, seed=1)
    ws = em.Workspace(m)
    em.geometry(m, ws)
    F = np.zeros((m.n_vertices, 2))
    z = np.zeros((C, 0))

    def loop(f, *a):
        def run():
            for _ in range(reps):
                f(*a)
        return run

    cases = [
        ("mcfl1 update", loop(fb._mcfl1_update, 0.01, z, 0, area, area, A0, P0, 1.5, 1.0, 3.9, 120.0, 120.0),
         lambda: naive.mcfl1_step(0.01, area, A0, P0, 1.5, 1.0, 3.9, 120.0, 120.0)),
        ("mcfl2 update (RK4 + exact D)", loop(fb._mcfl2_update, 0.01, z, 0, area, area, A0, P0, M, E, D, *p2),
         lambda: naive.mcfl2_step(0.01, area, A0, P0, M, E, D, *p2[:8], 120.0, 120.0)),
        ("motility_mcfl1 force", loop(fb._fmotility_force, F, m.pos, m.he_origin, m.he_next,
                                      m.he_cell, m.cell_he, ws.dvec, ws.elen, area, ws.perim, theta,
                                      0.125, 0.5, 1.5),
         None),
        ("motility (constant v0) force", loop(eff_mod._motility_force, F, m.pos, m.he_origin,
                                             m.he_next, m.he_cell, m.cell_he, ws.dvec, ws.elen,
                                             area, ws.perim, theta, 0.125, 0.5), None),
        ("polarity update", loop(fb._fmotility_update, 0.01, noise, 0, area, area, A0, P0, theta,
                                 0.125, 0.5, 1.5), None),
    ]
    from epimodel import division as dv
    cyc = np.zeros(C)
    cases.append(("division cyclin update", loop(dv._division_update, 0.01, z, 0, area, area, A0, P0,
                                                 cyc, cyc, cyc, 5e-5, 25.0, 0.3, 10.0, math.inf), None))
    rows, res = [], {}
    for name, fn, twin in cases:
        fn()  # compile
        t = _best(fn) / reps / C * 1e9
        tn = None
        if twin is not None:
            twin()
            tn = _best(lambda: [twin() for _ in range(max(1, reps // 10))]) / max(1, reps // 10) / C * 1e9
        rows.append((name, t, tn if tn is not None else "-", (tn / t) if tn else "-"))
        res[name] = t
    return _t("1a. Effect kernels alone, N = 1,000 cells (ns per cell-step)",
              ["kernel", ("numba ns/cell-step", "ns"), ("NumPy twin ns/cell-step", "ns"),
               ("twin / numba", "x")], rows), res


def stepper_costs(quick):
    n = 1000
    steps = 300 if quick else 2000
    sets = [("mechanics + T1 only", {}),
            ("+ motility", {"motility": {}}),
            ("+ mcfl1", {"mcfl1": {}}),
            ("+ mcfl1 + motility_mcfl1", {"mcfl1": {}, "motility_mcfl1": {}}),
            ("+ mcfl1 + mcfl2 + motility_mcfl1", {"mcfl1": {}, "mcfl2": {}, "motility_mcfl1": {}}),
            ("+ mcfl1 + mcfl2 + motility_mcfl1 + division (cyclin only)",
             {"mcfl1": {}, "mcfl2": {}, "motility_mcfl1": {}, "division": {}})]
    runs = []
    for name, effects in sets:
        sc = em.Scene.from_dict({"tissue": {"cells": n, "lloyd": 2}, "run": {"seed": 1},
                                 "effects": effects})
        st = State(sc)
        advance(st, sc, 20)
        runs.append([name, sc, st, np.inf])
    for _ in range(3):  # round robin: the shared machine's load hits every set alike
        for r in runs:
            r[3] = min(r[3], _best(lambda: advance(r[2], r[1], steps), repeat=1))
    rows, res = [], {}
    base = None
    for name, sc, st, best in runs:
        rate = steps * n / best
        ns = best / steps / n * 1e9
        if base is None:
            base = ns
        rows.append((name, rate, ns, ns - base))
        res[name] = rate
    # the division hook itself (selection + cuts), amortised per cell-step at the seed's rate
    sc = em.Scene.from_dict({"tissue": {"cells": n, "lloyd": 2}, "run": {"seed": 1},
                             "effects": {"motility": {}, "division": {"c_th": 0.0}}})
    st = State(sc)
    from epimodel.simulate import _topology_hooks
    reps = 20 if quick else 100
    t0 = time.perf_counter()
    nd = 0
    for i in range(reps):
        st.step = 10 * (i + 1)
        nd += len(_topology_hooks(st, sc))
    hook = (time.perf_counter() - t0) / reps
    rows.append((f"division hook every 10 steps ({nd / reps:.2f} divisions per call)", "-",
                 hook / 10 / st.mesh.n_cells * 1e9, "-"))
    title = (f"1b. Whole stepper, N = {n}, Euler, T1 every step, single thread ({steps} steps, "
             "best of 3 round-robin). The effects change the physics (A0, P0, speeds, hence T1 "
             "counts), so differences are not pure kernel costs and carry the machine's noise; "
             "table 1a is the clean per-effect cost.")
    return _t(title, ["effects", ("cell-steps/s", "cell-steps/s"), ("ns per cell-step", "ns"),
                      ("extra ns over mechanics", "ns")], rows), res


# ---- 2. ODE accuracy -------------------------------------------------------------------

def ode_accuracy(quick):
    from epimodel._reference.effects import M2, _reference, _run_cell

    rows = []
    m0, e0 = M2.fixed_point()
    y0 = [m0 * 1.1, e0, M2.D0, 1.0, 3.9]
    t_end = 20.0
    dts = (0.04, 0.02, 0.01) if quick else (0.08, 0.04, 0.02, 0.01, 0.005)
    res = {}
    for tau in (120.0, 0.5, 0.01):
        ref = _reference(0.9, t_end, y0, tau=tau)
        prev = None
        for dt in dts:
            t0 = time.perf_counter()
            _, st = _run_cell([0.9], int(round(t_end / dt)), dt=dt, tau=tau)
            el = time.perf_counter() - t0
            got = np.array([st[2][0], st[3][0], st[4][0], st[0][0], st[1][0]])
            err = np.abs(got - ref)
            order = [math.log2(p / e) if prev is not None and e > 0 else float("nan")
                     for p, e in zip(prev if prev is not None else err, err)]
            rows.append((tau, dt, *err, *(order[i] for i in (1, 3, 4)), el))
            prev = err
            res[f"tau{tau}_dt{dt}"] = float(err.max())
    return _t("2. MCFL-I + II at fixed A = 0.9 against solve_ivp (DOP853, rtol 1e-12), t = 20",
              ["tau_A = tau_P", "dt", "err M", "err E", "err D", "err A0", "err P0",
               "order E", "order A0", "order P0", ("wall s (1 cell, Python loop)", "s")], rows,
              intro="MCFL-I alone is exact (closed-form step; relative error < 1e-12 for tau = 120, 1, "
                    "0.01, 0.001 -- tests/test_model_effects.py)."), res


# ---- 3. polarity ------------------------------------------------------------------------

def polarity(quick):
    rng = np.random.default_rng(1)
    C, dt, Dr = (5000 if quick else 50000), 0.01, 0.5
    theta = rng.uniform(0, 2 * np.pi, C)
    th0 = theta.copy()
    rows = []
    for s in range(1, 401):
        fb._fmotility_update(dt, rng.standard_normal((C, 1)), 0, None, None, None, None, theta,
                             0.125, Dr, 1.5)
        if s % 50 == 0:
            t = s * dt
            rows.append((t, float(np.cos(theta - th0).mean()), math.exp(-Dr * t)))
    return _t(f"3. Polarity autocorrelation, {C} cells, D_r = {Dr}, dt = {dt}",
              ["t", "<cos(theta(t)-theta(0))>", "exp(-D_r t)"], rows), {"max_dev": max(abs(a - b) for _, a, b in rows)}


# ---- 4. quasistatic ----------------------------------------------------------------------

def quasistatic(quick):
    rows, res = [], {}
    # 1.0 and 1.1 bracket Ahat = 1.0632, where n_R = n_J; 0.9 and 0.7 lie further off
    Ahats = (1.0, 1.1, 0.9, 0.7)
    fs = (0.8, 1.0, 1.1, 1.2, 1.4) if quick else (0.7, 0.8, 0.9, 0.95, 1.0, 1.03, 1.06, 1.1, 1.15, 1.2, 1.3, 1.5)
    steps = 8000 if quick else 20000
    base = em.Scene.from_toml(SCENES / "quasistatic_mcfl1.toml")
    for Ahat in Ahats:
        nJ = fb.jamming_density(Ahat)
        nR = fb.rigidity_density(Ahat)
        for f in fs:
            sc = base.with_overrides(f"tissue.density={f * nJ}", f"effects.mcfl1.Ahat={Ahat}",
                                     f"run.steps={steps}", f"record.every={steps}",
                                     "record.polygons=false")
            try:
                tr = em.simulate(sc)
            except Exception as exc:  # a collapsing cell (no T2 in the model) is a result too
                rows.append((Ahat, round(f * nJ, 4), f, "failed: " + str(exc).split(": ", 2)[-1][:60],
                             "", "", "", "", ""))
                res[f"{Ahat}_{f}"] = float("nan")
                continue
            fr = tr.frames
            c = tr.cells
            last = c[c.frame == c.frame.max()]
            eper = 0.5 * 0.38 * float(((last.perimeter - last.P0) ** 2).mean())
            q0 = float((last.P0 / np.sqrt(last.A0)).mean())
            qa = float((last.P0 / np.sqrt(last.area)).mean())
            rows.append((Ahat, round(f * nJ, 4), f, float(fr.pressure_std.iloc[-1]),
                         float(fr.energy.iloc[-1]) / len(last), eper,
                         float(fr.mean_shape_index.iloc[-1]), q0, qa))
            res[f"{Ahat}_{f}"] = float(fr.pressure_std.iloc[-1])
        rows.append((Ahat, "n_J = %.4f" % nJ, "n_R = %.4f (%.3f n_J)" % (nR, nR / nJ), "", "", "", "", "", ""))
    title = ("4. Quasistatic MCFL-I ground states (100 cells, hex IC noise 0.15, tau = 1, "
             f"{steps} steps)")
    return _t(title, ["Ahat", "n", "n / n_J", "pressure std", "energy / cell",
                      "perimeter energy / cell", "<q>", "<P0/sqrt(A0)>", "<P0/sqrt(A)>"], rows), res


# ---- 5. N(t) ------------------------------------------------------------------------------

def growth(quick):
    from scipy.optimize import curve_fit

    cells = 100
    sc = em.Scene.from_toml(SCENES / "fig1_c_mcfl1_division.toml")
    steps = int(round((300.0 if quick else 2000.0) / sc.run.dt))
    sc = sc.with_overrides(f"tissue.cells={cells}", f"run.steps={steps}",
                           f"record.every={int(round(10 / sc.run.dt))}", "record.polygons=false")
    t0 = time.perf_counter()
    tr = em.simulate(sc)
    el = time.perf_counter() - t0
    fr = tr.frames
    t, N = fr.time.to_numpy(), fr.n_cells.to_numpy().astype(float)

    def model(t, A, k, N0):
        return A * (1 - np.exp(-k * t)) + N0

    try:
        (A, k, N0), _ = curve_fit(model, t, N, p0=(max(1.0, N[-1] - N[0]), 0.002, N[0]), maxfev=50000)
        rms = float(np.sqrt(np.mean((N - model(t, A, k, N0)) ** 2)))
    except RuntimeError:
        A = k = N0 = rms = float("nan")
    title = (f"5. N(t) with MCFL-I + coupled motility + division (r = 5e-5, c_th = 25, A_th = 0.3, "
             f"Ahat = 1.5), {cells} cells from density {sc.tissue.density}, {steps} steps of dt = "
             f"{sc.run.dt} ({el:.0f} s)")
    pick = np.linspace(0, len(t) - 1, 9).astype(int)
    return [_t(title, ["A", "k (1/time unit)", "N0", "rms residual", "N(end)", "dN/dt(0) = A k"],
               [(A, k, N0, rms, int(N[-1]), A * k)]),
            _t("N(t) at nine times", ["t"] + [f"{t[i]:.0f}" for i in pick],
               [["N"] + [int(N[i]) for i in pick]], level=0)], {"A": A, "k": k, "N0": N0, "rms": rms}


# ---- 6. Figure 1 MSD -----------------------------------------------------------------------

def _msd_exponent(tr, lag_lo, lag_hi, origin_from=0.0):
    """Exponent of a power-law fit of the MSD over lag times [lag_lo, lag_hi], time origins
    from the time ``origin_from`` (model time units) on; MSD by epitool (centre-of-mass
    drift removed per origin and lag, only cells present at both ends -- the seed's
    Methods), on the unwrapped centroid tracks (a daughter is a new track)."""
    from epitool.dynamics import lag_statistics

    c = tr.cells
    tracks = c[["frame", "cell_id", "y_unwrapped", "x_unwrapped"]].rename(
        columns={"cell_id": "track_id", "y_unwrapped": "y", "x_unwrapped": "x"})
    dt = tr.scene.run.dt * tr.scene.record.every
    nfr = int(c.frame.max()) + 1
    m = lag_statistics(tracks, frame_interval=dt, origins=(int(round(origin_from / dt)), nfr))
    sel = m[(m.lag_time >= lag_lo) & (m.lag_time <= lag_hi) & (m.msd > 0)]
    slope = float(np.polyfit(np.log(sel.lag_time), np.log(sel.msd), 1)[0])
    return slope, m


#: the quick Figure 1 division parameters: faster divisions than the seed (r = 2e-4,
#: c_th = 10) so that the tissue crowds within 150 time units; A_th = 0.5 bounds the
#: no-feedback compression (with the seed's 0.3 the fig1_a cells fold and the run fails)
QUICK_FIG1 = ("effects.division.r=2e-4", "effects.division.c_th=10", "effects.division.A_th=0.5")
#: the two Figure 1 cases the acceptance compares: (a) division, no feedback; (c) MCFL-I +
#: division; (b) MCFL-I without division is run by ``figure1`` for reference
FIG1_CASES = ("fig1_a_division", "fig1_c_mcfl1_division")
#: the protocol, in model time units: divisions crowd the tissue until ``t_stop``, then the
#: tissue ages at the density reached; time origins from ``origin_from`` = t_stop + 120
#: (one MCFL-I relaxation time tau_A = tau_P: A0, P0 still chase the last divisions'
#: areas before that) to the end ``T``; cells: 100 (quick) or 200 (full; at 400 cells every
#: fig1_a run measured failed, docs/model_effects.md)
FIG1_PROTOCOL = {"t_stop": 150.0, "origin_from": 270.0, "T": 420.0}
FIG1_CELLS = {True: 100, False: 200}


def figure1_case(name: str, seed: int, quick: bool = True, protocol: dict | None = None,
                 cells: int | None = None) -> dict:
    """One Figure 1 run and its late-time MSD exponent.

    Protocol (docs/model_effects.md "Figure 1"): the scene ``name`` with 100 (quick) or 200
    cells; divisions with the QUICK_FIG1 parameters crowd the tissue and stop at
    ``t_stop`` (150) -- the plateau of N(t) that the seed's runs reach once every cell is
    below ``A_th`` (a run short enough for a test cannot wait for it: without the stop the
    few cells still above ``A_th`` keep dividing, and in the caged MCFL-I tissue those
    divisions are what moves the cells). "Late" = time origins from ``origin_from`` (270 =
    t_stop + tau, the MCFL-I relaxation time) to ``T`` (420). The exponent is fitted over
    lags [1/D_r, 10/D_r] (2-20 time units for D_r = 0.5): the decade after the polarity
    persistence time, where a caged cell's MSD flattens (the seed's Fig. 5d plateaus "at
    intermediate timescales"); the fit over lags 5-50 is reported too. ``protocol``
    overrides entries of FIG1_PROTOCOL, ``cells`` the number of cells (ablations).
    """
    pr = dict(FIG1_PROTOCOL, **(protocol or {}))
    cells, T = cells or FIG1_CELLS[bool(quick)], pr["T"]
    sc = em.Scene.from_toml(SCENES / f"{name}.toml")
    steps = int(round(T / sc.run.dt))
    over = QUICK_FIG1 + (f"effects.division.t_stop={pr['t_stop']}",) if "division" in sc.effects else ()
    sc = sc.with_overrides(f"tissue.cells={cells}", f"run.steps={steps}", f"run.seed={seed}",
                           "record.polygons=false", *over)
    mot = sc.effects.get("motility") or sc.effects.get("motility_mcfl1")
    lo, hi = 1.0 / mot.Dr, 10.0 / mot.Dr
    t0 = time.perf_counter()
    tr = em.simulate(sc)
    el = time.perf_counter() - t0
    a, m = _msd_exponent(tr, lo, hi, origin_from=pr["origin_from"])
    a550, _ = _msd_exponent(tr, 5.0, 50.0, origin_from=pr["origin_from"])
    fr = tr.frames
    half = min(int(np.searchsorted(fr.time.to_numpy(), pr["t_stop"])), len(fr) - 1)
    msd = m.set_index("lag_time").msd
    return {"scene": name, "seed": seed, "cells": cells, "T": T, "steps": steps,
            "n_stop": int(fr.n_cells.iloc[half]), "n_end": int(fr.n_cells.iloc[-1]),
            # cells extruded (T2) in the frames after the one at t_stop: n_stop - n_end exactly
            "t2_after_stop": int(fr.n_t2.iloc[half + 1:].sum()) if "n_t2" in fr else 0,
            "exponent": a, "window": (lo, hi), "exponent_5_50": a550,
            "msd_20": float(msd.get(20.0, np.nan)), "wall": el}


def figure1(quick, seeds=(1, 2)):
    """Late-time MSD exponents of fig1_a (division, no feedback), fig1_c (MCFL-I + division)
    and fig1_b (MCFL-I, no division, for reference) by the protocol of :func:`figure1_case`.
    Quick: 100 cells, seeds 1-2; full: 200 cells, seeds 1-4."""
    cells, pr = FIG1_CELLS[bool(quick)], FIG1_PROTOCOL
    seeds = seeds if quick else (1, 2, 3, 4)
    rows, res = [], {}
    for name in FIG1_CASES + ("fig1_b_mcfl1",):
        for seed in seeds:
            try:
                r = figure1_case(name, seed, quick)
            except Exception as exc:  # a failed run is a result: report, do not hide
                import re

                msg = str(exc)
                m = re.search(r"at step (\d+): (cell id \d+ has area \S+)", msg)
                msg = f"at step {m.group(1)}: {m.group(2)}" if m else msg.split(": ", 1)[-1][-90:]
                rows.append((name, seed, cells, "failed " + msg, "", "", "", ""))
                res[f"{name}_seed{seed}"] = float("nan")
                continue
            rows.append((name, seed, f"{cells} -> {r['n_stop']} -> {r['n_end']}", r["steps"],
                         r["exponent"], r["exponent_5_50"], r["msd_20"], f"{r['wall']:.0f}"))
            res[f"{name}_seed{seed}"] = r["exponent"]
    title = (f"6. Figure 1: late-time MSD exponent, {cells} cells, {pr['T']:g} time units (Heun, "
             f"dt 0.005); divisions ({', '.join(QUICK_FIG1)}) stop at t = {pr['t_stop']:g}; time "
             f"origins from t = {pr['origin_from']:g}; exponent fitted over lags [1/D_r, 10/D_r] = 2-20 "
             "and 5-50 (epitool MSD, drift removed, unwrapped centroid tracks)")
    return _t(title, ["scene", "seed", "cells (start -> t_stop -> end)", "steps",
                      "exponent, lags 2-20", "exponent, lags 5-50", "MSD at lag 20", ("wall s", "s")],
              rows), res


def run(quick: bool = False, out: Path | None = None) -> dict:
    tables, res = [], {}
    for name, fn in (("kernels", kernel_costs), ("stepper", stepper_costs),
                     ("ode", ode_accuracy), ("polarity", polarity)) + \
            ((("quasistatic", quasistatic), ("growth", growth), ("figure1", figure1))):
        if quick and name in ("growth", "figure1", "quasistatic") and _QUICK_SKIP:
            continue
        t0 = time.perf_counter()
        made, r = fn(quick)
        tables += made if isinstance(made, list) else [made]
        res[name] = r
        print(f"({name}: {time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_effects.json").write_text(json.dumps(res, indent=1, default=float))
    return report({**res, "intro": machine_md(), "tables": tables}, out, "bench_effects")


#: --quick must finish in < 30 s: the simulation tables (4-6) run only without --quick
_QUICK_SKIP = True

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--only", nargs="*", help="run only these tables (kernels, stepper, ode, "
                    "polarity, quasistatic, growth, figure1)")
    a = ap.parse_args()
    if a.only:
        for n in a.only:
            fn = {"kernels": kernel_costs, "stepper": stepper_costs, "ode": ode_accuracy,
                  "polarity": polarity, "quasistatic": quasistatic, "growth": growth,
                  "figure1": figure1}[n]
            made = fn(a.quick)[0]
            print(render_markdown({"tables": made if isinstance(made, list) else [made]}))
    else:
        run(a.quick, a.out)
