"""Reference twins of the effect kernels of :mod:`epimodel.feedback` and :mod:`epimodel.division`.

A plain NumPy reference for the tests (``tests/test_model_effects.py``) and the benchmarks
(``bench_effects`` times the kernels against it). Written from the equations (docs/design.md
§5), vectorised over cells, independent of the kernels' loops: the MCFL-I step is the
closed-form solution of the linear relaxation, the MCFL-II step the same Strang splitting
spelled out with arrays, the coupled-motility force is assembled per vertex as the mean
over its three cells (vertex -> cells from the half-edges). Also the drivers the tests and
the benchmark share (:func:`_run_cell`, :func:`_reference`). Not part of the public API.
"""

from __future__ import annotations

import math

import numpy as np


def p_bound(A, Ahat):
    return 1.0 / (1.0 + (np.asarray(A) / Ahat) ** 2)


def mcfl1_step(dt, area, A0, P0, Ahat, a0, q0hat, tau_A, tau_P):
    pb = p_bound(area, Ahat)
    tA, tP = 2 * a0 * pb, 2 * q0hat * np.sqrt(a0) * (1 - pb)
    eA = np.exp(-dt / tau_A) if tau_A > 0 else 0.0
    eP = np.exp(-dt / tau_P) if tau_P > 0 else 0.0
    return tA + (A0 - tA) * eA, tP + (P0 - tP) * eP


def _d_exact(D, A, t, tau_D, beta, D0):
    k = 1 + beta * (A - 1)
    lam = k / tau_D
    small = np.abs(lam * t) < 1e-8
    ks = np.where(small, 1.0, k)
    ds = D0 / ks
    return np.where(small, D + t * (D0 - k * D) / tau_D, ds + (D - ds) * np.exp(-lam * t))


def _rhs(M, E, D, a, b, c):
    return a - (b + 1) * M + c * M * M * E, b * M - c * M * M * E - D * E


def mcfl2_step(dt, area, A0, P0, M, E, D, alpha, beta, tau_D, a, b, c, D0, E0, tau_A, tau_P):
    d = _d_exact(D, area, dt / 2, tau_D, beta, D0)
    # stiff cells (growing D): as many RK4 substeps as dt times the Jacobian's infinity
    # norm at the step's start, when that exceeds 1
    rho = np.maximum(np.abs(2 * c * M * E - (b + 1)) + c * M * M, np.abs(b - 2 * c * M * E) + c * M * M + d)
    nsub = np.where(rho * dt > 1.0, np.ceil(rho * dt), 1.0)
    h = dt / nsub
    M1, E1 = M.copy(), E.copy()
    for s in range(int(nsub.max(initial=1))):
        on = s < nsub
        k1 = _rhs(M1, E1, d, a, b, c)
        k2 = _rhs(M1 + h / 2 * k1[0], E1 + h / 2 * k1[1], d, a, b, c)
        k3 = _rhs(M1 + h / 2 * k2[0], E1 + h / 2 * k2[1], d, a, b, c)
        k4 = _rhs(M1 + h * k3[0], E1 + h * k3[1], d, a, b, c)
        M1 = np.where(on, M1 + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]), M1)
        E1 = np.where(on, E1 + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]), E1)
    D1 = _d_exact(d, area, dt / 2, tau_D, beta, D0)
    de = alpha * ((E + E1) / 2 - E0)
    fA = 1 - np.exp(-dt / tau_A)
    fP = 1 - np.exp(-dt / tau_P)
    A1 = A0 - de * fA
    return A1, P0 - np.where(A1 > 0, de / (2 * np.sqrt(np.abs(A1))) * fP, 0.0), M1, E1, D1


def coupled_motility_force(mesh, area, theta, v0, Ahat):
    """(V, 2): each vertex gets the mean of v(A_c) p_c over its three cells."""
    V = mesh.n_vertices
    F = np.zeros((V, 2))
    v = 2 * v0 * (1 - p_bound(area, Ahat))
    p = np.stack([np.cos(theta), np.sin(theta)], axis=1) * v[:, None]
    cells_of_vertex = [[] for _ in range(V)]
    for h in range(mesh.n_half_edges):
        cells_of_vertex[mesh.he_origin[h]].append(mesh.he_cell[h])
    for i, cs in enumerate(cells_of_vertex):
        assert len(cs) == 3
        F[i] = p[cs].mean(0)
    return F


# --- drivers shared by tests/test_model_effects.py and benchmarks/bench_effects.py --------
# (kept here, not in the test file, so the benchmark runs without pytest installed)

def _feedback():
    from epimodel import feedback as fb

    return fb


M2 = _feedback().Mcfl2()
M2P = dict(alpha=M2.alpha, beta=M2.beta, tau_D=M2.tau_D, a=M2.a, b=M2.b, c=M2.c, D0=M2.D0,
           E0=M2.fixed_point()[1])


def _mcfl2_args(tau_A=120.0, tau_P=120.0, **over):
    p = dict(M2P, **over)
    return (p["alpha"], p["beta"], p["tau_D"], p["a"], p["b"], p["c"], p["D0"], p["E0"], 0.0,
            tau_A, tau_P)


def _run_cell(area, steps, dt=0.01, A0=None, P0=None, M=None, E=None, D=None, tau=120.0,
              Ahat=1.5, record=1, **over):
    """Integrate MCFL-I + II for cells at fixed ``area`` with the kernels; E every ``record``."""
    fb = _feedback()
    area = np.asarray(area, dtype=float)
    C = area.size
    m0, e0 = M2.fixed_point()
    A0 = np.full(C, 1.0) if A0 is None else A0.copy()
    P0 = np.full(C, 3.9) if P0 is None else P0.copy()
    M = np.full(C, m0 * 1.1) if M is None else M.copy()
    E = np.full(C, e0) if E is None else E.copy()
    D = np.full(C, M2.D0) if D is None else D.copy()
    noise = np.zeros((C, 0))
    out = []
    args = _mcfl2_args(tau, tau, **over)
    for s in range(steps):
        fb._mcfl1_update(dt, noise, 0, area, area, A0, P0, Ahat, 1.0, 3.9, tau, tau)
        fb._mcfl2_update(dt, noise, 0, area, area, A0, P0, M, E, D, *args)
        if (s + 1) % record == 0:
            out.append(E.copy())
    return np.array(out), (A0, P0, M, E, D)


def _reference(area, t_end, y0, Ahat=1.5, tau=120.0):
    """scipy DOP853 solution of MCFL-I + II at fixed area (the reference of the kernels)."""
    from scipy.integrate import solve_ivp

    p = M2P

    def f(t, y):
        M, E, D, A0, P0 = y
        pb = 1 / (1 + (area / Ahat) ** 2)
        de = p["alpha"] * (E - p["E0"])
        return [p["a"] - (p["b"] + 1) * M + p["c"] * M * M * E,
                p["b"] * M - p["c"] * M * M * E - D * E,
                (-(D - p["D0"]) - p["beta"] * D * (area - 1)) / p["tau_D"],
                (-(A0 - 2 * pb) - de) / tau,
                (-(P0 - 7.8 * (1 - pb)) - de / (2 * math.sqrt(A0))) / tau]

    s = solve_ivp(f, (0, t_end), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    return s.y[:, -1]
