"""`nwmr-cosim claims`: where in (controller period, boundary-layer thickness, sensing) the
paper's four claims hold, and by how much.

    grid = ClaimsGrid(periods=(0.01, 0.001), varrho=(0.04, 0.4)).validate()
    outcome = run_claims(grid, "out/claims", workers=2)       # claims.json, claims.md, PNGs

A grid point is (period, varrho, sensing). At each point the paper's three experiments run
with its four controllers: the scenario's `step` is the controller period and the plant's
communication step; varrho (both components) is the boundary layer (55) of CSMDC and AFNTSMDC
(CKC and RSMKC do not have one, so they run once per (period, sensing) and are shared by the
points that differ only in varrho); sensing "exact" gives the controllers the plant's state,
"encoder" the odometry of the scenario's sensor model from wheel angles quantised to
`encoder_cpr` counts per wheel revolution (default ENCODER_CPR = 2048, stated in every output:
the paper's Maxon encoders are not specified further).

Every claim is evaluated at every point by ``laws.paper_claims.evaluate_claims``, the code `paper` uses,
with its margin (``laws.paper_claims.claim_check``): the best other controller's value minus AFNTSMDC's,
in the metric's SI unit, over the claim's experiments the smallest; within the point's
resolution (``laws.metrics.resolution``: one encoder count, one sample) it is a tie, which does
not hold. Each point is evaluated under both readings ("paper": the disturbance RMS over the
whole run, as the paper's Table 4 reads; "window": all over 11-18 s) and with every band
factor of the grid (the settling band as a dimension); the main verdicts are the paper's
reading at factor 1. The claims are about the paper's 20 s runs: with a shorter `duration` (tests)
they are not evaluated (null), as in `paper --duration`.

Runs are jobs of the sweep's execution machinery (``_execute``; run_claims holds the output-directory lock over the runs and the files; dask
LocalCluster or scheduler, per-process Master cache, progress bar) recorded one JSON line each
in DIR/runs.jsonl, keyed by a hash of everything that determines the run (scenario,
controller, FMU), so --resume runs only what is missing and never mixes two configurations.
claims.json depends on the records only: the same grid gives the same file, however it was
interrupted and resumed and on however many workers.

The grid and its runs are ``claims.grid``, the verdicts ``claims.verdicts``; this module runs
the map and writes it.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

from ..core import args
from ..core.errors import NativeBuildError, UserError, given
from ..core.frames import control_plot, require_pandas
from ..core.io import ensure_output_dir, json_safe
from ..core.outputs import output_lock, staged_outputs
from ..core.signals import raise_if_interrupted, sigterm_as_interrupt
from ..sim import runner
from ..sim.native_controllers import default_backend, fall_back
from ..sim.whole_run import batchable, run_native_batch
from ..sim.whole_run import prepare_all as prepare
from ..sim.scoring import record_metrics
from ..montecarlo import batches
from ..montecarlo import execute as sweep_exec
from ..montecarlo.tasks import plant_master, warm_for
from ..montecarlo.progress import Progress
from ..montecarlo.cluster import (
    DEFAULT_CONNECT_TIMEOUT,
    cancel_quietly,
    client_lost,
    completed,
    probe_scheduler,
    scheduler_loss_is_failure,
    study_options,
)
from ..montecarlo.provenance import check_result, check_workers, checked_call, digest, identity
from ..montecarlo.security import scheduler_security
from ..montecarlo.result_store import write_failure
from . import writer as claims_report
from .defaults import (
    DEFAULT_BAND_FACTORS,
    DEFAULT_PERIODS,
    DEFAULT_VARRHO,
    SENSING,
    STORE_NAME,
)
from .heatmaps import claim_heatmap
from .verdicts import claims_document, evaluate_grid, metrics_document
from .grid import ClaimsGrid, band_key, grid_jobs
from .run_records import RECORD_SCHEMA as _RECORD_SCHEMA
from .run_records import RunStore as _Store

__all__ = ["run_job", "run_claims", "claims_map", "recorded_backend", "ClaimsOutcome"]



def run_job(job):
    """Run one job in this process with the process's cached Master (the sweep's cache).

    Returns the record stored in runs.jsonl: the job's identity, status, failure time and
    reason, the metrics.json block of the run (SI), its all-window reading where the
    scenario reads otherwise ("window_reading"), its settling times with each of the job's
    band factors times the scenario's bands ("settling_by_band", what `run` gives with those
    bands in the scenario) and its wall time. A diverged run or an FMU
    error the master reports is a result (status "failed"); an exception is not (it escapes,
    the caller counts the job as lost and does not record it).
    """
    sc, c = job["scenario"], job["controller"]
    fmu = SimpleNamespace(fmu=job["fmu"], fmi_version=job["fmi_version"], fmu_names={})
    with runner.MASTER_LOCK:
        master = plant_master(fmu)      # a failure here is an EnvironmentFailure
        cpu0 = time.process_time()
        res = runner.run_one(master, sc, c, job.get("backend", "python"))
        cpu = time.process_time() - cpu0       # CPU time: the work, whatever the machine's load
        runner.count_run()
    return _record(job, res, res.status, res.fail_time, res.fail_reason, res.wall_time, cpu,
                   res.n_steps)


def _record(job, res, status, fail_time, reason, wall, cpu, n_steps):
    """runs.jsonl's record of job's run res (a RunResult, or a whole_run.RunView of a batch)."""
    sc = job["scenario"]
    # build_metrics' blocks of this one run, and its settling times with the job's band factors
    (block, window_block), settling = record_metrics(sc, res, job.get("bands", (1.0,)))
    rec = {k: job[k] for k in ("key", "experiment", "controller", "period", "varrho", "sensing")}
    rec.update({"schema": _RECORD_SCHEMA, "status": status, "fail_time": fail_time,
                "fail_reason": reason, "metrics": block,
                "wall_time_s": round(wall, 5), "cpu_time_s": round(cpu, 5), "n_steps": n_steps})
    if window_block is not None:
        rec["window_reading"] = window_block
    rec["settling_by_band"] = {band_key(f): v for f, v in settling.items()}
    return json_safe(rec)


def _batched_records(jobs):
    """{position in jobs: record} of the jobs' native whole runs on the bundled plant that ran
    ok several to a C call (``whole_run.run_native_batch``, issue 29: the same records as
    ``run_job``'s, bit for bit, but for the measured times); the others, and every job after an
    exception here, are left to ``run_job``, which gives their outcome and words."""
    groups = {}
    for k, j in enumerate(jobs):
        if j.get("backend") == "native" and not j["fmu"] and batchable(j["scenario"]):
            groups.setdefault((j["controller"], j["fmi_version"]), []).append(k)
    out = {}
    try:
        for (c, version), ks in groups.items():
            if len(ks) < 2:
                continue
            fmu = SimpleNamespace(fmu=None, fmi_version=version, fmu_names={})
            with runner.MASTER_LOCK:
                if not getattr(plant_master(fmu), "bundled", False):
                    continue
                got = run_native_batch(
                    [jobs[k]["scenario"] for k in ks], c,
                    lambda i, sc, v: _record(jobs[ks[i]], v, "ok", None, None, v.wall, v.cpu,
                                             sc.n_steps), version)
            for k, rec in zip(ks, got):
                if rec is not None:
                    runner.count_run()
                    out[k] = rec
    except Exception:  # noqa: BLE001 - run_job meets it again and says what it is
        pass
    return out


# =============================================================================================
# execution: the one adapter to the sweep's machinery, and the record store

def _claims_batch(jobs):
    """The dask task (module level, so workers import it): the records of a batch of jobs, or
    {"lost": ...} in place of one whose run raised (the others of the batch are kept)."""
    pre = _batched_records(jobs)
    return {"records": [_guarded(j, pre=pre.get(k)) for k, j in enumerate(jobs)]}


def _guarded(job, provenance=None, pre=None):
    try:
        rec = run_job(job) if pre is None else pre
        if provenance is not None:
            rec["provenance"] = provenance
        return rec
    except Exception as exc:  # noqa: BLE001 - not a result: reported as lost, retried on --resume
        return {"lost": " ".join(f"{type(exc).__name__}: {exc}".split())[:500]}


def _sequential_batches(todo, tag=None):
    """[(job, record)] lists in this process, one per batch (the store syncs once per batch);
    tag: this process's provenance just taken by the caller, for the first batch."""
    sizer = batches.BatchSizer(len(todo), 1, target_s=batches.SEQUENTIAL_BATCH_SECONDS, per_worker=0)
    i = 0
    while i < len(todo):
        n = sizer.next() or 1
        # this process's identity once a batch, as a worker proves it once a task (its code
        # digest looks at every source file: 2-8 ms, a sixth of a run when it was per record)
        if i or tag is None:
            tag = digest(identity(todo[i]["fmu"]))
        jobs = todo[i:i + n]
        pre = _batched_records(jobs)
        batch = [(j, _guarded(j, tag, pre.get(k))) for k, j in enumerate(jobs)]
        sizer.observe(len(batch), sum(r.get("wall_time_s") or 0.0 for _, r in batch))
        i += n
        yield batch


def _dask_batches(client, todo, limit, nworkers, identities=None):
    """[(job, record)] lists, one per dask task of several jobs (montecarlo.batches.BatchSizer: sized
    from the measured run times so the scheduler's per-task cost stays small); identities: the
    workers' answers at the cluster's start (``DaskDriver.identities``), for ``check_workers``."""
    from dask.distributed import as_completed
    fmu = todo[0]["fmu"] if todo else None
    mine = identity(fmu)            # every worker must run this code and plant (issue 21)
    with scheduler_loss_is_failure(client, "claims"):
        check_workers(client, fmu, mine, limit, "claims", identities)
    # the longest runs first, so that the last tasks are of short ones and the workers end
    # together; tasks sized in steps, not runs: a run of period 0.001 s is ten of 0.01 s
    todo = sorted(todo, key=lambda j: -j["scenario"].n_steps)
    steps = [j["scenario"].n_steps for j in todo]
    sizer = batches.BatchSizer(sum(steps), nworkers)
    pos = [0]
    pending = {}
    ac = as_completed()

    def submit():
        if pos[0] >= len(todo):
            return False
        # whole runs until the task has at least the steps asked (as a sweep's task has at
        # least TASK_SECONDS of samples): stopping short of it made tasks of 0.1-0.2 s of Python
        # runs, 38 tasks for 72 runs, where this process's ~10 ms a task is several per cent
        budget, got, first = sizer.next() or 1, 0, pos[0]
        while pos[0] < len(todo) and got < budget:
            got += steps[pos[0]]
            pos[0] += 1
        sizer.refund(budget - got)       # negative: the last run took it past the size asked
        jobs = todo[first:pos[0]]
        f = client.submit(checked_call, fmu, mine, _claims_batch, jobs,
                          key=f"nwmr-claims-{jobs[0]['key']}-{len(jobs)}", pure=False, retries=1)
        pending[f.key] = (jobs, f)
        ac.add(f)
        return True

    try:
        with scheduler_loss_is_failure(client, "claims"):
            for _ in range(max(2 * nworkers, 4)):
                if not submit():
                    break
            for fut in completed(client, ac, limit, "claims"):
                jobs, _ = pending.pop(fut.key)
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker: not a result
                    if client_lost(client):
                        raise             # the scheduler, not a worker: the whole call stops
                    why = " ".join(f"{type(exc).__name__}: {exc}".split())[:500]
                    out = {"records": [{"lost": why} for _ in jobs]}
                if "refused" in out:
                    check_result("claims", out, mine)   # raises: a refused worker stops the map
                recs = out["records"]
                if any("lost" not in r for r in recs):
                    tag = check_result("claims", out, mine)   # a refused worker stops the map here
                    for r in recs:
                        if "lost" not in r:
                            r["provenance"] = tag
                # CPU time (batches.run_seconds: a loaded machine must not shrink the tasks)
                sizer.observe(sum(j["scenario"].n_steps for j, r in zip(jobs, recs) if "lost" not in r),
                              sum(r.get("cpu_time_s") or 0.0 for r in recs))
                fut.release()
                yield list(zip(jobs, recs))
                submit()
    finally:                          # an exception on its way out: no more work for the workers
        cancel_quietly(client, [f for _, f in pending.values()])


def _execute(jobs, workers, scheduler, resume, outdir, stop_after=None, progress=True,
             connect_timeout=None, security=None):
    """Run the jobs not yet recorded in outdir; the only function that uses the sweep's
    execution machinery (re-point it when that moves).

    Parameters
    ----------
    jobs : list of dict
        From ``grid_jobs``.
    workers : int or None
        Local dask worker processes (None: one per core; 0: in this process).
    scheduler : str or None
        Address of a dask scheduler, or "sequential" (this process).
    resume : bool
        Continue the records in outdir/runs.jsonl (without it an existing store is an error).
    outdir : path
        The output directory, locked by the caller.
    stop_after : int or None
        Run at most that many jobs in this call (simulates an interruption; tests).
    progress : bool
        Progress bar on stderr.
    connect_timeout : float or None
        With `scheduler`: s for the connection and handshake, and for the first worker
        (None: the sweep's default, 15 s).
    security : distributed.Security or None
        For a tls:// scheduler (``montecarlo.security.scheduler_security``).

    Returns
    -------
    (records, lost, info) : ({key: record} of every job recorded, [(key, error)] of the jobs
    lost to an exception or a worker failure, {"runs", "failed_runs", "elapsed_s", "executor"})
    """
    out = Path(outdir)
    wanted = {j["key"] for j in jobs}
    store = _Store(out / STORE_NAME)
    if store.path.exists() and not resume:
        raise UserError(f"'{store.path}' already exists; pass {given('resume')} to continue that "
                        "claims map, or choose another output directory")
    tag = digest(identity(jobs[0]["fmu"] if jobs else None))
    have = store.load(provenance=tag, expected={j["key"]: j for j in jobs}) \
        if resume and store.path.exists() else {}
    todo = [j for j in jobs if j["key"] not in have]
    done_before = len(jobs) - len(todo)
    if stop_after is not None:
        todo = todo[:int(stop_after)]
    fmu = SimpleNamespace(fmu=jobs[0]["fmu"] if jobs else None,
                          fmi_version=jobs[0]["fmi_version"] if jobs else 2, fmu_names={})
    lost, runs, failed, driver, desc, bar = [], 0, 0, None, "none (all runs recorded)", None
    t0 = time.perf_counter()
    try:
        if todo:
            sweep_exec.check_fmu(fmu)
            if scheduler == "sequential" or (scheduler is None and workers == 0):
                results, desc = _sequential_batches(todo, tag), "sequential (this process)"
            else:
                k = min(workers or (os.cpu_count() or 1), len(todo)) if scheduler is None else None
                driver = sweep_exec.DaskDriver(None, workers=k, scheduler=scheduler,
                                          connect_timeout=connect_timeout
                                          or sweep_exec.DEFAULT_CONNECT_TIMEOUT,
                                          security=security, what="claims_map",
                                          warm=warm_for(
                                              fmu.fmu, fmu.fmi_version, None,
                                              [(j["scenario"], j["controller"]) for j in todo
                                               if j.get("backend") == "native" and not j["fmu"]],
                                              checked_call, _claims_batch))
                results = _dask_batches(driver.client, todo, driver.timeout, driver.nworkers,
                                        driver.identities)
                desc = driver.description
                if driver.start_s:
                    desc += f" (started in {driver.start_s:.1f} s)"
            # the bar only once the executor is up: a scheduler that does not answer
            # gets its one line, not a bar and a line
            bar = Progress(len(jobs), done_before, enabled=progress, label="claims",
                                      unit="runs")
            bar.t0 = t0 = time.perf_counter()
            if progress:
                print(f"claims: {len(todo)} of {len(jobs)} runs to do on {desc}", file=sys.stderr)
            for batch in results:
                raise_if_interrupted()     # one a __del__ swallowed (core.signals)
                for job, rec in batch:
                    if "lost" in rec:
                        lost.append((job["key"], rec["lost"]))
                        bar.update(0, 0)
                        continue
                    line = store.append(rec, sync=False)
                    # as a resume reads it back (sorted keys): the files then do not depend on
                    # which records were run in this call and which were loaded
                    have[job["key"]] = json.loads(line)
                    runs += 1
                    failed += rec["status"] != "ok"
                    bar.update(1, rec["status"] != "ok")
                # durable once per batch: what a crash of the machine loses since the last
                # sync, --resume runs again (each record depends only on its job)
                store.sync()
    finally:
        if driver is not None:
            results.close()               # its futures cancelled before the workers go
        store.close()
        if driver is not None:
            driver.close()
        if bar is not None:
            bar.close()
    # the runs' time: the cluster's start-up and shut-down are paid once per call, reported apart
    stop_s = driver.stop_s if driver is not None else 0.0
    info = {"runs": runs, "failed_runs": failed,
            "elapsed_s": round(time.perf_counter() - t0 - stop_s, 3),
            "cluster_start_s": round(driver.start_s, 3) if driver is not None else 0.0,
            "cluster_stop_s": round(stop_s, 3),
            "executor": desc, "lost": len(lost), "jobs": len(jobs), "provenance": tag}
    return {k: r for k, r in have.items() if k in wanted}, lost, info


# =============================================================================================
# driver and CLI

@dataclass(repr=False)
class ClaimsOutcome:
    """What a claims map did and found (``to_pandas()``, ``plot()``).

    Attributes
    ----------
    outdir : pathlib.Path
    files : list of pathlib.Path
        Files written.
    document : dict
        claims.json's content.
    points : list of dict
        Per grid point its metrics and claims (``verdicts.evaluate_grid``).
    lost : list
        Runs lost to worker errors (an incomplete map; run again with resume).
    info : dict
        runs, elapsed_s, executor of this call.
    grid : ClaimsGrid or None
        The grid that ran.
    """
    outdir: Path
    files: list
    document: dict               # claims.json
    points: list                 # evaluate_grid's
    lost: list
    info: dict = field(default_factory=dict)
    grid: object = None

    def __repr__(self):
        return (f"ClaimsOutcome({str(self.outdir)!r}: {len(self.points)} grid points, "
                f"{len(self.points[0]['claims']) if self.points else 0} claims, {len(self.lost)} runs lost)")

    def to_pandas(self):
        """The verdicts as one long DataFrame: one row per (grid point, claim).

        Returns
        -------
        pandas.DataFrame
            Columns period_s, varrho, sensing, claim_id, claim, unit, holds (True / False /
            None: not evaluated), verdict, margin (the claim's unit, SI: AFNTSMDC's lead over
            the best other controller, > 0 when it leads), complete; the paper's reading at
            band factor 1, as claims.md's main tables.
        """
        pd = require_pandas("ClaimsOutcome.to_pandas")
        rows = [{"period_s": pt["period"], "varrho": pt["varrho"], "sensing": pt["sensing"],
                 "claim_id": cl["id"], "claim": cl["claim"], "unit": cl["unit"],
                 "holds": cl["sim_holds"], "verdict": cl["sim_verdict"], "margin": cl["sim_margin"],
                 "complete": pt["complete"]}
                for pt in self.points for cl in pt["claims"]]
        return pd.DataFrame(rows)

    def plot(self, claim=1):
        """The heat map of one claim over period x varrho, one panel per sensing.

        Parameters
        ----------
        claim : int
            The claim's id (1 ..), as in claims.md.

        Returns
        -------
        control.ControlPlot
        """
        ids = [cl["id"] for cl in self.points[0]["claims"]] if self.points else []
        if isinstance(claim, bool) or claim not in ids:
            raise UserError(f"claim = {claim!r} is unknown; allowed: {', '.join(map(str, ids)) or 'none'}")
        return control_plot(claim_heatmap(self.grid, self.points, ids.index(claim)))


def run_claims(grid, outdir, workers=None, scheduler=None, resume=False, progress=True,
               stop_after=None, figures=True, connect_timeout=None, tls=None, auto=False):
    """Run (or resume) the claims map of `grid` into outdir and write its files.

    Parameters
    ----------
    grid : ClaimsGrid
    outdir : path
    workers, scheduler, resume, stop_after, progress, connect_timeout : see ``_execute``
    figures : bool
        Write the heat maps (one PNG per claim).
    tls : dict or None
        With a tls:// `scheduler`: {"ca_file", "cert", "key"} PEM paths (as for ``run_sweep``).
    auto : bool
        The grid's native backend was chosen by default: where its FMUs cannot be built, the
        map runs the Python controllers (one line on stderr) instead of stopping.

    Returns
    -------
    ClaimsOutcome
    """
    grid = grid.validate()
    security = scheduler_security(scheduler, tls)     # bad TLS input: refused before any file
    jobs = grid_jobs(grid)
    # an address without a scheduler: refused before the folder is created
    probe_scheduler(scheduler, connect_timeout or DEFAULT_CONNECT_TIMEOUT, security)
    out = ensure_output_dir(outdir)
    if grid.backend == "native" and jobs:    # build before workers fork (they would race)
        try:
            prepare([j["scenario"] for j in jobs], grid.fmi_version)
        except NativeBuildError as exc:
            if not auto:
                raise
            grid = replace(grid, backend=fall_back("claims", exc))
            jobs = grid_jobs(grid)
    # the lock covers the files too: another claims call into DIR (another grid, --resume)
    # must not write its claims.json between this one's claims.json and claims.md
    # The files are written into a staging folder and switched in at once (core.outputs): an
    # interruption, kill -9 included, never leaves a new claims.json beside an old claims.md.
    with output_lock(out, "claims"):
        records, lost, info = _execute(jobs, workers, scheduler, resume, out,
                                       stop_after=stop_after, progress=progress,
                                       connect_timeout=connect_timeout, security=security)
        points = evaluate_grid(grid, jobs, records)
        doc = claims_document(points, grid)
        try:
            with staged_outputs(out, "claims") as stage:
                files = claims_report.write_outputs(stage.path, grid, points, doc,
                                                    metrics_document(grid, points), info,
                                                    figures=figures)
                stage.commit(files)
        except OSError as exc:     # disk full: one line, exit 1; runs.jsonl and the old set whole
            name = getattr(exc, "filename", None)
            raise write_failure(out / Path(name).name if name else out, exc) from None
        files = [out / Path(f).name for f in files]
    return ClaimsOutcome(Path(outdir), files, doc, points, lost, info, grid)


def claims_map(output="out/claims", periods=None, varrho=None, sensing=None, workers=None,
               scheduler=None, resume=False, connect_timeout=None, tls=None, backend=None, bands=None):
    """Where the paper's claims hold over controller period x boundary layer x sensing,
    written into `output` (claims.json, claims.md, claims_metrics.json, heat maps, runs.jsonl).

    Parameters
    ----------
    output : str or Path
    periods : sequence of float or None
        Controller periods, s (None: 0.01 0.005 0.002 0.001).
    varrho : sequence of float or None
        Boundary layers of CSMDC and AFNTSMDC (None: 0.04 0.1 0.2 0.4).
    sensing : sequence of {"exact", "encoder"} or None
        None: both.
    workers : int or None
        Local worker processes in [0, 256] (None: cores; 0: this process).
    scheduler : str or None
        Address of an existing dask scheduler.
    resume : bool
        Run only what runs.jsonl does not hold.
    connect_timeout : float or None
        Seconds to connect to the scheduler and for its first worker, in (0, 3600].
    tls : dict or None
        {"ca_file", "cert", "key"}: paths for a tls:// scheduler (None entries: dask's config).
    backend : {"python", "native"} or None
        native: each run in one C call through the closed-loop FMU, or the Python controllers
        (the same results). None: the map's own on ``resume``, else native where a C compiler
        is on PATH (``native_controllers.default_backend``; python with one line otherwise).
    bands : sequence of float or None
        Factors of the settling bands, each in (0, 100] (None: 0.5 1 2).

    Returns
    -------
    ClaimsOutcome
        ``lost`` lists the runs lost (an incomplete map). Bad input raises UserError.

    Raises
    ------
    UserError
        A bad argument (an empty or out-of-range grid dimension, a bad scheduler or TLS option),
        one line naming it; a script without ``if __name__ == "__main__":`` that would start
        local workers.
    EnvironmentFailure
        The machine failed (a worker or scheduler lost, a worker with other code).

    Examples
    --------
    The default map runs 192 runs (minutes); every dimension is checked before any run:

    >>> nc.claims_map("out/claims", periods=[])
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: periods is empty; allowed: one or more values
    """
    args.path("output", output, "a directory")
    workers, scheduler, connect_timeout, tls, resume = study_options(
        workers, scheduler, connect_timeout, tls, resume)       # the same rules as sweep
    # None is the default; an empty list is refused by the grid (it is not "everything")
    grid = ClaimsGrid(periods=DEFAULT_PERIODS if periods is None else periods,
                      varrho=DEFAULT_VARRHO if varrho is None else varrho,
                      sensing=SENSING if sensing is None else sensing,
                      backend="python" if backend is None else backend,
                      bands=DEFAULT_BAND_FACTORS if bands is None else bands).validate()
    auto = backend is None
    if auto:      # the recorded map's backend on --resume, else native where a compiler is
        grid = replace(grid, backend=(resume and recorded_backend(grid, output))
                       or default_backend("claims"))
    with sigterm_as_interrupt():    # SIGTERM like Ctrl-C: workers shut down, one line, exit 130
        return run_claims(grid, output, workers=workers, scheduler=scheduler,
                          resume=bool(resume), connect_timeout=connect_timeout, tls=tls, auto=auto)


def recorded_backend(grid, outdir):
    """The backend whose records of this grid DIR/runs.jsonl holds ("python" first), or None.

    Parameters
    ----------
    grid : ClaimsGrid
    outdir : path

    Returns
    -------
    str or None
    """
    have = _Store(Path(outdir) / STORE_NAME).keys()
    if not have:
        return None
    for b in ("python", "native"):
        try:
            keys = {j["key"] for j in grid_jobs(replace(grid, backend=b).validate())}
        except UserError:
            return None                  # a bad grid: refused by run_claims with its line
        if keys & have:
            return b
    return None
