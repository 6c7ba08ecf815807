"""epimodel cell division: exact area bookkeeping, cut geometry, periodic cells, ids and
parentage, selection statistics, simulation with divisions (events, resume), N(t) fit."""

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

import epimodel as em
from epimodel import division as dv
from epimodel.mesh import check_invariants, polygon_areas
from epimodel.simulate import State, _topology_hooks
from epitool.errors import InputError

from epimodel._reference import kernels as nm


def _stretched(n=48, sx=1.6, seed=0):
    """A Voronoi tissue stretched along x (cells elongated: a well-defined long axis)."""
    m = em.voronoi_mesh(n, seed=seed, lloyd=2)
    m.pos[:, 0] *= sx
    m.pos[:, 1] /= sx
    m.box = m.box * np.array([sx, 1 / sx])
    return m


def test_division_conserves_area_exactly_and_keeps_neighbours():
    m = em.voronoi_mesh(40, seed=3, lloyd=1)
    A = polygon_areas(m)
    cells = np.arange(0, 40, 3)
    out, mothers, ev = dv.divide_cells(m, cells, step=7)
    check_invariants(out)
    np.testing.assert_array_equal(mothers, cells)
    A2 = polygon_areas(out)
    C = m.n_cells
    box = m.box[0] * m.box[1]
    assert abs(A2.sum() - box) <= 1e-13 * box
    np.testing.assert_allclose(A2[mothers] + A2[C:], A[mothers], rtol=1e-13)
    assert (A2 > 0).all()
    others = np.setdiff1d(np.arange(C), mothers)
    np.testing.assert_allclose(A2[others], A[others], rtol=1e-13)  # new vertices lie on the old edges
    # the NumPy twin of the geometry agrees on the new mesh
    A3, _ = nm.areas_perimeters(out)
    np.testing.assert_allclose(A3, A2, rtol=1e-12)
    assert ev.shape == (len(cells), 6) and (ev[:, :2] == [7, dv.DIVISION_EVENT]).all()


def test_cut_through_centroid_perpendicular_to_long_axis():
    out = _stretched()
    angles = []
    for c in range(out.n_cells):
        # one division at a time: the vertex shape tensor (SI S55) of a cell changes when a
        # neighbour's division inserts a vertex on a shared edge
        cen, w, long_axis = dv.cut_line(out.cell_polygons()[c])
        H = out.n_half_edges
        out, mothers, _ = dv.divide_cells(out, [c])
        assert mothers.tolist() == [c]
        k1 = H + 4  # the chord X -> Y
        d = out.pos[out.he_origin[out.he_twin[k1]]] + out.he_off[k1] * out.box - out.pos[out.he_origin[k1]]
        cosang = abs(d @ long_axis) / np.linalg.norm(d)
        angles.append(90 - math.degrees(math.acos(min(1.0, cosang))))
        # the chord passes through the mother's centroid: the cross product vanishes
        x = out.pos[out.he_origin[k1]]
        r = cen - x
        r -= np.round(r / out.box) * out.box
        assert abs(r[0] * d[1] - r[1] * d[0]) / np.linalg.norm(d) < 1e-9 + 2e-3 * np.linalg.norm(d)
    assert max(angles) < 1.0  # within 1 degree of perpendicular
    check_invariants(out)


def test_division_across_the_periodic_boundary():
    m = em.voronoi_mesh(30, seed=5, lloyd=1)
    # shift every vertex by half a box so many cells straddle the boundary, re-wrap
    m.pos += 0.5 * m.box
    em.rewrap(m)
    straddle = [c for c in range(m.n_cells) if m.he_off[m.cell_half_edges(c)].any()]
    assert len(straddle) >= 5
    A = polygon_areas(m)
    out, mothers, _ = dv.divide_cells(m, straddle)
    check_invariants(out)
    assert len(mothers) == len(straddle)
    A2 = polygon_areas(out)
    np.testing.assert_allclose(A2[mothers] + A2[m.n_cells:], A[mothers], rtol=1e-13)
    assert ((out.pos >= 0) & (out.pos < out.box)).all()


