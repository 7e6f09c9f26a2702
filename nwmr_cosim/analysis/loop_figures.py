"""The analysis figures (``AnalysisResult.plot`` and the PNGs of ``nwmr-cosim analyze``).

Every curve is drawn and told apart: a colour per loop model (continuous, sampled,
sampled + delay), the nominal plant as a wide solid line and the payload plant as a thin dashed
line over it, so where the two coincide both stay visible and the legend names both. The Bode
figures mark, per curve and with the numbers of analysis.json: the gain crossover w_gc (a dot
on |L| = 1), the phase margin (a vertical bar from the phase at w_gc to -180 deg) and the gain
margin (a vertical bar at the phase crossover w_pc from |L| to 1), with the values in the
legend. Each function takes an ``AnalysisResult`` and returns a ``control.ControlPlot``; it
neither saves nor closes figures (``pipeline.write_plots`` does)."""

from __future__ import annotations

import math

import control as ct
import numpy as np

from .settings import CASES

__all__ = ["KINDS", "FIGURES", "bode", "nyquist", "singular_values", "step", "sweep",
           "cascade_decay", "curve_style"]

VARIANTS = ("continuous", "sampled", "sampled_delay")
COLORS = {"continuous": "C0", "sampled": "C1", "sampled_delay": "C2"}


def curve_style(case, variant):
    """Line properties of one (plant case, loop model) curve: colour by model, the payload
    dashed and thin over the nominal's wide solid line."""
    if case == "nominal":
        return {"color": COLORS[variant], "linestyle": "-", "linewidth": 3.0, "alpha": 0.55,
                "zorder": 2}
    return {"color": COLORS[variant], "linestyle": "--", "linewidth": 1.3, "alpha": 1.0,
            "zorder": 3}


def _pyplot():
    import matplotlib.pyplot as plt
    return plt


def _omega(result):
    T = result.data["settings"]["period_s"]
    return np.logspace(-1, math.log10(math.pi / T), 400)       # rad/s, up to Nyquist


def _phase_at(sys, line, w):
    """The phase (deg) of `sys` at `w`, on the 360-degree branch the drawn `line` takes there."""
    x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
    drawn = float(np.interp(math.log(w), np.log(x), y))
    exact = math.degrees(float(np.angle(np.asarray(sys.frequency_response([w]).complex).ravel()[0])))
    return exact + 360.0 * round((drawn - exact) / 360.0)


def _margin_label(m):
    pm = "PM inf" if m["pm_deg"] is None else f"PM {m['pm_deg']:.1f} deg at {m['w_gc']:.1f} rad/s"
    gm = "GM inf" if m["gm"] is None else f"GM {m['gm_db']:.1f} dB at {m['w_pc']:.0f} rad/s"
    lo = "" if m["gm_lower"] is None else f", GM- {m['gm_lower_db']:.1f} dB"
    return f"{pm}, {gm}{lo}"


