"""Exported controller and reference FMUs of the pythonfmu backend (nwmr_cosim.export.fmus,
backend="pythonfmu"; the native backend is tests/test_export_native.py).

What must hold (issue 5): fmpy's validation passes on every exported FMU; the project's master
stepping the controller FMU gives the same torques and trajectories as with the Python
controller (same arithmetic, so to 1e-12; in practice bit for bit); the FMU runs where
nwmr_cosim cannot be imported; several controller FMUs live in one process; an FMU can be
reset and re-instantiated; no Python exception escapes the slave.
"""

import json
import math
import subprocess
import sys
import sysconfig
import textwrap
import zipfile

import numpy as np
import pytest

from nwmr_cosim.controllers import CONTROLLERS, make_controller
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.export.fmus import export_controller, export_reference, validate
from nwmr_cosim.fmi.controller import FMUController
from nwmr_cosim.fmi.ports import REFERENCE_SIGNALS
from nwmr_cosim.sim.master import Master
from nwmr_cosim.laws.trajectories import make_trajectory

OFFSET = (-0.10, -0.10, 0.0)
DURATION = 3.0       # s of the offset experiment: enough to pass the transient and the layer


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmus")
    py = dict(backend="pythonfmu")
    out = {name: export_controller(name, d / f"{name}.fmu", **py) for name in CONTROLLERS}
    out["AFNTSMDC_rho07"] = export_controller("AFNTSMDC", d / "AFNTSMDC_rho07.fmu", rho=0.7, **py)
    out["circle"] = export_reference("circle", d / "Reference_circle.fmu", **py)
    return out


@pytest.fixture(scope="module")
def master():
    with Master() as m:
        yield m


@pytest.fixture(scope="module")
def circle():
    return make_trajectory("circle", radius=0.60, omega=0.70)


def _maxdiff(a, b, keys):
    return max(float(np.max(np.abs(np.asarray(a[k]) - np.asarray(b[k])))) for k in keys)


@pytest.mark.slow
def test_every_exported_fmu_passes_fmpy_validation(fmus):
    for name, path in fmus.items():
        assert validate(path) == [], name


def test_model_description_contract(fmus):
    from fmpy import read_model_description
    md = read_model_description(str(fmus["AFNTSMDC"]))
    v = {x.name: x for x in md.modelVariables}
    assert float(md.defaultExperiment.stepSize) == 0.01
    assert md.coSimulation.modelIdentifier == "NWMR_AFNTSMDC"
    for n in ("x", "y", "phi", "v", "omega") + REFERENCE_SIGNALS:
        assert v[n].causality == "input", n
    for n in ("tau_R", "tau_L", "s1", "s2", "c_hat1", "c_hat4", "xi1"):
        assert v[n].causality == "output", n
    assert v["tau_R"].unit == "N.m" and v["x"].unit == "m" and v["omega_r"].unit == "rad/s"
    # every constructor argument is a parameter with the paper's default as start
    assert float(v["alpha[1]"].start) == 7.0 and float(v["beta[2]"].start) == 6.0
    assert float(v["gamma"].start) == 1.67 and float(v["rho"].start) == 0.8
    assert float(v["c_hat0[4]"].start) == 6.0 and float(v["period"].start) == 0.01
    assert v["switching"].type == "Integer" and "0 = sat" in v["switching"].description
    # gains and nominal model are tunable; the period and the choices are fixed
    params = [n for n in v if v[n].causality == "parameter"]
    fixed = {"period", "switching", "robust_term"} | {f"c_hat0[{i}]" for i in range(1, 5)}
    assert {n for n in params if v[n].variability == "fixed"} == fixed
    assert all(v[n].variability == "tunable" for n in ("alpha[1]", "K2[2]", "rho", "m0", "zeta[3]"))
    # outputs declare no direct feedthrough
    assert all(u.dependencies == [] for u in md.outputs)
    # an overridden default becomes the start value
    md7 = read_model_description(str(fmus["AFNTSMDC_rho07"]))
    assert float({x.name: x for x in md7.modelVariables}["rho"].start) == 0.7


