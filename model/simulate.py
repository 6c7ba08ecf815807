"""The simulation driver: state, recording, checkpoint/resume.

:func:`simulate` builds the initial tissue, compiles the stepper for exactly the listed
effects and integration method, advances it in blocks of at most ``record.every`` steps,
records a frame at step 0 and every ``record.every`` steps, writes ``record.chunk`` frames
per chunk file and a checkpoint at every chunk boundary.

Randomness: one ``numpy.random.Generator`` (PCG64) seeded by ``run.seed`` draws the
effects' normals for each block (shape (steps, cells, k)); its state is checkpointed, and
blocks are aligned to multiples of ``record.every`` from step 0, so a resumed run is
bit-identical to an uninterrupted one. The tissue is built from ``tissue.seed`` (default:
``run.seed``), effect fields are initialised from the run generator.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import numpy as np

from epitool.errors import InputError

from . import kernels as _k
from .mechanics import Workspace, mesh_arrays
from .mesh import Mesh, check_invariants, hexagonal_mesh, voronoi_mesh
from .observables import cell_observables, polygon_distribution
from .scene import Scene
from .stepper import effect_args, get_stepper
from .store import FrameWriter, Trajectory, _atomic_savez


class StepSizeError(InputError):
    """A vertex would move more than the guard distance in one step."""


class SimulationError(RuntimeError):
    """An invariant of the mesh was violated during a run."""


_MAX_NOISE = 4_000_000  # normals drawn per block at most (memory bound)

#: ``mechanics.t2_area`` of a scene with division that does not set it: a cell whose area
#: falls below this (5 % of the preferred area at A0 = 1; cells of the crowded Figure 1
#: tissues have areas ~0.3-0.5) is extruded. Scenes without division default to 0 (off).
DEFAULT_T2_AREA = 0.05


def t2_area(scene: Scene) -> float:
    """The T2 extrusion threshold of ``scene``: ``mechanics.t2_area`` if set, else
    :data:`DEFAULT_T2_AREA` for a scene with division and 0 (off) for one without.

    At every upkeep (every ``topology.check_every`` steps) a cell whose area is below it, or
    not positive (turned inside out by a repair), is removed by a T2 transition
    (:func:`epimodel.mesh.extrude_cells`): collapsed to a vertex, its neighbours joined there
    and sharing its area; event kind ``t2``, per-frame count ``n_t2``.

    Raises
    ------
    epitool.errors.InputError
        The value is negative or not finite.
    """
    v = getattr(scene.mechanics, "t2_area", None)
    if v is None:
        return DEFAULT_T2_AREA if any(e.name == "division" for e in scene.effects.values()) else 0.0
    v = float(v)
    if not (math.isfinite(v) and v >= 0):
        raise InputError(f"{scene.source}: mechanics.t2_area must be a finite number >= 0 "
                         f"(0 = no T2 extrusion; got {v})")
    return v


def initial_mesh(scene: Scene) -> Mesh:
    t = scene.tissue
    if t.initial == "voronoi":
        return voronoi_mesh(t.cells, t.density, t.aspect, seed=scene.tissue_seed, lloyd=t.lloyd)
    return hexagonal_mesh(t.cells, t.density, t.aspect, noise=t.noise, seed=scene.tissue_seed)


class State:
    """Everything that evolves: the mesh, per-cell parameters, effect fields, the RNG,
    step and trackers. ``save``/``load`` round-trip it exactly."""

    def __init__(self, scene: Scene, mesh: Mesh | None = None):
        self.scene = scene
        self.mesh = mesh if mesh is not None else initial_mesh(scene)
        C = self.mesh.n_cells
        m = scene.mechanics
        self.K = np.full(C, float(m.K))
        self.A0 = np.full(C, float(m.A0))
        self.G = np.full(C, float(m.Gamma))
        self.P0 = np.full(C, float(scene.P0))
        self.rng = np.random.default_rng(scene.run.seed)
        self.fields = {}
        for i, (name, eff) in enumerate(scene.effects.items()):
            for k, v in eff.init_fields(C, self.rng).items():
                self.fields[f"e{i}_{k}"] = np.ascontiguousarray(v, dtype=np.float64)
        self.step = 0
        self.frame = 0
        self.ws = Workspace(self.mesh)
        self.counters = np.zeros(5, dtype=np.int64)  # T1s, node switches, error step, error kind, sub-stepped steps
        self.last_counters = np.zeros(2, dtype=np.int64)
        self.t2 = np.zeros(2, dtype=np.int64)  # T2 extrusions: total, total at the last frame
        from .mechanics import geometry

        geometry(self.mesh, self.ws)
        self.cen_prev = np.empty((C, 2))
        _k._centroids(mesh_arrays(self.mesh), self.ws.arrays(), self.cen_prev)
        self.cen0 = self.cen_prev.copy()
        self.disp = np.zeros((C, 2))

    def save(self, path: Path, chunk_index: int) -> None:
        d = {f"mesh:{k}": v for k, v in self.mesh.to_dict().items()}
        d.update({"K": self.K, "A0": self.A0, "G": self.G, "P0": self.P0, "box": self.mesh.box,
                  "step": np.array(self.step), "frame": np.array(self.frame),
                  "counters": self.counters, "last_counters": self.last_counters, "t2": self.t2,
                  "cen_prev": self.cen_prev, "cen0": self.cen0, "disp": self.disp,
                  "chunk_index": np.array(chunk_index),
                  "rng": np.array(json.dumps(self.rng.bit_generator.state))})
        d.update({f"field:{k}": v for k, v in self.fields.items()})
        _atomic_savez(path, **d)

    @classmethod
    def load(cls, scene: Scene, path: Path) -> tuple["State", int]:
        with np.load(path) as z:
            mesh = Mesh.from_dict({k[5:]: z[k] for k in z.files if k.startswith("mesh:")})
            st = cls(scene, mesh)
            for k in ("K", "A0", "G", "P0", "counters", "last_counters", "cen_prev", "cen0", "disp"):
                setattr(st, k, z[k].copy())
            if "t2" in z.files:  # checkpoints written before T2 existed have none
                st.t2 = z["t2"].copy()
            st.step = int(z["step"])
            st.frame = int(z["frame"])
            st.fields = {k[6:]: z[k].copy() for k in z.files if k.startswith("field:")}
            st.rng.bit_generator.state = json.loads(str(z["rng"]))
            chunk = int(z["chunk_index"])
        return st, chunk


def _record(st: State, scene: Scene) -> dict:
    """Observables of the current state (geometry recomputed)."""
    from .mechanics import geometry

    mesh, ws = st.mesh, st.ws
    geometry(mesh, ws)
    obs = cell_observables(mesh, ws, st.K, st.A0, st.G, st.P0)
    area, perim = ws.area.copy(), ws.perim.copy()
    q = perim / np.sqrt(area)
    # centroid tracking up to now (the kernel tracks at check steps; refresh here)
    _k._track(obs["centroid"], st.cen_prev, st.disp, mesh.box)
    energy = float(_k._energy(area, perim, _k.CellParams(st.K, st.A0, st.G, st.P0)))
    n_t1 = int(st.counters[0] - st.last_counters[0])
    n_ns = int(st.counters[1] - st.last_counters[1])
    st.last_counters[:] = st.counters[:2]
    n_t2 = int(st.t2[0] - st.t2[1])
    st.t2[1] = st.t2[0]
    fr = {"frame": st.frame, "step": st.step, "time": st.step * scene.run.dt, "energy": energy,
          "mean_shape_index": float(q.mean()), "pressure_std": float(obs["pressure"].std()),
          "n_cells": mesh.n_cells, "n_t1": n_t1, "n_node_switch": n_ns, "n_t2": n_t2,
          "polygon_distribution": polygon_distribution(ws.nsides)}
    cen = obs["centroid"]
    un = st.cen0 + st.disp
    cells = {"cell_id": mesh.cell_id.copy(), "x": cen[:, 0], "y": cen[:, 1],
             "x_unwrapped": un[:, 0], "y_unwrapped": un[:, 1], "area": area, "perimeter": perim,
             "shape_index": q, "asphericity": obs["asphericity"],
             "n_neighbors": ws.nsides.copy(), "pressure": obs["pressure"],
             "sigma_xx": obs["sigma"][:, 0], "sigma_xy": obs["sigma"][:, 1],
             "sigma_yx": obs["sigma"][:, 2], "sigma_yy": obs["sigma"][:, 3],
             "A0": st.A0.copy(), "P0": st.P0.copy()}
    for i, (name, eff) in enumerate(scene.effects.items()):
        for f in eff.fields:
            cells[f] = st.fields[f"e{i}_{f}"].copy()
    fr.update({f"cell:{k}": np.asarray(v) for k, v in cells.items()})
    if scene.record.polygons:
        fr["poly_xy"] = obs["poly_xy"]
        fr["poly_ptr"] = obs["poly_ptr"]
    return fr


def _run_args(st: State, scene: Scene, step0: int, nsteps: int, noise, t2: float = 0.0):
    """The arguments of the stepper's ``run_block`` (``stepper.RUN_BLOCK_ARGS``)."""
    ws = st.ws
    top, run = scene.topology, scene.run
    rp = _k.run_params(mob=1.0 / scene.mechanics.zeta, dt=run.dt, step0=step0, nsteps=nsteps,
                       t1_threshold=top.t1_threshold, t1_len=scene.t1_length,
                       t1_every=top.t1_every, check_every=top.check_every, rtol=1e-9,
                       guard=run.guard * top.t1_threshold, max_sub=run.substeps, t2_area=t2)
    return (mesh_arrays(st.mesh), ws.arrays(), _k.CellParams(st.K, st.A0, st.G, st.P0),
            _k.Tracking(st.cen_prev, st.disp, st.counters), rp, noise,
            effect_args(list(scene.effects.values()), st.fields))


