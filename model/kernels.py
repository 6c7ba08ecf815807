"""numba kernels of the vertex model: geometry, forces, energy, T1, node switch, upkeep.

All kernels are private, serial, ``cache=True`` and allocation-free in the per-step path
(work arrays are passed in; the periodic upkeep allocates one small array). Each has a
plain NumPy twin in ``tests/naive_model.py``. Public wrappers with documented shapes live
in :mod:`epimodel.mechanics`.

Conventions: the cell on the left of a half-edge owns it (cells are counter-clockwise);
edge vector ``d_h = pos[origin[next[h]]] + he_off[h] * box - pos[origin[h]]``.

Forces. With ``E_c = K/2 (A - A0)^2 + G/2 (P - P0)^2`` and the shoelace area, each
half-edge ``h = (a -> b)`` of cell ``c`` contributes ``dA/dr_a = dA/dr_b += (d_y, -d_x)/2``
and ``dP/dr_a -= d/|d|``, ``dP/dr_b += d/|d|``; ``F = -dE/dr``. A half-edge of exactly zero
length contributes no perimeter force (the sub-gradient of |d| at 0 taken as 0).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit, prange

# status codes returned by the block runner
OK = 0
GUARD = 1          # a vertex would move more than the guard distance in one step
INVARIANT = 2      # area sum / positivity / finiteness violated
EVENTS_FULL = 3    # event buffer full: flush and continue
T2_NEEDED = 4      # a cell's area is below RunParams.t2_area at an upkeep: the driver extrudes it

#: a folded vertex is switched only when the edge to flip is at most this many new-edge
#: lengths long. Measured (N = 400, 10^4 steps): limiting it to 1 cuts node switches ~10x
#: but leaves a few folds in place; unlimited repairs every fold. Unlimited is the default.
MAX_SWITCH = 1e300

T1_EVENT = 1
NODE_SWITCH_EVENT = 2
RELOCATE_EVENT = 4  # (3 is division)

# --- argument bundles ----------------------------------------------------------------
# The kernels take their arrays in a few named tuples instead of one positional argument
# each (the stepper's entry point took 46). numba types a namedtuple of arrays as one
# heterogeneous tuple, specialises on it like on separate arguments (the field access is
# resolved at compile time) and caches it across processes (the classes live here, at
# module level, so the cache index can name them). Build them with
# :func:`epimodel.mechanics.mesh_arrays`, :meth:`epimodel.mechanics.Workspace.arrays`,
# ``CellParams(K, A0, G, P0)``, :func:`run_params`; a bundle is rebuilt per call (cheap), so a
# replaced array (division grows the mesh) is never seen stale.

#: the half-edge mesh (:class:`epimodel.mesh.Mesh`): ``pos`` (V, 2) float64, ``box`` (2,),
#: ``he_origin``/``he_twin``/``he_next``/``he_cell`` (H,) int, ``he_off`` (H, 2) int box
#: offsets, ``cell_he`` (C,), ``vert_he`` (V,), ``cell_id`` (C,). Topology kernels edit
#: the arrays in place.
MeshArrays = namedtuple("MeshArrays", ("pos", "box", "he_origin", "he_twin", "he_next",
                                       "he_cell", "he_off", "cell_he", "vert_he", "cell_id"))

#: the work arrays (:class:`epimodel.mechanics.Workspace`): per cell ``area``, ``perim``,
#: ``nsides``, ``ka``, ``gp``, ``stamp``, ``cen`` (C, 2), ``cell_lmin``; per half-edge
#: ``dvec`` (H, 2), ``elen``, ``short`` (T1 candidates; ``nshort[0]`` of them); per vertex
#: ``F``, ``F2``, ``pos0`` (V, 2), ``convex``; the event buffer ``events`` (M, 6) with fill
#: count ``nev[0]``; ``wbuf`` (S, 3) and ``wv`` (S,) hold one cell's edges in the fused
#: kernel; ``hot[0]`` counts the classic steps left after a T1 (stepper only); ``push`` (2, C)
#: the per-cell effect force of each cell (threaded stepper); ``sv``, ``so``, ``sh`` (C * SLOT)
#: and ``scnt`` (C,) the slot table of the serial hot loop (see :data:`SLOT`).
WorkArrays = namedtuple("WorkArrays", ("area", "perim", "nsides", "dvec", "elen", "ka", "gp",
                                       "F", "F2", "pos0", "stamp", "events", "nev", "cen",
                                       "cell_lmin", "short", "nshort", "wbuf", "wv", "convex",
                                       "hot", "push", "sv", "so", "sh", "scnt"))

#: the per-cell energy parameters (C,) float64 of ``E_c = K/2 (A - A0)^2 + G/2 (P - P0)^2``
#: (effects may change ``A0``/``P0`` in place).
CellParams = namedtuple("CellParams", ("K", "A0", "G", "P0"))

#: the stepper's accumulators: ``cen_prev`` (C, 2) centroids at the last check, ``disp``
#: (C, 2) unwrapped displacement, ``counters`` (5,) int64 (T1s, node switches, error step,
#: error kind, sub-stepped steps).
Tracking = namedtuple("Tracking", ("cen_prev", "disp", "counters"))

#: the stepper's scalars (see :func:`run_params` for their types); ``t2_area`` > 0: the
#: upkeep stops the block (status T2_NEEDED) when a cell's area is below it or not positive,
#: for the driver to extrude the cell (T2, :func:`epimodel.mesh.extrude_cells`); 0: off.
RunParams = namedtuple("RunParams", ("mob", "dt", "step0", "nsteps", "t1_threshold", "t1_len",
                                     "t1_every", "check_every", "rtol", "guard", "max_sub",
                                     "t2_area"))


def run_params(mob, dt, step0, nsteps, t1_threshold, t1_len, t1_every, check_every, rtol,
               guard, max_sub, t2_area=0.0) -> RunParams:
    """The :class:`RunParams` bundle with fixed scalar types (float64 or int64): a field
    whose type changed between calls would compile the stepper again."""
    f, i = float, np.int64
    return RunParams(f(mob), f(dt), i(step0), i(nsteps), f(t1_threshold), f(t1_len),
                     i(t1_every), i(check_every), f(rtol), f(guard), i(max_sub), f(t2_area))


# --- the cell walk ------------------------------------------------------------------
# One walk along a cell's half-edges gives its shoelace area, perimeter, side count and
# shortest edge; what else is kept per edge differs between kernels, so the walk takes a
# small "sink" function called once per edge (a compile-time constant where the walk is
# inlined: no indirect call is left). Same operations in the same order as the hand-written
# loops it replaced, so results are bit-identical.
#
# The serial kernels that create no arrays are compiled without numba's reference-counting
# runtime (``_nrt=False``). With it, every call that receives the bundles increfs and
# decrefs each array in them (atomic operations; an inlined walk: 31 pairs per cell and 3
# per edge, which made _geometry_forces 8x slower; the T1 pass: 10-31 pairs per _prev,
# _t1 or _log call); refcount pruning removes such pairs only inside one basic block.
# Kernels that allocate (_convex_corners) or receive an allocated array (_node_switch_pass,
# _repair) and the parallel ones keep the runtime.
_WALK = dict(cache=True, _nrt=False)

@njit(inline="always")
def _edge(m, Lx, Ly, h):
    """Half-edge ``h = a -> b``: ``a``, the next half-edge and the vector ``d_h`` (box
    ``(Lx, Ly)``)."""
    a = m.he_origin[h]
    nh = m.he_next[h]
    b = m.he_origin[nh]
    dx = m.pos[b, 0] + m.he_off[h, 0] * Lx - m.pos[a, 0]
    dy = m.pos[b, 1] + m.he_off[h, 1] * Ly - m.pos[a, 1]
    return a, nh, dx, dy


@njit(inline="always")
def _walk_cell(m, c, sink, out):
    """Walk cell ``c``; calls ``sink(out, k, h, a, dx, dy, ln)`` for its k-th half-edge
    ``h = a -> b`` (vector (dx, dy), length ln). Returns (area, perimeter, sides, shortest
    edge)."""
    Lx = m.box[0]
    Ly = m.box[1]
    h0 = m.cell_he[c]
    h = h0
    px = 0.0
    py = 0.0
    A = 0.0
    P = 0.0
    n = 0
    lm = np.inf
    while True:
        a, nh, dx, dy = _edge(m, Lx, Ly, h)
        A += px * dy - py * dx
        px += dx
        py += dy
        ln = math.sqrt(dx * dx + dy * dy)
        sink(out, n, h, a, dx, dy, ln)
        if ln < lm:
            lm = ln
        P += ln
        n += 1
        h = nh
        if h == h0:
            break
    return 0.5 * A, P, n, lm


@njit(inline="always")
def _keep_edges(w, k, h, a, dx, dy, ln):
    """Sink: the half-edge arrays ``dvec``, ``elen``."""
    w.dvec[h, 0] = dx
    w.dvec[h, 1] = dy
    w.elen[h] = ln


@njit(inline="always")
def _keep_edges_short(out, k, h, a, dx, dy, ln):
    """Sink: the half-edge arrays and the T1 candidates (``out = (w, threshold)``)."""
    w = out[0]
    w.dvec[h, 0] = dx
    w.dvec[h, 1] = dy
    w.elen[h] = ln
    if ln < out[1]:
        w.short[w.nshort[0]] = h
        w.nshort[0] += 1


@njit(inline="always")
def _keep_cell_edges(w, k, h, a, dx, dy, ln):
    """Sink: the cell's edges in the small buffer ``wbuf``/``wv`` (the first S of them)."""
    if k < w.wv.shape[0]:
        w.wbuf[k, 0] = dx
        w.wbuf[k, 1] = dy
        w.wbuf[k, 2] = ln
        w.wv[k] = a