@pytest.mark.parametrize("name", CONTROLLERS)
def test_fmu_in_the_master_equals_python_controller(name, fmus, master, circle):
    py = master.run(make_controller(name), circle, DURATION, offset=OFFSET)
    with FMUController(fmus[name]) as fc:
        fm = master.run(fc, circle, DURATION, offset=OFFSET)
        again = master.run(fc, circle, DURATION, offset=OFFSET)     # fmi2Reset path
    assert py.ok and fm.ok and again.ok
    assert _maxdiff(py.inputs, fm.inputs, ("tau_R", "tau_L")) <= 1e-12
    assert _maxdiff(py.outputs, fm.outputs, ("x", "y", "phi", "v", "omega")) <= 1e-12
    assert _maxdiff(py.diagnostics, fm.diagnostics, list(py.diagnostics)) <= 1e-12
    assert _maxdiff(py.outputs, again.outputs, ("x", "y", "phi", "v", "omega")) <= 1e-12
    # not trivially equal: the loop did move and the torques are not constant
    assert np.ptp(fm.inputs["tau_R"]) > 1.0


class _RetuneAt:
    """Controller wrapper: before step number `at` of a run, change gains (Python: retuned;
    FMU: setReal of the tunable parameters between two doSteps)."""

    def __init__(self, make, at, py_changes, fmu_changes=None):
        self.make, self.at, self.py, self.fmu = make, at, py_changes, fmu_changes
        self.cur = make()
        self.period = 0.01

    def reset(self):
        if self.fmu is None:
            self.cur = self.make()          # back to the original gains
        self.cur.reset()
        self.k = 0

    def step(self, t, *args):
        if self.k == self.at:
            if self.fmu is None:
                self.cur = self.cur.retuned(**self.py)
            else:
                self.cur.set_parameters(**self.fmu)
        self.k += 1
        return self.cur.step(t, *args)

    def diagnostics(self):
        return self.cur.diagnostics()


@pytest.mark.parametrize("name,py,fm", [
    ("CKC", {"ke1": 2.5, "kP": 20.0}, {"ke1": 2.5, "kP": 20.0}),
    ("AFNTSMDC", {"K1": (5.0, 4.0), "rho": 0.7}, {"K1[1]": 5.0, "rho": 0.7})])
def test_tunable_gains_changed_mid_run_equal_python_retuned(name, py, fm, fmus, master, circle):
    at = 120                                   # 1.2 s: integrators / c_hat are far from start
    ref = master.run(_RetuneAt(lambda: make_controller(name), at, py), circle, DURATION, offset=OFFSET)
    plain = master.run(make_controller(name), circle, DURATION, offset=OFFSET)
    with FMUController(fmus[name]) as fc:
        got = master.run(_RetuneAt(lambda: fc, at, py, fm), circle, DURATION, offset=OFFSET)
        # fmi2Reset brings back the exported defaults
        back = master.run(fc, circle, DURATION, offset=OFFSET)
    assert ref.ok and got.ok and back.ok
    assert _maxdiff(ref.inputs, got.inputs, ("tau_R", "tau_L")) <= 1e-12
    assert _maxdiff(ref.outputs, got.outputs, ("x", "y", "phi", "v", "omega")) <= 1e-12
    assert _maxdiff(plain.inputs, back.inputs, ("tau_R", "tau_L")) <= 1e-12
    # the change did something, and only from step `at` on
    d = np.abs(np.asarray(ref.inputs["tau_R"]) - np.asarray(plain.inputs["tau_R"]))
    assert np.all(d[:at] == 0.0) and d[at:].max() > 1e-3


