"""Reading and writing movies: TIFF stacks, ImageJ/OME hyperstacks and mask folders.

Decisions recorded here (docs/design.md leaves them to the reader):

* **Labels or images?** A mask *folder* holds labels. A TIFF *file* holds labels when its
  ImageJ metadata carries ``epitool=labels`` (what :func:`write_tiff` writes) or its name
  contains ``mask``, ``label`` or ``seg`` (Cellpose's ``*_masks.tif``, ``*_cp_masks.tif``);
  otherwise it holds intensity images. ``kind="labels"`` / ``"images"`` overrides this.
* **Axes** come from the file (ImageJ hyperstack or OME axes as tifffile reports them) and
  ``axes="TCYX"`` overrides them. A plain multi-page TIFF (tifffile axis ``I`` or ``Q``) is a
  time series. A ``Z`` axis longer than 1 needs ``z_project="max"`` or ``"mean"``: a
  monolayer is analysed in 2-D and epitool will not pick a slice for you. More than four
  non-trivial axes without metadata is an error (the axes cannot be inferred).
* **Calibration**: pixel size from ImageJ (``XResolution`` + ``unit``) or OME
  (``PhysicalSizeX``), converted to µm; frame interval from ImageJ ``finterval`` (in
  ``tunit``, ImageJ's default seconds) or OME ``TimeIncrement``, converted to minutes.
  Missing calibration is recorded as unknown (``None``), never guessed; arguments override.
* **Large stacks** are memory-mapped when the TIFF is uncompressed and contiguous and read
  page by page otherwise; nothing is loaded until a frame is asked for.
* **Label values**: any integer dtype; float masks are accepted only when every value is a
  whole number. Negative labels and values of 2**63 or more are errors. Labels above 2**31
  are kept as they are (int64 in tables).
"""

from __future__ import annotations

import re
import weakref
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .errors import InputError
from .movie import FrameStack, Movie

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
    if tf.is_ome and tf.ome_metadata:
        try:
            root = ET.fromstring(tf.ome_metadata)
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
        except (ET.ParseError, StopIteration, ValueError):
            found["ome_error"] = "unreadable OME-XML"
    ij = tf.imagej_metadata if tf.is_imagej else None
    if ij:
        page = tf.pages[0]
        raw_unit = str(ij.get("unit", "")).strip().replace("\\u00b5", "µ")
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
    return pixel_size, frame_interval, found


def _normalise_axes(axes: str, shape: tuple, path, explicit: bool) -> str:
    axes = axes.upper()
    if len(axes) != len(shape):
        raise InputError(f"{path}: axes {axes!r} do not match the data's {len(shape)} dimensions "
                         f"{tuple(shape)}")
    if len(set(axes)) != len(axes):
        raise InputError(f"{path}: axes {axes!r} repeat a letter")
    if not axes.endswith("YX") and not axes.endswith("YXS"):
        raise InputError(f"{path}: axes {axes!r} must end with YX (or YXS)")
    generic = [a for a in axes if a in "IQ"]
    if generic:
        if "T" in axes or len(generic) > 1:
            if not explicit:
                raise InputError(f"{path}: cannot tell the time axis among axes {axes!r} "
                                 f"(shape {tuple(shape)}); pass axes=, e.g. 'TCYX'")
        else:
            axes = axes.replace(generic[0], "T")
    unknown = set(axes) - set("TCZYXS")
    nontrivial = [a for a, n in zip(axes, shape) if a in unknown and n > 1]
    if nontrivial:
        raise InputError(f"{path}: axes {axes!r} (shape {tuple(shape)}) include {''.join(nontrivial)}, "
                         "which epitool does not know; pass axes= using T, C, Z, Y, X")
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
        try:
            self.tf = tifffile.TiffFile(self.path)
            s = self.tf.series[series]
            shape = tuple(s.shape)
            file_axes = s.axes
            dtype = s.dtype
        except InputError:
            raise
        except Exception as exc:  # tifffile raises many types for broken files
            raise InputError(f"{self.path}: not a readable TIFF ({type(exc).__name__}: {exc})") from None
        weakref.finalize(self, self.tf.close)
        _check_complete(self.tf, shape, self.path)
        self.calibration = _tiff_calibration(self.tf)
        explicit = axes is not None
        raw_axes = axes if explicit else file_axes
        if not explicit and len([n for n in shape if n > 1]) > 4 and not (self.tf.is_imagej or self.tf.is_ome):
            raise InputError(f"{self.path}: {len(shape)}-D TIFF (shape {shape}) without axes metadata; "
                             "pass axes=, e.g. 'TZCYX'")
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
            raise InputError(f"{self.path}: the stack has {self.n_z} Z slices; pass z_project='max' "
                             "or 'mean' (CLI: --z-project max) to analyse a projection")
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
        except Exception as exc:
            raise InputError(f"{self.path}: frame {t} (page {page_index}) cannot be read "
                             f"({type(exc).__name__}: {exc}); the file may be truncated") from None
        if "S" in self.axes:
            arr = arr[..., c]
        return arr.reshape(self.frame_shape)

    def frame(self, t: int, c: int = 0) -> np.ndarray:
        if self.n_z == 1:
            return self._plane(t, c, 0)
        planes = [self._plane(t, c, z) for z in range(self.n_z)]
        return np.max(planes, axis=0) if self.z_project == "max" else np.mean(planes, axis=0)

    def stack(self, c: int = 0) -> FrameStack:
        dtype = self.dtype if (self.n_z == 1 or self.z_project == "max") else np.float64
        names = [f"{self.path.name} frame {t}" for t in range(self.n_t)]
        return FrameStack(self.n_t, self.frame_shape, dtype, lambda t: self.frame(t, c), names)