def test_ids_new_never_reused_and_parentage():
    m = em.voronoi_mesh(20, seed=1)
    a, mo, ev = dv.divide_cells(m, [0, 5])
    assert a.next_id == 24 and sorted(a.cell_id[[0, 5, 20, 21]]) == [20, 21, 22, 23]
    assert ev[:, 2].tolist() == [0, 5] and ev[:, 3:5].tolist() == [[20, 21], [22, 23]]
    b, _, ev2 = dv.divide_cells(a, [0])  # a daughter divides: ids keep counting up
    assert ev2[0, 2] == 20 and ev2[0, 3:5].tolist() == [24, 25]
    assert np.unique(b.cell_id).size == b.n_cells and b.next_id == 26
    check_invariants(b)


def test_divide_cells_bad_input():
    m = em.voronoi_mesh(10, seed=1)
    with pytest.raises(InputError, match="distinct"):
        dv.divide_cells(m, [1, 1])
    with pytest.raises(InputError, match="in \\[0, 10\\)"):
        dv.divide_cells(m, [10])
    out, mothers, ev = dv.divide_cells(m, [])
    assert out.n_cells == 10 and mothers.size == 0 and ev.shape == (0, 6)


@pytest.mark.parametrize("params,match", [({"r": 2.0}, "probability per step"),
                                          ({"every": 0}, "every must be"),
                                          ({"A_th": -1.0}, "A_th must be")])
def test_bad_division_parameters(params, match):
    with pytest.raises(InputError, match=match):
        em.Scene.from_dict({"effects": {"division": params}})


def test_cut_line_of_a_rectangle():
    poly = np.array([[0, 0], [4, 0], [4, 1], [0, 1]], float) + [10, 3]
    cen, w, long_axis = dv.cut_line(poly)
    np.testing.assert_allclose(cen, [12, 3.5])
    assert abs(long_axis[1]) < 1e-12 and abs(w[0]) < 1e-12


def test_selection_rate_and_thresholds():
    """With thresholds off, the number of divisions per hook is Binomial(C, 1 - exp(-r/dt T))."""
    s = em.Scene.from_dict({"tissue": {"cells": 400}, "run": {"seed": 2},
                            "effects": {"division": {"r": 1e-3, "c_th": 0.0, "A_th": 0.0, "every": 10}}})
    st = State(s)
    st.fields["e0_cyclin"][:] = 1.0
    st.fields["e0_cyclin"][:200] = -1.0  # half the cells below c_th: never divide
    p = -math.expm1(-(1e-3 / 0.01) * 10 * 0.01)
    n = 0
    reps = 10
    for _ in range(reps):
        st2 = State(s)
        st2.rng = np.random.default_rng(np.random.default_rng(n + 17).integers(1 << 30))
        st2.fields["e0_cyclin"][:] = st.fields["e0_cyclin"]
        st2.step = 10
        ev = _topology_hooks(st2, s)
        n += len(ev)
        assert set(ev[:, 2]) <= set(range(200, 400))
    mean, sd = 200 * p * reps, math.sqrt(200 * p * (1 - p) * reps)
    assert abs(n - mean) < 4 * sd


def _division_scene(steps=3000, **div):
    d = {"r": 1e-3, "c_th": 2.0, "A_th": 0.6}  # A_th keeps the density moderate (< ~1.8)
    d.update(div)
    return em.Scene.from_dict({"tissue": {"cells": 64}, "run": {"steps": steps, "seed": 9},
                               "record": {"every": 500, "chunk": 2},
                               "effects": {"mcfl1": {}, "motility_mcfl1": {}, "division": d}})


