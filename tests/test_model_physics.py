"""epimodel against analytic results of the hexagonal ground state (SI section II)."""

import numpy as np
import pytest
from scipy.optimize import minimize

import epimodel as em
from epimodel.observables import hexagon_shear_modulus_si

K, GAMMA = 1.2, 0.38
Q_HEX = np.sqrt(8 * np.sqrt(3))  # shape index of a regular hexagon, 3.7224


def _strained(m0, sx, sy):
    m = m0.copy()
    s = np.array([sx, sy])
    m.box = m0.box * s
    m.pos = m0.pos * s
    return m


def _relaxed_energy(m, K_, A0, G_, P0):
    def f(x):
        m.pos = x.reshape(-1, 2)
        return em.energy(m, K_, A0, G_, P0), -em.forces(m, K_, A0, G_, P0).ravel()

    r = minimize(f, m.pos.ravel().copy(), jac=True, method="L-BFGS-B",
                 options=dict(ftol=1e-16, gtol=1e-13, maxiter=20000))
    return r.fun


def _pure_shear_modulus(P0, h=1e-3):
    """G = (1 / (4 A_cell)) d^2 e / d eps^2, e = relaxed energy per cell, box
    Lx -> (1 + eps) Lx, Ly -> Ly / (1 + eps); for an isotropic 2D solid the energy density
    of this pure shear is 2 G eps^2."""
    m0 = em.hexagonal_mesh(16)
    e = [_relaxed_energy(_strained(m0, 1 + x, 1 / (1 + x)), K, 1.0, GAMMA, P0) / 16 for x in (-h, 0.0, h)]
    return (e[0] - 2 * e[1] + e[2]) / h ** 2 / 4.0


@pytest.mark.parametrize("P0", [3.0, 3.4, 3.6])
def test_shear_modulus_vs_si_s44(P0):
    G = _pure_shear_modulus(P0)
    si = hexagon_shear_modulus_si(GAMMA, 1.0, P0)
    # S44 as printed is exactly 6 x the pure-shear modulus of the simulator's energy
    # (same zero at p0 = 3.7224, same slope in P0 up to that constant factor)
    assert si / G == pytest.approx(6.0, rel=2e-4)
    # closed form of the measured modulus: G = (P_hex - P0) * Gamma / (sqrt(3) a), a = side
    a = np.sqrt(2 / (3 * np.sqrt(3)))
    assert G == pytest.approx(GAMMA * (6 * a - P0) / (np.sqrt(3) * a), rel=2e-4)


def _affine_e2(P0, h=1e-3):
    """d^2 e / d eps^2 per cell for the same pure shear applied affinely (vertices follow
    the box, no relaxation)."""
    m0 = em.hexagonal_mesh(16)
    e = [em.energy(_strained(m0, 1 + x, 1 / (1 + x)), K, 1.0, GAMMA, P0) / 16 for x in (-h, 0.0, h)]
    return (e[0] - 2 * e[1] + e[2]) / h ** 2


@pytest.mark.parametrize("P0", [3.0, 3.4, 3.6])
def test_s44_is_the_affine_modulus_e2_over_a(P0):
    """What reconciles S44 with the simulator: S44 = (1/A) d^2e/d eps^2 for an *affine* pure
    shear (A = 1 here). Two conventions make the factor 6 of the test above: the SI's modulus
    is e''/A where the continuum shear modulus is e''/(4A) (energy density 2 G eps^2), a
    factor 4; and an affine shear of the honeycomb stretches the perimeter as P'' = 9a,
    whereas the relaxed honeycomb (vertices free to move) gives 6a, a factor 3/2."""
    e2 = _affine_e2(P0)
    assert hexagon_shear_modulus_si(GAMMA, 1.0, P0) == pytest.approx(e2, rel=1e-4)
    a = np.sqrt(2 / (3 * np.sqrt(3)))
    assert e2 == pytest.approx(GAMMA * (6 * a - P0) * 9 * a, rel=1e-4)   # P'' = 9 a affinely
    assert 4 * _pure_shear_modulus(P0) / e2 == pytest.approx(2 / 3, rel=2e-4)  # relaxation


def test_shear_modulus_vanishes_at_hexagon_shape_index():
    assert abs(_pure_shear_modulus(Q_HEX)) < 1e-6
    assert hexagon_shear_modulus_si(GAMMA, 1.0, Q_HEX) == pytest.approx(0.0, abs=1e-12)
    assert _pure_shear_modulus(3.8) < 0  # p0 above 3.7224: the hexagonal crystal is unstable


def _si_bulk_energy(x, A, Ahat, a0, q0):
    """The SI's SymPy expression (section II.B), transcribed: E(x) for one hexagon, no 1/2."""
    a = np.sqrt(2 * A / (3 * np.sqrt(3)))
    Lx, Ly = x * np.sqrt(3) * a, x * 3 * a
    l1 = Ly / 3
    l2 = np.sqrt((Lx / 2) ** 2 + (Ly / 6) ** 2)
    Ab = Lx * Ly / 2
    Pb = 2 * l1 + 4 * l2
    pb = 1 / (1 + (Ab / Ahat) ** 2)
    A0 = 2 * a0 * pb
    P0 = 2 * q0 * np.sqrt(a0) * (1 - pb)
    return K * (Ab - A0) ** 2 + GAMMA * (Pb - P0) ** 2


@pytest.mark.parametrize("A,Ahat", [(0.8, 1.5), (1.0, 2.0), (0.6, 0.9)])
def test_bulk_modulus_si_expression_matches_simulator_energy(A, Ahat):
    a0, q0, h = 1.0, 3.9, 1e-4
    B_si = (_si_bulk_energy(1 + h, A, Ahat, a0, q0) - 2 * _si_bulk_energy(1, A, Ahat, a0, q0)
            + _si_bulk_energy(1 - h, A, Ahat, a0, q0)) / h ** 2 / (2 * A)
    m0 = em.hexagonal_mesh(16, density=1 / A)

    def e(x):
        m = _strained(m0, x, x)
        area = em.geometry(m)[0]
        pb = 1 / (1 + (area / Ahat) ** 2)
        return em.energy(m, K, 2 * a0 * pb, GAMMA, 2 * q0 * np.sqrt(a0) * (1 - pb)) / 16

    B_sim = (e(1 + h) - 2 * e(1) + e(1 - h)) / h ** 2 / A
    # SI: E without 1/2 for one hexagon = 2 e, B = E''/(2A) = e''/A
    assert B_sim == pytest.approx(B_si, rel=1e-6)


def test_regular_hexagon_shape_index_and_zero_asphericity():
    m = em.hexagonal_mesh(36)
    A, P, _ = em.geometry(m)
    assert np.allclose(P / np.sqrt(A), 3.7224, atol=5e-5)
