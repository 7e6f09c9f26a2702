"""Sweep execution: run the samples (in this process, on a dask LocalCluster, or on an existing
dask cluster) and stream their rows into the result store.

    outcome = run_sweep(cfg, "out/sweep", workers=2)                     # LocalCluster
    outcome = run_sweep(cfg, "out/sweep", scheduler="tcp://host:8786")   # existing cluster
    outcome = run_sweep(cfg, "out/sweep", scheduler="sequential")        # this process

Each task is a batch of samples (each sample: all controllers on the same drawn scenario; the
batch sized from the measured run times, ``BatchSizer``). A worker process keeps
one `Master` in the runner's per-process cache: the FMU is loaded once per worker and reset
between runs (an fmpy FMU cannot be pickled; the main process never ships one).

Two kinds of failure are kept apart (docs/sweep.md, "Failures and interruptions"):
- a sample's own failure (an invalid drawn value, an FMU error or a divergence during its run,
  an exception of a controller) is a result: status "failed" with its reason;
- an environment failure (the plant FMU cannot be built or loaded on a worker, an import
  fails, a worker is lost, results.csv cannot be written) is never written as a result: the
  sweep stops with `EnvironmentFailure` (exit 1, one line naming the worker) and a `--resume`
  runs those samples. A lost worker's sample is retried once by dask, then reported as lost.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from ..core import args
from ..core.errors import EnvironmentFailure, FMUError, NativeBuildError, UserError, UserTypeError
from ..core.frames import control_plot, require_pandas
from ..core.io import ensure_output_dir
from ..core.outputs import STAGING_DIR, staged_outputs
from ..core.signals import pid_tempdir, raise_if_interrupted, remove_stale_tempdirs
from ..scenario.files import scenario_from_dict
from ..sim import runner
from ..sim.native_controllers import default_backend, fall_back
from ..sim.whole_run import prepare_all as prepare
from .cluster import (
    DEFAULT_CONNECT_TIMEOUT,
    LOCAL_CLUSTER_CONFIG,
    cancel_quietly,
    client_lost,
    close_cluster,
    completed,
    leave_quickly,
    connect_scheduler,
    mute_dask_logs,
    scheduler_loss_is_failure,
    probe_scheduler,
    run_on_workers,
    script_kept_from_workers,
    short_line,
    sigint_ignored,
    study_options,
)
from . import batches
from .batches import BatchSizer, run_seconds, take
from .config import SweepConfig
from .progress import Progress
from .provenance import check_result, check_workers, checked_call, digest, identity
from .security import scheduler_security
from .result_store import (
    CONFIG_FILE,
    RESULTS_FILE,
    recorded_backend,
    ResultWriter,
    open_store,
    output_lock,
    read_results,
    results_header,
    rewrite_sorted,
    row_values,
    sort_rows,
    write_failure,
)
from .summary import distributions_figure, parameter_figure, summarize, write_summary
from .tasks import run_batch, warm_for, warm_worker

SCRATCH_PREFIX = "nwmr_dask_"     # a LocalCluster's scratch folder: nwmr_dask_<pid>-<random>

__all__ = ["BatchSizer", "run_sweep", "SweepOutcome", "connect_scheduler",
           "completed", "cancel_quietly", "DEFAULT_CONNECT_TIMEOUT"]



# -- executors -----------------------------------------------------------------------------------
class _Sequential:
    """Runs the samples in this process, in index order."""
    nworkers = 0
    description = "sequential (this process)"
    start_s = stop_s = 0.0

    def __init__(self, cfg, n_todo=0):
        self.cfg = cfg
        self.n_todo = n_todo

    def batches(self, todo):
        """Lists of results, one per batch (the store is synced once per batch)."""
        tag = digest(identity(self.cfg.fmu or None))
        sizer = BatchSizer(self.n_todo, 1, target_s=batches.SEQUENTIAL_BATCH_SECONDS, per_worker=0)
        it = iter(todo)
        while True:
            items = take(it, sizer.next() or 1)
            if not items:
                return
            out = run_batch(self.cfg, items)["results"]
            for res in out:
                res["provenance"] = tag
                sizer.observe(1, run_seconds(res))
            yield out

    def close(self):
        pass


class DaskDriver:
    """A dask.distributed client: a LocalCluster of processes, or an existing scheduler."""

    def __init__(self, cfg, workers=None, scheduler=None, connect_timeout=DEFAULT_CONNECT_TIMEOUT,
                 security=None, what="sweep", warm=None):
        from dask.distributed import Client, LocalCluster
        self.cfg = cfg
        self.cluster = self.main_hidden = self.scratch = None
        self.timeout = float(connect_timeout)
        if scheduler:
            self.client = connect_scheduler(scheduler, connect_timeout, security)
            self.description = f"dask scheduler {scheduler}"
        else:
            k = int(workers) if workers else (os.cpu_count() or 1)
            t_start = time.perf_counter()
            self.main_hidden = script_kept_from_workers(what).__enter__()
            # the workers' scratch space in a folder named by this pid, removed on close, and
            # by the next sweep or claims if this process is killed (issue 28: dask's default,
            # $TMPDIR/dask-scratch-space, stays behind)
            remove_stale_tempdirs(SCRATCH_PREFIX)
            self.scratch = pid_tempdir(SCRATCH_PREFIX)
            try:
                import dask
                # the scheduler's and nannies' scratch too (dask.config's temporary-directory)
                with sigint_ignored(), dask.config.set({"temporary-directory": self.scratch,
                                                        **LOCAL_CLUSTER_CONFIG}):
                    # workers inherit SIG_IGN: Ctrl-C stops the sweep, not each worker
                    self.cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True,
                                                host="127.0.0.1",   # never beyond loopback (issue 23)
                                                dashboard_address=None, silence_logs=logging.CRITICAL,
                                                local_directory=self.scratch)
            except BaseException:        # a Ctrl-C during the start (sigint_ignored saw it)
                if self.cluster is not None:
                    close_cluster(self.cluster)
                self.main_hidden.__exit__(None, None, None)
                shutil.rmtree(self.scratch, ignore_errors=True)
                raise
            self.client = None
            try:
                self.client = Client(self.cluster)
                # its workers end without the interpreter's teardown once closed (part of the
                # shut-down, cluster.leave_quickly)
                run_on_workers(self.client, leave_quickly, timeout=self.timeout)
                # each worker imports the task's modules and opens the plant while the cluster
                # starts, all at once: paid once per call and reported with the start-up, not
                # by each worker's first task (~0.9 s of CPU a worker, issue 29)
                if warm is not None:
                    self.identities = run_on_workers(self.client, warm_worker, *warm,
                                                     timeout=self.timeout)
                if cfg is not None:      # the sweep's config on every worker: part of the start
                    [self.cfg_future] = self.client.scatter([cfg], broadcast=True, hash=False)
            except BaseException:        # a Ctrl-C while the workers warm up: nothing left behind
                self.close()
                raise
            self.description = f"dask LocalCluster, {k} worker processes"
            self.start_s = time.perf_counter() - t_start   # paid once per call, reported
        self.nworkers = sum(self.client.nthreads().values()) or 1

    start_s = 0.0               # s to start the LocalCluster (0: an existing scheduler)
    identities = {}             # {worker: identity} its workers gave once warm (warm_worker)
    cfg_future = None           # the sweep's config scattered at a LocalCluster's start
    stop_s = 0.0                # s to shut it down (``close``), paid once per call too

    def batches(self, todo, n_todo):
        """Lists of results, one per task of several samples (``BatchSizer``)."""
        from dask.distributed import as_completed
        with scheduler_loss_is_failure(self.client, "sweep"):   # from the first call on
            client, cfg = self.client, self.cfg
            fmu = cfg.fmu or None
            mine = identity(fmu)          # every worker must run this code and plant (issue 21)
            check_workers(client, fmu, mine, self.timeout, "sweep", self.identities)
            cfg_future = self.cfg_future
            if cfg_future is None:        # an existing scheduler: its workers get it now
                [cfg_future] = client.scatter([cfg], broadcast=True, hash=False)
            token = cfg.token()
            tag = digest(mine)            # the provenance of every row an accepted task returns
            it = iter(todo)
            sizer = BatchSizer(n_todo, self.nworkers)
            window = max(2 * self.nworkers, 4)      # tasks in flight: every worker has the next one
            pending = {}
            ac = as_completed()

            def submit():
                items = take(it, sizer.next())
                if not items:
                    return False
                f = client.submit(checked_call, fmu, mine, run_batch, cfg_future, items, tag,
                                  key=f"nwmr-batch-{token}-{items[0][0]}-{len(items)}", pure=False,
                                  retries=1)
                pending[f.key] = (items, f)
                ac.add(f)
                return True

            try:
                for _ in range(window):
                    if not submit():
                        break
                for fut in completed(client, ac, self.timeout):
                    items, _ = pending.pop(fut.key)
                    try:
                        out = fut.result()
                    except EnvironmentFailure:
                        raise             # not a result: stop, a resume runs these samples
                    except Exception as exc:  # noqa: BLE001 - a lost worker: not a result, retried on --resume
                        if client_lost(client):
                            raise         # the scheduler, not a worker: the whole call stops
                        why = short_line(f"{type(exc).__name__}: {exc}")
                        out = {"results": [{"sample": i, "lost": why} for i, _ in items]}
                    if "refused" in out:
                        check_result("sweep", out, mine)     # raises: a refused worker stops the sweep
                    batch = out["results"]
                    if batch and "lost" not in batch[0]:
                        check_result("sweep", out, mine)   # a refused worker stops the sweep here
                        for res in batch:
                            res["provenance"] = tag
                        sizer.observe(len(batch), sum(run_seconds(r) for r in batch))
                    yield batch
                    fut.release()
                    submit()
            finally:                          # an exception (or the caller's) on its way out
                cancel_quietly(client, [f for _, f in pending.values()])

    def close(self):
        """Shut the client (and our LocalCluster) down within bounded time: an exception on
        its way out must not wait on a busy or stuck worker (see ``_close_cluster``)."""
        # a shutdown under way (Ctrl-C, a lost scheduler) makes dask log connection errors:
        # not the user's concern
        mute_dask_logs()
        t0 = time.perf_counter()
        try:
            self.client.close()
        except Exception:  # noqa: BLE001 - a client that cannot say goodbye: the exit still goes on
            pass
        finally:
            if self.cluster is not None:
                close_cluster(self.cluster)
            if self.main_hidden is not None:
                self.main_hidden.__exit__(None, None, None)
            if self.scratch is not None:
                shutil.rmtree(self.scratch, ignore_errors=True)
            self.stop_s = time.perf_counter() - t0


@dataclass(repr=False)
class SweepOutcome:
    """What a sweep did and found: files written, summary, this call's runs, lost samples,
    timing, and its rows (``to_pandas()``, ``plot()``).

    Attributes
    ----------
    outdir : pathlib.Path
    files : list of pathlib.Path
        Files written by this call.
    summary : dict
        summary.json's content ({} without a summary).
    runs_this_call, failed_this_call : int
    lost_samples : list of (int, str)
        Samples lost to worker errors (run again with resume).
    elapsed_s : float
        s of the runs: from the first task to the last result on disk (without the cluster's
        start-up and shut-down, ``cluster_start_s`` and ``cluster_stop_s``).
    workers : dict
        pid -> {"samples", "fmu_loads"}.
    config : SweepConfig or None
        The sweep's configuration.
    rows : list of dict or None
        results.csv's rows, sorted (None: not read by this call; ``to_pandas`` reads the file).
    """
    outdir: Path
    files: list
    summary: dict
    runs_this_call: int
    failed_this_call: int
    lost_samples: list
    elapsed_s: float
    workers: dict              # pid -> {"samples", "fmu_loads"}
    config: object = None
    rows: list | None = None
    backend: str = "python"    # the controllers' backend the samples ran with
    cluster_start_s: float = 0.0   # s to start the LocalCluster (paid once per call)
    cluster_stop_s: float = 0.0    # s to shut it down (paid once per call; not in elapsed_s)

    def __repr__(self):
        n = self.summary.get("rows", "?") if self.summary else "?"
        return (f"SweepOutcome({str(self.outdir)!r}: {n} runs recorded, {self.runs_this_call} this "
                f"call, {len(self.lost_samples)} lost)")

    def _rows(self):
        if self.rows is None:
            self.rows = sort_rows(self.config, read_results(self.outdir / RESULTS_FILE,
                                                            cfg=self.config)[0])
        return self.rows

    def to_pandas(self):
        """results.csv as a DataFrame: long, one row per (sample, controller) run.

        Returns
        -------
        pandas.DataFrame
            The columns of results.csv: sample, controller, the drawn parameters (SI units of
            the results), status, fail_time, reason, wall_time and every metric (SI units;
            NaN where a run failed or did not settle).
        """
        pd = require_pandas("SweepOutcome.to_pandas")
        return pd.DataFrame(self._rows())

    def plot(self, kind="distributions"):
        """A figure of the sweep (those of summary.md).

        Parameters
        ----------
        kind : {"distributions", "parameters"}
            distributions: box plots of every metric per controller; parameters: the headline
            metrics against the parameter that explains each best (needs drawn parameters).

        Returns
        -------
        control.ControlPlot
        """
        if kind not in ("distributions", "parameters"):
            raise UserError(f"kind = {kind!r} is unknown; allowed: distributions, parameters")
        if kind == "distributions":
            return control_plot(distributions_figure(self.config, self._rows()))
        fig = parameter_figure(self.config, self.summary or summarize(self.config, self._rows()),
                               self._rows())
        if fig is None:
            raise UserError("kind = 'parameters' needs drawn parameters; this sweep's config has none")
        return control_plot(fig)


def run_sweep(cfg, outdir, workers=None, scheduler=None, resume=False, progress=True,
              stop_after=None, summary=True, figures=True, connect_timeout=DEFAULT_CONNECT_TIMEOUT,
              tls=None):
    """Run (or resume) a sweep into outdir.

    Parameters
    ----------
    cfg : SweepConfig
    outdir : path
    workers : int or None
        Local worker processes for a dask LocalCluster (None: one per core; 0: this process).
    scheduler : str or None
        Address of an existing dask scheduler, or "sequential".
    resume : bool
        Continue the sweep in outdir (same config identity required).
    progress : bool
        Progress bar on stderr.
    stop_after : int or None
        Stop after that many samples of this call (simulates an interruption; tests).
    summary, figures : bool
        Write summary.json + summary.md / the PNG figures at the end.
    connect_timeout : float
        Seconds for connecting to `scheduler` and for its first worker.
    tls : dict or None
        With a tls:// `scheduler`: {"ca_file", "cert", "key"} PEM paths (None entries: dask's
        configuration; see ``montecarlo.security.scheduler_security``).

    Returns
    -------
    SweepOutcome

    Raises
    ------
    UserError
        Bad input or a directory that holds another sweep (exit 2).
    EnvironmentFailure
        A worker cannot run samples, or results.csv cannot be written (exit 1); the rows
        written so far are whole.

    Examples
    --------
    ``nc.run_sweep(nc.load_sweep_config("examples/sweep.toml"), "out/sweep")``; what is not a
    config is refused first:

    >>> nc.run_sweep(None, "out/sweep")
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserTypeError: cfg = None is not a SweepConfig; allowed: ...
    """
    if not isinstance(cfg, SweepConfig):
        raise UserTypeError(f"cfg = {args.shown(cfg)} is not a SweepConfig; allowed: "
                            "nc.load_sweep_config(path) (or nc.sweep(path, ...))")
    args.path("outdir", outdir, "a directory")
    workers, scheduler, connect_timeout, tls, resume = study_options(
        workers, scheduler, connect_timeout, tls, resume)
    connect_timeout = DEFAULT_CONNECT_TIMEOUT if connect_timeout is None else connect_timeout
    for name, value in (("progress", progress), ("summary", summary), ("figures", figures)):
        args.flag(name, value)
    stop_after = args.optional(args.integer, "stop_after", stop_after, 0, 10**8)
    security = scheduler_security(scheduler, tls)     # bad TLS input: refused before any file
    auto = not getattr(cfg, "backend_given", True)
    if auto:      # no backend named: the recorded sweep's on --resume, else native where it builds
        cfg = replace(cfg, backend=(resume and recorded_backend(outdir)) or default_backend("sweep"),
                      backend_given=True)
    try:
        check_fmu(cfg)                # so is a bad plant FMU (the folder is not created)
    except NativeBuildError as exc:
        if not (auto and cfg.backend == "native"):
            raise
        cfg = replace(cfg, backend=fall_back("sweep", exc), backend_given=True)
        check_fmu(cfg)
    probe_scheduler(scheduler, connect_timeout, security)     # and an address without a scheduler
    out = ensure_output_dir(outdir, "outdir")
    with output_lock(out, "sweep"):
        return _run_sweep(cfg, out, workers, scheduler, resume, progress, stop_after, summary,
                          figures, connect_timeout, security)


def _structures(cfg):
    """(base scenario, controller) of the sweep's whole runs: a drawn value changes numbers,
    never a run's structure (its FMU), so the base's stand for every sample's."""
    if getattr(cfg, "backend", "python") != "native" or cfg.fmu:
        return []
    try:
        sc = scenario_from_dict(cfg.base)
    except UserError:
        return []                     # every sample says so in its row
    return [(sc, c) for c in cfg.controllers]


