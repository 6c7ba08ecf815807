"""Writing results: atomic files, staged output folders and the ``run.json`` record.

Every file is written to a temporary name in the destination folder and renamed into
place, so an interrupted run never leaves a truncated table. Files and folders get the
permissions of a plain ``open``/``mkdir`` (0666/0777 less the umask), not the private
0600/0700 of :mod:`tempfile`. A command writes into a
staging folder next to ``--out`` and renames it to ``--out`` only when it succeeded: a
failed run leaves no output behind, and an existing non-empty folder is replaced only
with ``overwrite=True``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Iterator

import pandas as pd

from .errors import InputError


def current_umask() -> int:
    """The process's umask (read without changing it where the OS allows)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)   # no way to read it but to set it: put it straight back
    os.umask(mask)
    return mask


def _respect_umask(path, folder: bool = False) -> None:
    """``tempfile`` makes private files (0600) and folders (0700); an output gets the mode a
    plain ``open``/``mkdir`` would give it (0666/0777 less the umask)."""
    os.chmod(path, (0o777 if folder else 0o666) & ~current_umask())


def _atomic_path(path: Path) -> tuple[int, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    _respect_umask(tmp)
    return fd, tmp


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb") -> Iterator:
    """Open a temporary file next to ``path``; rename it to ``path`` on success."""
    path = Path(path)
    fd, tmp = _atomic_path(path)
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_target(path) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` for a writer that wants a file name;
    rename it to ``path`` on success, remove it on failure."""
    path = Path(path)
    fd, tmp = _atomic_path(path)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_table(df: pd.DataFrame, path, fmt: str | None = None) -> Path:
    """Write ``df`` atomically as parquet (default) or CSV, chosen by ``fmt`` or suffix.

    ``path`` may be given without suffix; the suffix of ``fmt`` is added. Returns the path.
    """
    path = Path(path)
    if fmt is None:
        fmt = "csv" if path.suffix == ".csv" else "parquet"
    if fmt not in ("parquet", "csv"):
        raise InputError(f"table format must be 'parquet' or 'csv', not {fmt!r}")
    if path.suffix not in (".parquet", ".csv"):
        path = path.with_name(path.name + "." + fmt)
    df = df.copy(deep=False)
    df.attrs = {k: v for k, v in df.attrs.items() if isinstance(v, (str, int, float, bool, type(None)))}
    with atomic_write(path) as fh:
        if fmt == "parquet":
            # dictionary encoding only where it can pay (integers, flags, texts): pyarrow
            # tries it on every column by default and, on float columns of distinct values,
            # gives up after building the dictionary -- 4x the write time for a larger file.
            # The encoding is invisible to readers (the same values and dtypes come back).
            dict_cols = [str(c) for c in df.columns if df[c].dtype.kind != "f"]
            df.to_parquet(fh, index=False, use_dictionary=dict_cols)
        else:
            df.to_csv(fh, index=False, lineterminator="\n")
    return path


def write_json(obj, path) -> Path:
    path = Path(path)
    with atomic_write(path, "w") as fh:
        json.dump(obj, fh, indent=2, sort_keys=False, default=str)
        fh.write("\n")
    return path


def file_checksum(path, algo: str = "sha256", chunk: int = 1 << 22) -> str:
    """Hex digest of a file, streamed (constant memory)."""
    h = hashlib.new(algo)
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return f"{algo}:{h.hexdigest()}"


def input_checksums(path) -> dict[str, str]:
    """Checksums of an input file, or of every regular file directly inside a folder."""
    path = Path(path)
    if path.is_dir():
        return {p.name: file_checksum(p) for p in sorted(path.iterdir()) if p.is_file()}
    return {path.name: file_checksum(path)}


def check_output_dir(out, overwrite: bool) -> Path:
    """Refuse an existing non-empty ``out`` unless ``overwrite``; return it as a Path."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"output path {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(f"output folder {out} is not empty; pass --overwrite to replace it")
    return out


@contextlib.contextmanager
def staged_output(out, overwrite: bool = False) -> Iterator[Path]:
    """Yield a staging folder that becomes ``out`` only if the block succeeds.

    On any exception the staging folder is removed and ``out`` is left as it was.
    """
    out = check_output_dir(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    _respect_umask(stage, folder=True)
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / "x")
        os.replace(stage, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(stage, out)


class RunRecord:
    """Collects what ``run.json`` says: version, arguments, inputs, seed, stage timings."""

    def __init__(self, command: str, arguments: dict, inputs=None, seed=None):
        from ._version import __version__

        self.data = {
            "tool": "epitool",
            "version": __version__,
            "command": command,
            "arguments": arguments,
            "inputs": {},
            "seed": seed,
            "python": platform.python_version(),
            "platform": platform.platform(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "stages": {},
        }
        if inputs is not None:
            self.add_inputs(inputs)

    def add_inputs(self, inputs) -> None:
        """Record checksums of input files/folders (call after they were opened successfully)."""
        for p in [inputs] if isinstance(inputs, (str, os.PathLike)) else inputs:
            if p is not None and Path(p).exists():
                self.data["inputs"][str(p)] = input_checksums(p)

    @contextlib.contextmanager
    def stage(self, name: str):
        """Time a named stage (seconds, wall clock)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.data["stages"][name] = round(time.perf_counter() - t0, 6)

    def note(self, key: str, value) -> None:
        self.data[key] = value

    def note_movie(self, movie) -> None:
        """Record the movie's shape, calibration, units and provenance."""
        self.data["movie"] = {"shape": list(movie.shape), "pixel_size": movie.pixel_size,
                              "frame_interval": movie.frame_interval,
                              "space_unit": movie.length_unit, "time_unit": movie.duration_unit,
                              "periodic": movie.periodic, "source": dict(movie.source)}
        from .movie import known_labels_checksum

        checksum = known_labels_checksum(movie)
        if checksum is not None:     # computed for the cell table's record: say it here too
            self.data["movie"]["labels_checksum"] = checksum

    def write(self, folder) -> Path:
        self.data["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        return write_json(self.data, Path(folder) / "run.json")


# --------------------------------------------------------------------------- ImageJ/Fiji display
def _srgb_to_lab(rgb) -> "np.ndarray":
    """CIE L*a*b* (D65, 2° observer) of sRGB colours ``(..., 3)`` in 0-255.

    The sRGB transfer curve and matrix of IEC 61966-2-1 and the CIE 1976 L*a*b* formulas
    (checked against ``skimage.color.rgb2lab`` in the tests)."""
    import numpy as np

    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.412453, 0.357580, 0.180423],
                  [0.212671, 0.715160, 0.072169],
                  [0.019334, 0.119193, 0.950227]])
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    eps = (6 / 29) ** 3
    f = np.where(xyz > eps, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    L = 116 * f[..., 1] - 16
    a = 500 * (f[..., 0] - f[..., 1])
    b = 200 * (f[..., 1] - f[..., 2])
    return np.stack([L, a, b], axis=-1)


_LABEL_LUT = None


def label_lut() -> "np.ndarray":
    """A categorical ImageJ LUT ``(3, 256)`` uint8 for label images, label 0 black.

    Glasbey's idea, computed here: colours are picked one at a time from a 24 x 24 x 24 grid
    of sRGB colours, each the one farthest (CIE76 distance in L*a*b*) from every colour
    picked before it, starting from black (the background). So neighbouring indices, and
    any few labels, get colours far apart in a perceptual space; the first picks are the
    most distinct. Deterministic (ties go to the first grid colour).
    """
    import numpy as np

    global _LABEL_LUT
    if _LABEL_LUT is None:
        levels = np.round(np.linspace(0, 255, 24)).astype(np.uint8)
        grid = np.stack(np.meshgrid(levels, levels, levels, indexing="ij"), axis=-1).reshape(-1, 3)
        lab = _srgb_to_lab(grid)
        chosen = [0]                               # grid[0] is black
        dist = np.linalg.norm(lab - lab[0], axis=1)
        for _ in range(255):
            i = int(np.argmax(dist))
            chosen.append(i)
            np.minimum(dist, np.linalg.norm(lab - lab[i], axis=1), out=dist)
        _LABEL_LUT = np.ascontiguousarray(grid[chosen].T)
    return _LABEL_LUT.copy()


def label_display_range(max_label: int) -> tuple[float, float]:
    """ImageJ display range of a label image so that :func:`label_lut` colours it.

    ImageJ shows a 16-bit image through its 256-entry LUT as index
    ``round((v - min) * 256 / (max - min + 1))``: with ``(0, 255)`` label ``v`` gets LUT
    entry ``v``. A movie with more than 255 labels gets ``(0, 256 m - 1)``, ``m =
    ceil((max_label + 1) / 256)``: ``m`` consecutive labels share a colour (ImageJ has no
    larger LUTs; napari colours every label itself)."""
    m = max(1, -(-(int(max_label) + 1) // 256))
    return 0.0, float(256 * m - 1)


def imagej_display(kind: str, shape, channel_names=None, max_label: int | None = None) -> dict:
    """ImageJ metadata that makes an epitool TIFF display well in Fiji (tifffile keys).

    Label images (``kind="labels"``) get the categorical :func:`label_lut` and
    :func:`label_display_range`; a stack with channels (``(T, C, Y, X)``) gets its
    channel names as ImageJ slice labels (``Labels``: one per plane, channel fastest, as
    ImageJ orders hyperstacks), which Fiji shows as the channel names.
    """
    meta: dict = {}
    if kind == "labels":
        meta["LUTs"] = [label_lut()]
        meta["Ranges"] = label_display_range(0 if max_label is None else max_label)
    if channel_names is not None and len(shape) == 4:
        names = [str(c) for c in channel_names]
        meta["Labels"] = [names[c] for _ in range(int(shape[0])) for c in range(int(shape[1]))]
    return meta


def imagej_calibration(movie) -> tuple[dict, tuple | None]:
    """``(metadata, resolution)`` for ``tifffile.imwrite(..., imagej=True)``: the movie's
    pixel size and unit, frame interval and unit, and its periodic flag, written as
    :func:`epitool.io.write_tiff` writes them (so :func:`epitool.read_movie` reads them
    back and Fiji shows them)."""
    meta: dict = {}
    res = None
    if movie.pixel_size is not None:
        meta["unit"] = "um" if movie.space_unit in ("µm", "um", "micron") else movie.space_unit
        res = (1.0 / movie.pixel_size, 1.0 / movie.pixel_size)
    if movie.frame_interval is not None:
        meta.update(finterval=float(movie.frame_interval), tunit=movie.time_unit)
    if movie.periodic:
        meta["epitool_periodic"] = "true"
    return meta, res
