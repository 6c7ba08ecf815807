"""``epitool oscillations INPUT --grid 20 --periods 2:30:200 --out DIR``: tile wavelet analysis.

Writes ``tiles`` (one row per tile: position, dominant period, mean power, flags, class),
``ridge`` (tile, frame, time, period, power, amplitude, phase, in_coi), ``spectra``
(time-averaged wavelet spectrum per tile), ``signals`` (raw and detrended tile signals),
``dynamics`` (ridge period/power distributions over time windows), optionally
``class_comparison`` (Welch t-tests between classes), ``run.json`` and ``figures/``.
"""

from __future__ import annotations

from ._common import add_input_arguments, add_output_arguments, add_settings_arguments, from_namespace, run_stage, table_format

NAME = "oscillations"
HELP = "grid (tile) signals -> sinc detrend -> Morlet wavelet ridge: periods and power per tile"


def add_arguments(p) -> None:
    from ..stages import OscillationSettings

    add_input_arguments(p)
    add_output_arguments(p)
    add_settings_arguments(p, OscillationSettings, group_title="signals, wavelets (pyBOAT conventions), comparison")


def run(args) -> int:
    from ..stages import OscillationSettings, run_oscillations, write_oscillations

    s = from_namespace(OscillationSettings, args)
    movie, res = run_stage(NAME, args, s, lambda m: run_oscillations(m, s),
                           lambda r, f, m: write_oscillations(r, f, fmt=table_format(args)))
    a = res.analysis
    print(f"epitool oscillations: {len(res.tiles)} tiles x {a['n_frames']} frames, periods "
          f"{a['periods'][0]:g}-{a['periods'][1]:g} {movie.duration_unit} -> {args.out}")
    return 0
