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


class _FakeTrajectory:
    """A recorded run reduced to what :func:`epimodel.render.render` reads: a 4 x 4 grid of
    unit squares in a 4 x 4 box; cell 5 divides into 20 (left half) and 21 (right half)
    between frames 3 and 4."""

    box = np.array([4.0, 4.0])

    def __init__(self, n_frames=7):
        import pandas as pd

        rows, self._polys = [], {}
        for f in range(n_frames):
            ids, polys = [], []
            for c in range(16):
                x0, y0 = float(c % 4), float(c // 4)
                sq = np.array([[x0, y0], [x0 + 1, y0], [x0 + 1, y0 + 1], [x0, y0 + 1]])
                if c == 5 and f >= 4:
                    for cid, lo in ((20, 0.0), (21, 0.5)):
                        ids.append(cid)
                        polys.append(np.array([[x0 + lo, y0], [x0 + lo + 0.5, y0],
                                               [x0 + lo + 0.5, y0 + 1], [x0 + lo, y0 + 1]]))
                        rows.append((f, cid, 0.5, 5))
                    continue
                ids.append(c)
                polys.append(sq)
                rows.append((f, c, 1.0, -1))
            self._polys[f] = (np.array(ids), polys)
        self.cells = pd.DataFrame(rows, columns=["frame", "cell_id", "area", "parent_id"])
        self.frames = pd.DataFrame({"frame": np.arange(n_frames), "time": np.arange(n_frames, dtype=float)})

    def polygons(self, frame):
        return self._polys[frame]


def test_mitotic_rounding_render():
    """The mother's footprint falls to 1 - (1 - a)/2 and a of her polygon over the two
    frames before the division, the daughters start together at a x her area inside her
    footprint and regrow; freed pixels go to the neighbours; off by default (bit for bit)."""
    from epimodel.render import MitoticRounding, render

    tr = _FakeTrajectory()
    ppu = 40                                             # 1600 px per unit square
    plain, t0, _ = render(tr, pixels_per_unit=ppu)
    assert "footprint" not in t0
    movie, truth, stats = render(tr, pixels_per_unit=ppu, rounding=MitoticRounding(area=0.5))
    lab = movie.labels
    area = lambda f, c: int(np.count_nonzero(lab[f] == c + 1))   # noqa: E731 - labels are ids + 1
    frac = [area(f, 5) / 1600 for f in range(4)]
    assert frac[:2] == [1.0, 1.0]
    assert frac[2] == pytest.approx(0.75, abs=0.03) and frac[3] == pytest.approx(0.5, abs=0.03)
    # daughters (model area 0.5 each) start together at a x the mother's area, inside her
    # rounded footprint, and regrow to their polygons (800 px each) over two frames
    pair = (lab[4] == 21) | (lab[4] == 22)
    assert pair.sum() / 1600 == pytest.approx(0.5, abs=0.03)
    assert np.count_nonzero(pair & (lab[3] != 6)) <= 0.03 * pair.sum()
    assert area(5, 20) / 800 == pytest.approx(0.75, abs=0.03) and area(6, 20) == 800
    # the freed pixels went to the mother's 8 neighbours; the other cells are untouched
    n3 = np.bincount(lab[3].ravel(), minlength=23)[1:17]
    ring = [0, 1, 2, 4, 6, 8, 9, 10]
    assert (n3[ring] >= 1600).all() and n3[ring].sum() - 8 * 1600 == 1600 - area(3, 5)
    assert (np.delete(n3, ring + [5]) == 1600).all() and not (lab == 0).any()
    fp = truth.set_index(["frame", "cell_id"])["footprint"]
    assert fp[(3, 5)] == pytest.approx(0.5) and fp[(2, 5)] == pytest.approx(0.75) and fp[(1, 5)] == 1.0
    assert fp[(4, 20)] == pytest.approx(0.5) and fp[(5, 20)] == pytest.approx(0.75) and fp[(6, 20)] == 1.0
    assert (truth["area"] == t0["area"]).all()        # the model's areas are kept
    # rendered frames a rounding leaves alone are those of the plain render
    np.testing.assert_array_equal(movie.labels[0], plain.labels[0])
    # a (lo, hi) range is drawn per division, reproducibly
    m2, tr2, _ = render(tr, pixels_per_unit=10, rounding=MitoticRounding(seed=3))
    m3, _, _ = render(tr, pixels_per_unit=10, rounding=MitoticRounding(seed=3))
    np.testing.assert_array_equal(m2.labels, m3.labels)
    assert 0.4 <= tr2.set_index(["frame", "cell_id"])["footprint"][(3, 5)] <= 0.6
    for bad, match in (({"area": 0.0}, "area"), ({"area": (0.6, 0.4)}, "area"), ({"frames": 0}, "frames")):
        with pytest.raises(InputError, match=match):
            MitoticRounding(**bad)
    with pytest.raises(InputError, match="rounding must be"):
        render(tr, pixels_per_unit=10, rounding="yes")