@njit(inline="always")
def _store_cell(w, c, A, P, n):
    w.area[c] = A
    w.perim[c] = P
    w.nsides[c] = n


@njit(**_WALK)
def _geometry(m, w):
    """Per-cell area, perimeter, sides and per-half-edge vectors/lengths; returns the
    shortest edge length (so callers can skip the T1 scan when nothing is short)."""
    lmin = np.inf
    for c in range(m.cell_he.shape[0]):
        A, P, n, lm = _walk_cell(m, c, _keep_edges, w)
        _store_cell(w, c, A, P, n)
        if lm < lmin:
            lmin = lm
    return lmin


@njit(inline="always")
def _vmf_core(m, w, p, pushf):
    """:func:`_vm_forces` plus a per-cell effect force ``pushf(w, c)`` added once to each
    vertex of cell c (at the half-edges that leave it; ``_no_push_read``: none)."""
    he_origin, he_next, he_cell = m.he_origin, m.he_next, m.he_cell
    dvec, elen, area, perim, ka, gp, F = w.dvec, w.elen, w.area, w.perim, w.ka, w.gp, w.F
    K, A0, G, P0 = p.K, p.A0, p.G, p.P0
    for c in range(area.shape[0]):
        ka[c] = 0.5 * K[c] * (area[c] - A0[c])
        gp[c] = G[c] * (perim[c] - P0[c])
    F[:, :] = 0.0
    for h in range(he_origin.shape[0]):
        c = he_cell[h]
        k = ka[c]
        ln = elen[h]
        g = gp[c] / ln if ln > 0.0 else 0.0
        dx = dvec[h, 0]
        dy = dvec[h, 1]
        a = he_origin[h]
        b = he_origin[he_next[h]]
        ax = k * dy
        ay = -k * dx
        px, py = pushf(w, c)
        F[a, 0] -= (ax - g * dx) - px
        F[a, 1] -= (ay - g * dy) - py
        F[b, 0] -= ax + g * dx
        F[b, 1] -= ay + g * dy


@njit(inline="always")
def _no_push_read(w, c):
    return 0.0, 0.0


@njit(inline="always")
def _push_read(w, c):
    return w.push[0, c], w.push[1, c]


@njit(**_WALK)
def _vm_forces(m, w, p):
    """F = -grad E (overwrites ``w.F``; ``w.ka``, ``w.gp`` are work arrays)."""
    _vmf_core(m, w, p, _no_push_read)


@njit(**_WALK)
def _vm_forces_push(m, w, p):
    """:func:`_vm_forces` plus the per-cell effect forces ``w.push`` (2, C) (computed by
    :func:`_geometry_short_push` or :func:`_pushes`)."""
    _vmf_core(m, w, p, _push_read)


@njit(**_WALK)
def _geometry_short(m, w, threshold):
    """:func:`_geometry` that also lists the half-edges shorter than ``threshold`` in
    ``w.short[:w.nshort[0]]`` (the T1 candidates, in cell order, found without a second
    pass over memory: at 10^5 cells the separate scan of :func:`_collect_short` costs
    ~15 % of a step). Used by the serial stepper during T1 bursts."""
    lmin = np.inf
    w.nshort[0] = 0
    out = (w, threshold)
    for c in range(m.cell_he.shape[0]):
        A, P, n, lm = _walk_cell(m, c, _keep_edges_short, out)
        _store_cell(w, c, A, P, n)
        if lm < lmin:
            lmin = lm
    return lmin


@njit(inline="always")
def _geometry_short_push(m, w, threshold, cellf, ce):
    """:func:`_geometry_short` that also stores each cell's effect force
    ``cellf(c, A, P, ce)`` in ``w.push`` (2, C) in the same walk, for
    :func:`_vm_forces_push` (the classic kernels of a serial stepper with per-cell effect
    forces: one walk and one half-edge pass per step, as without them)."""
    lmin = np.inf
    w.nshort[0] = 0
    out = (w, threshold)
    push = w.push
    for c in range(m.cell_he.shape[0]):
        A, P, n, lm = _walk_cell(m, c, _keep_edges_short, out)
        _store_cell(w, c, A, P, n)
        px, py = cellf(c, A, P, ce)
        push[0, c] = px
        push[1, c] = py
        if lm < lmin:
            lmin = lm
    return lmin


