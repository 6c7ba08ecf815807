"""Every figure of epitool, in one layer (matplotlib imported lazily, no pyplot).

Each plotting function takes the tables it draws and an optional ``ax=`` (a matplotlib
Axes; a new figure is made when it is ``None``), draws, and returns the Axes (or the array
of Axes for multi-panel figures), so a notebook can compose panels and a stage can save
them with :func:`save`. Figures are made with :class:`matplotlib.figure.Figure` and the Agg
canvas, not pyplot: no GUI backend is needed, no global state is touched, and figures can
be drawn from worker threads.

``cluster_code_image`` paints every cell of a label frame with its LISA class code
(:data:`epitool.spatial.CLUSTER_CODES`: 0 background, 1 NS, 2 HH, 3 LL, 4 LH, 5 HL,
6 excluded, 7/8/9 rim of HH/LL/both), to overlay in Fiji or napari. Rim codes are used
for not-significant cells only; a significant LH/HL cell keeps its own class.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import columns as C
from .errors import InputError
from .spatial import CLUSTER_CODES

#: colour of each class code (index = code); rims are darker shades of their core (the paper)
CLUSTER_COLORS = ["#ffffff", "#dcdcdc", "#e8413c", "#2b7bba", "#9ecae1", "#fdae61",
                  "#7f7f7f", "#8c1a17", "#163e66", "#5e3c99"]
CLUSTER_NAMES = ["background", "NS", "HH", "LL", "LH", "HL", "excluded",
                 "HH rim", "LL rim", "HH+LL rim"]


def figure(figsize=(6.0, 4.0), nrows: int = 1, ncols: int = 1, **kw):
    """A new pyplot-free figure with its Agg canvas; returns ``(fig, axes)``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def _axes(ax, figsize, nrows=1, ncols=1, **kw):
    if ax is not None:
        return ax
    return figure(figsize, nrows, ncols, **kw)[1]


def save(ax, path, dpi: int = 120):
    """Save the figure of ``ax`` (an Axes, an array of Axes or a Figure) to ``path``."""
    fig = ax if hasattr(ax, "savefig") else np.ravel(ax)[0].figure
    fig.savefig(path, dpi=dpi)
    return path


# --------------------------------------------------------------------------- LISA
def cell_codes(lisa_frame: pd.DataFrame) -> np.ndarray:
    """Class code (uint8) of every row of a one-frame LISA table."""
    cl = lisa_frame[C.CLUSTER]
    rim = lisa_frame[C.RIM]
    st = lisa_frame[C.STATUS]
    codes = np.full(len(lisa_frame), CLUSTER_CODES["NS"], dtype=np.uint8)
    for name in ("HH", "LL", "LH", "HL"):
        codes[(cl == name).to_numpy()] = CLUSTER_CODES[name]
    ns = (cl == "NS").to_numpy()
    for name in ("HH", "LL", "mixed"):
        codes[ns & (rim == name).to_numpy()] = CLUSTER_CODES[f"rim {name}"]
    codes[(st != "ok").to_numpy()] = CLUSTER_CODES["excluded"]
    return codes


def cluster_code_image(labels: np.ndarray, lisa_frame: pd.DataFrame) -> np.ndarray:
    """Label frame ``(Y, X)`` -> uint8 image of class codes (0 where no cell / not in the table)."""
    lab = np.asarray(labels)
    top = int(lab.max(initial=0))
    lut = np.zeros(top + 1, dtype=np.uint8)
    ids = lisa_frame[C.LABEL].to_numpy()
    ok = (ids >= 0) & (ids <= top)
    lut[ids[ok]] = cell_codes(lisa_frame)[ok]
    return lut[lab]


