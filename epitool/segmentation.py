"""Segmentation of cell images into label masks, for movies that come without masks.

``method="watershed"`` (built in) segments images of cell outlines: a membrane/junction
channel (``boundary="bright"``: bright lines between dark interiors, e.g. E-cadherin,
LifeAct junctions, the renderer's membrane channel) or images whose boundaries are dark
(``boundary="dark"``, e.g. cytoplasmic stains).

``cell_diameter`` ``d`` is the **median equivalent-circle diameter** of the cells
(``sqrt(4 A / pi)``, in the movie's length unit; converted to pixels). The watershed is
built so that its result hardly depends on ``d`` -- a user's estimate within
0.75-1.33 x the true median gives the same cells (``benchmarks/bench_segment.py`` measures
F1 against ``d / d_true`` on varied synthetic tissues). ``cell_diameter="auto"`` estimates
``d`` from the image (:func:`estimate_diameter`). The steps:

* intensities scaled to the 0.5-99.5 percentiles, inverted for ``boundary="dark"``;
  Gaussian smoothing at ``sigma = max(1, 0.43 sqrt(s))`` px, ``s`` the cell spacing seen
  in the image's power spectrum (kept within 0.5-2 x ``d``): 2 px at 22 px, the optimum on
  the synthetic tissues, nearly the same for thin and for blurred membranes;
* uneven illumination removed: the smoothed image is rescaled by its local 5th and 95th
  percentiles (blocks of ``max(8, s)`` px -- so only ``min_area`` follows the given ``d`` -- smoothed over neighbouring blocks and
  interpolated), so membranes are ~1 and interiors ~0 everywhere;
* over-segmentation: the watershed of that image from its h-minima (``h = 0.05``), one or
  more basins per cell;
* hierarchical merging of neighbouring basins, the weakest boundary first: the cost of a
  boundary is the median, along it, of the brighter pixel of each pixel pair across it,
  minus the mean of the two regions' interior levels (their 20th percentiles); basins are
  merged while the cost is below 0.3 (a real membrane scores ~0.5-1, a boundary drawn
  through one cell's noise or around a bright spot ~0.1-0.3). Using medians makes debris
  spots and gaps in a junction count little (the quantiles are read from 64-bin
  histograms, interpolated within the bin);
* regions smaller than ``min_area`` (default 10 % of the area of a disk of diameter d)
  are merged first, into the neighbour across their weakest boundary;
* the lines between the merged regions are redrawn on a finer image (smoothed at 0.6 x
  ``sigma``, or coarser, up to ``sigma``, when the image's noise would leave more than 0.21
  of the membrane contrast at that scale; flattened by the same local levels): a
  watershed from each region's core (the pixels at least 2 px inside it), so the regions
  keep their labels and places and only the lines move onto the finer image's ridges;
  then the regions are merged once more on that image while the cost is below 0.38 (its
  noise lifts every cost a little). On the 14 calibration images of
  ``benchmarks/bench_segment.py`` this removes a fifth of the false regions (47 -> 37 at
  D = D_true) and finds a few more cells; it does not place the lines closer to the truth
  on average (0.49 -> 0.50 px). ``docs/segmentation.md`` has the figures;
* foreground: ``foreground="all"`` for confluent monolayers (default); ``"otsu"`` keeps
  pixels brighter than Otsu's threshold of the smoothed image (for ``boundary="dark"``
  images of sparse cells).

``method="skeleton"`` reads binary 1-px membrane skeletons (white lines on black, as
Tissue Analyzer and ForSys write them; black on white is inverted): the cells are the
regions enclosed by lines (4-connected, not touching the image border, at least 5 px:
smaller pockets where lines meet are line), the outer background (regions open to the
border) stays 0, and **the line pixels are given to the
neighbouring cells** (each to the nearest cell, up to 2 px), so cells touch as in
confluent masks and their areas include their share of the membrane (within half a
perimeter of the areas of the enclosed regions alone). No cell diameter is needed.
``method="watershed"`` on a frame that is a skeleton (two values, thin lines) uses the
skeleton route too, with a warning.

Decision: segmentation treats every frame as a flat, non-periodic image; renders of a
periodic simulation come with exact labels from the renderer and need no segmentation.

``method="cellpose"`` calls Cellpose (optional extra ``pip install "epitool[cellpose]"``,
imported only when asked for) with the same diameter.
"""

