"""The master's loop of a controller FMU in one C call (trampoline.nwmr_loop_run, issue 29)
gives the Python loop's results: every array, the status, the failure time and message, on
runs that finish, diverge or saturate."""

import shutil

import numpy as np
import pytest

from nwmr_cosim.fmi import trampoline
from nwmr_cosim.fmi.plant import bundled_fmu
from nwmr_cosim.scenario.scenario import builtin
from nwmr_cosim.sim import engine, runner

pytestmark = pytest.mark.skipif(trampoline.loop_function() is None, reason="no C compiler")


def _same(a, b):
    assert (a.status, a.fail_time, a.fail_reason, a.n_steps) == (b.status, b.fail_time, b.fail_reason, b.n_steps)
    assert np.array_equal(a.t, b.t)
    for part in ("outputs", "inputs", "reference", "errors", "diagnostics"):
        x, y = getattr(a, part), getattr(b, part)
        assert x.keys() == y.keys(), part
        for k in x:
            assert np.array_equal(x[k], y[k], equal_nan=True), (part, k)


@pytest.fixture(scope="module")
def user_master(tmp_path_factory):
    """A Master on a copy of the bundled plant at another path: the master's loop runs."""
    path = tmp_path_factory.mktemp("plant") / "user_plant.fmu"
    shutil.copy(bundled_fmu(2), path)
    m = runner.open_master(str(path), 2)
    yield m
    m.close()


def _scenarios():
    ok = builtin("offset").validate().with_duration(2.0)
    blow = builtin("offset").validate().with_duration(1.0)
    blow.plant["I0"] = 1e-6                      # the plant's doStep fails in the first step
    sat = builtin("disturbance").validate()
    sat.torque_limit = 0.5                       # the limit is active
    return {"ok": ok, "diverges": blow.validate(), "saturates": sat.validate()}


@pytest.mark.parametrize("name", ["ok", "diverges", "saturates"])
@pytest.mark.parametrize("ctrl", ["AFNTSMDC", "CKC"])
def test_the_c_loop_equals_the_python_loop(user_master, monkeypatch, name, ctrl):
    sc = _scenarios()[name]
    calls = []
    real = engine.LoopEngine._c_steps

    def spy(self, *a, **k):
        calls.append(1)
        return real(self, *a, **k)
    monkeypatch.setattr(engine.LoopEngine, "_c_steps", spy)
    fast = runner.run_master(user_master, sc, ctrl, "native")
    assert calls                                  # the C loop ran
    monkeypatch.setattr(trampoline, "loop_function", lambda: None)
    slow = runner.run_master(user_master, sc, ctrl, "native")
    assert len(calls) == 1                        # the Python loop ran
    _same(fast, slow)
    if name == "diverges":       # the plant FMU's doStep refuses the step: its message, both loops
        assert fast.status == "failed" and "fmi2DoStep returned error" in fast.fail_reason


def test_alternating_plants_keep_their_masters(tmp_path):
    """A caller alternating between the bundled plant and a user's FMU (nc.run with and without
    fmu=, bench_studies' door) gets the same Masters back: each FMU is loaded once, not at every
    call; a fifth FMU closes the least recently used one, and release_master closes them all."""
    runner.release_master()
    paths = []
    for i in range(runner.MASTERS_KEPT):
        paths.append(tmp_path / f"plant{i}.fmu")
        shutil.copy(bundled_fmu(2), paths[-1])
    try:
        loads = runner.process_stats()["loads"]
        bundled = runner.master_for(None, 2)
        user = runner.master_for(str(paths[0]), 2)
        for _ in range(3):
            assert runner.master_for(None, 2) is bundled
            assert runner.master_for(str(paths[0]), 2) is user
        assert runner.process_stats()["loads"] == loads + 2
        sc = builtin("offset").validate().with_duration(0.5)
        a = runner.run_one(user, sc, "CKC")
        runner.master_for(None, 2)
        _same(a, runner.run_one(runner.master_for(str(paths[0]), 2), sc, "CKC"))
        others = [runner.master_for(str(p), 2) for p in paths[1:]]   # bundled is now the oldest
        assert bundled.instance is None or bundled.instance.fmu is None     # closed
        assert runner.master_for(str(paths[0]), 2) is user
        assert runner.process_stats()["loads"] == loads + 1 + runner.MASTERS_KEPT
    finally:
        runner.release_master()
    assert all(m.instance.fmu is None for m in [user, *others])
