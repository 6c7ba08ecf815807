"""Reading and writing movies: TIFF stacks, ImageJ/OME hyperstacks and mask folders.

Decisions recorded here (docs/design.md leaves them to the reader):

* **Labels or images?** ``kind="labels"`` / ``"images"`` says it, for a file or a folder.
  Otherwise (``"auto"``) a TIFF written by :func:`write_tiff` carries ``epitool=labels`` /
  ``images``; for any other file or folder the content decides with the name
  (:func:`content_kind`, :func:`decide_kind`): a label image is integer valued and piecewise
  constant (at least 75 % of neighbouring pixels equal, about one connected region per
  value); a name with ``mask``, ``label`` or ``seg`` (Cellpose's ``*_masks.tif``) says
  labels. The content decides (a label image needs no special name), but an intensity
  image named like masks is refused: name and content disagree, ``kind`` decides. Colour images (RGB, RGBA) are
  images: a grey image saved as colour is one channel ``intensity``, otherwise the channels
  are ``red``, ``green``, ``blue`` (alpha dropped) -- :func:`colour_channels`.
* **Folders** hold one frame per file, ordered by the number in the names; that number is
  the frame (:func:`frame_numbers`): ``mask_001, 002, 003, 005`` is a movie of 5 frames
  whose frame 3 (no file) has no cells, so lag times stay right -- a warning says so. An
  image folder with a missing frame is refused (there is nothing to segment).
* **Axes** come from the file (ImageJ hyperstack or OME axes as tifffile reports them) and
  ``axes="TCYX"`` overrides them. A plain multi-page TIFF (tifffile axis ``I`` or ``Q``) is a
  time series. A ``Z`` axis longer than 1 needs ``z_project="max"`` or ``"mean"``: a
  monolayer is analysed in 2-D and epitool will not pick a slice for you. More than four
  non-trivial axes without metadata is an error (the axes cannot be inferred).
* **Calibration**: pixel size from ImageJ (``XResolution`` + ``unit``) or OME
  (``PhysicalSizeX``), converted to µm; frame interval from ImageJ ``finterval`` (in
  ``tunit``, ImageJ's default seconds) or OME ``TimeIncrement``, converted to minutes.
  Missing calibration is recorded as unknown (``None``), never guessed; arguments override.
* **Z stacks** of images are projected (``z_project``); a label stack with Z slices is
  refused (labels of different slices cannot be merged). Images paired with masks
  (``images=``) are read with their own axes (``axes`` when INPUT is a folder) and the
  same ``z_project``.
* **Large stacks** are memory-mapped when the TIFF is uncompressed and contiguous and read
  page by page otherwise; nothing is loaded until a frame is asked for.
* **Untrusted sizes** (:mod:`epitool.limits`): before anything is allocated, the size a
  file declares (frames x height x width x channels x bytes) is checked against the file's
  own size (uncompressed data; compressed data by its codec's largest ratio) and what is
  held at once (one frame of every channel with the stage's float64 work arrays; a whole
  PNG, ``.npy`` or Cellpose file) against the memory budget (``max_memory``, default half
  of the available memory). A violation is one line naming the file, the shape and the
  budget. Labels keep their integer dtype (float masks of whole numbers become int64,
  never float64).
* **Label values**: any integer dtype; float masks are accepted only when every value is a
  whole number. Negative labels and values of 2**63 or more are errors. Labels above 2**31
  are kept as they are (int64 in tables).
"""

from __future__ import annotations

import contextvars
import logging
import os
import re
import warnings
import weakref
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from . import limits
from .errors import EpitoolWarning, InputError, opt
from .movie import FrameStack, Movie, known_labels_checksum, labels_checksum  # noqa: F401

# tifffile reports damaged tags through logging; without a handler Python prints them on
# stderr, around the one-line error. A NullHandler keeps them for applications that
# configure logging and out of the command line's output.
logging.getLogger("tifffile").addHandler(logging.NullHandler())

#: the memory budget of the read in progress (:func:`read_movie` sets it; lazy stacks keep
#: the one they were made with)
_BUDGET: contextvars.ContextVar = contextvars.ContextVar("epitool_read_budget", default=None)


def _budget() -> limits.Budget:
    b = _BUDGET.get()
    return b if b is not None else limits.memory_budget(None)

TIFF_SUFFIXES = (".tif", ".tiff")
MASK_SUFFIXES = TIFF_SUFFIXES + (".png", ".npy")
_LABEL_NAME = re.compile(r"(mask|label|seg)", re.IGNORECASE)
_CELLPOSE_MASK = re.compile(r"^(?P<stem>.*?)(_cp)?_masks$", re.IGNORECASE)
_CELLPOSE_SEG = re.compile(r"^(?P<stem>.*?)_seg$", re.IGNORECASE)

_LENGTH_TO_UM = {
    "um": 1.0, "µm": 1.0, "\u00b5m": 1.0, "micron": 1.0, "microns": 1.0, "micrometer": 1.0,
    "micrometre": 1.0, "nm": 1e-3, "nanometer": 1e-3, "mm": 1e3, "millimeter": 1e3,
    "cm": 1e4, "m": 1e6, "meter": 1e6,
}
_TIME_TO_MIN = {
    "s": 1 / 60, "sec": 1 / 60, "second": 1 / 60, "seconds": 1 / 60,
    "ms": 1 / 60000, "msec": 1 / 60000, "min": 1.0, "minute": 1.0, "minutes": 1.0,
    "h": 60.0, "hr": 60.0, "hour": 60.0, "hours": 60.0,
}


