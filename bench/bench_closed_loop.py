"""The closed loop as one native FMU (issue 19), measured in one run (timings live here, never in
tests). The 20 s AFNTSMDC offset run (2000 steps), us per closed-loop step:

  (L) the limit: bench/loop_limit.c, a plain C program that dlopens the native plant FMU and the
      native AFNTSMDC FMU and calls their FMI functions (the master's calls, no Python); its
      trajectory is checked bit for bit against the master's native run
  (n) the closed-loop FMU, the whole run in one C call from Python (closed_loop_fmu.run_native,
      what --backend native runs now): the C call alone, and the whole run_native (reset,
      parameters, initialisation, the call, the RunResult)
  (b) the master's native path before issue 19 (runner.run_master, backend native): the
      native controller FMU through FMUController in the master's Python loop
  (a) the master with the Python controller
  (f) the closed-loop FMU stepped by fmpy.simulate_fmu (one doStep a period)
  (e) the closed-loop FMU in ecos (step(N): ecos's own C++ loop, one doStep a period)

(b), (a) and the whole (n) are RunResult.wall_time / N (set-up and the steps). Each is measured
alternately (L, n, b, a, L, n, ...) and the best of --repeat is kept. Then the sweep on
examples/sweep.toml with --backend native (sequential executor, one core): runs/s through the
closed-loop FMU vs through the master's loop (runner.run_one patched to run_master), alternating;
and a claims grid (2 periods x 1 boundary layer x 2 sensings) with the Python controllers, native
through the closed-loop FMU and native through the master's loop.
`uptime` is printed before and after.

    python bench/bench_closed_loop.py [--repeat 21] [--samples 10] [--fmi-version 2]
"""

import argparse
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

from nwmr_cosim.export.closed_loop import export_closed_loop
from nwmr_cosim.sim import whole_run as closed_loop_fmu
from nwmr_cosim.scenario.scenario import run_gains
from nwmr_cosim.sim import native_controllers as native_backend
from nwmr_cosim.sim import runner
from nwmr_cosim.fmi.plant import bundled_fmu
from nwmr_cosim.scenario.scenario import builtin

HERE = Path(__file__).resolve().parent
CTRL = "AFNTSMDC"
MASTER_LOOP = "native (master's loop)"


def uptime():
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def build_limit(d):
    import fmpy
    exe = d / "loop_limit"
    inc = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(["gcc", "-std=c99", "-D_DEFAULT_SOURCE", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{inc}",
                    "-o", str(exe), str(HERE / "loop_limit.c"), "-ldl", "-lm"], check=True)
    return exe


def limit_setup(d, sc, fmi_version):
    """(argv of loop_limit without REPEATS/OUT, reference grid) for the offset run."""
    if fmi_version != 2:
        raise SystemExit("loop_limit is an FMI 2 host: --fmi-version 2")
    plant = d / "plant"
    ctrl = d / "ctrl"
    for fmu, target in ((bundled_fmu(2), plant), (native_backend.native_fmu(CTRL, run_gains(sc, CTRL), 2), ctrl)):
        with zipfile.ZipFile(fmu) as z:
            z.extractall(target)
    _, traj = runner.make_run_objects(sc, CTRL)
    refs, _ = runner._run_inputs(sc, traj)
    grid = np.array([[r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega] for r in refs.samples])
    ref_bin = d / "ref.bin"
    grid.tofile(ref_bin)
    r0 = refs.samples[0]
    sets = [f"plant:x0={r0.x + sc.initial_offset[0]!r}", f"plant:y0={r0.y + sc.initial_offset[1]!r}",
            f"plant:phi0={r0.phi + sc.initial_offset[2]!r}"]
    sets += [f"ctrl:{k}={float(v)!r}" for k, v in native_backend.fmu_parameters(CTRL, run_gains(sc, CTRL)).items()]
    return [str(plant), str(ctrl), str(ref_bin), str(sc.n_steps), repr(sc.step)], sets


def run_limit(exe, head, sets, out):
    res = subprocess.run([str(exe), *head, "1", str(out), *sets], capture_output=True, text=True, check=True)
    return float(res.stdout.split("best_us_per_step=")[1])


