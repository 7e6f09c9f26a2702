"""The export commands' native backend (nwmr_cosim.export.native_fmus via export_fmu): C FMUs
generated from the Python code, FMI 2.0 and 3.0, that need no Python at the importer.

Checked against independent things:
- the reference FMUs against ``trajectories`` (Python) and the disturbance FMU against
  ``scenarios.disturbance_signals`` over the 20 s experiments at the FMU's step, to 1e-12
  relative (the worst measured is printed with -s; it is 0.0, exact);
- the user controller of examples/ (a FILE.py:CLASS spec) against its own Python class in
  the project's master (fed the recorded closed-loop inputs, bit for bit);
- the whole offset loop as a container of native FMUs run by the plain C host
  tests/c_host/fmu_runner (no libpython in the process) against fmpy's run of the same
  container, bit for bit, FMI 2 and 3.
"""

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from nwmr_cosim.cli import main
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.export.fmus import export_controller, export_disturbance, export_reference, validate
from nwmr_cosim.fmi.instance import open_fmu
from nwmr_cosim.scenario.scenario import builtin, disturbance_signals
from nwmr_cosim.scenario.files import load_scenario
from nwmr_cosim.laws.trajectories import make_trajectory

ROOT = Path(__file__).resolve().parents[1]
KANAYAMA = f"{ROOT / 'examples' / 'kanayama_torque.py'}:KanayamaTorque"
C_HOST = Path(__file__).parent / "c_host"
H = 0.01
N = 2000            # 20 s at the FMU's step
REF_KEYS = ("x", "y", "phi", "v", "omega", "dv", "domega")
WORST = {}


def _is_native(path):
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    return "sources/sampled_casadi.c" in names and not any("pythonfmu" in n for n in names)


def _relerr(got, want):
    got, want = np.asarray(got, float), np.asarray(want, float)
    return float(np.max(np.abs(got - want) / np.maximum(1.0, np.abs(want))))


def _source_rows(path, params=None, accumulate=False, n=N, h=H):
    """Outputs of a source FMU after initialisation (t_0 = 0) and after each doStep; the
    communication points are n*h, or t += h (fmpy's SSP master) with accumulate."""
    inst = open_fmu(path, "cs", "source")
    try:
        inst.initialize(0.0, None, dict(params or {}))
        outs = [v.name for v in inst.model_description.modelVariables if v.causality == "output"]
        vrs = [inst.vr(k) for k in outs]
        rows, t = [inst.get_real(vrs)], 0.0
        for k in range(n):
            tk = t if accumulate else k * h
            inst.do_step(tk, h)
            t = tk + h
            rows.append(inst.get_real(vrs))
        inst.terminate()
        return outs, np.array(rows)
    finally:
        inst.close()


# ---------------------------------------------------------------------------------------------
# what the commands write

@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_cli_exports_native_fmus_that_validate(tmp_path, capsys, version):
    from fmpy import read_model_description
    for cmd, name in (("export-controller", "AFNTSMDC"), ("export-controller", "ckc"),
                      ("export-controller", KANAYAMA), ("export-reference", "figure_eight")):
        out = tmp_path / f"{len(list(tmp_path.iterdir()))}.fmu"
        assert main([cmd, name, "-o", str(out), "--fmi-version", str(version)]) == 0, name
        assert capsys.readouterr().out.strip() == str(out)
        assert validate(out) == [] and _is_native(out), name
        md = read_model_description(str(out))
        assert md.fmiVersion == f"{version}.0" and md.coSimulation is not None
        assert md.modelExchange is None
    # default: FMI 2, native
    assert main(["export-controller", "CSMDC", "-o", str(tmp_path / "d.fmu")]) == 0
    assert read_model_description(str(tmp_path / "d.fmu")).fmiVersion == "2.0"


@pytest.mark.slow
def test_controller_fmu_declares_the_contract(tmp_path):
    from fmpy import read_model_description
    f = export_controller("AFNTSMDC", tmp_path / "A.fmu", fmi_version=3, rho=0.7)
    md = read_model_description(str(f))
    cs = md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    var = {v.name: v for v in md.modelVariables}
    assert float(var["rho"].start) == 0.7 and var["rho"].variability == "tunable"
    assert var["period"].variability == "fixed" and var["switching"].variability == "fixed"
    assert var["tau_R"].causality == "output" and var["x_r"].causality == "input"
    assert var["time"].causality == "independent"              # FMI 3: readable time
    assert md.defaultExperiment.stepSize == "0.01"
    assert all(u.dependencies == [] for u in md.outputs)     # no direct feedthrough


