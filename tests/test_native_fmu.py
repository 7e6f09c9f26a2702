"""Native sampled FMUs (fmu_build.sampled_fmu) of two small CasADi models (tests/native_models.py):
FMI 2.0 and 3.0 co-simulation, fmpy validation, packaging (sources/, buildDescription.xml,
only libm, no Python symbol), `fmpy compile`, the timing contract of kinds "sampled" and
"source" against closed-form values, tunable and fixed parameters, the setter's own range
refusal with the constructor's message, non-finite inputs, FMU state get/set/serialise with
corrupted and truncated buffers, Reset, wrong GUID, model exchange refused; and the plant's FMI 3
`time` variable."""

import math
import re
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from conftest import PlantInstance
import native_models as M
from fmu_build.build import BuildError
from fmu_build.sampled_fmu import build_native_fmu

ERROR = 3
H = M.PERIOD


status = PlantInstance.status      # the FMI status of an fmpy call (conftest)


@pytest.fixture(scope="module")
def native_fmus(tmp_path_factory):
    """{(name, version): (fmu path, unzip dir, ModelDescription)} for both models, FMI 2 and 3:
    built once per run and shared by the xdist workers and tests/test_native_c_host.py
    (tests/shared_builds.py; read-only)."""
    from fmpy import read_model_description
    from shared_builds import shared
    built = shared(tmp_path_factory, "native_models", _build_native_fmus)
    return {k: (path, u, read_model_description(u)) for k, (path, u) in built.items()}


def _build_native_fmus(d):
    from fmpy import extract
    out = {}
    for name, make in (("integrator", M.integrator), ("sine", M.sine)):
        for v in (2, 3):
            path = build_native_fmu(make(), d / f"{name}-fmi{v}.fmu", fmi_version=v)
            out[name, v] = (path, extract(str(path), unzipdir=str(d / f"{name}{v}")))
    return out


@pytest.fixture
def native(native_fmus, fmi2_log_proxy):
    """native(name, version, params=None, init=True) -> PlantInstance of a native FMU."""
    made = []

    def make(name, version, params=None, init=True, **kw):
        _, d, md = native_fmus[name, version]
        p = PlantInstance(version, "cs", d, md, log_proxy=fmi2_log_proxy, **kw)
        made.append(p)
        p.instantiate()
        if params:
            p.set(**params)
        if init:
            p.enter_init()
            p.exit_init()
        return p

    yield make
    for p in made:
        p.free()


def integrate(p, us, t0=0.0):
    """Set u, doStep, read (y, ku) for each u; returns an (n, 2) array."""
    Y = []
    for k, u in enumerate(us):
        p.set(u=u)
        p.step(t0 + k * H, H)
        Y.append(p.get("y", "ku"))
    return np.array(Y)


def reference_integrator(us, k=2.0, x=0.5, sign=1.0, T=H):
    """The integrator's law in Python floats (same operations as the CasADi expression)."""
    Y = []
    for u in us:
        Y.append((x, k * u))
        x = x + sign * T * k * u
    return np.array(Y)


# ---------------------------------------------------------------- packaging

@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", ["integrator", "sine"])
def test_validate_and_contents(native_fmus, name, version):
    from fmpy.validation import validate_fmu
    path, d, md = native_fmus[name, version]
    assert validate_fmu(str(path)) == []
    names = zipfile.ZipFile(path).namelist()
    for f in ("fmu_core.c", "sampled_model.c", "sampled_params.c", "sampled_casadi.c", f"fmi{version}_api.c",
              "fmu_core.h", "model.h", "model_vars.h"):
        assert f"sources/{f}" in names
    assert ("sources/buildDescription.xml" in names) == (version == 3)
    if version == 2:
        xml = zipfile.ZipFile(path).read("modelDescription.xml").decode()
        assert set(re.findall(r'<File name="([^"]+)"', xml)) == {"fmu_core.c", "sampled_model.c", "sampled_params.c",
                                                                "sampled_casadi.c", "fmi2_api.c"}
    assert md.modelExchange is None and md.coSimulation is not None
    units = {v.name: v.unit for v in md.modelVariables}
    want = {"integrator": {"u": "m/s", "y": "m", "k": None, "x_start": "m", "T": "s"},
            "sine": {"y": "m", "dy": "m/s", "A": "m", "w": "rad/s", "time_grid": "s"}}[name]
    for n, u in want.items():
        assert units[n] == u, n
    assert md.defaultExperiment.stepSize == str(H) or float(md.defaultExperiment.stepSize) == H
    # the generated C needs only libm
    text = (zipfile.ZipFile(path).read("sources/sampled_casadi.c")).decode()
    assert set(re.findall(r"#include\s*<([^>]+)>", text)) == {"math.h"}


