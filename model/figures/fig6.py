"""The paper's Figure 6 (g-l, e) and SI S51: MCFL-II oscillations of 1/A in simulated
tissues, analysed with epitool's oscillation pipeline (``epitool figure 6``).

Every number about a simulated movie comes from epitool's public functions applied to the
rendered movie, as for microscopy data: :func:`epimodel.render` (the ``inv_area`` channel:
1/A of each cell painted on its pixels, the paper's actin proxy) ->
:func:`epitool.stages.run_oscillations` (tiles, sinc detrending, Morlet wavelets, ridge,
cone of influence, LISA of the tiles) and :func:`epitool.stages.run_track` ->
:func:`epitool.oscillations.track_signals` -> :func:`epitool.oscillations.wavelet` for
per-cell signals. The simulation's own cell table (true areas, ERK ``E``, degrader ``D``)
is read only as the independent reference (rendering check, ODE periods, the ERK amplitude).

Time calibration (docs/design.md §5): 1 model time unit = 2 min; the Brusselator constants
of :class:`epimodel.feedback.Mcfl2` make an isolated cell at A = 1 (D = D0) oscillate with
period 9 time units = 18 min (the paper's Fig. 6g target). Hours: 30 units = 1 h.

Panels written into ``out``:

* ``fig6g_single.png``: per-cell 1/A (tracked, measured from the movie) and per-tile
  dominant periods at the "single-cell" densities against the period of the model's own
  ERK ODE at each cell's time-mean degrader level (the reference) and the 9-unit target.
* ``fig6_death_ode.png``: oscillation death of one cell held at a fixed area (the ODE of
  S51 at frozen A, integrated here with SciPy): E(t) at A = 1 and at compressed areas, and
  the late E amplitude against A with the Hopf area.
* ``fig6hi_density.png``: the density sweep: fraction of tiles with a significant ridge
  (AR(1), 95 %), dominant period distribution (hours), neighbour-tile phase coherence
  against a random-pair null, and the simulation's ERK amplitude (truth) against density.
* ``fig6e_power.png``: mean ridge power of the tiles against density (Fig. 6e counterpart),
  and dominant period by LISA class of the tiles (HH vs LL, Fig. 6c-d, f counterpart) at
  each density.
* ``fig6jkl_time.png``: the crowding run with division: ridge amplitude, period and power
  over time (median and quartiles, as the paper's j-l) and the cell density.

Tables: ``single_cells.parquet`` (one row per tracked cell), ``single_tiles.parquet``,
``death_ode.parquet``, ``density.parquet`` (one row per density x seed),
``density_tiles.parquet`` (per tile), ``time_course.parquet`` (ensemble dynamics of the
division run), ``lisa_periods.parquet``; ``figure.json`` records the run and the protocol.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

#: minutes per model time unit (docs/design.md §5)
MINUTES_PER_UNIT = 2.0
#: the single-cell period the Brusselator constants are calibrated to (18 min)
TARGET_PERIOD = 9.0

#: Protocol, fixed before any result was looked at -- except the integrator, changed once
#: after the first full run (2026-12-17; docs/figure6.md): explicit Euler at dt = 0.01
#: diverged in the two most compressed runs (density n = 2.0 at step 118,084 of 120,000,
#: the division run at step 92,171 of 93,000). Those runs (``heun_from``: densities >= 2.0;
#: ``heun``: the division run, which crowds to n > 2) now use Heun at dt = 0.005
#: (:func:`integration`, as the Figure 1 scenes); every other run keeps Euler at 0.01, which
#: is stable there and accurate: :func:`dt_check` gives the ERK period at n = 1 (no
#: motility, deterministic) as 8.942027 / 8.941972 / 8.941973 units for Euler 0.01 / Heun
#: 0.005 / Heun 0.0025 (relative 6e-6 and 1e-7), and at n = 2 the median degrader level
#: 0.3121 / 0.3120 / 0.3122. Not all-Heun: 4x the cost of every simulation on a shared
#: 2-core machine, for runs where Euler is already converged. ``every`` counts Euler steps
#: of 0.01 (a Heun run records every 2 x ``every`` steps: the same model times), and the
#: division check stays once per model time unit.
#:
#: Scene (all runs): hexagonal initial condition (noise 0.15), K = 1.2, Gamma = 0.38 (the
#: defaults), MCFL-I with Ahat = 1.5 (the paper's Fig. 6 value) and tau_A = tau_P = 120,
#: MCFL-II with the paper's alpha = 2.25, beta = 2.88, tau_D = 120 and the calibrated
#: Brusselator (a, b, c, D0 of epimodel.feedback.Mcfl2; init_spread 0.2: random phases),
#: self-propulsion coupled to MCFL-I (motility_mcfl1, v0 = 0.125, Dr = 0.5: the paper's
#: model), the integrator above. The first ``settle`` time units are not analysed (A0, P0 and D
#: relax with tau = 120 from the uniform initial state); the analysed window is the
#: ``window`` time units after it, rendered at ``ppu`` pixels per length unit (or the
#: next multiple of 0.25 above it at which the box has square pixels).
#:
#: ``single`` (Fig. 6g): no division, densities ``density``; frames every ``every`` steps.
#: Per-cell signals: the movie is tracked (epitool.stages.run_track, IoU), the tracked
#: cells' mean ``inv_area`` over their pixels is the signal; tracks covering the whole
#: window only. Wavelet: sinc detrending with cut-off ``T_c`` (30 units = 1 h: > 3 x the
#: expected 7-9 unit period, below the tau = 120 relaxation of A0 and D, whose slow drift
#: would otherwise dominate), periods ``periods``, dominant period = peak of the
#: time-averaged spectrum outside the cone of influence. Tiles: the same on a grid of
#: ``grid`` x ``grid`` tiles (about one cell per tile). A ridge point is significant when
#: its power exceeds the AR(1) background (alpha = lag-1 autocorrelation of the analysed
#: signal) times chi2_2(0.95)/2; band = ``band`` (around the single-cell period).
#: Reference: the limit-cycle period of the ERK ODE (Brusselator) at each cell's time-mean
#: D over the window (SciPy DOP853, mean-crossings), and the linear frequency at its fixed
#: point.
#:
#: ``density`` (Fig. 6h-i, e, c-d): no division, N = ``cells``, the densities and seeds
#: listed; frames every ``every`` steps (1.5 units = 3 min: the 7-9 unit single-cell
#: oscillation is resolved, not aliased); epitool.stages.run_oscillations on the
#: ``inv_area`` channel with the paper's settings: ``grid`` x ``grid`` tiles (20 x 20 in the
#: full run: one cell per tile), sinc detrending with the imaging duration as cut-off,
#: Morlet, ridge with parabolic refinement, cone of influence excluded from the dominant
#: period and mean power, LISA of the tiles' time-mean 1/A (rook, 999 permutations, seed 0).
#: A tile *oscillates* when at least half of its ridge points outside the cone are AR(1)
#: significant (95 %); *hour-scale* = dominant period >= 30 units (1 h). Neighbour phase
#: coherence: for each rook pair of tiles, |mean over common ridge times outside the cones
#: of exp(i (phi_i - phi_j))|, median over pairs; the null is the same for as many random
#: tile pairs (seed 0).
#:
#: ``division`` (Fig. 6j-l): the same scene plus division with the paper's Fig. 6 values
#: (r = 5e-5 per step, c_th = 25, A_th = 0.3; checked every 100 steps, the selection
#: probability 1 - exp(-rate * 1 unit) per check: the same rate, 3x cheaper than every 10)
#: from t = 0, starting at density ``n0``;
#: T2 extrusion (the default with division). Analysed as ``density`` over the window;
#: ensemble dynamics (epitool.ensemble_dynamics via run_oscillations) in windows of
#: ``time_window`` frames; early vs late = first vs last third of the window.
#:
#: ``death`` (oscillation death, single cell): the S51 ERK equations at a fixed area A
#: (A0, P0 do not feed back on M, E, D), D from D0, M, E from 1.05 x the fixed point, for
#: ``t_end`` units; late amplitude = max - min of E over the last 100 units.
PROTOCOL = {
    True: {
        "single": {"cells": 36, "density": [0.8, 1.0, 1.5], "settle": 300.0, "window": 120.0,
                   "every": 100, "ppu": 8.0, "T_c": 30.0, "periods": "3:30:120", "grid": 6,
                   "band": [4.0, 20.0], "seed": 3},
        "density": {"cells": 64, "density": [0.8, 1.0, 1.6], "seeds": [1], "settle": 60.0,
                    "window": 240.0, "every": 150, "ppu": 5.0, "grid": 8, "heun_from": 2.0},
        "division": {"cells": 64, "n0": 0.8, "seeds": [1], "settle": 30.0, "window": 240.0,
                     "every": 150, "ppu": 5.0, "grid": 8, "time_window": 20,
                     "r": 5e-5, "c_th": 25.0, "A_th": 0.3, "heun": True},
        "death": {"areas": [1.0, 0.85], "t_end": 600.0},
    },
    False: {
        "single": {"cells": 100, "density": [0.7, 0.8, 0.9, 1.0, 1.2, 1.5], "settle": 300.0,
                   "window": 300.0, "every": 50, "ppu": 8.0, "T_c": 30.0, "periods": "3:30:120",
                   "grid": 10, "band": [4.0, 20.0], "seed": 3},
        "density": {"cells": 400, "density": [0.8, 0.9, 1.0, 1.1, 1.2, 1.35, 1.5, 1.75, 2.0],
                    "seeds": [1], "settle": 300.0, "window": 900.0, "every": 150, "ppu": 5.0,
                    "grid": 20, "heun_from": 2.0},
        "division": {"cells": 400, "n0": 0.8, "seeds": [1], "settle": 30.0, "window": 900.0,
                     "every": 150, "ppu": 5.0, "grid": 20, "time_window": 20,
                     "r": 5e-5, "c_th": 25.0, "A_th": 0.3, "heun": True},
        "death": {"areas": [1.1, 1.0, 0.95, 0.92, 0.9, 0.85, 0.8, 0.7], "t_end": 1500.0},
    },
}
#: hour-scale: dominant periods at or above this (time units; 30 = 1 h)
HOUR_SCALE = 30.0
#: AR(1) significance confidence of a ridge point
CONFIDENCE = 0.95
#: a tile oscillates when at least this fraction of its ridge points outside the cone is significant
OSCILLATING_FRACTION = 0.5

SCENE = """# epitool figure 6: MCFL-I + MCFL-II (+ division), the paper's Fig. 6 parameters
[tissue]
cells = {cells}
density = {density!r}
initial = "hexagonal"
noise = 0.15

