"""The paper's Figure 4 (b-e) and SI Figs. T7-T9: ground states of the vertex model with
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
* ``fig4e_mcfl2.png``: Ahat = 0.9 with MCFL-II against MCFL-I alone in the density range
  above ``n_J``: mean shape index, mean asphericity, shape-index spread and pressure
  fluctuation (protocol :data:`FIG4E`), with the uniform MCFL-II steady state of
  :func:`epimodel.theory.mcfl2_steady_state`.
* ``T9_motility.png``: pressure fluctuation against n with motility coupled to MCFL-I
  (``effects.motility_mcfl1``, speed ``2 v0 (1 - p_b)``) for several v0 and Ahat
  (protocol :data:`T9`).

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
prediction), ``fig4e_mcfl2.parquet``, ``T9_motility.parquet`` (one row per point), ``phase_diagram.parquet`` (the theory grid, long form), ``moduli.parquet``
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
#: the panel groups of :func:`run`
PANELS = ("main", "4e", "T9")

#: Figure 4e protocol, fixed before the runs were looked at. Hexagonal IC (noise 0.15,
#: tissue.seed as listed), Ahat = 0.9 (< Ahat*), no motility, no division, MCFL-I + MCFL-II
#: with the paper's parameters (SI V: alpha = 2.25, beta = 2.88, tau_D = tau_A = tau_P =
#: 120; Brusselator a, b, c, D0 of epimodel.feedback.Mcfl2), Euler dt = 0.01, for
#: ``steps``; ``alpha = 0`` is MCFL-I alone with the same time constants (ERK decoupled from
#: the mechanics: the same run bit for bit as without [effects.mcfl2]). tau_A = tau_P = 1
#: (the MCFL-I protocol of 4b) and 10 crush a cell within 5 and 80 time units at n = 1.2-1.5
#: (the ERK swings of the random initial phases drive A0 below the cell area), so the
#: paper's 120 is used. Measured over the frames with t >= t_end / 2 (frame averages):
#: mean shape index <P/sqrt(A)>, mean asphericity <kappa> (SI S57), the spread of the shape
#: index over cells (std), the pressure fluctuation (std of the cell pressure over cells);
#: in the last frame: area CV, mean A0, perimeter energy per cell.
FIG4E = {
    True: {"cells": 36, "steps": 40000, "Ahat": 0.9, "density": [1.2],
           "alpha": [0.0, 2.25], "seeds": [16]},
    False: {"cells": 100, "steps": 120000, "Ahat": 0.9,
            "density": [round(1.0 + 0.05 * i, 2) for i in range(13)],
            "alpha": [0.0, 2.25], "seeds": [16, 17]},
}
#: SI T9 protocol, fixed before the runs were looked at: the quasistatic MCFL-I scene of 4b
#: (hexagonal IC, noise 0.15, tau_A = tau_P = 1, the same cells and steps as 4b) plus
#: ``[effects.motility_mcfl1]`` (speed 2 v0 (1 - p_b(A)), the paper's motility, Dr = 0.5);
#: v0 = 0 is the 4b run bit for bit. Measured: the pressure fluctuation of the sweep
#: (frame average over t >= t_end / 2) and the mean shape index. One sweep per Ahat (the
#: motility inherits mcfl1's Ahat; a swept mcfl1.Ahat would conflict with the inherited
#: value when the sweep re-validates the scene).
T9 = {
    True: {"density": [0.75, 1.23], "Ahat": [0.9], "v0": [0.0, 0.03, 0.1], "Dr": 0.5},
    False: {"density": [round(0.6 + 0.2 * i, 2) for i in range(10)], "Ahat": [0.9, 1.1, 1.5],
            "v0": [0.0, 0.03, 0.1, 0.3], "Dr": 0.5},
}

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


MCFL2_SCENE = """
[effects.mcfl2]
alpha = 2.25
beta = 2.88
tau_D = 120.0
"""

MOTILITY_SCENE = """
[effects.motility_mcfl1]
v0 = 0.1
Dr = {Dr}
"""


def _scene_text(cells, steps, every, Ahat=0.9, tau=1.0, extra=""):
    text = SCENE.format(cells=cells, steps=steps, every=every)
    text = text.replace("Ahat = 0.9", f"Ahat = {Ahat!r}")
    text = text.replace("tau_A = 1.0\ntau_P = 1.0", f"tau_A = {tau!r}\ntau_P = {tau!r}")
    # the effect tables go after [effects.mcfl1] (mcfl2 must follow it), before [run]
    return text.replace("\n[run]", extra + "\n[run]")


def window_stats(traj) -> dict:
    """The 4e/T9 measurements of one finished run (:data:`FIG4E`): frame averages over
    ``t >= t_end / 2`` of the mean asphericity, the spread (std over cells) of the shape
    index and the pressure fluctuation recomputed from the cells table; last-frame area
    CV, mean A0, mean P0 and perimeter energy per cell."""
    c = traj.cells
    fr = traj.frames
    t_end = float(fr.time.iloc[-1])
    late = set(fr.frame[fr.time >= t_end / 2].tolist())
    w = c[c.frame.isin(late)]
    g = w.groupby("frame")
    last = c[c.frame == c.frame.max()]
    return {"asphericity": float(g.asphericity.mean().mean()),
            "shape_index_std": float(g.shape_index.std(ddof=0).mean()),
            "pressure_std_cells": float(g.pressure.std(ddof=0).mean()),
            "window_frames": int(len(late)), "t_end": t_end,
            "area_cv": float(last.area.std(ddof=0) / last.area.mean()),
            "A0_mean": float(last.A0.mean()), "P0_mean": float(last.P0.mean()),
            "perimeter_energy": float((0.5 * 0.38 * (last.perimeter - last.P0) ** 2).mean())}


def _fig4e(out: Path, quick: bool, scheduler, workers) -> pd.DataFrame:
    import epimodel as em

    p = FIG4E[bool(quick)]
    scene = out / "fig4e_scene.toml"
    scene.write_text(_scene_text(p["cells"], p["steps"], max(1, p["steps"] // 20), p["Ahat"],
                                 tau=120.0, extra=MCFL2_SCENE))
    grid = {"tissue.density": p["density"], "effects.mcfl2.alpha": p["alpha"],
            "tissue.seed": p["seeds"]}
    table = em.sweep(scene, grid, out=out / "sweep_4e", scheduler=scheduler, workers=workers,
                     summaries=["pressure_fluctuation", "mean_shape_index", "final_n_cells"],
                     progress=False)
    rows = []
    for d in table.to_dict("records"):
        row = {"density": float(d["tissue.density"]), "alpha": float(d["effects.mcfl2.alpha"]),
               "seed": int(d["tissue.seed"]), "Ahat": p["Ahat"], "status": d["status"],
               "error": d["error"], "pressure_fluctuation": d["pressure_fluctuation"],
               "mean_shape_index": d["mean_shape_index"], "wall_seconds": d["wall_seconds"],
               "path": d["path"]}
        if d["status"] == "done":
            row.update(window_stats(em.Trajectory(out / "sweep_4e" / d["path"])))
        rows.append(row)
    e = pd.DataFrame(rows)
    e["feedback"] = np.where(e.alpha > 0, "MCFL-I + II", "MCFL-I")
    st = th.mcfl2_steady_state(e.density.to_numpy(), p["Ahat"])
    e["theory_A0_II"], e["theory_q0_II"], e["theory_qA_II"] = st.A0, st.q0, st.q_A
    return e


def _t9(out: Path, quick: bool, scheduler, workers) -> pd.DataFrame:
    import epimodel as em

    p, size = T9[bool(quick)], SIZES[bool(quick)]
    parts = []
    for h in p["Ahat"]:
        scene = out / f"T9_scene_Ahat_{h:g}.toml"
        scene.write_text(_scene_text(size["cells"], size["steps"], max(1, size["steps"] // 10), h,
                                     extra=MOTILITY_SCENE.format(Dr=p["Dr"])))
        folder = out / "sweep_T9" / f"Ahat_{h:g}"
        t = em.sweep(scene, {"tissue.density": p["density"], "effects.motility_mcfl1.v0": p["v0"]},
                     out=folder, scheduler=scheduler, workers=workers,
                     summaries=["pressure_fluctuation", "mean_shape_index", "final_n_cells",
                                "t1_rate"], progress=False)
        parts.append(pd.DataFrame({
            "density": t["tissue.density"].astype(float), "Ahat": h,
            "v0": t["effects.motility_mcfl1.v0"].astype(float), "status": t["status"],
            "error": t["error"], "pressure_fluctuation": t["pressure_fluctuation"],
            "mean_shape_index": t["mean_shape_index"], "t1_rate": t["t1_rate"],
            "wall_seconds": t["wall_seconds"],
            "path": [str(Path("sweep_T9") / f"Ahat_{h:g}" / x) for x in t["path"]]}))
    m = pd.concat(parts, ignore_index=True)
    m["n_J"] = th.jamming_density(m.Ahat.to_numpy())
    m["n_R"] = th.rigidity_density(m.Ahat.to_numpy())
    return m


def _plot_4e(e: pd.DataFrame, path: Path):
    from epitool import plots

    fig, ax = plots.figure((11.0, 3.3), 1, 4)
    h = float(e.Ahat.iloc[0])
    nJ, nR = float(th.jamming_density(h)), float(th.rigidity_density(h))
    nJ2 = th.mcfl2_crossings(h, "q0")
    nR2 = th.mcfl2_crossings(h, "q_A")
    d = e[e.status == "done"]
    cols = {"MCFL-I": "#2b7bba", "MCFL-I + II": "#b2182b"}
    for k, (col, lab) in enumerate((("mean_shape_index", "mean shape index <P/sqrt(A)>"),
                                    ("asphericity", "mean asphericity <kappa>"),
                                    ("shape_index_std", "shape-index spread over cells"),
                                    ("pressure_fluctuation", "pressure fluctuation"))):
        a = ax[k]
        for fb, g in d.groupby("feedback"):
            m = g.groupby("density")[col].agg(["mean", "min", "max"]).reset_index()
            a.plot(m.density, m["mean"], "o-", ms=3.5, color=cols[fb], label=fb)
            if len(g) > len(m):
                a.fill_between(m.density, m["min"], m["max"], color=cols[fb], alpha=0.2, lw=0)
        for x, ls in ((nJ, "-"), (nR, "--")):
            a.axvline(x, color="k", ls=ls, lw=0.8)
        for x in nJ2:
            a.axvline(x, color="#b2182b", ls="-", lw=0.8)
        for x in nR2:
            a.axvline(x, color="#b2182b", ls=":", lw=0.8)
        if col == "pressure_fluctuation":
            a.set_yscale("log")
        a.set_xlabel("cell density n")
        a.set_title(lab, fontsize=8.5)
    f = e[e.status != "done"]
    if len(f):
        ax[3].plot(f.density, np.full(len(f), d.pressure_fluctuation.min()), "kx", ms=6,
                   label="failed run")
        ax[3].legend(fontsize=7, loc="lower left")
    ax[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"Fig. 4e: Ahat = {h:g}, hexagonal IC. Black: n_J (-), n_R (--) of MCFL-I; red: "
                 "the uniform MCFL-II steady state's q0 = 3.722 (-) and P0/sqrt(A) = 3.7224 (:)",
                 fontsize=8)
    return plots.save(ax, path)


def _plot_t9(m: pd.DataFrame, path: Path):
    from epitool import plots

    hs = sorted(m.Ahat.unique())
    fig, ax = plots.figure((3.6 * len(hs) + 0.6, 3.4), 1, len(hs), squeeze=False)
    ax = ax[0]
    d = m[m.status == "done"]
    floor = 1e-12
    for a, h in zip(ax, hs):
        for v0, g in d[d.Ahat == h].groupby("v0"):
            g = g.sort_values("density")
            a.plot(g.density, np.maximum(g.pressure_fluctuation, floor), "o-", ms=3.5,
                   label=f"v0 = {v0:g}")
        f = m[(m.Ahat == h) & (m.status != "done")]
        if len(f):
            a.plot(f.density, np.full(len(f), floor * 10), "kx", ms=6, label="failed")
        a.axvline(float(th.jamming_density(h)), color="k", lw=0.8)
        nR = float(th.rigidity_density(h))
        if np.isfinite(nR):
            a.axvline(nR, color="k", ls="--", lw=0.8)
        a.set_yscale("log")
        a.set_xlabel("cell density n")
        a.set_title(f"Ahat = {h:g} (n_J -, n_R --)", fontsize=9)
    ax[0].set_ylabel("pressure fluctuation")
    ax[-1].legend(fontsize=7, title="motility_mcfl1", title_fontsize=7)
    return plots.save(ax, path)


def _main_panels(out: Path, quick: bool, scheduler, workers, files: dict):
    """T7, T8 and Figure 4b-d (the theory tables, the simulated moduli, the ground-state
    sweep); adds the PNGs to ``files``; returns (summary, protocol)."""
    from epitool import plots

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
        "simulation_seconds": round(t_sim, 2),
    }
    protocol = {"threshold_perimeter_energy": RIGID_PERIMETER_ENERGY,
                "grid": {"density": size["density"], "Ahat": size["Ahat"],
                         "initial": ["hexagonal", "voronoi"]}}
    return summary, protocol


def _summary_4e(e: pd.DataFrame) -> dict:
    """Per (density, feedback): the seed means of the window measurements, as nested dicts
    ``{"MCFL-I": {n: value}, ...}`` for the record."""
    d = e[e.status == "done"]
    out = {"points_4e": int(len(e)), "points_4e_failed": int((e.status != "done").sum())}
    for col in ("pressure_fluctuation", "mean_shape_index", "asphericity", "shape_index_std"):
        out[f"4e_{col}"] = {fb: {float(n): float(v) for n, v in g.groupby("density")[col].mean().items()}
                            for fb, g in d.groupby("feedback")}
    h = float(e.Ahat.iloc[0])
    out["4e_n_J_II"] = [float(x) for x in th.mcfl2_crossings(h, "q0")]
    out["4e_n_R_II"] = [float(x) for x in th.mcfl2_crossings(h, "q_A")]
    return out


def _summary_t9(m: pd.DataFrame) -> dict:
    d = m[m.status == "done"]
    pf = {f"{h:g}": {f"{v:g}": {float(n): float(x) for n, x in zip(g.density, g.pressure_fluctuation)}
                     for v, g in gh.groupby("v0")} for h, gh in d.groupby("Ahat")}
    return {"points_T9": int(len(m)), "points_T9_failed": int((m.status != "done").sum()),
            "T9_pressure_fluctuation": pf}


def run(out, *, quick: bool = False, scheduler=None, workers=None, panels=None) -> dict:

    """Regenerate Figure 4 (b-d) and SI T7-T8 into ``out`` (module docstring).

    Parameters
    ----------
    out : path
        Output folder (created).
    quick : bool
        The small version (2 Ahat x 3 densities x 2 initial conditions, 36 cells, 6,000
        steps; 2 simulated-moduli points; 4e: 2 points of 40,000 steps; T9: 6 points of
        6,000 steps).
    scheduler, workers
        Where the sweep runs (:func:`epimodel.sweep`).
    panels : collection of str, optional
        Only these of ``"main"`` (T7, T8, 4b-d), ``"4e"``, ``"T9"``; default all (the
        CLI). For re-running one panel's sweep at full size.

    Returns
    -------
    dict
        Summary figures: ``Ahat_star``, the markers, ``n_J``/``n_R`` per Ahat, how many
        simulated states agree with the ``n_R`` and with the ``n_J`` prediction, the worst
        relative difference of the simulated moduli from the theory, the files, seconds.
    """
    from epitool.errors import InputError

    panels = set(PANELS if panels is None else panels)
    if panels - set(PANELS) or not panels:
        raise InputError(f"panels {sorted(panels)}: choose from {', '.join(PANELS)}")
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files, summary, protocol = {}, {}, {}
    if "main" in panels:
        s, protocol["main"] = _main_panels(out, quick, scheduler, workers, files)
        summary.update(s)
    if "4e" in panels:
        t = time.perf_counter()
        e = _fig4e(out, quick, scheduler, workers)
        e.to_parquet(out / "fig4e_mcfl2.parquet")
        files["4e"] = _plot_4e(e, out / "fig4e_mcfl2.png")
        summary.update(_summary_4e(e))
        summary["seconds_4e"] = round(time.perf_counter() - t, 2)
        protocol["4e"] = FIG4E[bool(quick)]
    if "T9" in panels:
        t = time.perf_counter()
        m = _t9(out, quick, scheduler, workers)
        m.to_parquet(out / "T9_motility.parquet")
        files["T9"] = _plot_t9(m, out / "T9_motility.png")
        summary.update(_summary_t9(m))
        summary["seconds_T9"] = round(time.perf_counter() - t, 2)
        protocol["T9"] = {**T9[bool(quick)], "cells": SIZES[bool(quick)]["cells"],
                          "steps": SIZES[bool(quick)]["steps"]}
    size = SIZES[bool(quick)]
    summary.update({
        "files": {k: str(Path(v).name) for k, v in files.items()},
        "seconds": round(time.perf_counter() - t0, 2),
        "quick": bool(quick), "cells": size["cells"], "steps": size["steps"],
    })
    (out / "figure.json").write_text(json.dumps(
        {"figure": 4, **summary, "protocol": protocol}, indent=1, default=float) + "\n")
    return summary
