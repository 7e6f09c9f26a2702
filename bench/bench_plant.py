"""Cost of one plant doStep called from Python through fmpy, next to an empty fmpy call.

    python bench/bench_plant.py [--steps N]

Both are measured in the same run, so the ratio is meaningful on any machine:
- empty call:   fmu.setReal([], [])     (ctypes round trip, no work in the FMU)
- doStep:       fmu.doStep(t, 0.01)      (n_substeps RK4 sub-steps of the 9-state model)
- step+io:      setReal(4 inputs) + doStep + getReal(5 outputs), what a master does per step
- T_act:        a 20 s open-loop run (2000 steps of step+io) for actuator lags from none to
                1e-9 s (issue 12 item 5: before the closed-form lag, 1e-7 s took hours and
                1e-9 s diverged at t = 0); each must cost about what T_act = 0 costs
"""

import argparse
import shutil
import tempfile
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from nwmr_cosim.fmi.plant import bundled_fmu


def _per_call(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


LAGS = (0.0, 0.02, 1e-5, 1e-7, 1e-9)


def _open_loop_run(fmu, inputs, outputs, n=2000, h=0.01):
    """Wall time (s) of n steps of setReal + doStep + getReal with smooth torques; frees fmu."""
    import math
    t0 = time.perf_counter()
    for k in range(n):
        t = k * h
        fmu.setReal(inputs, [0.04 * math.sin(1.3 * t) + 0.01, 0.03 * math.sin(0.8 * t + 1.0), 0.0, 0.0])
        fmu.doStep(t, h)
        y = fmu.getReal(outputs)
    elapsed = time.perf_counter() - t0
    if not all(math.isfinite(v) for v in y):
        raise SystemExit(f"bench_plant: the run with the lag diverged: {y}")
    fmu.terminate()
    fmu.freeInstance()
    return elapsed


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=20000)
    args = p.parse_args(argv)

    path = bundled_fmu(2)
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    tmp = tempfile.mkdtemp()
    try:
        unzipped = extract(path, tmp)

        def instance(T_act=0.0):
            f = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
            f.instantiate()
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.setReal([vr["T_act"]], [T_act])
            f.exitInitializationMode()
            return f
        fmu = instance()
        inputs = [vr[n] for n in ("tau_R", "tau_L", "F_d", "T_d")]
        outputs = [vr[n] for n in ("x", "y", "phi", "v", "omega")]
        h = 0.01
        state = {"n": 0}

        def do_step():
            fmu.doStep(state["n"] * h, h)
            state["n"] += 1

        def step_io():
            fmu.setReal(inputs, [0.1, 0.05, 0.0, 0.0])
            fmu.doStep(state["n"] * h, h)
            state["n"] += 1
            return fmu.getReal(outputs)

        n = args.steps
        empty = _per_call(lambda: fmu.setReal([], []), n)
        step = _per_call(do_step, n)
        full = _per_call(step_io, n)
        fmu.terminate()
        fmu.freeInstance()
        lag_runs = {T_act: _open_loop_run(instance(T_act), inputs, outputs) for T_act in LAGS}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"{'call':<32}{'us/call':>10}{'ratio':>8}")
    for name, t in (("empty fmpy call (setReal [])", empty), ("doStep", step),
                    ("setReal(4) + doStep + getReal(5)", full)):
        print(f"{name:<32}{t * 1e6:>10.2f}{t / empty:>8.2f}")
    print(f"\n{'20 s open loop, T_act (s)':<32}{'ms/run':>10}{'ratio':>8}")
    for T_act, t in lag_runs.items():
        print(f"{T_act:<32g}{t * 1e3:>10.1f}{t / lag_runs[0.0]:>8.2f}")


if __name__ == "__main__":
    main()
