"""A run's metrics: the metrics.json document of a set of runs (design.md's schema), and the
flat row of one run (sweep rows, claims records), computed from the recorded signals with
``laws.metrics`` over each scenario's window.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.io import json_safe
from ..fmi import trampoline
from ..laws.metrics import (
    COMPONENTS,
    EFFORT_KEYS,
    TRACK_KEYS,
    effort_metrics,
    resolution,
    rms,
    settling_block,
    tracking_metrics,
    window_mask,
)
from ..scenario.scenario import paper_values_apply

__all__ = ["build_metrics", "controller_metrics", "record_metrics", "run_blocks", "run_metrics",
           "scenario_resolution", "settling_by_band"]


def scenario_resolution(sc):
    """The resolution of the comparisons of scenario sc's metrics (``laws.metrics.resolution``):
    its step, its encoder's counts per revolution (or the default with other sensing) and its
    plant's wheel radius and half track."""
    return resolution(sc.step, sc.sensor.encoder_cpr or None,
                      float(sc.plant.get("r", 0.042)), float(sc.plant.get("b", 0.186)))


def build_metrics(scenarios, results, fmu_info=None):
    """(metrics, extra): metrics.json per design.md; extra = everything else.

    Per experiment, besides design.md's "window" and "controllers": "rms_over" (the
    scenario's: "window" or "run") and "metric_windows" ({metric: [t0, t1]}, the samples
    each of RMS, MAX and settling time is taken over). With rms_over = "run" (the paper's
    reading of its Table 4, the built-in disturbance experiment) the controllers' RMS is over
    the whole run, and "window_reading" holds the other reading: every metric over the
    window ({"metric_windows", "controllers"}). MAX and settling times are the same in both.
    """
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
        rwin = sc.rms_window() if win is not None else None
        exp["rms_over"] = sc.rms_over
        exp["metric_windows"] = {"rms": list(rwin) if rwin is not None else exp["window"],
                                 "max": exp["window"], "settling_time": exp["window"]}
        alt = sc.rms_over != "window"
        if alt:
            exp["window_reading"] = {"metric_windows": {k: exp["window"] for k in TRACK_KEYS},
                                     "controllers": {}}
        ext = {"window": exp["window"], "window_in_run": win is not None,
               "settling_reference_time": sc.settling_reference(), "bands": sc.bands(),
               "description": sc.description, "duration": sc.duration, "step": sc.step,
               "paper_values_apply": paper_values_apply(sc), "controllers": {}}
        for c, res in results[sc.name].items():
            block, window_block = _tracking_blocks(sc, res, win, rwin)
            if alt:
                exp["window_reading"]["controllers"][c] = window_block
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
    win = sc.metrics_window()
    fast = _c_metrics(sc, res, win)
    if fast is not None:
        return fast
    block, _ = _tracking_blocks(sc, res, win, sc.rms_window() if win is not None else None)
    block = json_safe(block)
    out = {}
    for c in ("x_e", "y_e", "phi_e"):
        for k in TRACK_KEYS:
            out[f"{c}_{k}"] = block[c][k]
    eff = {}
    if res.ok and len(res.t):
        eff = json_safe(effort_metrics(res.t, res.inputs["tau_R"], res.inputs["tau_L"], win))
    for w in ("tau_R", "tau_L"):
        for k in EFFORT_KEYS:
            out[f"{w}_{k}"] = (eff.get(w) or {}).get(k)
    return out


_FLAT_TRACK = [f"{c}_{k}" for c in COMPONENTS for k in TRACK_KEYS]
_FLAT_EFFORT = [f"{w}_{k}" for w in ("tau_R", "tau_L") for k in EFFORT_KEYS]


def _c_arrays(res):
    """The run's columns ``nwmr_run_metrics`` reads, contiguous."""
    return [np.ascontiguousarray(a, dtype=float) for a in
            (res.t, res.errors["x_e"], res.errors["y_e"], res.errors["phi_e"],
             res.inputs["tau_R"], res.inputs["tau_L"])]


