"""`nwmr-cosim paper` (Sect. 4: 3 experiments x 4 controllers) and `nwmr-cosim run SCENARIO`.

    results = run_scenarios([builtin("offset")], fmi_version=2)   # {exp: {ctrl: RunResult}}
    write_outputs("out/paper", scenarios, results, paper_mode=True)

Each worker process loads the plant FMU once (an fmpy FMU cannot be pickled) and resets it
between runs; a run that diverges or hits an FMU error is marked failed and the others go on.
"""

from __future__ import annotations

import gc
import multiprocessing as mp
import os
import pickle
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor

from ..core import args
from ..core.errors import EnvironmentFailure, UserError
from ..core.io import atomic_write_csv, ensure_output_dir
from ..core.outputs import output_lock, staged_outputs
from ..core.signals import die_with_parent, sigterm_as_interrupt
from ..laws.metrics import COMPONENTS
from ..scenario.scenario import builtin
from ..scenario.files import scenario_argument
from ..sim import runner
from ..sim.scoring import build_metrics
from ..sim.backends import check_backend, describe
from . import forks
from .sliding_runs import faster_scenarios

__all__ = ["PAPER_EXPERIMENTS", "paper_scenarios", "run_scenarios", "run_one", "run_csv_path",
           "write_outputs", "write_paper", "write_run"]

PAPER_EXPERIMENTS = ("offset", "load", "disturbance")


def paper_scenarios(duration=None, bands=None):
    out = []
    for name in PAPER_EXPERIMENTS:
        sc = builtin(name).validate()
        if duration is not None:
            sc = sc.with_duration(duration, key=args.arg("duration"))
        if bands:
            sc.settling_band = dict(bands)
        out.append(sc)
    return out


# one run and the per-process Master live in sim/runner.py (shared with sweep)
make_run_objects = runner.make_run_objects
run_one = runner.run_one


def _worker_init(fmu, fmi_version, names, parent=None):
    global _WORKER_KEY
    if parent is not None:
        # a kill -9 of the command must not leave this worker blocked on its result pipe (the
        # other workers hold its read end: no EPIPE), holding the output lock (issue 28 item 1)
        die_with_parent(parent)
    _WORKER_KEY = (fmu, fmi_version, names)      # read by _worker_run (spawn)
    runner.master_for(fmu, fmi_version, names)


def run_csv_path(outdir, scenario, controller):
    """Path of a run's CSV in an output folder.

    Parameters
    ----------
    outdir : str or Path
    scenario, controller : str
        The names of the run.

    Returns
    -------
    str
        ``<outdir>/<scenario>_<controller>.csv``.
    """
    return os.path.join(outdir, f"{scenario}_{controller}.csv")


def _run_job(master, job):
    """One job (scenario, controller, backend, CSV folder or None): its run and, with a folder,
    its CSV, written by the process that ran it as soon as the run ends."""
    sc, c, backend, csv_dir = job
    res = run_one(master, sc, c, backend)
    if csv_dir is not None:
        atomic_write_csv(run_csv_path(csv_dir, sc.name, c), *res.columns())
    return res


def _worker_run(job):
    with runner.MASTER_LOCK:
        m = runner.master_for(*_WORKER_KEY)
        return job[0].name, job[1], _run_job(m, job)


_WORKER_KEY = (None, 2, None)