def cluster_code_image(labels: np.ndarray, lisa_frame: pd.DataFrame) -> np.ndarray:
    """Label frame ``(Y, X)`` -> uint8 image of class codes (0 where no cell / not in the table)."""
    lab = np.asarray(labels)
    top = int(lab.max(initial=0))
    lut = np.zeros(top + 1, dtype=np.uint8)
    ids = lisa_frame[C.LABEL].to_numpy()
    ok = (ids >= 0) & (ids <= top)
    lut[ids[ok]] = cell_codes(lisa_frame)[ok]
    return lut[lab]


def cluster_map(labels: np.ndarray, lisa_frame: pd.DataFrame, ax=None,
                title: str | None = None, scale: float | None = None, unit: str = "px"):
    """LISA cluster map of one frame: class colours, cell outlines, legend; axes in ``unit``
    (``scale`` = length per pixel). Returns the Axes."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    codes = cluster_code_image(labels, lisa_frame)
    h, w = codes.shape
    ax = _axes(ax, (7.5, 6.5 * h / max(w, 1) + 0.5))
    cmap = ListedColormap(CLUSTER_COLORS)
    extent = None
    if scale:
        extent = (0, codes.shape[1] * scale, codes.shape[0] * scale, 0)
    ax.imshow(codes, cmap=cmap, vmin=-0.5, vmax=len(CLUSTER_COLORS) - 0.5,
              interpolation="nearest", extent=extent)
    # cell outlines: label changes between neighbouring pixels
    lab = np.asarray(labels)
    edge = np.zeros(lab.shape, bool)
    edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    edge[1:, :] |= lab[1:, :] != lab[:-1, :]
    ax.imshow(np.ma.masked_where(~edge, edge), cmap=ListedColormap(["#404040"]),
              interpolation="nearest", alpha=0.6, extent=extent)
    present = sorted(set(np.unique(codes).tolist()) - {0})
    ax.legend(handles=[Patch(color=CLUSTER_COLORS[c], label=CLUSTER_NAMES[c]) for c in present],
              loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, fontsize=8)
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def moran_scatter(lisa_table: pd.DataFrame, ax=None, title: str | None = None):
    """Moran scatter plot: standardised value vs its spatial lag, coloured by cluster.

    The slope of the least-squares line through the origin is Moran's I of a single frame
    (row-standardised weights); with several frames the points are pooled (each frame's
    values centred and scaled by its own standard deviation).
    """
    ok = (lisa_table[C.STATUS] == "ok").to_numpy() & np.isfinite(lisa_table[C.Z].to_numpy())
    df = lisa_table[ok]
    ax = _axes(ax, (5.5, 5.0))
    z = df[C.Z].to_numpy()
    lag = df[C.LAG].to_numpy()
    sd = df.groupby(C.FRAME)[C.Z].transform(lambda s: np.sqrt(np.mean(s ** 2))).to_numpy()
    sd = np.where(sd > 0, sd, 1.0)
    zs, ls = z / sd, lag / sd
    colors = np.array(CLUSTER_COLORS)[cell_codes(df)]
    ax.scatter(zs, ls, c=colors, s=9, edgecolors="none")
    ax.axhline(0, color="0.5", lw=0.8)
    ax.axvline(0, color="0.5", lw=0.8)
    if len(zs) and np.sum(zs ** 2) > 0:
        slope = float(np.sum(zs * ls) / np.sum(zs ** 2))
        xx = np.array([zs.min(), zs.max()])
        ax.plot(xx, slope * xx, color="k", lw=1.2, label=f"slope (Moran's I) = {slope:.3f}")
        ax.legend(loc="upper left", frameon=False, fontsize=8)
    ax.set_xlabel("standardised value z")
    ax.set_ylabel("spatial lag of z (mean of neighbours)")
    if title:
        ax.set_title(title, fontsize=10)
    return ax

# --------------------------------------------------------------------------- dynamics
def _quiet_minor_ticks(ax):
    """Log axes labelled at 1, 2, 5 x 10^n in plain numbers (short ranges stay readable)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        axis.set_minor_formatter(NullFormatter())