def _c_values(sc, res, win, bands=None, arrays=None):
    """The 18 raw values of ``nwmr_run_metrics`` over the run (NaN for None; the layout of its
    C comment), with the scenario's bands or `bands` (arrays: ``_c_arrays(res)`` if the caller
    has them); None where the C is not available or the run has no metrics to compute (the callers then take numpy's way, which also refuses a
    band <= 0 with its own message)."""
    f = trampoline.metrics_function()
    if f is None or not res.ok or win is None or not len(res.t):
        return None
    arrays = arrays or _c_arrays(res)
    n = len(arrays[0])
    if any(len(a) != n for a in arrays):
        return None
    rwin = sc.rms_window()
    bands = sc.bands() if bands is None else bands
    w = np.array([win[0], win[1], rwin[0], rwin[1], float(sc.settling_reference()),
                  bands["x_e"], bands["y_e"], bands["phi_e"]], dtype=float)
    if not all(b > 0 for b in w[5:].tolist()):
        return None                   # settling_time's own refusal, in Python
    idx = np.empty(n, dtype=np.int64)
    out = np.empty(18)
    ptr = trampoline.address
    if f(*[ptr(a) for a in arrays], n, ptr(w), ptr(idx), ptr(out)):
        return None                   # no memory for the C's scratch: numpy computes the row
    return [v if math.isfinite(v) else None for v in out.tolist()]


def _c_metrics(sc, res, win):
    """run_metrics' row computed in C (``fmi.trampoline.metrics_function``: numpy's summation
    order, the same values bit for bit, ~40x faster: a sweep's per-run metrics cost 5 % of the
    run in numpy), or None where the C is not available or the run has no metrics to compute."""
    vals = _c_values(sc, res, win)
    if vals is None:
        return None
    if sc.rms_over != "window":
        vals[0], vals[3], vals[6] = vals[15:18]
    return dict(zip(_FLAT_TRACK + _FLAT_EFFORT, vals))


def _c_block(vals, rms_from=0):
    """metrics.json's block {component: {rms, max, settling_time}} of _c_values' list, the RMS
    from vals[rms_from + 3 c] (0: over the window; 15 with step 1: over the RMS window)."""
    step = 3 if rms_from == 0 else 1
    return {k: {"rms": vals[rms_from + step * i], "max": vals[3 * i + 1],
                "settling_time": vals[3 * i + 2]} for i, k in enumerate(COMPONENTS)}


def controller_metrics(sc, runs):
    """metrics.json's "controllers" block of scenario sc's runs, without the rest of the
    document (``nc.run``'s ``Results.metrics``; the same values as ``build_metrics``).

    Parameters
    ----------
    sc : Scenario
    runs : dict
        {controller: RunResult}

    Returns
    -------
    dict
        {controller: {"x_e" | "y_e" | "phi_e": {"rms", "max", "settling_time"}}}
    """
    win = sc.metrics_window()
    rwin = sc.rms_window() if win is not None else None
    out = {}
    for c, res in runs.items():
        flat = _c_metrics(sc, res, win)         # the same values, in C (0.3 ms a run in numpy)
        if flat is not None:
            out[c] = {k: {m: flat[f"{k}_{m}"] for m in TRACK_KEYS} for k in COMPONENTS}
        else:
            out[c] = json_safe(_tracking_blocks(sc, res, win, rwin)[0])
    return out


