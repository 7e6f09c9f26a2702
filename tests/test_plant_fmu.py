"""FMI conformance of the plant FMUs (FMI 2.0 and 3.0, ME and CS): fmpy validation, rebuild
from sources/, the FMI state machine, FMU state get/set/serialise, Reset, bad parameters and
inputs (status + log text, the host survives), unknown value references, instance isolation,
and the analytic directional derivatives against central finite differences."""

import math
import os
import shutil
import subprocess
import sys
import zipfile
from ctypes import byref, c_double, c_int, c_size_t, c_void_p

import numpy as np
import pytest
from conftest import PlantInstance

ERROR = 3
OUT = ["x", "y", "phi", "v", "omega", "theta_R", "theta_L"]
IN = ["tau_R", "tau_L", "F_d", "T_d"]
H = 0.01


status = PlantInstance.status      # the FMI status of an fmpy call (conftest)


def random_inputs(rng, n):
    return [dict(tau_R=a, tau_L=b, F_d=c, T_d=d) for a, b, c, d in
            zip(rng.normal(0.01, 0.03, n), rng.normal(0.01, 0.03, n), rng.normal(0, 0.2, n), rng.normal(0, 0.02, n))]


def run(p, inputs, t0=0.0):
    """Step p through the list of input dicts from t0; return outputs after each step."""
    Y = []
    for k, u in enumerate(inputs):
        p.set(**u)
        p.step(t0 + k * H, H)
        Y.append(p.get(*OUT, "omega_R", "omega_L", "tau_R_act", "tau_L_act"))
    return np.array(Y)


def raw(p, name, argtypes):
    """The FMU's own fmi<v><name> as a ctypes function (for calls fmpy offers only for the other
    interface type, e.g. doStep on an ME instance)."""
    f = p.fmu.dll[f"fmi{p.version}{name}"]
    f.argtypes, f.restype = argtypes, c_int
    return f


# ---------------------------------------------------------------- validation and packaging