def _hook_limit(scene: Scene, step: int, n: int) -> int:
    """Shorten a block so it ends at the next multiple of every topology hook's ``every``
    (blocks stay aligned to absolute steps, so resumed runs are bit-identical)."""
    for eff in scene.effects.values():
        if eff.changes_topology:
            k = int(eff.every)
            n = min(n, k - step % k)
    return n


def _topology_hooks(st: State, scene: Scene) -> np.ndarray:
    """Run the topology-changing effects (division) due at this step, between blocks;
    each may replace ``st.mesh``/``st.ws`` and resize the per-cell arrays. Returns events."""
    out = []
    for i, eff in enumerate(scene.effects.values()):
        if eff.changes_topology and st.step % int(eff.every) == 0:
            ev = eff.topology_hook(st, i)
            if len(ev):
                out.append(ev)
    return np.concatenate(out) if out else np.zeros((0, 6), np.int64)


def advance(st: State, scene: Scene, nsteps: int, stepper=None) -> np.ndarray:
    """Advance ``st`` by ``nsteps`` steps in one block; returns the logged events (n, 6).

    Raises :class:`StepSizeError` (naming a safe dt) or :class:`SimulationError`.
    """
    stepper = stepper or get_stepper(scene.run.method, list(scene.effects.values()), scene.run.threads)
    if scene.run.threads > 1:
        import numba

        numba.set_num_threads(min(scene.run.threads, numba.config.NUMBA_NUM_THREADS))
    C = st.mesh.n_cells
    k = sum(e.noise for e in scene.effects.values())
    noise = st.rng.standard_normal((nsteps, C, k)) if k else np.zeros((nsteps, C, 0))
    t2 = t2_area(scene)
    events = []
    done = 0
    skip_t2 = False
    while done < nsteps:
        st.ws.nev[0] = 0
        # after a refused T2: this upkeep again without the T2 test, and one step
        todo, t2_now = (1, 0.0) if skip_t2 else (nsteps - done, t2)
        status, n = stepper.run_block(*_run_args(st, scene, st.step, todo, noise, t2_now))
        skip_t2 = False
        st.step += n
        done += n
        noise = noise[n:]
        if st.ws.nev[0]:
            events.append(st.ws.events[: st.ws.nev[0]].copy())
        if status == _k.T2_NEEDED:
            keep, ev, _ = _extrude(st, scene, t2)
            if len(ev):
                events.append(ev)
                noise = np.ascontiguousarray(noise[:, keep])  # the extruded cells' normals go
            else:
                skip_t2 = True
            continue
        if status == _k.GUARD:
            F = st.ws.F
            f2 = (F ** 2).sum(1)
            if not np.isfinite(f2).all():
                v = int(np.flatnonzero(~np.isfinite(f2))[0])
                raise StepSizeError(
                    f"{scene.source}: at step {st.step} the force on vertex {v} is not finite "
                    f"({F[v, 0]:.3g}, {F[v, 1]:.3g}): the run diverged; lower run.dt (now "
                    f"{scene.run.dt}) or the activity")
            fmax = float(np.sqrt(f2.max()))
            run, top = scene.run, scene.topology
            guard = run.guard * top.t1_threshold
            move = fmax * run.dt / scene.mechanics.zeta
            safe = 0.5 * guard * scene.mechanics.zeta / fmax if fmax > 0 and math.isfinite(fmax) else 0.0
            raise StepSizeError(
                f"{scene.source}: at step {st.step} a vertex would move {move:.3g} in one step, "
                f"more than run.guard x topology.t1_threshold = {guard:.3g}; use run.dt <= "
                f"{safe:.3g} (now {run.dt}), raise run.guard, or allow run.substeps")
        if status == _k.INVARIANT:
            area = st.ws.area
            if st.counters[3] == 1:
                bad = np.flatnonzero(~(area > 0))
                c = int(bad[0])
                if not np.isfinite(area[c]):
                    why = "the run diverged: lower run.dt or the activity"
                elif t2 > 0:
                    why = ("its T2 extrusion was refused (it would leave a neighbour with fewer "
                           "than three sides or inside out): raise mechanics.K, lower the activity, "
                           "or lower run.dt")
                else:
                    why = ("a cell crushed to zero area means the active forces beat the area "
                           "elasticity; T2 extrusion is off (mechanics.t2_area = 0): set "
                           "mechanics.t2_area (e.g. 0.05) to extrude such cells, or raise "
                           "mechanics.K, lower the activity, or lower run.dt")
                what = (f"cell id {int(st.mesh.cell_id[c])} has area {area[c]:.3g} ({len(bad)} cell(s) "
                        f"with area <= 0 or NaN); {why}")
            else:
                what = (f"the sum of cell areas {area.sum():.15g} differs from the box area "
                        f"{st.mesh.box.prod():.15g} (overlapping cells)")
            raise SimulationError(f"{scene.source}: mesh invariant violated at step {st.step}: {what}")
    return np.concatenate(events) if events else np.zeros((0, 6), np.int64)


