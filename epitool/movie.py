"""The :class:`Movie` container that every epitool stage reads.

A movie is a label stack ``(T, Y, X)`` (0 = background) and/or intensity stacks
``{channel: (T, Y, X)}`` with their physical calibration. Stacks may be lazy
(:class:`FrameStack`): frames are read one at a time, so a movie larger than memory can
still be measured frame by frame.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping, Sequence

import numpy as np

from .errors import InputError


class FrameStack:
    """A lazy ``(T, Y, X)`` stack whose frames are produced on demand.

    Parameters
    ----------
    n_frames : int
        Number of frames ``T``.
    frame_shape : tuple of int
        ``(Y, X)``.
    dtype : numpy dtype
        Dtype of every frame.
    read : callable
        ``read(t) -> ndarray (Y, X)``; called once per access, no caching.
    names : sequence of str, optional
        Where each frame comes from (file name, page), used in error messages.

    Indexing with an int returns one frame; with a slice or array it returns a stacked
    ``ndarray``. ``np.asarray(stack)`` materialises the whole stack.
    """

    def __init__(self, n_frames: int, frame_shape: tuple[int, int], dtype,
                 read: Callable[[int], np.ndarray], names: Sequence[str] | None = None):
        self._n = int(n_frames)
        self._frame_shape = tuple(int(s) for s in frame_shape)
        self.dtype = np.dtype(dtype)
        self._read = read
        self.names = list(names) if names is not None else [f"frame {t}" for t in range(self._n)]

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self._n, *self._frame_shape)

    @property
    def ndim(self) -> int:
        return 3

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape)) * self.dtype.itemsize

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, index):
        if isinstance(index, (int, np.integer)):
            t = int(index)
            if t < 0:
                t += self._n
            if not 0 <= t < self._n:
                raise IndexError(f"frame {index} out of range for a movie of {self._n} frames")
            return self._read(t)
        ts = range(self._n)[index] if isinstance(index, slice) else np.asarray(index).ravel()
        out = np.empty((len(ts), *self._frame_shape), dtype=self.dtype)
        for i, t in enumerate(ts):
            out[i] = self._read(int(t))
        return out

    def __iter__(self):
        for t in range(self._n):
            yield self._read(t)

    def __array__(self, dtype=None, copy=None):
        arr = self[:]
        return arr if dtype is None else arr.astype(dtype)

    def __repr__(self) -> str:
        return f"FrameStack(shape={self.shape}, dtype={self.dtype})"


def _as_stack(a, what: str):
    if a is None:
        return None
    if isinstance(a, FrameStack):
        return a
    a = np.asarray(a) if not isinstance(a, np.memmap) else a
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise InputError(f"{what} must be (T, Y, X) or (Y, X); got shape {a.shape}")
    return a


@dataclass(frozen=True)
class Movie:
    """Label masks and intensity images of a time-lapse, with physical calibration.

    Attributes
    ----------
    labels : ndarray or FrameStack (T, Y, X) integer, or None
        Cell labels, 0 = background. ``None`` when only images are known (segment first).
    images : dict of str -> ndarray or FrameStack (T, Y, X)
        Intensity channels by name (e.g. ``"actin"``, ``"membrane"``, ``"inv_area"``).
    pixel_size : float or None
        Length of a pixel in ``space_unit`` (µm for microscopy, model units for
        simulations). ``None`` means unknown: tables are then in pixels.
    frame_interval : float or None
        Time between frames in ``time_unit`` (minutes for microscopy). ``None`` = unknown:
        times are then in frames.
    space_unit, time_unit : str
        Units of ``pixel_size`` and ``frame_interval``.
    periodic : bool
        True for renders of a periodic simulation box (contacts and tracks wrap).
    source : dict
        Provenance: path(s), reader, axes, metadata found.
    """

    labels: object = None
    images: Mapping[str, object] = field(default_factory=dict)
    pixel_size: float | None = None
    frame_interval: float | None = None
    space_unit: str = "µm"
    time_unit: str = "min"
    periodic: bool = False
    source: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self):
        labels = _as_stack(self.labels, "labels")
        images = {str(k): _as_stack(v, f"image channel {k!r}") for k, v in dict(self.images).items()}
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "images", images)
        shapes = {k: v.shape for k, v in images.items()}
        if labels is not None:
            shapes["labels"] = labels.shape
        if not shapes:
            raise InputError("a Movie needs labels or at least one image channel")
        if len(set(shapes.values())) > 1:
            raise InputError(f"labels and images differ in shape (T, Y, X): {shapes}")
        if labels is not None and not np.issubdtype(labels.dtype, np.integer):
            raise InputError(f"labels must be integers; got dtype {labels.dtype}")
        for name, val in (("pixel_size", self.pixel_size), ("frame_interval", self.frame_interval)):
            if val is not None and not (np.isfinite(val) and val > 0):
                raise InputError(f"{name} must be a positive number or None (unknown); got {val!r}")

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(T, Y, X)``."""
        if self.labels is not None:
            return tuple(self.labels.shape)
        return tuple(next(iter(self.images.values())).shape)

    @property
    def n_frames(self) -> int:
        return self.shape[0]

    @property
    def scale(self) -> float:
        """Physical length per pixel (1.0 when the pixel size is unknown)."""
        return 1.0 if self.pixel_size is None else float(self.pixel_size)

    @property
    def dt(self) -> float:
        """Time per frame (1.0 when the frame interval is unknown)."""
        return 1.0 if self.frame_interval is None else float(self.frame_interval)

    @property
    def length_unit(self) -> str:
        """Unit of lengths in tables: ``space_unit`` or ``"px"`` when unknown."""
        return "px" if self.pixel_size is None else self.space_unit

    @property
    def duration_unit(self) -> str:
        """Unit of times in tables: ``time_unit`` or ``"frame"`` when unknown."""
        return "frame" if self.frame_interval is None else self.time_unit

    def frame_labels(self, t: int) -> np.ndarray:
        """Labels of frame ``t`` as an ndarray ``(Y, X)``."""
        if self.labels is None:
            raise InputError("this movie has no label masks; run epitool.segment first")
        return np.asarray(self.labels[t])

    def frame_image(self, channel: str, t: int) -> np.ndarray:
        if channel not in self.images:
            raise InputError(f"no image channel {channel!r}; available: {sorted(self.images)}")
        return np.asarray(self.images[channel][t])

    def with_labels(self, labels) -> "Movie":
        """A copy with ``labels`` replaced (e.g. after segmentation)."""
        return replace(self, labels=labels)

    def __repr__(self) -> str:
        ps = "unknown" if self.pixel_size is None else f"{self.pixel_size:g} {self.space_unit}"
        fi = "unknown" if self.frame_interval is None else f"{self.frame_interval:g} {self.time_unit}"
        return (f"Movie(shape={self.shape}, labels={'yes' if self.labels is not None else 'no'}, "
                f"channels={sorted(self.images)}, pixel_size={ps}, frame_interval={fi})")