[effects.mcfl1]
Ahat = 1.5
tau_A = 120.0
tau_P = 120.0

[effects.mcfl2]
alpha = 2.25
beta = 2.88
tau_D = 120.0

[effects.motility_mcfl1]
v0 = 0.125
Dr = 0.5
{division}
[run]
steps = {steps}
dt = {dt!r}
method = "{method}"
seed = {seed}

[record]
every = {every}
chunk = 16
polygons = true
"""

DIVISION = """
[effects.division]
r = {r!r}
c_th = {c_th!r}
A_th = {A_th!r}
every = {every}
"""

#: the explicit Euler step of the runs that are stable with it (every run of the first full run)
DT = 0.01
#: Heun's step for the compressed runs (``heun_from`` densities, the division run): Euler at
#: DT diverged there in the first full run (docs/figure6.md)
HEUN_DT = 0.005


def integration(p: dict, density: float | None = None) -> tuple[str, float]:
    """``(method, dt)`` of a run of protocol part ``p`` at ``density``: Heun at
    :data:`HEUN_DT` when the part says ``heun`` or ``density >= p["heun_from"]``, else
    Euler at :data:`DT`."""
    heun = bool(p.get("heun", False))
    if density is not None and p.get("heun_from") is not None:
        heun |= float(density) >= float(p["heun_from"]) - 1e-12
    return ("heun", HEUN_DT) if heun else ("euler", DT)


# ---------------------------------------------------------------- independent references

def _bruss(a, b, c):
    from epimodel.feedback import Mcfl2

    m = Mcfl2()
    return (m.a if a is None else a), (m.b if b is None else b), (m.c if c is None else c)


def ode_period(D: float, a=None, b=None, c=None, t_end: float = 300.0) -> float:
    """Limit-cycle period of the Brusselator ERK (S51, first two equations) at a fixed
    degrader level ``D`` (time units): DOP853 (rtol 1e-9) from 1.05 x the fixed point, mean
    of the intervals between upward crossings of the mean of M over the last two thirds.
    NaN when there is no sustained oscillation (fewer than 3 crossings or an amplitude
    below 1e-3 of M*)."""
    from scipy.integrate import solve_ivp

    from epimodel.feedback import brusselator_fixed_point

    a, b, c = _bruss(a, b, c)
    m0, e0 = brusselator_fixed_point(a, b, c, D)

    def f(t, y):
        cme = c * y[0] * y[0] * y[1]
        return [a - (b + 1) * y[0] + cme, b * y[0] - cme - D * y[1]]

    s = solve_ivp(f, (0.0, t_end), [1.05 * m0, e0], method="DOP853", rtol=1e-9, atol=1e-11,
                  dense_output=True)
    t = np.linspace(t_end / 3, t_end, 40001)
    m = s.sol(t)[0]
    if m.max() - m.min() < 1e-3 * m0:
        return float("nan")
    mean = m.mean()
    up = np.flatnonzero((m[:-1] < mean) & (m[1:] >= mean))
    if up.size < 3:
        return float("nan")
    tc = t[up] + (mean - m[up]) / (m[up + 1] - m[up]) * (t[1] - t[0])
    return float(np.diff(tc).mean())


def linear_period(D: float, a=None, b=None, c=None) -> float:
    """2 pi / Im(lambda) of the Brusselator's Jacobian at its fixed point (the frequency at
    the Hopf bifurcation); NaN for a real spectrum."""
    from epimodel.feedback import brusselator_jacobian

    a, b, c = _bruss(a, b, c)
    lam = np.linalg.eigvals(brusselator_jacobian(a, b, c, D))
    w = float(np.abs(lam.imag).max())
    return 2 * math.pi / w if w > 0 else float("nan")


def fixed_area_erk(area: float, t_end: float, n_out: int = 4001):
    """The S51 ERK equations (M, E, D) of one cell held at ``area`` (SciPy DOP853), from
    D = D0 and (M, E) = (1.05 M*, E*): returns ``(t, M, E, D)``."""
    from scipy.integrate import solve_ivp

    from epimodel.feedback import Mcfl2, brusselator_fixed_point

    p = Mcfl2()
    a, b, c, D0, beta, tau = p.a, p.b, p.c, p.D0, p.beta, p.tau_D
    m0, e0 = brusselator_fixed_point(a, b, c, D0)

    def f(t, y):
        M, E, D = y
        cme = c * M * M * E
        return [a - (b + 1) * M + cme, b * M - cme - D * E,
                (-(D - D0) - beta * D * (area - 1.0)) / tau]

    t = np.linspace(0.0, t_end, n_out)
    s = solve_ivp(f, (0.0, t_end), [1.05 * m0, e0, D0], method="DOP853", rtol=1e-8,
                  atol=1e-10, t_eval=t)
    return t, s.y[0], s.y[1], s.y[2]


def hopf_area() -> float:
    """Sustained area below which the cell's ERK fixed point is stable: trace J = 0 at
    D = D0 / (1 + beta (A - 1))."""
    from scipy.optimize import brentq

    from epimodel.feedback import Mcfl2, brusselator_jacobian

    p = Mcfl2()

    def tr(A):
        return float(np.trace(brusselator_jacobian(p.a, p.b, p.c, p.D0 / (1 + p.beta * (A - 1)))))

    return float(brentq(tr, 1.0 - 0.99 / p.beta, 1.2))


def erk_periods(t: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Period of each column of ``E(t)`` (frames x cells): mean interval between upward
    crossings of the column's mean, linearly interpolated; NaN with fewer than 3
    crossings or an amplitude below 1e-3."""
    out = np.full(E.shape[1], np.nan)
    for j in range(E.shape[1]):
        e = E[:, j]
        if e.max() - e.min() < 1e-3:
            continue
        m = e.mean()
        up = np.flatnonzero((e[:-1] < m) & (e[1:] >= m))
        if up.size >= 3:
            tc = t[up] + (m - e[up]) / (e[up + 1] - e[up]) * (t[up + 1] - t[up])
            out[j] = float(np.diff(tc).mean())
    return out


