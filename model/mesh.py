"""Periodic half-edge mesh of a confluent 2D tissue.

The mesh is a set of flat NumPy arrays (no Python objects per vertex or edge) so numba
kernels can walk it directly:

* ``pos`` (V, 2) float64 -- vertex positions ``(x, y)`` in model length units. Positions are
  *not* wrapped inside the stepping loop; they are re-wrapped into ``[0, Lx) x [0, Ly)``
  during the periodic maintenance pass, and the per-half-edge image offsets are adjusted so
  that the geometry never changes.
* half-edge arrays (int32; compact index arrays keep large meshes in cache), length H = 2 E:
  ``he_origin`` (vertex the half-edge leaves), ``he_twin`` (opposite half-edge),
  ``he_next`` (next half-edge counter-clockwise around the same cell), ``he_cell``
  (cell on the left of the half-edge, as an *index* into the cell arrays) and
  ``he_off`` (H, 2) int8 -- the periodic image of the target vertex as seen from the
  origin vertex: the edge vector is ``pos[target] + he_off * box - pos[origin]``.
  ``he_off[twin] == -he_off``.
* ``cell_he`` (C,) one half-edge of each cell; ``cell_id`` (C,) the stable, never-reused
  cell id (the index of a cell may change only when cells are added, its id never does);
  ``vert_he`` (V,) one outgoing half-edge of each vertex.

Every vertex is exactly 3-valent (three outgoing half-edges, in three distinct cells).
The outgoing half-edges of a vertex are visited with ``h -> he_next[he_twin[h]]``
(clockwise); the previous half-edge of ``h`` in its cell is
``he_twin[he_next[he_twin[he_next[he_twin[h]]]]]``.

Construction: :func:`voronoi_mesh` (periodic Voronoi tessellation of random points,
optional Lloyd relaxation) and :func:`hexagonal_mesh` (the Voronoi tessellation of a
triangular lattice of generators, displaced by Gaussian noise). Both are built from
``scipy.spatial.Delaunay`` of 3 x 3 tiled copies of the generators; a Voronoi vertex is
identified across periodic images by its Delaunay triangle modulo a common lattice shift,
so no floating-point matching of coordinates is needed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from epitool.errors import InputError


@dataclass
class Mesh:
    """A periodic, 3-valent half-edge mesh (see the module docstring for the layout).

    Attributes
    ----------
    box : numpy.ndarray
        (2,) float64 box size ``[Lx, Ly]`` (model length units).
    pos : numpy.ndarray
        (V, 2) float64 vertex positions (not necessarily wrapped into the box).
    he_origin, he_twin, he_next, he_cell : numpy.ndarray
        (H,) int32 half-edge connectivity (module docstring).
    he_off : numpy.ndarray
        (H, 2) int8 periodic image of each half-edge's target seen from its origin.
    cell_he, cell_id : numpy.ndarray
        (C,) one half-edge of each cell; the stable, never-reused cell ids.
    vert_he : numpy.ndarray
        (V,) one outgoing half-edge of each vertex.
    next_id : int
        The first cell id not yet used: the next new cell (a division's daughter) gets it.
    meta : dict
        How the mesh was built (initial condition and its parameters); not saved by
        :meth:`to_dict`.
    """

    box: np.ndarray
    pos: np.ndarray
    he_origin: np.ndarray
    he_twin: np.ndarray
    he_next: np.ndarray
    he_cell: np.ndarray
    he_off: np.ndarray
    cell_he: np.ndarray
    cell_id: np.ndarray
    vert_he: np.ndarray
    next_id: int = 0
    meta: dict = field(default_factory=dict)

    ARRAYS = ("box", "pos", "he_origin", "he_twin", "he_next", "he_cell", "he_off",
              "cell_he", "cell_id", "vert_he")

    @property
    def n_cells(self) -> int:
        """Number of cells C."""
        return int(self.cell_he.shape[0])

    @property
    def n_vertices(self) -> int:
        """Number of vertices V (``2 C`` on the torus, every vertex being 3-valent)."""
        return int(self.pos.shape[0])

    @property
    def n_half_edges(self) -> int:
        """Number of half-edges H (``2 E = 6 C``)."""
        return int(self.he_origin.shape[0])

    def copy(self) -> "Mesh":
        """A deep copy (every array copied, ``meta`` shallow-copied).

        Returns
        -------
        Mesh
            An independent mesh: in-place kernels on it leave ``self`` untouched.
        """
        return Mesh(**{k: getattr(self, k).copy() for k in self.ARRAYS},
                    next_id=self.next_id, meta=dict(self.meta))

    def to_dict(self) -> dict:
        """The mesh as plain arrays, for ``numpy.savez`` (checkpoints).

        Returns
        -------
        dict
            ``{name: array}`` for every name in :attr:`ARRAYS` (the arrays themselves, not
            copies) plus ``"next_id"`` as a 0-d array; ``meta`` is not included.
        """
        d = {k: getattr(self, k) for k in self.ARRAYS}
        d["next_id"] = np.array(self.next_id)
        return d

    @classmethod
    def from_dict(cls, d) -> "Mesh":
        """Rebuild a mesh written by :meth:`to_dict`.

        Parameters
        ----------
        d : mapping
            ``{name: array}`` with every name of :attr:`ARRAYS` and ``"next_id"`` (e.g. an
            opened ``.npz`` file).

        Returns
        -------
        Mesh
            A mesh owning copies of the arrays.
        """
        return cls(**{k: np.array(d[k]) for k in cls.ARRAYS}, next_id=int(d["next_id"]))

    # ---- geometry helpers (NumPy, not for the hot loop) --------------------------------
    def edge_vectors(self) -> np.ndarray:
        """Edge vector of every half-edge, periodic image included.

        Returns
        -------
        numpy.ndarray
            (H, 2) float64 ``pos[target] + he_off * box - pos[origin]``.
        """
        tgt = self.he_origin[self.he_twin]
        return self.pos[tgt] + self.he_off * self.box - self.pos[self.he_origin]

    def cell_polygons(self) -> list[np.ndarray]:
        """Outline of every cell, unwrapped across the periodic boundary.

        Returns
        -------
        list of numpy.ndarray
            One (n_c, 2) array per cell index: its vertex coordinates counter-clockwise,
            starting at ``pos[he_origin[cell_he[c]]]`` and continuing by edge vectors (so a
            cell crossing the box edge is one connected polygon, partly outside the box).
        """
        d = self.edge_vectors()
        out = []
        for c in range(self.n_cells):
            h0 = h = self.cell_he[c]
            p = self.pos[self.he_origin[h0]].copy()
            pts = []
            while True:
                pts.append(p.copy())
                p = p + d[h]
                h = self.he_next[h]
                if h == h0:
                    break
            out.append(np.array(pts))
        return out

    def cell_half_edges(self, c: int) -> list[int]:
        """Half-edges of one cell, counter-clockwise from ``cell_he[c]``.

        Parameters
        ----------
        c : int
            Cell index (not id).

        Returns
        -------
        list of int
            The cell's half-edge indices in ``he_next`` order (its side count is the length).
        """
        h0 = h = int(self.cell_he[c])
        out = []
        while True:
            out.append(h)
            h = int(self.he_next[h])
            if h == h0:
                return out


# ---------------------------------------------------------------------------------------
# construction
# ---------------------------------------------------------------------------------------

def box_for(n_cells: int, density: float = 1.0, aspect: float = 1.0) -> np.ndarray:
    """Box ``[Lx, Ly]`` holding ``n_cells`` at ``density`` cells per unit area with
    ``Lx / Ly = aspect``."""
    area = n_cells / density
    ly = np.sqrt(area / aspect)
    return np.array([aspect * ly, ly], dtype=np.float64)


def _circumcenters(p: np.ndarray) -> np.ndarray:
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    bx, by = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    cx, cy = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
    d = 2.0 * (bx * cy - by * cx)
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    ux = (cy * b2 - by * c2) / d
    uy = (bx * c2 - cx * b2) / d
    return np.stack([a[:, 0] + ux, a[:, 1] + uy], axis=1)


def _periodic_voronoi(points: np.ndarray, box: np.ndarray):
    """Half-edge arrays of the periodic Voronoi tessellation of ``points`` (n, 2) in ``box``.

    The generators plus their periodic images within a margin of the box are triangulated
    (Delaunay); a Voronoi vertex is a Delaunay triangle, identified across images by its
    three (generator, image) members modulo a common shift (integer arithmetic, no
    coordinate matching). Vectorised: ~1 s per 10^4 cells.
    """
    from scipy.spatial import Delaunay

    n = points.shape[0]
    spacing = np.sqrt(box[0] * box[1] / n)
    margin = np.minimum(6.0 * spacing, box)
    parts_p, parts_i, parts_s = [points], [np.arange(n)], [np.zeros((n, 2), np.int64)]
    for sx in (-1, 0, 1):
        for sy in (-1, 0, 1):
            if sx == 0 and sy == 0:
                continue
            q = points + np.array([sx, sy]) * box
            keep = ((q[:, 0] > -margin[0]) & (q[:, 0] < box[0] + margin[0])
                    & (q[:, 1] > -margin[1]) & (q[:, 1] < box[1] + margin[1]))
            parts_p.append(q[keep])
            parts_i.append(np.flatnonzero(keep))
            parts_s.append(np.tile(np.array([sx, sy], np.int64), (int(keep.sum()), 1)))
    tiled = np.concatenate(parts_p)
    gen_idx = np.concatenate(parts_i)
    gen_img = np.concatenate(parts_s)
    tri = Delaunay(tiled).simplices
    tri = tri[(tri < n).any(axis=1)]
    cc = _circumcenters(tiled[tri])
    T = tri.shape[0]
    idx = gen_idx[tri]            # (T, 3)
    img = gen_img[tri]            # (T, 3, 2)

    # canonical representative: anchor each member at image 0, sort, take the smallest
    best = None
    anchor = np.zeros(T, np.int64)
    for k in range(3):
        rel = img - img[:, k:k + 1, :] + 2
        if (rel < 0).any() or (rel > 4).any():
            raise InputError("periodic Voronoi construction failed: box too small for the cell count")
        rep = np.sort(idx * 25 + rel[:, :, 0] * 5 + rel[:, :, 1], axis=1)
        if best is None:
            best = rep
            continue
        better = ((rep[:, 0] < best[:, 0])
                  | ((rep[:, 0] == best[:, 0]) & (rep[:, 1] < best[:, 1]))
                  | ((rep[:, 0] == best[:, 0]) & (rep[:, 1] == best[:, 1]) & (rep[:, 2] < best[:, 2])))
        best = np.where(better[:, None], rep, best)
        anchor = np.where(better, k, anchor)
    shift = img[np.arange(T), anchor]                          # (T, 2)
    _, first, tri_vert = np.unique(best, axis=0, return_index=True, return_inverse=True)
    tri_vert = tri_vert.ravel()
    vpos = cc[first] - shift[first] * box
    vpos = vpos - np.floor(vpos / box) * box
    V = vpos.shape[0]

    # per central cell: its triangles sorted by angle around the generator
    t_of, j_of = np.nonzero(tri < n)
    cell = tri[t_of, j_of]
    ang = np.arctan2(cc[t_of, 1] - points[cell, 1], cc[t_of, 0] - points[cell, 0])
    order = np.lexsort((ang, cell))
    t_of, cell = t_of[order], cell[order]
    counts = np.bincount(cell, minlength=n)
    ptr = np.concatenate([[0], np.cumsum(counts)])
    verts = tri_vert[t_of]
    imgs = np.rint((cc[t_of] - vpos[verts]) / box).astype(np.int64)   # vertex image in the cell frame
    H = verts.shape[0]
    pos_in_cell = np.arange(H) - ptr[cell]
    nxt = np.where(pos_in_cell + 1 == counts[cell], ptr[cell], np.arange(H) + 1)
    he_origin = verts.astype(np.int64)
    he_cell = cell.astype(np.int64)
    he_next = nxt.astype(np.int64)
    he_off = imgs[nxt] - imgs
    tgt = verts[nxt]
    if np.abs(he_off).max(initial=0) > 2:
        raise InputError("periodic Voronoi construction failed: box too small for the cell count")
    code = ((he_origin * V + tgt) * 5 + he_off[:, 0] + 2) * 5 + he_off[:, 1] + 2
    tcode = ((tgt * V + he_origin) * 5 - he_off[:, 0] + 2) * 5 - he_off[:, 1] + 2
    srt = np.argsort(code, kind="stable")
    k = np.searchsorted(code[srt], tcode)
    k = np.minimum(k, H - 1)
    he_twin = srt[k]
    if (code[he_twin] != tcode).any() or np.unique(code).size != H:
        raise InputError("periodic Voronoi construction failed (degenerate generators: "
                         "add noise, or use more cells)")
    cell_he = ptr[:-1].astype(np.int64)
    vert_he = np.empty(V, dtype=np.int64)
    vert_he[he_origin] = np.arange(H)
    return vpos, he_origin, he_twin, he_next, he_cell, he_off, cell_he, vert_he


def _spatial_order(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Boustrophedon order over rows one cell high: neighbouring cells get nearby indices,
    so the kernels' memory accesses stay local (cache) at large N."""
    n = points.shape[0]
    rows = max(1, int(round(np.sqrt(n * box[1] / box[0]))))
    r = np.minimum((points[:, 1] / box[1] * rows).astype(np.int64), rows - 1)
    x = np.where(r % 2 == 0, points[:, 0], -points[:, 0])
    return np.lexsort((x, r))


def _mesh_from_points(points: np.ndarray, box: np.ndarray) -> Mesh:
    points = points[_spatial_order(points, box)]
    pos, ho, ht, hn, hc, hoff, che, vhe = _periodic_voronoi(points, box)
    # number vertices in order of first use by the (spatially ordered) cells
    _, first = np.unique(ho, return_index=True)
    perm = np.argsort(first, kind="stable")
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    pos = pos[perm]
    ho = inv[ho]
    vhe = np.empty(pos.shape[0], dtype=np.int64)
    vhe[ho] = np.arange(ho.size)
    n = che.shape[0]
    r1 = hn[ht]
    r2 = hn[ht[r1]]
    if ((hc == hc[r1]) | (hc == hc[r2]) | (hc[r1] == hc[r2])).any():
        raise InputError(
            f"box {box[0]:.3g} x {box[1]:.3g} is too narrow for {n} cells: a cell touches its own "
            "periodic image; use more cells or an aspect ratio closer to 1")
    i32 = np.int32
    m = Mesh(box=box.astype(np.float64), pos=np.ascontiguousarray(pos, dtype=np.float64),
             he_origin=ho.astype(i32), he_twin=ht.astype(i32), he_next=hn.astype(i32),
             he_cell=hc.astype(i32), he_off=hoff.astype(np.int8), cell_he=che.astype(i32),
             cell_id=np.arange(n, dtype=np.int64), vert_he=vhe.astype(i32), next_id=n)
    return m


def _lloyd(points: np.ndarray, box: np.ndarray, iterations: int) -> np.ndarray:
    for _ in range(iterations):
        m = _mesh_from_points(points, box)
        cen = cell_centroids(m)
        # centroid of the polygon in the frame of its first vertex; bring it next to its generator
        d = cen - points
        d -= np.round(d / box) * box
        points = np.mod(points + d, box)
    return points


def _as_rng(seed):
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def voronoi_mesh(n_cells: int, density: float = 1.0, aspect: float = 1.0, seed=0,
                 lloyd: int = 0) -> Mesh:
    """Periodic Voronoi tessellation of ``n_cells`` uniformly random points.

    Parameters
    ----------
    n_cells : int, >= 4
    density : float
        Cells per unit area; the box area is ``n_cells / density``.
    aspect : float
        ``Lx / Ly`` of the box.
    seed : int or numpy.random.Generator
    lloyd : int
        Number of Lloyd iterations (generators moved to their cell centroids).
    """
    if n_cells < 4:
        raise InputError(f"a periodic Voronoi tissue needs at least 4 cells, got {n_cells}")
    if not (density > 0 and aspect > 0):
        raise InputError(f"density and aspect must be > 0 (got {density}, {aspect})")
    rng = _as_rng(seed)
    box = box_for(n_cells, density, aspect)
    pts = rng.random((n_cells, 2)) * box
    if lloyd:
        pts = _lloyd(pts, box, int(lloyd))
    m = _mesh_from_points(pts, box)
    m.meta = {"initial": "voronoi", "lloyd": int(lloyd)}
    return m


def hexagonal_mesh(n_cells: int, density: float = 1.0, aspect: float = 1.0, noise: float = 0.0,
                   seed=0) -> Mesh:
    """Hexagonal (honeycomb) tissue, optionally disordered.

    The generators form a triangular lattice of ``nx`` columns and ``ny`` (even) rows with
    ``nx * ny == n_cells``, chosen so the box aspect is closest to ``aspect``; the box is
    then sized so that hexagons are *regular* and the density is exact (so the realised
    aspect ``Lx/Ly = nx / (ny sqrt(3)/2)`` is only close to the requested one -- the
    decision that keeps the zero-noise ground state a regular honeycomb). ``noise`` is
    the standard deviation of a Gaussian displacement of each generator, in units of the
    lattice spacing; the tiling is the periodic Voronoi tessellation of those generators.
    """
    if n_cells < 4:
        raise InputError(f"a periodic hexagonal tissue needs at least 4 cells, got {n_cells}")
    best = None
    for ny in range(2, n_cells + 1, 2):
        if n_cells % ny:
            continue
        nx = n_cells // ny
        if nx < 2:
            continue
        a = nx / (ny * np.sqrt(3) / 2)
        score = abs(np.log(a / aspect))
        if best is None or score < best[0]:
            best = (score, nx, ny)
    if best is None:
        raise InputError(f"n_cells={n_cells} cannot be arranged as nx x ny hexagons with ny even "
                         "(choose an even cell count such as 100, 400, 1000)")
    _, nx, ny = best
    s = np.sqrt(2.0 / (np.sqrt(3) * density))  # generator spacing: hexagon area = 1/density
    box = np.array([nx * s, ny * s * np.sqrt(3) / 2])
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    x = (ii + 0.5 * (jj % 2) + 0.25) * s
    y = (jj + 0.5) * s * np.sqrt(3) / 2
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    if noise:
        pts = pts + _as_rng(seed).normal(0.0, noise * s, pts.shape)
        pts = np.mod(pts, box)
    m = _mesh_from_points(pts, box)
    m.meta = {"initial": "hexagonal", "noise": float(noise), "nx": nx, "ny": ny}
    return m


# ---------------------------------------------------------------------------------------
# NumPy geometry and invariants (for construction, tests and per-frame checks)
# ---------------------------------------------------------------------------------------

def cell_centroids(m: Mesh) -> np.ndarray:
    """(C, 2) polygon centroids, wrapped into the box."""
    out = np.empty((m.n_cells, 2))
    for c, p in enumerate(m.cell_polygons()):
        q = np.roll(p, -1, axis=0)
        cr = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
        a = 0.5 * cr.sum()
        out[c] = ((p + q) * cr[:, None]).sum(0) / (6 * a)
    return np.mod(out, m.box)


class InvariantError(RuntimeError):
    """The mesh violates one of its invariants (a bug, or an integration blow-up)."""


def check_invariants(m: Mesh, rtol: float = 1e-9) -> dict:
    """Check every mesh invariant; raise :class:`InvariantError` naming the first failure.

    Checked: twin symmetry (``twin[twin[h]] == h``, ``twin != h``, opposite offsets, twin
    starts where ``h`` ends), ``next`` is a permutation whose cycles are exactly the cells
    (``he_cell`` constant along each cycle, ``cell_he`` in its cell), every vertex has
    exactly three outgoing half-edges in three distinct cells, every cell has >= 3 sides,
    every polygon closes (offsets sum to zero around the cell), V - E + F = 0 (torus),
    all areas > 0 and sum of areas = box area to ``rtol``. Returns a summary dict.
    """
    H, V, C = m.n_half_edges, m.n_vertices, m.n_cells
    ho, ht, hn, hc, hoff = m.he_origin, m.he_twin, m.he_next, m.he_cell, m.he_off
    idx = np.arange(H)
    if H % 2:
        raise InvariantError(f"odd number of half-edges ({H})")
    if (ht[ht] != idx).any() or (ht == idx).any():
        raise InvariantError("twin is not an involution without fixed points")
    if (hoff[ht] != -hoff).any():
        raise InvariantError("twin offsets are not opposite")
    if (ho[ht] != ho[hn]).any():
        raise InvariantError("a twin does not start where its half-edge ends")
    if np.unique(hn).size != H:
        raise InvariantError("next is not a permutation")
    if (hc[hn] != hc).any():
        raise InvariantError("next leaves the cell")
    if (hc[m.cell_he] != np.arange(C)).any():
        raise InvariantError("cell_he points to a half-edge of another cell")
    if (ho[m.vert_he] != np.arange(V)).any():
        raise InvariantError("vert_he points to a half-edge of another vertex")
    deg = np.bincount(ho, minlength=V)
    if (deg != 3).any():
        v = int(np.flatnonzero(deg != 3)[0])
        raise InvariantError(f"vertex {v} has {deg[v]} edges (must be 3-valent)")
    # rotation around each vertex: next[twin[h]] must return to h after 3 steps, 3 cells
    r1 = hn[ht]
    r2 = hn[ht[r1]]
    r3 = hn[ht[r2]]
    if (r3 != idx).any():
        raise InvariantError("vertex rotation does not close after three half-edges")
    if ((hc == hc[r1]) | (hc == hc[r2]) | (hc[r1] == hc[r2])).any():
        raise InvariantError("a vertex touches the same cell twice")
    sides = np.bincount(hc, minlength=C)
    if (sides < 3).any():
        c = int(np.flatnonzero(sides < 3)[0])
        raise InvariantError(f"cell index {c} (id {m.cell_id[c]}) has {sides[c]} sides")
    # walk every cell's next-cycle at once from cell_he: it must return after exactly
    # `sides` steps (so the cycles are the cells), and the image offsets must sum to zero
    cur = m.cell_he.copy()
    length = np.zeros(C, dtype=np.int64)
    open_ = np.ones(C, dtype=bool)
    for _ in range(int(sides.max())):
        cur = hn[cur]
        length += open_
        open_ &= cur != m.cell_he
    if open_.any() or (length != sides).any():
        c = int(np.flatnonzero(open_ | (length != sides))[0])
        raise InvariantError(f"cell index {c}: its next cycle does not have its {sides[c]} half-edges")
    wind = np.stack([np.bincount(hc, weights=hoff[:, k], minlength=C) for k in range(2)], axis=1)
    if wind.any():
        c = int(np.flatnonzero(wind.any(1))[0])
        raise InvariantError(f"cell index {c} (id {m.cell_id[c]}) does not close (winds around the torus)")
    E = H // 2
    if V - E + C != 0:
        raise InvariantError(f"Euler characteristic V - E + F = {V - E + C} != 0")
    if np.unique(m.cell_id).size != C:
        raise InvariantError("cell ids are not unique")
    area = _walk_areas(m, sides)
    if not np.isfinite(m.pos).all():
        raise InvariantError("non-finite vertex position")
    if (area <= 0).any():
        c = int(np.argmin(area))
        raise InvariantError(f"cell id {m.cell_id[c]} has non-positive area {area[c]:.3g}")
    box_area = float(m.box[0] * m.box[1])
    if abs(area.sum() - box_area) > rtol * box_area:
        raise InvariantError(f"sum of areas {area.sum():.15g} != box area {box_area:.15g}")
    return {"V": V, "E": E, "F": C, "min_area": float(area.min()), "area_sum": float(area.sum())}


def _walk_areas(m: Mesh, sides: np.ndarray) -> np.ndarray:
    """(C,) signed cell areas: the shoelace formula in each cell's own frame, all cells at once.

    The k-th vertex of a cell, relative to its first vertex, is the sum of the cell's first k
    edge vectors; walking the cells in lock-step (``sides.max()`` vectorised steps) keeps
    this module free of the numba kernels (and of :mod:`epimodel.mechanics`, which imports
    it). Agrees with :func:`epimodel.mechanics.geometry` to rounding
    (tests/test_model_invariants.py).
    """
    d = m.edge_vectors()
    C = m.n_cells
    cur = m.cell_he.astype(np.int64)
    r = np.zeros((C, 2))
    twice = np.zeros(C)
    for k in range(int(sides.max()) if C else 0):
        live = k < sides
        dh = d[cur]
        twice += np.where(live, r[:, 0] * dh[:, 1] - r[:, 1] * dh[:, 0], 0.0)
        r += np.where(live[:, None], dh, 0.0)
        cur = m.he_next[cur]
    return 0.5 * twice


def polygon_areas(m: Mesh) -> np.ndarray:
    out = np.empty(m.n_cells)
    for c, p in enumerate(m.cell_polygons()):
        q = np.roll(p - p[0], -1, axis=0)
        r = p - p[0]
        out[c] = 0.5 * (r[:, 0] * q[:, 1] - q[:, 0] * r[:, 1]).sum()
    return out


# ---------------------------------------------------------------------------------------
# T2: extrusion of a cell (NumPy; rare, between step blocks)
# ---------------------------------------------------------------------------------------

#: event kind of a T2 extrusion: ``(step, 5, extruded id, the ids of the three cells that
#: meet at the new vertex)``
T2_EVENT = 5


#: at most this many cells go in one cascade (:meth:`_T2Work.extrude_cascade`): a crushed
#: cell whose T2 alone would crush a neighbour is extruded together with the neighbours its
#: collapse crushes
CASCADE_LIMIT = 6


class _T2Work:
    """Mutable int64/float64 copies of a mesh's arrays, with alive masks, for T2s."""

    def __init__(self, m: Mesh):
        self.box = m.box
        self.pos = m.pos.astype(np.float64, copy=True)
        self.ho = m.he_origin.astype(np.int64)
        self.ht = m.he_twin.astype(np.int64)
        self.hn = m.he_next.astype(np.int64)
        self.hc = m.he_cell.astype(np.int64)
        self.hoff = m.he_off.astype(np.int64)
        self.che = m.cell_he.astype(np.int64)
        self.vhe = m.vert_he.astype(np.int64)
        self.sides = np.bincount(self.hc, minlength=m.n_cells).astype(np.int64)
        self.alive_c = np.ones(m.n_cells, bool)
        self.alive_v = np.ones(m.n_vertices, bool)
        self.alive_h = np.ones(m.n_half_edges, bool)

    _FIELDS = ("pos", "ho", "ht", "hn", "hc", "hoff", "che", "vhe", "sides", "alive_c",
               "alive_v", "alive_h")

    def snapshot(self) -> dict:
        return {k: getattr(self, k).copy() for k in self._FIELDS}

    def restore(self, snap: dict) -> None:
        """Back to ``snap`` (copied: one snapshot may be restored more than once)."""
        for k, v in snap.items():
            setattr(self, k, v.copy())

    def prev(self, h: int) -> int:
        ht, hn = self.ht, self.hn
        return int(ht[hn[ht[hn[ht[h]]]]])

    def cell_edges(self, c: int) -> list[int]:
        h0 = h = int(self.che[c])
        out = []
        while True:
            out.append(h)
            h = int(self.hn[h])
            if h == h0:
                return out

    def vec(self, h: int) -> np.ndarray:
        return (self.pos[self.ho[self.hn[h]]] + self.hoff[h] * self.box) - self.pos[self.ho[h]]

    def area(self, c: int) -> float:
        """Shoelace area of cell ``c`` in the frame of its first vertex (as the kernels)."""
        px = py = a = 0.0
        for h in self.cell_edges(c):
            dx, dy = self.vec(h)
            a += px * dy - py * dx
            px += dx
            py += dy
        return 0.5 * a

    def shift_vertex(self, v: int, s) -> None:
        """Store ``v`` ``s`` box images further (offsets adjusted; geometry unchanged)."""
        self.pos[v] += s * self.box
        h0 = h = int(self.vhe[v])
        while True:
            self.hoff[h] += s
            self.hoff[self.ht[h]] -= s
            h = int(self.hn[self.ht[h]])
            if h == h0:
                break

    def flip_out(self, h: int) -> None:
        """T1 on the edge of half-edge ``h`` (cell c1 = he_cell[h]) with both new vertices
        placed at the edge's midpoint: c1 and its neighbour across ``h`` lose the edge,
        the cells at its two ends gain the new (zero-length) edge. The origin of ``h``
        stays a vertex of c1; its target leaves c1. Same rewiring as kernels._t1."""
        ho, ht, hn, hc, che, vhe = self.ho, self.ht, self.hn, self.hc, self.che, self.vhe
        t = int(ht[h])
        c1, c2 = int(hc[h]), int(hc[t])
        p1, n1, p2, n2 = self.prev(h), int(hn[h]), self.prev(t), int(hn[t])
        tp1, tn1, tp2, tn2 = int(ht[p1]), int(ht[n1]), int(ht[p2]), int(ht[n2])
        c3, c4 = int(hc[tp1]), int(hc[tn1])
        a, b = int(ho[h]), int(ho[t])
        mid = self.pos[a] + 0.5 * self.vec(h)
        if self.hoff[h].any():  # b into a's periodic frame
            self.shift_vertex(b, self.hoff[h].copy())
        ho[n1], ho[n2] = a, b
        hn[p1], hn[p2] = n1, n2
        hn[tn2], hn[t], hn[tn1], hn[h] = t, tp1, h, tp2
        hc[t], hc[h] = c3, c4
        che[c1], che[c2] = p1, p2
        vhe[a], vhe[b] = h, t
        self.pos[a] = mid
        self.pos[b] = mid
        self.sides[[c1, c2]] -= 1
        self.sides[[c3, c4]] += 1

    def collapse_triangle(self, c: int):
        """Collapse the 3-sided cell ``c`` to one vertex at the mean of its corners; its
        three neighbours each lose the edge they shared with it. Returns the neighbours, or
        None (nothing changed) if they are not three distinct cells of >= 4 sides."""
        ho, ht, hn, hc = self.ho, self.ht, self.hn, self.hc
        g = self.cell_edges(c)
        tw = [int(ht[x]) for x in g]
        nb = [int(hc[x]) for x in tw]
        if len(set(nb)) != 3 or c in nb or min(self.sides[nb]) < 4:
            return None
        t = [int(ho[x]) for x in g]
        x = [int(hn[y]) for y in tw]          # the external edge leaving each corner
        d0, d1 = self.vec(g[0]), self.vec(g[1])
        X = self.pos[t[0]] + (2.0 * d0 + d1) / 3.0
        s = [np.zeros(2, np.int64), self.hoff[g[0]].copy(), self.hoff[g[0]] + self.hoff[g[1]]]
        for i in range(3):
            hn[ht[x[(i + 1) % 3]]] = x[i]      # neighbour i: skip the shared edge
        for i in (1, 2):
            ho[x[i]] = t[0]
            self.hoff[x[i]] += s[i]
            self.hoff[ht[x[i]]] -= s[i]
        self.pos[t[0]] = X
        self.vhe[t[0]] = x[0]
        for i in range(3):
            if self.che[nb[i]] == tw[i]:
                self.che[nb[i]] = x[i]
        self.sides[nb] -= 1
        self.sides[c] = 0
        self.alive_c[c] = False
        self.alive_v[[t[1], t[2]]] = False
        self.alive_h[g + tw] = False
        return nb

    #: the orders in which :meth:`extrude` picks the edges to flip, tried in turn:
    #: "shortest" (the least change of geometry), "most_sides" (the neighbour with the most
    #: sides loses one: others may need theirs) and "grow_few" (the edge whose two end
    #: cells -- they gain a side -- have the fewest sides first: a three-sided neighbour
    #: left next to the final triangle would block its collapse; Figure 1a seed 3 at
    #: t = 809, a crushed 5-gon beside a healthy triangle of area 0.31)
    ORDERS = ("shortest", "most_sides", "grow_few")

    def extrude(self, c: int, order: str = "shortest", check: bool = True):
        """Reduce ``c`` to a triangle by flips (edges picked by ``order``, see
        :attr:`ORDERS`), then collapse it. Returns the three cells of the new vertex, or
        None (the arrays may be half-changed: restore a snapshot). With ``check`` False a
        neighbour left with a non-positive area is accepted (the cascade below extrudes it
        in turn)."""
        ht, hc, hn = self.ht, self.hc, self.hn
        nbs = [int(hc[ht[h]]) for h in self.cell_edges(c)]
        if len(set(nbs)) != len(nbs) or c in nbs:
            return None  # a neighbour across two edges (tiny tissues only)
        while self.sides[c] > 3:
            cand = [h for h in self.cell_edges(c) if self.sides[hc[ht[h]]] >= 4]
            if not cand:
                return None
            if order == "shortest":
                h = min(cand, key=lambda e: (float(np.hypot(*self.vec(e))), e))
            elif order == "most_sides":
                h = min(cand, key=lambda e: (-int(self.sides[hc[ht[e]]]), e))
            else:  # grow_few: the cells across the edges before and after e gain a side
                h = min(cand, key=lambda e: (min(int(self.sides[hc[ht[self.prev(e)]]]),
                                                 int(self.sides[hc[ht[hn[e]]]])),
                                             float(np.hypot(*self.vec(e))), e))
            self.flip_out(h)
        nb = self.collapse_triangle(c)
        if nb is None or (check and not all(self.area(n) > 0.0 for n in nbs)):
            return None
        return nb

    def extrude_cascade(self, c: int, below: float, limit: int):
        """Extrude ``c`` when no T2 of it alone keeps its neighbours valid (the fallback of
        :func:`extrude_cells`): every neighbour the T2 leaves at or below the area
        ``below`` (or inside out) is extruded next, and so on until none is left. Such
        cells are found where the tissue is crushed and tangled (Figure 1a at n ~ 5: a
        9-sided cell turned inside out whose collapse inverts a small neighbour). Returns
        ``[(cell, the three cells of its new vertex), ...]`` in extrusion order, or None
        when more than ``limit`` cells would go or a member cannot be reduced to a triangle
        with three distinct neighbours of four or more sides (two adjacent triangles, a
        neighbour across two edges): the arrays may then be half-changed (restore a
        snapshot)."""
        ht, hc = self.ht, self.hc
        out, stack = [], [c]
        while stack:
            x = stack[-1]
            if not self.alive_c[x]:
                stack.pop()
                continue
            if len(out) >= limit:
                return None
            nbs = [int(hc[ht[h]]) for h in self.cell_edges(x)]
            snap = self.snapshot()
            nb = None
            for order in self.ORDERS:
                nb = self.extrude(x, order, check=False)
                if nb is not None:
                    break
                self.restore(snap)
            if nb is None:
                return None
            stack.pop()
            out.append((x, nb))
            for n in dict.fromkeys(nbs):
                if self.alive_c[n] and n not in stack and not (self.area(n) > below):
                    stack.append(n)
        return out


def extrude_cells(mesh: Mesh, cells, step: int = 0, below: float | None = None,
                  cascade: int = CASCADE_LIMIT):
    """T2 transitions: remove the cells with indices ``cells`` from ``mesh``.

    Each cell is first reduced to a triangle by T1s on its own edges (shortest first; the
    neighbour across the edge loses it, the two cells at its ends gain the new edge, whose
    two vertices are placed at the old edge's midpoint, so only the cell's own corners
    move), then the triangle is collapsed to one vertex at the mean of its corners: its
    three neighbours lose the edge they shared with it and meet at the new vertex. Only the
    extruded cell's vertices move, so the cells that are not its neighbours keep their
    areas exactly and its area goes to its neighbours (the tiling still covers the box).
    The cell may have any area, a non-positive one included (a cell turned inside out by
    a repair). When the T2 would leave a neighbour with fewer than three sides or a
    non-positive area, the flips are tried again in two other orders (first the edge whose
    neighbour has the most sides, then the edge whose end cells have the fewest: they gain
    a side, so a three-sided neighbour stops blocking the collapse; ``_T2Work.ORDERS``);
    when all fail, the cell goes in a cascade: every neighbour its
    collapse leaves at or below ``below`` (0 if not given) is extruded after it, and so on,
    up to ``cascade`` cells (each cascade member is its own T2 event, at the same step).
    This is the tyssue/Farhadifar rule (a cell below the threshold area goes) applied to
    the cells the first T2 crushes: it happens only where the tissue is crushed and
    tangled, and a run without it would stop there (Figure 1a, seeds 1 and 2, at t ~ 2000).
    A T2 is refused (the mesh left as it was for that cell) when a neighbour would be left
    with fewer than three sides, the cascade needs more than ``cascade`` cells, or a cell
    touches one neighbour across two edges.
    The new vertex is not relaxed here; the stepper's next upkeep repairs any fold it
    leaves.

    Parameters
    ----------
    mesh : Mesh
        Not modified.
    cells : sequence of int
        Cell indices, extruded in this order.
    step : int
        Step number written into the events.
    below : float, optional
        Extrude a listed cell only if its area, recomputed just before its T2 (an earlier
        T2 in the same call may have given it area), is still below this value; also
        the area at or below which a neighbour joins a cascade.
    cascade : int
        The most cells one cascade may extrude (0: no cascade, a T2 that crushes a
        neighbour is refused).

    Returns
    -------
    new_mesh : Mesh
        The mesh without the extruded cells (the other cells keep their order and ids;
        vertices and half-edges renumbered in order).
    keep : numpy.ndarray
        (C',) int64 indices (in ``mesh``) of the cells of ``new_mesh``, ascending.
    events : numpy.ndarray
        (k, 6) int64 ``(step, T2_EVENT, extruded id, ids of the three cells at the new
        vertex)``.
    refused : numpy.ndarray
        int64 indices (in ``mesh``) of the listed cells whose T2 was refused.
    """
    w = _T2Work(mesh)
    events, refused = [], []
    for c in (int(x) for x in cells):
        if not w.alive_c[c]:
            continue
        if below is not None and w.area(c) >= below:
            continue
        nb, snap = None, w.snapshot()
        for order in _T2Work.ORDERS:
            nb = w.extrude(c, order)
            if nb is not None:
                break
            w.restore(snap)
        if nb is not None:
            events.append((step, T2_EVENT, int(mesh.cell_id[c]), *(int(mesh.cell_id[n]) for n in nb)))
            continue
        done = w.extrude_cascade(c, 0.0 if below is None else below, cascade)
        if done is None:
            w.restore(snap)
            refused.append(c)
            continue
        for x, nb in done:
            events.append((step, T2_EVENT, int(mesh.cell_id[x]), *(int(mesh.cell_id[n]) for n in nb)))
    keep = np.flatnonzero(w.alive_c)
    ev = np.array(events, dtype=np.int64).reshape(-1, 6)
    if len(keep) == mesh.n_cells:
        return mesh.copy(), keep, ev, np.array(refused, dtype=np.int64)
    vkeep, hkeep = np.flatnonzero(w.alive_v), np.flatnonzero(w.alive_h)
    cmap = np.full(mesh.n_cells, -1, np.int64)
    cmap[keep] = np.arange(len(keep))
    vmap = np.full(mesh.n_vertices, -1, np.int64)
    vmap[vkeep] = np.arange(len(vkeep))
    hmap = np.full(mesh.n_half_edges, -1, np.int64)
    hmap[hkeep] = np.arange(len(hkeep))
    i32 = mesh.he_origin.dtype
    out = Mesh(box=mesh.box.copy(), pos=np.ascontiguousarray(w.pos[vkeep]),
               he_origin=vmap[w.ho[hkeep]].astype(i32), he_twin=hmap[w.ht[hkeep]].astype(i32),
               he_next=hmap[w.hn[hkeep]].astype(i32), he_cell=cmap[w.hc[hkeep]].astype(i32),
               he_off=w.hoff[hkeep].astype(mesh.he_off.dtype),
               cell_he=hmap[w.che[keep]].astype(mesh.cell_he.dtype),
               cell_id=mesh.cell_id[keep].copy(), vert_he=hmap[w.vhe[vkeep]].astype(mesh.vert_he.dtype),
               next_id=mesh.next_id, meta=dict(mesh.meta))
    return out, keep, ev, np.array(refused, dtype=np.int64)