from __future__ import annotations

import heapq
import warnings

import numpy as np
from numba import njit

from .errors import EpitoolWarning, InputError, opt
from .movie import Movie

_METHODS = ("watershed", "skeleton", "cellpose")

#: the merging threshold and the levels it compares (module docstring)
_MERGE_COST = 0.30
_INTERIOR_Q = 0.2
_H_MIN = 0.05
_NBINS = 64
#: enclosed regions of a skeleton smaller than this (px) are pockets of the lines, not cells
_SKELETON_POCKET = 5
_LO, _HI = -0.5, 2.0
#: the lines between regions are redrawn on the image smoothed at this fraction of the
#: smoothing sigma (0 = off), from region cores of ``_CORE_PX`` px (:func:`_redraw_boundaries`),
#: and merged once more on that image while the cost is below ``_MERGE_COST_FINE`` (0 = off)
_REFINE = 0.6
_CORE_PX = 2.0
_MERGE_COST_FINE = 0.38
#: the most noise (sd over the membrane contrast) the redraw's finer image may keep
_FINE_NOISE = 0.21


def _params(d_px: float, min_area_px):
    if not (np.isfinite(d_px) and d_px >= 3):
        raise InputError(f"cell_diameter must be at least 3 pixels; got {d_px:.3g} px")
    sigma = max(1.0, 0.43 * np.sqrt(d_px))
    block = max(8, int(round(d_px)))
    if min_area_px is None:
        min_area_px = 0.10 * np.pi * d_px * d_px / 4.0
    return sigma, block, float(min_area_px)


def _local_levels(img: np.ndarray, block: int, lo_q: float = 5.0, hi_q: float = 95.0):
    """Smooth maps of the local ``lo_q`` and ``hi_q`` percentiles of ``img`` (blocks of
    ``block`` px, smoothed over neighbouring blocks, bilinear back to pixels)."""
    from scipy import ndimage

    ny, nx = img.shape
    p = np.pad(img, ((0, (-ny) % block), (0, (-nx) % block)), mode="reflect")
    by, bx = p.shape[0] // block, p.shape[1] // block
    tiles = p.reshape(by, block, bx, block).transpose(0, 2, 1, 3).reshape(by, bx, -1)
    out = []
    yy = (np.arange(ny) + 0.5) / block - 0.5
    xx = (np.arange(nx) + 0.5) / block - 0.5
    coords = np.meshgrid(yy, xx, indexing="ij")
    for q in (lo_q, hi_q):
        m = ndimage.gaussian_filter(np.percentile(tiles, q, axis=2), 1.0, mode="nearest")
        out.append(ndimage.map_coordinates(m, coords, order=1, mode="nearest"))
    return out[0], out[1]


@njit(cache=True, nogil=True)
def _hist_quantile(h, q, lo, hi):
    """The ``q`` quantile of a histogram ``h`` of equal bins over ``[lo, hi)``, the values
    taken as spread evenly within their bin (linear interpolation of the cumulative count).

    Interpolated rather than the bin centre: with centres, every cost moved in steps of a
    bin (0.039), so one step of a threshold flipped many merges at once -- the narrow
    plateau of the settings (issue 15).
    """
    tot = 0
    for i in range(h.shape[0]):
        tot += h[i]
    thr = q * tot
    c = 0
    w = (hi - lo) / h.shape[0]
    for i in range(h.shape[0]):
        if h[i] > 0 and c + h[i] >= thr:
            return lo + (i + (thr - c) / h[i]) * w
        c += h[i]
    return hi


