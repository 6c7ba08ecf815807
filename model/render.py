"""Render vertex-model frames to label images and intensity channels (an epitool Movie).

Conventions (decided here):

* **Pixels**: pixel ``(row, col)`` has its centre at model coordinates
  ``(x, y) = (col, row) * pixel_size`` — the convention epitool's measurements use — so
  the measured centroid of a rendered cell is its true centroid up to pixelisation. The
  image covers the periodic box exactly: ``X = Lx / pixel_size`` and ``Y = Ly / pixel_size``
  must both be whole numbers (``pixels_per_unit`` is adjusted by up to 5 % to make them so,
  error names a workable value when ``Y`` is then not whole; boxes whose side ratio forbids
  square pixels, like a hexagonal lattice's, get pixels square to within 0.1 %).
* **Labels** are the stable cell ids plus one (``label = cell_id + 1``; 0 is never used in
  a confluent render). A pixel belongs to the cell whose polygon contains its centre; the
  scanline rule is half-open (a centre exactly on a left/top edge belongs to the cell on its
  right/below), so neighbouring polygons tile the image without gaps or double counting.
  Cells wrap across the periodic boundary. A cell smaller than a pixel may own no pixel;
  :func:`rasterize` reports how many.
* **Channels** (only the ones asked for are computed):
  ``inv_area`` — 1/A of the cell's exact polygon area (the paper's actin proxy, model units);
  ``membrane`` — outlines of the labels (1 on boundary pixels, ``background`` inside),
  see :func:`epitool.synthetic.membrane_image`.
* **Imaging effects** (opt-in, applied in this order, each only when listed):
  ``bleaching`` (intensity × exp(−rate · frame)), ``background`` (additive offset),
  ``blur`` (Gaussian PSF, sigma in px, periodic), ``poisson`` (photon counts with the given
  photons per unit intensity, divided back), ``gaussian`` (additive noise sd), ``drift``
  (stage drift: the whole field, labels included, shifted by (dy, dx) px per frame,
  periodically, rounded to whole pixels).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from epitool.errors import InputError


@nb.njit(cache=True, nogil=True)
def _scanline_fill(ptr, uv, labels_of, ny, nx, out, writes):
    """Fill polygons (pixel units; pixel centres at integer coordinates) into ``out``.

    ``ptr`` (P + 1,) offsets into ``uv`` (N, 2) = (u, v) = (x, y) / pixel_size. Rows and
    columns wrap modulo (ny, nx). ``writes`` counts how often each pixel was written.
    """
    xs = np.empty(64, np.float64)
    for p in range(len(ptr) - 1):
        a = ptr[p]
        b = ptr[p + 1]
        m = b - a
        if m < 3:
            continue
        if m > 64:
            xs = np.empty(m, np.float64)
        vmin = uv[a, 1]
        vmax = uv[a, 1]
        for i in range(a, b):
            vmin = min(vmin, uv[i, 1])
            vmax = max(vmax, uv[i, 1])
        r0 = int(math.ceil(vmin))
        r1 = int(math.ceil(vmax))
        lab = labels_of[p]
        for r in range(r0, r1):
            k = 0
            for i in range(m):
                pu = uv[a + i, 0]
                pv = uv[a + i, 1]
                j = a + (i + 1) % m
                qu = uv[j, 0]
                qv = uv[j, 1]
                # canonical endpoint order: the shared edge of two cells gives identical floats
                if (qv < pv) or (qv == pv and qu < pu):
                    pu, qu = qu, pu
                    pv, qv = qv, pv
                if pv <= r < qv:
                    xs[k] = pu + (r - pv) * (qu - pu) / (qv - pv)
                    k += 1
            if k < 2:
                continue
            xs[:k].sort()
            rr = r % ny
            for q in range(0, k - 1, 2):
                c0 = int(math.ceil(xs[q]))
                c1 = int(math.ceil(xs[q + 1]))
                for c in range(c0, c1):
                    cc = c % nx
                    out[rr, cc] = lab
                    writes[rr, cc] += 1


def image_shape(box, pixels_per_unit: float, max_aspect_error: float = 1e-3):
    """``((Y, X), (pixel_y, pixel_x))`` of a render of ``box`` = (Lx, Ly) near ``pixels_per_unit``.

    The image tiles the periodic box exactly, so ``X = Lx / pixel_x`` and ``Y = Ly / pixel_y``
    are whole numbers. Square pixels are used when the box allows them near the requested
    resolution (within ±5 %); otherwise (e.g. a hexagonal lattice, whose box ratio is
    irrational) the X that makes pixels most nearly square is chosen, and the pixel aspect
    ratio may differ from 1 by at most ``max_aspect_error`` (default 0.1 %).
    """
    lx, ly = float(box[0]), float(box[1])
    if not (pixels_per_unit > 0 and np.isfinite(pixels_per_unit)):
        raise InputError(f"pixels_per_unit must be positive; got {pixels_per_unit!r}")
    want = lx * pixels_per_unit
    lo, hi = max(1, int(math.floor(0.95 * want))), max(1, int(math.ceil(1.05 * want)))
    best = None
    for nx in range(lo, hi + 1):
        ny = max(1, int(round(ly * nx / lx)))
        aspect = abs((ly / ny) / (lx / nx) - 1.0)
        score = (aspect > 1e-12, aspect if aspect > max_aspect_error else 0.0, abs(nx - want))
        if best is None or score < best[0]:
            best = (score, nx, ny, aspect)
    _, nx, ny, aspect = best
    if aspect > max_aspect_error:
        raise InputError(f"box {lx:g} x {ly:g} cannot be rendered with (nearly) square pixels "
                         f"near {pixels_per_unit:g} px/unit (best pixel aspect error {aspect:.2%}); "
                         "choose another pixels_per_unit")
    return (ny, nx), (ly / ny, lx / nx)


def rasterize(polygons, labels, box, pixels_per_unit: float):
    """Label image of one frame of polygons on the periodic box.

    Parameters
    ----------
    polygons : list of ndarray (n_i, 2)
        Cell outlines ``(x, y)`` in model units (any periodic image; wrapped here).
    labels : ndarray (P,) int
        Label of each polygon (e.g. ``cell_id + 1``).
    box : (Lx, Ly)
    pixels_per_unit : float

    Returns
    -------
    image : ndarray (Y, X) int32
    pixel_size : float
        Pixel width (x); the pixel height differs by at most 0.1 % (see :func:`image_shape`).
    stats : dict
        ``gaps`` (pixels no polygon covered, filled from a neighbour), ``overlaps`` (pixels
        covered twice), ``empty_cells`` (labels without any pixel), ``pixel_aspect``
        (height / width of a pixel).
    """
    (ny, nx), (psy, ps) = image_shape(box, pixels_per_unit)
    n = len(polygons)
    labels = np.asarray(labels, dtype=np.int32)
    if len(labels) != n:
        raise InputError(f"{n} polygons but {len(labels)} labels")
    sizes = np.array([len(p) for p in polygons], dtype=np.int64)
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(sizes, out=ptr[1:])
    uv = (np.concatenate([np.asarray(p, dtype=np.float64) for p in polygons]) / [ps, psy]
          if n else np.zeros((0, 2)))
    # shift each polygon by whole boxes so that its first vertex lies in the box
    first = uv[ptr[:-1]] if n else np.zeros((0, 2))
    shift = np.floor(first / [nx, ny]) * [nx, ny]
    uv = uv - np.repeat(shift, sizes, axis=0)
    out = np.zeros((ny, nx), np.int32)
    writes = np.zeros((ny, nx), np.int16)
    _scanline_fill(ptr, np.ascontiguousarray(uv), labels, ny, nx, out, writes)
    gaps = int(np.count_nonzero(writes == 0))
    overlaps = int(np.count_nonzero(writes > 1))
    if gaps:
        out = _fill_gaps(out, writes == 0)
    present = np.zeros(int(labels.max(initial=0)) + 1, bool)
    present[out.ravel()] = True
    empty = int(np.count_nonzero(~present[labels]))
    return out, ps, {"gaps": gaps, "overlaps": overlaps, "empty_cells": empty,
                     "pixel_aspect": psy / ps}


def _fill_gaps(img, hole):
    """Give uncovered pixels (rounding on shared edges; measure-zero) a neighbour's label."""
    from scipy import ndimage

    idx = ndimage.distance_transform_edt(hole, return_distances=False, return_indices=True)
    return img[tuple(idx)]