def natural_key(name: str):
    """Sort key that orders embedded numbers numerically (``frame_2`` before ``frame_10``)."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", str(name))]


# --------------------------------------------------------------------------- labels checks

def check_label_frame(frame: np.ndarray, where: str) -> np.ndarray:
    """Validate one label frame and return it with an integer dtype.

    Raises :class:`InputError` naming ``where`` for non-2-D frames, non-integer floats,
    negative labels or labels of 2**63 and above.
    """
    a = np.asarray(frame)
    if a.ndim != 2:
        raise InputError(f"{where}: a label frame must be 2-D (Y, X); got shape {a.shape}")
    if a.dtype == bool:
        return a.astype(np.uint8)
    if np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)):
            raise InputError(f"{where}: label mask contains NaN or inf; masks must hold integer labels")
        if np.any(a != np.round(a)):
            bad = float(a[a != np.round(a)].ravel()[0])
            raise InputError(f"{where}: float label mask with non-integer value {bad:g}; "
                             "masks must hold integer labels (was an intensity image passed as masks?)")
        if a.size and a.max() >= 2.0**53:
            raise InputError(f"{where}: float labels above 2**53 cannot be represented exactly")
        a = a.astype(np.int64)
    elif not np.issubdtype(a.dtype, np.integer):
        raise InputError(f"{where}: label mask has dtype {a.dtype}; integer labels expected")
    if a.size == 0:
        return a
    if np.issubdtype(a.dtype, np.signedinteger):
        lo = a.min()
        if lo < 0:
            raise InputError(f"{where}: negative label {int(lo)}; labels must be >= 0 (0 = background)")
    elif a.dtype == np.uint64 and a.max() >= np.uint64(2**63):
        raise InputError(f"{where}: label {int(a.max())} is 2**63 or more; relabel the mask "
                         "(e.g. skimage.segmentation.relabel_sequential)")
    return a


class _CheckedLabels(FrameStack):
    """A label FrameStack that validates every frame it reads."""

    def __init__(self, stack, names=None):
        if names is None:
            names = getattr(stack, "names", None) or [f"frame {t}" for t in range(len(stack))]
        base = stack
        dtype = stack.dtype
        if np.issubdtype(dtype, np.floating) or dtype == bool:
            dtype = np.int64 if np.issubdtype(dtype, np.floating) else np.uint8

        def read(t):
            return check_label_frame(base[t], names[t])

        super().__init__(len(stack), stack.shape[1:], dtype, read, names)


def label_stack(a, names=None) -> FrameStack:
    """Wrap a ``(T, Y, X)`` or ``(Y, X)`` label array (or FrameStack) so that every frame is
    validated by :func:`check_label_frame` when read (float masks of whole numbers are
    converted to int64)."""
    if isinstance(a, _CheckedLabels):
        return a
    if not isinstance(a, FrameStack):
        a = np.asarray(a)
        if a.ndim == 2:
            a = a[None]
        if a.ndim != 3:
            raise InputError(f"labels must be (Y, X) or (T, Y, X); got shape {a.shape}")
        arr = a
        a = FrameStack(arr.shape[0], arr.shape[1:], arr.dtype, lambda t: arr[t], names)
    return _CheckedLabels(a, names)


# --------------------------------------------------------------------------- TIFF

def _tiff_calibration(tf) -> tuple[float | None, float | None, dict]:
    """(pixel size µm, frame interval min, raw metadata found) of an open TiffFile."""
    found: dict = {}
    pixel_size = frame_interval = None
    try:
        ome = tf.ome_metadata if tf.is_ome else None
    except Exception:   # a damaged OME description
        ome, found["ome_error"] = None, "unreadable OME-XML"
    if ome:
        try:
            root = ET.fromstring(ome)
            pix = next(el for el in root.iter() if el.tag.endswith("Pixels"))
            if "PhysicalSizeX" in pix.attrib:
                unit = pix.attrib.get("PhysicalSizeXUnit", "µm")
                found["ome_PhysicalSizeX"] = f"{pix.attrib['PhysicalSizeX']} {unit}"
                if unit in _LENGTH_TO_UM:
                    pixel_size = float(pix.attrib["PhysicalSizeX"]) * _LENGTH_TO_UM[unit]
            if "TimeIncrement" in pix.attrib:
                unit = pix.attrib.get("TimeIncrementUnit", "s")
                found["ome_TimeIncrement"] = f"{pix.attrib['TimeIncrement']} {unit}"
                if unit in _TIME_TO_MIN:
                    frame_interval = float(pix.attrib["TimeIncrement"]) * _TIME_TO_MIN[unit]
        except (ET.ParseError, StopIteration, ValueError, TypeError, OverflowError):
            found["ome_error"] = "unreadable OME-XML"
    try:
        ij = tf.imagej_metadata if tf.is_imagej else None
    except Exception:   # a damaged ImageJ description
        ij = None
    if not isinstance(ij, dict):
        ij = None
    try:
        if ij:
            page = tf.pages[0]
            # Fiji writes the micro sign as the escape "\u00B5" (upper-case hex) in the
            # ImageJ description; other writers use lower case
            raw_unit = re.sub(r"\\u00b5", "µ", str(ij.get("unit", "")).strip(), flags=re.IGNORECASE)
            unit = raw_unit.lower()
            xres = page.tags.get("XResolution")
            if xres is not None and pixel_size is None:
                num, den = xres.value
                found["imagej_unit"] = raw_unit or None
                if num > 0 and unit in _LENGTH_TO_UM:
                    pixel_size = den / num * _LENGTH_TO_UM[unit]
                elif num > 0 and unit not in ("", "pixel", "pixels", "inch", "cm") and ij.get("epitool"):
                    # a non-physical unit written by epitool (e.g. "model length" of a simulation)
                    pixel_size = den / num
                    found["space_unit"] = raw_unit
            fi = ij.get("finterval")
            if fi is not None and frame_interval is None:
                raw_t = str(ij.get("tunit", "sec")).strip()
                tunit = raw_t.lower()
                found["imagej_finterval"] = f"{fi} {raw_t}"
                if tunit in _TIME_TO_MIN and float(fi) > 0:
                    frame_interval = float(fi) * _TIME_TO_MIN[tunit]
                elif float(fi) > 0 and ij.get("epitool"):
                    frame_interval = float(fi)
                    found["time_unit"] = raw_t
            if str(ij.get("epitool_periodic", "")).lower() == "true":
                found["periodic"] = True
            if ij.get("epitool_channels"):
                found["channels"] = str(ij["epitool_channels"]).split(",")
    except (TypeError, ValueError, ZeroDivisionError, AttributeError, IndexError, KeyError,
            OverflowError):
        found["imagej_error"] = "unreadable ImageJ calibration (ignored)"
    # a damaged value (0, negative, inf, NaN) is unknown, not an error: it is recorded in ``found``
    if pixel_size is not None and not (np.isfinite(pixel_size) and pixel_size > 0):
        found["invalid_pixel_size"], pixel_size = str(pixel_size), None
    if frame_interval is not None and not (np.isfinite(frame_interval) and frame_interval > 0):
        found["invalid_frame_interval"], frame_interval = str(frame_interval), None
    return pixel_size, frame_interval, found


def _axes_hint(shape) -> str:
    """``axes='TZYX' or 'TCYX'``: axes to suggest for data of ``shape``."""
    n = len(shape)
    if n <= 2:
        return opt("axes", "YX")
    return opt("axes", *{3: ["TYX"], 4: ["TZYX", "TCYX"], 5: ["TZCYX"]}.get(n, [""]))


def _normalise_axes(axes: str, shape: tuple, path, explicit: bool) -> str:
    axes = axes.upper()
    if len(axes) != len(shape):
        raise InputError(f"{path}: axes {axes!r} do not match the data's {len(shape)} dimensions "
                         f"{tuple(shape)}")
    if len(set(axes)) != len(axes):
        if not explicit:     # tifffile's generic letters (QQYX): the file does not say
            raise InputError(f"{path}: cannot tell what the dimensions of axes {axes!r} (shape "
                             f"{tuple(shape)}) are; pass {_axes_hint(shape)}")
        raise InputError(f"{path}: axes {axes!r} repeat a letter")
    if not axes.endswith("YX") and not axes.endswith("YXS"):
        raise InputError(f"{path}: axes {axes!r} must end with YX (or YXS)")
    generic = [a for a in axes if a in "IQ"]
    if generic:
        if "T" in axes or len(generic) > 1:
            if not explicit:
                raise InputError(f"{path}: cannot tell what the dimensions of axes {axes!r} "
                                 f"(shape {tuple(shape)}) are; pass {_axes_hint(shape)}")
        else:
            axes = axes.replace(generic[0], "T")
    unknown = set(axes) - set("TCZYXS")
    nontrivial = [a for a, n in zip(axes, shape) if a in unknown and n > 1]
    if nontrivial:
        raise InputError(f"{path}: axes {axes!r} (shape {tuple(shape)}) include {''.join(nontrivial)}, "
                         f"which epitool does not know; pass {_axes_hint(shape)} (letters T, C, Z, Y, X)")
    return axes


def _check_complete(tf, shape, path) -> None:
    """Refuse a TIFF whose metadata promises more planes than the file holds (truncated)."""
    planes = int(np.prod(shape[:-2])) if len(shape) > 2 else 1
    expected = None
    try:
        if tf.is_imagej and tf.imagej_metadata and "images" in tf.imagej_metadata:
            expected = int(tf.imagej_metadata["images"])
            if tf.pages[0].samplesperpixel > 1:
                expected = None  # RGB planes are samples, not pages
        elif tf.is_shaped and tf.shaped_metadata:
            meta_shape = tf.shaped_metadata[0].get("shape")
            if meta_shape is not None and tuple(meta_shape) != tuple(shape):
                raise InputError(f"{path}: the file's metadata describes shape {tuple(meta_shape)} "
                                 f"but only {tuple(shape)} could be read; the file is truncated or damaged")
    except InputError:
        raise
    except Exception:
        expected = None
    if expected is not None and expected > planes:
        raise InputError(f"{path}: the metadata promises {expected} image planes but the file "
                         f"holds {planes}; the file is truncated or damaged")


class _TiffReader:
    """Frame-wise access to a TIFF series as ``(T, C, Y, X)``."""

    def __init__(self, path, axes=None, z_project=None, series: int = 0):
        import tifffile

        self.path = Path(path)
        self.tf = None
        try:
            self.tf = _open_tiff(self.path)
            s = self.tf.series[series]
            shape = tuple(s.shape)
            file_axes = s.axes
            dtype = s.dtype
        except BaseException as exc:
            if self.tf is not None:
                self.tf.close()
            if isinstance(exc, (InputError, KeyboardInterrupt, SystemExit)) or not isinstance(exc, Exception):
                raise
            if isinstance(exc, MemoryError):
                raise InputError(f"{self.path}: not a readable TIFF (its header asks for more "
                                 "memory than there is; the file is damaged)") from None
            raise InputError(f"{self.path}: not a readable TIFF ({type(exc).__name__}: "
                             f"{_one_line(exc)})") from None
        weakref.finalize(self, self.tf.close)
        self.budget = _budget()
        try:
            _check_series_size(self.tf, s, self.path, self.budget, whole=False)
            _check_complete(self.tf, shape, self.path)
        except BaseException:
            self.tf.close()
            raise
        self.calibration = _tiff_calibration(self.tf)
        explicit = axes is not None
        raw_axes = axes if explicit else file_axes
        if not explicit and len([n for n in shape if n > 1]) > 4 and not (self.tf.is_imagej or self.tf.is_ome):
            raise InputError(f"{self.path}: {len(shape)}-D TIFF (shape {shape}) without axes metadata; "
                             f"pass {_axes_hint(shape)}")
        self.axes = _normalise_axes(raw_axes, shape, self.path, explicit)
        self.shape = shape
        self.dtype = np.dtype(dtype)
        self.series = s
        self.z_project = z_project
        # memory-map when possible: no copy, pages paged in by the OS
        self.mm = None
        try:
            if s.dataoffset is not None and not _is_compressed(s):
                self.mm = tifffile.memmap(self.path, series=series, mode="r")
                if self.mm.shape != shape:
                    self.mm = self.mm.reshape(shape)
        except Exception:
            self.mm = None
        ax = self.axes
        self._order = ax
        self.n_t = shape[ax.index("T")] if "T" in ax else 1
        self.n_c = shape[ax.index("C")] if "C" in ax else (shape[ax.index("S")] if "S" in ax else 1)
        self.n_z = shape[ax.index("Z")] if "Z" in ax else 1
        if self.n_z > 1 and z_project not in ("max", "mean"):
            raise InputError(f"{self.path}: the stack has {self.n_z} Z slices; pass "
                             f"{opt('z_project', 'max', 'mean')} to analyse their projection")
        self.frame_shape = (shape[ax.index("Y")], shape[ax.index("X")])
        self._page_axes = [a for a in ax if a not in "YXS"]
        self._page_shape = [shape[ax.index(a)] for a in self._page_axes]

    def _plane(self, t: int, c: int, z: int) -> np.ndarray:
        idx = {"T": t, "C": c, "Z": z}
        if self.mm is not None:
            sl = []
            for a in self.axes:
                if a in "YX":
                    sl.append(slice(None))
                elif a == "S":
                    sl.append(c)
                else:
                    sl.append(idx.get(a, 0))
            return np.asarray(self.mm[tuple(sl)])
        page_index = 0
        if self._page_axes:
            page_index = int(np.ravel_multi_index([idx.get(a, 0) for a in self._page_axes],
                                                  self._page_shape))
        try:
            page = self.series.pages[page_index]
            arr = page.asarray()
            if "S" in self.axes:
                arr = arr[..., c]
            return arr.reshape(self.frame_shape)
        except MemoryError:
            raise InputError(f"{self.path}: frame {t} (page {page_index}) does not fit in memory "
                             f"({self.budget.describe()})") from None
        except Exception as exc:
            raise InputError(f"{self.path}: frame {t} (page {page_index}) cannot be read "
                             f"({type(exc).__name__}: {_one_line(exc)}); the file may be truncated "
                             "or damaged") from None

    def frame(self, t: int, c: int = 0) -> np.ndarray:
        if self.n_z == 1:
            return self._plane(t, c, 0)
        planes = [self._plane(t, c, z) for z in range(self.n_z)]
        return np.max(planes, axis=0) if self.z_project == "max" else np.mean(planes, axis=0)

    def stack(self, c: int = 0) -> FrameStack:
        dtype = self.dtype if (self.n_z == 1 or self.z_project == "max") else np.float64
        names = [f"{self.path.name} frame {t}" for t in range(self.n_t)]
        return FrameStack(self.n_t, self.frame_shape, dtype, lambda t: self.frame(t, c), names)


def _open_tiff(path):
    """``tifffile.TiffFile(path)`` with its chain of IFDs walked first.

    ``len(tf.pages)`` follows the IFD links with tifffile's check for circular references;
    asking for ``tf.series`` first iterates the pages without it, and an IFD that links back
    to an earlier one (a damaged file) then loops forever (tifffile 2026.3).
    """
    import tifffile

    tf = tifffile.TiffFile(path)
    try:
        len(tf.pages)
    except BaseException:
        tf.close()
        raise
    return tf


def _series_pages(tf, series):
    """(first page, compression code, bits per sample, samples per pixel) of a series."""
    page = None
    try:
        page = series.pages[0] if series.pages else None
    except Exception:
        page = None
    if page is None:
        page = tf.pages[0]
    page = getattr(page, "keyframe", page)
    return (page, int(getattr(page, "compression", 1)), int(getattr(page, "bitspersample", 8) or 8),
            int(getattr(page, "samplesperpixel", 1) or 1))


def _check_series_size(tf, series, path, budget, whole: bool) -> None:
    """Refuse a TIFF series whose declared size the file cannot hold or the budget cannot
    take (:func:`epitool.limits.check_declared`).

    ``whole``: the caller reads the whole series at once (a folder's file); otherwise one
    plane at a time (the lazy reader), held with the smallest stage's work arrays.
    """
    shape = tuple(int(n) for n in series.shape)
    dtype = np.dtype(series.dtype)
    try:
        _, code, bits, _ = _series_pages(tf, series)
    except Exception:
        code, bits = 1, dtype.itemsize * 8
    # stored bits per element (1-bit masks are packed 8 to a byte)
    stored = int(np.prod(shape)) * (min(bits, dtype.itemsize * 8) / 8 if bits > 0 else dtype.itemsize)
    try:
        file_size = os.path.getsize(path)
    except OSError:
        file_size = None
    axes = getattr(series, "axes", None)
    frame_px = int(np.prod([n for a, n in zip(axes or "", shape) if a in "YX"] or shape[-2:]))
    per_px = dtype.itemsize * (int(np.prod([n for a, n in zip(axes or "", shape) if a in "SZ"] or [1])))
    if whole:
        held = int(np.prod(shape)) * dtype.itemsize
        what = "the whole file"
    else:
        held = frame_px * (per_px + limits.MEASURE_BYTES_PER_PIXEL)
        what = (f"one frame of {frame_px} px with the measure stage's float64 work arrays, "
                f"{limits.MEASURE_BYTES_PER_PIXEL} B/px")
    limits.check_declared(path, shape, dtype.itemsize, budget=budget, file_size=file_size,
                          expansion=limits.MAX_EXPANSION.get(code), stored=stored, axes=axes,
                          dtype=dtype, held=held, what=what)


def _is_compressed(series) -> bool:
    try:
        return any(p.compression != 1 for p in series.pages[:1] if p is not None)
    except Exception:
        return True


# --------------------------------------------------------------------------- labels or images?

#: a label image: at least this share of neighbouring pixel pairs (that touch a labelled
#: pixel) hold the same value -- about 1 - 1/d for cells d pixels across, so 0.75 admits
#: cells down to ~4 px; noisy intensity images score far lower
_LABEL_UNIFORM = 0.75
#: ... and each value forms about one connected region (a cell); in an intensity image each
#: grey level is scattered over many places
_LABEL_REGIONS_PER_VALUE = 2.0


def content_kind(frame) -> tuple[str | None, str]:
    """What one frame looks like: ``("labels" | "images" | None, why)``.

    A label image is integer valued and piecewise constant: large uniform regions, each value
    one connected region (:data:`_LABEL_UNIFORM`, :data:`_LABEL_REGIONS_PER_VALUE`). An
    image with non-integer values, or whose grey levels are scattered over many regions
    (a noisy image, a 1-px skeleton, a thresholded mask of many blobs) is an intensity
    image; ``bool`` is binary, not labels. ``None``: cannot tell (an empty frame). At most the central
    1024 x 1024 pixels are examined.
    """
    from skimage.measure import label as connected

    a = np.asarray(frame)
    if a.ndim == 3 and a.shape[-1] in (3, 4):
        return "images", "it has colour channels"
    if a.ndim != 2:
        return None, f"shape {a.shape}"
    h, w = a.shape
    y0, x0 = max(0, (h - 1024) // 2), max(0, (w - 1024) // 2)
    a = a[y0:y0 + 1024, x0:x0 + 1024]
    if a.dtype == bool:
        return "images", "it is binary"
    if np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            return "images", "it has non-integer values"
    elif not np.issubdtype(a.dtype, np.integer):
        return None, f"dtype {a.dtype}"
    nz = a != 0
    if not nz.any():
        return None, "the frame is empty"
    if np.issubdtype(a.dtype, np.signedinteger) and a.min() < 0:
        return "images", "it has negative values"
    values = np.unique(a[nz])
    touch_h = nz[:, 1:] | nz[:, :-1]
    touch_v = nz[1:, :] | nz[:-1, :]
    same = (np.count_nonzero((a[:, 1:] == a[:, :-1]) & touch_h)
            + np.count_nonzero((a[1:, :] == a[:-1, :]) & touch_v))
    uniform = same / max(1, np.count_nonzero(touch_h) + np.count_nonzero(touch_v))
    ai = a.astype(np.int64) if np.issubdtype(a.dtype, np.floating) else a
    regions = int(connected(ai, background=0, connectivity=1).max())
    per_value = regions / values.size
    if uniform >= _LABEL_UNIFORM and per_value <= _LABEL_REGIONS_PER_VALUE:
        return "labels", (f"it is piecewise constant: {values.size} values in {regions} uniform "
                          "regions")
    return "images", (f"its values vary from pixel to pixel: {values.size} values in {regions} "
                      f"regions, {100 * uniform:.0f}% of neighbouring pixels equal")


def _content_of(read, n: int) -> tuple[str | None, str]:
    """:func:`content_kind` of the first frame that decides (first, middle, last)."""
    why = "the frames are empty"
    for t in dict.fromkeys((0, n // 2, n - 1)):
        kind, why = content_kind(read(t))
        if kind is not None:
            return kind, why
    return None, why


def decide_kind(path, named_labels: bool, content: tuple[str | None, str], warn,
                record: dict | None = None) -> str:
    """``"labels"`` or ``"images"`` for ``kind="auto"`` from the name and the content.

    The content decides, except that an intensity image named like a mask is refused: analysing grey levels as cell labels
    gives thousands of one-pixel "cells" -- ``kind='images'`` or ``kind='labels'`` decides.
    When the content cannot tell (empty frames), the name decides.
    """
    kind, why = content
    if record is not None:
        record["kind_from"] = (f"name ({why})" if kind is None else f"content: {why}")
    if kind is None:
        return "labels" if named_labels else "images"
    if kind == "images" and named_labels:
        raise InputError(f"{path}: named like label masks but holds an intensity image ({why}); "
                         f"pass {opt('kind', 'images')} to analyse it as an image, or "
                         f"{opt('kind', 'labels')} if it does hold labels")
    return kind


def _read_tiff(path: Path, axes, kind, z_project, channel_names, warn):
    r = _TiffReader(path, axes=axes, z_project=z_project)
    px, fi, found = r.calibration
    decided = {"kind_from": "argument"}
    if kind == "auto":
        ij = r.tf.imagej_metadata if r.tf.is_imagej else None
        if ij and str(ij.get("epitool", "")).lower() in ("labels", "images"):
            kind = str(ij["epitool"]).lower()       # written by epitool: it knows
            decided["kind_from"] = "epitool metadata"
        elif r.n_c != 1 or r.n_z != 1:
            kind = "images"                         # labels have one channel, one plane
            decided["kind_from"] = f"content: it has {r.n_c} channels and {r.n_z} Z slices"
            if r.n_c == 1 and (_LABEL_NAME.search(path.stem)
                               or content_kind(r._plane(0, 0, 0))[0] == "labels"):
                kind = "labels"                     # refused below: labels are not projected
            if _LABEL_NAME.search(path.stem) and r.n_c != 1:
                raise InputError(f"{path}: named like label masks but has {r.n_c} channels "
                                 f"(axes {r.axes}); pass {opt('kind', 'images')} to analyse it "
                                 f"as images, or {opt('axes', '')} if the axes are wrong")
        else:
            kind = decide_kind(path, bool(_LABEL_NAME.search(path.stem)),
                               _content_of(lambda t: r.frame(t, 0), r.n_t), warn, decided)
    source = {"path": str(path), "reader": "tiff", "axes": r.axes, "shape": list(r.shape),
              "kind": kind, **decided, "metadata": found, "memory_mapped": r.mm is not None}
    if kind == "labels":
        if r.n_c != 1:
            raise InputError(f"{path}: a label stack must have one channel; axes {r.axes} "
                             f"give {r.n_c}. Pass {opt('kind', 'images')} or {opt('axes', '')}")
        if r.n_z != 1:
            raise InputError(f"{path}: a label stack cannot have Z slices (axes {r.axes}, {r.n_z} "
                             "slices): labels of different slices cannot be projected; give "
                             f"2-D masks per frame, or {opt('kind', 'images')} to segment a projection")
        labels = _CheckedLabels(r.stack(0), [f"{path.name} frame {t}" for t in range(r.n_t)])
        return labels, {}, px, fi, source
    return None, _tiff_images(r, channel_names, path), px, fi, source


def _channel_names(r: _TiffReader, channel_names, path) -> list[str]:
    if channel_names is not None:
        if len(channel_names) != r.n_c:
            raise InputError(f"{path}: {len(channel_names)} channel names for {r.n_c} channels")
        return list(channel_names)
    meta = r.calibration[2].get("channels")
    if meta and len(meta) == r.n_c:
        return list(meta)
    if r.n_c == 1:
        return ["intensity"]
    return [f"ch{c}" for c in range(r.n_c)]


# --------------------------------------------------------------------------- folders

def _npy_header(path: Path):
    """(shape, dtype, offset of the data) from a ``.npy`` header, without reading the data."""
    with open(path, "rb") as fh:
        version = np.lib.format.read_magic(fh)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read_header(fh, max_header_size=100_000)
        return tuple(shape), dtype, fh.tell()


#: channels OpenCV decodes per PNG colour type (grey, RGB, palette -> BGR, grey+alpha -> BGRA, RGBA)
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 4, 6: 4}
#: samples stored per pixel per colour type
_PNG_STORED = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


def _png_header(path: Path):
    """(decoded shape, bytes per decoded sample, stored bytes) a PNG declares in its IHDR
    chunk, read without decoding; InputError for a damaged header."""
    with open(path, "rb") as fh:
        head = fh.read(33)
    if len(head) < 33 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise InputError(f"{path}: not a PNG (no PNG signature and IHDR header)")
    w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    depth, colour = head[24], head[25]
    if colour not in _PNG_CHANNELS or depth not in (1, 2, 4, 8, 16) or w == 0 or h == 0:
        raise InputError(f"{path}: damaged PNG header (width {w}, height {h}, bit depth {depth}, "
                         f"colour type {colour})")
    ch = _PNG_CHANNELS[colour]
    stored = h * (1 + -(-w * _PNG_STORED[colour] * depth // 8))
    return ((h, w) if ch == 1 else (h, w, ch)), (2 if depth == 16 else 1), stored


def _decode_png(path: Path, shape: tuple, bps: int) -> np.ndarray:
    """Decode a PNG as OpenCV's ``IMREAD_UNCHANGED`` does, in RGB(A) order: grey (8 or 16
    bit) stays one channel, a palette becomes RGB, grey+alpha RGBA, 1-bit 0/255.

    Pillow decodes (it raises on damaged data, where libpng inside OpenCV prints its
    complaints on stderr, around the one-line error); 16-bit colour, which Pillow reduces to
    8 bits, is decoded by OpenCV after Pillow has checked the data.
    """
    from PIL import Image

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # the decompression-bomb warning: sizes checked already
        with Image.open(path) as im:
            im.load()
            mode = im.mode
            if len(shape) == 3 and bps == 2:
                a = None
            elif mode == "1":
                a = np.asarray(im.convert("L"))
            elif mode in ("P", "PA"):
                a = np.asarray(im.convert("RGBA" if len(shape) == 3 and shape[2] == 4 else "RGB"))
            elif mode == "LA":
                a = np.asarray(im.convert("RGBA"))
            elif mode in ("I", "I;16", "I;16B", "I;16L"):
                a = np.asarray(im).astype(np.uint16, copy=False)
            else:
                a = np.asarray(im)
    if a is None:
        import cv2

        a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if a is None:
            raise InputError(f"{path}: not a readable PNG")
        a = a[..., [2, 1, 0, 3][:a.shape[-1]]]       # OpenCV's BGR(A) -> RGB(A)
    if a.shape[:2] != tuple(shape[:2]):
        raise InputError(f"{path}: decoded shape {a.shape} differs from the declared {tuple(shape)}")
    return np.ascontiguousarray(a)


#: PNG (zlib) cannot expand beyond Deflate's ratio; the filter byte per row aside
_PNG_EXPANSION = limits.MAX_EXPANSION[8]


def _load_plain(path: Path, trust_pickle: bool, budget: limits.Budget | None = None) -> np.ndarray:
    """Load one mask/image file (TIFF, PNG, .npy, Cellpose *_seg.npy); colour in RGB order.

    The size the file declares is checked (:mod:`epitool.limits`) before it is read: a
    whole file is held at once.
    """
    budget = budget if budget is not None else _budget()
    suffix = path.suffix.lower()
    try:
        size = os.path.getsize(path)
        if suffix in TIFF_SUFFIXES:
            with _open_tiff(path) as tf:
                series = tf.series[0]
                _check_series_size(tf, series, path, budget, whole=True)
                return series.asarray()
        if suffix == ".png":
            shape, bps, stored = _png_header(path)
            limits.check_declared(path, shape, bps, budget=budget, file_size=size,
                                  expansion=_PNG_EXPANSION, stored=stored,
                                  dtype=f"{8 * bps}-bit", what="the whole image")
            return _decode_png(path, shape, bps)
        if suffix == ".npy":
            if _CELLPOSE_SEG.match(path.stem):
                return _load_cellpose_seg(path, trust_pickle, budget, size)
            shape, dtype, offset = _npy_header(path)
            if dtype.hasobject:
                raise InputError(f"{path}: .npy holds Python objects (a pickle) and is not loaded; "
                                 "save a plain integer array instead")
            limits.check_declared(path, shape, dtype.itemsize, budget=budget,
                                  file_size=max(0, size - offset), dtype=dtype,
                                  what="the whole array")
            try:
                return np.load(path, allow_pickle=False)
            except ValueError as exc:
                raise InputError(f"{path}: .npy holds Python objects (a pickle) and is not loaded; "
                                 f"save a plain integer array instead ({exc})") from None
    except InputError:
        raise
    except MemoryError:
        raise InputError(f"{path}: not enough memory to read it (within {budget.describe()}); "
                         f"pass {opt('max_memory', '')} lower to be told before reading") from None
    except Exception as exc:
        raise InputError(f"{path}: cannot read ({type(exc).__name__}: {_one_line(exc)}); the file "
                         "may be corrupt") from None
    raise InputError(f"{path}: unsupported file type {suffix!r}")


def _one_line(exc) -> str:
    """An exception's message on one line, at most 200 characters."""
    text = " ".join(str(exc).split())
    return text if len(text) <= 200 else text[:197] + "..."


