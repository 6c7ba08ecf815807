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


def figure(figsize=(6.0, 4.0), nrows: int = 1, ncols: int = 1, margins=None, **kw):
    """A new pyplot-free figure with its Agg canvas; returns ``(fig, axes)``.

    ``margins`` = ``(left, right, bottom, top)`` in inches fixes the space around the axes
    instead of matplotlib's constrained layout, which lays the figure out by drawing its
    ticks and labels once more: 35-40 % of a small plot's time (a log-log MSD plot
    0.52 -> 0.32 CPU s, measured). The figures the analysis stages save use fixed margins;
    figures composed in notebooks (``margins=None``) keep the constrained layout.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100, layout=None if margins else "constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, **kw)
    if margins:
        w, h = figsize
        left, right, bottom, top = margins
        fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                            hspace=0.12 if nrows > 1 else None)
    return fig, axes


#: fixed margins (inches: left, right, bottom, top) of the stage figures: tick labels and an
#: axis label on the left and bottom; room for a title, a colour bar with its label
_PLAIN = (0.85, 0.15, 0.55, 0.12)
_TITLED = (0.85, 0.15, 0.55, 0.35)
_COLORBAR = (0.7, 0.8, 0.55, 0.12)
_COLORBAR_TITLED = (0.7, 0.8, 0.55, 0.35)


def _axes(ax, figsize, nrows=1, ncols=1, margins=None, **kw):
    if ax is not None:
        return ax
    return figure(figsize, nrows, ncols, margins=margins, **kw)[1]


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
    return code_image(labels, lisa_frame[C.LABEL].to_numpy(), cell_codes(lisa_frame))


def code_image(labels: np.ndarray, ids: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """:func:`cluster_code_image` from the frame's label ids and their class codes (a stage
    makes the codes of the whole table at once: per frame, the text comparisons of
    :func:`cell_codes` cost more than painting the frame)."""
    lab = np.asarray(labels)
    top = int(lab.max(initial=0))
    lut = np.zeros(top + 1, dtype=np.uint8)
    ids = np.asarray(ids)
    ok = (ids >= 0) & (ids <= top)
    lut[ids[ok]] = np.asarray(codes)[ok]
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


def _cluster_palette() -> list:
    """PNG palette: the cluster colours (index = code), then the same colours darkened to
    40 % plus a dark grey for the outlines (index = code + 16)."""
    base = [[int(h[i:i + 2], 16) for i in (1, 3, 5)] for h in CLUSTER_COLORS]
    base += [[255, 255, 255]] * (16 - len(base))
    dark = [[v * 2 // 5 + 0x40 * 3 // 5 for v in c] for c in base]
    flat = [v for c in base + dark for v in c]
    return flat + [0] * (768 - len(flat))


def cluster_lut() -> np.ndarray:
    """ImageJ LUT ``(3, 256)`` uint8 of the class codes (index = code, the report's colours;
    the rest black), for ``cluster_codes.tif`` with display range 0-255."""
    lut = np.zeros((3, 256), np.uint8)
    for code, h in enumerate(CLUSTER_COLORS):
        lut[:, code] = [int(h[i:i + 2], 16) for i in (1, 3, 5)]
    return lut


def cluster_indexed(labels: np.ndarray, codes: np.ndarray, step: int = 1) -> np.ndarray:
    """Palette indices ``(Y/step, X/step)`` uint8 of a class-code frame: the code, or code +
    16 on cell outlines (label changes to the right or below); ``step`` subsamples both images
    (nearest pixel: a class is never blended). Colours: :func:`_cluster_palette`."""
    lab = np.ascontiguousarray(np.asarray(labels)[::step, ::step])
    # a copy always: with step 1 ascontiguousarray would hand back the caller's codes, and the
    # outline offset below must not reach them (they are also written to cluster_codes.tif)
    out = np.array(np.asarray(codes, dtype=np.uint8)[::step, ::step], order="C", copy=True)
    edge = np.zeros(lab.shape, bool)
    np.not_equal(lab[:, 1:], lab[:, :-1], out=edge[:, 1:])
    edge[1:, :] |= lab[1:, :] != lab[:-1, :]
    out[edge] += 16
    return out


def write_cluster_png(path, labels: np.ndarray, codes: np.ndarray, *, scale: float = 1.0,
                      unit: str = "px", title: str = "", max_side: int = 1024):
    """The cluster map of one frame straight to PNG, without matplotlib: the codes through
    the colour palette (:func:`cluster_indexed`, an indexed PNG, subsampled to at most ``max_side`` pixels a side),
    a title line and a scale bar in ``unit``; the colour key is drawn once for all frames
    (:func:`cluster_legend`). About 50x faster than :func:`cluster_map` at 2048² px."""
    from PIL import Image, ImageDraw

    step = max(1, int(np.ceil(max(np.shape(codes)) / max_side)))
    idx = cluster_indexed(labels, codes, step)
    h, w = idx.shape
    band = 18
    canvas = np.zeros((h + 2 * band, w), np.uint8)     # index 0: white (background)
    canvas[band:band + h] = idx
    im = Image.fromarray(canvas, mode="P")
    im.putpalette(_cluster_palette())
    draw = ImageDraw.Draw(im)
    black = 16 + 1 + 15   # a palette slot beyond the darkened codes: set to black below
    pal = im.getpalette()
    pal[3 * black:3 * black + 3] = [0, 0, 0]
    im.putpalette(pal)
    if title:
        draw.text((4, 3), title.replace("µ", "u"), fill=black)
    # scale bar: a round length near a fifth of the width
    width_phys = w * step * scale
    target = width_phys / 5
    bar = 10 ** np.floor(np.log10(target)) if target > 0 else 1.0
    for m in (5, 2):
        if bar * m <= target:
            bar *= m
            break
    px = bar / (step * scale)
    y = h + band + 4
    draw.rectangle([4, y, 4 + px, y + 5], fill=black)
    # PIL's built-in bitmap font is Latin-1 only: micro sign written as u
    draw.text((10 + px, y - 2), f"{bar:g} {unit}".replace("µ", "u"), fill=black)
    im.save(path, compress_level=1)
    return path


def cluster_legend(path):
    """The colour key of the cluster maps and movie (one small PNG for all frames): a swatch
    in each class colour (:data:`CLUSTER_COLORS`, codes 1-9) and its name, drawn with PIL
    (no matplotlib; the map PNGs are drawn the same way)."""
    from PIL import Image, ImageDraw

    names = CLUSTER_NAMES[1:]
    row, pad = 18, 6
    im = Image.new("RGB", (150, pad * 2 + row * len(names)), (255, 255, 255))
    draw = ImageDraw.Draw(im)
    for q, name in enumerate(names, 1):
        y = pad + (q - 1) * row
        rgb = tuple(int(CLUSTER_COLORS[q][i:i + 2], 16) for i in (1, 3, 5))
        draw.rectangle([pad, y + 2, pad + 22, y + row - 4], fill=rgb, outline=(64, 64, 64))
        draw.text((pad + 30, y + 3), name, fill=(0, 0, 0))
    im.save(path)
    return path


def moran_scatter(lisa_table: pd.DataFrame, ax=None, title: str | None = None,
                  max_points: int | None = 40_000):
    """Moran scatter plot: standardised value vs its spatial lag, coloured by cluster.

    The slope of the least-squares line through the origin is Moran's I of a single frame
    (row-standardised weights); with several frames the points are pooled (each frame's
    values centred and scaled by its own standard deviation). The slope uses every point;
    at most ``max_points`` of them (a fixed random subset, ``None``: all) are drawn, so a
    long movie's plot costs what one of ~5 frames costs. The points are drawn class by
    class (non-significant cells and rims first, the clusters on top).
    """
    ok = (lisa_table[C.STATUS] == "ok").to_numpy() & np.isfinite(lisa_table[C.Z].to_numpy())
    df = lisa_table[ok]
    if ax is None:   # fixed margins: no constrained-layout solve (a third of the plot's time)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=(5.5, 5.0), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        fig.subplots_adjust(left=0.12, right=0.97, bottom=0.1, top=0.93)
    z = df[C.Z].to_numpy()
    lag = df[C.LAG].to_numpy()
    # each frame's root mean square of z (one pass; a groupby-transform called a Python
    # function per frame)
    _, inv, cnt = np.unique(df[C.FRAME].to_numpy(), return_inverse=True, return_counts=True)
    sd = np.sqrt(np.bincount(inv, weights=z * z) / cnt)[inv] if len(z) else z
    sd = np.where(sd > 0, sd, 1.0)
    zs, ls = z / sd, lag / sd
    codes = cell_codes(df)
    show = np.arange(len(zs))
    if max_points is not None and len(zs) > max_points:
        show = np.sort(np.random.default_rng(0).choice(len(zs), int(max_points), replace=False))
    # one marker line per class (Agg stamps one marker image: 2.4x less time than a
    # scatter with a colour per point); the non-significant cells and rims first, so the
    # clusters lie on top
    sc = codes[show]
    for code in (CLUSTER_CODES["NS"], CLUSTER_CODES["rim HH"], CLUSTER_CODES["rim LL"],
                 CLUSTER_CODES["rim mixed"], CLUSTER_CODES["HH"], CLUSTER_CODES["LL"],
                 CLUSTER_CODES["LH"], CLUSTER_CODES["HL"]):
        sel = show[sc == code]
        if len(sel):
            ax.plot(zs[sel], ls[sel], ls="none", marker="o", ms=3, mec="none",
                    color=CLUSTER_COLORS[code])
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
    ax = _axes(ax, (4.5, 3.6), margins=_PLAIN)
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

    ax = _axes(ax, (4.5, 3.6), margins=_PLAIN)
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
    ax = _axes(ax, (6, 3.2), margins=_COLORBAR_TITLED if title else _COLORBAR)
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
    ax = _axes(ax, (4.5, 4), margins=_COLORBAR)
    img = np.full(grid_shape, np.nan)
    img[tiles[C.TILE_ROW].to_numpy(), tiles[C.TILE_COL].to_numpy()] = tiles[column].to_numpy()
    im = ax.imshow(img, cmap="magma", origin="upper")
    ax.figure.colorbar(im, ax=ax, label=f"{column} ({unit})" if unit else column)
    ax.set_xlabel("tile column")
    ax.set_ylabel("tile row")
    return ax


def oscillation_dynamics(dynamics: pd.DataFrame, ax=None, time_unit: str = ""):
    """Median and quartiles of ridge power and period over time (two stacked panels)."""
    ax = _axes(ax, (6, 4.5), 2, 1, margins=_PLAIN, sharex=True)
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
    ax = _axes(ax, (5.5, 4.6), margins=_COLORBAR_TITLED)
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
    ax = _axes(ax, (5.5, 5.0), margins=_TITLED)
    ids = np.unique(tracks[C.TRACK_ID].to_numpy())[:max_tracks]
    sub = tracks[tracks[C.TRACK_ID].isin(ids)].sort_values([C.TRACK_ID, C.FRAME])
    from matplotlib.collections import LineCollection

    segs, cols = [], []
    # tracks as slices of the sorted arrays (a groupby loop read two columns per track, and
    # pandas deep-copies the table's attrs on every column read: ~0.4 s for 2,000 tracks)
    tid = sub[C.TRACK_ID].to_numpy()
    xy = np.column_stack([sub[C.X].to_numpy(), sub[C.Y].to_numpy()])
    starts = np.flatnonzero(np.r_[True, tid[1:] != tid[:-1]])
    ends = np.r_[starts[1:], len(tid)]
    for j, (a, b) in enumerate(zip(starts, ends)):
        if b - a > 1:
            segs.append(xy[a:b])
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
    ax = _axes(ax, (4.5, 3.4), margins=(0.75, 0.15, 0.7, 0.12))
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


# =========================================================================== theory (Figure 4)
# Ground states of the vertex model with MCFL-I (epimodel.theory, epimodel.figures.fig4).
# This section is maintained with model/theory.py; the rest of the file is the lead's.

#: colours of the regions of SI Fig. T7 (code -> colour; -1: none of the five)
THEORY_REGION_COLORS = {-1: "#ffffff", 0: "#bdbdbd", 1: "#a6d8f0", 2: "#fdb863", 3: "#a6dba0",
                        4: "#e7616a"}
THEORY_REGION_NAMES = {-1: "none of the five", 0: "floppy (q0 > 3.722)", 1: "B, G, M > 0",
                       2: "B > 0 > G, M > 0", 3: "B < 0 < G, M", 4: "G > 0 > B, M"}


def theory_phase_diagram(diagram: dict, ax=None, title: str | None = None):
    """SI Fig. T7: the regions of ``epimodel.theory.phase_diagram(...)`` in (n, Ahat), the
    n_J (= n_lo) and n_R lines, the zero lines of G, B, M and, if present, the markers
    (largest Ahat of each zero line in the crystalline region). Returns the Axes."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    ax = _axes(ax, (6.4, 4.6))
    n, a, reg = diagram["density"], diagram["Ahat"], diagram["region"]
    codes = sorted(THEORY_REGION_COLORS)
    cmap = ListedColormap([THEORY_REGION_COLORS[c] for c in codes])
    norm = BoundaryNorm(np.arange(codes[0] - 0.5, codes[-1] + 1.0), cmap.N)
    ax.pcolormesh(n, a, reg, cmap=cmap, norm=norm, shading="nearest", rasterized=True)
    ax.plot(diagram["n_J"], a, "k-", lw=1.6, label="n_J = n_lo (q0 = 3.722)")
    ax.plot(diagram["n_R"], a, "k--", lw=1.2, label="n_R (P0(A)/sqrt(A) = 3.7224)")
    bulk = diagram.get("bulk", "B")
    names = {"G": "G", "B": bulk, "M": "M" if bulk == "B" else "M_mech"}
    cols = {"G": "k", "M": "#b2182b", "B": "#1b7837"}
    for k, key in names.items():
        v = diagram[key]
        if np.nanmin(v) < 0 < np.nanmax(v):
            ax.contour(n, a, v, levels=[0.0], colors=cols[k], linewidths=0.8, linestyles=":")
    for k, (mn, ma) in (diagram.get("markers") or {}).items():
        if np.isfinite(ma):
            ax.plot([mn], [ma], "o", mfc="white", mec=cols[k], mew=1.8, ms=8,
                    label=f"max Ahat with {names[k]} = 0: {ma:.3f}")
    present = sorted(set(np.unique(reg).tolist()))
    handles = [Patch(color=THEORY_REGION_COLORS[c], label=THEORY_REGION_NAMES[c]) for c in present]
    h2, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles + h2, fontsize=6.5, loc="upper right", framealpha=0.85)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(n.min(), n.max())
    ax.set_ylim(a.min(), a.max())
    ax.set_xlabel("cell density n")
    ax.set_ylabel("Ahat")
    ax.set_title(title or "ground states of the vertex model with MCFL-I", fontsize=9)
    return ax