def _imaging(img: np.ndarray, t: int, effects: dict, rng: np.random.Generator) -> np.ndarray:
    from scipy import ndimage

    out = img.astype(np.float64, copy=True)
    if "bleaching" in effects:
        out *= math.exp(-float(effects["bleaching"]) * t)
    if "background" in effects:
        out += float(effects["background"])
    if "blur" in effects:
        out = ndimage.gaussian_filter(out, float(effects["blur"]), mode="wrap")
    if "poisson" in effects:
        lam = float(effects["poisson"])
        out = rng.poisson(np.clip(out, 0, None) * lam) / lam
    if "gaussian" in effects:
        out = out + rng.normal(0.0, float(effects["gaussian"]), out.shape)
    return out


_EFFECTS = ("bleaching", "background", "blur", "poisson", "gaussian", "drift")
_CHANNELS = ("inv_area", "membrane")


def render_frames(frames, box, pixels_per_unit: float = 8.0, channels=("inv_area",),
                  effects=None, seed=0, membrane_width: float = 1.0, frame_interval=None,
                  time_unit: str = "model time"):
    """Render a sequence of frames ``[(cell_ids, polygons, areas), ...]`` to a Movie.

    ``areas`` are the exact polygon areas (used by ``inv_area``). Returns
    ``(movie, truth, stats)``: ``truth`` is a DataFrame (frame, label, cell_id, area) of the
    rendered cells, ``stats`` a list of :func:`rasterize` stats per frame. See the module
    docstring for channels and effects.
    """
    import pandas as pd

    from epitool import Movie
    from epitool.synthetic import membrane_image

    effects = dict(effects or {})
    bad = set(effects) - set(_EFFECTS)
    if bad:
        raise InputError(f"unknown imaging effect(s) {sorted(bad)}; known: {list(_EFFECTS)}")
    bad = set(channels) - set(_CHANNELS)
    if bad:
        raise InputError(f"unknown channel(s) {sorted(bad)}; known: {list(_CHANNELS)}")
    rng = np.random.default_rng(seed)
    labs, imgs, truth, stats = [], {c: [] for c in channels}, [], []
    ps = None
    for t, (ids, polys, areas) in enumerate(frames):
        ids = np.asarray(ids, dtype=np.int64)
        lab, ps, st = rasterize(polys, ids + 1, box, pixels_per_unit)
        stats.append(st)
        if "drift" in effects:
            dy, dx = effects["drift"]
            lab = np.roll(lab, (int(round(dy * t)), int(round(dx * t))), axis=(0, 1))
        labs.append(lab)
        truth.append(pd.DataFrame({"frame": t, "label": ids + 1, "cell_id": ids,
                                   "area": np.asarray(areas, dtype=np.float64)}))
        lut = np.zeros(int(ids.max(initial=0)) + 2)
        if "inv_area" in channels:
            lut[ids + 1] = 1.0 / np.asarray(areas, dtype=np.float64)
            imgs["inv_area"].append(_imaging(lut[lab], t, effects, rng))
        if "membrane" in channels:
            mem = membrane_image(lab, width=membrane_width, blur=0.0, noise=0.0, periodic=True)
            imgs["membrane"].append(_imaging(mem, t, effects, rng))
    movie = Movie(labels=np.stack(labs), images={c: np.stack(v) for c, v in imgs.items()},
                  pixel_size=ps, frame_interval=frame_interval, space_unit="model length",
                  time_unit=time_unit, periodic=True,
                  source={"reader": "epimodel.render", "pixels_per_unit": 1.0 / ps,
                          "channels": list(channels), "effects": effects})
    return movie, pd.concat(truth, ignore_index=True), stats


