"""A run's metrics: the metrics.json document of a set of runs (design.md's schema), and the
flat row of one run (sweep rows, claims records), computed from the recorded signals with
``laws.metrics`` over each scenario's window.
"""

from __future__ import annotations

from ..core.io import json_safe
from ..laws.metrics import (
    COMPONENTS,
    EFFORT_KEYS,
    TRACK_KEYS,
    effort_metrics,
    rms,
    settling_block,
    tracking_metrics,
)
from ..scenario.scenario import paper_values_apply

__all__ = ["build_metrics", "run_metrics"]


def build_metrics(scenarios, results, fmu_info=None):
    """(metrics, extra): metrics.json exactly per design.md; extra = everything else."""
    bands = scenarios[0].bands() if scenarios else {}
    settling = settling_block(bands, {sc.name: sc.settling_reference() for sc in scenarios})
    per_exp_bands = {sc.name: sc.bands() for sc in scenarios}
    if any(b != bands for b in per_exp_bands.values()):
        settling["band_per_experiment"] = per_exp_bands
    metrics = {"schema": 1, "settling": settling, "experiments": {}}
    extra = {"schema": 1, "fmu": fmu_info or {}, "experiments": {}}
    for sc in scenarios:
        win = sc.metrics_window()
        declared = list(sc.window) if sc.window is not None else [0.0, sc.duration]
        exp = {"window": list(win) if win is not None else declared, "controllers": {}}
        ext = {"window": exp["window"], "window_in_run": win is not None,
               "settling_reference_time": sc.settling_reference(), "bands": sc.bands(),
               "description": sc.description, "duration": sc.duration, "step": sc.step,
               "paper_values_apply": paper_values_apply(sc), "controllers": {}}
        for c, res in results[sc.name].items():
            if res.ok and win is not None:
                block = tracking_metrics(res.t, res.errors, win, sc.bands(), sc.settling_reference())
            else:
                block = {k: {"rms": None, "max": None, "settling_time": None} for k in COMPONENTS}
            # a failed run keeps the nulls here (design.md's schema); its status, time and
            # reason are in metrics_extra.json
            exp["controllers"][c] = block
            e = {"status": res.status, "fail_time": res.fail_time, "fail_reason": res.fail_reason,
                 "wall_time_s": round(res.wall_time, 5), "n_steps": res.n_steps}
            if res.ok and len(res.t):
                e["effort"] = effort_metrics(res.t, res.inputs["tau_R"], res.inputs["tau_L"], win)
                e["rms_whole_run"] = {k: rms(res.errors[k]) for k in COMPONENTS}
                if win is not None:
                    e["settling_sensitivity"] = {
                        f"x{f:g}": {k: v["settling_time"] for k, v in tracking_metrics(
                            res.t, res.errors, win, {b: f * x for b, x in sc.bands().items()},
                            sc.settling_reference()).items()}
                        for f in (0.5, 2.0)}
            ext["controllers"][c] = e
        metrics["experiments"][sc.name] = exp
        extra["experiments"][sc.name] = ext
    return json_safe(metrics), json_safe(extra)


def run_metrics(sc, ctrl_name, res):
    """The paper's metrics of one run, flat (report.build_metrics over the scenario's window).

    Parameters
    ----------
    sc : Scenario
    ctrl_name : str
    res : RunResult

    Returns
    -------
    dict
        {metric in METRICS: value (SI units, METRIC_UNITS) or None}
    """
    metrics, extra = build_metrics([sc], {sc.name: {ctrl_name: res}})
    block = metrics["experiments"][sc.name]["controllers"][ctrl_name]
    out = {}
    for c in ("x_e", "y_e", "phi_e"):
        for k in TRACK_KEYS:
            out[f"{c}_{k}"] = block[c][k]
    eff = extra["experiments"][sc.name]["controllers"][ctrl_name].get("effort") or {}
    for w in ("tau_R", "tau_L"):
        for k in EFFORT_KEYS:
            out[f"{w}_{k}"] = (eff.get(w) or {}).get(k)
    return out
