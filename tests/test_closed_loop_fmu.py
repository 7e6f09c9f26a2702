"""The closed loop as one native FMU (issue 19): fmu_build.loop_fmu, nwmr_cosim.export.closed_loop / nwmr_cosim.sim.whole_run.

Checked against independent things, bit for bit (numpy.array_equal, no tolerance):
- an exported closed-loop FMU (FMI 2 and 3), stepped by fmpy one controller period at a time,
  against ``nwmr-cosim run`` of the same scenario (runner.run_master: the master's loop, with the
  Python controller and with the native controller FMU): plant outputs, reference, tracking
  errors, applied torques and disturbance, measurements and diagnostics, for the four
  controllers; with coupling = 1 (Jacobi) against ``sim.delayed.delayed_loop(coupling="container")``;
- the whole native run in one C call (``run_native``, what ``--backend native`` runs now)
  against the master's native path it replaces (``run_master(..., "native")``), for the four
  controllers x the paper's three experiments, FMI 2 and 3, and sensor scenarios (encoder
  odometry, delay, noise, torque limit, disturbances);
- FMU state get/set/serialise and Reset reproduce the outputs of an uninterrupted run;
- the project's plain C host (tests/c_host/fmu_runner, no libpython) prints the same outputs as
  fmpy; tests/c_host/fmi_fuzz finds nothing under valgrind (1000 random cycles, FMI 2 and 3);
- libcosim (FMI 2) and ecos (FMI 2 and 3) step it to the same values as fmpy; `fmpy compile`
  rebuilds it from sources/ to the same values.
"""

import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from nwmr_cosim.sim import runner
from nwmr_cosim.sim.scoring import run_metrics
from nwmr_cosim.export.closed_loop import export_closed_loop, supports
from nwmr_cosim.sim.whole_run import run_native
from nwmr_cosim.controllers import CONTROLLERS
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.fmi.instance import open_fmu
from nwmr_cosim.scenario.files import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CTRLS = list(CONTROLLERS)
SENSOR_TOML = """
name = "sensor_det"
description = "encoder odometry, one-sample delay, torque limit, a torque step"
duration = 6.0
controllers = ["CKC", "RSMKC", "CSMDC", "AFNTSMDC"]
[trajectory]
name = "figure_eight"
params = { size = 0.60, omega = 0.35 }
[initial_offset]
x = -0.05
y = 0.05
phi = 0.1
[plant]
dm = 1.2
[sensor]
encoder_cpr = 2048
delay_steps = 1
[actuator]
torque_limit = 1.5
[[disturbances]]
kind = "step"
channel = "T_d"
amplitude = -0.3
t_start = 2.0
[[disturbances]]
kind = "halfsine"
channel = "both"
amplitude = 2.0
frequency = 1.0
t_start = 3.0
t_end = 3.5
"""


@pytest.fixture(scope="module")
def sensor_toml(tmp_path_factory):
    p = tmp_path_factory.mktemp("scen") / "sensor_det.toml"
    p.write_text(SENSOR_TOML)
    return str(p)


def _scenario(spec, duration=None):
    sc = load_scenario(spec)
    sc.validate()
    return sc.with_duration(duration) if duration else sc


def _master(version):
    return runner.master_for(None, version)