@pytest.mark.parametrize("version", [2, 3])
def test_binary_needs_no_python(native_fmus, version):
    """ldd: only libc/libm; nm: no undefined Py* symbol."""
    import fmpy
    for name in ("integrator", "sine"):
        _, d, md = native_fmus[name, version]
        plat = fmpy.platform if version == 2 else fmpy.platform_tuple
        so = f"{d}/binaries/{plat}/{md.coSimulation.modelIdentifier}.so"
        und = subprocess.run(["nm", "-D", "--undefined-only", so], capture_output=True, text=True, check=True).stdout
        assert und.strip() and not re.search(r"\bPy|_Py", und), und
        ldd = subprocess.run(["ldd", so], capture_output=True, text=True, check=True).stdout
        assert "python" not in ldd.lower(), ldd


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_compile_rebuilds(native_fmus, native, fmi2_log_proxy, tmp_path, version):
    """`fmpy compile` rebuilds the binary from sources/; the rebuilt FMU runs bit for bit the same."""
    from fmpy import extract, read_model_description
    path = native_fmus["integrator", version][0]
    copy = tmp_path / path.name
    shutil.copy(path, copy)
    res = subprocess.run([sys.executable, "-m", "fmpy", "compile", str(copy)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr

    def binary(p):
        z = zipfile.ZipFile(p)
        return z.read(next(n for n in z.namelist() if n.startswith("binaries/")))
    assert binary(copy) != binary(path)
    d = extract(str(copy), unzipdir=str(tmp_path / "x"))
    us = np.random.default_rng(4).normal(size=50)
    a = integrate(native("integrator", version), us)
    q = PlantInstance(version, "cs", d, read_model_description(d), log_proxy=fmi2_log_proxy).instantiate()
    try:
        q.enter_init()
        q.exit_init()
        assert np.array_equal(integrate(q, us), a)
    finally:
        q.free()


def test_builder_refuses_bad_descriptions(tmp_path):
    import dataclasses
    m = M.integrator()
    for change, text in ((dict(kind="hybrid"), "kind = 'hybrid' is out of range"),
                         (dict(period=0.0), "period = 0.0 is out of range"),
                         (dict(model_identifier="a-b"), "model_identifier = 'a-b' is out of range"),
                         (dict(states=()), "init output 0"),
                         (dict(time_grid="nope"), "time_grid = 'nope' is out of range"),
                         (dict(kind="source"), "inputs = ['u'] are out of range for kind 'source'")):
        with pytest.raises(BuildError, match=re.escape(text)):
            build_native_fmu(dataclasses.replace(m, **change), tmp_path / "x.fmu")
    bad_start = dataclasses.replace(m.parameters[0], start=0.0)
    with pytest.raises(BuildError, match="start 0.0 is out of its own range; allowed: > 0 and <= 10"):
        build_native_fmu(dataclasses.replace(m, parameters=(bad_start,) + m.parameters[1:]), tmp_path / "x.fmu")
    with pytest.raises(BuildError, match="allowed: 2 or 3"):
        build_native_fmu(m, tmp_path / "x.fmu", fmi_version=1)
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------- timing contract

@pytest.mark.parametrize("version", [2, 3])
def test_sampled_timing_matches_python(native, version):
    """Outputs are 0 before the first step, then y_n = x_n, ku_n = k u_n; bit for bit the
    Python-float law; flip = 1 integrates -u."""
    us = np.random.default_rng(1).normal(size=300)
    p = native("integrator", version)
    assert list(p.get("y", "ku")) == [0.0, 0.0]
    assert np.array_equal(integrate(p, us), reference_integrator(us))
    q = native("integrator", version, params=dict(k=3.0, x_start=-1.0, flip=1))
    assert np.array_equal(integrate(q, us), reference_integrator(us, k=3.0, x=-1.0, sign=-1.0))


@pytest.mark.parametrize("version", [2, 3])
def test_source_timing_and_time_grid(native, version):
    """Initialization Mode shows sample(t_start) from the parameters set so far; after
    doStep(t_n, h) sample(t_n + h), with t snapped to t_start + k g: fmpy-style accumulated time
    gives exactly A sin(w k h) (and without the grid, A sin(w t_accumulated))."""
    p = native("sine", version, init=False)
    p.set(A=2.0)
    p.enter_init(start_time=0.25)
    assert list(p.get("y", "dy")) == [2.0 * math.sin(3.0 * 0.25), 2.0 * 3.0 * math.cos(3.0 * 0.25)]
    p.set(A=1.0)   # re-read in Initialization Mode: follows the new value
    assert p.get("y")[0] == math.sin(3.0 * 0.25)
    p.exit_init()
    t, snapped, exact = 0.25, [], []
    for k in range(1, 400):
        p.step(t, H)
        t += H                                                  # accumulated, like fmpy
        snapped.append(p.get("y")[0])
        exact.append(math.sin(3.0 * (0.25 + k * H)))
    assert snapped == exact
    assert t != 0.25 + 399 * H                                  # the snap mattered
    q = native("sine", version, params=dict(time_grid=0.0))
    t, ys, want = 0.0, [], []
    for k in range(200):
        q.step(t, H)
        t += H
        ys.append(q.get("y")[0])
        want.append(1.5 * math.sin(3.0 * t))
    assert ys == want


# ---------------------------------------------------------------- parameters

@pytest.mark.parametrize("version", [2, 3])
def test_tunable_gain_keeps_state(native, version):
    us = np.random.default_rng(2).normal(size=100)
    p = native("integrator", version)
    a = integrate(p, us[:50])
    p.set(k=5.0)
    b = integrate(p, us[50:], t0=50 * H)
    ref_a = reference_integrator(us[:50])
    x50 = ref_a[-1][0] + H * 2.0 * us[49]
    assert np.array_equal(a, ref_a)
    assert np.array_equal(b, reference_integrator(us[50:], k=5.0, x=x50))


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name, value, text", [
    ("k", 0.0, "k = 0.0 is out of range; allowed: > 0 and <= 10"),
    ("k", 10.5, "k = 10.5 is out of range; allowed: > 0 and <= 10"),
    ("k", math.nan, "k = nan is out of range; allowed: > 0 and <= 10"),
    ("flip", 2, "flip = 2 is out of range; allowed: >= 0 and <= 1"),
    ("x_start", math.inf, "x_start = inf is out of range; allowed: a finite number"),
])
def test_out_of_range_refused_by_the_setter(native, version, name, value, text):
    """The setter itself returns Error with the constructor's message, the old value is kept,
    and the instance is in the error state (next doStep refused) until Reset."""
    p = native("integrator", version, init=name == "k")
    if name == "k":
        integrate(p, [1.0, 2.0])
    assert status(p.set, **{name: value}) == ERROR
    assert text in p.messages(), p.messages()
    old = {"k": 2.0, "x_start": 0.5}.get(name)
    if old is not None:
        assert p.get(name)[0] == old
    if name == "k":
        assert status(p.step, 2 * H, H) == ERROR
    p.fmu.reset()
    p.enter_init()
    p.exit_init()
    us = [0.3, -0.2, 0.1]
    assert np.array_equal(integrate(p, us), reference_integrator(us))


