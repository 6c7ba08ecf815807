"""Reference twins of the numba kernels of :mod:`epimodel.kernels` (plain NumPy), and tyssue.

A plain NumPy reference for the tests (``tests/test_model_mesh.py``,
``tests/test_model_division.py``) and the benchmarks (``bench_model`` times tyssue through
:func:`tyssue_sheet`). Written independently of the kernels: polygons are rebuilt by walking
``he_next`` in Python, areas by the shoelace formula on absolute (unwrapped) coordinates,
forces by the textbook per-vertex expression with previous/next neighbours. Not part of the
public API.
"""

from __future__ import annotations

import numpy as np


def polygons(m):
    """List of (vertex indices, (n, 2) unwrapped coordinates) per cell."""
    out = []
    for c in range(m.n_cells):
        h0 = h = int(m.cell_he[c])
        verts, pts = [], []
        p = m.pos[m.he_origin[h0]].astype(float).copy()
        while True:
            a = int(m.he_origin[h])
            b = int(m.he_origin[m.he_next[h]])
            verts.append(a)
            pts.append(p.copy())
            p = p + (m.pos[b] + m.he_off[h] * m.box - m.pos[a])
            h = int(m.he_next[h])
            if h == h0:
                break
        out.append((np.array(verts), np.array(pts)))
    return out