def test_refusals_are_one_line(tmp_path, capsys):
    bad_if = tmp_path / "bad_if.py"
    bad_if.write_text(
        "from nwmr_cosim.controllers.base import ControllerBase\n"
        "import math\n"
        "class Branchy(ControllerBase):\n"
        "    name = 'Branchy'\n    PARAMS = ('k', 'period')\n    DIAGNOSTICS = ()\n"
        "    STATE_VARS = ()\n    RANGES = {}\n"
        "    def __init__(self, k=1.0, period=0.01):\n"
        "        self.k, self.period = k, period\n"
        "    def get_x(self):\n        return []\n"
        "    def set_x(self, xs):\n        pass\n"
        "    def _reset_state(self):\n        pass\n"
        "    def step(self, t, x, y, phi, v, omega, ref):\n"
        "        if x > ref.x:\n            return self.k, 0.0\n"
        "        return 0.0, self.k\n"
        "class UsesMath(Branchy):\n    name = 'UsesMath'\n"
        "    def step(self, t, x, y, phi, v, omega, ref):\n"
        "        return self.k * math.cos(phi), 0.0\n")
    out = tmp_path / "x.fmu"
    cases = [(["export-controller", f"{bad_if}:Branchy"], "--backend pythonfmu"),
             (["export-controller", f"{bad_if}:UsesMath"], "--backend pythonfmu"),
             (["export-controller", f"{bad_if}:Nope"], "allowed: Branchy, UsesMath"),
             (["export-controller", f"{tmp_path / 'none.py'}:X"], "does not exist"),
             (["export-controller", KANAYAMA, "--backend", "pythonfmu"], "allowed: CKC"),
             (["export-controller", "AFNTSMDC", "--backend", "pythonfmu", "--fmi-version", "3"],
              "allowed: 2"),
             (["export-reference", "spline"], "use --backend pythonfmu"),
             (["export-controller", "PID"], "'PID' is unknown"),
             (["export-controller", "CKC", "-o", str(tmp_path / "x.zip")], "must end in .fmu"),
             (["export-ssp", "offset", "--backend", "pythonfmu", "--fmi-version", "3",
               "-o", str(tmp_path / "x.ssp")], "allowed: 2"),
             (["export-container", "offset", "--backend", "nope"], "invalid choice")]
    for args, text in cases:
        if "-o" not in args:
            args = args + ["-o", str(out)]
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert text in err and "\n" not in err and "Traceback" not in err, (args, err)
    assert not list(tmp_path.glob("*.fmu")) and not list(tmp_path.glob("*.ssp"))
    assert not list(tmp_path.glob("*.part"))
    with pytest.raises(UserError, match="rho = 1.5 is out of range"):      # no backend hint
        export_controller("AFNTSMDC", tmp_path / "r.fmu", rho=1.5)


# ---------------------------------------------------------------------------------------------
# back to back: sources against the Python code

@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name, params", [("circle", {}), ("circle", {"radius": 0.5, "omega": -0.3}),
                                          ("line", {}), ("figure_eight", {})])
