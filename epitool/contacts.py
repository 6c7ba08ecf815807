"""Contact graphs of label images: which cells touch, and along how long a boundary.

The contact table has one row per ordered pair of touching cells and frame,
``frame, focal, neighbor, length``; it is symmetric (``(a, b)`` and ``(b, a)`` both appear
with the same length) and sorted by ``frame, focal, neighbor``.

Definitions (kept here, in one place)
-------------------------------------
Shared-boundary length
    The number of 4-connected pixel-edge pairs between the two labels: pixels ``p`` of
    cell ``a`` and ``q`` of cell ``b`` that are horizontal or vertical neighbours, each
    such pair counting 1. This is the length of the pixel-edge boundary between the
    cells (a staircase boundary counts its horizontal and vertical steps).
Gap tolerance
    Masks often keep background lines (label 0) between cells. ``gap = g`` closes them:
    first ``g // 2`` rounds of dilation of the labels into background pixels (a
    background pixel takes the label most common among its labelled 4-neighbours, else
    among its labelled diagonal neighbours; ties go to the smaller label), then, for an
    odd ``g``, a remaining single background pixel between two cells on a row or column
    is bridged. Lengths are then counted on the closed image as above. So a background
    line of 8-connected width up to ``g`` pixels is bridged at any orientation (one
    round closes a line whose pixel centres lie within 1 px of its midline, e.g. a
    2-px line, or the 1-px watershed lines of skimage at gap 1); a background region
    wider than ``g`` (a hole, the outside of the tissue) is never bridged, and cells
    only grow into background for the contact count (the labels are not modified).
    With ``gap=0`` only directly touching cells count.
Periodic images
    With ``periodic=True`` the last column touches the first and the last row touches
    the first (renders of a periodic simulation box); gaps wrap around too.
Lengths
    In pixels for arrays; for a :class:`~epitool.movie.Movie` multiplied by
    ``movie.scale`` (physical units, ``df.attrs["length_unit"]``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from numba import njit

from . import columns as C
from .errors import InputError
from .movie import Movie

#: background gap (px) between two cells still counted as a contact: the one default of
#: every stage that builds contacts (docs/design.md §4)
DEFAULT_GAP = 2

__all__ = ["contacts", "to_weights"]


@njit(cache=True, nogil=True)
def _close_once(src, dst, periodic):
    """One round of dilation of labels into background (rule in the module docstring)."""
    ny, nx = src.shape
    nb = np.empty(4, dtype=src.dtype)
    for y in range(ny):
        for x in range(nx):
            v = src[y, x]
            if v != 0:
                dst[y, x] = v
                continue
            best = src.dtype.type(0)
            for ring in range(2):
                m = 0
                for q in range(4):
                    if ring == 0:
                        dy = (-1, 1, 0, 0)[q]
                        dx = (0, 0, -1, 1)[q]
                    else:
                        dy = (-1, -1, 1, 1)[q]
                        dx = (-1, 1, -1, 1)[q]
                    yy = y + dy
                    xx = x + dx
                    if periodic:
                        yy = yy % ny
                        xx = xx % nx
                    elif yy < 0 or yy >= ny or xx < 0 or xx >= nx:
                        continue
                    w = src[yy, xx]
                    if w != 0:
                        nb[m] = w
                        m += 1
                if m:
                    bestc = 0
                    for u in range(m):
                        c = 0
                        for t in range(m):
                            if nb[t] == nb[u]:
                                c += 1
                        if c > bestc or (c == bestc and nb[u] < best):
                            bestc = c
                            best = nb[u]
                    break
            dst[y, x] = best


@njit(cache=True, nogil=True)
def _scan_pairs(lab, gap, periodic, out_a, out_b, fill):
    """Count (``fill=False``) or write (``fill=True``) the boundary pairs of one frame.

    Each pair is found once, scanning right along rows and down along columns from a
    labelled pixel over at most ``gap`` background pixels. Returns the number of pairs.
    """
    ny, nx = lab.shape
    n = 0
    lim = gap + 1
    # d = 0: along rows (to the right), d = 1: along columns (down); both with the
    # row-major inner loop over x, which keeps memory access contiguous
    for d in range(2):
        for y in range(ny):
            for x in range(nx):
                a = lab[y, x]
                if a == 0:
                    continue
                for j in range(1, lim + 1):
                    yy = y + j * d
                    xx = x + j * (1 - d)
                    if yy >= ny or xx >= nx:
                        if not periodic:
                            break
                        if yy >= ny:
                            yy -= ny
                        if xx >= nx:
                            xx -= nx
                        if yy >= ny or xx >= nx:  # image narrower than the gap
                            break
                    b = lab[yy, xx]
                    if b != 0:
                        if b != a:
                            if fill:
                                if a < b:
                                    out_a[n] = a
                                    out_b[n] = b
                                else:
                                    out_a[n] = b
                                    out_b[n] = a
                            n += 1
                        break
    return n


#: partners kept per cell by :func:`_contact_rows` (a cell touches a handful of cells; a
#: frame where one touches more takes the sorting path)
_ROW_SLOTS = 16


@njit(cache=True, nogil=True, inline="always")
def _row_add(sb, sc, ns, i, j, run):
    """Add ``run`` to partner ``j`` of row ``i`` (a new slot if needed); False when full."""
    m = ns[i]
    for q in range(m):
        if sb[i, q] == j:
            sc[i, q] += run
            return True
    if m == sb.shape[1]:
        return False
    sb[i, m] = j
    sc[i, m] = run
    ns[i] = m + 1
    return True


@njit(cache=True, nogil=True, inline="always")
def _hit(st, ia, ib, sb, sc, ns):
    """One pixel pair of cells ``ia``-``ib``: extends the current run ``st`` or adds the
    finished run to the row of its lower cell; False when the row is full."""
    if ia > ib:   # each unordered pair once, in the row of its lower cell
        ia, ib = ib, ia
    if ia == st[0] and ib == st[1]:
        st[2] += 1
        return True
    ok = True
    if st[2]:
        ok = _row_add(sb, sc, ns, st[0], st[1], st[2])
    st[0] = ia
    st[1] = ib
    st[2] = 1
    return ok


@njit(cache=True, nogil=True)
def _contact_rows(lab, gap, periodic, top, slots):  # pragma: no cover - compiled
    """Symmetric contact rows of one (closed) frame in one pass over the pixels, without
    listing the pixel pairs: ``(ok, focal, neighbor, count)`` sorted by (focal, neighbor).

    The pixel pairs are those of :func:`_scan_pairs` (scanning right and down over at most
    ``gap`` background pixels); each adds its count to a row of ``slots`` partner slots of
    both cells (cells numbered in label order through a table of ``top + 1`` entries), a run
    of pixels continuing the same pair adding once. The counts are exact integers, so the
    rows equal those of the sorting path (:func:`_frame_pairs` + mirroring); ``ok`` is False
    (and the rest empty) if a cell has more than ``slots`` partners.
    """
    ny, nx = lab.shape
    cid = np.full(top + 1, -1, dtype=np.int32)
    for y in range(ny):
        prev = -1
        for x in range(nx):
            v = lab[y, x]
            if v != prev:
                cid[v] = 0
                prev = v
    nl = 0
    for v in range(1, top + 1):
        if cid[v] == 0:
            cid[v] = nl
            nl += 1
    ids = np.empty(nl, dtype=np.int64)
    for v in range(1, top + 1):
        if cid[v] >= 0:
            ids[cid[v]] = v
    sb = np.empty((nl, slots), dtype=np.int32)
    sc = np.zeros((nl, slots), dtype=np.int64)
    ns = np.zeros(nl, dtype=np.int32)
    lim = gap + 1
    ok = True
    st = np.array([-1, -1, 0], dtype=np.int64)   # the current run: cells (a, b), length
    if lim == 1:
        # no gap to bridge (the common case after closing): the next pixel decides, and
        # most pixels continue their own cell
        for y in range(ny):
            for x in range(nx - 1):
                a = lab[y, x]
                b = lab[y, x + 1]
                if a != b and a != 0 and b != 0:
                    ok &= _hit(st, cid[a], cid[b], sb, sc, ns)
            if periodic and nx > 1:
                a = lab[y, nx - 1]
                b = lab[y, 0]
                if a != b and a != 0 and b != 0:
                    ok &= _hit(st, cid[a], cid[b], sb, sc, ns)
        for y in range(ny):
            yy = y + 1
            if yy == ny:
                if not periodic or ny == 1:
                    break
                yy = 0
            for x in range(nx):
                a = lab[y, x]
                b = lab[yy, x]
                if a != b and a != 0 and b != 0:
                    ok &= _hit(st, cid[a], cid[b], sb, sc, ns)
    else:
        for pass_ in range(2):   # along rows, then along columns (as _scan_pairs)
            for y in range(ny):
                for x in range(nx):
                    a = lab[y, x]
                    if a == 0:
                        continue
                    b = 0
                    for j in range(1, lim + 1):
                        if pass_ == 0:
                            xx = x + j
                            if xx >= nx:
                                if not periodic:
                                    break
                                xx -= nx
                                if xx >= nx:  # image narrower than the gap
                                    break
                            b = lab[y, xx]
                        else:
                            yy = y + j
                            if yy >= ny:
                                if not periodic:
                                    break
                                yy -= ny
                                if yy >= ny:
                                    break
                            b = lab[yy, x]
                        if b != 0:
                            break
                    if b != 0 and b != a:
                        ok &= _hit(st, cid[a], cid[b], sb, sc, ns)
    if st[2]:
        ok &= _row_add(sb, sc, ns, st[0], st[1], st[2])
    e = np.empty(0, dtype=np.int64)
    if not ok:
        return False, e, e, e
    # each row's (higher) partners sorted, then mirrored: cell i's row is its lower
    # partners (written, in increasing order, while the cells below i are visited) and then
    # its own higher ones
    deg = np.zeros(nl + 1, dtype=np.int64)
    for i in range(nl):
        m = ns[i]
        for q in range(1, m):   # insertion sort of the row by partner (label order)
            j = sb[i, q]
            c = sc[i, q]
            t = q
            while t > 0 and sb[i, t - 1] > j:
                sb[i, t] = sb[i, t - 1]
                sc[i, t] = sc[i, t - 1]
                t -= 1
            sb[i, t] = j
            sc[i, t] = c
        deg[i + 1] += m
        for q in range(m):
            deg[sb[i, q] + 1] += 1
    for i in range(nl):
        deg[i + 1] += deg[i]
    total = deg[nl]
    foc = np.empty(total, dtype=np.int64)
    nei = np.empty(total, dtype=np.int64)
    cnt = np.empty(total, dtype=np.int64)
    fill = deg[:nl].copy()
    for i in range(nl):
        li = ids[i]
        for q in range(ns[i]):
            j = sb[i, q]
            c = sc[i, q]
            o = fill[i]
            foc[o] = li
            nei[o] = ids[j]
            cnt[o] = c
            fill[i] = o + 1
            o = fill[j]
            foc[o] = ids[j]
            nei[o] = li
            cnt[o] = c
            fill[j] = o + 1
    return True, foc, nei, cnt


def _close(lab: np.ndarray, rounds: int, periodic: bool) -> np.ndarray:
    """``rounds`` rounds of dilation into background (a new array if any)."""
    if rounds:
        src = lab.copy()
        dst = np.empty_like(lab)
        for _ in range(rounds):
            _close_once(src, dst, periodic)
            src, dst = dst, src
        lab = src
    return lab


#: contacts through the sorting path (pixel pairs listed, ``np.unique``, mirrored and
#: ``lexsort``-ed; the path before issue 21 point 1's last step) instead of
#: :func:`_contact_rows` (tests and benchmark)
_SORT_PAIRS = False


def _frame_pairs(lab: np.ndarray, gap: int, periodic: bool):
    """Unique unordered pairs ``(lo, hi, count)`` of one 2-D frame (lo < hi)."""
    empty = np.empty(0, dtype=np.int64)
    dummy = np.empty(0, dtype=lab.dtype)
    rounds, gap = divmod(gap, 2)
    if rounds:
        src = lab.copy()
        dst = np.empty_like(lab)
        for _ in range(rounds):
            _close_once(src, dst, periodic)
            src, dst = dst, src
        lab = src
    n = _scan_pairs(lab, gap, periodic, dummy, dummy, False)
    if n == 0:
        return empty, empty, empty
    a = np.empty(n, dtype=lab.dtype)
    b = np.empty(n, dtype=lab.dtype)
    _scan_pairs(lab, gap, periodic, a, b, True)
    a = a.astype(np.int64)
    b = b.astype(np.int64)
    base = int(b.max()) + 1
    if base < 3037000499:  # base**2 < 2**63: pack each pair into one int64 key
        keys, counts = np.unique(a * base + b, return_counts=True)
        lo, hi = np.divmod(keys, base)
    else:  # huge labels (up to 2**63 - 1): unique rows instead of packed keys
        pairs, counts = np.unique(np.column_stack([a, b]), axis=0, return_counts=True)
        lo, hi = pairs[:, 0], pairs[:, 1]
    return lo, hi, counts.astype(np.int64)


def _as_kernel_labels(frame, where: str) -> np.ndarray:
    lab = np.asarray(frame)
    if lab.ndim != 2:
        raise InputError(f"{where}: a label frame must be 2-D (Y, X); got shape {lab.shape}")
    if lab.dtype == bool or not np.issubdtype(lab.dtype, np.integer):
        raise InputError(f"{where}: labels must be integers (0 = background); got dtype "
                         f"{lab.dtype}. Convert a probability/boolean mask with skimage.measure.label.")
    if lab.size and lab.min() < 0:
        raise InputError(f"{where}: labels must be >= 0 (0 = background); found {lab.min()}")
    if lab.dtype not in (np.int32, np.int64):
        big = lab.size and int(lab.max()) >= 2**31
        lab = lab.astype(np.int64 if big else np.int32)
    return np.ascontiguousarray(lab)


def contacts(labels, gap: int = DEFAULT_GAP, periodic: bool | None = None, *, frames=None) -> pd.DataFrame:
    """Contact table of a label image, stack or movie.

    Parameters
    ----------
    labels : ndarray (Y, X) or (T, Y, X) of int, FrameStack, or Movie
        Cell labels, 0 = background. A 2-D image is frame 0.
    gap : int, default 2
        Largest number of background pixels between two cells, along a row or column,
        that still makes them neighbours (0 = only directly touching cells count).
        See the module docstring for the exact definition and the boundary length.
    periodic : bool, optional
        Wrap contacts around the image borders (renders of a periodic simulation box).
        Default: ``movie.periodic`` for a Movie, False for arrays.
    frames : iterable of int, optional
        Only these frames (default all), read one at a time; the ``frame`` column keeps
        their numbers (a frame-parallel run computes one frame per task).

    Returns
    -------
    DataFrame
        ``frame`` (int64), ``focal``, ``neighbor`` (int64 labels), ``length`` (float64,
        shared-boundary length in pixels, or in ``movie.length_unit`` for a Movie).
        Symmetric, sorted by ``frame, focal, neighbor``; a cell without neighbours does
        not appear. ``attrs``: ``gap``, ``periodic``, ``length_unit``.

    Notes
    -----
    Compiled kernels (cached on disk): ``gap // 2`` closing passes and one pass over the
    pixels per frame that adds each boundary pixel pair to its cells' row of partner slots
    (a frame where a cell touches more than 16 cells lists and sorts the pixel pairs
    instead; the same table); about 0.05 s for a 2048 x 2048 frame with 8,000 cells.
    """
    if isinstance(gap, bool) or not isinstance(gap, (int, np.integer)) or gap < 0:
        raise InputError(f"gap must be an integer number of pixels >= 0; got {gap!r}")
    scale, unit = 1.0, "px"
    if isinstance(labels, Movie):
        movie = labels
        if movie.labels is None:
            raise InputError("this movie has no label masks; run epitool.segment first")
        if periodic is None:
            periodic = bool(movie.periodic)
        scale, unit = movie.scale, movie.length_unit
        n_frames = movie.n_frames
        get = movie.frame_labels
        where = str(movie.source.get("path", "movie")) if hasattr(movie.source, "get") else "movie"
    else:
        stack = labels
        ndim = getattr(stack, "ndim", None)
        if ndim is None:
            stack = np.asarray(stack)
            ndim = stack.ndim
        if ndim == 2:
            stack = np.asarray(stack)[None]
        elif ndim != 3:
            raise InputError(f"labels must be (Y, X) or (T, Y, X); got {ndim} dimensions")
        n_frames = len(stack)
        get = stack.__getitem__
        where = "labels"
    periodic = bool(periodic) if periodic is not None else False

    todo = range(n_frames) if frames is None else [int(t) for t in frames]
    parts = []
    for t in todo:
        if not 0 <= t < n_frames:
            raise InputError(f"frame {t} out of range: {n_frames} frames")
        parts.append((t, *frame_contacts(get(t), gap, periodic, f"{where}, frame {t}")))
    return contact_table(parts, gap, periodic, scale, unit)


def frame_contacts(frame, gap: int, periodic: bool, where: str = "labels"):
    """``(focal, neighbor, length_px)`` of one label frame, sorted by (focal, neighbor):
    the rows :func:`contacts` gives that frame (lengths in pixels, as counted)."""
    lab = _as_kernel_labels(frame, where)
    top = int(lab.max(initial=0))
    if not _SORT_PAIRS and top <= max(1 << 22, lab.size):   # label table of <= 16 MB or 4 B/px
        rounds, odd = divmod(int(gap), 2)
        ok, foc, nei, cnt = _contact_rows(_close(lab, rounds, bool(periodic)), odd, bool(periodic),
                                          top, _ROW_SLOTS)
        if ok:
            return foc, nei, cnt
    lo, hi, cnt = _frame_pairs(lab, int(gap), bool(periodic))
    if len(lo) == 0:
        e = np.empty(0, dtype=np.int64)
        return e, e, np.empty(0, dtype=cnt.dtype)
    # symmetric, ordered by (focal, neighbor): lo-side rows are already sorted by
    # (lo, hi); the mirrored rows need one lexsort over the unique pairs only
    foc = np.concatenate([lo, hi])
    nei = np.concatenate([hi, lo])
    ln = np.concatenate([cnt, cnt])
    order = np.lexsort((nei, foc))
    return foc[order], nei[order], ln[order]


def contact_table(parts, gap: int, periodic: bool, scale: float = 1.0, unit: str = "px") -> pd.DataFrame:
    """The contact table of per-frame ``(frame, focal, neighbor, length_px)`` parts, in the
    order given (:func:`contacts` and the frame-parallel runs build it here)."""
    parts_f, parts_a, parts_b, parts_l = [], [], [], []
    for t, foc, nei, ln in parts:
        if len(foc) == 0:
            continue
        parts_f.append(np.full(len(foc), t, dtype=np.int64))
        parts_a.append(foc)
        parts_b.append(nei)
        parts_l.append(ln)
    if parts_f:
        frame = np.concatenate(parts_f)
        foc = np.concatenate(parts_a)
        nei = np.concatenate(parts_b)
        length = np.concatenate(parts_l).astype(np.float64) * scale
    else:
        frame = foc = nei = np.empty(0, dtype=np.int64)
        length = np.empty(0, dtype=np.float64)
    df = pd.DataFrame({C.FRAME: frame, C.FOCAL: foc, C.NEIGHBOR: nei, C.LENGTH: length})
    df.attrs.update(gap=int(gap), periodic=periodic, length_unit=unit)
    return df


def to_weights(contacts: pd.DataFrame, frame: int | None = None, ids=None,
               transform: str | None = None, weighted: bool = False):
    """libpysal ``W`` of one frame of a contact table, for users of PySAL.

    Parameters
    ----------
    contacts : DataFrame
        A contact table (:func:`contacts`).
    frame : int, optional
        Which frame; required when the table holds several frames.
    ids : sequence of int, optional
        Cell labels to include, in this order (e.g. every cell of the cell table, so that
        cells without neighbours appear as islands). Default: the labels with contacts,
        sorted. Contacts to labels not in ``ids`` are dropped.
    transform : str, optional
        libpysal transform to apply ("b" binary, "r" row-standardised, ...); default:
        none, i.e. weights 1 (or the lengths with ``weighted=True``).
    weighted : bool
        Use the shared-boundary length as the edge weight instead of 1.

    Returns
    -------
    libpysal.weights.W
        A new object; the contact table is not modified.
    """
    from libpysal.weights import W

    df = _one_frame(contacts, frame)
    foc = df[C.FOCAL].to_numpy()
    nei = df[C.NEIGHBOR].to_numpy()
    wts = df[C.LENGTH].to_numpy(dtype=float) if weighted else np.ones(len(df))
    if ids is None:
        ids = np.unique(foc)
    ids = [int(i) for i in ids]
    keep_ids = set(ids)
    neighbors = {i: [] for i in ids}
    weights = {i: [] for i in ids}
    for a, b, w in zip(foc.tolist(), nei.tolist(), wts.tolist()):
        if a in keep_ids and b in keep_ids:
            neighbors[a].append(b)
            weights[a].append(w)
    w = W(neighbors, weights, id_order=ids, silence_warnings=True)
    if transform is not None:
        w.transform = transform
    return w


def _one_frame(contacts: pd.DataFrame, frame):
    missing = [c for c in (C.FOCAL, C.NEIGHBOR) if c not in contacts.columns]
    if missing:
        raise InputError(f"not a contact table: missing column(s) {missing}; use epitool.contacts")
    if C.FRAME not in contacts.columns:
        return contacts
    frames = np.unique(contacts[C.FRAME].to_numpy())
    if frame is None:
        if len(frames) > 1:
            raise InputError(f"the contact table holds {len(frames)} frames; pass frame=")
        return contacts
    sel = contacts[contacts[C.FRAME].to_numpy() == frame]
    if len(sel) == 0:
        raise InputError(f"frame {frame} has no contacts; frames present: "
                         f"{frames[:10].tolist()}{' ...' if len(frames) > 10 else ''}")
    return sel