def _eq(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


def _step_fmu(path, n_steps, h, k=1):
    """Outputs of the FMU after initialisation and after each doStep(n h, k h) (fmpy)."""
    inst = open_fmu(path, "cs", "loop")
    try:
        inst.initialize(0.0, None, {})
        outs = [v.name for v in inst.model_description.modelVariables if v.causality == "output"]
        vrs = [inst.vr(n) for n in outs]
        rows = [inst.get_real(vrs)]
        for n in range(0, n_steps, k):
            inst.do_step(n * h, k * h)
            rows.append(inst.get_real(vrs))
        inst.terminate()
        return outs, np.array(rows)
    finally:
        inst.close()


def _check_against_run(outs, rows, res):
    """FMU rows (row j: after j periods) against a RunResult, every column."""
    col = {n: rows[:, i] for i, n in enumerate(outs)}
    N = res.n_steps
    assert rows.shape[0] == N + 1 and res.ok
    checked = 0
    for k, v in res.outputs.items():
        assert _eq(col[k], v), k
        checked += 1
    for k, v in res.reference.items():
        assert _eq(col[k], v), k
        checked += 1
    for k, v in res.errors.items():
        assert _eq(col[k], v), k
        checked += 1
    for k, v in res.inputs.items():       # applied over period n: the FMU shows it after it
        assert _eq(col[k][1:], v[:N]), k
        assert col[k][0] == 0.0
        checked += 1
    for k, v in res.diagnostics.items():
        assert _eq(col["diag_" + k][1:], v[:N]), k
        checked += 1
    if res.measured is not None:
        for k, v in res.measured.items():
            assert _eq(col[k + "_meas"][1:], v[:N]), k
            checked += 1
    assert checked >= 11 + 5 + 3 + 4 + len(res.diagnostics)


def _export(tmp_path, spec, ctrl, version, **kw):
    return export_closed_loop(spec, tmp_path / f"loop_{ctrl}_{version}.fmu", ctrl, version, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_exported_sensor_loop_equals_run(tmp_path, sensor_toml, version):
    """Deterministic sensor stage, torque limit and disturbances: the exported FMU stepped by
    fmpy equals the master's run with the Python controller and with the native one."""
    sc = _scenario(sensor_toml)
    path = _export(tmp_path, sensor_toml, "AFNTSMDC", version)
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    assert "sources/closed_loop_casadi.c" in names and not any(n.endswith(".fmu") for n in names)
    outs, rows = _step_fmu(path, sc.n_steps, sc.step)
    m = _master(version)
    for backend in ("python", "native"):
        res = runner.run_master(m, sc, "AFNTSMDC", backend)
        assert res.measured is not None and min(np.abs(res.inputs["tau_R"])) <= 1.5
        _check_against_run(outs, rows, res)
    # doStep over 5 periods at once lands on the same samples
    outs5, rows5 = _step_fmu(path, sc.n_steps, sc.step, k=5)
    assert _eq(rows5, rows[::5])


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("ctrl", CTRLS)
def test_exported_offset_loop_equals_run(tmp_path, ctrl, version):
    sc = _scenario("offset")
    path = _export(tmp_path, "offset", ctrl, version)
    outs, rows = _step_fmu(path, sc.n_steps, sc.step)
    m = _master(version)
    for backend in ("python", "native"):
        _check_against_run(outs, rows, runner.run_master(m, sc, ctrl, backend))


@pytest.mark.parametrize("version", [2, 3])
def test_jacobi_coupling_equals_delayed_loop(tmp_path, version):
    from nwmr_cosim.controllers import make_controller
    from nwmr_cosim.sim.delayed import delayed_loop
    from nwmr_cosim.laws.trajectories import make_trajectory
    sc = _scenario("disturbance", duration=8.0)
    path = _export(tmp_path, "disturbance", "CKC", version, coupling="jacobi")
    outs, rows = _step_fmu(path, sc.n_steps, sc.step)
    col = {n: rows[:, i] for i, n in enumerate(outs)}
    want = delayed_loop(make_controller("CKC", period=sc.step), make_trajectory(sc.trajectory, **sc.trajectory_params),
                        sc.duration, sc.step, parameters=sc.plant, offset=sc.initial_offset,
                        coupling="container", disturbances=sc.disturbances)
    for k, v in want.outputs.items():
        assert _eq(col[k], v), k
    for k, v in want.torques.items():
        assert _eq(col[k][1:], v[:sc.n_steps]), k
    # and it is not the Gauss-Seidel loop
    gs = runner.run_master(_master(version), sc, "CKC", "python")
    assert not _eq(col["x"], gs.outputs["x"])


def test_refusals_are_one_line(tmp_path):
    noisy = ROOT / "examples" / "sensors_figure_eight.toml"
    spline = tmp_path / "spline.toml"
    spline.write_text('name = "sp"\n[trajectory]\nname = "spline"\n'
                      'params = { waypoints = [[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]], speed = 0.3 }\n')
    for spec, ctrl, kw, words in ((str(noisy), "CKC", {}, "sensor noise"),
                                  (str(spline), "CKC", {}, "allowed: circle, line, figure_eight"),
                                  ("offset", "NOPE", {}, "allowed: CKC"),
                                  ("offset", "CKC", {"fmi_version": 1}, "allowed: 2, 3"),
                                  ("offset", "CKC", {"coupling": "x"}, "allowed: gauss-seidel, jacobi")):
        with pytest.raises(UserError) as e:
            export_closed_loop(spec, tmp_path / "x.fmu", ctrl, **kw)
        assert words in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(UserError, match="must end in .fmu"):
        export_closed_loop("offset", tmp_path / "x.zip", "CKC")


@pytest.mark.slow
def test_cli_export_container_writes_the_closed_loop_fmu(tmp_path, capsys):
    from fmpy import read_model_description
    from nwmr_cosim.cli import main
    out = tmp_path / "load.fmu"
    assert main(["export-container", "load", "-o", str(out), "--controller", "ckc", "--fmi-version", "2"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    md = read_model_description(str(out))
    var = {v.name: v for v in md.modelVariables}
    assert md.fmiVersion == "2.0" and md.coSimulation.modelIdentifier == "NWMRLoop_load_CKC"
    assert float(var["dm"].start) == 3.6 and float(var["dI"].start) == 0.01
    assert int(var["coupling"].start) == 0 and "controller.kP" in var and "plant.dm" not in var
    with zipfile.ZipFile(out) as z:
        assert not any(n.endswith(".fmu") or "container" in n for n in z.namelist())
    out3 = tmp_path / "j.fmu"
    assert main(["export-container", "offset", "-o", str(out3), "--coupling", "jacobi"]) == 0
    md3 = read_model_description(str(out3))
    assert md3.fmiVersion == "3.0" and int({v.name: v for v in md3.modelVariables}["coupling"].start) == 1
    capsys.readouterr()
    for args, text in ((["--backend", "pythonfmu"], "needs --container fmpy"),
                       (["--container", "fmpy", "--coupling", "gauss-seidel"], "allowed: jacobi")):
        assert main(["export-container", "offset", "-o", str(tmp_path / "r.fmu")] + args) == 2
        err = capsys.readouterr().err.strip()
        assert text in err and "\n" not in err, err
    assert not (tmp_path / "r.fmu").exists()


@pytest.mark.slow
def test_state_serialisation_and_reset_reproduce_the_run(tmp_path):
    sc = _scenario("load", duration=2.0)
    path = _export(tmp_path, "load", "AFNTSMDC", 3)
    outs, want = _step_fmu(path, sc.n_steps, sc.step)
    h = sc.step
    inst = open_fmu(path, "cs", "loop")
    try:
        vrs = [inst.vr(n) for n in outs]
        for _ in range(2):          # the second time after Reset
            inst.initialize(0.0, None, {})
            for n in range(100):
                inst.do_step(n * h, h)
            s = inst.get_state()
            blob = inst.serialize_state(s)
            for n in range(100, 150):
                inst.do_step(n * h, h)
            assert _eq(inst.get_real(vrs), want[150])
            inst.set_state(s)
            for n in range(100, 200):
                inst.do_step(n * h, h)
            assert _eq(inst.get_real(vrs), want[200])
            s2 = inst.deserialize_state(blob)
            inst.set_state(s2)
            inst.do_step(100 * h, h)
            assert _eq(inst.get_real(vrs), want[101])
            inst.free_state(s)
            inst.free_state(s2)
            inst.reset()
    finally:
        inst.close()


class _Retuned:
    """A controller FMU whose tunable gains change from sample n_at on (set_parameters), in the
    master's loop: the independent side of the closed-loop FMU's tunable gains."""

    def __init__(self, fc, n_at, h, values):
        self.fc, self.n_at, self.h, self.values = fc, n_at, h, values
        self.name, self.period = fc.name, fc.period

    def reset(self):
        self.fc.reset()
        self.done = False

    def step(self, t, *args):
        if not self.done and t >= self.n_at * self.h - 1e-12:
            self.fc.set_parameters(**self.values)
            self.done = True
        return self.fc.step(t, *args)

    def diagnostics(self):
        return self.fc.diagnostics()


@pytest.mark.slow
def test_tunable_gains_change_between_steps_as_in_the_controller_fmu(tmp_path):
    """A tunable gain set between doSteps applies from the next sample on, the state kept: the
    exported loop equals the master's loop whose controller FMU gets the same set_parameters."""
    sc = _scenario("offset", duration=2.0)
    path = _export(tmp_path, "offset", "CKC", 2)
    new = {"kP": 12.0, "ke2": 2.5}
    inst = open_fmu(path, "cs", "loop")
    try:
        inst.initialize(0.0, None, {})
        outs = [v.name for v in inst.model_description.modelVariables if v.causality == "output"]
        vrs = [inst.vr(n) for n in outs]
        rows = [inst.get_real(vrs)]
        for n in range(sc.n_steps):
            if n == 100:
                inst.set_real([inst.vr(f"controller.{k}") for k in new], list(new.values()))
            inst.do_step(n * sc.step, sc.step)
            rows.append(inst.get_real(vrs))
        from nwmr_cosim.core.errors import FMUError
        with pytest.raises(FMUError):           # a fixed parameter stays fixed
            inst.set_real([inst.vr("dm")], [1.0])
    finally:
        inst.close()
    rows = np.array(rows)
    m = _master(2)
    fc, traj = runner.make_run_objects(sc, "CKC", "native", 2)
    refs, _ = runner._run_inputs(sc, traj)
    res = m.run(_Retuned(fc, 100, sc.step, new), traj, sc.duration, step=sc.step, parameters=sc.plant,
                offset=sc.initial_offset, references=refs)
    _check_against_run(outs, rows, res)
    plain = runner.run_master(m, sc, "CKC", "native")
    assert _eq(plain.outputs["x"][:101], res.outputs["x"][:101]) and not _eq(plain.outputs["x"], res.outputs["x"])


def test_bad_parameter_and_step_are_refused(tmp_path):
    from nwmr_cosim.core.errors import FMUError
    path = _export(tmp_path, "offset", "CKC", 2)
    inst = open_fmu(path, "cs", "loop", logging_on=True)
    try:
        with pytest.raises(FMUError):
            inst.initialize(0.0, None, {"m0": -1.0})
        assert "m0 = -1.0 is out of range; allowed: >= 0.001 and <= 1000" in inst.log_text()
        inst.reset()
        inst.initialize(0.0, None, {})
        with pytest.raises(FMUError):
            inst.do_step(0.0, 0.015)
        assert "allowed: a whole multiple of the loop period 0.01" in inst.log_text()
    finally:
        inst.close()


# ---- whole native runs ----------------------------------------------------------------------

def _same_result(a, b):
    assert (a.status, a.fail_time, a.n_steps) == (b.status, b.fail_time, b.n_steps)
    assert _eq(a.t, b.t)
    for grp in ("outputs", "inputs", "reference", "errors", "diagnostics"):
        A, B = getattr(a, grp), getattr(b, grp)
        assert list(A) == list(B), grp
        for k in A:
            assert _eq(A[k], B[k]), (grp, k)
    assert (a.measured is None) == (b.measured is None)
    for k in (a.measured or {}):
        assert _eq(a.measured[k], b.measured[k]), k


def _metrics_equal(sc, c, a, b):
    ma, mb = run_metrics(sc, c, a), run_metrics(sc, c, b)
    assert ma == mb and any(v is not None for v in ma.values())


@pytest.mark.parametrize("version", [2, 3])
def test_whole_native_run_equals_the_master_native_run(version):
    sc = _scenario("offset", duration=5.0)
    m = _master(version)
    assert supports(sc)
    want = runner.run_master(m, sc, "AFNTSMDC", "native")
    got = runner.run_one(m, sc, "AFNTSMDC", "native")       # what --backend native runs now
    _same_result(want, got)
    _metrics_equal(sc, "AFNTSMDC", want, got)
    again = run_native(sc, "AFNTSMDC", version)             # the reset instance, the same run
    _same_result(got, again)


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("spec", ["offset", "load", "disturbance", "sensors", "sensor_det"])
def test_whole_native_runs_all_controllers(version, spec, sensor_toml):
    path = {"sensors": str(ROOT / "examples" / "sensors_figure_eight.toml"),
            "sensor_det": sensor_toml}.get(spec, spec)
    sc = _scenario(path)
    m = _master(version)
    for c in CTRLS:
        want = runner.run_master(m, sc, c, "native")
        got = run_native(sc, c, version)
        _same_result(want, got)
        _metrics_equal(sc, c, want, got)


def test_failed_runs_end_where_the_master_ends(tmp_path):
    """A plant that blows up (a tiny inertia, the sweep's failure case) and one refused at
    initialisation fail at the same sample with the same recorded rows as the master's native
    run."""
    m = _master(2)
    for plant, words in (({"I0": 1e-6}, "non-finite"), ({"c_v": -1.0}, "c_v")):
        sc = _scenario("offset", duration=1.0)
        sc.plant = plant
        want = runner.run_master(m, sc, "CKC", "native")
        got = run_native(sc, "CKC", 2)
        assert want.status == "failed" and words in got.fail_reason, got.fail_reason
        _same_result(want, got)


def test_master_with_a_user_plant_keeps_the_master_loop():
    sc = _scenario("offset", duration=1.0)
    assert supports(sc)
    sc.fmu_path = "user.fmu"
    assert not supports(sc)
    spline = _scenario("offset", duration=1.0)
    spline.trajectory, spline.trajectory_params = "spline", {}
    assert not supports(spline)


# ---- the plain C host and the fuzzer ----------------------------------------------------------

@pytest.fixture(scope="module")
def c_hosts(tmp_path_factory):
    import fmpy
    d = tmp_path_factory.mktemp("c_host")
    out = {}
    for name, src in (("runner", "fmu_runner.c"), ("fuzz", "fmi_fuzz.c")):
        exe = d / name
        res = subprocess.run(["gcc", "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-g", "-Wall", "-Wextra",
                              "-Wno-format-truncation", "-Werror", f"-I{Path(fmpy.__file__).parent / 'c-code'}",
                              "-o", str(exe), str(ROOT / "tests" / "c_host" / src), "-ldl", "-lm"],
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        out[name] = exe
    return out


@pytest.fixture(scope="module")
def unzipped_loops(tmp_path_factory, sensor_toml):
    d = tmp_path_factory.mktemp("loops")
    out = {}
    for v in (2, 3):
        fmu = export_closed_loop(sensor_toml, d / f"loop{v}.fmu", "AFNTSMDC", v)
        target = d / f"loop{v}"
        with zipfile.ZipFile(fmu) as z:
            z.extractall(target)
        out[v] = (fmu, target)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_c_host_equals_fmpy(c_hosts, unzipped_loops, version):
    fmu, d = unzipped_loops[version]
    res = subprocess.run([str(c_hosts["runner"]), str(d), "--steps", "300", "--step", "0.01"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    head = lines[0].split(",")
    got = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    outs, want = _step_fmu(fmu, 300, 0.01)
    ints = [v.name for v in open_fmu(fmu, "cs", "x").model_description.modelVariables
            if v.causality == "output" and v.type in ("Integer", "Int32")]
    assert head == ["time"] + outs and not ints
    assert _eq(got[:, 1:], want)
    assert _eq(got[:, 0], np.arange(301) * 0.01)
    # no Python in the binary (the host links none either: libc, libdl, libm)
    [so] = list(Path(d, "binaries").rglob("*.so"))
    ldd = subprocess.run(["ldd", str(so)], capture_output=True, text=True, check=True).stdout
    und = subprocess.run(["nm", "-D", "--undefined-only", str(so)], capture_output=True, text=True, check=True).stdout
    assert "python" not in ldd.lower() and und.strip() and " Py" not in und
    defined = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True).stdout
    exported = {line.split()[-1] for line in defined.splitlines() if " T " in line}
    assert "nwmr_closed_loop_run" in exported and f"fmi{version}DoStep" in exported
    assert not any(s.startswith(("cl_", "model_", "core_", "casadi")) for s in exported), exported


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not on PATH (Debian: apt-get install valgrind)")
@pytest.mark.parametrize("version", [2, 3])
def test_random_call_sequences_under_valgrind(c_hosts, unzipped_loops, version):
    from test_native_c_host import fuzz_under_valgrind
    fuzz_under_valgrind(c_hosts["fuzz"], unzipped_loops[version][1], seed=19 + version)


# ---- other importers ----------------------------------------------------------------------

@pytest.mark.slow
def test_runs_in_libcosim_and_ecos(tmp_path):
    """libcosim (FMI 2; libcosimpy 0.0.6 loads no FMI 3) and ecos (FMI 2 and 3) step the exported
    loop to the same values as fmpy, bit for bit: the loop counts its own periods, whatever time
    arithmetic the importer uses (libcosim: integer nanoseconds)."""
    libcosim = pytest.importorskip("libcosimpy.CosimExecution")
    ecospy = pytest.importorskip("ecospy")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    names, n = ["x", "phi", "tau_R", "F_d", "x_e", "diag_s1"], 200
    fmus = {v: _export(tmp_path, "disturbance", "AFNTSMDC", v) for v in (2, 3)}
    outs, want = _step_fmu(fmus[2], n, 0.01)
    want = want[1:, [outs.index(k) for k in names]]
    _, want3 = _step_fmu(fmus[3], n, 0.01)
    assert _eq(want3[1:, [outs.index(k) for k in names]], want)
    log_output_level(CosimLogLevel.ERROR)
    ex = libcosim.CosimExecution.from_step_size(int(1e7))
    i = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmus[2]), instance_name="loop"))
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(i)}
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    rows = []
    for _ in range(n):
        assert ex.step(1)
        rows.append(obs.last_real_values(i, [vr[k] for k in names]))
    del obs, ex
    assert _eq(rows, want)
    for v in (2, 3):
        s = ecospy.EcosSimulationStructure()
        s.add_model("loop", str(fmus[v]))
        sim = ecospy.EcosSimulation(step_size=0.01, structure=s)
        try:
            sim.init()
            rows = []
            for _ in range(n):
                sim.step(1)
                rows.append([sim.get_real(f"loop::{k}") for k in names])
            sim.terminate()
        finally:
            sim.free()
        assert _eq(rows, want), v


@pytest.mark.slow
def test_claims_native_equals_python(tmp_path):
    """`claims --backend native` (each run one C call through the closed-loop FMU) gives the
    Python controllers' claims map: the same points, claims and metrics; its records are keyed
    apart (a folder never mixes the two)."""
    import json
    from nwmr_cosim.claims.grid import ClaimsGrid, grid_jobs
    from nwmr_cosim.claims.map import run_claims
    grids = {b: ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("encoder",), backend=b) for b in ("python", "native")}
    out = {b: run_claims(g, tmp_path / b, workers=0, progress=False, figures=False) for b, g in grids.items()}
    assert out["python"].document["points"] == out["native"].document["points"]
    md = {b: json.loads((tmp_path / b / "claims_metrics.json").read_text()) for b in grids}
    assert md["python"]["points"] == md["native"]["points"] and md["python"]["points"]
    keys = {b: {j["key"] for j in grid_jobs(g.validate())} for b, g in grids.items()}
    assert not keys["python"] & keys["native"]
    assert "backend" not in grids["python"].validate().identity()
    assert grids["native"].validate().identity()["backend"] == "native"
    with pytest.raises(UserError, match="allowed: python, native"):
        ClaimsGrid(backend="nope").validate()


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy compile needs cmake, not on PATH")
@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_compile_rebuilds_bit_for_bit(tmp_path, version):
    """`fmpy compile` rebuilds the binary from sources/ (the plant's C, the generated C, the
    generic layer); the rebuilt FMU steps to the same values."""
    import sys
    path = _export(tmp_path, "disturbance", "CSMDC", version)
    copy = tmp_path / f"copy{version}.fmu"
    shutil.copy(path, copy)
    res = subprocess.run([sys.executable, "-m", "fmpy", "compile", str(copy)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr

    def binary(p):
        z = zipfile.ZipFile(p)
        return z.read(next(n for n in z.namelist() if n.startswith("binaries/")))
    assert binary(copy) != binary(path)
    assert _eq(_step_fmu(copy, 300, 0.01)[1], _step_fmu(path, 300, 0.01)[1])


def test_a_sweep_row_of_a_whole_run_is_the_run_results_metrics():
    """whole_run.run_native_row (the sweep's row without the RunResult, issue 29) gives the
    outcome and scoring.run_metrics of run_native's result bit for bit: exact sensing and an
    encoder, RMS over the window and over the whole run, a run that blows up and one refused
    at initialisation."""
    import struct
    from nwmr_cosim.sim.whole_run import run_native_row
    cases = []
    for spec, ctrl in (("offset", "AFNTSMDC"), ("disturbance", "CKC"), ("offset", "CSMDC")):
        cases.append((_scenario(spec, duration=2.0), ctrl))
    enc = _scenario("offset", duration=2.0)
    enc.sensor.encoder_cpr = 2048
    enc.validate()
    cases.append((enc, "RSMKC"))
    for plant in ({"I0": 1e-6}, {"c_v": -1.0}):
        sc = _scenario("offset", duration=1.0)
        sc.plant = plant
        cases.append((sc, "CKC"))
    seen = set()
    for sc, ctrl in cases:
        res = run_native(sc, ctrl, 2)
        status, fail_time, reason, _, metrics = run_native_row(sc, ctrl, 2)
        assert (status, fail_time, reason) == (res.status, res.fail_time, res.fail_reason)
        want = run_metrics(sc, ctrl, res)
        assert metrics.keys() == want.keys()
        for k, v in want.items():
            assert (v is None) == (metrics[k] is None), k
            if v is not None:
                assert struct.pack("<d", v) == struct.pack("<d", metrics[k]), (sc.name, ctrl, k)
        seen.add(status)
        seen.add(sc.rms_over)
        seen.add(sc.sensor.active)
    assert seen >= {"ok", "failed", "run", "window", True, False}


@pytest.mark.parametrize("version", [2, 3])
def test_runs_batched_in_one_c_call_equal_the_one_run_path(monkeypatch, version):
    """whole_run.run_native_batch (several runs in one C call, nwmr_closed_loop_batch, issue 29)
    gives each ok run the metrics of the one-run path (run_native_row) bit for bit, and None for
    a run that blows up or is refused at initialisation in the middle of a batch, so the runs
    after it are whole again (the instance reset in C); batches split at BATCH_RUNS, two numbers
    of steps go to two calls, an encoder's count is a parameter of the same call."""
    import struct
    from nwmr_cosim.sim import whole_run
    monkeypatch.setattr(whole_run, "BATCH_RUNS", 3)
    scs, base = [], {"dm": 0.0, "dI": 0.0, "I0": 0.56, "c_v": 0.02, "c_c": 0.0}
    for k, plant in enumerate(({}, {"dm": 2.0}, {"I0": 1e-6}, {"c_v": -1.0}, {"dm": 1.0, "c_c": 0.05},
                               {}, {"dI": 0.02}, {"I0": 1e-6})):
        sc = _scenario("offset", duration=1.0 if k != 5 else 0.5)
        sc.plant = {**base, **plant}      # the same parameters set in every run: one call
        sc.initial_offset = (-0.1 + 0.01 * k, -0.1, 0.02 * k)
        if k == 4:
            sc.sensor.encoder_cpr = 2048
            sc.validate()
        scs.append(sc)            # c_v = -1 unvalidated: the FMU refuses it at initialisation
    calls, fn = [], whole_run._batch_call
    monkeypatch.setattr(whole_run, "_batch_call", lambda *a: calls.append(len(a[3])) or fn(*a))
    for ctrl in ("CKC", "AFNTSMDC"):
        calls.clear()
        got = whole_run.run_native_batch(scs, ctrl, lambda _, sc, v: run_metrics(sc, ctrl, v), version)
        assert sorted(calls) == [1, 1, 3, 3]          # 7 runs of 1 s in 3 + 3 + 1, the 0.5 s run alone
        for k, sc in enumerate(scs):
            status, _, _, _, want = whole_run.run_native_row(sc, ctrl, version)
            if status != "ok":
                assert got[k] is None, (ctrl, k)
                continue
            assert got[k] is not None and got[k].keys() == want.keys(), (ctrl, k)
            for m, v in want.items():
                assert (v is None) == (got[k][m] is None), (ctrl, k, m)
                if v is not None:
                    assert struct.pack("<d", v) == struct.pack("<d", got[k][m]), (ctrl, k, m)
        assert [g is None for g in got] == [False, False, True, True, False, False, False, True]


@pytest.mark.parametrize("version", [2, 3])
def test_the_door_s_run_in_one_c_call_equals_its_fmi_path(monkeypatch, version):
    """run_native (nc.run's native door) runs an ok run as a batch of one (reset, parameters,
    initialisation and the run in C, whole_run._run_in_c; issue 29): every recorded column
    bit for bit the FMI path's (reset, set, initialise from Python, then the run). A run that
    blows up, one refused at initialisation and one with an encoder (a measurement to record)
    take the FMI path, with its outcome and words."""
    from nwmr_cosim.sim import whole_run
    real, used = whole_run._run_in_c, []
    cases = [({}, {}, True), ({"I0": 1e-6}, {}, False), ({"c_v": -1.0}, {}, False),
             ({}, {"encoder_cpr": 2048}, None)]
    for ctrl in ("CKC", "AFNTSMDC"):
        for plant, sensor, in_c in cases:
            sc = _scenario("offset", duration=1.0)
            sc.plant = plant                 # c_v = -1 unvalidated: the FMU refuses it
            for k, v in sensor.items():
                setattr(sc.sensor, k, v)
            used.clear()
            monkeypatch.setattr(whole_run, "_run_in_c", lambda *a: used.append(real(*a)) or used[-1])
            got = run_native(sc, ctrl, version)
            assert used == ([] if in_c is None else [in_c]), (ctrl, plant, sensor)
            monkeypatch.setattr(whole_run, "_run_in_c", lambda *a: False)
            want = run_native(sc, ctrl, version)
            assert (got.status, got.fail_time, got.fail_reason) == (want.status, want.fail_time,
                                                                    want.fail_reason)
            assert got.status == ("ok" if in_c is not False else "failed"), got.fail_reason
            assert got.t.tobytes() == want.t.tobytes()
            for grp in ("outputs", "inputs", "reference", "errors", "diagnostics", "measured"):
                A, B = getattr(got, grp) or {}, getattr(want, grp) or {}
                assert list(A) == list(B), grp
                for k in A:
                    assert A[k].tobytes() == B[k].tobytes(), (ctrl, plant, grp, k)


def test_the_door_s_c_call_never_reuses_another_run_s_numbers(monkeypatch):
    """The batch-of-one path keeps its parameter arrays per FMU and parameter names only
    (whole_run._Loop.c_plans), never the values: runs whose gain, offset or plant differ,
    alternated through one instance, each equal their own FMI-path run bit for bit and differ
    from each other."""
    from nwmr_cosim.sim import whole_run
    real = whole_run._run_in_c
    scs = []
    for gains, offset, plant in (({}, (-0.1, -0.1, 0.0), {}), ({"K1": [12.0, 4.0]}, (-0.1, -0.1, 0.0), {}),
                                 ({}, (-0.05, -0.1, 0.1), {}), ({}, (-0.1, -0.1, 0.0), {"dm": 2.0})):
        sc = _scenario("offset", duration=1.0)
        sc.gains = {"AFNTSMDC": gains} if gains else {}
        sc.initial_offset, sc.plant = offset, plant
        scs.append(sc.validate())
    got = []
    for sc in scs + scs[::-1]:
        monkeypatch.setattr(whole_run, "_run_in_c", real)
        a = run_native(sc, "AFNTSMDC", 2)
        monkeypatch.setattr(whole_run, "_run_in_c", lambda *a: False)
        b = run_native(sc, "AFNTSMDC", 2)
        assert a.ok and b.ok
        for k in ("x", "y", "phi"):
            assert a.outputs[k].tobytes() == b.outputs[k].tobytes(), k
        assert a.inputs["tau_R"].tobytes() == b.inputs["tau_R"].tobytes()
        got.append(a.outputs["x"].tobytes() + a.inputs["tau_R"].tobytes())
    assert len(set(got)) == len(scs) and got[:len(scs)] == got[len(scs):][::-1]