def run_scenarios(scenarios, fmu=None, fmi_version=2, names=None, workers=1, progress=None,
                  backend="python", meanwhile=None, extra=(), extra_backend=None, csv_dir=None,
                  prepared=None):
    """Run every (scenario, controller) on this process's Master (runner.master_for) or on
    `workers` forked processes, each with its own (``forks.forked_runs``: they take the runs from a
    shared counter, not from this process, and pass each result through a temporary file;
    where fork is missing, a spawn ProcessPoolExecutor).

    Parameters
    ----------
    scenarios : list of Scenario
    fmu : str or None
        Plant FMU (None: the bundled one).
    fmi_version : int
        2 or 3.
    names : dict or None
        Contract name -> FMU variable name.
    workers : int
        Processes (1: this one).
    progress : callable or None
        Called with one line per finished run.
    backend : {"python", "native"}
        The Python controllers, or their native FMUs (built into the cache first, here,
        of the plant's FMI version; see native_backend).
    meanwhile : callable or None
        Work for this process while the runs go on (paper: importing matplotlib and preparing
        the figures, ~0.5 s that would otherwise leave the second core idle), called with one
        argument: a function that says whether a run is still going on (work that is only
        worth doing beside the runs stops once they are over). With it, workers = 1 means one
        forked process, not this one, and once `meanwhile` returns this process runs the jobs
        no worker has started yet, from the last one back; the results are the same (each run
        is deterministic and sees only its own Master).
    extra : list of Scenario
        Run after `scenarios`, in the same processes, for the figures (the sliding figures'
        faster-period runs); counted apart in the progress lines ("[+k/n]").
    extra_backend : {"python", "native"} or None
        The backend of the `extra` runs (None: `backend`). `paper` runs them with its own
        backend, in the same pool as the experiments' runs (issue 29 item 4: one after another
        afterwards, they made the native backend slower than the Python one); the built-in
        controllers' native runs give the same sliding variables to the last bit, so the
        figures and their CSVs are the same files either way (bench/bench_figures.py --command
        compares them).
    csv_dir : str or None
        A folder into which each run of `scenarios` (not `extra`) writes its CSV
        (``run_csv_path``) in the process that ran it, as soon as it ends: the writing shares
        the run phase's cores (with the native backend the worker was otherwise idle while this
        process imported matplotlib) instead of the figures'. None: no CSV.
    prepared : dict or None
        With native runs, filled with {"fmus": prepare(native runs of `scenarios`)} (their
        controller FMUs' paths, for the result's description). With `meanwhile` and one
        worker, the native FMUs are prepared (traced with CasADi, found in or built into
        the cache) by the forked worker, before its runs, instead of here before the fork:
        they were about 0.17 s of `paper --backend native`'s serial start, and the worker
        waited for this process's matplotlib import anyway; this process then takes no run
        back.

    Returns
    -------
    dict
        {scenario name: {controller: RunResult}} of `scenarios` and `extra`
    """
    extra_backend = extra_backend or backend
    main = [(sc, c, backend, csv_dir) for sc in scenarios for c in sc.controllers]
    jobs = main + [(sc, c, extra_backend, None) for sc in extra for c in sc.controllers]
    total = len(jobs)
    results = {sc.name: {} for sc in (*scenarios, *extra)}
    t_start = time.perf_counter()
    extra_names = {sc.name for sc in extra}
    counts, count_lock = {False: 0, True: 0}, threading.Lock()
    n_of = {False: len(main), True: total - len(main)}

    def report(sname, cname, res):
        if progress is None:
            return
        with count_lock:                      # the pool calls this from its own thread
            x = sname in extra_names
            counts[x] += 1
            k = f"+{counts[x]}" if x else f"{counts[x]:2d}"
        state = "ok" if res.ok else f"FAILED at t = {res.fail_time:.3f} s: {res.fail_reason}"
        progress(f"[{k}/{n_of[x]}] {sname:<12s} {cname:<9s} {state} "
                 f"({res.wall_time:.3f} s, elapsed {time.perf_counter() - t_start:.2f} s)")

    # the FMU is opened in this process first, so a bad FMU is a UserError before any fork
    master = runner.master_for(fmu, fmi_version, names)
    native = list({id(sc): sc for sc, _, b, _ in jobs if b == "native"}.values())
    described = [sc for sc in scenarios if backend == "native"]
    workers = max(1, min(int(workers or 1), total))
    forked = "fork" in mp.get_all_start_methods()
    prepared = {} if prepared is None else prepared
    aside = bool(native) and forked and meanwhile is not None and workers == 1
    if native and not aside:         # built before any fork, so workers never race to build
        prepared["fmus"] = _prepare_described(native, described, master.fmi_version)
    if workers == 1 and (meanwhile is None or not forked):
        with runner.MASTER_LOCK:
            for job in jobs:
                sc, c = job[:2]
                res = _run_job(master, job)
                results[sc.name][c] = res
                report(sc.name, c, res)
        if meanwhile is not None:
            meanwhile(lambda: False)       # the runs are over
        return results
    if forked:
        order = _handout_order(jobs)
        made = forks.forked_runs([jobs[k] for k in order], workers, (fmu, fmi_version, names),
                                 _run_job, meanwhile, report, prepared,
                                 (native, described, master.fmi_version) if aside else None,
                                 _prepare_described)
        by_job = dict(zip(order, made))
        for k, (sc, c, *_) in enumerate(jobs):   # in job order: the results' order is the scenarios'
            results[sc.name][c] = by_job[k]
        return results
    path = master.path                # no fork here (spawn): a ProcessPoolExecutor
    runner.release_master()          # the workers load their own (in _worker_init)
    ctx = mp.get_context("spawn")

    def done(fut):                   # in the executor's thread: progress as each run ends
        if not fut.cancelled() and fut.exception() is None:
            report(*fut.result())

    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                             initargs=(path, fmi_version, names, os.getpid())) as ex:
        futures = [ex.submit(_worker_run, j) for j in jobs]
        for f in futures:
            f.add_done_callback(done)
        try:
            if meanwhile is not None:
                meanwhile(lambda: not all(f.done() for f in futures))
            for k, f in enumerate(futures):   # in job order: the results' order is the scenarios'
                sname, cname, res = f.result()
                results[sname][cname] = res
        except BaseException:
            # a job that raised, a meanwhile that raised, ^C: the runs not started are
            # dropped here (leaving the pool waits only for the ones a worker holds)
            for f in futures:
                f.cancel()
            raise
    return results


