"""check_invariants computes cell areas with its own NumPy walk (model/mesh.py does not import
the kernels): those areas against the geometry kernel and the per-cell shoelace loop."""

import numpy as np
import pytest

import epimodel as em
from epimodel.mechanics import geometry
from epimodel.mesh import _walk_areas, polygon_areas


@pytest.mark.parametrize("build", [
    lambda: em.voronoi_mesh(300, seed=3, lloyd=0),
    lambda: em.voronoi_mesh(200, density=0.7, aspect=2.0, seed=5),
    lambda: em.hexagonal_mesh(120, noise=0.3, seed=1),
])
def test_walk_areas_match_the_kernel_and_the_shoelace_loop(build):
    m = build()
    sides = np.bincount(m.he_cell, minlength=m.n_cells)
    a = _walk_areas(m, sides)
    kernel = geometry(m)[0]
    loop = polygon_areas(m)
    np.testing.assert_allclose(a, kernel, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a, loop, rtol=0, atol=1e-12)
    assert a.sum() == pytest.approx(m.box[0] * m.box[1], rel=1e-12)
    info = em.check_invariants(m)
    assert info["min_area"] == pytest.approx(a.min(), abs=0)
    assert info["area_sum"] == pytest.approx(a.sum(), abs=0)


def test_a_mirrored_tissue_has_negated_areas_and_fails_the_check():
    # mirroring x (positions and image offsets) turns every counter-clockwise outline
    # clockwise: each signed area changes sign exactly, and the positivity check must fire
    m = em.voronoi_mesh(150, seed=2)
    sides = np.bincount(m.he_cell, minlength=m.n_cells)
    a = _walk_areas(m, sides)
    m.pos[:, 0] *= -1.0
    m.he_off[:, 0] *= -1
    np.testing.assert_allclose(_walk_areas(m, sides), -a, rtol=0, atol=1e-12)
    with pytest.raises(em.InvariantError, match="non-positive area"):
        em.check_invariants(m)


# ---- behaviour of every stepper kind (issue 21.3) ------------------------------------------
# The generated stepper differs by integration method, thread count (two-region threaded
# Euler loop, classic threaded kernels for Heun and for effects without per-cell hooks) and
# effect set (per-cell effect forces added in the fused walks, or whole-array kernels).
# Every kind keeps the invariants and the area sum, passive relaxation never raises the
# energy, and two threads give the one-thread trajectory to rounding (the documented
# tolerance: the force sums differ in order only) and the same result on every repeat.

from epimodel.simulate import State, advance  # noqa: E402

EFFECT_SETS = {
    "none": {},
    "motility": {"motility": {"v0": 0.3, "Dr": 0.5}},
    "mcfl1+motility_mcfl1": {"mcfl1": {"Ahat": 1.5}, "motility_mcfl1": {"v0": 0.3}},
}
KINDS = [("euler", "none"), ("heun", "none"), ("euler", "motility"), ("heun", "motility"),
         ("euler", "mcfl1+motility_mcfl1")]


def _kind_scene(method, effects, threads, t1=True):
    d = {"tissue": {"cells": 100, "lloyd": 2}, "mechanics": {"p0": 3.8},
         "topology": {"check_every": 25} | ({} if t1 else {"t1_every": 0}),
         "run": {"dt": 0.01, "seed": 7, "method": method, "threads": threads}}
    if EFFECT_SETS[effects]:
        d["effects"] = EFFECT_SETS[effects]
    return em.Scene.from_dict(d)