def check_limit(out, want, n_out):
    N = want.n_steps
    raw = np.fromfile(out)
    Y = raw[:n_out * (N + 1)].reshape(N + 1, n_out)
    U = raw[n_out * (N + 1):].reshape(N, 4)
    same = all(np.array_equal(Y[:, i], want.outputs[k]) for i, k in enumerate(want.outputs))
    same = same and np.array_equal(U[:, 0], want.inputs["tau_R"][:N]) and np.array_equal(U[:, 1], want.inputs["tau_L"][:N])
    return same


def ecos_per_step(fmu, sc, repeat):
    """us per step of ecos running the closed-loop FMU (all N steps in one step(N) call,
    without instantiation), or None without ecospy."""
    try:
        import ecospy
    except ImportError:
        return None
    best = float("inf")
    for _ in range(repeat):
        s = ecospy.EcosSimulationStructure()
        s.add_model("loop", str(fmu))
        sim = ecospy.EcosSimulation(step_size=sc.step, structure=s)
        try:
            sim.init()
            t0 = time.perf_counter()
            sim.step(sc.n_steps)
            best = min(best, (time.perf_counter() - t0) / sc.n_steps * 1e6)
            sim.terminate()
        finally:
            sim.free()
    return best


def sweep_rates(samples, repeat):
    """(runs/s through the closed-loop FMU, runs/s through the master's loop), native backend."""
    from nwmr_cosim.montecarlo.sweep import load_config, run_sweep
    cfg_path = HERE.parent / "examples" / "sweep.toml"
    real = runner.run_one
    rates = {"closed loop": [], "master": []}
    for _ in range(repeat):
        for how in ("closed loop", "master"):
            runner.run_one = real if how == "closed loop" else runner.run_master
            try:
                cfg = load_config(str(cfg_path), samples=samples, backend="native")
                with tempfile.TemporaryDirectory() as d:
                    out = run_sweep(cfg, d, scheduler="sequential", progress=False, summary=False, figures=False)
            finally:
                runner.run_one = real
            rates[how].append(out.runs_this_call / out.elapsed_s)
    return max(rates["closed loop"]), max(rates["master"])


