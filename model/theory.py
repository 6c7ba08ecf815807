"""Ground states of the vertex model with MCFL-I: moduli of the hexagonal crystal and the
rigidity phase diagram (the paper's SI section II, Fig. 4c-d, SI Figs. T7-T8).

Model (SI S40-S43): one cell of area ``A = 1/n`` (the density ``n``) with energy
``e = K/2 (A - A0)^2 + Gamma/2 (P - P0)^2``, where MCFL-I sets ``A0(A) = 2 a0 p_b(A)``,
``P0(A) = 2 q0hat sqrt(a0) (1 - p_b(A))``, ``p_b = 1 / (1 + (A/Ahat)^2)``. In the regular
hexagon of side ``a = sqrt(2A / (3 sqrt 3))``, ``P = 6a``.

Moduli (:func:`hexagon_moduli`), in the SI's convention (each is ``e''/A`` per cell for a
unit strain parameter; docs/theory.md):

* ``G`` (S44) ``= sqrt(3) Gamma (12 - 2 P0(A)/a)``: the *affine* pure-shear modulus;
  the relaxed (vertices free) one is ``2/3 G`` in the same convention and ``G/6`` in the
  continuum convention (energy density ``2 G eps^2``); measured in tests/test_theory.py and
  tests/test_model_physics.py.
* ``G_F`` (S45) ``= sqrt(3) Gamma (12 - P0(A)/a)`` (the form of refs. [2, 10] of the SI).
* ``B``: the SI's SymPy code, ``B2 = d^2E/dx^2 |_{x=1} / (2A)`` for a box of two hexagons
  scaled by ``x`` with ``A0`` and ``P0`` taken at the *scaled* area (the feedback follows
  the strain). Closed form by the chain rule, with ``u = A - A0``, ``w = P - P0``,
  ``f = A0(A)``, ``g = P0(A)``::

      B = 2 K (u'^2 + u u'') / (2A) + 2 Gamma (w'^2 + w w'') / (2A) ... (x-derivatives)
      u' = 2A (1 - f'),  u'' = 2A (1 - f') - 4A^2 f'',
      w' = 6a - 2A g',   w'' = -2A g' - 4A^2 g''

  (derived and checked against SymPy by docs/theory_derivation.py).
* ``M = B + G``, the P-wave modulus.
* ``B_mech``, ``M_mech = B_mech + G``: the same box dilation, but differentiating the
  simulator's *stress* -- the force conjugate to ``x`` at frozen ``A0, P0``, the cell
  pressure of :mod:`epimodel.observables` -- with the feedback at steady state
  (``4 A dPi/dA + 2 Pi``, ``Pi = K (A - A0) + Gamma P (P - P0) / (2A)``). The vertex forces
  of the model (SI S47) are ``-dE/dr`` at frozen ``A0, P0``, so this, not the curvature of
  ``E`` with ``A0(A)`` substituted, is the stiffness the simulated tissue has when the
  feedback is fast; the two differ by the terms in ``f', g'`` that the chain rule adds to
  ``E''`` (docs/theory.md compares their zeros).

Densities: ``n_J`` (:func:`jamming_density`, where ``q0 = P0/sqrt(A0) = 3.722``, the
paper's jamming line and the lower edge ``n_lo`` of the crystalline region of SI Fig. T7),
``n_R`` (:func:`rigidity_density`, where ``P0(A)/sqrt(A) = 3.7224``, ``G = 0``: the
floppy/rigid boundary of the hexagonal tissue at fixed density), and the sign changes of any
modulus (:func:`zero_densities`). :func:`phase_diagram` classifies points into the five
regions of SI Fig. T7; :func:`zero_line_tip` gives its markers; :func:`critical_ahat` the
``Ahat*`` of Fig. 4d. :func:`simulated_moduli` measures G and B on an epimodel mesh.

MCFL-II (Fig. 4e): :func:`mcfl2_steady_state` is the uniform fixed point of SI S51 at
density ``n`` (every cell at ``A = 1/n``): ``D = D0 / (1 + beta (A - 1))`` (no fixed point
for ``A <= 1 - 1/beta``: D grows without bound and E -> 0), the Brusselator's fixed point
``E*(D)``, and ``A0 = A0_I(A) - alpha (E* - E0)``, ``P0 = P0_I(A) - alpha (E* - E0) /
(2 sqrt(A0))``. :func:`mcfl2_crossings` finds where its ``q0 = P0/sqrt(A0)`` crosses 3.722
(the paper's criterion, its ``n_J`` with MCFL-II) and where ``P0/sqrt(A)`` crosses the
hexagon's 3.7224 (the ``n_R`` criterion).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from epitool.errors import InputError

from . import feedback as _fb

#: the paper's parameters (SI Fig. T7: a0, q0hat; mechanics K, Gamma of the simulations)
PAPER = {"a0": 1.0, "qhat0": 3.9, "K": 1.2, "Gamma": 0.38}
#: shape index of the regular hexagon, sqrt(8 sqrt 3) = 3.72242
Q_HEX = math.sqrt(8.0 * math.sqrt(3.0))
#: the paper's rounded jamming shape index (q0 = P0/sqrt(A0) = 3.722 at n_J)
Q_J = 3.722
#: the regions of SI Fig. T7, by code (``phase_diagram``'s ``region``); -1: none of them
REGIONS = {
    0: "floppy (q0 > 3.722, below n_lo = n_J)",
    1: "solid (B, G, M > 0)",
    2: "B > 0 > G, M > 0 (shear-unstable crystal)",
    3: "B < 0 < G, M > 0",
    4: "G > 0 > B, M < 0 (contractile instability)",
}
OTHER = -1
MODULI = ("G", "G_F", "B", "M", "B_mech", "M_mech")


class HexagonModuli(NamedTuple):
    """Moduli of the hexagonal MCFL-I ground state (arrays broadcast over the inputs)."""

    G: np.ndarray       #: S44, affine pure shear
    G_F: np.ndarray     #: S45
    B: np.ndarray       #: the SI's SymPy B2 (feedback follows the dilation)
    M: np.ndarray       #: B + G
    B_mech: np.ndarray  #: dilation stiffness of the simulator's stress (module docstring)
    M_mech: np.ndarray  #: B_mech + 2/3 G (the relaxed shear modulus)


def _positive(name, v):
    a = np.asarray(v, dtype=np.float64)
    if not np.all(np.isfinite(a) & (a > 0)):
        raise InputError(f"{name} must be finite and > 0 (got {v!r})")
    return a


def _check(a0, qhat0, K, Gamma):
    for name, v in (("a0", a0), ("qhat0", qhat0), ("K", K), ("Gamma", Gamma)):
        _positive(name, v)


def hexagon_moduli(density, Ahat, a0=1.0, qhat0=3.9, K=1.2, Gamma=0.38) -> HexagonModuli:
    """Elastic moduli of the regular hexagonal MCFL-I crystal at ``density`` (SI S44, S45,
    the SI's SymPy bulk modulus).

    Parameters
    ----------
    density, Ahat : float or array_like
        Cell density ``n = 1/A`` and feedback parameter; broadcast against each other.
    a0, qhat0, K, Gamma : float
        MCFL-I and vertex-model parameters (defaults: the paper's).

    Returns
    -------
    HexagonModuli
        ``G`` (S44), ``G_F`` (S45), ``B`` (the SI's ``B2``), ``M = B + G``, ``B_mech``,
        ``M_mech`` (module docstring); float64 arrays of the broadcast shape (0-d for
        scalar inputs).
    """
    n = _positive("density", density)
    Ah = _positive("Ahat", Ahat)
    _check(a0, qhat0, K, Gamma)
    A = 1.0 / n
    a = np.sqrt(2.0 * A / (3.0 * math.sqrt(3.0)))  # hexagon side
    y = (A / Ah) ** 2
    iy = 1.0 / (1.0 + y)
    c = 2.0 * qhat0 * math.sqrt(a0)
    f = 2.0 * a0 * iy                      # A0(A)
    g = c * y * iy                         # P0(A)
    # dA0/dA, d2A0/dA2, dP0/dA, d2P0/dA2 (p_b' = -2A/Ahat^2 p_b^2, docs/theory_derivation.py)
    s = A / Ah ** 2
    f1 = -4.0 * a0 * s * iy ** 2
    f2 = -4.0 * a0 * (1.0 - 3.0 * y) * iy ** 3 / Ah ** 2
    g1 = 2.0 * c * s * iy ** 2
    g2 = 2.0 * c * (1.0 - 3.0 * y) * iy ** 3 / Ah ** 2
    P = 6.0 * a
    u, w = A - f, P - g
    # x-derivatives at x = 1 of the box of two hexagons: A_b = x^2 A, P_b = 6 a x
    u1 = 2.0 * A * (1.0 - f1)
    u2 = 2.0 * A * (1.0 - f1) - 4.0 * A * A * f2
    w1 = P - 2.0 * A * g1
    w2 = -2.0 * A * g1 - 4.0 * A * A * g2
    B = (2.0 * K * (u1 * u1 + u * u2) + 2.0 * Gamma * (w1 * w1 + w * w2)) / (2.0 * A)
    G = math.sqrt(3.0) * Gamma * (12.0 - 2.0 * g / a)
    GF = math.sqrt(3.0) * Gamma * (12.0 - g / a)
    # the simulator's stress Pi = K (A - A0) + Gamma P' (P - P0), P' = P / (2A), P'' = -P / (4A^2)
    Pp = P / (2.0 * A)
    Pi = K * u + Gamma * Pp * w
    dPi = K * (1.0 - f1) + Gamma * (-P / (4.0 * A * A) * w + Pp * (Pp - g1))
    Bm = 4.0 * A * dPi + 2.0 * Pi
    # M_mech with the relaxed shear modulus 2/3 G (same convention; docs/theory.md)
    return HexagonModuli(G, GF, B, B + G, Bm, Bm + 2.0 * G / 3.0)


def _modulus(name):
    if name not in MODULI:
        raise InputError(f"modulus {name!r}: choose one of {', '.join(MODULI)}")
    return MODULI.index(name)


# ---- characteristic densities ----------------------------------------------------------

def jamming_density(Ahat, a0=1.0, qhat0=3.9, q_c=Q_J):
    """``n_J(Ahat)``: where ``q0 = P0(A)/sqrt(A0(A)) = q_c`` (3.722, the paper's line in
    Fig. 4c and SI Fig. T7); the same as :func:`epimodel.feedback.jamming_density`,
    vectorised. ``q0`` falls monotonically with the density, so the tissue has
    ``q0 > q_c`` (the floppy, gray region of T7) exactly below ``n_J``."""
    Ah = _positive("Ahat", Ahat)
    _check(a0, qhat0, 1.0, 1.0)
    return np.vectorize(lambda h: _fb.jamming_density(float(h), a0, qhat0, q_c), otypes=[float])(Ah)


def lower_density(Ahat, a0=1.0, qhat0=3.9):
    """``n_lo(Ahat)`` of SI Fig. T7: the lowest density of the crystalline (non-gray)
    region, "above which the ground state is a hexagonal crystal". The caption draws it as
    the same solid black line as ``q0 = 3.722``; ``q0`` is monotonic in ``n``, so
    ``n_lo = n_J`` (Fig. T8 calls it ``n_min``, the lowest permissible density)."""
    return jamming_density(Ahat, a0, qhat0)


def rigidity_density(Ahat, a0=1.0, qhat0=3.9):
    """``n_R(Ahat)``: the highest density where ``P0(A)/sqrt(A) = 3.7224``, i.e. where S44
    vanishes (``P0 = 6a``); the hexagonal tissue at fixed density is floppy below it and
    rigid above (:func:`epimodel.feedback.rigidity_density`, vectorised; NaN for
    ``Ahat > 1.426``, rigid at every density). Why it and ``n_J`` differ: docs/theory.md."""
    Ah = _positive("Ahat", Ahat)
    _check(a0, qhat0, 1.0, 1.0)
    return np.vectorize(lambda h: _fb.rigidity_density(float(h), a0, qhat0), otypes=[float])(Ah)


def zero_densities(modulus: str, Ahat: float, n_range=(0.05, 50.0), points: int = 4000,
                   **params) -> np.ndarray:
    """Densities in ``n_range`` where ``modulus`` (``"G"``, ``"G_F"``, ``"B"``, ``"M"``,
    ``"B_mech"``, ``"M_mech"``) changes sign at ``Ahat``.

    Sign changes are bracketed on ``points`` log-spaced densities and refined with
    :func:`scipy.optimize.brentq` on the closed form (``xtol`` 1e-14). A double root that
    touches zero without a sign change between two grid points is not found.

    Returns
    -------
    numpy.ndarray
        The roots, ascending.
    """
    from scipy.optimize import brentq

    k = _modulus(modulus)
    lo, hi = float(n_range[0]), float(n_range[1])
    if not (0 < lo < hi and math.isfinite(hi)):
        raise InputError(f"n_range {n_range!r}: expected 0 < lo < hi")
    Ah = float(_positive("Ahat", Ahat))
    n = np.geomspace(lo, hi, int(points))
    v = hexagon_moduli(n, Ah, **params)[k]
    s = np.sign(v)
    roots = []
    for i in np.flatnonzero(s[:-1] * s[1:] < 0):
        roots.append(brentq(lambda d: float(hexagon_moduli(d, Ah, **params)[k]), n[i], n[i + 1],
                            xtol=1e-14, rtol=4 * np.finfo(float).eps))
    roots += [float(d) for d in n[s == 0]]
    return np.array(sorted(roots))


def critical_ahat(a0=1.0, qhat0=3.9, Gamma=0.38, K=1.2, bracket=(0.5, 1.4)) -> float:
    """``Ahat*`` of the paper's Fig. 4d: where ``G(n_J(Ahat))`` changes sign (negative
    below, positive above). It is also where ``n_R = n_J`` (up to the 3.722 vs 3.7224 of
    the two criteria), the largest ``Ahat`` of the ``G = 0`` line inside the crystalline
    region. Root by :func:`scipy.optimize.brentq` (xtol 1e-13)."""
    from scipy.optimize import brentq

    def g(h):
        return float(hexagon_moduli(jamming_density(h, a0, qhat0), h, a0, qhat0, K, Gamma).G)

    return float(brentq(g, *bracket, xtol=1e-13))


def zero_line_tip(modulus: str, n_range=(0.05, 50.0), Ahat_range=(0.3, 10.0), crystal=True,
                  **params) -> tuple[float, float]:
    """The largest ``Ahat`` at which ``modulus`` vanishes (the white markers of SI Fig. T7)
    and the density there, ``(n, Ahat)``.

    ``crystal=True`` (the figure's markers) looks only at densities ``n >= n_lo(Ahat)``
    (the hexagonal region); for ``G`` that tip is on the ``n_J`` line (``Ahat*``), since the
    ``G = 0`` line continues into the floppy region up to ``Ahat = 1.426`` (returned with
    ``crystal=False``). The zero lines of G, B, M enclose the region where the modulus is
    negative, so the tip is the root in ``Ahat`` of ``min_n modulus(n, Ahat)``: the minimum
    over the allowed densities (a log grid, then :func:`scipy.optimize.minimize_scalar`
    between the grid's neighbours), the root by :func:`scipy.optimize.brentq` (xtol 1e-13)
    between the last grid ``Ahat`` with a sign change and the next. NaN when the modulus has
    no zero in the ranges.
    """
    from scipy.optimize import brentq, minimize_scalar

    k = _modulus(modulus)
    a0 = params.get("a0", 1.0)
    qh = params.get("qhat0", 3.9)

    def lo_of(h):
        return max(n_range[0], float(lower_density(h, a0, qh))) if crystal else n_range[0]

    def lowest(h):
        lo = lo_of(h)
        if lo >= n_range[1]:
            return float("inf"), lo
        n = np.geomspace(lo, n_range[1], 4000)
        v = hexagon_moduli(n, h, **params)[k]
        i = int(np.argmin(v))
        if i in (0, len(n) - 1):  # the minimum sits on the range's edge (G on the n_lo line)
            return float(v[i]), float(n[i])
        r = minimize_scalar(lambda d: float(hexagon_moduli(d, h, **params)[k]),
                            bounds=(n[i - 1], n[i + 1]), method="bounded",
                            options={"xatol": 1e-13 * n[i]})
        return float(r.fun), float(r.x)

    hs = np.geomspace(Ahat_range[0], Ahat_range[1], 200)
    # the coarse scan at once: (200 Ahat) x (2000 n) in the allowed densities
    lo = np.array([lo_of(h) for h in hs])
    ok = lo < n_range[1]
    t = np.linspace(0.0, 1.0, 2000)
    grid = np.exp(np.log(np.minimum(lo, n_range[1]))[:, None]
                  + t[None, :] * np.log(n_range[1] / np.minimum(lo, n_range[1]))[:, None])
    neg = ok & (hexagon_moduli(grid, hs[:, None], **params)[k].min(axis=1) < 0)
    if not neg.any():
        return float("nan"), float("nan")
    i = int(np.flatnonzero(neg)[-1])
    if i == len(hs) - 1:
        raise InputError(f"{modulus} = 0 reaches Ahat = {Ahat_range[1]}: widen Ahat_range")
    h = brentq(lambda a: lowest(a)[0], hs[i], hs[i + 1], xtol=1e-13)
    return lowest(h)[1], float(h)


# ---- the phase diagram -----------------------------------------------------------------

def classify(density, Ahat, bulk: str = "B", **params) -> np.ndarray:
    """Region code (:data:`REGIONS`; -1: none of the five) of each point, broadcast.

    ``bulk="B"`` (the paper) uses the SI's ``B`` and ``M``; ``bulk="B_mech"`` the
    simulator's stress stiffness ``B_mech``, ``M_mech``. A modulus that is exactly zero
    counts as not positive.
    """
    if bulk not in ("B", "B_mech"):
        raise InputError(f"bulk {bulk!r}: choose 'B' or 'B_mech'")
    n = _positive("density", density)
    Ah = _positive("Ahat", Ahat)
    m = hexagon_moduli(n, Ah, **params)
    G = m.G
    B, M = (m.B, m.M) if bulk == "B" else (m.B_mech, m.M_mech)
    nlo = lower_density(Ah, params.get("a0", 1.0), params.get("qhat0", 3.9))
    out = np.full(np.broadcast(n, Ah).shape, OTHER, dtype=np.int8)
    out[(B > 0) & (G > 0) & (M > 0)] = 1
    out[(B > 0) & (G <= 0) & (M > 0)] = 2
    out[(B <= 0) & (G > 0) & (M > 0)] = 3
    out[(G > 0) & (B <= 0) & (M <= 0)] = 4
    out[np.broadcast_to(n < nlo, out.shape)] = 0
    return out


def phase_diagram(densities, Ahats, bulk: str = "B", markers: bool = True, **params) -> dict:
    """The ground-state phase diagram of SI Fig. T7 on a grid.

    Parameters
    ----------
    densities, Ahats : array_like
        1-D grids (the diagram's x and y axes).
    bulk : {"B", "B_mech"}
        Bulk modulus of the classification (:func:`classify`).
    markers : bool
        Compute the markers (:func:`zero_line_tip` of G, M, B in the crystalline region)
        and ``Ahat*`` (:func:`critical_ahat`).

    Returns
    -------
    dict
        ``density`` (nd,), ``Ahat`` (na,), ``region`` (na, nd) int8 codes, the moduli
        ``G, B, M, G_F, B_mech, M_mech`` (na, nd), ``n_J``, ``n_lo``, ``n_R`` (na,),
        ``regions`` (:data:`REGIONS`), and with ``markers``: ``markers`` =
        ``{"G": (n, Ahat), "M": ..., "B": ...}`` and ``Ahat_star``.
    """
    n = np.atleast_1d(_positive("densities", densities)).astype(float)
    Ah = np.atleast_1d(_positive("Ahats", Ahats)).astype(float)
    if n.ndim != 1 or Ah.ndim != 1:
        raise InputError("densities and Ahats must be 1-D grids")
    N, H = np.meshgrid(n, Ah)
    m = hexagon_moduli(N, H, **params)
    a0, qh = params.get("a0", 1.0), params.get("qhat0", 3.9)
    out = {"density": n, "Ahat": Ah, "region": classify(N, H, bulk, **params),
           "regions": dict(REGIONS), "bulk": bulk,
           "n_J": jamming_density(Ah, a0, qh), "n_lo": lower_density(Ah, a0, qh),
           "n_R": rigidity_density(Ah, a0, qh)}
    out.update({k: getattr(m, k) for k in MODULI})
    if markers:
        nr = (min(0.05, n.min()), max(50.0, n.max()))
        mk = "M" if bulk == "B" else "M_mech"
        bk = bulk
        out["markers"] = {"G": zero_line_tip("G", nr, **params),
                          "M": zero_line_tip(mk, nr, **params),
                          "B": zero_line_tip(bk, nr, **params)}
        out["Ahat_star"] = critical_ahat(a0, qh, params.get("Gamma", 0.38), params.get("K", 1.2))
    return out


# ---- the moduli measured on the simulator's energy -------------------------------------

def _strained(m0, sx, sy):
    m = m0.copy()
    s = np.array([sx, sy])
    m.box = m0.box * s
    m.pos = m0.pos * s
    return m


def _relax(m, K, A0, Gamma, P0, gtol):
    """Minimise the energy over vertex positions at fixed box and fixed A0, P0 (L-BFGS-B,
    the simulator's own energy and forces)."""
    from scipy.optimize import minimize

    from .mechanics import energy, forces

    def f(x):
        m.pos = x.reshape(-1, 2)
        return energy(m, K, A0, Gamma, P0), -forces(m, K, A0, Gamma, P0).ravel()

    r = minimize(f, m.pos.ravel().copy(), jac=True, method="L-BFGS-B",
                 options={"ftol": 1e-16, "gtol": gtol, "maxiter": 20000, "maxcor": 30})
    m.pos = r.x.reshape(-1, 2)
    return float(r.fun)


def simulated_moduli(density: float, Ahat: float, cells: int = 16, h: float = 1e-4,
                     relax: bool = True, gtol: float = 1e-12, a0=1.0, qhat0=3.9, K=1.2,
                     Gamma=0.38) -> dict:
    """G and B measured on the simulator's energy (:func:`epimodel.energy`) of a regular
    hexagonal mesh (:func:`epimodel.hexagonal_mesh`) at ``density``, by central second
    differences in the strain, in the SI's convention (``e''/A`` per cell).

    * Pure shear: box ``(Lx (1+eps), Ly / (1+eps))`` with the vertices moved affinely; cell
      areas do not change, so ``A0, P0`` stay at their MCFL-I steady state at ``A = 1/n``.
      ``G_affine`` (vertices follow the box; compare S44) and, with ``relax``,
      ``G_relaxed`` (vertices relaxed by L-BFGS-B at fixed box; compare ``2/3`` S44 where
      S44 > 0). Where S44 < 0 the honeycomb is a saddle: the relaxation leaves it for a
      floppy network with ``P = P0`` in every cell, whose energy ``K/2 (A - A0)^2`` per cell
      does not depend on the strain (``G_relaxed`` ~ 0; ``perimeter_energy`` reports the
      relaxed perimeter energy per cell at zero strain).
    * Dilation: box and vertices scaled by ``x = 1 + eps``; each cell's ``A0, P0`` set to
      the MCFL-I steady state of its strained area (the SI's B2), ``B``; and the
      derivative of the simulator's stress at frozen ``A0, P0`` (a centred difference of
      the energy in ``x`` at the steady-state ``A0, P0`` of each strained state),
      ``B_mech``. A uniform dilation keeps the hexagons regular, so no relaxation is
      needed; ``max_force_dilated`` reports the largest vertex force (0 up to rounding).

    Parameters
    ----------
    density, Ahat : float
        The state.
    cells : int
        Cells of the periodic hexagonal mesh (even, >= 4).
    h : float
        Strain step of the central differences (truncation error ~ h^2, rounding
        ~ 1e-16 / h^2 relative; bench_theory.py tabulates it).
    relax : bool
        Also measure the relaxed shear modulus.
    gtol : float
        Gradient tolerance of the relaxation.

    Returns
    -------
    dict
        ``G_affine``, ``G_relaxed`` (NaN without ``relax``), ``B``, ``B_mech``,
        ``perimeter_energy``, ``max_force_dilated``, ``cells``, ``h``.
    """
    from .mechanics import energy, forces
    from .mesh import hexagonal_mesh

    n = float(_positive("density", density))
    Ah = float(_positive("Ahat", Ahat))
    if not (0 < h < 0.1):
        raise InputError(f"h = {h}: the strain step must be in (0, 0.1)")
    m0 = hexagonal_mesh(int(cells), density=n)
    C = m0.n_cells
    A = 1.0 / n
    A0, P0 = _fb.mcfl1_targets(A, Ah, a0, qhat0)

    # a tiny fixed perturbation lets the relaxation leave the honeycomb where it is a saddle
    # (S44 < 0); where it is a minimum the relaxation returns to it
    kick = np.random.default_rng(0).normal(0.0, 1e-6 * math.sqrt(A), m0.pos.shape)

    def shear_e(eps, rel):
        m = _strained(m0, 1 + eps, 1 / (1 + eps))
        if rel:
            m.pos = m.pos + kick
        return (_relax(m, K, A0, Gamma, P0, gtol) if rel else energy(m, K, A0, Gamma, P0)) / C

    def d2(fn):
        return (fn(-h) - 2.0 * fn(0.0) + fn(h)) / (h * h)

    G_aff = d2(lambda e: shear_e(e, False)) / A
    G_rel = float("nan")
    pe = float("nan")
    if relax:
        G_rel = d2(lambda e: shear_e(e, True)) / A
        m = m0.copy()
        m.pos = m.pos + kick
        _relax(m, K, A0, Gamma, P0, gtol)
        from .mechanics import geometry

        area, perim, _ = geometry(m)
        pe = float(0.5 * Gamma * np.mean((perim - P0) ** 2))

    def dilated(eps):
        m = _strained(m0, 1 + eps, 1 + eps)
        from .mechanics import geometry

        area, _, _ = geometry(m)
        tA, tP = _fb.mcfl1_targets(area.copy(), Ah, a0, qhat0)
        return m, tA, tP

    def e_dil(eps):
        m, tA, tP = dilated(eps)
        return energy(m, K, tA, Gamma, tP) / C

    B = d2(e_dil) / A

    def stress(eps):
        # dE/dx per cell at frozen A0, P0 = 2 x A Pi, Pi the mean cell pressure of
        # epimodel.observables (the simulator's stress), A0, P0 at the state's steady state
        from .mechanics import Workspace, geometry
        from .observables import cell_observables

        m, tA, tP = dilated(eps)
        ws = Workspace(m)
        geometry(m, ws)
        pr = cell_observables(m, ws, np.full(C, K), tA, np.full(C, Gamma), tP)["pressure"]
        return 2.0 * (1.0 + eps) * A * float(pr.mean())

    B_mech = (stress(h) - stress(-h)) / (2 * h) / A
    m, tA, tP = dilated(h)
    fmax = float(np.abs(forces(m, K, tA, Gamma, tP)).max())
    return {"G_affine": float(G_aff), "G_relaxed": float(G_rel), "B": float(B),
            "B_mech": float(B_mech), "perimeter_energy": pe, "max_force_dilated": fmax,
            "cells": C, "h": float(h)}


# ---- MCFL-II: the uniform steady state (Fig. 4e) -----------------------------------------

#: MCFL-II parameters of the model (epimodel.feedback.Mcfl2 defaults: the paper's alpha,
#: beta; a, b, c, D0 calibrated for an 18-min period, benchmarks/calibrate_mcfl2.py)
MCFL2 = {"alpha": 2.25, "beta": 2.88, "a": 1.12088, "b": 3.0, "c": 1.0, "D0": 0.1}


class Mcfl2State(NamedTuple):
    """Uniform fixed point of MCFL-I + MCFL-II (SI S51) at a density (arrays)."""

    D: np.ndarray     #: degrader, D0 / (1 + beta (A - 1)); inf where that is <= 0
    M: np.ndarray     #: Brusselator regulator at the fixed point
    E: np.ndarray     #: ERK at the fixed point (0 where D is inf)
    A0: np.ndarray    #: A0_I(A) - alpha (E - E0)
    P0: np.ndarray    #: P0_I(A) - alpha (E - E0) / (2 sqrt(A0)); NaN where A0 <= 0
    q0: np.ndarray    #: P0 / sqrt(A0) (the paper's criterion)
    q_A: np.ndarray   #: P0 / sqrt(A) (floppy above the hexagon's 3.7224 at fixed density)


def mcfl2_steady_state(density, Ahat, alpha=2.25, beta=2.88, a=1.12088, b=3.0, c=1.0,
                       D0=0.1, E0=None, a0=1.0, qhat0=3.9) -> Mcfl2State:
    """The uniform steady state of MCFL-I + MCFL-II (SI S51) with every cell at
    ``A = 1/density``: the fixed point of the D, M, E, A0, P0 equations at frozen area.

    Parameters
    ----------
    density, Ahat : float or array_like
        Broadcast against each other.
    alpha, beta, a, b, c, D0 : float
        MCFL-II parameters (defaults: :data:`MCFL2`, those of :class:`epimodel.feedback.Mcfl2`).
    E0 : float, optional
        ERK's homeostatic value; default the Brusselator's fixed point at ``D0`` (as the
        model's default).
    a0, qhat0 : float
        MCFL-I parameters.

    Returns
    -------
    Mcfl2State
        Where ``1 + beta (A - 1) <= 0`` the degrader has no fixed point (it grows
        exponentially): ``D = inf``, ``E = 0``, ``M = a / (b + 1)``, the limit the
        simulated cells approach. Whether the fixed point is stable is not checked here
        (for an isolated cell it is for ``A`` below the Hopf point 0.9116 with the
        defaults, docs/model_effects.md).
    """
    n = _positive("density", density)
    Ah = _positive("Ahat", Ahat)
    for name, v in (("a", a), ("b", b), ("c", c)):
        _positive(name, v)
    for name, v in (("alpha", alpha), ("beta", beta), ("D0", D0)):
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"{name} must be finite and >= 0 (got {v!r})")
    if E0 is None:
        E0 = _fb.brusselator_fixed_point(a, b, c, D0)[1]
    n, Ah = np.broadcast_arrays(n, Ah)
    A = 1.0 / n
    k = 1.0 + beta * (A - 1.0)
    with np.errstate(divide="ignore"):
        D = np.where(k > 0, D0 / np.where(k > 0, k, 1.0), np.inf)

    def fp(d):
        if not math.isfinite(d):
            return a / (b + 1.0), 0.0
        return _fb.brusselator_fixed_point(a, b, c, float(d))

    M, E = np.vectorize(fp, otypes=[float, float])(D)
    tA, tP = _fb.mcfl1_targets(A, Ah, a0, qhat0)
    A0 = tA - alpha * (E - E0)
    with np.errstate(invalid="ignore", divide="ignore"):
        P0 = np.where(A0 > 0, tP - alpha * (E - E0) / (2.0 * np.sqrt(np.where(A0 > 0, A0, 1.0))),
                      np.nan)
        q0 = P0 / np.sqrt(np.where(A0 > 0, A0, np.nan))
    return Mcfl2State(D, M, E, A0, P0, q0, P0 / np.sqrt(A))


def mcfl2_crossings(Ahat: float, quantity: str = "q0", level: float | None = None,
                    n_range=(0.5, 3.0), points: int = 2000, **params) -> np.ndarray:
    """Densities in ``n_range`` where ``quantity`` (``"q0"`` = P0/sqrt(A0), default level
    3.722; ``"q_A"`` = P0/sqrt(A), default level the hexagon's 3.7224) of
    :func:`mcfl2_steady_state` crosses ``level``: bracketed on ``points`` log-spaced
    densities, refined by :func:`scipy.optimize.brentq` (xtol 1e-12). Ascending."""
    from scipy.optimize import brentq

    if quantity not in ("q0", "q_A"):
        raise InputError(f"quantity {quantity!r}: choose 'q0' or 'q_A'")
    lev = (Q_J if quantity == "q0" else Q_HEX) if level is None else float(level)
    Ah = float(_positive("Ahat", Ahat))

    def f(d):
        return float(getattr(mcfl2_steady_state(d, Ah, **params), quantity)) - lev

    n = np.geomspace(float(n_range[0]), float(n_range[1]), int(points))
    v = getattr(mcfl2_steady_state(n, Ah, **params), quantity) - lev
    ok = np.isfinite(v[:-1]) & np.isfinite(v[1:]) & (np.sign(v[:-1]) * np.sign(v[1:]) < 0)
    return np.array(sorted(brentq(f, n[i], n[i + 1], xtol=1e-12) for i in np.flatnonzero(ok)))