def _handout_order(jobs):
    """The jobs' indices, those of more steps (duration / period) first, ties in job order:
    the run workers take from the front and this process, once its `meanwhile` work is over,
    from the back, so the runs left at the end are the short ones and the two sides end
    within a short run of each other (in job order, `paper`'s last two runs were its longest,
    the disturbance's faster-period ones, and this process ended one of them after the
    worker)."""
    return sorted(range(len(jobs)), key=lambda k: -round(jobs[k][0].duration / jobs[k][0].step))


def _prepare_described(native, described, fmi_version):
    """Prepare the native FMUs of the scenarios `native`; returns the controller FMUs' paths of
    `described` (``prepare``'s), the native runs of the command's own scenarios."""
    fmus = prepare(native, fmi_version)
    if [id(sc) for sc in described] == [id(sc) for sc in native]:
        return fmus
    return prepare(described, fmi_version) if described else {}


def prepare(scenarios, fmi_version):
    """sim.whole_run.prepare_all: the native FMUs of `scenarios`, built into the cache if
    missing ({controller: path})."""
    from ..sim.whole_run import prepare_all  # the native backend's modules: ~40 ms of a Python-backend command's start
    return prepare_all(scenarios, fmi_version)


# ---- outputs ----------------------------------------------------------------------------------

