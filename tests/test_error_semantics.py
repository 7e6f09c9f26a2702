"""What the native FMU binaries do after an error (fmu_build/c/fmu_core.c), as docs/export.md
states it, for the plant and for a sampled (controller) FMU, FMI 2 and 3.

Two kinds of error:
- refused calls leave the instance as it was (mode and values): a call out of the state
  machine's order, an unknown value reference, a variable that cannot be set in this state
  (an output, a fixed parameter after initialisation), non-finite continuous states, a bad or
  corrupted FMU state, a value count that does not match (FMI 3). The instance goes on and
  gives the result a fresh one gives.
- sticky errors put it in the Error state: a failed doStep (step size <= 0 or not finite, a
  communication point off the FMU's time, a non-finite input, a state or output that became
  non-finite), a failed check (parameters at exitInitializationMode; in the sampled FMUs a
  parameter value out of range when it is set), NULL arrays in a get/set. In the Error
  state: get calls answer (the last values, nothing re-evaluated), every other call
  (set, doStep, terminate, get/set FMU state) is refused with "... must not be called in state
  Error"; Reset (or FreeInstance) leaves it, Reset giving the start values back.
"""

import zipfile
from ctypes import POINTER, c_double, c_size_t, c_uint, c_void_p

import numpy as np
import pytest

from test_plant_fmu import ERROR, H, random_inputs, raw, run, status

U = random_inputs(np.random.default_rng(7), 15)


def _fresh(plant, version, kind="cs"):
    return run(plant(version, kind), U) if kind == "cs" else None


@pytest.mark.parametrize("version", [2, 3])
def test_refused_calls_leave_the_plant_as_it_was(plant, version):
    p = plant(version, "cs")
    want = _fresh(plant, version)
    get_r = p.fmu.getReal if version == 2 else p.fmu.getFloat64
    set_r = p.fmu.setReal if version == 2 else p.fmu.setFloat64
    refused = [
        (p.enter_init, ()),                             # out of order
        (get_r, ([10_000],)),                           # unknown value reference
        (set_r, ([p.vr["x"]], [1.0])),                  # an output
        (set_r, ([p.vr["m0"]], [9.0])),                 # a fixed parameter after initialisation
        (set_r, ([p.vr["tau_R"], 10_000], [0.5, 0.5])),  # one bad reference: nothing stored
        (p.fmu.deserializeFMUState, (b"not a state",)),
    ]
    for call, args in refused:
        assert status(call, *args) == ERROR, call
    assert p.get("tau_R") == [0.0]
    assert np.array_equal(run(p, U), want)              # refused calls changed nothing
    assert "Error" not in p.messages()                  # never in the Error state


@pytest.mark.parametrize("version", [2, 3])
def test_non_finite_states_are_refused_and_left_unchanged(plant, version):
    m = plant(version, "me")
    x = m.get_states()
    with pytest.raises(Exception):
        m.set_states([float("nan")] * m.nx)
    assert np.array_equal(m.get_states(), x)
    m.set_states(x + 0.1)                               # and the instance still accepts states
    assert np.array_equal(m.get_states(), x + 0.1)


STICKY = {
    "zero step": lambda p: p.step(0.0, 0.0),
    "communication point off the FMU time": lambda p: p.step(0.5, H),
    "non-finite input": lambda p: (p.set(tau_R=float("nan")), p.step(0.0, H)),
}


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("what", sorted(STICKY))
def test_a_failed_step_is_sticky_until_reset(plant, version, what):
    p = plant(version, "cs")
    y0 = p.get("x", "y")
    assert status(STICKY[what], p) == ERROR
    p.log.clear()
    assert status(p.step, 0.0, H) == ERROR
    assert p.messages() == f"fmi{version}DoStep must not be called in state Error"
    assert status(p.set, tau_R=0.1) == ERROR
    assert status(p.fmu.terminate) == ERROR
    assert status(p.fmu.getFMUState) == ERROR
    assert p.get("x", "y") == y0                        # get calls still answer
    p.fmu.reset()                                       # Reset leaves the Error state
    p.initialize()
    assert np.array_equal(run(p, U), _fresh(plant, version))


@pytest.mark.parametrize("version", [2, 3])
def test_a_failed_parameter_check_is_sticky(plant, version):
    p = plant(version, "cs", init=False)
    p.set(dm=-1.0)                                      # out of range: checked when leaving init
    p.enter_init()
    assert status(p.exit_init) == ERROR
    assert p.messages() == "dm = -1 kg is out of range; allowed: [0, 1000]"
    assert status(p.step, 0.0, H) == ERROR and "state Error" in p.messages()
    p.fmu.reset()
    p.initialize()
    assert np.array_equal(run(p, U), _fresh(plant, version))


@pytest.mark.parametrize("version", [2, 3])
def test_null_arrays_are_sticky(plant, version):
    p = plant(version, "cs")
    get = raw(p, "GetReal" if version == 2 else "GetFloat64",
              [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double)] + [c_size_t] * (version == 3))
    assert get(p.fmu.component, None, 1, None, *([1] if version == 3 else [])) == ERROR
    assert status(p.step, 0.0, H) == ERROR and "state Error" in p.messages()


@pytest.fixture(scope="module")
def controller_unzipped(tmp_path_factory):
    """{version: (directory, ModelDescription)} of the native AFNTSMDC FMU (checks on set)."""
    from fmpy import extract, read_model_description
    from nwmr_cosim.export.fmus import export_controller
    out = {}
    for v in (2, 3):
        d = tmp_path_factory.mktemp(f"afntsmdc{v}")
        f = export_controller("AFNTSMDC", d / "A.fmu", fmi_version=v)
        with zipfile.ZipFile(f) as z:
            assert "sources/sampled_casadi.c" in z.namelist()
        u = extract(str(f), unzipdir=str(d / "x"))
        out[v] = (u, read_model_description(u))
    return out


@pytest.mark.slow       # builds a native controller FMU (FMI 2 and 3) first
@pytest.mark.parametrize("version", [2, 3])
def test_sampled_fmu_out_of_range_value_is_sticky_and_a_fixed_one_is_not(plant, controller_unzipped, version):
    c = plant(version, "cs", unzipped=controller_unzipped[version])
    assert status(c.set, period=0.02) == ERROR          # fixed after initialisation: refused only
    assert "fixed parameter" in c.messages()
    c.step(0.0, H)                                      # still steps
    c.log.clear()
    assert status(c.set, rho=1.5) == ERROR               # out of range: sticky
    assert c.messages().startswith("rho = 1.5 is out of range; allowed: > 0 and < 1")
    assert status(c.step, H, H) == ERROR
    assert f"fmi{version}DoStep must not be called in state Error" in c.messages()
    assert c.get("rho") == [float(next(v.start for v in controller_unzipped[version][1].modelVariables
                                       if v.name == "rho"))]   # the refused value was not stored
