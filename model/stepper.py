"""Generate the block stepper specialised to one integration method and effect set.

The stepper source is generated from the effect list (one call per listed effect, nothing
for absent ones, no run-time branches on effects), written to a cache folder
(``$EPIMODEL_CACHE`` or ``~/.cache/epimodel``) under a name derived from its hash and
imported, so numba's ``cache=True`` keeps the compiled code between processes.

One call ``run_block(...)`` advances up to ``nsteps`` steps. Per step, in order:

1. geometry (areas, perimeters, edge vectors and lengths; the shortest edge);
2. every ``t1_every`` steps, when an edge is below the threshold: a T1 pass (geometry of
   the four cells of each T1 updated locally; a vertex folded by a new edge is repaired at
   once by a node switch);
3. every ``check_every`` steps: node-switch repair of all folded vertices, the cheap invariants
   (all areas > 0 and finite, sum of areas = box area to ``rtol``), re-wrapping of vertex
   positions into the box, and the centroid tracking of the unwrapped displacement; with T2
   on (``rp.t2_area`` > 0) a cell whose area is below ``t2_area`` or not positive stops the
   block there (status T2_NEEDED): the driver extrudes it (it changes the array sizes, which
   a kernel cannot) and calls ``run_block`` again at the same step, which repeats the upkeep;
4. forces: vertex model plus each effect's force;
5. step-size guard: if any vertex would move more than ``guard`` (a length), the step is
   not taken: it is split into sub-steps (single-threaded Euler with ``run.substeps``) or
   the block stops (status GUARD; the driver reports a safe dt);
6. move (Euler: ``r += dt F / zeta``; Heun: predictor-corrector on the deterministic
   forces, effect state held fixed within the step);
7. each effect's state update (stochastic parts Euler-Maruyama, with the pre-drawn
   normals of this step).

Layout. Steps 1, 4, 5, 6, 7 are the hot loop ``_steps``: a small function that does nothing
else, so that the compiler treats it like a hand-written force-and-Euler loop (measured: the
same loop inlined into one large function with the upkeep ran 5-10 % slower). It returns
early, geometry current, at a step that needs a T1 pass or trips the guard, and
``run_block`` handles those, the periodic upkeep (``_steps`` is never asked to run past the
next check step) and the event-buffer room, then resumes it.

Slots. The serial fused stepper walks the cells through the slot table of
:mod:`epimodel.kernels` (``SLOT`` vertex entries per cell: no ``he_next`` chain, each
vertex's force written once per cell; bit-identical to the half-edge walk): rebuilt at a
block's start and after each upkeep, and after a T1 pass for the cells it changed. In a
T1 burst (the ``CLASSIC_AFTER_T1`` steps after a T1) the walk also writes the edge arrays
and lists the T1 candidates, where the previous stepper (``slots=False``) ran the classic
geometry and force kernels; the forces are then summed in cell order instead of half-edge
order, so trajectories with T1s equal the previous stepper's to rounding (without T1s,
bit for bit).

Threads. With ``threads`` > 1 and Euler, when every effect force and update has a per-cell
form (see "Per-cell effect hooks"), the hot loop is two OpenMP regions per step (a cell pass
and a vertex pass; see ``_CELLS_PAR``) instead of the classic threaded kernels (~5 regions
and serial effect kernels), which remain for Heun and for other effects. Forces are summed
in gather form, so results do not depend on the thread count; they differ from one thread
by summation order (and, where two short edges share a cell, by the order in which T1
candidates are listed: half-edge order against cell order).

Per-cell effect hooks. An effect may name, besides its whole-array ``force`` and ``update``
kernels, ``cell_force`` and ``cell_update`` (class attributes; ``@njit(inline="always")``
functions in its module, see :func:`_cell_hooks`): the stepper then adds the force in its
own cell walks (the fused serial walk, the burst geometry walk, the threaded cell pass)
instead of a separate walk of the effect, and the threaded loop runs the update in its
cell pass. The shipped motility effects have them.

Arguments. ``run_block(m, w, p, trk, rp, noise, eff)`` (:data:`RUN_BLOCK_ARGS`): the
bundles of :mod:`epimodel.kernels` -- ``m`` :class:`~epimodel.kernels.MeshArrays`, ``w``
:class:`~epimodel.kernels.WorkArrays`, ``p`` :class:`~epimodel.kernels.CellParams`, ``trk``
:class:`~epimodel.kernels.Tracking`, ``rp`` :class:`~epimodel.kernels.RunParams` -- the
normals ``noise`` (nsteps, C, k) and ``eff``, one tuple per listed effect of its field
arrays then its parameters (:func:`effect_args`). The kernels take the same bundles, so the
generated source names no array: only the effect calls and the integration method are
generated.

Why generated and not composed. Passing the effect kernels as arguments to one fixed
numba function (as esda's ``crand.compute_chunk`` takes its statistic), or closing over
them, gives the same machine code, but numba 0.68 never loads such a function from its
on-disk cache (measured: a cache miss and a full compile in every new process, for a
dispatcher argument and for a closure alike), and the stepper takes ~10 s to compile.
A generated module is an ordinary file that numba caches, and its source embeds a hash of
the kernel and effect modules, which numba's cache does not track.

Returns ``(status, steps_done)``; state arrays are modified in place.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from pathlib import Path

_CACHE: dict = {}

#: the arguments of the generated ``run_block`` (see the module docstring)
RUN_BLOCK_ARGS = ("m", "w", "p", "trk", "rp", "noise", "eff")

# the arguments an effect's force kernel receives before its fields and parameters (the
# protocol of :class:`epimodel.effects.Effect`), and its update kernel after dt, the step's
# normals and its first noise column
_EFFECT_FORCE_ARGS = "w.F, m.pos, m.he_origin, m.he_next, m.he_cell, m.cell_he, w.dvec, w.elen, w.area, w.perim"
_EFFECT_UPDATE_ARGS = "w.area, w.perim, p.A0, p.P0"

# names the generated run_block and _steps bind from the bundles, so that the loops below
# read like the hand-written kernels
_UNPACK = """    pos, box = m.pos, m.box
    F, F2, pos0, area = w.F, w.F2, w.pos0, w.area
    mob, dt, step0, nsteps, t1_threshold, t1_len, t1_every, check_every, rtol, guard, max_sub, t2_area = rp"""


def effect_args(effects, fields: dict) -> tuple:
    """The stepper's ``eff`` argument: per effect (in scene order) a tuple of its field
    arrays ``fields[f"e{i}_{name}"]`` then its parameters (``eff.params()``)."""
    return tuple(tuple([fields[f"e{i}_{f}"] for f in eff.fields] + list(eff.params()))
                 for i, eff in enumerate(effects))


def _cache_dir() -> Path:
    d = Path(os.environ.get("EPIMODEL_CACHE", Path.home() / ".cache" / "epimodel"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def _dependency_hash(effects) -> str:
    """Hash of the source files the stepper calls into, so a changed kernel recompiles."""
    import importlib

    h = hashlib.sha1()
    mods = {"epimodel.kernels"} | {e.module for e in effects}
    for name in sorted(mods):
        f = importlib.import_module(name).__file__
        h.update(Path(f).read_bytes())
    return h.hexdigest()[:16]


# The guard counts the vertices whose force exceeds lim2 = (guard / (dt mob))^2 -- a count
# is a one-cycle dependency chain where a running maximum is a compare-and-select chain
# (measured at N = 1,000: the maximum cost ~4 % of a mechanics step, the count < 1 %) --
# and written "not (f2 <= lim2)" so that a NaN force trips it too. The exact largest force
# is computed only when it trips.
#
# threaded Euler and Heun: stop before moving
_GUARD_CHECK = """
        nbad = 0
        for v in range(nv):
            nbad += not (F[v, 0] * F[v, 0] + F[v, 1] * F[v, 1] <= lim2)
        if nbad > 0:
            return NEED_GUARD, s"""

# single-threaded Euler: the guard fused into the move (one pass over F); only vertices
# within the limit move (a NaN force never reaches a position), and a tripped guard undoes
# those moves
_FUSED_MOVE = """
        nbad = 0
        for v in range(nv):
            fx = F[v, 0]
            fy = F[v, 1]
            ok = fx * fx + fy * fy <= lim2
            nbad += not ok
            if ok:
                pos[v, 0] += c * fx
                pos[v, 1] += c * fy
        if nbad > 0:
            for v in range(nv):
                fx = F[v, 0]
                fy = F[v, 1]
                if fx * fx + fy * fy <= lim2:
                    pos[v, 0] -= c * fx
                    pos[v, 1] -= c * fy
            return NEED_GUARD, s"""

_HEUN_MOVE = """
        for v in range(nv):
            pos0[v, 0] = pos[v, 0]
            pos0[v, 1] = pos[v, 1]
            F2[v, 0] = F[v, 0]
            F2[v, 1] = F[v, 1]
            pos[v, 0] += c * F[v, 0]
            pos[v, 1] += c * F[v, 1]
        __HOT_GF__
        __HOT_F__
        h = 0.5 * c
        for v in range(nv):
            pos[v, 0] = pos0[v, 0] + h * (F[v, 0] + F2[v, 0])
            pos[v, 1] = pos0[v, 1] + h * (F[v, 1] + F2[v, 1])"""

# the guard tripped in the single-threaded Euler stepper with run.substeps >= 2: split the
# step into up to max_sub mechanical sub-steps (forces re-evaluated, no T1 pass and no extra
# random numbers inside the step); positions are the unmoved ones and F their forces
_SUBSTEPS = """
            m2 = 0.0
            finite = True
            for v in range(nv):
                f2 = F[v, 0] * F[v, 0] + F[v, 1] * F[v, 1]
                if f2 > m2:
                    m2 = f2
                elif not (f2 <= m2):
                    finite = False      # NaN
            nsub = max_sub + 1
            if finite and m2 < np.inf:
                nsub = int(np.ceil(np.sqrt(m2) * c / guard))
            if max_sub < 2 or not (nsub <= max_sub):
                counters[2] = step
                return GUARD, s
            cs = c / nsub
            for k in range(nsub):
                if k > 0:
                    __GEOMETRY__
                    _forces(m, w, p, eff)
                    nbad = 0
                    for v in range(nv):
                        nbad += not ((F[v, 0] * F[v, 0] + F[v, 1] * F[v, 1]) * cs * cs <= guard * guard)
                    if nbad > 0:
                        counters[2] = step
                        return GUARD, s
                for v in range(nv):
                    pos[v, 0] += cs * F[v, 0]
                    pos[v, 1] += cs * F[v, 1]
            _updates(dt, s, noise, m, w, p, eff)
            counters[4] += 1
            s += 1
            geometry_first = True
            continue"""

_NO_SUBSTEPS = """
            counters[2] = step
            return GUARD, s"""


# The threaded Euler hot loop (every effect force and update in per-cell form): two OpenMP
# regions per step instead of ~5. Region 1, over cells (_cells_par): the effect updates of
# the previous step (deferred to here: they read only the cell's own state, and its
# area/perimeter still hold that step's values), then the cell's geometry (edge arrays,
# area, perimeter, sides), its force coefficients ka, gp and its effect force; the shortest
# edge by a min reduction. Region 2, over vertices (_verts_par): the vertex-model force in
# gather form from the edge arrays and ka/gp (no positions read, so the vertex can move in
# the same pass), plus the effect forces of its three cells, the guard, the move (the old
# position kept in pos0, so a tripped guard is undone exactly). A deferred update still
# pending when the loop stops is applied by the serial whole-array kernels (same operations).
_CELLS_PAR = """
# (the arrays are taken out of the bundles one per line: unpacked as one tuple, numba 0.68
# dropped the per-cell stores inside the prange -- area, perimeter, ka stayed zero)
@njit(cache=True, parallel=True)
def _cells_par(m, w, p, eff, dt, noise_prev, pending):
    pos = m.pos
    box = m.box
    he_origin = m.he_origin
    he_next = m.he_next
    he_off = m.he_off
    cell_he = m.cell_he
    area = w.area
    perim = w.perim
    nsides = w.nsides
    dvec = w.dvec
    elen = w.elen
    ka = w.ka
    gp = w.gp
    push = w.push
    K = p.K
    A0 = p.A0
    G = p.G
    P0 = p.P0
