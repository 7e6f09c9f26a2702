"""Every bad argument of every public function raises one nc.UserError line in Python's names.

Issue 27, item 3: ``nc.UserError`` is a ``ValueError`` (``nc.UserTypeError``, for a value of the
wrong type, is also a ``TypeError``, as python-control's ``ControlArgument``); the message is one
line naming the parameter as the Python caller wrote it (``duration``, not ``--duration``); empty
lists, NaN and out-of-range values are refused. The table below has at least three bad arguments
for every public callable, and ``test_every_public_callable_has_rows`` fails when a name of
``nc.__all__`` has none (add its rows when you add a name).

Issue 27, item 2: the public functions leave their arguments unchanged, two controllers with one
name are refused, a single controller name is accepted.
"""

from __future__ import annotations

import copy
import math
import re
import signal

import numpy as np
import pytest

import nwmr_cosim as nc
from nwmr_cosim.core.errors import UserTypeError

SWEEP = "examples/sweep.toml"

# Names of nc.__all__ that are not functions taking user arguments.
NOT_CALLED = {
    "__version__", "BUILTINS", "CONTROLLERS",                    # data
    "UserError", "UserTypeError", "FMUError", "EnvironmentFailure",   # exception types
    "Results", "RunResult",       # made by nc.run, not by the user
    "AnalysisResult",             # made by nc.analyze
}


class _Ctrl:
    """A user controller whose step returns `out` (and whose period may be bad)."""

    def __init__(self, out=(0.0, 0.0), period=0.01, name="Mine"):
        self.out, self.period, self.name = out, period, name

    def reset(self):
        pass

    def step(self, t, x, y, phi, v, omega, ref):
        return self.out


def _sc(**kw):
    sc = nc.builtin("offset")
    for k, v in kw.items():
        setattr(sc, k, v)
    return sc


