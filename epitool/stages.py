"""The pipeline's stages as typed library functions.

Per stage:

- ``<Stage>Settings``: a frozen dataclass holding every option with its one default and its
  help text. The command line (``epitool <stage> --option``), the ``[stage]`` tables of an
  analysis TOML and ``epitool analyze --set stage.option=value`` are generated from it
  (:mod:`epitool.settings`).
- ``run_<stage>(movie, ..., settings) -> <Stage>Result``: arrays and tables in, a frozen
  result out; no file I/O, no printing.
- ``write_<stage>(result, folder, ...)``: the only place a stage touches files (tables,
  figures, TIFF overlays); ``read_<stage>(folder)`` reads the tables back (cached stages of
  ``epitool analyze``).

Decisions made here, once (each was in a subcommand before):

- LISA value: ``mean_actin`` when an ``actin`` channel exists, else ``mean_inv_area``, else
  the first channel's mean, else ``inv_area`` (1/A from the masks, the paper's actin proxy
  for simulations) -- :func:`default_value`.
- Oscillation signal: the ``actin`` channel, else ``inv_area``, else the only channel, else
  ``inv_area`` from the masks -- :func:`default_signal`.
- Dynamics: the overlap length ``a`` defaults to 0.3 x the mean cell spacing ``l`` (the
  square root of the area per cell from :func:`epitool.dynamics.structure_factor`); ``k``
  to the peak of S(k); a periodic movie (a rendered simulation) unwraps tracks in its box
  ``(Y, X) x pixel size``; the velocity grid covers that box or the field of view.
- Oscillations exclude the cone of influence from the per-tile summaries by default
  (``exclude_coi = True``), so that edge effects of long periods do not pass for
  oscillations (the paper's Methods: "cone of influence excluded").
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd

from . import columns as C
from .contacts import DEFAULT_GAP
from .errors import InputError, opt
from .settings import SettingsError, option, settings_dataclass

__all__ = [
    "ReadSettings", "SegmentSettings", "MeasureSettings", "LisaSettings", "TrackSettings",
    "DynamicsSettings", "OscillationSettings", "SegmentResult", "MeasureResult", "LisaResult",
    "TrackResult", "DynamicsResult", "OscillationResult", "read_input", "run_segment",
    "run_measure", "run_lisa", "run_track", "run_dynamics", "run_oscillations", "write_segment",
    "write_measure", "write_lisa", "write_track", "write_dynamics", "write_oscillations",
    "read_measure", "read_lisa", "read_dynamics", "read_oscillations", "read_segment",
    "default_value", "default_signal", "STAGE_SETTINGS", "StageWarning",
]


def _periods(text: str):
    """``START:STOP:COUNT`` -> the string itself after checking it (time units)."""
    parts = str(text).split(":")
    if len(parts) != 3:
        raise ValueError("expected START:STOP:COUNT, e.g. 2:30:200")
    float(parts[0]), float(parts[1]), int(parts[2])
    return str(text)


def _channel_names(text: str):
    return tuple(s.strip() for s in str(text).split(",") if s.strip())


def _box(text: str):
    vals = tuple(float(v) for v in str(text).split(","))
    if len(vals) != 2:
        raise ValueError("expected LY,LX")
    return vals


class _MemorySize:
    """Annotation of ``ReadSettings.max_memory``: a size such as ``"4GiB"`` or a fraction
    of the available memory (checked by the class; the name is what the option lists show)."""


_MemorySize.__name__ = "size (4GiB) or fraction (0.5)"


def _memory_text(text: str):
    """Command-line ``--max-memory``: a size or a fraction, checked by
    :func:`epitool.limits.parse_memory`."""
    from .limits import parse_memory

    parse_memory(str(text))
    return str(text).strip()


# =========================================================================== settings
@settings_dataclass
class ReadSettings:
    """How the input movie is read (``epitool.read_movie``'s options)."""

    kind: str = option("auto", "what INPUT (file or folder) holds: auto (from the content: label "
                       "masks are integer and piecewise constant; an image named *mask*/*label*/"
                       "*seg* is refused), labels or images",
                       choices=("auto", "labels", "images"))
    axes: Optional[str] = option(None, "axes of the TIFF, e.g. TYX, TCYX, TZCYX (default: from metadata)")
    pixel_size: Optional[float] = option(None, "pixel size in µm (default: from ImageJ/OME metadata, "
                                         "else unknown)", minimum=0, exclusive_minimum=True, metavar="UM")
    frame_interval: Optional[float] = option(None, "time between frames in minutes (default: from "
                                             "metadata, else unknown)", minimum=0,
                                             exclusive_minimum=True, metavar="MIN")
    images: Optional[str] = option(None, "intensity images paired with the masks (file or folder)",
                                   metavar="PATH")
    channel_names: Optional[tuple[str, ...]] = option(
        None, "names of the intensity channels, comma separated", metavar="A,B",
        parse=_channel_names, nargs=None)
    z_project: Optional[str] = option(None, "project a Z stack (TZYX/TZCYX) to 2-D by its maximum or mean",
                                      choices=("max", "mean"))
    trust_pickle: bool = option(False, "allow loading Cellpose *_seg.npy files (pickles: only from "
                                "trusted sources)")
    max_memory: Optional[_MemorySize] = option(
        None, "memory budget for reading: a size (4GiB, 500MB) or a fraction of the available "
        "memory (0.25); what a file declares is checked against it and against the file's size "
        "before anything is allocated (default 0.5 of the available memory)", metavar="SIZE",
        parse=_memory_text, key=False)

    def __post_init__(self):
        if self.channel_names is not None and not self.channel_names:
            raise SettingsError("channel_names", "is empty")
        if self.max_memory is not None:
            from .limits import parse_memory

            v = self.max_memory
            if isinstance(v, bool) or not isinstance(v, (str, int, float)):
                raise SettingsError("max_memory", f"must be a size (e.g. 4GiB) or a fraction "
                                    f"(e.g. 0.5); got {v!r}")
            try:
                parse_memory(v)
            except ValueError as exc:
                raise SettingsError("max_memory", str(exc)) from None
            object.__setattr__(self, "max_memory", v.strip() if isinstance(v, str) else float(v))

    def open(self, path):
        """Open ``path`` as a :class:`~epitool.Movie` with these settings
        (:func:`read_input`; a method, so Dask workers given the settings need no import of
        this module to reopen the input)."""
        from .io import read_movie

        return read_movie(path, kind=self.kind, axes=self.axes, pixel_size=self.pixel_size,
                          frame_interval=self.frame_interval, images=self.images,
                          channel_names=list(self.channel_names) if self.channel_names else None,
                          trust_pickle=self.trust_pickle, z_project=self.z_project,
                          max_memory=self.max_memory)


class _FloatOrAuto:
    """Annotation of ``SegmentSettings.cell_diameter``: a number > 0 or ``"auto"``
    (checked by the class; the name is what the option lists show)."""


_FloatOrAuto.__name__ = "float or 'auto'"


def _diameter(text: str):
    """Command-line ``--cell-diameter``: ``auto`` or a number."""
    t = str(text).strip()
    return "auto" if t.lower() == "auto" else float(t)


@settings_dataclass
class SegmentSettings:
    """Label masks from membrane images (:func:`epitool.segment`)."""

    cell_diameter: Optional[_FloatOrAuto] = option(
        None, "median equivalent-circle diameter of the cells (µm; px when the pixel size is "
        "unknown; 0.75-1.33 x the true value give the same cells) or 'auto' to estimate it "
        "from the image; required except for --method skeleton", minimum=0,
        exclusive_minimum=True, metavar="D|auto", parse=_diameter)
    channel: Optional[str] = option(None, "channel to segment (default: membrane, or the only one)")
    method: str = option("watershed", "built-in watershed, 'skeleton' for binary 1-px membrane "
                         "skeletons (enclosed regions are cells; detected too) or Cellpose "
                         '(optional extra: pip install "epitool[cellpose]")',
                         choices=("watershed", "skeleton", "cellpose"))
    boundary: str = option("bright", "cell outlines are bright lines (membrane) or dark gaps",
                           choices=("bright", "dark"))
    foreground: str = option("all", "'all' for confluent tissue, 'otsu' to leave dark background "
                             "unlabelled", choices=("all", "otsu"))
    min_area: Optional[float] = option(None, "smallest cell kept (µm²; default 10% of a disk of the "
                                       "cell diameter)", minimum=0, metavar="AREA")

    def __post_init__(self):
        d = self.cell_diameter
        if isinstance(d, str):
            if d.strip().lower() != "auto":
                raise SettingsError("cell_diameter", f"must be a number > 0 or 'auto'; got {d!r}")
            object.__setattr__(self, "cell_diameter", "auto")
        elif d is not None:
            try:   # an integer beyond float range (fuzzing: 2**64) overflows here
                v = float(d) if isinstance(d, (int, float)) and not isinstance(d, bool) else None
            except OverflowError:
                v = None
            if v is None or not math.isfinite(v) or v <= 0:
                raise SettingsError("cell_diameter", f"must be a number > 0 or 'auto'; got {d!r}")
            object.__setattr__(self, "cell_diameter", v)


@settings_dataclass
class MeasureSettings:
    """The cell table (:func:`epitool.measure_cells`)."""

    min_area: Optional[float] = option(None, "drop cells smaller than AREA (µm², or px² when the "
                                       "pixel size is unknown)", minimum=0, metavar="AREA")
    gap: int = option(DEFAULT_GAP, "background gap (px) still counted as contact for n_neighbors",
                      minimum=0, metavar="PX")


@settings_dataclass
class LisaSettings:
    """Contacts, global and local Moran's I, correlogram, cluster maps (:mod:`epitool.spatial`)."""

    value: Optional[str] = option(None, "per-cell value: a cell-table column (e.g. mean_actin, area, "
                                  "shape_index), a channel name (actin -> mean_actin), or inv_area "
                                  "(1/area); default mean_actin, else the first channel's mean, "
                                  "else inv_area", metavar="COLUMN")
    permutations: int = option(999, "conditional permutations per cell (0 = normal approximation)",
                               minimum=0, metavar="N")
    seed: int = option(0, "random seed of the permutations")
    alpha: float = option(0.05, "significance level", minimum=0, exclusive_minimum=True, maximum=1)
    rule: str = option("folded", "permutation p rule: folded pseudo p as esda/spdep (flags ~2 alpha "
                       "under the null) or two-sided", choices=("folded", "two-sided"))
    fdr: bool = option(False, "Benjamini-Hochberg correction per frame")
    gap: int = option(DEFAULT_GAP, "background gap (px) still counted as contact", minimum=0, metavar="PX")
    min_area: Optional[float] = option(None, "drop cells smaller than AREA (µm², or px² when the "
                                       "pixel size is unknown) before the analysis", minimum=0,
                                       metavar="AREA")
    max_order: int = option(6, "largest neighbour order of the correlogram", minimum=1, metavar="K")
    correlogram_permutations: int = option(199, "permutations per order of the correlogram",
                                           minimum=0, metavar="N")
    maps: bool = option(True, "draw PNG cluster maps")
    map_frames: int = option(12, "draw PNG cluster maps for at most N evenly spaced frames (0 = every "
                             "frame); cluster_codes.tif always has every frame", minimum=0, metavar="N")


@settings_dataclass
class TrackSettings:
    """Overlap tracking with divisions (:func:`epitool.track_cells`)."""

    min_iou: float = option(0.3, "link only overlaps with IoU above this (TrackMate's default)",
                            minimum=0, maximum=1)
    mode: str = option("greedy", "greedy: TrackMate's best-source rule; global: one-to-one "
                       "assignment per frame pair (divisions still found)", choices=("greedy", "global"))
    max_gap: int = option(0, "close gaps of up to FRAMES missing frames", minimum=0, metavar="FRAMES")
    min_area: Optional[float] = option(None, "ignore labels smaller than AREA (µm², or px² when the "
                                       "pixel size is unknown)", minimum=0, metavar="AREA")
    movie: bool = option(True, "write the tracked-label movie (labels replaced by track ids)")
    trackmate_xml: bool = option(False, "also write tracks.xml: the tracks as a TrackMate file "
                                 "(Fiji: File > Load a TrackMate file; divisions are splits)")


_TRACKING_FIELDS = ("min_iou", "mode", "max_gap", "min_area")


@settings_dataclass
class DynamicsSettings:
    """Tracking (when the input is a movie) and glassy dynamics (:mod:`epitool.dynamics`).

    The tracking fields are those of :class:`TrackSettings` (same names, defaults, help)."""

    min_iou: float = TrackSettings.__dataclass_fields__["min_iou"].default
    mode: str = TrackSettings.__dataclass_fields__["mode"].default
    max_gap: int = TrackSettings.__dataclass_fields__["max_gap"].default
    min_area: Optional[float] = TrackSettings.__dataclass_fields__["min_area"].default
    a: Optional[float] = option(None, "overlap length for Q in the tracks' length unit (the paper: "
                                "3.25 or 10 µm; default 0.3 x the mean cell spacing)", minimum=0,
                                exclusive_minimum=True, metavar="LENGTH")
    k: Optional[float] = option(None, "wavenumber for Fs, rad per length unit (default: peak of S(k))",
                                minimum=0, exclusive_minimum=True)
    max_lag: Optional[int] = option(None, "largest lag (default: every lag up to the movie length - 1)",
                                    minimum=1, metavar="FRAMES")
    ageing_windows: int = option(3, "number of time-origin windows for ageing (0 = skip)", minimum=0,
                                 metavar="N")
    grid: int = option(25, "boxes per side for the velocity field", minimum=1)
    top: float = option(0.2, "fraction of fastest boxes for the heterogeneity size", minimum=0,
                        exclusive_minimum=True, maximum=1)
    periodic: Optional[bool] = option(None, "periodic field: heterogeneity regions wrap (default: "
                                      "the movie's own flag, set for rendered simulations)")
    box: Optional[tuple[float, ...]] = option(None, "periodic box size LY,LX (length unit) to unwrap "
                                              "tracks crossing the edges (default: the movie's box "
                                              "when it is periodic)", metavar="LY,LX", parse=_box,
                                              nargs=None)
    drift_removal: bool = option(True, "remove the centre-of-mass drift in MSD, Q and Fs")
    trackmate_xml: bool = TrackSettings.__dataclass_fields__["trackmate_xml"].default
    plots: bool = option(True, "draw the MSD and Q figures")
    speed_clusters: bool = option(False, "fast (HH) / slow (LL) clusters: LISA of cell speed over "
                                  "the contact graph (movie input only)")
    permutations: int = option(999, "LISA permutations for speed_clusters", minimum=0)
    seed: int = option(0, "seed of the speed-cluster permutations")

    def __post_init__(self):
        if self.box is not None and (len(self.box) != 2 or min(self.box) <= 0):
            raise SettingsError("box", f"must be two positive lengths LY,LX; got {self.box}")

    def tracking(self) -> TrackSettings:
        return TrackSettings(**{k: getattr(self, k) for k in _TRACKING_FIELDS}, movie=False)


# the tracking fields of DynamicsSettings carry TrackSettings' declarations (help, limits)
for _name in _TRACKING_FIELDS + ("trackmate_xml",):
    DynamicsSettings.__dataclass_fields__[_name].metadata = TrackSettings.__dataclass_fields__[_name].metadata


@settings_dataclass
class OscillationSettings:
    """Tile signals, sinc detrending, Morlet wavelets and ridges (:mod:`epitool.oscillations`)."""

    grid: tuple[int, ...] = option((20,), "tiles per side, or ROWS COLS (the paper's 20 x 20)",
                                   minimum=1, metavar="N", nargs="+")
    tile_size: Optional[float] = option(None, "tile side in physical units instead of grid (e.g. "
                                        "30 µm ~ one cell)", minimum=0, exclusive_minimum=True,
                                        metavar="UM")
    channel: Optional[str] = option(None, "image channel to average (default: actin, inv_area, or "
                                    "the only channel)")
    value: Optional[str] = option(None, "average a per-cell value instead of an image: 'inv_area' "
                                  "(1/A from the masks)", metavar="NAME")
    max_gap: int = option(3, "interpolate missing tile values over gaps up to FRAMES; longer gaps "
                          "are masked", minimum=0, metavar="FRAMES")
    periods: Optional[str] = option(None, "period grid START:STOP:COUNT in time units (default "
                                    "2*dt : duration/2 : 200)", metavar="START:STOP:COUNT",
                                    parse=_periods)
    T_c: Optional[float] = option(None, "sinc detrending cut-off period (default: the imaging "
                                  "duration)", minimum=0, exclusive_minimum=True, metavar="T",
                                  flag_name="--T-c")
    detrend: bool = option(True, "sinc-detrend the signals")
    window_size: Optional[float] = option(None, "amplitude normalisation window (time units); "
                                          "default none", minimum=0, exclusive_minimum=True,
                                          metavar="T")
    interpolate: bool = option(True, "parabolic sub-grid refinement of ridge periods (off: grid "
                               "periods, the argmax)")
    exclude_coi: bool = option(True, "dominant period and mean power only from points outside the "
                               "cone of influence")
    window: int = option(1, "time window for the period/power distributions", minimum=1,
                         metavar="FRAMES")
    classes: Optional[str] = option(None, "parquet/CSV with columns tile, class (e.g. LISA "
                                    "HH/LL/NS per tile)", metavar="TABLE")
    lisa: bool = option(True, "classify tiles by LISA of their time-mean value on the tile grid "
                        "(rook neighbours, 999 permutations, seed 0) and compare period and power "
                        "between the classes (the paper's Fig. 6c-d); ignored with classes")
    lisa_frame: Optional[int] = option(None, "with lisa: use the tile values of frame F instead of "
                                       "the time mean", minimum=0, metavar="F")
    figures: bool = option(True, "draw the figures (off: tables only)")
    example_tiles: int = option(4, "number of example tiles with a wavelet heat map", minimum=0,
                                metavar="N")

    def __post_init__(self):
        if len(self.grid) not in (1, 2):
            raise SettingsError("grid", "takes one number (N x N) or two (ROWS COLS)")


#: settings class of every stage of ``epitool analyze``, in pipeline order
STAGE_SETTINGS = {"segment": SegmentSettings, "measure": MeasureSettings, "lisa": LisaSettings,
                  "dynamics": DynamicsSettings, "oscillations": OscillationSettings}


# =========================================================================== reading
def read_input(path, settings: ReadSettings = ReadSettings()):
    """Open ``path`` as a :class:`~epitool.Movie` with the read settings."""
    return settings.open(path)


def flag_of(name: str) -> str:
    """The command-line flag of a settings field of any stage (its declared flag, else
    ``--name-with-dashes``): how front ends spell an option reference."""
    from dataclasses import fields

    from .settings import flag

    for cls in (ReadSettings, *STAGE_SETTINGS.values()):
        for f in fields(cls):
            if f.name == name:
                return flag(f)
    return "--" + name.replace("_", "-")


class StageWarning(str):
    """The text of a warning a stage raised, as kept in its result's ``warnings``.

    A ``str`` (the library's wording: options named the Python way, ``cell_diameter=12``)
    that keeps the option references of an :class:`~epitool.errors.EpitoolWarning`, so each
    front end can show it in its own syntax (:meth:`render`: ``--cell-diameter 12`` on the
    command line, ``--set segment.cell_diameter=12`` in ``epitool analyze``). JSON writes
    it as the plain string.
    """

    template: str

    def __new__(cls, message):
        obj = super().__new__(cls, str(message))
        obj.template = getattr(message, "template", str(message))
        return obj

    def render(self, style: str = "python", flag_of=None, stage: str | None = None,
               input_options=()) -> str:
        """The message in ``style`` (see :meth:`epitool.errors.InputError.render`); with a
        ``stage``, prefixed ``[stage]`` and the stage's options as ``--set stage.option``."""
        if stage is None:
            from .errors import _render

            if style != "set":
                return _render(self.template, style, None, flag_of)
            # a warning of no stage (reading the input) naming a stage's option: that
            # stage's --set; the input's own options stay flags
            def section_of(name):
                if name in input_options:
                    return None
                return next((st for st, cls in STAGE_SETTINGS.items()
                             if name in cls.__dataclass_fields__), None)

            return _render(self.template, style, None, flag_of, input_style="cli",
                           input_options=input_options, section_of=section_of)
        return InputError(self.template, stage=stage).render(
            style, flag_of=flag_of, input_style="cli", input_options=input_options)


def _warnings_to_list(caught) -> tuple[str, ...]:
    out = []
    for w in caught:
        m = StageWarning(w.message)
        if m not in out:        # the same warning from several calls (e.g. ageing windows): once
            out.append(m)
    return tuple(out)


class _Collect:
    """Collect warnings raised inside a stage into the result (front ends print them)."""

    def __enter__(self):
        self._cm = warnings.catch_warnings(record=True)
        self.caught = self._cm.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._cm.__exit__(*exc)
        self.messages = _warnings_to_list(self.caught)
        return False

    def messages_so_far(self) -> tuple:
        """The messages caught up to now (for a result returned inside the block)."""
        return _warnings_to_list(self.caught)


def _frames_of_table(df) -> int:
    return int(df[C.FRAME].nunique()) if len(df) else 0


# =========================================================================== segment
class _Releasable:
    """A stage result whose written tables can leave memory (:func:`release_tables`): a
    released attribute is read back from its parquet file on each access, so it stays a
    DataFrame for the caller while the analysis of a long movie does not hold tables no
    later stage needs (the contacts of 300 frames of 8,000 cells are ~440 MB)."""

    def __getattr__(self, name):         # only called for attributes not in the instance
        stored = self.__dict__.get("_stored_tables")
        if stored and name in stored:
            return pd.read_parquet(stored[name])
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


@dataclass(frozen=True)
class SegmentResult:
    """Label masks made by :func:`run_segment`: ``movie`` is the input with ``labels``."""

    movie: object
    cells_per_frame: tuple
    settings: SegmentSettings
    warnings: tuple = ()

    @property
    def labels(self):
        return self.movie.labels


def run_segment(movie, settings: SegmentSettings) -> SegmentResult:
    """Segment every frame of ``movie`` (:func:`epitool.segment`)."""
    from .segmentation import segment

    if settings.cell_diameter is None and settings.method != "skeleton":
        raise SettingsError("cell_diameter", "must be given to segment a movie without masks "
                            "(a number, or 'auto' to estimate it)")
    with _Collect() as caught:
        seg = segment(movie, settings.cell_diameter, channel=settings.channel,
                      method=settings.method, boundary=settings.boundary,
                      foreground=settings.foreground, min_area=settings.min_area)
    counts = tuple(int(np.count_nonzero(np.unique(seg.labels[t]))) for t in range(seg.n_frames))
    return SegmentResult(seg, counts, settings, caught.messages)


def write_segment(result: SegmentResult, folder) -> dict:
    """``masks.tif``: the labels as an ImageJ TIFF (uint16, or float32 above 65535; zlib)
    with the input's calibration in its own units (pixel size and space unit, frame interval
    and time unit -- a simulation's model units stay model units), its periodic flag and a
    categorical LUT for Fiji (:func:`epitool.output.label_lut`); returns the record notes
    (cells per frame, the method used and, for ``cell_diameter="auto"``, the estimate)."""
    from .io import write_tiff

    m = result.movie
    write_tiff(Path(folder) / "masks.tif", m.labels, pixel_size=m.pixel_size,
               frame_interval=m.frame_interval, kind="labels", compression="zlib",
               space_unit=m.space_unit, time_unit=m.time_unit, periodic=bool(m.periodic))
    rec = m.source.get("segmentation", {}) if isinstance(m.source, dict) else {}
    notes = {"cells_per_frame": list(result.cells_per_frame)}
    for k in ("method", "cell_diameter_estimate", "median_diameter_found"):
        if k in rec:
            notes[k] = rec[k]
    return notes


def read_segment(folder, movie, settings: SegmentSettings) -> SegmentResult:
    """The masks of an earlier :func:`write_segment`, paired with ``movie``'s images."""
    from .io import read_movie

    masks = read_movie(Path(folder) / "masks.tif", kind="labels")
    seg = movie.with_labels(np.asarray(masks.labels[:]))
    counts = tuple(int(np.count_nonzero(np.unique(seg.labels[t]))) for t in range(seg.n_frames))
    return SegmentResult(seg, counts, settings)


# =========================================================================== measure
@dataclass(frozen=True)
class MeasureResult:
    """The cell table of a movie (docs/design.md §2)."""

    cells: pd.DataFrame
    settings: MeasureSettings
    warnings: tuple = ()


def run_measure(movie, settings: MeasureSettings = MeasureSettings(), *, engine=None) -> MeasureResult:
    """Measure every cell (:func:`epitool.measure_cells`); with ``engine`` (a
    :class:`epitool.frame_parallel.FrameEngine`) one frame per Dask task, same table."""
    from .measure import measure_cells

    _need_labels(movie)
    with _Collect() as w:
        if engine is None:
            cells = measure_cells(movie, min_area=settings.min_area, gap=settings.gap)
        else:
            from . import frame_parallel

            cells = frame_parallel.measure_cells(engine, movie, settings.min_area, settings.gap)
    cells.attrs.update(cells_record(movie))
    return MeasureResult(cells, settings, w.messages)


def write_measure(result: MeasureResult, folder, fmt: str = "parquet") -> dict:
    from .output import write_table

    write_table(result.cells, Path(folder) / "cells", fmt)
    return {}


def read_measure(folder, movie, settings: MeasureSettings) -> MeasureResult:
    return MeasureResult(read_cells_table(_table_path(folder, "cells"), movie), settings)


# =========================================================================== lisa
def default_value(movie) -> str:
    """The per-cell value LISA analyses when none is given (module docstring)."""
    if "actin" in movie.images:
        return "mean_actin"
    if "inv_area" in movie.images:
        return "mean_inv_area"
    if movie.images:
        return C.mean_column(next(iter(movie.images)))
    return "inv_area"


def value_series(cells: pd.DataFrame, value: str, option_name: str = "value"):
    """``(Series indexed by (frame, label), column name)`` of a per-cell value."""
    if value == "inv_area":
        area = cells[C.AREA].to_numpy(dtype=float)
        with np.errstate(divide="ignore"):
            v = 1.0 / area
        v[~(area > 0)] = float("nan")
        series = cells.assign(inv_area=v).set_index([C.FRAME, C.LABEL])["inv_area"]
        return series, "inv_area"
    for name in (value, C.mean_column(value)):
        if name in cells.columns and name not in (C.FRAME, C.LABEL):
            return cells.set_index([C.FRAME, C.LABEL])[name], name
    numeric = [c for c in cells.columns if c not in (C.FRAME, C.LABEL) and cells[c].dtype.kind in "fiub"]
    raise SettingsError(option_name, f"{value!r} is no column of the cell table; use inv_area or "
                                     f"one of {numeric}")


@dataclass(frozen=True)
class LisaResult(_Releasable):
    """Contact graph, LISA per cell, global Moran per frame and the correlogram."""

    cells: pd.DataFrame
    contacts: pd.DataFrame
    lisa: pd.DataFrame
    moran: pd.DataFrame
    correlogram: pd.DataFrame
    value: str
    settings: LisaSettings
    warnings: tuple = ()


def _filter_area(cells, min_area, have, what):
    """Cells at least ``min_area`` from a table measured with ``have`` (or None)."""
    if min_area is None or (have is not None and min_area <= have):
        if min_area is not None and have is not None and min_area < have:
            raise SettingsError("min_area", f"{min_area:g} is below the {what}'s min_area {have:g}: "
                                            "those cells were dropped there")
        return cells
    return cells[cells[C.AREA] >= min_area].reset_index(drop=True)


def run_lisa(movie, cells: pd.DataFrame | None = None,
             settings: LisaSettings = LisaSettings(), *, cells_min_area: float | None = None,
             progress=None, engine=None) -> LisaResult:
    """Contacts, LISA, global Moran and correlogram of one per-cell value.

    ``cells`` is the movie's cell table (:func:`run_measure`); it is measured here when
    not given. ``cells_min_area`` is the ``min_area`` it was measured with: the stage's own
    ``min_area`` may only drop more cells. The three statistics draw their permutations
    from one generator seeded with ``settings.seed``, in the order LISA, Moran, correlogram.
    ``progress(done, total, note)`` is called after each of the five steps. With ``engine``
    (a :class:`epitool.frame_parallel.FrameEngine`) the frames run in parallel on Dask and
    the results are bit-identical (that module's notes: the draws are replayed).
    """
    from .contacts import contacts
    from .measure import measure_cells
    from .spatial import correlogram, lisa, moran

    s = settings
    step = progress or (lambda done, total, note="": None)
    with _Collect() as w:
        if cells is None:
            if engine is None:
                cells = measure_cells(movie, min_area=s.min_area, gap=s.gap)
            else:
                from . import frame_parallel

                cells = frame_parallel.measure_cells(engine, movie, s.min_area, s.gap)
        else:
            cells = _filter_area(cells, s.min_area, cells_min_area, "cell table")
        if len(cells) == 0:
            raise InputError("no cells found in any frame")
        values, column = value_series(cells, s.value or default_value(movie))
        step(1, 5, "cells")
        if engine is not None:
            from . import frame_parallel

            con, lt, mt, ct = frame_parallel.lisa_statistics(engine, movie, values, s, step)
            return LisaResult(cells, con, lt, mt, ct, column, s, w.messages_so_far())
        threads = _lisa_threads(movie, values)
        if threads > 1:
            con, lt, mt, ct = _lisa_statistics_threads(movie, values, s, step, threads)
            return LisaResult(cells, con, lt, mt, ct, column, s, w.messages_so_far())
        con = contacts(movie, gap=s.gap)
        step(2, 5, "contacts")
        rng = np.random.default_rng(s.seed)
        lt = lisa(values, con, permutations=s.permutations, seed=rng, alpha=s.alpha, rule=s.rule, fdr=s.fdr)
        step(3, 5, "local Moran")
        mt = moran(values, con, permutations=s.permutations, seed=rng, rule=s.rule)
        step(4, 5, "global Moran")
        ct = correlogram(values, con, max_order=s.max_order, permutations=s.correlogram_permutations,
                         seed=rng, rule=s.rule)
        step(5, 5, "correlogram")
    return LisaResult(cells, con, lt, mt, ct, column, s, w.messages)


#: frames of the LISA stage computed side by side on threads (``None``: numba's thread
#: count; 1: the serial path). The results are the serial path's bit for bit.
LISA_FRAME_THREADS: int | None = None


def _lisa_threads(movie, values) -> int:
    """Threads for :func:`_lisa_statistics_threads`: several frames, several threads, and
    every frame of the values in the movie (else the serial path, which reports the error)."""
    import numba

    t = numba.get_num_threads() if LISA_FRAME_THREADS is None else int(LISA_FRAME_THREADS)
    if t < 2 or movie.n_frames < 2 or movie.labels is None:
        return 1
    if not isinstance(values.index, pd.MultiIndex):
        return 1
    fr = np.unique(np.asarray(values.index.get_level_values(0), dtype=np.int64))
    if len(fr) < 2 or fr[0] < 0 or fr[-1] >= movie.n_frames:
        return 1
    return min(t, len(fr))


def _lisa_threads_for(n_frames: int) -> int:
    """Threads for per-frame work of ``n_frames`` frames (:data:`LISA_FRAME_THREADS`)."""
    import numba

    t = numba.get_num_threads() if LISA_FRAME_THREADS is None else int(LISA_FRAME_THREADS)
    return max(1, min(t, n_frames))


def _lisa_frame_first(lab_img, t, vals_t, s, periodic, where):
    """Frame ``t``'s contacts (pixels) and, for a frame with values, its draw plan."""
    import numba

    from .contacts import frame_contacts
    from .spatial import frame_draw_plan

    numba.set_num_threads(1)   # this thread's kernels: one frame per thread
    foc, nei, ln = frame_contacts(lab_img, s.gap, periodic, f"{where}, frame {t}")
    plan = None
    if vals_t is not None:
        plan = frame_draw_plan(vals_t[0], vals_t[1], foc, nei, frame=t, permutations=s.permutations,
                               correlogram_permutations=s.correlogram_permutations,
                               max_order=s.max_order)
    return foc, nei, ln, plan


def _lisa_frame_stats(t, lab, x, foc, nei, draws, s):
    """LISA, global Moran and correlogram of frame ``t`` replaying its draws, with the
    warnings of each statistic (raised again by the caller in the serial order)."""
    import numba

    from .spatial import Replay, collect_warnings, correlogram, lisa, moran, reuse_edges

    numba.set_num_threads(1)
    values = pd.Series(x, index=pd.MultiIndex.from_arrays([np.full(len(lab), t, np.int64), lab],
                                                          names=[C.FRAME, C.LABEL]))
    con = pd.DataFrame({C.FRAME: np.full(len(foc), t, np.int64), C.FOCAL: foc, C.NEIGHBOR: nei})
    rl, rm, rc = (Replay(draws[k]) for k in ("lisa", "moran", "correlogram"))
    with reuse_edges():   # the three statistics map the same contacts: once
        with collect_warnings() as wl:
            lt = lisa(values, con, permutations=s.permutations, seed=rl, alpha=s.alpha, rule=s.rule,
                      fdr=s.fdr)
        with collect_warnings() as wm:
            mt = moran(values, con, permutations=s.permutations, seed=rm, rule=s.rule)
        with collect_warnings() as wc:
            ct = correlogram(values, con, max_order=s.max_order,
                             permutations=s.correlogram_permutations, seed=rc, rule=s.rule)
    if not (rl.exhausted and rm.exhausted and rc.exhausted):
        raise RuntimeError(f"frame {t}: frame-parallel draw plan not used up")
    return lt, mt, ct, (wl, wm, wc)


def _ordered_threads(pool, fn, arg_tuples, window: int):
    """``fn(*args)`` of every tuple on ``pool``, at most ``window`` in flight, results in order."""
    from collections import deque

    pending = deque()
    for args in arg_tuples:
        pending.append(pool.submit(fn, *args))
        if len(pending) >= window:
            yield pending.popleft().result()
    while pending:
        yield pending.popleft().result()


def _lisa_statistics_threads(movie, values, s, step, threads: int):
    """Contacts, LISA, global Moran and correlogram as the serial :func:`run_lisa` computes
    them, bit for bit, with ``threads`` frames at a time: the draws of every frame are planned
    first (:func:`epitool.spatial.frame_draw_plan`), made from the one generator in the serial
    order, and replayed by each frame (the scheme of :mod:`epitool.frame_parallel`, on threads:
    the kernels release the GIL). Frames are read here, in order."""
    from concurrent.futures import ThreadPoolExecutor

    from .contacts import contact_table
    from .spatial import _check_common, _frame_values, make_draws

    _check_common(s.permutations, s.alpha, s.rule)
    vals = _frame_values(values, None)
    T = movie.n_frames
    periodic = bool(movie.periodic)
    where = str(movie.source.get("path", "movie")) if hasattr(movie.source, "get") else "movie"
    window = 2 * threads
    with ThreadPoolExecutor(threads) as pool:
        first = list(_ordered_threads(pool, _lisa_frame_first,
                                      ((movie.frame_labels(t), t, vals.get(t), s, periodic, where)
                                       for t in range(T)), window))
        con = contact_table([(t, f, n, ln) for t, (f, n, ln, _) in enumerate(first)], s.gap,
                            periodic, movie.scale, movie.length_unit)
        step(2, 5, "contacts")
        rng = np.random.default_rng(s.seed)
        draws = {t: {} for t in vals}
        for kind in ("lisa", "moran", "correlogram"):   # the serial order of the draws
            for t in vals:
                draws[t][kind] = make_draws(rng, first[t][3][kind])
        parts = list(_ordered_threads(pool, _lisa_frame_stats,
                                      ((t, lab, x, first[t][0], first[t][1], draws[t], s)
                                       for t, (lab, x) in vals.items()), window))
    del first
    for k in range(3):   # all frames' LISA warnings, then Moran's, then the correlogram's
        for p in parts:
            for m in p[3][k]:
                warnings.warn(m, stacklevel=3)
    lt = pd.concat([p[0] for p in parts], ignore_index=True)
    lt.attrs.update(permutations=int(s.permutations), alpha=float(s.alpha), rule=s.rule,
                    fdr=bool(s.fdr), moments="conditional")
    mt = pd.concat([p[1] for p in parts], ignore_index=True)
    ct = pd.concat([p[2] for p in parts], ignore_index=True)
    step(3, 5, "local Moran")
    step(4, 5, "global Moran")
    step(5, 5, "correlogram")
    return con, lt, mt, ct


def write_lisa(result: LisaResult, folder, movie=None, fmt: str = "parquet", progress=None,
               engine=None) -> dict:
    """Tables, ``cluster_codes.tif`` (uint8 class codes of every pixel, every frame: overlay
    in Fiji/napari; needs ``movie``), ``cluster_movie.gif`` (the codes of every frame, at most
    200 frames and 360 px a side), cluster maps ``maps/cluster_map_tNNNN.png`` for at most
    ``map_frames`` frames, and ``moran_scatter.png``. With ``engine`` the class codes and maps
    of each frame are made by a Dask task (the same bytes), the TIFF written here in order."""
    from .output import write_table
    from .spatial import CLUSTER_CODES

    folder = Path(folder)
    for name in ("cells", "contacts", "lisa", "moran", "correlogram"):
        write_table(getattr(result, name), folder / name, fmt)
    from . import plots

    lt, mt, s = result.lisa, result.moran, result.settings
    if movie is not None:
        import tifffile

        frames = lt[C.FRAME].to_numpy()
        all_t = np.unique(frames)
        drawn = set()
        if s.maps:
            (folder / "maps").mkdir(exist_ok=True)
            plots.cluster_legend(folder / "maps" / "legend.png")
            pick = all_t
            if s.map_frames > 0 and len(all_t) > s.map_frames:
                pick = all_t[np.unique(np.linspace(0, len(all_t) - 1, s.map_frames).round().astype(int))]
            drawn = set(pick.tolist())
        bounds = dict(zip(all_t.tolist(), zip(np.searchsorted(frames, all_t),
                                              np.searchsorted(frames, all_t, side="right"))))
        moran_by_frame = mt.set_index(C.FRAME)

        def title(t):
            row = moran_by_frame.loc[t]
            return (f"LISA {result.value}, frame {t}: Moran's I = "
                    f"{row[C.MORAN_I]:.3f} (p_sim = {row[C.P_SIM]:.3g})")

        def code_frames():
            if engine is not None:
                from . import frame_parallel

                titles = {t: title(t) for t in drawn}
                for t, (codes, png) in enumerate(frame_parallel.code_frames(engine, movie, lt, bounds,
                                                                           titles)):
                    if png is not None:
                        (folder / "maps" / f"cluster_map_t{t:04d}.png").write_bytes(png)
                    yield codes
                return
            # a few frames at a time (threads: numpy indexing and PNG compression release
            # the GIL): the class-code stack never sits in memory whole
            def one(t, lab, span, name):
                codes = plots.code_image(lab, ids_all[span[0]:span[1]], codes_all[span[0]:span[1]])
                if name is not None:   # straight from the codes through the palette, no matplotlib
                    plots.write_cluster_png(folder / "maps" / f"cluster_map_t{t:04d}.png", lab, codes,
                                            scale=movie.scale, unit=movie.length_unit, title=name)
                return codes

            def args():
                for t in range(movie.n_frames):
                    if t not in bounds:
                        yield None
                        continue
                    yield (t, movie.frame_labels(t), bounds[t], title(t) if t in drawn else None)

            ids_all, codes_all = lt[C.LABEL].to_numpy(), plots.cell_codes(lt)

            threads = _lisa_threads_for(movie.n_frames)
            if threads == 1:
                for a in args():
                    yield np.zeros(movie.shape[1:], dtype=np.uint8) if a is None else one(*a)
                return
            from concurrent.futures import ThreadPoolExecutor

            blank = (lambda: np.zeros(movie.shape[1:], dtype=np.uint8),)
            with ThreadPoolExecutor(threads) as pool:
                yield from _ordered_threads(pool, lambda f, *a: f(*a),
                                            ((one, *a) if a is not None else blank for a in args()),
                                            2 * threads)

        gif_frames = []
        gif_step = max(1, int(np.ceil(movie.n_frames / 200)))   # at most 200 frames in the GIF

        def codes_and_gif():
            for t, codes in enumerate(code_frames()):
                if progress is not None:
                    progress(t + 1, movie.n_frames, "frames (class codes, maps)")
                if t % gif_step == 0:
                    side = max(1, int(np.ceil(max(codes.shape) / 360)))
                    gif_frames.append(codes[::side, ::side].copy())
                yield codes

        # calibrated for Fiji, with the report's colours as an indexed LUT over 0-255
        from .output import imagej_calibration

        meta, res = imagej_calibration(movie)
        meta.update({"axes": "TYX", "LUTs": [plots.cluster_lut()], "Ranges": (0.0, 255.0),
                     "epitool": "cluster_codes"})
        tifffile.imwrite(folder / "cluster_codes.tif", codes_and_gif(), shape=movie.shape,
                         dtype=np.uint8, imagej=True, resolution=res, metadata=meta)
        plots.cluster_movie(gif_frames, folder / "cluster_movie.gif")
    n = _frames_of_table(lt)
    ax = plots.moran_scatter(lt, title=f"Moran scatter of {result.value}"
                             + (f" ({n} frames pooled)" if n > 1 else ""))
    plots.save(ax, folder / "moran_scatter.png")
    return {"value": result.value, "cluster_codes": CLUSTER_CODES}


def read_lisa(folder, movie, settings: LisaSettings) -> LisaResult:
    import json

    f = Path(folder)
    value = json.loads((f / "run.json").read_text()).get("value", settings.value)
    tabs = {n: _read_table(f, n) for n in ("cells", "contacts", "lisa", "moran", "correlogram")}
    return LisaResult(**tabs, value=value, settings=settings)


# =========================================================================== track
@dataclass(frozen=True)
class TrackResult:
    """Tracks (one row per cell and frame, with measurements) and the lineage table."""

    tracks: pd.DataFrame
    lineage: pd.DataFrame
    settings: TrackSettings


def run_track(movie, settings: TrackSettings = TrackSettings(), cells: pd.DataFrame | None = None) -> TrackResult:
    """Overlap tracking with divisions (:func:`epitool.track_cells`, :func:`epitool.lineage`)."""
    from .tracking import lineage, track_cells

    s = settings
    if cells is not None and C.N_NEIGHBORS in cells.columns:
        cells = cells.drop(columns=[C.N_NEIGHBORS])   # as track_cells measures: no neighbours
    tracks = track_cells(movie, min_iou=s.min_iou, mode=s.mode, max_gap=s.max_gap,
                         min_area=s.min_area, cells=cells)
    return TrackResult(tracks, lineage(tracks, n_frames=movie.n_frames), s)


def _write_trackmate(tracks, folder, movie=None) -> Path:
    """``tracks.xml`` (:func:`epitool.trackmate_export.write_trackmate_xml`): on the movie's
    frame size and calibration, naming its file when it is one TIFF (TrackMate opens it)."""
    from .trackmate_export import write_trackmate_xml

    kw = {}
    if movie is not None:
        src = Path(str(dict(movie.source).get("path", "") or ""))
        kw = dict(shape=movie.shape, pixel_size=movie.pixel_size, frame_interval=movie.frame_interval,
                  space_unit=movie.length_unit, time_unit=movie.duration_unit,
                  image_path=src if src.suffix.lower() in (".tif", ".tiff") and src.is_file() else None)
    return write_trackmate_xml(tracks, Path(folder) / "tracks.xml", **kw)


def write_track(result: TrackResult, folder, movie=None, fmt: str = "parquet") -> dict:
    """``tracks`` and ``lineage`` tables, ``tracked_labels.tif`` (labels replaced by track ids,
    with ``movie``) and, with ``trackmate_xml``, ``tracks.xml`` for TrackMate."""
    from .output import write_table
    from .tracking import write_tracked_labels

    folder = Path(folder)
    write_table(result.tracks, folder / "tracks", fmt)
    write_table(result.lineage, folder / "lineage", fmt)
    if movie is not None and result.settings.movie:
        write_tracked_labels(folder / "tracked_labels.tif", movie, result.tracks)
    if result.settings.trackmate_xml:
        _write_trackmate(result.tracks, folder, movie)
    lin = result.lineage
    return {"summary": {"cells": len(result.tracks), "tracks": len(lin),
                        "divisions": int((lin["fate"] == "divided").sum())}}


# =========================================================================== dynamics
@dataclass(frozen=True)
class DynamicsResult(_Releasable):
    """Glassy-dynamics tables and the parameters they were computed with.

    ``a`` (overlap length) and ``k`` (wavenumber, ``None`` when S(k) has no peak) are in the
    tracks' length unit; ``spacing`` is the mean cell spacing ``l``; ``box`` the periodic
    box ``(Ly, Lx)`` or ``None``; ``extent`` the field the velocity grid covers.
    """

    tracks: pd.DataFrame
    lag_statistics: pd.DataFrame
    structure_factor: pd.DataFrame
    ageing: pd.DataFrame | None
    velocities: pd.DataFrame
    velocity_field: pd.DataFrame
    heterogeneity: pd.DataFrame
    speed_clusters: pd.DataFrame | None
    a: float
    k: float | None
    spacing: float
    k_peak: float
    box: tuple | None
    extent: tuple | None
    periodic: bool
    space_unit: str
    time_unit: str
    from_movie: bool
    settings: DynamicsSettings
    warnings: tuple = ()

    def parameters(self) -> dict:
        s = self.settings
        return {"a": self.a, "k": self.k, "k_source": "argument" if s.k else "S(k) peak",
                "a_source": "argument" if s.a else "0.3 x mean cell spacing",
                "mean_cell_spacing": self.spacing, "k_peak": self.k_peak,
                "box": list(self.box) if self.box else None, "periodic": self.periodic,
                "drift_removed": s.drift_removal, "space_unit": self.space_unit,
                "time_unit": self.time_unit, "grid_extent": list(self.extent) if self.extent else None}


def run_dynamics(tracks_or_movie, settings: DynamicsSettings = DynamicsSettings(), *,
                 cells: pd.DataFrame | None = None, frame_interval: float | None = None,
                 space_unit: str | None = None, time_unit: str | None = None) -> DynamicsResult:
    """MSD, Q, Fs at the S(k) peak, ageing, velocities, velocity field, heterogeneity size.

    ``tracks_or_movie`` is a label movie (tracked here with the tracking settings, using
    ``cells`` for the measurements when given) or a tracks table (``frame, track_id, y, x``
    in physical units; ``frame_interval`` and the units describe it).
    """
    from . import dynamics as D
    from .movie import Movie

    s = settings
    movie = tracks_or_movie if isinstance(tracks_or_movie, Movie) else None
    with _Collect() as w:
        if movie is not None:
            if movie.n_frames < 2:
                raise InputError("the movie has a single frame; dynamics need at least 2 frames")
            tracks = run_track(movie, s.tracking(), cells=cells).tracks
            su, tu = movie.length_unit, movie.duration_unit
            dt = movie.dt if frame_interval is None else frame_interval
        else:
            tracks = tracks_or_movie
            su = space_unit or tracks.attrs.get("space_unit", "")
            tu = time_unit or tracks.attrs.get("time_unit", "")
            dt = frame_interval
        tracks = D.validate_tracks(tracks, what="tracks")
        box = s.box
        if box is None and movie is not None and movie.periodic:
            box = (movie.shape[1] * movie.scale, movie.shape[2] * movie.scale)
        periodic = s.periodic if s.periodic is not None else bool(movie is not None and movie.periodic)
        T = int(tracks[C.FRAME].max() - tracks[C.FRAME].min() + 1)
        lags = None if s.max_lag is None else np.arange(1, min(s.max_lag, T - 1) + 1)
        sk_box = box
        if sk_box is None and movie is not None:     # the field of view: k on its grid
            sk_box = (movie.shape[1] * movie.scale, movie.shape[2] * movie.scale)
        sk = D.structure_factor(tracks, box=sk_box)
        k = s.k if s.k is not None else sk.k_peak
        a = s.a if s.a is not None else 0.3 * sk.spacing
        if not np.isfinite(k):
            k = None
        drift = s.drift_removal
        # one pass of the lag kernel for the statistics and the ageing windows
        table = D.LagTable.from_tracks(tracks, a=a, k=k, lags=lags, remove_drift=drift, box=box,
                                       frame_interval=dt)
        stats = table.statistics()
        ag = None
        if s.ageing_windows > 0:
            ag = D.ageing(tracks, windows=s.ageing_windows, a=a, k=k, lags=lags, remove_drift=drift,
                          box=box, frame_interval=dt, table=table)
        vel = D.velocities(tracks, remove_drift=True, box=box, frame_interval=dt)
        # the grid covers the periodic box or the field of view of a movie, else the centroids
        extent = None
        if box is not None:
            extent = (0.0, box[0], 0.0, box[1])
        elif movie is not None:
            extent = (0.0, movie.shape[1] * movie.scale, 0.0, movie.shape[2] * movie.scale)
        fld = D.velocity_field(vel, grid=s.grid, extent=extent)
        dh = D.heterogeneity_size(vel, grid=s.grid, top=s.top, periodic=periodic, extent=extent)
        clusters = None
        if s.speed_clusters:
            if movie is None:
                raise SettingsError("speed_clusters", "needs a label movie as input (contacts come from "
                                                      "the masks), not a tracks table")
            from .contacts import contacts

            clusters = D.speed_clusters(vel, contacts(movie), permutations=s.permutations, seed=s.seed)
    return DynamicsResult(tracks, stats, sk.table, ag, vel, fld, dh, clusters, float(a),
                          None if k is None else float(k), float(sk.spacing), float(sk.k_peak),
                          None if box is None else tuple(float(v) for v in box),
                          extent, periodic, su, tu, movie is not None, s, w.messages)


_DYN_TABLES = ("lag_statistics", "structure_factor", "ageing", "velocities", "velocity_field",
               "heterogeneity", "speed_clusters")


def write_dynamics(result: DynamicsResult, folder, fmt: str = "parquet", movie=None) -> dict:
    """Tables (``tracks`` too when the input was a movie), the figures ``msd.png``,
    ``q.png``, ``velocity_field.png`` (box-mean velocities of the middle frame) and
    ``tracks.png`` (trajectories, divisions marked) and, with ``trackmate_xml``,
    ``tracks.xml`` for TrackMate (on ``movie``'s frame size and calibration when given)."""
    from . import plots
    from .output import write_table

    folder = Path(folder)
    for name in _DYN_TABLES:
        df = getattr(result, name)
        if df is not None:
            write_table(df, folder / name, fmt)
    if result.from_movie:
        write_table(result.tracks, folder / "tracks", fmt)
    if result.settings.plots:
        plots.save(plots.msd(result.lag_statistics, space_unit=result.space_unit,
                             time_unit=result.time_unit), folder / "msd.png", dpi=150)
        plots.save(plots.overlap(result.lag_statistics, result.ageing, time_unit=result.time_unit),
                   folder / "q.png", dpi=150)
        plots.save(plots.velocity_arrows(result.velocity_field, space_unit=result.space_unit,
                                         time_unit=result.time_unit), folder / "velocity_field.png")
        plots.save(plots.tracks_overlay(result.tracks, space_unit=result.space_unit), folder / "tracks.png")
    if result.settings.trackmate_xml:
        _write_trackmate(result.tracks, folder, movie)
    tr = result.tracks
    dh = result.heterogeneity
    return {"parameters": result.parameters(),
            "summary": {"tracks": int(tr[C.TRACK_ID].nunique()),
                        "mean_heterogeneity_boxes": float(dh["n_boxes"].mean()) if len(dh) else None,
                        "mean_heterogeneity_cells": float(dh["n_cells"].mean()) if len(dh) else None}}


def read_dynamics(folder, settings: DynamicsSettings) -> DynamicsResult:
    import json

    f = Path(folder)
    p = json.loads((f / "run.json").read_text())["parameters"]
    tabs = {n: (_read_table(f, n) if _table_path(f, n, must=False) else None) for n in _DYN_TABLES}
    tracks = _read_table(f, "tracks") if _table_path(f, "tracks", must=False) else None
    return DynamicsResult(tracks, **tabs, a=p["a"], k=p["k"], spacing=p["mean_cell_spacing"],
                          k_peak=p.get("k_peak", float("nan")),
                          box=tuple(p["box"]) if p["box"] else None,
                          extent=tuple(p["grid_extent"]) if p["grid_extent"] else None,
                          periodic=p.get("periodic", False), space_unit=p["space_unit"],
                          time_unit=p["time_unit"], from_movie=tracks is not None, settings=settings)


# =========================================================================== oscillations
def default_signal(movie) -> dict:
    """``{"channel": ...}`` or ``{"value": "inv_area"}``: what the oscillation stage averages."""
    for ch in ("actin", "inv_area"):
        if ch in movie.images:
            return {"channel": ch}
    if len(movie.images) == 1:
        return {"channel": next(iter(movie.images))}
    return {"value": "inv_area"}


@dataclass(frozen=True)
class OscillationResult:
    """Per-tile wavelet summaries and their time courses.

    ``signals`` and ``wavelet`` (the :class:`~epitool.oscillations.Signals` and the
    transform without its modulus) are kept for figures; they are ``None`` for a result read
    back from disk.
    """

    tiles: pd.DataFrame
    ridge: pd.DataFrame
    spectra: pd.DataFrame
    signals_table: pd.DataFrame
    dynamics: pd.DataFrame
    class_comparison: pd.DataFrame | None
    analysis: dict
    settings: OscillationSettings
    signals: object = field(default=None, compare=False, repr=False)
    wavelet: object = field(default=None, compare=False, repr=False)
    warnings: tuple = ()


def _read_classes(path):
    p = Path(path)
    if not p.is_file():
        raise SettingsError("classes", f"{p}: file not found")
    df = pd.read_csv(p) if p.suffix.lower() == ".csv" else pd.read_parquet(p)
    for col in ("tile", "class"):
        if col not in df.columns:
            raise SettingsError("classes", f"{p} needs columns 'tile' and 'class'; has {list(df.columns)}")
    return df[["tile", "class"]]


def _osc_params(s: OscillationSettings, sig):
    dt, n = sig.dt, sig.n_frames
    periods = s.periods if s.periods else f"{2 * dt}:{n * dt / 2}:200"
    T_c = None if not s.detrend else (s.T_c if s.T_c is not None else n * dt)
    return periods, dict(T_c=T_c, window_size=s.window_size, max_gap=s.max_gap)


def run_oscillations(movie, settings: OscillationSettings = OscillationSettings()) -> OscillationResult:
    """Tile signals, sinc detrending, Morlet wavelet ridges, per-tile summaries, class tests.

    The (tiles x periods x frames) power is not kept: ridges and spectra are folded in while
    transforming (figures recompute their few example tiles).
    """
    from .oscillations import (compare_classes, coverage, ensemble_dynamics, fourier_peak_ratio,
                               grid_signals, summarize, wavelet)

    s = settings
    grid = (s.grid[0], s.grid[-1])
    src = {"channel": s.channel, "value": s.value}
    if s.channel is None and s.value is None:
        src = default_signal(movie)
    classes = _read_classes(s.classes) if s.classes else None
    with _Collect() as w:
        sig = grid_signals(movie, grid=grid, tile_size=s.tile_size, channel=src.get("channel"),
                           value=src.get("value"))
        if s.lisa and classes is None:
            from .oscillations import tile_contacts, tile_values
            from .spatial import lisa

            lz = lisa(tile_values(sig, s.lisa_frame), tile_contacts(sig), column=C.VALUE,
                      permutations=999, seed=0)
            classes = lz[[C.LABEL, C.CLUSTER]].rename(columns={C.LABEL: C.TILE, C.CLUSTER: "class"})
        periods, params = _osc_params(s, sig)
        res = wavelet(sig.values, sig.dt, periods, keep_modulus=False, signal_ids=sig.ids, **params)
        tiles = summarize(res, sig.info, interpolate=s.interpolate, exclude_coi=s.exclude_coi)
        cover = coverage(res, tiles[C.DOMINANT_PERIOD].to_numpy(), exclude_coi=s.exclude_coi,
                         time_unit=sig.time_unit)
        # Fourier oscillation strength (peak / mean power), the paper's SI comparison
        with np.errstate(invalid="ignore"):
            tiles["fourier_peak_ratio"] = fourier_peak_ratio(res.signal, sig.dt)
        ridge = res.to_frame(interpolate=s.interpolate, signal_column=C.TILE)
        spectra = res.spectra_frame(signal_column=C.TILE)
        dyn = ensemble_dynamics(res, window=s.window, interpolate=s.interpolate)
        sig_df = sig.to_frame().rename(columns={C.VALUE: "raw"})
        sig_df["detrended"] = res.signal.ravel()
        comparison = None
        if classes is not None:
            tiles = tiles.merge(classes, on=C.TILE, how="left")
            rows = []
            for col in (C.DOMINANT_PERIOD, C.MEAN_POWER, "fourier_peak_ratio"):
                _, tests = compare_classes(tiles[col], tiles["class"])
                tests.insert(0, "quantity", col)
                rows.append(tests)
            comparison = pd.concat(rows, ignore_index=True)
    analysis = {"signal": sig.name, "grid_shape": list(sig.grid_shape) if sig.grid_shape else None,
                "periods": [float(res.periods[0]), float(res.periods[-1]), int(res.periods.size)],
                "T_c": params["T_c"], "dt": sig.dt, "n_frames": sig.n_frames,
                "n_constant": int(res.constant.sum()), "time_unit": sig.time_unit, **cover}
    return OscillationResult(tiles, ridge, spectra, sig_df, dyn, comparison, analysis, s,
                             signals=sig, wavelet=res, warnings=w.messages)


_OSC_TABLES = {"tiles": "tiles", "ridge": "ridge", "spectra": "spectra", "signals_table": "signals",
               "dynamics": "dynamics", "class_comparison": "class_comparison"}


def write_oscillations(result: OscillationResult, folder, fmt: str = "parquet") -> dict:
    """Tables and ``figures/``: wavelet heat maps of the most powerful tiles, the period map,
    power over time and, with classes, periods by class."""
    from .output import write_table

    folder = Path(folder)
    for attr, name in _OSC_TABLES.items():
        df = getattr(result, attr)
        if df is not None:
            write_table(df, folder / name, fmt)
    if result.settings.figures and result.signals is not None:
        _oscillation_figures(folder / "figures", result)
    return {"analysis": result.analysis}


def _oscillation_figures(folder: Path, result: OscillationResult):
    from . import plots
    from .oscillations import wavelet

    s, sig, res, tiles = result.settings, result.signals, result.wavelet, result.tiles
    folder.mkdir(parents=True, exist_ok=True)
    power = tiles[C.MEAN_POWER].to_numpy()
    order = np.argsort(np.where(np.isfinite(power), -power, np.inf))
    chosen = [int(i) for i in order[:max(0, s.example_tiles)] if np.isfinite(power[i])]
    if chosen:
        # each signal is transformed independently: the same numbers as in the batch
        _, params = _osc_params(s, sig)
        ex = wavelet(sig.values[chosen], res.dt, res.periods, signal_ids=sig.ids[chosen], **params)
    for j, i in enumerate(chosen):
        ax = plots.wavelet(ex, j, title=f"tile {int(sig.ids[i])}", time_unit=sig.time_unit)
        plots.save(ax, folder / f"wavelet_tile{int(sig.ids[i])}.png")
    tu = sig.time_unit
    if sig.grid_shape is not None:
        plots.save(plots.period_map(tiles, sig.grid_shape, unit=tu), folder / "period_map.png")
    plots.save(plots.oscillation_dynamics(result.dynamics, time_unit=tu), folder / "power_over_time.png")
    if "class" in tiles.columns:
        plots.save(plots.by_class(tiles[C.DOMINANT_PERIOD], tiles["class"],
                                  label=f"dominant period ({tu})"), folder / "period_by_class.png")
        plots.save(plots.by_class(tiles[C.MEAN_POWER], tiles["class"], label="mean ridge power"),
                   folder / "power_by_class.png")


def read_oscillations(folder, settings: OscillationSettings) -> OscillationResult:
    import json

    f = Path(folder)
    analysis = json.loads((f / "run.json").read_text()).get("analysis", {})
    tabs = {attr: (_read_table(f, name) if _table_path(f, name, must=False) else None)
            for attr, name in _OSC_TABLES.items()}
    return OscillationResult(**tabs, analysis=analysis, settings=settings)


# =========================================================================== tables
def _table_path(folder, name, must: bool = True):
    for suffix in (".parquet", ".csv"):
        p = Path(folder) / (name + suffix)
        if p.is_file():
            return p
    if must:
        raise InputError(f"{Path(folder) / name}.parquet: table not found")
    return None


def _read_table(folder, name) -> pd.DataFrame:
    p = _table_path(folder, name)
    return pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)


