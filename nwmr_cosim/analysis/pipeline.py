"""The whole analysis (``nwmr-cosim analyze``): runs the linear models and the nonlinear
checks, writes analysis.json, analysis.md and the figures."""

from __future__ import annotations

import math

import control as ct
import numpy as np

from ..controllers.ckc import CKC
from ..core import args
from ..controllers.pi import PIVelocityLoop
from ..controllers.rsmkc import RSMKC
from ..core.io import (
    atomic_savefig,
    atomic_write_json,
    atomic_write_text,
    ensure_output_dir,
    write_failure,
)
from .cascade import cascade, cascade_metrics
from .linear import (
    CASES,
    CIRCLE,
    EPSW,
    SETTLING_BAND,
    pi_loop,
    input_map,
    loop_metrics,
    plant_models,
    poles_json,
    stability_sweep,
)
from .linearize import PlantME
from .nonlinear import nonlinear_circle_decay, nonlinear_velocity_step


# the whole analysis and the CLI
# --------------------------------------------------------------------------------------------
def _ss_json(sys):
    return {"states": list(sys.state_labels), "inputs": list(sys.input_labels),
            "outputs": list(sys.output_labels),
            "A": np.asarray(sys.A).tolist(), "B": np.asarray(sys.B).tolist(),
            "C": np.asarray(sys.C).tolist(), "D": np.asarray(sys.D).tolist()}


LOOP_VARIANTS = {
    "continuous": dict(sampled=False, computation_delay=False),
    "sampled": dict(sampled=True, computation_delay=False),
    "sampled_delay": dict(sampled=True, computation_delay=True),
}


def analyze(actuator_lag=0.02, sweep_factors=None, sweep_refine=10, validate=True, fmu=None):
    """Run the whole analysis; return (results dict for analysis.json, objects dict).

    Parameters
    ----------
    actuator_lag : float
        T_act, s, of the "with actuator lag" variant (FMU parameter T_act).
    sweep_factors : array_like or None
        Grid of mass and inertia factors for ``stability_sweep`` (default: its own).
    sweep_refine : int
        Bisection steps for ``stability_sweep``.
    validate : bool
        Run the two nonlinear co-simulation checks.
    fmu : str or pathlib.Path or None
        Plant FMU (default: bundled).

    Returns
    -------
    (dict, dict)
        (results, objects): results holds only JSON-able numbers (units as the functions
        that make them: ``loop_metrics``, ``cascade_metrics``, ...); objects holds the
        python-control systems (plants, loops, cascades) keyed like results.
    """
    actuator_lag = args.real("actuator_lag", actuator_lag, 0.0, 10.0, unit="s")   # T_act's range
    if sweep_factors is not None:
        sweep_factors = args.reals("sweep_factors", sweep_factors, 0.0, 1e3, lo_open=True)
    sweep_refine = args.integer("sweep_refine", sweep_refine, 0, 60)
    validate = args.flag("validate", validate)
    fmu = args.optional(args.path, "fmu", fmu, "a plant FMU file")
    pi = PIVelocityLoop()
    res = {"schema": 1,
           "settings": {"period_s": pi.period, "kP": pi.kP, "kI": pi.kI, "pi_output": pi.output,
                        "input_map_Bu": input_map(pi).tolist(),
                        "nominal_m0_kg": pi.m0, "nominal_I0_kg_m2": pi.I0,
                        "circle": {"radius_m": CIRCLE["radius"], "omega_rad_s": CIRCLE["omega"],
                                   "v_m_s": CIRCLE["radius"] * CIRCLE["omega"]},
                        "epsw_rad_s": EPSW, "settling_band": SETTLING_BAND,
                        "actuator_lag_variant_T_act_s": actuator_lag,
                        "cases": CASES},
           "plant": {}, "inner_loop": {}, "cascade": {}}
    obj = {"plant": {}, "inner_loop": {}, "cascade": {}}
    with PlantME(fmu) as plant:
        for case, params in CASES.items():
            res["plant"][case], obj["plant"][case] = {}, {}
            res["inner_loop"][case], obj["inner_loop"][case] = {}, {}
            for kind in ("straight", "circle"):
                pl = plant_models(params, kind, plant=plant)
                obj["plant"][case][kind] = pl
                res["plant"][case][kind] = {
                    "trim": pl["op"].to_json(), "linear": _ss_json(pl["full"]),
                    "fd_max_abs_difference": pl["fd_error"],
                    "velocity_eigenvalues": poles_json(np.linalg.eigvals(pl["velocity"].A))}
                r, o = {}, {}
                for var, kw in LOOP_VARIANTS.items():
                    loop = pi_loop(pl["velocity"], pi, **kw)
                    o[var] = loop
                    r[var] = loop_metrics(loop)
                    r[var]["description"] = loop.description
                pl_lag = plant_models(dict(params, T_act=actuator_lag), kind, plant=plant,
                                      fd_check=False)
                loop = pi_loop(pl_lag["velocity"], pi, sampled=True)
                o["sampled_lag"] = loop
                r["sampled_lag"] = loop_metrics(loop)
                r["sampled_lag"]["description"] = loop.description
                res["inner_loop"][case][kind] = r
                obj["inner_loop"][case][kind] = o
        res["sweep"] = {var: stability_sweep(pi=pi, sampled=smp, plant=plant, factors=sweep_factors,
                                             refine=sweep_refine)
                        for var, smp in (("sampled", True), ("continuous", False))}
    rsmkc = RSMKC(switching="sat")
    for case in CASES:
        pv = obj["plant"][case]["circle"]["velocity"]
        res["cascade"][case], obj["cascade"][case] = {}, {}
        for name, ctrl in (("CKC", CKC()), ("RSMKC_sat", rsmkc)):
            r, o = {}, {}
            for var, sampled in (("continuous", False), ("sampled", True)):
                cas = cascade(ctrl, pv, sampled=sampled)
                o[var] = cas
                r[var] = cascade_metrics(cas)
                r[var]["K_outer"] = cas.K_outer.tolist()
            res["cascade"][case][name] = r
            obj["cascade"][case][name] = o
    res["cascade"]["notes"] = (
        "RSMKC_sat: sgn in (58) replaced by the boundary layer sat(s/varrho) with varrho = "
        f"{list(rsmkc.varrho)} (RSMKC(switching='sat')); RSMKC's default switching='sgn' "
        "is discontinuous at s_r = 0 and has no linearisation there.")
    if validate:
        st = nonlinear_velocity_step(0.01, 0.0, 1.0, fmu=fmu)
        st2 = nonlinear_velocity_step(0.0, 0.01, 1.0, fmu=fmu)
        dec = nonlinear_circle_decay(fmu=fmu)
        res["validation"] = {
            "velocity_step_v": {"step": st["step"], "max_error": st["max_error"],
                                "rel_error": st["rel_error"], "operating_point": "circle"},
            "velocity_step_omega": {"step": st2["step"], "max_error": st2["max_error"],
                                    "rel_error": st2["rel_error"], "operating_point": "circle"},
            "ckc_circle_decay": {k: dec[k] for k in ("predicted", "predicted_omega", "measured",
                                                     "measured_omega", "measured_loglinear",
                                                     "rel_error", "window", "offset")}}
        obj["validation"] = {"velocity_step_v": st, "velocity_step_omega": st2, "ckc_circle_decay": dec}
    return res, obj


