"""Mechanochemical feedback loops (the paper's SI III.B, docs/design.md §5) as composable effects.

``mcfl1`` (:class:`Mcfl1`)
    per-cell preferred area and perimeter relax to area-dependent targets (SI S49-S50)::

        tau_A dA0/dt = -(A0 - 2 a0 p_b(A))
        tau_P dP0/dt = -(P0 - 2 q0hat sqrt(a0) (1 - p_b(A))),   p_b = 1 / (1 + (A / Ahat)^2)

``mcfl2`` (:class:`Mcfl2`)
    a Brusselator ERK oscillator with a degrader, coupled to the cell area (SI S51)::

        dM/dt = a - (b + 1) M + c M^2 E
        dE/dt = b M - c M^2 E - D E
        tau_D dD/dt = -(D - D0) - beta D (A - 1)

    and back to the mechanics: the A0 and P0 equations of ``mcfl1`` gain
    ``-alpha (E - E0)`` and ``-alpha (E - E0) / (2 sqrt(A0))`` (the SI's form; the main text
    prints ``sqrt(A0)`` without the 2 -- we follow the SI). Requires ``mcfl1`` listed before it.

``motility_mcfl1`` (:class:`FeedbackMotility`)
    self-propulsion whose speed is ``v(A) = 2 v0 (1 - p_b(A))`` (main text, eq. after S50):
    the motility of :class:`epimodel.effects.Motility` coupled to MCFL-I. Use it instead of
    ``motility`` when the cell speed follows the stress-fibre fraction.

Integrators (stable for any ``tau / dt``, including ``tau ~ dt`` and ``tau >> dt``):

* the A0, P0 and D equations are linear at frozen area and ERK; each step applies their
  *exact* solution over ``dt`` (exponential relaxation ``x <- x* + (x - x*) exp(-dt/tau)``).
  The ``mcfl2`` forcing of A0, P0 is added as ``-alpha (E - E0) (1 - exp(-dt/tau))``, which
  together with the ``mcfl1`` step is the exact solution of the combined linear equation
  (superposition), with E taken at the midpoint of the step; the P0 forcing coefficient
  ``1/(2 sqrt(A0))`` uses A0 at the end of the step (first order in dt, with an error
  coefficient proportional to dA0/dt: ~3e-6 at dt = 0.01 for tau = 120; exact in the
  limit tau << dt where P0 follows A0 instantly). If a strong, fast ERK forcing drives A0
  to <= 0 (possible only for tau_A of the order of the ERK period or less, since
  alpha (E - E0) can exceed A0*), the P0 forcing is skipped for that cell and step;
* M, E: classical fourth-order Runge-Kutta with D and A frozen within the step, inside a
  Strang splitting (half step of D, RK4 of M and E, half step of D): second order for M, E,
  D and A0 (the error-versus-dt table is in ``benchmarks/bench_effects.py``).

Defaults. ``Ahat = 1.5`` (the paper's main-text value), ``a0 = 1``, ``q0hat = 3.9``,
``tau_A = tau_P = tau_D = 120``, ``alpha = 2.25``, ``beta = 2.88``. The paper gives no
Brusselator constants: ``a, b, c, D0`` are calibrated so that an isolated cell at A = 1 has a
limit cycle of period 9 time units (18 min at 2 min per unit): ``a = 1.12088, b = 3,
c = 1, D0 = 0.1``; a sustained compression below A = 0.9116 (the Hopf point, with
beta = 2.88) kills the oscillation (``benchmarks/calibrate_mcfl2.py``, docs/model_effects.md).
``E0`` defaults to NaN, meaning the fixed point of E at D = D0 (computed by
:func:`brusselator_fixed_point`). Initial ``M, E`` are the fixed point plus a uniform random
perturbation of relative size ``init_spread`` per cell (so cells start out of phase),
``D = D0``. A0 and P0 start at the scene's mechanics values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from epitool.errors import InputError

from .effect import Effect
from .effects import Motility
from .kernels import _sincos


# --- MCFL-I ----------------------------------------------------------------------------

@njit(cache=True)
def _mcfl1_update(dt, noise, k0, area, perim, A0, P0, Ahat, a0, q0hat, tau_A, tau_P):
    eA = math.exp(-dt / tau_A) if tau_A > 0.0 else 0.0
    eP = math.exp(-dt / tau_P) if tau_P > 0.0 else 0.0
    sa = 2.0 * q0hat * math.sqrt(a0)
    ih = 1.0 / Ahat
    for c in range(A0.shape[0]):
        x = area[c] * ih
        pb = 1.0 / (1.0 + x * x)
        ta = 2.0 * a0 * pb
        tp = sa * (1.0 - pb)
        A0[c] = ta + (A0[c] - ta) * eA
        P0[c] = tp + (P0[c] - tp) * eP


def bound_fraction(area, Ahat: float):
    """p_b(A) = 1 / (1 + (A / Ahat)^2) (SI S43), elementwise."""
    x = np.asarray(area, dtype=np.float64) / Ahat
    return 1.0 / (1.0 + x * x)


def mcfl1_targets(area, Ahat: float, a0: float = 1.0, q0hat: float = 3.9):
    """Constitutive targets ``(A0*, P0*)`` of MCFL-I at cell area(s) ``area`` (SI S50)."""
    pb = bound_fraction(area, Ahat)
    return 2.0 * a0 * pb, 2.0 * q0hat * math.sqrt(a0) * (1.0 - pb)


def jamming_density(Ahat: float, a0: float = 1.0, q0hat: float = 3.9, q_c: float = 3.722) -> float:
    """Density ``n_J`` at which ``q0 = P0*/sqrt(A0*)`` equals ``q_c`` for a uniform tissue
    (A = 1/n). With ``x = A/Ahat``: ``q0 = sqrt(2) q0hat x^2 / sqrt(1 + x^2)``, solved in
    closed form for ``x^2``; ``n_J = 1 / (x Ahat)`` (= 1.0315 / Ahat for the defaults)."""
    # q0^2 = 2 q0hat^2 x^4 / (1 + x^2)  ->  2 q0hat^2 y^2 - q^2 y - q^2 = 0 with y = x^2
    k = q_c * q_c / (2.0 * q0hat * q0hat)
    y = 0.5 * (k + math.sqrt(k * k + 4.0 * k))  # q0 does not depend on a0 (sqrt(a0) cancels)
    return 1.0 / (math.sqrt(y) * Ahat)


def rigidity_density(Ahat: float, a0: float = 1.0, q0hat: float = 3.9,
                     q_c: float = math.sqrt(8.0 * math.sqrt(3.0))) -> float:
    """Density ``n_R`` above which a uniform hexagonal MCFL-I tissue at fixed density
    (A = 1/n, A0 and P0 on their constitutive relations) is rigid: where the target shape
    index at the *actual* area, ``P0(A)/sqrt(A)``, falls to the hexagon's ``q_c``.

    Why not ``n_J`` (:func:`jamming_density`, the paper's ``P0/sqrt(A0) = 3.722``): at fixed
    density every area-preserving deformation keeps each cell's ``A`` and hence its ``A0``
    and ``P0``; the perimeter term then has a zero-energy deformation iff ``P0`` exceeds the
    hexagon's perimeter ``q_c sqrt(A)``, and the area term is convex, so the honeycomb is
    floppy for ``P0(A) > q_c sqrt(A)`` and rigid below -- the zero of the paper's own shear
    modulus S44, ``G ~ 12 - 2 P0 / a`` with side ``a``, i.e. ``P0 = 6 a``. The two criteria
    coincide only where ``A = A0(A)``: at ``n_J``, ``A0 = 2 a0 / (1 + x_J^2)`` (= 1.0315
    for the defaults) for every Ahat, so ``n_R = n_J`` at ``Ahat = 1.0632`` only;
    ``n_R / n_J`` = 1.149 at Ahat 0.9, 1.056 at 1.0, 0.967 at 1.1, and for Ahat above
    1.426 ``P0(A)/sqrt(A) <= 4.445/sqrt(Ahat)`` never reaches ``q_c``: rigid at every
    density (returns NaN). Measured (tests/test_model_effects.py, bench_effects table 4):
    the simulated onset sits at the same ``n / n_R`` for every Ahat tried, not at the same
    ``n / n_J``. Returns the highest-density root (the floppy window's upper end)."""
    # P0(A)/sqrt(A) = 2 q0hat sqrt(a0) x^2 / ((1 + x^2) sqrt(x Ahat)), x = A / Ahat: rises
    # for x < sqrt(3), falls after; the rigid side at high density is x below the first root
    k = q_c * math.sqrt(Ahat) / (2.0 * q0hat * math.sqrt(a0))

    def g(x):
        return x ** 1.5 / (1.0 + x * x) - k

    xm = math.sqrt(3.0)
    if g(xm) <= 0.0:
        return float("nan")
    lo, hi = 0.0, xm  # g(0) = -k < 0 < g(xm): bisection to machine precision
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if g(mid) > 0.0:
            hi = mid
        else:
            lo = mid
    return 1.0 / (0.5 * (lo + hi) * Ahat)


@dataclass
class Mcfl1(Effect):
    """MCFL-I: A0, P0 relax to ``2 a0 p_b(A)`` and ``2 q0hat sqrt(a0) (1 - p_b(A))``.

    Parameters: ``Ahat`` (feedback strength), ``a0``, ``q0hat``, ``tau_A``, ``tau_P`` (time
    units; 0 = follow the targets instantaneously). No fields of its own: it evolves the
    simulation's per-cell ``A0`` and ``P0``.
    """

    Ahat: float = 1.5
    a0: float = 1.0
    q0hat: float = 3.9
    tau_A: float = 120.0
    tau_P: float = 120.0

    name: ClassVar[str] = "mcfl1"
    module: ClassVar[str] = "epimodel.feedback"
    update: ClassVar[str | None] = "_mcfl1_update"

    def validate(self):
        for k in ("Ahat", "a0", "q0hat"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"effects.mcfl1: {k} must be a finite number > 0 (got {v})")
        for k in ("tau_A", "tau_P"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"effects.mcfl1: {k} must be a finite number >= 0 (got {v})")


# --- motility coupled to MCFL-I --------------------------------------------------------

@njit(inline="always")
def _fmotility_cell_force(c, A, P, theta, v0, Dr, Ahat):
    # v(A) = 2 v0 (1 - p_b) = 2 v0 x^2 / (1 + x^2), x = A / Ahat; mean over a vertex's 3 cells
    # (v(A_c) p_c / 3 summed over them; the stepper adds it in its own walk)
    x = A * (1.0 / Ahat)
    x2 = x * x
    s = 2.0 * v0 * x2 / (1.0 + x2) / 3.0
    sn, cs = _sincos(theta[c])
    return s * cs, s * sn


@njit(inline="always")
def _fmotility_cell_update(c, dt, noise, k0, area, perim, A0, P0, theta, v0, Dr, Ahat):
    amp = math.sqrt(2.0 * Dr * dt)
    theta[c] += amp * noise[c, k0]


@njit(cache=True)
def _fmotility_force(F, pos, he_origin, he_next, he_cell, cell_he, dvec, elen, area, perim,
                     theta, v0, Dr, Ahat):
    # the whole-array form of the protocol; the vertex walk repeats effects._motility_force
    # on purpose: numba's on-disk cache does not notice when a callee in another file
    # changes, so kernels stay self-contained (_sincos is inlined from epimodel.kernels)
    for c in range(cell_he.shape[0]):
        fx, fy = _fmotility_cell_force(c, area[c], perim[c], theta, v0, Dr, Ahat)
        h0 = cell_he[c]
        h = h0
        while True:
            a = he_origin[h]
            F[a, 0] += fx
            F[a, 1] += fy
            h = he_next[h]
            if h == h0:
                break


@njit(cache=True)
def _fmotility_update(dt, noise, k0, area, perim, A0, P0, theta, v0, Dr, Ahat):
    amp = math.sqrt(2.0 * Dr * dt)
    for c in range(theta.shape[0]):
        theta[c] += amp * noise[c, k0]


@dataclass
class FeedbackMotility(Motility):
    """Self-propulsion with speed ``v(A) = 2 v0 (1 - p_b(A))`` (motility coupled to MCFL-I).

    ``Ahat`` defaults to NaN = the ``Ahat`` of the scene's ``mcfl1`` effect (filled in when the
    scene is validated); an explicit value different from mcfl1's is an error.
    """

    Ahat: float = float("nan")

    name: ClassVar[str] = "motility_mcfl1"
    module: ClassVar[str] = "epimodel.feedback"
    force: ClassVar[str | None] = "_fmotility_force"
    update: ClassVar[str | None] = "_fmotility_update"
    cell_force: ClassVar[str | None] = "_fmotility_cell_force"
    cell_update: ClassVar[str | None] = "_fmotility_cell_update"

    def validate(self):
        super().validate()
        if not (math.isnan(self.Ahat) or (math.isfinite(self.Ahat) and self.Ahat > 0)):
            raise InputError(f"effects.motility_mcfl1: Ahat must be > 0 (got {self.Ahat})")

    def validate_scene(self, scene):
        if "motility" in scene.effects:
            raise InputError(f"{scene.source}: list either [effects.motility] or "
                             "[effects.motility_mcfl1], not both")
        m1 = scene.effects.get("mcfl1")
        if math.isnan(self.Ahat):
            if m1 is None:
                raise InputError(f"{scene.source}: [effects.motility_mcfl1] takes Ahat from "
                                 "[effects.mcfl1]; add mcfl1 or set motility_mcfl1.Ahat")
            self.inherit("Ahat", m1.Ahat)
        elif m1 is not None and self.Ahat != m1.Ahat:
            raise InputError(f"{scene.source}: motility_mcfl1.Ahat = {self.Ahat} differs from "
                             f"mcfl1.Ahat = {m1.Ahat}; leave it out to inherit it")


# --- MCFL-II ---------------------------------------------------------------------------

@njit(cache=True)
def _bruss_rhs(M, E, D, a, b, c):
    cme = c * M * M * E
    return a - (b + 1.0) * M + cme, b * M - cme - D * E


@njit(cache=True)
def _d_half(D, A, dt2, tau_D, beta, D0):
    # tau_D dD/dt = D0 - k D with k = 1 + beta (A - 1): exact over dt2 at frozen A
    k = 1.0 + beta * (A - 1.0)
    if tau_D <= 0.0:
        return D0 / k if k > 0.0 else D  # instantaneous (k <= 0: no fixed point, keep D)
    lam = k / tau_D
    if abs(lam * dt2) < 1e-8:  # k ~ 0: D grows linearly
        return D + dt2 * (D0 - k * D) / tau_D
    ds = D0 / k
    return ds + (D - ds) * math.exp(-lam * dt2)


@njit(cache=True)
def _mcfl2_update(dt, noise, k0, area, perim, A0, P0, M, E, D, alpha, beta, tau_D, a, b, c,
                  D0, E0, init_spread, tau_A, tau_P):
    fA = 1.0 - math.exp(-dt / tau_A) if tau_A > 0.0 else 1.0
    fP = 1.0 - math.exp(-dt / tau_P) if tau_P > 0.0 else 1.0
    h = 0.5 * dt
    for i in range(M.shape[0]):
        A = area[i]
        # D: exact over each half step at frozen A; both halves share exp(-lam h)
        k = 1.0 + beta * (A - 1.0)
        lam = k / tau_D if tau_D > 0.0 else 0.0
        q = 0.0
        ds = 0.0
        lin = tau_D > 0.0 and abs(lam * h) < 1e-8
        if tau_D > 0.0 and not lin:
            ds = D0 / k
            q = math.exp(-lam * h)
            d = ds + (D[i] - ds) * q
        else:
            d = _d_half(D[i], A, h, tau_D, beta, D0)
        m = M[i]
        e = E[i]
        # RK4 is stable for |lambda dt| < 2.78 on the negative real axis; a compressed cell
        # (A < 1 - 1/beta) has no fixed point of D, whose growth makes the -D E decay stiff.
        # Where the Jacobian's infinity norm times dt exceeds 1 the step is split into that
        # many RK4 substeps (one substep otherwise: the very operations of a single step)
        cme = 2.0 * c * m * e
        cmm = c * m * m
        rho = max(abs(cme - (b + 1.0)) + cmm, abs(b - cme) + cmm + d)
        nsub = 1
        if rho * dt > 1.0:
            nsub = int(math.ceil(rho * dt))
        hs = dt / nsub
        hh = 0.5 * hs
        m1 = m
        e1 = e
        for _s in range(nsub):
            k1m, k1e = _bruss_rhs(m1, e1, d, a, b, c)
            k2m, k2e = _bruss_rhs(m1 + hh * k1m, e1 + hh * k1e, d, a, b, c)
            k3m, k3e = _bruss_rhs(m1 + hh * k2m, e1 + hh * k2e, d, a, b, c)
            k4m, k4e = _bruss_rhs(m1 + hs * k3m, e1 + hs * k3e, d, a, b, c)
            m1 = m1 + hs / 6.0 * (k1m + 2.0 * k2m + 2.0 * k3m + k4m)
            e1 = e1 + hs / 6.0 * (k1e + 2.0 * k2e + 2.0 * k3e + k4e)
        M[i] = m1
        E[i] = e1
        D[i] = ds + (d - ds) * q if (tau_D > 0.0 and not lin) else _d_half(d, A, h, tau_D, beta, D0)
        # forcing of the (already relaxed, mcfl1) A0, P0: exact for E frozen at the midpoint
        de = alpha * (0.5 * (e + e1) - E0)
        a0 = A0[i] - de * fA
        A0[i] = a0
        if a0 > 0.0:
            P0[i] -= de / (2.0 * math.sqrt(a0)) * fP


def brusselator_fixed_point(a: float, b: float, c: float, D: float) -> tuple[float, float]:
    """Fixed point ``(M*, E*)`` of the Brusselator with degrader level ``D``.

    From ``dM + dE = 0``: ``M = a - D E``; substituting into ``dE = 0`` gives the cubic
    ``c D^2 E^3 - 2 a c D E^2 + (a^2 c + D(b+1)) E - a b = 0`` with a unique root in
    ``0 < E < a / D`` (``E = b / (a c)`` when D = 0).
    """
    if D == 0:
        return a, b / (a * c)
    roots = np.roots([c * D * D, -2 * a * c * D, a * a * c + D * (b + 1), -a * b])
    ok = [r.real for r in roots if abs(r.imag) < 1e-9 * max(1, abs(r)) and 0 < r.real < a / D]
    if not ok:
        raise InputError(f"Brusselator a={a}, b={b}, c={c}, D={D} has no positive fixed point")
    E = min(ok)
    return a - D * E, E


def brusselator_jacobian(a, b, c, D):
    """Jacobian of (dM/dt, dE/dt) at the fixed point (2, 2)."""
    M, E = brusselator_fixed_point(a, b, c, D)
    return np.array([[-(b + 1) + 2 * c * M * E, c * M * M],
                     [b - 2 * c * M * E, -c * M * M - D]])


@dataclass
class Mcfl2(Effect):
    """MCFL-II: Brusselator ERK (M, E) with degrader D, coupled to the cell area and to A0, P0.

    Parameters: ``alpha``, ``beta``, ``tau_D`` (seed values), Brusselator ``a, b, c, D0``
    (calibrated, see the module docstring), ``E0`` (NaN = fixed point of E at D0),
    ``init_spread`` (relative random perturbation of the initial M, E), and ``tau_A``,
    ``tau_P`` (NaN = those of the scene's ``mcfl1``, which is required and must be listed
    first).
    """

    alpha: float = 2.25
    beta: float = 2.88
    tau_D: float = 120.0
    a: float = 1.12088
    b: float = 3.0
    c: float = 1.0
    D0: float = 0.1
    E0: float = float("nan")
    init_spread: float = 0.2
    tau_A: float = float("nan")
    tau_P: float = float("nan")

    name: ClassVar[str] = "mcfl2"
    module: ClassVar[str] = "epimodel.feedback"
    fields: ClassVar[tuple] = ("M", "E", "D")
    update: ClassVar[str | None] = "_mcfl2_update"

    def fixed_point(self) -> tuple[float, float]:
        return brusselator_fixed_point(self.a, self.b, self.c, self.D0)

    def params(self) -> tuple:
        p = super().params()
        if math.isnan(self.E0):
            names = self.param_names()
            p = list(p)
            p[names.index("E0")] = self.fixed_point()[1]
            p = tuple(p)
        return p

    def init_fields(self, n_cells, rng):
        m, e = self.fixed_point()
        s = self.init_spread
        return {"M": m * (1 + s * rng.uniform(-1, 1, n_cells)),
                "E": e * (1 + s * rng.uniform(-1, 1, n_cells)),
                "D": np.full(n_cells, float(self.D0))}

    def validate(self):
        for k in ("alpha", "beta", "tau_D", "init_spread"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"effects.mcfl2: {k} must be a finite number >= 0 (got {v})")
        for k in ("a", "b", "c"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"effects.mcfl2: {k} must be a finite number > 0 (got {v})")
        if not (math.isfinite(self.D0) and self.D0 >= 0):
            raise InputError(f"effects.mcfl2: D0 must be a finite number >= 0 (got {self.D0})")
        self.fixed_point()

    def validate_scene(self, scene):
        names = list(scene.effects)
        if "mcfl1" not in names or names.index("mcfl1") > names.index("mcfl2"):
            raise InputError(f"{scene.source}: [effects.mcfl2] couples ERK into the MCFL-I "
                             "equations: list [effects.mcfl1] before [effects.mcfl2]")
        m1 = scene.effects["mcfl1"]
        for k in ("tau_A", "tau_P"):
            mine, theirs = getattr(self, k), getattr(m1, k)
            if math.isnan(mine):
                self.inherit(k, theirs)
            elif mine != theirs:
                raise InputError(f"{scene.source}: mcfl2.{k} = {mine} differs from mcfl1.{k} = "
                                 f"{theirs}; leave it out to inherit it")
