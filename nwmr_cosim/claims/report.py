"""The files of `nwmr-cosim claims`: claims.json (schema of design.md), claims_metrics.json
(every point's metrics, run status and claim details), claims_run.json (this call's timing),
claims.md (per claim a grid of holds / does not hold with margins beside the sampled
boundary-layer gain g) and the heat maps (claims/plots.py). All written atomically.

Units: JSON is SI (margins in m, rad or s); claims.md shows x_e margins in cm like the paper.
"""

from __future__ import annotations

import sys

from ..core.io import atomic_write_json, atomic_write_text
from ..laws.metrics import DEFAULT_BANDS, SETTLING_DEFINITION
from ..paper.report import evaluate_claims, load_paper_tables
from ..paper.study import PAPER_EXPERIMENTS
from .defaults import PAPER_POINT, format_margin
from .plots import heat_maps

__all__ = ["write_outputs", "write_markdown", "terminal_summary"]


def _verdict(h):
    return {True: "holds", False: "does not hold", None: "not evaluated"}[h]


def _mark(h):
    return {True: "✓", False: "✗", None: "?"}[h]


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
            cell = f"{_mark(cl['sim_holds'])} {format_margin(cl['sim_margin'], cl['unit'])}"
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
          "paper` (`report.evaluate_claims`). ✓ holds, ✗ does not hold, ? not evaluated. The "
          "margin is the best other controller's value minus AFNTSMDC's on the claim's metric, "
          "the smallest over the claim's experiments: positive by how much AFNTSMDC leads, "
          "negative by how much it trails where it does worst (x_e in cm, times in s; +inf / "
          "-inf: only AFNTSMDC / only another controller settles or survives; n/a: neither). "
          "† marks points where AFNTSMDC's sampled boundary-layer gain g = T (k_i + C_i/varrho) "
          "exceeds 2 in some component (the sampled loop cannot settle inside the layer, s "
          "chatters). The paper's own point (T = 0.01 s, varrho = 0.04, exact state) is bold.", ""]
    pp = next((pt for pt in points if _is_paper_point(pt)), None)
    paper_claims = evaluate_claims({"experiments": {}}, load_paper_tables())
    L += ["## At the paper's own point", ""]
    if pp is None:
        L += [f"Not in this grid (it is T = {PAPER_POINT[0]:g} s, varrho = {PAPER_POINT[1]:g}, "
              "exact state).", ""]
    for idx, cl in enumerate(pp["claims"] if pp else ()):
        pc = paper_claims[idx]
        L.append(f"- **{cl['id']}. {cl['claim']}**: {_verdict(cl['sim_holds'])}, margin "
                 f"{format_margin(cl['sim_margin'], cl['unit'])} ({cl['sim_detail']}). In the "
                 f"paper's tables: {_verdict(pc['paper_holds'])}, margin "
                 f"{format_margin(pc['paper_margin'], cl['unit'])}.")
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
        fig = figs.get(f"claim{cl['id']}")
        if fig:
            L += [f"![claim {cl['id']}]({fig})", ""]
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
    out = ["Claims of the paper over the grid (✓ points / evaluated points):"]
    for idx, cl in enumerate(points[0]["claims"]):
        ev = [pt for pt in points if pt["claims"][idx]["sim_holds"] is not None]
        n = sum(pt["claims"][idx]["sim_holds"] for pt in ev)
        pp = next((pt["claims"][idx] for pt in points if _is_paper_point(pt)), None)
        tail = "" if pp is None else (f"; at the paper's point {_verdict(pp['sim_holds'])} "
                                      f"({format_margin(pp['sim_margin'], pp['unit'])})")
        out.append(f"  {cl['id']}. {cl['claim']}: {n}/{len(ev)}{tail}")
    return "\n".join(out)
