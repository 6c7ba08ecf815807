"""Plain NumPy reference twins of the epimodel numba kernels (tested against each other).

Written independently of the kernels: polygons are rebuilt by walking ``he_next`` in
Python, areas by the shoelace formula on absolute (unwrapped) coordinates, forces by the
textbook per-vertex expression with previous/next neighbours.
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
