"""The files of `nwmr-cosim claims`: claims.json (schema of design.md), claims_metrics.json
(every point's metrics, run status and claim details), claims_run.json (this call's timing),
claims.md (per claim a grid of holds / does not hold with margins beside the sampled
boundary-layer gain g) and the heat maps (claims/heatmaps.py). All written atomically.

Units: JSON is SI (margins in m, rad or s); claims.md shows x_e margins in cm like the paper.
"""

from __future__ import annotations

import sys

from ..core.io import atomic_write_json, atomic_write_text
from ..laws.metrics import DEFAULT_BANDS, RESOLUTION_DEFINITION, SETTLING_DEFINITION
from ..laws.paper_claims import (
    PAPER_RESOLUTION,
    READING_TEXT,
    READINGS,
    evaluate_claims,
    load_paper_tables,
    paper_dominance,
)
from ..paper.tables import reading_pins
from ..paper.study import PAPER_EXPERIMENTS
from .defaults import PAPER_POINT, format_margin
from .heatmaps import heat_maps

__all__ = ["write_outputs", "write_markdown", "terminal_summary"]


def _verdict(h):
    return {True: "holds", False: "does not hold", None: "not evaluated"}[h]


def _mark(h, verdict=None):
    if verdict == "tie":
        return "="
    return {True: "✓", False: "✗", None: "?"}[h]


def _verdict_v(cl):
    """A claim's verdict for people, a tie named as such."""
    if cl.get("sim_verdict") == "tie":
        return "tie within the resolution (does not hold)"
    return _verdict(cl["sim_holds"])


_METRIC_LABEL = {"rms": "RMS", "max": "MAX", "settling_time": "settling"}
_UNIT = {"x_e": "m", "y_e": "m", "phi_e": "rad"}


def _band_label(f):
    return f"x{f:g}"


def _count(points, idx, variant):
    """(holds, ties, evaluated) of claim idx over the points, for variant (reading, factor)."""
    cls = [pt["variants"][variant][idx] for pt in points if variant in pt.get("variants", {})]
    ev = [c for c in cls if c["sim_holds"] is not None]
    return (sum(bool(c["sim_holds"]) for c in ev), sum(c.get("sim_verdict") == "tie" for c in ev),
            len(ev))


def headline(grid, points):
    """Per claim: points where it holds (and ties) under each reading and band factor."""
    facs = grid.band_factors()
    L = ["| claim | " + " | ".join(f"{r} reading, bands {_band_label(f)}" for r in READINGS
                                   for f in facs) + " |",
         "|---" * (1 + len(READINGS) * len(facs)) + "|"]
    for idx, cl in enumerate(points[0]["claims"] if points else ()):
        cells = []
        for r in READINGS:
            for f in facs:
                n, t, ev = _count(points, idx, (r, f))
                cells.append(f"{n}/{ev}" + (f" ({t} tie{'s' if t != 1 else ''})" if t else ""))
        L.append(f"| {cl['id']} | " + " | ".join(cells) + " |")
    return L


def _point_label(pt):
    return f"T = {pt['period']:g} s, varrho = {pt['varrho']:g}, {pt['sensing']}"


def _changes(points, idx, variants):
    """Lines for the points where claim idx's verdict differs between the variants."""
    L = []
    for pt in points:
        cls = [pt["variants"][v][idx] for v in variants if v in pt.get("variants", {})]
        if len({c.get("sim_verdict") for c in cls}) > 1:
            L.append(f"- {_point_label(pt)}: " + "; ".join(
                f"{v[0]} {_band_label(v[1])} {_mark(c['sim_holds'], c.get('sim_verdict'))} "
                f"{format_margin(c['sim_margin'], c['unit'])}" for v, c in zip(variants, cls)))
    return L


