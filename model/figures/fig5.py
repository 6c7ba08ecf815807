"""The paper's Figure 5 and SI T10-T13 / SI Fig. 10: the rate-dependent glass transition of
the vertex model with MCFL-I, crowded by cell division (``epitool figure 5``).

Every observable that the paper measures on images is measured here on the rendered movie
(:func:`epimodel.render`, channel ``inv_area`` = 1/A painted on each cell, the paper's
actin proxy) with the same epitool functions the experiments use:
:func:`epitool.stages.run_measure` (areas, shape index, ellipse asphericity S58, neighbour
counts), :func:`epitool.stages.run_dynamics` (IoU tracking, MSD, Q, Fs at the S(k) peak,
ageing, velocity field, dynamic-heterogeneity size), :func:`epitool.contacts`,
:func:`epitool.moran` and :func:`epitool.lisa`. Quantities the paper only has in the model
(pressure fluctuations, vertex-tensor asphericity S57, line tension and contractility) come
from the simulation's own cell table; the simulation's exact geometry (true areas, true
contacts, true unwrapped centroids) is also the independent reference for the image
measurements.

Protocol (fixed before any result of it was looked at; :data:`PROTOCOL`)
-----------------------------------------------------------------------
*Division runs* (Fig. 5a-b, d-h; SI Fig. 10a-e; T10-T13): hexagonal initial condition
(noise 0.15), N0 cells at density ``n0``; MCFL-I (``Ahat`` as listed, ``tau_A = tau_P =
120``, the SI's table), self-propulsion coupled to MCFL-I (``motility_mcfl1``, v0 = 0.125,
D_r = 0.5), division with ``c_th = 25``, ``A_th = 0.3`` (SI V.C) at the rates ``r`` listed
(the paper's per-step probability at dt = 0.01; checked every 100 steps), T2 extrusion on
(the default with division, ``t2_area = 0.05``), Euler dt = 0.01, ``t_end`` time units,
frames every ``every`` steps. A0 and P0 start at the mechanics defaults (1, 3.9) and relax
with tau = 120 while the tissue divides (the paper does not say otherwise). The density of
a frame is n = N / box area.

*Quasistatic protocols* (the issue: "density raised slowly: box compression or slow
division -- state which"). (1) The paper's "constant-density simulation data", r = 0: the
Figure 4b protocol (:mod:`epimodel.figures.fig4`: hexagonal IC, no motility, no division,
MCFL-I with tau_A = tau_P = 1, relaxed ``steps`` steps) at each density of ``densities``
(each point its own relaxed state), measured over t >= t_end / 2
(:func:`fig4.window_stats`), the image asphericity on the render of the last frame.
(2) The second protocol, *slow division* (``slow``): the division scene at a rate below
every rate of the sweep, run longer; chosen because it needs no code (one scene value
through the same sweep, render and measurement) and keeps everything else of the division
runs. (3) A *box compression* check of branch (1) (``compression``,
:func:`_compression`): one tissue of the Figure 4b scene compressed affinely in small
density steps, each followed by relaxation (the simulator has no box-rescale step, so
this drives :func:`epimodel.simulate.advance` directly; no model file changed).

*Panel h on a larger box* (``xi_box``, :func:`analyse_xi`): the division scene with 4x the
cells (the paper's 20 x 20 box against its 10 x 10), only the heterogeneity size measured.
*Fig. 5i* (:func:`_plot_5i`): per-cell line tension colour maps at three densities.

Measurements
------------
* Per frame: pressure fluctuation (std over cells of the model's cell pressure), mean
  vertex-tensor asphericity (model, S57), mean ellipse asphericity and shape index measured
  on the render (S58, as TrackMate experiments), polygon fractions (measured
  ``n_neighbors`` of the render; the model's exact fractions as reference), mean line
  tension ``Lambda = -Gamma P0 / (K A0^{3/2})`` and contractility ``Gamma / (K A0)``
  (dimensionless, the SI's ``-P0/A0^{3/2}`` and ``1/A0`` with the moduli), dynamic
  heterogeneity xi_cells (SI IV.D: velocity field on a grid of boxes ~``dh_box`` units a
  side, top 20 % of boxes, largest periodic region; the paper's 25 x 25 on a 20 x 20 box)
  and xi_area = xi_cells / n. Frame values are averaged in density bins of width ``bin``.
* Moran (Fig. 3c-d counterpart): on ``moran_frames`` evenly spaced frames, global Moran's I
  and LISA (999 permutations, seed 0, folded p, alpha 0.05) of the measured mean
  ``inv_area`` of each cell over the render's contact graph; LISA cluster size = number of
  cells in HH (LL) clusters and the mean size (cells) of the connected HH (LL) components
  of the contact graph. Reference: :func:`epitool.moran` of the model's exact 1/A over the
  exact polygon contacts (:func:`epimodel.render.true_contacts`).
* Dynamics: tracks from the render (IoU tracking); MSD, Q (a = 0.1, the paper's model
  value), Fs at the peak of the time-averaged S(k) (T12), drift removed. Late window
  (Fig. 5d-e): time origins in the last third of the frames, lags up to ``max_lag``.
  Ageing (Fig. 5f, T11, T13): Q and Fs for three equal windows of time origins.
* **n_G(r)** (written here before any run was analysed): the MSD exponent alpha(n) is the
  slope of log MSD against log lag over lags ``ALPHA_LAGS`` = [2, 10] time units (from
  1/D_r to 5/D_r: past the polarity persistence time) for time origins in sliding windows
  of ``WINDOW`` = 20 time units, advanced by ``WINDOW_STEP`` = 10; each window's density is
  the mean n over the frames it uses. The tissue is *fluid* while alpha >= ``ALPHA_G`` = 1
  and has left the fluid phase when alpha < 1 (subdiffusive, the paper's criterion of
  caging, Fig. 1). n_G is the density of the first downward crossing of alpha = 1 that is
  followed by at least one more window with alpha < 1 (linear interpolation in n between
  the two windows around the crossing). If the first window is already below 1, n_G is
  that window's density, flagged ``left_censored``; if alpha never stays below 1, n_G is
  NaN. n_G is computed on the render's tracks (primary) and on the model's exact centroid
  tracks (check).

Tables: ``frames.parquet`` (one row per frame and run), ``bins.parquet`` (density bins),
``windows.parquet`` (sliding MSD exponents), ``n_G.parquet``, ``late_dynamics.parquet``,
``ageing.parquet``, ``structure_factor.parquet``, ``moran.parquet``,
``velocity_snapshots.parquet``, ``quasistatic.parquet``, ``windows_robust.parquet`` (ADDITIONAL
robust exponents, :data:`ROBUST`), ``xi_box_frames/bins.parquet``,
``slow_division_frames/bins.parquet``, ``compression.parquet``,
``line_tension_maps.parquet``; ``figure.json`` records the run,
the protocol and the summary.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from . import fig4 as F4

#: MSD exponent window (lag times, model units) of n_G and the late-window exponents
ALPHA_LAGS = (2.0, 10.0)
#: fluid while the MSD exponent is at least this
ALPHA_G = 1.0
#: sliding windows of time origins (time units)
WINDOW, WINDOW_STEP = 20.0, 10.0
#: overlap length of Q (the paper's Methods: a = 0.1 for the simulations)
OVERLAP_A = 0.1
#: Gibson et al. (2006) polygon fractions in proliferating epithelia, as SI T10 compares
GIBSON = {5: 0.25, 6: 0.45, 7: 0.20}
#: vertex-model moduli of every scene here (the defaults, SI V.D)
K_AREA, GAMMA = 1.2, 0.38
DT = 0.01

PROTOCOL = {
    True: {
        "division": {"cells": 36, "n0": 0.8, "Ahat": 1.5, "r": [2e-4, 1e-3], "seeds": [1],
                     "t_end": 200.0, "every": 200, "ppu": 12.0, "other_Ahat": [2.0],
                     "other_r": 1e-3, "max_lag": 50, "bin": 0.5, "moran_frames": 5,
                     "dh_box": 0.8, "map_r": 2e-4},
        "xi_box": {"cells": 64, "r": [1e-3], "seeds": [1]},
        "compression": {"Ahat": [1.5], "dn": 0.1, "relax": 600, "measure": 3000, "every": 500},
        "slow": {"r": [5e-5], "t_end": 500.0, "every": 500},
        "quasistatic": {"cells": 36, "steps": 6000, "Ahat": [1.5], "ppu": 12.0,
                        "density": [1.0, 2.0, 3.0, 4.0]},
    },
    False: {
        "division": {"cells": 100, "n0": 0.8, "Ahat": 1.5,
                     "r": [5e-5, 1e-4, 2e-4, 5e-4, 1e-3], "seeds": [1, 2],
                     "t_end": 700.0, "every": 200, "ppu": 12.0, "other_Ahat": [1.0, 2.0],
                     "other_r": 2e-4, "max_lag": 150, "bin": 0.25, "moran_frames": 14,
                     "dh_box": 0.8, "map_r": 2e-4},
        "xi_box": {"cells": 400, "r": [2e-4], "seeds": [1, 2]},
        "compression": {"Ahat": [1.5], "dn": 0.05, "relax": 2000, "measure": 10000, "every": 1000},
        "slow": {"r": [1e-5], "t_end": 5000.0, "every": 1000},
        "quasistatic": {"cells": 100, "steps": 20000, "Ahat": [1.0, 1.5, 2.0], "ppu": 12.0,
                        "density": [round(0.75 + 0.25 * i, 2) for i in range(18)]},
    },
}

SCENE = """# epitool figure 5: crowding by division with MCFL-I and coupled motility
[tissue]
cells = {cells}
density = {n0!r}
initial = "hexagonal"
noise = 0.15