def _extrude(st: State, scene: Scene, t2: float):
    """T2 of every cell whose area is below ``t2`` or not positive (geometry recomputed),
    smallest first; the state's per-cell arrays follow the new mesh. Returns ``(keep,
    events, refused)`` as :func:`epimodel.mesh.extrude_cells`."""
    from .mechanics import geometry
    from .mesh import extrude_cells

    mesh = st.mesh
    area = geometry(mesh, st.ws)[0]
    small = np.flatnonzero(~(area > t2))
    small = small[np.argsort(area[small], kind="stable")]
    new, keep, ev, refused = extrude_cells(mesh, small, step=st.step, below=t2)
    if len(ev) == 0:
        return keep, ev, refused
    for k in ("K", "A0", "G", "P0", "cen_prev", "cen0", "disp"):
        setattr(st, k, np.ascontiguousarray(getattr(st, k)[keep]))
    for k in list(st.fields):
        st.fields[k] = np.ascontiguousarray(st.fields[k][keep])
    st.mesh = new
    st.ws = Workspace(new)
    st.t2[0] += len(ev)
    return keep, ev, refused


def _t2_at_frame(st: State, scene: Scene, t2: float) -> np.ndarray:
    """Before a frame is recorded (and checkpointed): extrude any cell below ``t2`` or
    inside out. The upkeep catches such cells every ``check_every`` steps; a cell crushed
    since the last upkeep would otherwise be recorded with a non-positive area and stop
    the run at the checkpoint's full invariant check. Frames are at fixed steps, so this
    keeps resumed runs bit-identical. Returns the T2 events."""
    from .mechanics import geometry

    if (geometry(st.mesh, st.ws)[0] > t2).all():
        return np.zeros((0, 6), np.int64)
    return _extrude(st, scene, t2)[1]


