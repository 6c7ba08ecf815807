"""Synthetic tissue *movies* with known identities and parentage, for tracking and dynamics.

A jittered Voronoi tissue (built on :func:`epitool.synthetic.voronoi_labels`) whose seeds
drift, follow a smooth swirling flow, diffuse, repel each other softly (so cells stay
roughly isotropic, like a confluent monolayer) and divide. Every rendered frame comes with
the truth: which seed (``cell_id``) each label is, and which cell each daughter came from.
:func:`score_tracking` compares a tracker's output with that truth.

This is not the vertex model (:mod:`epimodel`); it is a quick, exactly-known movie.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from . import columns as C
from .errors import InputError
from .synthetic import random_points, voronoi_labels

#: truth columns of :class:`MovingTissue`
CELL_ID = "cell_id"
PARENT_ID = "parent_id"


def _rng(seed):
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


@dataclass(frozen=True)
class MovingTissue:
    """A synthetic label movie and its ground truth.

    Attributes
    ----------
    labels : ndarray (T, Y, X) int32
        Label movie, 0 = background (only when ``gap`` > 0).
    truth : DataFrame
        One row per (frame, label): ``frame, label, cell_id, parent_id, y, x, area``.
        ``cell_id`` is the identity of the seed (never reused), ``parent_id`` the
        ``cell_id`` of the mother (-1 for cells present from the start or entering the
        field of view), ``y, x`` the label's centroid in pixels, ``area`` in pixels.
    periodic : bool
        Whether the movie tiles a torus.
    spacing : float
        Mean cell spacing in pixels (sqrt of the area per cell).
    """

    labels: np.ndarray
    truth: pd.DataFrame
    periodic: bool
    spacing: float

    def to_movie(self, pixel_size=None, frame_interval=None):
        """The labels as an :class:`epitool.Movie`."""
        from .movie import Movie

        return Movie(labels=self.labels, pixel_size=pixel_size, frame_interval=frame_interval,
                     periodic=self.periodic, source={"generator": "epitool.synthetic_motion"})


def _wrap(p, dom):
    """Positions modulo the domain, strictly inside ``[0, dom)`` (cKDTree needs it)."""
    p = np.mod(p, dom)
    return np.where(p >= dom, 0.0, p)


def _render(pts, ids, pairs_div, parent_of, m, shape, dom, periodic, gap):
    """Voronoi frame; a pair of daughters born this frame tiles its mother's cell."""
    if not len(pairs_div):
        return voronoi_labels(shape, pts - m, periodic=periodic, gap=gap, labels=ids)
    a, b = pairs_div[:, 0], pairs_div[:, 1]
    d = pts[b] - pts[a]
    d -= np.round(d / dom) * dom
    mid = pts[a] + d / 2
    mothers = np.array([parent_of[int(i)] for i in ids[a]], np.int64)
    drop = np.zeros(len(pts), bool)
    drop[a] = drop[b] = True
    rp = np.concatenate([pts[~drop], mid])
    ri = np.concatenate([ids[~drop], mothers])
    img = voronoi_labels(shape, rp - m, periodic=periodic, gap=gap, labels=ri)
    flat = img.ravel()
    order = np.argsort(flat, kind="stable")
    sl = flat[order]
    for j, mo in enumerate(mothers):
        lo, hi = np.searchsorted(sl, [mo, mo + 1])
        pix = order[lo:hi]
        if not len(pix):
            continue
        yy, xx = np.divmod(pix, shape[1])
        r = np.column_stack([yy, xx]) + m - mid[j]
        if periodic:
            r -= np.round(r / dom) * dom
        # cut through the mother's centroid, perpendicular to the daughters' axis
        beyond = ((r - r.mean(axis=0)) @ d[j]) > 0
        flat[pix] = np.where(beyond, ids[b[j]], ids[a[j]])
    return flat.reshape(shape)


