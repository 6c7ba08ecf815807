"""Deterministic mutation fuzzing of every reader of untrusted input (issue 22).

Movies, masks, tracks, scenes, configurations and cell tables arrive from microscopes,
collaborators and downloads; a damaged file must end in a correct result or in a one-line
:class:`~epitool.errors.InputError` (exit status 2 on the command line): no traceback, no
kill, no hang. This module is the mutation engine that the tests (``tests/test_fuzz.py``, a
fixed seeded subset) and the benchmark (``benchmarks/bench_fuzz.py``, hundreds of files per
reader, each in a child process with memory and time limits) share.

* :data:`READERS`: one :class:`Reader` per input format: a small valid *seed* input
  (:meth:`Reader.make_seed`), a format-aware mutator (TIFF tags, IFD links, strip offsets and
  counts, ImageJ/OME description strings, compression codes; PNG/npy headers; XML/TOML/CSV
  tokens: non-numeric and huge values, NaN, missing attributes, duplicate ids, entity
  expansion) and the library call a user's input goes through (:meth:`Reader.run`).
* :func:`make_case`: case ``i`` of a reader under ``seed`` -- the same bytes on every machine
  and in every run (``numpy.random.default_rng([seed, i])``), independent of how many cases
  are run.
* :func:`classify`: run one case in this process: ``("result", summary)`` or
  ``("error", message)``; anything else (another exception, a message of several lines)
  propagates as the failure it is.
* :func:`run_isolated`: run a function in a forked child under ``RLIMIT_AS`` and a time
  limit, so that a kill or a hang is counted, not suffered.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import InputError

__all__ = ["READERS", "Reader", "make_case", "classify", "run_isolated", "Outcome",
           "mutate_bytes", "mutate_tiff", "mutate_text", "tiff_entries"]

#: integers that break size arithmetic (0, 1, powers of two and their neighbours, the sign
#: bit, the issue-22 ImageLength)
INTERESTING_INTS = (0, 1, 2, 3, 4, 7, 8, 15, 16, 17, 31, 32, 64, 127, 128, 255, 256, 1000,
                    0x7FFF, 0x8000, 0xFFFF, 0x10000, 4980832, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF)
#: texts that break number parsing
INTERESTING_TEXT = ("0", "-1", "-0", "nan", "NaN", "inf", "-inf", "1e308", "1e999", "-1e308",
                    "99999999999999999999", "4980832", "abc", "", " ", "0x10", "3.5", "1,5",
                    "\u00b5", "1e-320", "2147483648", "-2147483649", "true", "[]", "{}")
#: TIFF tags whose values decide sizes and where data are (mutated most often)
STRUCTURAL_TAGS = (256, 257, 258, 259, 262, 270, 273, 277, 278, 279, 284, 322, 323, 324, 325, 339)
_TYPE_SIZE = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 6: 1, 7: 1, 8: 2, 9: 4, 10: 8, 11: 4, 12: 8, 16: 8,
              17: 8, 18: 8}


# --------------------------------------------------------------------------- byte mutations
def mutate_bytes(data: bytes, rng: np.random.Generator, region: tuple[int, int] | None = None) -> bytes:
    """One random byte-level mutation of ``data`` (within ``region`` = (start, stop) if
    given): bit flips, interesting bytes, a random run, a deleted or duplicated block, or a
    truncation."""
    b = bytearray(data)
    if not b:
        return bytes(rng.integers(0, 256, 8, dtype=np.uint8))
    lo, hi = region if region is not None else (0, len(b))
    lo, hi = max(0, min(lo, len(b) - 1)), max(1, min(hi, len(b)))
    if hi <= lo:
        lo, hi = 0, len(b)
    op = int(rng.integers(0, 7))
    pos = int(rng.integers(lo, hi))
    if op == 0:                       # flip 1-8 bits
        for _ in range(int(rng.integers(1, 9))):
            p = int(rng.integers(lo, hi))
            b[p] ^= 1 << int(rng.integers(0, 8))
    elif op == 1:                     # interesting bytes
        for _ in range(int(rng.integers(1, 5))):
            b[int(rng.integers(lo, hi))] = int(rng.choice([0x00, 0x01, 0x7F, 0x80, 0xFF, 0xFE]))
    elif op == 2:                     # a random run
        n = int(rng.integers(1, 17))
        b[pos:pos + n] = bytes(rng.integers(0, 256, n, dtype=np.uint8))
    elif op == 3:                     # delete a block
        del b[pos:pos + int(rng.integers(1, 65))]
    elif op == 4:                     # duplicate a block
        n = int(rng.integers(1, 65))
        b[pos:pos] = b[pos:pos + n]
    elif op == 5:                     # truncate
        del b[int(rng.integers(0, len(b))):]
    else:                             # a 32-bit interesting integer, either byte order
        v = int(rng.choice(INTERESTING_INTS))
        b[pos:pos + 4] = struct.pack("<I" if rng.random() < 0.5 else ">I", v)
    return bytes(b)


# --------------------------------------------------------------------------- TIFF
@dataclass(frozen=True)
class TiffEntry:
    """One IFD entry of a classic TIFF: where its fields are in the file."""

    ifd: int
    tag: int
    type: int
    count: int
    entry_pos: int       # offset of the 12-byte entry
    value_pos: int       # offset of the value (inline or pointed to)
    value_size: int


def tiff_entries(data: bytes, max_ifds: int = 64) -> tuple[str, list[TiffEntry], list[int]]:
    """The byte order, the IFD entries and the positions of the next-IFD pointers of a
    classic (not Big) TIFF; empty lists when the header is not TIFF."""
    if len(data) < 8 or data[:2] not in (b"II", b"MM"):
        return "<", [], []
    bo = "<" if data[:2] == b"II" else ">"
    if struct.unpack(bo + "H", data[2:4])[0] != 42:
        return bo, [], []
    entries, links = [], []
    off = struct.unpack(bo + "I", data[4:8])[0]
    seen = set()
    for k in range(max_ifds):
        if off == 0 or off in seen or off + 2 > len(data):
            break
        seen.add(off)
        n = struct.unpack(bo + "H", data[off:off + 2])[0]
        if off + 2 + 12 * n + 4 > len(data):
            break
        for j in range(n):
            e = off + 2 + 12 * j
            tag, typ, count = struct.unpack(bo + "HHI", data[e:e + 8])
            size = _TYPE_SIZE.get(typ, 1) * count
            vpos = e + 8 if size <= 4 else struct.unpack(bo + "I", data[e + 8:e + 12])[0]
            entries.append(TiffEntry(k, tag, typ, count, e, vpos, size))
        links.append(off + 2 + 12 * n)
        off = struct.unpack(bo + "I", data[off + 2 + 12 * n:off + 6 + 12 * n])[0]
    return bo, entries, links


def _description_mutation(text: bytes, rng) -> bytes:
    """Mutate an ImageJ or OME description in place (same length, so offsets stay):
    a ``key=value`` or ``Key="value"`` gets an interesting value, or loses its key."""
    s = text.decode("latin-1")
    found = list(re.finditer(r'(\w+)=("?)([^\n"\x00]*)', s))
    if not found:
        return mutate_bytes(text, rng)
    m = found[int(rng.integers(0, len(found)))]
    a, z = m.span(3)
    if rng.random() < 0.15:           # overwrite the key too: the key is missing
        a = m.start(1)
    new = str(rng.choice(INTERESTING_TEXT))
    new = new[:max(0, len(s) - a - 1)]          # keep the closing NUL
    if len(new) < z - a:
        new = new + " " * (z - a - len(new))
    out = s[:a] + new + s[a + len(new):]
    return out[:len(s)].encode("latin-1", "replace")


def mutate_tiff(data: bytes, rng: np.random.Generator) -> bytes:
    """One TIFF-aware mutation: a tag's value (mostly the structural ones: sizes, bits,
    compression, strip offsets and counts, samples), its count or type, the ImageJ/OME
    description string, an IFD link (to nothing, itself or anywhere), the header, or bytes
    of the header/IFD region."""
    bo, entries, links = tiff_entries(data)
    b = bytearray(data)
    if not entries:
        return mutate_bytes(data, rng)
    op = int(rng.choice(8, p=[0.34, 0.08, 0.05, 0.2, 0.07, 0.05, 0.16, 0.05]))
    structural = [e for e in entries if e.tag in STRUCTURAL_TAGS and e.tag != 270]
    pick = (structural if structural and rng.random() < 0.85 else entries)
    e = pick[int(rng.integers(0, len(pick)))]
    if op == 0:                        # a tag's value
        width = _TYPE_SIZE.get(e.type, 4)
        fmt = {1: "B", 2: "B", 3: "H", 4: "I", 6: "b", 7: "B", 8: "h", 9: "i"}.get(e.type, "I")
        v = int(rng.choice(INTERESTING_INTS)) if rng.random() < 0.7 else int(rng.integers(0, 2**31))
        if e.tag == 259 and rng.random() < 0.6:   # compression codes, valid and not
            v = int(rng.choice([1, 2, 5, 7, 8, 32773, 32946, 34712, 34887, 50000, 50001, 65535]))
        v &= (1 << (8 * min(width, 4))) - 1
        if fmt in "bhi" and v >= 1 << (8 * min(width, 4) - 1):
            v -= 1 << (8 * min(width, 4))
        n = max(1, min(e.count, 16)) if rng.random() < 0.3 else 1
        for k in range(n):
            p = e.value_pos + k * width
            if 0 <= p and p + width <= len(b) and width in (1, 2, 4):
                b[p:p + width] = struct.pack(bo + fmt, v)
    elif op == 1:                      # the count
        b[e.entry_pos + 4:e.entry_pos + 8] = struct.pack(bo + "I", int(rng.choice(INTERESTING_INTS)))
    elif op == 2:                      # the type
        b[e.entry_pos + 2:e.entry_pos + 4] = struct.pack(bo + "H", int(rng.integers(0, 20)))
    elif op == 3:                      # the ImageJ / OME description
        desc = [d for d in entries if d.tag == 270]
        if desc:
            d = desc[int(rng.integers(0, len(desc)))]
            a, z = d.value_pos, d.value_pos + d.value_size
            if 0 <= a < z <= len(b):
                b[a:z] = _description_mutation(bytes(b[a:z]), rng)
        else:
            return mutate_bytes(data, rng)
    elif op == 4:                      # an IFD link
        if links:
            p = links[int(rng.integers(0, len(links)))]
            first = struct.unpack(bo + "I", data[4:8])[0]
            target = int(rng.choice([0, first, p - 2, len(data) + 100, 0xFFFFFFFF, 8]))
            b[p:p + 4] = struct.pack(bo + "I", target)
    elif op == 5:                      # the header
        return mutate_bytes(data, rng, (0, 8))
    elif op == 6:                      # bytes of the header and IFD region
        ends = [x.entry_pos + 12 for x in entries]
        return mutate_bytes(data, rng, (0, max(ends)))
    else:                              # anywhere (pixel data too) or truncation
        return mutate_bytes(data, rng)
    return bytes(b)


# --------------------------------------------------------------------------- text
_NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?(?![\w.])")
_ATTR = re.compile(r'\s[A-Za-z_][\w.:-]*="[^"]*"')

#: nested entity expansion ("billion laughs"); the XML parser must refuse it
ENTITY_BOMB = ('<?xml version="1.0"?>\n<!DOCTYPE TrackMate [\n <!ENTITY a "aaaaaaaaaa">\n'
               + "".join(f' <!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">\n'
                         for i in range(8))
               + "]>\n")


def mutate_text(text: str, rng: np.random.Generator, xml: bool = False) -> str:
    """One token-level mutation of a text input (XML, TOML, CSV): a number becomes an
    interesting text (NaN, inf, huge, negative, not a number), an attribute disappears or
    is duplicated, a line is deleted, duplicated or swapped, an entity bomb is prepended
    (XML), the text is truncated, or bytes are mutated."""
    op = int(rng.choice(8, p=[0.35, 0.12, 0.12, 0.1, 0.08, 0.08, 0.05, 0.1]))
    if op == 0:
        nums = list(_NUMBER.finditer(text))
        if nums:
            m = nums[int(rng.integers(0, len(nums)))]
            new = str(rng.choice(INTERESTING_TEXT)) if rng.random() < 0.8 else str(
                int(m.group(0).split(".")[0].lstrip("-") or 0) * int(rng.choice([-1, 10**6, 10**18])))
            return text[:m.start()] + new + text[m.end():]
    if op == 1 and xml:
        attrs = list(_ATTR.finditer(text))
        if attrs:
            m = attrs[int(rng.integers(0, len(attrs)))]
            return text[:m.start()] + text[m.end():]
    lines = text.split("\n")
    if op in (1, 2) and len(lines) > 1:
        i = int(rng.integers(0, len(lines)))
        del lines[i]
        return "\n".join(lines)
    if op == 3 and len(lines) > 1:
        i = int(rng.integers(0, len(lines)))
        lines.insert(i, lines[i])
        return "\n".join(lines)
    if op == 4 and len(lines) > 2:
        i, j = (int(v) for v in rng.choice(len(lines), 2, replace=False))
        lines[i], lines[j] = lines[j], lines[i]
        return "\n".join(lines)
    if op == 5 and xml:
        body = text.split("?>", 1)[-1] if text.startswith("<?xml") else text
        ref = "&" + chr(97 + 8) + ";"
        body = body.replace('spatialunits="', f'spatialunits="{ref}', 1) if "spatialunits" in body else body
        return ENTITY_BOMB + body
    if op == 6:
        return text[:int(rng.integers(0, max(1, len(text))))]
    return mutate_bytes(text.encode("utf-8"), rng).decode("utf-8", "replace")


# --------------------------------------------------------------------------- seeds
def _seed_labels(n_frames=3, shape=(48, 48), n_cells=12, seed=0) -> np.ndarray:
    from .synthetic import voronoi_tissue

    return np.stack([voronoi_tissue(shape, n_cells, seed=seed + t) for t in range(n_frames)])


def _seed_tiff_labels(folder: Path) -> Path:
    from .io import write_tiff

    p = folder / "masks.tif"
    write_tiff(p, _seed_labels(), kind="labels", pixel_size=0.5, frame_interval=2.0)
    return p


def _seed_tiff_ome(folder: Path) -> Path:
    import tifffile

    from .synthetic import membrane_image

    lab = _seed_labels(2, (40, 40), 10)
    img = np.stack([np.stack([membrane_image(f) * 1000, f * 50.0]) for f in lab]).astype(np.uint16)
    p = folder / "movie.ome.tif"
    tifffile.imwrite(p, img, ome=True, compression="zlib",
                     metadata={"axes": "TCYX", "PhysicalSizeX": 0.65, "PhysicalSizeXUnit": "µm",
                               "TimeIncrement": 120.0, "TimeIncrementUnit": "s"})
    return p


def _seed_mask_folder(suffix: str) -> Callable[[Path], Path]:
    def make(folder: Path) -> Path:
        import tifffile

        d = folder / f"masks_{suffix}"
        d.mkdir()
        for t, f in enumerate(_seed_labels()):
            name = d / f"mask_{t:03d}.{suffix}"
            if suffix == "png":
                import cv2

                cv2.imwrite(str(name), f.astype(np.uint16))
            elif suffix == "tif":
                tifffile.imwrite(name, f.astype(np.uint16))
            else:
                np.save(name, f.astype(np.int32))
        return d
    return make


def _seed_cellpose(folder: Path) -> Path:
    d = folder / "cellpose"
    d.mkdir()
    for t, f in enumerate(_seed_labels(2)):
        np.save(d / f"img_{t:02d}_seg.npy",
                {"masks": f.astype(np.uint16), "outlines": np.zeros_like(f, np.uint16),
                 "filename": f"img_{t:02d}.tif", "diameter": 12.0}, allow_pickle=True)
    return d


def trackmate_xml(n_tracks: int = 4, n_frames: int = 5, seed: int = 0) -> str:
    """A small valid TrackMate XML (``File > Save`` layout): straight tracks, one division."""
    rng = np.random.default_rng(seed)
    spots, tracks, sid = [], [], 0
    for k in range(n_tracks):
        y0, x0 = rng.uniform(10, 90, 2)
        ids = []
        for t in range(n_frames):
            spots.append((t, sid, y0 + 0.7 * t, x0 - 0.4 * t))
            ids.append(sid)
            sid += 1
        edges = list(zip(ids[:-1], ids[1:]))
        if k == 0:                       # a division at the last frame
            spots.append((n_frames - 1, sid, y0 + 5, x0 + 5))
            edges.append((ids[-2], sid))
            sid += 1
        tracks.append((k, edges))
    by_frame: dict[int, list] = {}
    for t, i, y, x in spots:
        by_frame.setdefault(t, []).append(
            f'      <Spot ID="{i}" name="ID{i}" FRAME="{t}" POSITION_X="{x:.3f}" POSITION_Y="{y:.3f}" '
            f'POSITION_Z="0.0" POSITION_T="{2.0 * t:.1f}" RADIUS="3.0" AREA="28.3" QUALITY="1.0" />')
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<TrackMate version="7.11.1">',
             '  <Model spatialunits="micron" timeunits="min">',
             f'    <AllSpots nspots="{len(spots)}">']
    for t in sorted(by_frame):
        lines += [f'    <SpotsInFrame frame="{t}">', *by_frame[t], "    </SpotsInFrame>"]
    lines += ["    </AllSpots>", "    <AllTracks>"]
    for k, edges in tracks:
        lines.append(f'      <Track name="Track_{k}" TRACK_ID="{k}" TRACK_INDEX="{k}">')
        lines += [f'        <Edge SPOT_SOURCE_ID="{a}" SPOT_TARGET_ID="{b}" LINK_COST="1.0" />'
                  for a, b in edges]
        lines.append("      </Track>")
    lines += ["    </AllTracks>", "    <FilteredTracks>"]
    lines += [f'      <TrackID TRACK_ID="{k}" />' for k, _ in tracks]
    lines += ["    </FilteredTracks>", "  </Model>", "  <Settings>",
              '    <ImageData filename="movie.tif" width="100" height="100" nslices="1" '
              f'nframes="{n_frames}" pixelwidth="0.5" pixelheight="0.5" voxeldepth="1.0" '
              'timeinterval="2.0" />', "  </Settings>", "</TrackMate>", ""]
    return "\n".join(lines)


def _seed_trackmate(folder: Path) -> Path:
    p = folder / "tracks.xml"
    p.write_text(trackmate_xml())
    return p


_SCENE = """[tissue]
cells = 16
density = 1.0
aspect = 1.0
initial = "voronoi"
noise = 0.0
lloyd = 2
seed = 3

