"""Public wrappers of the vertex-model kernels (geometry, energy, forces, topology).

Energy (SI eq. S46): ``E = sum_c K_c/2 (A_c - A0_c)^2 + G_c/2 (P_c - P0_c)^2`` with per-cell
arrays ``K, A0, G, P0`` (C,) float64. Forces are ``-dE/dr`` on each vertex, (V, 2).
"""

from __future__ import annotations

import numpy as np

from . import kernels as _k
from .mesh import Mesh


class Workspace:
    """Work arrays sized for a mesh (allocated once; the kernels never allocate)."""

    def __init__(self, mesh: Mesh, events: int | None = None):
        C, V, H = mesh.n_cells, mesh.n_vertices, mesh.n_half_edges
        self.area = np.zeros(C)
        self.perim = np.zeros(C)
        self.nsides = np.zeros(C, dtype=np.int64)
        self.dvec = np.zeros((H, 2))
        self.elen = np.zeros(H)
        self.ka = np.zeros(C)
        self.gp = np.zeros(C)
        self.F = np.zeros((V, 2))
        self.F2 = np.zeros((V, 2))
        self.pos0 = np.zeros((V, 2))
        self.stamp = np.full(C, np.iinfo(np.int64).min, dtype=np.int64)
        self.events = np.zeros((events or 4 * C + 1024, 6), dtype=np.int64)
        self.nev = np.zeros(1, dtype=np.int64)
        self.cen = np.zeros((C, 2))
        self.cell_lmin = np.zeros(C)
        self.short = np.zeros(H, dtype=np.int32)     # T1 candidates (half-edges)
        self.nshort = np.zeros(1, dtype=np.int64)


def geometry(mesh: Mesh, ws: Workspace | None = None):
    """Cell areas (C,), perimeters (C,) and side counts (C,) of ``mesh``."""
    ws = ws or Workspace(mesh)
    _k._geometry(mesh.pos, mesh.he_origin, mesh.he_next, mesh.he_off, mesh.cell_he, mesh.box,
                 ws.area, ws.perim, ws.nsides, ws.dvec, ws.elen)
    return ws.area, ws.perim, ws.nsides


def _params(mesh, K, A0, G, P0):
    C = mesh.n_cells
    return [np.broadcast_to(np.asarray(x, dtype=np.float64), (C,)).copy() for x in (K, A0, G, P0)]


def energy(mesh: Mesh, K, A0, G, P0) -> float:
    """Total energy (float). ``K, A0, G, P0``: scalars or (C,) arrays."""
    K, A0, G, P0 = _params(mesh, K, A0, G, P0)
    area, perim, _ = geometry(mesh)
    return float(_k._energy(area, perim, K, A0, G, P0))


def forces(mesh: Mesh, K, A0, G, P0, ws: Workspace | None = None) -> np.ndarray:
    """Vertex forces ``-dE/dr`` (V, 2)."""
    K, A0, G, P0 = _params(mesh, K, A0, G, P0)
    ws = ws or Workspace(mesh)
    geometry(mesh, ws)
    _k._vm_forces(mesh.he_origin, mesh.he_next, mesh.he_cell, ws.dvec, ws.elen, ws.area,
                  ws.perim, K, A0, G, P0, ws.ka, ws.gp, ws.F)
    return ws.F.copy()


def t1_transitions(mesh: Mesh, threshold: float, new_length: float | None = None,
                   step: int = 0, ws: Workspace | None = None, repair: bool = True) -> np.ndarray:
    """One T1 pass in place: every edge shorter than ``threshold`` is flipped, at most one
    T1 per cell per pass, never producing a cell with fewer than 3 sides.

    The new edge is perpendicular to the old one, centred on its midpoint, and
    ``new_length`` long (default ``1.5 * threshold``). Returns the events (n, 6) int64:
    step, kind (1 = T1), and the ids of the four cells (the two that lost the edge first).
    Vertices folded by a new edge (possible when a neighbouring edge is shorter than the new
    one) are repaired on the spot by node switches (kind 2 events); with ``repair`` a full
    node-switch pass follows (as at the periodic checks of a run).
    """
    if new_length is None:
        new_length = 1.5 * threshold
    ws = ws or Workspace(mesh)
    geometry(mesh, ws)
    ws.nev[0] = 0
    counts = np.zeros(2, dtype=np.int64)
    _k._collect_short(ws.elen, threshold, ws.short, ws.nshort)
    _k._t1_pass(threshold, new_length, step, mesh.pos, mesh.box, mesh.he_origin, mesh.he_twin,
                mesh.he_next, mesh.he_cell, mesh.he_off, mesh.cell_he, mesh.vert_he, ws.area,
                ws.perim, ws.nsides, ws.dvec, ws.elen, ws.stamp, step, mesh.cell_id, ws.events,
                ws.nev, counts, ws.short, ws.nshort)
    if repair and ws.nev[0]:
        _k._repair(new_length, step, mesh.pos, mesh.box, mesh.he_origin, mesh.he_twin,
                   mesh.he_next, mesh.he_cell, mesh.he_off, mesh.cell_he, mesh.vert_he, ws.area,
                   ws.perim, ws.nsides, ws.dvec, ws.elen, ws.stamp, -8 * step - 1,
                   mesh.cell_id, ws.events, ws.nev, 4)
    return ws.events[: ws.nev[0]].copy()


def force_t1(mesh: Mesh, h: int, new_length: float) -> bool:
    """T1 on the edge of half-edge ``h`` regardless of its length (False if not allowed)."""
    ws = Workspace(mesh)
    geometry(mesh, ws)
    return bool(_k._t1(h, new_length, mesh.pos, mesh.box, mesh.he_origin, mesh.he_twin,
                       mesh.he_next, mesh.he_cell, mesh.he_off, mesh.cell_he, mesh.vert_he,
                       ws.area, ws.perim, ws.nsides, ws.dvec, ws.elen))


def folded_vertices(mesh: Mesh) -> np.ndarray:
    """Indices of vertices whose three cell angles do not sum to 2 pi (overlaps)."""
    ws = Workspace(mesh)
    geometry(mesh, ws)
    return np.array([v for v in range(mesh.n_vertices)
                     if _k._vertex_folded(mesh.vert_he[v], mesh.he_next, mesh.he_twin, ws.dvec)],
                    dtype=np.int64)


def node_switch(mesh: Mesh, new_length: float, step: int = 0, max_passes: int = 4) -> np.ndarray:
    """Repair folded vertices (overlaps) in place by node switches: a forced T1 on the
    shortest edge of each folded vertex (at most one per cell per pass, never making a
    two-sided cell), repeated for up to ``max_passes`` passes.

    Returns the events (n, 6) int64 with kind 2."""
    ws = Workspace(mesh)
    geometry(mesh, ws)
    ws.nev[0] = 0
    _k._repair(new_length, step, mesh.pos, mesh.box, mesh.he_origin, mesh.he_twin,
               mesh.he_next, mesh.he_cell, mesh.he_off, mesh.cell_he, mesh.vert_he, ws.area,
               ws.perim, ws.nsides, ws.dvec, ws.elen, ws.stamp, -8 * step - 5, mesh.cell_id,
               ws.events, ws.nev, max_passes)
    return ws.events[: ws.nev[0]].copy()


def rewrap(mesh: Mesh) -> None:
    """Wrap all vertex positions into the box in place (geometry unchanged)."""
    _k._rewrap(mesh.pos, mesh.box, mesh.he_next, mesh.he_twin, mesh.he_off, mesh.vert_he)