def _is_compressed(series) -> bool:
    try:
        return any(p.compression != 1 for p in series.pages[:1] if p is not None)
    except Exception:
        return True


def _tiff_kind(reader: _TiffReader, path: Path) -> str:
    ij = reader.tf.imagej_metadata if reader.tf.is_imagej else None
    if ij and str(ij.get("epitool", "")).lower() in ("labels", "images"):
        return str(ij["epitool"]).lower()
    return "labels" if _LABEL_NAME.search(path.stem) else "images"


def _read_tiff(path: Path, axes, kind, z_project, channel_names):
    r = _TiffReader(path, axes=axes, z_project=z_project)
    kind = _tiff_kind(r, path) if kind == "auto" else kind
    px, fi, found = r.calibration
    source = {"path": str(path), "reader": "tiff", "axes": r.axes, "shape": list(r.shape),
              "kind": kind, "metadata": found, "memory_mapped": r.mm is not None}
    if kind == "labels":
        if r.n_c != 1:
            raise InputError(f"{path}: a label stack must have one channel; axes {r.axes} "
                             f"give {r.n_c}. Pass kind='images' or axes=")
        labels = _CheckedLabels(r.stack(0), [f"{path.name} frame {t}" for t in range(r.n_t)])
        return labels, {}, px, fi, source
    names = _channel_names(r, channel_names, path)
    images = {name: r.stack(c) for c, name in enumerate(names)}
    return None, images, px, fi, source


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

def _load_plain(path: Path, trust_pickle: bool) -> np.ndarray:
    """Load one mask/image file (TIFF, PNG, .npy, Cellpose *_seg.npy)."""
    suffix = path.suffix.lower()
    try:
        if suffix in TIFF_SUFFIXES:
            import tifffile

            return tifffile.imread(path)
        if suffix == ".png":
            import cv2

            a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if a is None:
                raise InputError(f"{path}: not a readable PNG")
            return a
        if suffix == ".npy":
            if _CELLPOSE_SEG.match(path.stem):
                if not trust_pickle:
                    raise InputError(
                        f"{path}: Cellpose *_seg.npy files are Python pickles, which can run "
                        "arbitrary code when loaded; pass trust_pickle=True (CLI: --trust-pickle) "
                        "if the file comes from a source you trust, or export *_masks.tif from Cellpose")
                d = np.load(path, allow_pickle=True).item()
                if not isinstance(d, dict) or "masks" not in d:
                    raise InputError(f"{path}: no 'masks' entry in this Cellpose _seg.npy")
                return np.asarray(d["masks"])
            try:
                return np.load(path, allow_pickle=False)
            except ValueError as exc:
                raise InputError(f"{path}: .npy holds Python objects (a pickle) and is not loaded; "
                                 f"save a plain integer array instead ({exc})") from None
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: cannot read ({type(exc).__name__}: {exc}); the file may be corrupt") from None
    raise InputError(f"{path}: unsupported file type {suffix!r}")


def _file_shape(path: Path, trust_pickle: bool) -> tuple:
    """Shape of a file's array, from its header where possible."""
    suffix = path.suffix.lower()
    try:
        if suffix in TIFF_SUFFIXES:
            import tifffile

            with tifffile.TiffFile(path) as tf:
                return tuple(tf.series[0].shape)
        if suffix == ".npy" and not _CELLPOSE_SEG.match(path.stem):
            with open(path, "rb") as fh:
                version = np.lib.format.read_magic(fh)
                read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                               else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read_header(fh)
            if dtype.hasobject:
                raise InputError(f"{path}: .npy holds Python objects (a pickle) and is not loaded; "
                                 "save a plain integer array instead")
            return tuple(shape)
        if suffix == ".png":
            from PIL import Image

            with Image.open(path) as im:
                w, h = im.size
                return (h, w) if im.mode in ("L", "I", "I;16", "I;16B", "1", "P", "F") else (h, w, len(im.getbands()))
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: cannot read ({type(exc).__name__}: {exc}); the file may be corrupt") from None
    return tuple(_load_plain(path, trust_pickle).shape)


