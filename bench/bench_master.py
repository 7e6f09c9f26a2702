"""Per-step cost of the co-simulation master, measured in one run (timings live here, never in
tests):

  (a) a bare fmpy loop on the plant: fmu.setReal(inputs) + fmu.doStep + fmu.getReal(outputs)
  (b) the master with a zero controller
  (c) the master with AFNTSMDC
  (a') the same bare loop with fmpy's ctypes functions called directly (three ctypes calls
       a step; (b) makes one, to trampoline.nwmr_plant_step, so b < a' is possible)

and the ratios b/a and c/a (target b/a <= 1.3), then the wall time of the twelve 20 s runs of
`nwmr-cosim paper` (in-process, 1 and 2 workers; target < 3 s) and of the whole command.

    python bench/bench_master.py [--steps 20000] [--repeat 5] [--fmi-version 2]
"""

import argparse
import ctypes
import subprocess
import sys
import tempfile
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from nwmr_cosim.controllers import make_controller
from nwmr_cosim.sim.master import OUTPUTS, Master, ZeroController
from nwmr_cosim.paper.study import paper_scenarios, run_scenarios
from nwmr_cosim.fmi.plant import bundled_fmu
from nwmr_cosim.laws.trajectories import make_trajectory


def bare_fmpy(fmi_version, N, h=0.01):
    path = bundled_fmu(fmi_version=fmi_version)
    md = read_model_description(path)
    unzip = extract(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = [vr[k] for k in ("tau_R", "tau_L", "F_d", "T_d")]
    outs = [vr[k] for k in OUTPUTS]
    if fmi_version == 2:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bare")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        put, get = fmu.setReal, fmu.getReal
    else:
        fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bare")
        fmu.instantiate()
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        put, get = fmu.setFloat64, fmu.getFloat64
    do = fmu.doStep
    y = get(outs)
    t0 = time.perf_counter()
    for n in range(N):
        put(ins, [0.0, 0.0, 0.0, 0.0])
        do(n * h, h)
        y = get(outs)
    dt = time.perf_counter() - t0
    fmu.terminate()
    fmu.freeInstance()
    return dt / N, y


def bare_ctypes(fmi_version, N, h=0.01):
    """fmpy's loaded library, its C functions called directly with preallocated arrays."""
    path = bundled_fmu(fmi_version=fmi_version)
    md = read_model_description(path)
    unzip = extract(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = (ctypes.c_uint32 * 4)(*[vr[k] for k in ("tau_R", "tau_L", "F_d", "T_d")])
    outs = (ctypes.c_uint32 * len(OUTPUTS))(*[vr[k] for k in OUTPUTS])
    u = (ctypes.c_double * 4)()
    y = (ctypes.c_double * len(OUTPUTS))()
    no = len(OUTPUTS)
    if fmi_version == 2:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="raw")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        s, d, g = fmu.dll["fmi2SetReal"], fmu.dll["fmi2DoStep"], fmu.dll["fmi2GetReal"]
        c = fmu.component
        s.argtypes = g.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
        d.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        t0 = time.perf_counter()
        for n in range(N):
            s(c, ins, 4, u)
            d(c, n * h, h, 1)
            g(c, outs, no, y)
        dt = time.perf_counter() - t0
    else:
        fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="raw")
        fmu.instantiate()
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        s, d, g = fmu.dll["fmi3SetFloat64"], fmu.dll["fmi3DoStep"], fmu.dll["fmi3GetFloat64"]
        c = fmu.component
        vp = ctypes.c_void_p
        s.argtypes = g.argtypes = [vp, vp, ctypes.c_size_t, vp, ctypes.c_size_t]
        d.argtypes = [vp, ctypes.c_double, ctypes.c_double, ctypes.c_bool, vp, vp, vp, vp]
        fl = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()]
        p = [ctypes.byref(f) for f in fl]
        t0 = time.perf_counter()
        for n in range(N):
            s(c, ins, 4, u, 4)
            d(c, n * h, h, True, p[0], p[1], p[2], p[3])
            g(c, outs, no, y, no)
        dt = time.perf_counter() - t0
    fmu.terminate()
    fmu.freeInstance()
    return dt / N


def master_cost(master, ctrl, N, h=0.01):
    traj = make_trajectory("circle")
    res = master.run(ctrl, traj, N * h, step=h, record_diagnostics=not isinstance(ctrl, ZeroController))
    assert res.ok, res.fail_reason
    return res.wall_time / N


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--fmi-version", type=int, choices=(2, 3), default=2)
    ap.add_argument("--skip-cli", action="store_true", help="skip the full `nwmr-cosim paper` timing")
    a = ap.parse_args()
    N, v = a.steps, a.fmi_version
    print(f"per-step cost, FMI {v}, {N} steps, best of {a.repeat} (n_substeps = FMU default)")
    m = Master(fmi_version=v)
    best = {"a": 1e9, "a'": 1e9, "b": 1e9, "c": 1e9}
    for _ in range(a.repeat):     # interleaved, so drifts in machine load hit all alike
        best["a"] = min(best["a"], bare_fmpy(v, N)[0])
        best["a'"] = min(best["a'"], bare_ctypes(v, N))
        best["b"] = min(best["b"], master_cost(m, ZeroController(), N))
        best["c"] = min(best["c"], master_cost(m, make_controller("AFNTSMDC"), N))
    m.close()
    labels = {"a": "bare fmpy setReal+doStep+getReal", "a'": "bare ctypes set+doStep+get",
              "b": "master, zero controller", "c": "master, AFNTSMDC (+diagnostics)"}
    for k in ("a", "a'", "b", "c"):
        print(f"  ({k:2s}) {labels[k]:<36s} {1e6 * best[k]:8.2f} us/step")
    print(f"  b/a = {best['b'] / best['a']:.3f}   (target <= 1.3)")
    print(f"  c/a = {best['c'] / best['a']:.3f}")
    raw = best["a'"]
    print(f"  b/a' = {best['b'] / raw:.3f}   (master overhead over raw C calls)")

    print("\n`nwmr-cosim paper`: twelve 20 s runs")
    sc = paper_scenarios()
    for workers in (1, 2):
        t0 = time.perf_counter()
        res = run_scenarios(sc, fmi_version=v, workers=workers)
        dt = time.perf_counter() - t0
        ok = sum(r.ok for e in res.values() for r in e.values())
        print(f"  simulation, {workers} worker(s): {dt:.3f} s ({ok}/12 ok; target < 3 s)")
    if not a.skip_cli:
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "paper", "-o", d,
                                "--fmi-version", str(v)], capture_output=True, text=True)
            dt = time.perf_counter() - t0
            line = [ln for ln in p.stdout.splitlines() if ln.startswith("simulation ")]
            print(f"  whole command (start-up, runs, CSV, figures, report): {dt:.2f} s, rc {p.returncode}"
                  + (f"; it reports: {line[-1]}" if line else ""))


if __name__ == "__main__":
    main()