def _todo(cfg, done, stop_after):
    """The samples still to run, lazily: (iterator of (i, controllers already recorded), their
    number). Memory does not grow with cfg.samples (up to 1e8; a list of them took ~110 bytes
    each before any work, issue 21): only the samples `done` holds are looked at to count.

    Parameters
    ----------
    cfg : SweepConfig
    done : dict
        {sample: set of controllers recorded} (``store.open_store``).
    stop_after : int or None
        At most that many (a simulated interruption).
    """
    ctrls = set(cfg.controllers)
    complete = sum(1 for i, have in done.items() if 0 <= i < cfg.samples and ctrls <= have)
    n = cfg.samples - complete
    if stop_after is not None:
        n = min(n, max(0, int(stop_after)))

    def gen():
        left = n
        for i in range(cfg.samples):
            if left <= 0:
                return
            have = done.get(i, set())
            if not ctrls <= have:
                left -= 1
                yield i, tuple(sorted(have))
    return gen(), n


def _run_sweep(cfg, out, workers, scheduler, resume, progress, stop_after, summary, figures,
               connect_timeout, security=None):
    csv_path, cfg_path = out / RESULTS_FILE, out / CONFIG_FILE
    header = results_header(cfg)
    try:
        done, fresh, ignored = open_store(out, cfg, resume,
                                          provenance=digest(identity(cfg.fmu or None)))
    except OSError as exc:
        raise write_failure(cfg_path, exc) from None
    if ignored and progress:
        print(f"sweep: ignored a truncated last line of {csv_path}", file=sys.stderr)
    todo, n_todo = _todo(cfg, done, stop_after)
    n_done_before = cfg.samples - _todo(cfg, done, None)[1]

    driver = writer = results = None
    bar = Progress(cfg.samples, n_done_before, enabled=progress)
    lost, workers_seen, runs, failed = [], {}, 0, 0
    t0 = time.perf_counter()
    try:
        if n_todo:              # the plant FMU was checked (and built) by run_sweep already
            if scheduler == "sequential" or (scheduler is None and workers == 0):
                driver = _Sequential(cfg, n_todo)
            else:
                driver = DaskDriver(cfg, workers=min(workers or (os.cpu_count() or 1), n_todo)
                               if scheduler is None else None, scheduler=scheduler,
                               connect_timeout=connect_timeout, security=security,
                               warm=warm_for(cfg.fmu, cfg.fmi_version, cfg.fmu_names or None,
                                             _structures(cfg), checked_call, run_batch))
            bar.t0 = t0 = time.perf_counter()      # throughput without the cluster start-up
            if progress:
                started = f" (started in {driver.start_s:.1f} s)" if driver.start_s else ""
                print(f"sweep: {n_todo} of {cfg.samples} samples to run x "
                      f"{len(cfg.controllers)} controllers on {driver.description}{started}",
                      file=sys.stderr)
        try:
            writer = ResultWriter(csv_path, header, fresh)
        except OSError as exc:
            raise write_failure(csv_path, exc) from None
        if driver is not None:
            results = driver.batches(todo) if isinstance(driver, _Sequential) else driver.batches(todo, n_todo)
            for batch in results:
                raise_if_interrupted()     # one a __del__ swallowed (core.signals)
                for res in batch:
                    if "lost" in res:
                        lost.append((res["sample"], res["lost"]))
                        bar.update(0, 0)
                        continue
                    nf = 0
                    # formatted by the worker under the provenance this task was accepted with
                    lines = res.get("lines")
                    try:
                        for k, row in enumerate(res["rows"]):
                            if lines is not None:
                                writer.write_line(lines[k])
                            else:
                                writer.write(row_values(cfg, res["sample"], res["values"], row,
                                                        res["provenance"]))
                            nf += row["status"] != "ok"
                    except OSError as exc:
                        raise write_failure(csv_path, exc) from None
                    runs += len(res["rows"])
                    failed += nf
                    w = workers_seen.setdefault(res["pid"], {"samples": 0, "fmu_loads": 0})
                    w["samples"] += 1
                    w["fmu_loads"] = max(w["fmu_loads"], res["loads"])
                    bar.update(len(res["rows"]), nf)
                # durable once per batch: a kill loses nothing written (the kernel has it); a
                # crash of the machine may lose the batch since the last sync, which --resume
                # runs again (the same rows: each sample draws from its own seed)
                writer.sync()
    finally:
        if results is not None:
            results.close()                # its futures cancelled before the workers go
        if writer is not None:
            writer.close()
        if driver is not None:
            driver.close()
        if n_todo and driver is not None:  # no bar for a failure before any work: one line
            bar.close()
    # the runs' time: the cluster's start-up and shut-down are paid once per call, reported apart
    stop_s = driver.stop_s if driver is not None else 0.0
    elapsed = time.perf_counter() - t0 - stop_s
    files = [csv_path, cfg_path]
    summ = {}
    if summary:
        rows, _ = read_results(csv_path, header, cfg=cfg)
        complete = sort_rows(cfg, rows)
        try:
            if stop_after is None:
                rewrite_sorted(csv_path, header, complete)
            run_info = {"elapsed_s": round(elapsed, 3), "runs": runs, "failed_runs": failed,
                        "runs_per_s": round(runs / elapsed, 3) if elapsed > 0 and runs else None,
                        "executor": driver.description if driver else "none (all samples done)",
                        "cluster_start_s": round(driver.start_s, 3) if driver else 0.0,
                        "cluster_stop_s": round(stop_s, 3),
                        "backend": getattr(cfg, "backend", "python"),
                        "provenance": digest(identity(cfg.fmu or None)),
                        "workers": {str(k): v for k, v in workers_seen.items()},
                        "lost_samples": [{"sample": i, "error": e} for i, e in lost]}
            summ = summarize(cfg, complete, run_info)
            # staged and switched in whole (core.outputs): an interrupted summary never leaves
            # a new summary.json beside an old summary.md (issue 21 item 2)
            with staged_outputs(out, "sweep") as stage:
                written = write_summary(stage.path, cfg, summ, complete, figures=figures)
                stage.commit(written)
            files += [out / Path(p).name for p in written]
        except OSError as exc:
            name = getattr(exc, "filename", None)
            if name and Path(name).parent == out / STAGING_DIR:
                name = out / Path(name).name          # the user's path, not the staging one
            raise write_failure(name or out, exc) from None
    return SweepOutcome(out, files, summ, runs, failed, lost, elapsed, workers_seen, cfg,
                        complete if summary else None, getattr(cfg, "backend", "python"),
                        driver.start_s if driver else 0.0, stop_s)


def check_fmu(cfg):
    """Open the FMU once here so a bad FMU is a UserError before any worker starts (this also
    builds the bundled FMU into its cache, so local workers never race to build it)."""
    try:
        m = runner.master_for(cfg.fmu, cfg.fmi_version, cfg.fmu_names or None)
    except FMUError as exc:
        raise UserError(f"plant FMU: {exc}") from None
    if getattr(cfg, "backend", "python") == "native":   # build them here, before any worker
        prepare([scenario_from_dict(cfg.base)], m.fmi_version)
