"""epimodel mesh, geometry, forces, T1 and node switch against NumPy twins and analytics."""

import numpy as np
import pytest

import epimodel as em
from epimodel import kernels as K_
from epimodel.mechanics import Workspace, geometry, mesh_arrays
from epimodel.observables import cell_observables

from epimodel._reference import kernels as nm

PARAMS = dict(K=1.2, A0=1.0, G=0.38, P0=3.9)


def _random_params(m, seed=0):
    r = np.random.default_rng(seed)
    C = m.n_cells
    return r.uniform(0.5, 2, C), r.uniform(0.7, 1.3, C), r.uniform(0.1, 0.6, C), r.uniform(3.0, 4.4, C)


@pytest.mark.parametrize("n,aspect,lloyd", [(6, 1.0, 0), (40, 3.0, 1), (57, 0.4, 0), (200, 1.0, 2)])
def test_voronoi_invariants(n, aspect, lloyd):
    m = em.voronoi_mesh(n, density=2.0, aspect=aspect, seed=n, lloyd=lloyd)
    s = em.check_invariants(m)
    assert s["V"] - s["E"] + s["F"] == 0
    assert s["F"] == n and s["V"] == 2 * n
    assert np.isclose(m.box[0] / m.box[1], aspect) and np.isclose(m.box.prod(), n / 2.0)


@pytest.mark.parametrize("n,aspect", [(16, 1.0), (100, 1.0), (400, 2.0), (24, 0.5)])
def test_hexagonal_regular_shape_index(n, aspect):
    m = em.hexagonal_mesh(n, aspect=aspect)
    em.check_invariants(m)
    A, P, ns = em.geometry(m)
    assert (ns == 6).all()
    np.testing.assert_allclose(A, 1.0, rtol=1e-12)
    q = P / np.sqrt(A)
    # regular hexagon: q = sqrt(8 sqrt(3)) = 3.7224
    np.testing.assert_allclose(q, np.sqrt(8 * np.sqrt(3)), rtol=1e-12)
    assert round(float(q[0]), 4) == 3.7224


def test_too_narrow_box_is_an_input_error():
    with pytest.raises(em.mesh.InputError, match="too narrow"):
        em.voronoi_mesh(10, aspect=8.0, seed=1)


def test_hexagonal_odd_cell_count_is_an_input_error():
    with pytest.raises(em.mesh.InputError, match="even cell count"):
        em.hexagonal_mesh(7)


def test_geometry_and_energy_match_naive():
    m = em.voronoi_mesh(40, seed=5)
    assert (m.he_off != 0).any(), "the test mesh must have edges across the boundary"
    A, P, _ = em.geometry(m)
    An, Pn = nm.areas_perimeters(m)
    np.testing.assert_allclose(A, An, rtol=1e-12)
    np.testing.assert_allclose(P, Pn, rtol=1e-12)
    p = _random_params(m)
    assert em.energy(m, *p) == pytest.approx(nm.energy(m, *p), rel=1e-12)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_forces_match_naive_and_finite_differences(seed):
    m = em.voronoi_mesh(30, seed=seed)
    # move every vertex to a random periodic image: geometry must not change
    r = np.random.default_rng(seed)
    for v in range(m.n_vertices):
        s = r.integers(-1, 2, 2)
        K_._shift_vertex(mesh_arrays(m), v, s[0], s[1])
    em.check_invariants(m)
    assert (m.he_off != 0).sum() > 10
    p = _random_params(m, seed)
    F = em.forces(m, *p)
    np.testing.assert_allclose(F, nm.forces(m, *p), rtol=0, atol=1e-12 * np.abs(F).max())
    h = 1e-6
    fd = np.zeros_like(F)
    for v in range(m.n_vertices):
        for d in range(2):
            m2 = m.copy()
            m2.pos[v, d] += h
            ep = nm.energy(m2, *p)
            m2.pos[v, d] -= 2 * h
            fd[v, d] = -(ep - nm.energy(m2, *p)) / (2 * h)
    err = np.abs(F - fd).max() / np.abs(F).max()
    assert err < 1e-7, err


def test_motility_force_matches_naive():
    m = em.voronoi_mesh(25, seed=4)
    theta = np.random.default_rng(0).uniform(0, 2 * np.pi, m.n_cells)
    ws = Workspace(m)
    em.geometry(m, ws)
    F = np.zeros((m.n_vertices, 2))
    em.effects._motility_force(F, m.pos, m.he_origin, m.he_next, m.he_cell, m.cell_he, ws.dvec,
                               ws.elen, ws.area, ws.perim, theta, 0.7, 0.5)
    np.testing.assert_allclose(F, nm.motility_forces(m, theta, 0.7), atol=1e-14)