def theory_moduli(moduli: pd.DataFrame, measured: pd.DataFrame | None = None, ax=None):
    """SI Fig. T8: G (S44), B (the SI's), M = B + G (solid) and B_mech, M_mech (dashed)
    against n, one panel per Ahat of ``moduli`` (columns Ahat, density, G, B, M, B_mech,
    M_mech, optionally n_J: a dotted line); ``measured`` (columns density, Ahat, G_affine, G_relaxed, B, B_mech) adds the
    moduli measured on the simulator's energy as markers. Returns the array of Axes."""
    ah = sorted(moduli["Ahat"].unique())
    if ax is None:
        ax = figure((3.2 * len(ah), 3.2), 1, len(ah), squeeze=False)[1][0]
    ax = np.atleast_1d(ax)
    style = {"G": ("k", "-"), "B": ("#1b7837", "-"), "M": ("#b2182b", "-"),
             "B_mech": ("#1b7837", "--"), "M_mech": ("#b2182b", "--")}
    for a, h in zip(ax, ah):
        d = moduli[moduli["Ahat"] == h]
        for k, (c, ls) in style.items():
            a.plot(d["density"], d[k], color=c, ls=ls, lw=1.2, label=k)
        a.axhline(0.0, color="0.5", lw=0.6)
        if "n_J" in d:
            a.axvline(float(d["n_J"].iloc[0]), color="0.3", lw=0.8, ls=":", label="n_J")
        if measured is not None and len(measured):
            m = measured[np.isclose(measured["Ahat"], h)]
            a.plot(m["density"], m["G_affine"], "ko", mfc="none", ms=6, label="G affine (sim.)")
            a.plot(m["density"], 1.5 * m["G_relaxed"], "k+", ms=7, label="3/2 G relaxed (sim.)")
            a.plot(m["density"], m["B"], "s", color="#1b7837", mfc="none", ms=6, label="B (sim.)")
            a.plot(m["density"], m["B_mech"], "x", color="#1b7837", ms=6, label="B_mech (sim.)")
        lim = np.nanpercentile(np.abs(d[["G", "B", "M"]].to_numpy()), 90)
        a.set_ylim(-1.2 * lim, 1.2 * lim)
        a.set_xlabel("n")
        a.set_title(f"Ahat = {h:g}", fontsize=9)
    ax[0].set_ylabel("modulus (SI convention, e''/A)")
    ax[-1].legend(fontsize=6, loc="lower left")
    return ax


