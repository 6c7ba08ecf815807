"""``epitool oscillations INPUT --grid 20 --periods 2:30:200 --out DIR``: tile wavelet analysis.

Writes ``tiles`` (one row per tile: position, dominant period, mean power, flags, class),
``ridge`` (tile, frame, time, period, power, amplitude, phase, in_coi), ``spectra``
(time-averaged wavelet spectrum per tile), ``signals`` (raw and detrended tile signals),
``dynamics`` (ridge period/power distributions over time windows), optionally
``class_comparison`` (Welch t-tests between classes), ``run.json`` and ``figures/``.
"""

from __future__ import annotations

import warnings

import numpy as np

from ._common import add_input_arguments, add_output_arguments, read_movie_from_args, table_format

NAME = "oscillations"
HELP = "grid (tile) signals -> sinc detrend -> Morlet wavelet ridge: periods and power per tile"


def add_arguments(p) -> None:
    add_input_arguments(p)
    add_output_arguments(p)
    g = p.add_argument_group("signals")
    g.add_argument("--grid", type=int, nargs="+", default=[20], metavar="N",
                   help="tiles per side, or ROWS COLS (default 20, the paper's 20 x 20)")
    g.add_argument("--tile-size", type=float, default=None, metavar="UM",
                   help="tile side in physical units instead of --grid (e.g. 30 µm ~ one cell)")
    g.add_argument("--channel", default=None, help="image channel to average (default: the only one)")
    g.add_argument("--value", default=None, metavar="NAME",
                   help="average a per-cell value instead of an image: 'inv_area' (1/A from the masks)")
    g.add_argument("--max-gap", type=int, default=3, metavar="FRAMES",
                   help="interpolate missing tile values over gaps up to FRAMES; longer gaps are masked")
    w = p.add_argument_group("wavelet (pyBOAT conventions)")
    w.add_argument("--periods", default=None, metavar="START:STOP:COUNT",
                   help="period grid in time units (default 2*dt : duration/2 : 200)")
    w.add_argument("--T-c", dest="T_c", type=float, default=None, metavar="T",
                   help="sinc detrending cut-off period (default: the imaging duration)")
    w.add_argument("--no-detrend", action="store_true", help="do not sinc-detrend")
    w.add_argument("--window-size", type=float, default=None, metavar="T",
                   help="amplitude normalisation window (time units); default none")
    w.add_argument("--no-interpolate", action="store_true",
                   help="report grid periods (argmax) instead of the parabolic sub-grid refinement")
    w.add_argument("--exclude-coi", action="store_true",
                   help="dominant period and mean power only from points outside the cone of influence")
    w.add_argument("--window", type=int, default=1, metavar="FRAMES",
                   help="time window for the period/power distributions (default 1 frame)")
    c = p.add_argument_group("comparison")
    c.add_argument("--classes", default=None, metavar="TABLE",
                   help="parquet/CSV with columns tile, class (e.g. LISA HH/LL/NS per tile)")
    c.add_argument("--lisa", action="store_true",
                   help="classify tiles by LISA of their time-mean value on the tile grid "
                        "(rook neighbours, 999 permutations, seed 0) and compare the classes")
    c.add_argument("--lisa-frame", type=int, default=None, metavar="F",
                   help="with --lisa: use the tile values of frame F instead of the time mean")
    c.add_argument("--no-figures", action="store_true", help="write tables only")
    c.add_argument("--example-tiles", type=int, default=4, metavar="N",
                   help="number of example tiles with a wavelet heat map (default 4)")


def _read_classes(path):
    import pandas as pd

    from ..errors import InputError

    df = pd.read_csv(path) if str(path).endswith(".csv") else pd.read_parquet(path)
    for col in ("tile", "class"):
        if col not in df.columns:
            raise InputError(f"class table {path} needs columns 'tile' and 'class'; has {list(df.columns)}")
    return df[["tile", "class"]]