def _full_check(st: State, scene: Scene) -> None:
    """All mesh invariants (half-edge consistency, 3-valence, Euler characteristic, areas),
    checked at every checkpoint; the kernels check the cheap ones every check_every steps."""
    from .mesh import InvariantError

    try:
        check_invariants(st.mesh)
    except InvariantError as exc:
        raise SimulationError(f"{scene.source}: mesh invariant violated at step {st.step}: {exc}") from None


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


#: the scene keys a resumed run may change: run.steps, to extend (or end sooner) a run
RESUMABLE_KEYS = ("run.steps",)


def scene_changes(recorded: Scene, scene: Scene) -> list[tuple[str, object, object]]:
    """The keys whose values differ between two scenes, as ``(key, recorded, new)`` with
    ``key`` written ``section.key`` or ``effects.name.key`` (an effect only in one of them:
    ``(effects.name, listed or None, ...)``), sorted."""
    a, b = _flat(recorded.to_dict()), _flat(scene.to_dict())
    for name in set(recorded.effects) ^ set(scene.effects):
        for d, sc in ((a, recorded), (b, scene)):
            d[f"effects.{name}"] = "listed" if name in sc.effects else None
    return sorted((k, a.get(k), b.get(k)) for k in set(a) | set(b) if a.get(k) != b.get(k))


