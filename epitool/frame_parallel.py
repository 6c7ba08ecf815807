"""Frame-parallel per-frame stages of one big movie on a Dask cluster (``epitool analyze
INPUT --workers N`` or ``--scheduler ADDRESS``).

The stages whose work is per frame -- the cell table (``measure``), the contact graph, local
and global Moran and the correlogram (``lisa``) and the class-code images and cluster maps
(``write_lisa``) -- run one frame per Dask task. Each task reads its own frame: a worker opens
the input file itself (once per worker process, lazily, as :func:`epitool.read_movie` does;
on a remote cluster the path must be visible to the workers), or, for a movie that exists
only in memory (segmented in this run), the driver ships that one frame. Frames are
submitted in order with a bounded window of tasks in flight and their results are taken in
order, so the driver never holds more than ``window`` frames' inputs or outputs.

Results equal the serial run's
    *Bit for bit*, tables included (checked by ``tests/test_bigmovie.py``): every frame is
    computed by the same functions as in the serial run (:func:`epitool.measure.measure_frame`,
    :func:`epitool.contacts.frame_contacts`, :func:`epitool.spatial.lisa` / ``moran`` /
    ``correlogram`` on that frame), whose kernels give the same bits on any number of
    threads (per-cell or per-task loops, no shared reductions), and the tables are assembled
    in frame order. The permutations: the serial run draws them from one generator seeded
    with ``[lisa] seed``, all frames' LISA first, then Moran, then the correlogram. Here a
    first pass over the frames lists the draws each frame makes
    (:func:`epitool.spatial.frame_draw_plan`: how many, of which size -- this depends on the
    contact graph and on constant values), the driver makes them from the one generator in
    the serial order (a few integers and two arrays of ``n`` per frame), and each frame's
    statistics replay them (:class:`epitool.spatial.Replay`). Warnings raised in the workers
    are raised again in the driver, in frame order.

Memory
    Peak memory (allocations, summed over the driver and its ``W`` worker processes) is
    bounded by

    ``M ≈ (W + 2)·M0 + W·a·P + w·c·P + q·n·T``

    with ``P = Y·X`` pixels per frame, ``w = 2W + 1`` frames in flight, ``n`` cells per
    frame and ``T`` frames (``n·T`` cells in the movie: the last term is the tables the run
    keeps and returns -- cells, contacts (~6 rows per cell), LISA), and ``M0`` a process's
    start-up size (Python, NumPy, pandas, numba's kernels; the ``+ 2``: the driver and the
    Dask nannies and scheduler). Measured (``docs/analyze.md``): ``a`` ≈ 50 B per pixel (a
    worker's working set for one frame: the label frame, its compact relabelling, the
    float64 moment images of :mod:`epitool.measure`; 208 MB at 2048², 51 MB at 1024², the
    same with 2,000 or 8,000 cells: the LISA permutation pool, <= ~50 MB, and the
    correlogram's rings, ~20 MB at 8,000 cells, come after and are smaller), ``c`` <= 5 B per
    pixel (class codes in flight; shipped label frames for a movie held in memory), ``q`` ≈ 430 B
    per cell and frame (pandas ``memory_usage(deep=True)``: cell table 105, contacts 190, LISA
    135). Nothing in the per-frame stages grows with ``T`` except the returned tables (``q·n·T``):
    no stack of frames is in memory, in the driver or in a worker. (A memory-mapped input
    TIFF also leaves its read pages in each reader's *resident* size -- page cache, ~8 MB per
    2048² uint16 frame, which the kernel reclaims when memory runs short.)
"""

from __future__ import annotations

import os
import tempfile
import warnings
from collections import Counter, deque
from pathlib import Path

import numpy as np

from . import columns as C

__all__ = ["FrameEngine", "start_engine"]

#: a per-frame payload above this many bytes is scattered to the workers first (Dask warns
#: about task arguments above 10 MiB)
_SCATTER_BYTES = 4 * 2**20