def release_tables(result, folder, names) -> list:
    """Drop the tables ``names`` of ``result`` (a stage result) from memory where they were
    written to ``folder`` as parquet (an exact round trip); later reads load the file.
    Returns the names released."""
    done = []
    if not isinstance(result, _Releasable):
        return done
    for name in names:
        p = Path(folder) / f"{name}.parquet"
        if name in result.__dict__ and isinstance(result.__dict__[name], pd.DataFrame) and p.is_file():
            # frozen dataclass: the instance dict is changed directly (no field is reassigned)
            result.__dict__.setdefault("_stored_tables", {})[name] = p
            del result.__dict__[name]
            done.append(name)
    return done


def cells_record(movie) -> dict:
    """What a cell table records of the movie it was measured from (its ``attrs``, kept in
    the parquet file): ``input_shape`` ``"T,Y,X"``, ``labels_checksum`` (SHA-256 of the
    labels, :func:`epitool.io.labels_checksum`) and ``input_path``."""
    from .io import labels_checksum

    return {"input_shape": ",".join(str(n) for n in movie.shape),
            "labels_checksum": labels_checksum(movie),
            "input_path": str(dict(movie.source).get("path", ""))}


def _need_labels(movie) -> None:
    """A stage that measures cells needs label masks: say why the movie has none."""
    if movie.labels is not None:
        return
    src = dict(movie.source)
    where = f"{src['path']}: " if src.get("path") else ""
    why = str(src.get("kind_from", ""))
    why = f" because {why[len('content: '):]}" if why.startswith("content: ") else ""
    raise InputError(f"{where}no label masks: it was read as images{why}; "
                     f"pass {opt('kind', 'labels')} if it holds masks, or segment it first "
                     "(epitool segment, or epitool analyze with --cell-diameter)")


