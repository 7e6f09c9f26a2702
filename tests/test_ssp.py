"""The closed loop as SSP, run in two independent masters (fmpy's simulate_ssp, libcosim).

Both masters are Jacobi masters: values move between FMUs only after all of them stepped, so
the plant's step n applies the torque the controller computed in step n-1. That one step of
loop delay is the expected difference from the project's Python master (controller, then
plant, within the same step). The tests do not loosen a tolerance to absorb it: they
reproduce each master's coupling in a Python loop with the project's controller
(``delayed_loop``) and require the SSP runs to equal it to 1e-12 over the whole 20 s offset
experiment; the start of the delay is checked sample by sample against the Python master.
"""

import zipfile

import numpy as np
import pytest
from xml.etree import ElementTree as ET

from nwmr_cosim.controllers import make_controller
from nwmr_cosim.sim.master import Master
from nwmr_cosim.laws.metrics import tracking_errors
from nwmr_cosim.scenario.scenario import builtin
from nwmr_cosim.export.ssp import (CONNECTIONS, _q, export_ssp, run_ssp_fmpy,
                            run_ssp_libcosim)
from nwmr_cosim.sim.delayed import delayed_loop
from nwmr_cosim.laws.trajectories import make_trajectory

SIGNALS = ("x", "y", "phi", "v", "omega")


@pytest.fixture(scope="module")
def ssp(tmp_path_factory):
    return export_ssp("offset", tmp_path_factory.mktemp("ssp") / "offset.ssp", controller="AFNTSMDC")


@pytest.fixture(scope="module")
def offset():
    sc = builtin("offset")
    return sc, make_trajectory(sc.trajectory, **sc.trajectory_params)


@pytest.fixture(scope="module")
def python_run(offset):
    sc, traj = offset
    with Master() as m:
        return m.run(make_controller("AFNTSMDC"), traj, sc.duration, offset=sc.initial_offset)


@pytest.fixture(scope="module")
def runs(ssp):
    return {"fmpy": run_ssp_fmpy(ssp), "libcosim": run_ssp_libcosim(ssp)}


def _maxdiff(a, b, keys):
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in keys)


def test_archive_contents_and_ssp10_schema(ssp):
    from fmpy.ssp.ssd import read_ssd
    ssd = read_ssd(str(ssp))                       # validates against the SSP 1.0 schemas
    assert ssd.version == "1.0"
    names = sorted(c.name for c in ssd.system.elements)
    assert names == ["controller", "plant", "reference"]
    with zipfile.ZipFile(ssp) as z:
        files = set(z.namelist())
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        readme = z.read("resources/README.md").decode()
        plant_ssv = z.read("resources/plant.ssv").decode()
    assert {"resources/NWMRPlant.fmu", "resources/AFNTSMDC.fmu", "resources/Reference_circle.fmu",
            "resources/plant.ssv", "resources/controller.ssv", "resources/reference.ssv"} <= files
    cons = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
            for c in root.iter(_q("ssd", "Connection"))]
    assert cons == CONNECTIONS and len(cons) == 14
    assert all(a and b for a, _, b, _ in cons)      # libcosim: every end is a component
    assert root.find(_q("ssd", "DefaultExperiment")).get("stopTime") == "20.0"
    assert 'name="x0"' in plant_ssv and 'value="-0.1"' in plant_ssv
    assert "simulate_ssp" in readme and "from_ssp_file" in readme
    from fmpy.validation import validate_fmu
    with zipfile.ZipFile(ssp) as z:
        for f in ("resources/AFNTSMDC.fmu", "resources/Reference_circle.fmu"):
            tmp = ssp.parent / f.split("/")[-1]
            tmp.write_bytes(z.read(f))
            assert validate_fmu(str(tmp)) == [], f


@pytest.mark.parametrize("master", ["fmpy", "libcosim"])
def test_ssp_run_equals_python_loop_with_that_masters_coupling(master, runs, offset):
    sc, traj = offset
    ref = delayed_loop(make_controller("AFNTSMDC"), traj, sc.duration, step=sc.step,
                       offset=sc.initial_offset, coupling=master)
    r = runs[master]
    assert len(r.t) == len(ref.t) == sc.n_steps + 1
    assert _maxdiff(r.outputs, ref.outputs, SIGNALS) <= 1e-12
    assert _maxdiff(r.torques, ref.torques, ("tau_R", "tau_L")) <= 1e-12