def ground_state_pressure(states: pd.DataFrame, ax=None):
    """Figure 4b: pressure fluctuation of the relaxed tissues (hexagonal initial
    condition) against n, one line per Ahat, with n_J (circle) and n_R (triangle) of each
    Ahat on the axis. Returns the Axes."""
    ax = _axes(ax, (5.2, 3.8))
    d = states[(states["initial"] == "hexagonal") & (states["status"] == "done")]
    for i, (h, g) in enumerate(d.groupby("Ahat")):
        g = g.sort_values("density")
        line, = ax.plot(g["density"], g["pressure_fluctuation"], "o-", ms=4, label=f"Ahat = {h:g}")
        c = line.get_color()
        ax.plot([g["n_J"].iloc[0]], [1e-12], "o", color=c, ms=5, clip_on=False)
        if np.isfinite(g["n_R"].iloc[0]):
            ax.plot([g["n_R"].iloc[0]], [1e-12], "^", color=c, ms=6, clip_on=False)
    ax.set_yscale("log")
    ax.set_ylim(bottom=1e-12)
    ax.set_xlabel("cell density n")
    ax.set_ylabel("pressure fluctuation")
    ax.set_title("relaxed MCFL-I tissues (hex IC); o n_J, ^ n_R on the axis", fontsize=9)
    ax.legend(fontsize=7)
    return ax