def read_cells_table(path, movie, option_name: str = "--cells") -> pd.DataFrame:
    """A cell table written by ``epitool measure`` for ``movie``, checked against it.

    A table that records its movie (:func:`cells_record`, parquet) must match the movie's
    shape and label checksum. A table without that record (CSV, which has no metadata) must
    fit the movie: its frames exist and every (frame, label) is a cell of that frame.
    CSV loses the table's unit metadata (``attrs``): it is taken from the movie, as
    :func:`epitool.measure_cells` sets it.
    """
    from .io import labels_checksum, read_table_file

    p = Path(path)
    src = dict(movie.source).get("path")
    of_input = f"INPUT {src}" if src else "the movie"
    if not p.is_file():
        raise InputError(f"{option_name} {p}: file not found (a cells.parquet/.csv from `epitool measure`)")
    cells = read_table_file(p, f"{option_name} {p}")
    missing = [c for c in (C.FRAME, C.LABEL, C.AREA) if c not in cells.columns]
    if missing:
        raise InputError(f"{option_name} {p}: missing column(s) {missing}; give the cells table that "
                         f"`epitool measure` wrote for {of_input}")
    for c in (C.FRAME, C.LABEL):   # integers, or the checks below compare strings with frames
        if pd.api.types.is_integer_dtype(cells[c]):
            continue
        v = pd.to_numeric(cells[c], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(v) | (v != np.round(v)) | (np.abs(v) >= 2.0**53)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{option_name} {p}: column {c!r} must hold integers; row {i} has "
                             f"{cells[c].iloc[i]!r}")
        cells[c] = v.astype(np.int64)
    _need_labels(movie)
    shape = ",".join(str(n) for n in movie.shape)
    rec_shape, rec_sum = cells.attrs.get("input_shape"), cells.attrs.get("labels_checksum")
    measured = cells.attrs.get("input_path")
    origin = f" (measured from {measured})" if measured else ""
    if rec_shape is not None and str(rec_shape) != shape:
        raise InputError(f"{option_name} {p}: this table was measured from a movie of shape "
                         f"{rec_shape.replace(',', ' x ')}{origin}, but {of_input} has shape "
                         f"{shape.replace(',', ' x ')}; give the cells table of {of_input}")
    if rec_sum is not None:
        if rec_sum != labels_checksum(movie):
            raise InputError(f"{option_name} {p}: this table was measured from other masks{origin} "
                             f"than those of {of_input} (label checksums differ); give the cells "
                             f"table of {of_input}, or leave {option_name} out to measure again")
    elif len(cells):
        frames = cells[C.FRAME].to_numpy()
        if frames.min() < 0 or frames.max() >= movie.n_frames:
            raise InputError(f"{option_name} {p}: frames {int(frames.min())}..{int(frames.max())} do "
                             f"not fit the movie's {movie.n_frames} frames ({of_input}); was it "
                             "measured from this INPUT?")
        for t, labs in cells.groupby(C.FRAME)[C.LABEL]:
            absent = np.setdiff1d(labs.to_numpy(), np.unique(movie.frame_labels(int(t))))
            if absent.size:
                raise InputError(f"{option_name} {p}: frame {int(t)} has no cell labelled "
                                 f"{int(absent[0])} in {of_input}"
                                 f"{f' ({absent.size} labels of the table are missing there)' if absent.size > 1 else ''}"
                                 "; was the table measured from this INPUT?")
    meta = {"space_unit": movie.length_unit, "time_unit": movie.duration_unit,
            "pixel_size": movie.pixel_size, "frame_interval": movie.frame_interval}
    for k, v in meta.items():
        cells.attrs.setdefault(k, v)
    return cells
