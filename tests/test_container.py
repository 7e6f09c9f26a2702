"""The closed loop as one fmpy container FMU (nwmr_cosim.export.container), run by fmpy.simulate_fmu.

What the container does to the loop (expected, not tolerated): it is a Jacobi master like
fmpy's SSP master and libcosim -- every component steps, then the connections are copied --
so the plant's step n applies the torque u_{n-1} (one step of loop delay against the project's
Master, which steps the controller and then the plant within a step). Its own: the initial
exchange happens in exitInitializationMode (the controller's first sample sees the plant's
initial posture and the reference at t_0, which the reference FMU computes in Initialization
Mode), and its time is t_n = n h with h exact (its own step counter). That is delayed_loop's
"container" coupling; over the whole 20 s offset experiment the container must equal it to
1e-12 (measured: bit for bit, FMI 2 and FMI 3 container) and differ from the other couplings
(libcosim's nanosecond time, fmpy's zero start) and from the Python master.
"""

import json
import zipfile

import numpy as np
import pytest

from nwmr_cosim.cli import main
from nwmr_cosim.export.container import export_fmpy_container as export_container
from nwmr_cosim.controllers import make_controller
from nwmr_cosim.sim.master import Master
from nwmr_cosim.scenario.scenario import builtin
from nwmr_cosim.sim.delayed import delayed_loop
from nwmr_cosim.laws.trajectories import make_trajectory

SIGNALS = ("x", "y", "phi", "v", "omega")
TORQUES = ("tau_R", "tau_L")
T = 20.0           # s: the whole offset experiment


@pytest.fixture(scope="module")
def offset():
    sc = builtin("offset")
    return sc, make_trajectory(sc.trajectory, **sc.trajectory_params)


@pytest.fixture(scope="module")
def containers(offset_container_fmus):
    """{version: the offset container FMU} (conftest: built once per run, read-only)."""
    return offset_container_fmus


@pytest.fixture(scope="module")
def runs(containers, offset):
    from fmpy import simulate_fmu
    sc = offset[0]
    names = ([f"plant.{k}" for k in SIGNALS] + [f"controller.{k}" for k in TORQUES]
             + ["reference.v_r", "reference.omega_r"])
    return {v: simulate_fmu(str(f), stop_time=T, output_interval=sc.step, output=names)
            for v, f in containers.items()}


def _series(rows):
    """Plant outputs at t_n and the torque the plant applied in step n (the controller output
    after step n-1, copied to the plant; the last row's torque is applied by no step)."""
    out = {k: rows[f"plant.{k}"] for k in SIGNALS}
    tq = {k: rows[f"controller.{k}"][:-1] for k in TORQUES}
    return out, tq


def _maxdiff(a, b, keys, n=None):
    return max(float(np.max(np.abs(a[k][:n] - b[k][:n]))) for k in keys)


@pytest.mark.parametrize("version", [2, 3])
def test_container_validates_and_holds_the_loop(containers, version):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    f = containers[version]
    assert validate_fmu(str(f)) == []
    md = read_model_description(str(f))
    assert md.fmiVersion.startswith(str(version)) and md.coSimulation.modelIdentifier == "container_fmu"
    var = {v.name: v for v in md.modelVariables}
    assert var["plant.x0"].causality == "parameter" and float(var["plant.x0"].start) == -0.1
    assert float(var["reference.radius"].start) == 0.6 and float(var["controller.rho"].start) == 0.8
    assert var["controller.rho"].variability == "tunable"
    assert {"plant.x", "controller.tau_R", "reference.x_r"} <= {
        v.name for v in md.modelVariables if v.causality == "output"}
    assert not [v for v in md.modelVariables if v.causality == "input"]
    with zipfile.ZipFile(f) as z:
        names = z.namelist()
        cfg = json.loads(z.read("resources/container.json"))
    assert "Container.zip" not in names                  # fmpy zips the archive into itself
    assert [c["name"] for c in cfg["components"]] == ["reference", "controller", "plant"]
    # native components of the container's own FMI version (no pythonfmu inside)
    assert [c["fmiMajorVersion"] for c in cfg["components"]] == [str(version)] * 3
    assert not [n for n in names if n.endswith("slavemodule.txt") or "/pythonfmu/" in n]
    assert len([n for n in names if n.endswith("/sources/sampled_casadi.c")]) == 2
    assert len(cfg["connections"]) == 14 and {c["variableType"] for c in cfg["connections"]} == {"Float64"}
    assert cfg["parallelDoStep"] is False and cfg["fixedStepSize"] == 0.01