[effects.mcfl1]
Ahat = {Ahat!r}
tau_A = 120.0
tau_P = 120.0

[effects.motility_mcfl1]
v0 = 0.125
Dr = 0.5

[effects.division]
r = 1e-3
c_th = 25.0
A_th = 0.3
every = 100

[run]
steps = {steps}
dt = 0.01
seed = 1

[record]
every = {every}
chunk = 50
polygons = true
"""


# ---------------------------------------------------------------- small pure helpers

def fit_exponent(lag_time, msd, lo: float = ALPHA_LAGS[0], hi: float = ALPHA_LAGS[1]) -> float:
    """Least-squares slope of log MSD against log lag over ``lo <= lag <= hi``; NaN with
    fewer than 3 lags or a non-positive MSD."""
    t = np.asarray(lag_time, float)
    m = np.asarray(msd, float)
    k = (t >= lo - 1e-9) & (t <= hi + 1e-9) & np.isfinite(m)
    if k.sum() < 3 or (m[k] <= 0).any():
        return float("nan")
    return float(np.polyfit(np.log(t[k]), np.log(m[k]), 1)[0])


def glass_density(n: np.ndarray, alpha: np.ndarray, threshold: float = ALPHA_G) -> tuple[float, str]:
    """n_G from the sliding-window exponents (module docstring): ``(n_G, status)`` with
    status ``crossing``, ``left_censored`` or ``not_reached``."""
    n = np.asarray(n, float)
    a = np.asarray(alpha, float)
    ok = np.isfinite(a) & np.isfinite(n)
    n, a = n[ok], a[ok]
    if len(a) == 0:
        return float("nan"), "not_reached"
    below = a < threshold
    if below[0] and (len(a) == 1 or below[1]):
        return float(n[0]), "left_censored"
    for i in range(1, len(a)):
        if below[i] and not below[i - 1] and (i + 1 == len(a) or below[i + 1]):
            if i + 1 == len(a):   # the last window: not followed by another one below
                break
            f = (a[i - 1] - threshold) / (a[i - 1] - a[i])
            return float(n[i - 1] + f * (n[i] - n[i - 1])), "crossing"
    return float("nan"), "not_reached"


def exact_tracks(traj) -> pd.DataFrame:
    """The model's own centroid tracks (unwrapped, exact): ``frame, track_id, y, x``."""
    c = traj.cells
    return pd.DataFrame({"frame": c.frame.to_numpy(), "track_id": c.cell_id.to_numpy(),
                         "y": c.y_unwrapped.to_numpy(), "x": c.x_unwrapped.to_numpy()})


def sliding_exponents(tracks, dt: float, density: np.ndarray, box=None, frame0: int = 0) -> pd.DataFrame:
    """MSD exponents over :data:`ALPHA_LAGS` for windows of :data:`WINDOW` time units of
    origins advanced by :data:`WINDOW_STEP` (frames counted from ``frame0``; ``density``
    per frame index)."""
    from epitool.dynamics import lag_statistics

    T = len(density)
    w, s = int(round(WINDOW / dt)), int(round(WINDOW_STEP / dt))
    lmax = int(round(ALPHA_LAGS[1] / dt))
    lags = np.arange(1, lmax + 1)
    rows = []
    fr = tracks["frame"].to_numpy()
    for lo in range(0, T - w - lmax + 1, s):
        # only the frames this window's origins and lags reach (the same displacements; a
        # periodic unwrap of the slice differs from the whole track's by whole boxes)
        span = (fr >= frame0 + lo) & (fr < frame0 + lo + w + lmax)
        st = lag_statistics(tracks[span], lags=lags, frame_interval=dt, box=box,
                            origins=(frame0 + lo, frame0 + lo + w))
        rows.append({"start": lo, "t_mid": (lo + 0.5 * (w + lmax)) * dt,
                     "density": float(np.mean(density[lo:lo + w + lmax])),
                     "alpha": fit_exponent(st.lag_time, st.msd)})
    return pd.DataFrame(rows)


#: ADDITIONAL, post hoc (chosen after the full run had been analysed; it does not replace
#: the definition above): the noise-floor-robust MSD exponent (:func:`robust_exponents`)
ROBUST = {"floor_lags": (20.0, 40.0), "factor": 10.0, "span": 4.0, "max_lag": 100.0}


def robust_exponents(tracks, exact, dt: float, density: np.ndarray, box=None) -> tuple[pd.DataFrame, float]:
    """ADDITIONAL (post hoc) noise-floor-robust MSD exponents, same windows of origins as
    :func:`sliding_exponents` (:data:`WINDOW` advanced by :data:`WINDOW_STEP`), lags up to
    ``ROBUST["max_lag"]``.

    The render's centroids differ from the model's by a pixelisation error that is
    correlated in time while a cell moves less than a pixel: the excess ``MSD_render -
    MSD_exact`` grows with lag and saturates (measured 1e-5 ... 1.5e-4 at lag 2, ~2e-4 from
    lag ~20 on). The floor ``F`` of a run is the median of that excess over every window
    and the lags ``ROBUST["floor_lags"]`` (its saturated value; a calibration against the
    model's exact centroids). Per window, the exponent is the slope of log MSD over lags
    ``[l0, span * l0]``, ``l0`` = the first lag >= 2 at which the render's MSD is at least
    ``factor * F``; NaN when ``span * l0`` exceeds ``max_lag`` (the render cannot resolve
    the exponent there). The same lags are fitted on the exact tracks (the check). Also
    stored: the MSDs at lags 2 and 10 (the pre-registered window's ends), render and exact.

    Returns ``(table, F)``."""
    from epitool.dynamics import lag_statistics

    T = len(density)
    w, s = int(round(WINDOW / dt)), int(round(WINDOW_STEP / dt))
    lm = int(round(ROBUST["max_lag"] / dt))
    lags = np.arange(1, lm + 1)
    t = lags * dt
    fr, fe = tracks["frame"].to_numpy(), exact["frame"].to_numpy()
    wins = []
    for lo in range(0, T - w - lm + 1, s):
        sr = lag_statistics(tracks[(fr >= lo) & (fr < lo + w + lm)], lags=lags, frame_interval=dt,
                            box=box, origins=(lo, lo + w))
        se = lag_statistics(exact[(fe >= lo) & (fe < lo + w + lm)], lags=lags, frame_interval=dt,
                            origins=(lo, lo + w))
        wins.append((lo, sr.set_index("lag").msd.reindex(lags).to_numpy(),
                     se.set_index("lag").msd.reindex(lags).to_numpy()))
    if not wins:
        return pd.DataFrame(), float("nan")
    fl = (t >= ROBUST["floor_lags"][0] - 1e-9) & (t <= ROBUST["floor_lags"][1] + 1e-9)
    F = float(np.nanmedian(np.array([a[fl] - b[fl] for _, a, b in wins])))
    rows = []
    i2, i10 = int(np.argmin(np.abs(t - ALPHA_LAGS[0]))), int(np.argmin(np.abs(t - ALPHA_LAGS[1])))
    for lo, a, b in wins:
        ok = np.flatnonzero(a >= ROBUST["factor"] * F)
        l0 = max(float(t[ok[0]]), ALPHA_LAGS[0]) if len(ok) else float("nan")
        hi = ROBUST["span"] * l0
        fit = np.isfinite(l0) and hi <= ROBUST["max_lag"] + 1e-9
        rows.append({"start": lo, "t_mid": (lo + 0.5 * (w + lm)) * dt,
                     "density": float(np.mean(density[lo:lo + w + lm])), "lag_lo": l0,
                     "lag_hi": hi if fit else float("nan"),
                     "alpha_robust": fit_exponent(t, a, l0, hi) if fit else float("nan"),
                     "alpha_robust_exact": fit_exponent(t, b, l0, hi) if fit else float("nan"),
                     "msd2": a[i2], "msd2_exact": b[i2], "msd10": a[i10], "msd10_exact": b[i10],
                     "floor": F})
    return pd.DataFrame(rows), F


