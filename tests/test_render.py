import numpy as np
import pytest
from matplotlib.path import Path

from epimodel.mesh import voronoi_mesh, polygon_areas
from epimodel.render import image_shape, rasterize, render_frames
from epitool import InputError
from epitool.contacts import contacts


@pytest.fixture(scope="module")
def mesh():
    return voronoi_mesh(60, density=1.0, seed=5)


def rasterize_numpy(polygons, labels, box, ppu):
    """Reference twin: every pixel centre tested against every periodic image of every polygon."""
    (ny, nx), (psy, psx) = image_shape(box, ppu)
    yy, xx = np.mgrid[0:ny, 0:nx]
    pts = np.column_stack([xx.ravel() * psx, yy.ravel() * psy])
    out = np.zeros(ny * nx, np.int64)
    for poly, lab in zip(polygons, labels):
        for sx in (-1, 0, 1):
            for sy in (-1, 0, 1):
                p = poly + [sx * box[0], sy * box[1]]
                inside = Path(p).contains_points(pts)
                out[inside] = lab
    return out.reshape(ny, nx)


def test_scanline_matches_point_in_polygon_twin(mesh):
    polys = mesh.cell_polygons()
    lab, ps, st = rasterize(polys, mesh.cell_id + 1, mesh.box, 6)
    ref = rasterize_numpy(polys, mesh.cell_id + 1, mesh.box, 6)
    # pixel centres exactly on an edge are a measure-zero set for a random mesh
    assert np.count_nonzero(lab != ref) == 0
    assert st == {"gaps": 0, "overlaps": 0, "empty_cells": 0, "pixel_aspect": 1.0}


def test_tiling_and_area_convergence(mesh):
    polys = mesh.cell_polygons()
    true = polygon_areas(mesh)
    errs = []
    for ppu in (4, 8, 16, 32):
        lab, ps, st = rasterize(polys, mesh.cell_id + 1, mesh.box, ppu)
        assert st["gaps"] == 0 and st["overlaps"] == 0
        area = np.bincount(lab.ravel(), minlength=len(true) + 1)[1:] * ps * ps
        assert area.sum() == pytest.approx(mesh.box[0] * mesh.box[1], rel=1e-12)
        errs.append(np.sqrt(np.mean((area - true) ** 2)))
    # pixelisation error of the area shrinks ~ linearly with the pixel size
    assert errs[-1] < errs[0] / 4


def test_periodic_shift_invariance(mesh):
    polys = mesh.cell_polygons()
    a, _, _ = rasterize(polys, mesh.cell_id + 1, mesh.box, 8)
    shifted = [p + mesh.box * [2, -1] for p in polys]
    b, _, _ = rasterize(shifted, mesh.cell_id + 1, mesh.box, 8)
    np.testing.assert_array_equal(a, b)


def test_contacts_equal_mesh_adjacency_except_short_edges(mesh):
    polys = mesh.cell_polygons()
    ppu = 12
    lab, ps, _ = rasterize(polys, mesh.cell_id + 1, mesh.box, ppu)
    con = contacts(lab, gap=0, periodic=True)
    pix = set(zip(con["focal"].tolist(), con["neighbor"].tolist()))
    ev = mesh.edge_vectors()
    length = np.hypot(ev[:, 0], ev[:, 1])
    cid = mesh.cell_id[mesh.he_cell] + 1
    tw = mesh.he_twin
    long_pairs = {(int(cid[h]), int(cid[tw[h]])) for h in range(len(tw)) if length[h] * ppu > 2.0}
    all_pairs = {(int(cid[h]), int(cid[tw[h]])) for h in range(len(tw))}
    assert long_pairs <= pix  # every edge longer than 2 px is seen
    extra = pix - all_pairs  # corner contacts across an edge shorter than 2 px
    short_ends = set()
    for h in np.flatnonzero(length * ppu <= 2.0):
        # the two cells at the ends of a short edge (across it) may touch in pixels
        a = mesh.he_cell[mesh.he_next[tw[mesh.he_next[h]]]]
        b = mesh.he_cell[mesh.he_next[tw[mesh.he_next[tw[h]]]]]
        short_ends |= {(int(mesh.cell_id[a] + 1), int(mesh.cell_id[b] + 1)),
                       (int(mesh.cell_id[b] + 1), int(mesh.cell_id[a] + 1))}
    assert extra <= short_ends


