"""The sliding-variable figure: s_1, s_2 of CSMDC and AFNTSMDC against the boundary layer
+/-varrho of (55), at the run's controller period and at a faster one for contrast.

Inside the layer the sampled loop obeys s[k+1] ~ (1 - g) s[k] (scenarios.sampled_layer_gains);
with the paper's gains, varrho = 0.04 and T = 0.01 s, g > 2, so s cannot settle in the layer and
chatters from sample to sample. The faster point (``FAST_PERIOD``) has g < 2. Its runs are extra
simulations from 0 to the end of the plotted window (``paper.sliding_runs``, no matplotlib): `paper`
and `run` make them before any figure (``paper.sliding_runs.faster_scenarios``) and pass them in; a
figure never simulates, and one without them says so in its faster column.

The run's own s_1, s_2 are its CSV's ``diag_s1``, ``diag_s2``; the faster runs' s_1, s_2 are
written beside the figure as ``<experiment>_<controller>_T<period>_sliding.csv`` (t, s1, s2,
tau_R, tau_L), so every plotted number is in a file.
"""

from __future__ import annotations

import os

import numpy as np

from ..controllers import make_controller
from ..core.io import atomic_write_csv
from ..scenario.scenario import sampled_layer_gains
from .canvas import DPI, FIGSIZE, grid, plt, reusable_figure, style

# the runs and window of this figure live in sliding_runs (no matplotlib: paper runs them
# before the figures)
from .sliding_runs import (  # noqa: F401
    FAST_PERIOD,
    SLIDING,
    SPAN,
    faster_name,
    faster_problem,
    faster_scenario,
    sliding_window,
)
from .sliding_runs import at_period as _at_period
from .sliding_runs import has_faster as _has_faster

__all__ = ["FAST_PERIOD", "SPAN", "sliding_controllers", "sliding_window",
           "layer_stats", "sliding_axes", "sliding_layout", "sliding_figure", "sliding_job_figure",
           "write_faster_csvs"]

YZOOM = 5.0             # y limits +/- YZOOM varrho: the layer fills a fifth of the height


def sliding_controllers(runs):
    """The controllers of `runs` with recorded s_1, s_2 (CSMDC, AFNTSMDC)."""
    return [c for c in SLIDING if c in runs and len(runs[c].t) and "s1" in runs[c].diagnostics]


def _varrho(sc, controller):
    return tuple(make_controller(controller, **sc.gains.get(controller, {})).varrho)


def layer_stats(t, s, varrho, window):
    """(share of samples with |s| <= varrho, max |s|) over window (t0, t1), counted from the
    first sample inside the layer on (the reaching phase before it is left out).

    Parameters
    ----------
    t, s : array
        Times (s) and one sliding variable (m/s or rad/s).
    varrho : float
        Layer half-thickness, same unit as s.
    window : (float, float)

    Returns
    -------
    (float, float)
        Share in [0, 1] (0 if s never enters the layer; nan without samples) and max |s| over
        the same samples (the whole window if s never enters).
    """
    m = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    a = np.abs(np.asarray(s)[m])
    if not a.size:
        return float("nan"), float("nan")
    inside = a <= varrho
    if not inside.any():
        return 0.0, float(a.max())
    a = a[int(np.argmax(inside)):]
    return float(np.mean(a <= varrho)), float(a.max())


def sliding_axes(nrows, ncols):
    """The empty sliding-variable figure: nrows x ncols axes, shared time axis, one y axis
    per row (``plots.prewarm`` builds it ahead of the data)."""
    return plt.subplots(nrows, ncols, figsize=FIGSIZE["sliding"], dpi=DPI, squeeze=False,
                        sharex=True, sharey="row",
                        gridspec_kw={"left": 0.08, "right": 0.99, "top": 0.87, "bottom": 0.07,
                                     "hspace": 0.12, "wspace": 0.1})[0]