def _merge_basins(lab: np.ndarray, f: np.ndarray, cost_max: float, min_area: float) -> np.ndarray:
    """Merge neighbouring regions of ``lab`` (0 = background, never merged) over weak
    boundaries of ``f``, the weakest first (module docstring). Returns the merged labels.

    Region and boundary values are kept as histograms (``_NBINS`` bins over
    ``[_LO, _HI)``), so that merging two regions adds histograms and the quantiles of the
    union are exact to a bin (0.03 in units of the membrane contrast).
    """
    n = int(lab.max())
    if n < 2:
        return lab
    nb = _NBINS
    fb = np.clip(((f - _LO) / (_HI - _LO) * nb).astype(np.int64), 0, nb - 1)
    rh = np.bincount(lab.ravel().astype(np.int64) * nb + fb.ravel(), minlength=(n + 1) * nb)
    rh = rh.reshape(n + 1, nb)
    area = rh.sum(1).astype(np.float64)
    level = np.array([_hist_quantile(rh[i], _INTERIOR_Q, _LO, _HI) if area[i] else np.inf
                      for i in range(n + 1)])
    # boundary samples: each 4-neighbour pixel pair across two labels, its brighter pixel
    a = np.concatenate([lab[:, :-1].ravel(), lab[:-1, :].ravel()]).astype(np.int64)
    b = np.concatenate([lab[:, 1:].ravel(), lab[1:, :].ravel()]).astype(np.int64)
    v = np.concatenate([np.maximum(fb[:, :-1], fb[:, 1:]).ravel(),
                        np.maximum(fb[:-1, :], fb[1:, :]).ravel()])
    keep = (a != b) & (a > 0) & (b > 0)
    a, b, v = a[keep], b[keep], v[keep]
    key = np.minimum(a, b) * (n + 1) + np.maximum(a, b)
    uk, inv = np.unique(key, return_inverse=True)
    eh = np.bincount(inv * nb + v, minlength=len(uk) * nb).reshape(len(uk), nb)
    row = {}
    nbr = [set() for _ in range(n + 1)]
    for i, k in enumerate(uk.tolist()):
        x, y = divmod(k, n + 1)
        row[(x, y)] = i
        nbr[x].add(y)
        nbr[y].add(x)

    def cost(x, y):
        c = _hist_quantile(eh[row[(x, y)]], 0.5, _LO, _HI) - 0.5 * (level[x] + level[y])
        return c - 10.0 if min(area[x], area[y]) < min_area else c

    ver = np.zeros(n + 1, np.int64)
    heap = [(cost(x, y), x, y, 0, 0) for (x, y) in row]
    heapq.heapify(heap)
    parent = np.arange(n + 1)
    while heap:
        c, x, y, vx, vy = heapq.heappop(heap)
        if c >= cost_max:
            break
        if parent[x] != x or parent[y] != y or ver[x] != vx or ver[y] != vy:
            continue  # stale entry: a region changed since it was queued
        if area[x] > area[y]:
            x, y = y, x  # the smaller region x joins y
        parent[x] = y
        rh[y] += rh[x]
        area[y] += area[x]
        level[y] = _hist_quantile(rh[y], _INTERIOR_Q, _LO, _HI)
        row.pop((x, y) if x < y else (y, x), None)
        nbr[y].discard(x)
        for z in nbr[x]:
            if z == y:
                continue
            kx = (x, z) if x < z else (z, x)
            ky = (y, z) if y < z else (z, y)
            rx = row.pop(kx)
            if ky in row:
                eh[row[ky]] += eh[rx]
            else:
                row[ky] = rx
            nbr[z].discard(x)
            nbr[z].add(y)
            nbr[y].add(z)
        nbr[x] = set()
        ver[y] += 1
        for z in nbr[y]:
            p, q = (y, z) if y < z else (z, y)
            heapq.heappush(heap, (cost(p, q), p, q, ver[p], ver[q]))
    root = parent
    while True:  # path compression to the final region of every basin
        nxt = root[root]
        if np.array_equal(nxt, root):
            break
        root = nxt
    return root[lab]