def test_render_frames_channels_and_effects(mesh):
    polys = mesh.cell_polygons()
    areas = polygon_areas(mesh)
    frames = [(mesh.cell_id, polys, areas)] * 3
    movie, truth, stats = render_frames(frames, mesh.box, 8, channels=("inv_area", "membrane"))
    assert movie.periodic and movie.shape[0] == 3 and sorted(movie.images) == ["inv_area", "membrane"]
    lab = movie.labels[0]
    np.testing.assert_allclose(movie.images["inv_area"][0], (1 / areas)[lab - 1])
    assert set(np.unique(movie.images["membrane"][0])) <= {0.1, 1.0}
    assert len(truth) == 3 * len(areas)
    m2, _, _ = render_frames(frames, mesh.box, 8, channels=("inv_area",),
                             effects={"drift": (1, 2), "gaussian": 0.01}, seed=4)
    np.testing.assert_array_equal(m2.labels[2], np.roll(lab, (2, 4), axis=(0, 1)))
    m3, _, _ = render_frames(frames, mesh.box, 8, channels=("inv_area",),
                             effects={"drift": (1, 2), "gaussian": 0.01}, seed=4)
    np.testing.assert_array_equal(m2.images["inv_area"], m3.images["inv_area"])  # seeded
    with pytest.raises(InputError, match="unknown imaging effect"):
        render_frames(frames, mesh.box, 8, effects={"sparkle": 1})


def test_pixel_grid_fits_the_box():
    assert image_shape((10.0, 10.0), 8) == ((80, 80), (0.125, 0.125))
    (ny, nx), (py, px) = image_shape((10.0, 10.0 * np.sqrt(3) / 2), 8)  # hexagonal box
    assert ny * py == pytest.approx(10.0 * np.sqrt(3) / 2) and nx * px == pytest.approx(10.0)
    assert abs(py / px - 1) <= 1e-3 and abs(nx - 80) <= 4
    with pytest.raises(InputError, match="square pixels"):
        image_shape((10.0, 0.31), 1.0)
    with pytest.raises(InputError, match="positive"):
        image_shape((10.0, 10.0), 0)


def test_render_frame_interval_follows_the_selected_frames(tmp_path):
    import warnings

    import epimodel as em
    from epimodel.render import render

    # recorded every 200 steps of 0.01: frames 2 time units apart (frames 0..6)
    sc = em.Scene.from_dict({"tissue": {"cells": 16}, "run": {"steps": 1200, "seed": 1},
                             "record": {"every": 200}})
    tr = em.simulate(sc, out=tmp_path / "r")
    assert len(tr.frames) == 7
    assert render(tr, pixels_per_unit=4)[0].frame_interval == 2.0
    movie, truth, _ = render(tr, pixels_per_unit=4, frames=range(0, 7, 2))
    assert movie.frame_interval == 4.0 and movie.n_frames == 4
    assert sorted(truth.frame.unique()) == [0, 1, 2, 3]
    assert render(tr, pixels_per_unit=4, frames=[5])[0].frame_interval is None
    with pytest.raises(InputError, match="evenly spaced"):
        render(tr, pixels_per_unit=4, frames=[0, 1, 3])
    with pytest.raises(InputError, match="recorded frame numbers 0..6"):
        render(tr, pixels_per_unit=4, frames=[0, 7])
    # a run that ends between two recording times: its last frame is left out of the spacing
    tr2 = em.simulate(sc.with_overrides("run.steps=1100"), out=tmp_path / "r2")
    assert list(tr2.frames.time) == [0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 11.0]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert render(tr2, pixels_per_unit=4)[0].frame_interval == 2.0
    assert len(w) == 1 and "run ended between two recording times" in str(w[0].message)
