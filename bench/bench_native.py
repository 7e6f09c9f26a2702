"""Native controller FMUs vs the Python controllers, measured in one run (issue 11, item 8;
timings live here, never in tests):

  closed-loop cost per step (20 s offset experiment, 2000 steps, the project's master,
  record_diagnostics as in paper / run / sweep):
    (0) the master with a zero controller (the floor: plant FMU + loop)
    (a) the Python controller
    (b) the native controller FMU through FMUController (target b/a <= 0.6 for AFNTSMDC)
    (c) the native container FMU (reference + controller + plant) stepped by fmpy
        (nwmr_cosim.export.container.export_container with backend="native"; when this tree's
        export_container has no native backend, the pythonfmu container is measured and
        labelled as such)
  sweep runs/s, native vs Python, on the same config (examples/sweep.toml, sequential
  executor so dask start-up is not in the figure; target >= 1.5x)

Each pair is measured alternately (a, b, a, b, ...) and the best of --repeat is kept: the
machine may be shared, and alternation keeps a load change from favouring one side.

    python bench/bench_native.py [--repeat 21] [--samples 10] [--controllers AFNTSMDC CKC]
"""

import argparse
import os
import sys
import tempfile
import time

from nwmr_cosim.sim import native_controllers as native_backend
from nwmr_cosim.sim import runner
from nwmr_cosim.sim.master import ZeroController
from nwmr_cosim.scenario.scenario import builtin
from nwmr_cosim.laws.trajectories import make_trajectory


def per_step(m, sc, ctrl):
    """us per step of one closed-loop run (the master's own wall time of the loop)."""
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    res = m.run(ctrl, traj, sc.duration, step=sc.step, offset=sc.initial_offset)
    assert res.ok, res.fail_reason
    return res.wall_time / res.n_steps * 1e6


def closed_loop(m, sc, names, repeat):
    """zero (us/step) and {controller: (a, b)}: best of ``repeat``, zero, a and b alternating."""
    zero, out = [], {}
    objs = {c: (runner.make_run_objects(sc, c)[0],
                runner.make_run_objects(sc, c, "native", m.fmi_version)[0]) for c in names}
    rows = {c: ([], []) for c in names}
    for _ in range(repeat):                  # alternate, so a load change hits all alike
        zero.append(per_step(m, sc, ZeroController()))
        for c, (py, nat) in objs.items():
            rows[c][0].append(per_step(m, sc, py))
            rows[c][1].append(per_step(m, sc, nat))
    for c, (a, b) in rows.items():
        out[c] = (min(a), min(b))
    return min(zero), out


def container(sc_name, controller, repeat, fmi_version=2):
    """(us per step, label) of the container FMU stepped by fmpy.simulate_fmu."""
    import inspect
    import fmpy
    from nwmr_cosim.export.container import export_fmpy_container as export_container
    label = "native container"
    kw = {}
    if "backend" in inspect.signature(export_container).parameters:
        kw["backend"] = "native"
    else:
        label = "pythonfmu container (export_container has no native backend in this tree)"
    with tempfile.TemporaryDirectory() as d:
        path = export_container(sc_name, os.path.join(d, "loop.fmu"), controller=controller,
                                fmi_version=fmi_version, **kw)
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            r = fmpy.simulate_fmu(str(path), stop_time=20.0, step_size=0.01,
                                  output_interval=0.01, output=["x"])
            best = min(best, (time.perf_counter() - t0) / (len(r) - 1) * 1e6)
    return best, label


def sweep_rate(samples, repeat):
    from nwmr_cosim.montecarlo.sweep import load_config, run_sweep
    here = os.path.dirname(os.path.abspath(__file__))
    cfg_path = os.path.join(here, "..", "examples", "sweep.toml")
    rates = {"python": [], "native": []}
    for _ in range(repeat):
        for backend in ("python", "native"):           # alternate
            cfg = load_config(cfg_path, samples=samples, backend=backend)
            with tempfile.TemporaryDirectory() as d:
                out = run_sweep(cfg, d, scheduler="sequential", progress=False, summary=False,
                                figures=False)
            rates[backend].append(out.runs_this_call / out.elapsed_s)
    return max(rates["python"]), max(rates["native"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=21)
    ap.add_argument("--samples", type=int, default=10, help="sweep samples per measurement")
    ap.add_argument("--controllers", nargs="+", default=["AFNTSMDC", "CSMDC", "RSMKC", "CKC"])
    ap.add_argument("--fmi-version", type=int, choices=(2, 3), default=2)
    ap.add_argument("--no-container", action="store_true")
    args = ap.parse_args(argv)
    sc = builtin("offset").validate()
    m = runner.master_for(None, args.fmi_version)
    native_backend.prepare([sc], m.fmi_version)          # builds outside the timing
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (shared machine: "
          "absolute numbers are noisy, the ratios are of alternating runs)")
    zero, rows = closed_loop(m, sc, args.controllers, args.repeat)
    print(f"closed loop, offset experiment, FMI {args.fmi_version}, us per step "
          f"(best of {args.repeat}):")
    print(f"  (0) zero controller        {zero:7.2f}")
    for c, (a, b) in rows.items():
        print(f"  {c:<9s} (a) Python {a:7.2f}   (b) native FMU {b:7.2f}   b/a = {b / a:.2f}"
              f"   controller share (x - zero): a {a - zero:5.2f}  b {b - zero:5.2f}")
    if "AFNTSMDC" in rows:
        a, b = rows["AFNTSMDC"]
        print(f"  target AFNTSMDC b/a <= 0.60: {'met' if b / a <= 0.6 else 'NOT met'} ({b / a:.2f})")
    if not args.no_container:
        try:
            c, label = container("offset", "AFNTSMDC", max(2, args.repeat // 2), args.fmi_version)
            print(f"  (c) {label}, stepped by fmpy.simulate_fmu: {c:7.2f} us per step "
                  f"(c/a = {c / rows.get('AFNTSMDC', (float('nan'),))[0]:.2f})")
        except Exception as exc:  # noqa: BLE001 - reported, not a crash of the bench
            print(f"  (c) container: not measured ({type(exc).__name__}: {exc})")
    runner.release_master()
    py, nat = sweep_rate(args.samples, max(2, args.repeat // 3))
    print(f"sweep examples/sweep.toml, {args.samples} samples x 4 controllers, sequential: "
          f"Python {py:.1f} runs/s, native {nat:.1f} runs/s, native/Python = {nat / py:.2f} "
          f"(target >= 1.5: {'met' if nat / py >= 1.5 else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