def watershed_frame(img: np.ndarray, d_px: float, boundary: str = "bright", foreground: str = "all",
                    min_area_px: float | None = None) -> np.ndarray:
    """Segment one 2-D image (see the module docstring). Returns int32 labels 1..n."""
    from scipy import ndimage
    from skimage.filters import threshold_otsu
    from skimage.morphology import h_minima
    from skimage.segmentation import relabel_sequential, watershed

    sigma, block, min_area_px = _params(d_px, min_area_px)
    a = np.asarray(img, dtype=np.float64)
    if a.ndim != 2:
        raise InputError(f"segmentation needs 2-D frames; got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        a = np.where(np.isfinite(a), a, np.nanmedian(a))
    lo, hi = np.percentile(a, [0.5, 99.5])
    if hi <= lo:
        return np.zeros(a.shape, np.int32)  # a blank frame has no cells
    a = (a - lo) / (hi - lo)
    if boundary == "dark":
        a = 1.0 - a
    elif boundary != "bright":
        raise InputError(f"boundary must be 'bright' or 'dark', not {boundary!r}")
    if foreground not in ("all", "otsu"):
        raise InputError(f"foreground must be 'all' or 'otsu', not {foreground!r}")
    # the smoothing follows the cell spacing seen in the image (within 0.5-2 x d), so that
    # the result does not change with the d a user gives
    spacing = _spectral_diameter(a)
    if spacing is not None:
        sigma, block, _ = _params(float(np.clip(spacing, 0.5 * d_px, 2.0 * d_px)), None)
    smooth = ndimage.gaussian_filter(a, sigma)
    mask = None
    if foreground == "otsu":
        raw = 1.0 - smooth if boundary == "dark" else smooth
        mask = raw > threshold_otsu(raw)
    low, high = _local_levels(smooth, block)
    f = (smooth - low) / np.maximum(high - low, 1e-3)
    seeds = h_minima(f, _H_MIN).astype(bool)
    if mask is not None:
        seeds &= mask
    markers = ndimage.label(seeds)[0]
    del seeds
    basins = watershed(f, markers, mask=mask)
    del markers
    lab = relabel_sequential(_merge_basins(basins, f, _MERGE_COST, min_area_px).astype(np.int32))[0]
    del basins, f
    if _REFINE > 0:
        # the finer image, flattened by the local levels of the merging scale so that dim
        # and bright parts of the field weigh alike
        fine = ndimage.gaussian_filter(a, _fine_sigma(a, low, high, sigma))
        fine -= low
        fine /= np.maximum(high - low, 1e-3)
        del low, high, smooth
        lab = _redraw_boundaries(lab, fine, mask)
        if _MERGE_COST_FINE > 0:
            lab = relabel_sequential(_merge_basins(lab, fine, _MERGE_COST_FINE, min_area_px))[0]
    return lab.astype(np.int32)


def _fine_sigma(a: np.ndarray, low: np.ndarray, high: np.ndarray, sigma: float) -> float:
    """The scale of the redraw: ``_REFINE`` x ``sigma``, or coarser (up to ``sigma``) where
    the noise would leave more than ``_FINE_NOISE`` of the membrane contrast in the finer
    image (the noisiest calibration tissue, noise sd 0.2, has 0.21 at 0.6 sigma).

    The noise sd of ``a`` is read from neighbouring-pixel differences (their MAD / sqrt 2;
    the blurred membranes add little to it), over the median local contrast
    ``high - low``; smoothing white noise at ``s`` px divides its sd by ``2 sqrt(pi) s``.
    """
    d = np.concatenate([np.diff(a[::2], axis=1).ravel(), np.diff(a[:, ::2], axis=0).ravel()])
    noise = 1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0)
    rel = noise / max(float(np.median(high - low)), 1e-3)
    return float(min(sigma, max(_REFINE * sigma, rel / (2.0 * np.sqrt(np.pi) * _FINE_NOISE))))


