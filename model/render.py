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
from dataclasses import dataclass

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


def rasterize(polygons, labels, box, pixels_per_unit: float, shrunk=None):
    """Label image of one frame of polygons on the periodic box.

    Parameters
    ----------
    polygons : list of ndarray (n_i, 2)
        Cell outlines ``(x, y)`` in model units (any periodic image; wrapped here).
    labels : ndarray (P,) int
        Label of each polygon (e.g. ``cell_id + 1``).
    box : (Lx, Ly)
    pixels_per_unit : float
    shrunk : array of int, optional
        Labels of polygons drawn smaller than the cell (:class:`MitoticRounding`): the
        pixels they leave uncovered go to the nearest *other* cell, never back to them.

    Returns
    -------
    image : ndarray (Y, X) int32
    pixel_size : float
        Pixel width (x); the pixel height differs by at most 0.1 % (see :func:`image_shape`).
    stats : dict
        ``gaps`` (pixels no polygon covered, filled from a neighbour; with ``shrunk``
        these include the pixels the shrunk polygons freed), ``overlaps`` (pixels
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
        hole = writes == 0
        if shrunk is not None and len(shrunk):
            # a rounded cell's freed pixels go to its neighbours: take them from the
            # nearest pixel of a cell that is not shrunk
            away = hole | np.isin(out, np.asarray(shrunk, np.int32))
            if not away.all():
                out = np.where(hole, _fill_gaps(out, away), out)
            else:
                out = _fill_gaps(out, hole)
        else:
            out = _fill_gaps(out, hole)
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

    ``areas`` are the exact polygon areas (used by ``inv_area``). A frame may carry a fourth
    item, ``footprint``: per cell, the fraction of its area its (already shrunk) polygon
    covers (1 = the cell's own polygon; :class:`MitoticRounding`); the pixels a shrunk
    polygon leaves go to its other neighbours, and ``truth`` gets a ``footprint`` column
    when any is below 1. Returns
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
    any_round = False
    for t, item in enumerate(frames):
        ids, polys, areas = item[:3]
        ids = np.asarray(ids, dtype=np.int64)
        foot = np.ones(len(ids)) if len(item) < 4 else np.asarray(item[3], dtype=np.float64)
        shrunk = ids[foot < 1.0] + 1
        any_round |= bool(len(shrunk))
        lab, ps, st = rasterize(polys, ids + 1, box, pixels_per_unit, shrunk=shrunk)
        stats.append(st)
        if "drift" in effects:
            dy, dx = effects["drift"]
            lab = np.roll(lab, (int(round(dy * t)), int(round(dx * t))), axis=(0, 1))
        labs.append(lab)
        truth.append(pd.DataFrame({"frame": t, "label": ids + 1, "cell_id": ids,
                                   "area": np.asarray(areas, dtype=np.float64),
                                   "footprint": foot}))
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
    truth = pd.concat(truth, ignore_index=True)
    if not any_round:
        truth = truth.drop(columns="footprint")
    return movie, truth, stats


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


@dataclass(frozen=True)
class MitoticRounding:
    """Render option: mothers round up before dividing, as MDCK cells do.

    The vertex model divides a cell by cutting its polygon in two; real epithelial cells
    first round up, so their apical footprint shrinks over the last frames and the two
    daughters appear small inside it and then spread (issue 15: the case that breaks
    IoU-based division detection). This option reproduces that in the *rendered* movie
    only; the simulation is unchanged. Decisions:

    * A cell whose daughters first appear in rendered frame ``f`` is drawn over the
      ``frames`` rendered frames before ``f`` with its polygon shrunk towards its centroid
      (a similarity, so the shape is kept) to an area fraction falling linearly to ``a``
      in frame ``f - 1``: ``1 - (1 - a) k / frames`` for the k-th of those frames. ``a`` is
      drawn per division, uniformly from ``area``, by a generator seeded with
      ``(seed, mother's cell id)``, so a render is reproducible and does not depend on which
      other frames are rendered.
    * The two daughters start in frame ``f`` inside the rounded footprint: both polygons
      are shrunk about their *common* centroid (so they still share their cut edge) to the
      fraction ``a_d = a A_mother / (A_1 + A_2)`` (capped at 1) that makes the pair as large
      as the rounded mother was in ``f - 1`` (the model's daughters may already have grown
      past her by the time they are recorded), and regrow linearly to their own polygons
      over ``spread_frames`` frames (``a_d + (1 - a_d) j / spread_frames`` in ``f + j``).
    * The pixels a shrunk cell leaves go to the nearest cell that is not shrunk (its
      neighbours spread into them; the movie stays confluent, no background gap).
    * Only the label movie and the intensity channels drawn from it change: the truth table
      keeps each cell's model ``area`` (the ``inv_area`` channel is still 1/A of the model
      polygon) and gets a ``footprint`` column, the rendered fraction (1 for most cells).
      Measured areas of rounded cells and of their neighbours therefore differ from the
      model's by design.
    """

    area: tuple = (0.4, 0.6)
    frames: int = 2
    spread_frames: int = 2
    seed: int = 0

    def __post_init__(self):
        lo, hi = (float(v) for v in (self.area if np.ndim(self.area) else (self.area, self.area)))
        if not (0.0 < lo <= hi <= 1.0):
            raise InputError(f"MitoticRounding.area must lie in (0, 1]; got {self.area!r}")
        for k in ("frames", "spread_frames"):
            v = getattr(self, k)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise InputError(f"MitoticRounding.{k} must be an integer >= 1; got {v!r}")
        object.__setattr__(self, "area", (lo, hi))

    def plan(self, cells_per_frame: list) -> list:
        """Footprint fractions per rendered frame: ``[{cell_id: (fraction, group)}]``.

        ``cells_per_frame[t]`` is a DataFrame with ``cell_id``, ``parent_id`` and ``area`` of
        rendered frame ``t``. ``group`` is the cell id of the mother for a pair of daughters (they
        shrink about their common centroid), else the cell's own id.
        """
        n = len(cells_per_frame)
        out = [dict() for _ in range(n)]
        present = [set(c["cell_id"].tolist()) for c in cells_per_frame]
        first_of, last_of = {}, {}
        for t, ids in enumerate(present):
            for c in ids:
                first_of.setdefault(c, t)
                last_of[c] = t
        kids: dict = {}
        for t in range(1, n):
            c = cells_per_frame[t]
            new = c[(c["parent_id"] >= 0) & c["cell_id"].map(lambda i: first_of[i] == t)]
            for cid, mo in zip(new["cell_id"].tolist(), new["parent_id"].tolist()):
                if mo in present[t - 1] and last_of[mo] == t - 1:
                    kids.setdefault((int(mo), t), []).append(int(cid))
        lo, hi = self.area

        def put(t, cid, frac, group):
            old = out[t].get(cid)
            if old is None or frac < old[0]:
                out[t][cid] = (frac, group)

        area = [dict(zip(c["cell_id"].tolist(), c["area"].tolist())) for c in cells_per_frame]
        for (mo, f), ds in sorted(kids.items()):
            a = lo if hi == lo else float(np.random.default_rng([self.seed, mo]).uniform(lo, hi))
            for k in range(1, self.frames + 1):
                t = f - 1 - (self.frames - k)          # k = frames is frame f - 1
                if t >= 0 and mo in present[t]:
                    put(t, mo, 1.0 - (1.0 - a) * k / self.frames, mo)
            # the daughters start inside the rounded footprint: together a x the mother's
            # last area (the model's daughters may already have grown past her)
            pair = sum(area[f][d] for d in ds)
            a_d = min(1.0, a * area[f - 1][mo] / pair) if pair > 0 else a
            for j in range(self.spread_frames):
                t = f + j
                if t >= n:
                    break
                here = [d for d in ds if d in present[t]]
                for d in here:
                    put(t, d, a_d + (1.0 - a_d) * j / self.spread_frames,
                        mo if len(here) == 2 else d)
        return out


def _polygon_centroid(p):
    """Centroid and |area| of polygon ``p`` (n, 2) (shoelace)."""
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a2 = cr.sum()
    return np.array([((x + xn) * cr).sum(), ((y + yn) * cr).sum()]) / (3.0 * a2), abs(a2) / 2


def _shrink_polygons(ids, polys, box, plan_t):
    """Polygons of one frame with the planned cells shrunk (a similarity about the centroid
    of the cell, or of the daughter pair); returns ``(polys, footprint)``."""
    foot = np.ones(len(ids))
    if not plan_t:
        return polys, foot
    box = np.asarray(box, dtype=float)
    pos = {int(c): i for i, c in enumerate(ids)}
    groups: dict = {}
    for cid, (_, g) in plan_t.items():
        if cid in pos:
            groups.setdefault(g, []).append(cid)
    polys = list(polys)
    for members in groups.values():
        shifted, cen, wts = [], [], []
        ref = None
        for cid in members:
            p = np.asarray(polys[pos[cid]], dtype=float)
            c, a = _polygon_centroid(p)
            if ref is None:
                ref = c
            # the periodic image of this polygon nearest to the first member's
            sh = np.round((c - ref) / box) * box
            shifted.append(p - sh)
            cen.append(c - sh)
            wts.append(a)
        centre = np.average(np.asarray(cen), axis=0, weights=np.asarray(wts))
        for cid, q in zip(members, shifted):
            frac = plan_t[cid][0]
            polys[pos[cid]] = centre + math.sqrt(frac) * (q - centre)
            foot[pos[cid]] = frac
    return polys, foot


def render(trajectory, pixels_per_unit: float = 8.0, channels=("inv_area",), effects=None,
           frames=None, seed=0, membrane_width: float = 1.0, rounding=None):
    """Render a recorded :class:`epimodel.store.Trajectory` to an :class:`epitool.Movie`.

    Returns ``(movie, truth, stats)`` as :func:`render_frames`; the frame interval is the
    time between the rendered frames in model time units (the recording interval times the
    stride of ``frames``: ``frames=range(0, 7, 2)`` of a run recorded every 2 time units
    gives 4; frames not evenly spaced in time are refused with an InputError), and ``truth`` also has the
    simulation's ``x, y`` (centroid), ``n_neighbors`` and ``parent_id`` (the mother's cell id
    for daughters of a division, -1 otherwise) of every cell; :func:`true_contacts` gives the
    true neighbour pairs.

    ``rounding`` (None, True or a :class:`MitoticRounding`) draws mothers rounding up before
    they divide (see there); ``truth`` then has a ``footprint`` column.
    """
    import pandas as pd

    cells = trajectory.cells
    fr = trajectory.frames
    idx = list(range(len(fr))) if frames is None else [int(f) for f in frames]
    dt = _frame_interval(fr["time"].to_numpy(), idx)
    if rounding is True:
        rounding = MitoticRounding()
    elif rounding is False:
        rounding = None
    if rounding is not None and not isinstance(rounding, MitoticRounding):
        raise InputError(f"rounding must be None, True or a MitoticRounding; got {rounding!r}")
    # the cell table grouped by frame once (a boolean filter per frame was ~15 s of a
    # Figure 6 profile): rows of one frame are contiguous after a stable sort
    fcol = cells["frame"].to_numpy()
    if len(fcol) > 1 and (np.diff(fcol) < 0).any():
        order = np.argsort(fcol, kind="stable")
        cells_sorted, fcol = cells.iloc[order], fcol[order]
    else:
        cells_sorted = cells

    def rows_of(frame_no):
        lo, hi = np.searchsorted(fcol, [frame_no, frame_no + 1])
        return cells_sorted.iloc[lo:hi]

    frame_nos = [int(fr["frame"].iloc[f]) for f in idx]
    plan = None
    if rounding is not None:
        if "parent_id" not in cells.columns:
            raise InputError("render: rounding needs the cells' parent_id (a run with divisions)")
        plan = rounding.plan([rows_of(f)[["cell_id", "parent_id", "area"]] for f in frame_nos])

    def gen():
        for t, f in enumerate(frame_nos):
            ids, polys = trajectory.polygons(f)
            area = rows_of(f).set_index("cell_id")["area"].reindex(ids).to_numpy()
            if plan is None:
                yield ids, polys, area
            else:
                polys, foot = _shrink_polygons(ids, polys, trajectory.box, plan[t])
                yield ids, polys, area, foot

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
