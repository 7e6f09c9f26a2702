"""No Python in the loop: the plain C hosts under tests/c_host/ (no libpython linked) load the
native FMUs (plant and sampled, FMI 2 and 3).

- fmi_fuzz: 1000 instantiate/free cycles with seeded random FMI call sequences (calls out of
  order, unknown value references, wrong GUID, NaN/inf, corrupted/truncated states, calls after
  an error, FMU states left to FreeInstance) under valgrind: no crash, no memory error, no leak,
  no broken invariant.
- fmu_runner: the generic single-FMU runner prints the same outputs, bit for bit, as fmpy
  stepping the same FMU with the same values; it also runs an fmpy container FMU (FMI 2 and 3)
  of native components (sine source -> integrator -> plant torque) equal to fmpy's run of it.
"""

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import PlantInstance
from test_native_fmu import native_fmus  # noqa: F401  (fixture)

# every test here needs the C hosts compiled and the native FMUs built (several s before the
# first test); the FMUs themselves have fast tests in test_native_fmu.py and test_plant_fmu.py
pytestmark = pytest.mark.slow

C_HOST = Path(__file__).parent / "c_host"
H = 0.01


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    """{"runner": path, "fuzz": path}: the C hosts compiled with gcc (only libc + libdl + libm)."""
    import fmpy
    d = tmp_path_factory.mktemp("c_host")
    out = {}
    for name, src in (("runner", "fmu_runner.c"), ("fuzz", "fmi_fuzz.c")):
        exe = d / name
        res = subprocess.run(["gcc", "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-g", "-Wall", "-Wextra",
                              "-Wno-format-truncation", "-Werror", f"-I{Path(fmpy.__file__).parent / 'c-code'}",
                              "-o", str(exe), str(C_HOST / src), "-ldl", "-lm"], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        out[name] = exe
    return out


@pytest.fixture(scope="module")
def unzipped(native_fmus, plant_unzipped):  # noqa: F811
    """{(name, version): (directory, ModelDescription)} for the sampled test FMUs and the plant."""
    out = {k: (d, md) for k, (_, d, md) in native_fmus.items()}
    out.update({("plant", v): plant_unzipped[v] for v in (2, 3)})
    return out


def binaries(unzipped):
    for (name, v), (d, md) in unzipped.items():
        yield from Path(d, "binaries").rglob("*.so")


def test_no_python_in_hosts_or_binaries(hosts, unzipped):
    """ldd: no libpython; nm -D --undefined-only: no Py* symbol, in the hosts and every native binary."""
    files = list(hosts.values()) + list(binaries(unzipped))
    assert len(files) == 2 + 6
    for f in files:
        ldd = subprocess.run(["ldd", str(f)], capture_output=True, text=True, check=True).stdout
        assert "python" not in ldd.lower(), (f, ldd)
        und = subprocess.run(["nm", "-D", "--undefined-only", str(f)], capture_output=True, text=True, check=True).stdout
        assert und.strip(), f
        assert not re.search(r"^\s*U\s+_?Py", und, re.M), (f, und)


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not on PATH (Debian: apt-get install valgrind)")
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", ["integrator", "sine", "plant"])
def test_random_call_sequences_under_valgrind(hosts, unzipped, name, version):
    d, _ = unzipped[name, version]
    fuzz_under_valgrind(hosts["fuzz"], d, seed=7 + version)


def fuzz_under_valgrind(fuzzer, unzip_dir, seed):
    """tests/c_host/fmi_fuzz on an extracted FMU under valgrind: 1000 instantiate/free cycles
    of random FMI calls; asserts no violation, no leak or memory error, and that the sequences
    reached every region (errors, successful steps, restored and forgotten states)."""
    res = subprocess.run(["valgrind", "-q", "--leak-check=full", "--show-leak-kinds=definite,indirect",
                          "--errors-for-leak-kinds=definite,indirect", "--error-exitcode=99",
                          str(fuzzer), str(unzip_dir), "--cycles", "1000", "--seed", str(seed)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    m = re.search(r"cycles=1000 calls=(\d+) error_statuses=(\d+) steps_ok=(\d+) states_restored=(\d+) "
                  r"wrong_guids=(\d+) states_left_to_free_instance=(\d+) violations=0", res.stdout)
    assert m, res.stdout
    calls, errors, steps, restored, guids, left = map(int, m.groups())
    assert errors > 1000 and steps > 100 and restored > 50 and guids > 10 and left > 50, res.stdout
    assert "definitely lost" not in res.stderr and "Invalid" not in res.stderr, res.stderr


def run_runner(hosts, d, *args):
    res = subprocess.run([str(hosts["runner"]), str(d), *map(str, args)], capture_output=True, text=True, timeout=60)
    return res


def parse_csv(text):
    lines = text.strip().splitlines()
    head = lines[0].split(",")
    return head, np.array([[float(x) for x in line.split(",")] for line in lines[1:]])


def fmpy_rows(version, d, md, sets, outputs, steps, log_proxy):
    """What fmpy reads from the same FMU: outputs after initialisation and after each step."""
    p = PlantInstance(version, "cs", d, md, log_proxy=log_proxy).instantiate()
    try:
        p.set(**sets)
        p.enter_init()
        p.exit_init()
        rows = [[0.0] + list(p.get(*outputs))]
        for n in range(steps):
            p.step(n * H, H)
            rows.append([(n + 1) * H] + list(p.get(*outputs)))
        return np.array(rows)
    finally:
        p.free()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name, sets", [
    ("integrator", dict(k=3.0, u=0.7, x_start=-0.25, flip=1)),
    ("sine", dict(A=0.5)),
    ("plant", dict(tau_R=0.03, tau_L=0.01, x0=-0.1, dm=3.6, n_substeps=4)),
])
def test_runner_equals_fmpy_bit_for_bit(hosts, unzipped, fmi2_log_proxy, name, sets, version):
    d, md = unzipped[name, version]
    res = run_runner(hosts, d, "--steps", 150, "--step", H, *[f"{k}={v}" for k, v in sets.items()])
    assert res.returncode == 0, res.stderr
    head, rows = parse_csv(res.stdout)
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert head == ["time"] + outputs
    want = fmpy_rows(version, d, md, sets, outputs, 150, fmi2_log_proxy)
    assert rows.shape == (151, 1 + len(outputs))
    assert np.array_equal(rows, want)


@pytest.mark.parametrize("version", [2, 3])
def test_runner_errors_are_one_line(hosts, unzipped, version):
    d, _ = unzipped["integrator", version]
    res = run_runner(hosts, d, "nope=1")
    assert res.returncode == 2 and "nope is not a variable of Test_Integrator" in res.stderr
    res = run_runner(hosts, d, "k=0")
    assert res.returncode == 1
    assert "k = 0.0 is out of range; allowed: > 0 and <= 10" in res.stderr
    assert "k=0 returned status 3" in res.stderr
    res = run_runner(hosts, d, "--step", "-1")
    assert res.returncode == 2 and "--step = -1 is out of range" in res.stderr


def build_container(files, connections, fmi_version, output, step=0.01):
    """A container FMU (fmpy.container_fmu, as nwmr_cosim.export.container does) of the FMUs in files
    {component: path} with connections [(from, output, to, input)]; every output is exposed."""
    import tempfile
    import uuid
    import zipfile

    import attrs
    from fmpy import read_model_description
    from fmpy.container_fmu.cli import create_container_fmu
    from fmpy.container_fmu.config import Component, Configuration, Connection
    from fmpy.model_description import CoSimulation, DefaultExperiment, ModelDescription, ModelVariable, Unknown
    from nwmr_cosim.export.container import _drop_fmi2_time
    real = "Float64" if fmi_version == 3 else "Real"
    comps, cvars = {}, {}
    for name, path in files.items():
        md = read_model_description(str(path))
        comps[name] = Component(name=name, filename=Path(path), modelDescription=md)
        cvars[name] = {v.name: v for v in md.modelVariables}
    variables = [ModelVariable(name="time", type=real, causality="independent", variability="continuous")]
    mappings, outputs = {}, []
    for comp in files:
        for v in cvars[comp].values():
            if v.causality == "output":
                mv = ModelVariable(name=f"{comp}.{v.name}", type=real, causality="output", variability="continuous")
                mv.initial = "calculated"
                variables.append(mv)
                outputs.append(mv)
                mappings[mv] = [(comps[comp], v)]
    md = ModelDescription(
        fmiVersion=f"{fmi_version}.0", modelName="TestLoop", instantiationToken="{" + str(uuid.uuid4()) + "}",
        generationTool="test", defaultExperiment=DefaultExperiment(startTime="0.0", stopTime="1.0", stepSize=repr(step)),
        coSimulation=CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=step),
        modelVariables=variables, outputs=[Unknown(variable=v, dependencies=[]) for v in outputs],
        initialUnknowns=[Unknown(variable=v, dependencies=[]) for v in outputs])

    def f64(a, n):  # the binary wants FMI 3 type names
        return [attrs.evolve(cvars[a][n], type="Float64")]
    config = Configuration(parallelDoStep=False, modelDescription=md, components=list(comps.values()),
                           connections=[Connection(comps[a], f64(a, ac), comps[b], f64(b, bc))
                                        for a, ac, b, bc in connections],
                           variableMappings=mappings)
    with tempfile.TemporaryDirectory() as td:
        work, built = Path(td) / "c", Path(td) / "b.fmu"
        work.mkdir()
        create_container_fmu(config, work, built)
        with zipfile.ZipFile(built) as zin, zipfile.ZipFile(output, "w", zipfile.ZIP_DEFLATED) as zout:
            for info in zin.infolist():
                if info.filename == "Container.zip":  # fmpy zips its work directory into itself
                    continue
                data = zin.read(info.filename)
                if info.filename == "modelDescription.xml" and fmi_version == 2:
                    data = _drop_fmi2_time(data)
                zout.writestr(info, data)
    return output


@pytest.mark.parametrize("version", [2, 3])
def test_runner_runs_a_container_of_native_fmus(hosts, native_fmus, plant_fmu_paths, tmp_path, version):  # noqa: F811
    import fmpy
    files = {"sine": native_fmus["sine", version][0], "integ": native_fmus["integrator", version][0],
             "plant": plant_fmu_paths[version]}
    out = build_container(files, [("sine", "y", "integ", "u"), ("integ", "ku", "plant", "tau_R")], version,
                          tmp_path / f"loop{version}.fmu")
    d = fmpy.extract(str(out), unzipdir=str(tmp_path / "loop"))
    res = run_runner(hosts, d, "--steps", 200, "--step", H)
    assert res.returncode == 0, res.stderr
    head, rows = parse_csv(res.stdout)
    want = fmpy.simulate_fmu(str(out), stop_time=200 * H, output_interval=H, output=head[1:])
    assert rows.shape == (201, len(head)) and len(want) == 201
    for j, name in enumerate(head[1:], start=1):
        assert np.array_equal(rows[:, j], want[name]), name
    assert np.any(rows[:, head.index("plant.x")] != 0.0)   # the torque reached the plant
