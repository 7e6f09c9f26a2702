"""Refusals at load (issue 28, items 7, 10, 17, 18): each bad input is one line, exit 2, before
anything runs; each test failed on the main of issue 28."""

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nwmr_cosim.core.errors import UserError, interval_text
from nwmr_cosim.montecarlo.config import config_from_dict
from nwmr_cosim.scenario.files import scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]


def _cli(*argv, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}      # this tree's code from any folder
    return subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", *argv], capture_output=True,
                          text=True, timeout=120, cwd=cwd or ROOT, env=env)


def _one_line_exit_2(r, *needles):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# -- item 7: two contract variables onto one FMU variable ---------------------------------------

@pytest.mark.parametrize("names,onto", [({"tau_R": "tau_L"}, "'tau_L'"),
                                        ({"tau_R": "x", "tau_L": "x"}, "'x'"),
                                        ({"x": "y"}, "'y'")])
def test_two_ports_onto_one_fmu_variable_are_refused_at_load(names, onto):
    # before: accepted, and the right wheel never got a torque (commanded 20.47, applied 0.0)
    with pytest.raises(UserError) as e:
        scenario_from_dict({"fmu": {"names": names}})
    msg = str(e.value)
    assert "fmu.names" in msg and onto in msg and "allowed: one contract variable" in msg, msg


def test_a_swap_of_two_names_is_accepted():
    sc = scenario_from_dict({"fmu": {"names": {"tau_R": "tau_L", "tau_L": "tau_R"}}})
    assert sc.fmu_names == {"tau_R": "tau_L", "tau_L": "tau_R"}


def test_the_master_refuses_a_shared_target_too():
    from nwmr_cosim.sim.master import Master
    with pytest.raises(UserError, match="tau_R and tau_L are all mapped onto the FMU variable "
                                        "'tau_L'"):
        Master(names={"tau_R": "tau_L"})


def test_run_with_a_shared_target_is_one_line(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('duration = 0.1\n[fmu]\nnames = {tau_R = "tau_L"}\n')
    _one_line_exit_2(_cli("run", str(f), "-o", str(tmp_path / "o"), "--no-plots"),
                     "fmu.names", "'tau_L'")
    assert not (tmp_path / "o").exists()


# -- item 10: deeply nested dotted keys ---------------------------------------------------------

@pytest.mark.parametrize("text", ["duration.k" + ".k" * 2000 + " = 1\n",          # repr
                                  "gains.CKC.k" + ".k" * 2000 + " = 1\n",
                                  "a = " + "[" * 40 + "]" * 40 + "\n"])
def test_run_of_deeply_nested_keys_is_one_line(tmp_path, text):
    # before: RecursionError while getting the repr (exit 1)
    f = tmp_path / "deep.toml"
    f.write_text(text)
    _one_line_exit_2(_cli("run", str(f), "-o", str(tmp_path / "o")), "deep.toml",
                     "allowed: at most 32 levels")


def test_sweep_of_deeply_nested_keys_is_one_line(tmp_path):
    # before: RecursionError in the sweep's deep merge (exit 1)
    f = tmp_path / "deep.toml"
    f.write_text('base = "offset"\nsamples = 1\nseed = 1\n[scenario]\n'
                 + "plant" + ".k" * 2000 + " = 1\n")
    _one_line_exit_2(_cli("sweep", str(f), "-o", str(tmp_path / "o")), "scenario.plant.k",
                     "allowed: at most 32 levels")


def test_a_python_dict_nested_too_deeply_or_containing_itself_is_refused():
    deep = leaf = {}
    for _ in range(5000):
        leaf["k"] = {}
        leaf = leaf["k"]
    with pytest.raises(UserError, match="at most 32 levels"):
        scenario_from_dict({"gains": deep})
    loop = {}
    loop["k"] = loop
    with pytest.raises(UserError, match="at most 32 levels"):
        config_from_dict({"base": "offset", "samples": 1, "seed": 1, "scenario": {"plant": loop}})


def test_depth_32_is_accepted():
    from nwmr_cosim.core.io import check_depth
    doc = leaf = {}
    for _ in range(31):
        leaf["k"] = {}
        leaf = leaf["k"]
    check_depth(doc)                      # 32 tables
    leaf["k"] = [1]
    with pytest.raises(UserError):
        check_depth(doc)



def _depth(node):
    """Reference for check_depth: the nesting of tables and arrays, by plain recursion."""
    if isinstance(node, dict):
        return 1 + max(map(_depth, node.values()), default=0)
    if isinstance(node, (list, tuple)):
        return 1 + max(map(_depth, node), default=0)
    return 0


_SCALARS = st.one_of(st.floats(allow_nan=True), st.integers(), st.booleans(), st.text(max_size=2))
_DOCS = st.recursive(_SCALARS, lambda kids: st.one_of(
    st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=2), kids, max_size=3)), max_leaves=40)


