"""Fuzzing the arguments of every public Python function (issue 28, "Fuzzing in the suite").

Property: for any value of any argument, a public function returns, or raises exactly one
``nc.UserError`` whose message is one line; never another exception. Hostile values: None,
bools, huge and negative integers, NaN and infinities, complex numbers, strings with control
characters, bytes, lists, dicts, plain objects.

The expensive step after a function's checks (a run, a build, a study) is replaced by one that
raises ``Accepted``: the door let the value through, which is a result. So a valid value never
starts a study, and everything up to that step (scenario loading, path and option checks,
the plant FMU's load) runs for real.

The fast set draws a few examples per function; the slow set a fixed seed and a larger budget.
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

import nwmr_cosim as nc

SWEEP = str(Path(__file__).resolve().parents[1] / "examples" / "sweep.toml")


class Accepted(Exception):
    """The stubbed expensive step was reached: the arguments passed the door."""


def _accepted(*a, **k):
    raise Accepted


_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.integers(-3, 300),
    st.floats(allow_nan=True, allow_infinity=True), st.complex_numbers(max_magnitude=1e3),
    st.text(max_size=12), st.sampled_from(["", ".", "/", "..", "CKC", "circle", "offset", "native",
                                           "python", "exact", "\x00", "a\nb", "x.fmu", "x.toml"]),
    st.binary(max_size=6), st.just(object()))
HOSTILE = st.one_of(_leaf, st.lists(_leaf, max_size=4), st.tuples(_leaf, _leaf),
                    st.dictionaries(st.text(max_size=6), _leaf, max_size=3))


def _tf():
    import control as ct
    return ct.tf([1.0], [1.0, 1.0])


def _scenario_field(field, v):
    return nc.Scenario(**{field: v}).validate()


def _grid_field(field, v):
    return nc.ClaimsGrid(**{field: v}).validate()


# public name -> {parameter: call(value)}; the other arguments are valid and cheap
TARGETS = {
    "builtin": {"name": lambda v: nc.builtin(v)},
    "load_scenario": {"spec": lambda v: nc.load_scenario(v)},
    "save_scenario": {"sc": lambda v: nc.save_scenario(v, "a.toml"),
                      "path": lambda v: nc.save_scenario(nc.builtin("offset"), v)},
    "Scenario": {f: (lambda v, f=f: _scenario_field(f, v)) for f in (
        "name", "duration", "step", "trajectory", "trajectory_params", "initial_offset", "plant",
        "disturbances", "controllers", "gains", "window", "settling_from", "settling_band",
        "rms_over", "torque_limit", "fmu_path", "fmu_names", "description")},
    "make_controller": {"name": lambda v: nc.make_controller(v),
                        "rho": lambda v: nc.make_controller("AFNTSMDC", rho=v),
                        "period": lambda v: nc.make_controller("CKC", period=v),
                        "alpha": lambda v: nc.make_controller("AFNTSMDC", alpha=v)},
    "make_trajectory": {"name": lambda v: nc.make_trajectory(v),
                        "radius": lambda v: nc.make_trajectory("circle", radius=v),
                        "waypoints": lambda v: nc.make_trajectory("spline", waypoints=v)},
    "run": {"scenario": lambda v: nc.run(v, ["CKC"]),
            "controllers": lambda v: nc.run("offset", v),
            "duration": lambda v: nc.run("offset", ["CKC"], duration=v),
            "fmi_version": lambda v: nc.run("offset", ["CKC"], fmi_version=v),
            "fmu": lambda v: nc.run("offset", ["CKC"], fmu=v),
            "backend": lambda v: nc.run("offset", ["CKC"], backend=v)},
    "write_paper": {p: (lambda v, p=p: nc.write_paper(**{"output": "p", p: v})) for p in (
        "output", "duration", "fmi_version", "fmu", "workers", "settling_band", "plots",
        "backend")},
    "write_run": {p: (lambda v, p=p: nc.write_run(**{"scenario": "offset", "output": "r", p: v}))
                  for p in ("scenario", "output", "duration", "workers", "settling_band")},
    "bundled_fmu": {"fmi_version": lambda v: nc.bundled_fmu(v)},
    "build_fmus": {"outdir": lambda v: nc.build_fmus(v)},
    "export_controller": {"name": lambda v: nc.export_controller(v, "a.fmu"),
                          "output": lambda v: nc.export_controller("CKC", v),
                          "backend": lambda v: nc.export_controller("CKC", "a.fmu", backend=v),
                          "fmi_version": lambda v: nc.export_controller("CKC", "a.fmu", fmi_version=v)},
    "export_reference": {"name": lambda v: nc.export_reference(v, "a.fmu"),
                         "radius": lambda v: nc.export_reference("circle", "a.fmu", radius=v),
                         "fmi_version": lambda v: nc.export_reference("circle", "a.fmu", fmi_version=v)},
    "export_disturbance": {"disturbances": lambda v: nc.export_disturbance(v, "d.fmu"),
                           "output": lambda v: nc.export_disturbance([], v)},
    "validate_fmu": {"path": lambda v: nc.validate_fmu(v)},
    "export_ssp": {"scenario": lambda v: nc.export_ssp(v, "a.ssp"),
                   "output": lambda v: nc.export_ssp("offset", v),
                   "controller": lambda v: nc.export_ssp("offset", "a.ssp", controller=v),
                   "fmi_version": lambda v: nc.export_ssp("offset", "a.ssp", fmi_version=v)},
    "export_container": {p: (lambda v, p=p: nc.export_container(**{"output": "c.fmu", p: v}))
                         for p in ("scenario", "output", "controller", "fmi_version", "backend",
                                   "container", "coupling")},
    "cross_check": {p: (lambda v, p=p: nc.cross_check(**{"output": "xc", p: v}))
                    for p in ("output", "experiment", "controller", "fmi_versions", "platforms",
                              "duration")},
    "FMUController": {"path": lambda v: nc.FMUController(v)},
    "analyze": {p: (lambda v, p=p: nc.analyze(**{p: v})) for p in (
        "actuator_lag", "sweep_factors", "sweep_refine", "validate", "fmu")},
    "write_analysis": {"output": lambda v: nc.write_analysis(v)},
    "inner_loop": {p: (lambda v, p=p: nc.inner_loop(**{p: v})) for p in (
        "channel", "closed", "sampled", "case", "trim", "computation_delay", "actuator_lag")},
    "cascade_loop": {p: (lambda v, p=p: nc.cascade_loop(**{p: v})) for p in (
        "controller", "sampled", "case", "computation_delay")},
    "loop_margins": {"L": lambda v: nc.loop_margins(v),
                     "epsw": lambda v: nc.loop_margins(_tf(), epsw=v)},
    "sweep": {p: (lambda v, p=p: nc.sweep(**{"config": SWEEP, "output": "s", p: v})) for p in (
        "config", "output", "samples", "workers", "scheduler", "resume", "connect_timeout",
        "backend", "tls")},
    "run_sweep": {p: (lambda v, p=p: nc.run_sweep(**{"cfg": _cfg(), "outdir": "s", "scheduler":
                                                       "sequential", p: v}))
                  for p in ("cfg", "outdir", "workers", "resume", "progress", "stop_after",
                            "summary", "figures", "connect_timeout", "tls")},
    "load_sweep_config": {"path": lambda v: nc.load_sweep_config(v),
                          "samples": lambda v: nc.load_sweep_config(SWEEP, samples=v),
                          "backend": lambda v: nc.load_sweep_config(SWEEP, backend=v)},
    "claims_map": {p: (lambda v, p=p: nc.claims_map(**{"output": "c", p: v})) for p in (
        "output", "periods", "varrho", "sensing", "workers", "scheduler", "resume",
        "connect_timeout", "tls", "backend", "bands")},
    "ClaimsGrid": {f: (lambda v, f=f: _grid_field(f, v)) for f in (
        "periods", "varrho", "sensing", "encoder_cpr", "duration", "fmu", "fmi_version",
        "backend", "bands")},
}

NOT_CALLED = {"__version__", "BUILTINS", "CONTROLLERS", "UserError", "UserTypeError",
              "FMUError", "EnvironmentFailure", "Results", "RunResult", "AnalysisResult"}

_CFG = []


def _cfg():
    if not _CFG:
        _CFG.append(nc.load_sweep_config(SWEEP, samples=1))
    return _CFG[0]


@pytest.fixture(scope="module")
def stubbed(tmp_path_factory):
    """The expensive steps raise Accepted; the calls run in a scratch directory (relative
    output paths land there)."""
    import nwmr_cosim.analysis.linear as linear
    import nwmr_cosim.analysis.linearize as linearize
    import nwmr_cosim.analysis.pipeline as pipeline
    import nwmr_cosim.claims.map as cmap
    import nwmr_cosim.export.container as container
    import nwmr_cosim.export.fmus as fmus
    import nwmr_cosim.export.ssp as ssp
    import nwmr_cosim.fmi.plant as plant
    import nwmr_cosim.montecarlo.execute as execute
    import nwmr_cosim.montecarlo.sweep as msweep
    import nwmr_cosim.paper.study as study
    import nwmr_cosim.sim.cross_check as xcheck
    import nwmr_cosim.sim.runner as runner
    mp = pytest.MonkeyPatch()
    for mod, name in [(runner, "run_one"), (runner, "run_controller"), (study, "_run_into"),
                      (plant, "build_all"), (fmus.native_fmus, "controller_fmu"),
                      (fmus.native_fmus, "reference_fmu"), (fmus.native_fmus, "disturbance_fmu"),
                      (fmus.pythonfmu, "build"), (ssp, "loop_fmus"),
                      (container, "export_closed_loop"), (container, "export_fmpy_container"),
                      (linearize, "PlantME"), (pipeline, "analyze"), (linear, "plant_models"),
                      (msweep, "run_sweep"), (execute, "_run_sweep"), (cmap, "run_claims"),
                      (xcheck, "project_signals")]:
        mp.setattr(mod, name, _accepted)
    d = tmp_path_factory.mktemp("fuzz")
    mp.chdir(d)
    yield d
    mp.undo()


def _check(call, value):
    try:
        call(value)
    except Accepted:
        return
    except nc.UserError as exc:
        msg = str(exc)
        assert msg.strip() and len(msg.splitlines()) == 1, repr(msg)


_TARGET_LIST = sorted(TARGETS)


def _fuzz(name, budget):
    params = sorted(TARGETS[name])

    @settings(max_examples=budget, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
    @given(st.sampled_from(params), HOSTILE)
    def run(param, value):
        with contextlib.suppress(Accepted):
            _check(TARGETS[name][param], value)
    return run


@pytest.mark.parametrize("name", _TARGET_LIST)
def test_fuzz_public_arguments_fast(name, stubbed):
    seed(27)(_fuzz(name, 12))()


@pytest.mark.slow
@pytest.mark.parametrize("name", _TARGET_LIST)
def test_fuzz_public_arguments_slow(name, stubbed):
    seed(2728)(_fuzz(name, 40 * len(TARGETS[name]) + 60))()


def test_every_public_callable_is_fuzzed():
    missing = [n for n in nc.__all__ if n not in NOT_CALLED and n not in TARGETS]
    assert not missing, f"public names without fuzz targets: {missing}"
    assert set(TARGETS) <= set(nc.__all__)


def test_the_stubs_do_not_hide_a_refusal(stubbed):
    """A bad value is still refused with the stubs in place, and a valid one is Accepted."""
    with pytest.raises(nc.UserError):
        TARGETS["sweep"]["workers"]("2")
    with pytest.raises(Accepted):
        TARGETS["sweep"]["workers"](2)
    with pytest.raises(Accepted):
        TARGETS["run"]["duration"](0.5)
    with pytest.raises(nc.UserError):
        TARGETS["run"]["duration"](math.nan)