def test_tunable_refusals(fmus, circle):
    from nwmr_cosim.core.errors import FMUError
    r0 = circle.sample(0.0)
    with FMUController(fmus["AFNTSMDC"]) as fc:
        with pytest.raises(UserError, match="call reset"):
            fc.set_parameters(rho=0.7)
        fc.reset()
        fc.step(0.0, -0.1, -0.1, 0.0, 0.0, 0.0, r0)
        with pytest.raises(UserError, match="not a tunable parameter"):
            fc.set_parameters(period=0.02)
        with pytest.raises(UserError, match="not a tunable parameter"):
            fc.set_parameters(**{"c_hat0[1]": 50.0})
        with pytest.raises(FMUError) as ei:   # out of range: refused at the call ...
            fc.set_parameters(rho=1.5)
        assert "rho refused, previous value kept" in ei.value.log and "allowed" in ei.value.log
        assert "Traceback" not in ei.value.log and "\n" not in ei.value.log   # one line
        assert fc._fmu.getReal([fc.vars["rho"].valueReference]) == [0.8]
        with pytest.raises(FMUError):         # ... and the instance is in the error state
            fc.step(0.01, -0.1, -0.1, 0.0, 0.0, 0.0, circle.sample(0.01))
        # reset() recovers, with this run's log only
        fc.reset()
        fc.step(0.0, -0.1, -0.1, 0.0, 0.0, 0.0, r0)
        assert fc.log_text() == ""
        # a fixed parameter set behind the wrapper's back is refused by the slave itself
        fc.reset()
        fc._fmu.setReal([fc.vars["period"].valueReference], [0.02])
        with pytest.raises(FMUError) as ei:
            fc.step(0.0, -0.1, -0.1, 0.0, 0.0, 0.0, r0)
        assert "period is fixed" in ei.value.log


def test_several_controller_fmus_in_one_process(fmus, circle):
    """Three different controller FMUs (and two instances of one) stepped interleaved: each
    runs its own code (pythonfmu's by-name module import would otherwise share one)."""
    pairs = [("CKC", make_controller("CKC")), ("AFNTSMDC", make_controller("AFNTSMDC")),
             ("AFNTSMDC_rho07", make_controller("AFNTSMDC", rho=0.7)),
             ("AFNTSMDC", make_controller("AFNTSMDC")), ("CSMDC", make_controller("CSMDC"))]
    fcs = [FMUController(fmus[k], instance_name=f"c{i}") for i, (k, _) in enumerate(pairs)]
    try:
        for f in fcs:
            f.reset()
        outs = []
        for n in range(30):
            t = n * 0.01
            meas = (-0.1 + 0.003 * n, -0.1 + 0.001 * n, 0.02 * n, 0.2, 0.3)
            ref = circle.sample(t)
            row = []
            for f, (_, p) in zip(fcs, pairs):
                a, b = f.step(t, *meas, ref), p.step(t, *meas, ref)
                assert a == pytest.approx(b, abs=1e-12, rel=0)
                row.append(a[0])
            outs.append(row)
        outs = np.array(outs)
        # the controllers really differ from one another (rho 0.7 vs 0.8 included)
        assert np.max(np.abs(outs[:, 1] - outs[:, 2])) > 1e-3
        assert np.max(np.abs(outs[:, 0] - outs[:, 1])) > 1e-3
        assert np.array_equal(outs[:, 1], outs[:, 3])
    finally:
        for f in fcs:
            f.close()


def test_reinstantiation_after_free(fmus, master, circle):
    runs = []
    for _ in range(3):
        with FMUController(fmus["RSMKC"]) as fc:      # instantiate, run, free, again
            runs.append(master.run(fc, circle, 0.5, offset=OFFSET))
    for r in runs[1:]:
        assert _maxdiff(runs[0].inputs, r.inputs, ("tau_R", "tau_L")) == 0.0
    import fmpy
    a = fmpy.simulate_fmu(str(fmus["CKC"]), stop_time=0.05, start_values={"x_r": 0.1})
    b = fmpy.simulate_fmu(str(fmus["CKC"]), stop_time=0.05, start_values={"x_r": 0.1})
    assert np.array_equal(a["tau_R"], b["tau_R"]) and a["tau_R"][-1] != 0.0