def record_metrics(sc, res, factors):
    """(``run_blocks(sc, res)``, ``settling_by_band(sc, res, factors)``): the same values bit
    for bit, with the run's columns prepared once for the C and the factor-1 settling times
    taken from the blocks' C call (a claims record, issue 29)."""
    win = sc.metrics_window()
    arrays = _c_arrays(res) if res.ok and win is not None and len(res.t) else None
    vals = _c_values(sc, res, win, arrays=arrays) if arrays is not None else None
    if vals is None:
        return run_blocks(sc, res), settling_by_band(sc, res, factors)
    blocks = (_c_block(vals), None) if sc.rms_over == "window" else (_c_block(vals, 15), _c_block(vals))
    base = sc.bands()
    sets = [{b: f * x for b, x in base.items()} for f in factors]
    other = [i for i, b in enumerate(sets) if b != base]
    fn = trampoline.settling_function()
    many = None
    if fn is not None and other and all(v > 0 for i in other for v in sets[i].values()):
        # the other factors' settling times in one C call, without the sums
        bands = np.array([[sets[i][k] for k in COMPONENTS] for i in other], dtype=float)
        w = np.array([win[0], win[1], 0.0, 0.0, float(sc.settling_reference())], dtype=float)
        got, idx = np.empty(3 * len(other)), np.empty(len(arrays[0]), dtype=np.int64)
        fn(arrays[0].ctypes.data, arrays[1].ctypes.data, arrays[2].ctypes.data, arrays[3].ctypes.data,
           len(arrays[0]), w.ctypes.data, len(other), bands.ctypes.data, idx.ctypes.data, got.ctypes.data)
        many = {i: [v if math.isfinite(v) else None for v in got[3 * j:3 * j + 3].tolist()]
                for j, i in enumerate(other)}
    out = {}
    for i, f in enumerate(factors):
        bands = sets[i]
        if bands == base:
            out[f] = {k: vals[3 * c + 2] for c, k in enumerate(COMPONENTS)}
            continue
        if many is not None:
            out[f] = dict(zip(COMPONENTS, many[i]))
            continue
        got = _c_values(sc, res, win, bands, arrays)
        if got is not None:
            out[f] = {k: got[3 * c + 2] for c, k in enumerate(COMPONENTS)}
        else:
            tm = tracking_metrics(res.t, res.errors, win, bands, sc.settling_reference())
            out[f] = json_safe({k: v["settling_time"] for k, v in tm.items()})
    return blocks, out


def run_blocks(sc, res):
    """(the run's block of metrics.json's "controllers", its "window_reading" block or None
    where the scenario reads RMS over the whole run), JSON-safe: what ``build_metrics`` gives
    for this one run, without the rest of the document (claims records, issue 29); in C where
    it is there (the same values bit for bit, tests/test_scoring.py)."""
    win = sc.metrics_window()
    vals = _c_values(sc, res, win)
    if vals is not None:
        if sc.rms_over == "window":
            return _c_block(vals), None
        return _c_block(vals, 15), _c_block(vals)
    block, window_block = _tracking_blocks(sc, res, win, sc.rms_window() if win is not None else None)
    return json_safe(block), json_safe(window_block)


def settling_by_band(sc, res, factors):
    """{factor: {component: settling time [s] or None}} of one run with each factor times the
    scenario's bands (over its metrics window, from its settling reference: what ``run`` gives
    with those bands in the scenario), JSON-safe; {} for a failed run or an empty window. In C
    where it is there (bit for bit numpy's, tests/test_scoring.py).

    Parameters
    ----------
    sc : Scenario
    res : RunResult
    factors : iterable of float

    Returns
    -------
    dict
    """
    win = sc.metrics_window()
    if not res.ok or win is None:
        return {}
    out = {}
    for f in factors:
        bands = {b: f * x for b, x in sc.bands().items()}
        vals = _c_values(sc, res, win, bands)
        if vals is not None:
            out[f] = {k: vals[3 * i + 2] for i, k in enumerate(COMPONENTS)}
        else:
            tm = tracking_metrics(res.t, res.errors, win, bands, sc.settling_reference())
            out[f] = json_safe({k: v["settling_time"] for k, v in tm.items()})
    return out


def _tracking_blocks(sc, res, win, rwin):
    """(the controller's block of metrics.json, the block of its "window_reading" or None):
    one home for both build_metrics and the flat row (run_metrics), so a sweep row and
    metrics.json agree bit for bit."""
    if res.ok and win is not None:
        block = tracking_metrics(res.t, res.errors, win, sc.bands(), sc.settling_reference())
    else:
        # a failed run keeps the nulls (design.md's schema); its status, time and reason are
        # in metrics_extra.json
        block = {k: {"rms": None, "max": None, "settling_time": None} for k in COMPONENTS}
    if sc.rms_over == "window":
        return block, None
    window_block = block
    if res.ok and win is not None:
        m = window_mask(res.t, rwin)
        block = {k: {**v, "rms": rms(res.errors[k][m])} for k, v in block.items()}
    return block, window_block
