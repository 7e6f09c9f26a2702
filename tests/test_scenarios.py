"""Scenarios: built-ins, TOML round trip, disturbances, bad input."""

import math
import tomllib

import numpy as np
import pytest

from nwmr_cosim.core.errors import UserError
from nwmr_cosim.scenario.scenario import (
    BUILTINS,
    Disturbance,
    SensorSpec,
    builtin,
    disturbance_signals,
    scenario_to_dict,
)
from nwmr_cosim.scenario.files import load_scenario, save_scenario, scenario_from_dict, scenario_to_toml

FULL = """
name = "custom"
description = "everything set"
duration = 5.0
step = 0.01
controllers = ["AFNTSMDC", "CKC"]

[trajectory]
name = "circle"
params = { radius = 0.8, omega = 0.5 }

[initial_offset]
x = 0.05
y = -0.02
phi = 0.1

[plant]
dm = 1.0
dI = 0.005
c_v = 0.01
n_substeps = 4

[[disturbances]]
kind = "halfsine"
channel = "both"
amplitude = 6.0
t_start = 2.0
t_end = 2.5
frequency = 1.0

[[disturbances]]
kind = "step"
channel = "T_d"
amplitude = -0.5
t_start = 3.0

[[disturbances]]
kind = "constant"
channel = "F_d"
amplitude = 0.2

[sensor]
seed = 7
noise_pos = 0.001
encoder_cpr = 4096
delay_steps = 1

[actuator]
torque_limit = 5.0

[gains.AFNTSMDC]
rho = 0.7

[metrics]
window = [1.0, 5.0]
settling_from = 2.0
settling_band = { x_e = 0.01 }
"""


def test_builtins_are_the_paper_experiments():
    off, load, dist = (builtin(n).validate() for n in ("offset", "load", "disturbance"))
    assert off.trajectory_params == {"radius": 0.60, "omega": 0.70}
    assert off.initial_offset == (-0.10, -0.10, 0.0) and off.duration == 20.0 and off.window is None
    assert load.plant == {"dm": 3.6, "dI": 0.01}
    assert dist.window == (11.0, 18.0) and dist.settling_reference() == 12.0
    assert dist.disturbances == [Disturbance("halfsine", "both", 6.0, 12.0, 12.5, 1.0)]
    assert set(BUILTINS) == {"offset", "load", "disturbance"}


@pytest.mark.parametrize("name", ["offset", "load", "disturbance"])
def test_builtin_round_trips_through_toml(name):
    sc = builtin(name).validate()
    text = scenario_to_toml(sc)
    back = scenario_from_dict(tomllib.loads(text))
    assert back == sc
    assert scenario_to_toml(back) == text


def test_full_scenario_round_trips(tmp_path):
    p = tmp_path / "full.toml"
    p.write_text(FULL)
    sc = load_scenario(str(p))
    assert sc.disturbances[1].t_end == math.inf and sc.disturbances[2].t_start == 0.0
    assert sc.sensor == SensorSpec(seed=7, noise_pos=0.001, encoder_cpr=4096, delay_steps=1)
    assert sc.plant["n_substeps"] == 4 and isinstance(sc.plant["n_substeps"], int)
    q = tmp_path / "again.toml"
    save_scenario(sc, q)
    sc2 = load_scenario(str(q))
    assert sc2 == sc
    assert scenario_to_dict(sc2) == scenario_to_dict(sc)
    assert q.read_text() == scenario_to_toml(sc)


def test_disturbance_signals():
    t = 0.01 * np.arange(2001)
    F, T = disturbance_signals(builtin("disturbance").disturbances, t)
    assert np.array_equal(F, T)
    on = (t >= 12.0 - 1e-9) & (t <= 12.5 + 1e-9)
    assert on.sum() == 51 and np.all(F[~on] == 0.0)
    assert F[1225] == pytest.approx(6.0)               # 6 |sin(2 pi 12.25)|
    assert F[1210] == pytest.approx(6 * abs(math.sin(2 * math.pi * 12.1)))
    F2, T2 = disturbance_signals([Disturbance("step", "T_d", 2.0, 1.0, math.inf)], t)
    assert np.all(F2 == 0) and T2[99] == 0 and np.all(T2[100:] == 2.0)