def late_erk(traj, last: float = 100.0) -> dict:
    """The simulation's own ERK at the end of a run (the reference for oscillation death):
    over the last ``last`` time units, the median over cells of E's range (max - min) and
    of its mean, and the largest degrader level D in the last frame with D x run.dt (the
    explicit steppers are unstable for D dt > 2: the -D E term of dE/dt; D has no fixed
    point, and grows, in a cell held below A = 1 - 1/beta)."""
    fr = traj.frames
    c = traj.cells.merge(fr[["frame", "time"]], on="frame")
    late = c[c.time >= float(fr.time.max()) - last - 1e-9]
    g = late.groupby("cell_id").E
    dmax = float(c[c.frame == c.frame.max()].D.max())
    return {"sim_E_late_amplitude_median": float((g.max() - g.min()).median()),
            "sim_E_late_mean_median": float(g.mean().median()),
            "sim_D_max_end": dmax, "sim_D_max_end_x_dt": dmax * float(traj.scene.run.dt)}


def dt_check(runs=(("euler", 0.01), ("heun", 0.01), ("heun", 0.005), ("heun", 0.0025)),
             densities=(1.0, 2.0), cells: int = 36, t_end: float = 150.0, v0: float = 0.125,
             seed: int = 1) -> pd.DataFrame:
    """Step-size convergence of the figure's scene (no division): one short run per
    integrator x density, read from the simulation's own cell table over the last two
    thirds: median per-cell ERK period (:func:`erk_periods`), median time-mean D, median
    E amplitude (max - min), mean area CV over cells. With ``v0 = 0`` the runs are
    deterministic and comparable point by point; with motility the noise realisation
    depends on the number of steps, so differences include sampling noise.

    Returns
    -------
    DataFrame
        One row per (density, method, dt), with ``seconds`` of wall time.
    """
    import tempfile

    import epimodel as em

    rows = []
    for n in densities:
        for method, dt in runs:
            every = max(1, int(round(0.25 / dt)))  # frames every 0.25 units: E is resolved
            with tempfile.TemporaryDirectory() as tmp:
                path = _scene(Path(tmp) / "scene.toml", cells, n, seed, int(round(t_end / dt)),
                              every, None, method, dt)
                text = path.read_text().replace("v0 = 0.125", f"v0 = {float(v0)!r}")
                text = text.replace("polygons = true", "polygons = false")
                path.write_text(text)
                t0 = time.perf_counter()
                row = {"density": float(n), "method": method, "dt": float(dt), "v0": float(v0)}
                try:
                    traj = em.simulate(em.Scene.from_toml(path), out=Path(tmp) / "run")
                except Exception as exc:  # a diverging run is a result here
                    rows.append({**row, "status": f"{type(exc).__name__}: {exc}"[:200]})
                    continue
                c = traj.cells.merge(traj.frames[["frame", "time"]], on="frame")
                c = c[c.time >= t_end / 3 - 1e-9]
                E = c.pivot(index="time", columns="cell_id", values="E")
                per = erk_periods(E.index.to_numpy(), E.to_numpy())
                g = c.groupby("cell_id")
                rows.append({**row, "status": "done",
                             "erk_period_median": float(np.nanmedian(per)) if np.isfinite(per).any() else float("nan"),
                             "oscillating_cells": int(np.isfinite(per).sum()),
                             "D_median": float(g.D.mean().median()),
                             "E_amplitude_median": float((g.E.max() - g.E.min()).median()),
                             "area_cv": float((c.groupby("time").area.std() / c.groupby("time").area.mean()).mean()),
                             "seconds": round(time.perf_counter() - t0, 1)})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------- simulation + analysis