def sliding_layout(sc):
    """(rows, columns) of scenario sc's sliding-variable figure when all its runs have samples:
    two rows per sliding controller, a second column when its period is slower than
    FAST_PERIOD (the key of the figure ``plots.prewarm`` builds ahead)."""
    n = sum(c in SLIDING for c in sc.controllers)
    return 2 * n, 2 if _has_faster(sc) else 1



def sliding_figure(title, columns, window, reuse=False):
    """s_1 (m/s) and s_2 (rad/s) of each controller against +/-varrho: one row per
    (controller, variable), one column per controller period.

    Parameters
    ----------
    title : str
    columns : list of (str, dict, dict, dict)
        Per column: heading, {controller: RunResult}, {controller: (varrho_1, varrho_2)},
        {controller: (g_1, g_2)} (may lack a controller).
    window : (float, float)
        Time window, s.

    Returns
    -------
    matplotlib.figure.Figure
        Size ``FIGSIZE["sliding"]``; lines labelled "C s_1" / "C s_2", drawn as held samples;
        y limits +/- YZOOM varrho per row.
    """
    ctrls = list(dict.fromkeys(c for col in columns for c in col[1]))
    rows = [(c, i) for c in ctrls for i in (0, 1)]
    nc = len(columns)
    fig = reusable_figure("sliding", (len(rows), nc), lambda: sliding_axes(len(rows), nc), reuse)
    axs = np.array(fig.axes, dtype=object).reshape(len(rows), nc)
    for k, (c, i) in enumerate(rows):
        unit = "m/s" if i == 0 else "rad/s"
        vmax = 0.0
        for j, (head, runs, varrhos, gains) in enumerate(columns):
            ax = axs[k, j]
            r = runs.get(c)
            if c in varrhos:
                vr = varrhos[c][i]
                vmax = max(vmax, vr)
                ax.axhspan(-vr, vr, color="#E4E4E4", zorder=0)
            if k == 0:
                ax.set_title(head, fontsize=10)
            if r is None or not len(r.t):
                ax.text(0.01, 0.9, f"{c}: no samples", transform=ax.transAxes, fontsize=8)
                continue
            m = (r.t >= window[0] - 1e-9) & (r.t <= window[1] + 1e-9)
            s = r.diagnostics[f"s{i + 1}"]
            ax.plot(r.t[m], s[m], **style(c, drawstyle="steps-post", label=f"{c} s_{i + 1}"))
            share, smax = layer_stats(r.t, s, varrhos[c][i], window)
            g = gains.get(c)
            ax.text(0.01, 0.94, f"{c}: {100 * share:.0f} % of samples inside, "
                    f"max |s_{i + 1}| = {smax:.3g} {unit}"
                    + (f", g_{i + 1} = {g[i]:.2f}" if g else "")
                    + ("" if r.ok else f" (run failed at {r.fail_time:.2f} s)"),
                    transform=ax.transAxes, va="top", fontsize=8,
                    bbox={"facecolor": "white", "alpha": 0.85, "lw": 0})
        axs[k, 0].set_ylabel(f"{c}\ns_{i + 1} ({unit})", fontsize=9)
        if vmax > 0:
            axs[k, 0].set_ylim(-YZOOM * vmax, YZOOM * vmax)
    for ax in axs[-1]:
        ax.set_xlabel("t (s)")
    grid(axs.ravel(), 6, 5)
    axs[0, 0].set_xlim(*window)
    fig.suptitle(title, fontsize=11)
    return fig


def sliding_csv_path(outdir, exp, controller, period=FAST_PERIOD):
    """Path of the faster-period run's data beside the sliding figure (t, s1, s2, tau_R, tau_L)."""
    return os.path.join(outdir, f"{exp}_{controller}_T{period:g}_sliding.csv")


def _write_sliding_csv(outdir, exp, period, runs):
    for c, r in runs.items():
        atomic_write_csv(sliding_csv_path(outdir, exp, c, period),
                         ["t", "s1", "s2", "tau_R", "tau_L"],
                         [r.t, r.diagnostics.get("s1", np.full(len(r.t), np.nan)),
                          r.diagnostics.get("s2", np.full(len(r.t), np.nan)),
                          r.inputs["tau_R"], r.inputs["tau_L"]])


