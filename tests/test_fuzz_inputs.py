"""Property-based tests of the input doors (issue 28, "Fuzzing in the suite"): any scenario (a
TOML text or a dict), any sweep config and any claims options give a result or exactly one
UserError of one line (the CLI: exit 2 and one line), never another exception.

A fixed seed (derandomize) and a budget: FAST examples per property in the fast set, SLOW in
the slow set. The Python functions' own arguments are fuzzed in tests/test_fuzz_arguments.py
(if present)."""

import contextlib
import io
import math
import tempfile
from pathlib import Path
from unittest import mock

import pytest
import tomli_w
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from nwmr_cosim.core.errors import UserError
from nwmr_cosim.montecarlo.config import SweepConfig, config_from_dict, load_config
from nwmr_cosim.scenario.scenario import Scenario
from nwmr_cosim.scenario.files import load_scenario, scenario_from_dict

FAST, SLOW = 25, 400


def _budget(n):
    return settings(max_examples=n, derandomize=True, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))


# -- values of every kind, hostile ones often ----------------------------------------------------
NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.integers(-2**70, 2**70), st.sampled_from([0, -1, 1e300, -1e300, 10**400,
                                                                 5e-324, math.nan, math.inf]))
TEXT = st.one_of(st.text(max_size=12), st.sampled_from(["", "circle", "spline", "CKC", "both",
                                                        "F_d", "a\nb", "\x00", "nan", "1.5"]))
SCALAR = st.one_of(NUMBERS, TEXT, st.booleans())
VALUE = st.recursive(SCALAR, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                     st.dictionaries(TEXT, inner, max_size=3)),
                     max_leaves=8)


def _table(keys, value=VALUE):
    """A table of some of `keys` (and now and then an unknown one)."""
    return st.dictionaries(st.one_of(st.sampled_from(keys), TEXT), value, max_size=len(keys) + 1)


PLANT = ["m0", "I0", "r", "b", "dm", "dI", "c_v", "c_c", "w_c", "n_substeps", "x0"]
TRAJ = st.fixed_dictionaries({"name": st.one_of(st.sampled_from(["circle", "line", "figure_eight",
                                                                 "spline"]), TEXT)},
                             optional={"params": _table(["radius", "omega", "x0", "y0", "phi0",
                                                         "speed", "size", "times", "min_speed",
                                                         "waypoints"])})
GAINS = st.dictionaries(st.one_of(st.sampled_from(["CKC", "RSMKC", "CSMDC", "AFNTSMDC"]), TEXT),
                        _table(["ke1", "rho", "varrho", "kP", "kI", "period", "alpha", "pi_output"]),
                        max_size=2)
DIST = _table(["kind", "channel", "amplitude", "t_start", "t_end", "frequency"])
SCENARIO = st.fixed_dictionaries({}, optional={
    "name": TEXT, "description": TEXT, "duration": NUMBERS, "step": NUMBERS,
    "controllers": st.one_of(st.lists(st.sampled_from(["CKC", "RSMKC", "CSMDC", "AFNTSMDC"]),
                                      max_size=4), VALUE),
    "trajectory": st.one_of(TRAJ, VALUE), "plant": st.one_of(_table(PLANT, NUMBERS), VALUE),
    "initial_offset": _table(["x", "y", "phi"], NUMBERS), "gains": st.one_of(GAINS, VALUE),
    "disturbances": st.one_of(st.lists(DIST, max_size=2), VALUE),
    "sensor": _table(["noise_pos", "noise_phi", "noise_v", "noise_omega", "encoder_cpr",
                      "delay_steps", "seed"]),
    "actuator": _table(["torque_limit"]),
    "metrics": _table(["window", "settling_from", "settling_band", "rms_over"]),
    "fmu": _table(["path", "names"])})


def _one_line_user_error(exc):
    assert isinstance(exc, UserError), f"{type(exc).__name__}: {exc}"
    msg = str(exc)
    assert msg and "\n" not in msg and "\r" not in msg, repr(msg)
    assert "Traceback" not in msg