def _scene(path: Path, cells, density, seed, steps, every, division=None, method="euler", dt=DT):
    # division checked every 1 model time unit at any dt (100 Euler steps of DT)
    div = DIVISION.format(**division, every=int(round(100 * DT / dt))) if division else ""
    path.write_text(SCENE.format(cells=cells, density=float(density), seed=int(seed),
                                 steps=int(steps), every=int(every), division=div,
                                 method=method, dt=float(dt)))
    return path


def _sweep(out: Path, name: str, p: dict, grid: dict, scheduler, workers, division=None,
           density=1.0, seed=1, method="euler", dt=DT):
    """One sweep folder ``out/sweep_<name>``; ``p["every"]`` counts Euler steps of
    :data:`DT`, so a run at another ``dt`` records at the same model times."""
    import epimodel as em

    steps = int(round((p["settle"] + p["window"]) / dt))
    every = int(round(p["every"] * DT / dt))
    scene = _scene(out / f"{name}_scene.toml", p["cells"], density, seed, steps, every,
                   division, method, dt)
    return em.sweep(scene, grid, out=out / f"sweep_{name}", scheduler=scheduler, workers=workers,
                    summaries=["final_n_cells", "mean_shape_index"], progress=False)


def _ppu(box, want: float) -> float:
    """The first of ``want, want + 0.25, ...`` at which the periodic box renders with square
    pixels (a hexagonal box's side ratio admits only some resolutions)."""
    from epitool.errors import InputError
    from epimodel.render import image_shape

    for k in range(80):
        try:
            image_shape(box, want + 0.25 * k)
            return want + 0.25 * k
        except InputError:
            continue
    raise InputError(f"no resolution between {want:g} and {want + 20:g} px/unit renders box {box}")


def _movie(traj, p: dict):
    """Render the analysed window (frames with time >= settle) of a trajectory."""
    import epimodel as em

    t = traj.frames.time.to_numpy()
    idx = np.flatnonzero(t >= p["settle"] - 1e-9)
    movie, truth, _ = em.render(traj, pixels_per_unit=_ppu(traj.box, p["ppu"]),
                                channels=("inv_area",), frames=idx.tolist())
    return movie, truth, idx


def _ridge_significance(res, ridge: pd.DataFrame, id_column: str) -> np.ndarray:
    """Per ridge row: power above the AR(1) background at its period (CONFIDENCE)."""
    from scipy.stats import chi2

    from epitool.oscillations import ar1_spectrum

    alpha = np.clip(np.nan_to_num(res.ar1_alpha(), nan=0.0), -0.99, 0.99)
    pos = {int(k): i for i, k in enumerate(res._ids())}
    al = alpha[[pos[int(k)] for k in ridge[id_column].to_numpy()]]
    bg = ar1_spectrum(al, ridge["period"].to_numpy(), res.dt)
    return ridge["power"].to_numpy() / bg > chi2.ppf(CONFIDENCE, 2) / 2


def _per_signal_significance(ridge: pd.DataFrame, sig: np.ndarray, id_column: str, ids,
                             band=None) -> np.ndarray:
    """Fraction of each signal's ridge points outside the cone (and inside ``band``) that
    are significant."""
    ok = ~ridge["in_coi"].to_numpy()
    if band is not None:
        per = ridge["period"].to_numpy()
        ok &= (per >= band[0]) & (per <= band[1])
    df = pd.DataFrame({"id": ridge[id_column].to_numpy()[ok], "s": sig[ok]})
    frac = df.groupby("id")["s"].mean()
    return frac.reindex(np.asarray(ids)).to_numpy()


def phase_coherence_pairs(ridge: pd.DataFrame, pairs: np.ndarray) -> np.ndarray:
    """|mean_t exp(i (phi_a - phi_b))| for each tile pair over the common ridge times
    outside both cones (NaN with fewer than 4 common times)."""
    r = ridge[~ridge["in_coi"].to_numpy()]
    tiles = np.unique(np.concatenate([r["tile"].to_numpy(), pairs.ravel()]))
    frames = np.unique(r["frame"].to_numpy())
    ti = {int(k): i for i, k in enumerate(tiles)}
    fi = {int(k): i for i, k in enumerate(frames)}
    z = np.full((tiles.size, max(frames.size, 1)), np.nan + 0j)
    z[[ti[int(k)] for k in r["tile"]], [fi[int(k)] for k in r["frame"]]] = np.exp(1j * r["phase"].to_numpy())
    out = np.full(len(pairs), np.nan)
    for k, (a, b) in enumerate(pairs):
        d = z[ti[int(a)]] * np.conj(z[ti[int(b)]])
        d = d[np.isfinite(d)]
        if d.size >= 4:
            out[k] = abs(d.mean())
    return out


def _tile_analysis(movie, grid: int, periods=None, T_c=None, window: int = 1):
    """epitool.stages.run_oscillations on the movie's inv_area channel, the paper's
    settings (T_c = duration unless given), LISA of the tiles on."""
    from epitool import stages

    kw = {"grid": (int(grid),), "channel": "inv_area", "exclude_coi": True, "lisa": True,
          "figures": False, "window": int(window)}
    if periods is not None:
        kw["periods"] = periods
    if T_c is not None:
        kw["T_c"] = float(T_c)
    return stages.run_oscillations(movie, stages.OscillationSettings(**kw))


def _tile_measures(o, seed: int = 0) -> tuple[pd.DataFrame, dict]:
    """Per tile: oscillating (AR(1)), dominant period, mean power, LISA class; the
    neighbour and null phase coherences."""
    from epitool.oscillations import tile_contacts

    res, ridge = o.wavelet, o.ridge
    sig = _ridge_significance(res, ridge, "tile")
    tiles = o.tiles.copy()
    tiles["significant_fraction"] = _per_signal_significance(ridge, sig, "tile", tiles.tile)
    tiles["oscillating"] = tiles.significant_fraction >= OSCILLATING_FRACTION
    con = tile_contacts(o.signals)
    pairs = con[con.focal < con.neighbor][["focal", "neighbor"]].to_numpy()
    coh = phase_coherence_pairs(ridge, pairs)
    rng = np.random.default_rng(seed)
    ids = tiles.tile.to_numpy()
    null = []
    while len(null) < len(pairs):
        a, b = rng.choice(ids, 2, replace=False)
        null.append((a, b))
    cohn = phase_coherence_pairs(ridge, np.asarray(null))
    with np.errstate(invalid="ignore"):
        out = {"neighbour_phase_coherence": float(np.nanmedian(coh)) if np.isfinite(coh).any() else float("nan"),
               "random_pair_phase_coherence": float(np.nanmedian(cohn)) if np.isfinite(cohn).any() else float("nan"),
               "significant_ridge_fraction": float(np.mean(sig[~ridge["in_coi"].to_numpy()]))
               if (~ridge["in_coi"]).any() else float("nan")}
    return tiles, out


