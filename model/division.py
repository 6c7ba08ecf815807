"""Cell division (the paper's SI III.B.3, docs/design.md §5) as a topology-changing effect.

Each cell carries a cyclin level ``cyclin`` with ``dc/dt = 1`` (SI S52), its ``parent_id``
(-1 for the initial cells) and ``generation`` (0 for the initial cells); the three are
effect fields, so they are recorded per frame in ``Trajectory.cells``.

Selection. The paper picks a cell "with a probability rate r" per step at ``dt = 0.01``
(r = 5e-5 ... 1e-3). We read ``r`` in those units and use the rate ``r / 0.01`` per model
time unit internally, so a scene keeps its meaning at any ``run.dt``. Divisions are
evaluated every ``every`` steps (the *topology hook* run by :func:`epimodel.simulate`
between step blocks): each cell is selected with probability ``1 - exp(-rate every dt)``,
and a selected cell divides only if ``cyclin > c_th`` and ``area > A_th``. The random
numbers come from the run's generator, so runs and resumed runs stay bit-identical.

The cut. The dividing line passes through the polygon's area centroid, perpendicular to
the long axis of its shape tensor ``sum_i d_i (x) d_i`` (``d_i`` vertex positions relative to
the vertex mean, SI S55, as :mod:`epimodel.observables`; note that it changes when a
neighbour's division inserts a vertex on a shared edge). It meets the boundary at the nearest
crossing on each side of the centroid, so the chord lies inside the cell even for a
non-convex polygon; a crossing closer than 0.1 % of an edge length to a vertex is moved to
that distance (the cut then deviates from perpendicular by well under a degree). A cell
whose centroid lies outside its own (strongly non-convex) outline, or whose cut would give a
daughter of non-positive area, is not divided this time (it may be picked again). Two new
vertices are inserted on the crossed edges (the two neighbours across them gain a side),
the chord becomes a new edge. Because the new vertices lie on the old edges, every
neighbour keeps its area and the daughters' areas sum to the mother's (to round-off).
Geometry is computed in the mother's unwrapped frame, so the cut works across the periodic
boundary; the new vertices are stored wrapped into the box with consistent image offsets.

Daughters. Both daughters get new, never-reused ids (``mesh.next_id``); the first keeps the
mother's array index, the second is appended. They inherit every per-cell value (K, A0, G,
P0 and every effect field), restart ``cyclin = 0``, get ``parent_id`` = the mother's id and
``generation + 1``; their unwrapped centroid tracks start at the mother's unwrapped
position plus their offset from her centroid. Each division is logged as an event
``(step, 3, mother_id, daughter_1_id, daughter_2_id, -1)`` (kind ``"division"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from epitool.errors import InputError

from .effect import Effect
from .mesh import Mesh

DIVISION_EVENT = 3
#: the paper's division probability r is per step of this length
PAPER_DT = 0.01
#: a cut crossing closer than this fraction of an edge to a vertex is moved to this distance
VERTEX_MARGIN = 1e-3


@njit(cache=True)
def _division_update(dt, noise, k0, area, perim, A0, P0, cyclin, parent_id, generation,
                     r, c_th, A_th, every, t_stop):
    for c in range(cyclin.shape[0]):
        cyclin[c] += dt


@dataclass
class Division(Effect):
    """Cell division: cyclin clock, random selection, thresholds, cut perpendicular to the
    long axis (see the module docstring).

    Parameters
    ----------
    r : float
        Selection probability per step of 0.01 time units (the paper's convention);
        the rate per time unit is ``r / 0.01``.
    c_th : float
        Cyclin threshold (time units since birth).
    A_th : float
        Area threshold.
    every : int
        Steps between division checks (the topology hook).
    t_stop : float
        No cell is selected from this model time on (default ``inf``: never stops). Not in
        the paper: a protocol switch for the Figure 1 runs, which crowd the tissue by division
        and then age it at the density reached -- the plateau of N(t) that the paper's runs
        reach when every cell has fallen below ``A_th`` (SI Fig. T17), in a run short enough
        for a test. The cyclin clock keeps running after ``t_stop``.
    """

    r: float = 5e-5
    c_th: float = 25.0
    A_th: float = 0.3
    every: int = 10
    t_stop: float = math.inf

    name: ClassVar[str] = "division"
    module: ClassVar[str] = "epimodel.division"
    fields: ClassVar[tuple] = ("cyclin", "parent_id", "generation")
    update: ClassVar[str | None] = "_division_update"
    changes_topology: ClassVar[bool] = True

    @property
    def rate(self) -> float:
        """Selection rate per model time unit (``r / 0.01``)."""
        return self.r / PAPER_DT

    def init_fields(self, n_cells, rng):
        return {"cyclin": np.zeros(n_cells), "parent_id": np.full(n_cells, -1.0),
                "generation": np.zeros(n_cells)}

    def validate(self):
        for k in ("r", "c_th", "A_th"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"effects.division: {k} must be a finite number >= 0 (got {v})")
        if self.r * 1.0 > 1.0:
            raise InputError(f"effects.division: r = {self.r} is a probability per step (<= 1)")
        if int(self.every) < 1:
            raise InputError(f"effects.division: every must be >= 1 (got {self.every})")
        if not (self.t_stop >= 0):
            raise InputError(f"effects.division: t_stop must be >= 0 or inf (got {self.t_stop})")

    # ---- topology hook (called by simulate between blocks) -----------------------------
    def topology_hook(self, st, index: int) -> np.ndarray:
        """Select and divide cells of the simulation state ``st`` in place; returns events."""
        from .mechanics import Workspace, geometry, mesh_arrays

        mesh = st.mesh
        if st.step * st.scene.run.dt >= self.t_stop:
            return np.zeros((0, 6), np.int64)
        geometry(mesh, st.ws)
        area = st.ws.area
        C = mesh.n_cells
        p = -math.expm1(-self.rate * int(self.every) * st.scene.run.dt)
        u = st.rng.random(C)
        cyc = st.fields[f"e{index}_cyclin"]
        chosen = np.flatnonzero((u < p) & (cyc > self.c_th) & (area > self.A_th))
        if chosen.size == 0:
            return np.zeros((0, 6), np.int64)
        # bring the centroid tracks up to date before cells change
        from . import kernels as _k

        cen = np.empty((C, 2))
        _k._centroids(mesh_arrays(mesh), st.ws.arrays(), cen)
        _k._track(cen, st.cen_prev, st.disp, mesh.box)
        new_mesh, mothers, ev = divide_cells(mesh, chosen, step=st.step)
        n_new = new_mesh.n_cells - C
        if n_new == 0:
            return ev
        src = np.concatenate([np.arange(C), mothers])  # source row of every new-mesh cell
        for k in ("K", "A0", "G", "P0"):
            setattr(st, k, np.ascontiguousarray(getattr(st, k)[src]))
        for k in list(st.fields):
            st.fields[k] = np.ascontiguousarray(st.fields[k][src])
        daughters = np.concatenate([mothers, np.arange(C, C + n_new)])
        mids = mesh.cell_id[np.concatenate([mothers, mothers])]
        st.fields[f"e{index}_cyclin"][daughters] = 0.0
        st.fields[f"e{index}_parent_id"][daughters] = mids.astype(np.float64)
        st.fields[f"e{index}_generation"][daughters] += 1.0
        # tracks: unwrapped daughter = unwrapped mother + (daughter - mother centroid)
        ws = Workspace(new_mesh)
        geometry(new_mesh, ws)
        if hasattr(ws, "short"):  # the stepper's T1 candidate list, rebuilt for the new mesh
            _k._collect_short(ws.arrays(), float(st.scene.topology.t1_threshold))
        ncen = np.empty((new_mesh.n_cells, 2))
        _k._centroids(mesh_arrays(new_mesh), ws.arrays(), ncen)
        mom_src = np.concatenate([mothers, mothers])
        delta = ncen[daughters] - st.cen_prev[mom_src]
        delta -= np.round(delta / mesh.box) * mesh.box
        unwrapped = st.cen0[mom_src] + st.disp[mom_src] + delta
        cen0 = st.cen0[src].copy()
        disp = st.disp[src].copy()
        cen_prev = st.cen_prev[src].copy()
        cen0[daughters] = unwrapped
        disp[daughters] = 0.0
        cen_prev[daughters] = ncen[daughters]
        st.cen0, st.disp, st.cen_prev = cen0, disp, cen_prev
        st.mesh = new_mesh
        st.ws = ws
        return ev


def _cell_frame(mesh: Mesh, c: int):
    """Half-edges, vertices, unwrapped local positions and image indices of cell ``c``."""
    box = mesh.box
    hs = mesh.cell_half_edges(c)
    vs = mesh.he_origin[hs]
    L = np.empty((len(hs) + 1, 2))
    L[0] = mesh.pos[vs[0]]
    for i, h in enumerate(hs):
        t = mesh.he_origin[mesh.he_next[h]]
        L[i + 1] = L[i] + mesh.pos[t] + mesh.he_off[h] * box - mesh.pos[mesh.he_origin[h]]
    m = np.rint((L[:-1] - mesh.pos[vs]) / box).astype(np.int64)
    return np.array(hs), vs, L, m


def _shoelace(p):
    r = p - p[0]
    q = np.roll(r, -1, axis=0)
    return 0.5 * float((r[:, 0] * q[:, 1] - q[:, 0] * r[:, 1]).sum())


def _daughter(L, X, Y, ia, ib, n):
    """Outline X, vertices ia+1 .. ib, Y of the daughter cut off by the chord X -> Y."""
    idx = [(ia + 1 + j) % n for j in range((ib - ia) % n)]
    return np.vstack([X[None], L[idx], Y[None]])


def cut_line(poly: np.ndarray):
    """Centroid and unit direction of the division line of polygon ``poly`` (n, 2), CCW.

    The line passes through the area centroid, perpendicular to the long axis (largest
    eigenvalue eigenvector) of the vertex shape tensor."""
    p0 = poly[0]
    r = poly - p0
    q = np.roll(r, -1, axis=0)
    cr = r[:, 0] * q[:, 1] - q[:, 0] * r[:, 1]
    A = 0.5 * cr.sum()
    cen = p0 + ((r + q) * cr[:, None]).sum(0) / (6.0 * A)
    d = poly - poly.mean(0)
    S = d.T @ d
    w, v = np.linalg.eigh(S)
    long_axis = v[:, 1]
    return cen, np.array([-long_axis[1], long_axis[0]]), long_axis


def divide_cells(mesh: Mesh, cells, step: int = 0):
    """Divide the cells with indices ``cells`` of ``mesh``; returns ``(new_mesh, mothers,
    events)``.

    ``new_mesh`` has the daughters: the first at the mother's index (new id), the second
    appended (index ``C + k`` for the k-th successful division); ``mothers`` (k,) are the
    indices of the cells that divided, in that order (a cell whose cut cannot be placed --
    the centroid outside a strongly non-convex polygon -- is skipped); ``events`` (k, 6).
    ``mesh`` is not modified.
    """
    cells = np.asarray(cells, dtype=np.int64).ravel()
    C, V, H = mesh.n_cells, mesh.n_vertices, mesh.n_half_edges
    if cells.size and (cells.min() < 0 or cells.max() >= C or np.unique(cells).size != cells.size):
        raise InputError(f"divide_cells: cell indices must be distinct and in [0, {C})")
    k = cells.size
    box = mesh.box
    pos = np.empty((V + 2 * k, 2))
    pos[:V] = mesh.pos
    ho = np.empty(H + 6 * k, np.int64)
    ho[:H] = mesh.he_origin
    ht = np.empty_like(ho)
    ht[:H] = mesh.he_twin
    hn = np.empty_like(ho)
    hn[:H] = mesh.he_next
    hc = np.empty_like(ho)
    hc[:H] = mesh.he_cell
    hoff = np.empty((H + 6 * k, 2), np.int64)
    hoff[:H] = mesh.he_off
    che = np.empty(C + k, np.int64)
    che[:C] = mesh.cell_he
    cid = np.empty(C + k, np.int64)
    cid[:C] = mesh.cell_id
    vhe = np.empty(V + 2 * k, np.int64)
    vhe[:V] = mesh.vert_he
    work = Mesh(box=box, pos=pos, he_origin=ho, he_twin=ht, he_next=hn, he_cell=hc, he_off=hoff,
                cell_he=che, cell_id=cid, vert_he=vhe, next_id=mesh.next_id, meta=dict(mesh.meta))
    nV, nH, nC = V, H, C
    next_id = int(mesh.next_id)
    mothers, events = [], []
    for c in cells:
        c = int(c)
        hs, vs, L, m = _cell_frame(work, c)
        n = len(hs)
        cen, w, _ = cut_line(L[:-1])
        d = L[1:] - L[:-1]
        r = L[:-1] - cen
        den = w[0] * d[:, 1] - w[1] * d[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]) / den
            s = (r[:, 0] * w[1] - r[:, 1] * w[0]) / den
        ok = (den != 0) & (s >= 0) & (s < 1)
        pos_t = np.where(ok & (t > 0), t, np.inf)
        neg_t = np.where(ok & (t < 0), t, -np.inf)
        if not (np.isfinite(pos_t.min()) and np.isfinite(neg_t.max())):
            continue
        ia, ib = int(np.argmin(pos_t)), int(np.argmax(neg_t))
        # the centroid must be inside (odd number of crossings on one side), else the
        # chord between the nearest crossings would leave the cell
        if ia == ib or np.count_nonzero(ok & (t > 0)) % 2 == 0:
            continue
        locs = [L[i] + min(max(s[i], VERTEX_MARGIN), 1.0 - VERTEX_MARGIN) * d[i] for i in (ia, ib)]
        if min(_shoelace(_daughter(L, locs[0], locs[1], ia, ib, n)),
               _shoelace(_daughter(L, locs[1], locs[0], ib, ia, n))) <= 0:
            continue
        pts, imgs = [], []
        for XL in locs:
            wrap = np.floor(XL / box)
            pts.append(XL - wrap * box)
            imgs.append(wrap.astype(np.int64))
        X, Y = nV, nV + 1
        pos[X], pos[Y] = pts
        mX, mY = imgs
        ha, hb = int(hs[ia]), int(hs[ib])
        ta, tb = int(ht[ha]), int(ht[hb])
        ha2, ta2, hb2, tb2, k1, k2 = range(nH, nH + 6)
        na, nta, nb, ntb = int(hn[ha]), int(hn[ta]), int(hn[hb]), int(hn[tb])
        ma, ma1 = m[ia], m[(ia + 1) % n]
        mb, mb1 = m[ib], m[(ib + 1) % n]
        # origins
        ho[[ha2, ta2, k1]] = X
        ho[[hb2, tb2, k2]] = Y
        # twins
        ht[ha], ht[ta2] = ta2, ha
        ht[ha2], ht[ta] = ta, ha2
        ht[hb], ht[tb2] = tb2, hb
        ht[hb2], ht[tb] = tb, hb2
        ht[k1], ht[k2] = k2, k1
        # next: neighbours gain a vertex; the mother's cycle is split by the chord
        hn[ta], hn[ta2] = ta2, nta
        hn[tb], hn[tb2] = tb2, ntb
        hn[ha], hn[k1], hn[hb2] = k1, hb2, nb
        hn[hb], hn[k2], hn[ha2] = k2, ha2, na
        # image offsets: target image minus origin image in the mother's unwrapped frame
        hoff[ha], hoff[ha2] = mX - ma, ma1 - mX
        hoff[ta], hoff[ta2] = mX - ma1, ma - mX
        hoff[hb], hoff[hb2] = mY - mb, mb1 - mY
        hoff[tb], hoff[tb2] = mY - mb1, mb - mY
        hoff[k1], hoff[k2] = mY - mX, mX - mY
        # cells: daughter 1 (index c) = ha2 .. hb, k2; daughter 2 (index nC) = hb2 .. ha, k1
        hc[ta2], hc[tb2] = hc[ta], hc[tb]
        hc[[ha2, k2]] = c
        h = hb2
        while True:
            hc[h] = nC
            if h == k1:
                break
            h = int(hn[h])
        che[c], che[nC] = ha2, hb2
        vhe[X], vhe[Y] = ha2, hb2
        cid[c], cid[nC] = next_id, next_id + 1
        events.append((step, DIVISION_EVENT, int(mesh.cell_id[c]), next_id, next_id + 1, -1))
        mothers.append(c)
        next_id += 2
        nV += 2
        nH += 6
        nC += 1
    out = Mesh(box=box.copy(), pos=pos[:nV].copy(), he_origin=ho[:nH].copy(),
               he_twin=ht[:nH].copy(), he_next=hn[:nH].copy(), he_cell=hc[:nH].copy(),
               he_off=hoff[:nH].copy(), cell_he=che[:nC].copy(), cell_id=cid[:nC].copy(),
               vert_he=vhe[:nV].copy(), next_id=next_id, meta=dict(mesh.meta))
    ev = np.array(events, dtype=np.int64).reshape(-1, 6)
    return out, np.array(mothers, dtype=np.int64), ev