def write_outputs(outdir, scenarios, results, paper_mode, plots=True, fmu_info=None, workers=None,
                  faster=None, csvs_written=False):
    """metrics.json, metrics_extra.json, one CSV per run, PNG figures and report.md.

    CSVs, figures and the metrics and report files are written by `workers` forked processes
    (default: min(2, CPUs)).
    `faster`: the sliding figures' faster-period runs if already made ({name: {controller:
    RunResult}}, see plots.figure_jobs); `results` holds the experiments' runs only.
    `csvs_written`: the runs' CSVs are in `outdir` already (``run_scenarios(csv_dir=outdir)``)
    and are only listed.
    """
    # the report's text: loaded beside the runs with the figures (figures imports it), else
    # here; not on the serial way to the run workers' fork (its source is compiled at every
    # start where Python may not write byte code)
    from . import tables  # not before the fork: see above
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    jobs = []
    if plots:          # the slow jobs first, so two workers finish at about the same time
        from . import figures as _plots  # matplotlib: only with figures (and imported by prewarm)
        fmu = (fmu_info or {}).get("path")        # the faster-period runs use the run's plant
        jobs += _plots.figure_jobs(outdir, scenarios, results, paper_mode=paper_mode,
                                   fmu=None if fmu in (None, "bundled") else fmu, faster=faster,
                                   csvs=False)
    n_fig = len(jobs)
    fig_names = [os.path.basename(j.path) for j in jobs]     # known before they are drawn
    csvs = [(run_csv_path(outdir, sc.name, c), res) for sc in scenarios
            for c, res in results[sc.name].items()]
    if not csvs_written:
        jobs += [lambda res=res, path=path: atomic_write_csv(path, *res.columns())
                 for path, res in csvs]
    if plots:          # the sliding figures' faster-run data: short jobs, not the figures'
        jobs += _plots.faster_csv_jobs(outdir, scenarios, results, faster=faster)
    n_data = len(jobs)

    def write_tables():
        # metrics.json, metrics_extra.json, report.md: a short job for the process that runs
        # out of figures first, instead of one more step after the figures; the values come
        # back with the paths, so this process does not compute them again after its figures
        metrics, extra = build_metrics(scenarios, results, fmu_info=fmu_info)
        written = tables.write_metrics(outdir, metrics, extra)
        written.append(tables.write_report(outdir, scenarios, metrics, extra,
                                           paper_mode=paper_mode, figures=fig_names))
        return pickle.dumps(([str(p) for p in written], metrics, extra),
                            protocol=pickle.HIGHEST_PROTOCOL)
    jobs.append(write_tables)
    done = forks.parallel(jobs, workers, kinds=[getattr(j, "kind", None) for j in jobs],
                     # each figure process adds its new text to the disk copy the next
                     # command's figures start from (canvas.load_text_cache)
                     finish=_plots.save_text_cache if plots else None)
    figs = done[:n_fig]
    (*metric_files, report), metrics, extra = pickle.loads(done[-1])   # from write_tables
    files = done[n_fig:n_fig + len(csvs)] if not csvs_written else [str(p) for p, _ in csvs]
    files += [p for d in done[n_fig + (0 if csvs_written else len(csvs)):n_data]
              for p in d.split("\0") if p]      # the faster runs' data
    files += metric_files
    files += figs
    files.append(report)
    return files, metrics, extra


def _bands_arg(values):
    if values is None:
        return None
    vals = args.reals("settling_band", values, 0.0, lo_open=True, unit="(m, m, rad)")
    if len(vals) != len(COMPONENTS):
        raise UserError(f"{args.arg('settling_band')} = {args.shown(values)} has {len(vals)} "
                        f"values; allowed: {len(COMPONENTS)} bands > 0 for x_e, y_e (m), phi_e (rad)")
    return dict(zip(COMPONENTS, vals))


def _progress(msg):
    print(msg, file=sys.stderr, flush=True)


def _runs(scenarios, paper_mode, plots, fmi_version, fmu, names, workers, backend, csv_dir=None):
    """The run phase of `paper` / `run`: the scenarios' runs and, with figures, the sliding
    figures' faster-period runs (sliding_runs.faster_scenarios, on the same backend) in
    the same pool, while this process imports matplotlib and builds the figures
    (plots.prewarm, as run_scenarios' `meanwhile`, until the runs are over): the import then
    costs no wall time.

    With `csv_dir`, each run's CSV is written there as the run ends (run_scenarios' csv_dir).

    Returns
    -------
    (dict, dict, float, dict or None)
        {scenario: {controller: RunResult}} of `scenarios`, the same of the faster runs, the
        wall time (s) from the start to the end of the last run (and its CSV), and with the
        native backend the controller FMUs' paths of `scenarios` (run_scenarios' `prepared`).
    """
    fast = faster_scenarios(scenarios) if plots else []
    t0 = time.perf_counter()
    last = [t0]

    def progress(msg):               # called as each run ends
        last[0] = time.perf_counter()
        _progress(msg)

    frozen = []

    def warm(running):
        # matplotlib's modules and the figure templates (some 300,000 objects) outlive the
        # command: the cyclic collector's passes over them as they are made, two of them
        # full ones, were about 70 ms of this process's CPU here (gc.callbacks, 2026-12-22).
        # Paused meanwhile; what exists then is frozen (kept out of later passes) until the
        # runs are in (write_outputs' _parallel freezes it again for its forks)
        enabled = gc.isenabled()
        try:
            gc.disable()
            from . import figures as _plots  # matplotlib is imported here, while the runs go on
            _plots.prewarm(scenarios, paper_mode, running)
        finally:
            frozen.append(forks.freeze_collector())
            if enabled:
                gc.enable()

    prepared = {}
    try:
        res = run_scenarios(scenarios, fmu=fmu, fmi_version=fmi_version, names=names,
                            workers=workers, progress=progress, backend=backend,
                            meanwhile=warm if plots else None, extra=fast,
                            # native runs of the built-in controllers are bit-identical to the
                            # Python ones: the faster runs take the command's (faster) backend too
                            extra_backend=backend, csv_dir=csv_dir, prepared=prepared)
    finally:
        if frozen:
            forks.thaw_collector(frozen[0])
    main = {sc.name: res[sc.name] for sc in scenarios}
    return main, {f.name: res[f.name] for f in fast}, last[0] - t0, prepared.get("fmus")


