"""Test helper: one exported FMU run alone by an FMI tool (fmpy, libcosim, ecos) and by the
project's own driver (nwmr_cosim.fmi.instance) with the same start values and the same
communication points; and fmutool's checker. No pytest in here (tests/test_importers.py).

Every run: start values VALUES[kind] (parameters and constant inputs), initialise at t = 0,
N_STEPS steps of H, the outputs after initialisation and after each step. Communication
points: fmpy and ecos t_n = n H; libcosim counts integer nanoseconds (t_n = n * 10_000_000 /
1e9, h_n = t_{n+1} - t_n), so the project's driver is given those ("clock").
"""

import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
H = 0.01
N_STEPS = 200           # 2 s: every controller integrator and the plant's lag move
# constant inputs and a few parameters, so that every output moves (all inputs 0 would leave a
# controller's outputs at 0 and the plant at rest)
VALUES = {
    "plant": {"tau_R": 0.5, "tau_L": 0.3, "F_d": 0.2, "x0": -0.1, "phi0": 0.2},
    "controller": {"x": -0.05, "y": 0.02, "phi": 0.1, "v": 0.2, "omega": 0.1, "x_r": 0.1,
                   "y_r": -0.03, "phi_r": 0.15, "v_r": 0.42, "omega_r": 0.7, "dv_r": 0.01,
                   "domega_r": -0.02},
    "reference": {},
    # the disturbance scenario's half-sine moved from 12 s into the 2 s run
    "disturbance": {"t_start[1]": 0.5, "t_end[1]": 1.0}}
VALUES["user-controller"] = VALUES["controller"]


def outputs_of(path):
    from fmpy import read_model_description
    md = read_model_description(str(path))
    return [v.name for v in md.modelVariables if v.causality == "output"], md


def clock(kind):
    """(times t_0..t_N, step sizes h_0..h_{N-1}) the tool `kind` passes to doStep."""
    if kind == "libcosim":
        ns = int(round(H * 1e9))
        t = [(n * ns) / 1e9 for n in range(N_STEPS + 1)]
    else:
        t = [n * H for n in range(N_STEPS + 1)]
    if kind == "ecos":                 # ecos passes the step size itself
        return t, [H] * N_STEPS
    return t, [t[n + 1] - t[n] for n in range(N_STEPS)]


def run_project(path, kind, clock_of="fmpy"):
    """The project's driver: rows (N+1, outputs) with the tool's communication points."""
    from nwmr_cosim.fmi.instance import open_fmu
    outs, md = outputs_of(path)
    t, h = clock(clock_of)
    inst = open_fmu(path, "cs", "m")
    try:
        inst.initialize(0.0, None, dict(VALUES[kind]))
        vrs = [inst.vr(k) for k in outs]
        rows = [inst.get_real(vrs)]
        for n in range(N_STEPS):
            inst.do_step(t[n], h[n])
            rows.append(inst.get_real(vrs))
        inst.terminate()
    finally:
        inst.close()
    return outs, np.array(rows, float)


def run_fmpy(path, kind):
    from fmpy import simulate_fmu
    outs, _ = outputs_of(path)
    res = simulate_fmu(str(path), start_time=0.0, stop_time=N_STEPS * H, step_size=H,
                       output_interval=H, start_values=dict(VALUES[kind]), output=outs,
                       fmi_type="CoSimulation")
    assert len(res) == N_STEPS + 1, len(res)
    return outs, np.column_stack([res[k] for k in outs])


class LibcosimRefused(RuntimeError):
    """libcosim did not load the FMU (its slave is NULL)."""


