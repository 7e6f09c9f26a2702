"""Back-to-back (model in the loop vs software in the loop, issue 11 item 5): the native
controller FMUs generated from the Python controllers against the Python controllers.

For each of the four controllers and each of the paper's three experiments (20 s, 2000
samples):
- open loop: the inputs the Python controller saw in the closed-loop run (measured plant
  outputs + reference at every sample) and its outputs (torques and diagnostics) are recorded;
  the native FMU (FMI 2 and FMI 3) is fed the recorded inputs sample by sample through
  FMUController; its outputs equal the Python controller's at every sample to 1e-12 relative.
  Measured: bit-identical (worst relative difference 0.0, every sample, both FMI versions).
- closed loop: ``runner.run_one(..., backend="native")`` through the project's master gives
  the Python run's metrics to 1e-9 relative; measured: equal (the same torques, so the same
  plant trajectory, bit for bit).

Every FMU is built once per session into a private cache (NWMR_COSIM_CACHE).
"""

import os
import shutil

import numpy as np
import pytest

from nwmr_cosim.fmi import plant as fmi_plant
from nwmr_cosim.sim import native_controllers as native_backend
from nwmr_cosim.sim import runner
from nwmr_cosim.sim.scoring import run_metrics
from nwmr_cosim.scenario.scenario import run_gains
from nwmr_cosim.controllers import CONTROLLERS
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.paper.study import PAPER_EXPERIMENTS, paper_scenarios

REL = 1e-12          # open loop, per sample (measured: 0.0)
REL_METRICS = 1e-9   # closed-loop metrics (measured: 0.0)


@pytest.fixture(scope="module")
def native_cache(tmp_path_factory):
    """A cache for the native controller FMUs private to this run (the plant stays in the
    user's), shared by the xdist workers: the cache takes concurrent builds (each renamed into
    place whole) and is keyed by the sources (tests/shared_builds.py)."""
    from shared_builds import shared_root, tree_digest

    from nwmr_cosim.fmi.plant import bundled_fmu
    plant = {v: bundled_fmu(v) for v in (2, 3)}          # built where the suite builds it
    d = shared_root(tmp_path_factory) / f"native-cache-{tree_digest()}"
    mp = pytest.MonkeyPatch()
    mp.setattr(fmi_plant, "native_cache_dir", lambda: d / "native")
    native_backend._BUILT.clear()
    yield d, plant
    runner.release_master()        # later tests expect no cached Master holding the plant
    native_backend.release_all()
    native_backend._BUILT.clear()
    mp.undo()


class _Recorder:
    """Wraps a Python controller and records what it saw and what it returned."""

    def __init__(self, ctrl):
        self.ctrl, self.name, self.period = ctrl, ctrl.name, ctrl.period
        self.rows = []

    def reset(self):
        self.ctrl.reset()
        self.rows = []

    def step(self, t, x, y, phi, v, omega, ref):
        tau = self.ctrl.step(t, x, y, phi, v, omega, ref)
        self.rows.append(((t, x, y, phi, v, omega, ref), tuple(tau), self.ctrl.diagnostics()))
        return tau

    def diagnostics(self):
        return self.ctrl.diagnostics()


def _run_python(master, sc, name):
    """(RunResult, recorder) of the Python controller in the closed loop of scenario sc."""
    import nwmr_cosim.sim.runner as r
    ctrl, traj = r.make_run_objects(sc, name)
    rec = _Recorder(ctrl)
    orig = r.make_run_objects
    try:
        r.make_run_objects = lambda *a, **k: (rec, traj)
        res = r.run_one(master, sc, name)
    finally:
        r.make_run_objects = orig
    return res, rec


@pytest.fixture(scope="module")
def python_runs(native_cache):
    """{(experiment, controller): (RunResult, recorded rows)} on the FMI 2 plant."""
    m = runner.master_for(None, 2)
    out = {}
    with runner.MASTER_LOCK:
        for sc in paper_scenarios():
            for c in CONTROLLERS:
                res, rec = _run_python(m, sc, c)
                assert res.ok, (sc.name, c, res.fail_reason)
                out[sc.name, c] = (res, rec.rows)
    return out


