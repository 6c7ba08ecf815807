"""Theory of the hexagonal MCFL-I ground state (epimodel.theory): accuracy against time of
its knobs.

    python benchmarks/bench_theory.py [--quick] [--out DIR]

Tables
------
1. Strain step ``h`` of the central differences of :func:`epimodel.theory.simulated_moduli`
   (16-cell honeycomb): the worst relative error of the affine G, the relaxed G (vs 2/3 S44),
   B and B_mech against the closed form over three states with G > 0 (one with B < 0),
   and the time per state. Truncation falls as h^2, rounding grows as 1e-16 / h^2.
2. Mesh size (cells) at h = 1e-3: the error does not depend on it (the honeycomb is
   periodic with one cell per primitive cell), the time does.
3. Root bracketing grid of :func:`epimodel.theory.zero_densities` (``points``): the
   worst relative error of the roots of G, B, M, B_mech, M_mech against SymPy's 40-digit
   roots (tests/reference/theory_sympy.json) and how many roots were found, vs time.
4. Relaxation length of the quasistatic simulations of ``epitool figure 4`` (36-cell
   hexagonal IC, the quick grid): how many of the 6 states are classified as ``n_R``
   predicts, the gap between the largest floppy and the smallest rigid perimeter energy,
   and the time per state.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

try:  # as the package module epitool.benchmarks.bench_theory
    from .common import Column, Table, machine_md, report
except ImportError:  # as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import Column, Table, machine_md, report  # noqa: E402

#: states with G > 0 (relaxed modulus defined): (density, Ahat); (2.0, 1.1) has B < 0
STATES = [(2.0, 0.9), (2.0, 1.1), (1.0, 1.5)]


def _ref_roots():
    here = Path(__file__).resolve().parent
    for p in (here.parent / "tests" / "reference" / "theory_sympy.json",):
        if p.exists():
            return json.loads(p.read_text())["roots"]
    return None


def _errors(th, cells, h):
    worst = {"G_affine": 0.0, "G_relaxed": 0.0, "B": 0.0, "B_mech": 0.0}
    t0 = time.perf_counter()
    for n, a in STATES:
        s = th.simulated_moduli(n, a, cells=cells, h=h)
        m = th.hexagon_moduli(n, a)
        ref = {"G_affine": float(m.G), "G_relaxed": 2 / 3 * float(m.G), "B": float(m.B),
               "B_mech": float(m.B_mech)}
        for k in worst:
            worst[k] = max(worst[k], abs(s[k] - ref[k]) / max(abs(ref[k]), 1.0))
    return worst, (time.perf_counter() - t0) / len(STATES)


def strain_step(th, quick):
    hs = (1e-2, 1e-3, 1e-4) if quick else (3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5)
    rows = []
    for h in hs:
        w, t = _errors(th, 16, h)
        rows.append([f"h = {h:g}", w["G_affine"], w["G_relaxed"], w["B"], w["B_mech"], t])
    cols = ["strain step", Column("G affine rel. err"), Column("G relaxed rel. err"),
            Column("B rel. err"), Column("B_mech rel. err"), Column("time per state (s)", "s")]
    return Table("1. Strain step of the central differences (16 cells; worst over 3 states)",
                 cols, rows, kind="accuracy_vs_time", time="time per state (s)",
                 accuracy=["G affine rel. err", "B rel. err", "G relaxed rel. err"],
                 labels=["strain step"],
                 notes="Relative to max(|closed form|, 1). Default h = 1e-4 (tests: tolerance 1e-6 relative).")


def mesh_size(th, quick):
    sizes = (4, 16) if quick else (4, 16, 64, 256)
    rows = []
    for c in sizes:
        w, t = _errors(th, c, 1e-4)
        rows.append([f"{c} cells", c, w["G_affine"], w["G_relaxed"], w["B"], t])
    return Table("2. Mesh size at h = 1e-4 (worst over 3 states)",
                 ["mesh", "cells", Column("G affine rel. err"), Column("G relaxed rel. err"),
                  Column("B rel. err"), Column("time per state (s)", "s")], rows,
                 kind="accuracy_vs_time", time="time per state (s)",
                 accuracy=["G affine rel. err", "G relaxed rel. err"], labels=["mesh"])


def root_grid(th, quick):
    ref = _ref_roots()
    if ref is None:
        return None
    rows = []
    for pts in ((200, 4000) if quick else (100, 200, 500, 1000, 4000, 20000)):
        t0 = time.perf_counter()
        worst, found = 0.0, 0
        for r in ref:
            got = th.zero_densities(r["modulus"], r["Ahat"], points=pts)
            if got.size:
                e = float(np.min(np.abs(got - r["n"]))) / r["n"]
                if e < 1e-6:
                    found += 1
                    worst = max(worst, e)
        t = (time.perf_counter() - t0) / len(ref)
        rows.append([f"{pts} points", pts, found, len(ref), worst, t])
    return Table("3. Root bracketing grid of zero_densities vs SymPy's 40-digit roots",
                 ["grid", "points", "roots found", "roots (SymPy)", Column("worst rel. err"),
                  Column("time per call (s)", "s")], rows, kind="accuracy_vs_time",
                 time="time per call (s)", accuracy=["worst rel. err"], labels=["grid"],
                 notes="A root is found when within 1e-6 of SymPy's; two roots closer than a grid "
                       "step would be missed (none at 4000, the default).")


def relaxation(quick):
    import epimodel as em
    import epimodel.theory as th
    from epimodel.figures.fig4 import RIGID_PERIMETER_ENERGY, SCENE

    pts = [(n, a) for a in (0.9, 1.1) for n in (0.75, 1.23, 1.6)]
    rows = []
    for steps in ((2000, 6000) if quick else (1000, 2000, 6000, 20000)):
        base = em.Scene.from_dict(__import__("tomllib").loads(
            SCENE.format(cells=36, steps=steps, every=steps)))
        agree, pf, pr = 0, [], []
        t0 = time.perf_counter()
        for n, a in pts:
            sc = base.with_overrides(f"tissue.density={n}", f"effects.mcfl1.Ahat={a}")
            c = em.simulate(sc).cells
            last = c[c.frame == c.frame.max()]
            pe = float((0.5 * 0.38 * (last.perimeter - last.P0) ** 2).mean())
            state = "rigid" if pe > RIGID_PERIMETER_ENERGY else "floppy"
            want = "rigid" if n > float(th.rigidity_density(a)) else "floppy"
            agree += state == want
            (pr if want == "rigid" else pf).append(pe)
        t = (time.perf_counter() - t0) / len(pts)
        rows.append([f"{steps} steps", steps, agree, len(pts), max(pf), min(pr), t])
    return Table("4. Relaxation length of the quasistatic runs (36 cells, hex IC, quick grid of figure 4)",
                 ["run", "steps", "as n_R predicts", "states", Column("max floppy perimeter energy"),
                  Column("min rigid perimeter energy"), Column("time per state (s)", "s")], rows,
                 kind="accuracy_vs_time", time="time per state (s)",
                 accuracy=["max floppy perimeter energy"], labels=["run"],
                 notes=f"Rigid when the perimeter energy per cell exceeds {RIGID_PERIMETER_ENERGY:g}.")


def run(quick: bool = False, out: Path | None = None) -> dict:
    import epimodel.theory as th

    th.simulated_moduli(2.0, 1.1, cells=4, relax=False)  # compile / load the kernels
    tables = [strain_step(th, quick), mesh_size(th, quick)]
    rg = root_grid(th, quick)
    if rg is not None:
        tables.append(rg)
    tables.append(relaxation(quick))
    result = {"title": "Theory of the hexagonal ground state (epimodel.theory)", "intro": machine_md(),
              "tables": tables,
              "outro": "Reproduce: `python benchmarks/bench_theory.py` (`--quick`: fewer settings)."}
    return report(result, out, "bench_theory")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.quick, a.out)