def _check(call, kind):
    try:
        out = call()
    except UserError as exc:
        _one_line_user_error(exc)
        return None
    # any other exception escapes and fails the property
    assert isinstance(out, kind), type(out)
    return out


def _toml(doc):
    try:
        return tomli_w.dumps(doc)
    except (TypeError, ValueError):      # not TOML (an empty key is fine; None is not)
        return None


def _as_file(text, name="f.toml"):
    d = tempfile.mkdtemp(prefix="nwmr-fuzz-")
    p = Path(d) / name
    p.write_text(text, encoding="utf-8", errors="surrogatepass")
    return p


# -- the scenario loader ------------------------------------------------------------------------

def _scenario_dict(doc):
    _check(lambda: scenario_from_dict(doc), Scenario)


def _scenario_toml(doc):
    text = _toml(doc)
    if text is not None:
        _check(lambda: load_scenario(_as_file(text)), Scenario)


def _scenario_text(text):
    _check(lambda: load_scenario(_as_file(text)), Scenario)


@_budget(FAST)
@given(doc=SCENARIO)
@example(doc={"sensor": {"a\nb": 1}})             # found by the slow set: two lines
@example(doc={"initial_offset": {"a\u2028b": 0.0}})
@example(doc={"duration": {"k": {"k": {"k": {}}}}})
def test_any_scenario_dict_is_a_scenario_or_one_user_error(doc):
    _scenario_dict(doc)


@_budget(FAST)
@given(doc=SCENARIO)
def test_any_scenario_toml_is_a_scenario_or_one_user_error(doc):
    _scenario_toml(doc)


@_budget(FAST)
@given(text=st.one_of(st.text(max_size=200),
                      st.builds(lambda a, b: a + b, st.sampled_from(
                          ["duration = ", "[trajectory]\nname = ", "plant.dm = ", "a.b.c = [",
                           "[[disturbances]]\namplitude = ", "x = 1\nx = 2\n"]),
                          st.text(max_size=40))))
def test_any_scenario_text_is_a_scenario_or_one_user_error(text):
    _scenario_text(text)


@pytest.mark.exhaustive
@pytest.mark.slow
@_budget(SLOW)
@given(doc=SCENARIO)
def test_any_scenario_dict_slow(doc):
    _scenario_dict(doc)
    _scenario_toml(doc)


@pytest.mark.slow
@_budget(SLOW)
@given(text=st.text(max_size=400))
def test_any_scenario_text_slow(text):
    _scenario_text(text)


# -- the sweep loader ---------------------------------------------------------------------------

KEYS = st.one_of(st.sampled_from(["plant.dm", "plant.I0", "initial_offset.x", "duration",
                                  "disturbances[0].amplitude", "disturbances.0.channel",
                                  "sensor.noise_pos", "gains.AFNTSMDC.rho", "trajectory.params.x0",
                                  "name", "plant", "gains.CKC", "a..b", "x[99]", "plant.k.k.k"]),
                 TEXT)
DISTRIBUTION = st.fixed_dictionaries(
    {"key": st.one_of(KEYS, VALUE)},
    optional={"dist": st.one_of(st.sampled_from(["uniform", "normal", "truncnormal", "choice"]),
                                VALUE),
              "unit": st.one_of(st.sampled_from(["kg", "m", "cm", "rad", "deg", "s", "1", "N"]),
                                VALUE),
              "low": NUMBERS, "high": NUMBERS, "mean": NUMBERS, "std": NUMBERS,
              "values": st.one_of(st.lists(SCALAR, max_size=4), VALUE),
              "weights": st.one_of(st.lists(NUMBERS, max_size=4), VALUE)})
SWEEP = st.fixed_dictionaries({}, optional={
    "base": st.one_of(st.sampled_from(["offset", "load", "disturbance", "nope.toml"]), VALUE),
    "scenario": st.one_of(SCENARIO, VALUE),
    "samples": st.one_of(st.integers(-3, 10**9), VALUE), "seed": st.one_of(NUMBERS, VALUE),
    "controllers": st.one_of(st.lists(st.sampled_from(["CKC", "AFNTSMDC", "X"]), max_size=3),
                             VALUE),
    "distributions": st.one_of(st.lists(DISTRIBUTION, max_size=3), VALUE),
    "fmu": VALUE, "fmi_version": st.one_of(st.sampled_from([2, 3]), VALUE),
    "summary": st.one_of(_table(["metrics"]), VALUE),
    "backend": st.one_of(st.sampled_from(["python", "native"]), VALUE)})