__UNPACK_EFF__
    lmin = np.inf
    for c in prange(cell_he.shape[0]):
        if pending:
__CELL_UPDATES__
        h0 = cell_he[c]
        h = h0
        px = 0.0
        py = 0.0
        A2 = 0.0
        P = 0.0
        n = 0
        lm = np.inf
        while True:
            a = he_origin[h]
            nh = he_next[h]
            b = he_origin[nh]
            dx = pos[b, 0] + he_off[h, 0] * box[0] - pos[a, 0]
            dy = pos[b, 1] + he_off[h, 1] * box[1] - pos[a, 1]
            A2 += px * dy - py * dx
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
        A = 0.5 * A2
        area[c] = A
        perim[c] = P
        nsides[c] = n
        ka[c] = 0.5 * K[c] * (A - A0[c])
        gp[c] = G[c] * (P - P0[c])
__CELL_PUSH__
        lmin = min(lmin, lm)
    return lmin


@njit(cache=True, parallel=True)
def _coeffs_par(m, w, p, eff):
    # ka, gp and the effect force of every cell from the current area and perimeter (the
    # first step after a T1 pass or the upkeep, whose geometry is current)
    area = w.area
    perim = w.perim
    ka = w.ka
    gp = w.gp
    push = w.push
    K = p.K
    A0 = p.A0
    G = p.G
    P0 = p.P0
