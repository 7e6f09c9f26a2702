"""The sliding-variable figure: s_1, s_2 of CSMDC and AFNTSMDC against the boundary layer
+/-varrho of (55), at the run's controller period and at a faster one for contrast.

Inside the layer the sampled loop obeys s[k+1] ~ (1 - g) s[k] (scenarios.sampled_layer_gains);
with the paper's gains, varrho = 0.04 and T = 0.01 s, g > 2, so s cannot settle in the layer and
chatters from sample to sample. The faster point (``FAST_PERIOD``) has g < 2. Its runs are extra
simulations made here, only over the plotted window (a 2 s span), by ``faster_point_runs`` —
the one function that calls the runner, so it can be re-pointed when the runner moves. When
the claims map (issue 13) exists, its runs are the natural source instead.

The run's own s_1, s_2 are its CSV's ``diag_s1``, ``diag_s2``; the faster runs' s_1, s_2 are
written beside the figure as ``<experiment>_<controller>_T<period>_sliding.csv`` (t, s1, s2,
tau_R, tau_L), so every plotted number is in a file.
"""

from __future__ import annotations

import copy
import os

import numpy as np

from .plots import DPI, FIGSIZE, _figure, _grid, plt, style

__all__ = ["FAST_PERIOD", "SPAN", "sliding_controllers", "sliding_window", "faster_point_runs",
           "layer_stats", "sliding_figure", "sliding_job_figure"]

FAST_PERIOD = 0.002     # s, a period of the claims map's default grid (issue 13) where g < 2
SPAN = 1.0              # s, plotted window: ~100 samples at 10 ms, each step visible
YZOOM = 5.0             # y limits +/- YZOOM varrho: the layer fills a fifth of the height
SLIDING = ("CSMDC", "AFNTSMDC")


def sliding_controllers(runs):
    """The controllers of `runs` with recorded s_1, s_2 (CSMDC, AFNTSMDC)."""
    return [c for c in SLIDING if c in runs and len(runs[c].t) and "s1" in runs[c].diagnostics]


def sliding_window(sc):
    """(t0, t1), s: SPAN seconds from 0.2 s before the settling reference time (the shock
    onset of the disturbance experiment, else 0), kept inside the run."""
    a = max(0.0, sc.settling_reference() - 0.2)
    a = max(0.0, min(a, sc.duration - SPAN))
    return a, min(sc.duration, a + SPAN)


def _at_period(sc, period, duration=None):
    """A copy of scenario sc with controller period `period` (set in every controller's gains,
    so sampled_layer_gains and the runner both see it) and optionally a shorter horizon."""
    fast = copy.deepcopy(sc)
    fast.step = float(period)
    if duration is not None:
        fast.duration = round(duration / period) * period
    fast.gains = {c: {**fast.gains.get(c, {}), "period": fast.step} for c in fast.controllers}
    fast.window, fast.settling_from = None, None     # no metrics are taken from these runs
    return fast


def faster_point_runs(sc, period, t_end, controllers, fmi_version=2, fmu=None):
    """Run `controllers` on scenario sc at controller period `period` from 0 to `t_end`.

    Calls ``nwmr_cosim.paper.run_scenarios([scenario], fmu=..., fmi_version=..., names=...)``
    (one process), read-only: the only place the figures run simulations.

    Parameters
    ----------
    sc : Scenario
    period : float
        Controller period = communication step, s.
    t_end : float
        Horizon, s.
    controllers : list of str
    fmi_version : int
    fmu : str or None
        Plant FMU (None: sc.fmu_path, else the bundled one). `paper --fmu FILE` does not reach
        here yet (paper.write_outputs does not pass it to figure_jobs), so the column heading
        names the plant the extra runs used.

    Returns
    -------
    (dict, Scenario)
        {controller: RunResult} and the scenario that ran.
    """
    from .paper import run_scenarios
    fast = _at_period(sc, period, t_end)
    fast.controllers = list(controllers)
    fast.name = f"{sc.name}_T{period:g}"
    fast.validate()
    res = run_scenarios([fast], fmu=fmu or sc.fmu_path, fmi_version=fmi_version,
                        names=sc.fmu_names or None)
    return res[fast.name], fast


def _varrho(sc, controller):
    from .controllers import make_controller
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
    fig = _figure("sliding", (len(rows), nc), lambda: plt.subplots(
        len(rows), nc, figsize=FIGSIZE["sliding"], dpi=DPI, squeeze=False, sharex=True,
        sharey="row", gridspec_kw={"left": 0.08, "right": 0.99, "top": 0.87, "bottom": 0.07,
                                   "hspace": 0.12, "wspace": 0.1})[0], reuse)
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
    _grid(axs.ravel(), 6, 5)
    axs[0, 0].set_xlim(*window)
    fig.suptitle(title, fontsize=11)
    return fig


def sliding_csv_path(outdir, exp, controller, period=FAST_PERIOD):
    """Path of the faster-period run's data beside the sliding figure (t, s1, s2, tau_R, tau_L)."""
    return os.path.join(outdir, f"{exp}_{controller}_T{period:g}_sliding.csv")


def written_sliding_csvs(outdir, scenarios):
    """The sliding CSVs that the figure jobs of `scenarios` wrote (for the run's manifest)."""
    return [p for sc in scenarios for c in SLIDING
            if os.path.exists(p := sliding_csv_path(outdir, sc.name, c))]


def _write_sliding_csv(outdir, exp, period, runs):
    from .io import atomic_write_csv
    for c, r in runs.items():
        atomic_write_csv(sliding_csv_path(outdir, exp, c, period),
                         ["t", "s1", "s2", "tau_R", "tau_L"],
                         [r.t, r.diagnostics.get("s1", np.full(len(r.t), np.nan)),
                          r.diagnostics.get("s2", np.full(len(r.t), np.nan)),
                          r.inputs["tau_R"], r.inputs["tau_L"]])


def sliding_job_figure(sc, runs, outdir, fmu=None, reuse=False):
    """The sliding-variable figure of experiment sc: its own CSMDC/AFNTSMDC runs and, when its
    period is slower than FAST_PERIOD, runs at FAST_PERIOD over the plotted window (their
    data written to outdir).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .scenarios import sampled_layer_gains
    ctrls = sliding_controllers(runs)
    window = sliding_window(sc)
    own = {c: runs[c] for c in ctrls}
    here = _at_period(sc, sc.step)
    columns = [(f"controller period T = {sc.step:g} s (this run)", own,
                {c: _varrho(here, c) for c in ctrls}, sampled_layer_gains(here))]
    if sc.step > FAST_PERIOD * (1 + 1e-9):
        try:
            fast_runs, fast_sc = faster_point_runs(sc, FAST_PERIOD, window[1], ctrls,
                                                   own[ctrls[0]].fmi_version, fmu)
        except Exception as exc:     # noqa: BLE001 - the figure must not cost the run's results
            columns.append((f"T = {FAST_PERIOD:g} s: extra run not possible ({exc})"[:90], {},
                            columns[0][2], {}))
        else:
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
