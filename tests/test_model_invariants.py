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
