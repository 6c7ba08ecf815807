"""``epitool lisa INPUT --value mean_actin --out DIR``: contact graph, Moran, LISA, correlogram.

Writes ``cells``, ``contacts``, ``lisa``, ``moran`` and ``correlogram`` tables, a LISA cluster
map per frame (``maps/cluster_map_tNNNN.png``), the class codes of every pixel
(``cluster_codes.tif``, uint8 (T, Y, X), codes in ``run.json``) to overlay in Fiji/napari,
a Moran scatter plot (``moran_scatter.png``) and ``run.json``.
"""

from __future__ import annotations

import warnings

import numpy as np

from ._common import add_input_arguments, add_output_arguments, read_movie_from_args, table_format

NAME = "lisa"
HELP = "contact graph, global/local Moran's I (LISA clusters and rims), correlogram, cluster maps"


def add_arguments(p) -> None:
    add_input_arguments(p)
    add_output_arguments(p)
    p.add_argument("--value", required=True, metavar="COLUMN",
                   help="per-cell value: a cell-table column (e.g. mean_actin, area, "
                        "shape_index), a channel name (actin -> mean_actin), or inv_area (1/area)")
    p.add_argument("--permutations", type=int, default=999, metavar="N",
                   help="conditional permutations per cell (default 999; 0 = normal approximation)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level (default 0.05)")
    p.add_argument("--rule", choices=("folded", "two-sided"), default="folded",
                   help="permutation p rule: folded pseudo p as esda/spdep (flags ~2 alpha "
                        "under the null) or two-sided (default folded)")
    p.add_argument("--fdr", action="store_true", help="Benjamini-Hochberg correction per frame")
    p.add_argument("--gap", type=int, default=2, metavar="PX",
                   help="background gap (px) still counted as contact (default 2)")
    p.add_argument("--min-area", type=float, default=None, metavar="AREA",
                   help="drop cells smaller than AREA (µm², or px² when the pixel size is unknown) "
                        "before the analysis")
    p.add_argument("--max-order", type=int, default=6, metavar="K",
                   help="largest neighbour order of the correlogram (default 6)")
    p.add_argument("--correlogram-permutations", type=int, default=199, metavar="N",
                   help="permutations per order of the correlogram (default 199)")
    p.add_argument("--cells", default=None, metavar="TABLE",
                   help="cell table of INPUT from `epitool measure` (.parquet/.csv), used instead "
                        "of measuring again; it must have been measured with the same --min-area "
                        "and --gap (`epitool analyze` passes its measure stage's table)")
    p.add_argument("--no-maps", action="store_true", help="skip the PNG cluster maps")
    p.add_argument("--map-frames", type=int, default=12, metavar="N",
                   help="draw PNG cluster maps for at most N evenly spaced frames (default 12; "
                        "0 = every frame); cluster_codes.tif always has every frame")


def read_cells_table(path, movie):
    """A cell table written by ``epitool measure`` for ``movie``, validated.

    CSV loses the table's units (``attrs``): they are taken from the movie, as
    :func:`epitool.measure_cells` sets them.
    """
    from pathlib import Path

    import pandas as pd

    from .. import columns as C
    from ..errors import InputError

    p = Path(path)
    if not p.is_file():
        raise InputError(f"--cells {p}: file not found (a cells.parquet/.csv from `epitool measure`)")
    try:
        cells = pd.read_parquet(p) if p.suffix.lower() == ".parquet" else pd.read_csv(p)
    except Exception as exc:
        raise InputError(f"--cells {p}: not a readable parquet/CSV table ({exc})") from None
    missing = [c for c in (C.FRAME, C.LABEL, C.AREA) if c not in cells.columns]
    if missing:
        raise InputError(f"--cells {p}: missing column(s) {missing}; give the cells table that "
                         "`epitool measure` wrote for this INPUT")
    if len(cells) and (cells[C.FRAME].min() < 0 or cells[C.FRAME].max() >= movie.n_frames):
        raise InputError(f"--cells {p}: frames {int(cells[C.FRAME].min())}..{int(cells[C.FRAME].max())} "
                         f"do not fit the movie's {movie.n_frames} frames; was it measured from this INPUT?")
    defaults = {"space_unit": movie.length_unit, "time_unit": movie.duration_unit,
                "pixel_size": movie.pixel_size, "frame_interval": movie.frame_interval}
    for k, v in defaults.items():
        cells.attrs.setdefault(k, v)
    return cells


def _value_series(cells, value: str):
    from .. import columns as C
    from ..errors import InputError

    if value == "inv_area":
        area = cells[C.AREA].to_numpy(dtype=float)
        with np.errstate(divide="ignore"):
            v = 1.0 / area
        v[~(area > 0)] = float("nan")
        series = cells.assign(inv_area=v).set_index([C.FRAME, C.LABEL])["inv_area"]
        return series, "inv_area"
    for name in (value, C.mean_column(value)):
        if name in cells.columns:
            if name in (C.FRAME, C.LABEL):
                break
            return cells.set_index([C.FRAME, C.LABEL])[name], name
    numeric = [c for c in cells.columns if c not in (C.FRAME, C.LABEL)
               and cells[c].dtype.kind in "fiub"]
    raise InputError(f"--value {value!r}: no such column in the cell table; use inv_area or "
                     f"one of {numeric}")