@pytest.mark.parametrize("accumulate", [False, True], ids=["t=n*h", "t+=h"])
def test_reference_fmu_equals_trajectories(tmp_path, name, params, version, accumulate):
    f = export_reference(name, tmp_path / "r.fmu", fmi_version=version, **params)
    traj = make_trajectory(name, **params)
    outs, rows = _source_rows(f, accumulate=accumulate)
    assert outs == ["x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r", "domega_r"]
    want = np.array([[getattr(traj.sample(n * H), k) for k in REF_KEYS] for n in range(N + 1)])
    err = _relerr(rows, want)
    WORST[f"reference {name} {params} FMI {version} {'t+=h' if accumulate else 't=n*h'}"] = err
    print(f"\nworst relative difference, {name} {params} FMI {version}: {err:.3g}")
    assert err <= 1e-12
    assert np.ptp(rows[:, 0]) > 0.1           # it moved


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("scenario", ["disturbance", "kinds"])
def test_disturbance_fmu_equals_disturbance_source(tmp_path, scenario, version):
    if scenario == "kinds":
        p = tmp_path / "kinds.toml"
        p.write_text('name = "kinds"\nduration = 20.0\ncontrollers = ["CKC"]\n'
                     '[[disturbances]]\nkind = "constant"\nchannel = "F_d"\namplitude = 5.0\n'
                     '[[disturbances]]\nkind = "step"\nchannel = "T_d"\namplitude = -0.5\n'
                     't_start = 0.5\n'
                     '[[disturbances]]\nkind = "halfsine"\nchannel = "both"\namplitude = 2.0\n'
                     't_start = 1.0\nt_end = 1.5\nfrequency = 2.0\n')
        sc = load_scenario(str(p))
    else:
        sc = builtin("disturbance")
    f = export_disturbance(sc.disturbances, tmp_path / "d.fmu", fmi_version=version)
    assert _is_native(f) and validate(f) == []
    outs, rows = _source_rows(f)
    assert outs == ["F_d", "T_d"]
    Fd, Td = disturbance_signals(sc.disturbances, np.arange(N + 1) * H)
    err = _relerr(rows, np.column_stack([Fd, Td]))
    WORST[f"disturbance {scenario} FMI {version}"] = err
    print(f"\nworst relative difference, disturbance {scenario} FMI {version}: {err:.3g}")
    assert err <= 1e-12
    assert np.max(np.abs(rows)) > 1.0         # the disturbance is in there


# ---------------------------------------------------------------------------------------------
# the user controller of examples/

@pytest.mark.slow
def test_user_controller_fmu_in_the_master_equals_its_python_class(tmp_path):
    """KanayamaTorque exported from its file (FILE.py:CLASS) and stepped sample by sample with
    the plant outputs and references the Python closed loop recorded: the same torques and
    diagnostics, bit for bit, over the 20 s offset experiment."""
    from nwmr_cosim.export.native_fmus import resolve_controller
    from nwmr_cosim.sim.master import Master
    cls = resolve_controller(KANAYAMA)
    sc = builtin("offset")
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    with Master() as m:
        py = m.run(cls(kx=2.0), traj, sc.duration, offset=sc.initial_offset)
    assert py.fail_reason is None
    f = export_controller(KANAYAMA, tmp_path / "K.fmu", kx=2.0)
    inst = open_fmu(f, "cs", "kanayama")
    try:
        inst.initialize(0.0, None, {})
        ins = ["x", "y", "phi", "v", "omega", "x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r",
               "domega_r"]
        in_vr, out_vr = [inst.vr(k) for k in ins], [inst.vr(k) for k in ("tau_R", "tau_L")]
        n = len(py.t) - 1
        U = np.empty((n, 2))
        for k in range(n):
            r = traj.sample(py.t[k])
            inst.set_real(in_vr, [py.outputs[s][k] for s in ("x", "y", "phi", "v", "omega")]
                          + [getattr(r, a) for a in REF_KEYS])
            inst.do_step(py.t[k], H)
            U[k] = inst.get_real(out_vr)
        inst.terminate()
    finally:
        inst.close()
    assert np.array_equal(U[:, 0], py.inputs["tau_R"][:n])
    assert np.array_equal(U[:, 1], py.inputs["tau_L"][:n])
    assert np.max(np.abs(U)) > 0.01


# ---------------------------------------------------------------------------------------------
# the container of native FMUs in a C host without Python