def msd(stats: pd.DataFrame, ax=None, space_unit: str = "", time_unit: str = ""):
    """Log-log MSD (:func:`epitool.dynamics.lag_statistics`) with reference slopes 1
    (diffusive) and 2 (ballistic). Returns the Axes."""

    s = stats[(stats[C.MSD] > 0) & (stats[C.LAG_TIME] > 0)]
    ax = _axes(ax, (4.5, 3.6))
    if len(s):
        t, m = s[C.LAG_TIME].to_numpy(), s[C.MSD].to_numpy()
        ax.fill_between(t, np.maximum(m - s[C.MSD_STD], m * 1e-3), m + s[C.MSD_STD], alpha=0.25, lw=0)
        ax.plot(t, m, "k-", lw=1.5, label="MSD")
        for slope, style in ((1, "--"), (2, ":")):
            ax.plot(t, m[0] * (t / t[0]) ** slope, "C1" + style, lw=1, label=f"slope {slope}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(m.min() / 3, m.max() * 3)
    else:  # a frozen tissue: MSD is 0 at every lag, nothing to draw on log axes
        ax.text(0.5, 0.5, "MSD = 0 at every lag (no motion)", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel(f"lag Δt ({time_unit})" if time_unit else "lag Δt")
    ax.set_ylabel(f"MSD ({space_unit}²)" if space_unit else "MSD")
    if len(s):
        _quiet_minor_ticks(ax)
        ax.legend(frameon=False, fontsize=8)
    return ax



def overlap(stats: pd.DataFrame, ageing_table: pd.DataFrame | None = None, ax=None,
            time_unit: str = ""):
    """Log-log overlap function Q(Δt) (and one curve per ageing window), with the 1/e
    level and a slope -1 reference. Returns the Axes."""

    ax = _axes(ax, (4.5, 3.6))
    s = stats[(stats[C.Q] > 0) & (stats[C.LAG_TIME] > 0)]
    if len(s):
        t, q = s[C.LAG_TIME].to_numpy(), s[C.Q].to_numpy()
        ax.fill_between(t, np.maximum(q - s[C.Q_STD], 1e-3), np.minimum(q + s[C.Q_STD], 1), alpha=0.25, lw=0)
        ax.plot(t, q, "k-", lw=1.5, label="Q, all origins")
        # slope -1 guide through the point where Q crosses 1/e (the relaxation time)
        j = int(np.argmin(np.abs(np.log(q) + 1.0)))
        late = t >= t[j] / 3
        ax.plot(t[late], np.exp(-1) * (t[late] / t[j]) ** -1.0, "C1--", lw=1, label="slope -1")
    if ageing_table is not None and C.Q in ageing_table.columns:
        for j, (t0, g) in enumerate(ageing_table.groupby(C.T_ORIGIN)):
            g = g[g[C.Q] > 0]
            ax.plot(g[C.LAG_TIME], g[C.Q], f"C{j + 2}-", lw=1, label=f"origins from frame {t0}")
    ax.axhline(np.exp(-1), color="0.6", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"lag Δt ({time_unit})" if time_unit else "lag Δt")
    ax.set_ylabel("Q(Δt)")
    _quiet_minor_ticks(ax)
    ax.legend(frameon=False, fontsize=7)
    return ax


# --------------------------------------------------------------------------- oscillations
def wavelet(result, i: int, ax=None, interpolate: bool = False, title=None,
                 time_unit: str = ""):
    """Wavelet power heat map of signal ``i`` with its ridge and cone of influence; axes
    labelled in ``time_unit`` when given."""
    if result.modulus is None:
        raise InputError("plots.wavelet needs the modulus; use wavelet(..., keep_modulus=True)")
    ax = _axes(ax, (6, 3.2))
    t = result.time
    im = ax.pcolormesh(t, result.periods, result.modulus[i], shading="auto", cmap="viridis")
    ax.figure.colorbar(im, ax=ax, label="power")
    ax.fill_between(t, result.coi, result.periods[-1], color="white", alpha=0.35, lw=0)
    r = result.ridge(interpolate=interpolate)
    ax.plot(t, r.period[i], color="orangered", lw=1.2)
    ax.set_ylim(result.periods[0], result.periods[-1])
    ax.set_xlabel(f"time ({time_unit})" if time_unit else "time")
    ax.set_ylabel(f"period ({time_unit})" if time_unit else "period")
    if title:
        ax.set_title(title)
    return ax


def period_map(tiles: pd.DataFrame, grid_shape, column: str = C.DOMINANT_PERIOD, ax=None,
               unit: str = ""):
    """Map of a per-tile column (e.g. dominant period) on the tile grid."""
    ax = _axes(ax, (4.5, 4))
    img = np.full(grid_shape, np.nan)
    img[tiles[C.TILE_ROW].to_numpy(), tiles[C.TILE_COL].to_numpy()] = tiles[column].to_numpy()
    im = ax.imshow(img, cmap="magma", origin="upper")
    ax.figure.colorbar(im, ax=ax, label=f"{column} ({unit})" if unit else column)
    ax.set_xlabel("tile column")
    ax.set_ylabel("tile row")
    return ax


def oscillation_dynamics(dynamics: pd.DataFrame, ax=None, time_unit: str = ""):
    """Median and quartiles of ridge power and period over time (two stacked panels)."""
    ax = _axes(ax, (6, 4.5), 2, 1, sharex=True)
    for a, key in zip(ax, (C.POWER, C.PERIOD)):
        t = dynamics[C.TIME]
        a.plot(t, dynamics[f"{key}_median"], color="k")
        a.fill_between(t, dynamics[f"{key}_q1"], dynamics[f"{key}_q3"], color="0.7", alpha=0.6)
        a.set_ylabel(f"{key} ({time_unit})" if key == C.PERIOD and time_unit else
                     ("power (normalised)" if key == C.POWER else key))
    ax[-1].set_xlabel(f"time ({time_unit})" if time_unit else "time")
    return ax


def class_violins(values, classes, order=None, ax=None, label: str = C.DOMINANT_PERIOD):
    """Violin plot of a per-tile value by class with median and quartile lines."""
    from .oscillations import compare_classes

    summary, _ = compare_classes(values, classes, order=order)
    v = np.asarray(values, float)
    cl = np.asarray(classes, dtype=object)
    data, names = [], []
    for k in summary["class"]:
        x = v[(cl.astype(str) == k) & np.isfinite(v)]
        if x.size:
            data.append(x)
            names.append(k)
    ax = _axes(ax, (4, 3.2))
    if data:
        ax.violinplot(data, showextrema=False, quantiles=[[0.25, 0.5, 0.75]] * len(data))
        ax.set_xticks(np.arange(1, len(data) + 1), names)
    ax.set_ylabel(label)
    return ax


# --------------------------------------------------------------------------- report figures
def cluster_movie(frames, path, max_side: int = 360, duration_ms: int = 120):
    """Animated GIF of LISA class-code frames (uint8 ``(Y, X)``, codes of
    :data:`epitool.spatial.CLUSTER_CODES`) in the cluster colours; frames are subsampled by
    an integer step so that the longer side is at most ``max_side`` pixels (nearest
    neighbour: a code is never blended). Returns ``path``."""
    from PIL import Image

    palette = []
    for hexcol in CLUSTER_COLORS:
        palette += [int(hexcol[i:i + 2], 16) for i in (1, 3, 5)]
    palette += [0] * (768 - len(palette))
    images = []
    for codes in frames:
        codes = np.asarray(codes, dtype=np.uint8)
        step = max(1, int(np.ceil(max(codes.shape) / max_side)))
        im = Image.fromarray(np.ascontiguousarray(codes[::step, ::step]), mode="P")
        im.putpalette(palette)
        images.append(im)
    if not images:
        raise InputError("cluster_movie needs at least one frame")
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration_ms, loop=0,
                   optimize=False)
    return path


def velocity_arrows(field: pd.DataFrame, frame: int | None = None, ax=None, space_unit: str = "",
                    time_unit: str = ""):
    """Box-mean velocity field of one frame (default: the middle one) as arrows coloured by
    speed, with a colour bar in ``space_unit/time_unit``. Returns the Axes."""
    ax = _axes(ax, (5.5, 4.6))
    frames = np.unique(field[C.FRAME].to_numpy())
    if frame is None and len(frames):
        frame = int(frames[len(frames) // 2])
    f = field[field[C.FRAME] == frame]
    unit = f"{space_unit}/{time_unit}" if space_unit and time_unit else ""
    f = f[np.isfinite(f[C.SPEED].to_numpy())]
    if len(f) and not f[C.SPEED].max() > 0:   # a frozen tissue: no arrows to scale
        ax.scatter(f[C.X], f[C.Y], s=4, color="0.5")
        ax.text(0.5, 0.5, "no motion in this frame", ha="center", va="center", transform=ax.transAxes)
    elif len(f):
        q = ax.quiver(f[C.X], f[C.Y], f[C.VX], f[C.VY], f[C.SPEED], cmap="viridis",
                      angles="xy", pivot="mid")
        ax.figure.colorbar(q, ax=ax, label=f"box-mean speed ({unit})" if unit else "box-mean speed")
    ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({space_unit})" if space_unit else "x")
    ax.set_ylabel(f"y ({space_unit})" if space_unit else "y")
    ax.set_title(f"velocity field, frame {frame}", fontsize=10)
    return ax


def tracks_overlay(tracks: pd.DataFrame, ax=None, space_unit: str = "", max_tracks: int = 2000):
    """Trajectories (centroid paths) of up to ``max_tracks`` tracks, daughters in the colour
    of their own track, divisions marked where a daughter starts. Returns the Axes."""
    ax = _axes(ax, (5.5, 5.0))
    ids = np.unique(tracks[C.TRACK_ID].to_numpy())[:max_tracks]
    sub = tracks[tracks[C.TRACK_ID].isin(ids)].sort_values([C.TRACK_ID, C.FRAME])
    from matplotlib.collections import LineCollection

    segs, cols = [], []
    for j, (_, g) in enumerate(sub.groupby(C.TRACK_ID, sort=True)):
        if len(g) > 1:
            segs.append(np.column_stack([g[C.X].to_numpy(), g[C.Y].to_numpy()]))
            cols.append(f"C{j % 10}")
    if segs:
        ax.add_collection(LineCollection(segs, colors=cols, linewidths=0.8))
    if C.PARENT_TRACK_ID in sub.columns:
        first = sub.groupby(C.TRACK_ID, sort=True).head(1)
        d = first[first[C.PARENT_TRACK_ID] >= 0]
        if len(d):
            ax.plot(d[C.X], d[C.Y], "k+", ms=5, label=f"division ({len(d)} daughters)")
            ax.legend(loc="upper right", fontsize=7, frameon=False)
    ax.autoscale()
    ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({space_unit})" if space_unit else "x")
    ax.set_ylabel(f"y ({space_unit})" if space_unit else "y")
    ax.set_title(f"{len(ids)} tracks", fontsize=10)
    return ax


def by_class(values, classes, ax=None, label: str = "", order=("HH", "LL", "HL", "LH", "NS")):
    """Box plot of a per-cell or per-tile value by LISA class (classes in ``order``, each
    box labelled with its count). Returns the Axes."""
    ax = _axes(ax, (4.5, 3.4))
    v = np.asarray(values, float)
    cl = np.asarray(classes, dtype=object).astype(str)
    data, names = [], []
    for k in order:
        x = v[(cl == k) & np.isfinite(v)]
        if x.size:
            data.append(x)
            names.append(f"{k}\n(n={x.size})")
    if data:
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(np.arange(1, len(data) + 1), names)
    ax.set_ylabel(label)
    return ax