@njit(inline="always")
def _pushes(m, w, cellf, ce):
    """``w.push`` (2, C): every cell's effect force ``cellf(c, area[c], perim[c], ce)`` of
    the current geometry (after a T1 pass or the upkeep)."""
    area, perim, push = w.area, w.perim, w.push
    for c in range(area.shape[0]):
        px, py = cellf(c, area[c], perim[c], ce)
        push[0, c] = px
        push[1, c] = py


@njit(**_WALK)
def _add_pushes(m, w):
    """F += the per-cell effect forces ``w.push`` of each vertex's cells (serial; the
    classic threaded stepper)."""
    he_origin, he_cell, F, push = m.he_origin, m.he_cell, w.F, w.push
    for h in range(he_origin.shape[0]):
        a = he_origin[h]
        c = he_cell[h]
        F[a, 0] += push[0, c]
        F[a, 1] += push[1, c]


# --- per-cell effect forces ----------------------------------------------------------
# An effect whose vertex force is a sum over the vertex's three cells of one vector per cell
# (motility: v0 p_c / 3) declares it as a per-cell function (``cell_force``, see
# :mod:`epimodel.stepper`); the fused kernels add it in their own cell or vertex walk
# instead of a separate walk of the effect. Its sine and cosine come from :func:`_sincos`
# (libm's were ~40 % of a motile step at N = 1,000).

# pi/2 in three parts (33, 33 and 53 significant bits: k * part is exact for |k| < 2^20),
# computed from Machin's formula in integers (tests/test_model_mesh.py checks them)
_PIO2_1 = float.fromhex("0x1.921fb54400000p+0")
_PIO2_2 = float.fromhex("0x1.0b4611a600000p-34")
_PIO2_3 = float.fromhex("0x1.3198a2e037073p-69")
_TWO_OVER_PI = 2.0 / math.pi
# Taylor coefficients of sin (x^3 .. x^17) and cos (x^4 .. x^18): on |r| <= pi/4 the first
# omitted terms are < 1e-19, far below an ulp
_S3, _S5, _S7, _S9, _S11, _S13, _S15, _S17 = [(-1) ** i / math.factorial(2 * i + 1) for i in range(1, 9)]
_C4, _C6, _C8, _C10, _C12, _C14, _C16, _C18 = [(-1) ** i / math.factorial(2 * i) for i in range(2, 10)]
@njit(inline="always")
def _sincos(x):
    """(sin x, cos x) within 1 ulp of libm for |x| <= 10 (2 ulp up to |x| = 1e6): x reduced
    to r in [-pi/4, pi/4] by a multiple k of pi/2 in three parts (Cody-Waite; exact while
    |k| < 2^20), Taylor polynomials of degree 17/18 in r (Estrin's scheme: a short
    dependency chain), the quadrant k mod 4 chosen by selects; libm beyond |x| = 1e6 (a
    polarity angle that large needs D_r t ~ 1e12) and for NaN/inf. Measured in the scalar
    cell walks that call it ~2x faster than ``math.sin`` + ``math.cos`` (without the range
    branch a loop over cells vectorises: 2.7x; the walks are scalar anyway)."""
    if not (abs(x) <= 1e6):
        return math.sin(x), math.cos(x)
    kf = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - kf * _PIO2_1) - kf * _PIO2_2) - kf * _PIO2_3
    z = r * r
    z2 = z * z
    z4 = z2 * z2
    ps = (_S3 + z * _S5) + z2 * (_S7 + z * _S9) + z4 * ((_S11 + z * _S13) + z2 * (_S15 + z * _S17))
    sr = r + r * z * ps
    pc = (_C4 + z * _C6) + z2 * (_C8 + z * _C10) + z4 * ((_C12 + z * _C14) + z2 * (_C16 + z * _C18))
    hz = 0.5 * z
    w = 1.0 - hz
    cr = w + (((1.0 - w) - hz) + z2 * pc)  # the rounding error of 1 - z/2 put back
    q = np.int64(kf)
    odd = (q & 1) == 1
    s = cr if odd else sr
    c = sr if odd else cr
    s = -s if (q & 2) != 0 else s
    c = -c if ((q + 1) & 2) != 0 else c
    return s, c


@njit(inline="always")
def _no_push(c, A, P, ce):
    """The per-cell effect force of a scene without one (the zero vector)."""
    return 0.0, 0.0


@njit(inline="always")
def _gf_core(m, w, p, cellf, ce):
    """The fused walk of :func:`_geometry_forces`, plus a per-cell effect force:
    ``cellf(c, A, P, ce)`` (cell c's area and perimeter of this geometry) returns the vector
    added to each of the cell's vertices (``_no_push``: none; ``x - 0.0`` is ``x`` exactly,
    so the mechanics-only kernel is unchanged bit for bit)."""
    K, A0, G, P0 = p.K, p.A0, p.G, p.P0
    F, wbuf, wv = w.F, w.wbuf, w.wv
    lmin = np.inf
    cap = wv.shape[0]
    F[:, :] = 0.0
    for c in range(m.cell_he.shape[0]):
        A, P, n, lm = _walk_cell(m, c, _keep_cell_edges, w)
        if lm < lmin:
            lmin = lm
        _store_cell(w, c, A, P, n)
        k = 0.5 * K[c] * (A - A0[c])
        gp = G[c] * (P - P0[c])
        px, py = cellf(c, A, P, ce)
        if n <= cap:
            for i in range(n):
                dx = wbuf[i, 0]
                dy = wbuf[i, 1]
                ln = wbuf[i, 2]
                g = gp / ln if ln > 0.0 else 0.0
                a = wv[i]
                b = wv[i + 1] if i + 1 < n else wv[0]
                ax = k * dy
                ay = -k * dx
                F[a, 0] -= (ax - g * dx) - px
                F[a, 1] -= (ay - g * dy) - py
                F[b, 0] -= ax + g * dx
                F[b, 1] -= ay + g * dy
        else:
            h0 = m.cell_he[c]
            h = h0
            while True:
                a, nh, dx, dy = _edge(m, m.box[0], m.box[1], h)
                b = m.he_origin[nh]
                ln = math.sqrt(dx * dx + dy * dy)
                g = gp / ln if ln > 0.0 else 0.0
                ax = k * dy
                ay = -k * dx
                F[a, 0] -= (ax - g * dx) - px
                F[a, 1] -= (ay - g * dy) - py
                F[b, 0] -= ax + g * dx
                F[b, 1] -= ay + g * dy
                h = nh
                if h == h0:
                    break
    return lmin


@njit(**_WALK)
def _geometry_forces(m, w, p):
    """:func:`_geometry` and :func:`_vm_forces` in one walk per cell, for the hot loop:
    area, perimeter and sides per cell, F = -grad E (overwritten), the shortest edge
    returned -- but no per-half-edge ``dvec``/``elen`` written (they are left stale). The
    cell's edge vectors are kept in the small work arrays ``wbuf`` (S, 3) and ``wv`` (S,)
    between the two passes over its edges (a cell with more than S sides recomputes them).
    Same terms as :func:`_vm_forces`, summed per vertex in cell order instead of half-edge
    order (equal to rounding). Measured: as fast as the two kernels at N = 1,000 (all in
    cache) and 12-20 % faster at 10^4-10^5 cells, where the two kernels stream the edge
    arrays through memory twice. The stepper of a scene with per-cell effect forces calls
    :func:`_gf_core` with them instead."""
    return _gf_core(m, w, p, _no_push, 0)


