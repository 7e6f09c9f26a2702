"""`nwmr-cosim paper` (Sect. 4: 3 experiments x 4 controllers) and `nwmr-cosim run SCENARIO`.

    results = run_scenarios([builtin("offset")], fmi_version=2)   # {exp: {ctrl: RunResult}}
    write_outputs("out/paper", scenarios, results, paper_mode=True)

Each worker process loads the plant FMU once (an fmpy FMU cannot be pickled) and resets it
between runs; a run that diverges or hits an FMU error is marked failed and the others go on.
"""

from __future__ import annotations

import os
import sys
import time

from .errors import FMUError, UserError
from .scenarios import builtin, disturbance_signals, load_scenario

__all__ = ["PAPER_EXPERIMENTS", "paper_scenarios", "run_scenarios", "run_one", "write_outputs",
           "cli_paper", "cli_run"]

PAPER_EXPERIMENTS = ("offset", "load", "disturbance")


def paper_scenarios(duration=None, bands=None):
    out = []
    for name in PAPER_EXPERIMENTS:
        sc = builtin(name).validate()
        if duration is not None:
            sc = sc.with_duration(duration)
        if bands:
            sc.settling_band = dict(bands)
        out.append(sc)
    return out


def make_run_objects(sc, ctrl_name):
    """(controller, trajectory) for one run of scenario sc."""
    from .controllers import make_controller
    from .trajectories import make_trajectory
    gains = dict(sc.gains.get(ctrl_name, {}))
    if "period" in gains and abs(float(gains["period"]) - sc.step) > 1e-12:
        raise UserError(f"gains.{ctrl_name}.period = {gains['period']!r} must equal step = {sc.step:g} s "
                        "(the controller runs once per communication step)")
    gains["period"] = sc.step
    return make_controller(ctrl_name, **gains), make_trajectory(sc.trajectory, **sc.trajectory_params)


def run_one(master, sc, ctrl_name):
    """One run of scenario sc with controller ctrl_name on an open Master."""
    import numpy as np
    ctrl, traj = make_run_objects(sc, ctrl_name)
    t = sc.step * np.arange(sc.n_steps + 1)
    dist = disturbance_signals(sc.disturbances, t) if sc.disturbances else None
    return master.run(ctrl, traj, sc.duration, step=sc.step, parameters=sc.plant,
                      offset=sc.initial_offset, disturbance=dist,
                      sensor=sc.sensor if sc.sensor.active else None,
                      torque_limit=sc.torque_limit)


# ---- worker processes -------------------------------------------------------------------------
_WORKER = {}


def _worker_init(fmu, fmi_version, names):
    from .master import Master
    _WORKER["master"] = Master(fmu, fmi_version=fmi_version, names=names)


def _worker_run(job):
    sc, ctrl_name = job
    return sc.name, ctrl_name, run_one(_WORKER["master"], sc, ctrl_name)


def run_scenarios(scenarios, fmu=None, fmi_version=2, names=None, workers=1, progress=None):
    """Run every (scenario, controller); returns {scenario name: {controller: RunResult}}."""
    from .master import Master
    jobs = [(sc, c) for sc in scenarios for c in sc.controllers]
    total = len(jobs)
    results = {sc.name: {} for sc in scenarios}
    t_start = time.perf_counter()

    def report(k, sname, cname, res):
        if progress is not None:
            state = "ok" if res.ok else f"FAILED at t = {res.fail_time:.3f} s: {res.fail_reason}"
            progress(f"[{k:2d}/{total}] {sname:<12s} {cname:<9s} {state} "
                     f"({res.wall_time:.3f} s, elapsed {time.perf_counter() - t_start:.2f} s)")

    # the FMU is opened in this process first, so a bad FMU is a UserError before any fork
    master = Master(fmu, fmi_version=fmi_version, names=names)
    workers = max(1, min(int(workers or 1), total))
    if workers == 1:
        try:
            for k, (sc, c) in enumerate(jobs, 1):
                res = run_one(master, sc, c)
                results[sc.name][c] = res
                report(k, sc.name, c, res)
        finally:
            master.close()
        return results
    path = master.path
    master.close()
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                             initargs=(path, fmi_version, names)) as ex:
        for k, (sname, cname, res) in enumerate(ex.map(_worker_run, jobs, chunksize=1), 1):
            results[sname][cname] = res
            report(k, sname, cname, res)
    return results


# ---- outputs ----------------------------------------------------------------------------------

_JOBS = []


def _do_job(i):
    return str(_JOBS[i]())


