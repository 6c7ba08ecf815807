"""Per-cell measurements: the cell table of docs/design.md §2.

Conventions and estimators (the decisions are made here, once):

* **Coordinates**: the centre of pixel ``(row, col)`` is at ``(y, x) = (row, col) *
  pixel_size``; tables are in ``movie.length_unit`` (µm, model units, or px if unknown).
* **Area**: pixel count × pixel_size². Unbiased for shapes much larger than a pixel.
* **Perimeter**: the outer boundary of the cell is traced as an 8-connected chain through
  the centres of its boundary pixels (Moore tracing; the same chain as OpenCV's
  ``findContours``, which the tests use as the reference twin). Its length is a corner-count
  estimate, ``n_e + √2 n_o − 0.1208 n_45`` (axis steps, diagonal steps, 45° corners of
  staircases): exact for axis-parallel and diagonal runs, zero mean error over line
  orientations (+1.5 % to −2.8 % for a single straight edge). The chain runs half a pixel
  inside the pixel outline; each turn of the chain by k·45° adds the mitred offset
  tan(k·22.5°) (a 180° spur tip adds 2), so the estimate refers to the outline of the
  pixel squares at corners and to the underlying smooth curve along staircases. Measured
  (``tests/test_measure.py``): rectangles exact; disks within 3.5 % at 30 px diameter and
  1 % at 100 px; regular hexagons within 2.5 % at any orientation from 30 px, and their
  shape index averaged over orientations is 3.722 within 0.5 %. Holes do not count (outer
  boundary only); a cell in several pieces is traced from its first pixel in raster order
  only (a warning names it). A one-pixel cell has perimeter 4 px.
* **Ellipse**: from the second central moments of the pixel squares (pixel-centre moments
  plus 1/12 px² per axis for the extent of each pixel, which makes the moments of a
  rasterised ellipse match the continuous ellipse). ``major_axis``/``minor_axis`` are full
  axis lengths ``4 √λ``; ``orientation`` is the angle of the major axis in radians in
  (−π/2, π/2], measured from +x towards +y (rows).
* **Asphericity**: the paper's SI eqs. S55–S58 define κ = |λ1 − λ2| / (λ1 + λ2) with λ the
  ellipse *semi-axes* (S58: κ = (AR − 1)/(AR + 1)), which is what TrackMate-based
  experiments report. We follow S58 (κ from the axis lengths). Note that applying S57 to
  the eigenvalues of the raw second-moment tensor instead gives (AR² − 1)/(AR² + 1); the
  vertex model's vertex-tensor asphericity (epimodel) is documented there.
* **Neighbours**: ``n_neighbors`` counts distinct cells in the contact graph
  (:func:`epitool.contacts.contacts`, 4-connectivity with a gap tolerance).
* **Border**: ``touches_border`` is True when the cell has a pixel in the first/last row
  or column (always False for periodic renders, whose cells wrap around).
* **Minimum area**: ``min_area`` (in the table's area unit) drops cells smaller than it
  from the table and from the label image before contacts are built, as the paper's
  methods filter mis-segmented spots.
"""

from __future__ import annotations

import math
import threading
import warnings

import numba as nb
import numpy as np
import pandas as pd

from . import columns as C
from .errors import EpitoolWarning, InputError
from .contacts import DEFAULT_GAP
from .movie import LabelsChecksum, known_labels_checksum
from .io import check_label_frame, label_stack
from .movie import Movie

# corner-count chain length: exact for axis-parallel and diagonal runs; the 45-degree
# corners of staircases pay CORNER_45 each, chosen so that the error averaged over
# uniformly distributed line orientations is zero (range: +1.5 % to -2.8 %)
CHAIN_EVEN, CHAIN_ODD, CORNER_45 = 1.0, math.sqrt(2.0), -0.1208