def _sweep_dict(doc):
    _check(lambda: config_from_dict(doc), SweepConfig)


def _sweep_toml(doc):
    text = _toml(doc)
    if text is not None:
        _check(lambda: load_config(_as_file(text)), SweepConfig)


@_budget(FAST)
@given(doc=SWEEP)
def test_any_sweep_config_is_a_config_or_one_user_error(doc):
    _sweep_dict(doc)
    _sweep_toml(doc)


@pytest.mark.exhaustive
@pytest.mark.slow
@_budget(SLOW)
@given(doc=SWEEP)
def test_any_sweep_config_slow(doc):
    _sweep_dict(doc)
    _sweep_toml(doc)


# -- the claims options -------------------------------------------------------------------------

LISTS = st.one_of(st.none(), st.lists(NUMBERS, max_size=4), VALUE)
CLAIMS = st.fixed_dictionaries({}, optional={
    "periods": LISTS, "varrho": LISTS, "bands": LISTS,
    "sensing": st.one_of(st.none(), st.lists(st.sampled_from(["exact", "encoder", "x"]),
                                             max_size=3), VALUE),
    "workers": st.one_of(st.none(), st.integers(-5, 300), VALUE),
    "connect_timeout": st.one_of(st.none(), NUMBERS, VALUE),
    "backend": st.one_of(st.none(), st.sampled_from(["python", "native"]), VALUE),
    "resume": st.one_of(st.booleans(), VALUE)})


def _claims_options(kw):
    # the grid is validated and the map is not run (run_claims is where it would start)
    from nwmr_cosim.claims import map as claims_map_module
    from nwmr_cosim.claims.grid import ClaimsGrid

    def validated(grid, outdir, **_):
        return grid.validate()
    with tempfile.TemporaryDirectory() as d, \
            mock.patch.object(claims_map_module, "run_claims", validated):
        _check(lambda: claims_map_module.claims_map(output=str(Path(d) / "c"), **kw), ClaimsGrid)


OPTION_WORDS = st.one_of(st.sampled_from(["--periods", "--varrho", "--bands", "--sensing",
                                          "--workers", "--connect-timeout", "--backend",
                                          "--resume", "-o", "0.01", "0.005", "nan", "inf", "-1",
                                          "1e999", "exact", "encoder", "native", "x", "", "--"]),
                         st.text(max_size=8))


def _claims_cli(words):
    from nwmr_cosim import cli
    from nwmr_cosim.claims import map as claims_map_module

    def validated(grid, outdir, **_):
        grid.validate()
        raise SystemExit(0)              # valid: stop before any run

    err = io.StringIO()
    with tempfile.TemporaryDirectory() as d, \
            mock.patch.object(claims_map_module, "run_claims", validated), \
            contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main(["claims", "-o", str(Path(d) / "c"), *words])
        except SystemExit as exc:
            rc = exc.code
    lines = err.getvalue().strip().splitlines()
    if rc != 0:
        assert rc == 2 and len(lines) == 1 and "Traceback" not in err.getvalue(), (rc, err.getvalue())


@_budget(FAST)
@given(kw=CLAIMS)
def test_any_claims_options_are_a_grid_or_one_user_error(kw):
    _claims_options(kw)


@_budget(FAST)
@given(words=st.lists(OPTION_WORDS, max_size=6))
@example(words=["\r"])                              # found by the slow set: two lines
@example(words=["--periods", "nan"])
def test_any_claims_command_line_is_exit_2_and_one_line_or_valid(words):
    _claims_cli(words)


@pytest.mark.exhaustive
@pytest.mark.slow
@_budget(SLOW)
@given(kw=CLAIMS, words=st.lists(OPTION_WORDS, max_size=8))
def test_any_claims_options_slow(kw, words):
    _claims_options(kw)
    _claims_cli(words)