@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    import fmpy
    exe = tmp_path_factory.mktemp("c_host") / "fmu_runner"
    res = subprocess.run(["gcc", "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-Wall", "-Wextra",
                          "-Wno-format-truncation", "-Werror",
                          f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe),
                          str(C_HOST / "fmu_runner.c"), "-ldl", "-lm"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return exe


@pytest.fixture(scope="module")
def offset_containers(tmp_path_factory, offset_container_fmus):
    """{version: (the offset container FMU (conftest, read-only), its extracted folder)}."""
    import fmpy
    d = tmp_path_factory.mktemp("native_container")
    return {v: (f, Path(fmpy.extract(str(f), unzipdir=str(d / f"offset{v}"))))
            for v, f in offset_container_fmus.items()}


def _no_python(path):
    ldd = subprocess.run(["ldd", str(path)], capture_output=True, text=True, check=True).stdout
    und = subprocess.run(["nm", "-D", "--undefined-only", str(path)], capture_output=True,
                         text=True, check=True).stdout
    return "python" not in ldd.lower() and und.strip() and not re.search(r"^\s*U\s+_?Py", und, re.M)


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_c_host_runs_the_native_offset_container_like_fmpy(runner, offset_containers, version):
    """20 s of the offset experiment (AFNTSMDC) in the C host equals fmpy.simulate_fmu of the
    same container bit for bit; no library of the process has Python (LD_DEBUG lists every
    library the dynamic loader opened, the container's dlopen of its components included)."""
    import fmpy
    f, d = offset_containers[version]
    binaries = sorted(d.rglob("*.so"))
    assert len(binaries) == 4            # container_fmu + reference + controller + plant
    assert all(_no_python(b) for b in binaries + [runner]), binaries
    env = {"LD_DEBUG": "libs", "LD_DEBUG_OUTPUT": str(d / "ld")}
    res = subprocess.run([str(runner), str(d), "--steps", str(N), "--step", str(H)],
                         capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    loaded = "".join(p.read_text() for p in d.glob("ld*"))
    opened = set(re.findall(r"calling init: (\S+)", loaded))
    assert any("NWMR_AFNTSMDC.so" in o for o in opened) and any("NWMRPlant.so" in o for o in opened)
    assert not [o for o in opened if "python" in o.lower()], opened
    lines = res.stdout.strip().splitlines()
    head = lines[0].split(",")
    rows = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    want = fmpy.simulate_fmu(str(f), stop_time=N * H, output_interval=H, output=head[1:])
    assert rows.shape == (N + 1, len(head)) and len(want) == N + 1
    assert {"plant.x", "controller.tau_R", "reference.x_r"} <= set(head)
    for j, name in enumerate(head[1:], start=1):
        assert np.array_equal(rows[:, j], want[name]), name
    # and it is the closed loop: the robot converged onto the circle
    from nwmr_cosim.laws.metrics import tracking_errors
    e = tracking_errors(want["plant.x"], want["plant.y"], want["plant.phi"],
                        want["reference.x_r"], want["reference.y_r"], want["reference.phi_r"])
    late = want["time"] >= 10.0
    assert max(float(np.max(np.abs(a[late]))) for a in e[:2]) < 0.02


@pytest.fixture(scope="module")
def fuzzer(tmp_path_factory):
    import fmpy
    exe = tmp_path_factory.mktemp("c_host") / "fmi_fuzz"
    res = subprocess.run(["gcc", "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-g", "-Wall", "-Wextra",
                          "-Wno-format-truncation", "-Werror",
                          f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe),
                          str(C_HOST / "fmi_fuzz.c"), "-ldl", "-lm"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return exe


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not on PATH")
@pytest.mark.parametrize("what, version", [
    ("AFNTSMDC", 3),                               # the default run's case; the rest: --exhaustive
    *(pytest.param(w, v, marks=pytest.mark.exhaustive)
      for w, v in [("AFNTSMDC", 2), (KANAYAMA, 2), ("circle", 3), ("disturbance", 2)])])
def test_exported_fmus_survive_random_call_sequences(fuzzer, tmp_path, what, version):
    """The exported FMUs (not only the test models of test_native_c_host) under
    tests/c_host/fmi_fuzz: 1000 instantiate/free cycles of random FMI calls, valgrind-clean."""
    import fmpy
    f = tmp_path / "x.fmu"
    if what == "circle":
        export_reference("circle", f, fmi_version=version)
    elif what == "disturbance":
        export_disturbance(builtin("disturbance").disturbances, f, fmi_version=version)
    else:
        export_controller(what, f, fmi_version=version)
    d = fmpy.extract(str(f), unzipdir=str(tmp_path / "x"))
    from test_native_c_host import fuzz_under_valgrind
    fuzz_under_valgrind(fuzzer, d, seed=11)


@pytest.mark.slow       # reports on the slow tests above; without them it only skips
def test_report_worst_back_to_back(capsys):
    """Prints the worst relative differences measured above (run with -s)."""
    if not WORST:
        pytest.skip("run with the back-to-back tests")
    with capsys.disabled():
        print("\nworst relative differences (native source FMU vs Python):")
        for k, v in WORST.items():
            print(f"  {k}: {v:.3g}")
    assert max(WORST.values()) <= 1e-12
