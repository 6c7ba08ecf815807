"""``epitool lisa INPUT --value mean_actin --out DIR``: contact graph, Moran, LISA, correlogram.

Writes ``cells``, ``contacts``, ``lisa``, ``moran`` and ``correlogram`` tables, a LISA cluster
map per drawn frame (``maps/cluster_map_tNNNN.png``), the class codes of every pixel
(``cluster_codes.tif``, uint8 (T, Y, X), codes in ``run.json``) to overlay in Fiji/napari,
a Moran scatter plot (``moran_scatter.png``) and ``run.json``.
"""

from __future__ import annotations

from ._common import add_input_arguments, add_output_arguments, add_settings_arguments, from_namespace, run_stage, table_format

NAME = "lisa"
HELP = "contact graph, global/local Moran's I (LISA clusters and rims), correlogram, cluster maps"


def add_arguments(p) -> None:
    from ..stages import LisaSettings

    add_input_arguments(p)
    add_output_arguments(p)
    add_settings_arguments(p, LisaSettings, group_title="spatial statistics")
    p.add_argument("--cells", default=None, metavar="TABLE",
                   help="cell table of INPUT from `epitool measure` (.parquet/.csv), used instead "
                        "of measuring again (measured with the same --gap, and a --min-area no "
                        "larger than this one)")


def run(args) -> int:
    from .. import columns as C
    from ..stages import LisaSettings, read_cells_table, run_lisa, write_lisa

    s = from_namespace(LisaSettings, args)

    def compute(movie):
        cells = read_cells_table(args.cells, movie) if args.cells else None
        return run_lisa(movie, cells, s)

    movie, res = run_stage(NAME, args, s, compute,
                           lambda r, f, m: write_lisa(r, f, movie=m, fmt=table_format(args)),
                           extra_inputs=[args.cells])
    counts = res.lisa[C.CLUSTER].value_counts().to_dict()
    print(f"epitool lisa: {len(res.lisa)} cells in {movie.n_frames} frame(s), value {res.value}: "
          + ", ".join(f"{k} {counts.get(k, 0)}" for k in ("HH", "LL", "HL", "LH", "NS"))
          + f"; mean Moran's I {res.moran[C.MORAN_I].mean():.3f} -> {args.out}")
    return 0