def resume_scene(out, scene: Scene | None = None) -> Scene:
    """The scene a resumed run in ``out`` continues: the recorded ``out/scene.toml``, with
    ``run.steps`` from ``scene`` when given. Any other difference is refused: a resumed run
    is the recorded run continued (bit-identical to an uninterrupted run), so it cannot
    change physics, integration, seeds or recording.

    Raises
    ------
    epitool.errors.InputError
        ``out`` has no recorded scene, or ``scene`` differs from it in a key other than
        :data:`RESUMABLE_KEYS` (one line naming every such key with both values).
    """
    out = Path(out)
    if not (out / "scene.toml").exists():
        raise InputError(f"cannot resume: {out}/scene.toml does not exist (not a simulate run folder)")
    recorded = Scene.from_toml(out / "scene.toml")
    if scene is None:
        return recorded
    bad = [c for c in scene_changes(recorded, scene) if c[0] not in RESUMABLE_KEYS]
    if bad:
        what = ", ".join(f"{k} = {new!r} (the run has {old!r})" for k, old, new in bad)
        raise InputError(f"cannot resume {out} with a changed scene: {what}; a resumed run "
                         f"continues {out}/scene.toml and may change only "
                         f"{', '.join(RESUMABLE_KEYS)} (to extend it)")
    return recorded.with_overrides(f"run.steps={scene.run.steps}")