def _fig(title=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.close("all")
    return plt


def write_plots(out, res, obj):
    """Bode, Nyquist, singular-value, step, sweep and cascade-decay PNGs (atomic writes).

    Parameters
    ----------
    out : pathlib.Path
        Output directory.
    res, obj : dict
        The two dicts of ``analyze``.

    Returns
    -------
    list of str
        File names written.
    """
    files = []
    loops = obj["inner_loop"]

    def save(fig, name):
        fig.tight_layout()
        atomic_savefig(fig, out / name, dpi=110)
        files.append(name)

    T = res["settings"]["period_s"]
    wn = math.pi / T
    w = np.logspace(-1, math.log10(wn * 0.999), 400)
    # Bode: loop-at-a-time transfers, circle, nominal/payload, continuous/sampled
    for ch in ("v", "omega"):
        plt = _fig()
        systems, labels = [], []
        for case in CASES:
            for var in ("continuous", "sampled", "sampled_delay"):
                systems.append(loops[case]["circle"][var].channels[ch])
                labels.append(f"{case} {var}")
        cp = ct.bode_plot(systems, omega=w, label=labels, display_margins=False,
                          title=f"Loop transfer L_{ch} (channel {ch} broken, other closed), circle")
        cp.figure.set_size_inches(8, 6)
        save(cp.figure, f"bode_L_{ch}.png")
    # Nyquist of the sampled loops
    plt = _fig()
    systems = [loops[c]["circle"]["sampled"].channels[ch] for c in CASES for ch in ("v", "omega")]
    labels = [f"{c} L_{ch}" for c in CASES for ch in ("v", "omega")]
    cp = ct.nyquist_plot(systems, label=labels, title="Nyquist, sampled PI loops at the circle")
    cp.figure.set_size_inches(7, 6)
    save(cp.figure, "nyquist_sampled.png")
    # the same, zoomed on the critical point, with the unit circle (Ms and PM read off here)
    plt = _fig()
    cp = ct.nyquist_plot(systems, label=labels, title="Nyquist near -1, sampled PI loops")
    ax = cp.axes[0, 0]
    th = np.linspace(0, 2 * math.pi, 200)
    ax.plot([-1.0], [0.0], "r+")
    ax.plot(np.cos(th), np.sin(th), "k:", lw=0.8)
    ax.set_xlim(-3, 1)
    ax.set_ylim(-2, 2)
    ax.set_aspect("equal")
    cp.figure.set_size_inches(7, 6)
    save(cp.figure, "nyquist_sampled_zoom.png")
    # singular values
    for case in CASES:
        plt = _fig()
        lp = loops[case]["circle"]["sampled"]
        cp = ct.singular_values_plot([lp.L, lp.S, lp.T], omega=w, label=["L = G K", "S", "T"],
                                     title=f"Singular values, sampled MIMO loop, {case}, circle")
        cp.figure.set_size_inches(8, 5)
        save(cp.figure, f"singular_values_{case}.png")
    # step responses: linear closed loop T_ii, and the nonlinear co-simulation check
    plt = _fig()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for i, ch in enumerate(("v", "omega")):
        ax = axs[i]
        for case in CASES:
            for var, ls in (("continuous", "-"), ("sampled", "--"), ("sampled_delay", ":")):
                lp = loops[case]["circle"][var]
                tt = np.arange(0, 1.0 + T / 2, T) if lp.sampled else np.linspace(0, 1.0, 1001)
                r = ct.step_response(lp.T[i, i], tt)
                ax.plot(r.time, np.asarray(r.outputs).ravel(), ls, label=f"{case} {var}",
                        drawstyle="steps-post" if lp.sampled else "default")
        val = obj.get("validation", {}).get(f"velocity_step_{ch}")
        if val is not None:
            stp = val["step"][i]
            ax.plot(val["t"], val[f"{ch}_nl"] / stp, "k.", ms=3, label="FMU co-sim (nominal)")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{ch} / {ch}_d step")
        ax.set_title(f"Closed-loop step, channel {ch}")
        ax.grid(True)
        ax.legend(fontsize=7)
    save(fig, "step_inner.png")
    # sweep
    plt = _fig()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for i, which in enumerate(("mass", "inertia")):
        ax = axs[i]
        for var in ("continuous", "sampled"):
            g = res["sweep"][var][which]["grid"]
            f = [r[0] for r in g]
            pm = [r[2] if r[1] and r[2] is not None else np.nan for r in g]
            ax.semilogx(f, pm, "o-", ms=3, label=var)
        ax.axhline(res["sweep"]["sampled"]["pm_min_deg"], color="r", lw=0.8)
        ax.set_xlabel(f"{which} factor (plant / controller nominal)")
        ax.set_ylabel("min phase margin (deg); gaps: unstable")
        ax.grid(True, which="both")
        ax.legend()
    save(fig, "sweep_pm.png")
    # cascade decay
    dec = obj.get("validation", {}).get("ckc_circle_decay")
    if dec is not None:
        plt = _fig()
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.semilogy(dec["t"], dec["e_norm"], label="FMU co-sim ||p_e||")
        t0 = dec["window"][0]
        k0 = int(np.searchsorted(dec["t"], t0))
        ax.semilogy(dec["t"], dec["e_norm"][k0] * np.exp(-dec["predicted"] * (dec["t"] - dec["t"][k0])),
                    "--", label=f"exp(-{dec['predicted']:.3f} t), slowest cascade eigenvalue")
        ax.axvspan(*dec["window"], color="0.9", label="fit window")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("||p_e|| (m, rad)")
        ax.set_title("CKC on the circle from a 1 mm offset")
        ax.grid(True, which="both")
        ax.legend(fontsize=8)
        save(fig, "cascade_decay.png")
    return files


def _f(x, fmt="{:.3g}", none="n/a"):
    return none if x is None else fmt.format(x)


def markdown(res):
    """analysis.md: the engineer's note, every number taken from ``res`` (this run)."""
    S = res["settings"]
    L = res["inner_loop"]
    m0, I0 = S["nominal_m0_kg"], S["nominal_I0_kg_m2"]
    lines = []
    a = lines.append
    a("# PI inner loop and cascade: linearised analysis")
    a("")
    a("Generated by `nwmr-cosim analyze`; every number below was computed in this run "
      "(analysis.json holds them all). Method: docs/analysis.md.")
    a("")
    a("## Set-up")
    a("")
    a(f"- PI (59): k_P = {S['kP']:g}, k_I = {S['kI']:g}, period T = {S['period_s']:g} s, "
      f"u read as **{S['pi_output']}** (tau = B^-1 M0 u, so the nominal loop is an integrator "
      "under a PI).")
    a(f"- Operating points: the paper's circle (R = {S['circle']['radius_m']:g} m, "
      f"omega_r = {S['circle']['omega_rad_s']:g} rad/s, v_r = {S['circle']['v_m_s']:.3g} m/s) "
      "and straight motion at the same speed, trimmed on the FMU; A, B, C, D from the FMU's "
      "directional derivatives.")
    a("- Sampled loop: plant ZOH-sampled (control.c2d), the controller's own discrete PI "
      "rule. `sampled_delay` adds one sample of computation delay; `sampled_lag` adds the "
      f"FMU actuator lag T_act = {S['actuator_lag_variant_T_act_s']:g} s.")
    a("- Margins: loop-at-a-time (one channel broken at the PI output, the other closed), "
      "control.stability_margins; delay margin = PM / w_gc.")
    a("")
    a("## Plant linearisation")
    a("")
    for case in CASES:
        pc = res["plant"][case]["circle"]
        tr = pc["trim"]["inputs"]
        fd = pc["fd_max_abs_difference"]
        eig = ", ".join(f"{re:.3g}{im:+.3g}j" for re, im in pc["velocity_eigenvalues"])
        a(f"- {case}: circle trim tau_R = {tr['tau_R']:.4g} N.m, tau_L = {tr['tau_L']:.4g} N.m; "
          f"(v, omega) open-loop eigenvalues {eig} 1/s (the h-terms make omega locally "
          f"unstable); directional derivative vs central differences: max |dA| = {fd['A']:.1e}, "
          f"|dB| = {fd['B']:.1e}.")
    a("")
    a("## Inner loop margins (circle)")
    a("")
    a("| case | model | channel | PM (deg) | w_gc (rad/s) | GM up | GM down | delay margin (ms) "
      "| Ms | bandwidth (rad/s) | settling (s) | overshoot (%) |")
    a("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for case in CASES:
        for var in ("continuous", "sampled", "sampled_delay", "sampled_lag"):
            m = L[case]["circle"][var]
            for ch in ("v", "omega"):
                c = m["channels"][ch]
                st = c["step"] or {}
                gmu = "inf" if c["gm"] is None else f"{c['gm']:.3g} ({c['gm_db']:.1f} dB)"
                gml = "-" if c["gm_lower"] is None else f"{c['gm_lower']:.3g} ({c['gm_lower_db']:.1f} dB)"
                a(f"| {case} | {var} | {ch} | {_f(c['pm_deg'], '{:.1f}')} | {_f(c['w_gc'], '{:.1f}')} "
                  f"| {gmu} | {gml} | {_f(c['delay_margin_s'] and c['delay_margin_s'] * 1e3, '{:.1f}')} "
                  f"| {_f(c['ms'], '{:.2f}')} | {_f(c['bandwidth'], '{:.1f}')} "
                  f"| {_f(st.get('SettlingTime'), '{:.3f}')} | {_f(st.get('Overshoot'), '{:.1f}')} |")
    a("")
    nc = L["nominal"]["circle"]
    pc_ = nc["continuous"]["channels"]["v"]["pm_deg"]
    pd_ = nc["sampled"]["channels"]["v"]["pm_deg"]
    wg = nc["sampled"]["channels"]["v"]["w_gc"]
    a(f"Sampling costs phase as theory says: the ZOH delays by T/2, i.e. w_gc T/2 = "
      f"{math.degrees(wg * S['period_s'] / 2):.1f} deg at w_gc = {wg:.1f} rad/s; the v-channel PM "
      f"drops from {pc_:.1f} to {pd_:.1f} deg. A one-sample computation delay costs another "
      f"w_gc T = {math.degrees(wg * S['period_s']):.1f} deg and gives the loop a finite upper gain margin. "
      "The lower gain margin of the omega channel exists because the open loop is unstable "
      "there (h-terms): the loop gain must not fall below that fraction of nominal.")
    a("")
    ms_ch = max(c["ms"] for c in nc["sampled"]["channels"].values())
    a(f"MIMO (sampled, nominal, circle): max sigma(S) = {nc['sampled']['mimo']['ms']:.3f} against "
      f"the largest per-channel Ms {ms_ch:.3f}, max sigma(T) = {nc['sampled']['mimo']['sigma_max_T']:.3f}. "
      "Closed-loop poles (s-plane equivalent of the z-plane poles): "
      + ", ".join(f"{re:.2f}{im:+.2f}j" for re, im in nc["sampled"]["closed_loop_poles_s"]) + ".")
    a("")
    a("## Mass / inertia sweep")
    a("")
    a("Plant mass and inertia scaled by a factor (controller keeps m0, I0), one at a time, "
      "trimmed and linearised on the FMU at the circle. Limits found by bisection (None: not "
      "reached on the grid 0.03 ... 32):")
    a("")
    a("| model | parameter | unstable below | PM < 30 deg below | PM < 30 deg above | unstable above |")
    a("|---|---|---|---|---|---|")
    for var in ("continuous", "sampled"):
        for which in ("mass", "inertia"):
            lim = res["sweep"][var][which]["limits"]
            a(f"| {var} | {which} | {_f(lim['unstable_low'])} | {_f(lim['pm_below_min_low'])} "
              f"| {_f(lim['pm_below_min_high'])} | {_f(lim['unstable_high'])} |")
    a("")
    a("A lighter plant raises the loop gain (u = acceleration is scaled by m0/m): the sampled "
      "loop runs out of gain margin; a heavier plant lowers the crossover until the PI zero no "
      "longer lifts the phase. The paper's payload (factor "
      f"{(m0 + CASES['payload']['dm']) / m0:.2f} in mass, {(I0 + CASES['payload']['dI']) / I0:.3f} "
      "in inertia) lies inside both limits.")
    a("")
    a("## Cascade on the circle")
    a("")
    a("| case | outer law | model | slowest eigenvalue (1/s) | decay rate (1/s) | settling 2 % rule (s) | settling 2 % linear sim (s) |")
    a("|---|---|---|---|---|---|---|")
    for case in CASES:
        for name in ("CKC", "RSMKC_sat"):
            for var in ("continuous", "sampled"):
                c = res["cascade"][case][name][var]
                a(f"| {case} | {name} | {var} | {c['slowest'][0]:.4f} +/- {c['slowest'][1]:.4f}j "
                  f"| {c['decay_rate']:.4f} | {_f(c['settling_time_rule'], '{:.2f}')} "
                  f"| {_f(c['settling_time_linear'], '{:.2f}')} |")
    a("")
    a(res["cascade"]["notes"])
    a("")
    v = res.get("validation")
    if v:
        a("## Linear prediction vs nonlinear co-simulation")
        a("")
        for ch in ("v", "omega"):
            s_ = v[f"velocity_step_{ch}"]
            a(f"- Velocity-command step {s_['step']} on the circle trim through the PI on the FMU: "
              f"max |nonlinear - linear (sampled T)| = {s_['max_error']:.2e} "
              f"({100 * s_['rel_error']:.4f} % of the step) over 1 s.")
        d = v["ckc_circle_decay"]
        a(f"- CKC on the circle from a {d['offset'] * 1e3:g} mm offset: fitted decay rate of p_e "
          f"{d['measured']:.4f} 1/s over t = {d['window'][0]:.2f} ... {d['window'][1]:.2f} s vs "
          f"{d['predicted']:.4f} 1/s predicted by the slowest sampled-cascade eigenvalue "
          f"({100 * d['rel_error']:.2f} % apart; Prony fit of x_e, y_e, phi_e; its frequency "
          f"{d['measured_omega']:.4f} vs {d['predicted_omega']:.4f} rad/s predicted). A plain "
          f"log-linear fit of ||p_e|| gives {d['measured_loglinear']:.4f} 1/s, biased by the ripple "
          "the complex pair puts on the norm.")
        a("")
    a("## Figures")
    a("")
    for f in res.get("figures", []):
        a(f"- {f}")
    a("")
    return "\n".join(lines)


def write_analysis(output="out/analysis"):
    """The linearised PI inner-loop analysis written into `output`: analysis.json,
    analysis.md and the PNG plots.

    Parameters
    ----------
    output : str or Path
        Output directory (created).

    Returns
    -------
    list of Path
        analysis.json, analysis.md, then the figures. A directory that cannot be created or
        written raises UserError (one line).
    """
    out = ensure_output_dir(output)
    res, obj = analyze()
    try:
        res["figures"] = write_plots(out, res, obj)
        atomic_write_json(out / "analysis.json", res)
        atomic_write_text(out / "analysis.md", markdown(res))
    except OSError as exc:          # a full disk: the machine's (exit 1), naming the folder
        raise write_failure(exc, out) from None
    return [out / "analysis.json", out / "analysis.md"] + [out / f for f in res["figures"]]