def bode(result, channel="v", trim="circle"):
    """Bode plot of the loop-at-a-time transfers L_channel: both plants, three loop models,
    crossover and margins marked."""
    keys = [(case, var) for case in CASES for var in VARIANTS]
    systems = [result.inner_loops[case][trim][var].channels[channel] for case, var in keys]
    marg = [result.margins(channel, case, trim, var) for case, var in keys]
    labels = [f"{case} {var}: {_margin_label(m)}" for (case, var), m in zip(keys, marg)]
    cp = ct.bode_plot(systems, omega=_omega(result), label=labels, display_margins=False,
                      title=f"Loop transfer L_{channel} (channel {channel} broken, other closed), "
                            f"{trim}")
    ax_mag, ax_ph = cp.axes[0, 0], cp.axes[1, 0]
    db = ax_mag.get_yscale() != "log"
    unit = 0.0 if db else 1.0
    for k, ((case, var), m) in enumerate(zip(keys, marg)):
        st = curve_style(case, var)
        mag_line, ph_line = cp.lines[0, 0][k], cp.lines[1, 0][k]
        for line in (mag_line, ph_line):
            line.set(**st)
        mark = dict(color=st["color"], zorder=4)
        if m["w_gc"] is not None and m["pm_deg"] is not None:
            ph = _phase_at(systems[k], ph_line, m["w_gc"])
            ax_mag.plot([m["w_gc"]], [unit], "o", ms=6 if case == "nominal" else 3.5, **mark)
            ax_ph.plot([m["w_gc"]] * 2, [ph, ph - m["pm_deg"]], "-", lw=2.0 if case == "nominal" else 1.0,
                       **mark)
            ax_ph.plot([m["w_gc"]], [ph], "o", ms=6 if case == "nominal" else 3.5, **mark)
        for g, w in ((m["gm"], m["w_pc"]), (m["gm_lower"], m["w_pc_lower"])):
            if g is None or w is None:
                continue
            at = 20 * math.log10(1 / g) if db else 1 / g
            ax_mag.plot([w, w], [at, unit], "-", lw=2.0 if case == "nominal" else 1.0, **mark)
            ax_mag.plot([w], [at], "v" if g > 1 else "^", ms=6 if case == "nominal" else 3.5, **mark)
    ax_mag.axhline(unit, color="0.4", lw=0.7, ls=":")
    ref = -180.0
    lo, hi = ax_ph.get_ylim()
    while ref - 360 >= lo:
        ref -= 360
    while ref <= hi:
        ax_ph.axhline(ref, color="0.4", lw=0.7, ls=":")
        ref += 360
    for ax in cp.figure.axes:          # python-control's legend covers the curves: one, below
        if ax.get_legend() is not None:
            ax.get_legend().remove()
    handles, names = ax_mag.get_legend_handles_labels()
    cp.legend = ax_ph.legend(handles, names, fontsize=6.5, loc="lower left", title_fontsize=7,
                             title="wide solid: nominal, thin dashed over it: payload; "
                                   "o w_gc, bar PM (phase) / GM (gain)")
    cp.figure.set_size_inches(9, 7)
    return cp


def nyquist(result, zoom=False, trim="circle"):
    """Nyquist plot of the sampled loop-at-a-time transfers of both plants (zoom: near -1 with
    the unit circle, where Ms and PM are read)."""
    keys = [(case, ch) for case in CASES for ch in ("v", "omega")]
    systems = [result.inner_loops[case][trim]["sampled"].channels[ch] for case, ch in keys]
    labels = [f"{case} L_{ch}" for case, ch in keys]
    cp = ct.nyquist_plot(systems, label=labels,
                         title="Nyquist near -1, sampled PI loops" if zoom
                         else f"Nyquist, sampled PI loops at the {trim}")
    colors = {"v": "C0", "omega": "C3"}
    for k, (case, ch) in enumerate(keys):
        wide = case == "nominal"
        for group in cp.lines[k]:
            for line in group:
                line.set(color=colors[ch], linewidth=3.0 if wide else 1.2, alpha=0.5 if wide else 1.0,
                         zorder=2 if wide else 3)
    ax = cp.axes[0, 0]
    if zoom:
        th = np.linspace(0, 2 * math.pi, 200)
        ax.plot([-1.0], [0.0], "r+")
        ax.plot(np.cos(th), np.sin(th), "k:", lw=0.8)
        ax.set_xlim(-3, 1)
        ax.set_ylim(-2, 2)
        ax.set_aspect("equal")
    cp.legend = ax.legend(fontsize=7, title="wide: nominal, thin: payload", title_fontsize=7)
    cp.figure.set_size_inches(7, 6)
    return cp


def singular_values(result, case="nominal", trim="circle"):
    """Singular values of the sampled MIMO loop: L = G K, S and T."""
    lp = result.inner_loops[case][trim]["sampled"]
    w = _omega(result)[:-1]
    cp = ct.singular_values_plot([lp.L, lp.S, lp.T], omega=w, label=["L = G K", "S", "T"],
                                 title=f"Singular values, sampled MIMO loop, {case}, {trim}")
    cp.figure.set_size_inches(8, 5)
    return cp