__UNPACK_EFF__
    for c in prange(area.shape[0]):
        A = area[c]
        P = perim[c]
        ka[c] = 0.5 * K[c] * (A - A0[c])
        gp[c] = G[c] * (P - P0[c])
__CELL_PUSH__


@njit(cache=True, parallel=True)
def _verts_par(m, w, c, lim2):
    he_next = m.he_next
    he_twin = m.he_twin
    he_cell = m.he_cell
    vert_he = m.vert_he
    pos = m.pos
    dvec = w.dvec
    elen = w.elen
    ka = w.ka
    gp = w.gp
    F = w.F
    pos0 = w.pos0
    push = w.push
    nbad = 0
    for v in prange(vert_he.shape[0]):
        fx = 0.0
        fy = 0.0
        g = vert_he[v]
        for _ in range(3):
            cc = he_cell[g]
            k = ka[cc]
            ln = elen[g]
            sg = gp[cc] / ln if ln > 0.0 else 0.0
            dx = dvec[g, 0]
            dy = dvec[g, 1]
            fx -= k * dy - sg * dx
            fy -= -k * dx - sg * dy
            t = he_twin[g]
            c2 = he_cell[t]
            k2 = ka[c2]
            ln2 = elen[t]
            s2 = gp[c2] / ln2 if ln2 > 0.0 else 0.0
            dx2 = dvec[t, 0]
            dy2 = dvec[t, 1]
            fx -= k2 * dy2 + s2 * dx2
            fy -= -k2 * dx2 + s2 * dy2
