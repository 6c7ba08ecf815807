"""The paper's Figure 4 (b-d) and SI Figs. T7-T8: ground states of the vertex model with
MCFL-I, from :mod:`epimodel.theory` and quasistatic simulations (``epitool figure 4``).

Panels written into ``out``:

* ``T7_phase_diagram.png``: the five regions of SI Fig. T7 in (n, Ahat) from the SI's
  moduli, with the ``n_J`` (= ``n_lo``) and ``n_R`` lines, the G = 0, M = 0, B = 0 lines and
  their markers (largest Ahat of each line in the crystalline region); a second panel
  classifies with the simulator's stress stiffness ``B_mech`` (docs/theory.md).
* ``T8_moduli.png``: G, B, M (and B_mech, M_mech dashed) of the hexagonal crystal against
  n for a few Ahat, with the moduli measured on the simulator's energy
  (:func:`epimodel.theory.simulated_moduli`) as markers.
* ``fig4b_pressure.png``: pressure fluctuations of the relaxed tissues against n for each
  Ahat (hexagonal initial condition), the lines ``n_J`` and ``n_R`` marked.
* ``fig4c_classes.png``: each simulated ground state classified floppy or rigid by its
  perimeter energy (open markers: hexagonal IC; filled: Voronoi IC; crosses: runs that
  failed -- a cell collapsed), over the theory's ``n_J`` (the paper's line) and ``n_R``.
* ``fig4d_G_at_nJ.png``: S44 at ``n_J(Ahat)`` against Ahat and ``Ahat*``.

Simulations (one :func:`epimodel.sweep`, density x Ahat x initial condition): the paper's
quasistatic protocol -- no motility, no division, MCFL-I with ``tau_A = tau_P = 1`` (A0, P0
follow the constitutive relations), relaxed for ``steps`` steps of 0.01. A state is
*rigid* when its mean perimeter energy per cell ``Gamma/2 (P - P0)^2`` over the last frame
exceeds :data:`RIGID_PERIMETER_ENERGY` (floppy networks reach ``P = P0`` in every cell;
measured 1e-27 .. 6e-6 floppy, 1e-2 .. 5e-2 rigid), not by the pressure fluctuation: a
rigid crystal without topological defects relaxes to identical hexagons and its pressure
fluctuation decays to zero as well (docs/theory.md). ``sweep`` has no perimeter-energy
summary, so it is computed here from each point's last recorded frame.

Tables: ``ground_states.parquet`` (one row per simulated point, with the theory's
prediction), ``phase_diagram.parquet`` (the theory grid, long form), ``moduli.parquet``
(T8 curves), ``simulated_moduli.parquet``; ``figure.json`` records the run.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .. import theory as th

#: perimeter energy per cell above which a relaxed state is rigid (floppy: P = P0)
RIGID_PERIMETER_ENERGY = 1e-4

#: run sizes: quick (the tests) and full
SIZES = {
    True: {"cells": 36, "steps": 6000, "voronoi_cells": 36, "Ahat": [0.9, 1.1],
           "density": [0.75, 1.23, 1.6], "moduli_points": [(1.23, 0.9), (2.0, 1.1)]},
    False: {"cells": 100, "steps": 20000, "voronoi_cells": 100,
            "Ahat": [0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.5],
            "density": [round(0.5 + 0.1 * i, 2) for i in range(21)],
            "moduli_points": [(n, h) for h in (0.9, 1.1, 1.5) for n in (0.8, 1.0, 1.2, 1.5, 2.0, 2.5, 3.0)]},
}
T8_AHAT = (0.7, 0.9, 1.1, 1.5)

SCENE = """# epitool figure 4: quasistatic MCFL-I ground state (no motility, no division)
[tissue]
cells = {cells}
density = 1.0
initial = "hexagonal"
noise = 0.15
seed = 16

[mechanics]
K = 1.2
Gamma = 0.38

[effects.mcfl1]
Ahat = 0.9
tau_A = 1.0
tau_P = 1.0

[run]
steps = {steps}
dt = 0.01
seed = 16

