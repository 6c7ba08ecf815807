"""Synthetic tissues with known ground truth, for tests, benchmarks and sample data.

These are *not* the vertex model (that is :mod:`epimodel`): they are quick label images
whose cells, neighbours and motions are known exactly, used to check the analysis.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError


def _rng(seed):
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def voronoi_labels(shape, points, periodic: bool = False, gap: int = 0,
                   labels=None) -> np.ndarray:
    """Rasterise the Voronoi tessellation of ``points`` into a label image.

    Parameters
    ----------
    shape : (int, int)
        ``(Y, X)`` of the image.
    points : ndarray (N, 2) float
        Seed positions ``(y, x)`` in pixels.
    periodic : bool
        Tessellate on the torus of size ``shape`` (cells wrap around the borders).
    gap : int
        Width in pixels of background lines drawn between cells (0 = touching cells).
    labels : ndarray (N,) int, optional
        Label of each seed (default ``1..N``).

    Returns
    -------
    ndarray (Y, X) int32 (int64 if a label needs it); 0 where ``gap`` lines are drawn.
    """
    ny, nx = int(shape[0]), int(shape[1])
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise InputError(f"points must be (N, 2) with N >= 1; got {pts.shape}")
    lab = np.arange(1, len(pts) + 1) if labels is None else np.asarray(labels)
    dtype = np.int32 if lab.max(initial=0) < 2**31 else np.int64
    yy, xx = np.mgrid[0:ny, 0:nx]
    grid = np.column_stack([yy.ravel() + 0.0, xx.ravel() + 0.0])
    if periodic:
        tree = cKDTree(np.mod(pts, [ny, nx]), boxsize=[ny, nx])
    else:
        tree = cKDTree(pts)
    k = 2 if gap > 0 else 1
    d, idx = tree.query(grid, k=k, workers=-1)
    if gap > 0:
        out = lab[idx[:, 0]].astype(dtype)
        # background where the two nearest seeds are nearly equidistant: a line of ~gap px
        d1, d2 = d[:, 0], d[:, 1]
        dp = pts[idx[:, 0]] - pts[idx[:, 1]]
        if periodic:
            dp -= np.round(dp / [ny, nx]) * [ny, nx]
        sep = np.linalg.norm(dp, axis=1)
        # distance of the pixel to the bisector = (d2^2 - d1^2) / (2 sep)
        dist_bis = (d2**2 - d1**2) / (2.0 * np.maximum(sep, 1e-12))
        out[dist_bis < gap / 2.0] = 0
    else:
        out = lab[idx].astype(dtype)
    return out.reshape(ny, nx)


def random_points(shape, n_cells: int, seed=0) -> np.ndarray:
    """Roughly uniform seed points ``(N, 2)`` in ``shape``: a jittered grid.

    A jittered square grid gives cells of similar size (like a confluent monolayer) and
    exactly ``n_cells`` points.
    """
    rng = _rng(seed)
    ny, nx = shape
    aspect = ny / nx
    gx = max(1, int(round(np.sqrt(n_cells / aspect))))
    gy = max(1, int(np.ceil(n_cells / gx)))
    cy, cx = ny / gy, nx / gx
    iy, ix = np.divmod(np.arange(gy * gx), gx)
    pts = np.column_stack([(iy + 0.5) * cy, (ix + 0.5) * cx])
    pts += rng.uniform(-0.35, 0.35, size=pts.shape) * [cy, cx]
    pts = pts[rng.permutation(len(pts))[:n_cells]]
    return pts


def voronoi_tissue(shape=(256, 256), n_cells: int = 100, seed=0, periodic: bool = False,
                   gap: int = 0) -> np.ndarray:
    """A confluent-looking label image: Voronoi cells of jittered-grid seeds."""
    return voronoi_labels(shape, random_points(shape, n_cells, seed), periodic=periodic, gap=gap)


def varied_tissue(shape=(256, 256), n_cells: int = 100, size_spread: float = 0.3, seed=0,
                  jitter: float = 0.45) -> np.ndarray:
    """A label image with cells of unequal size and 4-8 sides, like a real epithelium.

    Seeds on a jittered grid (jitter ``jitter`` of the spacing, 0.45 gives 4- to 8-sided
    cells) are tessellated by a power diagram: pixel ``x`` belongs to the seed ``i``
    minimising ``|x - p_i|^2 - w_i``, with weights ``w_i`` from log-normal cell radii of
    log-sd ``size_spread`` (0 = plain Voronoi). Power cells are convex, hence connected.
    Seeds whose cell came out empty are dropped and the labels renumbered ``1..n``.

    Returns int32 ``(Y, X)`` labels; the true cell sizes are the label areas (use
    :func:`equivalent_diameters`).
    """
    rng = _rng(seed)
    ny, nx = int(shape[0]), int(shape[1])
    pts = random_points((ny, nx), n_cells, seed=rng)
    if jitter != 0.35:  # random_points jitters by 0.35 of the spacing; re-jitter to ``jitter``
        spacing = np.sqrt(ny * nx / n_cells)
        pts = pts + rng.uniform(-1, 1, pts.shape) * max(jitter - 0.35, 0.0) * spacing
    spacing = np.sqrt(ny * nx / n_cells)
    r = 0.5 * spacing * np.exp(rng.normal(0.0, size_spread, len(pts)) if size_spread > 0 else 0.0)
    w = r ** 2 - np.min(r ** 2) if size_spread > 0 else np.zeros(len(pts))
    # lift the seeds to 3-D: |x - p|^2 + (W - w) is the power distance plus a constant W
    lift = np.sqrt(w.max() - w)
    tree = cKDTree(np.column_stack([pts, lift]))
    yy, xx = np.mgrid[0:ny, 0:nx]
    grid = np.column_stack([yy.ravel() + 0.0, xx.ravel() + 0.0, np.zeros(yy.size)])
    _, idx = tree.query(grid, workers=-1)
    used, lab = np.unique(idx, return_inverse=True)
    return (lab.reshape(ny, nx) + 1).astype(np.int32)


def equivalent_diameters(labels: np.ndarray) -> np.ndarray:
    """Equivalent-circle diameters ``sqrt(4 A / pi)`` (px) of the labels > 0 of one frame."""
    area = np.bincount(np.asarray(labels).ravel())[1:]
    area = area[area > 0]
    return np.sqrt(4.0 * area / np.pi)


def skeleton_image(labels: np.ndarray, outer: bool = True) -> np.ndarray:
    """A 1-px membrane skeleton of a label frame, white (255) on black, as Tissue Analyzer
    and ForSys write them: a pixel is on the skeleton when one of its 4-neighbours has a
    larger label (so every boundary is drawn once, one pixel wide, and the cells on either
    side stay 4-connected). ``outer`` also draws the image border, closing the cells
    there (Tissue Analyzer closes them); label 0 is outer background. Returns uint8.
    """
    lab = np.asarray(labels)
    line = np.zeros(lab.shape, bool)
    line[:-1, :] |= lab[1:, :] > lab[:-1, :]
    line[:, :-1] |= lab[:, 1:] > lab[:, :-1]
    line[1:, :] |= lab[:-1, :] > lab[1:, :]
    line[:, 1:] |= lab[:, :-1] > lab[:, 1:]
    if outer:
        inside = lab > 0
        line[0, :] |= inside[0, :]
        line[-1, :] |= inside[-1, :]
        line[:, 0] |= inside[:, 0]
        line[:, -1] |= inside[:, -1]
    return np.where(line, 255, 0).astype(np.uint8)


def regular_hexagon_mask(diameter: float, shape=None, center=None, angle: float = 0.0) -> np.ndarray:
    """Binary mask of a regular hexagon (vertex-to-vertex ``diameter`` px), pixel centres inside.

    Returns a bool image ``shape`` (default: just large enough), hexagon at ``center``.
    """
    r = diameter / 2.0
    if shape is None:
        n = int(np.ceil(diameter)) + 6
        shape = (n, n)
    if center is None:
        center = ((shape[0] - 1) / 2.0, (shape[1] - 1) / 2.0)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    y = yy - center[0]
    x = xx - center[1]
    inside = np.ones(shape, bool)
    apothem = r * np.sqrt(3) / 2
    for k in range(6):
        th = angle + np.pi / 6 + k * np.pi / 3  # edge normals
        inside &= (x * np.cos(th) + y * np.sin(th)) <= apothem
    return inside


def ellipse_mask(a: float, b: float, shape=None, center=None, angle: float = 0.0) -> np.ndarray:
    """Binary mask of an ellipse with semi-axes ``a`` >= ``b`` px, major axis at ``angle``
    (radians from +x towards +y, i.e. towards increasing row)."""
    if shape is None:
        n = int(np.ceil(2 * a)) + 6
        shape = (n, n)
    if center is None:
        center = ((shape[0] - 1) / 2.0, (shape[1] - 1) / 2.0)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    y = yy - center[0]
    x = xx - center[1]
    u = x * np.cos(angle) + y * np.sin(angle)
    v = -x * np.sin(angle) + y * np.cos(angle)
    return (u / a) ** 2 + (v / b) ** 2 <= 1.0


def membrane_image(labels: np.ndarray, width: float = 1.0, blur: float = 1.0, noise: float = 0.0,
                   background: float = 0.1, seed=0, periodic: bool = False, *,
                   junction_spread: float = 0.0, interior_spread: float = 0.0,
                   illumination: float = 0.0, debris: int = 0) -> np.ndarray:
    """A membrane-stain-like image of a label frame: bright outlines, dark interiors.

    Pixels on a cell boundary (a pixel whose 4-neighbour has another label) get intensity 1,
    interiors ``background``; the outline is thickened to ``width`` px, blurred with a
    Gaussian PSF of sigma ``blur`` px and Gaussian noise of sd ``noise`` is added. Returns
    float64 (Y, X).

    The keyword-only options make it look more like a real stain (all off by default, and
    then the image is the same as without them):

    * ``junction_spread``: each cell gets a brightness factor uniform in
      ``1 ± junction_spread``; a boundary pixel takes the mean factor of the two cells
      (junctions of unequal brightness, some dim);
    * ``interior_spread``: each cell's interior is ``background`` times a factor uniform
      in ``1 ± interior_spread`` (cytoplasm of unequal brightness);
    * ``illumination``: multiplicative uneven illumination, a smooth field falling from
      1 to ``1 - illumination`` across the image (a tilted plane plus a broad bump);
    * ``debris``: that many bright spots (amplitude 1-2, sigma 1-2.5 px before the PSF)
      at random positions, mostly inside cells.
    """
    from scipy import ndimage

    lab = np.asarray(labels)
    mode = "wrap" if periodic else "nearest"
    edge = np.zeros(lab.shape, bool)
    for axis in (0, 1):
        sh = np.roll(lab, -1, axis=axis)
        d = sh != lab
        if not periodic:
            if axis == 0:
                d[-1, :] = False
            else:
                d[:, -1] = False
        edge |= d
    if width > 1:
        edge = ndimage.distance_transform_edt(~edge) <= (width - 1) / 2.0
    rng = _rng(seed)
    extra = junction_spread > 0 or interior_spread > 0 or illumination > 0 or debris > 0
    xrng = np.random.default_rng(rng.integers(1 << 62)) if extra else None
    if junction_spread > 0 or interior_spread > 0:
        nlab = int(lab.max()) + 1
        jf = 1.0 + xrng.uniform(-junction_spread, junction_spread, nlab)
        inf = 1.0 + xrng.uniform(-interior_spread, interior_spread, nlab)
        # the brightness of an edge pixel: the mean factor of the labels meeting there
        near = ndimage.maximum_filter(lab, 3, mode="nearest")
        far = ndimage.minimum_filter(lab, 3, mode="nearest")
        jpix = 0.5 * (jf[near] + jf[far])
        img = np.where(edge, jpix, background * inf[lab])
    else:
        img = np.where(edge, 1.0, background)
    if debris > 0:
        spots = np.zeros(lab.shape)
        ys = xrng.integers(0, lab.shape[0], debris)
        xs = xrng.integers(0, lab.shape[1], debris)
        for y, x, amp, sd in zip(ys, xs, xrng.uniform(1.0, 2.0, debris), xrng.uniform(1.0, 2.5, debris)):
            one = np.zeros(lab.shape)
            one[y, x] = 1.0
            one = ndimage.gaussian_filter(one, sd, mode=mode)
            spots += amp * one / one.max()
        img = img + spots
    if blur > 0:
        img = ndimage.gaussian_filter(img, blur, mode=mode)
    if illumination > 0:
        ny, nx = lab.shape
        yy, xx = np.mgrid[0:ny, 0:nx] / max(ny, nx)
        th = xrng.uniform(0, 2 * np.pi)
        plane = np.cos(th) * yy + np.sin(th) * xx
        cy, cx = xrng.uniform(0.2, 0.8, 2)
        bump = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / 0.15)
        field = plane - plane.min() + 0.5 * (1 - bump)
        field = field / field.max()
        img = img * (1.0 - illumination * field)
    if noise > 0:
        img = img + rng.normal(0.0, noise, img.shape)
    return img