# chain directions, clockwise on screen (y down): E, SE, S, SW, W, NW, N, NE
_DY = np.array([0, 1, 1, 1, 0, -1, -1, -1], dtype=np.int64)
_DX = np.array([1, 1, 0, -1, -1, -1, 0, 1], dtype=np.int64)


# offset of the chain (through pixel centres) to the pixel outline, per turn of the chain:
# a turn by k * 45 degrees adds tan(k * 22.5 deg) (a mitred half-pixel offset); a 180 degree
# turn (the tip of a one-pixel-wide spur) adds the 1-px cap plus two half-pixel sides.
_TURN = np.array([0.0, math.tan(math.pi / 8), 1.0, math.tan(3 * math.pi / 8), 2.0,
                  -math.tan(3 * math.pi / 8), -1.0, -math.tan(math.pi / 8)])


@nb.njit(cache=True, nogil=True)
def _chain_counts(lab, first, n_labels):
    """Trace the outer 8-connected boundary of every label; count chain codes.

    ``lab`` (Y, X) holds compact labels 0..n_labels (0 = background); ``first[k]`` is the
    raster index of the first pixel of label k (k = 1..n_labels, -1 if absent). Returns
    arrays (n_labels + 1,): even codes, odd codes, 45-degree turns (int64), the sum of the
    turn offsets ``_TURN`` and twice the signed (shoelace) area enclosed by the chain
    (float64, px and px²). The chain runs clockwise on screen (y down).
    """
    ny, nx = lab.shape
    n_even = np.zeros(n_labels + 1, np.int64)
    n_odd = np.zeros(n_labels + 1, np.int64)
    n_c45 = np.zeros(n_labels + 1, np.int64)
    turn = np.zeros(n_labels + 1, np.float64)
    area2 = np.zeros(n_labels + 1, np.float64)
    dy = _DY
    dx = _DX
    tt = _TURN
    for k in range(1, n_labels + 1):
        s = first[k]
        if s < 0:
            continue
        sy = s // nx
        sx = s - sy * nx
        # first move: search clockwise starting after the west neighbour (outside)
        d0 = -1
        for j in range(8):
            d = (5 + j) % 8
            yy = sy + dy[d]
            xx = sx + dx[d]
            if 0 <= yy < ny and 0 <= xx < nx and lab[yy, xx] == k:
                d0 = d
                break
        if d0 < 0:
            continue  # a single isolated pixel: no chain
        py = sy
        px = sx
        d = d0
        ne = 0
        no = 0
        nc = 0
        tsum = 0.0
        a2 = 0.0
        steps = 0
        limit = 8 * ny * nx + 8
        while True:
            a2 += px * dy[d] - py * dx[d]
            py += dy[d]
            px += dx[d]
            if d % 2 == 0:
                ne += 1
            else:
                no += 1
            steps += 1
            # search the next move clockwise, starting after the backtrack pixel
            start = (d + 7) % 8 if d % 2 == 0 else (d + 6) % 8
            nd = -1
            for j in range(8):
                c = (start + j) % 8
                yy = py + dy[c]
                xx = px + dx[c]
                if 0 <= yy < ny and 0 <= xx < nx and lab[yy, xx] == k:
                    nd = c
                    break
            turn_k = (nd - d + 8) % 8
            tsum += tt[turn_k]
            if turn_k == 1 or turn_k == 7:
                nc += 1
            # stop when back at the start about to repeat the first move (Jacob's criterion)
            if (py == sy and px == sx and nd == d0) or steps > limit:
                break
            d = nd
        n_even[k] = ne
        n_odd[k] = no
        n_c45[k] = nc
        turn[k] = tsum
        area2[k] = a2
    return n_even, n_odd, n_c45, turn, area2


@nb.njit(cache=True, nogil=True)
def _first_pixels(flat, n_labels):
    first = np.full(n_labels + 1, -1, np.int64)
    for i in range(flat.size):
        k = flat[i]
        if k > 0 and first[k] < 0:
            first[k] = i
    return first