def _dominance_table(dom_by_exp, exps):
    """Markdown: rows the nine metrics, columns the experiments, cells best (lead); last row
    AFNTSMDC's wins / ties / losses."""
    L = ["| metric | " + " | ".join(exps) + " |", "|---" * (1 + len(exps)) + "|"]
    first = next(iter(dom_by_exp.values()))
    for metric in first["metrics"]:
        comp = metric[:metric.index("_e_") + 2]
        key = metric[len(comp) + 1:]
        cells = []
        for e in exps:
            d = dom_by_exp[e]["metrics"][metric]
            unit = "s" if key == "settling_time" else _UNIT[comp]
            if d["tied"]:
                cells.append(f"tie {'='.join([d['best']] + d['tied'])}")
            else:
                cells.append(f"{d['best']} by {format_margin(d['lead'], unit).lstrip('+')}")
        L.append(f"| {comp} {_METRIC_LABEL[key]} | " + " | ".join(cells) + " |")
    L.append("| **AFNTSMDC wins / ties / loses** | " + " | ".join(
        f"{dom_by_exp[e]['wins']} / {dom_by_exp[e]['ties']} / {dom_by_exp[e]['loses']}"
        for e in exps) + " |")
    return L


def _g_max(pt, ctrl="AFNTSMDC"):
    g = pt["g"].get(ctrl)
    return max(g) if g else None


def _is_paper_point(pt):
    return (pt["period"], pt["varrho"], pt["sensing"]) == PAPER_POINT


def _sensing_label(s, grid):
    return "exact state" if s == "exact" else \
        f"encoder odometry ({grid.encoder_cpr} counts per wheel revolution)"


def _claim_grid(grid, points, idx, sensing):
    """Markdown table: rows period, columns varrho; cells mark + margin (+ † when g_A > 2)."""
    head = "| T (s) \\ varrho | " + " | ".join(f"{v:g}" for v in grid.varrho) + " |"
    lines = [head, "|---" * (1 + len(grid.varrho)) + "|"]
    for p in grid.periods:
        cells = []
        for v in grid.varrho:
            pt = next(q for q in points if (q["period"], q["varrho"], q["sensing"]) == (p, v, sensing))
            cl = pt["claims"][idx]
            g = _g_max(pt)
            cell = f"{_mark(cl['sim_holds'], cl.get('sim_verdict'))} {format_margin(cl['sim_margin'], cl['unit'])}"
            if g is not None and g > 2:
                cell += " †"
            if _is_paper_point(pt):
                cell = f"**{cell}**"
            cells.append(cell)
        lines.append(f"| {p:g} | " + " | ".join(cells) + " |")
    return lines


def _g_table(grid, points):
    lines = ["| T (s) \\ varrho | " + " | ".join(f"{v:g}" for v in grid.varrho) + " |",
             "|---" * (1 + len(grid.varrho)) + "|"]
    s0 = grid.sensing[0]
    for p in grid.periods:
        cells = []
        for v in grid.varrho:
            pt = next(q for q in points if (q["period"], q["varrho"], q["sensing"]) == (p, v, s0))
            parts = [f"{c[0]} {g[0]:.2f}/{g[1]:.2f}" for c, g in sorted(pt["g"].items(), reverse=True)]
            cells.append(", ".join(parts))
        lines.append(f"| {p:g} | " + " | ".join(cells) + " |")
    return lines


def _alignment(points, idx):
    """How the verdicts split by AFNTSMDC's g (> 2 or not), over the evaluated points."""
    out = []
    for label, test in (("g > 2", lambda g: g > 2), ("g <= 2", lambda g: g <= 2)):
        sel = [pt for pt in points if pt["claims"][idx]["sim_holds"] is not None
               and _g_max(pt) is not None and test(_g_max(pt))]
        n_hold = sum(pt["claims"][idx]["sim_holds"] for pt in sel)
        out.append(f"{n_hold} of {len(sel)} points with AFNTSMDC's {label}")
    return out