def _worst_rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    scale = np.maximum(np.abs(b), 1e-300)
    d = np.abs(a - b) / scale
    d[(a == b) | (np.isnan(a) & np.isnan(b))] = 0.0
    return float(np.max(d))


def _replay(fc, rows):
    """The FMU's outputs (all of them) for the recorded inputs, sample by sample."""
    fc.reset()
    out = []
    for (t, x, y, phi, v, omega, ref), _, _ in rows:
        fc.step(t, x, y, phi, v, omega, ref)
        out.append(fc.outputs_now())
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("name", CONTROLLERS)
def test_native_fmu_fed_the_recorded_inputs_reproduces_python_outputs(name, fmi_version,
                                                                      python_runs):
    from nwmr_cosim.fmi.controller import FMUController
    worst = {}
    for exp in PAPER_EXPERIMENTS:
        sc = [s for s in paper_scenarios() if s.name == exp][0]
        path = native_backend.native_fmu(name, run_gains(sc, name), fmi_version)
        params = native_backend.fmu_parameters(name, run_gains(sc, name))
        _, rows = python_runs[exp, name]
        assert len(rows) == sc.n_steps == 2000
        for fast in (True, False):        # the trampoline and the three-call path
            with FMUController(path, parameters=params, fast=fast) as fc:
                names = fc.outputs[2:]
                assert sorted(names) == sorted(rows[0][2])
                want = np.array([list(tau) + [d[k] for k in names] for _, tau, d in rows])
                got = _replay(fc, rows)
            worst[exp, fast] = _worst_rel(got, want)
        # the torques really move (not a trivially equal constant)
        assert np.ptp(want[:, 0]) > 0.1 and np.ptp(want[:, 1]) > 0.1
    w = max(worst.values())
    assert w <= REL, f"{name} FMI {fmi_version}: worst relative difference {w:.3g} ({worst})"
    # measured when written: bit-identical on every sample of every experiment
    assert w == 0.0, f"{name} FMI {fmi_version}: not bit-identical, worst relative {w:.3g}"


@pytest.mark.parametrize("name", [n if n == "AFNTSMDC" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in CONTROLLERS])
def test_closed_loop_native_metrics_equal_python(name, python_runs):
    m = runner.master_for(None, 2)
    with runner.MASTER_LOCK:
        for sc in paper_scenarios():
            py, _ = python_runs[sc.name, name]
            nat = runner.run_one(m, sc, name, backend="native")
            assert nat.ok and nat.controller == name
            a, b = run_metrics(sc, name, nat), run_metrics(sc, name, py)
            worst = max(0.0 if a[k] == b[k] else abs(a[k] - b[k]) / max(abs(b[k]), 1e-300)
                        for k in b if b[k] is not None)
            assert all((a[k] is None) == (b[k] is None) for k in b)
            assert worst <= REL_METRICS, f"{sc.name} {name}: worst relative {worst:.3g}"
            # same torques, so the same plant trajectory: bit for bit
            for k in ("tau_R", "tau_L"):
                assert np.array_equal(nat.inputs[k], py.inputs[k]), (sc.name, name, k)
            for k in py.diagnostics:
                assert np.array_equal(nat.diagnostics[k], py.diagnostics[k], equal_nan=True)


@pytest.mark.slow
def test_closed_loop_fmi3_plant_and_controller(native_cache):
    """FMI 3 plant with FMI 3 controller FMUs (the backend follows the plant's version)."""
    sc = paper_scenarios()[0]
    m = runner.master_for(None, 3)
    try:
        with runner.MASTER_LOCK:
            for name in ("CKC", "AFNTSMDC"):
                py = runner.run_one(m, sc, name)
                nat = runner.run_one(m, sc, name, backend="native")
                assert native_backend.controller_for(sc, name, 3).fmi_version == 3
                assert py.ok and nat.ok
                assert run_metrics(sc, name, nat) == run_metrics(sc, name, py)
    finally:
        runner.release_master()