@pytest.mark.parametrize("version", [2, 3])
def test_container_run_equals_the_jacobi_loop_with_its_coupling(runs, offset, version):
    sc, traj = offset
    rows = runs[version]
    n = int(round(T / sc.step)) + 1
    assert len(rows) == n and np.array_equal(rows["time"], np.arange(n) * sc.step)
    out, tq = _series(rows)
    ref = delayed_loop(make_controller("AFNTSMDC"), traj, T, step=sc.step,
                       offset=sc.initial_offset, coupling="container")
    assert _maxdiff(out, ref.outputs, SIGNALS) <= 1e-12
    assert _maxdiff(tq, ref.torques, TORQUES, n - 1) <= 1e-12
    # the container's clock (t_n = n h, h exact) is part of it: libcosim's nanosecond
    # arithmetic (h off by ulps, otherwise the same coupling) drifts away over the 20 s
    ns = delayed_loop(make_controller("AFNTSMDC"), traj, T, step=sc.step,
                      offset=sc.initial_offset, coupling="libcosim")
    assert 0 < _maxdiff(out, ns.outputs, ("x", "y")) < 1e-5
    # fmpy's SSP coupling (every connection starts at 0) is not the container's
    other = delayed_loop(make_controller("AFNTSMDC"), traj, T, step=sc.step,
                         offset=sc.initial_offset, coupling="fmpy")
    assert _maxdiff(out, other.outputs, ("x", "y")) > 1e-4
    assert _maxdiff(tq, other.torques, TORQUES, n - 1) > 0.1


def test_coupling_difference_to_the_python_master(runs, offset):
    """Sample by sample at the start of the run."""
    sc, traj = offset
    with Master() as m:
        py = m.run(make_controller("AFNTSMDC"), traj, T, offset=sc.initial_offset)
    for rows in runs.values():
        out, tq = _series(rows)
        u = py.inputs["tau_R"]
        # step 0 applies the controller's start value 0; the Python master applies u_0 at once
        assert tq["tau_R"][0] == 0.0 and u[0] != 0.0
        assert out["x"][1] == out["x"][0] == py.outputs["x"][0]       # zero torque: at rest
        # the torque applied in step 1 is the Python master's first sample: the initial
        # exchange gave the controller the plant's posture and the reference at t_0
        assert tq["tau_R"][1] == u[0] and tq["tau_L"][1] == py.inputs["tau_L"][0]
        assert rows["reference.v_r"][0] == 0.42 and rows["reference.omega_r"][0] == 0.7
        # the delayed loop differs from the undelayed one (real difference, not rounding)
        assert _maxdiff(out, py.outputs, ("x", "y")) > 1e-3


def test_fmi2_container_runs_in_libcosim(containers, runs):
    """A second importer: libcosim (FMI Library) steps the FMI 2 container exactly as fmpy
    does (checked over 5 s here; measured over the 20 s: identical). The "time" variable the
    container binary needs as value reference 0 is not in its FMI 2 modelDescription (FMI
    Library rejects an independent variable without start)."""
    from fmpy import read_model_description
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    md = read_model_description(str(containers[2]))
    assert not [v for v in md.modelVariables if v.causality == "independent"]
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(step_size=10**7)         # 0.01 s in ns
    i = ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(containers[2]), instance_name="loop"))
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(i)}
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    names = [f"plant.{k}" for k in SIGNALS] + [f"controller.{k}" for k in TORQUES]
    rows = runs[2]
    for n in range(1, 501):                                      # the first 5 s
        assert ex.step(1)
        got = obs.last_real_values(i, [vr[k] for k in names])
        assert got == [float(rows[k][n]) for k in names], n
    del obs, ex


def test_parameters_are_container_parameters(containers):
    """The scenario's values are start values of container parameters mapped to the
    components: an importer's value reaches the plant (not baked into the components)."""
    from fmpy import simulate_fmu
    rows = simulate_fmu(str(containers[3]), stop_time=0.05, output_interval=0.01,
                        start_values={"plant.x0": -0.2, "plant.y0": 0.05},
                        output=["plant.x", "plant.y"])
    assert rows["plant.x"][0] == -0.2 and rows["plant.y"][0] == 0.05
    assert rows["plant.x"][-1] != -0.2