def test_simulation_with_division_events_fields_and_tracks():
    s = _division_scene()
    tr = em.simulate(s)
    fr, cells, ev = tr.frames, tr.cells, tr.events
    div = ev[ev.kind == "division"]
    assert len(div) == fr.n_cells.iloc[-1] - 64 > 10
    last = cells[cells.frame == cells.frame.max()]
    box = tr.box
    assert last.area.sum() == pytest.approx(box[0] * box[1], rel=1e-10)
    born = last[last.parent_id >= 0]
    # parent ids and generations agree with the event log; cyclin restarted at birth
    mother_of = {int(r.cell_2): int(r.cell_1) for r in div.itertuples()}
    mother_of.update({int(r.cell_3): int(r.cell_1) for r in div.itertuples()})
    step_of = {int(r.cell_2): int(r.step) for r in div.itertuples()}
    step_of.update({int(r.cell_3): int(r.step) for r in div.itertuples()})
    for r in born.itertuples():
        assert mother_of[r.cell_id] == r.parent_id
        assert r.cyclin == pytest.approx((s.run.steps - step_of[r.cell_id]) * s.run.dt, abs=1e-9)
    assert (last.generation >= (last.parent_id >= 0)).all()
    # mothers vanish from the table after division; ids are never reused
    ids = cells.groupby("frame").cell_id.apply(set)
    gone = set(div.cell_1)
    assert not (gone & ids.iloc[-1])
    assert cells.drop_duplicates("cell_id").shape[0] == cells.cell_id.nunique()
    # unwrapped tracks of daughters start next to the mother (no jump across the box)
    for r in div.head(5).itertuples():
        f = (r.step + 499) // 500
        sub = cells[(cells.frame == f) & cells.cell_id.isin([r.cell_2, r.cell_3])]
        if len(sub) == 2:
            assert np.hypot(*(sub[["x_unwrapped", "y_unwrapped"]].diff().iloc[1])) < 3.0


def test_resume_with_division_is_bit_identical(tmp_path):
    s = _division_scene(steps=2000)
    a = em.simulate(s, tmp_path / "a")
    em.simulate(s, tmp_path / "b", stop_after=1000)
    b = em.simulate(s, tmp_path / "b", resume=True)
    ca, cb = a.cells, b.cells
    assert ca.shape == cb.shape
    np.testing.assert_array_equal(ca.to_numpy(), cb.to_numpy())
    assert a.events.equals(b.events)


def test_number_of_cells_fits_saturating_growth():
    """Short version of the SI Fig. T17 fit N(t) = A (1 - exp(-k t)) + N0 (the full run with
    r = 5e-5, c_th = 25, Ahat = 1.5 is in benchmarks/bench_effects.py). A_th = 0.6 makes the
    plateau come early; the saturating form must fit far better than a straight line."""
    s = em.Scene.from_dict({"tissue": {"cells": 64}, "run": {"steps": 30000, "seed": 1},
                            "record": {"every": 500, "polygons": False},
                            "effects": {"mcfl1": {}, "motility_mcfl1": {},
                                        "division": {"r": 1e-4, "c_th": 5.0, "A_th": 0.6}}})
    fr = em.simulate(s).frames
    t, N = fr.time.to_numpy(), fr.n_cells.to_numpy().astype(float)

    def model(t, A, k, N0):
        return A * (1 - np.exp(-k * t)) + N0

    (A, k, N0), _ = curve_fit(model, t, N, p0=(N[-1] - N[0], 0.02, N[0]), maxfev=20000)
    rms = np.sqrt(np.mean((N - model(t, A, k, N0)) ** 2))
    lin = np.sqrt(np.mean((N - np.polyval(np.polyfit(t, N, 1), t)) ** 2))
    assert N[-1] - N[0] > 40
    assert rms < 0.06 * (N[-1] - N[0]) and rms < 0.5 * lin
    assert A > 0 and 0 < k < 0.1 and abs(N0 - 64) < 0.15 * A
