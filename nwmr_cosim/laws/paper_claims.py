"""The paper's claims checked on metrics: which claims there are (``CLAIM_SPECS``, their sources),
the two readings of the metrics, the paper's own tables (``load_paper_tables``), and the checks
themselves (``evaluate_claims``, ``dominance``), which `paper` (report.md) and `claims` (the
claims map) both use. Computes only; the words around the verdicts are the writers' job.

Examples
--------
>>> from nwmr_cosim.laws.paper_claims import dominance, load_paper_tables, paper_dominance
>>> d = paper_dominance(load_paper_tables(), "offset")
>>> d["metrics"]["x_e_rms"]["best"], d["metrics"]["x_e_rms"]["who"]
('AFNTSMDC', 'wins')
>>> blocks = {c: {k: {"rms": v, "max": v, "settling_time": v} for k in ("x_e", "y_e", "phi_e")}
...           for c, v in (("CKC", 2.0), ("AFNTSMDC", 1.0))}
>>> r = {"m": 0.0, "rad": 0.0, "s": 0.0}
>>> dominance(blocks, r)["wins"], check_min({"e": blocks}, ("e",), "x_e", "rms")[2]
(9, 1.0)
"""

from __future__ import annotations

import json
import math
from importlib import resources

from .metrics import COMPONENTS, compare, metric_resolution, resolution

__all__ = ["load_paper_tables", "PAPER_CONTROLLERS", "CLAIM_SPECS", "CLAIM_SOURCES", "READINGS",
           "READING_TEXT", "PAPER_RESOLUTION", "reading_controllers", "paper_as_metrics",
           "claim_check", "check_min", "dominance", "paper_dominance", "evaluate_claims",
           "claim_unit", "cell_text", "table_unit"]

PAPER_CONTROLLERS = ("CKC", "RSMKC", "CSMDC", "AFNTSMDC")


def load_paper_tables():
    """The paper's Tables 1-4 and claims (package copy of shared/paper_tables.json)."""
    text = resources.files("nwmr_cosim").joinpath("data/paper_tables.json").read_text(encoding="utf-8")
    return json.loads(text)



def cell_text(v, comp, key):
    """A metric value as the tables show it: x_e, y_e in cm, the rest as they are, 3 decimals."""
    if v is None:
        return "—"
    if key != "settling_time" and comp != "phi_e":
        v = 100.0 * v                       # m -> cm
    return f"{v:.3f}"


def table_unit(comp, key):
    """The unit the tables show a metric in: s, rad or cm."""
    if key == "settling_time":
        return "s"
    return "rad" if comp == "phi_e" else "cm"


def paper_as_metrics(paper_exp):
    """The paper's table for one experiment in metrics.json's shape (SI)."""
    out = {}
    for c in PAPER_CONTROLLERS:
        if c not in paper_exp:
            continue
        out[c] = {}
        for comp in COMPONENTS:
            r, m, s = paper_exp[c][comp]
            f = 1.0 if comp == "phi_e" else 0.01
            out[c][comp] = {"rms": r * f, "max": m * f, "settling_time": s}
    return out


CLAIM_SPECS = {
    "AFNTSMDC has the smallest x_e RMS in all three experiments":
        (("offset", "load", "disturbance"), "x_e", "rms"),
    "AFNTSMDC has the shortest x_e settling time in the offset and load experiments":
        (("offset", "load"), "x_e", "settling_time"),
    "AFNTSMDC has the smallest x_e MAX after the shock (disturbance experiment, 11-18 s window)":
        (("disturbance",), "x_e", "max"),
    "under the payload AFNTSMDC has the shortest phi_e settling time":
        (("load",), "phi_e", "settling_time"),
}

# where each claim comes from in the paper (paper.txt): its sentences, or its table alone
CLAIM_SOURCES = {
    "AFNTSMDC has the smallest x_e RMS in all three experiments":
        "§4.3: \"the AFNTSMDC obtains the smallest RMS with a value of 1.918 cm in X-axis "
        "tracking error\"; §4.4: \"the smallest RMS of 2.806 cm in the X-axis tracking error "
        "listed in Table 3\"; the disturbance leg from Table 4's x_e RMS row only (no sentence)",
    "AFNTSMDC has the shortest x_e settling time in the offset and load experiments":
        "§4.3: \"the convergence of X-axis tracking error under AFNTSMDC is with a settling time "
        "of 0.684 s which is 788%, 603%, and 249% faster than that of the CKC, RSMKC, and "
        "CSMDC\"; §4.4: \"the AFNTSMDC maintains its advantages with the shortest settling time "
        "with a value of 1.128 s\"",
    "AFNTSMDC has the smallest x_e MAX after the shock (disturbance experiment, 11-18 s window)":
        "§4.4: \"the tracking error under the AFNTSMDC has a MAX peak value of 1.624 cm, which "
        "is 74%, 66%, and 25% smaller than the MAX peaks values under the CKC, RSMKC, and "
        "CSMDC\" (Fig. 9a, the 11-18 s data)",
    "under the payload AFNTSMDC has the shortest phi_e settling time":
        "Table 3 alone (phi_e settling-time row: no sentence of the paper states it)",
}

