"""Co-simulation master: bit-for-bit against a hand-written fmpy loop, t = n*h, reset between
runs, FMU errors with the FMU's log, divergence, sensor and actuator options."""

import math
from fractions import Fraction

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from nwmr_cosim.controllers import make_controller
from nwmr_cosim.core.errors import FMUError, UserError
from nwmr_cosim.sim.master import OUTPUTS, Master, ZeroController, time_at
from nwmr_cosim.fmi.plant import bundled_fmu
from nwmr_cosim.scenario.scenario import Disturbance, SensorSpec, disturbance_signals
from nwmr_cosim.laws.trajectories import make_trajectory


@pytest.fixture(scope="module", params=[2, 3])
def master(request):
    m = Master(fmi_version=request.param)
    yield m
    m.close()


@pytest.fixture(scope="module")
def master2():
    m = Master(fmi_version=2)
    yield m
    m.close()


def reference_loop(fmi_version, ctrl, traj, N, h, params, offset, F, T):
    """The plain fmpy for-loop the master must reproduce bit for bit."""
    path = bundled_fmu(fmi_version=fmi_version)
    md = read_model_description(path)
    unzip = extract(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ref0 = traj.sample(0.0)
    params = dict(params, x0=ref0.x + offset[0], y0=ref0.y + offset[1], phi0=ref0.phi + offset[2])
    ins = [vr[k] for k in ("tau_R", "tau_L", "F_d", "T_d")]
    outs = [vr[k] for k in OUTPUTS]
    pv = [vr[k] for k in params]
    vals = [float(v) for v in params.values()]
    if fmi_version == 2:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ref")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0, stopTime=N * h)
        fmu.setReal(pv, vals)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        get, put = fmu.getReal, fmu.setReal
    else:
        fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ref")
        fmu.instantiate()
        fmu.setFloat64(pv, vals)
        fmu.enterInitializationMode(startTime=0.0, stopTime=N * h)
        fmu.exitInitializationMode()
        get, put = fmu.getFloat64, fmu.setFloat64
    ctrl.reset()
    Y = [get(outs)]
    U = []
    for n in range(N):
        t = n * h
        y = Y[-1]
        tR, tL = ctrl.step(t, y[0], y[1], y[2], y[3], y[4], traj.sample(t))
        put(ins, [tR, tL, F[n], T[n]])
        fmu.doStep(t, h)
        Y.append(get(outs))
        U.append((tR, tL))
    fmu.terminate()
    fmu.freeInstance()
    return np.array(Y), np.array(U)


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_master_matches_hand_written_fmpy_loop_bit_for_bit(fmi_version):
    traj = make_trajectory("circle")
    h, N = 0.01, 300
    t = h * np.arange(N + 1)
    F, T = disturbance_signals([Disturbance("halfsine", "both", 6.0, 1.0, 1.5, 1.0)], t)
    params = {"dm": 3.6, "dI": 0.01}
    offset = (-0.1, -0.1, 0.0)
    Y, U = reference_loop(fmi_version, make_controller("AFNTSMDC"), traj, N, h, params, offset, F, T)
    with Master(fmi_version=fmi_version) as m:
        # a first, different run: the reset must leave no trace in the second one
        m.run(make_controller("CKC"), traj, 1.0)
        res = m.run(make_controller("AFNTSMDC"), traj, N * h, step=h, parameters=params,
                    offset=offset, disturbance=(F, T))
    assert res.ok
    got = np.column_stack([res.outputs[k] for k in OUTPUTS])
    assert got.shape == Y.shape
    assert np.array_equal(got, Y)                     # bit for bit
    assert np.array_equal(res.inputs["tau_R"][:N], U[:, 0])
    assert np.array_equal(res.inputs["tau_L"][:N], U[:, 1])
    assert np.array_equal(res.inputs["F_d"], F)
    assert np.max(np.abs(F)) == pytest.approx(6.0, abs=1e-9)


def test_time_at_is_one_rounding_of_n_times_h_after_1e5_steps():
    h = 0.01
    acc = 0.0
    exact_h = Fraction(h)                             # the double h, exactly
    for n in range(10**5 + 1):
        t = time_at(n, h)
        if n % 997 == 0 or n == 10**5:
            assert t == float(Fraction(n) * exact_h)  # correctly rounded n*h: no drift
        if n < 10**5:
            acc += h
    assert time_at(10**5, h) == 1000.0
    assert acc != time_at(10**5, h)                   # accumulating t += h would drift
    assert abs(acc - 1000.0) > 1e-10
    assert time_at(3, 0.1, t0=1.0) == 1.0 + 3 * 0.1


@pytest.mark.slow
def test_run_of_1e5_steps_uses_t_equal_n_h(master2):
    h = 0.01
    N = 10**5
    res = master2.run(ZeroController(), make_trajectory("circle"), N * h, step=h,
                      record_diagnostics=False)
    assert res.ok and res.n_steps == N and len(res.t) == N + 1
    assert res.t[-1] == time_at(N, h) == 1000.0
    assert np.array_equal(res.t, np.arange(N + 1) * h)   # every doStep time was n*h


def test_fmu_error_carries_the_fmu_log_and_reset_recovers(master):
    traj = make_trajectory("circle")
    res = master.run(make_controller("CKC"), traj, 0.5, parameters={"m0": -1.0})
    assert res.status == "failed"
    assert res.fail_time == 0.0
    assert "m0" in res.fail_reason and "out of range" in res.fail_reason   # the FMU's own words
    assert "m0" in master.log_text()
    ok = master.run(make_controller("CKC"), traj, 0.5)
    assert ok.ok and len(ok.t) == 51


def test_fmu_error_exception_type(master2):
    with pytest.raises(FMUError) as ei:
        master2._status("fmi2DoStep", 3, 1.25)
    assert "t = 1.25 s" in str(ei.value)


def test_nan_disturbance_makes_dostep_fail_at_that_time(master):
    n = 101
    F = np.zeros(n)
    F[40] = np.nan
    res = master.run(make_controller("CKC"), make_trajectory("circle"), 1.0,
                     disturbance=(F, np.zeros(n)))
    assert res.status == "failed"
    assert res.fail_time == pytest.approx(0.40)
    assert "F_d" in res.fail_reason
    assert len(res.t) == 41 and np.all(np.isfinite(res.outputs["x"]))


class _Bad:
    name, period = "BAD", 0.01

    def __init__(self, when):
        self.when = when

    def reset(self):
        pass

    def step(self, t, x, y, phi, v, omega, ref):
        return (math.inf if t >= self.when else 0.1), 0.0

    def diagnostics(self):
        return {}


def test_non_finite_controller_output_marks_run_failed(master):
    res = master.run(_Bad(0.25), make_trajectory("circle"), 1.0)
    assert res.status == "failed" and res.fail_time == pytest.approx(0.25)
    assert "non-finite" in res.fail_reason


class _Recorder:
    """Records what the controller is given; constant torques."""
    name, period = "REC", 0.01

    def __init__(self, tau=(0.2, 0.1)):
        self.tau = tau
        self.seen = []

    def reset(self):
        self.seen = []

    def step(self, t, x, y, phi, v, omega, ref):
        self.seen.append((t, x, y, phi, v, omega))
        return self.tau

    def diagnostics(self):
        return {"k": float(len(self.seen))}


def test_one_sample_delay(master2):
    c = _Recorder()
    res = master2.run(c, make_trajectory("circle"), 0.5, sensor=SensorSpec(delay_steps=1))
    seen = np.array(c.seen)
    assert np.array_equal(seen[1:, 1], res.outputs["x"][:-2])   # x(t_{n-1}) at step n
    assert seen[0, 1] == res.outputs["x"][0]
    assert np.array_equal(res.diagnostics["k"][:50], np.arange(1, 51))


def test_sensor_noise_is_seeded(master2):
    traj = make_trajectory("circle")
    runs = []
    for seed in (1, 1, 2):
        c = _Recorder()
        master2.run(c, traj, 1.0, sensor=SensorSpec(seed=seed, noise_pos=0.01))
        runs.append(np.array(c.seen))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    c = _Recorder()
    res = master2.run(c, traj, 1.0, sensor=SensorSpec(seed=3, noise_pos=0.01))
    dx = np.array(c.seen)[:, 1] - res.outputs["x"][:-1]
    assert 0.005 < np.std(dx) < 0.02
    assert np.array_equal(np.array(c.seen)[:, 5], res.outputs["omega"][:-1])  # omega noise off


def test_encoder_quantisation_odometry(master2):
    c = _Recorder(tau=(0.3, 0.2))
    res = master2.run(c, make_trajectory("circle"), 1.0, offset=(0, 0, 0),
                      sensor=SensorSpec(encoder_cpr=2000))
    seen = np.array(c.seen)
    q = 2 * math.pi / 2000
    r, b, h = 0.042, 0.186, 0.01
    # measured speeds are combinations of whole encoder counts
    counts = seen[1:, 4] * 2 * h / (r * q)          # dR + dL in counts
    assert np.allclose(counts, np.round(counts), atol=1e-6)
    assert not np.array_equal(seen[:, 1], res.outputs["x"][:-1])
    assert np.max(np.abs(seen[:, 1] - res.outputs["x"][:-1])) < 5e-3
    assert res.measured is not None and len(res.measured["x"]) == len(res.t)


def test_torque_saturation(master2):
    res = master2.run(_Recorder(tau=(2.0, -3.0)), make_trajectory("circle"), 0.2, torque_limit=0.5)
    assert np.all(res.inputs["tau_R"] == 0.5) and np.all(res.inputs["tau_L"] == -0.5)


def test_fmu_lacking_contract_variables_is_a_user_error():
    with pytest.raises(UserError, match=r"lacks the contract variables tau_R \(as 'torqueRight'\)"):
        Master(fmi_version=2, names={"tau_R": "torqueRight"})
    with pytest.raises(UserError, match="not contract variables"):
        Master(fmi_version=2, names={"nope": "x"})


def test_fmu_with_contract_names_of_the_wrong_causality_is_a_user_error(tmp_path):
    # the names are there, but mapped onto variables the loop cannot use that way
    with pytest.raises(UserError, match=r"wrong causality: tau_R \('omega_L' is output, needs input\)"):
        Master(fmi_version=2, names={"tau_R": "omega_L", "omega_L": "tau_R"})   # a swap
    with pytest.raises(UserError, match=r"x \('m0' is parameter, needs output\)"):
        Master(fmi_version=2, names={"x": "m0", "m0": "x"})
    with pytest.raises(UserError, match="is a directory"):
        Master(str(tmp_path))


def _renamed_fmu(tmp_path, fmi_version, old, new):
    """A copy of the bundled plant whose modelDescription calls `old` `new` (same C code)."""
    import zipfile
    src = bundled_fmu(fmi_version=fmi_version)
    dst = tmp_path / f"renamed{fmi_version}.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(f'name="{old}"'.encode(), f'name="{new}"'.encode())
            zout.writestr(item, data)
    return str(dst)


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_other_fmu_with_a_name_map(tmp_path, fmi_version):
    path = _renamed_fmu(tmp_path, fmi_version, "tau_R", "torqueRight")
    with pytest.raises(UserError, match="lacks the contract variables tau_R"):
        Master(path)
    traj = make_trajectory("circle")
    with Master(path, names={"tau_R": "torqueRight"}) as m:
        assert m.fmi_version == fmi_version
        a = m.run(make_controller("CKC"), traj, 1.0, offset=(-0.1, -0.1, 0.0))
    with Master(fmi_version=fmi_version) as m:
        b = m.run(make_controller("CKC"), traj, 1.0, offset=(-0.1, -0.1, 0.0))
    assert a.ok and np.array_equal(a.outputs["x"], b.outputs["x"])


@pytest.mark.slow
def test_fmi2_log_goes_to_its_own_master_and_survives_a_freed_one():
    """fmpy's FMI 2 logger proxy holds one process-wide logger; the master must route each
    instance's messages to its owner and never call into a freed callback (a segfault)."""
    import subprocess
    import sys
    code = (
        "import gc\n"
        "from nwmr_cosim.sim.master import Master\n"
        "m1 = Master(); m2 = Master(); f = m1._fmu\n"
        "def bad():\n"
        "    try: f.doStep(123.0, -1.0)\n"
        "    except Exception: pass\n"
        "bad()\n"
        "assert 'DoStep must not be called' in m1.log_text(), m1.log_text()\n"
        "assert m2.log_text() == '', m2.log_text()\n"
        "m2.close(); del m2; gc.collect()\n"
        "bad()\n"
        "assert m1.log_text().count('DoStep must not be called') == 2\n"
        "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


def test_plant_trampoline_and_python_calls_give_the_same_runs(master):
    """The loop's plant step through trampoline.nwmr_plant_step (one ctypes call) and the same
    three calls made from Python (the path without a C compiler) agree bit for bit: a full run
    with a payload and a disturbance, and a run whose doStep fails (NaN F_d at t = 0.40 s)."""
    from nwmr_cosim.fmi import trampoline
    assert trampoline.functions() is not None          # gcc is there: the C path is tested
    n = 201
    F = np.sin(np.arange(n) * 0.05)
    bad = F.copy()
    bad[40] = np.nan
    traj = make_trajectory("circle")
    got = {}
    try:
        for fast in (True, False):
            master._loop.fast = fast
            ok = master.run(make_controller("AFNTSMDC"), traj, 2.0, parameters={"dm": 3.6},
                            offset=(-0.1, -0.1, 0.0), disturbance=(F, -0.5 * F))
            failed = master.run(make_controller("CKC"), traj, 2.0, disturbance=(bad, 0 * F))
            got[fast] = (ok, failed)
    finally:
        master._loop.fast = True
    (a, fa), (b, fb) = got[True], got[False]
    assert a.ok and b.ok and np.ptp(a.outputs["x"]) > 0.1
    for k in a.outputs:
        assert np.array_equal(a.outputs[k], b.outputs[k]), k
    for k in a.diagnostics:
        assert np.array_equal(a.diagnostics[k], b.diagnostics[k]), k
    assert np.array_equal(a.inputs["tau_R"], b.inputs["tau_R"])
    assert fa.status == fb.status == "failed"
    assert fa.fail_time == fb.fail_time == pytest.approx(0.40)
    assert fa.fail_reason == fb.fail_reason and "DoStep" in fa.fail_reason
    assert np.array_equal(fa.outputs["x"], fb.outputs["x"]) and len(fa.t) == 41


def test_loop_refuses_a_recorder_the_c_step_would_overrun(master2):
    """LoopEngine checks the recorder's shape before the C writes into it."""
    from nwmr_cosim.sim.engine import uniform_clock
    loop = master2._loop
    times, steps = uniform_clock(10, 0.01)
    Y = np.zeros((5, loop.n_out))                       # needs 11 rows
    with pytest.raises(ValueError, match="recorder: Y needs"):
        loop.run(ZeroController(), [None] * 11, np.zeros(11), Y, np.zeros((11, 4)),
                 times, steps)


def test_loop_refuses_a_read_only_recorder(master2, tmp_path):
    """The C plant step writes Y through its address, past numpy's read-only flag: a read-only
    Y (a frozen array; a file mapped read-only, where the write is a SIGSEGV) is refused."""
    from nwmr_cosim.sim.engine import uniform_clock
    loop = master2._loop
    times, steps = uniform_clock(10, 0.01)
    Y = np.zeros((11, loop.n_out))
    master2._setup(0.0, 0.1, {})
    loop.read_outputs(Y, 0, 0.0)
    Y.flags.writeable = False
    before = Y.copy()
    with pytest.raises(ValueError, match="Y: a writeable array is needed"):
        loop.run(ZeroController(), [None] * 11, np.zeros(11), Y, np.zeros((11, 4)),
                 times, steps)
    assert np.array_equal(Y, before)


@pytest.mark.parametrize("status", [3, 5, 17, 32, 100, 2**31 - 1])
def test_any_error_status_of_the_plant_is_reported_as_that_call_and_status(status):
    """The plant step's C (and its Python twin) encode the failing call and the FMU's status in
    one int: a status above 15 must not pass for another call (17: a doStep error read as a
    get-real Warning and ignored), for the terminate request (32 -> 64) or crash the decoding
    (100: KeyError). A fake FMI 2 plant (ctypes callbacks) whose doStep returns `status` at
    t = 0.03 s: the run fails there, naming fmi2DoStep and the status, on both paths."""
    import ctypes
    from nwmr_cosim.fmi.instance import FMUInstance, STATUS_LABELS
    from nwmr_cosim.sim.engine import LoopEngine, uniform_clock

    io = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                          ctypes.c_void_p)
    calls = []

    def do_step(comp, t, h, flag):
        calls.append(t)
        return status if abs(t - 0.03) < 1e-9 else 0

    class Fake:
        fmi_version = 2
        component = 12345                     # never dereferenced by the fake functions
        check = FMUInstance.check

        def __init__(self):
            self.raw = {"set": io(lambda *a: 0), "get": io(lambda *a: 0),
                        "step": ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double,
                                                 ctypes.c_double, ctypes.c_int)(do_step)}

        def raw_functions(self):
            return self.raw

        def log_text(self, last=None):
            return ""

    times, steps = uniform_clock(10, 0.01)
    shown = min(status, 2**28)                # the code caps the status (no int overflow)
    label = STATUS_LABELS.get(shown, f"status {shown}")
    for fast in (True, False):
        calls.clear()
        loop = LoopEngine(Fake(), [0, 1, 2, 3], [4, 5, 6, 7, 8], [0, 1, 2, 3, 4])
        loop.fast = fast
        out = loop.run(ZeroController(), [None] * 11, np.zeros(11), np.zeros((11, 5)),
                       np.zeros((11, 4)), times, steps)
        assert out.fail_time == pytest.approx(0.03) and len(calls) == 4, (fast, out, calls)
        assert out.n_done == 3
        assert out.reason.startswith(f"fmi2DoStep returned {label} at t = 0.03 s"), out.reason


