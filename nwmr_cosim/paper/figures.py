"""PNG figures like the paper's Figs. 5-10, plus the sliding-variable figures (matplotlib, Agg
backend, written atomically).

Paper mode: fig5/fig7 trajectory, orientation and the three errors for offset/load, fig6/fig8
the wheel torques, fig9 the 11-18 s zoom of the errors under the shock, fig10 its torques, and
per experiment `<experiment>_sliding.png` (s_1, s_2 of CSMDC and AFNTSMDC against the boundary
layer, at the run's period and a faster one: ``paper.sliding``). Run mode: <scenario>_tracking.png,
<scenario>_inputs.png, <scenario>_sliding.png when CSMDC or AFNTSMDC ran and, when the metrics
window is not the whole run, <scenario>_errors_window.png.

Every figure has a fixed size (``FIGSIZE`` in inches at ``DPI``), each controller one colour
and one line style in all of them (``STYLES``: colours of distinct grey levels, so a grey print
stays readable), and fixed margins instead of ``tight_layout`` (which costs about as much as
drawing the figure). Lines are single paths (``drawstyle="steps-post"`` for sampled signals):
no per-sample artists.
"""

from __future__ import annotations

import os

from ..core.io import atomic_write_bytes
from ..laws.metrics import window_mask, wrap_angle
from . import sliding as plots_sliding
from .canvas import (DPI, FIGSIZE, STYLES, grid, load_text_cache, plt, png_bytes, png_size,
                     reusable_figure, save_text_cache, style)
from .tables import figure_caption, figure_order  # noqa: F401  (captions are report text)
from .sliding_runs import faster_name

__all__ = ["STYLES", "FIGSIZE", "DPI", "png_size", "style", "tracking_figure", "inputs_figure",
           "errors_figure", "zoom_window", "figure_jobs", "faster_csv_jobs", "figure_templates",
           "prewarm",
           "make_figures", "figure_caption", "figure_order", "save_text_cache"]

_REF = {"color": "#BBBBBB", "ls": "-", "lw": 3.0}
ZOOM = 0.2      # s, the inputs figures' zoom window: 20 samples at the paper's 10 ms


def _controllers(runs):
    return ", ".join(c for c, r in runs.items() if len(r.t))


def _tracking_axes():
    fig = plt.figure(figsize=FIGSIZE["tracking"], dpi=DPI)
    gs = fig.add_gridspec(3, 2, left=0.07, right=0.98, top=0.90, bottom=0.07,
                          hspace=0.45, wspace=0.22)
    fig.add_subplot(gs[0:2, 0])
    fig.add_subplot(gs[2, 0])
    ax_c, ax_d, ax_e = (fig.add_subplot(gs[i, 1]) for i in range(3))
    ax_d.sharex(ax_c)
    ax_e.sharex(ax_c)
    ax_c.tick_params(labelbottom=False)
    ax_d.tick_params(labelbottom=False)
    return fig


def tracking_figure(runs, title, reuse=False):
    """(a) trajectory, (b) orientation, (c)-(e) x_e, y_e, phi_e of every run: like Figs. 5, 7.

    Parameters
    ----------
    runs : dict
        {controller: RunResult} of one experiment.
    title : str
        Suptitle (says what is compared).

    Returns
    -------
    matplotlib.figure.Figure
        Size ``FIGSIZE["tracking"]``; lengths in m (errors in cm), angles in rad, time in s.
    """
    fig = reusable_figure("tracking", (), _tracking_axes, reuse)
    ax_a, ax_b, ax_c, ax_d, ax_e = fig.axes
    ref_done = False
    for c, r in runs.items():
        if not len(r.t):
            continue
        if not ref_done:
            ax_a.plot(r.reference["x_r"], r.reference["y_r"], label="reference", **_REF)
            ax_b.plot(r.t, wrap_angle(r.reference["phi_r"]), label="reference", **_REF)
            ref_done = True
        ax_a.plot(r.outputs["x"], r.outputs["y"], **style(c))
        ax_b.plot(r.t, wrap_angle(r.outputs["phi"]), **style(c))
        ax_c.plot(r.t, 100 * r.errors["x_e"], **style(c))
        ax_d.plot(r.t, 100 * r.errors["y_e"], **style(c))
        ax_e.plot(r.t, r.errors["phi_e"], **style(c))
    ax_a.set(xlabel="x (m)", ylabel="y (m)", title="(a) trajectory in the plane")
    ax_a.set_aspect("equal", adjustable="datalim")
    ax_b.set(xlabel="t (s)", ylabel="phi (rad)", title="(b) orientation, wrapped to (-pi, pi]")
    ax_c.set(ylabel="x_e (cm)", title="(c) x-axis tracking error x_e")
    ax_d.set(ylabel="y_e (cm)", title="(d) y-axis tracking error y_e")
    ax_e.set(xlabel="t (s)", ylabel="phi_e (rad)", title="(e) orientation error phi_e")
    grid((ax_a, ax_b, ax_c, ax_d, ax_e))
    ax_a.legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    return fig