class FrameEngine:
    """A Dask client that runs per-frame tasks, with the movie they read.

    Parameters
    ----------
    client : distributed.Client
    description : str
        What runs the frames (for analyze.json and the progress lines).
    movie : Movie, optional
        The movie read from ``source``: frames of this very object are read by the workers
        from the file; frames of any other movie are shipped by the driver.
    source : (str, ReadSettings), optional
        The input path and the read settings that give ``movie`` (made absolute here, so
        workers with another working directory find the files).
    """

    def __init__(self, client, description: str, movie=None, source=None, cluster=None):
        self.client, self.description, self.cluster = client, description, cluster
        self.movie, self.source = movie, None
        if source is not None and movie is not None:
            from dataclasses import replace

            path, read = source
            if read.images:
                read = replace(read, images=str(Path(read.images).resolve()))
            # the driver's provenance (paths as the user gave them): messages read the same
            self.source = (str(Path(path).resolve()), read, dict(movie.source))
        n = sum(client.nthreads().values()) or 1
        self.window = 2 * n + 1
        self.ran: dict = {}          # stage -> Counter(worker address -> frames)
        self.stage = "frames"

    # ------------------------------------------------------------------ driver side
    def handle(self, movie, t: int):
        """What a task needs to read frame ``t`` of ``movie`` (a scattered future for
        shipped frames above ``_SCATTER_BYTES``)."""
        if self.source is not None and movie is self.movie:
            return ("read", *self.source)
        payload = _frame_payload(movie, t)
        size = sum(a.nbytes for a in [payload["labels"], *payload["images"].values()] if a is not None)
        if size > _SCATTER_BYTES:
            return self.client.scatter(payload, hash=False)
        return payload

    def ordered(self, fn, arg_tuples):
        """``fn(*args)`` of every tuple, on the workers, yielded in order; at most
        ``window`` tasks in flight. Warnings raised in a task are raised again here."""
        pending: deque = deque()
        it = iter(arg_tuples)
        count = self.ran.setdefault(self.stage, Counter())
        try:
            for args in it:
                pending.append(self.client.submit(_task, fn, *args, pure=False))
                if len(pending) >= self.window:
                    yield self._take(pending.popleft(), count)
            while pending:
                yield self._take(pending.popleft(), count)
        finally:
            if pending:
                self.client.cancel(list(pending))

    @staticmethod
    def _take(fut, count):
        value, caught, where = fut.result()
        fut.release()
        count[where] += 1
        for msg in caught:
            warnings.warn(msg, stacklevel=3)
        return value

    def record(self) -> dict:
        """``{"engine": description, "frames_by_worker": {stage: {address: frames}}}``."""
        return {"engine": self.description,
                "frames_by_worker": {st: dict(c) for st, c in self.ran.items()}}

    def close(self) -> None:
        from .cluster import close

        close(self.client, self.cluster)


def start_engine(scheduler, workers, movie=None, source=None):
    """``(engine or None, description)``: a :class:`FrameEngine` on the scheduler or on a
    new local cluster of ``workers`` processes, or ``None`` (serial) when neither is asked
    for, ``workers == 0``, or ``dask.distributed`` is not installed (without it,
    ``scheduler`` is an error: the user asked for a cluster that cannot be reached)."""
    from .cluster import connect, import_distributed
    from .errors import InputError

    if scheduler is None and (workers is None or workers == 0):
        return None, "serial (this process)"
    distributed = import_distributed()
    if distributed is None:
        if scheduler:
            raise InputError("--scheduler needs dask.distributed: pip install \"epitool[dask]\"")
        return None, "serial (this process): dask.distributed is not installed"
    client, cluster, desc = connect(distributed, scheduler, workers)
    return FrameEngine(client, desc, movie=movie, source=source, cluster=cluster), desc


# ---------------------------------------------------------------------- worker side
_OPENED: dict = {}   # (path, read settings) -> Movie: one lazy reader per worker process