# (public name, case id, call(tmp), a word the message must hold, wrong type?)
# "wrong type" rows must raise UserTypeError (a TypeError too); the others any UserError.
T, V = True, False
CASES = [
    ("builtin", "none", lambda d: nc.builtin(None), "name", T),
    ("builtin", "int", lambda d: nc.builtin(3), "name", T),
    ("builtin", "unknown", lambda d: nc.builtin("nope"), "nope", V),
    ("load_scenario", "none", lambda d: nc.load_scenario(None), "spec", T),
    ("load_scenario", "missing", lambda d: nc.load_scenario(str(d / "no.toml")), "no.toml", V),
    ("load_scenario", "not toml", lambda d: nc.load_scenario("/etc/passwd"), "passwd", V),
    ("load_scenario", "int", lambda d: nc.load_scenario(3), "spec", T),
    ("save_scenario", "none", lambda d: nc.save_scenario(None, d / "a.toml"), "sc", T),
    ("save_scenario", "str", lambda d: nc.save_scenario("offset", d / "a.toml"), "sc", T),
    ("save_scenario", "path none", lambda d: nc.save_scenario(nc.builtin("offset"), None), "path", T),
    ("save_scenario", "path dir", lambda d: nc.save_scenario(nc.builtin("offset"), d), "path", V),
    ("save_scenario", "bad scenario", lambda d: nc.save_scenario(_sc(step="x"), d / "a.toml"),
     "step", V),
    ("Scenario", "step str", lambda d: nc.Scenario(step="abc").validate(), "step", T),
    ("Scenario", "torque_limit bool", lambda d: nc.Scenario(torque_limit=True).validate(),
     "torque_limit", T),
    ("Scenario", "plant str", lambda d: nc.Scenario(plant={"m0": "4"}).validate(), "plant.m0", T),
    ("Scenario", "plant int float", lambda d: nc.Scenario(plant={"n_substeps": 2.5}).validate(),
     "plant.n_substeps", T),
    ("Scenario", "sensor seed float",
     lambda d: nc.Scenario(sensor=nc.Scenario().sensor.__class__(seed=1.5)).validate(), "seed", T),
    ("Scenario", "duration nan", lambda d: nc.Scenario(duration=math.nan).validate(), "duration", V),
    ("Scenario", "duration str", lambda d: nc.Scenario(duration="20").validate(), "duration", T),
    ("Scenario", "controllers empty", lambda d: nc.Scenario(controllers=[]).validate(),
     "controllers", V),
    ("Scenario", "settling_band list", lambda d: nc.Scenario(settling_band=[1]).validate(),
     "settling_band", T),
    ("make_controller", "none", lambda d: nc.make_controller(None), "name", T),
    ("make_controller", "unknown", lambda d: nc.make_controller("PID"), "PID", V),
    ("make_controller", "rho", lambda d: nc.make_controller("AFNTSMDC", rho=5.0), "rho", V),
    ("make_controller", "period str", lambda d: nc.make_controller("CKC", period="abc"),
     "period", T),
    ("make_controller", "gain numeric str", lambda d: nc.make_controller("AFNTSMDC", rho="0.7"),
     "rho", T),
    ("make_controller", "gain bool", lambda d: nc.make_controller("CKC", m0=True), "m0", T),
    ("make_controller", "vector gain str", lambda d: nc.make_controller("AFNTSMDC", alpha="77"),
     "alpha", T),
    ("make_controller", "vector gain holds str",
     lambda d: nc.make_controller("AFNTSMDC", alpha=(7.0, "7")), "alpha", T),
    ("make_controller", "vector gain length", lambda d: nc.make_controller("AFNTSMDC", alpha=(7.0,) * 3),
     "alpha", V),
    ("make_controller", "period nan", lambda d: nc.make_controller("CKC", period=math.nan),
     "period", V),
    ("make_trajectory", "none", lambda d: nc.make_trajectory(None), "name", T),
    ("make_trajectory", "unknown", lambda d: nc.make_trajectory("square"), "square", V),
    ("make_trajectory", "radius", lambda d: nc.make_trajectory("circle", radius=-1.0), "radius", V),
    ("make_trajectory", "radius nan", lambda d: nc.make_trajectory("circle", radius=math.nan),
     "radius", V),
    ("run", "scenario none", lambda d: nc.run(None), "scenario", T),
    ("run", "controllers empty", lambda d: nc.run("offset", controllers=[]), "controllers", V),
    ("run", "controllers unknown", lambda d: nc.run("offset", controllers="PID"), "PID", V),
    ("run", "controllers int", lambda d: nc.run("offset", controllers=[3]), "controllers", T),
    ("run", "duration negative", lambda d: nc.run("offset", ["CKC"], duration=-1), "duration", V),
    ("run", "duration nan", lambda d: nc.run("offset", ["CKC"], duration=math.nan), "duration", V),
    ("run", "duration str", lambda d: nc.run("offset", ["CKC"], duration="1"), "duration", T),
    ("run", "fmi_version", lambda d: nc.run("offset", ["CKC"], fmi_version=4), "fmi_version", V),
    ("run", "fmi_version str", lambda d: nc.run("offset", ["CKC"], fmi_version="2"),
     "fmi_version", T),
    ("run", "fmu int", lambda d: nc.run("offset", ["CKC"], fmu=3), "fmu", T),
    ("run", "fmu missing", lambda d: nc.run("offset", ["CKC"], fmu=str(d / "x.fmu")), "x.fmu", V),
    ("run", "backend", lambda d: nc.run("offset", ["CKC"], backend="c"), "backend", V),
    ("run", "duplicate names", lambda d: nc.run("offset", ["CKC", _Ctrl(name="CKC")], duration=0.1),
     "CKC", V),
    ("run", "duplicate objects", lambda d: nc.run("offset", [_Ctrl(), _Ctrl()], duration=0.1),
     "Mine", V),
    ("run", "object without step", lambda d: nc.run("offset", [object()]), "controllers", T),
    ("run", "period str", lambda d: nc.run("offset", [_Ctrl(period="abc")]), "period", V),
    ("run", "period nan", lambda d: nc.run("offset", [_Ctrl(period=math.nan)]), "period", V),
    ("run", "step None", lambda d: nc.run("offset", [_Ctrl(None)], duration=0.1), "step", T),
    ("run", "step 3 values", lambda d: nc.run("offset", [_Ctrl((1.0, 2.0, 3.0))], duration=0.1),
     "step", V),
    ("run", "step str", lambda d: nc.run("offset", [_Ctrl("ab")], duration=0.1), "step", T),
    ("run", "step complex", lambda d: nc.run("offset", [_Ctrl((1j, 0.0))], duration=0.1), "step", T),
    ("run", "step nested", lambda d: nc.run("offset", [_Ctrl(([1.0], 0.0))], duration=0.1),
     "step", T),
    ("write_paper", "output none", lambda d: nc.write_paper(None), "output", T),
    ("write_paper", "duration", lambda d: nc.write_paper(d / "p", duration=-1), "duration", V),
    ("write_paper", "workers str", lambda d: nc.write_paper(d / "p", workers="2"), "workers", T),
    ("write_paper", "workers 0", lambda d: nc.write_paper(d / "p", workers=0), "workers", V),
    ("write_paper", "settling_band", lambda d: nc.write_paper(d / "p", settling_band=[1]),
     "settling_band", V),
    ("write_paper", "backend", lambda d: nc.write_paper(d / "p", backend="c"), "backend", V),
    ("write_paper", "fmi_version", lambda d: nc.write_paper(d / "p", fmi_version=5), "fmi_version", V),
    ("write_paper", "plots", lambda d: nc.write_paper(d / "p", plots="no"), "plots", T),
    ("write_run", "scenario none", lambda d: nc.write_run(None, d / "r"), "scenario", T),
    ("write_run", "output none", lambda d: nc.write_run("offset", None), "output", T),
    ("write_run", "duration nan", lambda d: nc.write_run("offset", d / "r", duration=math.nan),
     "duration", V),
    ("write_run", "settling_band nan",
     lambda d: nc.write_run("offset", d / "r", settling_band=[math.nan, 1, 1]), "settling_band", V),
    ("write_run", "workers", lambda d: nc.write_run("offset", d / "r", workers=-1), "workers", V),
    ("bundled_fmu", "4", lambda d: nc.bundled_fmu(4), "fmi_version", V),
    ("bundled_fmu", "str", lambda d: nc.bundled_fmu("2"), "fmi_version", T),
    ("bundled_fmu", "none", lambda d: nc.bundled_fmu(None), "fmi_version", T),
    ("build_fmus", "none", lambda d: nc.build_fmus(None), "outdir", T),
    ("build_fmus", "int", lambda d: nc.build_fmus(3), "outdir", T),
    ("build_fmus", "a file", lambda d: nc.build_fmus(_file(d)), "outdir", V),
    ("export_controller", "none", lambda d: nc.export_controller(None), "name", T),
    ("export_controller", "int", lambda d: nc.export_controller(3), "name", T),
    ("export_controller", "object", lambda d: nc.export_controller(object()), "name", T),
    ("export_controller", "unknown", lambda d: nc.export_controller("PID", d / "a.fmu"), "PID", V),
    ("export_controller", "backend", lambda d: nc.export_controller("CKC", d / "a.fmu", backend="c"),
     "backend", V),
    ("export_controller", "fmi_version",
     lambda d: nc.export_controller("CKC", d / "a.fmu", fmi_version=4), "fmi_version", V),
    ("export_controller", "output int", lambda d: nc.export_controller("CKC", 3), "output", T),
    ("export_reference", "none", lambda d: nc.export_reference(None), "name", T),
    ("export_reference", "unknown", lambda d: nc.export_reference("square", d / "a.fmu"), "square", V),
    ("export_reference", "radius",
     lambda d: nc.export_reference("circle", d / "a.fmu", radius=-1.0), "radius", V),
    ("export_reference", "fmi_version",
     lambda d: nc.export_reference("circle", d / "a.fmu", fmi_version="3"), "fmi_version", T),
    ("export_disturbance", "str", lambda d: nc.export_disturbance("x"), "disturbances", T),
    ("export_disturbance", "none", lambda d: nc.export_disturbance(None), "disturbances", T),
    ("export_disturbance", "list of int", lambda d: nc.export_disturbance([3]), "disturbances", T),
    ("export_disturbance", "backend", lambda d: nc.export_disturbance([], d / "a.fmu", backend="c"),
     "backend", V),
    ("validate_fmu", "passwd", lambda d: nc.validate_fmu("/etc/passwd"), "passwd", V),
    ("validate_fmu", "none", lambda d: nc.validate_fmu(None), "path", T),
    ("validate_fmu", "missing", lambda d: nc.validate_fmu(str(d / "x.fmu")), "x.fmu", V),
    ("validate_fmu", "not a zip", lambda d: nc.validate_fmu(_file(d, "x.fmu")), "x.fmu", V),
    ("export_ssp", "scenario none", lambda d: nc.export_ssp(None, d / "a.ssp"), "scenario", T),
    ("export_ssp", "controller", lambda d: nc.export_ssp("offset", d / "a.ssp", controller="PID"),
     "PID", V),
    ("export_ssp", "backend", lambda d: nc.export_ssp("offset", d / "a.ssp", backend="c"),
     "backend", V),
    ("export_ssp", "fmi_version", lambda d: nc.export_ssp("offset", d / "a.ssp", fmi_version=4),
     "fmi_version", V),
    ("cross_check", "output", lambda d: nc.cross_check(None), "output", T),
    ("cross_check", "controller", lambda d: nc.cross_check(d / "xc", controller="PID"), "PID", V),
    ("cross_check", "fmi_versions", lambda d: nc.cross_check(d / "xc", fmi_versions=[4]), "fmi_versions", V),
    ("cross_check", "duration", lambda d: nc.cross_check(d / "xc", duration=30.0), "duration", V),
    ("cross_check", "experiment", lambda d: nc.cross_check(d / "xc", experiment="nope"), "nope", V),
    ("export_container", "controller",
     lambda d: nc.export_container("offset", d / "a.fmu", controller="PID"), "PID", V),
    ("export_container", "container",
     lambda d: nc.export_container("offset", d / "a.fmu", container="zip"), "container", V),
    ("export_container", "coupling",
     lambda d: nc.export_container("offset", d / "a.fmu", coupling="gs"), "coupling", V),
    ("export_container", "fmi_version",
     lambda d: nc.export_container("offset", d / "a.fmu", fmi_version=None), "fmi_version", T),
    ("FMUController", "none", lambda d: nc.FMUController(None), "path", T),
    ("FMUController", "passwd", lambda d: nc.FMUController("/etc/passwd"), "passwd", V),
    ("FMUController", "missing", lambda d: nc.FMUController(str(d / "x.fmu")), "x.fmu", V),
    ("FMUController", "parameters",
     lambda d: nc.FMUController(nc.bundled_fmu(2), parameters="x"), "parameters", T),
    ("analyze", "actuator_lag negative", lambda d: nc.analyze(actuator_lag=-1.0), "actuator_lag", V),
    ("analyze", "actuator_lag nan", lambda d: nc.analyze(actuator_lag=math.nan), "actuator_lag", V),
    ("analyze", "actuator_lag str", lambda d: nc.analyze(actuator_lag="x"), "actuator_lag", T),
    ("analyze", "sweep_factors empty", lambda d: nc.analyze(sweep_factors=[]), "sweep_factors", V),
    ("analyze", "sweep_refine", lambda d: nc.analyze(sweep_refine=-1), "sweep_refine", V),
    ("analyze", "fmu int", lambda d: nc.analyze(fmu=3), "fmu", T),
    ("inner_loop", "channel", lambda d: nc.inner_loop(channel="x"), "channel", V),
    ("inner_loop", "channel int", lambda d: nc.inner_loop(channel=1), "channel", T),
    ("inner_loop", "closed str", lambda d: nc.inner_loop(closed="yes"), "closed", T),
    ("inner_loop", "actuator_lag nan", lambda d: nc.inner_loop(actuator_lag=math.nan),
     "actuator_lag", V),
    ("inner_loop", "actuator_lag str", lambda d: nc.inner_loop(actuator_lag="0.1"), "actuator_lag", T),
    ("inner_loop", "case int", lambda d: nc.inner_loop(case=3), "case", T),
    ("inner_loop", "trim", lambda d: nc.inner_loop(trim="square"), "trim", V),
    ("inner_loop", "fmu int", lambda d: nc.inner_loop(fmu=3), "fmu", T),
    ("cascade_loop", "controller", lambda d: nc.cascade_loop(controller="PID"), "PID", V),
    ("cascade_loop", "controller none", lambda d: nc.cascade_loop(controller=None), "controller", T),
    ("cascade_loop", "sampled int", lambda d: nc.cascade_loop(sampled=1), "sampled", T),
    ("cascade_loop", "computation_delay str",
     lambda d: nc.cascade_loop(computation_delay="no"), "computation_delay", T),
    ("cascade_loop", "case", lambda d: nc.cascade_loop(case="heavy"), "case", V),
    ("cascade_loop", "fmu empty", lambda d: nc.cascade_loop(fmu=""), "fmu", V),
    ("loop_margins", "none", lambda d: nc.loop_margins(None), "L", T),
    ("loop_margins", "int", lambda d: nc.loop_margins(3), "L", T),
    ("loop_margins", "mimo", lambda d: nc.loop_margins(_mimo()), "L", V),
    ("loop_margins", "epsw", lambda d: nc.loop_margins(_tf(), epsw=-1.0), "epsw", V),
    ("loop_margins", "epsw nan", lambda d: nc.loop_margins(_tf(), epsw=math.nan), "epsw", V),
    ("loop_margins", "epsw str", lambda d: nc.loop_margins(_tf(), epsw="0.1"), "epsw", T),
    ("write_analysis", "none", lambda d: nc.write_analysis(None), "output", T),
    ("write_analysis", "int", lambda d: nc.write_analysis(3), "output", T),
    ("write_analysis", "a file", lambda d: nc.write_analysis(_file(d)), "output", V),
    ("sweep", "config none", lambda d: nc.sweep(None, d / "s"), "config", T),
    ("sweep", "workers str", lambda d: nc.sweep(SWEEP, d / "s", workers="2"), "workers", T),
    ("sweep", "samples str", lambda d: nc.sweep(SWEEP, d / "s", samples="3"), "samples", T),
    ("sweep", "samples 0", lambda d: nc.sweep(SWEEP, d / "s", samples=0), "samples", V),
    ("sweep", "scheduler int", lambda d: nc.sweep(SWEEP, d / "s", scheduler=123), "scheduler", T),
    ("sweep", "output none", lambda d: nc.sweep(SWEEP, None), "output", T),
    ("sweep", "tls str", lambda d: nc.sweep(SWEEP, d / "s", tls="x"), "tls", T),
    ("sweep", "connect_timeout nan", lambda d: nc.sweep(SWEEP, d / "s", connect_timeout=math.nan),
     "connect_timeout", V),
    ("sweep", "backend", lambda d: nc.sweep(SWEEP, d / "s", backend="c"), "backend", V),
    ("sweep", "resume str", lambda d: nc.sweep(SWEEP, d / "s", resume="no"), "resume", T),
    ("run_sweep", "cfg none", lambda d: nc.run_sweep(None, d / "s"), "cfg", T),
    ("run_sweep", "cfg path", lambda d: nc.run_sweep(SWEEP, d / "s"), "cfg", T),
    ("run_sweep", "outdir none", lambda d: nc.run_sweep(_cfg(), None), "outdir", T),
    ("run_sweep", "workers str", lambda d: nc.run_sweep(_cfg(), d / "s", workers="2"), "workers", T),
    ("run_sweep", "stop_after", lambda d: nc.run_sweep(_cfg(), d / "s", stop_after=-1), "stop_after", V),
    ("run_sweep", "connect_timeout", lambda d: nc.run_sweep(_cfg(), d / "s", connect_timeout=0),
     "connect_timeout", V),
    ("load_sweep_config", "none", lambda d: nc.load_sweep_config(None), "path", T),
    ("load_sweep_config", "missing", lambda d: nc.load_sweep_config(str(d / "x.toml")), "x.toml", V),
    ("load_sweep_config", "samples str", lambda d: nc.load_sweep_config(SWEEP, samples="3"),
     "samples", T),
    ("load_sweep_config", "backend", lambda d: nc.load_sweep_config(SWEEP, backend="c"), "backend", V),
    ("claims_map", "periods empty", lambda d: nc.claims_map(d / "c", periods=[]), "periods", V),
    ("claims_map", "periods str", lambda d: nc.claims_map(d / "c", periods="x"), "periods", T),
    ("claims_map", "periods nan", lambda d: nc.claims_map(d / "c", periods=[math.nan]), "periods", V),
    ("claims_map", "varrho", lambda d: nc.claims_map(d / "c", varrho=[-1.0]), "varrho", V),
    ("claims_map", "sensing", lambda d: nc.claims_map(d / "c", sensing=["gps"]), "sensing", V),
    ("claims_map", "bands empty", lambda d: nc.claims_map(d / "c", bands=[]), "bands", V),
    ("claims_map", "workers str", lambda d: nc.claims_map(d / "c", workers="2"), "workers", T),
    ("claims_map", "output none", lambda d: nc.claims_map(None), "output", T),
    ("claims_map", "backend", lambda d: nc.claims_map(d / "c", backend="c"), "backend", V),
    ("ClaimsGrid", "periods empty", lambda d: nc.ClaimsGrid(periods=()).validate(), "periods", V),
    ("ClaimsGrid", "encoder_cpr", lambda d: nc.ClaimsGrid(encoder_cpr=0).validate(), "encoder_cpr", V),
    ("ClaimsGrid", "duration nan", lambda d: nc.ClaimsGrid(duration=math.nan).validate(),
     "duration", V),
    ("ClaimsGrid", "fmi_version", lambda d: nc.ClaimsGrid(fmi_version=4).validate(), "fmi_version", V),
]


