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
                  margin: float = 3.0, gap: int = 0, shuffle_labels: bool = True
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

    Returns
    -------
    MovingTissue
    """
    rng = _rng(seed)
    ny, nx = int(shape[0]), int(shape[1])
    if n_frames < 1 or n_cells < 1 or ny < 2 or nx < 2:
        raise InputError(f"need n_frames >= 1, n_cells >= 1 and a 2-D shape; got "
                         f"n_frames={n_frames}, n_cells={n_cells}, shape={shape}")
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
    frames, rows = [], []
    for t in range(n_frames):
        pairs_div = np.zeros((0, 2), np.int64)   # daughter seed indices born this frame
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
            pts = _wrap(new, dom)
            age = age + 1
            if division_rate > 0:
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
    ``divisions_predicted``, ``division_precision``.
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
    ptid = m[C.PARENT_TRACK_ID].to_numpy(dtype=float)
    first_of_track = set(m[ok].drop_duplicates(C.TRACK_ID, keep="first").index.tolist())
    right = 0
    for p, ds in events.items():
        mother_track = tid[last_row[p]]
        if np.isfinite(mother_track) and all(
                (d in first_of_track) and ptid[d] == mother_track for d in ds):
            right += 1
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
        "divisions_predicted": n_pred,
        "division_precision": right / n_pred if n_pred else 1.0,
    }
