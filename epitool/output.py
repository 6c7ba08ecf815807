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
            df.to_parquet(fh, index=False)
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