def _redraw_boundaries(lab: np.ndarray, fine: np.ndarray, mask) -> np.ndarray:
    """Redraw the lines between the merged regions ``lab`` on the finer image ``fine``.

    The regions were drawn as watershed lines of the image smoothed at the merging scale,
    which can move a line by a pixel or two off a blurred membrane -- enough to put a
    cell's overlap with its region just under IoU 0.5 next to a small neighbour. Each
    region keeps its core (the pixels at least ``_CORE_PX`` from its boundary, or its
    deepest pixels where it is thinner) as the marker of a watershed of ``fine``: every
    region keeps its label and its place, only the lines between regions move onto the
    membrane ridges of the finer scale.
    """
    from scipy import ndimage
    from skimage.segmentation import watershed

    edge = np.zeros(lab.shape, bool)
    dx = lab[:, :-1] != lab[:, 1:]
    dy = lab[:-1, :] != lab[1:, :]
    edge[:, :-1] |= dx
    edge[:, 1:] |= dx
    edge[:-1, :] |= dy
    edge[1:, :] |= dy
    del dx, dy
    dist = ndimage.distance_transform_edt(~edge).astype(np.float32)
    del edge
    deepest = np.zeros(int(lab.max()) + 1, np.float32)
    np.maximum.at(deepest, lab.ravel(), dist.ravel())
    core = dist >= np.minimum(np.float32(_CORE_PX), deepest[lab])
    del dist
    markers = np.where(core & (lab > 0), lab, 0).astype(np.int32)
    del core
    return watershed(fine, markers, mask=mask).astype(np.int32)


def is_skeleton(img: np.ndarray) -> bool:
    """Whether a frame is a binary membrane skeleton: two values, the rarer (the lines)
    covering under 35 % of the image, and thin: a 3 x 3 erosion leaves under 10 % of it."""
    from scipy import ndimage

    a = np.asarray(img)
    if a.ndim != 2 or a.size == 0:
        return False
    vals = np.unique(a) if a.size <= 4_000_000 else np.unique(a[::2, ::2])
    if len(vals) != 2:
        return False
    line = a == vals[1]
    if line.mean() > 0.5:
        line = ~line
    frac = line.mean()
    if not (0 < frac < 0.35):
        return False
    core = ndimage.binary_erosion(line, np.ones((3, 3), bool))
    return core.sum() < 0.1 * line.sum()


def skeleton_frame(img: np.ndarray) -> np.ndarray:
    """Labels of a binary skeleton frame (module docstring): enclosed regions are cells,
    regions open to the image border stay 0, line pixels go to the nearest cell (<= 2 px)."""
    from scipy import ndimage
    from skimage.segmentation import expand_labels, relabel_sequential

    a = np.asarray(img)
    if a.ndim != 2:
        raise InputError(f"segmentation needs 2-D frames; got shape {a.shape}")
    vals = np.unique(a)
    if len(vals) > 2:
        raise InputError(f"method='skeleton' needs a binary skeleton image (two values); this "
                         f"frame has {len(vals)} values")
    if len(vals) < 2:
        return np.zeros(a.shape, np.int32)
    line = a == vals[1]
    if line.mean() > 0.5:  # black lines on white
        line = ~line
    cross = ndimage.generate_binary_structure(2, 1)
    regions, n = ndimage.label(~line, structure=cross)
    border = np.unique(np.concatenate([regions[0], regions[-1], regions[:, 0], regions[:, -1]]))
    regions[np.isin(regions, border[border > 0])] = 0
    # pockets of a few pixels enclosed where lines meet in a staircase are part of the lines
    tiny = np.flatnonzero(np.bincount(regions.ravel()) < _SKELETON_POCKET)
    pocket = np.isin(regions, tiny[tiny > 0])
    regions[pocket] = 0
    line |= pocket
    lab = relabel_sequential(regions)[0]
    grown = expand_labels(lab, distance=2)
    out = np.where(line, grown, lab)  # only line pixels are given away, never the outside
    return out.astype(np.int32)


