"""Memory budget and size sanity of untrusted inputs, checked before memory is spent.

A corrupted header can declare a movie far larger than its file (the regression case of
issue 22: a 55 KB ImageJ mask whose ``ImageLength`` became 4,980,832 declared frames of
4,980,832 x 96 px, and measuring them asked for 7.13 GiB of float64 work arrays). Every
reader of :mod:`epitool.io` therefore checks what a file declares, before allocating it,
three ways (:func:`check_declared`):

1. **against the file itself**: uncompressed pixel data cannot be larger than the file; a
   compressed strip cannot expand beyond its codec's largest ratio
   (:data:`MAX_EXPANSION`: PackBits 128 bytes from 2, Deflate ~1032:1, LZW with 12-bit
   codes < 4096:1). Codecs without such a bound (JPEG, Zstandard, LZMA, ...) are checked
   against the budget only;
2. **against the memory budget** (:func:`memory_budget`): by default
   :data:`DEFAULT_FRACTION` of the memory available now (``psutil`` when installed, else
   ``MemAvailable`` of ``/proc/meminfo``), never more than the address-space limit
   (``RLIMIT_AS``) or the cgroup limit leave; ``max_memory`` (``--max-memory``,
   ``[input] max_memory``) sets it: a size (``"4GiB"``, ``"500MB"``, bytes) or a fraction
   of the available memory (``0.25``, ``"25%"``);
3. **against what the stage allocates**: the readers are lazy, so what is held at once is
   one frame of every channel plus the stage's float64 work arrays, whose size per pixel
   was measured (:data:`MEASURE_BYTES_PER_PIXEL`, :data:`SEGMENT_BYTES_PER_PIXEL`).
   Arrays a reader loads whole (a ``.npy`` stack, a PNG, a Cellpose ``_seg.npy``) count
   whole.

A violation is one :class:`~epitool.errors.InputError` line naming the file, the declared
shape and the figure it broke (the file size or the budget).
"""

from __future__ import annotations

import os
import re

from .errors import InputError, opt

__all__ = ["DEFAULT_FRACTION", "MAX_EXPANSION", "MEASURE_BYTES_PER_PIXEL", "SEGMENT_BYTES_PER_PIXEL",
           "available_memory", "parse_memory", "memory_budget", "Budget", "check_declared",
           "format_bytes", "describe_shape"]

#: share of the available memory an input may take by default
DEFAULT_FRACTION = 0.5

#: bytes per pixel of the float64 work arrays of ``measure`` (peak over the cell table of a
#: 1024 x 1024 frame with one uint16 channel, tracemalloc: 52.2 B/px, including the
#: coordinate grids and the per-pixel moment terms), rounded up; each intensity channel adds
#: its float64 copy (8 B/px)
MEASURE_BYTES_PER_PIXEL = 56
#: ... of ``segment`` (watershed of a 1024 x 1024 float32 membrane image, tracemalloc peak
#: 178.4 B/px: smoothing, gradients, markers, flood queues), rounded up
SEGMENT_BYTES_PER_PIXEL = 180

#: largest expansion of a compressed TIFF strip per codec (tifffile's compression codes):
#: a larger declared size than file size x ratio cannot be real data
MAX_EXPANSION = {
    1: 1.0,            # none
    32773: 64.0,       # PackBits: a 2-byte run makes at most 128 bytes
    8: 1032.0,         # Adobe Deflate: Deflate's largest ratio (258-byte matches, 1-2 bits each)
    32946: 1032.0,     # Deflate (old code)
    5: 4096.0,         # LZW, 12-bit codes: one code stands for at most 4096 bytes
}

_UNITS = {"": 1, "b": 1, "k": 1000, "kb": 1000, "m": 1000**2, "mb": 1000**2, "g": 1000**3,
          "gb": 1000**3, "t": 1000**4, "tb": 1000**4, "kib": 1024, "mib": 1024**2,
          "gib": 1024**3, "tib": 1024**4}