[record]
every = {every}
chunk = 20
polygons = false
"""


def _ground_states(out: Path, size: dict, scheduler, workers) -> pd.DataFrame:
    import epimodel as em

    scene = out / "fig4_scene.toml"
    scene.write_text(SCENE.format(cells=size["cells"], steps=size["steps"],
                                  every=max(1, size["steps"] // 10)))
    grid = {"tissue.density": size["density"], "effects.mcfl1.Ahat": size["Ahat"],
            "tissue.initial": ["hexagonal", "voronoi"]}
    table = em.sweep(scene, grid, out=out / "sweep", scheduler=scheduler, workers=workers,
                     summaries=["pressure_fluctuation", "mean_shape_index", "final_n_cells"],
                     progress=False)
    rows = []
    for d in table.to_dict("records"):
        n, h, ic = float(d["tissue.density"]), float(d["effects.mcfl1.Ahat"]), str(d["tissue.initial"])
        row = {"density": n, "Ahat": h, "initial": ic, "status": d["status"],
               "error": d["error"], "pressure_fluctuation": d["pressure_fluctuation"],
               "mean_shape_index": d["mean_shape_index"], "wall_seconds": d["wall_seconds"]}
        pe = area_cv = float("nan")
        if d["status"] == "done":
            c = em.Trajectory(out / "sweep" / d["path"]).cells
            last = c[c.frame == c.frame.max()]
            pe = float((0.5 * 0.38 * (last.perimeter - last.P0) ** 2).mean())
            area_cv = float(last.area.std() / last.area.mean())
        row.update(perimeter_energy=pe, area_cv=area_cv)
        rows.append(row)
    gs = pd.DataFrame(rows)
    gs["state"] = np.where(gs.status != "done", "failed",
                           np.where(gs.perimeter_energy > RIGID_PERIMETER_ENERGY, "rigid", "floppy"))
    gs["n_J"] = th.jamming_density(gs.Ahat.to_numpy())
    gs["n_R"] = th.rigidity_density(gs.Ahat.to_numpy())
    nR = gs.n_R.fillna(0.0)  # NaN: rigid at every density
    gs["theory_n_R"] = np.where(gs.density > nR, "rigid", "floppy")
    gs["theory_n_J"] = np.where(gs.density > gs.n_J, "rigid", "floppy")
    m = th.hexagon_moduli(gs.density.to_numpy(), gs.Ahat.to_numpy())
    gs["M_mech"] = m.M_mech
    gs["region_T7"] = th.classify(gs.density.to_numpy(), gs.Ahat.to_numpy())
    gs["region_mech"] = th.classify(gs.density.to_numpy(), gs.Ahat.to_numpy(), bulk="B_mech")
    return gs


def run(out, *, quick: bool = False, scheduler=None, workers=None) -> dict:
    """Regenerate Figure 4 (b-d) and SI T7-T8 into ``out`` (module docstring).

    Parameters
    ----------
    out : path
        Output folder (created).
    quick : bool
        The small version (2 Ahat x 3 densities x 2 initial conditions, 36 cells, 6,000
        steps; 2 simulated-moduli points).
    scheduler, workers
        Where the sweep runs (:func:`epimodel.sweep`).

    Returns
    -------
    dict
        Summary figures: ``Ahat_star``, the markers, ``n_J``/``n_R`` per Ahat, how many
        simulated states agree with the ``n_R`` and with the ``n_J`` prediction, the worst
        relative difference of the simulated moduli from the theory, the files, seconds.
    """
    from epitool import plots

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    size = SIZES[bool(quick)]

    # theory: T7 grid, markers, Ahat*, T8 curves
    n_grid = np.geomspace(0.3, 5.0, 240 if quick else 600)
    a_grid = np.geomspace(0.4, 6.0, 120 if quick else 400)
    pdg = th.phase_diagram(n_grid, a_grid)
    pdm = th.phase_diagram(n_grid, a_grid, bulk="B_mech", markers=False)
    N, H = np.meshgrid(pdg["density"], pdg["Ahat"])
    pd.DataFrame({"density": N.ravel(), "Ahat": H.ravel(), "region": pdg["region"].ravel(),
                  "region_mech": pdm["region"].ravel(),
                  **{k: pdg[k].ravel() for k in th.MODULI}}).to_parquet(out / "phase_diagram.parquet")
    n8 = np.linspace(0.4, 4.0, 400)
    mod = pd.concat([pd.DataFrame({"Ahat": h, "density": n8, "n_J": float(th.jamming_density(h)),
                                   **{k: v for k, v in th.hexagon_moduli(n8, h)._asdict().items()}})
                     for h in T8_AHAT], ignore_index=True)
    mod.to_parquet(out / "moduli.parquet")
    sims = []
    for n, h in size["moduli_points"]:
        s = th.simulated_moduli(n, h, cells=16)
        m = th.hexagon_moduli(n, h)
        sims.append({"density": n, "Ahat": h, **s, "G_theory": float(m.G), "B_theory": float(m.B),
                     "B_mech_theory": float(m.B_mech)})
    sims = pd.DataFrame(sims)
    sims.to_parquet(out / "simulated_moduli.parquet")
    a_star = pdg["Ahat_star"]
    ah_d = np.linspace(0.6, 1.6, 201)
    g_nj = th.hexagon_moduli(th.jamming_density(ah_d), ah_d).G
    pd.DataFrame({"Ahat": ah_d, "n_J": th.jamming_density(ah_d), "G_at_n_J": g_nj}).to_parquet(
        out / "G_at_nJ.parquet")

    # simulations
    t_sim = time.perf_counter()
    gs = _ground_states(out, size, scheduler, workers)
    t_sim = time.perf_counter() - t_sim
    gs.to_parquet(out / "ground_states.parquet")

    # panels
    files = {}
    ax = plots.theory_phase_diagram(pdg, title="SI T7: regions from S44 and the SI's B")
    files["T7"] = plots.save(ax, out / "T7_phase_diagram.png")
    ax = plots.theory_phase_diagram(pdm, title="T7 with the simulator's stress stiffness B_mech")
    files["T7_mech"] = plots.save(ax, out / "T7_phase_diagram_mech.png")
    ax = plots.theory_moduli(mod, sims)
    files["T8"] = plots.save(ax, out / "T8_moduli.png")
    ax = plots.ground_state_pressure(gs)
    files["4b"] = plots.save(ax, out / "fig4b_pressure.png")
    ax = plots.ground_state_classes(gs, pdg)
    files["4c"] = plots.save(ax, out / "fig4c_classes.png")
    ax = plots.shear_modulus_at_nj(ah_d, g_nj, a_star)
    files["4d"] = plots.save(ax, out / "fig4d_G_at_nJ.png")

    done = gs[gs.status == "done"]
    agree_R = int((done.state == done.theory_n_R).sum())
    agree_J = int((done.state == done.theory_n_J).sum())
    pos = sims[sims.G_theory > 0]
    worst = {
        "G_affine_vs_S44": float((sims.G_affine / sims.G_theory - 1).abs().max()),
        "G_relaxed_vs_2/3_S44": float((pos.G_relaxed / (2 / 3 * pos.G_theory) - 1).abs().max())
        if len(pos) else float("nan"),
        "B_vs_SI": float((sims.B / sims.B_theory - 1).abs().max()),
        "B_mech": float((sims.B_mech / sims.B_mech_theory - 1).abs().max())}
    uh = sorted(set(size["Ahat"]))
    summary = {
        "Ahat_star": a_star,
        "marker_G": list(pdg["markers"]["G"]), "marker_M": list(pdg["markers"]["M"]),
        "marker_B": list(pdg["markers"]["B"]),
        "n_J": {h: float(th.jamming_density(h)) for h in uh},
        "n_R": {h: float(th.rigidity_density(h)) for h in uh},
        "points": int(len(gs)), "points_done": int(len(done)),
        "points_failed": int((gs.status != "done").sum()),
        "agree_n_R": agree_R, "agree_n_J": agree_J,
        "simulated_moduli_worst_relative": worst,
        "files": {k: str(Path(v).name) for k, v in files.items()},
        "simulation_seconds": round(t_sim, 2),
        "seconds": round(time.perf_counter() - t0, 2),
        "quick": bool(quick), "cells": size["cells"], "steps": size["steps"],
    }
    (out / "figure.json").write_text(json.dumps(
        {"figure": 4, **summary, "protocol": {"threshold_perimeter_energy": RIGID_PERIMETER_ENERGY,
                                             "grid": {"density": size["density"], "Ahat": size["Ahat"],
                                                      "initial": ["hexagonal", "voronoi"]}}},
        indent=1, default=float) + "\n")
    return summary