@pytest.mark.slow
def test_scenario_gains_are_fmu_parameters_not_a_rebuild(native_cache):
    """Non-default gains: the same FMU file (gains are parameters), the Python controller's
    result; a structural choice is a different FMU."""
    from nwmr_cosim.scenario.scenario import builtin
    sc = builtin("offset").validate()
    sc.gains = {"AFNTSMDC": {"rho": 0.7, "K1": [5.0, 4.0]}, "CKC": {"kP": 20.0}}
    base = builtin("offset").validate()
    m = runner.master_for(None, 2)
    with runner.MASTER_LOCK:
        for name in ("AFNTSMDC", "CKC"):
            assert native_backend.native_fmu(name, run_gains(sc, name)) == \
                native_backend.native_fmu(name, run_gains(base, name))
            py = runner.run_one(m, sc, name)
            nat = runner.run_one(m, sc, name, backend="native")
            plain = runner.run_one(m, base, name)
            assert np.array_equal(nat.inputs["tau_R"], py.inputs["tau_R"])
            assert not np.array_equal(plain.inputs["tau_R"], py.inputs["tau_R"])
    other = native_backend.native_fmu("CKC", {"pi_output": "force"})
    assert other != native_backend.native_fmu("CKC", {})


def test_untraceable_controller_is_one_line_user_error(native_cache, monkeypatch):
    from nwmr_cosim import controllers
    from nwmr_cosim.controllers import CKC
    from nwmr_cosim.scenario.scenario import builtin

    class Branchy(CKC):
        name = "BRANCHY"

        def step(self, t, x, y, phi, v, omega, ref):
            if x > ref.x:                   # a Python branch on a signal: cannot be traced
                x = ref.x
            return super().step(t, x, y, phi, v, omega, ref)

    monkeypatch.setitem(controllers._CLASSES, "BRANCHY", Branchy)
    sc = builtin("offset").validate()
    with pytest.raises(UserError) as ei:
        native_backend.controller_for(sc, "BRANCHY")
    msg = str(ei.value)
    assert "\n" not in msg and "BRANCHY" in msg and "cannot be traced" in msg


def test_unknown_backend_is_user_error():
    from nwmr_cosim.scenario.scenario import builtin
    with pytest.raises(UserError, match="allowed: python, native"):
        runner.make_run_objects(builtin("offset").validate(), "CKC", backend="numba")


def test_cache_build_is_atomic_and_reused(native_cache, tmp_path, monkeypatch):
    """A second resolve reuses the file (no rebuild); no temporary file is left behind."""
    # a cache of its own: the module's cache is shared with other workers, which may be
    # building into it (their temporaries) while this test looks
    d = tmp_path / "cache"
    monkeypatch.setattr(fmi_plant, "native_cache_dir", lambda: d / "native")
    native_backend._BUILT.clear()
    try:
        p1 = native_backend.native_fmu("CSMDC", {}, 2)
        mtime = p1.stat().st_mtime_ns
        native_backend._BUILT.clear()                       # a fresh process: finds the file
        p2 = native_backend.native_fmu("CSMDC", {}, 2)
    finally:
        native_backend._BUILT.clear()
    assert p1 == p2 and p2.stat().st_mtime_ns == mtime
    assert p1.parent == d / "native"
    assert not [f for f in p1.parent.iterdir() if f.name.startswith(".")]
    assert p1.stat().st_size > 0


