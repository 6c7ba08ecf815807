"""``epitool demo``: simulate a small tissue, render it, analyse it like microscopy.

The README's main job. It runs the closed loop of the project in a couple of minutes:

1. ``simulation/``: an epimodel scene (the scene below: an active vertex model of 256
   motile cells at the paper's mechanics, p0 = 3.9, v0 = 0.125, D_r = 0.5, 100 recorded
   frames over 200 model time units);
2. ``movie/``: the frames rendered at 10 px per model length unit to ImageJ TIFFs —
   ``labels.tif`` (true cell ids + 1) and ``images.tif`` with the channels ``inv_area``
   (1/A, the paper's actin proxy) and ``membrane`` — plus ``truth.parquet`` (true ids, exact
   areas, centroids, neighbour counts) and ``truth_contacts.parquet`` (true neighbour pairs);
3. the identical ``epitool analyze`` pipeline on that movie (measure, LISA of 1/A, tracking
   and glassy dynamics, oscillations of 1/A on a 20 x 20 grid) with ``index.html``.

Re-running replaces a previous demo folder (recognised by its ``demo.json``); any other
non-empty folder is refused unless ``--overwrite``.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from .errors import InputError
from .output import write_json, write_table

DEMO_SCENE = {
    "tissue": {"cells": 256, "initial": "voronoi", "lloyd": 2},
    "mechanics": {"K": 1.2, "Gamma": 0.38, "A0": 1.0, "p0": 3.9},
    "effects": {"motility": {"v0": 0.125, "Dr": 0.5}},
    "run": {"steps": 20000, "dt": 0.01, "seed": 1},
    "record": {"every": 200},
}
QUICK_OVERRIDES = ("tissue.cells=64", "run.steps=3000", "record.every=100")
PIXELS_PER_UNIT = 10.0


def run_demo(out="epitool-demo", overwrite: bool = False, quick: bool = False, quiet: bool = False) -> dict:
    """Run the demo into ``out``; returns the analysis summary (:meth:`epitool.pipeline.Analysis.summary`)."""
    import epimodel
    from epimodel.render import render, true_contacts

    from .io import write_tiff
    from .pipeline import analyze

    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not ((out / "demo.json").is_file() or overwrite):
            raise InputError(f"{out} is not empty and is not an epitool demo folder; "
                             "pass --overwrite or choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    timings = {}
    scene = epimodel.Scene.from_dict(DEMO_SCENE, source="epitool demo",
                                     overrides=QUICK_OVERRIDES if quick else ())
    if not quiet:
        print(f"epitool demo: simulating {scene.tissue.cells} cells for {scene.run.steps} steps ...")
    traj = epimodel.simulate(scene, out=out / "simulation")
    timings["simulate"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    movie, truth, stats = render(traj, pixels_per_unit=PIXELS_PER_UNIT, channels=("inv_area", "membrane"))
    mdir = out / "movie"
    labels_path = write_tiff(mdir / "labels.tif", movie.labels, pixel_size=movie.pixel_size,
                             frame_interval=movie.frame_interval, kind="labels",
                             space_unit=movie.space_unit, time_unit=movie.time_unit, periodic=True,
                             compression="zlib")
    import numpy as np

    imgs = np.stack([movie.images["inv_area"], movie.images["membrane"]], axis=1)
    images_path = write_tiff(mdir / "images.tif", imgs, pixel_size=movie.pixel_size,
                             frame_interval=movie.frame_interval, kind="images",
                             space_unit=movie.space_unit, time_unit=movie.time_unit, periodic=True,
                             channel_names=["inv_area", "membrane"], compression="zlib")
    write_table(truth, mdir / "truth.parquet")
    write_table(true_contacts(traj), mdir / "truth_contacts.parquet")
    timings["render"] = time.perf_counter() - t1
    write_json({"scene": scene.to_dict(), "pixels_per_unit": PIXELS_PER_UNIT, "quick": quick,
                "render_stats": {"gaps": sum(s["gaps"] for s in stats),
                                 "overlaps": sum(s["overlaps"] for s in stats),
                                 "empty_cells": sum(s["empty_cells"] for s in stats)}},
               out / "demo.json")
    t2 = time.perf_counter()
    config = {"input": {"images": str(images_path)}, "lisa": {"value": "mean_inv_area"},
              "oscillations": {"channel": "inv_area", "grid": [20]}}
    summary = analyze(labels_path, out, config=config, quiet=quiet, adopt=True).summary()
    timings["analyze"] = time.perf_counter() - t2
    timings["total"] = time.perf_counter() - t0
    summary["timings"] = {k: round(v, 2) for k, v in timings.items()}
    write_json(summary, out / "analyze.json")
    return summary


def main_demo(args) -> int:
    s = run_demo(args.out, overwrite=args.overwrite, quick=args.quick)
    t = s["timings"]
    print(f"epitool demo: simulate {t['simulate']:.1f} s, render {t['render']:.1f} s, analyze "
          f"{t['analyze']:.1f} s (total {t['total']:.1f} s) -> open {Path(args.out) / 'index.html'}")
    return 0