# --- the slot layout of the serial hot loop ----------------------------------------------
# The fused walk above follows he_next from half-edge to half-edge: each edge's loads wait
# on the previous edge's next pointer (a dependency chain through memory). Between topology
# changes the cells' vertex cycles are fixed, so the serial stepper keeps them in a flat
# "slot" table instead: cell c's k-th vertex (counter-clockwise from cell_he[c]) in
# sv[c * SLOT + k], its outgoing half-edge's image offset in so and the half-edge itself in
# sh, and its side count in scnt[c] (0 for a cell with more than SLOT sides, which takes the
# half-edge walk). The walk then reads consecutive slots with no chain, and each vertex of
# the cell gets its two terms of the cell in one read-modify-write of F (the same
# subtractions in the same order, so the result is bit-identical to _gf_core). Measured at
# N = 1,000 / 10^4 on a relaxed tissue: 25 / 29 % faster than _gf_core; with the edge arrays
# also written (_gf_slots_edges, for T1 bursts) 15 / 13 %. The table is rebuilt by the
# stepper at the start of each block and after each upkeep (_build_slots, ~40 us at N =
# 1,000) and, after a T1 pass, only for the cells the pass changed (_slots_stamped).

#: slots per cell (cells with more sides take the half-edge walk)
SLOT = 12


@njit(inline="always")
def _slot_cell(m, w, c):
    """Rebuild cell c's slots from the half-edge arrays."""
    sv, so, sh = w.sv, w.so, w.sh
    h0 = m.cell_he[c]
    h = h0
    k = c * SLOT
    n = 0
    while True:
        if n < SLOT:
            sv[k + n] = m.he_origin[h]
            so[k + n, 0] = m.he_off[h, 0]
            so[k + n, 1] = m.he_off[h, 1]
            sh[k + n] = h
        n += 1
        h = m.he_next[h]
        if h == h0:
            break
    w.scnt[c] = n if n <= SLOT else 0


@njit(**_WALK)
def _build_slots(m, w):
    """The slot table of every cell (after any topology or offset change)."""
    for c in range(m.cell_he.shape[0]):
        _slot_cell(m, w, c)


@njit(**_WALK)
def _slots_stamped(m, w, pass_id):
    """Rebuild the slots of the cells a T1 pass changed (``stamp == pass_id``: a T1 or a
    node switch changes connectivity and offsets only in its four cells, which it stamps;
    a refused T1 is undone exactly)."""
    stamp = w.stamp
    for c in range(stamp.shape[0]):
        if stamp[c] == pass_id:
            _slot_cell(m, w, c)


@njit(inline="always")
def _keep_all(out, k, h, a, dx, dy, ln):
    """Sink: the cell's edges in ``wbuf``/``wv``, the half-edge arrays and the T1
    candidates (``out = (w, threshold)``)."""
    _keep_cell_edges(out[0], k, h, a, dx, dy, ln)
    _keep_edges_short(out, k, h, a, dx, dy, ln)


@njit(inline="always")
def _slot_forces(w, p, c, k0, n, A, P, px, py, sv):
    """The vertex-model force of cell c plus its effect force (px, py) added to its n
    vertices ``sv[k0 + i]`` from the edges in ``w.wbuf``; same operations as _gf_core's
    inner loop, each vertex written once (its term as a target, then as an origin)."""
    K, A0, G, P0 = p.K, p.A0, p.G, p.P0
    F, wbuf = w.F, w.wbuf
    k = 0.5 * K[c] * (A - A0[c])
    gp = G[c] * (P - P0[c])
    tbx = 0.0
    tby = 0.0
    a0 = sv[k0]
    for i in range(n):
        dx = wbuf[i, 0]
        dy = wbuf[i, 1]
        ln = wbuf[i, 2]
        g = gp / ln if ln > 0.0 else 0.0
        ax = k * dy
        ay = -k * dx
        tax = (ax - g * dx) - px
        tay = (ay - g * dy) - py
        if i == 0:
            F[a0, 0] -= tax
            F[a0, 1] -= tay
        else:
            a = sv[k0 + i]
            F[a, 0] = (F[a, 0] - tbx) - tax
            F[a, 1] = (F[a, 1] - tby) - tay
        tbx = ax + g * dx
        tby = ay + g * dy
    F[a0, 0] -= tbx
    F[a0, 1] -= tby


@njit(inline="always")
def _gf_slots_core(m, w, p, cellf, ce, edges, threshold):
    """:func:`_gf_core` on the slot table (bit-identical results). With ``edges`` also the
    half-edge arrays ``dvec``/``elen`` and the T1 candidates below ``threshold`` (in cell
    order, as :func:`_geometry_short`), so that a T1 step needs no extra geometry pass."""
    pos, sv, so, sh, scnt = m.pos, w.sv, w.so, w.sh, w.scnt
    Lx = m.box[0]
    Ly = m.box[1]
    F, wbuf, dvec, elen, short, nshort = w.F, w.wbuf, w.dvec, w.elen, w.short, w.nshort
    cap = wbuf.shape[0]
    lmin = np.inf
    if edges:
        nshort[0] = 0
    F[:, :] = 0.0
    for c in range(scnt.shape[0]):
        n = scnt[c]
        if n == 0:  # more than SLOT sides: the half-edge walk (as _gf_core)
            if edges:
                A, P, n, lm = _walk_cell(m, c, _keep_all, (w, threshold))
            else:
                A, P, n, lm = _walk_cell(m, c, _keep_cell_edges, w)
            _store_cell(w, c, A, P, n)
            px, py = cellf(c, A, P, ce)
            if n <= cap:
                _slot_forces(w, p, c, 0, n, A, P, px, py, w.wv)
            else:
                _gf_cell_long(m, w, p, c, A, P, px, py)
        else:
            k0 = c * SLOT
            a0 = sv[k0]
            xa = pos[a0, 0]
            ya = pos[a0, 1]
            qx = 0.0
            qy = 0.0
            A2 = 0.0
            P = 0.0
            lm = np.inf
            for i in range(n):
                kk = k0 + i
                b = sv[kk + 1] if i + 1 < n else a0
                xb = pos[b, 0]
                yb = pos[b, 1]
                dx = xb + so[kk, 0] * Lx - xa
                dy = yb + so[kk, 1] * Ly - ya
                A2 += qx * dy - qy * dx
                qx += dx
                qy += dy
                ln = math.sqrt(dx * dx + dy * dy)
                wbuf[i, 0] = dx
                wbuf[i, 1] = dy
                wbuf[i, 2] = ln
                if edges:
                    h = sh[kk]
                    dvec[h, 0] = dx
                    dvec[h, 1] = dy
                    elen[h] = ln
                    if ln < threshold:
                        short[nshort[0]] = h
                        nshort[0] += 1
                if ln < lm:
                    lm = ln
                P += ln
                xa = xb
                ya = yb
            A = 0.5 * A2
            _store_cell(w, c, A, P, n)
            px, py = cellf(c, A, P, ce)
            _slot_forces(w, p, c, k0, n, A, P, px, py, sv)
        if lm < lmin:
            lmin = lm
    return lmin