def _spectral_diameter(a: np.ndarray):
    """The cell spacing (px) from the peak of the radially averaged power spectrum of a
    membrane image (weighted by the wavenumber, which flattens the 1/k^2 of the slowly
    varying background); None for a blank image."""
    ny, nx = a.shape
    if min(ny, nx) < 16:
        return None
    win = np.outer(np.hanning(ny), np.hanning(nx))
    p = np.abs(np.fft.rfft2((a - a.mean()) * win)) ** 2
    k = np.hypot(np.fft.fftfreq(ny)[:, None], np.fft.rfftfreq(nx)[None, :])
    kmin, kmax = 3.0 / min(ny, nx), 1.0 / 4.0  # cells of 4 px up to a third of the image
    bins = np.linspace(kmin, kmax, 200)
    idx = np.digitize(k.ravel(), bins)
    sel = (idx > 0) & (idx < len(bins))
    power = np.bincount(idx[sel], weights=p.ravel()[sel] * k.ravel()[sel], minlength=len(bins))
    count = np.bincount(idx[sel], minlength=len(bins))
    prof = (power / np.maximum(count, 1))[1:]
    if not np.any(prof > 0):
        return None
    kc = 0.5 * (bins[1:] + bins[:-1])
    return float(np.clip(1.0 / kc[int(np.argmax(prof))], 4.0, min(ny, nx) / 3.0))


def estimate_diameter(img: np.ndarray, boundary: str = "bright", foreground: str = "all") -> float:
    """Median equivalent-circle diameter (px) of the cells of one membrane image.

    A first guess from the image's spectrum (the radially averaged power of the membrane
    pattern peaks at the wavenumber of the cell spacing; diameter ~ 1 / k_peak), then
    segmentation at that diameter and the median diameter of the cells not touching the
    image border, repeated until it changes by less than 5 % (at most 4 times). The
    watershed hardly depends on the diameter it is given, so this converges in 1-2 steps.
    """
    a = np.asarray(img, dtype=np.float64)
    if a.ndim != 2:
        raise InputError(f"segmentation needs 2-D frames; got shape {a.shape}")
    a = np.where(np.isfinite(a), a, np.nanmedian(a))
    d = _spectral_diameter(-a if boundary == "dark" else a)
    if d is None:
        raise InputError("cannot estimate the cell diameter of a blank frame; give it")
    for _ in range(4):
        lab = watershed_frame(img, d, boundary, foreground)
        inner = np.setdiff1d(np.unique(lab), np.unique(np.concatenate(
            [lab[0], lab[-1], lab[:, 0], lab[:, -1]])))
        inner = inner[inner > 0]
        if len(inner) < 3:
            break
        area = np.bincount(lab.ravel())[inner]
        new = float(np.median(np.sqrt(4.0 * area / np.pi)))
        done = abs(new - d) < 0.05 * d
        d = max(new, 3.0)
        if done:
            break
    return d