def _finish(outdir, scenarios, results, paper_mode, plots, fmu_path, fmi_version, t_sim,
            backend="python", faster=None, stage=None, csvs_written=False, fmus=None):
    """Write the outputs into `stage` (the staging folder of outdir; None: outdir itself).
    `fmus`: the native controller FMUs' paths the run phase prepared (None: found here)."""
    if backend == "native" and fmus is None:
        fmus = prepare(scenarios, fmi_version)                  # cached: their paths
    fmu_info = {"path": fmu_path or "bundled", "fmi_version": fmi_version,
                "simulation_wall_time_s": round(t_sim, 4),
                "controller_backend": describe(backend, fmus, fmi_version)}
    t0 = time.perf_counter()
    try:
        files, metrics, extra = write_outputs(str(stage or outdir), scenarios, results, paper_mode,
                                              plots=plots, fmu_info=fmu_info, faster=faster,
                                              csvs_written=csvs_written)
    except OSError as exc:
        # the set is written into the staging folder first: outdir keeps the previous set whole
        name = getattr(exc, "filename", None)
        where = os.path.join(outdir, os.path.basename(name)) if name else outdir
        raise EnvironmentFailure(f"'{where}' cannot be written ({exc.strerror or exc}); the files "
                                 f"in {outdir} are unchanged; free space and run again") from None
    from . import tables  # loaded by write_outputs: see there
    print(tables.terminal_summary(scenarios, metrics, extra, paper_mode=paper_mode))
    print(f"simulation {t_sim:.2f} s, reports {time.perf_counter() - t0:.2f} s; "
          f"{len(files)} files in {outdir}")
    for sc in scenarios:
        if any(not r.ok for r in results[sc.name].values()):
            return 1, files
    return 0, files


def _run_into(outdir, command, run, finish):
    """Lock outdir, run (run(stage) -> (results, faster runs, simulation wall time, native
    FMUs); the runs' CSVs may go into the staging folder `stage` as they end), write the
    outputs into its staging folder (finish(results, faster, t_sim, fmus, stage)), then switch outdir to
    them: the previous run's set (only files its manifest lists) is replaced whole, and an
    interruption at any point leaves one complete set (core.outputs.staged_outputs)."""
    with sigterm_as_interrupt(), output_lock(outdir, command):
        try:
            with staged_outputs(outdir, command) as stage:
                rc, files = finish(*run(stage.path), stage.path)
                stage.commit(files)
        except OSError as exc:
            raise EnvironmentFailure(f"'{outdir}' cannot be written ({exc.strerror or exc})") from None
    return rc


def _check_workers(workers):
    if workers is None:
        return 1
    return args.integer("workers", workers, 1, 256)


def _door(output, duration, fmi_version, fmu, plots):
    """The checks write_paper and write_run share (one line naming the argument)."""
    args.path("output", output, "a directory")
    args.optional(args.real, "duration", duration, 0.0, lo_open=True, unit="s")
    args.choice("fmi_version", fmi_version, (2, 3))
    args.optional(args.path, "fmu", fmu, "a plant FMU file")
    args.flag("plots", plots)