def _parallel(jobs, workers):
    """Run zero-argument callables, in `workers` forked processes when possible."""
    global _JOBS
    import multiprocessing as mp
    if workers <= 1 or len(jobs) < 2 or "fork" not in mp.get_all_start_methods():
        return [str(j()) for j in jobs]
    _JOBS = jobs
    try:
        with mp.get_context("fork").Pool(min(workers, len(jobs))) as pool:
            return pool.map(_do_job, range(len(jobs)), chunksize=1)
    finally:
        _JOBS = []


def write_outputs(outdir, scenarios, results, paper_mode, plots=True, fmu_info=None, workers=None):
    """metrics.json, metrics_extra.json, one CSV per run, PNG figures and report.md.

    CSVs and figures are written by `workers` forked processes (default: min(2, CPUs)).
    """
    from . import report
    from .io import atomic_write_csv
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    jobs = []
    if plots:          # the slow jobs first, so two workers finish at about the same time
        from . import plots as _plots
        jobs += _plots.figure_jobs(outdir, scenarios, results, paper_mode=paper_mode)
    n_fig = len(jobs)
    for sc in scenarios:
        for c, res in results[sc.name].items():
            path = os.path.join(outdir, f"{sc.name}_{c}.csv")
            jobs.append(lambda res=res, path=path: atomic_write_csv(path, *res.columns()))
    done = _parallel(jobs, workers)
    figs, files = done[:n_fig], done[n_fig:]
    metrics, extra = report.build_metrics(scenarios, results, fmu_info=fmu_info)
    files += report.write_metrics(outdir, metrics, extra)
    files += figs
    files.append(report.write_report(outdir, scenarios, metrics, extra, paper_mode=paper_mode,
                                     figures=[os.path.basename(f) for f in figs]))
    return files, metrics, extra


def _bands_arg(values):
    if values is None:
        return None
    from .metrics import COMPONENTS
    bands = {}
    for k, v in zip(COMPONENTS, values):
        if not v > 0 or v != v or v == float("inf"):
            raise UserError(f"--settling-band {k} = {v!r} is out of range; allowed: > 0 (m, m, rad)")
        bands[k] = float(v)
    return bands


def _progress(msg):
    print(msg, file=sys.stderr, flush=True)


def _finish(outdir, scenarios, results, paper_mode, args, fmu_path, fmi_version, t_sim):
    from . import report
    fmu_info = {"path": fmu_path or "bundled", "fmi_version": fmi_version,
                "simulation_wall_time_s": round(t_sim, 4)}
    t0 = time.perf_counter()
    files, metrics, extra = write_outputs(outdir, scenarios, results, paper_mode,
                                          plots=not getattr(args, "no_plots", False),
                                          fmu_info=fmu_info)
    print(report.terminal_summary(scenarios, metrics, extra, paper_mode=paper_mode))
    print(f"simulation {t_sim:.2f} s, reports {time.perf_counter() - t0:.2f} s; "
          f"{len(files)} files in {outdir}")
    for sc in scenarios:
        if any(not r.ok for r in results[sc.name].values()):
            return 1
    return 0


def _workers_arg(args):
    w = getattr(args, "workers", None)
    if w is None:
        return 1
    if not (isinstance(w, int) and 1 <= w <= 256):
        raise UserError(f"--workers = {w!r} is out of range; allowed: an integer in [1, 256]")
    return w


def cli_paper(args):
    from .io import ensure_output_dir
    workers = _workers_arg(args)
    bands = _bands_arg(getattr(args, "settling_band", None))
    duration = getattr(args, "duration", None)
    if duration is not None and not (duration > 0 and duration <= 3600):
        raise UserError(f"--duration = {duration!r} is out of range; allowed: (0, 3600] s")
    scenarios = paper_scenarios(duration, bands)
    outdir = ensure_output_dir(args.output)
    fmu = getattr(args, "fmu", None)
    t0 = time.perf_counter()
    results = run_scenarios(scenarios, fmu=fmu, fmi_version=args.fmi_version,
                            workers=workers, progress=_progress)
    t_sim = time.perf_counter() - t0
    return _finish(str(outdir), scenarios, results, True, args, fmu, args.fmi_version, t_sim)


def cli_run(args):
    from .io import ensure_output_dir
    workers = _workers_arg(args)
    sc = load_scenario(args.scenario)
    sc.validate()
    duration = getattr(args, "duration", None)
    if duration is not None:
        sc = sc.with_duration(duration)
    bands = _bands_arg(getattr(args, "settling_band", None))
    if bands:
        sc.settling_band = bands
    outdir = ensure_output_dir(args.output)
    fmu = getattr(args, "fmu", None) or sc.fmu_path
    t0 = time.perf_counter()
    results = run_scenarios([sc], fmu=fmu, fmi_version=args.fmi_version, names=sc.fmu_names or None,
                            workers=workers, progress=_progress)
    t_sim = time.perf_counter() - t0
    return _finish(str(outdir), [sc], results, False, args, fmu, args.fmi_version, t_sim)