def _faster_problem(sc, ctrls, faster):
    """Why the faster column of sc's figure has no runs (None: `faster` are its runs)."""
    problem = faster_problem(sc, ctrls)
    if problem is None and not (faster is not None and list(faster) == ctrls):
        problem = "not made before the figure"
    return problem


def write_faster_csvs(sc, runs, outdir, faster=None):
    """Write the data of the faster runs that sc's sliding figure draws (``sliding_csv_path``);
    the paths written (none when the figure has no faster column or no such runs).

    Parameters
    ----------
    sc : Scenario
    runs, outdir, faster
        As ``sliding_job_figure``.

    Returns
    -------
    list of str
    """
    ctrls = sliding_controllers(runs)
    if not ctrls or not _has_faster(sc) or _faster_problem(sc, ctrls, faster) is not None:
        return []
    _write_sliding_csv(outdir, sc.name, FAST_PERIOD, faster)
    return [sliding_csv_path(outdir, sc.name, c) for c in faster]


def sliding_job_figure(sc, runs, outdir, fmu=None, reuse=False, faster=None, write_csvs=True):
    """The sliding-variable figure of experiment sc: its own CSMDC/AFNTSMDC runs and, when its
    period is slower than FAST_PERIOD, runs at FAST_PERIOD over 0 to the end of the plotted
    window (their data written to outdir).

    Parameters
    ----------
    sc : Scenario
    runs : dict
        {controller: RunResult} of sc.
    outdir : str
    fmu : str or None
        Plant of the faster runs when they are made here.
    reuse : bool
        Reuse this process's figure of the same layout (canvas.reusable_figure).
    faster : dict or None
        {controller: RunResult} of ``paper.sliding_runs.faster_scenarios``' scenario of sc, run
        beside sc by ``paper.study``. A figure never simulates: without them (None, or other
        controllers than those drawn) the faster column is a note saying why.
    write_csvs : bool
        Write the faster runs' data too (``write_faster_csvs``; `paper` writes them in a
        job of their own).

    Returns
    -------
    matplotlib.figure.Figure
    """
    ctrls = sliding_controllers(runs)
    window = sliding_window(sc)
    own = {c: runs[c] for c in ctrls}
    here = _at_period(sc, sc.step)
    columns = [(f"controller period T = {sc.step:g} s (this run)", own,
                {c: _varrho(here, c) for c in ctrls}, sampled_layer_gains(here))]
    if _has_faster(sc):
        problem = _faster_problem(sc, ctrls, faster)
        if problem is not None:
            columns.append((f"T = {FAST_PERIOD:g} s: extra run not possible ({problem})"[:90], {},
                            columns[0][2], {}))
        else:
            fast_runs = faster
            fast_sc = faster_scenario(sc, FAST_PERIOD, window[1], ctrls)
            if write_csvs:
                _write_sliding_csv(outdir, sc.name, FAST_PERIOD, fast_runs)
            plant = os.path.basename(fmu or sc.fmu_path or "") or "bundled plant FMU"
            columns.append((f"T = {FAST_PERIOD:g} s (extra run 0-{window[1]:g} s, same gains, "
                            f"{plant})",
                            fast_runs, {c: _varrho(fast_sc, c) for c in ctrls},
                            sampled_layer_gains(fast_sc)))
    vr = sorted({v for col in columns for vv in col[2].values() for v in vv})
    title = (f"{sc.name}: sliding variables of {' and '.join(ctrls)} against the boundary layer "
             f"+/-varrho = {'/'.join(f'{v:g}' for v in vr)} (shaded),\n"
             f"at the run's controller period and a faster one; {window[0]:g}-{window[1]:g} s, "
             f"y axis +/-{YZOOM:g} varrho (s outside is clipped);\nshare of samples inside and "
             "max |s| counted from the first sample inside the layer")
    return sliding_figure(title, columns, window, reuse=reuse)
