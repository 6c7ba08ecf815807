"""``epitool simulate scene.toml --out DIR [--set key=value ...]``: run a vertex-model scene."""

from __future__ import annotations


NAME = "simulate"
HELP = ("Run an epimodel vertex-model scene (TOML) and record frames, cell tables, "
        "events and checkpoints to a folder.")


def add_arguments(p) -> None:
    p.add_argument("scene", metavar="SCENE", help="scene file (TOML); see docs/model.md")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a scene field, e.g. --set tissue.cells=1000 --set run.steps=2000 "
                        "(repeatable; values are TOML: strings may be bare words)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in DIR from its last checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


class _Progress:
    """The simulation's progress callback on :class:`epitool.progress.Progress` (a bar on a
    terminal, a line every 10 s in a log)."""

    def __init__(self, stream=None):
        from ..progress import Progress

        self.p = Progress("simulate", stream=stream)

    def __call__(self, step, total, cells, rate):
        self.p(step, total, f"steps, {cells} cells, {rate:,.0f} steps/s")


def run(args) -> int:
    from pathlib import Path

    import epimodel
    from ..output import RunRecord, check_output_dir

    scene = epimodel.Scene.from_toml(args.scene, overrides=args.overrides)
    out = Path(args.out)
    if not args.resume:
        check_output_dir(out, args.overwrite)
    rec = RunRecord("simulate", {"scene": args.scene, "set": args.overrides, "out": str(out),
                                 "resume": args.resume}, inputs=[args.scene], seed=scene.run.seed)
    with rec.stage("simulate"):
        traj = epimodel.simulate(scene, out=out, resume=args.resume, overwrite=args.overwrite,
                                 progress=None if args.quiet else _Progress())
    fr = traj.frames
    rec.note("frames", int(len(fr)))
    rec.note("final", {k: float(fr[k].iloc[-1]) for k in ("step", "energy", "mean_shape_index", "n_cells")})
    rec.write(out)
    return 0