def _bad(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(UserError) as ei:
        load_scenario(str(p))
    return str(ei.value)


def test_bad_scenarios_give_one_line_messages(tmp_path):
    m = _bad(tmp_path, 'name = "x"\nduration = [1,\n')
    assert "malformed TOML at line 2" in m and "bad.toml" in m
    m = _bad(tmp_path, 'name = "x"\nduration = = 3\n')
    assert "malformed TOML at line 2, column 12" in m
    assert "unknown key" in _bad(tmp_path, "durattion = 3.0\n")
    m = _bad(tmp_path, "duration = -1.0\n")
    assert "duration = -1.0 is out of range" in m
    m = _bad(tmp_path, 'controllers = ["PID"]\n')
    assert "'PID' is unknown" in m and "AFNTSMDC" in m
    m = _bad(tmp_path, '[trajectory]\nname = "square"\n')
    assert "square" in m and "circle" in m
    m = _bad(tmp_path, "[plant]\ndm = -3.0\n")
    assert "plant.dm = -3.0 is out of range" in m
    assert "plant.mass is unknown" in _bad(tmp_path, "[plant]\nmass = 3.0\n")
    assert "initial posture" in _bad(tmp_path, "[plant]\nx0 = 3.0\n")
    assert "delay_steps" in _bad(tmp_path, "[sensor]\ndelay_steps = 2\n")
    assert "window" in _bad(tmp_path, "[metrics]\nwindow = [5.0, 1.0]\n")
    assert "rho" in _bad(tmp_path, "[gains.AFNTSMDC]\nrho = 5.0\n")
    for m in (_bad(tmp_path, "[sensor]\nnoise_pos = -1.0\n"),):
        assert "\n" not in m


@pytest.mark.parametrize("text", [
    "plant = 3\n", "gains = 3\n", "[gains]\nCKC = 3\n", "trajectory = 3\n",
    "[trajectory]\nparams = 3\n", "initial_offset = 3\n", "sensor = 3\n", "actuator = 3\n",
    "metrics = 3\n", "[metrics]\nsettling_band = 3\n", "fmu = 3\n", "[fmu]\nnames = 3\n",
    "disturbances = 3\n", "disturbances = [3]\n", 'controllers = "CKC"\n'])
def test_a_value_where_a_table_belongs_is_a_one_line_error(tmp_path, text):
    m = _bad(tmp_path, text)          # UserError, not a TypeError from deep inside
    assert "bad.toml" in m and "\n" not in m
    with pytest.raises(UserError, match="unknown; allowed: offset, load, disturbance"):
        load_scenario("nosuch")
    with pytest.raises(UserError, match="does not exist"):
        load_scenario(str(tmp_path / "missing.toml"))


def test_examples_load_and_round_trip():
    import pathlib
    files = sorted((pathlib.Path(__file__).parent.parent / "examples").glob("*.toml"))
    scen = [f for f in files if not f.name.startswith("sweep")]
    assert scen
    for f in scen:
        sc = load_scenario(str(f))
        assert scenario_from_dict(tomllib.loads(scenario_to_toml(sc))) == sc


def test_example_of_the_paper_gets_the_paper_values():
    import pathlib
    from nwmr_cosim.scenario.scenario import paper_values_apply
    f = pathlib.Path(__file__).parent.parent / "examples" / "paper_offset.toml"
    assert paper_values_apply(load_scenario(str(f)))
    # a shortened run is not the paper's experiment (its window shrinks with it) ...
    assert not paper_values_apply(load_scenario(str(f)).with_duration(5.0))
    # ... while a longer disturbance run keeps Table 4's 11-18 s window
    from nwmr_cosim.scenario.scenario import builtin
    assert paper_values_apply(builtin("disturbance").validate().with_duration(25.0))
    assert not paper_values_apply(builtin("disturbance").validate().with_duration(15.0))
    from nwmr_cosim.scenario.scenario import Scenario
    assert not paper_values_apply(Scenario(name="offset", plant={"dm": 1.0}).validate())



def test_a_settling_band_alone_leaves_every_experiment_comparable_with_the_paper():
    """paper_values_apply's docstring: the settling bands may differ (they change a settling
    time, not the run). It held for disturbance only: offset and load have no other metrics
    entry, and the emptied table differed from the built-in's none."""
    import dataclasses
    from nwmr_cosim.scenario.scenario import builtin, paper_values_apply
    for name in ("offset", "load", "disturbance"):
        sc = builtin(name).validate()
        banded = dataclasses.replace(sc, settling_band={"x_e": 0.05}).validate()
        assert paper_values_apply(banded), name
        # the plant changed as well: not the paper's experiment any more
        assert not paper_values_apply(dataclasses.replace(banded, plant={**sc.plant, "dm": 1.0}).validate()), name


# ---- issue 12: names, kinds of parameters, one duration rule, metrics window ---------------

def test_name_limit_leaves_room_for_every_result_file(tmp_path):
    """The longest allowed name gives result files (with the temporary suffix) that the file
    system accepts; one byte more is refused at load with the limit in the message."""
    import os
    from nwmr_cosim.core.io import atomic_write_text
    from nwmr_cosim.scenario.rules import NAME_FILE_SUFFIXES, check_name
    from nwmr_cosim.scenario.scenario import Scenario
    if os.pathconf(tmp_path, "PC_NAME_MAX") != 255:
        pytest.skip("file system with NAME_MAX != 255")
    longest = "n" * 223
    assert check_name(longest) == longest
    Scenario(name=longest).validate(check_names=False)
    for suffix in NAME_FILE_SUFFIXES:
        atomic_write_text(tmp_path / (longest + suffix), "x")     # a real write, not arithmetic
    with pytest.raises(UserError, match="is 224 bytes long; allowed: 1 to 223 bytes"):
        check_name(longest + "n")
    with pytest.raises(UserError, match="224 bytes"):          # multi-byte characters count as bytes
        check_name("\u00e4" * 112)
    m = _bad(tmp_path, f'name = "{"x" * 229}"\n')
    assert "229 bytes long" in m and "223" in m and "\n" not in m


@pytest.mark.parametrize("name", ["", "a\\u0000b", "a/b", "a\\\\b", "a b", "a\\tb", ".hidden", "..",
                                  "a:b", "a*b", 'a\\"b', "a\\u0007b"])
def test_names_that_cannot_be_file_names_are_refused(tmp_path, name):
    # name is TOML source text: "\\u0000" is the escape of a NUL, "\\t" of a tab
    m = _bad(tmp_path, f'name = "{name}"\n')
    assert "name = " in m and "allowed: 1 to 223 bytes" in m and "\n" not in m


def test_good_names_pass():
    from nwmr_cosim.scenario.scenario import check_name
    for name in ("offset", "run-2.b", "Versuch_\u00e4", "x" * 223):
        assert check_name(name) == name
    with pytest.raises(UserError, match="is not a string"):
        check_name(3)


@pytest.mark.parametrize("text, needle", [
    ('[trajectory]\nparams = { radius = "0.6" }\n', "trajectory.params.radius = '0.6' is not a number"),
    ("[trajectory]\nparams = { radius = true }\n", "trajectory.params.radius = True is not a number"),
    ("[trajectory]\nparams = { omega = [0.7] }\n", "trajectory.params.omega = [0.7] is not a number"),
    ('[trajectory]\nname = "spline"\nparams = { waypoints = "abc" }\n', "trajectory.params.waypoints"),
    ('[trajectory]\nname = "spline"\nparams = { times = [0, true] }\n', "trajectory.params.times"),
    ('[gains.CKC]\nke1 = "1.7"\n', "gains.CKC.ke1 = '1.7' is not a number"),
    ("[gains.CKC]\nke1 = true\n", "gains.CKC.ke1 = True is not a number"),
    ('[gains.CKC]\nperiod = "x"\n', "gains.CKC.period = 'x' is not a number"),
    ("[gains.CKC]\npi_output = 3\n", "gains.CKC.pi_output = 3 is not a string"),
    ("[gains.AFNTSMDC]\nalpha = [true, 7.0]\n", "gains.AFNTSMDC.alpha = [True, 7.0] is not a number or a list"),
    ('[gains.AFNTSMDC]\nrobust_term = true\n', "gains.AFNTSMDC.robust_term = True is not a string"),
    ('controllers = ["CKC"]\n[gains.AFNTSMDC]\nrho = "0.7"\n', "gains.AFNTSMDC.rho"),   # not run: still checked
    ("[plant]\ndm = true\n", "plant.dm = True is not a number"),                      # the same form
])
def test_strings_and_booleans_are_refused_like_plant_keys(tmp_path, text, needle):
    m = _bad(tmp_path, text)
    assert needle in m and "\n" not in m


def test_parameter_kinds_still_accept_what_the_constructors_take(tmp_path):
    p = tmp_path / "ok.toml"
    p.write_text('[trajectory]\nparams = { radius = 1, omega = 0.5 }\n'
                 '[gains.AFNTSMDC]\nalpha = 7\nbeta = [7.0, 6]\nrobust_term = "literal"\n'
                 '[gains.CKC]\npi_output = "acceleration"\nke1 = 2\n')
    sc = load_scenario(str(p))
    assert sc.trajectory_params == {"radius": 1, "omega": 0.5}
    p.write_text('[trajectory]\nname = "spline"\nparams = { waypoints = [[0, 0], [1, 0.5], [2, 0]], '
                 'times = [0, 4, 8] }\n')
    assert load_scenario(str(p)).trajectory == "spline"


def test_huge_integers_are_out_of_range_not_overflow(tmp_path):
    big = "9" * 400
    assert "plant.dm = 999" in _bad(tmp_path, f"[plant]\ndm = {big}\n")
    assert "duration = 999" in _bad(tmp_path, f"duration = {big}\n")
    assert "gains.CKC.ke1" in _bad(tmp_path, f"[gains.CKC]\nke1 = {big}\n")
    assert "disturbances[0].kind" in _bad(tmp_path, '[[disturbances]]\nkind = ["step"]\n')


def test_one_duration_rule_for_the_file_and_the_command_line(tmp_path):
    from nwmr_cosim.scenario.scenario import check_duration
    m_file = _bad(tmp_path, "duration = 1.234\n")
    with pytest.raises(UserError) as ei:
        builtin("offset").validate().with_duration(1.234)
    for m in (m_file, str(ei.value)):
        assert "1.234 is out of range; allowed: a whole multiple of step = 0.01 s in [0.01, 3600] s" in m
    assert builtin("offset").validate().with_duration(1.23).n_steps == 123
    for bad in (True, "5", math.nan, math.inf, 0.0, -1.0, 3600.01, 10**400):
        with pytest.raises(UserError):
            check_duration(bad, 0.01)
    assert check_duration(7, 0.01) == 7.0 and isinstance(check_duration(7, 0.01), float)
    assert check_duration(1.234, None) == 1.234        # the CLI parser: range only, step later
    assert "duration = 3601" in _bad(tmp_path, "duration = 3601.0\n")
    with pytest.raises(UserError, match="3600"):
        builtin("offset").validate().with_duration(3601.0)      # was allowed up to 1e6 s


def test_metrics_window_must_lie_within_the_run(tmp_path):
    dist = builtin("disturbance").validate()
    with pytest.raises(UserError) as ei:
        dist.with_duration(5.0, check_window=True)
    m = str(ei.value)
    assert "metrics.window = [11, 18] s" in m and "duration = 5 s (set by duration)" in m
    with pytest.raises(UserError, match=r"window = \[11, 18\] s .* duration = 15 s"):
        dist.with_duration(15.0, check_window=True)          # partly outside: refused too
    assert dist.with_duration(18.0, check_window=True).window == (11.0, 18.0)
    assert dist.with_duration(5.0).metrics_window() is None     # paper --duration: kept, says so
    sc = builtin("offset").validate()
    sc.settling_from = 3.0
    with pytest.raises(UserError, match="settling_from = 3 s .* duration = 2 s"):
        sc.with_duration(2.0, check_window=True)
    assert "does not lie within the run of duration = 5 s" in _bad(
        tmp_path, "duration = 5.0\n[metrics]\nwindow = [1.0, 6.0]\n")
    assert "settling_from" in _bad(tmp_path, "duration = 5.0\n[metrics]\nsettling_from = 6.0\n")


def test_a_scenario_file_with_a_byte_order_mark_loads(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + FULL.encode())
    q = tmp_path / "plain.toml"
    q.write_text(FULL)
    assert load_scenario(str(p)) == load_scenario(str(q))


# -- validated_builtin: each built-in validated once per process (issue 29) -------------------

def test_validated_builtin_is_the_validated_builtin_and_never_shared():
    from nwmr_cosim.scenario.scenario import BUILTINS, builtin, validated_builtin
    for name in BUILTINS:
        first = validated_builtin(name)
        assert repr(first) == repr(builtin(name).validate())
        first.plant["dm"] = 99.0                 # the caller's copy: the next call is fresh
        first.controllers.append("CKC")
        again = validated_builtin(name)
        assert again is not first and repr(again) == repr(builtin(name).validate())


def test_validated_builtin_validates_a_redefined_builtin_again(monkeypatch):
    from dataclasses import replace

    from nwmr_cosim.scenario import scenario as S
    S.validated_builtin("offset")                # remembered as clean
    good = S.BUILTINS["offset"]
    # a redefinition that validation normalises (ints to floats) is normalised at every call
    monkeypatch.setitem(S.BUILTINS, "offset", lambda: replace(good(), duration=20, step=1))
    with pytest.raises(UserError, match=r"^step = 1 is out of range"):
        S.validated_builtin("offset")
    monkeypatch.setitem(S.BUILTINS, "offset", lambda: replace(good(), duration=5))
    for _ in range(2):
        sc = S.validated_builtin("offset")
        assert type(sc.duration) is float and sc.duration == 5.0
    monkeypatch.setitem(S.BUILTINS, "offset", good)
    assert S.validated_builtin("offset").duration == 20.0


def test_nc_run_refuses_a_builtin_made_invalid_after_a_run(monkeypatch):
    from dataclasses import replace

    import nwmr_cosim as nc
    from nwmr_cosim.scenario import scenario as S
    nc.run("offset", controllers="CKC", duration=0.05)
    good = S.BUILTINS["offset"]
    monkeypatch.setitem(S.BUILTINS, "offset", lambda: replace(good(), torque_limit=-1.0))
    with pytest.raises(UserError, match=r"^actuator.torque_limit = -1.0 is out of range"):
        nc.run("offset", controllers="CKC", duration=0.05)