# fingerprints of label stacks (the record of a cell table, epitool.stages.cells_record)
_CHECKSUMS: dict = {}   # id(labels) -> (weak reference, checksum): computed once per stack


class LabelsChecksum:
    """The running SHA-256 of :func:`labels_checksum`: :meth:`add` the frames in order,
    then :meth:`finish` (which also remembers the digest for this label stack). A stage
    that reads every frame anyway (measure) feeds it as it goes, instead of a second pass
    over the movie."""

    def __init__(self, labels):
        import hashlib

        self.labels = labels
        self.h = hashlib.sha256(repr(tuple(labels.shape)).encode())
        self.frames = 0

    def add(self, frame) -> None:
        # hashed from the converted array's buffer: no bytes copy (hashlib releases the GIL)
        self.h.update(np.ascontiguousarray(frame, dtype="<i8"))
        self.frames += 1

    def finish(self) -> str:
        if self.frames != self.labels.shape[0]:
            raise ValueError(f"labels checksum: {self.frames} of {self.labels.shape[0]} frames added")
        digest = f"sha256:{self.h.hexdigest()}"
        try:
            key = id(self.labels)
            _CHECKSUMS[key] = (weakref.ref(self.labels, lambda _r, k=key: _CHECKSUMS.pop(k, None)), digest)
        except TypeError:   # an object without weak references: not remembered
            pass
        return digest


def labels_checksum(movie) -> str | None:
    """SHA-256 of a movie's labels, ``"sha256:..."`` (``None`` without labels).

    The labels, not the file: every frame as little-endian int64 with its shape, so the
    same masks give the same checksum from a TIFF, a folder or memory. One pass over the
    frames (:class:`LabelsChecksum`), remembered for the same label stack.
    """
    labels = movie.labels
    if labels is None:
        return None
    known = known_labels_checksum(movie)
    if known is not None:
        return known
    h = LabelsChecksum(labels)
    for t in range(labels.shape[0]):
        h.add(labels[t])
    return h.finish()


def known_labels_checksum(movie) -> str | None:
    """The checksum :func:`labels_checksum` computed for this movie's labels, if any."""
    known = _CHECKSUMS.get(id(movie.labels)) if movie.labels is not None else None
    return known[1] if known is not None and known[0]() is movie.labels else None