def zoom_window(sc, window):
    """The inputs figure's zoom: ZOOM seconds at the first disturbance onset inside `window`
    (the shock), otherwise at the window's middle, on the sample grid.

    Parameters
    ----------
    sc : Scenario
    window : (float, float)
        The plotted time window, s.

    Returns
    -------
    (float, float)
        Zoom start and end, s.
    """
    t0, t1 = window
    starts = [d.t_start for d in sc.disturbances if t0 <= d.t_start < t1]
    a = min(starts) if starts else 0.5 * (t0 + t1)
    a = round(a / sc.step) * sc.step
    a = max(t0, min(a, t1 - ZOOM))
    return a, min(t1, a + ZOOM)


def _inputs_axes(n):
    fig, axs = plt.subplots(n, 3, figsize=FIGSIZE["inputs"], dpi=DPI, squeeze=False,
                            gridspec_kw={"width_ratios": (1.0, 1.0, 0.55),
                                                       "left": 0.07, "right": 0.985, "top": 0.88,
                                                       "bottom": 0.07, "hspace": 0.25,
                                                       "wspace": 0.16})
    for i in range(n):              # (a) and (b) share one time axis, the zooms another
        for j in (0, 1):
            if i or j:
                axs[i, j].sharex(axs[0, 0])
        if i:
            axs[i, 2].sharex(axs[0, 2])
        axs[i, 1].sharey(axs[i, 0])     # the zoom keeps its own scale, so its steps show
        axs[i, 1].tick_params(labelleft=False)
        if i < n - 1:                   # shared time axes: labels on the bottom row only
            for ax in axs[i]:
                ax.tick_params(labelbottom=False)
    fig.nwmr_axs = axs
    return fig