def _file_stack(files: list[Path], trust_pickle: bool, what: str) -> FrameStack:
    shapes = [_file_shape(f, trust_pickle) for f in files]
    shapes = [s[1:] if len(s) == 3 and s[0] == 1 else s for s in shapes]
    for f, s in zip(files, shapes):
        if len(s) != 2:
            raise InputError(f"{f}: {what} file has shape {s}; one 2-D frame per file expected")
    ref = shapes[0]
    for f, s in zip(files, shapes):
        if s != ref:
            raise InputError(f"{f}: frame shape {s} differs from {ref} of {files[0].name}; "
                             "all frames of a movie must have the same size")
    first = _load_plain(files[0], trust_pickle).reshape(ref)

    def read(t):
        a = first if t == 0 else _load_plain(files[t], trust_pickle)
        if a.shape != ref:
            a = a.reshape(ref) if a.size == ref[0] * ref[1] else a
        if a.shape != ref:
            raise InputError(f"{files[t]}: frame shape {a.shape} differs from {ref}")
        return a

    return FrameStack(len(files), ref, first.dtype, read, [f.name for f in files])


def _list_files(folder: Path, suffixes) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")
                   and p.suffix.lower() in suffixes), key=lambda p: natural_key(p.name))


def _mask_folder(folder: Path, trust_pickle: bool):
    """(mask files, {stem: image file} of images found beside Cellpose masks)."""
    files = _list_files(folder, MASK_SUFFIXES)
    if not files:
        raise InputError(f"{folder}: no mask files (.tif, .tiff, .png, .npy) in this folder")
    cp_masks = [f for f in files if _CELLPOSE_MASK.match(f.stem) and f.suffix.lower() != ".npy"]
    segs = [f for f in files if f.suffix.lower() == ".npy" and _CELLPOSE_SEG.match(f.stem)]
    if cp_masks:
        stems = {_CELLPOSE_MASK.match(f.stem)["stem"] for f in cp_masks}
        others = {f.stem: f for f in files if f not in cp_masks and f not in segs
                  and f.suffix.lower() in TIFF_SUFFIXES + (".png",) and f.stem in stems}
        return cp_masks, others
    if segs:
        return segs, {}
    return files, {}


def _pair_images(mask_files, images, found_images, trust_pickle):
    """Intensity FrameStacks paired with the mask files."""
    if images is None:
        if not found_images:
            return {}
        stems = [_CELLPOSE_MASK.match(f.stem)["stem"] if _CELLPOSE_MASK.match(f.stem) else f.stem
                 for f in mask_files]
        missing = [s for s in stems if s not in found_images]
        if missing:
            return {}
        return {"intensity": _file_stack([found_images[s] for s in stems], trust_pickle, "image")}
    if isinstance(images, dict):
        out = {}
        for name, p in images.items():
            st = _images_from_path(Path(p), mask_files, trust_pickle)
            out[str(name)] = st["intensity"] if len(st) == 1 else st
        return out
    return _images_from_path(Path(images), mask_files, trust_pickle)


def _images_from_path(path: Path, mask_files, trust_pickle):
    if not path.exists():
        raise InputError(f"{path}: image path does not exist")
    if path.is_dir():
        files = _list_files(path, TIFF_SUFFIXES + (".png", ".npy"))
        if len(files) != len(mask_files):
            raise InputError(f"{path}: {len(files)} image files for {len(mask_files)} mask files; "
                             "pair them one to one (natural name order) or pass a dict")
        return {"intensity": _file_stack(files, trust_pickle, "image")}
    r = _TiffReader(path)
    if r.n_t != len(mask_files):
        raise InputError(f"{path}: {r.n_t} image frames for {len(mask_files)} mask frames")
    names = _channel_names(r, None, path)
    return {name: r.stack(c) for c, name in enumerate(names)}


# --------------------------------------------------------------------------- public API

