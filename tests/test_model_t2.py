"""T2 extrusion (issue 19): mesh invariants, area bookkeeping, the driver, resume across a T2.

The reference for the bookkeeping is the tiling itself: a T2 moves only the extruded cell's
own corners, so every cell that is not its neighbour keeps its area bit for bit, the
neighbours gain exactly the extruded area (to round-off) and the areas still sum to the box
area; the invariants are checked by :func:`epimodel.check_invariants` (NumPy, independent of
the numba kernels).
"""

import numpy as np
import pytest

import epimodel as em
from epimodel.mesh import T2_EVENT, extrude_cells
from epimodel.simulate import State, advance, t2_area
from epitool.errors import InputError


def _neighbours(m, c):
    return set(int(x) for x in m.he_cell[m.he_twin[m.cell_half_edges(c)]])


def _check_t2(m, c, step=7):
    """Extrude cell ``c`` of ``m``; assert invariants and bookkeeping; return the new mesh."""
    A0, _, ns = (x.copy() for x in em.geometry(m))
    new, keep, ev, refused = extrude_cells(m, [c], step=step)
    assert len(refused) == 0
    em.check_invariants(new)
    assert new.n_cells == m.n_cells - 1
    assert new.n_vertices == m.n_vertices - 2
    assert new.n_half_edges == m.n_half_edges - 6
    np.testing.assert_array_equal(keep, np.delete(np.arange(m.n_cells), c))
    np.testing.assert_array_equal(new.cell_id, np.delete(m.cell_id, c))
    A = em.geometry(new)[0]
    nb = np.array([k in _neighbours(m, c) for k in keep])
    # the non-neighbours are untouched, bit for bit
    np.testing.assert_array_equal(A[~nb], A0[keep][~nb])
    # the extruded area goes to the neighbours, and the tiling still covers the box
    assert abs((A[nb] - A0[keep][nb]).sum() - A0[c]) < 1e-12
    assert abs(A.sum() - m.box.prod()) < 1e-9 * m.box.prod()
    assert (A > 0).all()
    # event: step, kind, the extruded id, the three cells meeting at the new vertex
    assert ev.shape == (1, 6) and ev[0, 0] == step and ev[0, 1] == T2_EVENT
    assert ev[0, 2] == m.cell_id[c]
    assert set(ev[0, 3:]) <= set(m.cell_id[list(_neighbours(m, c))])
    return new, ns[c]


def test_t2_of_every_cell_keeps_invariants_and_area_bookkeeping():
    m = em.voronoi_mesh(60, density=2.0, seed=3, lloyd=1)
    assert (m.he_off != 0).any()  # cells across the periodic boundary are among them
    ns = em.geometry(m)[2]
    crossing = np.flatnonzero(np.bincount(m.he_cell, weights=np.abs(m.he_off).sum(1)) > 0)
    # up to three cells of every side count (4-8: T1 reductions of 1-5 sides), and cells
    # across the periodic boundary
    cells = sorted({int(c) for n in np.unique(ns) for c in np.flatnonzero(ns == n)[:3]}
                   | {int(c) for c in crossing[:4]})
    assert set(ns[cells]) >= {4, 5, 6, 7, 8}
    for c in cells:
        _check_t2(m, c)


def test_t2_of_a_triangle_and_of_an_inverted_cell():
    m = em.voronoi_mesh(80, seed=11, lloyd=2)
    # a triangle: reduce a cell by forced T1s on its shortest edges
    c = 30
    while em.geometry(m)[2][c] > 3:
        hs = m.cell_half_edges(c)
        d = m.edge_vectors()[hs]
        assert em.force_t1(m, hs[int(np.argmin(np.hypot(d[:, 0], d[:, 1])))], 0.06)
    assert em.geometry(m)[2][c] == 3
    _check_t2(m, c)
    # a cell turned inside out (its corners mirrored): area < 0, extruded all the same
    m = em.voronoi_mesh(80, seed=11, lloyd=2)
    c = 20
    v = m.he_origin[m.cell_half_edges(c)]
    m.pos[v, 0] = 2 * m.pos[v, 0].mean() - m.pos[v, 0]
    assert em.geometry(m)[0][c] < 0
    new, keep, ev, refused = extrude_cells(m, [c])
    assert len(refused) == 0 and len(ev) == 1
    em.check_invariants(new)  # every area > 0 again, sum = box area