def inputs_figure(runs, title, window=None, zoom=None, reuse=False):
    """Wheel torque commands, one row per controller: (a) tau_R and (b) tau_L over `window`,
    (c) both on the short `zoom` window where each sample is one step: like Figs. 6, 8, 10
    (torques in N.m, not the paper's motor volts).

    Torques are drawn as zero-order holds (``steps-post``): the command of t_n acts on
    [t_n, t_n + h], which is what the plant receives. Each row shares its y axis, so the two
    wheels compare at the same scale; the zoom has its own.

    Parameters
    ----------
    runs : dict
        {controller: RunResult} of one experiment.
    title : str
        Suptitle.
    window : (float, float) or None
        Time window of columns (a), (b), s (None: the whole run).
    zoom : (float, float) or None
        Time window of column (c), s (None: ZOOM s at the middle of the window).

    Returns
    -------
    matplotlib.figure.Figure
        Size ``FIGSIZE["inputs"]``; the line of controller C's tau_R (tau_L) in column (a)
        ((b)) is labelled "C tau_R" ("C tau_L"), in column (c) "C tau_R zoom" ("C tau_L zoom").
    """
    ctrls = [c for c, r in runs.items() if len(r.t)] or list(runs) or ["-"]
    n = len(ctrls)
    fig = reusable_figure("inputs", (n,), lambda: _inputs_axes(n), reuse)
    axs = fig.nwmr_axs
    t_first = next((r.t for r in runs.values() if len(r.t)), None)
    if window is None and t_first is not None:
        window = (float(t_first[0]), float(t_first[-1]))
    if zoom is None and window is not None:
        zoom = (0.5 * sum(window), 0.5 * sum(window) + ZOOM)
    for i, c in enumerate(ctrls):
        r = runs.get(c)
        ax_r, ax_l, ax_z = axs[i]
        if r is None or not len(r.t):
            ax_r.text(0.5, 0.5, "no samples (run failed at start)", transform=ax_r.transAxes,
                      ha="center")
            continue
        z = zoom
        m = window_mask(r.t, window)
        mz = window_mask(r.t, z)
        st = style(c, drawstyle="steps-post")
        ax_r.plot(r.t[m], r.inputs["tau_R"][m], **{**st, "label": f"{c} tau_R"})
        ax_l.plot(r.t[m], r.inputs["tau_L"][m], **{**st, "label": f"{c} tau_L"})
        ax_z.plot(r.t[mz], r.inputs["tau_R"][mz], **{**st, "lw": 1.5, "label": f"{c} tau_R zoom"})
        ax_z.plot(r.t[mz], r.inputs["tau_L"][mz], **{**st, "lw": 1.5, "alpha": 0.4,
                                                      "label": f"{c} tau_L zoom"})
        for ax in (ax_r, ax_l):
            ax.axvspan(z[0], z[1], color="#DDDDDD", zorder=0)
        ax_r.set_ylabel(f"{c}\ntorque (N.m)")
    if window is not None:
        axs[0, 0].set_title(f"(a) right wheel tau_R, {window[0]:g}-{window[1]:g} s (zoom shaded)",
                            fontsize=10)
        axs[0, 1].set_title("(b) left wheel tau_L, same window", fontsize=10)
        axs[0, 2].set_title(f"(c) zoom {zoom[0]:.2f}-{zoom[1]:.2f} s\ntau_R dark, tau_L light",
                            fontsize=10)
    for ax in axs[-1]:
        ax.set_xlabel("t (s)")
    grid(axs[:, :2].ravel(), 5, 4)
    grid(axs[:, 2], 3, 4)
    fig.suptitle(title, fontsize=11)
    return fig


def _errors_axes():
    return plt.subplots(3, 1, figsize=FIGSIZE["errors"], dpi=DPI, sharex=True,
                        gridspec_kw={"left": 0.1, "right": 0.98, "top": 0.89, "bottom": 0.08,
                                     "hspace": 0.3})[0]


def errors_figure(runs, title, window, reuse=False):
    """(a)-(c) x_e, y_e, phi_e of every run over the window: like Fig. 9 (11-18 s).

    Parameters
    ----------
    runs : dict
        {controller: RunResult} of one experiment.
    title : str
        Suptitle.
    window : (float, float)
        Time window, s.

    Returns
    -------
    matplotlib.figure.Figure
        Size ``FIGSIZE["errors"]``; x_e, y_e in cm, phi_e in rad, time in s.
    """
    fig = reusable_figure("errors", (), _errors_axes, reuse)
    axs = fig.axes
    for c, r in runs.items():
        if not len(r.t):
            continue
        m = window_mask(r.t, window)
        axs[0].plot(r.t[m], 100 * r.errors["x_e"][m], **style(c))
        axs[1].plot(r.t[m], 100 * r.errors["y_e"][m], **style(c))
        axs[2].plot(r.t[m], r.errors["phi_e"][m], **style(c))
    axs[0].set(ylabel="x_e (cm)", title="(a) x-axis tracking error x_e")
    axs[1].set(ylabel="y_e (cm)", title="(b) y-axis tracking error y_e")
    axs[2].set(ylabel="phi_e (rad)", xlabel="t (s)", title="(c) orientation error phi_e")
    grid(axs)
    axs[0].legend(fontsize=8, ncol=4, loc="upper right")
    fig.suptitle(title)
    return fig