@settings(max_examples=100, deadline=None)
@given(doc=st.dictionaries(st.text(max_size=2), _DOCS, max_size=3), limit=st.integers(1, 6))
def test_check_depth_refuses_exactly_the_documents_deeper_than_its_limit(doc, limit):
    """Its shortcuts (scalars only, rows of scalars) against a plain recursive walk."""
    from nwmr_cosim.core.io import check_depth
    if _depth(doc) > limit:
        with pytest.raises(UserError, match=f"at most {limit} levels"):
            check_depth(doc, limit=limit)
    else:
        check_depth(doc, limit=limit)


_ITEMS = st.one_of(st.floats(allow_nan=True), st.integers(-2**1100, 2**1100), st.booleans(),
                   st.text(max_size=1), st.none())


@settings(max_examples=100, deadline=None)
@given(value=st.one_of(_ITEMS, st.lists(_ITEMS, max_size=4),
                       st.lists(st.one_of(_ITEMS, st.lists(_ITEMS, max_size=3)), max_size=4)))
def test_the_kind_checks_shortcut_for_floats_accepts_what_the_test_of_each_item_does(value):
    """A list of floats and rows of floats are accepted at C speed; anything else is tested
    item by item (bool, an int beyond a double, a string are refused): the same verdicts as
    the plain per-item rule."""
    from nwmr_cosim.scenario import rules

    def number(v):                       # int or float, not bool; an int must fit a double
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return False
        try:
            return isinstance(v, float) or math.isfinite(float(v))
        except OverflowError:
            return False

    def vector(v):
        return number(v) or (isinstance(v, list) and all(number(x) for x in v))

    vec, _ = rules._kind((0.0, 0.0))
    rows, _ = rules._kind(((0.0, 0.0),))
    assert vec(value) == vector(value)
    assert rows(value) == (isinstance(value, list) and all(vector(x) for x in value))


# -- item 17: messages --------------------------------------------------------------------------

def test_settling_from_nan_says_nan_is_not_allowed():
    # before: "metrics.settling_from = nan is out of range; allowed: [-inf, inf]"
    with pytest.raises(UserError) as e:
        scenario_from_dict({"metrics": {"settling_from": math.nan}})
    msg = str(e.value)
    assert "settling_from = nan is not allowed (NaN is not a number)" in msg, msg
    assert "inf" not in msg, msg


@pytest.mark.parametrize("doc,key", [({"plant": {"dm": math.nan}}, "plant.dm"),
                                     ({"duration": math.nan}, "duration"),
                                     ({"gains": {"AFNTSMDC": {"rho": math.nan}}}, "rho"),
                                     ({"initial_offset": {"x": math.nan}}, "x")])
def test_nan_is_named_everywhere(doc, key):
    with pytest.raises(UserError) as e:
        scenario_from_dict(doc)
    msg = str(e.value)
    assert key in msg and ("nan is not allowed" in msg or "NaN" in msg) and "[-inf, inf]" not in msg, msg


def test_an_infinite_value_is_not_offered_the_range_minus_inf_inf():
    with pytest.raises(UserError) as e:
        scenario_from_dict({"metrics": {"settling_from": math.inf}})
    assert "allowed: a finite number" in str(e.value) and "[-inf" not in str(e.value)
    assert interval_text(0.0, 100.0, lo_open=True) == "(0, 100]"
    assert interval_text(-math.inf, 5.0) == "a finite number <= 5"


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="no /dev/zero")
@pytest.mark.parametrize("argv,what,kind", [
    (["run", "/dev/zero"], "scenario file '/dev/zero'", "character device"),
    (["run", "offset", "--fmu", "/dev/zero"], "FMU '/dev/zero'", "character device"),
    (["export-controller", "ctl.py:C", "-o", "c.fmu"], "controller file 'ctl.py'", "FIFO")])
def test_a_device_or_fifo_is_named_so_not_missing(tmp_path, argv, what, kind):
    # before: "FMU '/dev/zero' does not exist", "controller file 'ctl.py' does not exist"
    os.mkfifo(tmp_path / "ctl.py")
    line = _one_line_exit_2(_cli(*argv, cwd=tmp_path), what, kind)
    assert "does not exist" not in line