# The two readings of the metrics: "paper" (the default) takes each metric over the samples
# the scenario says (the built-in disturbance experiment: RMS over the whole run, MAX and
# settling over 11-18 s, as the paper's Table 4 reads); "window" takes all three over the
# metrics window (what design.md said before; metrics.json's "window_reading").
READINGS = ("paper", "window")
READING_TEXT = {"paper": "the paper's reading (disturbance: RMS over the whole 20 s run, MAX "
                         "and settling time over 11-18 s)",
                "window": "every metric over the window (disturbance: RMS, MAX and settling "
                          "time over 11-18 s)"}

# the resolution of the paper's tables: its encoders (RESOLUTION_CPR assumed) and its 0.01 s
# sampling period (Sect. 4.2)
PAPER_RESOLUTION = resolution(0.01)


def reading_controllers(exp, reading="paper"):
    """{controller: block} of one experiment of metrics.json under `reading` ("paper": the
    controllers' blocks; "window": its "window_reading" where it has one)."""
    if reading not in READINGS:
        raise ValueError(f"reading {reading!r}; allowed: {', '.join(READINGS)}")
    if reading == "window" and "window_reading" in exp:
        return exp["window_reading"]["controllers"]
    return exp["controllers"]


def claim_check(per_exp, exps, comp, key, who="AFNTSMDC", failed=None, res=0.0):
    """(holds or None, verdict, detail, margin): is `who` the smallest of comp/key in every
    experiment by at least the resolution `res` (SI)?

    Per experiment ``laws.metrics.compare`` of `who`'s value with the best other's: smaller
    by at least res wins, within res ties, else loses. verdict: "does not hold" if it loses in
    some experiment, else "tie" if it ties in some, else "holds"; holds is True only for
    "holds" (a claim of "smallest" does not hold by a tie); None when not evaluated.

    failed: {experiment: controllers whose run failed}; a failed run counts as infinitely
    bad (it cannot be the minimum; it does not stop another from being it). A settling time
    that is not reached (None) counts as infinite too.

    margin (in the metric's SI unit, m, rad or s): per experiment the best other controller's
    value minus `who`'s, then the smallest over the experiments, so margin > 0 exactly when
    `who` is the strict minimum everywhere, and it says by how much `who` leads (or, < 0,
    trails) where it does worst. It is +inf / -inf when only one side has a finite value in
    that experiment, nan when neither has (and nan if any experiment's is nan)."""
    failed = failed or {}
    parts, margins, outcomes = [], [], []
    for e in exps:
        ctrls = per_exp.get(e)
        if not ctrls or who not in ctrls:
            return None, None, f"{e}: not run", None
        vals = {}
        for c, block in ctrls.items():
            if block is None:
                vals[c] = None
                continue
            vals[c] = block[comp][key]
        if all(v is None for v in vals.values()) and key != "settling_time":
            return None, None, f"{e}: no values", None
        rank = {c: (math.inf if v is None else v) for c, v in vals.items()}
        mine = rank[who]
        others = [v for c, v in rank.items() if c != who]
        best = min(others, default=math.inf)
        outcome = compare(mine, best, res)
        outcomes.append(outcome)
        margins.append(math.nan if math.isinf(best) and math.isinf(mine) else best - mine)
        unit = table_unit(comp, key)
        def cell(c, v):
            if c in failed.get(e, ()):
                return "failed"
            if v is None:
                return "n.s." if key == "settling_time" else "—"
            return cell_text(v, comp, key)
        txt = ", ".join(f"{c} {cell(c, v)}" for c, v in vals.items())
        word = {-1: "holds", 0: "tie", 1: "does not hold"}[outcome]
        parts.append(f"{e} [{word}]: {txt} ({unit})")
    verdict = "does not hold" if 1 in outcomes else "tie" if 0 in outcomes else "holds"
    margin = math.nan if any(math.isnan(m) for m in margins) else min(margins)
    return verdict == "holds", verdict, "; ".join(parts), margin


def check_min(per_exp, exps, comp, key, who="AFNTSMDC", failed=None, res=0.0):
    """(holds or None, detail, margin) of ``claim_check`` (res = 0: strictly smallest)."""
    holds, _, detail, margin = claim_check(per_exp, exps, comp, key, who, failed, res)
    return holds, detail, margin