def write_paper(output="out/paper", duration=None, fmi_version=2, fmu=None, workers=1,
                settling_band=None, plots=True, backend="python"):
    """Sect. 4 of the paper: 3 experiments x 4 controllers, written into `output`
    (metrics.json, metrics_extra.json, one CSV per run, the figures, report.md).

    Parameters
    ----------
    output : str or Path
        Output directory (created; a previous run's files are replaced whole).
    duration : float or None
        Run length, s (None: the paper's 20 s).
    fmi_version : {2, 3}
        Which plant FMU to co-simulate.
    fmu : str or None
        A plant FMU with the contract variables instead of the bundled one.
    workers : int
        Worker processes for the runs, in [1, 256].
    settling_band : sequence of 3 float or None
        Absolute settling bands of x_e (m), y_e (m), phi_e (rad); None: 0.005, 0.005, 0.01.
    plots : bool
        Write the PNG figures.
    backend : {"python", "native"}
        The Python controllers or their native FMUs.

    Returns
    -------
    int
        0: every run ok; 1: a run failed. Bad input raises UserError.

    Raises
    ------
    UserError
        A bad argument, one line naming it, or an output folder another command holds.
    EnvironmentFailure
        The machine failed (a worker process lost, a full disk); the folder keeps its previous
        complete set.

    Examples
    --------
    ``nc.write_paper("out/paper")`` runs the paper's 12 runs (about a minute); a bad argument is
    refused before any run:

    >>> nc.write_paper(duration=-1)
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: duration = -1 is out of range; allowed: ...
    """
    _door(output, duration, fmi_version, fmu, plots)
    workers = _check_workers(workers)
    backend = check_backend(backend or "python")
    bands = _bands_arg(settling_band)
    # duration is range-checked by cli's duration_arg and against the step by with_duration
    scenarios = paper_scenarios(duration, bands)
    runner.master_for(fmu, fmi_version, None)      # a bad plant FMU: refused before the folder
    outdir = ensure_output_dir(output)
    return _run_into(
        outdir, "paper",
        lambda stage: _runs(scenarios, True, plots, fmi_version, fmu, None, workers, backend,
                            csv_dir=stage),
        lambda results, faster, t_sim, fmus, stage: _finish(
            str(outdir), scenarios, results, True, plots, fmu, fmi_version, t_sim, backend, faster,
            stage, csvs_written=True, fmus=fmus))


def write_run(scenario, output="out/run", duration=None, fmi_version=2, fmu=None, workers=1,
              settling_band=None, plots=True, backend="python"):
    """One user scenario (TOML file or built-in name), written into `output` like `write_paper`.

    Parameters
    ----------
    scenario : str or Path
        Scenario TOML file, or offset, load, disturbance.
    output, fmi_version, workers, settling_band, plots, backend
        As ``write_paper``.
    duration : float or None
        Override the scenario's run length, s (its metrics window must stay inside).
    fmu : str or None
        Plant FMU (default: the scenario's ``fmu``, else the bundled one).

    Returns
    -------
    int
        As ``write_paper``.

    Raises
    ------
    UserError
        A bad argument, one line naming it, or an output folder another command holds.
    EnvironmentFailure
        The machine failed (a worker process lost, a full disk); the folder keeps its previous
        complete set.

    Examples
    --------
    >>> import contextlib, io, os, tempfile
    >>> with tempfile.TemporaryDirectory() as d, contextlib.redirect_stdout(io.StringIO()):
    ...     code = nc.write_run("offset", d, duration=0.05, plots=False)
    ...     files = sorted(os.listdir(d))
    >>> code, "metrics.json" in files, "report.md" in files, "offset_CKC.csv" in files
    (0, True, True, True)
    """
    _door(output, duration, fmi_version, fmu, plots)
    workers = _check_workers(workers)
    backend = check_backend(backend or "python")
    sc = scenario_argument(scenario)
    sc.validate()
    if duration is not None:   # a window outside the run: refused
        sc = sc.with_duration(duration, check_window=True, key=args.arg("duration"))
    bands = _bands_arg(settling_band)
    if bands:
        sc.settling_band = bands
    fmu = fmu or sc.fmu_path
    runner.master_for(fmu, fmi_version, sc.fmu_names or None)   # refused before the folder
    outdir = ensure_output_dir(output)
    return _run_into(
        outdir, "run",
        lambda stage: _runs([sc], False, plots, fmi_version, fmu, sc.fmu_names or None, workers,
                            backend, csv_dir=stage),
        lambda results, faster, t_sim, fmus, stage: _finish(
            str(outdir), [sc], results, False, plots, fmu, fmi_version, t_sim, backend, faster,
            stage, csvs_written=True, fmus=fmus))