def _load_cellpose_seg(path: Path, trust_pickle: bool, budget, size: int) -> np.ndarray:
    """The ``masks`` of a Cellpose ``*_seg.npy`` (a pickled dict), only when trusted."""
    if not trust_pickle:
        raise InputError(
            f"{path}: Cellpose *_seg.npy files are Python pickles, which can run "
            f"arbitrary code when loaded; pass {opt('trust_pickle', True)} if the file "
            "comes from a source you trust, or export *_masks.tif from Cellpose")
    try:
        obj = np.load(path, allow_pickle=True)
        d = obj.item() if isinstance(obj, np.ndarray) and obj.dtype == object and obj.size == 1 else obj
    except InputError:
        raise
    except MemoryError:
        raise InputError(f"{path}: not enough memory to unpickle this Cellpose _seg.npy") from None
    except Exception as exc:
        raise InputError(f"{path}: not a readable Cellpose _seg.npy ({type(exc).__name__}: "
                         f"{_one_line(exc)})") from None
    if not isinstance(d, dict) or "masks" not in d:
        what = f"a {type(d).__name__}" if not isinstance(d, dict) else f"keys {sorted(map(str, d))[:8]}"
        raise InputError(f"{path}: no 'masks' entry in this Cellpose _seg.npy (it holds {what})")
    masks = d["masks"]
    if not isinstance(masks, np.ndarray) or masks.dtype.hasobject or masks.dtype.kind not in "biuf":
        raise InputError(f"{path}: the 'masks' entry of this Cellpose _seg.npy is "
                         f"{type(masks).__name__}{'' if not isinstance(masks, np.ndarray) else ' of ' + str(masks.dtype)}; "
                         "an integer label array expected")
    limits.check_declared(path, masks.shape, masks.dtype.itemsize, budget=budget,
                          dtype=masks.dtype, what="the masks")
    return masks