[mechanics]
K = 1.2
Gamma = 0.38
A0 = 1.0
p0 = 3.9
zeta = 1.0

[topology]
t1_threshold = 0.04
t1_every = 1
check_every = 50

[run]
steps = 20
dt = 0.01
method = "euler"
seed = 1
guard = 1.0
threads = 1
substeps = 1

[record]
every = 10
chunk = 50
polygons = true
checkpoint = true

[effects.motility]
v0 = 0.125
Dr = 0.5
"""

_ANALYSIS = """[input]
kind = "labels"
pixel_size = 0.5
frame_interval = 2.0
max_memory = "2GiB"

[measure]
min_area = 4.0

[lisa]
permutations = 99
alpha = 0.05
seed = 1

[dynamics]
max_disp = 10.0

[oscillations]
skip = true
"""


def _seed_text(name: str, text: str) -> Callable[[Path], Path]:
    def make(folder: Path) -> Path:
        p = folder / name
        p.write_text(text)
        return p
    return make


def _seed_cells(suffix: str) -> Callable[[Path], Path]:
    def make(folder: Path) -> Path:
        from . import measure_cells
        from .io import read_movie

        movie = read_movie(_seed_tiff_labels(folder))
        cells = measure_cells(movie)
        p = folder / f"cells.{suffix}"
        if suffix == "csv":
            cells.to_csv(p, index=False)
        else:
            cells.to_parquet(p)
        return p
    return make


# --------------------------------------------------------------------------- running a case
def _touch_movie(movie) -> str:
    """Read every frame of every stack (the frames' validation runs on reading) and measure
    the labels: what ``epitool measure`` does with the input."""
    from . import measure_cells

    for st in ([movie.labels] if movie.labels is not None else []) + list(movie.images.values()):
        for t in range(st.shape[0]):
            np.asarray(st[t])
    n = 0
    if movie.labels is not None:
        n = len(measure_cells(movie))
    return f"movie {movie.shape}, {len(movie.images)} channel(s), {n} cells"


def _run_movie(trust: bool = False, kind: str = "auto"):
    def run(path: Path, work: Path) -> str:
        from .io import read_movie

        return _touch_movie(read_movie(path, kind=kind, trust_pickle=trust))
    return run


def _run_trackmate(path: Path, work: Path) -> str:
    from .trackio import read_trackmate_xml

    df = read_trackmate_xml(path)
    return f"{len(df)} spots in {df['track_id'].nunique()} tracks"


def _run_scene(path: Path, work: Path) -> str:
    from epimodel.scene import Scene

    s = Scene.from_toml(path)
    return f"scene of {s.tissue.cells} cells, {s.run.steps} steps"


def _run_analysis(path: Path, work: Path) -> str:
    from .pipeline import AnalysisConfig, load_config

    cfg = AnalysisConfig.from_tables(load_config(path), where=str(path))
    return f"config, skipping {sorted(cfg.skip)}"


_MOVIES: dict = {}   # the seed movie of the cell tables, read once per work folder


def _run_cells(path: Path, work: Path) -> str:
    from .io import read_movie
    from .stages import read_cells_table

    key = str(work / "seed" / "masks.tif")
    if key not in _MOVIES:      # one Movie object: its label checksum is computed once
        _MOVIES[key] = read_movie(key)
    return f"{len(read_cells_table(path, _MOVIES[key]))} cells"


@dataclass(frozen=True)
class Reader:
    """One input format: its seed, its mutator and the library call it goes through.

    ``kind`` is ``"file"`` (the seed is one file, mutated whole) or ``"folder"`` (one file
    of the seed folder, chosen per case, is mutated). ``mutator`` is ``"tiff"``, ``"bytes"``,
    ``"text"`` or ``"xml"``; TIFF/PNG/npy files of a folder get the matching one.
    """

    name: str
    kind: str
    make_seed: Callable[[Path], Path]
    mutator: str
    run: Callable[[Path, Path], str]
    command: tuple = ()      # the CLI command that reads it: ("measure",), ("dynamics",), ...


READERS: dict[str, Reader] = {r.name: r for r in (
    Reader("tiff_imagej_labels", "file", _seed_tiff_labels, "tiff", _run_movie(), ("measure",)),
    Reader("tiff_ome_images", "file", _seed_tiff_ome, "tiff", _run_movie(), ("measure",)),
    Reader("mask_folder_png", "folder", _seed_mask_folder("png"), "bytes", _run_movie(), ("measure",)),
    Reader("mask_folder_tiff", "folder", _seed_mask_folder("tif"), "tiff", _run_movie(), ("measure",)),
    Reader("mask_folder_npy", "folder", _seed_mask_folder("npy"), "bytes", _run_movie(), ("measure",)),
    Reader("cellpose_seg_npy", "folder", _seed_cellpose, "bytes", _run_movie(trust=True),
           ("measure", "--trust-pickle")),
    Reader("trackmate_xml", "file", _seed_trackmate, "xml", _run_trackmate, ("dynamics",)),
    Reader("scene_toml", "file", _seed_text("scene.toml", _SCENE), "text", _run_scene, ()),
    Reader("analysis_toml", "file", _seed_text("analysis.toml", _ANALYSIS), "text", _run_analysis, ()),
    Reader("cells_csv", "file", _seed_cells("csv"), "text", _run_cells, ()),
    Reader("cells_parquet", "file", _seed_cells("parquet"), "bytes", _run_cells, ()),
)}


def make_seed(reader: Reader, work: Path) -> Path:
    """Write ``reader``'s valid seed under ``work/seed`` (once) and return its path."""
    seed_dir = work / "seed"
    seed_dir.mkdir(parents=True, exist_ok=True)
    marker = seed_dir / f".{reader.name}"
    if marker.is_file():
        return seed_dir / marker.read_text()
    p = reader.make_seed(seed_dir)
    marker.write_text(p.name)
    return p


def _mutate_file(data: bytes, mutator: str, suffix: str, rng) -> bytes:
    if mutator == "tiff" or suffix in (".tif", ".tiff"):
        return mutate_tiff(data, rng) if rng.random() < 0.9 else mutate_bytes(data, rng)
    if mutator in ("text", "xml"):
        return mutate_text(data.decode("utf-8", "replace"), rng, xml=mutator == "xml").encode("utf-8")
    if suffix in (".npy", ".png", ".parquet") and rng.random() < 0.6:
        # headers decide sizes: mutate the first 128 bytes more often
        return mutate_bytes(data, rng, (0, 128))
    return mutate_bytes(data, rng)


def make_case(reader: Reader, index: int, work: Path, seed: int = 0) -> Path:
    """Write case ``index`` of ``reader`` (seeded by ``(seed, index)``) under ``work`` and
    return the path to give the reader. One to three mutations of the seed are stacked."""
    rng = np.random.default_rng([seed, index, sum(map(ord, reader.name))])
    src = make_seed(reader, work)
    dst = work / "cases" / reader.name / f"{index:05d}"
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    n_mut = int(rng.choice([1, 1, 1, 2, 3]))
    if reader.kind == "folder":
        target = dst / src.name
        shutil.copytree(src, target)
        files = sorted(p for p in target.iterdir() if p.is_file())
        f = files[int(rng.integers(0, len(files)))]
        data = f.read_bytes()
        for _ in range(n_mut):
            data = _mutate_file(data, reader.mutator, f.suffix.lower(), rng)
        f.write_bytes(data)
        return target
    target = dst / src.name
    data = src.read_bytes()
    for _ in range(n_mut):
        data = _mutate_file(data, reader.mutator, src.suffix.lower(), rng)
    target.write_bytes(data)
    return target


def classify(reader: Reader, path: Path, work: Path) -> tuple[str, str]:
    """Run one case in this process: ``("result", summary)`` or ``("error", message)`` for
    a one-line :class:`InputError`. Any other exception propagates; an InputError whose
    message spans lines is re-raised as an AssertionError (a one-line error was promised)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")    # warnings are one line each on the CLI
        try:
            return "result", reader.run(path, work)
        except InputError as exc:
            msg = str(exc)
            if "\n" in msg.strip() or not msg.strip():
                raise AssertionError(f"{reader.name}: an InputError of {msg.count(chr(10)) + 1} "
                                     f"lines: {msg[:300]!r}") from None
            return "error", msg


# --------------------------------------------------------------------------- isolation
@dataclass(frozen=True)
class Outcome:
    """What a case in a child process ended in: ``status`` one of ``result``, ``error``
    (a one-line InputError), ``traceback`` (any other exception), ``killed`` (a signal),
    ``timeout``; ``message``; wall ``seconds``; ``peak_mb`` (the child's peak resident
    memory above what it shared with the parent at fork; None when killed)."""

    status: str
    message: str
    seconds: float
    peak_mb: float | None


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def run_isolated(fn: Callable[[], tuple[str, str]], timeout: float = 30.0,
                 memory: int = 2 * 1024**3) -> Outcome:
    """Run ``fn() -> (status, message)`` in a forked child with ``RLIMIT_AS`` = the address
    space mapped now + ``memory`` bytes and a wall-time limit of ``timeout`` s.

    An exception in ``fn`` is a ``traceback``; a child that dies of a signal is
    ``killed``; one still running after ``timeout`` is killed and counted as ``timeout``.
    Linux only (``fork``, ``/proc``).
    """
    import resource

    r, w = os.pipe()
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:                                     # the child
        os.close(r)
        code = 0
        try:
            try:
                with open("/proc/self/clear_refs", "w") as fh:
                    fh.write("5")                   # reset the peak RSS to the current RSS
            except OSError:
                pass
            start_kb = _status_kb("VmRSS")
            vm = _status_kb("VmSize") * 1024
            resource.setrlimit(resource.RLIMIT_AS, (vm + memory, vm + memory))
            try:
                status, message = fn()
            except BaseException as exc:        # the failure the fuzzing looks for
                status, message = "traceback", f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
            peak = (_status_kb("VmHWM") - start_kb) / 1024
            payload = json.dumps({"status": status, "message": message[:500], "peak_mb": peak})
        except BaseException as exc:                # even reporting failed
            payload = json.dumps({"status": "traceback", "message": repr(exc)[:300], "peak_mb": None})
            code = 1
        try:
            os.write(w, payload.encode())
        finally:
            os._exit(code)
    os.close(w)
    chunks, deadline = [], t0 + timeout
    import select

    status = None
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            os.kill(pid, signal.SIGKILL)
            status = "timeout"
            break
        ready, _, _ = select.select([r], [], [], min(left, 0.5))
        if ready:
            chunk = os.read(r, 65536)
            if not chunk:
                break
            chunks.append(chunk)
    os.close(r)
    _, wstatus, usage = os.wait4(pid, 0)
    seconds = time.perf_counter() - t0
    if status == "timeout":
        return Outcome("timeout", f"no answer after {timeout:g} s", seconds, None)
    if os.WIFSIGNALED(wstatus):
        return Outcome("killed", f"signal {os.WTERMSIG(wstatus)}", seconds, usage.ru_maxrss / 1024)
    try:
        d = json.loads(b"".join(chunks).decode())
    except ValueError:
        return Outcome("traceback", "the child reported nothing", seconds, None)
    return Outcome(d["status"], d["message"], seconds, d.get("peak_mb"))