def read_movie(path, *, kind: str = "auto", axes: str | None = None, pixel_size: float | None = None,
               frame_interval: float | None = None, images=None, channel_names=None,
               trust_pickle: bool = False, z_project: str | None = None,
               space_unit: str | None = None, time_unit: str | None = None,
               periodic: bool | None = None) -> Movie:
    """Open a TIFF stack, image, or mask folder as a :class:`~epitool.Movie` (lazily).

    Parameters
    ----------
    path : str or Path
        A TIFF file (2-D image, ``(T, Y, X)``, ``(T, C, Y, X)``, ImageJ/OME hyperstack), or a
        folder of masks (TIFF/PNG/.npy; Cellpose ``*_masks``/``*_cp_masks``; ``*_seg.npy``
        only with ``trust_pickle=True``). Folder files are ordered by the numbers in their
        names (natural sort).
    kind : {"auto", "labels", "images"}
        What a TIFF file holds (see the module docstring for ``"auto"``).
    axes : str, optional
        Axes of the TIFF, e.g. ``"TYX"``, ``"TCYX"``, ``"TZCYX"``; overrides the metadata.
    pixel_size : float, optional
        µm per pixel; overrides the metadata. Unknown when neither gives it.
    frame_interval : float, optional
        Minutes between frames; overrides the metadata. Unknown when neither gives it.
    images : path or dict, optional
        Intensity images to pair with masks: a folder (files paired in natural order), a
        TIFF stack, or ``{channel: path}``. Images beside Cellpose masks with the same stem
        are paired automatically.
    channel_names : list of str, optional
        Names of the TIFF's channels (default ``intensity`` for one, else ``ch0``, ``ch1``...).
    trust_pickle : bool
        Allow loading Cellpose ``*_seg.npy`` pickles.
    z_project : {"max", "mean"}, optional
        Projection of a Z stack.
    space_unit, time_unit : str, optional
        Units of the pixel size and frame interval when given as arguments (µm, min);
        by default those found in an epitool-written file (e.g. "model length"), else µm/min.
    periodic : bool, optional
        The movie is a render of a periodic box (default: as recorded by
        :func:`write_tiff`, else False).

    Returns
    -------
    Movie
        With lazy :class:`~epitool.FrameStack` labels/images. ``movie.source`` records
        what was read and which metadata was found.

    Raises
    ------
    InputError
        Missing path, unreadable or truncated file, axes that cannot be inferred, frames of
        different shapes, invalid label values (named by file and frame).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if kind not in ("auto", "labels", "images"):
        raise InputError(f"kind must be 'auto', 'labels' or 'images', not {kind!r}")
    if z_project not in (None, "max", "mean"):
        raise InputError(f"z_project must be None, 'max' or 'mean', not {z_project!r}")
    px = fi = None
    if path.is_dir():
        mask_files, found_images = _mask_folder(path, trust_pickle)
        raw = _file_stack(mask_files, trust_pickle, "mask")
        labels = _CheckedLabels(raw, [f.name for f in mask_files])
        imgs = _pair_images(mask_files, images, found_images, trust_pickle)
        if channel_names is not None and imgs:
            if len(channel_names) != len(imgs):
                raise InputError(f"{len(channel_names)} channel names for {len(imgs)} image channels")
            imgs = dict(zip(channel_names, imgs.values()))
        if mask_files[0].suffix.lower() in TIFF_SUFFIXES:
            try:
                r = _TiffReader(mask_files[0])
                px, fi, found = r.calibration
                r.tf.close()
            except InputError:
                found = {}
        else:
            found = {}
        source = {"path": str(path), "reader": "folder", "files": [f.name for f in mask_files],
                  "kind": "labels", "metadata": found}
    elif path.suffix.lower() in TIFF_SUFFIXES:
        labels, imgs, px, fi, source = _read_tiff(path, axes, kind, z_project,
                                                  None if images is not None else channel_names)
        if images is not None:
            if labels is None:
                raise InputError(f"{path}: holds images; pass the masks as INPUT and the images with images=")
            imgs = _pair_images([path] * labels.shape[0], images, {}, trust_pickle)
            if channel_names is not None:
                if len(channel_names) != len(imgs):
                    raise InputError(f"{len(channel_names)} channel names for {len(imgs)} image channels")
                imgs = dict(zip(channel_names, imgs.values()))
    elif path.suffix.lower() in (".png", ".npy"):
        a = _load_plain(path, trust_pickle)
        if kind == "images" or (kind == "auto" and not _LABEL_NAME.search(path.stem)):
            labels, imgs = None, {"intensity": a[None] if a.ndim == 2 else a}
        else:
            a = a[None] if a.ndim == 2 else a
            st = FrameStack(a.shape[0], a.shape[1:], a.dtype, lambda t: a[t], [f"{path.name} frame {t}" for t in range(a.shape[0])])
            labels, imgs = _CheckedLabels(st, st.names), {}
        source = {"path": str(path), "reader": path.suffix.lower()[1:], "kind": "labels" if labels is not None else "images"}
    else:
        raise InputError(f"{path}: unsupported input; give a TIFF (.tif/.tiff), PNG, .npy or a mask folder")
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
    path = Path(path)
    with atomic_target(path) as tmp:
        if lazy:  # frame by frame: memory stays at one frame
            tifffile.imwrite(tmp, data, shape=shape, dtype=out_dtype, imagej=True, resolution=res,
                             metadata=meta, compression=compression)
        else:
            tifffile.imwrite(tmp, data, imagej=True, resolution=res, metadata=meta,
                             compression=compression)
    return path