_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*$")


def format_bytes(n: float) -> str:
    """``n`` bytes for a message: ``"55 KB"``, ``"7.13 GiB"`` (binary units above 1 MiB)."""
    n = float(n)
    if n < 1000:
        return f"{n:.0f} B"
    if n < 1024**2:
        return f"{n / 1000:.0f} KB"
    for unit, size in (("TiB", 1024**4), ("GiB", 1024**3), ("MiB", 1024**2)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def describe_shape(shape, dtype=None, axes: str | None = None) -> str:
    """``"3 x 4980832 x 96 (TYX) uint16"``: a declared shape for a message."""
    text = " x ".join(str(int(s)) for s in shape) or "scalar"
    if axes:
        text += f" ({axes})"
    if dtype is not None:
        text += f" {dtype}"
    return text


# --------------------------------------------------------------------------- memory
def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_headroom() -> int | None:
    """Memory the cgroup (v2) still allows this process, if it is limited."""
    try:
        with open("/sys/fs/cgroup/memory.max") as fh:
            limit = fh.read().strip()
        if limit == "max":
            return None
        with open("/sys/fs/cgroup/memory.current") as fh:
            used = int(fh.read().strip())
        return max(0, int(limit) - used)
    except (OSError, ValueError):
        return None


def _address_space_headroom() -> int | None:
    """What ``RLIMIT_AS`` leaves beyond the address space this process maps now."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, ValueError, OSError):
        return None
    if soft == resource.RLIM_INFINITY or soft < 0:
        return None
    try:
        with open("/proc/self/statm") as fh:
            mapped = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        mapped = 0
    return max(0, soft - mapped)


def available_memory() -> int:
    """Bytes this process can allocate now: the available RAM (``psutil`` when installed,
    else ``/proc/meminfo``), capped by the cgroup and ``RLIMIT_AS`` headroom. 4 GiB when
    the system does not say."""
    avail = None
    try:
        import psutil

        avail = int(psutil.virtual_memory().available)
    except Exception:   # not installed, or no /proc
        avail = _meminfo_available()
    if avail is None:
        avail = 4 * 1024**3
    for cap in (_cgroup_headroom(), _address_space_headroom()):
        if cap is not None:
            avail = min(avail, cap)
    return avail


def parse_memory(value) -> tuple[str, float]:
    """Read a ``max_memory`` value: ``("bytes", n)`` or ``("fraction", f)``.

    A number in (0, 1] or ``"25%"`` is a fraction of the available memory; a number above
    1 is bytes; a string with a unit is a size (``"500MB"``, ``"4GiB"``; k/M/G/T are powers
    of 1000, KiB/MiB/GiB/TiB of 1024). Raises ValueError otherwise.
    """
    if isinstance(value, bool):
        raise ValueError(f"expected a size such as 4GiB or a fraction such as 0.5, not {value!r}")
    if isinstance(value, (int, float)):
        v = float(value)
        if not v > 0 or v != v or v == float("inf"):
            raise ValueError(f"must be > 0; got {value!r}")
        return ("fraction", v) if v <= 1 else ("bytes", v)
    text = str(value).strip()
    if text.endswith("%"):
        try:
            f = float(text[:-1]) / 100
        except ValueError:
            raise ValueError(f"{value!r} is not a percentage") from None
        if not 0 < f <= 1:
            raise ValueError(f"a percentage in (0, 100] expected; got {value!r}")
        return "fraction", f
    m = _SIZE.match(text)
    if not m or m.group(2).lower() not in _UNITS:
        raise ValueError(f"{value!r} is not a size (e.g. 4GiB, 500MB) or a fraction (e.g. 0.5)")
    num, unit = float(m.group(1)), m.group(2).lower()
    if not num > 0:
        raise ValueError(f"must be > 0; got {value!r}")
    if unit == "" and num <= 1:
        return "fraction", num
    return "bytes", num * _UNITS[unit]


class Budget:
    """A memory budget in bytes and how it was set (for messages).

    Parameters
    ----------
    max_memory : str, float or None
        :func:`parse_memory`'s forms; ``None`` is :data:`DEFAULT_FRACTION` of the
        available memory.
    """

    def __init__(self, max_memory=None):
        kind, v = parse_memory(DEFAULT_FRACTION if max_memory is None else max_memory)
        self.given = max_memory
        if kind == "fraction":
            avail = available_memory()
            self.bytes = int(v * avail)
            self.origin = (f"{v:g} of the {format_bytes(avail)} available" if max_memory is not None
                           else f"the default {v:g} of the {format_bytes(avail)} available")
        else:
            self.bytes = int(v)
            self.origin = f"set by {opt('max_memory')}"

    def describe(self) -> str:
        """``"the memory budget of 11.2 GiB (the default 0.5 of the 22.4 GiB available)"``."""
        return f"the memory budget of {format_bytes(self.bytes)} ({self.origin})"

    def __repr__(self) -> str:
        return f"Budget({format_bytes(self.bytes)}, {self.origin})"


def memory_budget(max_memory=None) -> Budget:
    """The :class:`Budget` for ``max_memory`` (an existing Budget is returned as it is)."""
    if isinstance(max_memory, Budget):
        return max_memory
    try:
        return Budget(max_memory)
    except ValueError as exc:
        raise InputError(f"{opt('max_memory')}: {exc}") from None


# --------------------------------------------------------------------------- checks
def _prod(shape) -> int:
    n = 1
    for s in shape:
        n *= int(s)
    return n


def check_declared(path, shape, itemsize: int, *, budget: Budget, file_size: int | None = None,
                   expansion: float | None = 1.0, stored: float | None = None,
                   axes: str | None = None, dtype=None, held: int | None = None,
                   what: str = "") -> None:
    """Refuse a declared array that the file cannot hold or the budget cannot take.

    Parameters
    ----------
    path : path-like
        The file, for the message.
    shape : tuple of int
        The shape the file declares (all of it).
    itemsize : int
        Bytes per element (samples counted in ``shape``).
    budget : Budget
        The memory budget.
    file_size : int, optional
        Bytes of pixel data the file can hold (its size); ``None`` skips check 1.
    expansion : float or None
        Largest decoded/stored ratio (1 for raw data, :data:`MAX_EXPANSION` per codec);
        ``None``: no bound known (check 1 skipped).
    stored : float, optional
        Bytes the declared data take in the file before decoding (default the array's
        bytes; less for packed 1-bit samples).
    held : int, optional
        Bytes held in memory at once when the data is used (one frame plus the stage's
        work arrays for lazy readers); default the whole array.
    what : str
        What ``held`` consists of, for the message (``"one frame with measure's work
        arrays"``).

    Raises
    ------
    InputError
        One line naming the file, the declared shape and the file size or the budget.
    """
    shape = tuple(int(s) for s in shape)
    declared = _prod(shape) * int(itemsize)
    stored = declared if stored is None else stored
    shown = describe_shape(shape, dtype, axes)
    if any(s < 0 for s in shape):
        raise InputError(f"{path}: declares a negative size {shown}; the header is damaged")
    if file_size is not None and expansion is not None and stored > file_size * expansion:
        hint = ("uncompressed" if expansion == 1 else f"compressed (at most {expansion:g}:1)")
        raise InputError(f"{path}: declares {shown} = {format_bytes(stored)} of pixel data, but the "
                         f"file holds {format_bytes(file_size)} ({hint}); the file is truncated or "
                         "its header is damaged")
    need = declared if held is None else int(held)
    if need > budget.bytes:
        extra = f" ({what})" if what else ""
        raise InputError(f"{path}: declares {shown}, which needs {format_bytes(need)}{extra}, over "
                         f"{budget.describe()}; pass {opt('max_memory', '')} to allow more, or "
                         "crop the movie")
