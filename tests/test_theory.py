"""epimodel.theory against SymPy (regression values), the simulator's energy, independent
root finding and hand-checked points of the phase diagram (the paper's SI section II)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

import epimodel.feedback as fb
import epimodel.theory as th
from epitool.errors import InputError

#: SymPy (1.14, mpmath at 40 digits) values of the SI's expressions, written by
#: `python docs/theory_derivation.py --write` (provenance inside the file)
REF = json.loads((Path(__file__).parent / "reference" / "theory_sympy.json").read_text())


def test_reference_file_has_its_provenance():
    p = REF["provenance"]
    assert p["script"] == "docs/theory_derivation.py --write" and p["digits"] == 40
    assert p["parameters"] == {"a0": 1.0, "qhat0": 3.9, "K": 1.2, "Gamma": 0.38}
    # the acceptance grid: n in [0.6, 3] x Ahat in {0.7, 0.9, 1.0, 1.1, 1.5}
    ns = sorted({v["n"] for v in REF["values"] if v["Ahat"] == 0.9})
    assert ns[0] == 0.6 and ns[-1] == 3.0 and len(ns) == 25
    assert {0.7, 0.9, 1.0, 1.1, 1.5} <= {v["Ahat"] for v in REF["values"]}


@pytest.mark.parametrize("key", ["G", "G_F", "B", "B_mech"])
def test_closed_form_equals_sympy(key):
    n = np.array([v["n"] for v in REF["values"]])
    h = np.array([v["Ahat"] for v in REF["values"]])
    ref = np.array([v[key] for v in REF["values"]])
    got = getattr(th.hexagon_moduli(n, h), key)
    # 1e-9 is the acceptance; the closed form is exact (max seen 7e-15)
    assert np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1.0)) < 1e-12


def test_m_is_b_plus_g_and_s44_s45_by_hand():
    n, h = 1.7, 0.95
    m = th.hexagon_moduli(n, h)
    assert m.M == m.B + m.G
    assert m.M_mech == pytest.approx(m.B_mech + 2 * m.G / 3, rel=1e-15)
    A = 1 / n
    a = math.sqrt(2 * A / (3 * math.sqrt(3)))
    _, P0 = fb.mcfl1_targets(A, h)
    assert m.G == pytest.approx(math.sqrt(3) * 0.38 * (12 - 2 / a * P0), rel=1e-14)
    assert m.G_F == pytest.approx(math.sqrt(3) * 0.38 * (12 - P0 / a), rel=1e-14)


def test_vectorised_and_broadcast():
    n = np.linspace(0.5, 3.0, 7)
    h = np.array([0.7, 1.0, 1.5])
    m = th.hexagon_moduli(n[None, :], h[:, None])
    assert m.G.shape == m.B.shape == m.M_mech.shape == (3, 7)
    for i, hh in enumerate(h):
        for j, nn in enumerate(n):
            s = th.hexagon_moduli(float(nn), float(hh))
            assert np.ndim(s.B) == 0
            for k in th.MODULI:
                assert getattr(m, k)[i, j] == pytest.approx(float(getattr(s, k)), rel=1e-14, abs=1e-14)
    assert th.classify(n[None, :], h[:, None]).shape == (3, 7)


@pytest.mark.parametrize("bad", [dict(density=0.0, Ahat=1.0), dict(density=1.0, Ahat=-1.0),
                                 dict(density=np.nan, Ahat=1.0), dict(density=1.0, Ahat=1.0, K=0.0)])
def test_bad_input_is_an_input_error(bad):
    with pytest.raises(InputError, match="must be finite and > 0"):
        th.hexagon_moduli(**bad)


def test_bad_modulus_and_bulk_names():
    with pytest.raises(InputError, match="modulus 'X'"):
        th.zero_densities("X", 1.0)
    with pytest.raises(InputError, match="bulk 'C'"):
        th.classify(1.0, 1.0, bulk="C")


# ---- characteristic densities -------------------------------------------------------------

@pytest.mark.parametrize("Ahat", [0.7, 0.9, 1.0, 1.1, 1.5])
def test_n_J_is_the_root_of_q0_and_n_lo_is_n_J(Ahat):
    def q0(n):
        A0, P0 = fb.mcfl1_targets(1 / n, Ahat)
        return P0 / math.sqrt(A0) - 3.722

    ref = brentq(q0, 0.05, 20.0, xtol=1e-15)
    assert float(th.jamming_density(Ahat)) == pytest.approx(ref, rel=1e-12)
    assert float(th.lower_density(Ahat)) == float(th.jamming_density(Ahat))
    # q0 falls with n: the floppy (gray) region is exactly n < n_J
    assert q0(0.99 * ref) > 0 > q0(1.01 * ref)


def test_roots_match_sympy_nsolve():
    for r in REF["roots"]:
        got = th.zero_densities(r["modulus"], r["Ahat"])
        assert np.min(np.abs(got - r["n"])) < 1e-12 * r["n"], r
    # every root the reference has, theory finds, and no more (same counts per case)
    for h in {r["Ahat"] for r in REF["roots"]}:
        for k in ("G", "B", "M", "B_mech", "M_mech"):
            want = sorted(r["n"] for r in REF["roots"] if r["Ahat"] == h and r["modulus"] == k)
            assert len(th.zero_densities(k, h)) == len(want)


@pytest.mark.parametrize("Ahat", [0.7, 0.9, 1.0, 1.1, 1.4])
def test_upper_root_of_G_is_n_R(Ahat):
    roots = th.zero_densities("G", Ahat)
    assert roots[-1] == pytest.approx(fb.rigidity_density(Ahat), rel=1e-12)
    assert float(th.rigidity_density(Ahat)) == fb.rigidity_density(Ahat)
    # signs between the roots (G < 0 on the floppy window)
    assert th.hexagon_moduli(roots[-1] * 1.001, Ahat).G > 0 > th.hexagon_moduli(roots[-1] * 0.999, Ahat).G


def test_sign_changes_bracket_zero():
    for k in ("B", "M", "B_mech", "M_mech"):
        for r in th.zero_densities(k, 0.9):
            lo, hi = (getattr(th.hexagon_moduli(r * f, 0.9), k) for f in (1 - 1e-6, 1 + 1e-6))
            assert lo * hi < 0
            assert abs(getattr(th.hexagon_moduli(r, 0.9), k)) < 1e-9


def test_ahat_star_and_markers_match_sympy():
    s = th.critical_ahat()
    assert s == pytest.approx(REF["Ahat_star"]["Ahat"], rel=1e-12)
    assert float(th.jamming_density(s)) == pytest.approx(REF["Ahat_star"]["n"], rel=1e-10)
    assert th.hexagon_moduli(th.jamming_density(s - 0.01), s - 0.01).G < 0 < \
        th.hexagon_moduli(th.jamming_density(s + 0.01), s + 0.01).G
    for k in ("B", "M"):
        n, h = th.zero_line_tip(k)
        assert h == pytest.approx(REF["tips"][k]["Ahat"], rel=1e-10)
        assert n == pytest.approx(REF["tips"][k]["n"], rel=1e-6)  # a flat minimum in n
    # the G = 0 line in the crystalline region ends on the n_J line at Ahat*
    n, h = th.zero_line_tip("G")
    assert h == pytest.approx(s, rel=1e-9) and n == pytest.approx(REF["Ahat_star"]["n"], rel=1e-8)
    # ... and in the floppy region at the maximum of P0(A)/sqrt(A) (x = A/Ahat = sqrt 3)
    n, h = th.zero_line_tip("G", crystal=False)
    tip = (2 * 3.9 * 3 ** 0.75 / 4 / th.Q_HEX) ** 2
    assert h == pytest.approx(tip, rel=1e-9) and n == pytest.approx(1 / (math.sqrt(3) * tip), rel=1e-4)


# ---- the phase diagram ---------------------------------------------------------------------

@pytest.mark.parametrize("Ahat,densities,T7,mech", [
    (0.9, [1.0, 1.2, 2.0, 2.45, 3.0], [0, 2, 1, 3, 4], [0, 2, 4, 4, 3]),
    (1.1, [0.8, 0.92, 1.2, 2.0, 3.0], [0, 0, 1, 3, 4], [0, 0, 1, 3, 3]),
    (1.5, [0.6, 1.0, 2.5], [0, 1, 4], [0, 1, 1]),
    (2.0, [1.0, 2.0, 3.0, 20.0], [1, 4, 4, 3], [1, 1, 1, 1]),
])
def test_classification_of_known_points(Ahat, densities, T7, mech):
    assert th.classify(densities, Ahat).tolist() == T7
    assert th.classify(densities, Ahat, bulk="B_mech").tolist() == mech
    # the codes are the sign patterns of the regions' definitions
    for n, c in zip(densities, T7):
        m = th.hexagon_moduli(n, Ahat)
        sig = (m.B > 0, m.G > 0, m.M > 0)
        want = {1: (True, True, True), 2: (True, False, True), 3: (False, True, True),
                4: (False, True, False)}
        if c == 0:
            assert n < th.jamming_density(Ahat)
        else:
            assert n >= th.jamming_density(Ahat) and sig == want[c]


def test_phase_diagram_grid_and_markers():
    n = np.geomspace(0.3, 5.0, 60)
    a = np.geomspace(0.4, 6.0, 40)
    d = th.phase_diagram(n, a)
    assert d["region"].shape == (40, 60) and d["G"].shape == (40, 60)
    assert set(np.unique(d["region"]).tolist()) == {0, 1, 2, 3, 4}
    np.testing.assert_array_equal(d["n_lo"], d["n_J"])
    assert d["region"][np.arange(40)[:, None], np.arange(60)[None, :]][n[None, :] < d["n_J"][:, None]].max() == 0
    assert d["markers"]["M"][1] == pytest.approx(REF["tips"]["M"]["Ahat"], rel=1e-10)
    assert d["markers"]["B"][1] == pytest.approx(REF["tips"]["B"]["Ahat"], rel=1e-10)
    assert d["markers"]["G"][1] == pytest.approx(d["Ahat_star"], rel=1e-9)
    # above the tips no M < 0 (red) and no B < 0 (green) remains
    assert not np.any(d["region"][a > d["markers"]["M"][1]] == 4)
    assert not np.any(np.isin(d["region"][a > d["markers"]["B"][1]], (3, 4)))


# ---- the moduli on the simulator's energy --------------------------------------------------

#: 5 densities per Ahat, each Ahat with G < 0 and B < 0 points (see the sign columns)
SIM_POINTS = {0.9: [1.0, 1.25, 2.0, 2.5, 3.0], 1.1: [0.8, 1.2, 2.0, 2.5, 3.0],
              1.5: [0.6, 1.0, 1.5, 2.5, 3.0]}
#: central differences with the default h = 1e-4 (worst 8e-8 in bench_theory table 1):
#: relative to max(|value|, 1)
SIM_TOL = 1e-6


@pytest.mark.parametrize("Ahat", sorted(SIM_POINTS))
def test_affine_shear_and_dilation_moduli_on_the_simulators_energy(Ahat):
    signs = set()
    for n in SIM_POINTS[Ahat]:
        s = th.simulated_moduli(n, Ahat, cells=16, relax=False)
        m = th.hexagon_moduli(n, Ahat)
        for sim, ref in ((s["G_affine"], m.G), (s["B"], m.B), (s["B_mech"], m.B_mech)):
            assert abs(sim - float(ref)) <= SIM_TOL * max(abs(float(ref)), 1.0), (n, sim, float(ref))
        assert s["max_force_dilated"] < 1e-12  # the dilated honeycomb is in equilibrium
        signs.add((bool(m.G > 0), bool(m.B > 0)))
    assert (True, False) in signs  # B < 0 measured
    if Ahat < 1.426:
        assert any(not g for g, _ in signs)  # G < 0 measured


@pytest.mark.parametrize("n,Ahat", [(2.0, 0.9), (1.2, 1.1), (2.5, 1.5)])
def test_relaxed_shear_modulus_is_two_thirds_of_s44(n, Ahat):
    s = th.simulated_moduli(n, Ahat, cells=16)
    G = float(th.hexagon_moduli(n, Ahat).G)
    assert G > 0
    assert s["G_relaxed"] == pytest.approx(2 / 3 * G, rel=SIM_TOL)
    assert s["G_affine"] == pytest.approx(G, rel=SIM_TOL)


def test_negative_s44_crystal_relaxes_to_a_floppy_network():
    """Where S44 < 0 (here above n_J: the paper's "fragile" crystal) the honeycomb is a
    saddle: relaxed, every cell reaches P = P0 (perimeter energy ~0) and the shear modulus
    of the relaxed network vanishes."""
    n, Ahat = 1.25, 0.9
    assert n > th.jamming_density(Ahat) and th.hexagon_moduli(n, Ahat).G < 0
    s = th.simulated_moduli(n, Ahat, cells=16)
    assert s["perimeter_energy"] < 1e-12
    assert abs(s["G_relaxed"]) < 1e-6
    assert s["G_affine"] == pytest.approx(float(th.hexagon_moduli(n, Ahat).G), rel=SIM_TOL)


def test_simulated_moduli_do_not_depend_on_the_mesh_size():
    a = th.simulated_moduli(2.0, 1.1, cells=4, relax=False)
    b = th.simulated_moduli(2.0, 1.1, cells=64, relax=False)
    for k in ("G_affine", "B", "B_mech"):
        assert a[k] == pytest.approx(b[k], rel=1e-6)


# ---- MCFL-II uniform steady state (Figure 4e) ---------------------------------------------

def test_mcfl2_steady_state_solves_si_s51():
    """The right-hand sides of SI S51 vanish at the returned state (k > 0 densities)."""
    p = th.MCFL2
    n = np.array([0.8, 1.0, 1.1, 1.2, 1.3, 1.45])
    s = th.mcfl2_steady_state(n, 0.9)
    E0 = fb.brusselator_fixed_point(p["a"], p["b"], p["c"], p["D0"])[1]
    A = 1 / n
    a, b, c, D0, al, be = p["a"], p["b"], p["c"], p["D0"], p["alpha"], p["beta"]
    tA, tP = fb.mcfl1_targets(A, 0.9)
    res = [a - (b + 1) * s.M + c * s.M ** 2 * s.E,
           b * s.M - c * s.M ** 2 * s.E - s.D * s.E,
           -(s.D - D0) - be * s.D * (A - 1),
           -(s.A0 - tA) - al * (s.E - E0),
           -(s.P0 - tP) - al * (s.E - E0) / (2 * np.sqrt(s.A0))]
    assert np.max(np.abs(res)) < 1e-12
    assert np.allclose(s.q0, s.P0 / np.sqrt(s.A0), rtol=0, atol=0)
    # at A = 1 the degrader sits at D0, E at E0: MCFL-II changes nothing
    one = th.mcfl2_steady_state(1.0, 0.9)
    assert float(one.A0) == pytest.approx(float(fb.mcfl1_targets(1.0, 0.9)[0]), abs=1e-12)
    # alpha = 0: the MCFL-I targets exactly
    z = th.mcfl2_steady_state(n, 0.9, alpha=0.0)
    assert np.array_equal(z.A0, tA) and np.array_equal(z.P0, tP)


def test_mcfl2_steady_state_is_where_the_model_kernels_go():
    """The model's own update kernels (MCFL-I then MCFL-II, as the stepper calls them) for
    one cell at a frozen area below the Hopf point converge to the steady state."""
    p = th.MCFL2
    E0 = fb.brusselator_fixed_point(p["a"], p["b"], p["c"], p["D0"])[1]
    for A in (0.8, 0.87):
        area, perim = np.array([A]), np.array([3.0])
        A0, P0 = np.array([1.0]), np.array([3.9])
        M, E, D = np.array([0.5]), np.array([3.0]), np.array([p["D0"]])
        noise = np.zeros((1, 1))
        for _ in range(20000):
            fb._mcfl1_update(0.01, noise, 0, area, perim, A0, P0, 0.9, 1.0, 3.9, 1.0, 1.0)
            fb._mcfl2_update(0.01, noise, 0, area, perim, A0, P0, M, E, D, p["alpha"], p["beta"],
                             1.0, p["a"], p["b"], p["c"], p["D0"], E0, 0.2, 1.0, 1.0)
        s = th.mcfl2_steady_state(1 / A, 0.9)
        for got, want in ((D, s.D), (E, s.E), (M, s.M), (A0, s.A0), (P0, s.P0)):
            assert float(got[0]) == pytest.approx(float(want), rel=1e-7, abs=1e-9)


def test_mcfl2_without_degrader_fixed_point():
    # A <= 1 - 1/beta (n >= 1.532 for beta = 2.88): D grows without bound, E -> 0
    s = th.mcfl2_steady_state(np.array([1.6, 2.0]), 0.9)
    assert np.all(np.isinf(s.D)) and np.all(s.E == 0)
    assert np.allclose(s.M, th.MCFL2["a"] / (th.MCFL2["b"] + 1))


def test_mcfl2_crossings():
    nj = th.mcfl2_crossings(0.9, "q0")
    nr = th.mcfl2_crossings(0.9, "q_A")
    for roots, q, lev in ((nj, "q0", th.Q_J), (nr, "q_A", th.Q_HEX)):
        for r in roots:
            assert float(getattr(th.mcfl2_steady_state(r, 0.9), q)) == pytest.approx(lev, abs=1e-9)
        # an independent bracket scan at 10x the resolution finds the same number of crossings
        n = np.linspace(0.5, 3.0, 20001)
        v = getattr(th.mcfl2_steady_state(n, 0.9), q) - lev
        ok = np.isfinite(v[:-1]) & np.isfinite(v[1:])
        assert int(np.sum(ok & (np.sign(v[:-1]) != np.sign(v[1:])))) == len(roots)
    # measured: q0 = 3.722 at n = 1.2094 (MCFL-I: n_J = 1.1461); P0/sqrt(A) = 3.7224 at
    # 1.0956 and 1.2008 (MCFL-I: n_R = 1.3168, one crossing)
    assert nj == pytest.approx([1.2094088], abs=1e-6)
    assert nr == pytest.approx([1.0956053, 1.2007579], abs=1e-6)
    with pytest.raises(InputError):
        th.mcfl2_crossings(0.9, "G")
    with pytest.raises(InputError):
        th.mcfl2_steady_state(1.0, 0.9, alpha=-1.0)