def compact_labels(lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relabel a frame to 0..n (0 stays background).

    Returns ``(compact, ids)``: ``compact`` (Y, X) int32 and ``ids`` (n + 1,) int64 with
    ``ids[k]`` the original label of compact label k (``ids[0] = 0``). Uses a lookup table
    when labels are small and a sort otherwise (labels up to 2**63 − 1).
    """
    flat = lab.ravel()
    top = int(flat.max(initial=0))
    if top < max(1 << 20, 4 * flat.size):
        counts = np.bincount(flat.astype(np.intp, copy=False), minlength=top + 1)
        present = np.flatnonzero(counts)
        present = present[present > 0]
        lut = np.zeros(top + 1, np.int32)
        lut[present] = np.arange(1, len(present) + 1, dtype=np.int32)
        compact = lut[flat].reshape(lab.shape)
        ids = np.concatenate([[0], present]).astype(np.int64)
    else:
        uniq, inv = np.unique(flat.astype(np.int64, copy=False), return_inverse=True)
        if uniq[0] != 0:
            uniq = np.concatenate([[0], uniq])
            inv = inv + 1
        compact = inv.astype(np.int32).reshape(lab.shape)
        ids = uniq.astype(np.int64)
    return compact, ids


def chain_perimeter_px(compact: np.ndarray, n_labels: int) -> tuple[np.ndarray, np.ndarray]:
    """Perimeter in pixels of every compact label (see the module docstring).

    Returns ``(perimeter, enclosed)`` arrays of length ``n_labels + 1`` (index 0 unused):
    the estimate and the number of pixels the traced chain encloses (Pick's theorem:
    shoelace area + steps/2 + 1). ``enclosed`` smaller than the cell's pixel count means
    the cell has pieces the trace did not reach; larger means it has holes.
    """
    first = _first_pixels(compact.ravel(), n_labels)
    ne, no, nc, turn, area2 = _chain_counts(np.ascontiguousarray(compact), first, n_labels)
    length = CHAIN_EVEN * ne + CHAIN_ODD * no + CORNER_45 * nc + turn
    single = (ne + no) == 0
    length[single] = 4.0  # a lone pixel: its square outline
    enclosed = np.abs(area2) / 2.0 + (ne + no) / 2.0 + 1.0
    return length, enclosed


def _moments_reference(compact, n):
    """NumPy twin of :func:`_moments` (six ``bincount`` passes over the frame; the tests
    compare the kernel with it)."""
    flat = compact.ravel()
    yy, xx = (g.ravel() for g in np.indices(compact.shape, dtype=np.float64))
    area = np.bincount(flat, minlength=n + 1).astype(np.float64)
    sy = np.bincount(flat, weights=yy, minlength=n + 1)
    sx = np.bincount(flat, weights=xx, minlength=n + 1)
    a = np.maximum(area, 1.0)
    cy, cx = sy / a, sx / a
    dy = yy - cy[flat]
    dx = xx - cx[flat]
    myy = np.bincount(flat, weights=dy * dy, minlength=n + 1) / a + 1.0 / 12.0
    mxx = np.bincount(flat, weights=dx * dx, minlength=n + 1) / a + 1.0 / 12.0
    mxy = np.bincount(flat, weights=dx * dy, minlength=n + 1) / a
    return area, cy, cx, myy, mxx, mxy


@nb.njit(cache=True, nogil=True)
def _moment_sums(compact, n):
    """Per label: pixel count, coordinate sums and, in a second raster pass, the sums of the
    squared offsets from the centroid. Both passes add in raster order, as ``bincount`` does,
    so the sums equal :func:`_moments_reference`'s (the arithmetic per pixel is the same
    IEEE operations, without the six frame-sized temporaries: 0.46 s -> ~0.03 s per 2048²
    frame)."""
    ny, nx = compact.shape
    area = np.zeros(n + 1, np.float64)
    sy = np.zeros(n + 1, np.float64)
    sx = np.zeros(n + 1, np.float64)
    for r in range(ny):
        fy = float(r)
        for c in range(nx):
            k = compact[r, c]
            area[k] += 1.0
            sy[k] += fy
            sx[k] += float(c)
    cy = np.empty(n + 1, np.float64)
    cx = np.empty(n + 1, np.float64)
    a = np.empty(n + 1, np.float64)
    for k in range(n + 1):
        a[k] = max(area[k], 1.0)
        cy[k] = sy[k] / a[k]
        cx[k] = sx[k] / a[k]
    syy = np.zeros(n + 1, np.float64)
    sxx = np.zeros(n + 1, np.float64)
    sxy = np.zeros(n + 1, np.float64)
    for r in range(ny):
        fy = float(r)
        for c in range(nx):
            k = compact[r, c]
            dy = fy - cy[k]
            dx = float(c) - cx[k]
            syy[k] += dy * dy
            sxx[k] += dx * dx
            sxy[k] += dx * dy
    return area, a, cy, cx, syy, sxx, sxy


def _moments(compact, n):
    area, a, cy, cx, syy, sxx, sxy = _moment_sums(np.ascontiguousarray(compact), n)
    # central second moments about each cell's centroid, from pixel-centre offsets, plus the
    # 1/12 px² of each pixel's extent
    return area, cy, cx, syy / a + 1.0 / 12.0, sxx / a + 1.0 / 12.0, sxy / a


def _border_cells(compact, n):
    ty, tx = _touching(compact, n)
    return ty | tx


def _geometry(compact, n):
    """Per compact label: area, centroid, central moments, perimeter, chain-enclosed count."""
    area, cy, cx, myy, mxx, mxy = _moments(compact, n)
    perim, enclosed = chain_perimeter_px(compact, n)
    return {"area": area, "cy": cy, "cx": cx, "myy": myy, "mxx": mxx, "mxy": mxy,
            "perim": perim, "enclosed": enclosed}


def _touching(compact, n):
    """Cells with a pixel in the first/last row (``ty``) and first/last column (``tx``)."""
    ty = np.zeros(n + 1, bool)
    tx = np.zeros(n + 1, bool)
    ty[np.concatenate([compact[0], compact[-1]])] = True
    tx[np.concatenate([compact[:, 0], compact[:, -1]])] = True
    ty[0] = tx[0] = False
    return ty, tx


def _periodic_geometry(compact, n):
    """Geometry on the torus: a cell that crosses the image border is measured on the image
    rolled by half its size along the axes it crosses, where it is whole (cells must be
    smaller than half the box along each axis)."""
    g = _geometry(compact, n)
    ty, tx = _touching(compact, n)
    ny, nx = compact.shape
    for roll_y, roll_x, which in ((True, False, ty & ~tx), (False, True, tx & ~ty), (True, True, tx & ty)):
        if not which.any():
            continue
        sy, sx = (ny // 2 if roll_y else 0), (nx // 2 if roll_x else 0)
        rolled = np.roll(compact, (sy, sx), axis=(0, 1))
        r = _geometry(rolled, n)
        ry, rx = _touching(rolled, n)
        bad = which & ((ry & roll_y) | (rx & roll_x))
        if bad.any():
            raise InputError(f"periodic frame: {int(bad.sum())} cell(s) span more than half the "
                             "box and cannot be measured on the torus")
        for key in g:
            g[key] = np.where(which, r[key], g[key])
        g["cy"] = np.where(which, np.mod(r["cy"] - sy, ny), g["cy"])
        g["cx"] = np.where(which, np.mod(r["cx"] - sx, nx), g["cx"])
    return g


def _frame_table(lab, t, where, movie, channels, min_area_px, gap, periodic, contacts_fn, images=None):
    lab = check_label_frame(lab, where)
    compact, ids = compact_labels(lab)
    n = len(ids) - 1
    if n == 0:
        return None
    if min_area_px is not None:
        area = np.bincount(compact.ravel(), minlength=n + 1)
        small = area < min_area_px
        small[0] = False
        if small.any():
            lab = np.where(small[compact], 0, lab).astype(lab.dtype, copy=False)
            compact, ids = compact_labels(lab)
            n = len(ids) - 1
            if n == 0:
                return None
    g = (_periodic_geometry if periodic else _geometry)(compact, n)
    area, cy, cx, myy, mxx, mxy = (g[k] for k in ("area", "cy", "cx", "myy", "mxx", "mxy"))
    perim_px = g["perim"]
    pieces = np.flatnonzero(area[1:] > g["enclosed"][1:] + 0.5) + 1
    if len(pieces):
        _warn(f"{where}: {len(pieces)} cell(s) in several disconnected pieces "
              f"(labels {ids[pieces][:10].tolist()}); their perimeter is that of the "
              "first piece in raster order")
    tr = mxx + myy
    det = mxx * myy - mxy * mxy
    disc = np.sqrt(np.maximum(tr * tr / 4.0 - det, 0.0))
    l1 = tr / 2.0 + disc
    l2 = np.maximum(tr / 2.0 - disc, 0.0)
    orient = 0.5 * np.arctan2(2.0 * mxy, mxx - myy)
    orient[orient <= -np.pi / 2] += np.pi
    major = 4.0 * np.sqrt(l1)
    minor = 4.0 * np.sqrt(l2)
    ar = major / minor
    s = movie.scale
    sl = slice(1, None)
    data = {
        C.FRAME: np.full(n, t, np.int64),
        C.LABEL: ids[sl],
        C.Y: cy[sl] * s,
        C.X: cx[sl] * s,
        C.AREA: area[sl] * s * s,
        C.PERIMETER: perim_px[sl] * s,
        C.SHAPE_INDEX: perim_px[sl] / np.sqrt(area[sl]),
        C.MAJOR_AXIS: major[sl] * s,
        C.MINOR_AXIS: minor[sl] * s,
        C.ORIENTATION: orient[sl],
        C.ASPECT_RATIO: ar[sl],
        C.ASPHERICITY: (ar[sl] - 1.0) / (ar[sl] + 1.0),
    }
    if contacts_fn is not None:
        # the frame's contact rows (sorted by focal label): a cell's neighbours are its rows
        foc = contacts_fn(lab, gap, periodic, where)[0]
        u, cnt = np.unique(foc, return_counts=True)
        pos = np.minimum(np.searchsorted(u, ids[sl]), max(len(u) - 1, 0))
        hit = (u[pos] == ids[sl]) if len(u) else np.zeros(n, bool)
        data[C.N_NEIGHBORS] = np.where(hit, cnt[pos] if len(u) else 0, 0).astype(np.int64)
    else:
        data[C.N_NEIGHBORS] = np.full(n, -1, np.int64)
    data[C.TOUCHES_BORDER] = np.zeros(n, bool) if periodic else _border_cells(compact, n)[sl]
    flat = compact.ravel()
    for ch in channels:
        img = (movie.frame_image(ch, t) if images is None else images[ch])
        img = img.astype(np.float64, copy=False).ravel()
        tot = np.bincount(flat, weights=img, minlength=n + 1)
        data[C.mean_column(ch)] = tot[sl] / area[sl]
    return pd.DataFrame(data)


def _as_movie(obj, pixel_size=None) -> Movie:
    if isinstance(obj, Movie):
        return obj
    return Movie(labels=label_stack(obj), pixel_size=pixel_size)


def measure_cells(movie, *, channels=None, min_area: float | None = None, gap: int = DEFAULT_GAP,
                  neighbors: bool = True, frames=None, pixel_size: float | None = None) -> pd.DataFrame:
    """Measure every cell of every frame: the cell table of docs/design.md §2.

    Parameters
    ----------
    movie : Movie or ndarray (T, Y, X) / (Y, X) of int
        Labels (0 = background) and, in a Movie, intensity channels.
    channels : list of str, optional
        Intensity channels to average per cell (default: all channels of the movie).
    min_area : float, optional
        Drop cells smaller than this area (in the table's unit, e.g. µm²).
    gap : int
        Gap tolerance in pixels for the neighbour count (see :func:`epitool.contacts.contacts`).
    neighbors : bool
        Compute ``n_neighbors`` (``-1`` when False; skips the contact graph).
    frames : iterable of int, optional
        Frames to measure (default all). Frames are read one at a time.
    pixel_size : float, optional
        Pixel size for ndarray input.

    Returns
    -------
    DataFrame
        One row per (frame, label) with the columns of :data:`epitool.columns.CELL_COLUMNS`
        plus ``mean_<channel>``; lengths in ``df.attrs["space_unit"]``. An all-background
        frame contributes no rows and an :class:`~epitool.EpitoolWarning`.
    """
    movie = _as_movie(movie, pixel_size)
    channels = _check_measure(movie, channels, min_area, gap)
    frame_iter = range(movie.n_frames) if frames is None else [int(f) for f in frames]
    kw = dict(channels=channels, min_area=min_area, gap=gap, neighbors=neighbors)
    threads = min(nb.get_num_threads(), len(frame_iter))
    # every frame in order: the labels' checksum (the cell table's record) is made on the way
    hasher = None
    if frames is None and known_labels_checksum(movie) is None:
        hasher = LabelsChecksum(movie.labels)
    if threads > 1:
        tables = _frames_on_threads(movie, frame_iter, threads, kw, hasher)
    else:
        tables = []
        for t in frame_iter:
            df, lab = measure_frame(movie, t, return_labels=True, **kw)
            tables.append(df)
            if hasher is not None:
                hasher.add(lab)
    if hasher is not None:
        hasher.finish()
    return cell_table(tables, [t for t, df in zip(frame_iter, tables) if df is None], movie, channels)


_SINK = threading.local()


def _warn(message: str) -> None:
    """A frame's warning: into this thread's sink when frames are measured side by side
    (``warnings.catch_warnings`` is process-wide), raised otherwise."""
    sink = getattr(_SINK, "messages", None)
    if sink is None:
        warnings.warn(message, EpitoolWarning, stacklevel=5)
    else:
        sink.append(message)


def _frames_on_threads(movie, frame_iter, threads: int, kw, hasher=None) -> list:
    """Frames measured ``threads`` at a time (numba's thread count: the kernels release the
    GIL). Each frame is independent, so the tables are those of the serial loop; the frames'
    warnings are raised here in frame order and the first frame that fails raises its error,
    as the serial loop would (the frames after it are dropped). At most ``2 threads`` frames
    are in flight, so memory stays that of a few frames. Reading a frame holds one lock (the
    movie's files are shared; decoding a compressed page is not thread-safe), measuring it
    does not. ``hasher`` (a :class:`~epitool.movie.LabelsChecksum`) is given each frame's
    labels in frame order, by this thread while the others measure."""
    from concurrent.futures import ThreadPoolExecutor

    lock = threading.Lock()

    def one(t):
        _SINK.messages = msgs = []
        try:
            return (*measure_frame(movie, t, read_lock=lock, return_labels=True, **kw), msgs, None)
        except Exception as exc:          # re-raised in frame order below
            return None, None, msgs, exc
        finally:
            _SINK.messages = None

    out = []
    frames = list(frame_iter)
    with ThreadPoolExecutor(threads) as pool:
        pending = []
        it = iter(frames)
        for t in it:
            pending.append(pool.submit(one, t))
            if len(pending) >= 2 * threads:
                break
        while pending:
            df, lab, msgs, exc = pending.pop(0).result()
            for m in msgs:
                warnings.warn(m, EpitoolWarning, stacklevel=3)
            if exc is not None:
                for f in pending:
                    f.cancel()
                raise exc
            out.append(df)
            if hasher is not None:
                hasher.add(lab)
            del lab
            nxt = next(it, None)
            if nxt is not None:
                pending.append(pool.submit(one, nxt))
    return out


def _check_measure(movie, channels, min_area, gap=DEFAULT_GAP) -> list:
    if movie.labels is None:
        raise InputError("the movie has no label masks (a TIFF not named *mask*/*label*/*seg* is "
                         "read as images): pass --kind labels (kind='labels') if it holds masks, "
                         "or segment it first (`epitool segment`, epitool.segment)")
    channels = list(movie.images) if channels is None else list(channels)
    for ch in channels:
        if ch not in movie.images:
            raise InputError(f"no image channel {ch!r}; available: {sorted(movie.images)}")
    if min_area is not None and not (min_area >= 0):
        raise InputError(f"min_area must be >= 0; got {min_area!r}")
    if isinstance(gap, bool) or not isinstance(gap, (int, np.integer)) or gap < 0:
        raise InputError(f"gap must be an integer number of pixels >= 0; got {gap!r}")
    return channels


def measure_frame(movie, t: int, *, channels, min_area=None, gap: int = DEFAULT_GAP,
                  neighbors: bool = True, read_lock=None, return_labels: bool = False):
    """The rows of frame ``t`` of :func:`measure_cells` (``None`` for a frame without cells):
    one frame read, measured and forgotten (a frame-parallel run measures one per task).
    ``read_lock``: held while the frame's label and image arrays are read (threads measuring
    frames side by side share the movie's file handles; a compressed TIFF page must not be
    decoded by two threads at once). ``return_labels``: return ``(rows, label frame)``."""
    if not 0 <= t < movie.n_frames:
        raise InputError(f"frame {t} out of range: the movie has {movie.n_frames} frames")
    if read_lock is not None:
        with read_lock:
            lab = np.asarray(movie.labels[t])
            images = {ch: np.asarray(movie.frame_image(ch, t)) for ch in channels}
    else:
        lab, images = movie.labels[t], None
    min_area_px = None if min_area is None else float(min_area) / movie.scale ** 2
    contacts_fn = None
    if neighbors:
        from .contacts import frame_contacts as contacts_fn
    names = getattr(movie.labels, "names", None)
    where = names[t] if names is not None else f"frame {t}"
    table = _frame_table(lab, t, where, movie, channels, min_area_px, gap,
                         movie.periodic, contacts_fn, images)
    return (table, lab) if return_labels else table


def cell_table(tables, empty, movie, channels) -> pd.DataFrame:
    """The cell table of per-frame tables (``None`` entries skipped), in the order given;
    ``empty`` lists the frames without cells (one warning names them)."""
    tables = [df for df in tables if df is not None]
    if empty:
        warnings.warn(f"{len(empty)} frame(s) without any cell: {empty[:10]}"
                      f"{' ...' if len(empty) > 10 else ''}", EpitoolWarning, stacklevel=2)
    if tables:
        out = pd.concat(tables, ignore_index=True)
    else:
        cols = list(C.CELL_COLUMNS) + [C.mean_column(ch) for ch in channels]
        out = pd.DataFrame({c: pd.Series(dtype=np.float64) for c in cols})
        for c in (C.FRAME, C.LABEL, C.N_NEIGHBORS):
            out[c] = out[c].astype(np.int64)
        out[C.TOUCHES_BORDER] = out[C.TOUCHES_BORDER].astype(bool)
    out.attrs["space_unit"] = movie.length_unit
    out.attrs["time_unit"] = movie.duration_unit
    out.attrs["pixel_size"] = movie.scale
    out.attrs["frame_interval"] = movie.dt
    return out