def _frame_interval(times: np.ndarray, idx: list) -> float | None:
    """The time between consecutive rendered frames (recorded frames ``idx`` of a run whose
    frame times are ``times``): ``frames=range(0, 7, 2)`` of a run recorded every 2 time
    units is a movie with frames 4 apart. A Movie has one frame interval: frames not evenly
    spaced in time are refused, except a last recorded frame that ends a run between two
    recording times (``run.steps`` not a multiple of ``record.every``), which is left out of
    the spacing (a warning says so)."""
    if len(idx) and (min(idx) < 0 or max(idx) >= len(times)):
        raise InputError(f"render: frames must be recorded frame numbers 0..{len(times) - 1} "
                         f"(got {min(idx)}..{max(idx)})")
    if len(idx) < 2:
        return None
    d = np.diff(times[np.asarray(idx)])
    step = d[0]
    uneven = ~np.isclose(d, step, rtol=1e-9, atol=0.0)
    short_end = uneven[-1] and idx[-1] == len(times) - 1 and 0 < d[-1] < step
    if uneven[:-1].any() or (uneven[-1] and not short_end) or not step > 0:
        raise InputError("render: the frames must be in time order and evenly spaced (a movie "
                         f"has one frame interval); their times are {times[np.asarray(idx)][:8].tolist()}"
                         f"{' ...' if len(idx) > 8 else ''}")
    if uneven[-1]:
        import warnings

        from epitool.errors import EpitoolWarning

        warnings.warn(EpitoolWarning(
            f"render: the last frame (time {times[idx[-1]]:g}) is {d[-1]:g} after the one before, "
            f"not the frame interval {step:g} (the run ended between two recording times)"))
    return float(step)