@njit(inline="always")
def _gf_cell_long(m, w, p, c, A, P, px, py):
    """Cell c's forces when it has more sides than ``wbuf`` holds (edges recomputed, as
    _gf_core)."""
    K, A0, G, P0, F = p.K, p.A0, p.G, p.P0, w.F
    k = 0.5 * K[c] * (A - A0[c])
    gp = G[c] * (P - P0[c])
    h0 = m.cell_he[c]
    h = h0
    while True:
        a, nh, dx, dy = _edge(m, m.box[0], m.box[1], h)
        b = m.he_origin[nh]
        ln = math.sqrt(dx * dx + dy * dy)
        g = gp / ln if ln > 0.0 else 0.0
        ax = k * dy
        ay = -k * dx
        F[a, 0] -= (ax - g * dx) - px
        F[a, 1] -= (ay - g * dy) - py
        F[b, 0] -= ax + g * dx
        F[b, 1] -= ay + g * dy
        h = nh
        if h == h0:
            break


@njit(**_WALK)
def _gf_slots(m, w, p):
    """:func:`_geometry_forces` on the slot table (same results bit for bit; the slots
    must be current, see :func:`_build_slots`)."""
    return _gf_slots_core(m, w, p, _no_push, 0, False, 0.0)


@njit(**_WALK)
def _gf_slots_edges(m, w, p, threshold):
    """:func:`_gf_slots` that also writes the half-edge arrays and lists the T1 candidates
    below ``threshold`` (as :func:`_geometry_short`)."""
    return _gf_slots_core(m, w, p, _no_push, 0, True, threshold)


@njit(**_WALK)
def _energy(area, perim, p):
    """Total energy of per-cell ``area``, ``perim`` (C,) under :class:`CellParams` ``p``."""
    K, A0, G, P0 = p.K, p.A0, p.G, p.P0
    e = 0.0
    for c in range(area.shape[0]):
        da = area[c] - A0[c]
        dp = perim[c] - P0[c]
        e += 0.5 * K[c] * da * da + 0.5 * G[c] * dp * dp
    return e


@njit(**_WALK)
def _prev(m, h):
    """The half-edge before ``h`` in its cell (three-valent vertices: two twin hops)."""
    he_next, he_twin = m.he_next, m.he_twin
    return he_twin[he_next[he_twin[he_next[he_twin[h]]]]]


@njit(**_WALK)
def _shift_vertex(m, v, sx, sy):
    """Move the stored position of ``v`` by (sx, sy) box images without changing geometry."""
    pos, box, he_next, he_twin, he_off, vert_he = m.pos, m.box, m.he_next, m.he_twin, m.he_off, m.vert_he
    pos[v, 0] += sx * box[0]
    pos[v, 1] += sy * box[1]
    h0 = vert_he[v]
    h = h0
    while True:
        he_off[h, 0] += sx
        he_off[h, 1] += sy
        t = he_twin[h]
        he_off[t, 0] -= sx
        he_off[t, 1] -= sy
        h = he_next[t]
        if h == h0:
            break


@njit(**_WALK)
def _cell_geometry(m, w, c):
    """Geometry of one cell (its half-edges' vectors and lengths, area, perimeter, sides)."""
    A, P, n, lm = _walk_cell(m, c, _keep_edges, w)
    _store_cell(w, c, A, P, n)


@njit(**_WALK)
def _t1(m, w, h, new_len):
    """T1 on the edge of half-edge ``h``; returns False (and changes nothing) if it would
    leave a cell with fewer than three sides, the four cells are not distinct, or one of
    the four cells would turn inside out (area from > 0 to <= 0: the new edge crossing the
    outline of a tiny concave cell, seen in crowded tissues under negative line tension;
    the T1 is then undone exactly -- connectivity, offsets, positions and geometry).

    Before: h = a->b in c1 (left), twin t = b->a in c2; a also touches c3, b touches c4.
    After: a touches c1, c3, c4; b touches c2, c3, c4; the new edge a-b separates c3
    from c4, is perpendicular to the old one, centred on its midpoint and ``new_len`` long;
    a is placed on the c1 side. The geometry arrays of the four cells are updated (no other
    cell changes), so no global geometry pass is needed after a T1.
    """
    pos, he_origin, he_twin, he_next, he_cell = m.pos, m.he_origin, m.he_twin, m.he_next, m.he_cell
    he_off, cell_he, vert_he = m.he_off, m.cell_he, m.vert_he
    area, nsides, dvec, elen = w.area, w.nsides, w.dvec, w.elen
    t = he_twin[h]
    c1 = he_cell[h]
    c2 = he_cell[t]
    p1 = _prev(m, h)
    n1 = he_next[h]
    p2 = _prev(m, t)
    n2 = he_next[t]
    tp1 = he_twin[p1]
    tn1 = he_twin[n1]
    tp2 = he_twin[p2]
    tn2 = he_twin[n2]
    c3 = he_cell[tp1]
    c4 = he_cell[tn1]
    if nsides[c1] <= 3 or nsides[c2] <= 3:
        return False
    if c1 == c2 or c3 == c4 or c3 == c1 or c3 == c2 or c4 == c1 or c4 == c2:
        return False
    a = he_origin[h]
    b = he_origin[t]
    # saved for the undo
    A1 = area[c1]
    A2 = area[c2]
    A3 = area[c3]
    A4 = area[c4]
    ax0 = pos[a, 0]
    ay0 = pos[a, 1]
    bx0 = pos[b, 0]
    by0 = pos[b, 1]
    o_n1 = he_origin[n1]
    o_n2 = he_origin[n2]
    x_p1 = he_next[p1]
    x_p2 = he_next[p2]
    x_tn2 = he_next[tn2]
    x_t = he_next[t]
    x_tn1 = he_next[tn1]
    x_h = he_next[h]
    ce1 = cell_he[c1]
    ce2 = cell_he[c2]
    va = vert_he[a]
    vb = vert_he[b]
    # direction of the new edge: the left normal of the old one (towards c1), oriented by
    # the neighbours: (x + y) - (x' + y') points from the c2 side to the c1 side whatever
    # the positions of a and b (they cancel), so a folded edge (a and b swapped, as in an
    # overlap) is still resolved onto the correct sides
    dx = dvec[h, 0]
    dy = dvec[h, 1]
    ln = elen[h]
    bx = -dvec[p1, 0] + dvec[n1, 0] - dvec[n2, 0] + dvec[p2, 0]
    by = -dvec[p1, 1] + dvec[n1, 1] - dvec[n2, 1] + dvec[p2, 1]
    if ln > 1e-9 * new_len:
        nx = -dy / ln
        ny = dx / ln
        if nx * bx + ny * by < 0.0:
            nx = -nx
            ny = -ny
    else:
        nn = math.sqrt(bx * bx + by * by)
        if nn > 0.0:
            nx = bx / nn
            ny = by / nn
        else:
            nx = 0.0
            ny = 1.0
    # bring b into a's periodic frame
    sx = he_off[h, 0]
    sy = he_off[h, 1]
    if sx != 0 or sy != 0:
        _shift_vertex(m, b, sx, sy)
    mx = pos[a, 0] + 0.5 * dx
    my = pos[a, 1] + 0.5 * dy
    # rewire: n1 leaves a, n2 leaves b
    he_origin[n1] = a
    he_origin[n2] = b
    he_next[p1] = n1
    he_next[p2] = n2
    he_next[tn2] = t
    he_next[t] = tp1
    he_next[tn1] = h
    he_next[h] = tp2
    he_cell[t] = c3
    he_cell[h] = c4
    cell_he[c1] = p1
    cell_he[c2] = p2
    vert_he[a] = h
    vert_he[b] = t
    half = 0.5 * new_len
    pos[a, 0] = mx + half * nx
    pos[a, 1] = my + half * ny
    pos[b, 0] = mx - half * nx
    pos[b, 1] = my - half * ny
    _cell_geometry(m, w, c1)
    _cell_geometry(m, w, c2)
    _cell_geometry(m, w, c3)
    _cell_geometry(m, w, c4)
    if ((A1 > 0.0 and not area[c1] > 0.0) or (A2 > 0.0 and not area[c2] > 0.0)
            or (A3 > 0.0 and not area[c3] > 0.0) or (A4 > 0.0 and not area[c4] > 0.0)):
        he_origin[n1] = o_n1
        he_origin[n2] = o_n2
        he_next[p1] = x_p1
        he_next[p2] = x_p2
        he_next[tn2] = x_tn2
        he_next[t] = x_t
        he_next[tn1] = x_tn1
        he_next[h] = x_h
        he_cell[t] = c2
        he_cell[h] = c1
        cell_he[c1] = ce1
        cell_he[c2] = ce2
        vert_he[a] = va
        vert_he[b] = vb
        if sx != 0 or sy != 0:  # the offsets back (integers: exact), then the positions
            _shift_vertex(m, b, -sx, -sy)
        pos[a, 0] = ax0
        pos[a, 1] = ay0
        pos[b, 0] = bx0
        pos[b, 1] = by0
        _cell_geometry(m, w, c1)
        _cell_geometry(m, w, c2)
        _cell_geometry(m, w, c3)
        _cell_geometry(m, w, c4)
        return False
    return True