def test_coupling_difference_to_the_python_master(runs, python_run):
    """What the masters do to the loop, sample by sample at the start of the run."""
    py = python_run
    u = py.inputs["tau_R"]
    lc, fm = runs["libcosim"].torques["tau_R"], runs["fmpy"].torques["tau_R"]
    # libcosim: initial outputs are exchanged, so the controller's first sample is the Python
    # master's; the plant applies it one step later (step 0 gets the controller's start 0)
    assert lc[0] == 0.0 and u[0] != 0.0
    assert lc[1] == u[0]
    # fmpy: every connection starts at 0.0, so step 0 and step 1 apply 0 (the controller's
    # first sample saw zeros and returned 0), the first real torque arrives in step 2
    assert fm[0] == 0.0 and fm[1] == 0.0 and fm[2] != 0.0
    # the plant itself is not disturbed: with zero torque its first sample stays put
    for r in runs.values():
        assert r.outputs["x"][1] == py.outputs["x"][0] and r.outputs["y"][1] == py.outputs["y"][0]
    # the delayed loops differ from the undelayed one (the difference is real, not rounding)
    for r in runs.values():
        assert _maxdiff(r.outputs, py.outputs, ("x", "y")) > 1e-3


def test_masters_reproduce_the_offset_experiment(runs, python_run):
    """Tracking quality of the SSP loops against the Python co-simulation (whole run, as in
    Table 2). Same start (the .ssv binding gives the same initial posture), both converge to
    the circle, and the one-step loop delay costs AFNTSMDC accuracy in its boundary layer:
    its late errors grow (about 3x, docs/export.md), they do not vanish or blow up."""
    py = python_run
    ref = py.reference
    late = py.t >= 10.0
    e_py = tracking_errors(py.outputs["x"], py.outputs["y"], py.outputs["phi"],
                           ref["x_r"], ref["y_r"], ref["phi_r"])
    late_py = [float(np.max(np.abs(a[late]))) for a in e_py]
    assert late_py[0] < 0.01 and late_py[1] < 0.01 and late_py[2] < 0.01
    for name, r in runs.items():
        e = tracking_errors(r.outputs["x"], r.outputs["y"], r.outputs["phi"],
                            ref["x_r"], ref["y_r"], ref["phi_r"])
        assert e[0][0] == e_py[0][0] and e[1][0] == e_py[1][0] and e[2][0] == e_py[2][0]
        late_ssp = [float(np.max(np.abs(a[late]))) for a in e]
        assert late_ssp[0] < 0.02 and late_ssp[1] < 0.02 and late_ssp[2] < 0.03, name
        assert all(s > p for s, p in zip(late_ssp, late_py)), name
        # the peak error is the initial offset in both (the delay does not overshoot it much)
        assert abs(float(np.max(np.abs(e[1]))) - 0.1) < 1e-3


def _variant(src, out, kind):
    """Rebind the plant's parameter set: 'inline' (ParameterValues inside the component's
    binding) or 'system' (system-level binding, names 'plant.x0')."""
    with zipfile.ZipFile(src) as z:
        files = {n: z.read(n) for n in z.namelist()}
    root = ET.fromstring(files["SystemStructure.ssd"])
    system = root.find(_q("ssd", "System"))
    for comp in list(system.iter(_q("ssd", "Component"))):
        if comp.get("name") != "plant":
            continue
        pbs = comp.find(_q("ssd", "ParameterBindings"))
        pb = pbs.find(_q("ssd", "ParameterBinding"))
        ssv = ET.fromstring(files[pb.get("source")])
        if kind == "inline":
            del pb.attrib["source"]
            ET.SubElement(pb, _q("ssd", "ParameterValues")).append(ssv)
        else:
            comp.remove(pbs)
            for p in ssv.iter(_q("ssv", "Parameter")):
                p.set("name", "plant." + p.get("name"))
            files["resources/system.ssv"] = ET.tostring(ssv)
            spbs = ET.Element(_q("ssd", "ParameterBindings"))
            ET.SubElement(spbs, _q("ssd", "ParameterBinding"), {"source": "resources/system.ssv"})
            system.insert(list(system).index(system.find(_q("ssd", "Elements"))), spbs)
    files["SystemStructure.ssd"] = ET.tostring(root)
    with zipfile.ZipFile(out, "w") as z:
        for n, d in files.items():
            z.writestr(n, d)
    from fmpy.ssp.ssd import read_ssd
    read_ssd(str(out))                 # still valid SSP 1.0
    return out