def _check_diameter(frames, stack, d_px, auto, movie, boundary, foreground, rec) -> None:
    """Warn when the cells found do not fit the diameter they were segmented with.

    Two signs of a diameter far off the cells (the watershed tolerates 0.75-1.33 x): fewer
    than 3 cells per frame (a too-large diameter merges the tissue into 0-2 regions), or a
    median equivalent diameter of the cells found outside 0.5-2 x ``cell_diameter``. The
    warning gives the diameter :func:`estimate_diameter` reads off the first frame (one
    more segmentation, only then) and names the option to set. Records
    ``median_diameter_found`` and ``cells_per_frame_median``.
    """
    counts = [int(np.count_nonzero(np.bincount(fr.ravel())[1:])) for fr in frames]
    found = [np.bincount(fr.ravel())[1:] for fr in frames]
    areas = np.concatenate([x[x > 0] for x in found]) if found else np.zeros(0)
    per_frame = float(np.median(counts)) if counts else 0.0
    rec["cells_per_frame_median"] = per_frame
    med = float(np.median(np.sqrt(4 * areas / np.pi))) if len(areas) else float("nan")
    if len(areas):
        rec["median_diameter_found"] = med * movie.scale
    few = per_frame < 3
    off = len(areas) >= 5 and not 0.5 <= med / d_px <= 2.0
    if not (few or off) or not len(frames):
        return
    unit = movie.length_unit
    what = (f"{per_frame:g} cell(s) per frame (median)" if few else
            f"cells of median diameter {med * movie.scale:.3g} {unit}")
    given = "the estimated" if auto else "the given"
    try:
        est = estimate_diameter(stack[0], boundary, foreground) * movie.scale
    except InputError:
        est = None
    rec["cell_diameter_suggested"] = est
    if est is not None and not auto:
        hint = (f"the image suggests about {est:.3g} {unit}: pass {opt('cell_diameter', f'{est:.3g}', 'auto')}")
    else:
        hint = f"check {opt('cell_diameter')} (the median cell diameter in {unit})"
    warnings.warn(EpitoolWarning(
        f"segmentation found {what} with {given} cell diameter {d_px * movie.scale:.3g} {unit}, "
        f"far off the cells; {hint}"), stacklevel=3)


def _cellpose_frames(frames, d_px, model_type):
    try:
        from cellpose import models
    except ImportError:
        raise InputError("method='cellpose' needs Cellpose, an optional extra: "
                         'pip install "epitool[cellpose]" (or use method="watershed")') from None
    model = models.CellposeModel(gpu=False, model_type=model_type) if model_type else models.CellposeModel(gpu=False)
    out = []
    for img in frames:
        masks = model.eval(np.asarray(img, dtype=np.float32), diameter=float(d_px))[0]
        out.append(np.asarray(masks, dtype=np.int32))
    return out


def segment(movie: Movie, cell_diameter: float | str | None = None, *, channel: str | None = None,
            method: str = "watershed", boundary: str = "bright", foreground: str = "all",
            min_area: float | None = None, model_type: str | None = None) -> Movie:
    """Segment every frame of ``movie`` and return it with ``labels`` filled in.

    Parameters
    ----------
    movie : Movie
        With at least one image channel.
    cell_diameter : float or "auto"
        The median equivalent-circle diameter of the cells, in the movie's length unit
        (µm, or px when the pixel size is unknown); any value within 0.75-1.33 x the true
        median gives the same cells (module docstring). ``"auto"`` estimates it from the
        first frame (:func:`estimate_diameter`); the estimate is recorded in
        ``source["segmentation"]["cell_diameter_estimate"]``. Not needed for
        ``method="skeleton"``.
    channel : str, optional
        Channel to segment (default: ``"membrane"`` if present, else the only channel).
    method : {"watershed", "skeleton", "cellpose"}
        ``"skeleton"`` for binary 1-px membrane skeletons (also chosen, with a warning,
        when ``"watershed"`` is given skeleton frames).
    boundary : {"bright", "dark"}
        Whether cell outlines are bright lines (membrane) or dark gaps.
    foreground : {"all", "otsu"}
        ``"all"`` for confluent tissue; ``"otsu"`` to leave dark background unlabelled.
    min_area : float, optional
        Smallest cell area kept, in the movie's area unit (default 10 % of a disk of
        diameter ``cell_diameter``).
    model_type : str, optional
        Cellpose model name (Cellpose's default when None).

    Returns
    -------
    Movie
        The same images and calibration, with int32 labels ``(T, Y, X)``.
    """
    if not isinstance(movie, Movie):
        raise InputError("segment() takes a Movie (epitool.read_movie)")
    if method not in _METHODS:
        raise InputError(f"method must be one of {_METHODS}, not {method!r}")
    if not movie.images:
        raise InputError("the movie has no image channel to segment")
    if channel is None:
        channel = "membrane" if "membrane" in movie.images else (
            next(iter(movie.images)) if len(movie.images) == 1 else None)
        if channel is None:
            raise InputError(f"several channels {sorted(movie.images)}; choose one with channel=")
    if channel not in movie.images:
        raise InputError(f"no image channel {channel!r}; available: {sorted(movie.images)}")
    stack = movie.images[channel]
    if method == "watershed" and movie.n_frames and is_skeleton(stack[0]):
        warnings.warn(EpitoolWarning(f"the frames are binary 1-px skeletons: segmented as "
                                     f"{opt('method', 'skeleton')} (enclosed regions are cells)"),
                      stacklevel=2)
        method = "skeleton"
    src = dict(movie.source)
    rec = {"method": method, "channel": channel, "cell_diameter": cell_diameter,
           "boundary": boundary, "foreground": foreground, "min_area": min_area}
    if method == "skeleton":
        frames = [skeleton_frame(stack[t]) for t in range(movie.n_frames)]
    else:
        auto = isinstance(cell_diameter, str)
        if auto and cell_diameter != "auto":
            raise InputError(f"cell_diameter must be a number or 'auto'; got {cell_diameter!r}")
        if auto:
            if not movie.n_frames:
                raise InputError("cannot estimate the cell diameter of a movie without frames")
            d_px = estimate_diameter(stack[0], boundary, foreground)
            rec["cell_diameter_estimate"] = d_px * movie.scale
        else:
            if cell_diameter is None or not (cell_diameter > 0):
                raise InputError(f"cell_diameter must be positive (or 'auto'); got {cell_diameter!r}")
            d_px = float(cell_diameter) / movie.scale
        min_area_px = None if min_area is None else float(min_area) / movie.scale ** 2
        if method == "cellpose":
            frames = _cellpose_frames((stack[t] for t in range(movie.n_frames)), d_px, model_type)
        else:
            frames = [watershed_frame(stack[t], d_px, boundary, foreground, min_area_px)
                      for t in range(movie.n_frames)]
            _check_diameter(frames, stack, d_px, auto, movie, boundary, foreground, rec)
    labels = np.stack(frames).astype(np.int32) if frames else np.zeros((0,) + stack.shape[1:], np.int32)
    src["segmentation"] = rec
    from dataclasses import replace

    return replace(movie, labels=labels, source=src)