__VERT_PUSH__
            g = he_next[t]
        F[v, 0] = fx
        F[v, 1] = fy
        x = pos[v, 0]
        y = pos[v, 1]
        pos0[v, 0] = x
        pos0[v, 1] = y
        if fx * fx + fy * fy <= lim2:
            pos[v, 0] = x + c * fx
            pos[v, 1] = y + c * fy
        else:  # not taken (also a NaN force)
            nbad += 1
    return nbad
"""

_STEPS_PAR_LOOP = """
    pending = False
    while s < s_end:
        if geometry_first:
            lmin = _cells_par(m, w, p, eff, dt, noise[max(s - 1, 0)], pending)
            pending = False
            if lmin < t1_threshold and t1_every > 0 and (step0 + s) % t1_every == 0:
                return NEED_T1, s
        else:
            _coeffs_par(m, w, p, eff)
        geometry_first = True
        nbad = _verts_par(m, w, c, lim2)
        if nbad > 0:
            for v in range(nv):
                pos[v, 0] = pos0[v, 0]
                pos[v, 1] = pos0[v, 1]
            return NEED_GUARD, s
        pending = __ANY_UPDATE__
        s += 1
    if pending:
        _updates(dt, s - 1, noise, m, w, p, eff)
    return OK, s"""


def _spread(i, eff, local=False) -> str:
    """``eff[i][0], eff[i][1], ...`` (or the locals ``e{i}_0, e{i}_1, ...``): an inlined
    function cannot be called with ``*eff[i]`` (numba 0.68: "Calling a closure with *args
    is unsupported"), and a prange body cannot read a tuple that holds arrays (the parfor's
    gufunc takes it for a scalar), so the parallel kernels unpack it into locals first."""
    n = len(eff.fields) + len(eff.param_names())
    return ", ".join((f"e{i}_{j}" if local else f"eff[{i}][{j}]") for j in range(n))


def _unpack_eff(effects, indices) -> str:
    """Lines binding ``e{i}_{j} = eff[i][j]`` for the effects ``indices``."""
    out = []
    for i in indices:
        n = len(effects[i].fields) + len(effects[i].param_names())
        out += [f"    e{i}_{j} = eff[{i}][{j}]" for j in range(n)]
    return "\n".join(out)


def _cell_hooks(effects):
    """Per effect: its ``cell_force`` / ``cell_update`` names (None when it has none). A
    per-cell force ``f(c, A, P, *fields, *params) -> (fx, fy)`` is the vector added to each
    vertex of cell c (A, P its current area and perimeter); a per-cell update
    ``u(c, dt, noise, k0, area, perim, A0, P0, *fields, *params)`` does the effect's update
    kernel for cell c alone (the same operations, so results are bit-identical). Both are
    ``@njit(inline="always")`` functions in the effect's module."""
    return ([getattr(e, "cell_force", None) for e in effects],
            [getattr(e, "cell_update", None) for e in effects])