def _file(d, name="a-file"):
    p = d / name
    p.write_text("not what was asked for\n")
    return p


def _tf():
    import control as ct
    return ct.tf([1.0], [1.0, 1.0])


def _mimo():
    import control as ct
    return ct.ss(-np.eye(2), np.eye(2), np.eye(2), 0)


def _cfg():
    return nc.load_sweep_config(SWEEP, samples=1)


@pytest.fixture
def bounded():
    """A case that is accepted by mistake must not run a whole study: 60 s and it fails."""
    def alarm(signum, frame):
        raise TimeoutError("the bad argument was accepted (the call ran for 60 s)")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(60)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.mark.parametrize("name, case, call, word, wrong_type", CASES,
                         ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_bad_argument_is_one_user_error_line(name, case, call, word, wrong_type, tmp_path,
                                             bounded, capsys):
    with pytest.raises(nc.UserError) as info:
        call(tmp_path)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1 and msg.strip(), msg
    assert word in msg, msg
    # Python's parameter names, never the command line's flags
    assert not re.search(r"(^|[\s(])--[a-z]", msg), msg
    assert isinstance(info.value, ValueError)
    if wrong_type:
        assert isinstance(info.value, UserTypeError) and isinstance(info.value, TypeError), \
            f"{type(info.value).__name__}: {msg}"
    assert not list(tmp_path.glob("*/*")), "a refused call wrote into its output folder"


def test_every_public_callable_has_rows():
    """At least three bad arguments for every public name that takes arguments."""
    rows = {}
    for c in CASES:
        rows[c[0]] = rows.get(c[0], 0) + 1
    missing = {n: rows.get(n, 0) for n in nc.__all__
               if n not in NOT_CALLED and rows.get(n, 0) < 3}
    assert not missing, f"public names with fewer than three bad-argument rows: {missing}"
    assert set(rows) <= set(nc.__all__), set(rows) - set(nc.__all__)


def test_cli_keeps_its_flag_names(capsys):
    from nwmr_cosim.cli import main
    assert main(["sweep", SWEEP, "--samples", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--samples" in err[0], err
    assert main(["claims", "--connect-timeout", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--connect-timeout" in err[0], err


# ---- item 2: nothing changed behind the caller's back, nothing lost --------------------------

def test_run_leaves_the_scenario_and_the_list_unchanged():
    sc = nc.builtin("offset")
    sc.duration = 20                     # an int, as a user types it (validate makes floats)
    before = copy.deepcopy(sc)
    wanted = ["CKC"]
    res = nc.run(sc, controllers=wanted, duration=0.1)
    assert list(res) == ["CKC"]
    assert sc == before and type(sc.duration) is int
    assert wanted == ["CKC"]


def test_a_single_controller_name_is_accepted():
    res = nc.run("offset", controllers="CKC", duration=0.1)
    assert list(res) == ["CKC"] and res["CKC"].ok


def test_two_controllers_with_one_name_lose_no_run():
    with pytest.raises(nc.UserError, match="names 'CKC' twice; allowed: distinct names"):
        nc.run("offset", controllers=["CKC", "CKC"], duration=0.1)
    # distinct names run both
    res = nc.run("offset", controllers=["CKC", _Ctrl(name="Mine")], duration=0.1)
    assert list(res) == ["CKC", "Mine"]


def test_named_controllers_are_checked_with_the_scenarios_gains():
    """nc.run checks only the controllers' part again once it names its own (issue 29): a gain
    of a controller the scenario does not run is refused when nc.run runs it, and a bad other
    argument is still named before a bad controller name, as when the whole scenario was
    validated twice."""
    sc = nc.builtin("offset")
    sc.controllers = ["CKC"]
    sc.gains["RSMKC"] = {"kr1": -1.0}           # out of range; not checked while RSMKC is not run
    assert nc.run(sc, duration=0.1)["CKC"].ok
    with pytest.raises(nc.UserError, match="kr1"):
        nc.run(sc, controllers=["RSMKC"], duration=0.1)
    with pytest.raises(nc.UserError, match="backend"):
        nc.run("offset", controllers=["PID"], backend="c")
    with pytest.raises(nc.UserError, match="controller 'PID' is unknown"):
        nc.run("offset", controllers=["CKC", "PID"], duration=0.1)


def test_exports_and_writers_leave_their_arguments_unchanged(tmp_path):
    sc = nc.builtin("offset")
    sc.controllers = ["CKC"]
    before = copy.deepcopy(sc)
    nc.save_scenario(sc, tmp_path / "a.toml")
    assert sc == before
    loaded = nc.load_scenario(sc)
    assert loaded == sc and loaded is not sc
    loaded.duration = 1.0
    assert sc == before
    dist = [nc.builtin("disturbance").disturbances[0]]
    dist_before = copy.deepcopy(dist)
    with pytest.raises(nc.UserError):
        nc.export_disturbance(dist, tmp_path / "d.fmu", backend="c")
    assert dist == dist_before
    periods = [0.01, 0.01]
    with pytest.raises(nc.UserError):
        nc.claims_map(tmp_path / "c", periods=periods, workers=-1)
    assert periods == [0.01, 0.01]