def test_which_parameter_bindings_each_master_honours(ssp, tmp_path):
    """x(t_1) = x0 exactly (zero torque in step 0), so one step shows whether x0 = -0.1 from
    the .ssv reached the plant (its default is 0)."""
    x1 = {}
    x1["libcosim", "component"] = run_ssp_libcosim(ssp, duration=0.02).outputs["x"][1]
    for kind in ("inline", "system"):
        v = _variant(ssp, tmp_path / f"{kind}.ssp", kind)
        x1["libcosim", kind] = run_ssp_libcosim(v, duration=0.02).outputs["x"][1]
    x1["fmpy", "ignored"] = run_ssp_fmpy(ssp, duration=0.02, pass_parameters=False).outputs["x"][1]
    x1["fmpy", "passed"] = run_ssp_fmpy(ssp, duration=0.02).outputs["x"][1]
    assert x1 == {("libcosim", "component"): -0.1, ("libcosim", "inline"): -0.1,
                  ("libcosim", "system"): 0.0, ("fmpy", "ignored"): 0.0, ("fmpy", "passed"): -0.1}


@pytest.mark.slow
def test_load_scenario_binds_the_payload(tmp_path):
    p = export_ssp("load", tmp_path / "load.ssp", controller="CKC")
    with zipfile.ZipFile(p) as z:
        ps = ET.fromstring(z.read("resources/plant.ssv"))
    vals = {e.get("name"): float(e.find(_q("ssv", "Real")).get("value"))
            for e in ps.iter(_q("ssv", "Parameter"))}
    assert vals["dm"] == 3.6 and vals["dI"] == 0.01