@pytest.mark.parametrize("struct", ["plant_ctx", "ctrl_ctx", "loop_ctx"])
def test_the_ctypes_contexts_have_the_c_structs_layout(struct, tmp_path):
    """trampoline.PlantCtx / CtrlCtx / LoopCtx mirror the C structs field by field: the same offsets
    and size as gcc gives them on this machine (a field reordered or retyped on one side only
    would have the C read the wrong memory)."""
    import ctypes
    import shutil
    import subprocess
    from nwmr_cosim.fmi import trampoline
    if shutil.which("gcc") is None:
        pytest.skip("no gcc: the trampoline is not used")
    cls = {"plant_ctx": trampoline.PlantCtx, "ctrl_ctx": trampoline.CtrlCtx,
           "loop_ctx": trampoline.LoopCtx}[struct]
    cnames = {"inp": "in"}                 # `in` is a Python keyword
    fields = [cnames.get(f, f) for f, _ in cls._fields_]
    prints = "".join(f'printf("%zu\\n", offsetof({struct}, {f}));\n' for f in fields)
    src = tmp_path / "layout.c"
    src.write_text("#include <stdio.h>\n" + trampoline._C
                   + f"int main(void) {{\n{prints}printf(\"%zu\\n\", sizeof({struct}));\n"
                   "return 0; }\n")
    exe = tmp_path / "layout"
    subprocess.run(["gcc", "-std=c99", "-o", str(exe), str(src), "-lm"], check=True, timeout=120,
                   capture_output=True)
    got = [int(x) for x in subprocess.run([str(exe)], capture_output=True, text=True,
                                          check=True, timeout=60).stdout.split()]
    want = [getattr(cls, f).offset for f, _ in cls._fields_] + [ctypes.sizeof(cls)]
    assert got == want, list(zip(fields + ["sizeof"], got, want))
