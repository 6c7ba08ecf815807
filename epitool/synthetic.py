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
                   background: float = 0.1, seed=0, periodic: bool = False) -> np.ndarray:
    """A membrane-stain-like image of a label frame: bright outlines, dark interiors.

    Pixels on a cell boundary (a pixel whose 4-neighbour has another label) get intensity 1,
    interiors ``background``; the outline is thickened to ``width`` px, blurred with a
    Gaussian PSF of sigma ``blur`` px and Gaussian noise of sd ``noise`` is added. Returns
    float64 (Y, X).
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
    img = np.where(edge, 1.0, background)
    if blur > 0:
        img = ndimage.gaussian_filter(img, blur, mode=mode)
    if noise > 0:
        img = img + _rng(seed).normal(0.0, noise, img.shape)
    return img