def _cell_signals(movie, truth, T_c, periods, band):
    """Per tracked cell (tracks covering the whole movie): dominant period of its measured
    mean inv_area, significance, and its simulation cell id."""
    from epitool import stages
    from epitool.oscillations import summarize, track_signals, wavelet

    tr = stages.run_track(movie, stages.TrackSettings(movie=False)).tracks
    sig = track_signals(tr, "mean_inv_area", dt=movie.dt, min_frames=movie.n_frames,
                        time_unit=movie.duration_unit)
    res = wavelet(sig.values, sig.dt, periods, T_c=T_c, keep_modulus=False, signal_ids=sig.ids)
    df = summarize(res, sig.info, exclude_coi=True, id_column="track_id")
    ridge = res.to_frame(interpolate=True, signal_column="track_id")
    s = _ridge_significance(res, ridge, "track_id")
    df["significant_fraction"] = _per_signal_significance(ridge, s, "track_id", df.track_id, band)
    # the simulation's cell behind each track (its label in the first frame = cell_id + 1)
    first = tr[tr.frame == 0][["track_id", "label"]]
    df = df.merge(first, on="track_id", how="left")
    t0 = truth[truth.frame == 0][["label", "cell_id"]]
    df = df.merge(t0, on="label", how="left")
    return df, tr


def _ode_periods(D: np.ndarray, nodes: int = 7) -> np.ndarray:
    """:func:`ode_period` at each D, interpolated linearly between ``nodes`` exact values
    spanning the range (the period is smooth in D; 7 nodes over the cells' spread of a
    few % give < 1e-4 relative interpolation error)."""
    ok = np.isfinite(D)
    out = np.full(D.shape, np.nan)
    if not ok.any():
        return out
    lo, hi = float(D[ok].min()), float(D[ok].max())
    if hi - lo < 1e-12:
        out[ok] = ode_period(lo)
        return out
    x = np.linspace(lo, hi, nodes)
    y = np.array([ode_period(v) for v in x])
    if np.isfinite(y).all():
        out[ok] = np.interp(D[ok], x, y)
    elif np.isfinite(y).any():  # the range straddles the Hopf point: no interpolation across it
        out[ok] = [ode_period(v) for v in D[ok]]
    # no node oscillates: the whole range is past the Hopf point (NaN)
    return out


def _single(out: Path, p: dict, scheduler, workers) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    import epimodel as em

    table = _sweep(out, "single", p, {"tissue.density": p["density"]}, scheduler, workers,
                   seed=p["seed"])
    cells_rows, tile_rows, checks = [], [], {}
    for d in table.to_dict("records"):
        n = float(d["tissue.density"])
        if d["status"] != "done":
            checks[n] = {"status": d["status"], "error": d["error"]}
            continue
        traj = em.Trajectory(out / "sweep_single" / d["path"])
        movie, truth, idx = _movie(traj, p)
        cdf, tracks = _cell_signals(movie, truth, p["T_c"], p["periods"], p["band"])
        # independent reference: each cell's time-mean D (and E amplitude) in the window
        sim = traj.cells
        frames = traj.frames.frame.to_numpy()[idx]
        w = sim[sim.frame.isin(frames)]
        g = w.groupby("cell_id")
        ref = pd.DataFrame({"D_mean": g.D.mean(), "E_amplitude": g.E.max() - g.E.min()})
        cdf = cdf.merge(ref, left_on="cell_id", right_index=True, how="left")
        cdf["ode_period"] = _ode_periods(cdf.D_mean.to_numpy())
        cdf["linear_period"] = [linear_period(x) if np.isfinite(x) else np.nan for x in cdf.D_mean]
        cdf.insert(0, "density", n)
        cells_rows.append(cdf)
        # rendering check: the tracked cells' measured mean inv_area against 1/A of the simulation
        m = tracks.merge(truth[["frame", "label", "area"]].rename(columns={"area": "sim_area"}),
                         on=["frame", "label"])
        o = _tile_analysis(movie, p["grid"], periods=p["periods"], T_c=p["T_c"])
        tiles, _ = _tile_measures(o)
        tiles.insert(0, "density", n)
        tile_rows.append(tiles)
        checks[n] = {
            "status": "done", "n_cells": int(len(cdf)), "frames": int(movie.n_frames),
            "dt": float(movie.dt),
            "inv_area_max_rel_error": float(np.max(np.abs(m.mean_inv_area * m.sim_area - 1))),
            "pixel_area_max_rel_error": float(np.max(np.abs(m.area / m.sim_area - 1))),
            "pixel_area_mean_abs_rel_error": float(np.mean(np.abs(m.area / m.sim_area - 1))),
        }
    return (pd.concat(cells_rows, ignore_index=True) if cells_rows else pd.DataFrame(),
            pd.concat(tile_rows, ignore_index=True) if tile_rows else pd.DataFrame(), checks)


def _death(p: dict) -> tuple[pd.DataFrame, dict]:
    rows, traces = [], {}
    for A in p["areas"]:
        t, M, E, D = fixed_area_erk(A, p["t_end"])
        late = t >= t[-1] - 100.0
        rows.append({"area": A, "E_late_amplitude": float(E[late].max() - E[late].min()),
                     "D_end": float(D[-1]), "D_fixed_point": float(0.1 / (1 + 2.88 * (A - 1)))
                     if 1 + 2.88 * (A - 1) > 0 else float("nan")})
        traces[A] = (t, E)
    return pd.DataFrame(rows), traces