def write_markdown(path, grid, points, info, figures=()):
    """claims.md; returns its path."""
    n_runs = info.get("jobs")
    L = ["# Where the paper's claims hold: controller period x boundary layer x sensing", ""]
    L += [f"Grid: controller period T (= the plant's communication step) "
          f"{', '.join(f'{p:g}' for p in grid.periods)} s; boundary-layer thickness varrho "
          f"{', '.join(f'{v:g}' for v in grid.varrho)} (both components, CSMDC and AFNTSMDC); "
          "sensing " + " and ".join(_sensing_label(s, grid) for s in grid.sensing) + ". "
          f"At each point the paper's three experiments ({', '.join(PAPER_EXPERIMENTS)}) run with "
          "its four controllers and the paper's gains; CKC and RSMKC have no boundary layer and "
          "run once per period and sensing" + (f" ({n_runs} runs in all)." if n_runs else "."), ""]
    if grid.duration is not None:
        L += [f"**Run length {grid.duration:g} s instead of the paper's**: the claims are about "
              "the paper's 20 s runs and are not evaluated.", ""]
    L += ["How to read it: each claim is checked at each point with the code of `nwmr-cosim "
          "paper` (`laws.paper_claims.evaluate_claims`). ✓ holds, = ties within the resolution (so does "
          "not hold: \"smallest\" does not hold by a tie), ✗ does not hold, ? not evaluated. The "
          "margin is the best other controller's value minus AFNTSMDC's on the claim's metric, "
          "the smallest over the claim's experiments: positive by how much AFNTSMDC leads, "
          "negative by how much it trails where it does worst (x_e in cm, times in s; +inf / "
          "-inf: only AFNTSMDC / only another controller settles or survives; n/a: neither). "
          "† marks points where AFNTSMDC's sampled boundary-layer gain g = T (k_i + C_i/varrho) "
          "exceeds 2 in some component (the sampled loop cannot settle inside the layer, s "
          "chatters). The paper's own point (T = 0.01 s, varrho = 0.04, exact state) is bold.", ""]
    paper = load_paper_tables()
    L += ["## Readings, resolution and bands", "",
          f"Main verdicts: {READING_TEXT['paper']}, bands x1. Beside them: "
          f"{READING_TEXT['window']}. What pins the paper's reading:", ""]
    L += [f"- {x}" for x in reading_pins(paper)]
    res = points[0]["resolution"] if points and points[0].get("resolution") else None
    L += ["", "Resolution: " + RESOLUTION_DEFINITION + " Per point: "
          + ", ".join(sorted({f"{_sensing_label(pt['sensing'], grid)} at T = {pt['period']:g} s: "
                              f"{100 * pt['resolution']['m']:.4f} cm, {pt['resolution']['rad']:.2e} "
                              f"rad, {pt['resolution']['s']:g} s" for pt in points
                              if pt.get("resolution")}))
          + f" (the paper's tables: {100 * PAPER_RESOLUTION['m']:.4f} cm, "
          f"{PAPER_RESOLUTION['rad']:.2e} rad, {PAPER_RESOLUTION['s']:g} s)." if res else "", "",
          "Settling bands: factors " + ", ".join(_band_label(f) for f in grid.band_factors())
          + " of " + ", ".join(f"{k} {v:g}" for k, v in DEFAULT_BANDS.items()) + " (m, m, rad). "
          "The paper does not define its settling time (docs/claims.md).", "",
          "## Where each claim holds, per reading and band", "",
          "Points where the claim holds / points evaluated (ties: within the resolution, not "
          "holding):", ""]
    L += headline(grid, points) + [""]
    pp = next((pt for pt in points if _is_paper_point(pt)), None)
    paper_claims = evaluate_claims({"experiments": {}}, paper)
    L += ["## At the paper's own point", ""]
    if pp is None:
        L += [f"Not in this grid (it is T = {PAPER_POINT[0]:g} s, varrho = {PAPER_POINT[1]:g}, "
              "exact state).", ""]
    for idx, cl in enumerate(pp["claims"] if pp else ()):
        pc = paper_claims[idx]
        L.append(f"- **{cl['id']}. {cl['claim']}**: {_verdict_v(cl)}, margin "
                 f"{format_margin(cl['sim_margin'], cl['unit'])} ({cl['sim_detail']}). In the "
                 f"paper's tables: {_verdict(pc['paper_holds'])}, margin "
                 f"{format_margin(pc['paper_margin'], cl['unit'])}. Source: {cl.get('source', '')}.")
        others = [(v, pp["variants"][v][idx]) for v in pp.get("variants", {}) if v != ("paper", 1.0)]
        if others:
            L.append("  - Other readings and bands: " + "; ".join(
                f"{v[0]} {_band_label(v[1])}: {_mark(c['sim_holds'], c.get('sim_verdict'))} "
                f"{format_margin(c['sim_margin'], c['unit'])}" for v, c in others) + ".")
    L += ["", "## Sampled boundary-layer gain g", "",
          "Per point g_1/g_2 of AFNTSMDC (A; C_i at c_hat(0) and the reference speeds, a lower "
          "bound) and CSMDC (C; T k_ci/varrho), from `scenario.scenario.sampled_layer_gains`; it does not "
          "depend on the sensing. g > 2: s[k+1] ~ (1 - g) s[k] diverges inside the layer.", ""]
    L += _g_table(grid, points) + [""]
    figs = {f.split("_")[0]: f for f in figures}
    for idx, cl in enumerate(points[0]["claims"] if points else ()):
        L += [f"## Claim {cl['id']}: {cl['claim']}", ""]
        for s in grid.sensing:
            L += [f"{_sensing_label(s, grid).capitalize()}:", ""] + _claim_grid(grid, points, idx, s) + [""]
        L += ["Holds at " + "; ".join(_alignment(points, idx)) + ".", ""]
        wgrid = "window", 1.0
        if any(wgrid in pt.get("variants", {}) for pt in points):
            L += [f"With {READING_TEXT['window']} (bands x1):", ""]
            for s in grid.sensing:
                L += [f"{_sensing_label(s, grid).capitalize()}:", ""] + _claim_grid(
                    grid, [{**pt, "claims": pt["variants"][wgrid]} for pt in points], idx, s) + [""]
        variants = [("paper", f) for f in grid.band_factors()]
        ch = _changes(points, idx, variants)
        L += ["Where the verdict changes with the band (the paper's reading): "
              + ("" if ch else "nowhere on this grid."), ""] + ch + ([""] if ch else [])
        ch = _changes(points, idx, [("paper", 1.0), ("window", 1.0)])
        L += ["Where the verdict changes with the reading (bands x1): "
              + ("" if ch else "nowhere on this grid."), ""] + ch + ([""] if ch else [])
        fig = figs.get(f"claim{cl['id']}")
        if fig:
            L += [f"![claim {cl['id']}]({fig})", ""]
    L += ["## Which controller is best, metric by metric", "",
          "Per experiment and each of the nine metrics (x_e, y_e, phi_e: RMS, MAX, settling "
          "time; the paper's reading, bands x1): the best controller and its lead over the next "
          "(or a tie within the resolution), and how many metrics AFNTSMDC wins, ties and loses "
          "against the best other controller.", "",
          "The paper's own Tables 2-4 (at its resolution):", ""]
    L += _dominance_table({e: paper_dominance(paper, e) for e in PAPER_EXPERIMENTS},
                          PAPER_EXPERIMENTS) + [""]
    for pt in points:
        dom = pt.get("dominance") or {}
        if set(dom) != set(PAPER_EXPERIMENTS):
            continue
        L += [f"{_point_label(pt)}" + (" (the paper's point)" if _is_paper_point(pt) else "") + ":",
              ""] + _dominance_table(dom, PAPER_EXPERIMENTS) + [""]
    bad = [(pt, e, c, st) for pt in points for e, d in pt["status"].items() for c, st in d.items()
           if st["status"] != "ok"]
    incomplete = [pt for pt in points if not pt["complete"]]
    L += ["## Failed runs", ""]
    if not bad:
        L += ["None: every run completed (a failed run would count as infinitely bad in the "
              "claims)."]
    for pt, e, c, st in bad:
        ft = "?" if st["fail_time"] is None else f"{st['fail_time']:.3f}"
        L.append(f"- T = {pt['period']:g} s, varrho = {pt['varrho']:g}, {pt['sensing']}: {e} {c} "
                 f"failed at t = {ft} s: {st['fail_reason']}")
    if incomplete:
        L += ["", f"{len(incomplete)} points are incomplete (runs lost to a worker or "
              "environment error, not recorded); run again with --resume."]
    L += ["", "## Settling time", "", SETTLING_DEFINITION, "",
          "Bands: " + ", ".join(f"{k} {v:g}" for k, v in DEFAULT_BANDS.items()) + " (m, m, rad); "
          "in the disturbance experiment counted from the shock onset (12 s).", "",
          "## Files", "",
          "- `claims.json`: every point, every claim, holds and margin (SI), g (schema of "
          "design.md; a margin that is not finite is null there).",
          "- `claims_metrics.json`: every point's metrics per experiment and controller "
          "(metrics.json's blocks), run status, claim details, signed non-finite margins.",
          "- `runs.jsonl`: the record of every run (what --resume continues).",
          "- `claim<i>_heatmap.png`: one heat map per claim.", ""]
    if info.get("runs") is not None:
        L += [f"This call: {info['runs']} runs ({info['failed_runs']} failed, {info['lost']} lost) "
              f"in {info['elapsed_s']:.1f} s on {info['executor']}.", ""]
    return atomic_write_text(path, "\n".join(L))