@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_validate_and_contents(plant_fmu_paths, plant_unzipped, version):
    from fmpy.validation import validate_fmu
    import fmpy
    assert validate_fmu(str(plant_fmu_paths[version])) == []
    names = set(zipfile.ZipFile(plant_fmu_paths[version]).namelist())
    plat = fmpy.platform if version == 2 else fmpy.platform_tuple
    assert f"binaries/{plat}/NWMRPlant{fmpy.sharedLibraryExtension}" in names
    for f in ("fmu_core.c", "nwmr_model.c", f"fmi{version}_api.c", "fmu_core.h", "model.h", "model_vars.h"):
        assert f"sources/{f}" in names
    assert ("sources/buildDescription.xml" in names) == (version == 3)
    _, md = plant_unzipped[version]
    assert md.modelExchange is not None and md.coSimulation is not None
    for iface in (md.modelExchange, md.coSimulation):
        assert iface.canGetAndSetFMUstate and iface.canSerializeFMUstate
    # fmpy reads only FMI 2's providesDirectionalDerivative: check the XML itself
    import xml.etree.ElementTree as ET
    root = ET.fromstring(zipfile.ZipFile(plant_fmu_paths[version]).read("modelDescription.xml"))
    flag = "providesDirectionalDerivative" + ("" if version == 2 else "s")
    for tag in ("ModelExchange", "CoSimulation"):
        assert root.find(tag).get(flag) == "true"
    var = {v.name: v for v in md.modelVariables}
    # the contract of design.md: Table 1 defaults, effects off, SI units
    for name, start, unit in [("m0", 4.5, "kg"), ("I0", 0.56, "kg.m2"), ("r", 0.042, "m"), ("b", 0.186, "m"),
                              ("h", 0.110, "m"), ("dm", 0.0, "kg"), ("dI", 0.0, "kg.m2"), ("c_v", 0.0, None),
                              ("c_c", 0.0, None), ("T_act", 0.0, "s"), ("tau_max", 0.0, "N.m")]:
        assert float(var[name].start) == start and var[name].causality == "parameter"
        assert unit is None or var[name].unit == unit
    for name, unit in [("tau_R", "N.m"), ("tau_L", "N.m"), ("F_d", "N"), ("T_d", "N.m")]:
        assert var[name].causality == "input" and var[name].unit == unit
    for name, unit in [("x", "m"), ("y", "m"), ("phi", "rad"), ("v", "m/s"), ("omega", "rad/s"),
                       ("theta_R", "rad"), ("omega_R", "rad/s")]:
        assert var[name].causality == "output" and var[name].unit == unit


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy compile needs cmake, not on PATH")
@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_compile_rebuilds_from_sources(plant, plant_fmu_paths, plant_unzipped, tmp_path, version):
    """`fmpy compile` on a copy rebuilds the binary from sources/ (the binary changes); the rebuilt
    FMU gives bit-for-bit the same CS run as the original (both gcc, IEEE double, no fast-math)."""
    from fmpy import extract, read_model_description
    copy = tmp_path / plant_fmu_paths[version].name
    shutil.copy(plant_fmu_paths[version], copy)
    res = subprocess.run([sys.executable, "-m", "fmpy", "compile", str(copy)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr

    def binary(path):
        z = zipfile.ZipFile(path)
        return z.read(next(n for n in z.namelist() if n.startswith("binaries/")))
    assert binary(copy) != binary(plant_fmu_paths[version])
    d = extract(str(copy), unzipdir=str(tmp_path / "x"))
    rebuilt = (d, read_model_description(d))
    U = random_inputs(np.random.default_rng(1), 200)
    params = dict(dm=1.0, c_v=0.001, T_act=0.02, phi0=0.3)
    Y0 = run(plant(version, "cs", params=params), U)
    Y1 = run(plant(version, "cs", params=params, unzipped=rebuilt), U)
    assert np.array_equal(Y0, Y1)


# ---------------------------------------------------------------- FMI state machine

@pytest.mark.parametrize("version", [2, 3])
def test_state_machine_refusals(plant, version):
    p = plant(version, "cs", init=False)
    assert status(p.step, 0.0, H) == ERROR
    assert "must not be called in state Instantiated" in p.messages()
    assert status(p.get, "x") == ERROR                    # getReal before enterInitializationMode
    assert status(p.exit_init) == ERROR                   # exit without enter
    assert len(p.log) == 3 and all(s == ERROR for s, _, _ in p.log)
    p.enter_init()
    assert status(p.enter_init) == ERROR                  # enter twice
    assert status(p.step, 0.0, H) == ERROR
    p.exit_init()
    assert status(p.exit_init) == ERROR                   # exit twice
    p.log.clear()
    assert status(p.set, m0=5.0) == ERROR                 # fixed parameter after initialisation
    assert "m0" in p.messages() and "fixed parameter" in p.messages()
    assert status(p.set, n_substeps=4) == ERROR
    assert status(p.set, x=1.0) == ERROR                  # an output
    assert status(p.set, der_v=1.0) == ERROR              # a derivative
    assert "computed by the model" in p.messages()
    set_states = raw(p, "SetContinuousStates", [c_void_p, c_void_p, c_size_t])  # ME call on CS
    assert set_states(p.fmu.component, (c_double * p.nx)(), p.nx) == ERROR
    # refusals did not disturb the instance: it still steps, and gives the fresh result
    U = random_inputs(np.random.default_rng(2), 20)
    assert np.array_equal(run(p, U), run(plant(version, "cs"), U))
    p.log.clear()
    assert status(p.step, 0.5, H) == ERROR                # wrong communication point
    assert "communication point" in p.messages()
    q = plant(version, "cs")
    assert status(q.step, 0.0, 0.0) == ERROR              # h <= 0
    assert status(q.step, 0.0, H) == ERROR                # an error is sticky: Error state
    assert "Error" in q.messages()
    q.fmu.reset()
    q.initialize()
    assert np.array_equal(run(q, U), run(plant(version, "cs"), U))
    q.fmu.terminate()
    assert status(q.step, 20 * H, H) == ERROR             # after terminate
    m = plant(version, "me")
    do_step = raw(m, "DoStep", [c_void_p, c_double, c_double, c_int] + [c_void_p] * 4 * (version == 3))
    args = [None] * 4 if version == 3 else []
    assert do_step(m.fmu.component, 0.0, H, 0, *args) == ERROR  # doStep on an ME instance
    assert "DoStep must not be called in state EventMode" not in m.messages()  # in ContinuousTimeMode
    assert "DoStep must not be called in state ContinuousTimeMode" in m.messages()
    assert status(m.set, m0=3.0) == ERROR


@pytest.mark.parametrize("version", [2, 3])
def test_unknown_value_references_refused(plant, version):
    p = plant(version, "cs")
    nvars = len(p.md.modelVariables)
    get_r = p.fmu.getReal if version == 2 else p.fmu.getFloat64
    set_r = p.fmu.setReal if version == 2 else p.fmu.setFloat64
    get_i = p.fmu.getInteger if version == 2 else p.fmu.getInt32
    set_i = p.fmu.setInteger if version == 2 else p.fmu.setInt32
    for vr in (nvars + 5, 10 ** 6, 2 ** 32 - 1):
        p.log.clear()
        assert status(get_r, [vr]) == ERROR and f"unknown {'Real' if version == 2 else 'Float64'} value reference {vr}" in p.messages()
        assert status(set_r, [vr], [1.0]) == ERROR
        assert status(get_i, [vr]) == ERROR
    assert status(get_i, [p.vr["x"]]) == ERROR            # a Real is not an Integer
    assert status(set_i, [p.vr["m0"]], [1]) == ERROR
    assert status(get_r, [p.vr["n_substeps"]]) == ERROR    # and vice versa
    # a refused mixed call leaves the good value untouched
    assert status(set_r, [p.vr["tau_R"], 10 ** 6], [0.5, 1.0]) == ERROR
    assert p.get("tau_R") == [0.0]
    # other types are refused, not crashed on
    other = p.fmu.getBoolean if version == 2 else p.fmu.getBoolean
    assert status(other, [0]) == ERROR


def test_wrong_guid_refused(plant):
    """A GUID / instantiationToken that is not this build's: instantiate returns NULL (fmpy
    raises) after logging both GUIDs."""
    for v in (2, 3):
        for kind in ("cs", "me"):
            p = plant(v, kind, instantiate=False, guid="{00000000-0000-0000-0000-000000000000}")
            with pytest.raises(Exception, match="Failed to instantiate"):
                p.instantiate()
            assert "'{00000000-0000-0000-0000-000000000000}' does not match" in p.messages()


def test_instances_are_isolated(plant):
    """Interleaved instances with different parameters give what each gives alone (no globals)."""
    rng = np.random.default_rng(4)
    U = random_inputs(rng, 100)
    pa, pb = dict(dm=3.6, dI=0.01), dict(c_v=0.002, T_act=0.03, tau_max=0.03, phi0=1.0)
    alone = {k: run(plant(v, "cs", params=par), U) for k, (v, par) in {"a": (2, pa), "b": (3, pb)}.items()}
    a, b = plant(2, "cs", params=pa), plant(3, "cs", params=pb)
    Ya, Yb = [], []
    for k, u in enumerate(U):
        for p, Y in ((a, Ya), (b, Yb)):
            p.set(**u)
            p.step(k * H, H)
            Y.append(p.get(*OUT, "omega_R", "omega_L", "tau_R_act", "tau_L_act"))
    assert np.array_equal(np.array(Ya), alone["a"]) and np.array_equal(np.array(Yb), alone["b"])


# ---------------------------------------------------------------- FMU state and Reset

@pytest.mark.parametrize("version", [2, 3])
def test_fmu_state_roundtrip_bit_for_bit(plant, version):
    rng = np.random.default_rng(10 + version)
    params = dict(dm=3.6, dI=0.01, c_v=0.001, c_c=0.002, T_act=0.02, tau_max=0.05)
    U1, U2 = random_inputs(rng, 50), random_inputs(rng, 50)
    p = plant(version, "cs", params=params)
    run(p, U1)
    s = p.fmu.getFMUState()
    Ya = run(p, U2, t0=50 * H)
    p.fmu.setFMUState(s)
    Yb = run(p, U2, t0=50 * H)
    assert np.array_equal(Ya, Yb)
    # serialise, deserialise into a *fresh* instance (same parameters), continue there
    blob = p.fmu.serializeFMUState(s)
    q = plant(version, "cs", params=params)
    s2 = q.fmu.deserializeFMUState(blob)
    q.fmu.setFMUState(s2)
    assert np.array_equal(run(q, U2, t0=50 * H), Ya)
    assert q.fmu.serializeFMUState(s2) == blob
    # overwrite an existing state in place (FMI allows passing a previous state)
    if version == 2:
        p.fmu.fmi2GetFMUstate(p.fmu.component, byref(s))
    else:
        p.fmu.fmi3GetFMUState(p.fmu.component, byref(s))
    Yc = run(p, U2, t0=100 * H)
    p.fmu.setFMUState(s)
    assert np.array_equal(run(p, U2, t0=100 * H), Yc)
    # a corrupted or truncated blob is refused with a message
    q.log.clear()
    bad = b"X" + blob[1:]
    assert status(q.fmu.deserializeFMUState, bad) == ERROR
    assert status(q.fmu.deserializeFMUState, blob[:-8]) == ERROR
    assert "not a serialised state" in q.messages()
    p.fmu.freeFMUState(s)
    q.fmu.freeFMUState(s2)


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_state_model_exchange(plant, version):
    m = plant(version, "me", params=dict(T_act=0.1))
    x = np.random.default_rng(3).normal(size=m.nx)
    m.set_states(x)
    m.set(tau_R=0.1, tau_L=-0.05)
    d0 = m.derivatives()
    s = m.fmu.getFMUState()
    m.set_states(x + 1.0)
    m.set(tau_R=0.0)
    assert not np.array_equal(m.derivatives(), d0)
    m.fmu.setFMUState(s)
    assert np.array_equal(m.get_states(), x) and np.array_equal(m.derivatives(), d0)
    m.fmu.freeFMUState(s)


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_state_of_another_kind_is_refused(plant, version):
    """A co-simulation state restored into a model-exchange instance (same GUID) would put
    it into step mode; it is refused, also after a serialise/deserialise round trip."""
    cs = plant(version, "cs")
    me = plant(version, "me")
    s = cs.fmu.getFMUState()
    me.log.clear()
    assert status(me.fmu.setFMUState, s) == ERROR
    assert "the state is of a co-simulation instance, this one is model-exchange" in me.messages()
    s2 = me.fmu.deserializeFMUState(cs.fmu.serializeFMUState(s))
    assert status(me.fmu.setFMUState, s2) == ERROR
    assert np.all(np.isfinite(me.derivatives()))     # still a working ME instance
    me.fmu.freeFMUState(s2)
    cs.fmu.freeFMUState(s)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("kind", ["cs", "me"])
def test_reset_reproduces_a_fresh_instance(plant, version, kind):
    rng = np.random.default_rng(6)
    U = random_inputs(rng, 60)
    params = dict(dm=1.0, c_v=0.001, T_act=0.02, x0=0.2, omega0=0.1)

    def go(p):
        if kind == "cs":
            return run(p, U)
        out = []
        for u in U[:5]:
            p.set(**u)
            out.append(np.concatenate([p.derivatives(), p.get(*OUT)]))
        return np.array(out)
    fresh = go(plant(version, kind, params=params))
    p = plant(version, kind, params=dict(dm=2.0, v0=0.5))  # another run first, other parameters
    go(p)
    if kind == "me":
        p.set_states(np.ones(p.nx))
    p.fmu.reset()
    assert status(p.get, "x") == ERROR  # back in Instantiated
    p.initialize(params)
    assert np.array_equal(go(p), fresh)
    # Reset also restores the defaults of parameters not set again
    p.fmu.reset()
    p.initialize()
    assert np.array_equal(go(p), go(plant(version, kind)))


# ---------------------------------------------------------------- bad parameters and inputs

BAD_PARAMETERS = [
    (dict(dm=-4.5), "dm = -4.5 kg is out of range; allowed: [0, 1000]"),
    (dict(m0=-1.0), "m0 = -1 kg is out of range; allowed: [0.001, 1000]"),
    (dict(dI=-0.6), "dI = -0.6 kg.m2 is out of range; allowed: [0, 100]"),
    (dict(I0=0.0), "I0 = 0 kg.m2 is out of range; allowed: [1e-06, 100]"),
    (dict(r=0.0), "r = 0 m is out of range; allowed: [0.001, 1]"),
    (dict(r=-0.042), "r = -0.042 m is out of range; allowed: [0.001, 1]"),
    (dict(b=0.0), "b = 0 m is out of range; allowed: [0.001, 5]"),
    (dict(c_v=-1e-3), "c_v = -0.001 N.m.s/rad is out of range; allowed: [0, 100]"),
    (dict(c_c=-0.1), "c_c = -0.1 N.m is out of range; allowed: [0, 100]"),
    (dict(w_c=0.0), "w_c = 0 rad/s is out of range; allowed: [1e-06, 1000]"),
    (dict(T_act=-0.01), "T_act = -0.01 s is out of range; allowed: [0, 10]"),
    (dict(tau_max=-1.0), "tau_max = -1 N.m is out of range; allowed: [0, 1000]"),
    (dict(n_substeps=0), "n_substeps = 0 is out of range; allowed: [1, 100000]"),
    (dict(n_substeps=100001), "n_substeps = 100001 is out of range; allowed: [1, 100000]"),
    (dict(h=math.nan), "h = nan is not finite; allowed: [-1, 1]"),
    (dict(x0=math.inf), "x0 = inf is not finite"),
]


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("kind", ["cs", "me"])
@pytest.mark.parametrize("bad,text", BAD_PARAMETERS, ids=[str(b) for b, _ in BAD_PARAMETERS])
def test_bad_parameter_refused_at_initialisation(plant, version, kind, bad, text):
    p = plant(version, kind, params=bad, init=False)
    p.enter_init()
    assert status(p.exit_init) == ERROR
    assert text in p.messages(), p.messages()
    assert p.log[-1][0] == ERROR and p.log[-1][1] == "logStatusError"
    if kind == "cs":
        assert status(p.step, 0.0, H) == ERROR
    # the instance recovers through Reset
    p.fmu.reset()
    p.initialize()
    if kind == "cs":
        p.step(0.0, H)


def _bound_values(name):
    """(value, accepted) pairs at both ends of the table's inclusive range of `name`: each bound
    itself and the next value inward are accepted, the next value outward is refused (for the
    Integer, the next integer)."""
    from fmu_build.plant_variables import BY_NAME, RANGES
    lo, hi = RANGES[name]
    if BY_NAME[name].type == "Integer":
        return [(lo, True), (lo + 1, True), (lo - 1, False), (hi, True), (hi - 1, True), (hi + 1, False)]
    return [(lo, True), (np.nextafter(lo, math.inf), True), (np.nextafter(lo, -math.inf), False),
            (hi, True), (np.nextafter(hi, -math.inf), True), (np.nextafter(hi, math.inf), False)]


def _plant_parameter_names():
    from fmu_build.plant_variables import RANGES
    return list(RANGES)


@pytest.mark.parametrize("version", [2, 3])
def test_xml_ranges_are_the_table_ranges(plant_unzipped, version):
    """modelDescription min/max of every parameter (FMI 2 and 3) are the variable table's
    inclusive range; every parameter has one, and nothing else is declared a parameter."""
    from fmu_build.plant_variables import RANGES
    _, md = plant_unzipped[version]
    declared = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    assert set(declared) == set(RANGES)
    for name, (lo, hi) in RANGES.items():
        v = declared[name]
        assert v.min is not None and v.max is not None, name
        assert (float(v.min), float(v.max)) == (lo, hi), name
        assert lo <= float(v.start) <= hi, name


@pytest.mark.parametrize("kind", ["cs", pytest.param("me", marks=pytest.mark.slow)])
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", _plant_parameter_names())
def test_c_checks_are_the_table_ranges(plant, version, kind, name):
    """The generated C checks accept each bound and the next value inside, refuse the next value
    outside (every parameter, both bounds) with 'name = value unit is out of range; allowed:
    [lo, hi]', the numbers printed as %g like the scenario messages."""
    from fmu_build.plant_variables import BY_NAME, range_text
    unit = BY_NAME[name].unit
    for value, accepted in _bound_values(name):
        p = plant(version, kind, params={name: value}, init=False)
        p.enter_init()
        if accepted:
            assert status(p.exit_init) == 0, (name, value, p.messages())
            if kind == "cs":
                p.step(0.0, H)
        else:
            assert status(p.exit_init) == ERROR, (name, value)
            shown = f"{value:g}" + ("" if unit == "1" else " " + unit)
            assert f"{name} = {shown} is out of range; allowed: {range_text(name)}" in p.messages(), p.messages()


def test_scenario_ranges_are_the_table_ranges():
    """scenarios.PLANT_PARAMETERS is the table's range of every parameter a scenario may set
    (all but the initial posture), and a scenario value just outside the FMU's declared range is
    refused at load time with that range; the bounds themselves load."""
    from fmu_build.plant_variables import BY_NAME, RANGES, range_text
    from nwmr_cosim.core.errors import UserError
    from nwmr_cosim.scenario.scenario import PLANT_PARAMETERS
    from nwmr_cosim.scenario.files import scenario_from_dict
    assert set(PLANT_PARAMETERS) == set(RANGES) - {"x0", "y0", "phi0"}
    for name, (kind, lo, hi, unit) in PLANT_PARAMETERS.items():
        assert (lo, hi) == RANGES[name] and unit == BY_NAME[name].unit
        assert kind == ("int" if BY_NAME[name].type == "Integer" else "real")
        for value, accepted in _bound_values(name):
            value = int(value) if kind == "int" else float(value)
            if accepted:
                assert scenario_from_dict({"plant": {name: value}}).plant[name] == value
            else:
                with pytest.raises(UserError) as ei:
                    scenario_from_dict({"plant": {name: value}})
                assert f"plant.{name} = {value!r} is out of range; allowed: {range_text(name)}" == str(ei.value)


@pytest.mark.parametrize("version", [2, 3])
def test_non_finite_input_refused_at_next_step(plant, version):
    for name, value in [("tau_R", math.nan), ("tau_L", math.inf), ("F_d", -math.inf), ("T_d", math.nan)]:
        p = plant(version, "cs")
        p.step(0.0, H)
        p.set(**{name: value})                 # setting is allowed; the next step refuses
        assert status(p.step, H, H) == ERROR
        assert f"input {name} = " in p.messages() and "is not finite" in p.messages()
        assert not any(math.isnan(x) for x in p.get(*OUT))  # outputs keep the last good state
        m = plant(version, "me")
        m.set(**{name: value})
        assert status(m.derivatives) == ERROR
        assert f"input {name} = " in m.messages()


@pytest.mark.parametrize("version", [2, 3])
def test_non_finite_states_refused_and_left_unchanged(plant, version):
    m = plant(version, "me")
    x0 = list(m.get_states())
    dx0 = list(m.derivatives())
    for i, bad in enumerate([math.nan, math.inf, -math.inf]):
        x = list(x0)
        x[3 + i % 2] = bad
        assert status(m.set_states, x) == ERROR
        assert "is not finite; states left unchanged" in m.messages()
        assert list(m.get_states()) == x0            # all or nothing
    # the instance goes on: good states are accepted and derivatives are finite
    x = list(x0)
    x[3] = 0.3
    m.set_states(x)
    assert list(m.get_states()) == x
    assert all(math.isfinite(d) for d in m.derivatives())
    assert dx0 != list(m.derivatives())


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_error_paths_do_not_kill_the_host_process(plant_fmu_paths, version):
    """Bad parameter, NaN input, call out of order and an unknown value reference, in a fresh
    Python process with fmpy's default logger: all refused with status 3, exit code 0."""
    script = f"""
import math, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi{version} import FMU{version}Slave as Slave
d = extract({str(plant_fmu_paths[version])!r})
md = read_model_description(d)
vr = {{v.name: v.valueReference for v in md.modelVariables}}
def fresh():
    f = Slave(guid=md.guid, unzipDirectory=d, modelIdentifier="NWMRPlant", instanceName="p")
    f.instantiate()
    return f
def setr(f, n, x):
    (f.setReal if {version} == 2 else f.setFloat64)([vr[n]], [x])
def init(f):
    if {version} == 2:
        f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
codes = []
def expect_error(call, *a):
    try:
        call(*a)
    except FMICallException as e:
        codes.append(e.status)
    else:
        codes.append(0)
f = fresh(); expect_error(f.doStep, 0.0, 0.01)
f = fresh(); setr(f, "r", -1.0)
expect_error(init, f)
f = fresh(); init(f); setr(f, "tau_R", math.nan); expect_error(f.doStep, 0.0, 0.01)
f = fresh(); init(f); expect_error(f.getReal if {version} == 2 else f.getFloat64, [99999])
print("codes", codes)
sys.exit(0 if codes == [3, 3, 3, 3] else 1)
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "codes [3, 3, 3, 3]" in res.stdout
    assert "r = -1 m is out of range" in res.stdout + res.stderr
    assert "input tau_R = nan is not finite" in res.stdout + res.stderr


# ---------------------------------------------------------------- directional derivatives

UNKNOWNS = ["der_" + s for s in ("x", "y", "phi", "v", "omega", "theta_R", "theta_L", "tau_R_lag", "tau_L_lag")] + \
    ["x", "y", "phi", "v", "omega", "theta_R", "theta_L", "omega_R", "omega_L", "tau_R_act", "tau_L_act"]
CONFIGS = {
    "paper": {},
    "payload+friction": dict(dm=3.6, dI=0.01, c_v=0.003, c_c=0.01, w_c=0.5),
    "lag+saturation": dict(T_act=0.05, tau_max=0.08, c_v=0.001),
    "saturation-no-lag": dict(tau_max=0.08, c_c=0.005, w_c=0.3),
}


def _evaluate(m, x, u):
    m.set_states(x)
    m.set(**dict(zip(IN, u)))
    der = m.derivatives()
    return np.concatenate([der, m.get(*UNKNOWNS[9:])])


def _random_point(rng, nx, tau_max):
    x = np.concatenate([rng.normal(size=2), rng.uniform(-4, 4, 1), rng.normal(0, 0.5, 1), rng.normal(0, 1.5, 1),
                        rng.normal(0, 20, 2), rng.normal(0, 0.05, 2)])
    u = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), rng.normal(0, 0.3), rng.normal(0, 0.03)])
    if tau_max:  # keep torques off the kink of the saturation by more than the FD step
        for i in (0, 1):
            while abs(abs(u[i]) - tau_max) < 1e-3:
                u[i] = rng.normal(0, 0.05)
        u[0] = 0.15  # one wheel saturated, one not
    return x, u


def fd_jacobian(m, x, u):
    """Central differences, step eps^(1/3) max(1, |xj|): truncation and rounding both ~ eps^(2/3)
    ~ 4e-11 relative to the size of the function and its third derivative."""
    z0 = np.concatenate([x, u])
    cols = []
    for j in range(len(z0)):
        dz = np.finfo(float).eps ** (1 / 3) * max(1.0, abs(z0[j]))
        zp, zm = z0.copy(), z0.copy()
        zp[j] += dz
        zm[j] -= dz
        cols.append((_evaluate(m, zp[:len(x)], zp[len(x):]) - _evaluate(m, zm[:len(x)], zm[len(x):])) / (2 * dz))
    _evaluate(m, x, u)
    return np.array(cols).T


def dd_jacobian(p, knowns):
    return np.array([p.directional(UNKNOWNS, knowns, np.eye(len(knowns))[j]) for j in range(len(knowns))]).T


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("config", list(CONFIGS), ids=list(CONFIGS))
def test_directional_derivatives_me_vs_finite_differences(plant, version, config):
    """Full Jacobian d(derivatives, outputs)/d(states, inputs) from GetDirectionalDerivative against
    central differences of the ME derivatives and outputs, at random states with friction, lag
    and saturation on and off. Tolerance 1e-7 (1 + |J| row max): rounding eps |f| / dz ~ 4e-11,
    truncation dz^2 |f_3| / 6 ~ 4e-11 |f_3| (f_3: third derivative, up to ~1e3 for the tanh
    friction at w_c = 0.3 rad/s, r = 0.042 m). Measured: <= 4e-11 without Coulomb friction,
    ~1e-8 with it; a wrong or missing term gives >= 1e-3."""
    rng = np.random.default_rng(100 + version)
    params = CONFIGS[config]
    m = plant(version, "me", params=params)
    knowns = m.states + IN
    worst = 0.0
    for _ in range(4):
        x, u = _random_point(rng, m.nx, params.get("tau_max", 0.0))
        Jfd = fd_jacobian(m, x, u)
        J = dd_jacobian(m, knowns)
        scale = 1.0 + np.max(np.abs(J), axis=1, keepdims=True)
        err = np.abs(J - Jfd) / scale
        worst = max(worst, err.max())
        assert err.max() < 1e-7, (config, np.unravel_index(err.argmax(), err.shape), err.max())
        # linearity of the directional derivative in the seed
        seed = rng.normal(size=len(knowns))
        np.testing.assert_allclose(m.directional(UNKNOWNS, knowns, seed), J @ seed, rtol=1e-12, atol=1e-12)
    print(f"FMI {version} {config}: max |J - J_fd| / (1 + |J|) = {worst:.1e}")


@pytest.mark.parametrize("version", [2, 3])
def test_directional_derivatives_cs(plant, version):
    """In CS step mode the directional derivatives are those of the ME model at the CS state
    (read back through getReal, lag states included): equal to ME's and to FD."""
    rng = np.random.default_rng(7)
    params = CONFIGS["lag+saturation"]
    p = plant(version, "cs", params=dict(params, phi0=0.5, v0=0.2, omega0=0.4))
    run(p, random_inputs(rng, 30))
    u = np.array([0.15, -0.02, 0.1, 0.01])
    p.set(**dict(zip(IN, u)))
    m = plant(version, "me", params=params)
    knowns = m.states + IN
    x = np.array(p.get(*m.states))
    Jfd = fd_jacobian(m, x, u)
    Jcs = dd_jacobian(p, knowns)
    assert np.array_equal(Jcs, dd_jacobian(m, knowns))
    assert np.max(np.abs(Jcs - Jfd) / (1 + np.max(np.abs(Jcs), axis=1, keepdims=True))) < 1e-7


@pytest.mark.parametrize("version", [2, 3])
def test_directional_derivative_refuses_non_state_non_input(plant, version):
    m = plant(version, "me")
    assert status(m.directional, ["der_v"], ["m0"], [1.0]) == ERROR       # a parameter as known
    assert status(m.directional, ["tau_R"], ["v"], [1.0]) == ERROR        # an input as unknown
    assert status(m.directional, ["der_v"], ["v"], [1.0]) == 0
    assert "neither a state nor an input" in m.messages()


# ---------------------------------------------------------------- the FMU cache under concurrency

@pytest.mark.slow
def test_concurrent_builders_do_not_move_each_others_files(tmp_path, monkeypatch):
    """Issue 12 item 7, deterministic: a second build of the same FMU into the same directory
    finishes between the first one's zip and its rename (what concurrent first runs do); both
    succeed (every builder has its own temporary file) and leave one whole FMU, no temporary."""
    import fmu_build.build as B
    real_replace, nested, started = os.replace, [], []

    def replace_after_another_build(src, dst):
        if not started:
            started.append(True)
            nested.append(B.build_fmu(2, tmp_path))
        return real_replace(src, dst)
    monkeypatch.setattr(B.os, "replace", replace_after_another_build)
    path = B.build_fmu(2, tmp_path)
    assert nested == [path] and sorted(p.name for p in tmp_path.iterdir()) == ["NWMRPlant-fmi2.fmu"]
    assert zipfile.ZipFile(path).testzip() is None


@pytest.mark.slow
def test_concurrent_first_runs_on_an_empty_cache(tmp_path):
    """Issue 12 item 7: six processes started together on an empty NWMR_COSIM_CACHE each ask for
    both plant FMUs (what six `nwmr-cosim run` do first): all succeed, the FMUs are whole and load,
    and no temporary file is left in the cache."""
    cache = tmp_path / "cache"
    code = ("import sys; from nwmr_cosim.fmi.plant import bundled_fmu\n"
            "sys.stdin.read()\n"                      # start together: wait for the go
            "print(bundled_fmu(2), bundled_fmu(3))\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # this tree's code
    env = dict(os.environ, NWMR_COSIM_CACHE=str(cache),
               PYTHONPATH=os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    procs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(6)]
    for p in procs:
        p.stdin.close()
    results = [(p.wait(timeout=600), p.stdout.read(), p.stderr.read()) for p in procs]
    assert all(rc == 0 for rc, _, _ in results), results
    assert len({out for _, out, _ in results}) == 1
    every = sorted(p.relative_to(cache).as_posix() for p in cache.rglob("*") if p.is_file())
    # the compiled objects of those builds (fmu_build/cache.py): whole entries only
    objects = [f for f in every if f.startswith("objects/")]
    assert objects and all(f.endswith(".o") and "/." not in f for f in objects), objects
    every = [f for f in every if not f.startswith("objects/")]
    files = [f for f in every if f.endswith(".fmu")]
    assert [f.split("/")[-1] for f in files] == ["NWMRPlant-fmi2.fmu", "NWMRPlant-fmi3.fmu"], every
    # beside each: its recorded hash (issue 28 item 16) and the lock of its entry; nothing else
    assert sorted(set(every) - set(files)) == sorted(
        f + x for f in files for x in (".lock", ".sha256")), every
    from fmpy import read_model_description
    for f in files:
        assert zipfile.ZipFile(cache / f).testzip() is None
        assert read_model_description(str(cache / f)).modelVariables


def test_readme_range_table_is_the_table():
    """README's parameter range table lists every parameter with the variable table's range."""
    import re
    from pathlib import Path
    from fmu_build.plant_variables import BY_NAME, RANGES, range_text
    text = (Path(__file__).parent.parent / "README.md").read_text()
    rows = dict(re.findall(r"^\| (\w+) \| (\[[^\]]*\]) \| [^|]+ \|$", text, re.M))
    assert rows == {n: range_text(n) for n in RANGES}
    units = dict(re.findall(r"^\| (\w+) \| \[[^\]]*\] \| ([^|]+) \|$", text, re.M))
    assert units == {n: "-" if BY_NAME[n].unit == "1" else BY_NAME[n].unit for n in RANGES}
