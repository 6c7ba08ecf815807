"""Figures and overlay images of LISA results (matplotlib is imported lazily).

``cluster_code_image`` paints every cell of a label frame with its LISA class code
(:data:`epitool.spatial.CLUSTER_CODES`: 0 background, 1 NS, 2 HH, 3 LL, 4 LH, 5 HL,
6 excluded, 7/8/9 rim of HH/LL/both), to overlay in Fiji or napari. Rim codes are used
for not-significant cells only; a significant LH/HL cell keeps its own class.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import columns as C
from .spatial import CLUSTER_CODES

#: colour of each class code (index = code); rims are darker shades of their core (seed)
CLUSTER_COLORS = ["#ffffff", "#dcdcdc", "#e8413c", "#2b7bba", "#9ecae1", "#fdae61",
                  "#7f7f7f", "#8c1a17", "#163e66", "#5e3c99"]
CLUSTER_NAMES = ["background", "NS", "HH", "LL", "LH", "HL", "excluded",
                 "HH rim", "LL rim", "HH+LL rim"]



def _finish(ax, fig, path, title):
    """Title, layout and save a figure made here; returns the figure."""
    if title:
        ax.set_title(title, fontsize=10)
    if fig is not None:
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, bbox_inches="tight")
    return fig if fig is not None else ax.figure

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


def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100)
    FigureCanvasAgg(fig)
    return fig


def plot_cluster_map(labels: np.ndarray, lisa_frame: pd.DataFrame, path=None, ax=None,
                     title: str | None = None, scale: float | None = None, unit: str = "px"):
    """LISA cluster map of one frame; saved to ``path`` (PNG) if given. Returns the figure."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    codes = cluster_code_image(labels, lisa_frame)
    fig = None
    if ax is None:
        h, w = codes.shape
        fig = _figure((7.5, 6.5 * h / max(w, 1) + 0.5))
        ax = fig.add_subplot(1, 1, 1)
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
    return _finish(ax, fig, path, title)


def plot_moran_scatter(lisa_table: pd.DataFrame, path=None, ax=None, title: str | None = None):
    """Moran scatter plot: standardised value vs its spatial lag, coloured by cluster.

    The slope of the least-squares line through the origin is Moran's I of a single frame
    (row-standardised weights); with several frames the points are pooled (each frame's
    values centred and scaled by its own standard deviation).
    """
    ok = (lisa_table[C.STATUS] == "ok").to_numpy() & np.isfinite(lisa_table[C.Z].to_numpy())
    df = lisa_table[ok]
    fig = None
    if ax is None:
        fig = _figure((5.5, 5.0))
        ax = fig.add_subplot(1, 1, 1)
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
    return _finish(ax, fig, path, title)
