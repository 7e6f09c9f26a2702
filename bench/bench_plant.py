"""Cost of one plant doStep called from Python through fmpy, next to an empty fmpy call.

    python bench/bench_plant.py [--steps N]

Both are measured in the same run, so the ratio is meaningful on any machine:
- empty call:   fmu.setReal([], [])     (ctypes round trip, no work in the FMU)
- doStep:       fmu.doStep(t, 0.01)      (n_substeps RK4 sub-steps of the 9-state model)
- step+io:      setReal(4 inputs) + doStep + getReal(5 outputs), what a master does per step
"""

import argparse
import shutil
import tempfile
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from nwmr_cosim.plant import bundled_fmu


def _per_call(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=20000)
    args = p.parse_args(argv)

    path = bundled_fmu(2)
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    tmp = tempfile.mkdtemp()
    try:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, tmp),
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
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
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"{'call':<32}{'us/call':>10}{'ratio':>8}")
    for name, t in (("empty fmpy call (setReal [])", empty), ("doStep", step),
                    ("setReal(4) + doStep + getReal(5)", full)):
        print(f"{name:<32}{t * 1e6:>10.2f}{t / empty:>8.2f}")


if __name__ == "__main__":
    main()