def test_t2_refused_leaves_the_mesh_unchanged():
    # in a 4-cell torus every cell touches a neighbour across two edges: no T2 possible
    m = em.voronoi_mesh(4, seed=2)
    new, keep, ev, refused = extrude_cells(m, [1])
    assert list(refused) == [1] and len(ev) == 0 and len(keep) == 4
    for k in m.ARRAYS:
        np.testing.assert_array_equal(getattr(new, k), getattr(m, k))
    # below=: a cell at or above the area is not extruded (and not refused)
    m = em.voronoi_mesh(30, seed=2)
    new, keep, ev, refused = extrude_cells(m, [0, 1], below=0.0)
    assert len(ev) == 0 and len(refused) == 0 and new.n_cells == 30


def _jittered(seed=12, amp=0.25):
    """A 60-cell Voronoi tissue with every vertex moved by N(0, amp^2): irregular, small
    and sliver cells next to each other, all areas positive (as in a crushed tissue)."""
    m = em.voronoi_mesh(60, seed=seed, lloyd=0)
    m.pos += amp * np.random.default_rng(seed).standard_normal(m.pos.shape)
    assert (em.geometry(m)[0] > 0).all()
    return m


def test_a_t2_that_crushes_a_neighbour_extrudes_it_in_a_cascade():
    # cell 1's collapse to the mean of its corners turns its small neighbour 13 inside out
    # (the Figure 1a failure at t ~ 2000): alone it is refused, in a cascade both go
    m = _jittered()
    A0 = em.geometry(m)[0].copy()
    _, _, ev, refused = extrude_cells(m, [1], cascade=0)
    assert list(refused) == [1] and len(ev) == 0
    new, keep, ev, refused = extrude_cells(m, [1], step=9)
    assert len(refused) == 0
    np.testing.assert_array_equal(ev[:, 2], m.cell_id[[1, 13]])  # the cell, then the crushed one
    assert (ev[:, 0] == 9).all() and (ev[:, 1] == T2_EVENT).all()
    em.check_invariants(new)
    np.testing.assert_array_equal(keep, np.delete(np.arange(60), [1, 13]))
    assert new.n_vertices == m.n_vertices - 4 and new.n_half_edges == m.n_half_edges - 12
    A = em.geometry(new)[0]
    assert (A > 0).all()
    # bookkeeping over both: cells touching neither keep their areas bit for bit, the
    # neighbours gain the two extruded areas, and the tiling still covers the box
    touched = _neighbours(m, 1) | _neighbours(m, 13)
    nb = np.array([k in touched for k in keep])
    np.testing.assert_array_equal(A[~nb], A0[keep][~nb])
    assert abs((A[nb] - A0[keep][nb]).sum() - A0[[1, 13]].sum()) < 1e-12
    assert abs(A.sum() - m.box.prod()) < 1e-9 * m.box.prod()
    # a T2 that needs no cascade is the same with or without it
    for c in (0, 2, 3):
        r1, r0 = extrude_cells(m, [c]), extrude_cells(m, [c], cascade=0)
        np.testing.assert_array_equal(r1[2], r0[2])
        for k in m.ARRAYS:
            np.testing.assert_array_equal(getattr(r1[0], k), getattr(r0[0], k))
    # limit: a cascade of two is refused with cascade=1 and leaves the mesh unchanged
    new, keep, ev, refused = extrude_cells(m, [1], cascade=1)
    assert list(refused) == [1] and len(ev) == 0
    for k in m.ARRAYS:
        np.testing.assert_array_equal(getattr(new, k), getattr(m, k))


def test_the_third_flip_order_extrudes_a_cell_the_first_two_cannot():
    # a 4-gon of a jittered tissue: flipping its shortest edge, or the edge of its neighbour
    # with the most sides, leaves a three-sided cell beside the final triangle (the
    # Figure 1a seed 3 failure at t = 809); "grow_few" flips first the edge whose end cells
    # have the fewest sides, and the T2 goes through alone (no cascade)
    from epimodel.mesh import _T2Work

    m = _jittered(seed=39, amp=0.15)
    assert em.geometry(m)[2][21] == 4
    assert _T2Work.ORDERS == ("shortest", "most_sides", "grow_few")
    for order, ok in (("shortest", False), ("most_sides", False), ("grow_few", True)):
        assert (_T2Work(m).extrude(21, order) is not None) == ok, order
    _check_t2(m, 21)  # one event, invariants, area bookkeeping
    new, keep, ev, refused = extrude_cells(m, [21], cascade=0)
    assert len(ev) == 1 and len(refused) == 0


