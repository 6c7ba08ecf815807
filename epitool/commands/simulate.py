"""``epitool simulate scene.toml --out DIR [--set key=value ...]``: run a vertex-model scene.

Exit status: 0 the run finished (a one-line summary on stdout); 2 bad input (one line on
stderr, nothing run); 3 the run failed on the way (:class:`epimodel.SimulationError`, e.g. a
mesh invariant violated by a cell that could not be extruded: one line on stderr, the last
checkpoint and the frames up to it are kept); 130 interrupted (Ctrl-C: the last checkpoint
is kept and the line says how to resume). ``run.json`` records every ``--set`` of the first
run and of each resume, and how the run ended.
"""

from __future__ import annotations

import sys

NAME = "simulate"
HELP = ("Run an epimodel vertex-model scene (TOML) and record frames, cell tables, "
        "events and checkpoints to a folder.")

#: exit status of a run that failed on the way (SimulationError); 2 is bad input, 130 Ctrl-C
EXIT_FAILED = 3

EPILOG = ("Resuming: --resume continues the run recorded in DIR (its scene.toml; SCENE may "
          "be left out) from its last checkpoint, bit-identical to an uninterrupted run; "
          "--set may change only run.steps (to extend the run), any other change is refused. "
          "Exit status: 0 finished (one-line summary); 2 bad input; "
          f"{EXIT_FAILED} the run failed on the way (e.g. a mesh invariant violated; one line; the "
          "last checkpoint and the frames up to it are kept for inspection -- a resume would "
          "repeat the failure, rerun with changed settings, e.g. mechanics.t2_area); 130 "
          "interrupted (Ctrl-C; the last checkpoint is kept, --resume continues from it).")


def add_arguments(p) -> None:
    p.epilog = EPILOG
    p.add_argument("scene", metavar="SCENE", nargs="?",
                   help="scene file (TOML); see docs/model.md. Optional with --resume")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a scene field, e.g. --set tissue.cells=1000 --set run.steps=2000 "
                        "(repeatable; values are TOML: strings may be bare words); with --resume "
                        "only run.steps")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in DIR from its last checkpoint, with its recorded scene")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


class _Progress:
    """The simulation's progress callback on :class:`epitool.progress.Progress` (a bar on a
    terminal, a line every 10 s in a log)."""

    def __init__(self, stream=None):
        from ..progress import Progress

        self.p = Progress("simulate", stream=stream)

    def __call__(self, step, total, cells, rate):
        self.p(step, total, f"steps, {cells} cells, {rate:,.0f} steps/s")


def _checkpoint_step(out):
    """The step of ``out/checkpoint.npz``, or None when there is none."""
    import numpy as np

    p = out / "checkpoint.npz"
    if not p.exists():
        return None
    try:
        with np.load(p) as z:
            return int(z["step"])
    except (OSError, KeyError, ValueError):
        return None


def _previous_record(out) -> dict:
    import json

    try:
        return json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        return {}


