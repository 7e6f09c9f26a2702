"""The whole analysis (``nwmr-cosim analyze``): runs the linear models and the nonlinear
checks into an ``AnalysisResult``, writes analysis.json, analysis.md and the figures
(drawn by ``analysis.loop_figures``).

The models import python-control, which imports matplotlib (2-3 s): ``analyze`` and
``write_plots`` import them when they run, so the front door's ``help(nc)`` reads this module
without a plotting library."""

from __future__ import annotations

import math

import numpy as np

from ..controllers.ckc import CKC
from ..controllers.pi import PIVelocityLoop
from ..controllers.rsmkc import RSMKC
from ..core import args
from ..core.frames import use_file_backend
from ..core.io import (
    atomic_savefig,
    atomic_write_json,
    atomic_write_text,
    ensure_output_dir,
    write_failure,
)
from .result import AnalysisResult
from .settings import CASES, CIRCLE, EPSW, SETTLING_BAND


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
    """Run the whole analysis: the plant linearisations, the PI inner loops, the mass /
    inertia sweep, the cascades and (``validate``) the nonlinear co-simulation checks.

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
    AnalysisResult
        The numbers of analysis.json (``to_dict()``), the loops and cascades as
        python-control systems, ``margins()``, ``to_pandas()`` and ``plot()``.

    Raises
    ------
    UserError
        A bad argument, one line naming it (``UserTypeError`` for a wrong type), or a plant FMU
        without model exchange or directional derivatives.

    Examples
    --------
    >>> import nwmr_cosim as nc
    >>> a = nc.analyze(sweep_factors=[0.5, 2.0], sweep_refine=1, validate=False)
    >>> a
    AnalysisResult(2 cases x 2 trims x 4 loop models; sampled nominal circle: PM v 67.0 deg, omega ... deg)
    >>> round(a.margins("v")["pm_deg"], 1), a.to_dict()["schema"]
    (67.0, 1)
    """
    actuator_lag = args.real("actuator_lag", actuator_lag, 0.0, 10.0, unit="s")   # T_act's range
    if sweep_factors is not None:
        sweep_factors = args.reals("sweep_factors", sweep_factors, 0.0, 1e3, lo_open=True)
    sweep_refine = args.integer("sweep_refine", sweep_refine, 0, 60)
    validate = args.flag("validate", validate)
    fmu = args.optional(args.path, "fmu", fmu, "a plant FMU file")
    from .cascade_model import cascade, cascade_metrics  # python-control: when it runs, not at help(nc)
    from .linear import (  # python-control: when it runs, not at help(nc)
        input_map,
        loop_metrics,
        pi_loop,
        plant_models,
        poles_json,
        stability_sweep,
    )
    from .linearize import PlantME  # python-control: when it runs, not at help(nc)
    from .nonlinear import (  # python-control: when it runs, not at help(nc)
        nonlinear_circle_decay,
        nonlinear_velocity_step,
    )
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
    return AnalysisResult(res, obj["plant"], obj["inner_loop"], obj["cascade"], obj.get("validation"))


def write_plots(out, result):
    """The analysis figures as PNGs (``FIGURES``; atomic writes).

    Parameters
    ----------
    out : pathlib.Path
        Output directory.
    result : AnalysisResult

    Returns
    -------
    list of str
        File names written.
    """
    use_file_backend()             # files only: Agg, unless a notebook draws
    import matplotlib.pyplot as plt

    from .loop_figures import FIGURES, KINDS  # python-control: when it draws, not at help(nc)
    files = []
    for name, (kind, kw) in FIGURES.items():
        cp = KINDS[kind](result, **kw)
        if cp is None:             # no validation: no decay figure
            continue
        cp.figure.tight_layout()
        atomic_savefig(cp.figure, out / name, dpi=110)
        plt.close(cp.figure)
        files.append(name)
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

    Raises
    ------
    UserError
        output is not a path, or its folder cannot be written (``UserTypeError`` for a wrong type).

    Examples
    --------
    ``nc.write_analysis("out/analysis")`` writes the files in about 20 s; a bad folder is one line:

    >>> nc.write_analysis(None)
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserTypeError: output = None is not a path; allowed: ...
    """
    out = ensure_output_dir(output)
    result = analyze()
    res = result.to_dict()
    try:
        res["figures"] = write_plots(out, result)
        atomic_write_json(out / "analysis.json", res)
        atomic_write_text(out / "analysis.md", markdown(res))
    except OSError as exc:          # a full disk: the machine's (exit 1), naming the folder
        raise write_failure(exc, out) from None
    return [out / "analysis.json", out / "analysis.md"] + [out / f for f in res["figures"]]