@pytest.mark.slow
def test_cli_export_ssp_and_refusals(tmp_path, capsys):
    from nwmr_cosim.cli import main
    out = tmp_path / "o.ssp"
    assert main(["export-ssp", "offset", "-o", str(out), "--controller", "csmdc"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    with zipfile.ZipFile(out) as z:
        assert "resources/CSMDC.fmu" in z.namelist()
    sc = tmp_path / "noisy.toml"
    sc.write_text('name = "noisy"\n[sensor]\nnoise_pos = 0.001\n')
    assert main(["export-ssp", str(sc), "-o", str(tmp_path / "d.ssp")]) == 2
    err = capsys.readouterr().err
    assert "a sensor model" in err and "Traceback" not in err
    assert main(["export-ssp", "offset", "-o", str(tmp_path / "x.ssp"), "--controller", "PID"]) == 2
    assert not (tmp_path / "d.ssp").exists() and not (tmp_path / "x.ssp").exists()


@pytest.mark.slow
def test_disturbance_scenario_adds_a_disturbance_component(tmp_path):
    """The paper's shock experiment as SSP: a fourth component drives the plant's F_d, T_d.
    Its values reach the plant at the same samples as in the Python master (no delay on that
    path), so each master's run equals delayed_loop with the disturbances exactly; up to the
    shock onset it equals the undisturbed loop, after it it does not."""
    from nwmr_cosim.export.fmus import validate
    p = export_ssp("disturbance", tmp_path / "disturbance.ssp", controller="CKC")
    with zipfile.ZipFile(p) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        dssv = z.read("resources/disturbance.ssv").decode()
        (tmp_path / "d.fmu").write_bytes(z.read("resources/NWMRDisturbance.fmu"))
    assert validate(tmp_path / "d.fmu") == []
    comps = sorted(c.get("name") for c in root.iter(_q("ssd", "Component")))
    assert comps == ["controller", "disturbance", "plant", "reference"]
    cons = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
            for c in root.iter(_q("ssd", "Connection"))]
    assert ("disturbance", "F_d", "plant", "F_d") in cons and len(cons) == 16
    assert 'name="amplitude[1]"' in dssv and 'value="6.0"' in dssv
    sc = builtin("disturbance")
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    D = 12.6                                  # past the 12-12.5 s shock
    onset = int(round(12.0 / sc.step))
    for name, run in (("fmpy", run_ssp_fmpy), ("libcosim", run_ssp_libcosim)):
        r = run(p, duration=D)
        kw = dict(step=sc.step, parameters=sc.plant, offset=sc.initial_offset, coupling=name)
        ref = delayed_loop(make_controller("CKC"), traj, D, disturbances=sc.disturbances, **kw)
        calm = delayed_loop(make_controller("CKC"), traj, D, **kw)
        assert _maxdiff(r.outputs, ref.outputs, SIGNALS) <= 1e-12, name
        # the state at t = 12.00 s is the last one the shock cannot have reached
        before = {k: v[:onset + 1] for k, v in r.outputs.items()}
        assert _maxdiff(before, {k: v[:onset + 1] for k, v in calm.outputs.items()}, SIGNALS) == 0.0
        after = {k: v[onset + 1:] for k, v in r.outputs.items()}
        assert _maxdiff(after, {k: v[onset + 1:] for k, v in calm.outputs.items()}, ("v",)) > 1e-3


@pytest.mark.slow
def test_disturbance_kinds_channels_and_the_first_step(tmp_path):
    """Constant (from t = 0), step (never ending: t_end = inf) and half-sine disturbances on
    separate channels. Each master equals delayed_loop with its coupling bit for bit; at t = 0
    they differ as their connections do: libcosim exchanges the disturbance's initial value,
    fmpy's connection starts at 0.0, so in fmpy's step 0 the plant gets no force."""
    from nwmr_cosim.scenario.files import load_scenario
    f = tmp_path / "kinds.toml"
    f.write_text('name = "kinds"\nduration = 2.0\ncontrollers = ["CKC"]\n'
                 '[[disturbances]]\nkind = "constant"\nchannel = "F_d"\namplitude = 5.0\n'
                 '[[disturbances]]\nkind = "step"\nchannel = "T_d"\namplitude = -0.5\nt_start = 0.5\n'
                 '[[disturbances]]\nkind = "halfsine"\nchannel = "both"\namplitude = 2.0\n'
                 't_start = 1.0\nt_end = 1.5\nfrequency = 2.0\n')
    sc = load_scenario(str(f))
    p = export_ssp(str(f), tmp_path / "kinds.ssp", controller="CKC")
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    v1 = {}
    for name, run in (("fmpy", run_ssp_fmpy), ("libcosim", run_ssp_libcosim)):
        r = run(p)
        ref = delayed_loop(make_controller("CKC"), traj, sc.duration, step=sc.step,
                           offset=sc.initial_offset, coupling=name, disturbances=sc.disturbances)
        assert _maxdiff(r.outputs, ref.outputs, SIGNALS) <= 1e-12, name
        v1[name] = r.outputs["v"][1]          # step 0: torque 0 in both (u_{-1} = 0)
    assert v1["fmpy"] == 0.0
    assert v1["libcosim"] == pytest.approx(5.0 / 4.5 * sc.step, rel=1e-6)    # F_d / m * h


def test_ssp_components_are_native_by_default(ssp):
    """The default archive holds native C FMUs (no pythonfmu part): the runs above are of
    generated C, equal to the Python controller's loop with each master's coupling."""
    with zipfile.ZipFile(ssp) as z:
        for f in ("resources/AFNTSMDC.fmu", "resources/Reference_circle.fmu"):
            (ssp.parent / "inner.fmu").write_bytes(z.read(f))
            with zipfile.ZipFile(ssp.parent / "inner.fmu") as inner:
                names = inner.namelist()
            assert "sources/sampled_casadi.c" in names, f
            assert not [n for n in names if "pythonfmu" in n or n.endswith(".py")], f


@pytest.mark.slow
def test_pythonfmu_backend_ssp_still_runs_in_both_masters(tmp_path, offset):
    """backend="pythonfmu" keeps the old components (Python inside, FMI 2.0): same loop,
    same coupling, bit for bit (2 s here: the Python slaves are slow)."""
    sc, traj = offset
    p = export_ssp("offset", tmp_path / "py.ssp", controller="CKC", backend="pythonfmu")
    with zipfile.ZipFile(p) as z:
        (tmp_path / "c.fmu").write_bytes(z.read("resources/CKC.fmu"))
    with zipfile.ZipFile(tmp_path / "c.fmu") as inner:
        assert "resources/slavemodule.txt" in inner.namelist()
    D = 2.0
    for name, run in (("fmpy", run_ssp_fmpy), ("libcosim", run_ssp_libcosim)):
        r = run(p, duration=D)
        ref = delayed_loop(make_controller("CKC"), traj, D, step=sc.step,
                           offset=sc.initial_offset, coupling=name)
        assert _maxdiff(r.outputs, ref.outputs, SIGNALS) <= 1e-12, name
        assert _maxdiff(r.torques, ref.torques, ("tau_R", "tau_L")) <= 1e-12, name


@pytest.mark.slow
def test_fmi3_ssp_holds_fmi3_fmus(tmp_path):
    """--fmi-version 3: the same system with FMI 3.0 components (for SSP tools that run
    FMI 3; fmpy's SSP master runs FMI 1/2 only and libcosimpy 0.0.6 refuses it)."""
    from fmpy import read_model_description
    from fmpy.ssp.ssd import read_ssd
    p = export_ssp("offset", tmp_path / "o3.ssp", controller="CKC", fmi_version=3)
    read_ssd(str(p))
    with zipfile.ZipFile(p) as z:
        for f in ("resources/CKC.fmu", "resources/Reference_circle.fmu", "resources/NWMRPlant.fmu"):
            (tmp_path / "x.fmu").write_bytes(z.read(f))
            assert read_model_description(str(tmp_path / "x.fmu")).fmiVersion == "3.0", f