@njit(**_WALK)
def _collect_short(w, threshold):
    """T1 candidate list from a full ``elen``: half-edges shorter than ``threshold``."""
    elen, short, nshort = w.elen, w.short, w.nshort
    n = 0
    for h in range(elen.shape[0]):
        if elen[h] < threshold:
            short[n] = h
            n += 1
    nshort[0] = n


@njit(**_WALK)
def _vertex_folded(m, w, h):
    """True when the vertex at the origin of ``h`` is folded (two of its cells overlap).

    Each of the vertex's three cells has a corner there, between the cell's incoming
    half-edge ``p`` and outgoing half-edge ``g``; the corner is convex (a left turn of the
    counter-clockwise cell) when ``cross(d_p, d_g) > 0``. Around a properly embedded
    vertex the three cell angles sum to 2 pi, so at most one of them exceeds pi: at least
    two corners are convex. When the vertex has crossed an edge of its neighbourhood the
    angles sum to 4 pi and at most one corner is convex. (Equivalent to testing the
    counter-clockwise order of the three outgoing edges; no trigonometry.)
    """
    he_twin, dvec = m.he_twin, w.dvec
    pos_count = 0
    g = h
    for _ in range(3):
        p = _prev(m, g)
        if dvec[p, 0] * dvec[g, 1] - dvec[p, 1] * dvec[g, 0] > 0.0:
            pos_count += 1
        g = he_twin[p]
    return pos_count <= 1


@njit(**_WALK)
def _log(m, w, step, kind, c1, c2, c3, c4):
    """Append an event (step, kind, the ids of cells c1..c4) if the buffer has room."""
    events, nev, cell_id = w.events, w.nev, m.cell_id
    k = nev[0]
    if k < events.shape[0]:
        events[k, 0] = step
        events[k, 1] = kind
        events[k, 2] = cell_id[c1]
        events[k, 3] = cell_id[c2]
        events[k, 4] = cell_id[c3]
        events[k, 5] = cell_id[c4]
        nev[0] = k + 1


@njit(**_WALK)
def _switch_vertex(m, w, v, new_len, step, pass_id, use_stamp):
    """Node switch at folded vertex ``v``: a forced T1 on one of its edges. Returns 1 if done.

    The edge is the shorter of the two that bound the cell angle that turned inside out
    (the largest counter-clockwise gap between consecutive outgoing edges, close to 2 pi
    when a cell angle has closed through zero); when a short edge has been inverted (its
    ends crossed), it is that edge.
    """
    he_twin, he_next, he_cell, vert_he = m.he_twin, m.he_next, m.he_cell, m.vert_he
    dvec, elen, stamp = w.dvec, w.elen, w.stamp
    h0 = vert_he[v]
    best = -1
    big = -1.0
    g = h0
    for _ in range(3):
        u = he_twin[_prev(m, g)]
        ux = dvec[g, 0]
        uy = dvec[g, 1]
        wx = dvec[u, 0]
        wy = dvec[u, 1]
        ang = math.atan2(ux * wy - uy * wx, ux * wx + uy * wy)
        if ang < 0.0:
            ang += 2.0 * math.pi
        if ang > big:
            big = ang
            best = g if elen[g] <= elen[u] else u
        g = u
    h = best
    if elen[h] > MAX_SWITCH * new_len:
        return 0
    t = he_twin[h]
    c1 = he_cell[h]
    c2 = he_cell[t]
    c3 = he_cell[he_twin[_prev(m, h)]]
    c4 = he_cell[he_twin[he_next[h]]]
    if use_stamp and (stamp[c1] == pass_id or stamp[c2] == pass_id or stamp[c3] == pass_id
                      or stamp[c4] == pass_id):
        return 0
    if _t1(m, w, h, new_len):
        stamp[c1] = pass_id
        stamp[c2] = pass_id
        stamp[c3] = pass_id
        stamp[c4] = pass_id
        _log(m, w, step, NODE_SWITCH_EVENT, c1, c2, c3, c4)
        return 1
    return 0


