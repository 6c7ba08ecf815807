"""Calibrate the MCFL-II Brusselator (a, b, c, D0) and show oscillation death.

The seed gives no Brusselator constants (DESIGN.md §5). Choice made here:

* ``c = 1`` (sets the unit of E), ``b = 3`` and ``D0 = 0.1``: the fixed point at D = D0 is an
  unstable focus with a robust limit cycle (trace of the Jacobian ~ +0.45), while the degrader
  level of a cell held at A = 0.85, ``D0 / (1 - 0.15 beta)``, makes it a stable focus (trace
  < 0): sustained compression kills the oscillation (the Hopf point is printed below);
* ``a`` is solved (brentq) so that the limit cycle of an isolated, uncompressed cell
  (A = 1, hence D = D0) has a period of exactly 9 time units (18 min at 2 min per unit);
* ``E0`` = the fixed point of E at D = D0 (``epimodel.feedback.brusselator_fixed_point``).

The period is measured from upward mean crossings of M(t) over t in [200, 600] of a DOP853
solution (rtol 1e-10), then checked with the simulator's own kernel at dt = 0.01.

Run: ``python benchmarks/calibrate_mcfl2.py [--quick] [--out DIR]``; prints Markdown tables.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from epimodel import feedback as fb

B, C, D0, TARGET = 3.0, 1.0, 0.1, 9.0
BETA = 2.88


def limit_cycle(a, b=B, c=C, D=D0, t_end=600.0):
    m0, e0 = fb.brusselator_fixed_point(a, b, c, D)

    def f(t, y):
        return [a - (b + 1) * y[0] + c * y[0] ** 2 * y[1], b * y[0] - c * y[0] ** 2 * y[1] - D * y[1]]

    s = solve_ivp(f, (0, t_end), [m0 * 1.05, e0], method="DOP853", rtol=1e-10, atol=1e-12,
                  dense_output=True)
    t = np.linspace(t_end / 3, t_end, 200001)
    m = s.sol(t)[0]
    mean = m.mean()
    up = np.flatnonzero((m[:-1] < mean) & (m[1:] >= mean))
    tc = t[up] + (mean - m[up]) / (m[up + 1] - m[up]) * (t[1] - t[0])
    period = float(np.diff(tc).mean()) if len(tc) > 2 else float("nan")
    e = s.sol(t)[1]
    return period, float(m.max() - m.min()), float(e.max() - e.min())


def hopf_area(a, b=B, c=C, D=D0, beta=BETA):
    """Sustained area below which the fixed point is stable (trace of J crosses 0)."""
    def tr(A):
        return np.trace(fb.brusselator_jacobian(a, b, c, D / (1 + beta * (A - 1))))
    return brentq(tr, 1.0 - 0.99 / beta, 1.0)


def kernel_period(a, area, t_end, dt=0.01):
    e2 = fb.Mcfl2(a=a, b=B, c=C, D0=D0, alpha=0.0)
    m0, e0 = e2.fixed_point()
    A = np.array([float(area)])
    A0, P0 = np.ones(1), np.full(1, 3.9)
    M, E, D = np.array([m0 * 1.05]), np.array([e0]), np.array([D0])
    p = list(e2.params())
    p[-2:] = [1e9, 1e9]
    n = int(round(t_end / dt))
    out = np.empty(n)
    for s in range(n):
        fb._mcfl2_update(dt, np.zeros((1, 0)), 0, A, A, A0, P0, M, E, D, *p)
        out[s] = M[0]
    x = out[n // 3:]
    mean = x.mean()
    up = np.flatnonzero((x[:-1] < mean) & (x[1:] >= mean))
    amp = float(x[-int(50 / dt):].max() - x[-int(50 / dt):].min())
    return (float(np.diff(up).mean() * dt) if len(up) > 2 else float("nan")), amp


def run(quick: bool = False, out: Path | None = None) -> dict:
    a = brentq(lambda a: limit_cycle(a, t_end=300.0 if quick else 600.0)[0] - TARGET, 1.05, 1.2,
               xtol=1e-5)
    per, amp_m, amp_e = limit_cycle(a)
    m0, e0 = fb.brusselator_fixed_point(a, B, C, D0)
    tr = float(np.trace(fb.brusselator_jacobian(a, B, C, D0)))
    Ah = hopf_area(a)
    lines = ["## MCFL-II calibration (isolated cell, A = 1)", "",
             "| a | b | c | D0 | E0 = E* | M* | trace J | period (DOP853) | amp E | Hopf area |",
             "|---|---|---|---|---|---|---|---|---|---|",
             f"| {a:.5f} | {B} | {C} | {D0} | {e0:.6f} | {m0:.6f} | {tr:.3f} | {per:.4f} | "
             f"{amp_e:.3f} | {Ah:.4f} |", ""]
    lines += ["## Oscillation under sustained area A (simulator kernel, dt = 0.01, "
              f"{'300' if quick else '1500'} time units; D relaxes with tau_D = 120)", "",
              "| A | D* = D0/(1+beta(A-1)) | trace J | period | late amplitude of M |",
              "|---|---|---|---|---|"]
    res = {"a": a, "b": B, "c": C, "D0": D0, "E0": e0, "period": per, "hopf_area": Ah}
    areas = (1.0, 0.95, 0.85) if quick else (1.1, 1.0, 0.95, 0.9, 0.85, 0.8)
    for A in areas:
        Ds = D0 / (1 + BETA * (A - 1))
        trA = float(np.trace(fb.brusselator_jacobian(a, B, C, Ds)))
        p, amp = kernel_period(a, A, 300.0 if quick else 1500.0)
        lines.append(f"| {A} | {Ds:.4f} | {trA:.3f} | {p:.3f} | {amp:.2e} |")
        res[f"amp_{A}"] = amp
    text = "\n".join(lines) + "\n"
    print(text)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "calibrate_mcfl2.md").write_text(text)
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    run(a.quick, a.out)