def _run(sc, steps=200, blocks=4):
    st = State(sc)
    for _ in range(blocks):
        advance(st, sc, steps // blocks)
        info = em.check_invariants(st.mesh)
        assert info["min_area"] > 0
        assert info["area_sum"] == pytest.approx(st.mesh.box.prod(), rel=1e-9)
    return st


@pytest.mark.parametrize("method,effects", KINDS)
def test_every_stepper_kind_keeps_invariants_and_threads_agree(method, effects):
    one = _run(_kind_scene(method, effects, 1))
    two = _run(_kind_scene(method, effects, 2))
    again = _run(_kind_scene(method, effects, 2))
    np.testing.assert_array_equal(two.mesh.pos, again.mesh.pos)     # reproducible
    np.testing.assert_array_equal(two.counters, again.counters)
    # same topology history, positions equal to rounding (vertices wrapped alike)
    np.testing.assert_array_equal(one.counters[:2], two.counters[:2])
    assert one.counters[0] > 0
    np.testing.assert_allclose(two.mesh.pos, one.mesh.pos, rtol=0, atol=1e-9)
    for k in one.fields:
        np.testing.assert_allclose(two.fields[k], one.fields[k], rtol=0, atol=1e-9)


@pytest.mark.parametrize("method,threads", [("euler", 1), ("euler", 2), ("heun", 1), ("heun", 2)])
def test_passive_relaxation_never_raises_the_energy(method, threads):
    sc = _kind_scene(method, "none", threads, t1=False)
    st = State(sc)
    e = [em.energy(st.mesh, st.K, st.A0, st.G, st.P0)]
    for _ in range(10):
        advance(st, sc, 20)
        e.append(em.energy(st.mesh, st.K, st.A0, st.G, st.P0))
    assert (np.diff(e) <= 1e-12 * e[0]).all() and e[-1] < e[0]


# ---- the serial stepper's slot table (issue 21.3) -----------------------------------------
# The serial hot loop walks a flat table of each cell's vertex cycle instead of following
# he_next; its forces, areas and perimeters must equal the half-edge walk's bit for bit,
# also for cells that take the fallback walk (more than SLOT sides: forced here by a zero
# count), and its burst variant must write the same edge arrays and T1 candidates as
# _geometry_short.

from epimodel import kernels as _k  # noqa: E402
from epimodel.mechanics import mesh_arrays  # noqa: E402
from epimodel.stepper import get_stepper  # noqa: E402


def _relaxed(effects="none", n=200, steps=150):
    sc = _kind_scene("euler", effects, 1)
    sc = sc.with_overrides(f"tissue.cells={n}")
    st = State(sc)
    advance(st, sc, steps)
    return st, sc


@pytest.mark.parametrize("fallback", [False, True])
def test_slot_walk_equals_the_half_edge_walk_bit_for_bit(fallback):
    st, _ = _relaxed()
    m, w = mesh_arrays(st.mesh), st.ws.arrays()
    p = _k.CellParams(st.K, st.A0, st.G, st.P0)
    lmin0 = _k._geometry_forces(m, w, p)
    F0, A0, P0, n0 = w.F.copy(), w.area.copy(), w.perim.copy(), w.nsides.copy()
    _k._build_slots(m, w)
    assert (w.scnt == n0).all()
    if fallback:
        w.scnt[::3] = 0
    w.F[:] = np.nan
    lmin1 = _k._gf_slots(m, w, p)
    assert lmin1 == lmin0
    np.testing.assert_array_equal(w.F, F0)
    np.testing.assert_array_equal(w.area, A0)
    np.testing.assert_array_equal(w.perim, P0)
    # the burst variant: edge arrays and T1 candidates as _geometry_short
    thr = float(np.sort(w.perim / w.nsides)[5]) * 0.5   # a threshold some edges are below
    _k._geometry_short(m, w, thr)
    d0, e0, short0 = w.dvec.copy(), w.elen.copy(), w.short[: w.nshort[0]].copy()
    assert len(short0) > 0
    w.dvec[:] = np.nan
    w.elen[:] = np.nan
    _k._gf_slots_edges(m, w, p, thr)
    np.testing.assert_array_equal(w.dvec, d0)
    np.testing.assert_array_equal(w.elen, e0)
    np.testing.assert_array_equal(w.short[: w.nshort[0]], short0)
    np.testing.assert_array_equal(w.F, F0)


@pytest.mark.parametrize("effects", ["none", "motility"])
def test_slot_stepper_equals_the_previous_serial_stepper(effects):
    """Without T1s bit for bit; with T1s (bursts sum forces in cell order where the
    previous stepper used half-edge order) the same topology history and positions to
    rounding, over several blocks (slots rebuilt at each block, upkeep and T1 pass)."""
    sc = _kind_scene("euler", effects, 1)
    effs = list(sc.effects.values())
    new, old = get_stepper("euler", effs, 1), get_stepper("euler", effs, 1, slots=False)
    a, b = State(sc), State(sc)
    for _ in range(4):
        advance(a, sc, 60, new)
        advance(b, sc, 60, old)
    assert a.counters[0] > 0
    np.testing.assert_array_equal(a.counters, b.counters)
    np.testing.assert_allclose(a.mesh.pos, b.mesh.pos, rtol=0, atol=1e-9)
    sc0 = sc.with_overrides("topology.t1_every=0")
    a, b = State(sc0), State(sc0)
    advance(a, sc0, 150, new)
    advance(b, sc0, 150, old)
    np.testing.assert_array_equal(a.mesh.pos, b.mesh.pos)
    for k in a.fields:
        np.testing.assert_array_equal(a.fields[k], b.fields[k])