def claims_times(repeat, periods=(0.01, 0.005), varrho=(0.1,)):
    """(s) of a claims grid (periods x varrho 0.1 x both sensings, 20 s runs, this process):
    python, native through the closed-loop FMU, native through the master's loop; alternating,
    best of repeat."""
    from nwmr_cosim.claims.grid import ClaimsGrid
    from nwmr_cosim.claims.map import run_claims
    real = runner.run_one
    times = {"python": [], "native": [], MASTER_LOOP: []}
    for _ in range(repeat):
        for how in times:
            grid = ClaimsGrid(periods=periods, varrho=varrho, backend="python" if how == "python" else "native")
            runner.run_one = runner.run_master if "master" in how else real
            try:
                with tempfile.TemporaryDirectory() as d:
                    t0 = time.perf_counter()
                    out = run_claims(grid, d, workers=0, progress=False, figures=False)
                    times[how].append(time.perf_counter() - t0)
            finally:
                runner.run_one = real
    return {k: min(v) for k, v in times.items()}, out.info["runs"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=21)
    ap.add_argument("--samples", type=int, default=10, help="sweep samples per measurement (0: no sweep)")
    ap.add_argument("--fmi-version", type=int, choices=(2, 3), default=2)
    ap.add_argument("--no-claims", dest="claims", action="store_false", help="skip the claims grid")
    ap.add_argument("--claims-default", action="store_true",
                    help="also the claims command's default grid, once each way (minutes)")
    args = ap.parse_args(argv)
    print("before:", uptime())
    sc = builtin("offset").validate()
    v = args.fmi_version
    m = runner.master_for(None, v)
    N = sc.n_steps
    with tempfile.TemporaryDirectory() as td:
        d = Path(td)
        exe = build_limit(d)
        head, sets = limit_setup(d, sc, v)
        out = d / "out.bin"
        # warm-up: builds, loads, first runs outside the timing
        want = runner.run_master(m, sc, CTRL, "native")
        closed_loop_fmu.run_native(sc, CTRL, v)
        runner.run_master(m, sc, CTRL, "python")
        run_limit(exe, head, sets, out)
        same = check_limit(out, want, len(want.outputs))
        got = closed_loop_fmu.run_native(sc, CTRL, v)
        same_n = all(np.array_equal(got.outputs[k], want.outputs[k]) for k in want.outputs)
        rows = {k: [] for k in ("L", "n_call", "n", "b", "a")}
        for _ in range(args.repeat):
            rows["L"].append(run_limit(exe, head, sets, out))
            r = closed_loop_fmu.run_native(sc, CTRL, v)
            rows["n"].append(r.wall_time / N * 1e6)
            rows["n_call"].append(closed_loop_fmu.LAST_CALL["s"] / N * 1e6)
            rows["b"].append(runner.run_master(m, sc, CTRL, "native").wall_time / N * 1e6)
            rows["a"].append(runner.run_master(m, sc, CTRL, "python").wall_time / N * 1e6)
        best = {k: min(x) for k, x in rows.items()}
        fpath = export_closed_loop("offset", d / "loop.fmu", CTRL, v)
        import fmpy
        f_best = float("inf")
        for _ in range(max(3, args.repeat // 3)):
            t0 = time.perf_counter()
            res = fmpy.simulate_fmu(str(fpath), stop_time=sc.duration, step_size=sc.step, output_interval=sc.step,
                                    output=["x"])
            f_best = min(f_best, (time.perf_counter() - t0) / (len(res) - 1) * 1e6)
        e_best = ecos_per_step(fpath, sc, max(3, args.repeat // 3))
    L = best["L"]
    print(f"20 s AFNTSMDC offset run, FMI {v}, {N} steps, us per step (best of {args.repeat}, alternating):")
    print(f"  (L) C host, plant + controller FMUs via FMI calls  {L:7.3f}   trajectory == master native: {same}")
    print(f"  (n) closed-loop FMU, the one C call               {best['n_call']:7.3f}   n/L = {best['n_call'] / L:.2f}"
          f"   (target <= 1.1)   result == master native: {same_n}")
    print(f"  (n) closed-loop FMU, whole run_native             {best['n']:7.3f}   n/L = {best['n'] / L:.2f}")
    print(f"  (b) master, native controller FMU                 {best['b']:7.3f}   b/n = {best['b'] / best['n']:.2f}")
    print(f"  (a) master, Python controller                     {best['a']:7.3f}   a/n = {best['a'] / best['n']:.2f}")
    print(f"  (f) closed-loop FMU stepped by fmpy.simulate_fmu  {f_best:7.3f}   (best of {max(3, args.repeat // 3)})")
    if e_best is not None:
        print(f"  (e) closed-loop FMU in ecos (step(N), one call)   {e_best:7.3f}   (best of {max(3, args.repeat // 3)})")
    runner.release_master()
    if args.samples:
        cl, ms = sweep_rates(args.samples, max(2, args.repeat // 7))
        print(f"sweep examples/sweep.toml, {args.samples} samples, --backend native, sequential (one core): "
              f"closed-loop FMU {cl:.1f} runs/s, master's loop {ms:.1f} runs/s, ratio {cl / ms:.2f} (target >= 2)")
    if args.claims_default:
        from nwmr_cosim.claims.defaults import DEFAULT_PERIODS, DEFAULT_VARRHO
        t, runs = claims_times(1, DEFAULT_PERIODS, DEFAULT_VARRHO)
        print(f"claims default grid ({runs} runs, this process, once each): "
              + ", ".join(f"{k} {v:.1f} s" for k, v in t.items())
              + f"; python / native = {t['python'] / t['native']:.2f}, native master's loop / native = "
                f"{t[MASTER_LOOP] / t['native']:.2f}")
    if args.claims:
        t, runs = claims_times(max(2, args.repeat // 7))
        print(f"claims grid (periods 0.01 0.005, varrho 0.1, exact + encoder: {runs} runs of 20 s, this process): "
              + ", ".join(f"{k} {v:.2f} s" for k, v in t.items())
              + f"; python / native = {t['python'] / t['native']:.2f}, native master's loop / native = "
                f"{t[MASTER_LOOP] / t['native']:.2f}")
    print("after: ", uptime())
    return 0


if __name__ == "__main__":
    sys.exit(main())
