"""The lean metrics of one run (scoring.run_metrics, run_blocks, controller_metrics: what sweeps,
claims and nc.run compute per run, issue 29) equal, bit for bit, what the whole metrics.json
document (scoring.build_metrics) gives for that run, including a failed run, a run whose RMS
is read over the whole run (the disturbance experiment) and a window beyond the run."""

import dataclasses

import pytest

from nwmr_cosim.laws.metrics import EFFORT_KEYS, TRACK_KEYS
from nwmr_cosim.scenario.scenario import builtin
from nwmr_cosim.sim import runner
from nwmr_cosim.sim.scoring import build_metrics, controller_metrics, run_blocks, run_metrics


def _flat_from_document(sc, c, res):
    """The flat row as it was defined before issue 29: read out of build_metrics."""
    metrics, extra = build_metrics([sc], {sc.name: {c: res}})
    block = metrics["experiments"][sc.name]["controllers"][c]
    out = {f"{k}_{m}": block[k][m] for k in ("x_e", "y_e", "phi_e") for m in TRACK_KEYS}
    eff = extra["experiments"][sc.name]["controllers"][c].get("effort") or {}
    out.update({f"{w}_{m}": (eff.get(w) or {}).get(m) for w in ("tau_R", "tau_L") for m in EFFORT_KEYS})
    return out


@pytest.fixture(scope="module")
def runs():
    m = runner.master_for(None, 2)
    out = []
    for name, duration in (("offset", 3.0), ("disturbance", 13.0), ("disturbance", 10.0)):
        sc = builtin(name).validate().with_duration(duration)
        for c in ("CKC", "AFNTSMDC"):
            out.append((sc, c, runner.run_one(m, sc, c, "python")))
    sc, c, res = out[0]
    failed = dataclasses.replace(res, status="failed", fail_time=1.0, fail_reason="diverged")
    out.append((sc, c, failed))
    return out


def test_run_metrics_equal_the_document(runs):
    for sc, c, res in runs:
        assert run_metrics(sc, c, res) == _flat_from_document(sc, c, res), (sc.name, sc.duration, c)


def test_run_blocks_and_controller_metrics_equal_the_document(runs):
    seen_window_reading = False
    for sc, c, res in runs:
        metrics, _ = build_metrics([sc], {sc.name: {c: res}})
        exp = metrics["experiments"][sc.name]
        block, window_block = run_blocks(sc, res)
        assert block == exp["controllers"][c]
        assert window_block == (exp["window_reading"]["controllers"][c] if "window_reading" in exp else None)
        seen_window_reading |= window_block is not None and res.ok
        assert controller_metrics(sc, {c: res}) == exp["controllers"]
    assert seen_window_reading          # the disturbance experiment's other reading was checked