def _file_shape(path: Path, trust_pickle: bool) -> tuple:
    """Shape of a file's array, from its header where possible (nothing decoded)."""
    suffix = path.suffix.lower()
    try:
        if suffix in TIFF_SUFFIXES:
            with _open_tiff(path) as tf:
                return tuple(tf.series[0].shape)
        if suffix == ".npy" and not _CELLPOSE_SEG.match(path.stem):
            shape, dtype, _ = _npy_header(path)
            if dtype.hasobject:
                raise InputError(f"{path}: .npy holds Python objects (a pickle) and is not loaded; "
                                 "save a plain integer array instead")
            return tuple(shape)
        if suffix == ".png":
            return _png_header(path)[0]
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: cannot read ({type(exc).__name__}: {_one_line(exc)}); the file "
                         "may be corrupt") from None
    return tuple(_load_plain(path, trust_pickle).shape)


def _is_colour(shape) -> bool:
    return len(shape) == 3 and shape[-1] in (3, 4)


def _file_shapes(files: list[Path], trust_pickle: bool, what: str, colour_ok: bool) -> tuple:
    """The common frame shape of ``files`` ((Y, X), or (Y, X, 3|4) for colour images)."""
    shapes = [_file_shape(f, trust_pickle) for f in files]
    shapes = [s[1:] if len(s) == 3 and s[0] == 1 else s for s in shapes]
    for f, s in zip(files, shapes):
        if len(s) != 2 and not (colour_ok and _is_colour(s)):
            hint = ""
            if _is_colour(s):
                hint = f"; it is a colour image: pass {opt('kind', 'images')} to read the folder as images"
            raise InputError(f"{f}: {what} file has shape {s}; one 2-D frame per file expected{hint}")
    ref = shapes[0]
    for f, s in zip(files, shapes):
        if s[:2] != ref[:2]:
            raise InputError(f"{f}: frame shape {s[:2]} differs from {ref[:2]} of {files[0].name}; "
                             "all frames of a movie must have the same size")
        if s != ref:
            raise InputError(f"{f}: has shape {s}, {files[0].name} has {ref}; every frame must have "
                             "the same channels (all grey or all colour)")
    return ref