# Area of a cell of multiplicative weight r (owner of a pixel: the seed with the least
# distance / r) relative to its area at r = 1, among unit-weight neighbours: measured on
# relaxed jittered-grid tissues (30 cells, sd <= 0.017). Used to turn a target area into r.
_R_TABLE = np.array([0.0, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
_A_TABLE = np.array([0.0, 0.023, 0.05, 0.085, 0.125, 0.171, 0.221, 0.274, 0.388, 0.507, 0.63,
                     0.754, 0.876, 1.0])


def _weight_for_area(a):
    """Multiplicative weight giving about ``a`` times a cell's unit-weight area."""
    return np.interp(np.clip(a, 0.0, 1.0), _A_TABLE, _R_TABLE)


def _weighted_owner(pts, rad, query, dom, periodic, tree):
    """Index of the seed minimising distance / rad for each query point (domain coords).

    Every weight is <= 1, so the owner is never farther than the nearest unit-weight seed:
    it is among the few nearest seeds (6 queried; more than 5 shrunk seeds closer than the
    nearest normal one do not occur in these tissues).
    """
    q = np.mod(query, dom) if periodic else query
    if periodic:
        q = np.where(q >= dom, 0.0, q)
    _, own = tree.query(q, k=1, workers=-1)
    k = min(6, len(pts))
    # where the nearest seed has weight 1 it owns the point (every d / r >= d); only points
    # nearest to a shrunk seed need the weighted comparison
    near = np.flatnonzero(rad[own] < 1.0)
    if k > 1 and len(near):
        d, idx = tree.query(q[near], k=k, workers=-1)
        own[near] = idx[np.arange(len(near)), np.argmin(d / rad[idx], axis=1)]
    return own


def _render_rounding(pts, ids, rad, cuts, m, shape, dom, periodic):
    """Weighted Voronoi frame (rounded cells are round and small); each cut splits a
    mother's footprint into two daughters.

    ``cuts``: list of ``(mother_index, id_a, id_b, axis (2,), u)``: the footprint's pixels
    are ordered along ``axis`` and the first fraction ``u`` become ``id_a``. The footprint
    is computed on a patch in domain coordinates (so a mother on the window's edge is cut
    by its whole footprint). Returns the image and, per cut, the two halves' centroids in
    domain coordinates and their areas in pixels.
    """
    ny, nx = shape
    tree = cKDTree(pts, boxsize=dom) if periodic else cKDTree(pts)
    yy, xx = np.mgrid[0:ny, 0:nx]
    grid = np.column_stack([yy.ravel() + m, xx.ravel() + m])
    owner = _weighted_owner(pts, rad, grid, dom, periodic, tree)
    flat = ids[owner].astype(np.int64)
    halves = []
    for mi, ia, ib, axis, u in cuts:
        c = pts[mi]
        half = int(np.ceil(1.6 * np.sqrt(dom[0] * dom[1] / len(pts)))) + 2
        # patch on the window's pixel lattice (domain coords = window coords + m)
        cy0, cx0 = int(np.floor(c[0] - m)), int(np.floor(c[1] - m))
        py, px = np.mgrid[cy0 - half:cy0 + half + 1, cx0 - half:cx0 + half + 1]
        pw = np.column_stack([py.ravel(), px.ravel()])           # window coords, unwrapped
        own = _weighted_owner(pts, rad, pw + m, dom, periodic, tree)
        fp = pw[own == mi]
        if not len(fp):
            halves.append(None)
            continue
        proj = (fp - fp.mean(axis=0)) @ axis
        order = np.argsort(proj, kind="stable")
        n_a = int(np.clip(round(u * len(fp)), 1, max(len(fp) - 1, 1)))
        is_a = np.zeros(len(fp), bool)
        is_a[order[:n_a]] = True
        cen = [fp[is_a].mean(axis=0) + m, fp[~is_a].mean(axis=0) + m]
        halves.append((cen, (int(is_a.sum()), int((~is_a).sum()))))
        # write the cut into the window
        wy, wx = fp[:, 0], fp[:, 1]
        if periodic:
            wy, wx = np.mod(wy, ny), np.mod(wx, nx)
            inside = np.ones(len(fp), bool)
        else:
            inside = (wy >= 0) & (wy < ny) & (wx >= 0) & (wx < nx)
        pix = wy[inside] * nx + wx[inside]
        flat[pix] = np.where(is_a[inside], ia, ib)
    return flat.reshape(shape), halves


def _centroids(img: np.ndarray, periodic: bool):
    """Label ids, areas and centroids (pixels) of a label image; circular means if periodic."""
    lab = img.ravel()
    ids = np.unique(lab)
    ids = ids[ids > 0]
    idx = np.searchsorted(ids, lab)
    inside = lab > 0
    idx = idx[inside]
    n = len(ids)
    area = np.bincount(idx, minlength=n).astype(float)
    ny, nx = img.shape
    yy, xx = np.divmod(np.flatnonzero(inside), nx)
    if periodic:
        out = []
        for coord, size in ((yy, ny), (xx, nx)):
            ang = 2 * np.pi * coord / size
            c = np.bincount(idx, np.cos(ang), n)
            s = np.bincount(idx, np.sin(ang), n)
            out.append(np.mod(np.arctan2(s, c), 2 * np.pi) * size / (2 * np.pi))
        cy, cx = out
    else:
        cy = np.bincount(idx, yy, n) / area
        cx = np.bincount(idx, xx, n) / area
    return ids, area, cy, cx


def moving_tissue(shape=(256, 256), n_cells: int = 100, n_frames: int = 20, *, seed=0,
                  noise: float = 0.04, drift=(0.0, 0.0), flow: float = 0.0,
                  division_rate: float = 0.0, min_cycle: int = 10, relax: float = 0.3,
                  periodic: bool = False,
                  margin: float = 3.0, gap: int = 0, shuffle_labels: bool = True,
                  rounding: bool = False, rounded_area=(0.4, 0.6), rounding_frames: int = 2,
                  daughter_split=(0.25, 0.75), spread_rate: float = 1.5
                  ) -> MovingTissue:
    """Render a moving, deforming, dividing Voronoi tissue with known truth.

    Parameters
    ----------
    shape : (int, int)
        ``(Y, X)`` of each frame, pixels.
    n_cells : int
        Number of cells in the field of view at frame 0.
    n_frames : int
        Number of frames ``T``.
    seed : int or numpy.random.Generator
        The same seed gives a bit-identical movie.
    noise : float
        Standard deviation of each seed's random step per frame and per axis, in units of
        the mean cell spacing ``l = sqrt(Y X / n_cells)``.
    drift : (float, float)
        Uniform translation per frame ``(dy, dx)``, in cell spacings.
    flow : float
        Peak speed of a smooth, divergence-free swirling flow (one vortex pair across the
        domain), cell spacings per frame: neighbouring cells move differently, so the
        tissue deforms.
    division_rate : float
        Probability per cell per frame of dividing. The two daughters are placed
        ``0.25 l`` either side of the mother's seed along a random axis, get new ids and
        record the mother as ``parent_id``. In the frame of the division the daughters
        are the mother's Voronoi cell cut in two through its centroid, perpendicular to
        the daughters' axis (as in cytokinesis: they tile the mother exactly); afterwards they are ordinary cells.
    min_cycle : int
        A cell divides only once it is at least this many frames old (a cell cycle: no
        daughter divides again right after its birth). Cells of frame 0 have random ages.
    relax : float
        Strength (0..1) of the soft repulsion between seeds closer than ``l``; keeps cells
        roughly isotropic and separates daughters over a few frames.
    periodic : bool
        The frame is the whole torus (cells wrap). Otherwise the seeds live in a larger
        periodic domain (``margin`` spacings each side) and the frame is a window into it:
        cells leave and enter the field of view as in microscopy. A seed that wraps
        around that outer domain re-enters as a new cell (new ``cell_id``).
    margin : float
        Width of the hidden border around the window, in cell spacings (non-periodic).
    gap : int
        Background lines between cells, pixels.
    shuffle_labels : bool
        Relabel every frame with a random permutation of ``1..n``, so labels carry no
        identity from frame to frame (as with Cellpose output).
    rounding : bool
        Mitotic rounding (MDCK-like; needs ``gap=0``). Frames are then multiplicatively
        weighted Voronoi tessellations (a pixel belongs to the seed of least
        ``distance / r``; a cell with ``r < 1`` is small and round, its neighbours take the
        freed space). A cell chosen to divide shrinks over ``rounding_frames`` frames to a
        fraction drawn from ``rounded_area`` of its area (its last frame is the smallest);
        in the next frame its footprint, at the same weight and after one more step of
        motion, is cut perpendicular to a random axis into two daughters, the first taking a
        fraction drawn from ``daughter_split`` of the pair's area; the daughters then grow
        by ``spread_rate`` in area per frame until they are ordinary cells. Without it
        (default) the movie is exactly the plain one for a seed.
    rounded_area : (float, float)
        Range of the mother's final area as a fraction of its unrounded area.
    rounding_frames : int
        Frames over which the mother shrinks (linearly in area).
    daughter_split : (float, float)
        Range of the first daughter's share of the pair's area at birth.
    spread_rate : float
        Factor by which a daughter's area grows per frame until it is a normal cell (> 1).

    Returns
    -------
    MovingTissue
    """
    rng = _rng(seed)
    ny, nx = int(shape[0]), int(shape[1])
    if n_frames < 1 or n_cells < 1 or ny < 2 or nx < 2:
        raise InputError(f"need n_frames >= 1, n_cells >= 1 and a 2-D shape; got "
                         f"n_frames={n_frames}, n_cells={n_cells}, shape={shape}")
    if rounding:
        lo_a, hi_a = (float(v) for v in rounded_area)
        lo_u, hi_u = (float(v) for v in daughter_split)
        if gap:
            raise InputError("rounding=True draws touching cells only (gap=0)")
        if not (0.0 < lo_a <= hi_a <= 1.0 and 0.0 < lo_u <= hi_u < 1.0):
            raise InputError(f"rounded_area must lie in (0, 1] and daughter_split in (0, 1); "
                             f"got {rounded_area!r}, {daughter_split!r}")
        if int(rounding_frames) != rounding_frames or rounding_frames < 1 or not spread_rate > 1.0:
            raise InputError(f"need an integer rounding_frames >= 1 and spread_rate > 1; got "
                             f"{rounding_frames!r}, {spread_rate!r}")
        rounding_frames = int(rounding_frames)
    ell = float(np.sqrt(ny * nx / n_cells))
    m = 0.0 if periodic else float(margin) * ell
    dom = np.array([ny + 2 * m, nx + 2 * m])
    n_dom = int(round(n_cells * dom[0] * dom[1] / (ny * nx)))
    pts = random_points(tuple(dom), n_dom, rng)
    ids = np.arange(1, n_dom + 1)
    age = rng.integers(0, max(int(min_cycle), 1) * 2, n_dom)
    next_id = n_dom + 1
    parent_of: dict[int, int] = {}
    drift = np.asarray(drift, float) * ell
    # rounding state per seed: weight, frames of shrinking left (-1: none, 0: divides now),
    # final area fraction of a rounding mother, area fraction of a growing daughter
    rad = np.ones(n_dom)
    left = np.full(n_dom, -1, np.int64)
    f_end = np.ones(n_dom)
    grow = np.ones(n_dom)
    frames, rows = [], []
    for t in range(n_frames):
        pairs_div = np.zeros((0, 2), np.int64)   # daughter seed indices born this frame
        cuts = []
        if t > 0:
            # motion: drift + swirl + diffusion, then soft repulsion
            step = drift + rng.normal(0.0, noise * ell, size=pts.shape)
            if flow:
                ky, kx = 2 * np.pi / dom
                sy, sx = np.sin(ky * pts[:, 0]), np.sin(kx * pts[:, 1])
                cy, cx = np.cos(ky * pts[:, 0]), np.cos(kx * pts[:, 1])
                # stream function psi = sin(ky y) sin(kx x); v = (dpsi/dx, -dpsi/dy)
                vy, vx = sy * cx, -cy * sx
                step += flow * ell * np.column_stack([vy, vx])
            new = pts + step
            # a seed wrapping the outer domain of a windowed movie becomes a new cell
            if not periodic:
                wrapped = np.any((new < 0) | (new >= dom), axis=1)
                if wrapped.any():
                    k = int(wrapped.sum())
                    ids = ids.copy()
                    ids[wrapped] = np.arange(next_id, next_id + k)
                    next_id += k
                    if rounding:   # a new cell: not rounding, not growing
                        rad[wrapped], left[wrapped], grow[wrapped] = 1.0, -1, 1.0
            pts = _wrap(new, dom)
            age = age + 1
            if rounding and division_rate > 0:
                draw = rng.random(len(pts))
                # mothers done rounding divide now: their footprint is cut after rendering
                for mi in np.flatnonzero(left == 0):
                    ang = rng.uniform(0, np.pi)
                    u = rng.uniform(lo_u, hi_u)
                    ia, ib = next_id, next_id + 1
                    next_id += 2
                    parent_of[ia] = parent_of[ib] = int(ids[mi])
                    cuts.append((int(mi), ia, ib, np.array([np.sin(ang), np.cos(ang)]), u))
                start = (draw < division_rate) & (age >= min_cycle) & (left < 0) & (grow >= 1.0)
                k = int(start.sum())
                if k:
                    left[start] = rounding_frames
                    f_end[start] = rng.uniform(lo_a, hi_a, k)
                shrinking = left > 0
                done = rounding_frames - left[shrinking] + 1
                rad[shrinking] = _weight_for_area(
                    1.0 - (1.0 - f_end[shrinking]) * done / rounding_frames)
                left[shrinking] -= 1
                growing = grow < 1.0
                grow[growing] = np.minimum(1.0, grow[growing] * spread_rate)
                rad[growing] = _weight_for_area(grow[growing])
            elif division_rate > 0:
                div = (rng.random(len(pts)) < division_rate) & (age >= min_cycle)
                if div.any():
                    k = int(div.sum())
                    ang = rng.uniform(0, np.pi, k)
                    off = 0.25 * ell * np.column_stack([np.sin(ang), np.cos(ang)])
                    mothers = ids[div]
                    d_ids = np.arange(next_id, next_id + 2 * k)
                    next_id += 2 * k
                    for j, mo in enumerate(mothers):
                        parent_of[int(d_ids[2 * j])] = int(mo)
                        parent_of[int(d_ids[2 * j + 1])] = int(mo)
                    keep = ~div
                    pts = _wrap(np.concatenate([pts[keep], pts[div] + off, pts[div] - off]), dom)
                    ids = np.concatenate([ids[keep], d_ids[0::2], d_ids[1::2]])
                    age = np.concatenate([age[keep], np.zeros(2 * k, age.dtype)])
                    nk = int(keep.sum())
                    pairs_div = np.column_stack([nk + np.arange(k), nk + k + np.arange(k)])

            if relax > 0:
                tree = cKDTree(pts, boxsize=dom)
                pairs = tree.query_pairs(ell, output_type="ndarray")
                if len(pairs) and len(pairs_div):
                    # newborn daughters do not push yet: in their first frame they tile the
                    # mother's cell, whose neighbours have not been displaced by the division
                    born = np.zeros(len(pts), bool)
                    born[pairs_div.ravel()] = True
                    pairs = pairs[~(born[pairs[:, 0]] | born[pairs[:, 1]])]
                if len(pairs):
                    d = pts[pairs[:, 0]] - pts[pairs[:, 1]]
                    d -= np.round(d / dom) * dom
                    r = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
                    push = (relax * 0.5 * (ell - r) / r)[:, None] * d * 0.5
                    disp = np.zeros_like(pts)
                    np.add.at(disp, pairs[:, 0], push)
                    np.add.at(disp, pairs[:, 1], -push)
                    pts = _wrap(pts + disp, dom)
        if rounding:
            img, halves = _render_rounding(pts, ids, rad, cuts, m, (ny, nx), dom, periodic)
            if cuts:
                # the mothers' seeds give way to their daughters' (at the halves' centroids,
                # with weights matching their areas), which then grow
                mo = np.array([c[0] for c in cuts])
                keep = np.ones(len(pts), bool)
                keep[mo] = False
                d_pts, d_ids, d_grow = [], [], []
                for (mi, ia, ib, axis, u), h in zip(cuts, halves):
                    if h is None:   # pragma: no cover - a footprint always has pixels
                        off = 0.25 * ell * np.sqrt(f_end[mi]) * axis
                        cen, area = [pts[mi] - off, pts[mi] + off], (u, 1.0 - u)
                        a_frac = [f_end[mi] * a for a in area]
                    else:
                        cen, area = h
                        a_frac = [a / ell**2 for a in area]
                    d_pts += cen
                    d_ids += [ia, ib]
                    d_grow += a_frac
                nd = len(d_ids)
                d_grow = np.minimum(np.asarray(d_grow), 1.0)
                pts = _wrap(np.concatenate([pts[keep], np.asarray(d_pts)]), dom)
                ids = np.concatenate([ids[keep], np.asarray(d_ids, ids.dtype)])
                age = np.concatenate([age[keep], np.zeros(nd, age.dtype)])
                rad = np.concatenate([rad[keep], _weight_for_area(d_grow)])
                left = np.concatenate([left[keep], np.full(nd, -1, np.int64)])
                f_end = np.concatenate([f_end[keep], np.ones(nd)])
                grow = np.concatenate([grow[keep], d_grow])
        else:
            img = _render(pts, ids, pairs_div, parent_of, m, (ny, nx), dom, periodic, gap)
        cid, area, cy, cx = _centroids(img, periodic)
        if shuffle_labels:
            lab = rng.permutation(len(cid)) + 1
            lut_sorted = lab  # cid is sorted; label of cid[i] is lab[i]
            img = lut_sorted[np.searchsorted(cid, img)] * (img > 0)
        else:
            lab = cid
        frames.append(img.astype(np.int32))
        rows.append(pd.DataFrame({
            C.FRAME: t, C.LABEL: lab.astype(np.int64), CELL_ID: cid.astype(np.int64),
            PARENT_ID: np.array([parent_of.get(int(c), -1) for c in cid], np.int64),
            C.Y: cy, C.X: cx, C.AREA: area,
        }))
    truth = pd.concat(rows, ignore_index=True).sort_values([C.FRAME, C.LABEL], ignore_index=True)
    return MovingTissue(labels=np.stack(frames), truth=truth, periodic=periodic, spacing=ell)


def _links(frame: np.ndarray, key: np.ndarray, order_rows: np.ndarray):
    """Consecutive appearances (row_a, row_b) of the same ``key``, rows sorted by frame."""
    o = np.lexsort((frame, key))
    k = key[o]
    same = k[1:] == k[:-1]
    return order_rows[o[:-1][same]], order_rows[o[1:][same]]


def score_tracking(tracks: pd.DataFrame, truth: pd.DataFrame, min_area: float = 0.0) -> dict:
    """Link and division accuracy of a tracking result against :class:`MovingTissue` truth.

    A *link* joins two consecutive appearances of the same cell (consecutive frames, or
    across frames where the cell was out of view); a *division* is a mother's last
    appearance plus both daughters' first appearances. A division counts as right when
    both daughters start tracks whose ``parent_track_id`` is the track ending at the
    mother. Rows the tracker dropped count as missed, except truth cells smaller than
    ``min_area`` pixels, which are removed from the truth first (use the tracker's
    ``min_area``: border slivers of a few pixels are not cells anyone wants linked).

    Returns
    -------
    dict with ``links_true``, ``links_found``, ``links_predicted``, ``link_recall``, ``link_precision``,
    ``divisions_true``, ``divisions_right``, ``division_recall``,
    ``divisions_observed``, ``divisions_observed_right``, ``division_recall_observed``
    (only divisions whose two daughters are both first seen in the frame after the
    mother's last: at the edge of a windowed movie one daughter can enter the field of view
    frames later, which no frame-pair tracker can parent), ``divisions_predicted``,
    ``division_precision``.
    """
    key = [C.FRAME, C.LABEL]
    truth = truth[truth[C.AREA] >= min_area]
    m = truth.reset_index(drop=True).merge(tracks[key + [C.TRACK_ID, C.PARENT_TRACK_ID]], on=key, how="left")
    rows = np.arange(len(m))
    fr = m[C.FRAME].to_numpy()
    ta, tb = _links(fr, m[CELL_ID].to_numpy(), rows)
    tid = m[C.TRACK_ID].to_numpy(dtype=float)
    ok = np.isfinite(tid)
    pa, pb = _links(fr[ok], tid[ok], rows[ok])
    true_set = set(zip(ta.tolist(), tb.tolist()))
    pred_set = set(zip(pa.tolist(), pb.tolist()))
    hit = len(true_set & pred_set)

    # divisions: mother's last row, daughters' first rows
    first = m.drop_duplicates(CELL_ID, keep="first")
    last = m.drop_duplicates(CELL_ID, keep="last")
    last_row = dict(zip(last[CELL_ID], last.index))
    daughters = first[first[PARENT_ID] >= 0]
    events = {}
    for r, p in zip(daughters.index, daughters[PARENT_ID]):
        if p in last_row:
            events.setdefault(int(p), []).append(int(r))
    events = {p: d for p, d in events.items() if len(d) == 2}
    # observed: both daughters first seen in the frame after the mother's last (not a
    # daughter entering the field of view later, which no frame-pair tracker can parent)
    observed = {p for p, ds in events.items()
                if all(fr[d] == fr[last_row[p]] + 1 for d in ds)}
    ptid = m[C.PARENT_TRACK_ID].to_numpy(dtype=float)
    first_of_track = set(m[ok].drop_duplicates(C.TRACK_ID, keep="first").index.tolist())
    right = right_obs = 0
    for p, ds in events.items():
        mother_track = tid[last_row[p]]
        if np.isfinite(mother_track) and all(
                (d in first_of_track) and ptid[d] == mother_track for d in ds):
            right += 1
            right_obs += p in observed
    # predicted divisions: parent tracks with two children
    trk = tracks.drop_duplicates(C.TRACK_ID)
    kids = trk[trk[C.PARENT_TRACK_ID] >= 0].groupby(C.PARENT_TRACK_ID).size()
    n_pred = int((kids == 2).sum())
    return {
        "links_true": len(true_set), "links_found": hit, "links_predicted": len(pred_set),
        "link_recall": hit / len(true_set) if true_set else 1.0,
        "link_precision": hit / len(pred_set) if pred_set else 1.0,
        "divisions_true": len(events), "divisions_right": right,
        "division_recall": right / len(events) if events else 1.0,
        "divisions_observed": len(observed), "divisions_observed_right": right_obs,
        "division_recall_observed": right_obs / len(observed) if observed else 1.0,
        "divisions_predicted": n_pred,
        "division_precision": right / n_pred if n_pred else 1.0,
    }