def areas_perimeters(m):
    A, P = [], []
    for _, r in polygons(m):
        x, y = r[:, 0], r[:, 1]
        A.append(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
        P.append(np.linalg.norm(np.roll(r, -1, axis=0) - r, axis=1).sum())
    return np.array(A), np.array(P)


def energy(m, K, A0, G, P0):
    A, P = areas_perimeters(m)
    return float(np.sum(0.5 * K * (A - A0) ** 2 + 0.5 * G * (P - P0) ** 2))


def forces(m, K, A0, G, P0):
    """-dE/dr from dA/dr_i = 1/2 (y_{i+1} - y_{i-1}, x_{i-1} - x_{i+1}) and
    dP/dr_i = (r_i - r_{i-1})/|.| + (r_i - r_{i+1})/|.|."""
    K, A0, G, P0 = (np.broadcast_to(np.asarray(v, float), (m.n_cells,)) for v in (K, A0, G, P0))
    A, P = areas_perimeters(m)
    F = np.zeros((m.n_vertices, 2))
    for c, (verts, r) in enumerate(polygons(m)):
        rp = np.roll(r, 1, axis=0)
        rn = np.roll(r, -1, axis=0)
        dA = 0.5 * np.stack([rn[:, 1] - rp[:, 1], rp[:, 0] - rn[:, 0]], axis=1)
        e1 = r - rp
        e2 = r - rn
        dP = e1 / np.linalg.norm(e1, axis=1)[:, None] + e2 / np.linalg.norm(e2, axis=1)[:, None]
        g = K[c] * (A[c] - A0[c]) * dA + G[c] * (P[c] - P0[c]) * dP
        np.add.at(F, verts, -g)
    return F


def motility_forces(m, theta, v0):
    """Each vertex pushed by the mean of v0 p over its three cells."""
    F = np.zeros((m.n_vertices, 2))
    for c, (verts, _) in enumerate(polygons(m)):
        np.add.at(F, verts, v0 / 3.0 * np.array([np.cos(theta[c]), np.sin(theta[c])]))
    return F


def centroids(m):
    out = []
    for _, r in polygons(m):
        x, y = r[:, 0], r[:, 1]
        cr = x * np.roll(y, -1) - np.roll(x, -1) * y
        a = 0.5 * cr.sum()
        out.append([np.sum((x + np.roll(x, -1)) * cr) / (6 * a), np.sum((y + np.roll(y, -1)) * cr) / (6 * a)])
    return np.mod(np.array(out), m.box)


def shape_tensor_asphericity(m):
    """SI S55-S57 with vertex positions relative to the vertex mean."""
    out = []
    for _, r in polygons(m):
        d = r - r.mean(0)
        M = d.T @ d
        lam = np.linalg.eigvalsh(M)
        out.append(abs(lam[1] - lam[0]) / (lam[1] + lam[0]))
    return np.array(out)


def force_moment(m, K, A0, G, P0):
    """SI S53-S54 per cell: sum_i (r_i - centroid) (x) f_i^c with f_i^c = -dE_c/dr_i."""
    K, A0, G, P0 = (np.broadcast_to(np.asarray(v, float), (m.n_cells,)) for v in (K, A0, G, P0))
    A, P = areas_perimeters(m)
    out = []
    for c, (verts, r) in enumerate(polygons(m)):
        rp = np.roll(r, 1, axis=0)
        rn = np.roll(r, -1, axis=0)
        dA = 0.5 * np.stack([rn[:, 1] - rp[:, 1], rp[:, 0] - rn[:, 0]], axis=1)
        e1 = r - rp
        e2 = r - rn
        dP = e1 / np.linalg.norm(e1, axis=1)[:, None] + e2 / np.linalg.norm(e2, axis=1)[:, None]
        f = -(K[c] * (A[c] - A0[c]) * dA + G[c] * (P[c] - P0[c]) * dP)
        d = r - r.mean(0)
        out.append(d.T @ f)
    return np.array(out)


# ---- the peer library: tyssue 1.1 ------------------------------------------------------

def _install_quantities_stub():
    """tyssue.dynamics imports ``quantities`` only for unit metadata; it is not a
    dependency of this project. When it is missing, register a metadata-only stand-in so
    tyssue's effectors import (numbers are unaffected)."""
    import sys
    import types

    try:
        import quantities  # noqa: F401
        return
    except ImportError:
        pass

    class _Q:
        def __init__(self, *a, **k):
            pass

        def __mul__(self, other):
            return self

        __rmul__ = __truediv__ = __rtruediv__ = __pow__ = __mul__

    mod = types.ModuleType("quantities")
    mod.UnitQuantity = _Q
    mod.Quantity = _Q
    mod.constants = types.SimpleNamespace(k=_Q())
    def _attr(name):
        if name.startswith("__"):  # module dunders (__file__, __path__) must stay absent
            raise AttributeError(name)
        return _Q()

    mod.__getattr__ = _attr
    sys.modules["quantities"] = mod


def tyssue_sheet(m, K=1.2, A0=1.0, G=0.38, P0=3.9):
    """The same periodic mesh as a tyssue 1.1 planar periodic Sheet (same half-edges,
    same faces, positions wrapped into the box) with the same energy parameters.

    Returns (sheet, geometry class, model). tyssue's ``update_all`` computes the unit edge
    vectors before the lengths, so it is called twice here (otherwise the first perimeter
    gradient uses stale lengths)."""
    import pandas as pd

    _install_quantities_stub()
    from tyssue import PlanarGeometry, Sheet
    from tyssue.config.geometry import planar_periodic_sheet
    from tyssue.dynamics import effectors, model_factory

    specs = planar_periodic_sheet()
    specs["settings"]["boundaries"] = {"x": [0.0, float(m.box[0])], "y": [0.0, float(m.box[1])]}
    pos = np.mod(m.pos, m.box)
    vert = pd.DataFrame({"x": pos[:, 0], "y": pos[:, 1]})
    edge = pd.DataFrame({"srce": m.he_origin, "trgt": m.he_origin[m.he_twin], "face": m.he_cell})
    face = pd.DataFrame({"x": np.zeros(m.n_cells), "y": np.zeros(m.n_cells)})
    sheet = Sheet("epimodel", {"vert": vert, "edge": edge, "face": face}, specs)
    sheet.face_df["area_elasticity"] = K
    sheet.face_df["prefered_area"] = A0
    sheet.face_df["perimeter_elasticity"] = G
    sheet.face_df["prefered_perimeter"] = P0
    sheet.vert_df["viscosity"] = 1.0
    PlanarGeometry.update_all(sheet)
    PlanarGeometry.update_all(sheet)
    model = model_factory([effectors.FaceAreaElasticity, effectors.PerimeterElasticity])
    return sheet, PlanarGeometry, model


def folded_vertices(m):
    """Vertices whose three cell angles (counter-clockwise from the outgoing edge to the
    reversed incoming edge of each cell) do not sum to 2 pi."""
    d = m.edge_vectors()
    out = []
    for v in range(m.n_vertices):
        hs = np.flatnonzero(m.he_origin == v)
        total = 0.0
        for h in hs:
            # previous half-edge of h in its cell: the one whose next is h
            p = int(np.flatnonzero(m.he_next == h)[0])
            u, w = d[h], -d[p]
            total += np.arctan2(u[0] * w[1] - u[1] * w[0], u @ w) % (2 * np.pi)
        if abs(total - 2 * np.pi) > 1e-6:
            out.append(v)
    return np.array(out, dtype=np.int64)