@njit(**_WALK)
def _t1_pass(m, w, threshold, new_len, step, pass_id, counts):
    """T1s on the candidate half-edges ``short[:nshort[0]]`` shorter than ``threshold``
    (geometry current), at most one per cell per pass, in candidate order.

    ``stamp`` (C,) int64 marks cells already involved in this pass (== pass_id).
    Events are appended to ``events`` (M, 6): step, kind, c1, c2, c3, c4 (cell ids);
    ``nev[0]`` is the fill count (the caller keeps room for one pass). After each T1 the
    two moved vertices and their four neighbours are checked for folding (a new edge longer
    than a neighbouring edge can fold a vertex) and repaired by a node switch on the spot.
    ``counts[0] += T1s``, ``counts[1] += node switches``; returns the number of T1s.
    """
    he_origin, he_twin, he_next, he_cell, vert_he = m.he_origin, m.he_twin, m.he_next, m.he_cell, m.vert_he
    elen, stamp, short, nshort = w.elen, w.stamp, w.short, w.nshort
    count = 0
    for k in range(nshort[0]):
        h = short[k]
        t = he_twin[h]
        if t < h:
            h, t = t, h
        if elen[h] >= threshold:
            continue
        c1 = he_cell[h]
        c2 = he_cell[t]
        c3 = he_cell[he_twin[_prev(m, h)]]
        c4 = he_cell[he_twin[he_next[h]]]
        if stamp[c1] == pass_id or stamp[c2] == pass_id or stamp[c3] == pass_id or stamp[c4] == pass_id:
            continue
        if _t1(m, w, h, new_len):
            stamp[c1] = pass_id
            stamp[c2] = pass_id
            stamp[c3] = pass_id
            stamp[c4] = pass_id
            _log(m, w, step, T1_EVENT, c1, c2, c3, c4)
            count += 1
            # local fold check: a, b and their neighbours
            a = he_origin[h]
            b = he_origin[t]
            for v0 in (a, b):
                g = vert_he[v0]
                for _ in range(3):
                    for v in (v0, he_origin[he_twin[g]]):
                        if _vertex_folded(m, w, vert_he[v]):
                            counts[1] += _switch_vertex(m, w, v, new_len, step, pass_id, False)
                    g = he_next[he_twin[g]]
    counts[0] += count
    return count


@njit(cache=True)
def _convex_corners(m, w):
    """Per vertex, how many of its three cell corners are convex in the sense of
    :func:`_vertex_folded` (same floating-point operands, so ``convex[v] <= 1`` exactly
    when ``_vertex_folded`` is true): one walk along each cell, no ``prev`` walks or twin
    lookups (about 3x cheaper than testing every vertex). Returns ``convex`` (V,) int64
    (allocated)."""
    he_origin, he_next, cell_he, dvec = m.he_origin, m.he_next, m.cell_he, w.dvec
    convex = np.zeros(m.pos.shape[0], np.int64)
    for c in range(cell_he.shape[0]):
        h0 = cell_he[c]
        p = h0
        while True:
            g = he_next[p]
            if dvec[p, 0] * dvec[g, 1] - dvec[p, 1] * dvec[g, 0] > 0.0:
                convex[he_origin[g]] += 1
            p = g
            if p == h0:
                break
    return convex


@njit(cache=True)
def _node_switch_pass(m, w, new_len, step, pass_id):
    """Repair folded vertices (overlaps) by a node switch: a forced T1 on the shortest edge
    at the vertex regardless of the threshold (still never producing a two-sided cell), at
    most one per cell per pass. Returns the number of repairs."""
    vert_he = m.vert_he
    count = 0
    convex = _convex_corners(m, w)
    for v in range(m.pos.shape[0]):
        # the scan flags the vertices folded before this pass; the exact test is repeated
        # because a switch earlier in the pass changes its neighbourhood
        if convex[v] <= 1 and _vertex_folded(m, w, vert_he[v]):
            count += _switch_vertex(m, w, v, new_len, step, pass_id, True)
    return count


@njit(**_WALK)
def _rewrap(m):
    """Wrap every vertex into the box (adjusting offsets; geometry unchanged)."""
    pos, box = m.pos, m.box
    for v in range(pos.shape[0]):
        sx = -math.floor(pos[v, 0] / box[0])
        sy = -math.floor(pos[v, 1] / box[1])
        if sx != 0.0 or sy != 0.0:
            _shift_vertex(m, v, np.int64(sx), np.int64(sy))


@njit(**_WALK)
def _centroids(m, w, out):
    """Polygon centroids ``out`` (C, 2), wrapped into the box (uses ``w.dvec``, ``w.area``)."""
    pos, box, he_origin, he_next, cell_he = m.pos, m.box, m.he_origin, m.he_next, m.cell_he
    dvec, area = w.dvec, w.area
    for c in range(cell_he.shape[0]):
        h0 = cell_he[c]
        h = h0
        px = 0.0
        py = 0.0
        sx = 0.0
        sy = 0.0
        while True:
            qx = px + dvec[h, 0]
            qy = py + dvec[h, 1]
            cr = px * qy - qx * py
            sx += (px + qx) * cr
            sy += (py + qy) * cr
            px = qx
            py = qy
            h = he_next[h]
            if h == h0:
                break
        a = he_origin[h0]
        x = pos[a, 0] + sx / (6.0 * area[c])
        y = pos[a, 1] + sy / (6.0 * area[c])
        out[c, 0] = x - math.floor(x / box[0]) * box[0]
        out[c, 1] = y - math.floor(y / box[1]) * box[1]


@njit(**_WALK)
def _centroids_folds(m, w, out):
    """:func:`_centroids` and :func:`_convex_corners` in one walk along the cells (the
    periodic upkeep); ``w.convex`` (V,) int64 is overwritten. Returns the number of folded
    vertices (``convex <= 1``)."""
    pos, box, he_origin, he_next, cell_he = m.pos, m.box, m.he_origin, m.he_next, m.cell_he
    dvec, area, convex = w.dvec, w.area, w.convex
    convex[:] = 0
    for c in range(cell_he.shape[0]):
        h0 = cell_he[c]
        h = h0
        px = 0.0
        py = 0.0
        sx = 0.0
        sy = 0.0
        while True:
            dx = dvec[h, 0]
            dy = dvec[h, 1]
            qx = px + dx
            qy = py + dy
            cr = px * qy - qx * py
            sx += (px + qx) * cr
            sy += (py + qy) * cr
            px = qx
            py = qy
            g = he_next[h]
            if dx * dvec[g, 1] - dy * dvec[g, 0] > 0.0:
                convex[he_origin[g]] += 1
            h = g
            if h == h0:
                break
        a = he_origin[h0]
        x = pos[a, 0] + sx / (6.0 * area[c])
        y = pos[a, 1] + sy / (6.0 * area[c])
        out[c, 0] = x - math.floor(x / box[0]) * box[0]
        out[c, 1] = y - math.floor(y / box[1]) * box[1]
    nf = 0
    for v in range(convex.shape[0]):
        nf += convex[v] <= 1
    return nf


@njit(**_WALK)
def _track(cen, prev, disp, box):
    """Accumulate minimum-image centroid displacements into ``disp``; prev <- cen."""
    for c in range(cen.shape[0]):
        dx = cen[c, 0] - prev[c, 0]
        dy = cen[c, 1] - prev[c, 1]
        dx -= round(dx / box[0]) * box[0]
        dy -= round(dy / box[1]) * box[1]
        disp[c, 0] += dx
        disp[c, 1] += dy
        prev[c, 0] = cen[c, 0]
        prev[c, 1] = cen[c, 1]


@njit(**_WALK)
def _cheap_invariants(area, box, rtol, t2_area=0.0):
    """0 if all areas are positive and finite and sum to the box area within rtol; else 1
    (an area <= 0 or NaN) or 2 (the sum). With ``t2_area`` > 0 (T2 on), an area below it
    or <= 0 (a cell turned inside out) gives 3 (T2_NEEDED: the driver extrudes it) unless
    an area is NaN (1). The same loop as without T2: the comparison is against t2_area
    instead of 0, so T2 off costs nothing."""
    s = 0.0
    small = False
    for c in range(area.shape[0]):
        a = area[c]
        if not (a > t2_area):
            if t2_area > 0.0 and a == a:
                small = True
            else:
                return 1
        s += a
    if small:
        return 3
    ba = box[0] * box[1]
    if not (abs(s - ba) <= rtol * ba):
        return 2
    return 0