def _file_stack(files: list[Path], trust_pickle: bool, shape: tuple, first=None) -> FrameStack:
    """The files as a lazy stack of their arrays (each of ``shape``), one file per frame."""
    budget = _budget()
    if first is None:
        first = _load_plain(files[0], trust_pickle, budget)
    if first.size != int(np.prod(shape)):
        raise InputError(f"{files[0]}: holds an array of shape {first.shape}, but its header "
                         f"declares {shape}; the file is damaged")
    first = first.reshape(shape)

    def read(t):
        a = first if t == 0 else _load_plain(files[t], trust_pickle, budget)
        if a.shape != shape and a.size == int(np.prod(shape)):
            a = a.reshape(shape)
        if a.shape != shape:
            raise InputError(f"{files[t]}: frame shape {a.shape} differs from {shape}")
        return a

    return FrameStack(len(files), shape[:2], first.dtype, read, [f.name for f in files])


class _ColourStack(FrameStack):
    """One channel of a stack of colour frames (Y, X, C), caching the last frame read."""

    def __init__(self, stack: FrameStack, channel: int | None):
        self._src, self._c = stack, channel
        self._last = (None, None)

        def read(t):
            if self._last[0] != t:
                self._last = (t, stack[t])
            a = self._last[1]
            if channel is not None:
                return a[..., channel]
            if np.any(a[..., 0] != a[..., 1]) or np.any(a[..., 0] != a[..., 2]):
                raise InputError(f"{stack.names[t]}: a colour frame in a movie read as grey (its "
                                 f"first frame, {stack.names[0]}, has equal red, green and blue); "
                                 "save every frame the same way")
            return a[..., 0]

        super().__init__(len(stack), stack.shape[1:3], stack.dtype, read, stack.names)


#: names of the channels of a colour image (alpha, if any, is dropped: it holds no signal)
COLOUR_CHANNELS = ("red", "green", "blue")


def colour_channels(stack: FrameStack, first: np.ndarray) -> dict:
    """Channels of a stack of colour frames ``(Y, X, 3|4)``, by this rule: a grey image saved
    as colour (red = green = blue in the first frame) is one channel ``intensity`` (a later
    frame that is not grey is an error); otherwise ``red``, ``green``, ``blue``. Alpha is
    dropped."""
    if np.array_equal(first[..., 0], first[..., 1]) and np.array_equal(first[..., 0], first[..., 2]):
        return {"intensity": _ColourStack(stack, None)}
    return {name: _ColourStack(stack, c) for c, name in enumerate(COLOUR_CHANNELS)}


def _list_files(folder: Path, suffixes) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")
                   and p.suffix.lower() in suffixes), key=lambda p: natural_key(p.name))