def _save(fig, outdir, name):
    path = os.path.join(outdir, name)
    # savefig's pixels, drawn with the text caches and encoded by canvas.png_bytes
    atomic_write_bytes(path, png_bytes(fig, DPI))
    if not getattr(fig, "nwmr_reused", False):
        plt.close(fig)
    return path


_PAPER = {"offset": (5, 6, "with initial posture offset"), "load": (7, 8, "with load uncertainty"),
          "disturbance": (9, 10, "under external disturbance")}

def figure_jobs(outdir, scenarios, results, paper_mode, fmu=None, faster=None, csvs=True):
    """Zero-argument callables, each writing one figure and returning its path, with the
    figure's kind as attribute ``kind`` ("sliding", "tracking", "inputs", "errors") and that
    path as ``path``; the slowest (the sliding-variable figures) first.

    Parameters
    ----------
    outdir : str
    scenarios : list of Scenario
    results : dict
        {scenario name: {controller: RunResult}}.
    paper_mode : bool
        Paper file names and figure numbers (Figs. 5-10).
    fmu : str or None
        Plant FMU of the faster-period runs (None: the scenario's ``fmu_path``, else bundled).
    faster : dict or None
        {scenario name: {controller: RunResult}} holding the faster-period runs already made
        (``paper.sliding_runs.faster_scenarios``, keyed by their names); the sliding figure of a
        scenario without them says so (figures never simulate).
    csvs : bool
        The sliding figures' jobs write their faster runs' data too (False: the caller does,
        with ``faster_csv_jobs``).
    """
    faster = faster or {}
    jobs, slow = [], []

    def job(make, name, kind):
        def write():
            return _save(make(), outdir, name)
        write.kind = kind           # the figure kind: paper.forks.parallel draws a kind in one place
        write.path = os.path.join(outdir, name)     # the file it writes (what it returns)
        (slow if kind == "sliding" else jobs).append(write)

    for sc in scenarios:
        runs = results[sc.name]
        whole = (0.0, sc.duration)
        if plots_sliding.sliding_controllers(runs):
            job(lambda sc=sc, runs=runs, fast=faster.get(faster_name(sc)):
                plots_sliding.sliding_job_figure(sc, runs, outdir, fmu=fmu, reuse=True,
                                                 faster=fast, write_csvs=csvs),
                f"{sc.name}_sliding.png", "sliding")
        if paper_mode and sc.name in _PAPER:
            a, b, what = _PAPER[sc.name]
            if sc.name == "disturbance":
                win = sc.metrics_window() or whole
                job(lambda runs=runs, win=win, a=a, what=what: errors_figure(
                    runs, f"Fig. {a}: tracking errors of {_controllers(runs)} {what} "
                          f"({win[0]:g}-{win[1]:g} s)", win, reuse=True),
                    f"fig{a}_{sc.name}_errors.png", "errors")
            else:
                win = whole
                job(lambda runs=runs, a=a, what=what: tracking_figure(
                    runs, f"Fig. {a}: circular tracking of {_controllers(runs)} {what}",
                    reuse=True),
                    f"fig{a}_{sc.name}_tracking.png", "tracking")
            job(lambda runs=runs, win=win, sc=sc, b=b, what=what: inputs_figure(
                runs, f"Fig. {b}: wheel torque commands {what}, as held by the plant "
                      f"(controller period {sc.step:g} s; the paper plots motor volts)",
                win, zoom_window(sc, win), reuse=True), f"fig{b}_{sc.name}_inputs.png", "inputs")
            continue
        n = sc.name
        job(lambda runs=runs, n=n: tracking_figure(
            runs, f"{n}: tracking of {_controllers(runs)}", reuse=True), f"{n}_tracking.png",
            "tracking")
        job(lambda runs=runs, n=n, sc=sc: inputs_figure(
            runs, f"{n}: wheel torque commands of {_controllers(runs)} "
                  f"(controller period {sc.step:g} s)", whole, zoom_window(sc, whole), reuse=True),
            f"{n}_inputs.png", "inputs")
        win = sc.metrics_window()
        if sc.window is not None and win is not None:
            job(lambda runs=runs, n=n, win=win: errors_figure(
                runs, f"{n}: tracking errors of {_controllers(runs)}, "
                      f"{win[0]:g}-{win[1]:g} s", win, reuse=True), f"{n}_errors_window.png",
                "errors")
    return slow + jobs


