"""Scenes: everything a synthetic experiment needs, as TOML and as dataclasses.

A scene file has the tables ``[tissue]``, ``[mechanics]``, ``[topology]``, ``[run]``,
``[record]`` and ``[effects.<name>]`` (one per effect; only the listed effects are
simulated). Every field has a default (the paper's parameters, docs/design.md §5), so the
smallest scene is an empty file. Any field can be overridden with ``"section.key=value"``
strings (the CLI's ``--set``), the value parsed as a TOML value
(``--set tissue.cells=1000 --set run.method='"heun"'``; bare words are taken as strings).

Units: model length (``sqrt`` of the mean cell area at density 1) and model time
(1 unit = 2 min, docs/design.md §5).
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

try:
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib

from epitool.errors import InputError

from .registry import EFFECTS


@dataclass
class Tissue:
    """Initial condition: ``cells`` cells at ``density`` (cells per unit area) in a box of
    aspect ``Lx/Ly``; ``initial`` is ``"voronoi"`` (random points, ``lloyd`` Lloyd
    iterations) or ``"hexagonal"`` (honeycomb, generators displaced by ``noise`` lattice
    spacings). ``seed`` defaults to ``run.seed``."""

    cells: int = 100
    density: float = 1.0
    aspect: float = 1.0
    initial: str = "voronoi"
    noise: float = 0.0
    lloyd: int = 2
    seed: int | None = None


@dataclass
class Mechanics:
    """Vertex-model energy (S46): ``K``, ``Gamma``, preferred area ``A0`` and preferred
    shape index ``p0`` (``P0 = p0 sqrt(A0)``), friction ``zeta``. Identical for all cells
    at start; per-cell arrays in the state."""

    K: float = 1.2
    Gamma: float = 0.38
    A0: float = 1.0
    p0: float = 3.9
    zeta: float = 1.0
    t2_area: float | None = None  # T2 extrusion below this area; None: 0.05 with division, else off (epimodel.simulate.t2_area)


@dataclass
class Topology:
    """T1 when an edge is shorter than ``t1_threshold``; the new edge is ``t1_length``
    long (default 1.5 x threshold). ``t1_every``: T1 pass every k steps (0 = never).
    ``check_every``: node-switch repair, cheap invariants, re-wrapping and centroid
    tracking every k steps (cells must move less than half a box length in between)."""

    t1_threshold: float = 0.04
    t1_length: float | None = None
    t1_every: int = 1
    check_every: int = 50


@dataclass
class Run:
    """``steps`` steps of ``dt``; ``method`` ``"euler"`` or ``"heun"``; ``guard``: the run
    stops with an error naming a safe dt when a vertex would move more than
    ``guard x t1_threshold`` in one step -- unless ``substeps`` > 1 (Euler, one thread):
    then such a step is split into up to ``substeps`` mechanical sub-steps (forces
    re-evaluated; T1s, effect updates and random numbers stay once per step, so runs remain
    reproducible) and the run stops only if even that is not enough. ``threads`` > 1 runs geometry, forces and the
    Euler move threaded (forces in gather form: results are identical for any thread
    count > 1, and differ from the serial scatter only by summation order, ~1e-16 per
    step; when two edges of one cell are below the T1 threshold at once, that rounding can
    change which T1 is done first, and the runs then part by a T1 -- tests compare 1 and 2
    threads over runs without such ties); T1s and checks stay serial, and effects without a
    per-cell form (see docs/model.md) too. Speed: benchmarks/bench_model.py table 7."""

    steps: int = 1000
    dt: float = 0.01
    method: str = "euler"
    seed: int = 0
    guard: float = 1.0
    threads: int = 1
    substeps: int = 1


@dataclass
class Record:
    """Record a frame every ``every`` steps (and at step 0); ``chunk`` frames per file;
    ``polygons``: store cell outlines (needed for rendering); ``checkpoint``: write a
    checkpoint at every chunk boundary."""

    every: int = 100
    chunk: int = 50
    polygons: bool = True
    checkpoint: bool = True


SECTIONS = {"tissue": Tissue, "mechanics": Mechanics, "topology": Topology, "run": Run,
            "record": Record}


@dataclass
class Scene:
    """A synthetic experiment: initial tissue, mechanics, topology, run, recording, effects.

    Build one with :meth:`from_toml` or :meth:`from_dict` (both validate it); the constructor
    itself does not validate. Every key has a default (the paper's parameters), so
    ``Scene.from_dict({})`` is a valid scene: 100 cells, no effects.

    Attributes
    ----------
    tissue, mechanics, topology, run, record : Tissue, Mechanics, Topology, Run, Record
        The scene file's sections (see each class for its keys).
    effects : dict
        ``{name: Effect instance}`` in file order (the order of the stepper's kernel calls
        and of the noise columns); names are keys of :data:`epimodel.registry.EFFECTS`.
    source : str
        Where the scene came from (a file path), used to prefix error messages.
    """

    tissue: Tissue = field(default_factory=Tissue)
    mechanics: Mechanics = field(default_factory=Mechanics)
    topology: Topology = field(default_factory=Topology)
    run: Run = field(default_factory=Run)
    record: Record = field(default_factory=Record)
    effects: dict = field(default_factory=dict)  # name -> Effect instance, in file order
    source: str = "<scene>"

    # ---- construction ------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict, source: str = "<scene>", overrides=()) -> "Scene":
        """Build and validate a scene from a parsed scene file.

        Parameters
        ----------
        d : dict
            ``{section: {key: value}}`` as read from TOML, with the effects under
            ``d["effects"][name]`` (a table of parameters, or ``true`` for the defaults).
            Not modified.
        source : str
            Name for error messages (a file path).
        overrides : iterable of str
            ``"section.key=value"`` strings applied before validation (the value parsed as a
            TOML value, bare words as strings), e.g. ``"effects.motility.v0=0.3"``.

        Returns
        -------
        Scene

        Raises
        ------
        epitool.errors.InputError
            Unknown section, key or effect, a value of the wrong type, or a value out of
            range (one line naming the key).
        """
        d = copy.deepcopy(d)
        for ov in overrides:
            _apply_override(d, ov, source)
        # [sweep] names the summaries of `epitool sweep` (model/sweep.py); a run ignores it
        unknown = set(d) - set(SECTIONS) - {"effects", "sweep"}
        if unknown:
            raise InputError(f"{source}: unknown scene section(s) {sorted(unknown)}; "
                             f"expected {sorted(SECTIONS) + ['effects']}")
        kw = {}
        for name, klass in SECTIONS.items():
            kw[name] = _build(klass, d.get(name, {}), f"{source} [{name}]")
        effects = {}
        for ename, params in (d.get("effects") or {}).items():
            if ename not in EFFECTS:
                raise InputError(f"{source}: unknown effect {ename!r}; available: {sorted(EFFECTS)}")
            if params is True:
                params = {}
            if not isinstance(params, dict):
                raise InputError(f"{source}: [effects.{ename}] must be a table of parameters")
            effects[ename] = _build(EFFECTS[ename], params, f"{source} [effects.{ename}]")
        s = cls(**kw, effects=effects, source=source)
        s.validate()
        return s

    @classmethod
    def from_toml(cls, path, overrides=()) -> "Scene":
        """Read and validate a scene file.

        Parameters
        ----------
        path : str or os.PathLike
            The TOML file.
        overrides : iterable of str
            ``"section.key=value"`` strings, as for :meth:`from_dict` (the CLI's ``--set``).

        Returns
        -------
        Scene

        Raises
        ------
        epitool.errors.InputError
            The file is missing or not valid TOML, or :meth:`from_dict` refuses its content.
        """
        path = Path(path)
        return cls.from_dict(read_scene_table(path), source=str(path), overrides=overrides)

    def to_dict(self) -> dict:
        """The scene as a scene-file dict (the inverse of :meth:`from_dict`).

        Returns
        -------
        dict
            ``{section: {key: value}}`` with every key (``None`` values, i.e. derived
            defaults, left out) and ``"effects": {name: {parameter: value}}``.
        """
        d = {name: {k: v for k, v in asdict(getattr(self, name)).items() if v is not None}
             for name in SECTIONS}
        d["effects"] = {n: e.scene_params() for n, e in self.effects.items()}
        return d

    def to_toml(self) -> str:
        """The scene as TOML text, read back by :meth:`from_dict` into the same scene.

        Returns
        -------
        str
            One table per section, then one ``[effects.<name>]`` table per effect.
        """
        lines = []
        for name, sec in self.to_dict().items():
            if name == "effects":
                for en, params in sec.items():
                    lines.append(f"[effects.{en}]")
                    lines += [f"{k} = {_toml_value(v)}" for k, v in params.items()]
                    lines.append("")
                continue
            lines.append(f"[{name}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in sec.items()]
            lines.append("")
        return "\n".join(lines)

    def with_overrides(self, *overrides) -> "Scene":
        """A new, validated scene with ``"section.key=value"`` overrides applied.

        Parameters
        ----------
        *overrides : str
            As for :meth:`from_dict`.

        Returns
        -------
        Scene
            ``self`` is unchanged.
        """
        return Scene.from_dict(self.to_dict(), self.source, overrides)

    # ---- derived -----------------------------------------------------------------
    @property
    def P0(self) -> float:
        """Preferred perimeter ``p0 sqrt(A0)`` (model length units)."""
        return self.mechanics.p0 * math.sqrt(self.mechanics.A0)

    @property
    def t1_length(self) -> float:
        """Length of the edge a T1 creates: ``topology.t1_length``, default 1.5 x threshold."""
        t = self.topology
        return t.t1_length if t.t1_length is not None else 1.5 * t.t1_threshold

    @property
    def tissue_seed(self) -> int:
        """Seed of the initial tissue: ``tissue.seed``, default ``run.seed``."""
        return self.tissue.seed if self.tissue.seed is not None else self.run.seed

    def validate(self) -> None:
        """Check every value and every effect (``Effect.validate``, then ``validate_scene``).

        Raises
        ------
        epitool.errors.InputError
            The first invalid value, in one line naming its ``section.key``.
        """
        t, m, top, r, rec = self.tissue, self.mechanics, self.topology, self.run, self.record
        src = self.source
        if t.initial not in ("voronoi", "hexagonal"):
            raise InputError(f"{src}: tissue.initial must be 'voronoi' or 'hexagonal', not {t.initial!r}")
        if t.cells < 4:
            raise InputError(f"{src}: tissue.cells must be >= 4 (got {t.cells})")
        for name, v in (("tissue.density", t.density), ("tissue.aspect", t.aspect),
                        ("mechanics.zeta", m.zeta), ("run.dt", r.dt), ("run.guard", r.guard),
                        ("topology.t1_threshold", top.t1_threshold)):
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{src}: {name} must be a finite number > 0 (got {v})")
        for name, v in (("mechanics.K", m.K), ("mechanics.Gamma", m.Gamma), ("mechanics.A0", m.A0),
                        ("mechanics.p0", m.p0), ("tissue.noise", t.noise)):
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"{src}: {name} must be a finite number >= 0 (got {v})")
        if self.t1_length <= top.t1_threshold:
            raise InputError(f"{src}: topology.t1_length ({self.t1_length}) must exceed "
                             f"t1_threshold ({top.t1_threshold}) or T1s would repeat")
        if r.method not in ("euler", "heun"):
            raise InputError(f"{src}: run.method must be 'euler' or 'heun', not {r.method!r}")
        if r.substeps < 1:
            raise InputError(f"{src}: run.substeps must be >= 1 (got {r.substeps})")
        if r.threads < 1:
            raise InputError(f"{src}: run.threads must be >= 1 (got {r.threads})")
        for name, v in (("run.steps", r.steps), ("record.every", rec.every), ("record.chunk", rec.chunk)):
            if v < (0 if name == "run.steps" else 1):
                raise InputError(f"{src}: {name} must be a positive integer (got {v})")
        self._validate_limits()
        for e in self.effects.values():
            e.validate()
        for e in self.effects.values():  # cross-effect checks and inherited parameters
            e.validate_scene(self)

    def _validate_limits(self) -> None:
        """Values at and beyond their limits, refused before the run (issue 22): negative
        counts and seeds, a box too thin or cells too small for the T1 threshold, forces
        that overflow float64, more threads than cores, and a tissue whose estimated memory
        exceeds the budget (:func:`estimated_memory`, :mod:`epitool.limits`)."""
        t, m, top, r, rec = self.tissue, self.mechanics, self.topology, self.run, self.record
        src = self.source
        for name, v, lo in (("tissue.lloyd", t.lloyd, 0), ("topology.t1_every", top.t1_every, 0),
                            ("topology.check_every", top.check_every, 0), ("run.seed", r.seed, 0)):
            if v < lo:
                raise InputError(f"{src}: {name} must be an integer >= {lo} (got {v})")
        if t.seed is not None and t.seed < 0:
            raise InputError(f"{src}: tissue.seed must be an integer >= 0 (got {t.seed})")
        if t.lloyd > MAX_LLOYD:
            raise InputError(f"{src}: tissue.lloyd = {t.lloyd} Lloyd iterations; at most {MAX_LLOYD} "
                             "(a few already make the tissue regular)")
        if self.t1_length is not None and not math.isfinite(self.t1_length):
            raise InputError(f"{src}: topology.t1_length must be finite (got {self.t1_length})")
        # the periodic box must hold >= 2 cells across each side (a cell may not touch its
        # own periodic image): Ly / d = sqrt(N / aspect), Lx / d = sqrt(N aspect)
        if t.cells / t.aspect < 4 or t.cells * t.aspect < 4:
            raise InputError(f"{src}: tissue.aspect = {t.aspect:g} with {t.cells} cells makes a box "
                             "less than 2 cells across; use an aspect between "
                             f"{4 / t.cells:.3g} and {t.cells / 4:.3g}, or more cells")
        # the edge of a regular hexagon of area 1/density; T1s need edges longer than t1_length
        edge = math.sqrt(2.0 / (3.0 * math.sqrt(3.0) * t.density))
        if not edge > self.t1_length:
            raise InputError(f"{src}: at tissue.density = {t.density:g} the cells' edges are ~{edge:.3g} "
                             f"long, not longer than the T1 edge topology.t1_length = {self.t1_length:g} "
                             "(threshold {0:g}): every edge would flip; lower the density or the "
                             "threshold".format(top.t1_threshold))
        # forces: K A0^(3/2) + Gamma P0 per vertex (their squares must stay finite too)
        force = m.K * m.A0 ** 1.5 + m.Gamma * self.P0
        step = r.dt * force / m.zeta
        if not (math.isfinite(force) and force < MAX_FORCE and math.isfinite(step)):
            raise InputError(f"{src}: mechanics K = {m.K:g}, Gamma = {m.Gamma:g}, A0 = {m.A0:g}, "
                             f"p0 = {m.p0:g} make forces of ~{force:.3g}, beyond float64 arithmetic "
                             f"(at most {MAX_FORCE:g}); rescale the units")
        if not math.isfinite(r.dt / m.zeta) or r.dt / m.zeta > 1e100:
            raise InputError(f"{src}: run.dt / mechanics.zeta = {r.dt / m.zeta:.3g} is beyond float64 "
                             "arithmetic; rescale the units")
        cores = os.cpu_count() or 1
        if r.threads > cores:
            raise InputError(f"{src}: run.threads = {r.threads} exceeds the {cores} CPU cores of this "
                             f"machine (more threads only slow the run); use run.threads <= {cores}")
        need = estimated_memory(self)
        from epitool.limits import format_bytes, memory_budget

        budget = memory_budget(None)
        if need > budget.bytes:
            raise InputError(f"{src}: tissue.cells = {t.cells} needs an estimated {format_bytes(need)} "
                             f"({SIM_BYTES_PER_CELL} B per cell, {RECORD_BYTES_PER_CELL_FRAME} B per "
                             f"cell and recorded frame of a chunk of {rec.chunk}), over "
                             f"{budget.describe()}; use fewer cells")


#: memory of a run per cell: mesh, per-cell state, workspace and stepping (marginal VmHWM
#: between 20,000 and 80,000 cells with motility: 1.85 KB per cell), rounded up
SIM_BYTES_PER_CELL = 2048
#: memory per cell and frame of a recording chunk held before it is written (outlines of
#: ~6 vertices x 2 coordinates x 8 B, centroid, ids and per-cell fields), rounded up
RECORD_BYTES_PER_CELL_FRAME = 160
#: at most this many Lloyd iterations (each one a periodic Voronoi tessellation)
MAX_LLOYD = 1000
#: forces beyond this overflow float64 when squared and summed
MAX_FORCE = 1e100


def estimated_memory(scene: "Scene") -> int:
    """Bytes a run of ``scene`` is expected to hold at its peak: the tissue
    (:data:`SIM_BYTES_PER_CELL`) and one recording chunk
    (:data:`RECORD_BYTES_PER_CELL_FRAME` per cell and frame). Divisions grow the tissue; the
    estimate is of the initial one."""
    n = int(scene.tissue.cells)
    frames = max(1, min(int(scene.record.chunk), int(scene.run.steps) // max(1, int(scene.record.every)) + 1))
    return n * (SIM_BYTES_PER_CELL + RECORD_BYTES_PER_CELL_FRAME * frames)


def _build(klass, values: dict, where: str):
    if not isinstance(values, dict):
        raise InputError(f"{where}: expected a table, got {values!r}")
    names = {f.name: f for f in fields(klass)}
    bad = set(values) - set(names)
    if bad:
        raise InputError(f"{where}: unknown key(s) {sorted(bad)}; known: {sorted(names)}")
    kw = {}
    for k, v in values.items():
        default = names[k].default
        try:
            if isinstance(default, bool):
                if not isinstance(v, bool):
                    raise TypeError
            elif isinstance(default, int) and not isinstance(default, bool):
                if isinstance(v, float) and v.is_integer():
                    v = int(v)
                if not isinstance(v, int) or isinstance(v, bool):
                    raise TypeError
            elif isinstance(default, float) or (default is None and k != "seed"):
                if isinstance(v, bool):
                    raise TypeError
                v = float(v)
            elif k == "seed" and v is not None:
                v = int(v)
        except (TypeError, ValueError):
            raise InputError(f"{where}: {k} = {v!r} has the wrong type "
                             f"(expected {type(default).__name__})") from None
        kw[k] = v
    return klass(**kw)


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _apply_override(d: dict, ov: str, source: str) -> None:
    if "=" not in ov:
        raise InputError(f"--set {ov!r}: expected section.key=value")
    key, text = ov.split("=", 1)
    parts = [p.strip() for p in key.strip().split(".") if p.strip()]
    if len(parts) < 2:
        raise InputError(f"--set {ov!r}: the key must be section.key (e.g. tissue.cells)")
    node = d
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise InputError(f"--set {ov!r}: {p} is not a table")
    node[parts[-1]] = _parse_value(text.strip())


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(v)


def read_scene_table(path) -> dict:
    """The TOML tables of a scene file (one-line errors for a missing file or bad TOML)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"scene file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