def ground_state_classes(states: pd.DataFrame, diagram: dict | None = None, ax=None):
    """Figure 4c: simulated ground states in (n, Ahat), blue hexagons rigid, red squares
    floppy (open: hexagonal IC, filled: Voronoi IC), crosses failed runs, over the theory's
    n_J (the paper's q0 = 3.722 line) and n_R. Returns the Axes."""
    ax = _axes(ax, (5.2, 3.8))
    mk = {"rigid": ("h", "#2b7bba"), "floppy": ("s", "#e8413c")}
    for (state, ic), g in states.groupby(["state", "initial"]):
        if state == "failed":
            ax.plot(g["density"], g["Ahat"], "kx", ms=7,
                    label=f"failed ({ic} IC): a cell collapsed")
            continue
        m, c = mk[state]
        off = 1.0 if ic == "hexagonal" else 1.02  # the Voronoi marker slightly above
        ax.plot(g["density"], g["Ahat"] * off, m, color=c, ms=8,
                mfc="none" if ic == "hexagonal" else c, mew=1.5, label=f"{state}, {ic} IC")
    if diagram is not None:
        ax.plot(diagram["n_J"], diagram["Ahat"], "k-", lw=1.2, label="n_J (q0 = 3.722)")
        ax.plot(diagram["n_R"], diagram["Ahat"], "k--", lw=1.2, label="n_R (G = 0)")
        ax.set_ylim(0.9 * states["Ahat"].min(), 1.1 * states["Ahat"].max())
        ax.set_xlim(0.9 * states["density"].min(), 1.1 * states["density"].max())
    ax.set_xlabel("cell density n")
    ax.set_ylabel("Ahat")
    ax.legend(fontsize=6.5, loc="upper right")
    ax.set_title("ground states by perimeter energy (rigid > 1e-4 per cell)", fontsize=9)
    return ax


def shear_modulus_at_nj(Ahat, G, Ahat_star: float, ax=None):
    """Figure 4d: S44 at n_J(Ahat) against Ahat, with Ahat* (the sign change). Returns the
    Axes."""
    ax = _axes(ax, (4.6, 3.4))
    ax.plot(Ahat, G, "k-")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.axvline(Ahat_star, color="#b2182b", ls="--", lw=1.0, label=f"Ahat* = {Ahat_star:.4f}")
    ax.set_xlabel("Ahat")
    ax.set_ylabel("G(n_J) (S44)")
    ax.legend(fontsize=8)
    return ax
