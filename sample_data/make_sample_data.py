"""Regenerate the bundled sample movie: ``python sample_data/make_sample_data.py``.

A small synthetic monolayer (epitool.synthetic_motion.moving_tissue: a Voronoi tissue
that flows, jitters and divides), 12 frames of 192 x 192 px at 0.65 µm/px, 5 min apart,
written as ImageJ TIFFs:

* ``tissue_masks.tif``  label masks (uint16, 0 = background), like Cellpose output;
* ``tissue_actin.tif``  an actin-like intensity channel: per cell, 1/area (the seed's
  actin proxy) times a smooth spatial modulation, blurred (PSF sigma 1.2 px) with Poisson
  and Gaussian noise, uint16.

and a rendered vertex-model simulation in ``model/`` (the demo's scene, smaller):

* ``model/scene.toml``  the epimodel scene that was run;
* ``model/labels.tif``  the rendered labels (true cell id + 1), periodic, model units;
* ``model/images.tif``  channels ``inv_area`` (1/A) and ``membrane``;
* ``model/truth.parquet``  true ids and exact polygon areas per frame.

Deterministic: the same script gives the same bytes. Total size about 1 MB.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage

from epitool.io import write_tiff
from epitool.synthetic_motion import moving_tissue

HERE = Path(__file__).resolve().parent
PIXEL_SIZE = 0.65  # µm
FRAME_INTERVAL = 5.0  # min


def make(out: Path = HERE, seed: int = 7) -> tuple[Path, Path]:
    rng = np.random.default_rng(seed)
    mt = moving_tissue((192, 192), n_cells=80, n_frames=12, seed=seed, noise=0.03, flow=0.08,
                       division_rate=0.01)
    labels = mt.labels
    yy, xx = np.mgrid[0:192, 0:192] / 192.0
    actin = np.empty(labels.shape, np.float64)
    for t, lab in enumerate(labels):
        area = np.bincount(lab.ravel()).astype(float)
        inv = np.divide(1.0, area, out=np.zeros_like(area), where=area > 0)
        mod = 1.0 + 0.35 * np.sin(2 * np.pi * (yy + 0.5 * xx + 0.02 * t))
        img = 600.0 * inv[lab] / inv[inv > 0].mean() * mod + 100.0
        img = ndimage.gaussian_filter(img, 1.2)
        img = rng.poisson(img) + rng.normal(0, 5.0, img.shape)
        actin[t] = img
    actin = np.clip(np.round(actin), 0, 65535).astype(np.uint16)
    m = write_tiff(out / "tissue_masks.tif", labels, pixel_size=PIXEL_SIZE,
                   frame_interval=FRAME_INTERVAL, kind="labels", compression="zlib")
    a = write_tiff(out / "tissue_actin.tif", actin, pixel_size=PIXEL_SIZE,
                   frame_interval=FRAME_INTERVAL, kind="images", compression="zlib")
    return m, a


def make_model(out: Path = HERE / "model") -> list[Path]:
    import epimodel
    from epimodel.render import render

    from epitool.demo import DEMO_SCENE
    from epitool.output import write_table

    scene = epimodel.Scene.from_dict(DEMO_SCENE, source="sample_data",
                                     overrides=("tissue.cells=100", "run.steps=8000", "record.every=200"))
    out.mkdir(parents=True, exist_ok=True)
    traj = epimodel.simulate(scene)
    movie, truth, _ = render(traj, pixels_per_unit=10, channels=("inv_area", "membrane"))
    kw = dict(pixel_size=movie.pixel_size, frame_interval=movie.frame_interval,
              space_unit=movie.space_unit, time_unit=movie.time_unit, periodic=True,
              compression="zlib")
    paths = [write_tiff(out / "labels.tif", movie.labels, kind="labels", **kw),
             write_tiff(out / "images.tif",
                        np.stack([movie.images["inv_area"], movie.images["membrane"]], axis=1),
                        kind="images", channel_names=["inv_area", "membrane"], **kw),
             write_table(truth, out / "truth.parquet")]
    (out / "scene.toml").write_text(scene.to_toml())
    return paths + [out / "scene.toml"]


if __name__ == "__main__":
    for p in list(make()) + make_model():
        print(p, p.stat().st_size, "bytes")