def dominance(ctrls, res, who="AFNTSMDC"):
    """Who is best on each of the nine tracking metrics, by how much, and how `who` fares.

    Parameters
    ----------
    ctrls : {controller: metrics block} (None or a missing value: infinite, as in the claims)
    res : {"m", "rad", "s"}
        Resolution (``laws.metrics.resolution``): within it two values tie.
    who : str

    Returns
    -------
    dict
        {"metrics": {"<comp>_<key>": {"best": controller with the smallest value, "tied":
        [others within the resolution of it], "value": its value, "lead": the next
        controller's value minus it (SI; inf if only it is finite, nan if none is), "who":
        "wins" | "ties" | "loses"}}, "wins": n, "ties": n, "loses": n}
    """
    out, count = {}, {"wins": 0, "ties": 0, "loses": 0}
    for comp in COMPONENTS:
        for key in ("rms", "max", "settling_time"):
            r = metric_resolution(res, comp, key)
            val = {c: (math.inf if b is None or b[comp][key] is None else b[comp][key])
                   for c, b in ctrls.items()}
            order = sorted(val, key=lambda c: (val[c], list(val).index(c)))
            best = order[0]
            nxt = val[order[1]] if len(order) > 1 else math.inf
            lead = math.nan if math.isinf(val[best]) else nxt - val[best]
            tied = [c for c in order[1:] if compare(val[c], val[best], r) == 0]
            if who in val:
                others = min((v for c, v in val.items() if c != who), default=math.inf)
                w = {-1: "wins", 0: "ties", 1: "loses"}[compare(val[who], others, r)]
                count[w] += 1
            else:
                w = None
            out[f"{comp}_{key}"] = {"best": best, "tied": tied, "value": val[best], "lead": lead,
                                    "who": w}
    return {"metrics": out, **count}


def paper_dominance(paper, experiment):
    """``dominance`` of the paper's own table for one experiment, at PAPER_RESOLUTION."""
    return dominance(paper_as_metrics(paper["experiments"][experiment]), PAPER_RESOLUTION)


def evaluate_claims(metrics, paper, comparable=None, failed=None, reading="paper",
                    resolution=None):
    """[{claim, source, resolution, sim_holds, sim_verdict, sim_detail, sim_margin,
    paper_holds, paper_verdict, paper_detail, paper_margin}] for the paper's claims (verdicts
    and margins: see ``claim_check``; None when not evaluated).

    comparable: the experiments run as the paper ran them (``paper_values_apply``); a claim
    on any other experiment is not evaluated (None). Default: all.
    failed: {experiment: controllers whose run failed} (shown as "failed" in the details).
    reading: "paper" or "window" (``reading_controllers``); the paper's side is its tables.
    resolution: {"m", "rad", "s"} of the simulated runs (``sim.scoring.scenario_resolution``;
    None: PAPER_RESOLUTION); "resolution" in the output is the one of the claim's metric
    (SI). The paper's own tables are compared at PAPER_RESOLUTION.
    """
    res = PAPER_RESOLUTION if resolution is None else resolution
    sim = {e: reading_controllers(v, reading) for e, v in metrics["experiments"].items()}
    pap = {e: paper_as_metrics(paper["experiments"][e]) for e in paper.get("experiments", {})}
    out = []
    for claim in paper.get("claims", []):
        spec = CLAIM_SPECS.get(claim)
        if spec is None:
            out.append({"claim": claim, "source": CLAIM_SOURCES.get(claim, ""), "resolution": None,
                        "sim_holds": None, "sim_verdict": None,
                        "sim_detail": "not evaluated automatically",
                        "sim_margin": None, "paper_holds": None, "paper_verdict": None,
                        "paper_detail": "", "paper_margin": None})
            continue
        exps, comp, key = spec
        r_sim = metric_resolution(res, comp, key)
        ph, pv, pd, pm = claim_check(pap, exps, comp, key,
                                      res=metric_resolution(PAPER_RESOLUTION, comp, key))
        base = {"claim": claim, "source": CLAIM_SOURCES.get(claim, ""), "resolution": r_sim}
        off = [e for e in exps if comparable is not None and e in sim and e not in comparable]
        if off:
            out.append({**base, "sim_holds": None, "sim_verdict": None,
                        "sim_detail": "not evaluated: " + ", ".join(off) + " not run as in the "
                                      "paper (shortened horizon or changed settings)",
                        "sim_margin": None, "paper_holds": ph, "paper_verdict": pv,
                        "paper_detail": pd, "paper_margin": pm})
            continue
        sh, sv, sd, sm = claim_check(sim, exps, comp, key, failed=failed, res=r_sim)
        out.append({**base, "sim_holds": sh, "sim_verdict": sv, "sim_detail": sd,
                    "sim_margin": sm, "paper_holds": ph, "paper_verdict": pv,
                    "paper_detail": pd, "paper_margin": pm})
    return out


def claim_unit(claim):
    """The SI unit of a claim's margin (m, rad or s), None if it is not evaluated."""
    spec = CLAIM_SPECS.get(claim)
    if spec is None:
        return None
    return "s" if spec[2] == "settling_time" else "rad" if spec[1] == "phi_e" else "m"
