"""The lean metrics of one run (scoring.run_metrics, run_blocks, controller_metrics: what sweeps,
claims and nc.run compute per run, issue 29) equal, bit for bit, what the whole metrics.json
document (scoring.build_metrics) gives for that run, including a failed run, a run whose RMS
is read over the whole run (the disturbance experiment) and a window beyond the run."""

import dataclasses
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nwmr_cosim.fmi import trampoline

from nwmr_cosim.laws.metrics import EFFORT_KEYS, TRACK_KEYS
from nwmr_cosim.scenario.scenario import builtin
from nwmr_cosim.sim import runner
from nwmr_cosim.sim.scoring import (build_metrics, controller_metrics, record_metrics, run_blocks, run_metrics,
                                    settling_by_band)
from nwmr_cosim.laws.metrics import tracking_metrics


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


# ---- the metrics in C (fmi.trampoline's nwmr_run_metrics) equal numpy's, bit for bit ---------

def _python_row(monkeypatch, sc, c, res):
    with monkeypatch.context() as mp:
        mp.setattr(trampoline, "metrics_function", lambda: None)
        return run_metrics(sc, c, res)


def _same(a, b):
    """Equal dicts of floats/None, to the last bit (0.0 and -0.0 told apart)."""
    assert a.keys() == b.keys()
    for k in a:
        x, y = a[k], b[k]
        assert (x is None) == (y is None), k
        if x is not None:
            assert struct.pack("<d", x) == struct.pack("<d", y), (k, x, y)


needs_c = pytest.mark.skipif(trampoline.metrics_function() is None, reason="no C compiler")


@needs_c
def test_c_metrics_equal_numpy_on_runs(runs, monkeypatch):
    for sc, c, res in runs:
        _same(run_metrics(sc, c, res), _python_row(monkeypatch, sc, c, res))


def _same_tree(a, b):
    """Equal nested dicts of floats/None, to the last bit."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys()
        for k in a:
            _same_tree(a[k], b[k])
    else:
        assert (a is None) == (b is None)
        if a is not None:
            assert struct.pack("<d", a) == struct.pack("<d", b), (a, b)


@needs_c
def test_c_blocks_and_settling_by_band_equal_numpy_on_runs(runs, monkeypatch):
    """claims records' blocks and settling times per band factor, in C, are numpy's bit for bit
    (the whole-run reading of the disturbance experiment and a failed run included), and the
    settling times are laws.metrics.tracking_metrics' with the bands scaled."""
    factors = (0.5, 1.0, 2.0, 3.7)
    checked = 0
    for sc, c, res in runs:
        fast = run_blocks(sc, res), settling_by_band(sc, res, factors)
        # a claims record's one preparation of the columns (issue 29) gives the same
        (blk, wblk), sett = record_metrics(sc, res, factors)
        _same_tree(blk, fast[0][0])
        _same_tree(sett, fast[1])
        assert (wblk is None) == (fast[0][1] is None)
        if wblk is not None:
            _same_tree(wblk, fast[0][1])
        with monkeypatch.context() as mp:
            mp.setattr(trampoline, "metrics_function", lambda: None)
            slow = run_blocks(sc, res), settling_by_band(sc, res, factors)
        _same_tree(fast[0][0], slow[0][0])
        assert (fast[0][1] is None) == (slow[0][1] is None)
        if fast[0][1] is not None:
            _same_tree(fast[0][1], slow[0][1])
        _same_tree(fast[1], slow[1])
        if res.ok and sc.metrics_window() is not None:
            for f in factors:
                tm = tracking_metrics(res.t, res.errors, sc.metrics_window(),
                                      {b: f * x for b, x in sc.bands().items()}, sc.settling_reference())
                _same_tree(fast[1][f], {k: v["settling_time"] for k, v in tm.items()})
                checked += 1
        else:
            assert fast[1] == {}
    assert checked


@pytest.mark.slow
@needs_c
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 3000), scale=st.floats(-6, 6), seed=st.integers(0, 2**32 - 1),
       lo=st.floats(-1.0, 25.0), width=st.floats(0.0, 30.0), t_ref=st.floats(-1.0, 25.0),
       band=st.floats(1e-6, 2.0), over_run=st.booleans(), holes=st.integers(0, 3),
       swaps=st.integers(0, 3))
def test_c_metrics_equal_numpy_on_random_signals(monkeypatch, n, scale, seed, lo, width, t_ref, band,
                                                  over_run, holes, swaps):
    """Random signals (magnitudes over 12 decades, NaN and inf holes), windows partly or wholly
    outside the run, any reference time and band, clocks with samples out of order (a window
    of samples that are not consecutive: the C's indexed sums): the C row is numpy's."""
    rng = np.random.default_rng(seed)
    h = 0.01
    t = h * np.arange(n)
    for _ in range(swaps):
        i, j = rng.integers(n, size=2)
        t[i], t[j] = t[j], t[i]
    sig = [rng.standard_normal(n) * 10.0 ** (scale + rng.uniform(-3, 3, n)) for _ in range(5)]
    for _ in range(holes):                     # a NaN or an inf somewhere
        sig[int(rng.integers(5))][int(rng.integers(n))] = rng.choice([np.nan, np.inf, -np.inf])
    sc = builtin("offset").validate()
    sc.duration = max(h, round(n * h, 10))
    sc.window = (lo, lo + width)
    sc.settling_from = t_ref
    sc.rms_over = "run" if over_run else "window"
    sc.settling_band = {"x_e": band, "y_e": 2 * band, "phi_e": band / 3}
    res = SimpleNamespace(ok=True, t=t, errors={"x_e": sig[0], "y_e": sig[1], "phi_e": sig[2]},
                          inputs={"tau_R": sig[3], "tau_L": sig[4]})
    _same(run_metrics(sc, "CKC", res), _python_row(monkeypatch, sc, "CKC", res))


@needs_c
def test_c_metrics_on_a_long_signal(monkeypatch):
    """Longer than numpy's 8192-element buffer: the summation order still matches."""
    rng = np.random.default_rng(7)
    n = 100_003
    t = 0.01 * np.arange(n)
    sig = [rng.standard_normal(n) for _ in range(5)]
    sc = builtin("offset").validate()
    sc.duration, sc.window, sc.settling_from = n * 0.01, (0.0, n * 0.01), 0.0
    res = SimpleNamespace(ok=True, t=t, errors={"x_e": sig[0], "y_e": sig[1], "phi_e": sig[2]},
                          inputs={"tau_R": sig[3], "tau_L": sig[4]})
    _same(run_metrics(sc, "CKC", res), _python_row(monkeypatch, sc, "CKC", res))
