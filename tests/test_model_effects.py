"""epimodel feedback effects: MCFL-I, MCFL-II (Brusselator ERK), motility coupled to MCFL-I.

Kernels against their NumPy twins (epimodel._reference.effects), ODE steps against the
analytic solution / scipy solve_ivp at fixed area, the calibrated ERK period, oscillation
death under compression, polarity autocorrelation, the MCFL-I jamming density and the
floppy-to-rigid jump of a simulated tissue, scene validation.
"""

import math

import numpy as np
import pytest

import epimodel as em
from epimodel import effects as eff_mod
from epimodel import feedback as fb
from epimodel.mechanics import geometry
from epimodel.stepper import stepper_source
from epitool.errors import InputError

from epimodel._reference import effects as naive

from epimodel._reference.effects import M2, M2P, _mcfl2_args, _reference, _run_cell


def _period(x, dt):
    """Mean period from upward mean crossings of the second half of ``x``."""
    x = x[len(x) // 2:]
    m = x.mean()
    up = np.flatnonzero((x[:-1] < m) & (x[1:] >= m))
    frac = (m - x[up]) / (x[up + 1] - x[up])
    t = (up + frac) * dt
    return np.diff(t).mean()


# ---- MCFL-I ----------------------------------------------------------------------------

@pytest.mark.parametrize("dt,tau_A,tau_P", [(0.01, 120.0, 120.0), (0.01, 0.01, 0.005), (0.5, 0.0, 2.0)])
def test_mcfl1_kernel_matches_twin(rng, dt, tau_A, tau_P):
    C = 257
    area = rng.uniform(0.2, 3.0, C)
    A0, P0 = rng.uniform(0.5, 2, C), rng.uniform(2, 5, C)
    ref = naive.mcfl1_step(dt, area, A0, P0, 1.3, 1.1, 3.9, tau_A, tau_P)
    fb._mcfl1_update(dt, np.zeros((C, 0)), 0, area, area, A0, P0, 1.3, 1.1, 3.9, tau_A, tau_P)
    np.testing.assert_allclose(A0, ref[0], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(P0, ref[1], rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("tau", [120.0, 1.0, 0.01, 0.001])
def test_mcfl1_exact_relaxation_at_fixed_area(tau):
    """At fixed A the step is the exact solution, for tau >> dt, tau ~ dt and tau < dt."""
    dt, steps = 0.01, 500
    area = np.array([0.6, 1.0, 1.7])
    A0 = np.full(3, 1.0)
    P0 = np.full(3, 3.9)
    for _ in range(steps):
        fb._mcfl1_update(dt, np.zeros((3, 0)), 0, area, area, A0, P0, 1.5, 1.0, 3.9, tau, tau)
    tA, tP = fb.mcfl1_targets(area, 1.5)
    t = dt * steps
    e = math.exp(-t / tau)
    np.testing.assert_allclose(A0, tA + (1.0 - tA) * e, rtol=1e-12)
    np.testing.assert_allclose(P0, tP + (3.9 - tP) * e, rtol=1e-12)


def test_mcfl1_targets_and_jamming_density():
    A = np.array([0.5, 1.5, 3.0])
    A0, P0 = fb.mcfl1_targets(A, 1.5)
    pb = 1 / (1 + (A / 1.5) ** 2)
    np.testing.assert_allclose(A0, 2 * pb)
    np.testing.assert_allclose(P0, 7.8 * (1 - pb))
    assert fb.bound_fraction(1.5, 1.5) == 0.5
    for Ahat in (0.9, 1.5, 2.0):
        nJ = fb.jamming_density(Ahat)
        assert nJ * Ahat == pytest.approx(1.0315, abs=5e-5)
        a0, p0 = fb.mcfl1_targets(1.0 / nJ, Ahat)
        assert p0 / math.sqrt(a0) == pytest.approx(3.722, rel=1e-12)


# ---- MCFL-II ---------------------------------------------------------------------------

def test_brusselator_fixed_point():
    for (a, b, c, D) in [(M2.a, M2.b, M2.c, M2.D0), (1.0, 2.0, 1.0, 0.0), (0.7, 3.0, 2.0, 0.4)]:
        m, e = fb.brusselator_fixed_point(a, b, c, D)
        f, g = fb._bruss_rhs(m, e, D, a, b, c)
        assert abs(f) < 1e-12 and abs(g) < 1e-12 and m > 0 and e > 0
    assert fb.brusselator_fixed_point(1.0, 2.0, 1.0, 0.0) == (1.0, 2.0)
    # E0 = NaN in the scene means the fixed point
    names = fb.Mcfl2.param_names()
    assert fb.Mcfl2().params()[names.index("E0")] == pytest.approx(M2.fixed_point()[1])
    assert fb.Mcfl2(E0=0.5).params()[names.index("E0")] == 0.5


@pytest.mark.parametrize("dt", [0.01, 0.2])
def test_mcfl2_kernel_matches_twin(rng, dt):
    C = 101
    area = rng.uniform(0.5, 1.5, C)
    A0, P0 = rng.uniform(0.5, 2, C), rng.uniform(2, 5, C)
    M, E, D = rng.uniform(0.5, 2, C), rng.uniform(0.5, 4, C), rng.uniform(0.05, 0.3, C)
    area[0] = 1.0 - 1.0 / M2.beta  # k = 0: the linear-growth branch of the D step
    p = M2P
    ref = naive.mcfl2_step(dt, area, A0, P0, M, E, D, p["alpha"], p["beta"], p["tau_D"], p["a"],
                           p["b"], p["c"], p["D0"], p["E0"], 120.0, 90.0)
    fb._mcfl2_update(dt, np.zeros((C, 0)), 0, area, area, A0, P0, M, E, D, *_mcfl2_args(120.0, 90.0))
    for got, want in zip((A0, P0, M, E, D), ref):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-14)


def test_mcfl2_stays_stable_in_a_compressed_cell():
    """A cell held at A = 0.5 < 1 - 1/beta has no fixed point of D: D grows as exp(0.044 t)
    (tau_D = 10) and the -D E decay of ERK becomes stiff. A single RK4 step per time step
    diverged once D dt > 2.78 (the Figure 6 division run came within 2.44 of it); the
    substeps keep M, E bounded and on a stiff (Radau) solution: M to 1e-10, E within the
    splitting's lag of D over half a step (lambda_D dt / 2 = 2.2e-4 at dt = 0.01), halving
    with dt."""
    from scipy.integrate import solve_ivp

    p = dict(M2P, tau_D=10.0)
    A, t_end = 0.5, 200.0
    m0, e0 = M2.fixed_point()

    def f(t, y):
        M, E, D = y
        return [p["a"] - (p["b"] + 1) * M + p["c"] * M * M * E, p["b"] * M - p["c"] * M * M * E - D * E,
                (-(D - p["D0"]) - p["beta"] * D * (A - 1)) / p["tau_D"]]

    ref = solve_ivp(f, (0, t_end), [m0 * 1.1, e0, M2.D0], method="Radau", rtol=1e-13, atol=1e-16).y[:, -1]
    errs = []
    for dt in (0.02, 0.01):
        hist, (_, _, M, E, D) = _run_cell([A], int(round(t_end / dt)), dt=dt, record=100, tau_D=10.0)
        assert np.isfinite(hist).all() and hist.min() > 0 and hist.max() < 4
        assert D[0] * dt > 20        # far past the single step's stability limit
        assert M[0] == pytest.approx(ref[0], rel=1e-9)
        errs.append(abs(E[0] / ref[1] - 1))
    assert errs[1] < 2.5e-4 and 1.8 < errs[0] / errs[1] < 2.3


@pytest.mark.parametrize("tau,tol", [(120.0, 1e-5), (0.5, 1e-2), (0.01, 2e-2)])
def test_mcfl1_mcfl2_against_solve_ivp(tau, tol):
    """Fixed area 0.9: the coupled M, E, D, A0, P0 against DOP853; error falls with dt.
    (M, E, D, A0 converge at second order; P0 at first order because its forcing
    coefficient 1/(2 sqrt(A0)) is taken at the end of the step -- see bench_effects.)"""
    m0, e0 = M2.fixed_point()
    y0 = [m0 * 1.1, e0, M2.D0, 1.0, 3.9]
    t_end = 20.0
    ref = _reference(0.9, t_end, y0, tau=tau)
    errs = []
    for dt in (0.04, 0.02, 0.01):
        _, st = _run_cell([0.9], int(round(t_end / dt)), dt=dt, tau=tau)
        got = np.array([st[2][0], st[3][0], st[4][0], st[0][0], st[1][0]])
        errs.append(np.abs(got - ref).max())
    assert errs[2] < tol
    assert errs[0] > errs[1] > errs[2]


def test_calibrated_period_and_oscillation_death():
    """Isolated uncompressed cell: period 9 (calibrated); sustained compression kills it."""
    dt = 0.01
    E, st = _run_cell([1.0, 0.8], 60000, dt=dt, record=10, tau=1e9, alpha=0.0)
    T = _period(E[:, 0], 10 * dt)
    assert abs(T - 9.0) < 0.1  # calibration target 9 +- 0.5 (benchmarks/calibrate_mcfl2.py)
    late = E[-500:]  # the last 50 time units, minus the slow drift of the fixed point with D
    t = np.arange(500.0)
    late = late - np.array([np.polyval(np.polyfit(t, late[:, j], 2), t) for j in range(2)]).T
    amp = late.max(0) - late.min(0)
    assert amp[0] > 1.0
    assert amp[1] < 1e-3 * amp[0]  # D -> D0 / (1 - 0.2 beta) pushes the focus past the Hopf point
    m, e = fb.brusselator_fixed_point(M2.a, M2.b, M2.c, st[4][1])  # settled on the fixed point
    assert st[3][1] == pytest.approx(e, rel=1e-3)
    assert st[4][1] > M2.D0 * 1.5


# ---- motility ---------------------------------------------------------------------------

@pytest.mark.parametrize("kernel,extra", [(fb._fmotility_update, (1.5,)),
                                          (eff_mod._motility_update, ())])
def test_polarity_autocorrelation_decays_as_exp_minus_Dr_t(kernel, extra):
    rng = np.random.default_rng(5)
    C, dt, Dr, steps = 20000, 0.01, 0.5, 300
    theta = rng.uniform(0, 2 * np.pi, C)
    th0 = theta.copy()
    acf = []
    for s in range(steps):
        kernel(dt, rng.standard_normal((C, 1)), 0, None, None, None, None, theta, 0.1, Dr, *extra)
        if (s + 1) % 50 == 0:
            acf.append(np.cos(theta - th0).mean())
    t = dt * 50 * np.arange(1, len(acf) + 1)
    want = np.exp(-Dr * t)
    sigma = np.sqrt((1 + np.exp(-4 * Dr * t)) / 2 - want ** 2) / np.sqrt(C)
    assert (np.abs(np.array(acf) - want) < 4 * sigma).all()


def test_coupled_motility_force_matches_twin(rng):
    m = em.voronoi_mesh(40, seed=2, lloyd=1)
    area, perim, _ = geometry(m)
    area = area.copy()
    theta = rng.uniform(0, 2 * np.pi, m.n_cells)
    F = np.zeros((m.n_vertices, 2))
    ws = em.Workspace(m)
    geometry(m, ws)
    fb._fmotility_force(F, m.pos, m.he_origin, m.he_next, m.he_cell, m.cell_he, ws.dvec, ws.elen,
                        area, perim, theta, 0.125, 0.5, 1.3)
    ref = naive.coupled_motility_force(m, area, theta, 0.125, 1.3)
    np.testing.assert_allclose(F, ref, rtol=1e-13, atol=1e-15)
    # at A = Ahat the speed is v0: a single uniform polarity gives |F| = v0 on every vertex
    F[:] = 0.0
    fb._fmotility_force(F, m.pos, m.he_origin, m.he_next, m.he_cell, m.cell_he, ws.dvec, ws.elen,
                        np.full(m.n_cells, 1.3), perim, np.full(m.n_cells, 0.7), 0.125, 0.5, 1.3)
    np.testing.assert_allclose(np.hypot(F[:, 0], F[:, 1]), 0.125, rtol=1e-13)


# ---- the simulated tissue ---------------------------------------------------------------

def _qs_scene(Ahat, f, steps=15000):
    n = f * fb.jamming_density(Ahat)
    return em.Scene.from_dict({
        "tissue": {"cells": 100, "density": n, "initial": "hexagonal", "noise": 0.15, "seed": 1},
        "run": {"steps": steps}, "record": {"every": steps, "polygons": False},
        "effects": {"mcfl1": {"Ahat": Ahat, "tau_A": 1.0, "tau_P": 1.0}}})


def test_quasistatic_floppy_to_rigid_jump():
    """MCFL-I, no motility/division, fixed density, Ahat = 0.9: floppy (zero pressure
    fluctuations and perimeter energy) at 0.85 n_J, rigid and heterogeneous at 1.5 n_J."""
    out = {}
    for f in (0.85, 1.5):
        tr = em.simulate(_qs_scene(0.9, f))
        last = tr.cells[tr.cells.frame == tr.cells.frame.max()]
        eper = 0.5 * 0.38 * ((last.perimeter - last.P0) ** 2).mean()
        out[f] = (tr.frames.pressure_std.iloc[-1], eper)
        if f < 1:  # steady floppy state: A0, P0 sit on the constitutive relations
            tA, tP = fb.mcfl1_targets(last.area.to_numpy(), 0.9)
            np.testing.assert_allclose(last.A0, tA, rtol=1e-6)
            np.testing.assert_allclose(last.P0, tP, rtol=1e-6)
    assert out[0.85][0] < 1e-4 and out[0.85][1] < 1e-6
    assert out[1.5][0] > 0.1 and out[1.5][1] > 1e-2


def test_rigidity_density_is_the_root_of_p0_over_sqrt_area():
    # the closed-form bisection against an independent root of the constitutive relations
    from scipy.optimize import brentq

    qc = math.sqrt(8 * math.sqrt(3))
    for Ahat in (0.7, 0.9, 1.0, 1.1, 1.4):
        def g(A):
            return fb.mcfl1_targets(A, Ahat)[1] / math.sqrt(A) - qc
        A = brentq(g, 1e-9, math.sqrt(3) * Ahat, xtol=1e-15, rtol=1e-15)  # high-density root
        assert fb.rigidity_density(Ahat) == pytest.approx(1 / A, rel=1e-12)
        # at n_R the target shape index at the actual area is the hexagon's
        assert fb.mcfl1_targets(A, Ahat)[1] / math.sqrt(A) == pytest.approx(qc, rel=1e-12)
    assert math.isnan(fb.rigidity_density(1.5))  # P0(A)/sqrt(A) < 3.722 at every density
    # n_R = n_J exactly where A = A0(A) at n_J (both with the exact hexagon q_c)
    Ahat_eq = brentq(lambda a: fb.rigidity_density(a) / fb.jamming_density(a, q_c=qc) - 1,
                     1.0, 1.1, xtol=1e-14)
    A_J = 1 / fb.jamming_density(Ahat_eq, q_c=qc)
    assert fb.mcfl1_targets(A_J, Ahat_eq)[0] == pytest.approx(A_J, rel=1e-9)


def _qs_state(Ahat, n, steps=8000):
    tr = em.simulate(em.Scene.from_dict({
        "tissue": {"cells": 100, "density": n, "initial": "hexagonal", "noise": 0.15, "seed": 1},
        "run": {"steps": steps}, "record": {"every": steps, "polygons": False},
        "effects": {"mcfl1": {"Ahat": Ahat, "tau_A": 1.0, "tau_P": 1.0}}}))
    last = tr.cells[tr.cells.frame == tr.cells.frame.max()]
    return (float(tr.frames.pressure_std.iloc[-1]),
            float(0.5 * 0.38 * ((last.perimeter - last.P0) ** 2).mean()))


def _floppy(ps, ep):
    return ps < 1e-4 and ep < 1e-6


def _rigid(ps, ep):
    return ps > 1e-3 and ep > 5e-4


@pytest.mark.parametrize("Ahat", [1.0, 1.1])
def test_quasistatic_rigidity_onset_follows_n_R_not_n_J(Ahat):
    """Two Ahat on either side of 1.0632 (where n_R = n_J): floppy at 0.93 n_R and rigid
    at 1.035 n_R for both, so the onset sits at the same n / n_R; at n_J itself the
    Ahat = 1.0 tissue is floppy (n_J = 0.947 n_R) and the Ahat = 1.1 tissue rigid
    (n_J = 1.034 n_R): the paper's q0 = P0/sqrt(A0) = 3.722 does not mark it."""
    nR, nJ = fb.rigidity_density(Ahat), fb.jamming_density(Ahat)
    assert _floppy(*_qs_state(Ahat, 0.93 * nR))
    assert _rigid(*_qs_state(Ahat, 1.035 * nR))
    at_nJ = _qs_state(Ahat, nJ)
    assert (_floppy if Ahat < 1.0632 else _rigid)(*at_nJ), at_nJ


def test_scene_with_mcfl1_mcfl2_and_coupled_motility_runs_and_records():
    s = em.Scene.from_dict({"tissue": {"cells": 64}, "run": {"steps": 600, "seed": 4},
                            "record": {"every": 200},
                            "effects": {"mcfl1": {"Ahat": 1.5}, "mcfl2": {},
                                        "motility_mcfl1": {}}})
    assert s.effects["motility_mcfl1"].Ahat == 1.5
    assert s.effects["mcfl2"].tau_A == 120.0
    tr = em.simulate(s)
    c = tr.cells
    for k in ("M", "E", "D", "theta", "A0", "P0"):
        assert np.isfinite(c[k]).all()
    first = c[c.frame == 0]
    m0, e0 = M2.fixed_point()
    assert (np.abs(first.M / m0 - 1) <= 0.2 + 1e-12).all() and first.D.eq(M2.D0).all()
    assert c[c.frame == c.frame.max()].A0.std() > 0  # per-cell feedback acted


def test_absent_effects_cost_nothing():
    src = stepper_source("euler", [])
    assert "feedback" not in src and "division" not in src
    src = stepper_source("euler", [fb.Mcfl1()])
    assert src.count("import _mcfl1_update as _e0_update") == 1
    assert src.count("_e0_update(") == 1  # one call per step, nothing else
    assert "_mcfl2" not in src and "_fmotility" not in src


@pytest.mark.parametrize("effects,match", [
    ({"mcfl2": {}}, "list \\[effects.mcfl1\\] before"),
    ({"mcfl2": {}, "mcfl1": {}}, "list \\[effects.mcfl1\\] before"),
    ({"motility_mcfl1": {}}, "takes Ahat from"),
    ({"mcfl1": {}, "motility_mcfl1": {}, "motility": {}}, "not both"),
    ({"mcfl1": {"Ahat": 1.5}, "motility_mcfl1": {"Ahat": 2.0}}, "differs"),
    ({"mcfl1": {}, "mcfl2": {"tau_A": 5.0}}, "differs"),
    ({"mcfl1": {"tau_A": -1.0}}, "tau_A must be"),
    ({"mcfl1": {"Ahat": 0.0}}, "Ahat must be"),
    ({"mcfl1": {}, "mcfl2": {"a": -1.0}}, "a must be"),
    ({"mcfl1": {}, "mcfl2": {"beta": float("nan")}}, "beta must be"),
])
def test_bad_feedback_scenes(effects, match):
    with pytest.raises(InputError, match=match):
        em.Scene.from_dict({"effects": effects})
