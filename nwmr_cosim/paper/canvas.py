"""The figures' canvas: matplotlib on the Agg backend, sizes, each controller's one colour and
line style, and the per-process cache of reusable figures (a figure's axes and ticks cost about
half of drawing it; a reused figure draws the same pixels as a new one: tests/test_plots.py).
Shared by the paper's figures (``plots``) and the sliding-variable figure (``sliding``).
"""

from __future__ import annotations

from ..core.frames import use_file_backend

use_file_backend()               # Agg, but never a notebook's inline backend switched off
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

__all__ = ["plt", "DPI", "FIGSIZE", "STYLES", "OTHER", "png_size", "style", "CACHE",
           "reusable_figure", "grid"]

DPI = 100
FIGSIZE = {"tracking": (11.0, 8.5), "inputs": (12.0, 8.5), "errors": (9.0, 7.0),
           "sliding": (12.0, 8.5)}
# grey levels (luma) 0.34, 0.64, 0.47, 0.0: distinct in a grey print, and the dashes differ too
STYLES = {"CKC": {"color": "#0072B2", "ls": "-"},
          "RSMKC": {"color": "#E69F00", "ls": "--"},
          "CSMDC": {"color": "#D55E00", "ls": "-."},
          "AFNTSMDC": {"color": "#000000", "ls": ":"}}
OTHER = {"color": "#777777", "ls": "-"}
_REF = {"color": "#BBBBBB", "ls": "-", "lw": 3.0}
def png_size(kind):
    """(width, height) in pixels of a figure of this kind ("tracking", "inputs", "errors",
    "sliding")."""
    w, h = FIGSIZE[kind]
    return int(round(w * DPI)), int(round(h * DPI))


def style(controller, **kw):
    """Line keywords of a controller (its fixed colour and line style) plus `kw`."""
    return {**STYLES.get(controller, OTHER), "lw": 1.2, "label": controller, **kw}


CACHE = {}     # (kind, layout) -> Figure, reused by the figure jobs of one process


def reusable_figure(kind, layout, build, reuse):
    """A figure of this kind and layout: `build()`'s, or with reuse the one this process built
    before, its data artists removed (axes and their ticks are about half of a figure's cost,
    and a reused figure draws the same pixels as a new one: tests/test_plots.py)."""
    fig = CACHE.get((kind, layout)) if reuse else None
    if fig is None:
        fig = build()
        if reuse:
            fig.nwmr_reused = True
            CACHE[(kind, layout)] = fig
        return fig
    for ax in fig.axes:
        for a in (*ax.lines, *ax.patches, *ax.texts, *ax.collections):
            a.remove()
        if ax.get_legend() is not None:
            ax.get_legend().remove()
        ax.relim()
        ax.set_autoscale_on(True)
    return fig


def grid(axs, nx=6, ny=5):
    """Grid, and at most nx / ny major ticks: ticks are most of a figure's drawing time (each
    is two lines and a label), so fewer ticks draw faster."""
    for ax in axs:
        ax.grid(True, alpha=0.3, lw=0.6)
        ax.xaxis.set_major_locator(MaxNLocator(nx))
        ax.yaxis.set_major_locator(MaxNLocator(ny))