@pytest.mark.parametrize("version", [2, 3])
def test_fixed_parameters_refused_after_initialisation(native, version):
    p = native("integrator", version)
    for name, value in (("x_start", 1.0), ("T", 0.02), ("flip", 1)):
        p.log.clear()
        assert status(p.set, **{name: value}) == ERROR
        assert "fixed parameter" in p.messages()
    us = [1.0, 1.0]
    assert np.array_equal(integrate(p, us), reference_integrator(us))  # still working


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_fails_the_step(native, version, bad):
    p = native("integrator", version)
    integrate(p, [1.0])
    p.set(u=bad)
    assert status(p.step, H, H) == ERROR
    assert "input u = " in p.messages() and "is not finite" in p.messages()
    assert status(p.step, H, H) == ERROR    # error state: refused until Reset


@pytest.mark.parametrize("version", [2, 3])
def test_non_finite_result_fails_the_step(native, version):
    """A finite input whose result overflows (k u = inf) fails the step, naming the output; the
    outputs keep the last good values."""
    p = native("integrator", version)
    integrate(p, [1.0])
    p.set(u=1e308)
    assert status(p.step, H, H) == ERROR
    assert "output ku became non-finite (inf) at t = 0.01 s" in p.messages(), p.messages()
    assert list(p.get("y", "ku")) == [0.5, 2.0]


