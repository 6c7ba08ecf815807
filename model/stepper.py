"""Generate the block stepper specialised to one integration method and effect set.

The stepper source is generated from the effect list (one call per listed effect, nothing
for absent ones, no run-time branches on effects), written to a cache folder
(``$EPIMODEL_CACHE`` or ``~/.cache/epimodel``) under a name derived from its hash and
imported, so numba's ``cache=True`` keeps the compiled code between processes.

One call ``run_block(...)`` advances up to ``nsteps`` steps. Per step, in order:

1. geometry (areas, perimeters, edge vectors and lengths);
2. every ``t1_every`` steps: a T1 pass (geometry of the four cells of each T1 updated
   locally; a vertex folded by a new edge is repaired at once by a node switch);
3. every ``check_every`` steps: node-switch repair of all folded vertices, the cheap invariants
   (all areas > 0 and finite, sum of areas = box area to ``rtol``), re-wrapping of vertex
   positions into the box, and the centroid tracking of the unwrapped displacement;
4. forces: vertex model plus each effect's force;
5. step-size guard: if any vertex would move more than ``guard`` (a length), stop before
   moving (status GUARD; the driver reports a safe dt);
6. move (Euler: ``r += dt F / zeta``; Heun: predictor-corrector on the deterministic
   forces, effect state held fixed within the step);
7. each effect's state update (stochastic parts Euler-Maruyama, with the pre-drawn
   normals of this step).

Returns ``(status, steps_done)``; state arrays are modified in place.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from pathlib import Path

_CACHE: dict = {}

_FIXED = ("pos, box, he_origin, he_twin, he_next, he_cell, he_off, cell_he, vert_he, cell_id, "
          "K, A0, G, P0, mob, dt, step0, nsteps, noise, "
          "area, perim, nsides, dvec, elen, ka, gp, F, F2, pos0, stamp, events, nev, "
          "t1_threshold, t1_len, t1_every, check_every, rtol, guard, cen, cen_prev, disp, counters, "
          "cell_lmin, short, nshort, max_sub")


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


# step-size guard of the threaded Euler and the Heun steppers: stop before moving when a
# vertex would move more than ``guard``
_GUARD_BLOCK = """
        m2 = 0.0
        for v in range(nv):
            f2 = F[v, 0] * F[v, 0] + F[v, 1] * F[v, 1]
            if f2 > m2:
                m2 = f2
        if not (m2 * (dt * mob) ** 2 <= guard * guard):
            counters[2] = step
            return GUARD, s
        c = dt * mob"""


def stepper_source(method: str, effects, threads: int = 1) -> str:
    imports, eargs, eforce, eupdate = [], [], [], []
    k0 = 0
    for i, eff in enumerate(effects):
        names = [f"e{i}_{f}" for f in eff.fields] + [f"e{i}_{p}" for p in eff.param_names()]
        eargs.extend(names)
        if eff.force:
            imports.append(f"from {eff.module} import {eff.force} as _e{i}_force")
            eforce.append(f"    _e{i}_force(F, pos, he_origin, he_next, he_cell, cell_he, dvec, elen, area, perim, "
                          f"{', '.join(names)})")
        if eff.update:
            imports.append(f"from {eff.module} import {eff.update} as _e{i}_update")
            eupdate.append(f"        _e{i}_update(dt, noise[s], {k0}, area, perim, A0, P0, {', '.join(names)})")
        k0 += eff.noise
    extra = (", " + ", ".join(eargs)) if eargs else ""
    force_body = "\n".join(eforce) or "    pass"
    update_body = "\n".join(eupdate)
    if method == "euler" and threads == 1:
        # guard fused into the move (one pass over F); when it trips the move is undone and
        # either the step is split into up to max_sub mechanical sub-steps (forces
        # re-evaluated, no T1 pass and no extra random numbers inside the step) or the run
        # stops with GUARD (the state is then only needed for the error message)
        move = f"""
        c = dt * mob
        m2 = 0.0
        for v in range(nv):
            fx = F[v, 0]
            fy = F[v, 1]
            f2 = fx * fx + fy * fy
            if f2 > m2:
                m2 = f2
            pos[v, 0] += c * fx
            pos[v, 1] += c * fy
        if not (m2 * c * c <= guard * guard):
            for v in range(nv):
                pos[v, 0] -= c * F[v, 0]
                pos[v, 1] -= c * F[v, 1]
            nsub = int(np.ceil(np.sqrt(m2) * c / guard))
            if max_sub < 2 or not (nsub <= max_sub):
                counters[2] = step
                return GUARD, s
            cs = c / nsub
            for k in range(nsub):
                if k > 0:
                    __GEOMETRY__
                    _forces(pos, he_origin, he_next, he_twin, he_cell, cell_he, vert_he, dvec, elen, area, perim, K, A0, G, P0, ka, gp, F{extra})
                    m2 = 0.0
                    for v in range(nv):
                        f2 = F[v, 0] * F[v, 0] + F[v, 1] * F[v, 1]
                        if f2 > m2:
                            m2 = f2
                    if not (m2 * cs * cs <= guard * guard):
                        counters[2] = step
                        return GUARD, s
                for v in range(nv):
                    pos[v, 0] += cs * F[v, 0]
                    pos[v, 1] += cs * F[v, 1]
            counters[4] += 1"""
    elif method == "euler":
        move = _GUARD_BLOCK + """
        __EULER_MOVE__"""
    elif method == "heun":
        move = _GUARD_BLOCK + """
        for v in range(nv):
            pos0[v, 0] = pos[v, 0]
            pos0[v, 1] = pos[v, 1]
            F2[v, 0] = F[v, 0]
            F2[v, 1] = F[v, 1]
            pos[v, 0] += c * F[v, 0]
            pos[v, 1] += c * F[v, 1]
        __GEOMETRY__
        _forces(pos, he_origin, he_next, he_twin, he_cell, cell_he, vert_he, dvec, elen, area, perim, K, A0, G, P0, ka, gp, F__EXTRA__)
        h = 0.5 * c
        for v in range(nv):
            pos[v, 0] = pos0[v, 0] + h * (F[v, 0] + F2[v, 0])
            pos[v, 1] = pos0[v, 1] + h * (F[v, 1] + F2[v, 1])""".replace("__EXTRA__", extra)
    else:
        raise ValueError(f"unknown integration method {method!r}")
    if threads > 1:
        geometry = ("_geometry_par(pos, he_origin, he_next, he_off, cell_he, box, area, perim, "
                    "nsides, dvec, elen, cell_lmin)")
        vmforces = ("_vm_forces_par(he_origin, he_next, he_twin, he_cell, vert_he, dvec, elen, "
                    "area, perim, K, A0, G, P0, ka, gp, F)")
        euler = "_euler_move_par(pos, F, c)"
    else:
        geometry = ("_geometry(pos, he_origin, he_next, he_off, cell_he, box, area, perim, "
                    "nsides, dvec, elen)")
        vmforces = "_vm_forces(he_origin, he_next, he_cell, dvec, elen, area, perim, K, A0, G, P0, ka, gp, F)"
        euler = """for v in range(nv):
            pos[v, 0] += c * F[v, 0]
            pos[v, 1] += c * F[v, 1]"""
    if threads > 1:
        geometry_short = (geometry + "\n        _collect_short(elen, t1_threshold, short, nshort)"
                          "\n        lmin = cell_lmin.min()")
        geometry_short = geometry_short.replace("_geometry_par(", "_geometry_par(", 1)
    else:
        geometry_short = ("_geometry_short(pos, he_origin, he_next, he_off, cell_he, box, area, "
                          "perim, nsides, dvec, elen, t1_threshold, short, nshort)")
    move = move.replace("__GEOMETRY__", geometry).replace("__EULER_MOVE__", euler)
    return (_template(method, imports, extra, force_body, move, update_body, threads, effects)
            .replace("__GEOMETRY_SHORT__", geometry_short)
            .replace("__GEOMETRY__", geometry).replace("__VMFORCES__", vmforces))


def _template(method, imports, extra, force_body, move, update_body, threads, effects):
    return f'''# generated by epimodel.stepper -- do not edit (threads: {'many' if threads > 1 else 'one'})
# dependency sources: {_dependency_hash(effects)} (numba's cache does not track callees)
import numpy as np
from numba import njit
from epimodel.kernels import (_geometry, _geometry_short, _collect_short, _vm_forces,
                              _geometry_par, _vm_forces_par,
                              _euler_move_par, _t1_pass, _node_switch_pass, _rewrap,
                              _centroids, _track, _cheap_invariants, _repair, OK, GUARD, INVARIANT,
                              EVENTS_FULL)
{chr(10).join(imports)}


@njit(cache=True)
def _forces(pos, he_origin, he_next, he_twin, he_cell, cell_he, vert_he, dvec, elen, area, perim, K, A0, G, P0, ka, gp, F{extra}):
    __VMFORCES__
{force_body}


@njit(cache=True)
def run_block({_FIXED}{extra}):
    nv = pos.shape[0]
    cap = events.shape[0]
    ncell = area.shape[0]
    for s in range(nsteps):
        step = step0 + s
        if nev[0] + 2 * ncell + 16 > cap:
            return EVENTS_FULL, s
        lmin = __GEOMETRY_SHORT__
        if t1_every > 0 and lmin < t1_threshold and step % t1_every == 0:
            # geometry of the touched cells is updated locally; folds made by a T1 are
            # repaired at once (node switch), other folds at the periodic check
            _t1_pass(t1_threshold, t1_len, step, pos, box, he_origin, he_twin, he_next, he_cell,
                     he_off, cell_he, vert_he, area, perim, nsides, dvec, elen, stamp, step,
                     cell_id, events, nev, counters, short, nshort)
        if check_every > 0 and step % check_every == 0:
            counters[1] += _repair(t1_len, step, pos, box, he_origin, he_twin, he_next, he_cell,
                                   he_off, cell_he, vert_he, area, perim, nsides, dvec, elen,
                                   stamp, -8 * step - 5, cell_id, events, nev, 4)
            bad = _cheap_invariants(area, box, rtol)
            if bad != 0:
                counters[2] = step
                counters[3] = bad
                return INVARIANT, s
            _rewrap(pos, box, he_next, he_twin, he_off, vert_he)
            _centroids(pos, he_origin, he_next, cell_he, dvec, area, box, cen)
            _track(cen, cen_prev, disp, box)
        _forces(pos, he_origin, he_next, he_twin, he_cell, cell_he, vert_he, dvec, elen, area, perim, K, A0, G, P0, ka, gp, F{extra})
{move}
{update_body}
    return OK, nsteps
'''


def get_stepper(method: str, effects, threads: int = 1):
    """The compiled ``run_block`` for (method, effect classes, threads > 1 or not)."""
    src = stepper_source(method, effects, threads)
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
