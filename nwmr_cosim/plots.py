"""PNG figures like the paper's Figs. 5-10 (matplotlib, Agg backend, written atomically).

Paper mode: fig5/fig7 trajectory, orientation and the three errors for offset/load, fig6/fig8
the wheel torques, fig9 the 11-18 s zoom of the errors under the shock, fig10 its torques.
Run mode: <scenario>_tracking.png, <scenario>_inputs.png and, when the metrics window is not
the whole run, <scenario>_errors_window.png.
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .io import atomic_savefig  # noqa: E402
from .metrics import window_mask, wrap_angle  # noqa: E402

__all__ = ["tracking_figure", "inputs_figure", "errors_figure", "figure_jobs", "make_figures"]

_COLORS = {"CKC": "tab:blue", "RSMKC": "tab:green", "CSMDC": "tab:orange", "AFNTSMDC": "tab:red"}


def _style(c):
    return {"color": _COLORS.get(c), "lw": 1.1, "label": c}


def tracking_figure(runs, title):
    """(a) trajectory, (b) orientation, (c)-(e) x_e, y_e, phi_e: like Figs. 5 and 7."""
    fig = plt.figure(figsize=(11, 8.5))
    gs = fig.add_gridspec(3, 2)
    ax_a = fig.add_subplot(gs[0:2, 0])
    ax_b = fig.add_subplot(gs[2, 0])
    ax_c, ax_d, ax_e = (fig.add_subplot(gs[i, 1]) for i in range(3))
    ref_done = False
    for c, r in runs.items():
        if not len(r.t):
            continue
        if not ref_done:
            ax_a.plot(r.reference["x_r"], r.reference["y_r"], "k--", lw=1.0, label="reference")
            ax_b.plot(r.t, wrap_angle(r.reference["phi_r"]), "k--", lw=1.0, label="reference")
            ref_done = True
        ax_a.plot(r.outputs["x"], r.outputs["y"], **_style(c))
        ax_b.plot(r.t, wrap_angle(r.outputs["phi"]), **_style(c))
        ax_c.plot(r.t, 100 * r.errors["x_e"], **_style(c))
        ax_d.plot(r.t, 100 * r.errors["y_e"], **_style(c))
        ax_e.plot(r.t, r.errors["phi_e"], **_style(c))
    ax_a.set(xlabel="x (m)", ylabel="y (m)", title="(a) trajectory")
    ax_a.set_aspect("equal", adjustable="datalim")
    ax_b.set(xlabel="t (s)", ylabel="phi (rad)", title="(b) orientation")
    ax_c.set(ylabel="x_e (cm)", title="(c) x-axis tracking error")
    ax_d.set(ylabel="y_e (cm)", title="(d) y-axis tracking error")
    ax_e.set(xlabel="t (s)", ylabel="phi_e (rad)", title="(e) orientation error")
    for ax in (ax_a, ax_b, ax_c, ax_d, ax_e):
        ax.grid(True, alpha=0.3)
    ax_a.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def inputs_figure(runs, title, window=None):
    """(a) right, (b) left wheel torque commands: like Figs. 6, 8 and 10 (torques, not volts)."""
    fig, axs = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for c, r in runs.items():
        if not len(r.t):
            continue
        m = window_mask(r.t, window)
        axs[0].plot(r.t[m], r.inputs["tau_R"][m], **_style(c))
        axs[1].plot(r.t[m], r.inputs["tau_L"][m], **_style(c))
    axs[0].set(ylabel="tau_R (N.m)", title="(a) right wheel torque")
    axs[1].set(ylabel="tau_L (N.m)", xlabel="t (s)", title="(b) left wheel torque")
    for ax in axs:
        ax.grid(True, alpha=0.3)
    axs[0].legend(fontsize=8, ncol=4)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def errors_figure(runs, title, window):
    """(a)-(c) x_e, y_e, phi_e over the window: like Fig. 9 (11-18 s)."""
    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for c, r in runs.items():
        if not len(r.t):
            continue
        m = window_mask(r.t, window)
        axs[0].plot(r.t[m], 100 * r.errors["x_e"][m], **_style(c))
        axs[1].plot(r.t[m], 100 * r.errors["y_e"][m], **_style(c))
        axs[2].plot(r.t[m], r.errors["phi_e"][m], **_style(c))
    axs[0].set(ylabel="x_e (cm)", title="(a) x-axis tracking error")
    axs[1].set(ylabel="y_e (cm)", title="(b) y-axis tracking error")
    axs[2].set(ylabel="phi_e (rad)", xlabel="t (s)", title="(c) orientation error")
    for ax in axs:
        ax.grid(True, alpha=0.3)
    axs[0].legend(fontsize=8, ncol=4)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _save(fig, outdir, name):
    path = os.path.join(outdir, name)
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return path


def figure_jobs(outdir, scenarios, results, paper_mode):
    """Zero-argument callables, each writing one figure and returning its path."""
    jobs = []

    def job(make, name):
        jobs.append(lambda: _save(make(), outdir, name))

    if paper_mode:
        names = {"offset": (5, 6, "initial posture offset"), "load": (7, 8, "load uncertainty"),
                 "disturbance": (9, 10, "external disturbance")}
        for sc in scenarios:
            runs = results[sc.name]
            a, b, what = names[sc.name]
            if sc.name == "disturbance":
                win = sc.metrics_window() or (0.0, sc.duration)
                job(lambda runs=runs, win=win, a=a, what=what: errors_figure(
                    runs, f"Fig. {a}: circular tracking under {what} ({win[0]:g}-{win[1]:g} s)", win),
                    f"fig{a}_{sc.name}_errors.png")
                job(lambda runs=runs, win=win, b=b, what=what: inputs_figure(
                    runs, f"Fig. {b}: control input under {what} ({win[0]:g}-{win[1]:g} s)", win),
                    f"fig{b}_{sc.name}_inputs.png")
            else:
                job(lambda runs=runs, a=a, what=what: tracking_figure(
                    runs, f"Fig. {a}: circular tracking with {what}"), f"fig{a}_{sc.name}_tracking.png")
                job(lambda runs=runs, b=b, what=what: inputs_figure(
                    runs, f"Fig. {b}: control input with {what}"), f"fig{b}_{sc.name}_inputs.png")
        return jobs
    for sc in scenarios:
        runs = results[sc.name]
        job(lambda runs=runs, n=sc.name: tracking_figure(runs, f"{n}: tracking"), f"{sc.name}_tracking.png")
        job(lambda runs=runs, n=sc.name: inputs_figure(runs, f"{n}: control input"), f"{sc.name}_inputs.png")
        win = sc.metrics_window()
        if sc.window is not None and win is not None:
            job(lambda runs=runs, n=sc.name, win=win: errors_figure(
                runs, f"{n}: errors {win[0]:g}-{win[1]:g} s", win), f"{sc.name}_errors_window.png")
    return jobs


def make_figures(outdir, scenarios, results, paper_mode):
    """Write the figures in this process; returns their paths."""
    return [j() for j in figure_jobs(outdir, scenarios, results, paper_mode)]
