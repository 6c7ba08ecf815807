"""Chunked on-disk trajectory store and the :class:`Trajectory` reader.

Layout of a run folder::

    scene.toml                 the scene as run (after overrides)
    frames/chunk_000000.npz    ``chunk`` recorded frames each (per-frame, per-cell, outlines)
    events/chunk_000000.npz    topological events logged while those frames were recorded
    checkpoint.npz             full state at the last chunk boundary (for resume)
    run.json                   provenance (written by the CLI)

Frames are buffered in memory and written one chunk at a time (atomic rename), so the
cost per recorded frame does not depend on how long the run already is.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from epitool import columns as col

FRAME_KEYS = ("frame", "step", "time", "energy", "mean_shape_index", "pressure_std", "n_cells",
              "n_t1", "n_node_switch", "n_t2", "polygon_distribution")


def _atomic_savez(path: Path, **arrays) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class FrameWriter:
    """Buffers recorded frames and writes a chunk file every ``chunk`` frames."""

    def __init__(self, folder, chunk: int, start_chunk: int = 0):
        self.folder = Path(folder)
        self.chunk = int(chunk)
        self.index = int(start_chunk)
        self.frames: list[dict] = []
        self.events: list[np.ndarray] = []

    def add(self, frame: dict, events: np.ndarray) -> bool:
        """Buffer one frame (and the events since the last one); True when a chunk was written."""
        self.frames.append(frame)
        if len(events):
            self.events.append(events)
        if len(self.frames) >= self.chunk:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        if not self.frames:
            return
        fr = self.frames
        out = {k: np.array([f[k] for f in fr]) for k in FRAME_KEYS}
        cell_keys = [k for k in fr[0] if k.startswith("cell:")]
        for k in cell_keys:
            out[k] = np.concatenate([f[k] for f in fr])
        out["cell_ptr"] = np.concatenate([[0], np.cumsum([len(f["cell:cell_id"]) for f in fr])])
        if "poly_xy" in fr[0]:
            out["poly_xy"] = np.concatenate([f["poly_xy"] for f in fr])
            sizes = [len(f["poly_xy"]) for f in fr]
            base = np.concatenate([[0], np.cumsum(sizes)[:-1]])
            out["poly_ptr"] = np.concatenate([f["poly_ptr"][:-1] + b for f, b in zip(fr, base)]
                                             + [[sum(sizes)]])
        _atomic_savez(self.folder / "frames" / f"chunk_{self.index:06d}.npz", **out)
        ev = np.concatenate(self.events) if self.events else np.zeros((0, 6), np.int64)
        _atomic_savez(self.folder / "events" / f"chunk_{self.index:06d}.npz", events=ev)
        self.index += 1
        self.frames = []
        self.events = []


class Trajectory:
    """A recorded run, read lazily from its folder.

    Attributes
    ----------
    path : Path
    frames : DataFrame
        One row per recorded frame: frame, step, time, energy, mean_shape_index,
        pressure_std, n_cells, n_t1, n_node_switch, n_t2 (T2 extrusions since the previous
        frame), and p3 ... p12 (polygon fractions).
    cells : DataFrame
        One row per (frame, cell): frame, cell_id, label (= cell_id + 1), x, y,
        x_unwrapped, y_unwrapped, area, perimeter, shape_index, asphericity, n_neighbors,
        pressure, sigma_xx/xy/yx/yy, A0, P0 and every effect field (e.g. theta).
    events : DataFrame
        step, kind ("t1", "node_switch", "division", "relocate" or "t2"), cells (t1 and
        node_switch: the four cell ids, the first two lost the edge; division: mother and
        daughters; relocate: the three cells of a folded vertex moved to the mean of its
        neighbours, the last one repeated; t2: the extruded cell, then the three cells that
        meet at the vertex it was collapsed to).
    """

    def __init__(self, path):
        self.path = Path(path)
        from .scene import Scene

        self.scene = Scene.from_toml(self.path / "scene.toml")
        self._frames = self._cells = self._events = None
        self._index = None      # chunk frame ranges, see _frame_index
        self._cached = None     # (path, arrays) of the last chunk polygons() read

    def _chunks(self, kind):
        return sorted((self.path / kind).glob("chunk_*.npz"))

    @property
    def frames(self) -> pd.DataFrame:
        if self._frames is None:
            parts = []
            for p in self._chunks("frames"):
                with np.load(p) as z:
                    # n_t2: absent in runs recorded before T2 existed (none happened)
                    d = {k: z[k] if k in z.files else np.zeros(len(z["frame"]), np.int64)
                         for k in FRAME_KEYS if k != "polygon_distribution"}
                    pd_ = z["polygon_distribution"]
                    for i in range(pd_.shape[1]):
                        d[f"p{i + 3}"] = pd_[:, i]
                    parts.append(pd.DataFrame(d))
            self._frames = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
        return self._frames

    @property
    def cells(self) -> pd.DataFrame:
        if self._cells is None:
            self._cells = self.read_cells()
        return self._cells

    def read_cells(self, first_frame: int = 0, columns=None) -> pd.DataFrame:
        """The cell table of the recorded frames ``>= first_frame``, with only ``columns``
        (cell fields, e.g. ``["cell_id", "x_unwrapped"]``; default all) besides ``frame``
        and ``label``: only the chunks holding those frames are read, and only those fields
        (a long run's late window without loading the whole run; not cached)."""
        parts = []
        for first, last, p in self._frame_index(refresh=True):
            if last < first_frame:
                continue
            with np.load(p) as z:
                fr = z["frame"]
                ptr = z["cell_ptr"]
                i = int(np.searchsorted(fr, first_frame))
                lo = int(ptr[i])
                d = {col.FRAME: np.repeat(fr[i:], np.diff(ptr[i:]))}
                for k in z.files:
                    if k.startswith("cell:") and (columns is None or k[5:] in columns
                                                  or k[5:] == col.CELL_ID):
                        d[k[5:]] = z[k][lo:]
                parts.append(pd.DataFrame(d))
        df = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
        if len(df):
            df.insert(2, col.LABEL, df[col.CELL_ID] + 1)
        df.attrs["space_unit"] = "model length"
        return df

    @property
    def events(self) -> pd.DataFrame:
        if self._events is None:
            ev = [np.load(p)["events"] for p in self._chunks("events")]
            ev = np.concatenate(ev) if ev else np.zeros((0, 6), np.int64)
            kinds = np.array(["", "t1", "node_switch", "division", "relocate", "t2"])
            self._events = pd.DataFrame({col.STEP: ev[:, 0], col.EVENT_KIND: kinds[ev[:, 1]],
                                         "cell_1": ev[:, 2], "cell_2": ev[:, 3],
                                         "cell_3": ev[:, 4], "cell_4": ev[:, 5]})
        return self._events

    @property
    def box(self) -> np.ndarray:
        with np.load(self.path / "checkpoint.npz") as z:
            return z["box"].copy()

    def _frame_index(self, refresh: bool = False) -> list:
        """``[(first_frame, last_frame, path), ...]`` of the frame chunks, read once.

        Only each chunk's small ``frame`` array is read (``np.load`` of an ``.npz`` reads
        members on access). ``refresh`` rebuilds it, for a run that wrote chunks since.
        """
        if self._index is None or refresh:
            idx = []
            for p in self._chunks("frames"):
                with np.load(p) as z:
                    fr = z["frame"]
                    idx.append((int(fr[0]), int(fr[-1]), p))
            self._index = idx
        return self._index

    def _chunk_arrays(self, path: Path) -> dict:
        """The outline arrays of one chunk, kept for the next call (renders go frame by frame,
        so consecutive calls hit the same chunk; before this cache every call re-opened and
        re-decoded the chunk, 65 s of a Figure 6 profile). Read-only, so a caller cannot
        change what the next call returns."""
        if self._cached is None or self._cached[0] != path:
            with np.load(path) as z:
                arrs = {k: z[k] for k in ("frame", "cell_ptr", "cell:cell_id", "poly_ptr", "poly_xy")}
            for a in arrs.values():
                a.setflags(write=False)
            self._cached = (path, arrs)
        return self._cached[1]

    def polygons(self, frame: int) -> tuple[np.ndarray, list[np.ndarray]]:
        """(cell_ids, outlines) of recorded frame number ``frame``.

        The outlines are read-only views into the chunk's arrays (one chunk is cached).
        """
        for refresh in (False, True):
            for first, last, p in self._frame_index(refresh):
                if first <= frame <= last:
                    z = self._chunk_arrays(p)
                    i = int(np.searchsorted(z["frame"], frame))
                    if z["frame"][i] != frame:
                        break
                    cp = z["cell_ptr"]
                    pp = z["poly_ptr"]
                    xy = z["poly_xy"]
                    return (z["cell:cell_id"][cp[i]:cp[i + 1]],
                            [xy[pp[j]:pp[j + 1]] for j in range(cp[i], cp[i + 1])])
        raise KeyError(f"frame {frame} is not in {self.path}")

    def __len__(self) -> int:
        return len(self.frames)
