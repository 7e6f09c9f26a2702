"""The claims map's verdicts: every claim at every grid point under both readings and every
band factor (``evaluate_grid``), claims.json (``claims_document``) and claims_metrics.json
(``metrics_document``), from the run records alone.

Examples
--------
>>> from nwmr_cosim.claims.verdicts import claims_document
>>> claims_document([])["schema"]
1
"""

from __future__ import annotations

import math

from ..core.io import json_safe
from ..laws.metrics import RESOLUTION_DEFINITION, settling_block
from ..laws.paper_claims import (
    CLAIM_SPECS,
    PAPER_CONTROLLERS,
    READING_TEXT,
    READINGS,
    dominance,
    evaluate_claims,
    load_paper_tables,
)
from ..paper.study import PAPER_EXPERIMENTS
from ..scenario.scenario import builtin, sampled_layer_gains
from ..sim.scoring import scenario_resolution
from .defaults import (
    LAYER_CONTROLLERS,
    PAPER_POINT,
)
from .grid import band_key, grid_scenario, job_of

__all__ = ["evaluate_grid", "claims_document", "metrics_document"]


# =============================================================================================
# evaluation

def _claim_specs():
    """[(id, text, (experiments, component, key), SI unit)] of the paper's claims."""
    out = []
    for i, text in enumerate(load_paper_tables()["claims"], 1):
        spec = CLAIM_SPECS.get(text)
        unit = None if spec is None else ("s" if spec[2] == "settling_time" else
                                          "rad" if spec[1] == "phi_e" else "m")
        out.append((i, text, spec, unit))
    return out


def _comparable(grid):
    """The experiments run with the paper's horizon and metrics window (the claims' premise)."""
    out = set()
    for e in PAPER_EXPERIMENTS:
        ref = builtin(e)
        sc = grid_scenario(e, ["CKC"], ref.step, None, "exact", grid)
        if sc.duration == ref.duration and sc.metrics_window() == ref.metrics_window():
            out.add(e)
    return out


def _layer_gains(period, varrho, grid):
    sc = grid_scenario("offset", list(LAYER_CONTROLLERS), period, varrho, "exact", grid)
    return {c: list(g) for c, g in sampled_layer_gains(sc).items()}


def _resolution(period, sensing, grid):
    """The comparisons' resolution at a grid point (``sim.scoring.scenario_resolution``)."""
    return scenario_resolution(grid_scenario("offset", ["CKC"], period, None, sensing, grid))


def _with_band(block, by_band, f):
    """A metrics block with the settling times of band factor f (factor 1: the block's own)."""
    if block is None or f == 1.0:
        return block
    st = by_band.get(band_key(f)) or {}
    return {k: {**v, "settling_time": st.get(k)} for k, v in block.items()}


def evaluate_grid(grid, jobs, records):
    """Per grid point its runs' metrics and the paper's claims on them.

    Parameters
    ----------
    grid : ClaimsGrid
    jobs : list of dict (``grid_jobs(grid)``)
    records : {key: record} (``_execute``)

    Returns
    -------
    list of dict
        [{period, varrho, sensing, g, resolution, complete, experiments, window_reading,
        settling_by_band, dominance, status, claims, variants}] where experiments is metrics.json's
        {experiment: {"controllers": {controller: block}}}, window_reading the all-window
        blocks {experiment: {controller: block}} where they differ, claims is
        ``laws.paper_claims.evaluate_claims``'s list extended with id and unit under the paper's reading
        at band factor 1, and variants {(reading, band factor): claims} every reading and
        band factor (``grid.band_factors``); dominance ``laws.paper_claims.dominance`` per experiment
        (the paper's reading, band factor 1).
    """
    paper = load_paper_tables()
    comparable = _comparable(grid)
    specs = _claim_specs()
    points = []
    for p, v, s in grid.points():
        exps, wread, sbb, status, failed, missing = {}, {}, {}, {}, {}, 0
        for e in PAPER_EXPERIMENTS:
            exps[e] = {"controllers": {}}
            for c in PAPER_CONTROLLERS:
                rec = records.get(job_of(jobs, p, v, s, e, c)["key"])
                if rec is None:
                    missing += 1
                    continue
                exps[e]["controllers"][c] = rec["metrics"]
                if "window_reading" in rec:
                    wread.setdefault(e, {})[c] = rec["window_reading"]
                sbb.setdefault(e, {})[c] = rec.get("settling_by_band", {})
                status.setdefault(e, {})[c] = {k: rec[k] for k in ("status", "fail_time", "fail_reason")}
                if rec["status"] != "ok":
                    failed.setdefault(e, set()).add(c)
        res = _resolution(p, s, grid)
        variants = {}
        for f in grid.band_factors():
            doc = {"experiments": {}}
            for e, x in exps.items():
                ctrls = x["controllers"]
                doc["experiments"][e] = {"controllers": {
                    c: _with_band(b, sbb.get(e, {}).get(c, {}), f) for c, b in ctrls.items()}}
                if e in wread:
                    doc["experiments"][e]["window_reading"] = {"controllers": {
                        c: _with_band(wread[e].get(c, b), sbb.get(e, {}).get(c, {}), f)
                        for c, b in ctrls.items()}}
            for r in READINGS:
                claims = evaluate_claims(doc, paper, comparable, failed, reading=r, resolution=res)
                for (i, _, _, unit), cl in zip(specs, claims):
                    cl.update({"id": i, "unit": unit})
                    if missing:
                        cl.update({"sim_holds": None, "sim_verdict": None, "sim_margin": None,
                                   "sim_detail": f"incomplete: {missing} runs missing (run again "
                                                 "with --resume)"})
                variants[(r, f)] = claims
        dom = {e: dominance(x["controllers"], res) for e, x in exps.items()
               if set(x["controllers"]) == set(PAPER_CONTROLLERS)}
        points.append({"period": p, "varrho": v, "sensing": s, "g": _layer_gains(p, v, grid),
                       "resolution": res, "dominance": dom, "complete": not missing, "experiments": exps,
                       "window_reading": wread, "settling_by_band": sbb, "status": status,
                       "claims": variants[("paper", 1.0)], "variants": variants})
    return points