def stepper_source(method: str, effects, threads: int = 1, two_region: bool = True,
                   slots: bool = True) -> str:
    """Source of the stepper module for ``method`` ("euler" or "heun"), the effect
    instances (or classes) in scene order, and ``threads`` (1 or more). ``two_region=False``
    keeps the classic threaded kernels even where the two-region loop applies (the
    benchmark's previous implementation; same trajectories for the mechanics, bit for bit).
    ``slots=False`` keeps the serial hot loop on the half-edge walk (``_gf_core``) and the
    classic kernels during T1 bursts (the previous serial stepper, for the benchmark and
    the tests; the same trajectory to rounding, see "Slots" in the module docstring)."""
    cforce, cupdate = _cell_hooks(effects)
    imports, eforce, eupdate, push, cupd, ppush, pidx = [], [], [], [], [], [], []
    k0 = 0
    for i, eff in enumerate(effects):
        if eff.force and cforce[i]:
            imports.append(f"from {eff.module} import {cforce[i]} as _e{i}_cell_force")
            push.append(f"    g{i}x, g{i}y = _e{i}_cell_force(c, A, P, {_spread(i, eff)})")
            ppush.append(f"        g{i}x, g{i}y = _e{i}_cell_force(c, A, P, {_spread(i, eff, True)})")
            pidx.append(i)
        elif eff.force:
            imports.append(f"from {eff.module} import {eff.force} as _e{i}_force")
            eforce.append(f"    _e{i}_force({_EFFECT_FORCE_ARGS}, *eff[{i}])")
        if eff.update:
            imports.append(f"from {eff.module} import {eff.update} as _e{i}_update")
            eupdate.append(f"    _e{i}_update(dt, noise[s], {k0}, {_EFFECT_UPDATE_ARGS}, *eff[{i}])")
            if cupdate[i]:
                imports.append(f"from {eff.module} import {cupdate[i]} as _e{i}_cell_update")
                cupd.append(f"            _e{i}_cell_update(c, dt, noise_prev, {k0}, area, perim, A0, P0, "
                            f"{_spread(i, eff, True)})")
                pidx.append(i)
        k0 += eff.noise
    force_body = "\n".join(eforce) or "    pass"
    update_body = "\n".join(eupdate) or "    pass"
    # the threaded Euler loop of two regions per step, when every effect force and update
    # has its per-cell form (else the classic threaded kernels, effects serial)
    par_fused = (two_region and threads > 1 and method == "euler"
                 and all(cforce[i] for i, e in enumerate(effects) if e.force)
                 and all(cupdate[i] for i, e in enumerate(effects) if e.update))
    if threads > 1:
        geometry = "_geometry_par(m, w)"
        vmforces = "_vm_forces_par(m, w, p)"
    else:
        geometry = "_geometry(m, w)"
        vmforces = "_vm_forces(m, w, p)"
    if push:  # the summed per-cell effect force (inlined where the kernels need it)
        names = [ln.split(" = ")[0].strip().split(", ") for ln in push]
        total = (" + ".join(n[0] for n in names), " + ".join(n[1] for n in names))
        push_src = ("\n\n@njit(inline=\"always\")\ndef _cell_push(c, A, P, eff):\n" + "\n".join(push)
                    + f"\n    return {total[0]}, {total[1]}\n")
        # the fused serial walk with the effect forces added in it (shadows the kernel of
        # that name imported above, so the hot loop reads the same with and without them)
        push_src += ("\n\n@njit(cache=True, _nrt=False)\ndef _geometry_forces(m, w, p, eff):\n"
                     "    return _gf_core(m, w, p, _cell_push, eff)\n")
        gf_call = "_geometry_forces(m, w, p, eff)"
        if threads > 1:
            vmforces += "\n    _pushes(m, w, _cell_push, eff)\n    _add_pushes(m, w)"
        else:
            # the classic kernels: the pushes stored by the geometry walk of a T1 burst
            # (_geometry_short_e) and added in the half-edge pass; recomputed from the
            # areas when the step starts at the forces (after a T1 pass or the upkeep)
            vmforces = "_pushes(m, w, _cell_push, eff)\n    _vm_forces_push(m, w, p)"
            push_src += ("\n\n@njit(cache=True, _nrt=False)\ndef _geometry_short_e(m, w, threshold, eff):\n"
                         "    return _geometry_short_push(m, w, threshold, _cell_push, eff)\n"
                         "\n\n@njit(cache=True, _nrt=False)\ndef _forces_burst(m, w, p, eff):\n"
                         "    _vm_forces_push(m, w, p)\n    __ECALL__\n")
    else:
        push_src = ""
        gf_call = "_geometry_forces(m, w, p)"
    # the hot loop's geometry + forces: one fused walk per cell (no per-half-edge arrays
    # written) when serial and no effect reads the edge arrays in its force
    fused = threads == 1 and not any(e.uses_edges for e in effects)
    use_slots = slots and fused
    ecall = "_eforces(m, w, eff)" if eforce else "pass"
    classic_f = "_forces(m, w, p, eff)"
    t1_due = "lmin < t1_threshold and t1_every > 0 and (step0 + s) % t1_every == 0"
    burst_f = classic_f
    if threads > 1:
        burst_geometry = geometry
    elif push:  # the T1 candidates and the effect forces listed in the same pass
        burst_geometry = "_geometry_short_e(m, w, t1_threshold, eff)"
        burst_f = "_forces_burst(m, w, p, eff)"
    else:  # the T1 candidates listed in the same pass
        burst_geometry = "_geometry_short(m, w, t1_threshold)"
    classic_block = f"""            lmin = {burst_geometry}
            if {t1_due}:
                return NEED_T1, s
            {burst_f}"""
    if use_slots:
        # the slot-table walk (see "Slots"): in a T1 burst the variant that also writes
        # the edge arrays and lists the T1 candidates, so a T1 step needs no extra walk
        if push:
            push_src += ("\n\n@njit(cache=True, _nrt=False)\ndef _hot_gf(m, w, p, eff):\n"
                         "    return _gf_slots_core(m, w, p, _cell_push, eff, False, 0.0)\n"
                         "\n\n@njit(cache=True, _nrt=False)\ndef _burst_gf(m, w, p, eff, threshold):\n"
                         "    return _gf_slots_core(m, w, p, _cell_push, eff, True, threshold)\n")
            gf_call, burst_call = "_hot_gf(m, w, p, eff)", "_burst_gf(m, w, p, eff, t1_threshold)"
        else:
            gf_call, burst_call = "_gf_slots(m, w, p)", "_gf_slots_edges(m, w, p, t1_threshold)"
        classic_block = f"""            lmin = {burst_call}
            if {t1_due}:
                return NEED_T1, s
            {ecall}"""
    if fused:
        hot_gf = gf_call
        hot_f = ecall
        # a T1 needs the edge arrays, which the fused kernel does not write: right after a
        # T1 the next CLASSIC_AFTER_T1 steps use the two kernels (T1s come in bursts; in a
        # T1 on nearly every step, as in a relaxing 10^5-cell tissue, the hot loop is then
        # the classic one instead of paying an extra geometry pass per T1 step)
        hot_block = f"""            if hot[0] > 0:
                hot[0] -= 1
    {classic_block.replace(chr(10), chr(10) + "    ")}
            else:
                lmin = {hot_gf}
                if {t1_due}:
                    return NEED_T1_STALE, s
                {hot_f}"""
    else:
        hot_gf, hot_f = geometry, classic_f
        hot_block = classic_block
    if method == "euler" and threads == 1:
        move, guarded = _FUSED_MOVE, _SUBSTEPS
    elif method == "euler":
        move, guarded = _GUARD_CHECK + "\n        _euler_move_par(pos, F, c)", _NO_SUBSTEPS
    elif method == "heun":
        move, guarded = _GUARD_CHECK + _HEUN_MOVE, _NO_SUBSTEPS
    else:
        raise ValueError(f"unknown integration method {method!r}")
    par_src = ""
    if par_fused:
        cell_push = ("\n".join(ppush) + f"\n        push[0, c] = {total[0]}\n        push[1, c] = {total[1]}"
                     if push else "        pass")
        vert_push = ("            fx += push[0, cc]\n            fy += push[1, cc]" if push else "")
        par_src = (_CELLS_PAR.replace("__CELL_UPDATES__", "\n".join(cupd) or "            pass")
                   .replace("__UNPACK_EFF__\n", (_unpack_eff(effects, sorted(set(pidx))) + "\n") if pidx else "")
                   .replace("__CELL_PUSH__", cell_push).replace("__VERT_PUSH__\n", vert_push + "\n" if push else ""))
    src = _template(imports, force_body, move, guarded, update_body, threads, effects,
                    push_src + par_src, par_fused, use_slots)
    if par_fused:
        src = src.replace("__PAR_LOOP__", _STEPS_PAR_LOOP.replace(
            "__ANY_UPDATE__", "True" if eupdate else "False"))
    # after the fused walk a T1 step needs the edge arrays again; the effect forces are
    # recomputed after the T1 pass anyway (_forces), so the plain burst walk does
    stale_geometry = "_geometry_short(m, w, t1_threshold)" if threads == 1 else burst_geometry
    return (src.replace("__HOT_BLOCK__", hot_block).replace("__BURST_GEOMETRY__", stale_geometry)
            .replace("__COLLECT__", "_collect_short(w, t1_threshold)"
                     if threads > 1 else "pass  # listed by _geometry_short")
            .replace("__HOT_GF__", hot_gf).replace("__HOT_F__", hot_f)
            .replace("__GEOMETRY__", geometry)
            .replace("__VMFORCES__", vmforces).replace("__ECALL__", ecall))