def test_cell_observables_match_naive():
    m = em.voronoi_mesh(30, seed=8)
    p = _random_params(m, 3)
    ws = Workspace(m)
    em.geometry(m, ws)
    obs = cell_observables(m, ws, *p)
    cen = nm.centroids(m)
    d = obs["centroid"] - cen
    d -= np.round(d / m.box) * m.box
    assert np.abs(d).max() < 1e-12
    np.testing.assert_allclose(obs["asphericity"], nm.shape_tensor_asphericity(m), atol=1e-12)
    np.testing.assert_allclose(obs["sigma"].reshape(-1, 2, 2), nm.force_moment(m, *p), atol=1e-12)
    # Euler's theorem: -tr(Sigma)/(2A) = K (A - A0) + G P (P - P0) / (2A)
    A, P = ws.area, ws.perim
    Kc, A0, G, P0 = p
    np.testing.assert_allclose(obs["pressure"], Kc * (A - A0) + G * P * (P - P0) / (2 * A), rtol=1e-10)
    # regular hexagon: asphericity 0
    h = em.hexagonal_mesh(16)
    wsh = Workspace(h)
    em.geometry(h, wsh)
    o = cell_observables(h, wsh, *[np.full(16, v) for v in (1.2, 1.0, 0.38, 3.9)])
    assert np.abs(o["asphericity"]).max() < 1e-12


def _edge_of(m, h):
    d = m.edge_vectors()[h]
    return d, np.linalg.norm(d)


def _neighbours(m):
    """Set of frozenset({id_i, id_j}) of adjacent cells."""
    return {frozenset((int(m.cell_id[m.he_cell[h]]), int(m.cell_id[m.he_cell[m.he_twin[h]]])))
            for h in range(m.n_half_edges)}


def test_t1_single_geometry_and_topology():
    m = em.voronoi_mesh(60, seed=11, lloyd=2)
    # pick an edge across the periodic boundary
    h = int(np.flatnonzero((m.he_off != 0).any(1))[0])
    d_old, l_old = _edge_of(m, h)
    A_before = np.sort(em.geometry(m)[0])
    ws = Workspace(m)
    em.geometry(m, ws)
    c1, c2 = m.he_cell[h], m.he_cell[m.he_twin[h]]
    c3 = m.he_cell[m.he_twin[K_._prev(mesh_arrays(m), h)]]
    c4 = m.he_cell[m.he_twin[m.he_next[h]]]
    ns = ws.nsides.copy()
    before = _neighbours(m)
    assert em.force_t1(m, h, 0.3)
    em.check_invariants(m)
    d_new, l_new = _edge_of(m, h)
    assert l_new == pytest.approx(0.3, rel=1e-12)
    assert abs(np.dot(d_new, d_old)) < 1e-12 * l_old
    ns2 = em.geometry(m)[2]
    assert ns2[c1] == ns[c1] - 1 and ns2[c2] == ns[c2] - 1
    assert ns2[c3] == ns[c3] + 1 and ns2[c4] == ns[c4] + 1
    after = _neighbours(m)
    ids = m.cell_id
    assert before - after == {frozenset((int(ids[c1]), int(ids[c2])))}
    assert after - before == {frozenset((int(ids[c3]), int(ids[c4])))}
    assert np.sum(em.geometry(m)[0]) == pytest.approx(A_before.sum(), rel=1e-12)
    # the reverse T1 restores the neighbour relations
    assert em.force_t1(m, h, l_old)
    em.check_invariants(m)
    assert _neighbours(m) == before


def test_t1_never_makes_two_sided_cells():
    m = em.voronoi_mesh(80, seed=2)
    for _ in range(10):
        ns = em.geometry(m)[2]
        c = int(np.argmin(ns))
        if ns[c] == 3:
            break
        hs = m.cell_half_edges(c)
        assert any(em.force_t1(m, h, 0.1) for h in hs)
        em.check_invariants(m)
    ns = em.geometry(m)[2]
    c = int(np.argmin(ns))
    assert ns[c] == 3
    snapshot = m.copy()
    for h in m.cell_half_edges(c):
        assert not em.force_t1(m, h, 0.1)
        assert not em.force_t1(m, m.he_twin[h], 0.1)
    for k in em.Mesh.ARRAYS:
        np.testing.assert_array_equal(getattr(m, k), getattr(snapshot, k))
    em.check_invariants(m)