@pytest.mark.slow
def test_cli_run_backend_native_writes_the_python_metrics(native_cache, tmp_path, capsys):
    import json
    from nwmr_cosim.cli import main
    out = {}
    for b in ("python", "native"):
        d = tmp_path / b
        assert main(["run", "offset", "-o", str(d), "--backend", b, "--no-plots"]) == 0
        out[b] = (json.loads((d / "metrics.json").read_text()),
                  json.loads((d / "metrics_extra.json").read_text())["fmu"]["controller_backend"],
                  (d / "report.md").read_text())
    assert out["native"][0] == out["python"][0]
    assert out["native"][1]["name"] == "native" and out["python"][1]["name"] == "python"
    assert set(out["native"][1]["fmus"]) == set(CONTROLLERS)
    assert "Controller backend: native" in out["native"][2]
    capsys.readouterr()
    assert main(["run", "offset", "-o", str(tmp_path / "x"), "--backend", "numba"]) == 2
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.slow
def test_sweep_resume_never_mixes_backends(native_cache, tmp_path):
    from nwmr_cosim.montecarlo.sweep import config_from_dict, run_sweep
    doc = {"base": "offset", "controllers": ["CKC"], "samples": 2, "seed": 1, "scenario":
           {"duration": 1.0},
           "distributions": [{"key": "plant.dm", "dist": "uniform", "low": 0.0, "high": 1.0,
                              "unit": "kg"}]}
    py = config_from_dict(doc, backend="python")
    nat = config_from_dict(doc, backend="native")
    assert nat.backend == "native" and py.token() != nat.token()
    unnamed = config_from_dict(doc)                      # run_sweep chooses (issue 29)
    assert not unnamed.backend_given and config_from_dict(doc, backend="python").backend_given
    a = run_sweep(py, tmp_path / "a", scheduler="sequential", progress=False, figures=False)
    b = run_sweep(nat, tmp_path / "b", scheduler="sequential", progress=False, figures=False)
    ra = (tmp_path / "a" / "results.csv").read_text().splitlines()
    rb = (tmp_path / "b" / "results.csv").read_text().splitlines()
    wall = ra[0].split(",").index("wall_time")
    strip = lambda rows: [[c for i, c in enumerate(r.split(",")) if i != wall] for r in rows]  # noqa: E731
    assert strip(ra) == strip(rb) and len(ra) == 3
    assert b.summary["run"]["backend"] == "native" and a.summary["run"]["backend"] == "python"
    with pytest.raises(UserError):
        run_sweep(nat, tmp_path / "a", scheduler="sequential", progress=False, resume=True,
                  figures=False)
    with pytest.raises(UserError, match="backend"):
        config_from_dict({**doc, "backend": "fast"})


def test_recorded_diagnostics_equal_the_per_step_dicts_also_on_a_failed_run(native_cache):
    """The trampoline's recorder (outputs copied in C, no Python per step) gives the columns of
    the diagnostics() dicts, also when the run stops early: a NaN measurement from t = 0.57 s
    fails the controller FMU's doStep (the native FMU refuses a non-finite input)."""
    import math
    from nwmr_cosim.fmi.controller import FMUController
    from nwmr_cosim.sim.master import Master
    from nwmr_cosim.laws.trajectories import make_trajectory

    class Poisoned(FMUController):
        def _fast_step(self, call, ctx):
            step = super()._fast_step(call, ctx)
            return lambda t, x, *a: step(t, math.nan if t >= 0.565 else x, *a)

        def step(self, t, x, *a):
            return super().step(t, math.nan if t >= 0.565 else x, *a)

        def recorded(self, rows):
            self.used_recorder = True
            return super().recorded(rows)

    sc = paper_scenarios()[0]
    gains = run_gains(sc, "AFNTSMDC")
    path = native_backend.native_fmu("AFNTSMDC", gains, 2)
    params = native_backend.fmu_parameters("AFNTSMDC", gains)
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    got = {}
    with Master() as m:
        for fast in (True, False):
            with Poisoned(path, parameters=params, fast=fast) as fc:
                fc.used_recorder = False
                res = m.run(fc, traj, 2.0, offset=sc.initial_offset)
                got[fast] = (res, fc.used_recorder)
    (a, used_a), (b, used_b) = got[True], got[False]
    assert used_a and not used_b            # the trampoline recorded; the slow path built dicts
    assert a.status == b.status == "failed" and a.fail_time == b.fail_time == 57 * 0.01   # t_57: the step that failed
    assert "DoStep" in a.fail_reason
    assert len(a.t) == len(b.t) == 57 and sorted(a.diagnostics) == sorted(b.diagnostics)
    assert len(a.diagnostics) == len(fc.outputs) - 2
    for k in b.diagnostics:
        assert np.array_equal(a.diagnostics[k], b.diagnostics[k], equal_nan=True), k
        assert np.isfinite(a.diagnostics[k]).all(), k
    assert np.ptp(a.diagnostics["s1"]) > 0.0