def _density(out: Path, p: dict, scheduler, workers):
    import epimodel as em

    # one sweep per integrator (a sweep has one base scene): Euler in sweep_density, Heun for
    # the compressed densities in sweep_density_heun
    records = []
    for method in ("euler", "heun"):
        ns = [n for n in p["density"] if integration(p, n)[0] == method]
        if not ns:
            continue
        name = "density" if method == "euler" else "density_heun"
        table = _sweep(out, name, p, {"tissue.density": ns, "run.seed": p["seeds"]},
                       scheduler, workers, method=method, dt=integration(p, ns[0])[1])
        records += [(name, d) for d in table.to_dict("records")]
    records.sort(key=lambda r: (float(r[1]["tissue.density"]), int(r[1]["run.seed"])))
    rows, tiles_all = [], []
    for name, d in records:
        n, seed = float(d["tissue.density"]), int(d["run.seed"])
        method, dt = integration(p, n)
        row = {"density": n, "seed": seed, "status": d["status"], "error": d["error"],
               "wall_seconds": d["wall_seconds"], "method": method, "sim_dt": dt}
        if d["status"] == "done":
            traj = em.Trajectory(out / f"sweep_{name}" / d["path"])
            movie, truth, idx = _movie(traj, p)
            o = _tile_analysis(movie, p["grid"])
            tiles, coh = _tile_measures(o)
            tiles.insert(0, "seed", seed)
            tiles.insert(0, "density", n)
            tiles_all.append(tiles)
            osc = tiles[tiles.oscillating]
            dp = tiles.dominant_period
            sim = traj.cells
            w = sim[sim.frame.isin(traj.frames.frame.to_numpy()[idx])]
            g = w.groupby("cell_id")
            row.update(coh)
            row.update({
                "n_tiles": int(len(tiles)), "oscillating_fraction": float(tiles.oscillating.mean()),
                "hour_scale_fraction": float((tiles.oscillating & (dp >= HOUR_SCALE)).mean()),
                "median_dominant_period": float(dp.median()),
                "median_dominant_period_oscillating": float(osc.dominant_period.median()) if len(osc) else float("nan"),
                "median_mean_power": float(tiles.mean_power.median()),
                "mean_power": float(tiles.mean_power.mean()),
                "T_c": o.analysis["T_c"], "coi_ceiling": o.analysis["coi_ceiling"],
                "n_frames": int(movie.n_frames), "dt": float(movie.dt),
                "sim_E_amplitude_median": float((g.E.max() - g.E.min()).median()),
                "sim_D_median": float(g.D.mean().median()),
                **late_erk(traj),
                "sim_area_cv": float(w.groupby("frame").area.std().mean() / w.area.mean()),
                "n_HH": int((tiles["class"] == "HH").sum()), "n_LL": int((tiles["class"] == "LL").sum()),
                "HH_median_period": float(tiles.dominant_period[tiles["class"] == "HH"].median()),
                "LL_median_period": float(tiles.dominant_period[tiles["class"] == "LL"].median()),
            })
            cc = o.class_comparison
            if cc is not None:
                t = cc[cc.quantity == "dominant_period"]
                hl = t[((t.class_a == "HH") & (t.class_b == "LL")) | ((t.class_a == "LL") & (t.class_b == "HH"))]
                row["HH_LL_period_p"] = float(hl.p.iloc[0]) if len(hl) else float("nan")
        rows.append(row)
    return pd.DataFrame(rows), (pd.concat(tiles_all, ignore_index=True) if tiles_all else pd.DataFrame())