def run(args) -> int:
    from .. import columns as C
    from ..contacts import contacts
    from ..errors import InputError
    from ..measure import measure_cells
    from ..output import RunRecord, check_output_dir, staged_output, write_table
    from ..spatial import CLUSTER_CODES, correlogram, lisa, moran

    check_output_dir(args.out, args.overwrite)
    for name in ("permutations", "correlogram_permutations"):
        if getattr(args, name) < 0:
            raise InputError(f"--{name.replace('_', '-')} must be >= 0")
    rec = RunRecord("lisa", {k: v for k, v in vars(args).items() if not k.startswith("_")},
                    seed=args.seed)
    with rec.stage("read"):
        movie = read_movie_from_args(args)
    rec.add_inputs([args.input, args.images, args.cells])
    fmt = table_format(args)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if args.cells:
            with rec.stage("read_cells"):
                cells = read_cells_table(args.cells, movie)
        else:
            with rec.stage("measure"):
                cells = measure_cells(movie, min_area=args.min_area, gap=args.gap)
        if len(cells) == 0:
            raise InputError(f"{args.input}: no cells found in any frame")
        values, column = _value_series(cells, args.value)
        with rec.stage("contacts"):
            con = contacts(movie, gap=args.gap)
        rng = np.random.default_rng(args.seed)
        with rec.stage("lisa"):
            lt = lisa(values, con, permutations=args.permutations, seed=rng, alpha=args.alpha,
                      rule=args.rule, fdr=args.fdr)
        with rec.stage("moran"):
            mt = moran(values, con, permutations=args.permutations, seed=rng, rule=args.rule)
        with rec.stage("correlogram"):
            ct = correlogram(values, con, max_order=args.max_order,
                             permutations=args.correlogram_permutations, seed=rng, rule=args.rule)
    for w in caught:
        print(f"epitool lisa: warning: {w.message}")
    rec.note("value", column)
    rec.note("cluster_codes", CLUSTER_CODES)
    rec.note_movie(movie)
    rec.note("warnings", [str(w.message) for w in caught])
    with staged_output(args.out, args.overwrite) as stage:
        import tifffile

        from ..plots_spatial import cluster_code_image, plot_cluster_map, plot_moran_scatter

        write_table(cells, stage / "cells", fmt)
        write_table(con, stage / "contacts", fmt)
        write_table(lt, stage / "lisa", fmt)
        write_table(mt, stage / "moran", fmt)
        write_table(ct, stage / "correlogram", fmt)
        with rec.stage("maps"):
            frames = lt[C.FRAME].to_numpy()
            if not args.no_maps:
                (stage / "maps").mkdir()
            all_t = np.unique(frames)
            drawn = all_t
            if args.map_frames > 0 and len(all_t) > args.map_frames:
                drawn = all_t[np.unique(np.linspace(0, len(all_t) - 1, args.map_frames).round().astype(int))]
            bounds = dict(zip(all_t.tolist(), zip(np.searchsorted(frames, all_t),
                                                  np.searchsorted(frames, all_t, side="right"))))

            def code_frames():
                # one frame at a time: the class-code stack never sits in memory whole
                for t in range(movie.n_frames):
                    if t not in bounds:
                        yield np.zeros(movie.shape[1:], dtype=np.uint8)
                        continue
                    s, e = bounds[t]
                    part = lt.iloc[s:e]
                    lab = movie.frame_labels(t)
                    if not args.no_maps and t in drawn:
                        row = mt[mt[C.FRAME] == t].iloc[0]
                        plot_cluster_map(lab, part, stage / "maps" / f"cluster_map_t{t:04d}.png",
                                         title=f"LISA {column}, frame {t}: Moran's I = "
                                               f"{row[C.MORAN_I]:.3f} (p_sim = {row[C.P_SIM]:.3g})",
                                         scale=movie.scale, unit=movie.length_unit)
                    yield cluster_code_image(lab, part)

            tifffile.imwrite(stage / "cluster_codes.tif", code_frames(), shape=movie.shape,
                             dtype=np.uint8, imagej=True, metadata={"axes": "TYX"})
            plot_moran_scatter(lt, stage / "moran_scatter.png",
                               title=f"Moran scatter of {column}"
                                     + (f" ({movie.n_frames} frames pooled)" if movie.n_frames > 1 else ""))
        rec.write(stage)
    counts = lt[C.CLUSTER].value_counts().to_dict()
    print(f"epitool lisa: {len(lt)} cells in {movie.n_frames} frame(s), value {column}: "
          + ", ".join(f"{k} {counts.get(k, 0)}" for k in ("HH", "LL", "HL", "LH", "NS"))
          + f"; mean Moran's I {mt[C.MORAN_I].mean():.3f} -> {args.out}")
    return 0