def test_reference_grid_must_match_the_run():
    """A ReferenceGrid is refused for another clock or another trajectory (never mixed)."""
    from nwmr_cosim.sim.master import Master, reference_grid
    from nwmr_cosim.controllers import make_controller
    from nwmr_cosim.laws.trajectories import make_trajectory
    circle = make_trajectory("circle")
    with Master() as m:
        ok = m.run(make_controller("CKC"), circle, 0.1, references=reference_grid(circle, 10, 0.01))
        plain = m.run(make_controller("CKC"), circle, 0.1)
        assert ok.ok and np.array_equal(ok.outputs["x"], plain.outputs["x"])
        with pytest.raises(UserError, match="this run needs 10 steps"):
            m.run(make_controller("CKC"), circle, 0.1, references=reference_grid(circle, 20, 0.01))
        other = make_trajectory("circle", radius=0.5)
        with pytest.raises(UserError, match="not from the run's trajectory"):
            m.run(make_controller("CKC"), other, 0.1, references=reference_grid(circle, 10, 0.01))


def test_run_inputs_are_shared_by_value_only():
    """runner samples a scenario's reference and disturbances once: the same values hit the
    memo, a different disturbance amplitude does not (never another scenario's samples)."""
    from nwmr_cosim.scenario.scenario import builtin, disturbance_signals
    from nwmr_cosim.laws.trajectories import make_trajectory
    a = builtin("disturbance").validate()
    b = builtin("disturbance").validate()
    c = builtin("disturbance").validate()
    c.disturbances[0].amplitude = 2.5
    traj = lambda sc: make_trajectory(sc.trajectory, **sc.trajectory_params)   # noqa: E731
    ra, da = runner._run_inputs(a, traj(a))
    rb, db = runner._run_inputs(b, traj(b))
    rc, dc = runner._run_inputs(c, traj(c))
    assert ra is rb and da is db
    t = c.step * np.arange(c.n_steps + 1)
    want = disturbance_signals(c.disturbances, t)
    assert np.array_equal(dc[0], want[0]) and np.array_equal(dc[1], want[1])
    assert not np.array_equal(dc[0], da[0])


