"""Segmentation of cell images into label masks, for movies that come without masks.

``method="watershed"`` (built in) segments images of cell outlines: a membrane/junction
channel (``boundary="bright"``: bright lines between dark interiors, e.g. E-cadherin,
LifeAct junctions, the renderer's membrane channel) or images whose boundaries are dark
(``boundary="dark"``, e.g. cytoplasmic stains). Every setting is derived from the expected
cell diameter ``d`` (in the movie's length unit, converted to pixels):

* noise smoothing: Gaussian, ``sigma = max(1, d / 10)`` px;
* seeds (one per cell): minima of the image smoothed at ``d / 5`` that are at least
  ``0.3 d`` apart (``skimage.feature.peak_local_max``), i.e. the points farthest from
  the outlines (these three factors were chosen on synthetic membrane images over noise
  levels 0–0.5; ``benchmarks/bench_segment.py`` regenerates the F1-versus-settings table);
* watershed of the lightly smoothed image from those seeds (``skimage.segmentation.watershed``),
  which puts each cell boundary on the ridge of the membrane signal;
* minimum area ``min_area`` (default 15 % of the area of a disk of diameter d): smaller
  regions lose their seed and the watershed is run again, so their pixels join the
  neighbours instead of leaving holes;
* foreground: ``foreground="all"`` for confluent monolayers (default); ``"otsu"`` keeps
  pixels brighter than Otsu's threshold of the smoothed image (for ``boundary="dark"``
  images of sparse cells).

Decision: segmentation treats every frame as a flat, non-periodic image; renders of a
periodic simulation come with exact labels from the renderer and need no segmentation.

``method="cellpose"`` calls Cellpose (optional extra ``pip install "epitool[cellpose]"``,
imported only when asked for) with the same diameter.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .movie import Movie

_METHODS = ("watershed", "cellpose")


def _params(d_px: float, min_area_px):
    if not (np.isfinite(d_px) and d_px >= 3):
        raise InputError(f"cell_diameter must be at least 3 pixels; got {d_px:.3g} px")
    sigma = max(1.0, d_px / 10.0)
    sigma_seed = max(1.0, d_px / 5.0)
    min_dist = max(1, int(round(0.3 * d_px)))
    if min_area_px is None:
        min_area_px = 0.15 * np.pi * d_px * d_px / 4.0
    return sigma, sigma_seed, min_dist, float(min_area_px)


def watershed_frame(img: np.ndarray, d_px: float, boundary: str = "bright", foreground: str = "all",
                    min_area_px: float | None = None) -> np.ndarray:
    """Segment one 2-D image (see the module docstring). Returns int32 labels 1..n."""
    from scipy import ndimage
    from skimage.feature import peak_local_max
    from skimage.filters import threshold_otsu
    from skimage.segmentation import watershed

    sigma, sigma_seed, min_dist, min_area_px = _params(d_px, min_area_px)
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
    smooth = ndimage.gaussian_filter(a, sigma)
    coarse = ndimage.gaussian_filter(a, sigma_seed)
    if foreground == "all":
        mask = None
    elif foreground == "otsu":
        raw = 1.0 - smooth if boundary == "dark" else smooth
        mask = raw > threshold_otsu(raw)
    else:
        raise InputError(f"foreground must be 'all' or 'otsu', not {foreground!r}")
    peaks = peak_local_max(-coarse, min_distance=min_dist, exclude_border=False,
                           labels=None if mask is None else mask.astype(np.int32))
    markers = np.zeros(a.shape, np.int32)
    markers[tuple(peaks.T)] = np.arange(1, len(peaks) + 1, dtype=np.int32)
    lab = watershed(smooth, markers, mask=mask)
    for _ in range(3):  # drop undersized regions, let the neighbours take their pixels
        area = np.bincount(lab.ravel(), minlength=len(peaks) + 1)
        small = np.flatnonzero(area < min_area_px)
        small = small[small > 0]
        if len(small) == 0:
            break
        markers[np.isin(markers, small)] = 0
        lab = watershed(smooth, markers, mask=mask)
    from skimage.segmentation import relabel_sequential

    return relabel_sequential(lab.astype(np.int32))[0]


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


def segment(movie: Movie, cell_diameter: float, *, channel: str | None = None,
            method: str = "watershed", boundary: str = "bright", foreground: str = "all",
            min_area: float | None = None, model_type: str | None = None) -> Movie:
    """Segment every frame of ``movie`` and return it with ``labels`` filled in.

    Parameters
    ----------
    movie : Movie
        With at least one image channel.
    cell_diameter : float
        Expected cell diameter in the movie's length unit (µm, or px when the pixel size
        is unknown). All watershed settings derive from it (module docstring).
    channel : str, optional
        Channel to segment (default: ``"membrane"`` if present, else the only channel).
    method : {"watershed", "cellpose"}
    boundary : {"bright", "dark"}
        Whether cell outlines are bright lines (membrane) or dark gaps.
    foreground : {"all", "otsu"}
        ``"all"`` for confluent tissue; ``"otsu"`` to leave dark background unlabelled.
    min_area : float, optional
        Smallest cell area kept, in the movie's area unit (default 15 % of a disk of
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
    if not (cell_diameter and cell_diameter > 0):
        raise InputError(f"cell_diameter must be positive; got {cell_diameter!r}")
    d_px = float(cell_diameter) / movie.scale
    min_area_px = None if min_area is None else float(min_area) / movie.scale ** 2
    stack = movie.images[channel]
    if method == "cellpose":
        frames = _cellpose_frames((stack[t] for t in range(movie.n_frames)), d_px, model_type)
    else:
        frames = [watershed_frame(stack[t], d_px, boundary, foreground, min_area_px)
                  for t in range(movie.n_frames)]
    labels = np.stack(frames).astype(np.int32)
    src = dict(movie.source)
    src["segmentation"] = {"method": method, "channel": channel, "cell_diameter": cell_diameter,
                           "boundary": boundary, "foreground": foreground, "min_area": min_area}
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
