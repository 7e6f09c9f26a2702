"""metrics.json (schema of shared design.md), metrics_extra.json, report.md and the terminal
tables: the paper's Tables 2-4 layout, each simulated cell beside the paper's value, the
paper's claims checked on the simulated numbers, the settling-time definition, and where the
simulation disagrees with the hardware paper.

JSON is SI (m, rad, s); tables use cm for x_e, y_e like the paper.

Examples
--------
>>> from nwmr_cosim.paper.tables import figure_order
>>> figure_order(["x.png", "fig6_offset_inputs.png", "fig5_offset_tracking.png"])
['fig5_offset_tracking.png', 'fig6_offset_inputs.png', 'x.png']
"""

from __future__ import annotations

import json
import math
import os

from ..core.io import atomic_write_json, atomic_write_text
from ..laws.metrics import (
    COMPONENTS,
    RESOLUTION_DEFINITION,
    SETTLING_DEFINITION,
)
from ..laws.paper_claims import (
    CLAIM_SPECS,
    PAPER_CONTROLLERS,
    PAPER_RESOLUTION,
    READING_TEXT,
    READINGS,
    cell_text,
    claim_unit,
    evaluate_claims,
    load_paper_tables,
    paper_as_metrics,
    table_unit,
)
from ..scenario.scenario import paper_values_apply, sampled_layer_gains
from ..sim.scoring import scenario_resolution

# the claim checks themselves are laws.paper_claims (evaluate_claims, dominance, CLAIM_SPECS)
__all__ = ["write_metrics", "write_report", "format_table", "terminal_summary", "reading_pins",
           "margin_text", "claims_resolution", "figure_order", "figure_caption"]

_METRIC_ROWS = (("rms", "RMS"), ("max", "MAX"), ("settling_time", "Settling time (s)"))
_LABEL = {"x_e": "x_e", "y_e": "y_e", "phi_e": "ϕ_e"}


# ---- metrics.json -------------------------------------------------------------------------

def write_metrics(outdir, metrics, extra):
    return [atomic_write_json(os.path.join(outdir, "metrics.json"), metrics),
            atomic_write_json(os.path.join(outdir, "metrics_extra.json"), extra)]


# ---- tables -------------------------------------------------------------------------------

def _cell_sim(block, comp, key, failed=False):
    if block is None:
        return "—"
    if failed:
        return "failed"
    v = block[comp][key]
    if v is None and key == "settling_time":
        return "not settled"
    return cell_text(v, comp, key)