def match_scores(pred: np.ndarray, truth: np.ndarray, iou: float = 0.5) -> dict:
    """Object-level agreement of a segmentation with ground truth at an IoU threshold.

    A predicted and a true cell match when their intersection over union exceeds ``iou``
    (for ``iou >= 0.5`` each cell has at most one such partner). Returns a dict with
    ``tp, fp, fn, precision, recall, f1`` and the mean IoU of the matches.
    """
    from .tracking import pair_counts

    pred = np.asarray(pred)
    truth = np.asarray(truth)
    if pred.shape != truth.shape:
        raise InputError(f"pred and truth differ in shape: {pred.shape} vs {truth.shape}")
    if iou < 0.5:
        raise InputError("match_scores needs iou >= 0.5 (unique matches)")
    lp, lt, cnt = pair_counts(pred, truth)
    up, area_p = np.unique(pred, return_counts=True)
    ut, area_t = np.unique(truth, return_counts=True)
    ok = (lp > 0) & (lt > 0)
    lp, lt, cnt = lp[ok], lt[ok], cnt[ok]
    ious = cnt / (area_p[np.searchsorted(up, lp)] + area_t[np.searchsorted(ut, lt)] - cnt)
    hit = ious > iou
    tp = int(hit.sum())
    n_pred = int(np.sum(up > 0))
    n_true = int(np.sum(ut > 0))
    fp, fn = n_pred - tp, n_true - tp
    precision = tp / n_pred if n_pred else float("nan")
    recall = tp / n_true if n_true else float("nan")
    f1 = 2 * tp / (n_pred + n_true) if (n_pred + n_true) else float("nan")
    return {"tp": tp, "fp": fp, "fn": fn, "precision": precision, "recall": recall, "f1": f1,
            "mean_iou": float(ious[hit].mean()) if tp else float("nan")}
