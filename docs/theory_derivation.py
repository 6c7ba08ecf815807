"""Derive the moduli of the hexagonal MCFL-I crystal with SymPy (the SI's section II code)
and check the closed form of ``epimodel.theory.hexagon_moduli`` against it.

    python docs/theory_derivation.py            # derive, check, print the summary
    python docs/theory_derivation.py --write    # also rewrite tests/reference/theory_sympy.json

SymPy is needed only here (development time), not by epimodel: ``pip install sympy``.

What it does
------------
1. Builds the SI's expressions as printed: a box of two regular hexagons of area ``A``
   scaled by ``x`` (``Lx = x sqrt(3) a``, ``Ly = 3 x a``, ``a = sqrt(2A / (3 sqrt 3))``),
   ``E = K (A_b - A0)^2 + Gamma (P_b - P0)^2`` with ``A0, P0`` the MCFL-I relations at the
   box's hexagon area ``A_b``, and ``B2 = d^2E/dx^2 |_{x=1} / (2A)``; S44 and S45 as printed.
2. The simulator's stress stiffness ``B_mech``: ``dE/dx`` at *frozen* ``A0, P0``, then the
   feedback substituted, then ``d/dx`` at ``x = 1``, divided by ``2A``.
3. Symbolic check: ``B2`` minus the chain-rule form used by ``hexagon_moduli`` simplifies to 0
   (and the same for ``B_mech``).
4. Numeric check at 40 significant digits on n in [0.6, 3] x Ahat in {0.7, 0.9, 1.0, 1.1,
   1.5} (the issue's acceptance grid) plus a few far points: ``hexagon_moduli`` agrees to
   1e-12 relative (or 1e-12 absolute near a zero).
5. Roots with ``sympy.nsolve`` (40 digits) of G, B, M, B_mech, M_mech in n at a few Ahat,
   ``Ahat*`` (G(n_J) = 0) and the tips of the B = 0 and M = 0 lines (B = dB/dn = 0), seeded
   by the values of ``epimodel.theory`` and converged independently.
``--write`` stores 2-5 as regression values with their provenance in
``tests/reference/theory_sympy.json``, which tests/test_theory.py reads.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

import numpy as np
import sympy as sp

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "tests" / "reference" / "theory_sympy.json"
GRID_N = [round(0.6 + 0.1 * i, 10) for i in range(25)]           # 0.6 .. 3.0
GRID_AHAT = [0.7, 0.9, 1.0, 1.1, 1.5]
EXTRA = [(0.3, 0.5), (5.0, 2.0), (10.0, 3.0), (0.9, 0.7), (1.2, 0.9)]
ROOT_AHAT = [0.7, 0.9, 1.0, 1.1, 1.5, 2.0]
DPS = 40


def expressions():
    """SymPy expressions (G, G_F, B2, B_mech) in A, Ahat, a0, qhat0, K, Gamma."""
    x, A, Ahat, a0, qhat0, K, Gamma = sp.symbols("x A Ahat a0 qhat0 K Gamma", positive=True)
    A0s, P0s = sp.symbols("A0s P0s", positive=True)
    a = sp.sqrt(2 * A / (3 * sp.sqrt(3)))             # side of the hexagon
    Lx = x * sp.sqrt(3) * a                            # box of two hexagons, scaled by x
    Ly = x * 3 * a
    l1 = Ly / 3
    l2 = sp.sqrt((Lx / 2) ** 2 + (Ly / 6) ** 2)
    Ab = Lx * Ly / 2                                   # area of one hexagon
    Pb = 2 * l1 + 4 * l2                               # perimeter of one hexagon
    pb = 1 / (1 + (Ab / Ahat) ** 2)
    A0 = 2 * a0 * pb
    P0 = 2 * qhat0 * sp.sqrt(a0) * (1 - pb)
    E = K * (Ab - A0) ** 2 + Gamma * (Pb - P0) ** 2   # two hexagons (1/2 each)
    B2 = sp.diff(E, x, 2).subs({x: 1}) / (2 * A)
    # the simulator's stress: dE/dx with A0, P0 frozen, then the feedback, then d/dx
    Ef = K * (Ab - A0s) ** 2 + Gamma * (Pb - P0s) ** 2
    Bm = sp.diff(sp.diff(Ef, x).subs({A0s: A0, P0s: P0}), x).subs({x: 1}) / (2 * A)
    P0A = P0.subs({x: 1})
    G = sp.sqrt(3) * Gamma * (12 - 2 / a * P0A)          # S44
    GF = sp.sqrt(3) * Gamma * (12 - P0A / a)             # S45
    syms = dict(x=x, A=A, Ahat=Ahat, a0=a0, qhat0=qhat0, K=K, Gamma=Gamma)
    return syms, {"G": G, "G_F": GF, "B": B2, "B_mech": Bm}


def chain_rule_forms(s):
    """The closed forms of ``epimodel.theory.hexagon_moduli``, written in SymPy."""
    A, Ahat, a0, qhat0, K, Gamma = (s[k] for k in ("A", "Ahat", "a0", "qhat0", "K", "Gamma"))
    a = sp.sqrt(2 * A / (3 * sp.sqrt(3)))
    y = (A / Ahat) ** 2
    iy = 1 / (1 + y)
    c = 2 * qhat0 * sp.sqrt(a0)
    f, g = 2 * a0 * iy, c * y * iy
    sA = A / Ahat ** 2
    f1, f2 = -4 * a0 * sA * iy ** 2, -4 * a0 * (1 - 3 * y) * iy ** 3 / Ahat ** 2
    g1, g2 = 2 * c * sA * iy ** 2, 2 * c * (1 - 3 * y) * iy ** 3 / Ahat ** 2
    P = 6 * a
    u, w = A - f, P - g
    u1, u2 = 2 * A * (1 - f1), 2 * A * (1 - f1) - 4 * A * A * f2
    w1, w2 = P - 2 * A * g1, -2 * A * g1 - 4 * A * A * g2
    B = (2 * K * (u1 ** 2 + u * u2) + 2 * Gamma * (w1 ** 2 + w * w2)) / (2 * A)
    Pp = P / (2 * A)
    Pi = K * u + Gamma * Pp * w
    dPi = K * (1 - f1) + Gamma * (-P / (4 * A * A) * w + Pp * (Pp - g1))
    return {"B": B, "B_mech": 4 * A * dPi + 2 * Pi}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite " + str(REF.relative_to(ROOT)))
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import epimodel.theory as th

    s, ex = expressions()
    paper = {s["a0"]: 1, s["qhat0"]: sp.Rational(39, 10), s["K"]: sp.Rational(6, 5),
             s["Gamma"]: sp.Rational(19, 50)}
    # 3. symbolic identity of the closed forms (rational substitution keeps it exact)
    cr = chain_rule_forms(s)
    for k in ("B", "B_mech"):
        d = sp.simplify(sp.expand(ex[k] - cr[k]))
        assert d == 0, f"{k}: SymPy minus closed form = {d}"
    print("symbolic: SymPy B2 and B_mech equal the closed forms of hexagon_moduli")

    fns = {k: sp.lambdify((s["A"], s["Ahat"]), v.subs(paper), "mpmath") for k, v in ex.items()}
    import mpmath

    mpmath.mp.dps = DPS

    def val(k, n, h):
        return fns[k](1 / mpmath.mpf(str(n)), mpmath.mpf(str(h)))

    points = [(n, h) for h in GRID_AHAT for n in GRID_N] + EXTRA
    values, worst = [], 0.0
    for n, h in points:
        row = {"n": n, "Ahat": h}
        m = th.hexagon_moduli(n, h)
        for k in ("G", "G_F", "B", "B_mech"):
            v = val(k, n, h)
            row[k] = float(v)
            mine = float(getattr(m, k))
            worst = max(worst, abs(mine - float(v)) / max(abs(float(v)), 1.0))
        values.append(row)
    print(f"numeric: {len(points)} points, worst |closed form - SymPy| / max(|SymPy|, 1) = {worst:.2e}")
    assert worst < 1e-12

    # 5. roots at 40 digits, seeded by epimodel.theory
    Msym = {"M": ex["B"] + ex["G"], "M_mech": ex["B_mech"] + 2 * ex["G"] / 3}
    exprs = {**ex, **Msym}
    nsym = sp.Symbol("n", positive=True)
    roots = []
    for h in ROOT_AHAT:
        for k in ("G", "B", "M", "B_mech", "M_mech"):
            f = exprs[k].subs(paper).subs({s["Ahat"]: sp.Float(str(h), DPS)}).subs({s["A"]: 1 / nsym})
            fn = sp.lambdify(nsym, f, "mpmath")
            for seed in th.zero_densities(k, h):
                # a bracket of +-1e-6 around epimodel's root, refined by mpmath at 40 digits
                lo, hi = mpmath.mpf(seed) * (1 - mpmath.mpf("1e-6")), mpmath.mpf(seed) * (1 + mpmath.mpf("1e-6"))
                assert fn(lo) * fn(hi) < 0, (k, h, seed)
                r = mpmath.findroot(fn, (lo, hi), solver="anderson")
                roots.append({"modulus": k, "Ahat": h, "n": float(r)})
    # Ahat*: G(n_J(Ahat)) = 0 with q0(n_J) = 3.722, both equations at once
    Ah, ns = sp.symbols("Ah ns", positive=True)
    x_ = 1 / (ns * Ah)
    q0 = sp.sqrt(2) * sp.Rational(39, 10) * x_ ** 2 / sp.sqrt(1 + x_ ** 2)
    Gn = ex["G"].subs(paper).subs({s["Ahat"]: Ah, s["A"]: 1 / ns})
    a_star = th.critical_ahat()
    sol = sp.nsolve([q0 - sp.Rational(3722, 1000), Gn], [ns, Ah],
                    [th.jamming_density(a_star).item(), a_star], prec=DPS)
    star = {"n": float(sol[0]), "Ahat": float(sol[1])}
    # tips of the B = 0 and M = 0 lines: F = dF/dn = 0
    tips = {}
    for k in ("B", "M"):
        F = exprs[k].subs(paper).subs({s["Ahat"]: Ah, s["A"]: 1 / ns})
        n0, h0 = th.zero_line_tip(k)
        t = sp.nsolve([F, sp.diff(F, ns)], [ns, Ah], [n0, h0], prec=DPS)
        tips[k] = {"n": float(t[0]), "Ahat": float(t[1])}
    print("roots:", len(roots), "Ahat* =", star, "tips:", tips)

    if args.write:
        REF.write_text(json.dumps({
            "provenance": {"script": "docs/theory_derivation.py --write", "sympy": sp.__version__,
                           "mpmath": mpmath.__version__, "digits": DPS,
                           "date": datetime.date.today().isoformat(),
                           "parameters": {"a0": 1.0, "qhat0": 3.9, "K": 1.2, "Gamma": 0.38},
                           "what": "SymPy expressions of the SI section II (S44, S45, the SymPy "
                                   "B2) and B_mech, evaluated with mpmath; roots by nsolve"},
            "values": values, "roots": roots, "Ahat_star": star, "tips": tips}, indent=1) + "\n")
        print("wrote", REF)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