def component_sizes(labels_in, focal, neighbor) -> np.ndarray:
    """Sizes of the connected components of the cells ``labels_in`` over the contact pairs
    (``focal``, ``neighbor``) restricted to them."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    lab = np.unique(np.asarray(labels_in))
    if lab.size == 0:
        return np.zeros(0, int)
    pos = {int(v): i for i, v in enumerate(lab)}
    keep = np.isin(focal, lab) & np.isin(neighbor, lab)
    a = np.array([pos[int(v)] for v in np.asarray(focal)[keep]], dtype=np.int64)
    b = np.array([pos[int(v)] for v in np.asarray(neighbor)[keep]], dtype=np.int64)
    g = coo_matrix((np.ones(a.size), (a, b)), shape=(lab.size, lab.size))
    _, comp = connected_components(g, directed=False)
    return np.bincount(comp)


def polygon_fractions(n_sides, lo: int = 3, hi: int = 10) -> dict:
    """Fractions of cells with ``lo .. hi`` sides (``hi`` collects everything above)."""
    s = np.clip(np.asarray(n_sides, int), lo, hi)
    c = np.bincount(s - lo, minlength=hi - lo + 1).astype(float)
    c /= max(c.sum(), 1.0)
    return {int(k): float(v) for k, v in zip(range(lo, hi + 1), c)}


# ---------------------------------------------------------------- simulation

def _division_sweep(out: Path, p: dict, Ahat: float, rates, scheduler, workers, name=None):
    import epimodel as em

    name = name or f"division_Ahat_{Ahat:g}"
    scene = out / f"{name}_scene.toml"
    scene.write_text(SCENE.format(cells=p["cells"], n0=float(p["n0"]), Ahat=float(Ahat),
                                  steps=int(round(p["t_end"] / DT)), every=int(p["every"])))
    table = em.sweep(scene, {"effects.division.r": list(rates), "run.seed": list(p["seeds"])},
                     out=out / f"sweep_{name}", scheduler=scheduler, workers=workers,
                     summaries=["final_n_cells", "pressure_fluctuation", "mean_shape_index"],
                     progress=False)
    table["Ahat"] = float(Ahat)
    table["folder"] = [str(Path(f"sweep_{name}") / x) for x in table["path"]]
    return table


def _quasistatic(out: Path, q: dict, scheduler, workers) -> pd.DataFrame:
    """The Figure 4b protocol at the listed densities (module docstring)."""
    import epimodel as em
    from .fig6 import _ppu

    parts = []
    for h in q["Ahat"]:
        scene = out / f"quasistatic_Ahat_{h:g}_scene.toml"
        # fig4's scene records no outlines; the image asphericity needs them
        scene.write_text(F4._scene_text(q["cells"], q["steps"], max(1, q["steps"] // 10), h)
                         .replace("polygons = false", "polygons = true"))
        folder = out / "sweep_quasistatic" / f"Ahat_{h:g}"
        t = em.sweep(scene, {"tissue.density": q["density"]}, out=folder, scheduler=scheduler,
                     workers=workers, summaries=["pressure_fluctuation", "mean_shape_index",
                                                 "final_n_cells"], progress=False)
        for d in t.to_dict("records"):
            row = {"Ahat": float(h), "density": float(d["tissue.density"]), "status": d["status"],
                   "error": d["error"], "pressure_fluctuation": d["pressure_fluctuation"],
                   "mean_shape_index": d["mean_shape_index"]}
            if d["status"] == "done":
                traj = em.Trajectory(folder / d["path"])
                row.update(F4.window_stats(traj))
                last = len(traj.frames) - 1
                movie, _, _ = em.render(traj, pixels_per_unit=_ppu(traj.box, q["ppu"]),
                                        channels=("inv_area",), frames=[last])
                from epitool import stages

                mc = stages.run_measure(movie).cells
                row["asphericity_image"] = float(mc.asphericity.mean())
                row["shape_index_image"] = float(mc.shape_index.mean())
            parts.append(row)
    return pd.DataFrame(parts)


def _compression(out: Path, q: dict, c: dict) -> pd.DataFrame:
    """Quasistatic box compression (:data:`PROTOCOL` ``compression``): the Figure 4b scene
    (hexagonal IC, no motility, no division, MCFL-I with tau = 1) relaxed ``q["steps"]``
    steps at the first density, then the box and every vertex are rescaled about the origin
    by ``sqrt(n / n')`` (an affine map: the periodic image offsets, topology and shapes are
    unchanged, areas scale by ``n / n'``) in density steps of ``c["dn"]``, each followed by
    ``c["relax"]`` steps; at each density of ``q["density"]`` a further ``c["measure"]``
    steps are recorded every ``c["every"]`` and averaged (pressure fluctuation = std over
    cells of the simulator's cell pressure, the vertex-tensor asphericity S57, as
    :func:`fig4.window_stats`). One tissue carries its history (A0, P0, T1s) through the
    whole compression; the model's own stepper (:func:`epimodel.simulate.advance`) does
    every step, nothing in the model is changed. No render: the 5a/5b quantities are the
    model's."""
    import epimodel as em
    from epimodel.simulate import State, _record, advance

    rows = []
    grid = [float(x) for x in q["density"]]
    for h in c["Ahat"]:
        path = out / f"compression_Ahat_{h:g}_scene.toml"
        path.write_text(F4._scene_text(q["cells"], q["steps"], max(1, q["steps"] // 10), h)
                        .replace("density = 1.0", f"density = {grid[0]!r}"))
        scene = em.Scene.from_toml(path)
        st = State(scene)
        t0 = time.perf_counter()
        advance(st, scene, int(q["steps"]))
        n_cur = grid[0]
        # the fine path: grid[0] -> grid[-1] in steps of dn, landing on every grid density
        path_n = []
        for a, b in zip(grid[:-1], grid[1:]):
            k = max(1, int(round((b - a) / c["dn"])))
            path_n += [a + (b - a) * (i + 1) / k for i in range(k)]
        for n_new in [grid[0]] + path_n:
            if n_new != n_cur:
                f = np.sqrt(n_cur / n_new)
                st.mesh.pos *= f
                st.mesh.box = st.mesh.box * f
                n_cur = n_new
                advance(st, scene, int(c["relax"]))
            if not any(np.isclose(n_new, g, atol=1e-9) for g in grid):
                continue
            ps, ka, qi = [], [], []
            for _ in range(int(c["measure"]) // int(c["every"])):
                advance(st, scene, int(c["every"]))
                fr = _record(st, scene)
                ps.append(float(np.std(fr["cell:pressure"])))
                ka.append(float(np.mean(fr["cell:asphericity"])))
                qi.append(float(np.mean(fr["cell:shape_index"])))
            rows.append({"Ahat": float(h), "density": float(n_new),
                         "density_box": float(st.mesh.n_cells / np.prod(st.mesh.box)),
                         "pressure_std_cells": float(np.mean(ps)), "asphericity": float(np.mean(ka)),
                         "shape_index": float(np.mean(qi)), "n_t1": int(st.counters[0]),
                         "step": int(st.step), "seconds": round(time.perf_counter() - t0, 2)})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------- analysis of one run

def analyse_run(traj, p: dict) -> dict:
    """Render one division run and measure it (module docstring). Returns a dict of tables:
    ``frames``, ``windows`` (image and exact), ``late``, ``ageing``, ``sk``, ``moran``,
    ``velocity`` (two snapshots) and scalars ``k``, ``box``."""
    import epimodel as em
    from epitool import contacts as ep_contacts
    from epitool import lisa, moran, stages
    from epitool.dynamics import lag_statistics
    from epimodel.render import true_contacts
    from .fig6 import _ppu

    fr = traj.frames
    box = traj.box
    area_box = float(box[0] * box[1])
    movie, truth, _ = em.render(traj, pixels_per_unit=_ppu(box, p["ppu"]), channels=("inv_area",))
    dt = float(movie.dt)
    T = movie.n_frames
    density = fr.n_cells.to_numpy() / area_box

    mc = stages.run_measure(movie).cells
    sim = traj.cells
    g_img = mc.groupby("frame")
    g_sim = sim.groupby("frame")
    frames = pd.DataFrame({
        "frame": np.arange(T), "time": fr.time.to_numpy(), "n_cells": fr.n_cells.to_numpy(),
        "density": density, "n_t2": fr.n_t2.to_numpy(),
        "pressure_fluctuation": g_sim.pressure.std(ddof=0).to_numpy(),
        "asphericity_model": g_sim.asphericity.mean().to_numpy(),
        "shape_index_model": g_sim.shape_index.mean().to_numpy(),
        "asphericity_image": g_img.asphericity.mean().reindex(range(T)).to_numpy(),
        "shape_index_image": g_img.shape_index.mean().reindex(range(T)).to_numpy(),
        "n_cells_image": g_img.size().reindex(range(T)).to_numpy(),
        "line_tension": (-GAMMA * sim.P0 / (K_AREA * sim.A0 ** 1.5)).groupby(sim.frame).mean().to_numpy(),
        "contractility": (GAMMA / (K_AREA * sim.A0)).groupby(sim.frame).mean().to_numpy(),
    })
    img_poly = pd.DataFrame([polygon_fractions(g.n_neighbors) for _, g in g_img]).reindex(range(T))
    for s in range(3, 11):
        frames[f"img_p{s}"] = img_poly[s].to_numpy()
        frames[f"sim_p{s}"] = (fr[f"p{s}"].to_numpy() if s < 10 else
                               fr[[f"p{k}" for k in range(10, 13)]].sum(axis=1).to_numpy())

    # dynamics on the render (tracking, MSD/Q/Fs, ageing, velocities, DH size)
    L = float(np.sqrt(area_box))
    grid = max(4, int(round(L / p["dh_box"])))
    ds = stages.DynamicsSettings(a=OVERLAP_A, max_lag=int(p["max_lag"]), ageing_windows=3,
                                 grid=grid, plots=False)
    dyn = stages.run_dynamics(movie, ds, cells=mc)
    het = dyn.heterogeneity.set_index("frame").reindex(range(T))
    frames["xi_cells"] = het.n_cells.to_numpy()
    frames["xi_area"] = frames.xi_cells / frames.density
    bx = dyn.box  # (Ly, Lx) of the periodic render
    lags = np.arange(1, min(int(p["max_lag"]), T - 1) + 1)
    late0 = int(2 * T // 3)
    late = lag_statistics(dyn.tracks, a=OVERLAP_A, k=dyn.k, lags=lags[lags < T - late0],
                          frame_interval=dt, box=bx, origins=(late0, T))
    ex = exact_tracks(traj)
    late_ex = lag_statistics(ex, lags=lags[lags < T - late0], frame_interval=dt,
                             origins=(late0, T))
    late["msd_exact"] = late_ex.set_index("lag").msd.reindex(late.lag).to_numpy()
    late["density_mean"] = float(density[late0:].mean())
    w_img = sliding_exponents(dyn.tracks, dt, density, box=bx)
    w_ex = sliding_exponents(ex, dt, density)
    windows = w_img.assign(alpha_exact=w_ex.alpha.to_numpy())
    robust, _ = robust_exponents(dyn.tracks, ex, dt, density, box=bx)

    # velocity snapshots at the lowest- and highest-density frames with velocities
    vf = dyn.velocity_field
    snaps = []
    have = np.unique(vf.frame.to_numpy())
    if len(have):
        for f in (int(have[min(len(have) - 1, 5)]), int(have[-1])):
            snaps.append(vf[vf.frame == f].assign(density=float(density[f])))
    velocity = pd.concat(snaps, ignore_index=True) if snaps else pd.DataFrame()

    # Moran / LISA of the measured mean inv_area on the render's contacts, and the exact
    # reference (true 1/A on the polygon contacts)
    sel = np.unique(np.linspace(0, T - 1, int(p["moran_frames"])).round().astype(int))
    con = ep_contacts(movie, frames=sel)
    vals = mc[mc.frame.isin(sel)].set_index(["frame", "label"])["mean_inv_area"]
    mo = moran(vals, con, permutations=999, seed=0)
    li = lisa(vals, con, permutations=999, seed=0)
    tc = true_contacts(traj, frames=sel)
    tc["frame"] = sel[tc.frame.to_numpy()]
    exact_vals = truth[truth.frame.isin(sel)].assign(inv=lambda d: 1.0 / d.area).set_index(
        ["frame", "label"])["inv"]
    mo_ex = moran(exact_vals, tc, permutations=0)
    # the exact values on the render's contacts: separates the value from the graph part
    mo_mix = moran(exact_vals, con, permutations=0)
    mrows = []
    for f in sel:
        lf = li[li.frame == f]
        cf = con[con.frame == f]
        row = {"frame": int(f), "time": float(fr.time.iloc[f]), "density": float(density[f]),
               "I": float(mo.set_index("frame").I.loc[f]),
               "p_sim": float(mo.set_index("frame").p_sim.loc[f]),
               "I_exact": float(mo_ex.set_index("frame").I.loc[f]),
               "I_exact_values_render_contacts": float(mo_mix.set_index("frame").I.loc[f]),
               "n_contacts_render": int((cf.focal < cf.neighbor).sum()),
               "n_contacts_exact": int(((tc.frame == f) & (tc.focal < tc.neighbor)).sum())}
        for cl in ("HH", "LL"):
            labs = lf.label[lf.cluster == cl].to_numpy()
            sizes = component_sizes(labs, cf.focal.to_numpy(), cf.neighbor.to_numpy())
            row[f"n_{cl}"] = int(labs.size)
            row[f"frac_{cl}"] = float(labs.size / max(len(lf), 1))
            row[f"mean_cluster_{cl}"] = float(sizes.mean()) if sizes.size else 0.0
            row[f"max_cluster_{cl}"] = int(sizes.max()) if sizes.size else 0
        row["frac_NS"] = float((lf.cluster == "NS").mean())
        mrows.append(row)
    return {"frames": frames, "windows": windows, "robust": robust, "late": late, "ageing": dyn.ageing,
            "sk": dyn.structure_factor, "moran": pd.DataFrame(mrows), "velocity": velocity,
            "k": dyn.k, "box": [float(b) for b in box], "grid": grid, "dt": dt}


def analyse_xi(traj, p: dict) -> pd.DataFrame:
    """Panel h on the larger box (:data:`PROTOCOL` ``xi_box``): render, measure, track and
    the dynamic-heterogeneity size per frame, exactly as :func:`analyse_run` (boxes of
    ~``dh_box`` units, top 20 %), without the rest of its analysis."""
    import epimodel as em
    from epitool import stages
    from .fig6 import _ppu

    fr = traj.frames
    box = traj.box
    area_box = float(box[0] * box[1])
    movie, _, _ = em.render(traj, pixels_per_unit=_ppu(box, p["ppu"]), channels=("inv_area",))
    T = movie.n_frames
    mc = stages.run_measure(movie).cells
    grid = max(4, int(round(np.sqrt(area_box) / p["dh_box"])))
    # heterogeneity needs only frame-to-frame velocities: short lags keep the MSD part cheap
    ds = stages.DynamicsSettings(a=OVERLAP_A, max_lag=5, ageing_windows=0, grid=grid, plots=False)
    dyn = stages.run_dynamics(movie, ds, cells=mc)
    het = dyn.heterogeneity.set_index("frame").reindex(range(T))
    density = fr.n_cells.to_numpy() / area_box
    return pd.DataFrame({"frame": np.arange(T), "time": fr.time.to_numpy(),
                         "n_cells": fr.n_cells.to_numpy(), "density": density,
                         "xi_cells": het.n_cells.to_numpy(),
                         "xi_area": het.n_cells.to_numpy() / density, "grid": grid,
                         "box_x": float(box[0]), "box_y": float(box[1])})


def analyse_slow(traj, p: dict) -> pd.DataFrame:
    """The slow-division runs (:data:`PROTOCOL` ``slow``) for panels 5a/5b: per frame the
    model's pressure fluctuation and vertex-tensor asphericity, and the ellipse asphericity
    and shape index measured on the render, as in :func:`analyse_run`."""
    import epimodel as em
    from epitool import stages
    from .fig6 import _ppu

    fr = traj.frames
    box = traj.box
    movie, _, _ = em.render(traj, pixels_per_unit=_ppu(box, p["ppu"]), channels=("inv_area",))
    T = movie.n_frames
    g_img = stages.run_measure(movie).cells.groupby("frame")
    sim = traj.cells
    g_sim = sim.groupby("frame")
    return pd.DataFrame({
        "frame": np.arange(T), "time": fr.time.to_numpy(), "n_cells": fr.n_cells.to_numpy(),
        "density": fr.n_cells.to_numpy() / float(box[0] * box[1]),
        "pressure_fluctuation": g_sim.pressure.std(ddof=0).to_numpy(),
        "asphericity_model": g_sim.asphericity.mean().to_numpy(),
        "shape_index_model": g_sim.shape_index.mean().to_numpy(),
        "asphericity_image": g_img.asphericity.mean().reindex(range(T)).to_numpy(),
        "shape_index_image": g_img.shape_index.mean().reindex(range(T)).to_numpy(),
        "line_tension": (-GAMMA * sim.P0 / (K_AREA * sim.A0 ** 1.5)).groupby(sim.frame).mean().to_numpy(),
        "contractility": (GAMMA / (K_AREA * sim.A0)).groupby(sim.frame).mean().to_numpy()})


# ---------------------------------------------------------------- binning, summary

BIN_COLUMNS = ("pressure_fluctuation", "asphericity_model", "asphericity_image",
               "shape_index_model", "shape_index_image", "line_tension", "contractility",
               "xi_cells", "xi_area") + tuple(f"img_p{s}" for s in range(3, 11)) + \
    tuple(f"sim_p{s}" for s in range(3, 11))


def bin_frames(frames: pd.DataFrame, width: float) -> pd.DataFrame:
    """Mean of every frame quantity per (Ahat, r, density bin), first per seed then over
    seeds (``*_std``: the spread over seeds; 0 with one seed)."""
    f = frames.copy()
    f["bin"] = np.floor(f.density / width) * width + width / 2
    keys = ["Ahat", "r", "bin"]
    cols = [c for c in BIN_COLUMNS if c in f.columns]
    per_seed = f.groupby(keys + ["seed"])[cols + ["density"]].mean().reset_index()
    m = per_seed.groupby(keys)[cols + ["density"]].mean()
    s = per_seed.groupby(keys)[cols].std(ddof=0).add_suffix("_std")
    n = per_seed.groupby(keys).size().rename("n_seeds")
    nf = f.groupby(keys).size().rename("n_frames")
    return pd.concat([m, s, n, nf], axis=1).reset_index()


def _monotonic(xs, ys, sign: int) -> bool | None:
    """True when ``ys`` ordered by ``xs`` is strictly monotonic in the direction ``sign``
    (None when fewer than two finite values)."""
    o = np.argsort(xs)
    y = np.asarray(ys, float)[o]
    y = y[np.isfinite(y)]
    if len(y) < 2:
        return None
    d = np.diff(y) * sign
    return bool((d > 0).all())


# ---------------------------------------------------------------- figures

def _colors(n):
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.85, max(n, 1))]


def _plot_ab(bins, qs, ng, Ahat, path, slow=None, comp=None):
    from epitool import plots

    fig, ax = plots.figure((13.0, 3.5), 1, 4)
    b = bins[bins.Ahat == Ahat]
    q = qs[(qs.Ahat == Ahat) & (qs.status == "done")].sort_values("density") if len(qs) else qs
    rs = sorted(b.r.unique())
    for col, r in zip(_colors(len(rs)), rs):
        g = b[b.r == r].sort_values("bin")
        for a, c in zip(ax, ("pressure_fluctuation", "asphericity_model", "asphericity_image",
                             "shape_index_image")):
            a.errorbar(g.density, g[c], yerr=g[f"{c}_std"], fmt="o-", ms=3, color=col,
                       label=f"r = {r:g}")
        for _, z in ng[(ng.Ahat == Ahat) & (ng.r == r)].iterrows():
            if np.isfinite(z.n_G):
                for a in ax[:3]:
                    a.axvline(z.n_G, color=col, ls=":", lw=1)
    if len(q):
        for a, c in zip(ax, ("pressure_std_cells", "asphericity", "asphericity_image",
                             "shape_index_image")):
            a.plot(q.density, q[c], "ks--", ms=4, label="constant density (r = 0)")
    if slow is not None and len(slow):
        for r, g in slow[slow.Ahat == Ahat].groupby("r"):
            g = g.sort_values("bin")
            for a, c in zip(ax, ("pressure_fluctuation", "asphericity_model", "asphericity_image",
                                 "shape_index_image")):
                a.errorbar(g.density, g[c], yerr=g[f"{c}_std"], fmt="D-", ms=3, color="tab:red",
                           label=f"slow division r = {r:g}")
    if comp is not None and len(comp):
        g = comp[comp.Ahat == Ahat].sort_values("density")
        # a compressed crystal has fluctuations at rounding level: drawn at the floor
        floor = 1e-4
        ax[0].plot(g.density, np.maximum(g.pressure_std_cells, floor), "v:", color="tab:blue", ms=4,
                   label=f"box compression (values < {floor:g} drawn at {floor:g})")
        ax[1].plot(g.density, g.asphericity, "v:", color="tab:blue", ms=4, label="box compression")
    ax[0].set_yscale("log")
    for a, t in zip(ax, ("Fig. 5a: pressure fluctuation (model)", "Fig. 5b: <kappa> vertex tensor (model, S57)",
                         "<kappa> ellipse, measured on the render (S58)", "shape index, measured")):
        a.set_xlabel("cell density n")
        a.set_title(t, fontsize=8)
    ax[0].legend(fontsize=6)
    fig.suptitle(f"Ahat = {Ahat:g}; dotted: n_G(r) from the MSD exponent (render tracks)", fontsize=8)
    return plots.save(ax, path)


def _plot_si10(bins, qs, p, path):
    from epitool import plots

    fig, ax = plots.figure((13.0, 3.5), 1, 4)
    b = bins[np.isclose(bins.r, p["other_r"])]
    hs = sorted(b.Ahat.unique())
    for col, h in zip(_colors(len(hs)), hs):
        g = b[b.Ahat == h].sort_values("bin")
        ax[0].plot(g.density, g.pressure_fluctuation, "o-", ms=3, color=col, label=f"Ahat = {h:g}")
        ax[1].plot(g.density, g.asphericity_model, "o-", ms=3, color=col)
        ax[2].plot(g.density, g.line_tension, "o-", ms=3, color=col)
        ax[3].plot(g.density, g.contractility, "o-", ms=3, color=col)
    ax[0].set_yscale("log")
    for a, t in zip(ax, ("SI 10b: pressure fluctuation", "SI 10d: <kappa> (model)",
                         "SI 10e: line tension -Gamma P0/(K A0^1.5)", "SI 10e: contractility Gamma/(K A0)")):
        a.set_xlabel("cell density n")
        a.set_title(t, fontsize=8)
    ax[0].legend(fontsize=6)
    fig.suptitle(f"r = {p['other_r']:g}", fontsize=8)
    return plots.save(ax, path)


def _plain_log_ticks(ax):
    """No labels on the minor ticks of log axes (they overlap at small figure sizes)."""
    from matplotlib.ticker import NullFormatter

    for a in np.ravel(ax):
        a.xaxis.set_minor_formatter(NullFormatter())
        a.yaxis.set_minor_formatter(NullFormatter())


def _plot_de(late, windows, Ahat, path):
    from epitool import plots

    fig, ax = plots.figure((13.0, 3.5), 1, 4)
    L = late[late.Ahat == Ahat]
    W = windows[windows.Ahat == Ahat]
    rs = sorted(L.r.unique())
    for col, r in zip(_colors(len(rs)), rs):
        g = L[(L.r == r) & (L.seed == L[L.r == r].seed.min())]
        ax[0].loglog(g.lag_time, g.msd, "-", color=col, label=f"r = {r:g}")
        ax[1].semilogx(g.lag_time, g.q, "-", color=col)
        ax[2].semilogx(g.lag_time, g.fs, "-", color=col)
        for s, w in W[W.r == r].groupby("seed"):
            ax[3].plot(w.density, w.alpha, "o-", ms=3, color=col)
    ax[3].axhline(ALPHA_G, color="k", lw=0.8)
    ax[0].legend(fontsize=6)
    for a, t, xl in zip(ax, ("Fig. 5d: MSD, late origins", "Fig. 5e: Q (a = 0.1)", "Fs(k_peak)",
                             f"MSD exponent (lags {ALPHA_LAGS[0]:g}-{ALPHA_LAGS[1]:g}) vs n"),
                        ("lag", "lag", "lag", "density n")):
        a.set_title(t, fontsize=8)
        a.set_xlabel(xl)
    _plain_log_ticks(ax)
    return plots.save(ax, path)


def _plot_noise_floor(late, robust, ng, Ahat, path):
    """The render's localisation excess against its MSD (late window and per window) and
    the ADDITIONAL noise-floor-robust exponents (:func:`robust_exponents`)."""
    from epitool import plots

    fig, ax = plots.figure((13.0, 3.5), 1, 4)
    L = late[late.Ahat == Ahat]
    R = robust[robust.Ahat == Ahat]
    rs = sorted(L.r.unique())
    for col, r in zip(_colors(len(rs)), rs):
        g = L[(L.r == r) & (L.seed == L[L.r == r].seed.min())]
        g = g[g.lag_time <= 40]
        ax[0].loglog(g.lag_time, g.msd, "-", color=col, label=f"render r = {r:g}")
        ax[0].loglog(g.lag_time, g.msd_exact, ":", color=col)
        ax[0].loglog(g.lag_time, g.msd - g.msd_exact, "--", color=col)
        w = R[R.r == r]
        ax[1].plot(w.density, (w.msd2 - w.msd2_exact) / w.msd2, "o", ms=3, color=col)
        ax[1].plot(w.density, (w.msd10 - w.msd10_exact) / w.msd10, "s", ms=3, mfc="none", color=col)
        for _, ws in w.groupby("seed"):
            ax[2].plot(ws.density, ws.alpha_robust, "o-", ms=3, color=col)
            ax[3].plot(ws.density, ws.alpha_robust - ws.alpha_robust_exact, "o", ms=3, color=col)
        for _, z in ng[(ng.Ahat == Ahat) & (ng.r == r) & (ng.tracks == "render_robust")].iterrows():
            if np.isfinite(z.n_G):
                ax[2].axvline(z.n_G, color=col, ls=":", lw=1)
    ax[0].axvspan(ALPHA_LAGS[0], ALPHA_LAGS[1], color="0.9")
    ax[2].axhline(ALPHA_G, color="k", lw=0.8)
    ax[0].legend(fontsize=6)
    for a, t, xl in zip(ax, ("late MSD: render -, exact :, excess render - exact -- (grey: lags 2-10)",
                             "excess / render MSD at lag 2 (o) and 10 (s)",
                             "ADDITIONAL post hoc: noise-floor-robust exponent (dotted: its n_G)",
                             "robust exponent: render - exact"),
                        ("lag", "density n", "density n", "density n")):
        a.set_title(t, fontsize=7)
        a.set_xlabel(xl)
    _plain_log_ticks(ax[:1])
    return plots.save(ax, path)


def _plot_ageing(ag, sk, k, path):
    from epitool import plots

    fig, ax = plots.figure((10.0, 3.3), 1, 3)
    for col, (t0, g) in zip(_colors(ag.t_origin.nunique()), ag.groupby("t_origin")):
        ax[0].semilogx(g.lag_time, g.q, "-", color=col, label=f"origins from frame {t0}")
        ax[1].semilogx(g.lag_time, g.fs, "-", color=col)
    ax[2].plot(sk.k, sk.s, "-")
    if k:
        ax[2].axvline(k, color="r", lw=0.8)
    ax[0].legend(fontsize=6)
    for a, t in zip(ax, ("Fig. 5f / T11: Q by time origin", "T13: Fs(k_peak) by time origin",
                         "T12: S(k), time-averaged")):
        a.set_title(t, fontsize=8)
    _plain_log_ticks(ax)
    return plots.save(ax, path)


def _plot_gh(vel, bins, Ahat, path, xi_bins=None):
    from epitool import plots

    fig, ax = plots.figure((14.5, 3.5), 1, 4)
    for a, (f, g) in zip(ax[:2], vel.groupby("frame")):
        a.quiver(g.x, g.y, g.vx, g.vy, g.speed, cmap="viridis")
        a.set_aspect("equal")
        a.set_title(f"Fig. 5g: velocity field, n = {g.density.iloc[0]:.2f}", fontsize=8)
    b = bins[bins.Ahat == Ahat]
    for col, (r, g) in zip(_colors(b.r.nunique()), b.groupby("r")):
        g = g.sort_values("bin")
        ax[2].plot(g.density, g.xi_cells, "o-", ms=3, color=col, label=f"xi_cells r = {r:g}")
        ax[2].plot(g.density, g.xi_area, "s--", ms=3, color=col)
    ax[2].set_xlabel("density n")
    ax[2].set_title("Fig. 5h: xi_cells (-) and xi_area = xi_cells / n (--)", fontsize=8)
    ax[2].legend(fontsize=6)
    if xi_bins is not None and len(xi_bins):
        for col, (r, g) in zip(_colors(xi_bins.r.nunique()), xi_bins.groupby("r")):
            g = g.sort_values("bin")
            ax[3].errorbar(g.density, g.xi_cells, yerr=g.xi_cells_std, fmt="o-", ms=3, color=col,
                           label=f"xi_cells r = {r:g}")
            ax[3].errorbar(g.density, g.xi_area, yerr=g.xi_area_std, fmt="s--", ms=3, color=col,
                           label="xi_area")
        ax[3].set_xlabel("density n")
        ax[3].set_title(f"Fig. 5h, larger box ({int(xi_bins.n_seeds.max())} seed(s), bars: spread)",
                        fontsize=8)
        ax[3].legend(fontsize=6)
    return plots.save(ax, path)


def _plot_moran(mo, Ahat, path):
    from epitool import plots

    fig, ax = plots.figure((10.0, 3.3), 1, 3)
    m = mo[mo.Ahat == Ahat]
    for col, (r, g) in zip(_colors(m.r.nunique()), m.groupby("r")):
        g = g.sort_values("density")
        ax[0].plot(g.density, g.I, "o-", ms=3, color=col, label=f"render r = {r:g}")
        ax[0].plot(g.density, g.I_exact, "x", ms=5, color=col)
        ax[1].plot(g.density, g.n_HH + g.n_LL, "o-", ms=3, color=col)
        ax[2].plot(g.density, g.mean_cluster_HH, "o-", ms=3, color=col)
        ax[2].plot(g.density, g.mean_cluster_LL, "s--", ms=3, color=col)
    for a, t in zip(ax, ("Fig. 3d counterpart: global Moran's I of 1/A (x: exact)",
                         "Fig. 3c: cells in HH + LL clusters",
                         "mean connected cluster size (cells): HH -, LL --")):
        a.set_title(t, fontsize=8)
        a.set_xlabel("density n")
    ax[0].legend(fontsize=6)
    return plots.save(ax, path)


def _plot_polygons(bins, Ahat, path):
    from epitool import plots

    b = bins[bins.Ahat == Ahat]
    rs = sorted(b.r.unique())
    fig, ax = plots.figure((3.6 * len(rs) + 0.5, 3.3), 1, len(rs), squeeze=False)
    for a, r in zip(ax[0], rs):
        g = b[b.r == r].sort_values("bin")
        for col, s in zip(_colors(6), range(4, 10)):
            a.plot(g.density, g[f"img_p{s}"], "o-", ms=3, color=col, label=f"{s} sides")
            a.plot(g.density, g[f"sim_p{s}"], "x", ms=4, color=col)
        for s, v in GIBSON.items():
            a.axhline(v, color="k", ls=":", lw=0.8)
        a.set_title(f"T10: polygon fractions, r = {r:g} (x: exact)", fontsize=8)
        a.set_xlabel("density n")
    ax[0][0].legend(fontsize=6)
    return plots.save(ax, path)


def line_tension_frames(density: np.ndarray, n0: float) -> list[int]:
    """Frames of the Fig. 5i colour maps (fixed before the maps were looked at): the first
    frame at or above 1.5 ``n0`` (low n: past the hexagonal start, when A0 and P0 have
    begun to follow the areas), the frame nearest the middle of that density and the last
    one (intermediate), and the last frame (high n)."""
    d = np.asarray(density, float)
    lo = int(np.argmax(d >= 1.5 * n0)) if (d >= 1.5 * n0).any() else 0
    hi = len(d) - 1
    mid = int(np.argmin(np.abs(d - 0.5 * (d[lo] + d[hi]))))
    return sorted({lo, mid, hi})


def _plot_5i(traj, frames, path, r):
    """Fig. 5i: each cell painted with its line tension ``Lambda = -Gamma P0 / (K A0^{3/2})``
    (model, per cell: the SI's normalised line tension) at the ``frames`` listed, periodic
    copies drawn and clipped to the box; one colour bar per panel (the spatial contrast
    within a frame is ~10x smaller than the change between frames). Returns ``(path,
    table)``: the table holds, per frame and cell, the value read back from the drawn
    :class:`~matplotlib.collections.PolyCollection` (``plotted``), so a test can compare
    what is on the image with the model's cell table."""
    from matplotlib.collections import PolyCollection

    from epitool import plots

    box = np.asarray(traj.box, float)
    c = traj.cells
    area_box = float(box[0] * box[1])
    fig, ax = plots.figure((4.2 * len(frames), 3.9), 1, len(frames), squeeze=False)
    rows = []
    for a, f in zip(ax[0], frames):
        fnum = int(traj.frames.frame.iloc[f])
        ids, polys = traj.polygons(fnum)
        cf = c[c.frame == fnum].set_index("cell_id").loc[np.asarray(ids)]
        lam = (-GAMMA * cf.P0 / (K_AREA * cf.A0 ** 1.5)).to_numpy()
        verts, owner = [], []
        for i, poly in enumerate(polys):
            q = np.asarray(poly, float)
            # every periodic copy that can reach the box (outlines leave it by < a cell)
            for sx in (-1, 0, 1):
                for sy in (-1, 0, 1):
                    v = q + np.array([sx * box[0], sy * box[1]])
                    if (v[:, 0].max() > 0 and v[:, 0].min() < box[0]
                            and v[:, 1].max() > 0 and v[:, 1].min() < box[1]):
                        verts.append(v)
                        owner.append(i)
        owner = np.array(owner)
        pc = PolyCollection(verts, array=lam[owner], cmap="magma", edgecolors="k",
                            linewidths=0.2)
        a.add_collection(pc)
        a.set_xlim(0, box[0])
        a.set_ylim(0, box[1])
        a.set_aspect("equal")
        cb = a.figure.colorbar(pc, ax=a, shrink=0.85)
        cb.set_label(r"line tension $\bar\Lambda = -\Gamma P_0 / (K A_0^{3/2})$ (dimensionless)",
                     fontsize=7)
        n = len(ids) / area_box
        a.set_title(f"Fig. 5i: r = {r:g}, t = {float(traj.frames.time.iloc[f]):g}, n = {n:.2f}",
                    fontsize=8)
        a.set_xlabel("x (model length)")
        a.set_ylabel("y (model length)")
        drawn = np.asarray(pc.get_array(), float)
        first = np.unique(owner, return_index=True)[1]
        rows.append(pd.DataFrame({"frame": f, "time": float(traj.frames.time.iloc[f]),
                                  "density": n, "cell_id": np.asarray(ids),
                                  "plotted": drawn[first],
                                  "copies_equal": [bool(np.all(drawn[owner == i] == drawn[first[i]]))
                                                   for i in range(len(ids))]}))
    plots.save(ax, path)
    return path, pd.concat(rows, ignore_index=True)


# ---------------------------------------------------------------- run

def _json(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.bool_):
        return bool(v)
    return str(v)



def _analyse_done(out: Path, runs: pd.DataFrame, fn, p: dict, name: str, seconds: dict):
    """``fn(trajectory, p)`` of every finished run of the sweep table ``runs``, labelled
    with its Â, r, seed and T2 count, written as ``{name}_frames.parquet`` with its density
    bins ``{name}_bins.parquet``; the time goes into ``seconds[f"{name}_analysis"]``.
    Returns the two tables."""
    import epimodel as em

    t = time.perf_counter()
    parts = []
    for d in runs.to_dict("records"):
        if d["status"] != "done":
            continue
        tr = em.Trajectory(out / d["folder"])
        parts.append(fn(tr, p).assign(Ahat=float(d["Ahat"]), r=float(d["effects.division.r"]),
                                      seed=int(d["run.seed"]), t2=int((tr.events.kind == "t2").sum())))
    frames = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    bins = bin_frames(frames, p["bin"]) if len(frames) else pd.DataFrame()
    frames.to_parquet(out / f"{name}_frames.parquet")
    bins.to_parquet(out / f"{name}_bins.parquet")
    seconds[f"{name}_analysis"] = round(time.perf_counter() - t, 2)
    return frames, bins


def run(out, *, quick: bool = False, scheduler=None, workers=None) -> dict:
    """Regenerate Figure 5 (a-b, d-h), SI Fig. 10 and SI T10-T13 into ``out`` (module
    docstring).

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
        Summary: n_G per (Ahat, r) and whether it decreases with r, late MSD exponents,
        Moran's I render vs exact, polygon fractions, T2 counts, files, seconds.
    """
    import epimodel as em

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    P = PROTOCOL[bool(quick)]
    p = P["division"]
    seconds = {}

    t = time.perf_counter()
    tables = [_division_sweep(out, p, p["Ahat"], p["r"], scheduler, workers)]
    for h in p["other_Ahat"]:
        tables.append(_division_sweep(out, p, h, [p["other_r"]], scheduler, workers))
    runs = pd.concat(tables, ignore_index=True)
    seconds["division_simulations"] = round(time.perf_counter() - t, 2)

    # panel h on the larger box (the paper's 20 x 20 against its 10 x 10)
    t = time.perf_counter()
    xb = P["xi_box"]
    xi_runs = _division_sweep(out, {**p, "cells": xb["cells"], "seeds": xb["seeds"]}, p["Ahat"],
                              xb["r"], scheduler, workers, name=f"xi_box_Ahat_{p['Ahat']:g}")
    seconds["xi_box_simulations"] = round(time.perf_counter() - t, 2)

    # the second quasistatic protocol: slow division (and the box-compression check)
    t = time.perf_counter()
    sl = P["slow"]
    slow_runs = _division_sweep(out, {**p, "t_end": sl["t_end"], "every": sl["every"]}, p["Ahat"],
                                sl["r"], scheduler, workers, name=f"slow_division_Ahat_{p['Ahat']:g}")
    seconds["slow_division_simulations"] = round(time.perf_counter() - t, 2)
    t = time.perf_counter()
    comp = _compression(out, P["quasistatic"], P["compression"])
    comp.to_parquet(out / "compression.parquet")
    seconds["compression"] = round(time.perf_counter() - t, 2)

    t = time.perf_counter()
    qs = _quasistatic(out, P["quasistatic"], scheduler, workers)
    qs.to_parquet(out / "quasistatic.parquet")
    seconds["quasistatic"] = round(time.perf_counter() - t, 2)

    t = time.perf_counter()
    acc = {k: [] for k in ("frames", "windows", "robust", "late", "ageing", "sk", "moran", "velocity")}
    run_rows, ng_rows, extra = [], [], {}
    for d in runs.to_dict("records"):
        key = {"Ahat": float(d["Ahat"]), "r": float(d["effects.division.r"]), "seed": int(d["run.seed"])}
        row = {**key, "status": d["status"], "error": d["error"], "wall_seconds": d["wall_seconds"]}
        if d["status"] != "done":
            run_rows.append(row)
            continue
        traj = em.Trajectory(out / d["folder"])
        ta = time.perf_counter()
        res = analyse_run(traj, p)
        ev = traj.events
        row.update({"n_start": int(traj.frames.n_cells.iloc[0]), "n_end": int(traj.frames.n_cells.iloc[-1]),
                    "density_end": float(res["frames"].density.iloc[-1]),
                    "divisions": int((ev.kind == "division").sum()), "t2": int((ev.kind == "t2").sum()),
                    "k_peak": res["k"], "grid": res["grid"], "analysis_seconds": round(time.perf_counter() - ta, 2)})
        run_rows.append(row)
        for name in acc:
            tab = res[name]
            if tab is not None and len(tab):
                acc[name].append(tab.assign(**key))
        w = res["windows"]
        for src, col in (("render", "alpha"), ("exact", "alpha_exact")):
            n_g, status = glass_density(w.density.to_numpy(), w[col].to_numpy())
            ng_rows.append({**key, "tracks": src, "n_G": n_g, "status": status})
        rb = res["robust"]
        for src, col in (("render_robust", "alpha_robust"), ("exact_robust", "alpha_robust_exact")):
            n_g, status = glass_density(rb.density.to_numpy(), rb[col].to_numpy()) if len(rb) else (float("nan"), "not_reached")
            ng_rows.append({**key, "tracks": src, "n_G": n_g, "status": status})
        late = res["late"]
        extra[(key["Ahat"], key["r"], key["seed"])] = {
            "late_alpha": fit_exponent(late.lag_time, late.msd),
            "late_alpha_exact": fit_exponent(late.lag_time, late.msd_exact),
            "late_density": float(late.density_mean.iloc[0]) if len(late) else float("nan")}
    seconds["analysis"] = round(time.perf_counter() - t, 2)

    xi_frames, xi_bins = _analyse_done(out, xi_runs, analyse_xi, p, "xi_box", seconds)
    slow_frames, slow_bins = _analyse_done(out, slow_runs, analyse_slow, p, "slow_division", seconds)

    cat = {k: (pd.concat(v, ignore_index=True) if v else pd.DataFrame()) for k, v in acc.items()}
    runs_t = pd.DataFrame(run_rows)
    runs_t = runs_t.merge(pd.DataFrame([{"Ahat": a, "r": r, "seed": s, **v} for (a, r, s), v in extra.items()])
                          if extra else pd.DataFrame(columns=["Ahat", "r", "seed"]), on=["Ahat", "r", "seed"], how="left")
    ng = pd.DataFrame(ng_rows)
    bins = bin_frames(cat["frames"], p["bin"]) if len(cat["frames"]) else pd.DataFrame()
    runs_t.to_parquet(out / "runs.parquet")
    ng.to_parquet(out / "n_G.parquet")
    bins.to_parquet(out / "bins.parquet")
    names = {"frames": "frames", "windows": "windows", "robust": "windows_robust", "late": "late_dynamics", "ageing": "ageing",
             "sk": "structure_factor", "moran": "moran", "velocity": "velocity_snapshots"}
    for k, v in cat.items():
        v.to_parquet(out / f"{names[k]}.parquet")

    # figures
    files = {}
    h = float(p["Ahat"])
    if len(bins):
        files["5ab"] = _plot_ab(bins, qs, ng[ng.tracks == "render"], h, out / "fig5ab_pressure_asphericity.png",
                                slow_bins, comp)
        files["SI10"] = _plot_si10(bins, qs, p, out / "SI10_Ahat_tension.png")
        files["T10"] = _plot_polygons(bins, h, out / "T10_polygons.png")
        files["5gh"] = _plot_gh(cat["velocity"][(cat["velocity"].Ahat == h) &
                                                (cat["velocity"].r == max(p["r"]))
                                                & (cat["velocity"].seed == p["seeds"][0])], bins, h,
                                out / "fig5gh_heterogeneity.png", xi_bins)
    if len(cat["late"]):
        files["5de"] = _plot_de(cat["late"], cat["windows"], h, out / "fig5de_msd_q.png")
        ag = cat["ageing"]
        sel = (ag.Ahat == h) & (ag.r == max(p["r"])) & (ag.seed == p["seeds"][0])
        sk = cat["sk"]
        sks = sk[(sk.Ahat == h) & (sk.r == max(p["r"])) & (sk.seed == p["seeds"][0])]
        kk = runs_t[(runs_t.Ahat == h) & (runs_t.r == max(p["r"])) & (runs_t.seed == p["seeds"][0])].k_peak
        files["5f"] = _plot_ageing(ag[sel], sks, float(kk.iloc[0]) if len(kk) else None,
                                   out / "fig5f_ageing.png")
    if len(cat["robust"]):
        files["noise_floor"] = _plot_noise_floor(cat["late"], cat["robust"], ng, h, out / "fig5_noise_floor.png")
    if len(cat["moran"]):
        files["3cd"] = _plot_moran(cat["moran"], h, out / "fig3cd_moran_model.png")
    ref = runs[np.isclose(runs.Ahat, h) & np.isclose(runs["effects.division.r"], p["map_r"])
               & (runs["run.seed"] == p["seeds"][0]) & (runs.status == "done")]
    if len(ref):
        traj = em.Trajectory(out / ref.folder.iloc[0])
        dens = traj.frames.n_cells.to_numpy() / float(np.prod(traj.box))
        files["5i"], maps = _plot_5i(traj, line_tension_frames(dens, p["n0"]),
                                     out / "fig5i_line_tension.png", p["map_r"])
        maps.assign(Ahat=h, r=p["map_r"], seed=p["seeds"][0]).to_parquet(out / "line_tension_maps.parquet")

    # summary
    main = ng[(ng.Ahat == h) & (ng.tracks == "render")].groupby("r").n_G.mean()
    main_ex = ng[(ng.Ahat == h) & (ng.tracks == "exact")].groupby("r").n_G.mean()
    la = runs_t[runs_t.Ahat == h].groupby("r").late_alpha.mean() if "late_alpha" in runs_t else pd.Series(dtype=float)
    mo = cat["moran"]
    summary = {
        "n_G": {f"{r:g}": float(v) for r, v in main.items()},
        "n_G_exact_tracks": {f"{r:g}": float(v) for r, v in main_ex.items()},
        # ADDITIONAL, post hoc (ROBUST; does not replace n_G above)
        "n_G_robust_additional": {f"{r:g}": float(v) for r, v in
                                  ng[(ng.Ahat == h) & (ng.tracks == "render_robust")].groupby("r").n_G.mean().items()},
        "n_G_robust_exact_tracks": {f"{r:g}": float(v) for r, v in
                                    ng[(ng.Ahat == h) & (ng.tracks == "exact_robust")].groupby("r").n_G.mean().items()},
        "xi_box": {"cells": int(xb["cells"]), "box": [float(xi_frames.box_x.iloc[0]), float(xi_frames.box_y.iloc[0])]
                   if len(xi_frames) else None, "runs": int(len(xi_runs)),
                   "failed": int((xi_runs.status != "done").sum()),
                   "t2": int(xi_frames.groupby("seed").t2.first().sum()) if len(xi_frames) else 0,
                   "xi_cells_max_bin": float(xi_bins.xi_cells.max()) if len(xi_bins) else float("nan")},
        "slow_division": {"r": [float(x) for x in sl["r"]], "failed": int((slow_runs.status != "done").sum()),
                          "density_end": float(slow_frames.groupby("seed").density.last().mean())
                          if len(slow_frames) else float("nan"),
                          "t2": int(slow_frames.groupby("seed").t2.first().sum()) if len(slow_frames) else 0},
        "compression_pressure_std_max": float(comp.pressure_std_cells.max()) if len(comp) else float("nan"),
        "n_G_status": {f"{a:g}/{r:g}/{s}/{t}": st for a, r, s, t, st in
                       ng[["Ahat", "r", "seed", "tracks", "status"]].itertuples(index=False)},
        "n_G_decreases_with_r": _monotonic(main.index.to_numpy(), main.to_numpy(), -1),
        "late_msd_exponent": {f"{r:g}": float(v) for r, v in la.items()},
        "late_msd_exponent_decreases_with_r": _monotonic(la.index.to_numpy(), la.to_numpy(), -1),
        "moran_I_render_minus_exact_max": float((mo.I - mo.I_exact).abs().max()) if len(mo) else float("nan"),
        "runs": int(len(runs_t)), "runs_failed": int((runs_t.status != "done").sum()),
        "t2_total": int(runs_t.t2.fillna(0).sum()) if "t2" in runs_t else 0,
        "density_end": {f"{a:g}/{r:g}/{s}": float(x) for a, r, s, x in
                        runs_t[["Ahat", "r", "seed", "density_end"]].itertuples(index=False)}
        if "density_end" in runs_t else {},
        "files": {k: Path(v).name for k, v in files.items()},
        "seconds": round(time.perf_counter() - t0, 2), "seconds_by_part": seconds,
        "quick": bool(quick),
    }
    record = {"figure": 5, **summary, "protocol": P,
              "criteria": {"alpha_lags": ALPHA_LAGS, "alpha_G": ALPHA_G, "window": WINDOW,
                           "window_step": WINDOW_STEP, "overlap_a": OVERLAP_A, "gibson": GIBSON}}
    (out / "figure.json").write_text(json.dumps(record, indent=1, default=_json) + "\n")
    return {k: summary[k] for k in ("n_G", "n_G_decreases_with_r", "late_msd_exponent",
                                    "moran_I_render_minus_exact_max", "runs_failed", "t2_total",
                                    "files", "seconds")}