def _mask_folder(folder: Path, trust_pickle: bool):
    """(frame files, {stem: image file} found beside Cellpose masks, named as masks?)."""
    files = _list_files(folder, MASK_SUFFIXES)
    if not files:
        raise InputError(f"{folder}: no mask files or image files (.tif, .tiff, .png, .npy) in this folder")
    cp_masks = [f for f in files if _CELLPOSE_MASK.match(f.stem) and f.suffix.lower() != ".npy"]
    segs = [f for f in files if f.suffix.lower() == ".npy" and _CELLPOSE_SEG.match(f.stem)]
    if cp_masks:
        stems = {_CELLPOSE_MASK.match(f.stem)["stem"] for f in cp_masks}
        others = {f.stem: f for f in files if f not in cp_masks and f not in segs
                  and f.suffix.lower() in TIFF_SUFFIXES + (".png",) and f.stem in stems}
        return cp_masks, others, True
    if segs:
        return segs, {}, True
    return files, {}, any(_LABEL_NAME.search(f.stem) for f in files)


# frame numbers of the files of a folder

#: at most this share of a folder movie's frames may be missing (more: a misread numbering)
MAX_MISSING_SHARE = 0.5


def frame_numbers(files: list[Path]) -> tuple[list[int], dict]:
    """Movie frame of each file (ordered as ``files``) and what was decided.

    The frame number is the one number in the file names that varies between the files
    (``frame_003.png``, ``img_t12_cp_masks.png``; numbers that are the same in every name,
    such as ``exp2_``, are ignored). Movie frame ``t`` is file number ``first + t * step``,
    where ``step`` is the largest common step of the numbers (1 for consecutive files):
    a number missing from the sequence is a missing frame, so ``frame`` and lag times keep
    their real spacing. Names without numbers, numbered differently, or whose numbers vary
    in more than one place are taken in name order. Two files with the same number are an
    error.
    """
    n = len(files)
    groups = [re.findall(r"\d+", f.stem) for f in files]
    order = {"frame_numbers": "name order"}
    if n == 1 or not all(groups) or len({len(g) for g in groups}) != 1:
        return list(range(n)), order
    seen: dict[tuple, Path] = {}
    for f, g in zip(files, groups):
        key = tuple(int(v) for v in g)
        if key in seen:
            raise InputError(f"{f}: has frame number {key[-1] if len(key) == 1 else key}, as "
                             f"{seen[key].name} has; one file per frame expected")
        seen[key] = f
    columns = [[int(g[i]) for g in groups] for i in range(len(groups[0]))]
    varying = [i for i, col in enumerate(columns) if len(set(col)) > 1]
    if len(varying) != 1:
        if len(varying) > 1:
            order["frame_numbers"] = ("name order (numbers vary in more than one place of the "
                                      "names)")
        return list(range(n)), order
    nums = columns[varying[0]]
    srt = sorted(nums)
    step = int(np.gcd.reduce(np.diff(srt)))
    pos = [(k - srt[0]) // step for k in nums]
    n_frames = (srt[-1] - srt[0]) // step + 1
    present = set(pos)
    missing = [srt[0] + step * t for t in range(n_frames) if t not in present]
    return pos, {"frame_numbers": "from file names", "first_number": srt[0], "step": step,
                 "n_frames": n_frames, "missing_numbers": missing}


def _positions(files: list[Path], what: str, folder: Path, warn, allow_missing: bool):
    """(files ordered by frame, their frames, number of frames, record), with checks."""
    pos, info = frame_numbers(files)
    order = sorted(range(len(files)), key=lambda i: pos[i])
    files = [files[i] for i in order]
    pos = [pos[i] for i in order]
    n_frames = pos[-1] + 1 if pos else 0
    missing = info.get("missing_numbers", [])
    if info.get("step", 1) > 1:
        warn(f"{folder}: the file numbers step by {info['step']} (from {info['first_number']}): "
             f"movie frame t is file number {info['first_number']} + {info['step']} t, so the "
             "frame interval is the time between two such files")
    if missing:
        shown = ", ".join(str(k) for k in missing[:10]) + (" ..." if len(missing) > 10 else "")
        if len(missing) > MAX_MISSING_SHARE * n_frames:
            raise InputError(f"{folder}: the file names number the frames {info['first_number']}.."
                             f"{info['first_number'] + info['step'] * (n_frames - 1)} but only "
                             f"{len(files)} files are here: more than half of the frames would be "
                             "missing; rename the files with consecutive frame numbers")
        if not allow_missing:
            raise InputError(f"{folder}: frame number(s) {shown} are missing between the {what} "
                             f"files ({files[0].name} .. {files[-1].name}); an image folder must hold "
                             "every frame: add the missing files, or rename the files "
                             "consecutively to treat them as equally spaced")
        warn(f"{folder}: frame number(s) {shown} have no file: those {len(missing)} frame(s) are "
             "kept as frames without cells, so frames and lag times keep their real spacing "
             f"(tracks break there unless {opt('max_gap', 1)} or more)")
    return files, pos, n_frames, info


def _gapped(stack: FrameStack, pos: list[int], n_frames: int, fill) -> FrameStack:
    """``stack`` (one frame per entry of ``pos``) as a movie of ``n_frames`` frames; frames
    without a file are ``fill`` (0 for labels: no cell; NaN for images: no value)."""
    if n_frames == len(stack):
        return stack
    index = {t: i for i, t in enumerate(pos)}
    dtype = stack.dtype if fill == 0 else np.result_type(stack.dtype, np.float32)
    names = [stack.names[index[t]] if t in index else f"frame {t} (no file)" for t in range(n_frames)]
    shape = stack.shape[1:]

    def read(t):
        if t in index:
            return np.asarray(stack[index[t]]).astype(dtype, copy=False)
        return np.full(shape, fill, dtype)

    return FrameStack(n_frames, shape, dtype, read, names)


def _folder_images(files, trust_pickle, what="image"):
    """Image channels of a list of files (grey, or colour by :func:`colour_channels`)."""
    shape = _file_shapes(files, trust_pickle, what, colour_ok=True)
    first = _load_plain(files[0], trust_pickle)
    if first.size != int(np.prod(shape)):
        raise InputError(f"{files[0]}: holds an array of shape {first.shape}, but its header "
                         f"declares {shape}; the file is damaged")
    first = first.reshape(shape)
    raw = _file_stack(files, trust_pickle, shape, first)
    if len(shape) == 2:
        return {"intensity": raw}
    return colour_channels(raw, first)


def _pair_images(mask_files, images, found_images, trust_pickle, axes, z_project, pos, n_frames):
    """Intensity FrameStacks paired with the mask files (one image frame per mask file)."""
    if images is None:
        if not found_images:
            return {}
        stems = [_CELLPOSE_MASK.match(f.stem)["stem"] if _CELLPOSE_MASK.match(f.stem) else f.stem
                 for f in mask_files]
        if any(s not in found_images for s in stems):
            return {}
        chans = _folder_images([found_images[s] for s in stems], trust_pickle)
    elif isinstance(images, dict):
        chans = {}
        for name, p in images.items():
            st = _images_from_path(Path(p), mask_files, trust_pickle, axes, z_project)
            if len(st) == 1:
                chans[str(name)] = next(iter(st.values()))
            else:
                chans.update({f"{name}_{k}": v for k, v in st.items()})
    else:
        chans = _images_from_path(Path(images), mask_files, trust_pickle, axes, z_project)
    return {k: _gapped(v, pos, n_frames, np.nan) for k, v in chans.items()}


def _images_from_path(path: Path, mask_files, trust_pickle, axes=None, z_project=None):
    if not path.exists():
        raise InputError(f"{path}: image path does not exist")
    if path.is_dir():
        files = _list_files(path, TIFF_SUFFIXES + (".png", ".npy"))
        if len(files) != len(mask_files):
            raise InputError(f"{path}: {len(files)} image files for {len(mask_files)} mask files; "
                             "pair them one to one (natural name order) or pass a dict")
        return _folder_images(files, trust_pickle)
    r = _TiffReader(path, axes=axes, z_project=z_project)
    if r.n_t != len(mask_files):
        raise InputError(f"{path}: {r.n_t} image frames for {len(mask_files)} mask frames")
    return _tiff_images(r, None, path)


def _tiff_images(r: "_TiffReader", channel_names, path) -> dict:
    """The channels of a TIFF; colour samples (axis S) by :func:`colour_channels`."""
    if "S" in r.axes and "C" not in r.axes and r.n_c in (3, 4) and channel_names is None:
        colour = FrameStack(r.n_t, (*r.frame_shape, r.n_c), r.dtype,
                            lambda t: np.stack([r.frame(t, c) for c in range(r.n_c)], axis=-1),
                            [f"{path.name} frame {t}" for t in range(r.n_t)])
        return colour_channels(colour, colour[0])
    names = _channel_names(r, channel_names, path)
    return {name: r.stack(c) for c, name in enumerate(names)}


def _read_folder(path: Path, kind, images, trust_pickle, axes, z_project, warn):
    files, found_images, named_labels = _mask_folder(path, trust_pickle)
    decided = {"kind_from": "argument"}
    if kind == "auto":
        shape0 = _file_shape(files[0], trust_pickle)
        if _is_colour(shape0[1:] if len(shape0) == 3 and shape0[0] == 1 else shape0):
            content = ("images", "it is a colour image")
        else:
            content = _content_of(lambda t: _load_plain(files[t], trust_pickle), len(files))
        kind = decide_kind(files[0], named_labels, content, warn, decided)
    is_labels = kind == "labels"
    files, pos, n_frames, numbering = _positions(files, "mask" if is_labels else "image", path, warn,
                                                 allow_missing=is_labels)
    px = fi = None
    found: dict = {}
    if files[0].suffix.lower() in TIFF_SUFFIXES:
        try:
            r = _TiffReader(files[0])
            px, fi, found = r.calibration
            r.tf.close()
        except InputError:
            found = {}
    source = {"path": str(path), "reader": "folder", "files": [f.name for f in files],
              "kind": kind, **decided, "metadata": found, **numbering}
    if not is_labels:
        if images is not None:
            raise InputError(f"{path}: holds images; pass the masks as INPUT and the images with "
                             f"{opt('images', '')}")
        return None, _folder_images(files, trust_pickle), px, fi, source
    shape = _file_shapes(files, trust_pickle, "mask", colour_ok=False)
    raw = _file_stack(files, trust_pickle, shape)
    labels = _gapped(_CheckedLabels(raw, [f.name for f in files]), pos, n_frames, 0)
    imgs = _pair_images(files, images, found_images if images is None else {}, trust_pickle,
                        axes, z_project, pos, n_frames)
    return labels, imgs, px, fi, source


def _read_plain_file(path: Path, kind, trust_pickle, warn):
    """A single PNG or .npy: a 2-D frame, a (T, Y, X) .npy stack, or a colour image."""
    a = _load_plain(path, trust_pickle)
    decided = {"kind_from": "argument"}
    if kind == "auto":
        kind = decide_kind(path, bool(_LABEL_NAME.search(path.stem)),
                           _content_of(lambda t: a if a.ndim == 2 or _is_colour(a.shape) else a[t],
                                       1 if a.ndim == 2 or _is_colour(a.shape) else a.shape[0]), warn,
                           decided)
    names = None
    if a.ndim == 3 and _is_colour(a.shape) and path.suffix.lower() == ".png":
        if kind == "labels":
            raise InputError(f"{path}: a colour image cannot hold labels; pass {opt('kind', 'images')}")
        colour = FrameStack(1, a.shape[:2], a.dtype, lambda t: a, [path.name])
        return None, colour_channels(colour, a), {"path": str(path), "reader": "png", "kind": "images",
                                                  **decided}
    a = a[None] if a.ndim == 2 else a
    if a.ndim != 3:
        raise InputError(f"{path}: array of shape {a.shape}; a frame (Y, X) or a stack (T, Y, X) expected")
    names = [f"{path.name} frame {t}" for t in range(a.shape[0])]
    st = FrameStack(a.shape[0], a.shape[1:], a.dtype, lambda t: a[t], names)
    source = {"path": str(path), "reader": path.suffix.lower()[1:], "kind": kind, **decided}
    if kind == "images":
        return None, {"intensity": st}, source
    return _CheckedLabels(st, names), {}, source


# --------------------------------------------------------------------------- tables

def read_table_file(path, what: str | None = None):
    """A parquet or CSV table (by suffix) as a DataFrame, with one-line errors.

    A CSV whose header is one column holding ``;`` (or a tab) was written with another
    delimiter (a spreadsheet in a locale with decimal commas): the error says so rather
    than reporting missing columns.
    """
    import pandas as pd

    p = Path(path)
    what = what or str(p)
    try:
        if p.suffix.lower() == ".parquet":
            return pd.read_parquet(p)
        df = pd.read_csv(p)
    except Exception as exc:
        raise InputError(f"{what}: not a readable parquet/CSV table ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())})") from None
    if df.shape[1] == 1:
        head = str(df.columns[0])
        for sep, name in ((";", "semicolons"), ("\t", "tabs"), ("|", "bars")):
            if sep in head:
                raise InputError(f"{what}: the columns are separated by {name}, not commas (header "
                                 f"{head[:60]!r}); save the table as comma-separated CSV (with '.' "
                                 "as the decimal point)")
    return df


# --------------------------------------------------------------------------- public API

def read_movie(path, *, kind: str = "auto", axes: str | None = None, pixel_size: float | None = None,
               frame_interval: float | None = None, images=None, channel_names=None,
               trust_pickle: bool = False, z_project: str | None = None,
               space_unit: str | None = None, time_unit: str | None = None,
               periodic: bool | None = None, max_memory=None) -> Movie:
    """Open a TIFF stack, image, or mask folder as a :class:`~epitool.Movie` (lazily).

    Parameters
    ----------
    path : str or Path
        A TIFF file (2-D image, ``(T, Y, X)``, ``(T, C, Y, X)``, ImageJ/OME hyperstack), a
        PNG or ``.npy`` file, or a folder with one frame per file (TIFF/PNG/.npy masks or
        images; Cellpose ``*_masks``/``*_cp_masks``; ``*_seg.npy`` only with
        ``trust_pickle=True``). The frame of a folder's file is the number in its name
        (:func:`frame_numbers`: a missing number is a mask frame without cells; an image
        folder must have every frame).
    kind : {"auto", "labels", "images"}
        What the input holds; ``"auto"`` decides from the content and the name (module
        docstring, :func:`decide_kind`), for files and folders alike.
    axes : str, optional
        Axes of the TIFF INPUT, e.g. ``"TYX"``, ``"TCYX"``, ``"TZCYX"``; overrides the
        metadata. When INPUT is a folder they describe the ``images`` TIFF.
    pixel_size : float, optional
        µm per pixel; overrides the metadata. Unknown when neither gives it.
    frame_interval : float, optional
        Minutes between frames; overrides the metadata. Unknown when neither gives it.
    images : path or dict, optional
        Intensity images to pair with masks: a folder (files paired in natural order), a
        TIFF stack (read with its own axes and ``z_project``), or ``{channel: path}``.
        Images beside Cellpose masks with the same stem are paired automatically.
    channel_names : list of str, optional
        Names of the TIFF's channels (default ``intensity`` for one, ``red, green, blue``
        for a colour image, else ``ch0``, ``ch1``...).
    trust_pickle : bool
        Allow loading Cellpose ``*_seg.npy`` pickles.
    z_project : {"max", "mean"}, optional
        Projection of a Z stack of images (labels cannot be projected).
    space_unit, time_unit : str, optional
        Units of the pixel size and frame interval when given as arguments (µm, min);
        by default those found in an epitool-written file (e.g. "model length"), else µm/min.
    periodic : bool, optional
        The movie is a render of a periodic box (default: as recorded by
        :func:`write_tiff`, else False).
    max_memory : str or float, optional
        Memory budget of the read (:mod:`epitool.limits`): a size (``"4GiB"``, ``"500MB"``)
        or a fraction of the available memory (``0.25``); default
        :data:`epitool.limits.DEFAULT_FRACTION` of it. What the file declares is checked
        against it (and against the file's size) before anything is allocated.

    Returns
    -------
    Movie
        With lazy :class:`~epitool.FrameStack` labels/images. ``movie.source`` records
        what was read, which metadata was found, how the frames were numbered and the
        warnings issued (``source["warnings"]``).

    Raises
    ------
    InputError
        Missing path, unreadable or truncated file, axes that cannot be inferred, frames of
        different shapes, invalid label values (named by file and frame), an intensity
        image named like masks, an image folder with missing frames, a declared size larger
        than the file or than the memory budget.

    Warns
    -----
    EpitoolWarning
        A mask folder with missing frame numbers or whose numbers step by more than one.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if kind not in ("auto", "labels", "images"):
        raise InputError(f"{opt('kind')} must be 'auto', 'labels' or 'images', not {kind!r}")
    if z_project not in (None, "max", "mean"):
        raise InputError(f"{opt('z_project')} must be None, 'max' or 'mean', not {z_project!r}")
    budget = limits.memory_budget(max_memory)
    token = _BUDGET.set(budget)
    try:
        movie = _read_movie(path, kind, axes, pixel_size, frame_interval, images, channel_names,
                            trust_pickle, z_project, space_unit, time_unit, periodic)
    finally:
        _BUDGET.reset(token)
    _check_working_set(movie, path, budget)
    return movie


def _check_working_set(movie: Movie, path, budget: limits.Budget) -> None:
    """Refuse a movie whose one frame of every channel, with the stage's float64 work
    arrays, exceeds the budget: labels are measured (:data:`limits.MEASURE_BYTES_PER_PIXEL`
    plus a float64 copy per channel), images without labels are segmented
    (:data:`limits.SEGMENT_BYTES_PER_PIXEL`)."""
    _, ny, nx = movie.shape
    px = int(ny) * int(nx)
    stacks = ([movie.labels] if movie.labels is not None else []) + list(movie.images.values())
    per_px = sum(np.dtype(st.dtype).itemsize for st in stacks)
    if movie.labels is not None:
        work, stage = limits.MEASURE_BYTES_PER_PIXEL + 8 * len(movie.images), "measure"
    else:
        work, stage = limits.SEGMENT_BYTES_PER_PIXEL, "segment"
    limits.check_declared(path, movie.shape, 1, budget=budget, file_size=None, axes="TYX",
                          held=px * (per_px + work),
                          what=f"one frame of {len(stacks)} stack(s) with the {stage} stage's "
                               f"float64 work arrays, {per_px + work} B/px")


def _read_movie(path, kind, axes, pixel_size, frame_interval, images, channel_names, trust_pickle,
                z_project, space_unit, time_unit, periodic) -> Movie:
    issued: list[str] = []

    def warn(message: str) -> None:
        w = EpitoolWarning(message)
        issued.append(str(w))
        warnings.warn(w, stacklevel=4)

    px = fi = None
    if path.is_dir():
        labels, imgs, px, fi, source = _read_folder(path, kind, images, trust_pickle, axes,
                                                    z_project, warn)
        if channel_names is not None and imgs:
            if len(channel_names) != len(imgs):
                raise InputError(f"{len(channel_names)} channel names for {len(imgs)} image "
                                 f"channels ({', '.join(imgs)})")
            imgs = dict(zip(channel_names, imgs.values()))
    elif path.suffix.lower() in TIFF_SUFFIXES:
        labels, imgs, px, fi, source = _read_tiff(path, axes, kind, z_project,
                                                  None if images is not None else channel_names, warn)
        if images is not None:
            if labels is None:
                raise InputError(f"{path}: holds images; pass the masks as INPUT and the images "
                                 f"with {opt('images', '')}")
            imgs = _pair_images([path] * labels.shape[0], images, {}, trust_pickle, None, z_project,
                                list(range(labels.shape[0])), labels.shape[0])
            if channel_names is not None:
                if len(channel_names) != len(imgs):
                    raise InputError(f"{len(channel_names)} channel names for {len(imgs)} image channels")
                imgs = dict(zip(channel_names, imgs.values()))
    elif path.suffix.lower() in (".png", ".npy"):
        labels, imgs, source = _read_plain_file(path, kind, trust_pickle, warn)
        if images is not None and labels is not None:
            imgs = _pair_images([path] * labels.shape[0], images, {}, trust_pickle, axes, z_project,
                                list(range(labels.shape[0])), labels.shape[0])
    else:
        raise InputError(f"{path}: unsupported input; give a TIFF (.tif/.tiff), PNG, .npy or a folder "
                         "of masks or images")
    source["warnings"] = issued
    source["pixel_size_from"] = "argument" if pixel_size is not None else ("metadata" if px is not None else "unknown")
    source["frame_interval_from"] = ("argument" if frame_interval is not None
                                     else ("metadata" if fi is not None else "unknown"))
    meta = source.get("metadata", {}) or {}
    if space_unit is None:
        space_unit = meta.get("space_unit", "µm") if pixel_size is None else "µm"
    if time_unit is None:
        time_unit = meta.get("time_unit", "min") if frame_interval is None else "min"
    if periodic is None:
        periodic = bool(meta.get("periodic", False))
    return Movie(labels=labels, images=imgs,
                 pixel_size=pixel_size if pixel_size is not None else px,
                 frame_interval=frame_interval if frame_interval is not None else fi,
                 space_unit=space_unit, time_unit=time_unit, periodic=periodic, source=source)


def write_tiff(path, stack, *, pixel_size: float | None = None, frame_interval: float | None = None,
               kind: str = "images", axes: str | None = None, compression=None,
               space_unit: str = "µm", time_unit: str = "min", periodic: bool = False,
               channel_names=None) -> Path:
    """Write a ``(T, Y, X)`` or ``(T, C, Y, X)`` stack as an ImageJ-compatible TIFF, atomically.

    ``stack`` may be an array or a :class:`FrameStack` (written frame by frame, so a movie
    larger than memory can be written). Pixel size (µm) and frame interval (minutes) are
    stored the ImageJ way (``XResolution``
    with ``unit=um``; ``finterval`` with ``tunit=min``); ``kind`` ("labels"/"images") is
    recorded so :func:`read_movie` knows what the file holds. Labels are uint16 when they fit,
    else float32 (exact below 2**24; ImageJ has no 32-bit integer type); larger labels are
    refused. Other units
    (``space_unit="model length"``, ``time_unit="model time"``), ``periodic`` and the channel
    names travel in the ImageJ description and are read back by :func:`read_movie`.
    """
    import tifffile

    from .output import atomic_target

    lazy = isinstance(stack, FrameStack)
    if lazy:
        shape, src_dtype = tuple(stack.shape), np.dtype(stack.dtype)
    else:
        a = np.asarray(stack)
        if a.ndim == 2:
            a = a[None]
        shape, src_dtype = a.shape, a.dtype
    if axes is None:
        axes = {3: "TYX", 4: "TCYX"}.get(len(shape))
        if axes is None:
            raise InputError(f"write_tiff: expected (T, Y, X) or (T, C, Y, X); got shape {shape}")
    if kind == "labels":
        # ImageJ stores uint8/uint16/float32 only: uint16 when the labels fit, else float32,
        # which holds whole numbers exactly up to 2**24 (a lazy stack costs one extra pass)
        if lazy:
            ranges = [(int(np.min(f, initial=0)), int(np.max(f, initial=0))) for f in stack]
            lo, top = min(r[0] for r in ranges), max(r[1] for r in ranges)
        else:
            lo, top = int(a.min(initial=0)), int(a.max(initial=0))
        if lo < 0 or top >= 2**24:
            raise InputError(f"write_tiff: labels must be in [0, 2**24) for an ImageJ TIFF (found "
                             f"{lo if lo < 0 else top}); relabel them, e.g. "
                             "skimage.segmentation.relabel_sequential")
        out_dtype = np.dtype(np.uint16 if top < 2**16 else np.float32)
    elif src_dtype == np.float64:
        out_dtype = np.dtype(np.float32)
    elif src_dtype == np.int64:
        out_dtype = np.dtype(np.int32)
    else:
        out_dtype = src_dtype

    def convert(frame):
        return np.asarray(frame).astype(out_dtype, copy=False)

    data = (convert(frame) for frame in stack) if lazy else convert(a)
    meta = {"axes": axes, "epitool": kind}
    res = None
    if pixel_size is not None:
        meta["unit"] = "um" if space_unit in ("µm", "um", "micron") else space_unit
        res = (1.0 / pixel_size, 1.0 / pixel_size)
    if frame_interval is not None:
        meta["finterval"] = float(frame_interval)
        meta["tunit"] = time_unit
    if periodic:
        meta["epitool_periodic"] = "true"
    if channel_names is not None:
        names = [str(c) for c in channel_names]
        if len(shape) != 4 or len(names) != shape[1] or any("," in c for c in names):
            raise InputError(f"write_tiff: {len(names)} channel names (no commas) for shape {shape}")
        meta["epitool_channels"] = ",".join(names)
    from .output import imagej_display  # Fiji: label LUT and display range, channel names
    meta.update(imagej_display(kind, shape, channel_names, top if kind == "labels" else None))
    path = Path(path)
    with atomic_target(path) as tmp:
        if lazy:  # frame by frame: memory stays at one frame
            tifffile.imwrite(tmp, data, shape=shape, dtype=out_dtype, imagej=True, resolution=res,
                             metadata=meta, compression=compression)
        else:
            tifffile.imwrite(tmp, data, imagej=True, resolution=res, metadata=meta,
                             compression=compression)
    return path