def _variant_list(pt, margin=lambda m: m):
    return [{"reading": r, "band_factor": f,
             "claims": [{"id": cl["id"], "holds": cl["sim_holds"], "verdict": cl["sim_verdict"],
                         "margin": margin(cl["sim_margin"])} for cl in claims]}
            for (r, f), claims in pt.get("variants", {}).items()]


def claims_document(points, grid=None):
    """claims.json (schema of design.md) from ``evaluate_grid``'s points; margins that are
    not finite (one side never settles or failed) are null there, their sign is in
    claims_metrics.json.

    Beyond design.md's fields: per claim its verdict ("holds", "tie", "does not hold"), the
    resolution of its comparisons (SI, the metric's unit) and its source in the paper; per
    point "variants", the claims under every reading and band factor (holds and margin at
    "paper", factor 1 are the point's claims); at the top the readings, the band factors and
    the resolution's definition."""
    doc = {"schema": 1, "points": [
        {"period": pt["period"], "varrho": pt["varrho"], "sensing": pt["sensing"], "g": pt["g"],
         "claims": [{"id": cl["id"], "text": cl["claim"], "holds": cl["sim_holds"],
                     "margin": cl["sim_margin"], "verdict": cl.get("sim_verdict"),
                     "resolution": cl.get("resolution"), "source": cl.get("source")}
                    for cl in pt["claims"]],
         "variants": _variant_list(pt)}
        for pt in points]}
    if grid is not None:
        doc.update({"readings": dict(READING_TEXT), "default_reading": "paper",
                    "band_factors": list(grid.band_factors()),
                    "resolution": RESOLUTION_DEFINITION})
    return json_safe(doc)


def _signed(x):
    """A margin for JSON keeping its sign when it is not finite."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return None if x is None else "nan"
    if math.isinf(x):
        return "+inf" if x > 0 else "-inf"
    return x


def metrics_document(grid, points):
    """claims_metrics.json: the grid, every point's metrics, run status and claim details."""
    doc = {"schema": 1, "grid": grid.identity(), "paper_point": list(PAPER_POINT),
           "margin": "best other controller's value minus AFNTSMDC's, in the metric's SI unit, the "
                     "smallest over the claim's experiments: > 0 exactly where the claim holds; "
                     "+inf / -inf: only AFNTSMDC / only the others reach a finite value "
                     "(settling), nan: neither",
           "settling": settling_block(builtin("offset").bands(),
                                      {e: builtin(e).settling_reference()
                                       for e in ("offset", "load", "disturbance")}),
           "points": []}
    for pt in points:
        doc["points"].append({
            "period": pt["period"], "varrho": pt["varrho"], "sensing": pt["sensing"], "g": pt["g"],
            "complete": pt["complete"], "status": pt["status"], "experiments": pt["experiments"],
            "window_reading": pt.get("window_reading", {}),
            "settling_by_band": pt.get("settling_by_band", {}), "resolution": pt.get("resolution"),
            "dominance": {e: {**d, "metrics": {k: {**m, "value": _signed(m["value"]),
                                                      "lead": _signed(m["lead"])}
                                                  for k, m in d["metrics"].items()}}
                          for e, d in pt.get("dominance", {}).items()},
            "claims": [{"id": cl["id"], "holds": cl["sim_holds"], "margin": _signed(cl["sim_margin"]),
                        "verdict": cl.get("sim_verdict"), "unit": cl["unit"],
                        "detail": cl["sim_detail"]} for cl in pt["claims"]],
            "variants": _variant_list(pt, _signed)})
    return json_safe(doc)