def test_t1_pass_threshold_one_per_cell_and_invariants():
    m = em.voronoi_mesh(300, seed=3)  # raw Voronoi: many short edges
    L = np.linalg.norm(m.edge_vectors(), axis=1)
    thr = 0.08
    n_short = int((L < thr).sum() // 2)
    assert n_short > 10
    total = 0
    for it in range(20):
        ev = em.t1_transitions(m, thr, 0.12, step=it)
        em.check_invariants(m)
        cells = ev[:, 2:].ravel()
        assert len(np.unique(cells)) == len(cells)  # at most one T1 per cell per pass
        total += len(ev)
        if len(ev) == 0:
            break
    L = np.linalg.norm(m.edge_vectors(), axis=1)
    # every remaining short edge is blocked by a triangle (a T1 would make a 2-sided cell)
    A, P, ns = em.geometry(m)
    for h in np.flatnonzero(L < thr):
        assert min(ns[m.he_cell[h]], ns[m.he_cell[m.he_twin[h]]]) <= 3
    assert total >= n_short * 0.8


def test_tiny_edge_1e_12():
    m = em.hexagonal_mesh(36, noise=0.05, seed=1)
    h = 7
    a, b = m.he_origin[h], m.he_origin[m.he_twin[h]]
    d, _ = _edge_of(m, h)
    # shrink the edge to 1e-12 symmetrically
    mid = m.pos[a] + 0.5 * d
    u = d / np.linalg.norm(d)
    m.pos[a] = mid - 0.5e-12 * u
    m.pos[b] = mid + 0.5e-12 * u - m.he_off[h] * m.box
    em.check_invariants(m)
    assert _edge_of(m, h)[1] == pytest.approx(1e-12, rel=1e-3)
    F = em.forces(m, **PARAMS)
    assert np.isfinite(F).all()
    np.testing.assert_allclose(F, nm.forces(m, 1.2, 1.0, 0.38, 3.9), atol=1e-9)
    ev = em.t1_transitions(m, 0.04, 0.06)
    assert len(ev) == 1
    em.check_invariants(m)
    assert _edge_of(m, h)[1] == pytest.approx(0.06, rel=1e-9)
    assert len(em.folded_vertices(m)) == 0


def test_exactly_zero_edge_takes_fallback_direction():
    m = em.hexagonal_mesh(36)
    h = 3
    a, b = m.he_origin[h], m.he_origin[m.he_twin[h]]
    m.pos[b] = m.pos[a] - m.he_off[h] * m.box
    assert _edge_of(m, h)[1] == 0.0
    F = em.forces(m, **PARAMS)
    assert np.isfinite(F).all()
    assert len(em.t1_transitions(m, 0.04, 0.06)) == 1
    em.check_invariants(m)
    assert len(em.folded_vertices(m)) == 0


def test_t1_cascade_around_one_vertex():
    m = em.hexagonal_mesh(64, noise=0.02, seed=4)
    v = 10
    # pull the three neighbours of v close to it: three short edges at one vertex
    h0 = m.vert_he[v]
    hs = [h0, m.he_next[m.he_twin[h0]]]
    hs.append(m.he_next[m.he_twin[hs[1]]])
    for h in hs:
        w = m.he_origin[m.he_twin[h]]
        d, ln = _edge_of(m, h)
        m.pos[w] -= d * (1 - 0.01 / ln)
    em.check_invariants(m)
    L = np.linalg.norm(m.edge_vectors(), axis=1)
    assert (L[hs] < 0.02).all()
    n_ev = []
    for it in range(6):
        ev = em.t1_transitions(m, 0.04, 0.06, step=it)
        em.check_invariants(m)
        assert len(em.folded_vertices(m)) == 0
        assert ((ev[:, 1] == 1).sum() <= 1)
        n_ev.append(len(ev))
        if len(ev) == 0:
            break
    # all three share cells, so one T1 per pass: a cascade over several passes
    assert sum(n_ev) >= 2


def test_node_switch_repairs_overlap():
    m = em.hexagonal_mesh(36, noise=0.03, seed=6)
    h = 5
    a, b = m.he_origin[h], m.he_origin[m.he_twin[h]]
    d, _ = _edge_of(m, h)
    # swap the two endpoints: both vertices fold, two cells overlap
    pa = m.pos[a].copy()
    m.pos[a] = m.pos[b] + m.he_off[h] * m.box
    m.pos[b] = pa - m.he_off[h] * m.box
    folded = set(em.folded_vertices(m).tolist())
    assert {int(a), int(b)} <= folded
    ev = em.node_switch(m, 0.06)
    assert len(ev) >= 1 and (ev[:, 1] == 2).all()
    em.check_invariants(m)
    assert len(em.folded_vertices(m)) == 0


def test_rewrap_preserves_geometry():
    m = em.voronoi_mesh(50, seed=9)
    m.pos += np.random.default_rng(1).normal(0, 20, m.pos.shape)  # geometry changes; fine
    e0 = m.edge_vectors().copy()
    em.rewrap(m)
    assert (m.pos >= 0).all() and (m.pos < m.box).all()
    np.testing.assert_allclose(m.edge_vectors(), e0, atol=1e-12)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::FutureWarning")
def test_geometry_energy_forces_match_tyssue():
    m = em.voronoi_mesh(60, seed=12, lloyd=1)
    em.rewrap(m)
    assert (m.he_off != 0).any()
    sheet, geom, model = nm.tyssue_sheet(m, 1.2, 1.0, 0.38, 3.9)
    A, P, _ = em.geometry(m)
    np.testing.assert_allclose(sheet.face_df["area"].to_numpy(), A, atol=1e-13)
    np.testing.assert_allclose(sheet.face_df["perimeter"].to_numpy(), P, atol=1e-13)
    assert float(model.compute_energy(sheet)) == pytest.approx(em.energy(m, **PARAMS), rel=1e-13)
    F = em.forces(m, **PARAMS)
    np.testing.assert_allclose(-model.compute_gradient(sheet).to_numpy(), F, atol=1e-13)


def test_fold_detection_matches_naive_angle_sum():
    m = em.hexagonal_mesh(36, noise=0.2, seed=2)
    assert len(em.folded_vertices(m)) == 0 and len(nm.folded_vertices(m)) == 0
    # fold some vertices: swap edge ends, push vertices across neighbours
    r = np.random.default_rng(3)
    for h in (2, 40, 77):
        a, b = m.he_origin[h], m.he_origin[m.he_twin[h]]
        pa = m.pos[a].copy()
        m.pos[a] = m.pos[b] + m.he_off[h] * m.box
        m.pos[b] = pa - m.he_off[h] * m.box
    m.pos[5] += r.normal(0, 0.5, 2)
    f = em.folded_vertices(m)
    assert len(f) >= 4
    np.testing.assert_array_equal(f, nm.folded_vertices(m))


def test_convex_corner_scan_flags_exactly_the_folded_vertices():
    # the one-pass scan used by the periodic repair = the per-vertex test, vertex by vertex
    # (same operands), on clean, folded and heavily scrambled meshes
    for seed, kick in [(4, 0.0), (5, 0.3), (6, 0.8)]:
        m = em.voronoi_mesh(80, seed=seed, lloyd=1)
        m.pos += np.random.default_rng(seed).normal(0, kick, m.pos.shape)
        ws = Workspace(m)
        geometry(m, ws)
        convex = K_._convex_corners(mesh_arrays(m), ws.arrays())
        assert convex.sum() <= 3 * m.n_vertices and convex.max() <= 3
        per_vertex = np.array([K_._vertex_folded(mesh_arrays(m), ws.arrays(), m.vert_he[v])
                               for v in range(m.n_vertices)])
        np.testing.assert_array_equal(convex <= 1, per_vertex)
        # the fused walk of the periodic upkeep: same centroids, same flags
        cen, cen2 = np.zeros((m.n_cells, 2)), np.zeros((m.n_cells, 2))
        conv2 = np.full(m.n_vertices, 7, np.int64)
        K_._centroids(mesh_arrays(m), ws.arrays(), cen)
        nf = K_._centroids_folds(mesh_arrays(m), ws.arrays()._replace(convex=conv2), cen2)
        np.testing.assert_array_equal(cen2, cen)
        np.testing.assert_array_equal(conv2, convex)
        assert nf == per_vertex.sum()
        if kick > 0.5:
            assert per_vertex.sum() > 10


def test_relocation_unfolds_a_vertex_pushed_across_its_neighbours():
    # the repair's last resort: a vertex moved to the mean of its neighbours is unfolded,
    # its three cells keep positive areas and the mesh stays valid; a move that cannot
    # help is refused and leaves everything as it was
    m = em.hexagonal_mesh(36, noise=0.1, seed=4)
    ws = Workspace(m)
    v = 5
    g = m.vert_he[v]
    nb = m.he_origin[m.he_next[g]]          # a neighbour; push v past it
    d = m.pos[nb] + m.he_off[g] * m.box - m.pos[v]
    m.pos[v] += 1.6 * d
    geometry(m, ws)
    assert K_._vertex_folded(mesh_arrays(m), ws.arrays(), m.vert_he[v])
    ev, nev = np.zeros((8, 6), np.int64), np.zeros(1, np.int64)
    assert K_._relocate_vertex(mesh_arrays(m), ws.arrays()._replace(events=ev, nev=nev), v, 7) == 1
    assert not K_._vertex_folded(mesh_arrays(m), ws.arrays(), m.vert_he[v])
    A, P, n = em.geometry(m)
    np.testing.assert_array_equal(A, ws.area)   # local update = full recompute
    assert (A > 0).all()
    em.check_invariants(m)
    assert nev[0] == 1 and ev[0, 0] == 7 and ev[0, 1] == K_.RELOCATE_EVENT
    # refused: a neighbour pulled through v folds v, and the neighbours' mean cannot
    # unfold it -- position and geometry are left exactly as they were
    m2 = em.hexagonal_mesh(36, noise=0.0, seed=4)
    ws2 = Workspace(m2)
    g = m2.vert_he[v]
    nb = m2.he_origin[m2.he_next[g]]
    m2.pos[nb] -= 1.6 * (m2.pos[nb] + m2.he_off[g] * m2.box - m2.pos[v])
    geometry(m2, ws2)
    assert K_._vertex_folded(mesh_arrays(m2), ws2.arrays(), m2.vert_he[v])
    pos0, area0, dvec0 = m2.pos.copy(), ws2.area.copy(), ws2.dvec.copy()
    assert K_._relocate_vertex(mesh_arrays(m2), ws2.arrays()._replace(events=ev, nev=nev), v, 7) == 0
    np.testing.assert_array_equal(m2.pos, pos0)
    np.testing.assert_array_equal(ws2.area, area0)
    np.testing.assert_array_equal(ws2.dvec, dvec0)
    assert nev[0] == 1  # nothing logged


def test_local_geometry_after_t1_equals_full_recompute():
    m = em.voronoi_mesh(50, seed=21, lloyd=1)
    ws = Workspace(m)
    em.geometry(m, ws)
    for h in (0, 17, 33, 80):
        K_._t1(mesh_arrays(m), ws.arrays(), h, 0.2)
    A, P, ns = (x.copy() for x in (ws.area, ws.perim, ws.nsides))
    d = ws.dvec.copy()
    em.geometry(m, ws)
    np.testing.assert_allclose(A, ws.area, atol=1e-14)
    np.testing.assert_allclose(P, ws.perim, atol=1e-14)
    np.testing.assert_array_equal(ns, ws.nsides)
    np.testing.assert_allclose(d, ws.dvec, atol=1e-14)
    em.check_invariants(m)


def test_t1_that_would_invert_a_cell_is_refused_and_undone_exactly():
    # a new edge far longer than the cells sticks out through their outlines: refused,
    # and every array is bit-identical to before, including edges across the boundary
    m = em.voronoi_mesh(50, seed=21, lloyd=1)
    em.rewrap(m)
    ws = Workspace(m)
    em.geometry(m, ws)
    arrays = lambda: [x.copy() for x in (m.pos, m.he_origin, m.he_next, m.he_cell, m.he_off,
                                         m.cell_he, m.vert_he, ws.area, ws.perim, ws.nsides,
                                         ws.dvec, ws.elen)]
    crossing = [h for h in range(m.n_half_edges) if (m.he_off[h] != 0).any()][:3]
    tried = 0
    for h in [0, 17, 33] + crossing:
        before = arrays()
        ok = K_._t1(mesh_arrays(m), ws.arrays(), h, 6.0)
        if not ok:
            tried += 1
            for x, y in zip(arrays(), before):
                np.testing.assert_array_equal(x, y)
        em.check_invariants(m)
    assert tried >= 4
    # an ordinary T1 still goes through
    assert K_._t1(mesh_arrays(m), ws.arrays(), 5, 0.06)
    em.check_invariants(m)


def test_tracking_centroid_kernel_matches_naive():
    m = em.voronoi_mesh(40, seed=4)
    ws = Workspace(m)
    em.geometry(m, ws)
    out = np.empty((m.n_cells, 2))
    K_._centroids(mesh_arrays(m), ws.arrays(), out)
    d = out - nm.centroids(m)
    d -= np.round(d / m.box) * m.box
    assert np.abs(d).max() < 1e-12


@pytest.mark.parametrize("cap", [32, 5, 1])
def test_fused_geometry_forces_match_the_two_kernels(cap):
    # the hot loop's one-walk kernel = _geometry + _vm_forces (and the NumPy twin through
    # em.forces); cap < the number of sides exercises the recompute branch
    m = em.voronoi_mesh(80, seed=15, lloyd=1)
    m.pos += np.random.default_rng(1).normal(0, 0.05, m.pos.shape)
    em.rewrap(m)
    assert (m.he_off != 0).any()
    p = _random_params(m, 6)
    ws = Workspace(m)
    lmin = K_._geometry(mesh_arrays(m), ws.arrays())
    K_._vm_forces(mesh_arrays(m), ws.arrays(), K_.CellParams(*p))
    ws2 = Workspace(m)
    F2 = np.full_like(ws.F, np.nan)
    lmin2 = K_._geometry_forces(mesh_arrays(m), ws2.arrays()._replace(
        F=F2, wbuf=np.zeros((cap, 3)), wv=np.zeros(cap, np.int64)), K_.CellParams(*p))
    assert lmin2 == lmin
    np.testing.assert_array_equal(ws2.area, ws.area)
    np.testing.assert_array_equal(ws2.perim, ws.perim)
    np.testing.assert_array_equal(ws2.nsides, ws.nsides)
    scale = np.abs(ws.F).max()
    np.testing.assert_allclose(F2, ws.F, rtol=0, atol=1e-14 * scale)
    np.testing.assert_allclose(F2, nm.forces(m, *p), rtol=0, atol=1e-12 * scale)


def test_threaded_kernels_match_serial():
    m = em.voronoi_mesh(80, seed=14)
    p = _random_params(m, 5)
    ws = Workspace(m)
    lmin = K_._geometry(mesh_arrays(m), ws.arrays())
    F = em.forces(m, *p)
    ws2 = Workspace(m)
    lmin2 = K_._geometry_par(mesh_arrays(m), ws2.arrays())
    assert lmin2 == lmin
    np.testing.assert_array_equal(ws2.area, ws.area)
    np.testing.assert_array_equal(ws2.dvec, ws.dvec)
    K_._vm_forces_par(mesh_arrays(m), ws2.arrays(), K_.CellParams(*p))
    np.testing.assert_allclose(ws2.F, F, rtol=0, atol=1e-13 * np.abs(F).max())


# ---- issue 21.3: per-cell effect forces, _sincos, the two-region threaded stepper ----------

def _pio2_exact():
    """pi/2 as a Fraction from Machin's formula in integers (240 bits)."""
    from fractions import Fraction

    def arctan_inv(n, bits):
        one = 1 << bits
        s = t = one // n
        k, sign = 1, -1
        while t:
            t //= n * n
            s += sign * (t // (2 * k + 1))
            sign, k = -sign, k + 1
        return s

    bits = 240
    return Fraction(4 * (4 * arctan_inv(5, bits) - arctan_inv(239, bits)), 2 << bits)


def test_sincos_split_of_pi_over_2_and_accuracy():
    from fractions import Fraction

    p1, p2, p3 = K_._PIO2_1, K_._PIO2_2, K_._PIO2_3
    # the first two parts have 33 significant bits (k * part exact for |k| < 2^20)
    import math

    for part in (p1, p2):
        mant = Fraction(part) / Fraction(2) ** math.frexp(part)[1]
        assert (mant * 2 ** 33).denominator == 1
    err = abs(Fraction(p1) + Fraction(p2) + Fraction(p3) - _pio2_exact())
    assert err < Fraction(1, 2 ** 120)

    from numba import njit

    @njit
    def many(x, o):
        for i in range(x.shape[0]):
            s, c = K_._sincos(x[i])
            o[0, i] = s
            o[1, i] = c

    rng = np.random.default_rng(0)
    for lim, ulps in ((1.0, 1), (10.0, 1), (1e3, 1), (1e6, 2)):
        x = rng.uniform(-lim, lim, 200_000)
        o = np.empty((2, x.size))
        many(x, o)
        for got, ref in ((o[0], np.sin(x)), (o[1], np.cos(x))):
            assert (np.abs(got - ref) <= ulps * np.spacing(np.abs(ref))).all()
            assert np.mean(got == ref) > 0.75       # mostly the correctly rounded value
    # libm beyond 1e6 and for non-finite input
    x = np.array([2e6, -3.5e9, np.inf, -np.inf, np.nan])
    o = np.empty((2, x.size))
    many(x, o)
    # (libm's, as Python's math calls it; numpy's own SIMD sin may differ in the last bit)
    np.testing.assert_array_equal(o[0, :2], [math.sin(v) for v in x[:2]])
    np.testing.assert_array_equal(o[1, :2], [math.cos(v) for v in x[:2]])
    assert np.isnan(o[:, 2:]).all()


def _motility_case(cls, **kw):
    m = em.voronoi_mesh(90, seed=21, lloyd=1)
    rng = np.random.default_rng(4)
    theta = rng.uniform(-40.0, 40.0, m.n_cells)
    eff = cls(**kw)
    return m, theta, eff


@pytest.mark.parametrize("name", ["motility", "motility_mcfl1"])
def test_per_cell_motility_hooks_equal_the_whole_array_kernels(name):
    """The per-cell force summed over each vertex's cells equals the effect's whole-array
    force kernel (the same function: bit for bit) and the libm formula to rounding; the
    per-cell update applied to every cell equals the update kernel bit for bit."""
    import importlib

    from numba import njit

    from epimodel.registry import EFFECTS

    cls = EFFECTS[name]
    kw = {"v0": 0.3, "Dr": 0.7} | ({"Ahat": 1.3} if name == "motility_mcfl1" else {})
    m, theta, eff = _motility_case(cls, **kw)
    mod = importlib.import_module(cls.module)
    force, cforce = getattr(mod, cls.force), getattr(mod, cls.cell_force)
    update, cupdate = getattr(mod, cls.update), getattr(mod, cls.cell_update)
    ws = Workspace(m)
    K_._geometry(mesh_arrays(m), ws.arrays())
    params = eff.params()
    F = np.zeros_like(m.pos)
    force(F, m.pos, m.he_origin, m.he_next, m.he_cell, m.cell_he, ws.dvec, ws.elen, ws.area, ws.perim,
          theta, *params)

    # inlined hooks cannot be called with *args (numba 0.68): spell the parameters out
    if len(params) == 2:
        @njit
        def by_cells(area, perim, he_origin, he_cell, theta, params, out):
            for h in range(he_origin.shape[0]):
                c = he_cell[h]
                fx, fy = cforce(c, area[c], perim[c], theta, params[0], params[1])
                out[he_origin[h], 0] += fx
                out[he_origin[h], 1] += fy

        @njit
        def upd_cells(dt, noise, area, perim, A0, P0, theta, params):
            for c in range(theta.shape[0]):
                cupdate(c, dt, noise, 0, area, perim, A0, P0, theta, params[0], params[1])
    else:
        @njit
        def by_cells(area, perim, he_origin, he_cell, theta, params, out):
            for h in range(he_origin.shape[0]):
                c = he_cell[h]
                fx, fy = cforce(c, area[c], perim[c], theta, params[0], params[1], params[2])
                out[he_origin[h], 0] += fx
                out[he_origin[h], 1] += fy

        @njit
        def upd_cells(dt, noise, area, perim, A0, P0, theta, params):
            for c in range(theta.shape[0]):
                cupdate(c, dt, noise, 0, area, perim, A0, P0, theta, params[0], params[1], params[2])

    F2 = np.zeros_like(F)
    by_cells(ws.area, ws.perim, m.he_origin, m.he_cell, theta, params, F2)
    np.testing.assert_allclose(F2, F, rtol=0, atol=1e-15)
    speed = kw["v0"] * np.ones(m.n_cells)
    if name == "motility_mcfl1":
        x2 = (ws.area / kw["Ahat"]) ** 2
        speed = 2 * kw["v0"] * x2 / (1 + x2)
    ref = np.zeros_like(F)
    np.add.at(ref, m.he_origin, (speed / 3 * np.array([np.cos(theta), np.sin(theta)]))[:, m.he_cell].T)
    np.testing.assert_allclose(F, ref, rtol=0, atol=4e-16)

    noise = np.random.default_rng(1).standard_normal((m.n_cells, 1))
    A0, P0 = np.ones(m.n_cells), np.full(m.n_cells, 3.9)
    t1, t2 = theta.copy(), theta.copy()
    update(0.01, noise, 0, ws.area, ws.perim, A0, P0, t1, *params)
    upd_cells(0.01, noise, ws.area, ws.perim, A0, P0, t2, params)
    np.testing.assert_array_equal(t1, t2)


@pytest.mark.parametrize("with_motility", [False, True])
def test_two_region_threaded_kernels_match_the_classic_ones(with_motility):
    """_cells_par + _verts_par of the generated threaded stepper: bit for bit the classic
    threaded kernels (_geometry_par, _vm_forces_par, the move) for the mechanics; with
    motility, the serial kernels plus the effect's force kernel to rounding. A deferred
    update applied in the cell pass equals the update kernel bit for bit."""
    from epimodel.effects import _motility_force, _motility_update
    from epimodel.stepper import get_stepper

    m = em.voronoi_mesh(120, seed=14, lloyd=1)
    p = K_.CellParams(*_random_params(m, 5))
    effects = [em.Motility(v0=0.4, Dr=0.5)] if with_motility else []
    mod = get_stepper("euler", effects, 2)
    theta = np.random.default_rng(2).uniform(0, 2 * np.pi, m.n_cells)
    eff = ((theta.copy(), 0.4, 0.5),) if with_motility else ()
    c = 0.01
    ws = Workspace(m)
    m1 = m.copy()
    lmin = K_._geometry_par(mesh_arrays(m1), ws.arrays())
    K_._vm_forces_par(mesh_arrays(m1), ws.arrays(), p)
    if with_motility:
        _motility_force(ws.F, m1.pos, m1.he_origin, m1.he_next, m1.he_cell, m1.cell_he, ws.dvec,
                        ws.elen, ws.area, ws.perim, theta, 0.4, 0.5)
    F_ref = ws.F.copy()
    m2 = m.copy()
    ws2 = Workspace(m2)
    noise = np.zeros((m.n_cells, 1 if with_motility else 0))
    lmin2 = mod._cells_par(mesh_arrays(m2), ws2.arrays(), p, eff, 0.01, noise, False)
    assert lmin2 == lmin
    for f in ("area", "perim", "nsides", "dvec", "elen", "ka", "gp"):
        np.testing.assert_array_equal(getattr(ws2, f), getattr(ws, f), err_msg=f)
    nbad = mod._verts_par(mesh_arrays(m2), ws2.arrays(), c, np.inf)
    assert nbad == 0
    np.testing.assert_array_equal(ws2.pos0, m.pos)
    if with_motility:
        np.testing.assert_allclose(ws2.F, F_ref, rtol=0, atol=1e-15 * np.abs(F_ref).max())
        np.testing.assert_allclose(m2.pos, m.pos + c * F_ref, rtol=0, atol=1e-15)
        # a deferred update in the cell pass: the update kernel, bit for bit
        noise = np.random.default_rng(3).standard_normal((m.n_cells, 1))
        t_ref = theta.copy()
        _motility_update(0.01, noise, 0, ws.area, ws.perim, p.A0, p.P0, t_ref, 0.4, 0.5)
        mod._cells_par(mesh_arrays(m2), ws2.arrays(), p, eff, 0.01, noise, True)
        np.testing.assert_array_equal(eff[0][0], t_ref)
    else:
        np.testing.assert_array_equal(ws2.F, F_ref)
        np.testing.assert_array_equal(m2.pos, m.pos + c * F_ref)
    # the guard: a vertex over the limit is not moved and counted; pos0 restores exactly
    m3 = m.copy()
    ws3 = Workspace(m3)
    mod._cells_par(mesh_arrays(m3), ws3.arrays(), p, eff, 0.01, np.zeros_like(noise), False)
    lim2 = float(np.median((F_ref ** 2).sum(1)))
    nbad = mod._verts_par(mesh_arrays(m3), ws3.arrays(), c, lim2)
    f2 = ws3.F[:, 0] * ws3.F[:, 0] + ws3.F[:, 1] * ws3.F[:, 1]
    still = ~(f2 <= lim2)
    assert nbad == still.sum() and 0 < nbad < m.n_vertices
    np.testing.assert_array_equal(m3.pos[still], m.pos[still])
    np.testing.assert_array_equal(m3.pos[~still], m.pos[~still] + c * ws3.F[~still])
    np.testing.assert_array_equal(ws3.pos0, m.pos)