def test_a_step_kept_from_before_close_or_reset_raises_instead_of_crashing(native_cache):
    """FMUController.step is a closure over the trampoline context's address: a step function
    kept from before close() (or reset()) must not call the freed instance through the freed
    context (it crashed the process: SIGSEGV); it raises FMUError, and the current step works.
    Run in a child process so a crash is a failed assertion, not a dead test session."""
    import subprocess
    import sys
    sc = paper_scenarios()[0]
    gains = run_gains(sc, "AFNTSMDC")
    path = native_backend.native_fmu("AFNTSMDC", gains, 2)
    params = native_backend.fmu_parameters("AFNTSMDC", gains)
    code = (
        "import gc, sys\n"
        "from nwmr_cosim.core.errors import FMUError\n"
        "from nwmr_cosim.fmi.controller import FMUController\n"
        "from nwmr_cosim.laws.trajectories import make_trajectory\n"
        "ref = make_trajectory('circle').sample(0.0)\n"
        f"fc = FMUController({str(path)!r}, parameters={params!r})\n"
        "fc.reset()\n"
        "kept = fc.step\n"
        "first = kept(0.0, 0, 0, 0, 0, 0, ref)\n"
        "fc.reset()\n"
        "try:\n"
        "    kept(0.0, 0, 0, 0, 0, 0, ref)\n"
        "    print('no error after reset')\n"
        "except FMUError as e:\n"
        "    print('reset:', 'kept from before' in str(e))\n"
        "print('current:', fc.step(0.0, 0, 0, 0, 0, 0, ref) == first)\n"
        "kept = fc.step\n"
        "fc.close()\n"
        "gc.collect()\n"
        "junk = [bytearray(200) for _ in range(20000)]\n"
        "try:\n"
        "    kept(0.01, 0, 0, 0, 0, 0, ref)\n"
        "    print('no error after close')\n"
        "except FMUError as e:\n"
        "    print('close:', 'kept from before' in str(e))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, (res.returncode, res.stderr[-2000:])
    assert res.stdout.split("\n")[:3] == ["reset: True", "current: True", "close: True"], \
        res.stdout


def test_a_loop_that_raises_does_not_leave_the_recorder_armed(native_cache):
    """LoopEngine.run arms FMUController's C recorder (start_recording); when the loop raises
    (here: a recorder too short for the clock) the recording is stopped, so later samples
    (another loop, the user's own steps) are not copied into a dead run's array."""
    from nwmr_cosim.fmi.controller import FMUController
    from nwmr_cosim.sim.engine import uniform_clock
    from nwmr_cosim.sim.master import Master
    from nwmr_cosim.laws.trajectories import make_trajectory
    sc = paper_scenarios()[0]
    gains = run_gains(sc, "AFNTSMDC")
    path = native_backend.native_fmu("AFNTSMDC", gains, 2)
    params = native_backend.fmu_parameters("AFNTSMDC", gains)
    refs = [make_trajectory("circle").sample(0.01 * n) for n in range(11)]
    times, steps = uniform_clock(10, 0.01)
    with Master() as m, FMUController(path, parameters=params) as fc:
        fc.reset()
        loop = m._loop
        with pytest.raises(ValueError, match="recorder: Y needs"):
            loop.run(fc, refs, np.zeros(11), np.zeros((5, loop.n_out)), np.zeros((11, 4)),
                     times, steps, record_diagnostics=True)
        assert fc._ctx is not None and fc._ctx.rec_left == 0 and not fc._ctx.rec
        assert fc.recorded(10) == {}


@pytest.mark.slow
@pytest.mark.parametrize("fast", [True, False])
def test_an_fmi3_controller_that_asks_to_terminate_stops_on_both_paths(native_cache, fast):
    """fmi3DoStep's terminateSimulation: the trampoline stops the sample (FMUError "requested
    termination"); the path without the trampoline must do the same, not go on with the
    outputs of a simulation that asked to end. The FMU's doStep is wrapped (a ctypes callback
    around the real one) to raise the flag at t = 0.02 s."""
    import ctypes
    from nwmr_cosim.core.errors import FMUError
    from nwmr_cosim.fmi.controller import FMUController
    from nwmr_cosim.laws.trajectories import make_trajectory
    sc = paper_scenarios()[0]
    gains = run_gains(sc, "AFNTSMDC")
    path = native_backend.native_fmu("AFNTSMDC", gains, 3)
    params = native_backend.fmu_parameters("AFNTSMDC", gains)
    B = ctypes.POINTER(ctypes.c_bool)
    proto = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                             ctypes.c_bool, B, B, B, ctypes.POINTER(ctypes.c_double))
    ref = make_trajectory("circle").sample(0.0)
    with FMUController(path, parameters=params, fast=fast) as fc:
        fc.reset()
        real = proto(ctypes.cast(fc.instance.raw_functions()["step"], ctypes.c_void_p).value)

        def do_step(comp, t, h, no_set, ev, term, early, last):
            st = real(comp, t, h, no_set, ev, term, early, last)
            if t >= 0.015:
                term[0] = True
            return st
        wrapped = proto(do_step)
        addr = ctypes.cast(wrapped, ctypes.c_void_p).value
        if fast:
            assert fc._ctx is not None
            fc._ctx.step = addr
        else:
            r = list(fc._raw)
            r[1] = lambda comp, t, h, ns, *fl: wrapped(comp, t, h, ns, *(
                ctypes.cast(f, B) for f in fl[:3]), ctypes.cast(fl[3], ctypes.POINTER(ctypes.c_double)))
            fc._raw = tuple(r)
        fc.step(0.0, 0, 0, 0, 0, 0, ref)
        fc.step(0.01, 0, 0, 0, 0, 0, ref)
        with pytest.raises(FMUError, match="requested termination at t = 0.02"):
            fc.step(0.02, 0, 0, 0, 0, 0, ref)


def test_a_plant_fmu_rewritten_at_the_same_path_is_loaded_again(tmp_path):
    """The Master cache is keyed by the file, not only its path: a user who rebuilds their
    plant FMU at the same path between two runs must get the new one."""
    user = tmp_path / "plant.fmu"
    shutil.copy(fmi_plant.bundled_fmu(2), user)
    first = runner.master_for(user, 2)
    assert runner.master_for(user, 2) is first          # unchanged file: the cached Master
    fresh = tmp_path / "plant.fmu.new"
    shutil.copy(fmi_plant.bundled_fmu(2), fresh)
    os.replace(fresh, user)                              # a new file at the same path
    second = runner.master_for(user, 2)
    assert second is not first
    runner.release_master()
