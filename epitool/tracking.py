"""Overlap (IoU) tracking of label movies, with divisions and gap closing.

The tracker follows TrackMate's overlap tracker: every cell of frame ``t+1`` (a *target*)
links to the cell of frame ``t`` (a *source*) it overlaps best, when their intersection
over union exceeds ``min_iou``. Divisions are found from the share of each new cell that
came from one mother (rules below), which survives mitotic rounding; TrackMate's own rule
(a source chosen by two targets has divided) is ``divisions="iou"``. Overlaps come
from pixel contingency counts of the two label frames (run-length compressed, then one
``np.unique``), not polygon intersections, so a frame pair of ~1,500 cells costs a few
milliseconds.

Conventions (decisions where TrackMate and the paper are silent)
----------------------------------------------------------------
* A division ends the mother's track; each daughter starts a new track whose
  ``parent_track_id`` is the mother's and whose ``generation`` is the mother's + 1
  (the paper's MSD/Q definition: "daughters start new tracks").
* ``parent_track_id`` is -1 for tracks without a mother (first frame, cells entering the
  field of view, unexplained appearances); ``generation`` is 0 for them.
* IoU must be strictly greater than ``min_iou`` (as TrackMate). Ties are broken by the
  lower label, so results are deterministic.
* Gap closing links a track that ended at frame ``s`` (not by division) to a track that
  started without a mother at ``t`` with ``2 <= t - s <= max_gap + 1``, when the two
  cells' IoU (frames ``s`` and ``t`` compared directly) exceeds ``min_iou``; the smallest
  gap is tried first. The closed track keeps its id.
* ``min_area`` (pixels for arrays; ``space_unit``² for a :class:`~epitool.movie.Movie`)
  removes small labels before tracking, like TrackMate's area filter; they are absent
  from the output.

Divisions (``divisions="overlap"``, the default)
------------------------------------------------
Cells round up before dividing: the mother's area shrinks over the last frames and the
two daughters appear small inside its footprint, so a small daughter's IoU with the
mother can be far below ``min_iou`` (a daughter with a quarter of a rounded mother's
footprint has IoU 0.25) and TrackMate's rule (a source chosen by two targets) records it
as a new, unparented cell while its sister continues the mother's track. Divisions are
therefore decided on the overlap relative to each *new* cell: the *share* of a target is
the fraction of its pixels that came from one source. Per frame pair:

D. Division. Source ``a`` divides into ``b1, b2`` when (1) each got more than half of its
   pixels from ``a`` (share > 0.5, so ``a`` is each one's majority source; the two with
   the largest overlaps if more), (2) together they cover at least half of ``a``, and (3)
   the smaller holds at least 20 % of the pair's overlap with ``a``. A mother touching the
   image edge (not for a periodic Movie) needs shares and cover of at least 0.7: that is
   where cells enter and leave the field of view. Both daughters start new tracks parented
   to ``a``'s track, whatever IoU links they had (the IoU continuation of a rounded mother
   is thereby reconciled into the division); their first ``link_iou`` is their IoU with
   the mother, which may be below ``min_iou``.
R. Rounded mother. A small daughter moving ~2 px in a frame can leave the rounded
   footprint: only 35-50 % of its pixels come from the mother (its plurality source is
   often a neighbour), so rule D misses the division (measured: every miss left by rule D
   on the rounding generator at 2 px/frame, docs/dynamics.md). The tracker therefore
   keeps each track's area over the two frames before; a source whose area fell to
   <= ``ROUND_SHRINK`` (0.8) of the larger of them has *rounded*, and divides into its two
   largest-overlap targets among those that got > ``ROUND_SHARE`` (0.3) of their pixels
   from it when the first got > 0.5, together they cover >= 0.5 of it, the smaller holds
   >= ``ROUND_BALANCE`` (0.15) of the pair's overlap, and neither is another source's IoU
   continuation (that would be a neighbour). Not applied on the image edge; there a
   rounded mother passes rule D with the interior thresholds (a cell sliding out also
   shrinks, but its pixels do not give two new cells majorities). On the rounding
   generator 2 % of non-dividing cells shrink that much in two frames (6 % in a windowed
   movie, mostly cells leaving the field), against every mother (median 0.45-0.49, 99th
   percentile 0.65-0.70); they then also need an unclaimed second target with a third of
   its pixels from them, so false divisions stay as rare as before.
N. A cell born by a division in frame ``t`` whose sister has no IoU successor in
   ``t + 1`` does not divide between ``t`` and ``t + 1``: the smaller sister slid over it
   in its first frame (rule D would call a second division). A daughter whose sister
   continues may divide at once (a cell cycle shorter than the frame interval, as in
   fast vertex-model runs).
C. Continuation. Otherwise the IoU linker (``mode``) decides; a source chosen by several
   targets keeps the best-IoU one as its continuation and the others start unparented
   tracks. C2: a cell still unlinked whose majority source (share > 0.5) has no successor
   continues that source's track (a small cell moving fast; its ``link_iou`` may be below
   ``min_iou``). C3: a cell still unlinked continues the successor-less source that gave
   it the largest share, if over 0.3 (a small daughter that moved 3-4 px, whose IoU with
   itself fell below ``min_iou`` and whose sister gave it more pixels).
E. Entering cells. A cell that got most of its pixels from background, from below-
   ``min_area`` labels or from no single cell, or that takes a sliver (< 20 %) of a cell
   that continues, starts an unparented track. At the edge of the field of view a cell
   sliding in takes pixels from the edge cell it displaces: rule D's stricter edge
   thresholds keep this from being called a division.
S. Segmentation errors. A fragment cut off a cell (rule 3 fails) is an unparented track
   and the cell continues. A merge of two cells is the best-IoU source's continuation; the
   other track ends ("lost"). Not told apart from one frame pair: a cell wrongly cut into
   two comparable halves is reported as a division, and a merged pair that splits again
   as a division of the merged track.

``divisions="iou"`` is TrackMate's (and laptrack's) rule exactly: a source chosen by two or
more targets above ``min_iou`` has divided; the two targets overlapping it best are its
daughters, the others start unparented tracks.
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import columns as C
from .errors import InputError
from .movie import FrameStack, Movie

_MODES = ("greedy", "global")
_DIVISIONS = ("overlap", "iou")


# --------------------------------------------------------------------------- overlaps
def pair_counts(a: np.ndarray, b: np.ndarray):
    """Sparse contingency table of two label frames.

    Parameters
    ----------
    a, b : ndarray (Y, X) int
        Label frames of equal shape (0 = background).

    Returns
    -------
    la : ndarray (K,) int64
        Label in ``a`` of each overlapping pair (0 included).
    lb : ndarray (K,) int64
        Label in ``b``.
    count : ndarray (K,) int64
        Number of pixels labelled ``la`` in ``a`` and ``lb`` in ``b``.

    Notes
    -----
    Pixels are first run-length compressed along raster order (neighbouring pixels
    almost always carry the same pair), so the sort that merges duplicate pairs handles
    tens of thousands of runs instead of a million pixels.
    """
    a = np.ascontiguousarray(a).ravel()
    b = np.ascontiguousarray(b).ravel()
    n = a.size
    if n == 0:
        z = np.zeros(0, np.int64)
        return z, z, z
    if a.dtype.kind in "iu" and b.dtype.kind in "iu":
        lo = min(int(a.min()), int(b.min()))
        top_a, top_b = int(a.max()), int(b.max())
        # labels small enough for a lookup table (as label images are): one compiled pass
        if lo >= 0 and max(top_a, top_b) < max(1 << 22, 4 * n):
            return _pair_counts_lut(a, b, top_a, top_b)
    return _pair_counts_sort(a, b)


def _pair_counts_sort(a: np.ndarray, b: np.ndarray):
    """:func:`pair_counts` by run-length compression and sorts (any integer labels; the
    reference the compiled path is tested against)."""
    n = a.size
    change = np.empty(n, bool)
    change[0] = True
    np.not_equal(a[1:], a[:-1], out=change[1:])
    change[1:] |= b[1:] != b[:-1]
    starts = np.flatnonzero(change)
    runs = np.diff(np.append(starts, n))
    ua, ia = np.unique(a[starts], return_inverse=True)
    ub, ib = np.unique(b[starts], return_inverse=True)
    key = ia.astype(np.int64) * len(ub) + ib
    uk, inv = np.unique(key, return_inverse=True)
    count = np.bincount(inv, weights=runs).astype(np.int64)
    return ua[uk // len(ub)].astype(np.int64), ub[uk % len(ub)].astype(np.int64), count


_SLOTS = 8   # partners kept inline per label of ``a`` (a cell overlaps a handful of cells)


@numba.njit(cache=True, nogil=True)
def _pair_counts_lut(a, b, top_a, top_b):
    """:func:`pair_counts` in one pass over the pixels. Each label of ``a`` has a row of
    ``_SLOTS`` inline partner slots (one or two cache lines; a cell overlaps a handful of
    cells) and, past them, a linked overflow list (the background may meet many cells); a
    pixel that continues the previous pixel's pair (most do, along raster rows) only adds
    one to it. Output in the order of :func:`_pair_counts_sort` (by label of ``a``, then of
    ``b``); the counts are exact integers, so the arrays are the same."""
    n = a.size
    W = _SLOTS
    nslot = np.zeros(top_a + 1, np.int64)
    sb = np.empty((top_a + 1, W), np.int64)
    sc = np.zeros((top_a + 1, W), np.int64)
    head = np.full(top_a + 1, -1, np.int64)
    cap = 256
    nxt = np.empty(cap, np.int64)
    eb = np.empty(cap, np.int64)
    ec = np.zeros(cap, np.int64)
    k = 0
    pa = -1
    pb = -1
    run = 0
    for i in range(n + 1):
        if i < n:
            va = np.int64(a[i])
            vb = np.int64(b[i])
            if va == pa and vb == pb:
                run += 1
                continue
        if run > 0:            # flush the run of pair (pa, pb)
            m = nslot[pa]
            q = 0
            while q < m and sb[pa, q] != pb:
                q += 1
            if q < m:
                sc[pa, q] += run
            elif m < W:
                sb[pa, m] = pb
                sc[pa, m] = run
                nslot[pa] = m + 1
            else:
                e = head[pa]
                while e >= 0 and eb[e] != pb:
                    e = nxt[e]
                if e < 0:
                    if k == cap:
                        cap *= 2
                        nxt2 = np.empty(cap, np.int64)
                        eb2 = np.empty(cap, np.int64)
                        ec2 = np.zeros(cap, np.int64)
                        nxt2[:k] = nxt[:k]
                        eb2[:k] = eb[:k]
                        ec2[:k] = ec[:k]
                        nxt = nxt2
                        eb = eb2
                        ec = ec2
                    e = k
                    k += 1
                    eb[e] = pb
                    ec[e] = 0
                    nxt[e] = head[pa]
                    head[pa] = e
                ec[e] += run
        if i < n:
            pa = va
            pb = vb
            run = 1
    total = k + int(nslot.sum())
    la = np.empty(total, np.int64)
    lb = np.empty(total, np.int64)
    cnt = np.empty(total, np.int64)
    j = 0
    for va in range(top_a + 1):
        m0 = j
        for q in range(nslot[va] + 1):
            e = head[va] if q == nslot[va] else -2
            while True:
                if e == -2:
                    vb, c = sb[va, q], sc[va, q]
                elif e >= 0:
                    vb, c = eb[e], ec[e]
                else:
                    break
                # insertion into this label's sorted run of partners
                p = j
                while p > m0 and lb[p - 1] > vb:
                    lb[p] = lb[p - 1]
                    cnt[p] = cnt[p - 1]
                    p -= 1
                lb[p] = vb
                cnt[p] = c
                la[j] = va
                j += 1
                e = -1 if e == -2 else nxt[e]
    return la, lb, cnt


def _two_largest(p, ia, ib, c):
    """Per source with at least two candidate targets: the two that got the most of its
    pixels (ties: lower target label). Returns ``(source, target1, target2, count1,
    count2)``, counts as floats."""
    o = np.lexsort((p.ub[ib], -c, ia))
    ia, ib, c = ia[o], ib[o], c[o]
    first = np.ones(len(ia), bool)
    first[1:] = ia[1:] != ia[:-1]
    start = np.flatnonzero(first)
    count = np.diff(np.append(start, len(ia)))
    two = start[count >= 2]
    return ia[two], ib[two], ib[two + 1], c[two].astype(float), c[two + 1].astype(float)


class _Pairs:
    """Candidate links between the kept labels of two frames (index space)."""

    def __init__(self, a, b, min_area_px, want_a=None, want_b=None):
        la, lb, cnt = pair_counts(a, b)
        self.ua, ia = np.unique(la, return_inverse=True)
        self.ub, ib = np.unique(lb, return_inverse=True)
        self.area_a = np.bincount(ia, weights=cnt).astype(np.int64)
        self.area_b = np.bincount(ib, weights=cnt).astype(np.int64)
        self.keep_a = (self.ua > 0) & (self.area_a >= min_area_px)
        self.keep_b = (self.ub > 0) & (self.area_b >= min_area_px)
        if want_a is not None:
            self.keep_a &= np.isin(self.ua, want_a)
        if want_b is not None:
            self.keep_b &= np.isin(self.ub, want_b)
        ok = self.keep_a[ia] & self.keep_b[ib]
        self.ia, self.ib, self.cnt = ia[ok], ib[ok], cnt[ok]
        self.iou = self.cnt / (self.area_a[self.ia] + self.area_b[self.ib] - self.cnt)


def _best_per_target(ia, ib, iou, la):
    """For each target, the index of its best pair (highest IoU, then lowest label)."""
    if len(ib) == 0:
        return np.zeros(0, np.int64)
    o = np.lexsort((la[ia], -iou, ib))
    first = np.ones(len(o), bool)
    first[1:] = ib[o][1:] != ib[o][:-1]
    return o[first]


def _pair_iou(p: _Pairs, ia, ib):
    """IoU of given (source, target) index pairs (0 where they do not overlap)."""
    key = p.ia.astype(np.int64) * len(p.ub) + p.ib
    o = np.argsort(key)
    want = np.asarray(ia, np.int64) * len(p.ub) + np.asarray(ib, np.int64)
    pos = np.clip(np.searchsorted(key[o], want), 0, max(len(key) - 1, 0))
    hit = len(key) > 0
    out = np.zeros(len(want))
    if hit:
        ok = key[o][pos] == want
        out[ok] = p.iou[o][pos[ok]]
    return out


def _greedy(p: _Pairs, min_iou):
    """TrackMate semantics: each target picks its best source above ``min_iou``.

    Returns ``src_of_target`` (-1 = none) and ``iou_of_target`` over ``p.ub``.
    """
    nb = len(p.ub)
    src = np.full(nb, -1, np.int64)
    val = np.full(nb, np.nan)
    cand = p.iou > min_iou
    ia, ib, iou = p.ia[cand], p.ib[cand], p.iou[cand]
    k = _best_per_target(ia, ib, iou, p.ua)
    src[ib[k]] = ia[k]
    val[ib[k]] = iou[k]
    return src, val


def _global(p: _Pairs, min_iou):
    """One-to-one maximum-IoU assignment, then leftover targets that overlap a matched
    source best become its second daughter (so divisions are still found).

    The bipartite overlap graph is split into connected components; only components
    with more than one source or target go through ``linear_sum_assignment``.
    """
    na, nb = len(p.ua), len(p.ub)
    src = np.full(nb, -1, np.int64)
    val = np.full(nb, np.nan)
    cand = p.iou > min_iou
    ia, ib, iou = p.ia[cand], p.ib[cand], p.iou[cand]
    if len(ia) == 0:
        return src, val
    g = coo_matrix((np.ones(len(ia)), (ia, na + ib)), shape=(na + nb, na + nb))
    _, comp = connected_components(g, directed=False)
    ce = comp[ia]
    deg_a = np.bincount(ia, minlength=na)
    deg_b = np.bincount(ib, minlength=nb)
    simple = (deg_a[ia] == 1) & (deg_b[ib] == 1)
    src[ib[simple]] = ia[simple]
    val[ib[simple]] = iou[simple]
    hard = np.flatnonzero(~simple)
    if len(hard):
        hard = hard[np.argsort(ce[hard], kind="stable")]
        cuts = np.flatnonzero(np.diff(ce[hard])) + 1
        for grp in np.split(hard, cuts):
            ra, ja = np.unique(ia[grp], return_inverse=True)
            rb, jb = np.unique(ib[grp], return_inverse=True)
            w = np.zeros((len(ra), len(rb)))
            w[ja, jb] = iou[grp]
            r, c = linear_sum_assignment(w, maximize=True)
            good = w[r, c] > 0
            src[rb[c[good]]] = ra[r[good]]
            val[rb[c[good]]] = w[r[good], c[good]]
    # second daughters: unmatched targets whose best source is matched
    unmatched = src[ib] < 0
    k = _best_per_target(ia[unmatched], ib[unmatched], iou[unmatched], p.ua)
    ia2, ib2, iou2 = ia[unmatched][k], ib[unmatched][k], iou[unmatched][k]
    # one extra daughter per source: the best-overlapping leftover
    o = np.lexsort((p.ub[ib2], -iou2, ia2))
    first = np.ones(len(o), bool)
    first[1:] = ia2[o][1:] != ia2[o][:-1]
    o = o[first]
    src[ib2[o]] = ia2[o]
    val[ib2[o]] = iou2[o]
    return src, val


#: division rule ("overlap"): a daughter got more than this share of its pixels from the mother
DAUGHTER_SHARE = 0.5
#: ... the two daughters cover at least this fraction of the mother ...
MOTHER_COVER = 0.5
#: ... and the smaller takes at least this fraction of the pair's overlap with the mother
MIN_BALANCE = 0.2
#: a mother touching the image edge (cells enter and leave there) needs both shares and
#: the cover to reach this
EDGE_SHARE = 0.7


#: rule R (a rounded mother): the mother's area is at most this fraction of its track's
#: largest area over the two frames before ...
ROUND_SHRINK = 0.8
#: ... and its second daughter got more than this share of its pixels from it
ROUND_SHARE = 0.3
#: ... and holds at least this fraction of the pair's overlap with the mother
ROUND_BALANCE = 0.15


def _rounded_divisions(p: _Pairs, src, shrunk, taken_a, taken_b, at_edge):
    """Divisions of rounded mothers whose small daughter moved off the footprint (module
    notes, rule R).

    ``src`` is the IoU linker's source per target; ``shrunk`` flags sources whose track
    shrank (rounding); ``taken_a``/``taken_b`` are mothers/daughters of rule D already;
    ``at_edge`` flags sources on the image edge. Returns ``(mother, d1, d2)`` index arrays
    with ``d1`` the larger overlap.
    """
    e = np.zeros(0, np.int64)
    cand_a = shrunk & ~taken_a & ~at_edge
    # only targets with a sizable share of the mother compete (a big neighbour that took
    # a strip of the rounded footprint is no daughter)
    sel = cand_a[p.ia] & ~taken_b[p.ib] & (p.cnt > ROUND_SHARE * p.area_b[p.ib])
    ia, ib, c = p.ia[sel], p.ib[sel], p.cnt[sel]
    if len(ia) < 2:
        return e, e, e
    m, b1, b2, c1, c2 = _two_largest(p, ia, ib, c)
    ok = ((c1 > DAUGHTER_SHARE * p.area_b[b1]) & (c2 > ROUND_SHARE * p.area_b[b2])
          & (c1 + c2 >= MOTHER_COVER * p.area_a[m]) & (c2 >= ROUND_BALANCE * (c1 + c2))
          # the small daughter is nobody else's continuation (else it is a neighbour)
          & ((src[b2] < 0) | (src[b2] == m)) & ((src[b1] < 0) | (src[b1] == m)))
    m, b1, b2 = m[ok], b1[ok], b2[ok]
    # a target claimed by two mothers is given to neither
    allb = np.concatenate([b1, b2])
    u, n = np.unique(allb, return_counts=True)
    dup = u[n > 1]
    good = ~np.isin(b1, dup) & ~np.isin(b2, dup)
    return m[good], b1[good], b2[good]


#: rule G (daughters that grew past the mother's footprint): each got more than this share
#: of its pixels from the mother ...
GROWN_SHARE = 0.4
#: ... they cover at least this fraction of the mother ...
GROWN_COVER = 0.9
#: ... and split her as comparable halves (the smaller >= this fraction of the overlap)
GROWN_BALANCE = 0.35


def _grown_divisions(p: _Pairs, src, taken_a, taken_b, at_edge):
    """Divisions whose daughters both outgrew the mother's footprint (module notes, rule
    G). Arguments as :func:`_rounded_divisions`; returns ``(mother, d1, d2)``."""
    e = np.zeros(0, np.int64)
    share = p.cnt / p.area_b[p.ib]
    sel = (share > GROWN_SHARE) & ~taken_a[p.ia] & ~at_edge[p.ia] & ~taken_b[p.ib]
    ia, ib, c = p.ia[sel], p.ib[sel], p.cnt[sel]
    if len(ia) < 2:
        return e, e, e
    # a target's largest source only (two sources can each give it > 0.4)
    o = np.lexsort((p.ua[ia], -c, ib))
    first = np.ones(len(o), bool)
    first[1:] = ib[o][1:] != ib[o][:-1]
    ia, ib, c = ia[o][first], ib[o][first], c[o][first]
    m, b1, b2, c1, c2 = _two_largest(p, ia, ib, c)
    ok = ((c1 + c2 >= GROWN_COVER * p.area_a[m]) & (c2 >= GROWN_BALANCE * (c1 + c2))
          & ((src[b2] < 0) | (src[b2] == m)) & ((src[b1] < 0) | (src[b1] == m)))
    return m[ok], b1[ok], b2[ok]


def _edge_labels(img: np.ndarray) -> np.ndarray:
    """Sorted labels on the outermost rows and columns of a frame."""
    return np.unique(np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]]))


def _share_divisions(p: _Pairs, edge_a=None, newborn=None, rounded=None, src=None):
    """Divisions by overlap relative to the daughters' areas (module notes, rule D).

    Returns ``(mother, d1, d2)`` index arrays over ``p.ua``/``p.ub``; ``d1`` overlaps the
    mother more (ties: lower label). ``newborn`` flags sources that may not divide (rule N).
    """
    share = p.cnt / p.area_b[p.ib]
    maj = share > DAUGHTER_SHARE             # a target has at most one such source
    ia, ib, c = p.ia[maj], p.ib[maj], p.cnt[maj]
    e = np.zeros(0, np.int64)
    if len(ia) < 2:
        return e, e, e
    m, b1, b2, c1, c2 = _two_largest(p, ia, ib, c)
    cover = (c1 + c2) / p.area_a[m]
    ok = (cover >= MOTHER_COVER) & (c2 >= MIN_BALANCE * (c1 + c2))
    if newborn is not None:
        ok &= ~newborn[m]
    if src is not None:
        # a daughter is nobody else's IoU continuation (else it is a neighbour's cell,
        # e.g. a spreading daughter, that grew into this one)
        ok &= ((src[b1] < 0) | (src[b1] == m)) & ((src[b2] < 0) | (src[b2] == m))
    if edge_a is not None and len(edge_a):
        at_edge = np.isin(p.ua[m], edge_a)
        strict = ((cover >= EDGE_SHARE) & (c1 >= EDGE_SHARE * p.area_b[b1])
                  & (c2 >= EDGE_SHARE * p.area_b[b2]))
        if rounded is not None:
            strict |= rounded[m]
        ok &= ~at_edge | strict
    return m[ok], b1[ok], b2[ok]


# --------------------------------------------------------------------------- tracker
def _frames_of(labels):
    """(n_frames, get_frame, scale) for an ndarray, FrameStack or Movie; every frame is
    validated when read (:func:`epitool.io.label_stack`, the same rules as measure_cells)."""
    from .io import label_stack

    scale = 1.0
    if isinstance(labels, Movie):
        if labels.labels is None:
            raise InputError("this movie has no label masks; segment it first")
        scale = labels.scale
        labels = labels.labels
    stack = label_stack(labels)
    if len(stack) == 0:
        raise InputError("the label movie has no frames")
    return len(stack), stack.__getitem__, scale


def track(labels, min_iou: float = 0.3, mode: str = "greedy", max_gap: int = 0,
          min_area: float | None = None, divisions: str = "overlap") -> pd.DataFrame:
    """Track cells of a label movie by overlap, with divisions and gap closing.

    Parameters
    ----------
    labels : ndarray (T, Y, X) int, FrameStack, or Movie
        Label movie, 0 = background. Frames are read one at a time (at most
        ``max_gap + 2`` are held), so lazy stacks larger than memory work.
    min_iou : float
        Links need an intersection over union strictly above this (TrackMate's default
        0.3). With ``divisions="iou"`` a mother and each daughter overlap with IoU ~0.5 at
        best, so values >= 0.5 disable division detection; ``"overlap"`` divisions do not
        depend on it.
    mode : {"greedy", "global"}
        ``"greedy"``: TrackMate's rule, each target independently links to its best
        source. ``"global"``: maximum-total-IoU one-to-one assignment per frame pair,
        then a leftover target whose best source is already matched becomes that
        source's second daughter.
    max_gap : int
        Close gaps of up to this many missing frames (0 = no gap closing).
    min_area : float, optional
        Drop labels smaller than this before tracking (pixels for arrays; physical area,
        ``space_unit``², for a Movie with a pixel size).
    divisions : {"overlap", "iou"}
        Division rule (module notes): ``"overlap"`` (default) from each new cell's share
        of one mother, robust to mitotic rounding; ``"iou"``: TrackMate's rule.

    Returns
    -------
    DataFrame
        One row per kept (frame, label), sorted by frame then label: ``frame, label,
        track_id, parent_track_id, generation, link_iou`` (IoU with the previous cell of
        the track, or with the mother for a daughter's first row; NaN at a track start).
        ``attrs`` records the parameters and ``n_frames`` as metadata (nothing reads them
        back).

    Raises
    ------
    InputError
        Non-integer or negative labels, a bad ``mode``/``min_iou``/``max_gap``.
    """
    if mode not in _MODES:
        raise InputError(f"mode must be one of {_MODES}, not {mode!r}")
    if divisions not in _DIVISIONS:
        raise InputError(f"divisions must be one of {_DIVISIONS}, not {divisions!r}")
    if not (0.0 <= float(min_iou) < 1.0):
        raise InputError(f"min_iou must be in [0, 1); got {min_iou!r}")
    if int(max_gap) != max_gap or max_gap < 0:
        raise InputError(f"max_gap must be a non-negative integer; got {max_gap!r}")
    max_gap = int(max_gap)
    periodic = bool(getattr(labels, "periodic", False))
    n_frames, get, scale = _frames_of(labels)
    min_px = 0.0 if min_area is None else float(min_area) / scale**2
    linker = _greedy if mode == "greedy" else _global

    out_frame, out_label, out_track, out_iou = [], [], [], []
    parent: list[int] = [-1]   # index = track id; 0 unused
    gen: list[int] = [0]

    def new_tracks(k, par=None):
        start = len(parent)
        ids = np.arange(start, start + k, dtype=np.int64)
        for j in range(k):
            p = -1 if par is None else int(par[j])
            parent.append(p)
            gen.append(0 if p < 0 else gen[p] + 1)
        return ids

    cache: dict[int, np.ndarray] = {}
    lost: dict[int, tuple[np.ndarray, np.ndarray]] = {}   # frame -> (labels, track ids)

    def frame(t):
        if t not in cache:
            cache[t] = get(t)
        return cache[t]

    f0 = frame(0)
    if n_frames == 1:
        p = _Pairs(f0, f0, min_px)
        lab = p.ua[p.keep_a]
        ids = new_tracks(len(lab))
        out_frame.append(np.zeros(len(lab), np.int64)); out_label.append(lab)
        out_track.append(ids); out_iou.append(np.full(len(lab), np.nan))
    prev_lab = prev_ids = None
    # each track's area at frames t-1 and t-2 (NaN where absent), indexed by track id:
    # rule R tells a rounded mother by its shrinking
    area_t1 = np.zeros(0)
    area_t2 = np.zeros(0)
    # sister pairs (track ids) born by a division in frame t
    sis_prev = np.zeros((0, 2), np.int64)
    # the overlaps of the next frame pair are counted on a second thread while this one
    # links the current pair (the counting kernel releases the GIL; frames are read here,
    # in frame order); the pairs are the same arrays as counted in turn
    pool = None
    if n_frames > 2 and numba.get_num_threads() > 1:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(1)
    ahead = None
    try:
        for t in range(n_frames - 1):
            a, b = frame(t), frame(t + 1)
            if a.shape != b.shape:
                raise InputError(f"frames {t} and {t + 1} differ in shape: {a.shape} vs {b.shape}")
            p = ahead.result() if ahead is not None else _Pairs(a, b, min_px)
            ahead = None
            if pool is not None and t + 2 < n_frames:
                c = frame(t + 2)
                if c.shape == b.shape:
                    ahead = pool.submit(_Pairs, b, c, min_px)
            lab_a = p.ua
            if t == 0:
                kept = np.flatnonzero(p.keep_a)
                prev_ids = np.full(len(lab_a), -1, np.int64)
                prev_ids[kept] = new_tracks(len(kept))
                out_frame.append(np.zeros(len(kept), np.int64)); out_label.append(lab_a[kept])
                out_track.append(prev_ids[kept]); out_iou.append(np.full(len(kept), np.nan))
            elif not np.array_equal(prev_lab, lab_a):  # pragma: no cover - same frame, same labels
                raise AssertionError("internal: frame labels changed between frame pairs")
            src, val = linker(p, min_iou)
            nb = len(p.ub)
            ids_b = np.full(nb, -1, np.int64)
            iou_b = np.full(nb, np.nan)
            tg = np.flatnonzero(p.keep_b)
            if divisions == "overlap":
                # rule N: a daughter born in frame t whose sister has no IoU successor does not
                # divide (the sister slid over it)
                newborn = np.zeros(len(lab_a), bool)
                if len(sis_prev):
                    has_succ = np.zeros(len(lab_a), bool)
                    has_succ[src[src >= 0]] = True
                    succ_of_track = dict(zip(prev_ids[p.keep_a].tolist(), has_succ[p.keep_a].tolist()))
                    both = np.concatenate([sis_prev, sis_prev[:, ::-1]])
                    lonely = np.array([succ_of_track.get(int(b), False) is False
                                       for b in both[:, 1]], bool)
                    newborn[np.isin(prev_ids, both[lonely, 0])] = True
                edge_a = None if periodic else _edge_labels(a)
                # a rounded mother: its area fell to ROUND_SHRINK of its track's largest over
                # the two frames before
                known = prev_ids >= 0
                before = np.full(len(lab_a), np.nan)
                hk = prev_ids[known]
                if len(area_t1):
                    before[known] = np.fmax(area_t1[hk], area_t2[hk])
                with np.errstate(invalid="ignore"):
                    shrunk = p.keep_a & (p.area_a <= ROUND_SHRINK * before)
                dm, d1, d2 = _share_divisions(p, edge_a, newborn, shrunk, src)
                # rule R: a rounded mother whose small daughter moved off its footprint
                at_edge = (np.zeros(len(lab_a), bool) if edge_a is None
                           else np.isin(lab_a, edge_a))
                for rule in (_rounded_divisions, _grown_divisions):
                    taken_a = newborn.copy()
                    taken_a[dm] = True
                    taken_b = np.zeros(nb, bool)
                    taken_b[d1] = taken_b[d2] = True
                    if rule is _rounded_divisions:
                        if not shrunk.any():
                            continue
                        rm, r1, r2 = rule(p, src, shrunk, taken_a, taken_b, at_edge)
                    else:
                        rm, r1, r2 = rule(p, src, taken_a, taken_b, at_edge)
                    if len(rm):
                        dm, d1, d2 = (np.concatenate([dm, rm]), np.concatenate([d1, r1]),
                                      np.concatenate([d2, r2]))
                # daughters leave whatever the IoU linker gave them; a division source keeps
                # no continuation
                src = src.copy()
                src[d1] = src[d2] = -1
                src[np.isin(src, dm)] = -1
            has = tg[src[tg] >= 0]
            n_child = np.bincount(src[has], minlength=len(lab_a))
            # continuations: the only target of a source, or (rule "overlap") the best of several
            if divisions == "overlap":
                o = has[np.lexsort((p.ub[has], -val[has], src[has]))]
                best = np.ones(len(o), bool)
                best[1:] = src[o][1:] != src[o][:-1]
                cont = o[best]
            else:
                cont = has[n_child[src[has]] == 1]
            ids_b[cont] = prev_ids[src[cont]]
            iou_b[cont] = val[cont]
            ended_by_division = np.zeros(len(lab_a), bool)
            sis_now = np.zeros((0, 2), np.int64)
            if divisions == "overlap":
                if len(dm):
                    dau = np.concatenate([d1, d2])
                    mom = np.concatenate([dm, dm])
                    o = np.argsort(dau, kind="stable")   # new track ids in target order
                    dau, mom = dau[o], mom[o]
                    ids_b[dau] = new_tracks(len(dau), prev_ids[mom])
                    sis_now = np.column_stack([ids_b[d1], ids_b[d2]])
                    iou_b[dau] = _pair_iou(p, mom, dau)
                    ended_by_division[dm] = True
            else:
                # TrackMate: the two best targets of a multiply-chosen source are its daughters
                multi = has[n_child[src[has]] >= 2]
                if len(multi):
                    o = multi[np.lexsort((p.ub[multi], -val[multi], src[multi]))]
                    rank = np.zeros(len(o), np.int64)
                    s = src[o]
                    for j in range(1, len(o)):
                        rank[j] = rank[j - 1] + 1 if s[j] == s[j - 1] else 0
                    dau = o[rank < 2]
                    ids_b[dau] = new_tracks(len(dau), prev_ids[src[dau]])
                    iou_b[dau] = val[dau]
                ended_by_division = n_child >= 2
            continued = np.zeros(len(lab_a), bool)
            continued[src[cont]] = True
            if divisions == "overlap":
                # rule C2: an unlinked cell whose majority source has no successor continues it
                # (a small, fast cell whose IoU fell below min_iou)
                share = p.cnt / p.area_b[p.ib]
                cand = (share > DAUGHTER_SHARE) & p.keep_b[p.ib] & (ids_b[p.ib] < 0)
                cand &= ~continued[p.ia] & ~ended_by_division[p.ia]
                ca, cb, cc = p.ia[cand], p.ib[cand], p.cnt[cand]
                o = np.lexsort((p.ub[cb], -cc, ca))
                one = np.ones(len(o), bool)
                one[1:] = ca[o][1:] != ca[o][:-1]
                ca, cb = ca[o][one], cb[o][one]
                ids_b[cb] = prev_ids[ca]
                iou_b[cb] = p.iou[cand][o][one]
                continued[ca] = True
                # rule C3: a cell still unlinked continues the successor-less source that gave
                # it the largest share, if over ROUND_SHARE (a small daughter that slid over
                # its sister, whose own IoU link fell below min_iou)
                cand = (share > ROUND_SHARE) & p.keep_b[p.ib] & (ids_b[p.ib] < 0)
                cand &= ~continued[p.ia] & ~ended_by_division[p.ia] & p.keep_a[p.ia]
                ca, cb, cc = p.ia[cand], p.ib[cand], p.cnt[cand]
                o = np.lexsort((p.ua[ca], -cc, cb))          # per target: its largest source
                one = np.ones(len(o), bool)
                one[1:] = cb[o][1:] != cb[o][:-1]
                ca, cb, cc, ci = ca[o][one], cb[o][one], cc[o][one], p.iou[cand][o][one]
                o = np.lexsort((p.ub[cb], -cc, ca))          # per source: its largest target
                one = np.ones(len(o), bool)
                one[1:] = ca[o][1:] != ca[o][:-1]
                ca, cb, ci = ca[o][one], cb[o][one], ci[o][one]
                ids_b[cb] = prev_ids[ca]
                iou_b[cb] = ci
                continued[ca] = True
            # tracks ending at t (not by division) may be gap-closed later
            ended = np.flatnonzero(p.keep_a & ~continued & ~ended_by_division)
            if max_gap > 0 and len(ended):
                lost[t] = (lab_a[ended], prev_ids[ended])
            starts = tg[ids_b[tg] < 0]
            if max_gap > 0 and len(starts) and lost:
                for s_frame in sorted(lost, reverse=True):
                    if s_frame == t or s_frame < t + 1 - (max_gap + 1):
                        continue
                    if not len(starts):
                        break
                    l_lab, l_ids = lost[s_frame]
                    q = _Pairs(frame(s_frame), b, min_px, want_a=l_lab, want_b=p.ub[starts])
                    qs, qv = linker(q, min_iou)
                    # one-to-one: no divisions across a gap
                    okq = np.flatnonzero(qs >= 0)
                    okq = okq[np.lexsort((q.ub[okq], -qv[okq], qs[okq]))]
                    firstq = np.ones(len(okq), bool)
                    firstq[1:] = qs[okq][1:] != qs[okq][:-1]
                    okq = okq[firstq]
                    if not len(okq):
                        continue
                    src_lab = q.ua[qs[okq]]
                    li = np.searchsorted(l_lab, src_lab)  # l_lab is sorted (np.unique order)
                    tgt = np.searchsorted(p.ub, q.ub[okq])
                    ids_b[tgt] = l_ids[li]
                    iou_b[tgt] = qv[okq]
                    keep_l = np.ones(len(l_lab), bool)
                    keep_l[li] = False
                    lost[s_frame] = (l_lab[keep_l], l_ids[keep_l])
                    starts = tg[ids_b[tg] < 0]
            ids_b[starts] = new_tracks(len(starts))
            out_frame.append(np.full(len(tg), t + 1, np.int64)); out_label.append(p.ub[tg])
            out_track.append(ids_b[tg]); out_iou.append(iou_b[tg])
            if divisions == "overlap":
                n_tr = len(parent)
                area_t2 = np.full(n_tr, np.nan)
                area_t2[:len(area_t1)] = area_t1
                area_t1 = np.full(n_tr, np.nan)
                ka = np.flatnonzero(p.keep_a & (prev_ids >= 0))
                area_t1[prev_ids[ka]] = p.area_a[ka]
            prev_lab, prev_ids, sis_prev = p.ub, ids_b, sis_now
            # forget frames and lost tracks the next pair can no longer reach
            oldest = t + 2 - (max_gap + 1)
            for k in [k for k in lost if k < oldest or not len(lost[k][0])]:
                lost.pop(k)
            for k in [k for k in cache if k < t + 1 and k not in lost]:
                cache.pop(k)

    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    tid = np.concatenate(out_track)
    par = np.asarray(parent, np.int64)
    gn = np.asarray(gen, np.int64)
    df = pd.DataFrame({
        C.FRAME: np.concatenate(out_frame), C.LABEL: np.concatenate(out_label),
        C.TRACK_ID: tid, C.PARENT_TRACK_ID: par[tid], C.GENERATION: gn[tid],
        C.LINK_IOU: np.concatenate(out_iou),
    })
    df.attrs.update({"min_iou": float(min_iou), "mode": mode, "max_gap": max_gap,
                     "divisions": divisions,
                     "min_area": None if min_area is None else float(min_area),
                     "n_frames": int(n_frames)})
    return df


# --------------------------------------------------------------------------- outputs
def lineage(tracks: pd.DataFrame, n_frames: int | None = None) -> pd.DataFrame:
    """One row per track: who its mother is and how it ends.

    Parameters
    ----------
    tracks : DataFrame
        Output of :func:`track` (needs ``frame, track_id, parent_track_id``;
        ``generation`` is recomputed from parentage when missing).
    n_frames : int, optional
        Length of the movie, to tell a track that reaches the end from one that is lost.
        Default: the last frame in ``tracks`` + 1 (pass it when the movie's last frames
        may hold no tracked cell). ``tracks.attrs`` is never read.

    Returns
    -------
    DataFrame
        ``track_id, parent_track_id, generation, first_frame, last_frame, n_frames,
        n_children, fate`` with fate ``"divided"`` (has children), ``"end"`` (reaches the
        last frame) or ``"lost"``.
    """
    need = [C.FRAME, C.TRACK_ID, C.PARENT_TRACK_ID]
    missing = [c for c in need if c not in tracks.columns]
    if missing:
        raise InputError(f"tracks table lacks column(s) {missing}; it has {list(tracks.columns)}")
    if n_frames is None:
        n_frames = int(tracks[C.FRAME].max()) + 1 if len(tracks) else 0
    elif isinstance(n_frames, bool) or int(n_frames) != n_frames or n_frames < 0:
        raise InputError(f"n_frames must be a non-negative integer; got {n_frames!r}")
    g = tracks.groupby(C.TRACK_ID, sort=True)
    out = pd.DataFrame({
        C.PARENT_TRACK_ID: g[C.PARENT_TRACK_ID].first(),
        "first_frame": g[C.FRAME].min(), "last_frame": g[C.FRAME].max(),
        "n_frames": g[C.FRAME].size(),
    })
    if C.GENERATION in tracks.columns:
        out.insert(1, C.GENERATION, g[C.GENERATION].first())
    kids = out[out[C.PARENT_TRACK_ID] >= 0].groupby(C.PARENT_TRACK_ID).size()
    out["n_children"] = kids.reindex(out.index, fill_value=0).astype(np.int64)
    out["fate"] = np.where(out["n_children"] > 0, "divided",
                           np.where(out["last_frame"] >= n_frames - 1, "end", "lost"))
    return out.reset_index()


def relabel(labels, tracks: pd.DataFrame, t: int | None = None) -> np.ndarray:
    """Label movie (or frame ``t``) with labels replaced by track ids.

    Labels absent from ``tracks`` (filtered by ``min_area``) become 0. The output dtype is
    int32 unless a track id needs int64.
    """
    n_frames, get, _ = _frames_of(labels)
    frames = range(n_frames) if t is None else [t]
    relabel_frame = _frame_relabeller(tracks)
    out = [relabel_frame(get(f), f) for f in frames]
    return out[0] if t is not None else np.stack(out)


def _frame_relabeller(tracks: pd.DataFrame):
    """``f(image, frame) -> image of track ids``; the table is grouped by frame once."""
    dtype = np.int32 if tracks[C.TRACK_ID].to_numpy().max(initial=0) < 2**31 else np.int64
    by_frame = {f: g for f, g in tracks.groupby(C.FRAME)}

    def relabel_frame(img, f):
        g = by_frame.get(f)
        res = np.zeros(img.shape, dtype)
        if g is not None and len(g):
            lab = g[C.LABEL].to_numpy()
            o = np.argsort(lab)
            lab, tid = lab[o], g[C.TRACK_ID].to_numpy()[o]
            pos = np.clip(np.searchsorted(lab, img), 0, len(lab) - 1)
            hit = (lab[pos] == img) & (img > 0)
            res[hit] = tid[pos[hit]]
        return res

    return relabel_frame


def write_tracked_labels(path, labels, tracks: pd.DataFrame) -> Path:
    """Write the tracked-label movie (labels = track ids) as an ImageJ TIFF, atomically,
    through :func:`epitool.io.write_tiff` (``kind="labels"``, so :func:`read_movie` reads
    it back as masks; the calibration of a Movie is kept). Frames are relabelled and
    written one at a time, so memory stays at a frame."""
    from .io import write_tiff

    px, fi, kw = None, None, {}
    if isinstance(labels, Movie):
        px, fi = labels.pixel_size, labels.frame_interval
        kw = {"space_unit": labels.space_unit, "time_unit": labels.time_unit, "periodic": labels.periodic}
    n_frames, get, _ = _frames_of(labels)
    relabel_frame = _frame_relabeller(tracks)
    first = relabel_frame(get(0), 0)
    lazy = FrameStack(n_frames, first.shape, first.dtype,
                      lambda t: first if t == 0 else relabel_frame(get(t), t))
    return write_tiff(path, lazy, pixel_size=px, frame_interval=fi, kind="labels", **kw)


def track_cells(movie, min_iou: float = 0.3, mode: str = "greedy", max_gap: int = 0,
                min_area: float | None = None, cells: pd.DataFrame | None = None,
                divisions: str = "overlap") -> pd.DataFrame:
    """Track a movie and attach each cell's measurements: the tracks table for dynamics.

    :func:`track` joined on (frame, label) to :func:`epitool.measure_cells` (``y, x``
    and shape columns in physical units). ``cells`` may be given when the movie was
    measured already; otherwise it is measured here without neighbour counts. The other
    arguments are :func:`track`'s.

    Returns
    -------
    DataFrame ``frame, time, label, track_id, parent_track_id, generation, link_iou, y, x,
    area, ...`` sorted by frame and label (``time`` = frame x the movie's frame interval); ``attrs`` carry the units, ``pixel_size``,
    ``frame_interval`` and the tracking parameters.
    """
    from .measure import measure_cells

    if not isinstance(movie, Movie):
        movie = Movie(labels=movie)
    tr = track(movie, min_iou=min_iou, mode=mode, max_gap=max_gap, min_area=min_area,
               divisions=divisions)
    if cells is None:
        cells = measure_cells(movie, min_area=min_area, neighbors=False)
        cells = cells.drop(columns=[C.N_NEIGHBORS])  # not computed here (-1 sentinel)
    extra = [c for c in cells.columns if c not in tr.columns or c in (C.FRAME, C.LABEL)]
    out = tr.merge(cells[extra], on=[C.FRAME, C.LABEL], how="inner", validate="one_to_one")
    if C.TIME not in out.columns:   # the dynamics read the frame interval from it
        out.insert(out.columns.get_loc(C.FRAME) + 1, C.TIME, out[C.FRAME].to_numpy() * movie.dt)
    out.attrs.update(cells.attrs)
    out.attrs.update(tr.attrs)
    out.attrs["periodic"] = bool(movie.periodic)
    if movie.periodic:
        out.attrs["box_y"] = movie.shape[1] * movie.scale
        out.attrs["box_x"] = movie.shape[2] * movie.scale
    return out
