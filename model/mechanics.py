"""Public wrappers of the vertex-model kernels (geometry, energy, forces, topology).

Energy (SI eq. S46): ``E = sum_c K_c/2 (A_c - A0_c)^2 + G_c/2 (P_c - P0_c)^2`` with per-cell
arrays ``K, A0, G, P0`` (C,) float64. Forces are ``-dE/dr`` on each vertex, (V, 2).

The kernels take the mesh and the work arrays as two bundles (:func:`mesh_arrays`,
:meth:`Workspace.arrays`; the named tuples of :mod:`epimodel.kernels`).
"""

from __future__ import annotations

import numpy as np

from . import kernels as _k
from .mesh import Mesh


def mesh_arrays(mesh: Mesh) -> _k.MeshArrays:
    """The kernels' bundle of the arrays of ``mesh`` (the same arrays, not copies)."""
    return _k.MeshArrays(mesh.pos, mesh.box, mesh.he_origin, mesh.he_twin, mesh.he_next,
                         mesh.he_cell, mesh.he_off, mesh.cell_he, mesh.vert_he, mesh.cell_id)


class Workspace:
    """Work arrays sized for a mesh (allocated once; the kernels never allocate).

    The attributes are the fields of :class:`epimodel.kernels.WorkArrays` (see there for
    shapes); :meth:`arrays` bundles them for the kernels.
    """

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
        self.wbuf = np.empty((32, 3))                # one cell's edges (fused kernel)
        self.wv = np.empty(32, dtype=np.int64)
        self.convex = np.zeros(V, dtype=np.int64)    # convex corners per vertex (upkeep)
        self.hot = np.zeros(1, dtype=np.int64)       # classic steps left after a T1
        self.push = np.zeros((2, C))                 # per-cell effect force (threaded stepper)
        S = _k.SLOT                                  # the serial hot loop's slot table
        self.sv = np.zeros(C * S, dtype=np.int32)    # vertex k of cell c at c * S + k
        self.so = np.zeros((C * S, 2), dtype=np.int8)  # its outgoing half-edge's offset
        self.sh = np.zeros(C * S, dtype=np.int32)    # and that half-edge
        self.scnt = np.zeros(C, dtype=np.int64)      # sides (0: more than S, walk instead)

    def arrays(self) -> _k.WorkArrays:
        """The kernels' bundle of these arrays (the same arrays, not copies)."""
        return _k.WorkArrays(*(getattr(self, f) for f in _k.WorkArrays._fields))


def geometry(mesh: Mesh, ws: Workspace | None = None):
    """Cell areas (C,), perimeters (C,) and side counts (C,) of ``mesh``."""
    ws = ws or Workspace(mesh)
    _k._geometry(mesh_arrays(mesh), ws.arrays())
    return ws.area, ws.perim, ws.nsides


def _params(mesh, K, A0, G, P0) -> _k.CellParams:
    C = mesh.n_cells
    return _k.CellParams(*(np.broadcast_to(np.asarray(x, dtype=np.float64), (C,)).copy()
                           for x in (K, A0, G, P0)))


def energy(mesh: Mesh, K, A0, G, P0) -> float:
    """Total energy (float). ``K, A0, G, P0``: scalars or (C,) arrays."""
    p = _params(mesh, K, A0, G, P0)
    area, perim, _ = geometry(mesh)
    return float(_k._energy(area, perim, p))


def forces(mesh: Mesh, K, A0, G, P0, ws: Workspace | None = None) -> np.ndarray:
    """Vertex forces ``-dE/dr`` (V, 2)."""
    p = _params(mesh, K, A0, G, P0)
    ws = ws or Workspace(mesh)
    geometry(mesh, ws)
    _k._vm_forces(mesh_arrays(mesh), ws.arrays(), p)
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
    m, w = mesh_arrays(mesh), ws.arrays()
    _k._collect_short(w, threshold)
    _k._t1_pass(m, w, threshold, new_length, step, step, counts)
    if repair and ws.nev[0]:
        _k._repair(m, w, new_length, step, -8 * step - 1, 4)
    return ws.events[: ws.nev[0]].copy()


def force_t1(mesh: Mesh, h: int, new_length: float) -> bool:
    """T1 on the edge of half-edge ``h`` regardless of its length (False if not allowed)."""
    ws = Workspace(mesh)
    geometry(mesh, ws)
    return bool(_k._t1(mesh_arrays(mesh), ws.arrays(), h, new_length))


def folded_vertices(mesh: Mesh) -> np.ndarray:
    """Indices of vertices whose three cell angles do not sum to 2 pi (overlaps)."""
    ws = Workspace(mesh)
    geometry(mesh, ws)
    m, w = mesh_arrays(mesh), ws.arrays()
    return np.array([v for v in range(mesh.n_vertices) if _k._vertex_folded(m, w, mesh.vert_he[v])],
                    dtype=np.int64)


def node_switch(mesh: Mesh, new_length: float, step: int = 0, max_passes: int = 4) -> np.ndarray:
    """Repair folded vertices (overlaps) in place by node switches: a forced T1 on the
    shortest edge of each folded vertex (at most one per cell per pass, never making a
    two-sided cell), repeated for up to ``max_passes`` passes.

    Returns the events (n, 6) int64 with kind 2."""
    ws = Workspace(mesh)
    geometry(mesh, ws)
    ws.nev[0] = 0
    _k._repair(mesh_arrays(mesh), ws.arrays(), new_length, step, -8 * step - 5, max_passes)
    return ws.events[: ws.nev[0]].copy()


def rewrap(mesh: Mesh) -> None:
    """Wrap all vertex positions into the box in place (geometry unchanged)."""
    _k._rewrap(mesh_arrays(mesh))