def test_t2_area_default_and_validation():
    assert t2_area(em.Scene.from_dict({})) == 0.0
    assert t2_area(em.Scene.from_dict({"effects": {"division": {}}})) == 0.05
    assert t2_area(em.Scene.from_dict({"mechanics": {"t2_area": 0.0}, "effects": {"division": {}}})) == 0.0
    assert t2_area(em.Scene.from_dict({"mechanics": {"t2_area": 0.2}})) == 0.2
    with pytest.raises(InputError, match="t2_area"):
        t2_area(em.Scene.from_dict({"mechanics": {"t2_area": -1.0}}))


def _squeezed(t2):
    """A 64-cell tissue in which cell 10 is squeezed to zero area (preferred area 1e-4, no
    preferred perimeter, neighbours under negative line tension): without T2 the run stops
    at step 300 (tests/test_model_run.py); with T2 the cell is extruded."""
    sc = em.Scene.from_dict({"tissue": {"cells": 64, "initial": "hexagonal", "noise": 0.05},
                             "mechanics": {"p0": 3.9, "t2_area": t2},
                             "run": {"steps": 4000, "dt": 0.005}})
    st = State(sc)
    st.A0[10], st.P0[10], st.K[10], st.G[10] = 1e-4, 0.0, 6.0, 1.0
    return sc, st


def test_a_squeezed_cell_is_extruded_and_the_run_goes_on():
    sc, st = _squeezed(0.01)
    box = st.mesh.box.prod()
    ev = advance(st, sc, 4000)
    t2 = ev[ev[:, 1] == T2_EVENT]
    assert len(t2) == 1 and t2[0, 2] == 10
    assert t2[0, 0] % sc.topology.check_every == 0  # at an upkeep
    assert st.t2[0] == 1 and st.mesh.n_cells == 63 and 10 not in st.mesh.cell_id
    assert st.step == 4000
    em.check_invariants(st.mesh)
    A = em.geometry(st.mesh)[0]
    assert abs(A.sum() - box) < 1e-9 * box
    # the per-cell state followed the mesh: cell 10's squeezing parameters are gone
    assert st.A0.shape == (63,) and (st.A0 == 1.0).all() and (st.P0 == sc.P0).all()
    # off: the same tissue stops with the crushed-cell error naming the switch
    sc, st = _squeezed(0.0)
    with pytest.raises(em.SimulationError, match=r"cell id 10 has area .*mechanics.t2_area"):
        advance(st, sc, 4000)


def _t2_scene(**run):
    # motility + division on the Figure 1 stepper (Heun), crowded from density 2.5 with a
    # high T2 threshold so that T2s happen all along a short run
    return em.Scene.from_toml("sample_data/scenes/fig1_a_division.toml", overrides=[
        "tissue.cells=64", "tissue.density=2.5", "mechanics.t2_area=0.3",
        "effects.division.r=2e-3", "effects.division.c_th=2", "effects.division.A_th=0.3",
        "record.every=50", "record.chunk=2", "record.polygons=false",
        *(f"run.{k}={v}" for k, v in run.items())])


def test_resume_across_a_t2_is_bit_identical(tmp_path):
    sc = _t2_scene(steps=1000)
    full = em.simulate(sc, out=tmp_path / "full")
    ev = full.events
    t2 = ev[ev.kind == "t2"]
    assert (t2.step > 550).any() and (t2.step <= 550).any(), t2  # T2s on both sides of 550
    assert full.frames.n_t2.sum() == len(t2)
    em.simulate(sc, out=tmp_path / "part", stop_after=520)  # checkpoint at step 550 (chunk end)
    with np.load(tmp_path / "part" / "checkpoint.npz") as z:
        assert int(z["step"]) == 550
    res = em.simulate(None, out=tmp_path / "part", resume=True)
    np.testing.assert_array_equal(full.cells.to_numpy(), res.cells.to_numpy())
    np.testing.assert_array_equal(full.frames.to_numpy(), res.frames.to_numpy())
    assert full.events.equals(res.events)
    with np.load(tmp_path / "full" / "checkpoint.npz") as z1, np.load(tmp_path / "part" / "checkpoint.npz") as z2:
        assert sorted(z1.files) == sorted(z2.files)
        for k in z1.files:
            np.testing.assert_array_equal(z1[k], z2[k])