def _task(fn, *args):
    """Run ``fn(*args)`` on a worker: ``(value, warnings raised, worker address)``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = fn(*args)
    try:
        from distributed import get_worker

        where = get_worker().address
    except (ImportError, ValueError):
        where = f"pid {os.getpid()}"
    return value, [w.message for w in caught], where


def _movie(handle):
    """The movie a task reads its frame from (see :meth:`FrameEngine.handle`)."""
    if isinstance(handle, tuple) and handle and handle[0] == "read":
        _, path, read, source = handle
        key = (path, repr(read), repr(source))
        if key not in _OPENED:
            from dataclasses import replace

            _OPENED.clear()   # one input at a time per worker
            _OPENED[key] = replace(read.open(path), source=source)   # ReadSettings.open
        return _OPENED[key]
    return _sparse_movie(handle)


def _frame_payload(movie, t: int) -> dict:
    names = getattr(movie.labels, "names", None) if movie.labels is not None else None
    return {"t": int(t), "n_frames": movie.n_frames, "shape": movie.shape[1:],
            "labels": None if movie.labels is None else movie.frame_labels(t),
            "images": {ch: movie.frame_image(ch, t) for ch in movie.images},
            "name": None if names is None else names[t],
            "meta": {"pixel_size": movie.pixel_size, "frame_interval": movie.frame_interval,
                     "space_unit": movie.space_unit, "time_unit": movie.time_unit,
                     "periodic": bool(movie.periodic), "source": dict(movie.source)}}


def _sparse_movie(p: dict):
    """A movie of the original length whose one readable frame is the payload's (the
    frame number, its name in messages and the calibration are those of the original)."""
    from .movie import FrameStack, Movie

    t, n = p["t"], p["n_frames"]

    def stack(arr):
        def read(i):
            if i != t:
                raise RuntimeError(f"frame-parallel task of frame {t} read frame {i}")
            return arr
        names = None
        if p["name"] is not None:
            names = [p["name"] if i == t else f"frame {i}" for i in range(n)]
        return FrameStack(n, arr.shape, arr.dtype, read, names)

    labels = None if p["labels"] is None else stack(p["labels"])
    return Movie(labels=labels, images={ch: stack(a) for ch, a in p["images"].items()}, **p["meta"])


def _t_measure(handle, t, channels, min_area, gap):
    from .measure import measure_frame

    return measure_frame(_movie(handle), t, channels=channels, min_area=min_area, gap=gap)


def _t_contacts_plan(handle, t, gap, values, s):
    """Frame ``t``'s contacts (pixels) and, for a frame with values, its draw plan."""
    from .contacts import frame_contacts
    from .spatial import frame_draw_plan

    movie = _movie(handle)
    where = str(movie.source.get("path", "movie")) if hasattr(movie.source, "get") else "movie"
    foc, nei, ln = frame_contacts(movie.frame_labels(t), gap, bool(movie.periodic), f"{where}, frame {t}")
    plan = None
    if values is not None:
        plan = frame_draw_plan(values[0], values[1], foc, nei, frame=t,
                               permutations=s["permutations"],
                               correlogram_permutations=s["correlogram_permutations"],
                               max_order=s["max_order"])
    return foc, nei, ln, plan


def _t_statistics(t, lab, x, foc, nei, draws, s):
    """LISA, global Moran and correlogram rows of frame ``t``, replaying its draws."""
    import pandas as pd

    from .spatial import Replay, correlogram, lisa, moran

    values = pd.Series(x, index=pd.MultiIndex.from_arrays([np.full(len(lab), t, np.int64), lab],
                                                          names=[C.FRAME, C.LABEL]))
    con = pd.DataFrame({C.FRAME: np.full(len(foc), t, np.int64), C.FOCAL: foc, C.NEIGHBOR: nei})
    rl, rm, rc = (Replay(draws[k]) for k in ("lisa", "moran", "correlogram"))
    lt = lisa(values, con, permutations=s["permutations"], seed=rl, alpha=s["alpha"],
              rule=s["rule"], fdr=s["fdr"])
    with warnings.catch_warnings(record=True) as wm:
        warnings.simplefilter("always")
        mt = moran(values, con, permutations=s["permutations"], seed=rm, rule=s["rule"])
    with warnings.catch_warnings(record=True) as wc:
        warnings.simplefilter("always")
        ct = correlogram(values, con, max_order=s["max_order"],
                         permutations=s["correlogram_permutations"], seed=rc, rule=s["rule"])
    if not (rl.exhausted and rm.exhausted and rc.exhausted):
        raise RuntimeError(f"frame {t}: frame-parallel draw plan not used up")
    # Moran's and the correlogram's warnings go after every frame's LISA warnings, as the
    # serial run raises them: handed back to the driver, not raised here
    return lt, mt, ct, [w.message for w in wm], [w.message for w in wc]