def write_outputs(out, grid, points, doc, metrics_doc, info, figures=True):
    """Every file of a claims map into out; returns their paths (claims.json last written is
    the complete one: the heat maps come first, so a plotting error never leaves it stale)."""
    files, figs = [], []
    if figures:
        try:
            figs = heat_maps(out, grid, points)
        except Exception as exc:  # noqa: BLE001 - a plotting problem must not lose the results
            print(f"claims: heat maps not written: {type(exc).__name__}: {exc}", file=sys.stderr)
    files.append(atomic_write_json(out / "claims.json", doc))
    files.append(atomic_write_json(out / "claims_metrics.json", metrics_doc))
    files.append(atomic_write_json(out / "claims_run.json", {"schema": 1, **info}))
    files.append(write_markdown(out / "claims.md", grid, points, info,
                                figures=[f.name for f in figs]))
    return files + figs


def terminal_summary(points):
    """A few lines: per claim, where it holds, and the paper's point."""
    if not points:
        return "no points"
    out = ["Claims of the paper over the grid (✓ points / evaluated points; the paper's reading, bands x1):"]
    for idx, cl in enumerate(points[0]["claims"]):
        ev = [pt for pt in points if pt["claims"][idx]["sim_holds"] is not None]
        n = sum(pt["claims"][idx]["sim_holds"] for pt in ev)
        pp = next((pt["claims"][idx] for pt in points if _is_paper_point(pt)), None)
        tail = "" if pp is None else (f"; at the paper's point {_verdict(pp['sim_holds'])} "
                                      f"({format_margin(pp['sim_margin'], pp['unit'])})")
        out.append(f"  {cl['id']}. {cl['claim']}: {n}/{len(ev)}{tail}")
        var = sorted(points[0].get("variants", {}), key=lambda v: (READINGS.index(v[0]), v[1]))
        if var:
            out.append("     " + ", ".join(f"{r} {_band_label(f)} {_count(points, idx, (r, f))[0]}"
                                           for r, f in var))
    return "\n".join(out)