@pytest.mark.slow
def test_fmu_runs_where_nwmr_cosim_cannot_be_imported(fmus, circle, tmp_path):
    """python -I -S: no site processing, so the editable finder of nwmr_cosim is not
    installed; site-packages is appended by hand (numpy, fmpy) without its .pth files."""
    inputs = []
    ctrl = make_controller("AFNTSMDC")
    expected = []
    for n in range(40):
        t = n * 0.01
        meas = [-0.1 + 0.002 * n, -0.1 + 0.002 * n, 0.01 * n, 0.3, 0.5]
        r = circle.sample(t)
        inputs.append(meas + [r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega])
        expected.append(ctrl.step(t, *meas, r))
    script = textwrap.dedent(f"""
        import json, sys
        sys.path.append({sysconfig.get_paths()["purelib"]!r})
        try:
            import nwmr_cosim
            print(json.dumps({{"error": "nwmr_cosim importable from " + nwmr_cosim.__file__}}))
            sys.exit(0)
        except ImportError:
            pass
        from fmpy import read_model_description, extract
        from fmpy.fmi2 import FMU2Slave
        path = {str(fmus["AFNTSMDC"])!r}
        md = read_model_description(path)
        vr = {{v.name: v.valueReference for v in md.modelVariables}}
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
        fmu.instantiate(); fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode(); fmu.exitInitializationMode()
        names = ["x", "y", "phi", "v", "omega", "x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r", "domega_r"]
        out = []
        for n, row in enumerate(json.load(open(sys.argv[1]))):
            fmu.setReal([vr[k] for k in names], row)
            fmu.doStep(n * 0.01, 0.01)
            out.append(fmu.getReal([vr["tau_R"], vr["tau_L"]]))
        fmu.terminate(); fmu.freeInstance()
        print(json.dumps({{"torques": out, "modules": sorted(m for m in sys.modules if "nwmr" in m)}}))
    """)
    (tmp_path / "inputs.json").write_text(json.dumps(inputs))
    (tmp_path / "run.py").write_text(script)
    proc = subprocess.run([sys.executable, "-I", "-S", str(tmp_path / "run.py"),
                           str(tmp_path / "inputs.json")], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "error" not in res, res
    assert not any(m == "nwmr_cosim" or m.startswith("nwmr_cosim.") for m in res["modules"])
    assert any(m.startswith("_nwmr_fmu_") for m in res["modules"])        # the private copy ran
    assert np.max(np.abs(np.array(res["torques"]) - np.array(expected))) <= 1e-12


@pytest.mark.slow
def test_reference_fmu_outputs_the_trajectory(fmus, circle):
    import fmpy
    r = fmpy.simulate_fmu(str(fmus["circle"]), stop_time=1.0, step_size=0.01,
                          output=list(REFERENCE_SIGNALS))
    for row in r:
        s = circle.sample(round(row["time"] / 0.01) * 0.01)
        got = [row[k] for k in REFERENCE_SIGNALS]
        assert got == [s.x, s.y, s.phi, s.v, s.omega, s.dv, s.domega]
    # parameters of the trajectory are settable before initialisation
    r2 = fmpy.simulate_fmu(str(fmus["circle"]), stop_time=0.5, step_size=0.01,
                           start_values={"radius": 0.5, "omega": -0.4}, output=["v_r", "omega_r"])
    assert r2["v_r"][-1] == pytest.approx(0.2, abs=1e-15) and r2["omega_r"][-1] == -0.4
    assert validate(export_reference("spline", fmus["circle"].parent / "Reference_spline.fmu",
                                     backend="pythonfmu")) == []


def test_bad_parameter_is_an_error_status_not_a_crash(fmus):
    from nwmr_cosim.core.errors import FMUError
    with FMUController(fmus["AFNTSMDC"], parameters={"rho": 1.5}) as fc:
        fc.reset()                                      # the slave logs, does not raise
        with pytest.raises(FMUError) as ei:
            fc.step(0.0, 0, 0, 0, 0, 0, make_trajectory("circle").sample(0.0))
        assert "rho" in str(ei.value) and "allowed" in str(ei.value)
    with FMUController(fmus["CKC"], parameters={"pi_output": 7}) as fc:
        fc.reset()
        with pytest.raises(FMUError) as ei:
            fc.step(0.0, 0, 0, 0, 0, 0, make_trajectory("circle").sample(0.0))
        assert "pi_output" in str(ei.value)


def test_unknown_value_reference_does_not_escape(fmus):
    """getReal of an unknown value reference: no exception leaves the slave (which would be
    fmi2Fatal, or a crash in a C host); it logs an error, returns NaN, and the next doStep
    fails with the message."""
    from nwmr_cosim.core.errors import FMUError
    with FMUController(fmus["CKC"]) as fc:
        fc.reset()
        vals = fc._fmu.getReal([99999])
        assert math.isnan(vals[0])
        with pytest.raises(FMUError) as ei:
            fc.step(0.0, 0, 0, 0, 0, 0, make_trajectory("circle").sample(0.0))
        assert "99999" in str(ei.value)


@pytest.mark.slow
def test_cli_export(tmp_path, capsys):
    from nwmr_cosim.cli import main
    out = tmp_path / "ckc.fmu"
    assert main(["export-controller", "ckc", "-o", str(out), "--backend", "pythonfmu"]) == 0
    assert capsys.readouterr().out.strip() == str(out) and validate(out) == []
    with zipfile.ZipFile(out) as z:             # the pythonfmu build, not the native one
        assert "resources/slavemodule.txt" in z.namelist()
    assert main(["export-reference", "spline", "-o", str(tmp_path / "s.fmu"),
                 "--backend", "pythonfmu"]) == 0
    capsys.readouterr()
    assert main(["export-controller", "PID", "-o", str(tmp_path / "x.fmu")]) == 2
    err = capsys.readouterr().err
    assert "PID" in err and "AFNTSMDC" in err and "Traceback" not in err
    assert main(["export-reference", "square", "-o", str(tmp_path / "x.fmu")]) == 2
    assert main(["export-controller", "CKC", "-o", str(tmp_path / "x.zip")]) == 2
    assert not (tmp_path / "x.fmu").exists() and not (tmp_path / "x.zip").exists()


@pytest.mark.slow
def test_controller_fmu_and_plant_share_the_process_logger_safely(fmus):
    """A freed controller FMU must not take the process's FMI 2 logger with it: the plant's
    messages still reach its Master (before the fix: a segfault at the plant's next message)."""
    code = textwrap.dedent(f"""
        import gc
        from nwmr_cosim.sim.master import Master
        from nwmr_cosim.fmi.controller import FMUController
        from nwmr_cosim.analysis.linearize import PlantME
        from nwmr_cosim.laws.trajectories import make_trajectory
        m = Master()
        fc = FMUController({str(fmus["CKC"])!r}); fc.reset()
        fc.step(0.0, 0, 0, 0, 0, 0, make_trajectory("circle").sample(0.0))
        fc._fmu.getReal([99999])               # the controller logs an error ...
        assert "99999" in fc.log_text() and m.log_text() == "", (fc.log_text(), m.log_text())
        fc.close(); del fc
        lin = PlantME(); lin.close(); del lin
        gc.collect()
        try:
            m._fmu.doStep(123.0, -1.0)         # ... and the plant, after the others are gone
        except Exception:
            pass
        assert "DoStep must not be called" in m.log_text(), m.log_text()
        print("ok")
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), (res.returncode, res.stderr[-2000:])