def run_libcosim(path, kind):
    """Row 0 is NaN: libcosim initialises inside the first step (nothing to read before it)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    log_output_level(CosimLogLevel.ERROR)
    outs, md = outputs_of(path)
    types = {v.name: v.type for v in md.modelVariables}
    ex = CosimExecution.from_step_size(step_size=int(round(H * 1e9)))
    slave = CosimLocalSlave(fmu_path=str(path), instance_name="m")
    if not slave.ptr():      # add_local_slave would dereference it: a segfault, not an error
        raise LibcosimRefused(f"libcosim cannot load '{path}' (FMI {md.fmiVersion}; libcosimpy "
                              "0.0.6 loads FMI 1.0 and 2.0 only)")
    idx = ex.add_local_slave(slave)
    if idx < 0:
        raise RuntimeError(f"libcosim cannot add '{path}'")
    ref = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    for k, val in VALUES[kind].items():
        if types[k] in ("Integer", "Int32"):
            ex.integer_initial_value(idx, ref[k], int(val))
        else:
            ex.real_initial_value(idx, ref[k], float(val))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    Y = np.full((N_STEPS + 1, len(outs)), np.nan)
    vrs = [ref[k] for k in outs]
    for n in range(N_STEPS):
        if not ex.step(1):
            raise RuntimeError(f"libcosim step {n} failed on '{path}'")
        Y[n + 1] = obs.last_real_values(idx, vrs)
    del obs, ex
    return outs, Y


def run_ecos(path, kind):
    from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure
    EcosLib.set_log_level("err")
    outs, md = outputs_of(path)
    types = {v.name: v.type for v in md.modelVariables}
    values = {f"m::{k}": (int(v) if types[k] in ("Integer", "Int32") else float(v))
              for k, v in VALUES[kind].items()}
    with EcosSimulationStructure() as ss:
        ss.add_model("m", str(path))
        if values:
            ss.add_parameter_set("start", values)
        sim = EcosSimulation(structure=ss, step_size=H)
    try:
        if not sim.init(parameter_set="start" if values else None):
            raise RuntimeError(f"ecos cannot initialise '{path}': {EcosLib.get_last_error()}")
        rows = [[sim.get_real(f"m::{k}") for k in outs]]
        for _ in range(N_STEPS):
            sim.step()
            rows.append([sim.get_real(f"m::{k}") for k in outs])
        sim.terminate()
    finally:
        sim.free()
    return outs, np.array(rows, float)


# fmutool's console script, called once per FMU in one process (its import is half of a check's
# time): each call's output (its logger writes to the sys.stdout it finds) goes to a buffer of
# its own, its log handlers are removed after it, its exit code is kept
_FMUTOOL_BATCH = r"""
import io, json, logging, sys
from fmu_manipulation_toolbox.cli.fmutool import fmutool
out, err, results = sys.stdout, sys.stderr, []
for path in sys.argv[1:]:
    buf = io.StringIO()
    sys.stdout = sys.stderr = buf
    sys.argv = ["fmutool", "-input", path, "-check"]
    try:
        fmutool()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.stdout, sys.stderr = out, err
        log = logging.getLogger("fmu_manipulation_toolbox")
        for h in list(log.handlers):
            log.removeHandler(h)
        log.setLevel(logging.NOTSET)
    results.append((code, buf.getvalue()))
print(json.dumps(results))
"""


def fmutool_check_all(paths):
    """[(passed, output)] of ``fmutool -input FMU -check`` for each FMU of paths: passed when it
    reports the FMU compliant with its FMI version, no semantic error, and nothing at WARNING
    or above (fmutool exits 0 whatever it finds, so its output is read)."""
    import json
    paths = [str(p) for p in paths]
    res = subprocess.run([sys.executable, "-c", _FMUTOOL_BATCH, *paths], capture_output=True,
                         text=True, timeout=120 * max(len(paths), 1))
    assert res.returncode == 0, res.stderr[-3000:]
    out = []
    for code, text in json.loads(res.stdout.strip().splitlines()[-1]):
        bad = [ln for ln in text.splitlines() if re.match(r"\s*(WARNING|ERROR|CRITICAL)\b", ln)]
        out.append((code == 0 and re.search(r"compliant with FMI-[23]\.0", text) is not None
                    and "No semantic error" in text and not bad, text))
    return out


def fmutool_check(path):
    """(passed, output) of ``fmutool -input FMU -check`` for one FMU (``fmutool_check_all``)."""
    return fmutool_check_all([path])[0]


def ssp_members(ssp, workdir):
    """The FMUs inside an SSP, extracted into workdir: {component source name: Path}."""
    import zipfile
    out = {}
    with zipfile.ZipFile(ssp) as z:
        for n in z.namelist():
            if n.endswith(".fmu"):
                p = Path(workdir) / Path(ssp).stem / Path(n).name
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(z.read(n))
                out[Path(n).name] = p
    return out


def tmpdir():
    return Path(tempfile.mkdtemp(prefix="nwmr_importer_"))