def faster_csv_jobs(outdir, scenarios, results, faster=None):
    """Zero-argument callables, one per scenario with a sliding figure, each writing the data of
    the faster runs that figure draws (``sliding.write_faster_csvs``) and returning the paths
    written, joined by NUL: the jobs of ``figure_jobs(..., csvs=False)``'s files, apart (short
    file writes for whichever output process runs out of figures first, not the one drawing
    the sliding figures).

    Parameters
    ----------
    outdir, scenarios, results, faster
        As ``figure_jobs``.
    """
    faster = faster or {}
    return [lambda sc=sc, runs=results[sc.name], fast=faster.get(faster_name(sc)):
            "\0".join(plots_sliding.write_faster_csvs(sc, runs, outdir, fast))
            for sc in scenarios if plots_sliding.sliding_controllers(results[sc.name])]


def figure_templates(scenarios, paper_mode):
    """{(kind, layout): build} of the figures that ``figure_jobs`` of `scenarios` will reuse,
    predicted from the scenarios alone (every run with samples): what ``prewarm`` builds
    before the runs end. A wrong guess (a run that failed at its start) only costs speed: that
    job builds its own figure."""
    out = {}
    for sc in scenarios:
        rows, nc = plots_sliding.sliding_layout(sc)
        if rows:
            out[("sliding", (rows, nc))] = lambda rows=rows, nc=nc: plots_sliding.sliding_axes(rows,
                                                                                              nc)
        n = len(sc.controllers) or 1
        out[("inputs", (n,))] = lambda n=n: _inputs_axes(n)
        if paper_mode and sc.name in _PAPER:
            kind = "errors" if sc.name == "disturbance" else "tracking"
        else:
            kind = "tracking"
            if sc.window is not None:
                out[("errors", ())] = _errors_axes
        out[(kind, ())] = _errors_axes if kind == "errors" else _tracking_axes
    return out


def prewarm(scenarios, paper_mode, running=None):
    """Build the reusable figures of `scenarios` (``figure_templates``) in this process, before
    the figure jobs fork from it, while `running()` says the runs are still going on.

    Building a figure's axes costs a third to half of drawing it; built here while the runs go
    on in another process (paper._runs), the forked figure workers inherit them instead of each
    building its own. Once the runs are over, a figure built here delays every figure: the rest
    are left to the figure job that first needs one (the same figure, built in the process
    that draws its kind). Drawing them here as well would warm more (tick artists, text
    caches) but costs as much as it saves in the workers, and makes this process, not the
    runs, the longer of the two (bench/bench_figures.py --command). Reused figures draw the
    same pixels as new ones (tests/test_plots.py). The text caches are filled from their disk
    copy here too (``canvas.load_text_cache``), once for every figure process; each figure
    process merges what it adds into it when its figures are done (``save_text_cache``,
    called by paper's output processes).

    Parameters
    ----------
    scenarios : list of Scenario
    paper_mode : bool
    running : callable or None
        Whether the runs are still going on (None: build every figure).
    """
    load_text_cache()
    for (kind, layout), build in figure_templates(scenarios, paper_mode).items():
        if running is not None and not running():
            break
        reusable_figure(kind, layout, build, reuse=True)


def make_figures(outdir, scenarios, results, paper_mode, fmu=None, faster=None):
    """Write the figures in this process; returns their paths (``figure_jobs``' arguments)."""
    return [j() for j in figure_jobs(outdir, scenarios, results, paper_mode, fmu=fmu,
                                     faster=faster)]