def run(args) -> int:
    import time
    from pathlib import Path

    import epimodel
    from epimodel.simulate import resume_scene, t2_area

    from ..errors import InputError
    from ..output import RunRecord, check_output_dir

    out = Path(args.out)
    prev = {}
    if args.resume:
        if _checkpoint_step(out) is None:
            raise InputError(f"cannot resume: {out}/checkpoint.npz does not exist (no checkpoint "
                             "was written: run again without --resume)")
        recorded = resume_scene(out)
        # the overrides of this call on the recorded scene; simulate() refuses any change
        # other than run.steps
        scene = recorded.with_overrides(*args.overrides) if args.overrides else recorded
        prev = _previous_record(out)
        first = prev.get("arguments", {})
        if args.scene and first.get("scene") and Path(args.scene) != Path(first["scene"]):
            import warnings

            from ..errors import EpitoolWarning

            warnings.warn(EpitoolWarning(f"{args.scene} is not read with --resume: the run continues "
                                         f"{out}/scene.toml (recorded from {first['scene']})"))
        scene_file = first.get("scene", args.scene)
    else:
        if not args.scene:
            raise InputError("a SCENE file is needed (it may be left out only with --resume)")
        scene = epimodel.Scene.from_toml(args.scene, overrides=args.overrides)
        check_output_dir(out, args.overwrite)
        scene_file = args.scene
    t2_area(scene)
    if args.resume:
        # run.json keeps the first run's arguments and lists every resume with its overrides
        rec = RunRecord("simulate", prev.get("arguments") or {"scene": scene_file, "out": str(out)},
                        seed=scene.run.seed)
        rec.data["inputs"] = prev.get("inputs", {})
        resumes = list(prev.get("resumes", []))
        resumes.append({"from_step": _checkpoint_step(out), "set": list(args.overrides),
                        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        rec.note("resumes", resumes)
        overrides = list(prev.get("overrides", prev.get("arguments", {}).get("set", [])))
        overrides += list(args.overrides)
    else:
        rec = RunRecord("simulate", {"scene": args.scene, "set": args.overrides, "out": str(out),
                                     "resume": False}, inputs=[args.scene], seed=scene.run.seed)
        overrides = list(args.overrides)
    # every override applied to the scene file, in order (those of resumes last)
    rec.note("overrides", overrides)
    t0 = time.perf_counter()
    try:
        with rec.stage("simulate"):
            traj = epimodel.simulate(scene, out=out,
                                     resume=args.resume, overwrite=args.overwrite,
                                     progress=None if args.quiet else _Progress())
    except epimodel.SimulationError as exc:
        ck = _checkpoint_step(out)
        kept = (f"the checkpoint at step {ck} and the frames up to it are kept in {out}"
                if ck is not None else "no checkpoint had been written yet")
        print(f"epitool simulate: error: {exc}; {kept}", file=sys.stderr)
        rec.note("status", "failed")
        rec.note("error", str(exc))
        rec.note("checkpoint_step", ck)
        if out.is_dir():
            rec.write(out)
        return EXIT_FAILED
    except KeyboardInterrupt:
        ck = _checkpoint_step(out)
        if ck is None:
            every = scene.record.every * scene.record.chunk
            msg = (f"interrupted before the first checkpoint (one is written every {every} steps); "
                   f"nothing to resume in {out}")
        else:
            msg = (f"interrupted; the checkpoint at step {ck} of {scene.run.steps} and the frames "
                   f"up to it are in {out}; continue with: epitool simulate --resume --out {out}")
        print(f"epitool simulate: {msg}", file=sys.stderr)
        rec.note("status", "interrupted")
        rec.note("checkpoint_step", ck)
        if out.is_dir():
            rec.write(out)
        return 130
    el = time.perf_counter() - t0
    fr = traj.frames
    ev = traj.events
    kinds = ev["kind"].value_counts().to_dict() if len(ev) else {}
    rec.note("status", "finished")
    rec.note("frames", int(len(fr)))
    rec.note("final", {k: float(fr[k].iloc[-1]) for k in ("step", "energy", "mean_shape_index", "n_cells")})
    rec.note("events", {k: int(kinds.get(k, 0)) for k in ("t1", "node_switch", "relocate", "division", "t2")})
    rec.note("t2_area", t2_area(scene))
    rec.write(out)
    n0, n1 = int(fr["n_cells"].iloc[0]), int(fr["n_cells"].iloc[-1])
    steps = int(fr["step"].iloc[-1])
    print(f"epitool simulate: {steps:,} steps (t = {fr['time'].iloc[-1]:g}), {n0:,} -> {n1:,} cells, "
          f"{kinds.get('t1', 0):,} T1s, {kinds.get('division', 0):,} divisions, "
          f"{kinds.get('t2', 0):,} T2 extrusions, {len(fr)} frames -> {out} ({el:.1f} s)")
    return 0