def _t_codes(handle, t, part, title, scale, unit):
    """Class codes of frame ``t`` and, with a ``title``, its cluster map as PNG bytes."""
    from . import plots

    lab = _movie(handle).frame_labels(t)
    codes = plots.cluster_code_image(lab, part)
    png = None
    if title is not None:
        with tempfile.TemporaryDirectory(prefix="epitool-map-") as tmp:
            path = Path(tmp) / "map.png"
            plots.write_cluster_png(path, lab, codes, scale=scale, unit=unit, title=title)
            png = path.read_bytes()
    return codes, png


# ---------------------------------------------------------------------- stages
def measure_cells(engine: FrameEngine, movie, min_area, gap):
    """:func:`epitool.measure_cells` of every frame, one frame per task."""
    from .measure import _check_measure, cell_table

    channels = _check_measure(movie, None, min_area)
    engine.stage = "measure"
    T = movie.n_frames
    tables = list(engine.ordered(_t_measure, ((engine.handle(movie, t), t, channels, min_area, gap)
                                              for t in range(T))))
    return cell_table(tables, [t for t in range(T) if tables[t] is None], movie, channels)


def lisa_statistics(engine: FrameEngine, movie, values, s, step):
    """Contacts, LISA, global Moran and correlogram as :func:`epitool.stages.run_lisa`
    computes them serially (module notes: the draws), in two passes over the frames."""
    import pandas as pd

    from .contacts import contact_table
    from .spatial import _check_common, _frame_values, make_draws

    _check_common(s.permutations, s.alpha, s.rule)
    vals = _frame_values(values, None)           # {frame: (labels sorted, x)}, frames sorted
    opts = {"permutations": s.permutations, "correlogram_permutations": s.correlogram_permutations,
            "max_order": s.max_order, "alpha": s.alpha, "rule": s.rule, "fdr": s.fdr}
    engine.stage = "lisa: contacts"
    T = movie.n_frames
    first = list(engine.ordered(_t_contacts_plan, ((engine.handle(movie, t), t, s.gap, vals.get(t), opts)
                                                   for t in range(T))))
    con = contact_table([(t, f, n, ln) for t, (f, n, ln, _) in enumerate(first)], s.gap,
                        bool(movie.periodic), movie.scale, movie.length_unit)
    step(2, 5, "contacts")
    plans = {t: first[t][3] for t in vals if 0 <= t < T}
    missing = [t for t in vals if t not in plans]
    if missing:
        from .errors import InputError

        raise InputError(f"values hold frame {missing[0]}, which the movie ({T} frames) has not")
    rng = np.random.default_rng(s.seed)
    draws = {t: {} for t in vals}
    for kind in ("lisa", "moran", "correlogram"):   # the serial order of the draws
        for t in vals:
            draws[t][kind] = make_draws(rng, plans[t][kind])
    engine.stage = "lisa: statistics"
    parts = list(engine.ordered(_t_statistics, ((t, lab, x, first[t][0], first[t][1], draws[t], opts)
                                                for t, (lab, x) in vals.items())))
    del first
    for _, _, _, wm, _ in parts:
        for m in wm:
            warnings.warn(m, stacklevel=2)
    for _, _, _, _, wc in parts:
        for m in wc:
            warnings.warn(m, stacklevel=2)
    lt = pd.concat([p[0] for p in parts], ignore_index=True) if len(parts) > 1 else parts[0][0]
    lt.attrs.update(permutations=int(s.permutations), alpha=float(s.alpha), rule=s.rule,
                    fdr=bool(s.fdr), moments="conditional")
    mt = pd.concat([p[1] for p in parts], ignore_index=True)
    ct = pd.concat([p[2] for p in parts], ignore_index=True)
    step(3, 5, "local Moran")
    step(4, 5, "global Moran")
    step(5, 5, "correlogram")
    return con, lt, mt, ct


def code_frames(engine: FrameEngine, movie, lt, bounds: dict, titles: dict):
    """``(codes, png bytes or None)`` of every frame, in order (``write_lisa``)."""
    engine.stage = "lisa: maps"
    cols = [C.LABEL, C.CLUSTER, C.RIM, C.STATUS]

    def args():
        for t in range(movie.n_frames):
            if t in bounds:
                st, en = bounds[t]
                yield (engine.handle(movie, t), t, lt.iloc[st:en][cols], titles.get(t),
                       movie.scale, movie.length_unit)

    done = engine.ordered(_t_codes, args())
    for t in range(movie.n_frames):
        if t not in bounds:
            yield np.zeros(movie.shape[1:], dtype=np.uint8), None
        else:
            yield next(done)