def run(args) -> int:
    from .. import columns as C
    from ..errors import InputError
    from ..oscillations import (compare_classes, ensemble_dynamics, fourier_peak_ratio, grid_signals,
                                summarize, wavelet)
    from ..output import RunRecord, check_output_dir, staged_output, write_table

    check_output_dir(args.out, args.overwrite)
    if len(args.grid) not in (1, 2):
        raise InputError("--grid takes one number (N x N) or two (ROWS COLS)")
    grid = (args.grid[0], args.grid[-1])
    rec = RunRecord("oscillations", {k: v for k, v in vars(args).items() if not k.startswith("_")})
    with rec.stage("read"):
        movie = read_movie_from_args(args)
    rec.add_inputs([args.input, args.images])
    if args.classes and args.lisa:
        raise InputError("give either --classes or --lisa, not both")
    classes = _read_classes(args.classes) if args.classes else None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with rec.stage("signals"):
            sig = grid_signals(movie, grid=grid, tile_size=args.tile_size, channel=args.channel,
                               value=args.value)
        if args.lisa:
            from ..oscillations import tile_contacts, tile_values
            from ..spatial import lisa

            with rec.stage("lisa"):
                lz = lisa(tile_values(sig, args.lisa_frame), tile_contacts(sig), column=C.VALUE,
                          permutations=999, seed=0)
            classes = lz[[C.LABEL, C.CLUSTER]].rename(columns={C.LABEL: C.TILE, C.CLUSTER: "class"})
        dt = sig.dt
        n = sig.n_frames
        periods = args.periods if args.periods else f"{2 * dt}:{n * dt / 2}:200"
        T_c = None if args.no_detrend else (args.T_c if args.T_c is not None else n * dt)
        with rec.stage("wavelet"):
            # the (tiles x periods x frames) power is not kept: ridge and spectra are folded
            # in while transforming; figures recompute the few example tiles
            params = dict(T_c=T_c, window_size=args.window_size, max_gap=args.max_gap)
            res = wavelet(sig.values, dt, periods, keep_modulus=False, signal_ids=sig.ids, **params)
        interp = not args.no_interpolate
        with rec.stage("summaries"):
            tiles = summarize(res, sig.info, interpolate=interp, exclude_coi=args.exclude_coi)
            # Fourier oscillation strength (peak / mean power), the seed's SI comparison
            with np.errstate(invalid="ignore"):
                tiles["fourier_peak_ratio"] = fourier_peak_ratio(res.signal, dt)
            ridge = res.to_frame(interpolate=interp, signal_column=C.TILE)
            spectra = res.spectra_frame(signal_column=C.TILE)
            dyn = ensemble_dynamics(res, window=args.window, interpolate=interp)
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
                import pandas as pd

                comparison = pd.concat(rows, ignore_index=True)
    for w in caught:
        print(f"epitool oscillations: warning: {w.message}")
    rec.note_movie(movie)
    rec.note("analysis", {"signal": sig.name, "grid_shape": list(sig.grid_shape),
                          "periods": [float(res.periods[0]), float(res.periods[-1]), int(res.periods.size)],
                          "T_c": T_c, "dt": dt, "n_constant": int(res.constant.sum())})
    rec.note("warnings", [str(w.message) for w in caught])
    fmt = table_format(args)
    with staged_output(args.out, args.overwrite) as stage:
        write_table(tiles, stage / "tiles", fmt)
        write_table(ridge, stage / "ridge", fmt)
        write_table(spectra, stage / "spectra", fmt)
        write_table(sig_df, stage / "signals", fmt)
        write_table(dyn, stage / "dynamics", fmt)
        if comparison is not None:
            write_table(comparison, stage / "class_comparison", fmt)
        if not args.no_figures:
            with rec.stage("figures"):
                _figures(stage / "figures", res, tiles, dyn, sig, args.example_tiles, params)
        rec.write(stage)
    print(f"epitool oscillations: {len(tiles)} tiles x {n} frames, periods "
          f"{res.periods[0]:g}-{res.periods[-1]:g} {movie.duration_unit} -> {args.out}")
    return 0


def _figures(folder, res, tiles, dyn, sig, n_examples, params):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import columns as C
    from ..oscillations import (plot_class_violins, plot_dynamics, plot_period_map, plot_wavelet,
                                wavelet)

    folder.mkdir(parents=True, exist_ok=True)
    power = tiles[C.MEAN_POWER].to_numpy()
    order = np.argsort(np.where(np.isfinite(power), -power, np.inf))
    chosen = [int(i) for i in order[:max(0, n_examples)] if np.isfinite(power[i])]
    if chosen:
        # each signal is transformed independently: the same numbers as in the batch
        ex = wavelet(sig.values[chosen], res.dt, res.periods, signal_ids=sig.ids[chosen], **params)
    for k, i in enumerate(chosen):
        ax = plot_wavelet(ex, k, title=f"tile {int(sig.ids[i])}", time_unit=sig.time_unit)
        ax.figure.tight_layout()
        ax.figure.savefig(folder / f"wavelet_tile{int(sig.ids[i])}.png", dpi=120)
        plt.close(ax.figure)
    if sig.grid_shape is not None:
        ax = plot_period_map(tiles, sig.grid_shape)
        ax.figure.tight_layout()
        ax.figure.savefig(folder / "period_map.png", dpi=120)
        plt.close(ax.figure)
    axs = plot_dynamics(dyn)
    axs[0].figure.tight_layout()
    axs[0].figure.savefig(folder / "power_over_time.png", dpi=120)
    plt.close(axs[0].figure)
    if "class" in tiles.columns:
        ax = plot_class_violins(tiles[C.DOMINANT_PERIOD], tiles["class"])
        ax.figure.tight_layout()
        ax.figure.savefig(folder / "period_by_class.png", dpi=120)
        plt.close(ax.figure)