def _division(out: Path, p: dict, scheduler, workers):
    import epimodel as em

    div = {"r": p["r"], "c_th": p["c_th"], "A_th": p["A_th"]}
    method, dt = integration(p)
    table = _sweep(out, "division", p, {"run.seed": p["seeds"]}, scheduler, workers,
                   division=div, density=p["n0"], seed=p["seeds"][0], method=method, dt=dt)
    parts, summ = [], {}
    for d in table.to_dict("records"):
        seed = int(d["run.seed"])
        if d["status"] != "done":
            summ[seed] = {"status": d["status"], "error": d["error"]}
            continue
        traj = em.Trajectory(out / "sweep_division" / d["path"])
        movie, truth, idx = _movie(traj, p)
        o = _tile_analysis(movie, p["grid"], window=p["time_window"])
        dyn = o.dynamics.copy()
        fr = traj.frames.iloc[idx].reset_index(drop=True)
        box = float(movie.shape[1] * movie.shape[2] * movie.scale ** 2)
        dens = fr.n_cells.to_numpy() / box
        dyn["density"] = [float(dens[int(f):int(f) + p["time_window"]].mean()) for f in dyn.frame]
        dyn["time_since_start"] = dyn.time + p["settle"]
        dyn.insert(0, "seed", seed)
        parts.append(dyn)
        k = max(1, len(dyn) // 3)
        early, late = dyn.iloc[:k], dyn.iloc[-k:]
        ev = traj.events
        summ[seed] = {
            "status": "done", "n_cells_start": int(fr.n_cells.iloc[0]), "n_cells_end": int(fr.n_cells.iloc[-1]),
            "density_start": float(dens[0]), "density_end": float(dens[-1]),
            "divisions": int((ev.kind == "division").sum()) if len(ev) else 0,
            "amplitude_early": float(early.amplitude_median.mean()),
            "amplitude_late": float(late.amplitude_median.mean()),
            "period_early": float(early.period_median.mean()), "period_late": float(late.period_median.mean()),
            "period_iqr_early": float((early.period_q3 - early.period_q1).mean()),
            "period_iqr_late": float((late.period_q3 - late.period_q1).mean()),
            "power_early": float(early.power_median.mean()), "power_late": float(late.power_median.mean()),
            **late_erk(traj),
        }
    return (pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()), summ


def division_detrending_check(out, T_c: float, periods: str, quick: bool = False) -> dict:
    """Post-hoc sensitivity analysis of the division run in ``out`` (not the protocol, chosen
    after seeing the full run): the same movie and tiles analysed with the sinc cut-off
    ``T_c`` and period grid ``periods`` instead of the protocol's (T_c = imaging duration,
    periods up to half of it), whose ridge in the crowding run sits at the top of the
    period grid (the crowding trend of 1/A). Early vs late third as :func:`run`; the time
    course with the cone of influence included (as the stage's ensemble dynamics) and
    excluded.

    Returns
    -------
    dict
        ``{"coi_included": {...}, "coi_excluded": {...}, "T_c", "periods"}``.
    """
    import epimodel as em
    from epitool.oscillations import ensemble_dynamics

    p = PROTOCOL[bool(quick)]["division"]
    table = pd.read_parquet(Path(out) / "sweep_division" / "sweep.parquet")
    d = table[table.status == "done"].iloc[0]
    traj = em.Trajectory(Path(out) / "sweep_division" / d["path"])
    movie, _, _ = _movie(traj, p)
    o = _tile_analysis(movie, p["grid"], periods=periods, T_c=T_c, window=p["time_window"])
    res = {"T_c": float(T_c), "periods": periods}
    for key, excl in (("coi_included", False), ("coi_excluded", True)):
        dyn = ensemble_dynamics(o.wavelet, window=p["time_window"], interpolate=True, exclude_coi=excl)
        dyn = dyn[dyn.n > 0]
        k = max(1, len(dyn) // 3)
        early, late = dyn.iloc[:k], dyn.iloc[-k:]
        res[key] = {"windows": int(len(dyn)),
                    "amplitude_early": float(early.amplitude_median.mean()),
                    "amplitude_late": float(late.amplitude_median.mean()),
                    "period_early": float(early.period_median.mean()),
                    "period_late": float(late.period_median.mean()),
                    "period_iqr_early": float((early.period_q3 - early.period_q1).mean()),
                    "period_iqr_late": float((late.period_q3 - late.period_q1).mean()),
                    "period_max_grid": float(o.wavelet.periods[-1]),
                    "table": dyn[["time", "n", "period_median", "period_q1", "period_q3",
                                  "amplitude_median"]].round(4).to_dict("list")}
    return res


# ---------------------------------------------------------------- figures

def _h(x):
    return np.asarray(x, float) * MINUTES_PER_UNIT / 60.0


def _plot_single(cells, tiles, path):
    from epitool import plots

    fig, ax = plots.figure((10.5, 3.4), 1, 3)
    ns = sorted(cells.density.unique())
    for k, n in enumerate(ns):
        c = cells[cells.density == n]
        tl = tiles[tiles.density == n]
        ax[0].plot(np.full(len(c), k) + np.linspace(-0.15, 0.15, len(c)), c.dominant_period, ".",
                   ms=3, color="#2b7bba", label="cells (tracked 1/A)" if k == 0 else None)
        ax[0].plot(np.full(len(tl), k + 0.3), tl.dominant_period, ".", ms=3, color="#999999",
                   label="tiles" if k == 0 else None)
        ax[0].plot([k - 0.25, k + 0.25], [c.ode_period.median()] * 2, "r-", lw=2,
                   label="ERK ODE at the cells' D" if k == 0 else None)
    ax[0].axhline(TARGET_PERIOD, color="k", ls="--", lw=0.8, label="9 units = 18 min")
    ax[0].set_xticks(range(len(ns)), [f"n = {n:g}" for n in ns])
    ax[0].set_ylabel("dominant period (time units; x2 = min)")
    ax[0].legend(fontsize=7)
    ax[0].set_title("Fig. 6g: single-cell periods", fontsize=9)
    ok = cells[np.isfinite(cells.ode_period)]
    ax[1].plot(ok.ode_period, ok.dominant_period, ".", ms=3)
    lim = [np.nanmin(cells[["ode_period", "dominant_period"]].to_numpy()) * 0.95,
           np.nanmax(cells[["ode_period", "dominant_period"]].to_numpy()) * 1.05]
    if np.all(np.isfinite(lim)):
        ax[1].plot(lim, lim, "k-", lw=0.6)
    ax[1].set_xlabel("ERK ODE period at the cell's mean D")
    ax[1].set_ylabel("measured 1/A dominant period")
    for n in ns:
        c = cells[cells.density == n]
        ax[2].plot(np.full(len(c), n), c.significant_fraction, ".", ms=3)
    ax[2].set_xlabel("density n")
    ax[2].set_ylabel("AR(1)-significant ridge fraction (band)")
    return plots.save(ax, path)


def _plot_death(df, traces, hopf, path):
    from epitool import plots

    fig, ax = plots.figure((9.0, 3.2), 1, 2)
    for A, (t, E) in traces.items():
        ax[0].plot(t, E, lw=0.6, label=f"A = {A:g}")
    ax[0].set_xlim(0, min(300, t[-1]))
    ax[0].set_xlabel("time (units)")
    ax[0].set_ylabel("E (ERK)")
    ax[0].legend(fontsize=6)
    ax[1].semilogy(df.area, np.maximum(df.E_late_amplitude, 1e-12), "o-")
    ax[1].axvline(hopf, color="k", ls="--", lw=0.8, label=f"Hopf area {hopf:.4f}")
    ax[1].set_xlabel("fixed cell area A")
    ax[1].set_ylabel("late E amplitude")
    ax[1].legend(fontsize=7)
    return plots.save(ax, path)


def _plot_density(dens, tiles, hopf, path):
    from epitool import plots

    fig, ax = plots.figure((13.0, 3.4), 1, 4)
    d = dens[dens.status == "done"].sort_values("density")
    ax[0].plot(d.density, d.oscillating_fraction, "o-", label="oscillating (AR(1))")
    ax[0].plot(d.density, d.hour_scale_fraction, "s-", label=">= 1 h and oscillating")
    ax[0].set_ylabel("fraction of tiles")
    ax[0].legend(fontsize=7)
    ns = sorted(tiles.density.unique()) if len(tiles) else []
    data = [_h(tiles.dominant_period[(tiles.density == n)].dropna()) for n in ns]
    if ns:
        ax[1].boxplot(data, positions=ns, widths=0.05 * (max(ns) - min(ns) + 0.5), showfliers=False)
    ax[1].set_ylabel("dominant period (h)")
    ax[2].plot(d.density, d.neighbour_phase_coherence, "o-", label="rook neighbours")
    ax[2].plot(d.density, d.random_pair_phase_coherence, "x--", label="random pairs")
    ax[2].set_ylabel("phase coherence |<exp(i dphi)>|")
    ax[2].legend(fontsize=7)
    ax[3].semilogy(d.density, d.sim_E_amplitude_median, "o-", label="whole window")
    ax[3].semilogy(d.density, d.sim_E_late_amplitude_median, "s--", label="last 100 units")
    ax[3].set_ylabel("simulated ERK range max - min (median cell)")
    ax[3].legend(fontsize=7)
    for a in ax:
        a.axvline(1 / hopf, color="k", ls=":", lw=0.8)
        a.set_xlabel("density n")
    fig.suptitle(f"Fig. 6h-i: density sweep (dotted: n = 1/A_Hopf = {1 / hopf:.3f})", fontsize=9)
    return plots.save(ax, path)


def _plot_power(dens, tiles, path):
    from epitool import plots

    fig, ax = plots.figure((9.0, 3.4), 1, 2)
    d = dens[dens.status == "done"].sort_values("density")
    ax[0].plot(d.density, d.median_mean_power, "o-", label="median over tiles")
    ax[0].plot(d.density, d.mean_power, "s--", label="mean over tiles")
    ax[0].set_xlabel("density n")
    ax[0].set_ylabel("mean ridge power (outside COI)")
    ax[0].legend(fontsize=7)
    ax[0].set_title("Fig. 6e counterpart", fontsize=9)
    cols = {"HH": "#b2182b", "LL": "#2166ac"}
    for cl, col in cols.items():
        m = tiles[tiles["class"] == cl].groupby("density").dominant_period.median() if len(tiles) else pd.Series(dtype=float)
        ax[1].plot(m.index, _h(m.to_numpy()), "o-", color=col, label=cl)
    ax[1].set_xlabel("density n")
    ax[1].set_ylabel("median dominant period (h)")
    ax[1].legend(fontsize=7)
    ax[1].set_title("by LISA class of the tiles (Fig. 6c-d, f)", fontsize=9)
    return plots.save(ax, path)


def _plot_time(dyn, path):
    from epitool import plots

    fig, ax = plots.figure((13.0, 3.2), 1, 4)
    for seed, g in dyn.groupby("seed"):
        th = _h(g.time_since_start)
        for a, key, lab in ((ax[0], "amplitude", "ridge amplitude (1/A)"),
                            (ax[1], "period", "ridge period (h)"), (ax[2], "power", "ridge power")):
            s = _h if key == "period" else np.asarray
            a.plot(th, s(g[f"{key}_median"]), "-")
            a.fill_between(th, s(g[f"{key}_q1"]), s(g[f"{key}_q3"]), alpha=0.25, lw=0)
            a.set_ylabel(lab)
        ax[3].plot(th, g.density, "-")
    ax[3].set_ylabel("cell density n")
    for a in ax:
        a.set_xlabel("time (h)")
    fig.suptitle("Fig. 6j-l: crowding by division (median and quartiles over tiles)", fontsize=9)
    return plots.save(ax, path)


# ---------------------------------------------------------------- run

def _summary_single(cells, tiles, checks):
    out = {}
    for n, g in cells.groupby("density"):
        tl = tiles[tiles.density == n]
        out[f"{n:g}"] = {
            **checks.get(n, {}),
            "cell_median_period": float(g.dominant_period.median()),
            "cell_period_iqr": [float(g.dominant_period.quantile(0.25)), float(g.dominant_period.quantile(0.75))],
            "tile_median_period": float(tl.dominant_period.median()) if len(tl) else float("nan"),
            "ode_period_median": float(g.ode_period.median()),
            "linear_period_median": float(g.linear_period.median()),
            "median_relative_difference_to_ode": float(((g.dominant_period / g.ode_period) - 1).median()),
            "cell_significant_fraction_median": float(g.significant_fraction.median()),
            "D_mean_median": float(g.D_mean.median()),
            "sim_E_amplitude_median": float(g.E_amplitude.median()),
        }
    return out


def run(out, *, quick: bool = False, scheduler=None, workers=None) -> dict:
    """Regenerate Figure 6 (g-l, e, c-d counterparts) into ``out`` (module docstring).

    Parameters
    ----------
    out : path
        Output folder (created).
    quick : bool
        The small version the tests run (:data:`PROTOCOL` ``[True]``).
    scheduler, workers
        Where the simulations run (:func:`epimodel.sweep`); the analysis runs here.

    Returns
    -------
    dict
        Summary figures (per density: periods, oscillating fractions, coherence; the time
        course's early/late numbers), the files, seconds.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    P = PROTOCOL[bool(quick)]
    files, summary, seconds = {}, {}, {}
    hopf = hopf_area()

    t = time.perf_counter()
    cells, stiles, checks = _single(out, P["single"], scheduler, workers)
    cells.to_parquet(out / "single_cells.parquet")
    stiles.to_parquet(out / "single_tiles.parquet")
    files["6g"] = _plot_single(cells, stiles, out / "fig6g_single.png")
    summary["single"] = _summary_single(cells, stiles, checks)
    seconds["single"] = round(time.perf_counter() - t, 2)

    t = time.perf_counter()
    death, traces = _death(P["death"])
    death.to_parquet(out / "death_ode.parquet")
    files["death"] = _plot_death(death, traces, hopf, out / "fig6_death_ode.png")
    summary["death_E_late_amplitude"] = {f"{a:g}": float(v) for a, v in zip(death.area, death.E_late_amplitude)}
    seconds["death"] = round(time.perf_counter() - t, 2)

    t = time.perf_counter()
    dens, dtiles = _density(out, P["density"], scheduler, workers)
    dens.to_parquet(out / "density.parquet")
    dtiles.to_parquet(out / "density_tiles.parquet")
    if len(dtiles):
        lp = dtiles[dtiles["class"].isin(["HH", "LL"])][["density", "seed", "tile", "class",
                                                         "dominant_period", "mean_power", "oscillating"]]
        lp.to_parquet(out / "lisa_periods.parquet")
    files["6hi"] = _plot_density(dens, dtiles, hopf, out / "fig6hi_density.png")
    files["6e"] = _plot_power(dens, dtiles, out / "fig6e_power.png")
    keep = ["oscillating_fraction", "hour_scale_fraction", "median_dominant_period",
            "median_dominant_period_oscillating", "median_mean_power", "neighbour_phase_coherence",
            "random_pair_phase_coherence", "sim_E_amplitude_median", "sim_E_late_amplitude_median",
            "sim_D_max_end_x_dt", "sim_area_cv",
            "HH_median_period", "LL_median_period", "n_HH", "n_LL"]
    summary["density"] = {f"{r['density']:g}/{r['seed']}": ({k: r.get(k) for k in keep}
                                                            if r["status"] == "done" else
                                                            {"status": r["status"], "error": r["error"]})
                          for r in dens.to_dict("records")}
    seconds["density"] = round(time.perf_counter() - t, 2)

    t = time.perf_counter()
    dyn, dsum = _division(out, P["division"], scheduler, workers)
    dyn.to_parquet(out / "time_course.parquet")
    if len(dyn):
        files["6jkl"] = _plot_time(dyn, out / "fig6jkl_time.png")
    summary["division"] = {str(k): v for k, v in dsum.items()}
    seconds["division"] = round(time.perf_counter() - t, 2)

    summary.update({
        "hopf_area": hopf, "hopf_density": 1.0 / hopf,
        "ode_period_at_D0": ode_period(0.1), "linear_period_at_D0": linear_period(0.1),
        "files": {k: Path(v).name for k, v in files.items()},
        "seconds": round(time.perf_counter() - t0, 2),
        "cpu_seconds_main_process": round(time.process_time() - c0, 2),
        "seconds_by_part": seconds, "quick": bool(quick),
    })
    record = {"figure": 6, **summary, "protocol": P,
              "calibration": {"minutes_per_unit": MINUTES_PER_UNIT, "target_period": TARGET_PERIOD},
              "criteria": {"hour_scale": HOUR_SCALE, "confidence": CONFIDENCE,
                           "oscillating_fraction": OSCILLATING_FRACTION}}
    (out / "figure.json").write_text(json.dumps(record, indent=1, default=_json) + "\n")
    return {k: summary[k] for k in ("single", "density", "division", "hopf_density", "files",
                                    "seconds")}


def _json(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.bool_):
        return bool(v)
    return str(v)