@njit(**_WALK)
def _relocate_vertex(m, w, v, step):
    """Move vertex ``v`` to the mean of its three neighbours (topology unchanged) and update
    the geometry of its three cells; logs a RELOCATE event with those cells.

    The last resort of :func:`_repair` for a fold that node switches do not undo: in a
    tissue under strongly negative line tension the forced T1 at a folded vertex can leave
    it folded, and the next pass switches the same edge back (measured: the same ten
    switches repeated at every check of a crowded no-feedback tissue until a cell turned
    inside out). A point inside the triangle of its neighbours has all three cell angles
    below pi, so the vertex is unfolded whenever that triangle is counter-clockwise. The
    move is refused (position and geometry restored, returns 0) if the vertex stays folded
    or one of its cells would have a non-positive area; returns 1 when done."""
    pos, he_twin, he_next, he_cell, vert_he = m.pos, m.he_twin, m.he_next, m.he_cell, m.vert_he
    area, dvec = w.area, w.dvec
    g = vert_he[v]
    sx = 0.0
    sy = 0.0
    for _ in range(3):
        sx += dvec[g, 0]
        sy += dvec[g, 1]
        g = he_next[he_twin[g]]
    x0 = pos[v, 0]
    y0 = pos[v, 1]
    pos[v, 0] = x0 + sx / 3.0
    pos[v, 1] = y0 + sy / 3.0
    c1 = he_cell[g]
    c2 = he_cell[he_next[he_twin[g]]]
    c3 = he_cell[he_next[he_twin[he_next[he_twin[g]]]]]
    _cell_geometry(m, w, c1)
    _cell_geometry(m, w, c2)
    _cell_geometry(m, w, c3)
    if not (area[c1] > 0.0 and area[c2] > 0.0 and area[c3] > 0.0
            and not _vertex_folded(m, w, vert_he[v])):
        pos[v, 0] = x0  # refused: a cell would turn inside out or v stays folded; undo
        pos[v, 1] = y0
        _cell_geometry(m, w, c1)
        _cell_geometry(m, w, c2)
        _cell_geometry(m, w, c3)
        return 0
    _log(m, w, step, RELOCATE_EVENT, c1, c2, c3, c3)
    return 1


@njit(cache=True)
def _repair(m, w, new_len, step, pass_base, max_passes):
    """Node-switch passes until no vertex is folded or ``max_passes`` passes were made
    (geometry must be current; it stays current). Returns the number of repairs."""
    total = 0
    for k in range(max_passes):
        n = _node_switch_pass(m, w, new_len, step, pass_base - k)
        if n == 0:
            return total
        total += n
    # folds the switches did not undo: relocate the vertex (see _relocate_vertex)
    convex = _convex_corners(m, w)
    for v in range(m.pos.shape[0]):
        if convex[v] <= 1 and _vertex_folded(m, w, m.vert_he[v]):
            total += _relocate_vertex(m, w, v, step)
    return total


# --- threaded variants (run.threads > 1) -------------------------------------------------

@njit(cache=True, parallel=True)
def _geometry_par(m, w):
    """Threaded twin of :func:`_geometry` (cells are independent: each writes only its own
    half-edges). ``w.cell_lmin`` (C,) is a work array; returns the shortest edge."""
    # written out, not with _walk_cell: inside a prange body numba 0.68 dropped the stores
    # that the inlined walk makes through the bundle (areas and edge arrays stayed zero;
    # tests/test_model_mesh.py::test_threaded_kernels_match_serial), so the arrays are
    # taken out of the bundles before the loop
    pos, box, he_origin, he_next, he_off, cell_he = m.pos, m.box, m.he_origin, m.he_next, m.he_off, m.cell_he
    area, perim, nsides, dvec, elen, cell_lmin = w.area, w.perim, w.nsides, w.dvec, w.elen, w.cell_lmin
    for c in prange(cell_he.shape[0]):
        h0 = cell_he[c]
        h = h0
        px = 0.0
        py = 0.0
        A = 0.0
        P = 0.0
        n = 0
        lm = np.inf
        while True:
            a = he_origin[h]
            nh = he_next[h]
            b = he_origin[nh]
            dx = pos[b, 0] + he_off[h, 0] * box[0] - pos[a, 0]
            dy = pos[b, 1] + he_off[h, 1] * box[1] - pos[a, 1]
            A += px * dy - py * dx
            px += dx
            py += dy
            ln = math.sqrt(dx * dx + dy * dy)
            dvec[h, 0] = dx
            dvec[h, 1] = dy
            elen[h] = ln
            if ln < lm:
                lm = ln
            P += ln
            n += 1
            h = nh
            if h == h0:
                break
        area[c] = 0.5 * A
        perim[c] = P
        nsides[c] = n
        cell_lmin[c] = lm
    return cell_lmin.min()


@njit(cache=True, parallel=True)
def _vm_forces_par(m, w, p):
    """Threaded twin of :func:`_vm_forces` in gather form: each vertex sums the terms of
    its three outgoing half-edges (as their origin) and of their twins (as their target),
    so no two threads write the same vertex (no races, no per-thread buffers, and the
    result does not depend on the thread count)."""
    he_next, he_twin, he_cell, vert_he = m.he_next, m.he_twin, m.he_cell, m.vert_he
    dvec, elen, area, perim, ka, gp, F = w.dvec, w.elen, w.area, w.perim, w.ka, w.gp, w.F
    K, A0, G, P0 = p.K, p.A0, p.G, p.P0
    for c in prange(area.shape[0]):
        ka[c] = 0.5 * K[c] * (area[c] - A0[c])
        gp[c] = G[c] * (perim[c] - P0[c])
    for v in prange(vert_he.shape[0]):
        fx = 0.0
        fy = 0.0
        g = vert_he[v]
        for _ in range(3):
            c = he_cell[g]
            k = ka[c]
            ln = elen[g]
            s = gp[c] / ln if ln > 0.0 else 0.0
            dx = dvec[g, 0]
            dy = dvec[g, 1]
            fx -= k * dy - s * dx
            fy -= -k * dx - s * dy
            t = he_twin[g]
            c2 = he_cell[t]
            k2 = ka[c2]
            ln2 = elen[t]
            s2 = gp[c2] / ln2 if ln2 > 0.0 else 0.0
            dx2 = dvec[t, 0]
            dy2 = dvec[t, 1]
            fx -= k2 * dy2 + s2 * dx2
            fy -= -k2 * dx2 + s2 * dy2
            g = he_next[t]
        F[v, 0] = fx
        F[v, 1] = fy


@njit(cache=True, parallel=True)
def _euler_move_par(pos, F, c):
    for v in prange(pos.shape[0]):
        pos[v, 0] += c * F[v, 0]
        pos[v, 1] += c * F[v, 1]