# ---------------------------------------------------------------- FMU state, reset, instantiation

@pytest.mark.parametrize("version", [2, 3])
def test_fmu_state_roundtrip_restores_discrete_state(native, version):
    us = np.random.default_rng(5).normal(size=60)
    p = native("integrator", version)
    integrate(p, us[:30])
    s = p.fmu.getFMUState()
    a = integrate(p, us[30:], t0=30 * H)
    p.fmu.setFMUState(s)
    assert np.array_equal(integrate(p, us[30:], t0=30 * H), a)
    buf = p.fmu.serializeFMUState(s)
    q = native("integrator", version)
    s2 = q.fmu.deserializeFMUState(buf)
    q.fmu.setFMUState(s2)
    assert np.array_equal(integrate(q, us[30:], t0=30 * H), a)
    # corrupted anywhere, or truncated: refused, the instance goes on
    for i in (0, 70, len(buf) // 2, len(buf) - 9, len(buf) - 1):
        bad = bytearray(buf)
        bad[i] ^= 0x10
        q.log.clear()
        assert status(q.fmu.deserializeFMUState, bytes(bad)) == ERROR, i
        assert ("fmi2DeSerializeFMUstate" if version == 2 else "fmi3DeserializeFMUState") in q.messages()
    assert status(q.fmu.deserializeFMUState, buf[:-1]) == ERROR
    assert status(q.fmu.deserializeFMUState, b"") == ERROR
    q.fmu.setFMUState(s2)
    assert np.array_equal(integrate(q, us[30:], t0=30 * H), a)
    p.fmu.freeFMUState(s)
    q.fmu.freeFMUState(s2)


@pytest.mark.parametrize("version", [2, 3])
def test_reset_reproduces_a_fresh_instance(native, version):
    us = np.random.default_rng(6).normal(size=40)
    p = native("integrator", version, params=dict(x_start=3.0))
    p.set(k=7.0)
    a = integrate(p, us)
    p.fmu.reset()
    p.enter_init()
    assert p.get("k")[0] == 2.0 and p.get("x_start")[0] == 0.5  # exported start values
    p.exit_init()
    assert np.array_equal(integrate(p, us), reference_integrator(us))
    assert not np.array_equal(a, reference_integrator(us))


@pytest.mark.parametrize("version", [2, 3])
def test_wrong_guid_and_model_exchange_refused(native_fmus, fmi2_log_proxy, version):
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Model
    from fmpy.fmi3 import FMU3Model
    _, d, md = native_fmus["integrator", version]
    p = PlantInstance(version, "cs", d, md, log_proxy=fmi2_log_proxy, guid="{00000000-0000-0000-0000-000000000000}")
    # fmpy raises a bare Exception when fmi*Instantiate returns NULL: the type must be exactly
    # that (not a subclass such as OSError from loading the library) and the FMU must say why
    with pytest.raises(Exception, match="^Failed to instantiate") as refused:
        p.instantiate()
    assert refused.type is Exception
    assert "does not match" in p.messages()
    p.fmu.freeLibrary()
    me = (FMU2Model if version == 2 else FMU3Model)(guid=md.guid, unzipDirectory=d,
                                                    modelIdentifier=md.coSimulation.modelIdentifier)
    p.log.clear()       # p's logger (its library is freed, its callbacks live on) hears the ME refusal
    with pytest.raises(Exception, match="^Failed to instantiate") as refused:
        if version == 2:
            me.instantiate(callbacks=p._callbacks)
        else:
            me.instantiate(logMessage=p._log3)
    assert refused.type is Exception
    assert ("fmuType 0 is not provided" if version == 2 else "no model exchange interface") in p.messages()
    me.freeLibrary()


@pytest.mark.parametrize("version", [2, 3])
def test_unknown_value_reference_and_order(native, version):
    p = native("integrator", version, init=False)
    assert status(p.step, 0.0, H) == ERROR
    assert status(p.fmu.getReal if version == 2 else p.fmu.getFloat64, [9999]) == ERROR
    p.enter_init()
    p.exit_init()
    assert status(p.fmu.getReal if version == 2 else p.fmu.getFloat64, [9999]) == ERROR
    assert status(p.step, 0.5, H) == ERROR              # communication point off the FMU's time
    assert "differs from the FMU time" in p.messages()


@pytest.mark.parametrize("version", [2, 3])
def test_step_size_warning(native, version):
    p = native("integrator", version)
    p.step(0.0, 0.02)
    p.step(0.02, 0.02)
    warnings = [m for s, _, m in p.log if s == 1]
    assert len(warnings) == 1 and "differs from the sample period" in warnings[0]


def test_time_readable_in_fmi3(native):
    p = native("sine", 3)
    vr_time = max(v.valueReference for v in p.md.modelVariables)
    assert next(v for v in p.md.modelVariables if v.valueReference == vr_time).name == "time"
    p.step(0.0, H)
    t, y = p.fmu.getFloat64([vr_time, p.vr["y"]])
    assert t == H and y == 1.5 * math.sin(3.0 * H)
    assert status(p.fmu.setFloat64, [vr_time], [1.0]) == ERROR


# ---------------------------------------------------------------- the plant's FMI 3 time

def test_plant_fmi3_time_and_all_variables_after_init(plant):
    """An importer that reads every variable (time included) after initialisation, as the
    Reference-FMUs' fmusim does, gets OK and the current time; time cannot be set."""
    for kind in ("cs", "me"):
        p = plant(3, kind, init=False)
        floats = [v for v in p.md.modelVariables if v.type == "Float64"]
        ints = [v for v in p.md.modelVariables if v.type == "Int32"]
        time = next(v for v in floats if v.causality == "independent")
        p.enter_init(start_time=1.25)
        assert p.fmu.getFloat64([time.valueReference])[0] == 1.25
        p.exit_init()
        if kind == "me":
            p.fmu.updateDiscreteStates()
            p.fmu.enterContinuousTimeMode()
            p.fmu.setTime(1.5)
            t_now = 1.5
        else:
            p.fmu.doStep(1.25, H)
            t_now = 1.25 + H
        vals = p.fmu.getFloat64([v.valueReference for v in floats])
        assert vals[floats.index(time)] == t_now
        assert all(math.isfinite(x) for x in vals)
        assert p.fmu.getInt32([v.valueReference for v in ints]) == [8]
        assert status(p.fmu.setFloat64, [time.valueReference], [0.0]) == ERROR
        assert "independent variable" in p.messages()
