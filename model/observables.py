"""Per-cell and per-frame observables of a vertex-model state.

Per cell: area, perimeter, shape index ``q = P / sqrt(A)``, number of sides, polygon
centroid, asphericity (SI S55-S57), force-moment tensor (S53-S54) and pressure.

Decisions where the SI is silent:

* shape tensor ``M = sum_i d_i (x) d_i`` with ``d_i`` the vertex position relative to the
  *vertex mean* of the cell (the SI writes ``r_i``; positions must be relative to the cell
  for the tensor to be a shape measure); ``kappa = |l1 - l2| / (l1 + l2)``.
* force-moment tensor ``Sigma = sum_i d_i (x) f_i^c`` with ``f_i^c = -dE_c/dr_i`` the force
  that *this cell's* energy exerts on its vertex i (the total vertex force vanishes in
  mechanical equilibrium, which would make every stress zero). Because sum_i f_i^c = 0 the
  reference point does not matter. By Euler's theorem
  ``tr Sigma = -(2 K A (A - A0) + G P (P - P0))``; the cell pressure is
  ``-tr Sigma / (2 A) = K (A - A0) + G P (P - P0) / (2 A)``, and the pressure fluctuation of
  a frame is the standard deviation of the pressure over its cells.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _cell_observables(pos, he_origin, he_next, cell_he, dvec, area, perim, K, A0, G, P0,
                      box, cen, asph, sigma, poly_xy, poly_ptr):
    k = 0
    poly_ptr[0] = 0
    for c in range(cell_he.shape[0]):
        h0 = cell_he[c]
        h = h0
        start = k
        a0 = he_origin[h0]
        px = pos[a0, 0]
        py = pos[a0, 1]
        sx = 0.0
        sy = 0.0
        while True:
            poly_xy[k, 0] = px
            poly_xy[k, 1] = py
            sx += px
            sy += py
            px += dvec[h, 0]
            py += dvec[h, 1]
            k += 1
            h = he_next[h]
            if h == h0:
                break
        poly_ptr[c + 1] = k
        n = k - start
        mx = sx / n
        my = sy / n
        # polygon centroid (relative coordinates for accuracy)
        cx = 0.0
        cy = 0.0
        m00 = 0.0
        m01 = 0.0
        m11 = 0.0
        s00 = 0.0
        s01 = 0.0
        s10 = 0.0
        s11 = 0.0
        ka = K[c] * (area[c] - A0[c])
        gp = G[c] * (perim[c] - P0[c])
        for i in range(n):
            j = start + i
            jn = start + (i + 1) % n
            jp = start + (i - 1 + n) % n
            x0 = poly_xy[j, 0] - mx
            y0 = poly_xy[j, 1] - my
            x1 = poly_xy[jn, 0] - mx
            y1 = poly_xy[jn, 1] - my
            xp = poly_xy[jp, 0] - mx
            yp = poly_xy[jp, 1] - my
            cr = x0 * y1 - x1 * y0
            cx += (x0 + x1) * cr
            cy += (y0 + y1) * cr
            m00 += x0 * x0
            m01 += x0 * y0
            m11 += y0 * y0
            dax = 0.5 * (y1 - yp)
            day = 0.5 * (xp - x1)
            e1x = x0 - xp
            e1y = y0 - yp
            e2x = x0 - x1
            e2y = y0 - y1
            l1 = math.sqrt(e1x * e1x + e1y * e1y)
            l2 = math.sqrt(e2x * e2x + e2y * e2y)
            dpx = 0.0
            dpy = 0.0
            if l1 > 0.0:
                dpx += e1x / l1
                dpy += e1y / l1
            if l2 > 0.0:
                dpx += e2x / l2
                dpy += e2y / l2
            fx = -(ka * dax + gp * dpx)
            fy = -(ka * day + gp * dpy)
            s00 += x0 * fx
            s01 += x0 * fy
            s10 += y0 * fx
            s11 += y0 * fy
        x = mx + cx / (6.0 * area[c])
        y = my + cy / (6.0 * area[c])
        cen[c, 0] = x - math.floor(x / box[0]) * box[0]
        cen[c, 1] = y - math.floor(y / box[1]) * box[1]
        tr = m00 + m11
        hd = 0.5 * (m00 - m11)
        disc = math.sqrt(hd * hd + m01 * m01)  # (l1 - l2) / 2 without cancellation
        asph[c] = (2.0 * disc) / tr if tr > 0.0 else 0.0
        sigma[c, 0] = s00
        sigma[c, 1] = s01
        sigma[c, 2] = s10
        sigma[c, 3] = s11


def cell_observables(mesh, ws, K, A0, G, P0):
    """Per-cell observables of ``mesh`` (geometry in ``ws`` must be current).

    Returns a dict of arrays: ``centroid`` (C, 2) wrapped into the box, ``asphericity``
    (C,), ``sigma`` (C, 4) = (xx, xy, yx, yy), ``pressure`` (C,), ``poly_xy`` (H, 2) cell
    outlines counter-clockwise (each cell in the frame of its first vertex, so a cell
    crossing the boundary sticks out of the box) and ``poly_ptr`` (C + 1,).
    """
    C, H = mesh.n_cells, mesh.n_half_edges
    cen = np.empty((C, 2))
    asph = np.empty(C)
    sigma = np.empty((C, 4))
    poly_xy = np.empty((H, 2))
    poly_ptr = np.empty(C + 1, dtype=np.int64)
    _cell_observables(mesh.pos, mesh.he_origin, mesh.he_next, mesh.cell_he, ws.dvec, ws.area,
                      ws.perim, K, A0, G, P0, mesh.box, cen, asph, sigma, poly_xy, poly_ptr)
    pressure = -(sigma[:, 0] + sigma[:, 3]) / (2.0 * ws.area)
    return {"centroid": cen, "asphericity": asph, "sigma": sigma, "pressure": pressure,
            "poly_xy": poly_xy, "poly_ptr": poly_ptr}


def polygon_distribution(nsides: np.ndarray, max_sides: int = 12) -> np.ndarray:
    """Fraction of cells with 3, 4, ..., ``max_sides`` (last bin: or more) sides."""
    n = np.clip(nsides, 3, max_sides) - 3
    return np.bincount(n, minlength=max_sides - 2) / max(len(nsides), 1)


def hexagon_shear_modulus_si(Gamma: float, A: float, P0: float) -> float:
    """The SI's shear modulus of the hexagonal ground state, eq. S44 (as printed).

    It equals (1/A) d²e/dε² of the energy per cell e under an *affine* pure shear
    (Lx(1+ε), Ly/(1+ε), vertices moved with the box), i.e. 6 times the relaxed continuum
    shear modulus e''_relaxed/(4A): a factor 4 of convention and 3/2 for the non-affine
    relaxation of the honeycomb (docs/model.md)."""
    a = np.sqrt(2 * A / (3 * np.sqrt(3)))
    return float(np.sqrt(3) * Gamma * (12 - 2 / a * P0))