@pytest.mark.slow
def test_cli_export_container_and_refusals(tmp_path, capsys):
    from fmpy import read_model_description
    out = tmp_path / "load.fmu"
    assert main(["export-container", "load", "-o", str(out), "--controller", "ckc",
                 "--fmi-version", "2", "--container", "fmpy"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    md = read_model_description(str(out))
    var = {v.name: v for v in md.modelVariables}
    assert md.fmiVersion == "2.0" and "CKC" in md.modelName
    assert float(var["plant.dm"].start) == 3.6 and float(var["plant.dI"].start) == 0.01
    assert "controller.kP" in var and not list(tmp_path.glob(".load.fmu.*"))
    (tmp_path / "dir.fmu").mkdir()
    (tmp_path / "file").write_text("")
    noisy = tmp_path / "noisy.toml"
    noisy.write_text('name = "noisy"\n[sensor]\nnoise_pos = 0.001\n')
    for args, text in [([str(noisy)], "a sensor model"),
                       (["nope"], "'nope' is unknown"),
                       (["offset", "--controller", "PID"], "'PID' is unknown"),
                       (["offset", "-o", str(tmp_path / "x.ssp")], "must end in .fmu"),
                       (["offset", "-o", str(tmp_path / "dir.fmu")], "is a directory"),
                       (["offset", "-o", str(tmp_path / "file" / "x.fmu")], "cannot be written")]:
        if "-o" not in args:
            args = args + ["-o", str(tmp_path / "refused.fmu")]
        assert main(["export-container", "--container", "fmpy"] + args) == 2, args
        err = capsys.readouterr().err.strip()
        assert text in err and "\n" not in err and err.startswith("nwmr-cosim: error:"), err
    assert not (tmp_path / "refused.fmu").exists()


@pytest.mark.slow
def test_disturbance_scenario_container(tmp_path):
    """The shock experiment: a fourth component (the disturbance source) drives the plant's
    F_d, T_d; the run equals the container coupling with the disturbances bit for bit and
    leaves the undisturbed loop at the shock."""
    from fmpy import simulate_fmu
    f = export_container("disturbance", tmp_path / "d.fmu", "CKC", fmi_version=3)
    with zipfile.ZipFile(f) as z:
        cfg = json.loads(z.read("resources/container.json"))
    assert [c["name"] for c in cfg["components"]] == ["disturbance", "reference", "controller", "plant"]
    assert len(cfg["connections"]) == 16
    sc = builtin("disturbance")
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    D = 12.6
    rows = simulate_fmu(str(f), stop_time=D, output_interval=sc.step,
                        output=[f"plant.{k}" for k in SIGNALS] + ["disturbance.F_d"])
    out = {k: rows[f"plant.{k}"] for k in SIGNALS}
    kw = dict(step=sc.step, parameters=sc.plant, offset=sc.initial_offset, coupling="container")
    ref = delayed_loop(make_controller("CKC"), traj, D, disturbances=sc.disturbances, **kw)
    calm = delayed_loop(make_controller("CKC"), traj, D, **kw)
    assert _maxdiff(out, ref.outputs, SIGNALS) <= 1e-12
    onset = int(round(12.0 / sc.step))
    assert _maxdiff(out, calm.outputs, SIGNALS, onset + 1) == 0.0
    assert _maxdiff(out, calm.outputs, ("v",)) > 1e-3
    assert float(np.max(rows["disturbance.F_d"])) == pytest.approx(6.0, abs=0.02)


@pytest.mark.slow
def test_pythonfmu_backend_container(tmp_path, offset):
    """backend="pythonfmu": the old components (FMI 2.0, Python inside) in an FMI 3 container,
    same coupling, bit for bit (2 s)."""
    from fmpy import simulate_fmu
    sc, traj = offset
    f = export_container("offset", tmp_path / "py.fmu", "CKC", fmi_version=3, backend="pythonfmu")
    with zipfile.ZipFile(f) as z:
        cfg = json.loads(z.read("resources/container.json"))
        assert any(n.endswith("slavemodule.txt") for n in z.namelist())
    assert [c["fmiMajorVersion"] for c in cfg["components"]] == ["2", "2", "3"]
    D = 2.0
    rows = simulate_fmu(str(f), stop_time=D, output_interval=sc.step,
                        output=[f"plant.{k}" for k in SIGNALS])
    ref = delayed_loop(make_controller("CKC"), traj, D, step=sc.step,
                       offset=sc.initial_offset, coupling="container")
    assert _maxdiff({k: rows[f"plant.{k}"] for k in SIGNALS}, ref.outputs, SIGNALS) <= 1e-12