def _t1_call(indent: int, collect: bool = True) -> str:
    """The T1 pass on the edges below the threshold (candidates listed in half-edge order
    by ``_collect_short``, or already listed)."""
    pad = " " * indent
    return ((f"_collect_short(w, t1_threshold)\n{pad}" if collect else "") +
            "_t1_pass(m, w, t1_threshold, t1_len, step, step, counters)")


def _template(imports, force_body, move, guarded, update_body, threads, effects, extra="", par_fused=False,
              slots=False):
    args = ", ".join(RUN_BLOCK_ARGS)
    # the slot table (serial fused stepper): built at the start of a block (the driver may
    # have changed the mesh) unless the upkeep, which rebuilds it, runs first; after a T1
    # pass only the cells it changed
    # burst length: the previous stepper's classic kernels cost ~20 % more than its fused
    # walk, the slot walk with the edge arrays ~12 % more than without them; measured on the
    # motile scene at N = 1,000 (a T1 every ~7 steps) 16 / 4 / 2 / 0 burst steps cost 155 /
    # 151 / 151 / 147 us per step; 4 keeps a tissue with a T1 on every step in the burst
    if slots:
        sl_start = ("    if not (check_every > 0 and step0 % check_every == 0):\n"
                    "        _build_slots(m, w)\n")
        sl_upkeep = "\n            _build_slots(m, w)"
        sl_t1 = "\n            _slots_stamped(m, w, step)"
    else:
        sl_start = sl_upkeep = sl_t1 = ""
    # serial: the hot-loop functions allocate nothing and are compiled without reference
    # counting (with it each call increfs and decrefs every array of the bundles it gets);
    # threaded: they call parallel kernels, which need the runtime
    hot_opts = ", _nrt=False" if threads == 1 else ""
    if par_fused:
        loop = "    pos0 = w.pos0" + "__PAR_LOOP__"
    else:
        loop = f"""    while s < s_end:
        if geometry_first:
__HOT_BLOCK__
        else:
            _forces(m, w, p, eff)
        geometry_first = True
{move}
        _updates(dt, s, noise, m, w, p, eff)
        s += 1
    return OK, s"""
    return f'''# generated by epimodel.stepper -- do not edit (threads: {'many' if threads > 1 else 'one'})
# dependency sources: {_dependency_hash(effects)} (numba's cache does not track callees)
import math
import numpy as np
from numba import njit, prange
from epimodel.kernels import (_geometry, _geometry_short, _geometry_forces, _collect_short, _vm_forces, _geometry_par,
                              _vm_forces_par, _euler_move_par, _t1_pass, _rewrap, _centroids, _gf_core, _pushes,
                              _vm_forces_push, _geometry_short_push, _add_pushes,
                              _track, _cheap_invariants, _repair, _centroids_folds, OK, GUARD, INVARIANT,
                              _gf_slots, _gf_slots_edges, _gf_slots_core, _build_slots, _slots_stamped,
                              EVENTS_FULL, T2_NEEDED)
{chr(10).join(imports)}

NEED_T1 = 101     # _steps stopped at a step whose geometry has an edge below the T1 threshold
NEED_GUARD = 102  # _steps stopped at a step that would move a vertex more than the guard
NEED_T1_STALE = 103  # NEED_T1 after the fused kernel: the edge arrays must be recomputed
CLASSIC_AFTER_T1 = {16 if not slots else 4}  # burst steps after a T1 (see stepper_source)
{extra}

@njit(cache=True{hot_opts})
def _eforces(m, w, eff):
{force_body}


@njit(cache=True{hot_opts})
def _forces(m, w, p, eff):
    __VMFORCES__
    __ECALL__


@njit(cache=True{hot_opts})
def _updates(dt, s, noise, m, w, p, eff):
{update_body}


@njit(cache=True{hot_opts})
def _steps(s, s_end, geometry_first, m, w, p, rp, noise, eff):
    """The hot loop: steps s .. s_end - 1 of geometry, forces, move and effect updates.
    Stops early at a step that needs a T1 pass (NEED_T1; areas and perimeters current,
    the edge arrays only if the geometry is not fused with the forces) or whose move would
    trip the guard (NEED_GUARD; not moved, F current). With ``geometry_first`` false the
    first step starts at the forces (geometry current after a T1 pass or the upkeep)."""
{_UNPACK}
    hot = w.hot
    nv = pos.shape[0]
    c = dt * mob
    lim2 = (guard / c) ** 2 if c > 0.0 else np.inf
{loop}


@njit(cache=True)
def run_block({args}):
{_UNPACK}
    events, nev, cen, hot = w.events, w.nev, w.cen, w.hot
    cen_prev, disp, counters = trk.cen_prev, trk.disp, trk.counters
    nv = pos.shape[0]
    cap = events.shape[0]
    ncell = area.shape[0]
    hot[0] = 0  # classic steps left (fused serial stepper only); a block starts fused
    c = dt * mob
    s = 0
    geometry_first = True
{sl_start}    while s < nsteps:
        step = step0 + s
        if check_every > 0 and step % check_every == 0 and geometry_first:
            # periodic upkeep at the start of the step: node-switch repair of folded
            # vertices, the cheap invariants, re-wrapping, centroid tracking
            if nev[0] + 2 * ncell + 16 > cap:
                return EVENTS_FULL, s
            lmin = __GEOMETRY__
            if t1_every > 0 and lmin < t1_threshold and step % t1_every == 0:
                {_t1_call(16)}
            # one walk gives the centroids and flags folded vertices; the repair (which
            # changes topology, so the centroids are redone) runs only when one is folded
            _rewrap(m)
            if _centroids_folds(m, w, cen) > 0:
                counters[1] += _repair(m, w, t1_len, step, -8 * step - 5, 4)
                _rewrap(m)
                _centroids(m, w, cen)
            bad = _cheap_invariants(area, box, rtol, t2_area)
            if bad == 3:  # a cell to extrude (T2 on): the driver does it, then this upkeep again
                counters[2] = step
                return T2_NEEDED, s
            if bad != 0:
                counters[2] = step
                counters[3] = bad
                return INVARIANT, s
            _track(cen, cen_prev, disp, box){sl_upkeep}
            geometry_first = False
        s_end = nsteps
        if check_every > 0:
            s_end = min(nsteps, s + check_every - step % check_every)
        status, s = _steps(s, s_end, geometry_first, m, w, p, rp, noise, eff)
        geometry_first = True
        step = step0 + s
        if status == NEED_T1 or status == NEED_T1_STALE:
            # geometry of the touched cells is updated locally; folds made by a T1 are
            # repaired at once (node switch), other folds at the periodic check
            if nev[0] + 2 * ncell + 16 > cap:
                return EVENTS_FULL, s
            if status == NEED_T1_STALE:
                __BURST_GEOMETRY__
            else:
                __COLLECT__
            hot[0] = CLASSIC_AFTER_T1
            {_t1_call(12, collect=False)}{sl_t1}
            geometry_first = False
        elif status == NEED_GUARD:{guarded}
    return OK, nsteps
'''


def get_stepper(method: str, effects, threads: int = 1, two_region: bool = True, slots: bool = True):
    """The compiled ``run_block`` for (method, effect classes, threads > 1 or not);
    ``two_region``, ``slots``: see :func:`stepper_source`."""
    src = stepper_source(method, effects, threads, two_region, slots)
    key = hashlib.sha1(src.encode()).hexdigest()[:16]
    if key in _CACHE:
        return _CACHE[key]
    name = f"epimodel_stepper_{key}"
    path = _cache_dir() / f"{name}.py"
    if not path.exists() or path.read_text() != src:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(src)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    _CACHE[key] = mod
    return mod