def simulate(scene: Scene | None, out=None, resume: bool = False, overwrite: bool = False,
             progress=None, stop_after: int | None = None) -> Trajectory:
    """Run ``scene`` and record it to the folder ``out``.

    Parameters
    ----------
    scene : Scene or None
        The scene (None only with ``resume``: the recorded one).
    out : path, optional
        Run folder (created). Default: a new temporary folder.
    resume : bool
        Continue from ``out/checkpoint.npz`` (frames after the checkpoint are discarded and
        recomputed); the result is bit-identical to an uninterrupted run. The run continues
        the recorded ``out/scene.toml`` (:func:`resume_scene`): ``scene`` may change only
        ``run.steps`` (to extend the run; not below the checkpoint's step), any other
        change is an InputError.
    overwrite : bool
        Replace a non-empty ``out`` (otherwise an existing run is an error unless ``resume``).
    progress : callable, optional
        Called as ``progress(step, total_steps, n_cells, steps_per_second)`` after each block.
    stop_after : int, optional
        Stop after this many steps (at a chunk boundary, leaving a checkpoint) -- for tests
        of resume.

    Returns
    -------
    Trajectory
    """
    import tempfile

    if out is None:
        if resume:
            raise InputError("cannot resume: no run folder given (out)")
        out = Path(tempfile.mkdtemp(prefix="epimodel-"))
    out = Path(out)
    if resume:
        if not (out / "checkpoint.npz").exists():
            raise InputError(f"cannot resume: {out}/checkpoint.npz does not exist")
        scene = resume_scene(out, scene)
    elif scene is None:
        raise InputError("simulate: a scene is needed (None only with resume=True)")
    t2 = t2_area(scene)  # a bad mechanics.t2_area is refused before anything runs
    rec, run = scene.record, scene.run
    if resume:
        st, chunk = State.load(scene, out / "checkpoint.npz")
        if st.step > run.steps:
            raise InputError(f"cannot resume {out} with run.steps = {run.steps}: its checkpoint "
                             f"is at step {st.step}")
        for kind in ("frames", "events"):
            for p in sorted((out / kind).glob("chunk_*.npz")):
                if int(p.stem.split("_")[1]) >= chunk:
                    p.unlink()
    else:
        if out.exists() and any(out.iterdir()):
            if not overwrite:
                raise InputError(f"output folder {out} is not empty; pass overwrite=True (--overwrite)")
            shutil.rmtree(out)
        out.mkdir(parents=True, exist_ok=True)
        st, chunk = State(scene), 0
    (out / "scene.toml").write_text(scene.to_toml())
    writer = FrameWriter(out, rec.chunk, start_chunk=chunk)
    stepper = get_stepper(run.method, list(scene.effects.values()), run.threads)
    if not resume:
        check_invariants(st.mesh)
        writer.add(_record(st, scene), np.zeros((0, 6), np.int64))
        st.frame += 1
    pending = []
    t0 = time.perf_counter()
    s0 = st.step
    limit = run.steps if stop_after is None else min(run.steps, stop_after)
    max_block = max(1, _MAX_NOISE // max(1, st.mesh.n_cells))
    while st.step < limit:
        nxt = min((st.step // rec.every + 1) * rec.every, run.steps)
        while st.step < nxt:
            n = min(nxt - st.step, max_block)
            n = _hook_limit(scene, st.step, n)
            ev = advance(st, scene, n, stepper)
            if len(ev):
                pending.append(ev)
            ev = _topology_hooks(st, scene)
            if len(ev):
                pending.append(ev)
        if st.step % rec.every == 0 or st.step == run.steps:
            if t2 > 0:
                ev = _t2_at_frame(st, scene, t2)
                if len(ev):
                    pending.append(ev)
            ev = np.concatenate(pending) if pending else np.zeros((0, 6), np.int64)
            pending = []
            wrote = writer.add(_record(st, scene), ev)
            st.frame += 1
            if wrote and rec.checkpoint:
                _full_check(st, scene)
                st.save(out / "checkpoint.npz", writer.index)
        if progress is not None:
            el = time.perf_counter() - t0
            progress(st.step, run.steps, st.mesh.n_cells, (st.step - s0) / el if el > 0 else 0.0)
    if st.step >= run.steps:
        writer.flush()
        _full_check(st, scene)
        st.save(out / "checkpoint.npz", writer.index)
    return Trajectory(out)