def render(trajectory, pixels_per_unit: float = 8.0, channels=("inv_area",), effects=None,
           frames=None, seed=0, membrane_width: float = 1.0):
    """Render a recorded :class:`epimodel.store.Trajectory` to an :class:`epitool.Movie`.

    Returns ``(movie, truth, stats)`` as :func:`render_frames`; the frame interval is the
    time between the rendered frames in model time units (the recording interval times the
    stride of ``frames``: ``frames=range(0, 7, 2)`` of a run recorded every 2 time units
    gives 4; frames not evenly spaced in time are refused with an InputError), and ``truth`` also has the
    simulation's ``x, y`` (centroid), ``n_neighbors`` and ``parent_id`` (the mother's cell id
    for daughters of a division, -1 otherwise) of every cell; :func:`true_contacts` gives the
    true neighbour pairs.
    """
    import pandas as pd

    cells = trajectory.cells
    fr = trajectory.frames
    idx = list(range(len(fr))) if frames is None else [int(f) for f in frames]
    dt = _frame_interval(fr["time"].to_numpy(), idx)

    def gen():
        for f in idx:
            ids, polys = trajectory.polygons(int(fr["frame"].iloc[f]))
            area = cells[cells["frame"] == fr["frame"].iloc[f]].set_index("cell_id")["area"]
            yield ids, polys, area.reindex(ids).to_numpy()

    movie, truth, stats = render_frames(gen(), trajectory.box, pixels_per_unit, channels, effects,
                                        seed, membrane_width, frame_interval=dt)
    # the simulation's own positions, neighbour counts and parentage, for validation
    frame_no = fr["frame"].to_numpy()[np.asarray(list(idx), dtype=np.int64)]
    keys = pd.MultiIndex.from_arrays([frame_no[truth["frame"].to_numpy()], truth["cell_id"].to_numpy()])
    byk = cells.set_index(["frame", "cell_id"])
    for col in ("x", "y", "n_neighbors"):
        if col in byk.columns:
            truth[col] = byk[col].reindex(keys).to_numpy()
    if "parent_id" in byk.columns:
        truth["parent_id"] = byk["parent_id"].reindex(keys).to_numpy().astype(np.int64)
    else:
        truth["parent_id"] = -1
    return movie, truth, stats


def polygon_contacts(ids, polygons, box, decimals: int = 7):
    """True contact table ``(focal, neighbor, length)`` of one frame of polygons.

    Two cells are neighbours when their outlines share an edge (found by the edge's two
    vertices, wrapped into the box and rounded to ``decimals``); ``length`` is the edge
    length in model units. Labels are ``cell_id + 1`` as in the render. Symmetric.
    """
    import pandas as pd

    box = np.asarray(box, dtype=float)
    seen = {}
    rows = []
    for cid, p in zip(np.asarray(ids), polygons):
        p = np.asarray(p, dtype=float)
        q = np.round(np.mod(p, box), decimals)
        q = np.where(q >= np.round(box, decimals), 0.0, q)  # a vertex on the far edge wraps to 0
        for i in range(len(p)):
            j = (i + 1) % len(p)
            a, b = tuple(q[i]), tuple(q[j])
            key = (a, b) if a <= b else (b, a)
            other = seen.pop(key, None)
            if other is None:
                seen[key] = int(cid)
            elif other != cid:
                length = float(np.hypot(*(p[j] - p[i])))
                rows += [(other + 1, int(cid) + 1, length), (int(cid) + 1, other + 1, length)]
    df = pd.DataFrame(rows, columns=["focal", "neighbor", "length"])
    return df.groupby(["focal", "neighbor"], as_index=False)["length"].sum()


def true_contacts(trajectory, frames=None):
    """:func:`polygon_contacts` of every recorded frame: ``frame, focal, neighbor, length``
    with ``frame`` counted as in :func:`render` (0, 1, ... over the rendered frames)."""
    import pandas as pd

    fr = trajectory.frames
    idx = range(len(fr)) if frames is None else list(frames)
    parts = []
    for t, f in enumerate(idx):
        ids, polys = trajectory.polygons(int(fr["frame"].iloc[f]))
        parts.append(polygon_contacts(ids, polys, trajectory.box).assign(frame=t))
    out = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=["frame", "focal", "neighbor", "length"])
    return out[["frame", "focal", "neighbor", "length"]]
