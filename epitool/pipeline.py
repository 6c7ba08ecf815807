"""The whole pipeline: :func:`analyze` (``epitool analyze``, and the analysis of ``epitool demo``).

``analyze`` composes the stage functions of :mod:`epitool.stages`, each into its own
subfolder of the output folder::

    segment (only when the input has no masks) -> measure -> lisa -> dynamics -> oscillations

and writes ``index.html`` (:mod:`epitool.report`). It returns an :class:`Analysis` holding
every result in memory (tables as DataFrames), besides writing the folder.

Configuration: an :class:`AnalysisConfig` -- one settings dataclass per stage plus the
:class:`~epitool.stages.ReadSettings` of the input -- built from a TOML file with one table
per stage (``[lisa] value = "mean_actin"``, ``[oscillations] grid = [20]``,
``[segment] cell_diameter = 12.0``, ``[input] pixel_size = 0.5``; ``skip = true`` leaves a
stage out), a dict of the same shape, and ``stage.option=value`` overrides (the CLI's
``--set``, applied last). Every value is checked before anything runs or is written.

Re-runs: each stage's key is the hash of its settings (sorted keys: the order of a TOML
table never matters), the epitool version, the checksums of the input files, the read
settings and the keys of the stages it uses. A stage whose key is unchanged and whose folder
is complete is read back from disk instead of recomputed, so changing a value recomputes
exactly the stages that depend on it: ``[measure]`` feeds ``lisa`` and ``dynamics`` (their
cell table), ``[segment]`` feeds every later stage, ``[input]`` every stage. ``summary/``
(the report's summary table, speed by LISA class) is rewritten by every run.

Shared work: ``lisa`` uses the measure stage's cell table (its own ``min_area`` may only drop
more cells) and ``dynamics`` uses it for the tracks' measurements when their ``min_area``
agree. Decisions about defaults are in :mod:`epitool.stages`. Stages that cannot run on the
movie (dynamics need 2 frames, oscillations 8) are skipped with the reason. A first run that
fails removes its output folder (no partial output); an interrupted first run (Ctrl-C) keeps
the stages that finished; a failing re-run keeps the stages already complete (they are
valid) and reports the failing stage as ``[stage] message``. After a failure or an
interrupt, ``index.html`` and ``analyze.json`` describe that run: the stages that completed,
the one that failed, those not run. Each stage's wall and CPU
seconds are in ``analyze.json``.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from . import stages as S
from .errors import InputError
from .output import RunRecord, check_output_dir, input_checksums, staged_output, write_json
from .settings import SettingsError, build, from_mapping, parse_override, settings_key, to_dict

STAGES = ("segment", "measure", "lisa", "dynamics", "oscillations")
SECTIONS = ("input",) + STAGES
MIN_FRAMES = {"dynamics": 2, "oscillations": 8}
_STATE = "stages.json"


# --------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class AnalysisConfig:
    """Settings of every stage of :func:`analyze` and of the input, and the stages to skip."""

    input: S.ReadSettings = field(default_factory=S.ReadSettings)
    segment: S.SegmentSettings = field(default_factory=S.SegmentSettings)
    measure: S.MeasureSettings = field(default_factory=S.MeasureSettings)
    lisa: S.LisaSettings = field(default_factory=S.LisaSettings)
    dynamics: S.DynamicsSettings = field(default_factory=S.DynamicsSettings)
    oscillations: S.OscillationSettings = field(default_factory=S.OscillationSettings)
    skip: frozenset = frozenset()

    @classmethod
    def from_tables(cls, tables: dict | None, overrides=(), where: str = "analyze config"
                    ) -> "AnalysisConfig":
        """From ``{section: {option: value}}`` (a parsed TOML) and ``"stage.option=value"``
        overrides; every section, key and value is checked (errors name ``[section] key``)."""
        tables = {k: dict(v) for k, v in (tables or {}).items()}
        for sec in tables:
            if sec not in SECTIONS:
                raise InputError(f"{where}: unknown section [{sec}]; sections are {list(SECTIONS)}")
        skip, values = set(), {}
        for sec in SECTIONS:
            table = tables.get(sec, {})
            if sec != "input" and table.pop("skip", False) is True:
                skip.add(sec)
            values[sec] = from_mapping(_settings_class(sec), table, section=sec, where=where)
        for text in overrides:   # after the file, each checked and named as given
            sec, key, value = parse_override(text)
            if sec not in SECTIONS:
                raise InputError(f"--set {text}: unknown stage {sec!r}; stages are {list(SECTIONS)}")
            if key == "skip" and sec != "input":
                (skip.add if value is True else skip.discard)(sec)
                continue
            table = {**tables.get(sec, {}), key: value}
            try:
                values[sec] = build(_settings_class(sec), table, style="python")
            except SettingsError as exc:   # about this key: its reason after the --set given
                why = exc.reason if exc.field == key else str(exc)
                raise InputError(f"--set {text}: {why}") from None
            except InputError as exc:
                raise InputError(f"--set {text}: {exc}") from None
            tables.setdefault(sec, {})[key] = value
        return cls(**values, skip=frozenset(skip))

    def tables(self) -> dict:
        """The configuration as TOML-shaped tables (every value, defaults included)."""
        out = {sec: to_dict(getattr(self, sec)) for sec in SECTIONS}
        for sec in self.skip:
            out[sec]["skip"] = True
        return out


def _settings_class(section: str):
    return S.ReadSettings if section == "input" else S.STAGE_SETTINGS[section]


def load_config(path) -> dict:
    """Read a pipeline TOML file into ``{section: {option: value}}`` (sections checked; the
    values are checked by :meth:`AnalysisConfig.from_tables`)."""
    if path is None:
        return {}
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: config file not found")
    try:
        cfg = tomllib.loads(p.read_text())
    except Exception as exc:
        raise InputError(f"{p}: not valid TOML ({exc})") from None
    for stage, table in cfg.items():
        if stage not in SECTIONS:
            raise InputError(f"{p}: unknown section [{stage}]; sections are {list(SECTIONS)}")
        if not isinstance(table, dict):
            raise InputError(f"{p}: [{stage}] must be a table of options")
    return cfg


def config_help() -> str:
    """Every TOML key of every section, with its default and help (``epitool analyze --help``)."""
    from .settings import describe

    parts = [describe(S.ReadSettings, "input")]
    parts += [describe(cls, sec) for sec, cls in S.STAGE_SETTINGS.items()]
    return "\n".join(parts) + "\n  skip = false  # bool: leave the stage out (any stage)"


# --------------------------------------------------------------------------- result
@dataclass(frozen=True)
class Analysis:
    """Everything :func:`analyze` computed or read back, in memory.

    ``stages`` maps each stage to its record (``status``: computed, cached or skipped;
    ``seconds``, ``cpu_seconds``; ``reason`` when skipped; ``warnings``: what the stage
    warned about, for a cached stage those of the run that computed it). A stage's result is
    ``None`` when it was skipped. ``input_warnings`` are those of reading the input.
    ``engine`` says what ran the per-frame stages (serial, or the Dask cluster and the frames
    each worker ran per stage).
    """

    input: str
    out: Path
    movie: object
    config: AnalysisConfig
    stages: dict
    segment: S.SegmentResult | None = None
    measure: S.MeasureResult | None = None
    lisa: S.LisaResult | None = None
    dynamics: S.DynamicsResult | None = None
    oscillations: S.OscillationResult | None = None
    input_warnings: tuple = ()
    engine: dict | None = None

    @property
    def cells(self):
        """The cell table (measure stage)."""
        return None if self.measure is None else self.measure.cells

    def summary(self) -> dict:
        """The JSON summary written to ``analyze.json``."""
        return _record(self.input, self.movie, self.stages, input_warnings=self.input_warnings,
                       engine=self.engine)


# --------------------------------------------------------------------------- running
def analyze(input_path, out, config=None, *, overrides=(), overwrite: bool = False,
            quiet: bool = True, adopt: bool = False, scheduler: str | None = None,
            workers: int | None = None) -> Analysis:
    """Run the pipeline on ``input_path`` into folder ``out``; return the :class:`Analysis`.

    Parameters
    ----------
    input_path : str or Path
        A movie (TIFF stack, mask folder; see :func:`epitool.read_movie`).
    out : str or Path
        Output folder; re-running into it recomputes only what changed.
    config : AnalysisConfig, dict, str or Path, optional
        Settings: an :class:`AnalysisConfig`, TOML-shaped tables ``{section: {key: value}}``
        or the path of a TOML file. Sections ``input``, ``segment``, ``measure``, ``lisa``,
        ``dynamics``, ``oscillations``.
    overrides : sequence of str
        ``"stage.option=value"`` applied after ``config`` (the CLI's ``--set``).
    overwrite : bool
        Start from scratch: delete ``out`` first (needed for a folder that is not an
        analyze folder).
    quiet : bool
        No progress lines on stdout.
    adopt : bool
        Write into a non-empty folder that is not (yet) an analyze folder (``epitool demo``
        puts its simulation and movie there first).
    scheduler, workers : optional
        Run the per-frame stages (measure; contacts, LISA, Moran, correlogram; class codes
        and cluster maps) frame-parallel on Dask: on the scheduler at ``tcp://host:port``, or
        on a local cluster of ``workers`` processes of one thread each
        (:mod:`epitool.frame_parallel`: results bit-identical to the serial run, the frames
        read lazily by the workers, peak memory bounded by a function of the frame size and
        the cells, not of the number of frames). Default (and ``workers=0``): serially in this
        process; serially too, said on stdout and in ``analyze.json`` ("engine"), when
        ``dask.distributed`` is not installed. Tracking, dynamics and oscillations run in
        this process either way.
    """
    if isinstance(config, AnalysisConfig):
        cfg = config if not overrides else AnalysisConfig.from_tables(config.tables(), overrides)
    else:
        tables = load_config(config) if isinstance(config, (str, Path)) else (config or {})
        where = str(config) if isinstance(config, (str, Path)) else "analyze config"
        cfg = AnalysisConfig.from_tables(tables, overrides, where=where)
    out = Path(out)
    state_path = out / _STATE
    fresh = not (out.exists() and any(out.iterdir()))
    if not fresh and not overwrite and not state_path.is_file() and not adopt:
        check_output_dir(out, overwrite)  # raises: not an analyze folder

    with _caught() as caught:
        movie = S.read_input(input_path, cfg.input)
    read_warnings = _unique(caught)
    if (movie.labels is None and "segment" not in cfg.skip and cfg.segment.cell_diameter is None
            and cfg.segment.method != "skeleton"):
        raise InputError(f"{input_path}: the movie has no masks; give [segment] cell_diameter "
                         "in --config (or --cell-diameter) so it can be segmented")
    if not fresh and overwrite and not adopt:
        shutil.rmtree(out)
        fresh = True
    out.mkdir(parents=True, exist_ok=True)
    engine = None
    try:
        from .frame_parallel import start_engine

        engine, engine_text = start_engine(scheduler, workers, movie=movie,
                                           source=(str(input_path), cfg.input))
        if not quiet and (scheduler is not None or workers):
            print(f"epitool analyze: frames on {engine_text}", flush=True)
        return _run(input_path, out, movie, cfg, quiet, read_warnings, engine=engine,
                    engine_text=engine_text)
    except BaseException as exc:
        # a first run that failed leaves nothing behind (bad input: no partial output); an
        # interrupted one keeps the stages that had finished (they are valid and cached)
        done = (out / _STATE).is_file() and json.loads((out / _STATE).read_text())
        if fresh and not (isinstance(exc, KeyboardInterrupt) and done):
            shutil.rmtree(out, ignore_errors=True)
        raise
    finally:
        if engine is not None:
            engine.close()


def _input_key(input_path, read: S.ReadSettings) -> dict:
    inputs = dict(input_checksums(input_path))
    if read.images:
        inputs.update({f"images/{k}": v for k, v in input_checksums(read.images).items()})
    # the memory budget decides whether a stage may run, never what it computes: changing
    # it must not invalidate finished stages
    return {"files": inputs, "read": {k: v for k, v in to_dict(read).items() if k != "max_memory"}}


def release_freed_memory() -> None:
    """Hand the heap memory freed by a finished stage back to the operating system
    (glibc's ``malloc_trim``; nothing elsewhere). A stage's frame-sized temporaries, freed
    from several threads' malloc arenas, otherwise stay mapped: ~170 MB after measuring 64
    frames of 2048² whose live tables held 53 MB. Does not change any result."""
    global _TRIM
    if _TRIM is None:
        try:
            import ctypes

            _TRIM = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _TRIM = False
    if _TRIM:
        _TRIM(0)


_TRIM = None


class _Runner:
    """Runs or reads back one stage at a time and keeps the state file up to date."""

    def __init__(self, input_path, out: Path, cfg: AnalysisConfig, quiet: bool):
        from ._version import __version__

        self.out, self.cfg, self.quiet = out, cfg, quiet
        self.state_path = out / _STATE
        self.state = json.loads(self.state_path.read_text()) if self.state_path.is_file() else {}
        self.base = {"version": __version__, "input": _input_key(input_path, cfg.input)}
        self.input_path = input_path
        self.records: dict = {}

    def progress(self, label):
        """A progress callback for a stage's steps (nothing when quiet)."""
        if self.quiet:
            return None
        from .progress import Progress

        return Progress(f"epitool analyze: {label}")

    def key(self, stage, settings, uses: dict) -> str:
        return settings_key(settings, stage=stage, **self.base, uses=uses)

    def cached(self, stage, key) -> bool:
        return (self.state.get(stage, {}).get("key") == key
                and (self.out / stage / "run.json").is_file())

    def skip(self, stage, reason):
        self.records[stage] = {"status": "skipped", "reason": reason}

    def run(self, stage, settings, key, compute, write, read_back, movie):
        """Compute-and-write, or read back a cached stage; returns the stage result."""
        folder = self.out / stage
        if self.cached(stage, key):
            prev = self.state[stage]
            # the warnings of the run that computed it (its run.json): still true of its result
            earlier = json.loads((folder / "run.json").read_text()).get("warnings", [])
            self.records[stage] = {"status": "cached", "seconds": 0.0, "cpu_seconds": 0.0,
                                   "earlier": {"finished": prev.get("finished"),
                                               "seconds": prev.get("seconds")},
                                   "warnings": list(earlier)}
            if not self.quiet:
                print(f"epitool analyze: {stage}: unchanged, not recomputed")
            return read_back(folder)
        t0, c0 = time.perf_counter(), time.process_time()
        self.records[stage] = {"status": "running"}
        if not self.quiet:
            print(f"epitool analyze: {stage}: running ...", flush=True)
        try:
            with _caught() as caught:     # warnings the stage did not collect itself
                result = compute()
            found = _unique([*getattr(result, "warnings", ()), *caught])
            self.warn(stage, found)
            rec = RunRecord(stage, {"input": str(self.input_path), "read": to_dict(self.cfg.input),
                                    stage: to_dict(settings)}, seed=getattr(settings, "seed", None))
            rec.data["inputs"] = self.base["input"]["files"]
            rec.note_movie(movie)
            with staged_output(folder, overwrite=True) as staging:
                with _caught() as caught:
                    notes = write(result, staging)
                later = [m for m in _unique(caught) if m not in found]
                self.warn(stage, later)
                found += later
                rec.note("warnings", list(found))
                for k, v in notes.items():
                    rec.note(k, v)
                rec.data["stages"][stage] = round(time.perf_counter() - t0, 6)
                rec.write(staging)
        except InputError as exc:
            raise exc.in_stage(stage) from None   # keeps option references: --set stage.option on the CLI
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        release_freed_memory()
        self.state[stage] = {"key": key, "settings": to_dict(settings), "seconds": round(dt, 3),
                             "finished": time.strftime("%Y-%m-%d %H:%M:%S")}
        write_json(self.state, self.state_path)
        self.records[stage] = {"status": "computed", "seconds": round(dt, 3), "cpu_seconds": round(cpu, 3),
                               "warnings": list(found)}
        return result

    def warn(self, stage, messages) -> None:
        """Each warning once on stderr, ``epitool analyze: warning: [stage] ...``, options in
        the syntax of ``epitool analyze`` (nothing when quiet)."""
        if not self.quiet:
            for msg in messages:
                print(f"epitool analyze: warning: {warning_line(msg, stage)}", file=sys.stderr)


def _caught():
    """Record every warning of a block (``always``: a repeated warning is seen each time)."""
    import warnings

    class _Catch:
        def __enter__(self):
            self._cm = warnings.catch_warnings(record=True)
            self.list = self._cm.__enter__()
            warnings.simplefilter("always")
            return self.list

        def __exit__(self, *exc):
            return self._cm.__exit__(*exc)

    return _Catch()


def _unique(items) -> list:
    """Warnings (``warnings.WarningMessage``, warnings or texts) as :class:`~epitool.stages.StageWarning`
    texts, each once, in order."""
    out: list = []
    for it in items:
        m = S.StageWarning(getattr(it, "message", it))
        if m not in out:
            out.append(m)
    return out


def warning_line(message, stage: str | None = None) -> str:
    """A warning as one line in the syntax of ``epitool analyze``: ``[stage]`` first, the
    stage's options as ``--set stage.option=value``, the input's as flags."""
    from dataclasses import fields

    msg = message if isinstance(message, S.StageWarning) else S.StageWarning(message)
    text = msg.render("set", flag_of=S.flag_of, stage=stage,
                      input_options={f.name for f in fields(S.ReadSettings)})
    return " ".join(text.split())


def _movie_info(movie) -> dict:
    return {"shape": list(movie.shape), "pixel_size": movie.pixel_size,
            "frame_interval": movie.frame_interval, "space_unit": movie.space_unit,
            "time_unit": movie.time_unit, "length_unit": movie.length_unit,
            "duration_unit": movie.duration_unit, "channels": sorted(movie.images),
            "periodic": bool(movie.periodic)}


def _record(input_path, movie, records, state="complete", error=None, input_warnings=(),
            engine=None) -> dict:
    rec = {"input": str(input_path), "stages": records, "movie": repr(movie),
           "movie_info": _movie_info(movie), "state": state,
           "finished": time.strftime("%Y-%m-%d %H:%M:%S"), "input_warnings": list(input_warnings)}
    if engine is not None:   # what ran the per-frame stages (and, on Dask, which worker ran what)
        rec["engine"] = engine
    if error:
        rec["error"] = error
    return rec


def _run(input_path, out: Path, movie, cfg: AnalysisConfig, quiet: bool, read_warnings=(),
         engine=None, engine_text: str = "serial (this process)") -> Analysis:
    """Run every stage; on a failure or an interrupt, the report and ``analyze.json`` say
    which stages completed, which failed and which did not run, then the error goes on.
    ``read_warnings`` (those of reading the input) are printed and recorded with them."""
    from .report import write_report

    r = _Runner(input_path, out, cfg, quiet)
    r.input_warnings = list(read_warnings)
    r.warn(None, r.input_warnings)

    def engine_record():
        return engine.record() if engine is not None else {"engine": engine_text}
    try:
        analysis = _run_stages(r, input_path, out, movie, cfg, engine)
    except BaseException as exc:
        interrupted = isinstance(exc, KeyboardInterrupt)
        for stage, rec in r.records.items():
            if rec.get("status") == "running":
                rec.update(status="interrupted" if interrupted else "failed", error=str(exc))
        for stage in STAGES:
            r.records.setdefault(stage, {"status": "not run"})
        rec = _record(input_path, movie, r.records, "was interrupted" if interrupted else "failed",
                      None if interrupted else str(exc), r.input_warnings, engine_record())
        if any(v.get("status") in ("computed", "cached") for v in r.records.values()):
            write_report(out, rec)
            write_json(rec, out / "analyze.json")
        raise
    analysis = replace(analysis, engine=engine_record())
    write_report(out, analysis.summary())
    write_json(analysis.summary(), out / "analyze.json")
    return analysis


def _run_stages(r, input_path, out: Path, movie, cfg: AnalysisConfig, engine=None) -> "Analysis":
    results: dict = {}
    uses: dict = {}          # stage -> key, for the stages downstream
    if movie.labels is None:
        s = cfg.segment
        key = r.key("segment", s, {})
        seg = r.run("segment", s, key, lambda: S.run_segment(movie, s), S.write_segment,
                    lambda f: S.read_segment(f, movie, s), movie)
        results["segment"] = seg
        movie = seg.movie
        uses["segment"] = key
    upstream = dict(uses)

    def skip_for_frames(stage) -> bool:
        need = MIN_FRAMES.get(stage, 1)
        if stage in cfg.skip:
            r.skip(stage, "skip = true in the config")
            return True
        if movie.n_frames < need:
            r.skip(stage, f"needs at least {need} frames; the movie has {movie.n_frames}")
            return True
        return False

    meas = None
    if not skip_for_frames("measure"):
        s = cfg.measure
        key = r.key("measure", s, upstream)
        meas = r.run("measure", s, key, lambda: S.run_measure(movie, s, engine=engine), S.write_measure,
                     lambda f: S.read_measure(f, movie, s), movie)
        results["measure"] = meas
        uses["measure"] = key

    if not skip_for_frames("lisa"):
        s = cfg.lisa
        if s.value is None:
            s = replace(s, value=S.default_value(movie))
        dep = dict(upstream)
        cells, cells_min = None, None
        if meas is not None:
            cells, cells_min = meas.cells, cfg.measure.min_area
            dep["measure"] = uses["measure"]
        key = r.key("lisa", s, dep)
        results["lisa"] = r.run("lisa", s, key,
                                lambda: S.run_lisa(movie, cells, s, cells_min_area=cells_min,
                                                   progress=r.progress("lisa"), engine=engine),
                                lambda res, f: S.write_lisa(res, f, movie=movie,
                                                            progress=r.progress("lisa: writing"),
                                                            engine=engine),
                                lambda f: S.read_lisa(f, movie, s), movie)
        # written; no later stage reads them (the summary needs lisa and moran)
        S.release_tables(results["lisa"], out / "lisa", ("contacts", "cells"))

    if not skip_for_frames("dynamics"):
        s = cfg.dynamics
        if s.periodic is None:
            s = replace(s, periodic=bool(movie.periodic))
        dep = dict(upstream)
        cells = None
        if meas is not None and s.min_area == cfg.measure.min_area:
            cells = meas.cells
            dep["measure"] = uses["measure"]
        key = r.key("dynamics", s, dep)
        results["dynamics"] = r.run("dynamics", s, key, lambda: S.run_dynamics(movie, s, cells=cells),
                                    lambda res, f: S.write_dynamics(res, f, movie=movie),
                                    lambda f: S.read_dynamics(f, s), movie)
        S.release_tables(results["dynamics"], out / "dynamics", ("tracks",))

    if not skip_for_frames("oscillations"):
        s = cfg.oscillations
        if s.channel is None and s.value is None:
            s = replace(s, **S.default_signal(movie))
        key = r.key("oscillations", s, upstream)
        results["oscillations"] = r.run("oscillations", s, key, lambda: S.run_oscillations(movie, s),
                                        S.write_oscillations, lambda f: S.read_oscillations(f, s), movie)

    _write_summary(out, movie, results)
    return Analysis(str(input_path), out, movie, cfg, r.records, **results,
                    input_warnings=tuple(r.input_warnings))


def _write_summary(out: Path, movie, results: dict) -> None:
    """``summary/``: the report's summary table and the speed-by-class comparison (from the
    results in memory, which equal the tables on disk)."""
    from . import plots
    from .output import write_table
    from .summary import speed_by_class, summary_table

    folder = out / "summary"
    folder.mkdir(exist_ok=True)
    for old in folder.iterdir():    # nothing from an earlier run survives here
        if old.is_file():
            old.unlink()
    lisa, dyn, osc, meas = (results.get(k) for k in ("lisa", "dynamics", "oscillations", "measure"))
    classes = None
    if lisa is not None and dyn is not None and dyn.velocities is not None and "label" in dyn.velocities.columns:
        per_cell, classes = speed_by_class(dyn.velocities, lisa.lisa)
        if len(classes):
            write_table(classes, folder / "speed_by_class")
            unit = f"{dyn.space_unit}/{dyn.time_unit}"
            plots.save(plots.by_class(per_cell["speed"], per_cell["cluster"], label=f"cell speed ({unit})"),
                       folder / "speed_by_class.png")
    table = summary_table(movie_info=_movie_info(movie) | {"space_unit": movie.length_unit,
                                                           "time_unit": movie.duration_unit},
                          cells=None if meas is None else meas.cells,
                          moran=None if lisa is None else lisa.moran,
                          lisa=None if lisa is None else lisa.lisa,
                          lag_statistics=None if dyn is None else dyn.lag_statistics,
                          tiles=None if osc is None else osc.tiles, speed_classes=classes)
    write_table(table, folder / "summary")


# --------------------------------------------------------------------------- many movies
def _movie_names(inputs) -> list[str]:
    """A folder name per input: its file stem (``_masks``/``_labels`` dropped), numbered when
    two inputs would share one."""
    names, seen = [], {}
    for p in inputs:
        stem = Path(p).name.split(".")[0]
        for tail in ("_masks", "_labels", "_mask", "_label"):
            if stem.endswith(tail) and len(stem) > len(tail):
                stem = stem[:-len(tail)]
        k = seen.get(stem, 0)
        seen[stem] = k + 1
        names.append(stem if k == 0 else f"{stem}-{k + 1}")
    return names


def _analyze_one(task: dict) -> dict:
    """One movie of :func:`analyze_many` (a Dask task: plain data in, plain data out)."""
    import time as _time

    t0, c0 = _time.perf_counter(), _time.process_time()
    row = {"movie": task["name"], "input": task["input"], "status": "done", "error": ""}
    try:
        a = analyze(task["input"], task["out"], config=task["config"], overrides=task["overrides"],
                    overwrite=task["overwrite"], quiet=True)
        row["stages"] = ", ".join(f"{k} {v['status']}" for k, v in a.stages.items())
    except (InputError, OSError, ValueError) as exc:   # one bad movie does not stop the others
        row.update(status="failed", error=" ".join(str(exc).split())[:300])
    row["seconds"] = round(_time.perf_counter() - t0, 3)
    row["cpu_seconds"] = round(_time.process_time() - c0, 3)
    return row


def analyze_many(inputs, out, config=None, *, overrides=(), scheduler: str | None = None,
                 workers: int | None = None, overwrite: bool = False, quiet: bool = True):
    """:func:`analyze` of several movies, one report each in ``out/<movie>/``, in parallel
    on Dask; writes ``out/movies.parquet`` (one row per movie: status, timings and the
    headline ``number`` of every summary quantity as a column) and ``out/index.html``.

    ``scheduler`` is a Dask scheduler address; otherwise a local cluster of ``workers``
    processes (default: the cores; ``workers=0``: serially in this process, as without
    ``dask.distributed``). A movie that fails is recorded with its one-line error and the
    others go on; re-running recomputes only what changed in each report. Returns the table.
    """
    import pandas as pd

    from .cluster import close, connect, import_distributed
    from .output import write_table

    inputs = [str(p) for p in inputs]
    if not inputs:
        raise InputError("INPUT: give at least one movie")
    cfg = config
    if isinstance(config, (str, Path)):
        cfg = load_config(config)
    if not isinstance(cfg, AnalysisConfig):   # every value checked before anything runs
        AnalysisConfig.from_tables(cfg or {}, overrides)
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not (out / "movies.parquet").is_file() and not overwrite:
        check_output_dir(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [{"name": n, "input": p, "out": str(out / n), "config": cfg, "overrides": list(overrides),
              "overwrite": overwrite} for n, p in zip(_movie_names(inputs), inputs)]
    distributed = import_distributed() if workers != 0 or scheduler else None
    if distributed is None and scheduler:
        raise InputError("--scheduler needs dask.distributed: pip install \"epitool[dask]\"")
    rows = []
    if distributed is None or workers == 0:
        engine = "serial (this process)"
        if workers != 0 and not quiet:
            print("epitool analyze: dask.distributed is not installed: movies run one after another")
        for t in tasks:
            rows.append(_analyze_one(t))
            if not quiet:
                print(f"epitool analyze: {rows[-1]['movie']}: {rows[-1]['status']} "
                      f"({len(rows)}/{len(tasks)})", flush=True)
    else:
        client, cluster, engine = connect(distributed, scheduler, workers)
        try:
            futures = client.map(_analyze_one, tasks, pure=False)
            for fut in distributed.as_completed(futures):
                rows.append(fut.result())
                if not quiet:
                    print(f"epitool analyze: {rows[-1]['movie']}: {rows[-1]['status']} "
                          f"({len(rows)}/{len(tasks)})", flush=True)
        finally:
            close(client, cluster)
    order = {t["name"]: i for i, t in enumerate(tasks)}
    rows.sort(key=lambda r: order[r["movie"]])
    for r in rows:
        summ = out / r["movie"] / "summary" / "summary.parquet"
        if r["status"] == "done" and summ.is_file():
            for q in pd.read_parquet(summ).itertuples():
                r[q.quantity] = q.number
    table = pd.DataFrame(rows)
    write_table(table, out / "movies.parquet")
    from .report import write_movies_page

    write_movies_page(out, table, engine)
    return table


__all__ = ["analyze", "analyze_many", "Analysis", "AnalysisConfig", "load_config", "config_help",
           "STAGES"]