def format_table(exp_metrics, paper_exp=None, controllers=None, failed=()):
    """Markdown table in the paper's layout; cells 'sim (paper)' when paper values apply;
    controllers in `failed` show 'failed'."""
    ctrls = list(controllers or exp_metrics["controllers"])
    head = "| Tracking errors | Performance metrics | " + " | ".join(ctrls) + " |"
    lines = [head, "|" + "---|" * (2 + len(ctrls))]
    for comp in COMPONENTS:
        for i, (key, label) in enumerate(_METRIC_ROWS):
            name = label if key == "settling_time" else f"{label} ({table_unit(comp, key)})"
            cells = []
            for c in ctrls:
                s = _cell_sim(exp_metrics["controllers"].get(c), comp, key, c in failed)
                if paper_exp is not None and c in paper_exp:
                    p = paper_exp[c][comp][["rms", "max", "settling_time"].index(key)]
                    s = f"{s} ({p:.3f})"
                cells.append(s)
            lines.append(f"| {_LABEL[comp] if i == 0 else ''} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ---- claims -------------------------------------------------------------------------------

def reading_pins(paper):
    """Lines saying which of the paper's table cells pin each reading, from its tables."""
    t3, t4 = paper["experiments"]["load"], paper["experiments"]["disturbance"]
    rows = []
    for c in PAPER_CONTROLLERS:
        if c in t3 and c in t4:
            r4, m4 = t4[c]["x_e"][0], t4[c]["x_e"][1]
            ry4, my4 = t4[c]["y_e"][0], t4[c]["y_e"][1]
            rows.append(f"{c} x_e RMS {r4:.3f} > MAX {m4:.3f} (Table 3 RMS {t3[c]['x_e'][0]:.3f}), "
                        f"y_e RMS {ry4:.3f} > MAX {my4:.3f} (Table 3 {t3[c]['y_e'][0]:.3f})")
    return [
        "Table 4's x_e and y_e RMS cells exceed the MAX cells of the same rows, which no "
        "single window allows, and equal Table 3's whole-run RMS to 0.1 cm (all in cm): "
        + "; ".join(rows) + ". So its RMS is over the whole 20 s run.",
        "§4.4 gives the window for the rest: \"the data collected from the 11th to 18th are "
        "intercepted from a 20-second experiment\"; Table 4's MAX cells (AFNTSMDC 1.624 cm, "
        "the sentence's \"MAX peak value of 1.624 cm\") and settling times are of that window.",
        "The other reading (every metric over 11-18 s) is the one those RMS cells rule out; it "
        "is shown beside, as metrics.json's \"window_reading\".",
    ]


def margin_text(m, unit):
    """A signed margin for people: m in cm, rad, s; +inf / -inf / n/a; "—" for None."""
    if m is None:
        return "—"
    if math.isnan(m):
        return "n/a"
    if math.isinf(m):
        return "+inf" if m > 0 else "-inf"
    v, label, digits = (100 * m, "cm", 3) if unit == "m" else (m, unit, 4 if unit == "rad" else 3)
    if v != 0 and abs(v) < 0.5 * 10.0 ** -digits:        # would print as +-0.000: keep the sign
        return f"{v:+.1e} {label}"
    return f"{v:+.{digits}f} {label}"


def _verdict(h, verdict=None):
    if verdict == "tie":
        return "ties within the resolution (so does not hold)"
    return {True: "holds", False: "does not hold", None: "cannot be evaluated"}[h]


def _with_band(metrics, extra, factor):
    """metrics.json with the settling times of the bands times `factor` (metrics_extra's
    settling_sensitivity), or None where a run lacks them."""
    out = json.loads(json.dumps(metrics))
    for e, exp in out["experiments"].items():
        ext = extra["experiments"][e]["controllers"]
        for c, block in exp["controllers"].items():
            sens = (ext.get(c) or {}).get("settling_sensitivity", {}).get(f"x{factor:g}")
            if sens is None:
                return None
            for k in COMPONENTS:
                block[k]["settling_time"] = sens[k]
    return out


def _band_summary(metrics, extra, paper, res, claims):
    """Generated lines: the settling claims with the bands halved and doubled."""
    L = []
    for f in (0.5, 2.0):
        m = _with_band(metrics, extra, f)
        if m is None:
            continue
        alt = evaluate_claims(m, paper, _comparable(extra), _failed_runs(extra), resolution=res)
        for i, (a, b) in enumerate(zip(claims, alt), 1):
            if CLAIM_SPECS.get(a["claim"], (None, None, None))[2] != "settling_time":
                continue
            u = claim_unit(a["claim"])
            L.append(f"- Claim {i} with the settling bands x{f:g}: {b['sim_verdict']} by "
                     f"{margin_text(b['sim_margin'], u)} (as defined: {a['sim_verdict']} by "
                     f"{margin_text(a['sim_margin'], u)}).")
    if L:
        L.append("- The paper does not define its settling time, so no one band is the paper's "
                 "(docs/claims.md).")
    return L


def _readings_summary(by_reading):
    """Generated lines: how many claims hold under each reading, and where they differ."""
    L = []
    for r in READINGS:
        held = [i + 1 for i, cl in enumerate(by_reading[r]) if cl["sim_holds"]]
        L.append(f"- Under {READING_TEXT[r]}: {len(held)} of {len(by_reading[r])} claims hold"
                 + (f" (claim {', '.join(map(str, held))})" if held else "") + ".")
    for i, (a, b) in enumerate(zip(by_reading["paper"], by_reading["window"]), 1):
        if a["sim_verdict"] != b["sim_verdict"] or a["sim_margin"] != b["sim_margin"]:
            u = claim_unit(a["claim"])
            L.append(f"- Claim {i} depends on the reading: {a['sim_verdict']} by "
                     f"{margin_text(a['sim_margin'], u)} read the paper's way (the paper's own "
                     f"tables: {margin_text(a['paper_margin'], u)}), {b['sim_verdict']} by "
                     f"{margin_text(b['sim_margin'], u)} with every metric over the window.")
    return L


# ---- report.md ----------------------------------------------------------------------------

_PAPER_NOTES = """\
- The paper's Table 4 gives x_e and y_e RMS values larger than its MAX values for every
  controller (e.g. CKC x_e: RMS 3.227 cm, MAX 2.827 cm), which is impossible over one window,
  and those RMS values are within 0.1 cm of Table 3's whole-run values (its phi_e RMS values
  are not). The paper's Table 4 x_e and y_e RMS are therefore taken over the whole 20 s run
  and MAX and settling time over 11-18 s; Table 4 here (and metrics.json, whose
  "metric_windows" says so) reads it that way, and metrics.json's "window_reading" has all
  three over 11-18 s. The paper's Table 4 phi_e RMS (0.003-0.008 rad) is not its whole-run
  value (Table 3: 0.017-0.065 rad): that row may be over the window; the claims do not use it.
- The paper's text and tables differ slightly: x_e settling 0.684 s (text) vs 0.680 s
  (Table 2), 1.128 s vs 1.120 s (Table 3), 0.525 s vs 0.520 s (Table 4); the text gives CKC's
  disturbance x_e settling time as 0.520 s where Table 4 has 1.830 s.
- The paper does not define its settling time; the definition used here is stated above, so
  settling-time cells compare only qualitatively.
- The hardware differs from this model: the paper's inputs are motor voltages (Figs. 6, 8, 10;
  the shock is 6.0 V), its posture comes from an encoder-based estimator with measurement
  noise, and the platform can have motor dynamics, friction and wheel slip that the paper's
  model (and so this plant, by default) leaves out. Here the
  plant is the paper's model (1)-(2) with torque inputs, the shock (61) enters as F_d = T_d in
  N and N.m (the generalised disturbance d of (8)), and the controllers see the exact state
  unless the scenario's sensor options are set. Nothing is tuned to match the paper."""


def _disagreements(scenarios, metrics, paper, claims):
    lines = []
    for cl in claims:
        if cl["sim_holds"] is not None and cl["paper_holds"] is not None and cl["sim_holds"] != cl["paper_holds"]:
            lines.append(f"- Claim \"{cl['claim']}\": {_verdict(cl['paper_holds'])} in the paper's tables, "
                         f"{_verdict(cl['sim_holds'])} in the simulation.")
    far = []
    for sc in scenarios:
        if not paper_values_apply(sc) or sc.name not in paper.get("experiments", {}):
            continue
        pexp = paper_as_metrics(paper["experiments"][sc.name])
        for c, block in metrics["experiments"][sc.name]["controllers"].items():
            if c not in pexp:
                continue
            for comp in COMPONENTS:
                for key in ("rms", "max", "settling_time"):
                    s, p = block[comp][key], pexp[c][comp][key]
                    if s is None or p is None or p == 0:
                        continue
                    ratio = s / p
                    if ratio > 2.0 or ratio < 0.5:
                        far.append((sc.name, c, comp, key, s, p, ratio))
    if far:
        lines.append(f"- {len(far)} cells differ from the paper by more than a factor of 2 "
                     "(simulation / paper):")
        for e, c, comp, key, s, p, ratio in far:
            lines.append(f"  - {e} {c} {comp} {key}: {cell_text(s, comp, key)} vs {cell_text(p, comp, key)} "
                         f"{table_unit(comp, key)} (x{ratio:.2f})")
    return lines


_CAPTIONS = {
    "tracking": "trajectory, orientation and the tracking errors x_e, y_e (cm), phi_e (rad) of "
                "every controller against the reference.",
    "inputs": "wheel torque commands (N.m), one row per controller, drawn as the zero-order "
              "hold the plant receives, with a 0.2 s zoom where each sample is one step.",
    "errors": "tracking errors x_e, y_e (cm), phi_e (rad) over the metrics window.",
    "sliding": "sliding variables s_1, s_2 of CSMDC and AFNTSMDC against the boundary layer "
               "+/-varrho (shaded), at the run's controller period and at a faster one "
               "(0.002 s), with the share of samples inside the layer and the sampled layer "
               "gain g printed on it.",
}


def figure_order(names):
    """Figure basenames in reading order: the paper's Figs. 5-10 by number, then the others in
    the order given (the jobs run the slow ones first)."""
    def key(n):
        head = n.split("_", 1)[0]
        return (0, int(head[3:])) if head[:3] == "fig" and head[3:].isdigit() else (1, 0)
    return sorted(names, key=key)


def figure_caption(name):
    """One sentence on what figure file `name` (a basename written by ``figure_jobs``) shows."""
    stem = name.rsplit(".", 1)[0]
    head = stem.split("_", 1)[0]
    is_paper = head[:3] == "fig" and head[3:].isdigit()
    paper = f"Like the paper's Fig. {head[3:]}: " if is_paper else ""
    for kind in ("errors_window", "tracking", "inputs", "errors", "sliding"):
        if stem.endswith("_" + kind):
            text = _CAPTIONS[kind.split("_")[0]]
            return paper + (text[0].upper() + text[1:] if not paper else text)
    return ""


def _comparable(extra):
    return {e for e, x in extra["experiments"].items() if x["paper_values_apply"]}


def _failed(ext):
    return {c for c, e in ext["controllers"].items() if e["status"] != "ok"}


def _failed_runs(extra):
    return {name: _failed(ext) for name, ext in extra["experiments"].items()}


def claims_resolution(scenarios):
    """The resolution of the comparisons of a set of runs: the coarsest of its scenarios'
    (``sim.scoring.scenario_resolution``; PAPER_RESOLUTION if there are none)."""
    if not scenarios:
        return dict(PAPER_RESOLUTION)
    per = [scenario_resolution(sc) for sc in scenarios]
    return {k: max(r[k] for r in per) for k in per[0]}


def write_report(outdir, scenarios, metrics, extra, paper_mode, figures=()):
    paper = load_paper_tables()
    claims = evaluate_claims(metrics, paper, _comparable(extra), _failed_runs(extra),
                             resolution=claims_resolution(scenarios)) if paper_mode else []
    st = metrics["settling"]
    L = ["# nwmr-cosim: " + ("reproduction of the paper's Sect. 4" if paper_mode else
                              f"scenario {', '.join(sc.name for sc in scenarios)}"), ""]
    fi = extra.get("fmu", {})
    L += [f"Plant FMU: `{fi.get('path', 'bundled')}` (FMI {fi.get('fmi_version', '?')}, co-simulation); "
          f"simulation wall time {fi.get('simulation_wall_time_s', float('nan')):.2f} s.", ""]
    cb = fi.get("controller_backend")
    if cb:      # which controllers ran: the Python code or its native FMUs (--backend)
        L += [f"Controller backend: {cb['name']} ({cb['what']}"
              + (f", FMI {cb['fmi_version']}" if cb.get("fmi_version") else "") + ").", ""]
    off = [sc.name for sc in scenarios if not extra["experiments"][sc.name]["paper_values_apply"]]
    if paper_mode and off:
        L += [f"**Not the paper's set-up**: {', '.join(off)} ran with a different horizon or "
              "metrics window (or changed settings) than the paper's. Their tables show the "
              "simulation only, without the paper's values, and the claims on them are not "
              "evaluated.", ""]
    L += ["## Settling time", "", st["definition"], "",
          "Bands: " + ", ".join(f"{k} = {v:g} {st['band_units'][k]}" for k, v in st["band"].items())
          + "; reference times: "
          + ", ".join(f"{k} {v:g} s" for k, v in st.get("reference_time", {}).items()) + ".", "",
          "Default bands: 5 mm for x_e and y_e (5 % of the 0.10 m initial offset, the usual 5 % "
          "criterion applied to the initial error) and 0.01 rad for phi_e (the heading error that "
          "moves a point 0.5 m ahead, about the circle radius, by 5 mm). In the disturbance "
          "experiment the settling time is counted from the shock onset (12 s): it is the "
          "recovery time after the shock. Configurable: `--settling-band X Y PHI` or "
          "`[metrics.settling_band]` in a scenario.", ""]
    # run status
    L += ["## Runs", "", "| experiment | controller | status | wall time (s) |", "|---|---|---|---|"]
    for sc in scenarios:
        for c, e in extra["experiments"][sc.name]["controllers"].items():
            state = "ok" if e["status"] == "ok" else \
                f"**failed** at t = {e['fail_time']:.3f} s: {e['fail_reason']}"
            L.append(f"| {sc.name} | {c} | {state} | {e['wall_time_s']:.3f} |")
    L.append("")
    # tables
    tables_no = {"offset": 2, "load": 3, "disturbance": 4}
    for sc in scenarios:
        exp = metrics["experiments"][sc.name]
        ext = extra["experiments"][sc.name]
        pexp = paper["experiments"].get(sc.name) if ext["paper_values_apply"] else None
        title = f"Table {tables_no[sc.name]} ({sc.name})" if pexp is not None else f"Scenario {sc.name}"
        L += [f"## {title}", "", sc.description, "",
              f"Metrics window {exp['window'][0]:g}-{exp['window'][1]:g} s"
              + ("" if ext["window_in_run"] else " (outside this run: no values)")
              + (". Cells: simulation (paper)." if pexp is not None else "."), "",
              format_table(exp, pexp, failed=_failed(ext)), ""]
        ctrls = ext["controllers"]
        if any("effort" in e for e in ctrls.values()):
            L += ["Control effort and chattering over the window (torques in N.m; total variation "
                  "= sum of |tau[n+1] - tau[n]|); whole-run RMS of the errors:", "",
                  "| controller | RMS tau_R | RMS tau_L | peak tau_R | peak tau_L | TV tau_R | TV tau_L "
                  "| whole-run RMS x_e (cm) | y_e (cm) | phi_e (rad) |", "|---" * 10 + "|"]
            for c, e in ctrls.items():
                if "effort" not in e:
                    continue
                ef, wr = e["effort"], e["rms_whole_run"]
                g = lambda v: "—" if v is None else f"{v:.3f}"
                L.append(f"| {c} | {g(ef['tau_R']['rms'])} | {g(ef['tau_L']['rms'])} | "
                         f"{g(ef['tau_R']['peak'])} | {g(ef['tau_L']['peak'])} | "
                         f"{g(ef['tau_R']['total_variation'])} | {g(ef['tau_L']['total_variation'])} | "
                         f"{100 * wr['x_e']:.3f} | {100 * wr['y_e']:.3f} | {wr['phi_e']:.4f} |")
            L.append("")
    layer = [(sc.name, c, g) for sc in scenarios for c, g in sampled_layer_gains(sc).items()]
    if layer:
        L += ["## Sampled boundary layer", "",
              "Inside the boundary layer (55) the sliding variable obeys s[k+1] ~ (1 - g) s[k] at "
              "the sample period T, with g = T (k_i + C_i/varrho_i) for AFNTSMDC (C at c_hat(0), "
              "a lower bound) and g = T k_ci/varrho_i for CSMDC. With g > 2 the sampled loop "
              "cannot settle inside the layer: s and the torques then chatter from sample to "
              "sample (see the total variation above), which also leaves the steady tracking "
              "errors these controllers show. The paper's gains with varrho = 0.04 at T = 0.01 s "
              "are in that regime; a wider layer (controller parameter `varrho`) or a shorter "
              "period removes it. Nothing here is tuned: the paper's values are used.", "",
              "| experiment | controller | g_1 | g_2 |", "|---|---|---|---|"]
        L += [f"| {e} | {c} | {g[0]:.2f} | {g[1]:.2f} |" for e, c, g in layer] + [""]
    L += ["## Sensitivity of the settling time to the band", "",
          "Settling time (s) of x_e / y_e / phi_e with the bands halved, as defined, and doubled "
          "(n.s. = not settled within the window):", "",
          "| experiment | controller | bands x0.5 | bands x1 | bands x2 |", "|---|---|---|---|---|"]
    for sc in scenarios:
        for c, e in extra["experiments"][sc.name]["controllers"].items():
            sens = e.get("settling_sensitivity")
            block = metrics["experiments"][sc.name]["controllers"][c]
            if not sens:
                continue
            g = lambda d: " / ".join("n.s." if d[k] is None else f"{d[k]:.2f}" for k in COMPONENTS)
            one = {k: block[k]["settling_time"] for k in COMPONENTS}
            L.append(f"| {sc.name} | {c} | {g(sens['x0.5'])} | {g(one)} | {g(sens['x2'])} |")
    L.append("")
    if paper_mode:
        res = claims_resolution(scenarios)
        window_claims = evaluate_claims(metrics, paper, _comparable(extra), _failed_runs(extra),
                                        reading="window", resolution=res)
        L += ["## The paper's claims", "",
              "Each claim is read the way the paper's numbers pin it (the default): "
              + READING_TEXT["paper"] + ". Beside it, the other reading: "
              + READING_TEXT["window"] + ". What pins the reading:", ""]
        L += [f"- {x}" for x in reading_pins(paper)]
        L += ["", "Resolution: " + RESOLUTION_DEFINITION + " Here: position "
              f"{100 * res['m']:.4f} cm, heading {res['rad']:.2e} rad, time {res['s']:g} s "
              f"(the paper's tables: {100 * PAPER_RESOLUTION['m']:.4f} cm, "
              f"{PAPER_RESOLUTION['rad']:.2e} rad, {PAPER_RESOLUTION['s']:g} s). Margins: the "
              "best other controller's value minus AFNTSMDC's, the smallest over the claim's "
              "experiments (cm, rad, s).", ""]
        for cl, wl in zip(claims, window_claims):
            u = claim_unit(cl["claim"])
            L.append(f"- **{cl['claim']}**: {_verdict(cl['sim_holds'], cl['sim_verdict'])} in the "
                     f"simulation ({cl['sim_detail']}), margin {margin_text(cl['sim_margin'], u)}. "
                     f"In the paper's tables: {_verdict(cl['paper_holds'], cl['paper_verdict'])}, "
                     f"margin {margin_text(cl['paper_margin'], u)}. Source: {cl['source']}.")
            L.append(f"  - Every metric over the window: {_verdict(wl['sim_holds'], wl['sim_verdict'])}, "
                     f"margin {margin_text(wl['sim_margin'], u)}"
                     + (f" ({wl['sim_detail']})." if wl["sim_detail"] != cl["sim_detail"] else
                        " (the same numbers)."))
        L += ["", "What the reading changes, at this run:", ""]
        L += _readings_summary({"paper": claims, "window": window_claims})
        L += _band_summary(metrics, extra, paper, res, claims)
        L.append("- Where in controller period, boundary layer and sensing each claim holds, and by "
                 "how much: `nwmr-cosim claims -o DIR` writes that map (DIR/claims.md; docs/claims.md).")
        L += ["", "## Where the simulation disagrees with the paper", ""]
        dis = _disagreements(scenarios, metrics, paper, claims)
        L += dis if dis else ["- No claim verdict differs and no cell differs by more than a factor of 2."]
        L += ["", "Notes on the comparison:", "", _PAPER_NOTES, ""]
    if figures:
        L += ["## Figures", ""] + [f"- `{f}`: {figure_caption(f)}\n\n  ![{f}]({f})"
                                   for f in figure_order(figures)] + [""]
    L += ["## Files", "", "- `metrics.json`: RMS, MAX, settling time per run (SI: m, rad, s), schema "
          "of design.md; `metrics_extra.json`: run status, effort, chattering, whole-run RMS.",
          "- `<experiment>_<controller>.csv`: every recorded signal at t_n = n h "
          "(phi wrapped to (-pi, pi], phi_unwrapped continuous; torques are the commands held "
          "over [t_n, t_n + h]).", ""]
    return atomic_write_text(os.path.join(outdir, "report.md"), "\n".join(L))


def terminal_summary(scenarios, metrics, extra, paper_mode):
    paper = load_paper_tables()
    out = []
    for sc in scenarios:
        exp = metrics["experiments"][sc.name]
        ext = extra["experiments"][sc.name]
        pexp = paper["experiments"].get(sc.name) if ext["paper_values_apply"] else None
        out += ["", f"{sc.name}: window {exp['window'][0]:g}-{exp['window'][1]:g} s"
                + ("  [cells: simulation (paper)]" if pexp is not None else ""),
                format_table(exp, pexp, failed=_failed(ext))]
    if paper_mode:
        out += ["", "Claims of the paper (simulation):"]
        for cl in evaluate_claims(metrics, paper, _comparable(extra), _failed_runs(extra),
                                  resolution=claims_resolution(scenarios)):
            out.append(f"  - {cl['claim']}: {_verdict(cl['sim_holds'], cl['sim_verdict']).upper()}")
    out += ["", "settling: " + SETTLING_DEFINITION.split(";")[0] + "; bands "
            + ", ".join(f"{k} {v:g} {metrics['settling']['band_units'][k]}"
                        for k, v in metrics["settling"]["band"].items())]
    return "\n".join(out)