def step(result, trim="circle"):
    """Closed-loop steps T_ii of every model and plant, and the FMU co-simulation's step."""
    plt = _pyplot()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    T = result.data["settings"]["period_s"]
    lines = np.empty((1, 2), dtype=object)
    for i, ch in enumerate(("v", "omega")):
        ax, drawn = axs[i], []
        for case in CASES:
            for var in VARIANTS:
                lp = result.inner_loops[case][trim][var]
                tt = np.arange(0, 1.0 + T / 2, T) if lp.sampled else np.linspace(0, 1.0, 1001)
                r = ct.step_response(lp.T[i, i], tt)
                drawn += ax.plot(r.time, np.asarray(r.outputs).ravel(), label=f"{case} {var}",
                                 drawstyle="steps-post" if lp.sampled else "default",
                                 **curve_style(case, var))
        val = (result.validation or {}).get(f"velocity_step_{ch}")
        if val is not None:
            stp = val["step"][i]
            drawn += ax.plot(val["t"], val[f"{ch}_nl"] / stp, "k.", ms=3, label="FMU co-sim (nominal)",
                             zorder=5)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{ch} / {ch}_d step")
        ax.set_title(f"Closed-loop step, channel {ch}")
        ax.grid(True)
        ax.legend(fontsize=7, title="wide solid: nominal, dashed: payload", title_fontsize=7)
        lines[0, i] = drawn
    return ct.ControlPlot(lines, np.array([axs]), fig)


def sweep(result):
    """Minimum phase margin over the mass and inertia sweeps (gaps: unstable)."""
    plt = _pyplot()
    res = result.data
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    lines = np.empty((1, 2), dtype=object)
    styles = (("continuous", dict(marker="o", ls="-", lw=2.5, alpha=0.6, ms=4)),
              ("sampled", dict(marker="s", ls="--", lw=1.2, ms=3)))
    for i, which in enumerate(("mass", "inertia")):
        ax, drawn = axs[i], []
        for var, style in styles:
            g = res["sweep"][var][which]["grid"]
            f = [r[0] for r in g]
            pm = [r[2] if r[1] and r[2] is not None else np.nan for r in g]
            drawn += ax.semilogx(f, pm, label=var, **style)
        ax.axhline(res["sweep"]["sampled"]["pm_min_deg"], color="r", lw=0.8)
        ax.set_xlabel(f"{which} factor (plant / controller nominal)")
        ax.set_ylabel("min phase margin (deg); gaps: unstable")
        ax.grid(True, which="both")
        ax.legend()
        lines[0, i] = drawn
    return ct.ControlPlot(lines, np.array([axs]), fig)


def cascade_decay(result):
    """||p_e|| of CKC on the circle from the FMU co-simulation against the slowest cascade
    eigenvalue (needs the analysis' validation)."""
    dec = (result.validation or {}).get("ckc_circle_decay")
    if dec is None:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    drawn = ax.semilogy(dec["t"], dec["e_norm"], label="FMU co-sim ||p_e||")
    t0 = dec["window"][0]
    k0 = int(np.searchsorted(dec["t"], t0))
    drawn += ax.semilogy(dec["t"], dec["e_norm"][k0] * np.exp(-dec["predicted"] * (dec["t"] - dec["t"][k0])),
                         "--", label=f"exp(-{dec['predicted']:.3f} t), slowest cascade eigenvalue")
    ax.axvspan(*dec["window"], color="0.9", label="fit window")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("||p_e|| (m, rad)")
    ax.set_title("CKC on the circle from a 1 mm offset")
    ax.grid(True, which="both")
    ax.legend(fontsize=8)
    lines = np.empty((1, 1), dtype=object)
    lines[0, 0] = drawn
    return ct.ControlPlot(lines, np.array([[ax]]), fig)


KINDS = {"bode": bode, "nyquist": nyquist, "singular_values": singular_values, "step": step,
         "sweep": sweep, "cascade_decay": cascade_decay}

# the PNGs of `nwmr-cosim analyze`, in order: file name -> (kind, keyword arguments)
FIGURES = {"bode_L_v.png": ("bode", {"channel": "v"}),
           "bode_L_omega.png": ("bode", {"channel": "omega"}),
           "nyquist_sampled.png": ("nyquist", {}),
           "nyquist_sampled_zoom.png": ("nyquist", {"zoom": True}),
           **{f"singular_values_{case}.png": ("singular_values", {"case": case}) for case in CASES},
           "step_inner.png": ("step", {}),
           "sweep_pm.png": ("sweep", {}),
           "cascade_decay.png": ("cascade_decay", {})}
