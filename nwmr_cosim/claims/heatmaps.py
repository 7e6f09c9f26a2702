"""Heat maps of `nwmr-cosim claims`: one PNG per claim, one panel per sensing, rows the
controller period, columns the boundary-layer thickness varrho; the colour is the signed margin
(blue: AFNTSMDC leads, red: it trails; saturated for +inf / -inf, grey where not evaluated),
each cell annotated with the verdict, the margin and AFNTSMDC's largest sampled layer gain g.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.frames import use_file_backend
from ..core.io import atomic_savefig
from .defaults import format_margin

__all__ = ["heat_maps", "claim_heatmap", "cell_text"]


def _display(m, unit):
    """(value in the plotted unit or nan, label of the unit)."""
    scale, label = (100.0, "cm") if unit == "m" else (1.0, unit)
    if m is None:
        return math.nan, label
    return scale * m, label


def cell_text(cl, unit, g):
    """A cell's three lines: verdict, margin as claims.md prints it (``format_margin``, so a
    margin below the last digit keeps its sign: -5.7e-05, not -0.000), AFNTSMDC's g."""
    mark = "tie" if cl.get("sim_verdict") == "tie" else \
        {True: "holds", False: "fails", None: "n/e"}[cl["sim_holds"]]
    num = format_margin(cl["sim_margin"], unit)
    num = num.rsplit(" ", 1)[0] if num[:1] in "+-" and " " in num else num   # the unit is on the colour bar
    return f"{mark}\n{num}\ng {g:.2f}"


def claim_heatmap(grid, points, idx):
    """The heat map of claim number `idx` (0-based, in the order of ``points[0]["claims"]``).

    Parameters
    ----------
    grid : ClaimsGrid
    points : list of dict
        ``verdicts.evaluate_grid``'s points.
    idx : int

    Returns
    -------
    matplotlib.figure.Figure
        One panel per sensing, rows the period (ms), columns varrho, colour the signed margin.
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm
    index = {(pt["period"], pt["varrho"], pt["sensing"]): pt for pt in points}
    cl0 = points[0]["claims"][idx]
    mats, texts = [], []
    for s in grid.sensing:
        M = np.full((len(grid.periods), len(grid.varrho)), np.nan)
        T = [["" for _ in grid.varrho] for _ in grid.periods]
        for i, p in enumerate(grid.periods):
            for j, v in enumerate(grid.varrho):
                pt = index[(p, v, s)]
                cl = pt["claims"][idx]
                M[i, j] = _display(cl["sim_margin"], cl0["unit"])[0]
                T[i][j] = cell_text(cl, cl0["unit"], max(pt["g"].get("AFNTSMDC", (math.nan,))))
        mats.append(M)
        texts.append(T)
    finite = np.concatenate([m[np.isfinite(m)] for m in mats]) if mats else np.array([])
    lim = float(np.max(np.abs(finite))) if finite.size and np.max(np.abs(finite)) > 0 else 1.0
    unit = _display(0.0, cl0["unit"])[1]
    ns = len(grid.sensing)
    fig, axes = plt.subplots(1, ns, figsize=(1.6 + ns * (1.2 + 0.95 * len(grid.varrho)),
                                             1.6 + 0.75 * len(grid.periods)), squeeze=False)
    cmap = plt.get_cmap("RdBu").with_extremes(bad="0.8")
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim)
    im = None
    for ax, s, M, T in zip(axes.flat, grid.sensing, mats, texts):
        shown = np.clip(np.where(np.isinf(M), np.sign(M) * lim, M), -lim, lim)
        im = ax.imshow(np.ma.masked_invalid(shown), cmap=cmap, norm=norm, aspect="auto")
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                dark = np.isfinite(shown[i, j]) and abs(shown[i, j]) > 0.6 * lim
                ax.text(j, i, T[i][j], ha="center", va="center", fontsize=7,
                        color="white" if dark else "black")
        ax.set_xticks(range(len(grid.varrho)), [f"{v:g}" for v in grid.varrho])
        ax.set_yticks(range(len(grid.periods)), [f"{1000 * p:g}" for p in grid.periods])
        ax.set_xlabel("boundary layer varrho")
        ax.set_ylabel("controller period T (ms)")
        ax.set_title("exact state" if s == "exact" else f"encoder ({grid.encoder_cpr} counts/rev)",
                     fontsize=9)
    fig.subplots_adjust(left=0.09, right=0.86, bottom=0.15, top=0.84, wspace=0.35)
    cb = fig.colorbar(im, cax=fig.add_axes([0.89, 0.15, 0.02, 0.69]))
    cb.set_label(f"margin ({unit}): AFNTSMDC leads > 0")
    fig.suptitle(f"Claim {cl0['id']}: {cl0['claim']}\n(cell: verdict, margin, AFNTSMDC's "
                 "largest sampled layer gain g)", fontsize=8.5)
    return fig


def heat_maps(out, grid, points):
    """Write claim<i>_heatmap.png for each claim into out; returns their paths."""
    use_file_backend()             # files only: Agg, unless a notebook draws
    import matplotlib.pyplot as plt
    paths = []
    for idx, cl0 in enumerate(points[0]["claims"] if points else ()):
        fig = claim_heatmap(grid, points, idx)
        paths.append(atomic_savefig(fig, out / f"claim{cl0['id']}_heatmap.png", dpi=90))
        plt.close(fig)
    return paths
