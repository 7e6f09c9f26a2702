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

Every claim is evaluated at every point by ``report.evaluate_claims``, the code `paper` uses,
with its margin (``report._claim_check``): the best other controller's value minus AFNTSMDC's,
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

Examples
--------
>>> from nwmr_cosim.claims.map import claims_document
>>> claims_document([])["schema"]
1
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from ..core.errors import UserError
from ..core.io import ensure_output_dir, json_safe
from ..core.outputs import output_lock, staged_outputs
from ..core.signals import raise_if_interrupted, sigterm_as_interrupt
from ..fmi.plant import fmu_digest
from ..laws.metrics import RESOLUTION_DEFINITION, settling_block, tracking_metrics
from ..paper.report import (
    CLAIM_SPECS,
    PAPER_CONTROLLERS,
    READING_TEXT,
    READINGS,
    dominance,
    evaluate_claims,
    load_paper_tables,
)
from ..paper.study import PAPER_EXPERIMENTS
from ..scenario.scenario import builtin, sampled_layer_gains, scenario_to_dict
from ..sim import runner
from ..sim.closed_loop import prepare_all as prepare
from ..sim.evaluate import build_metrics, scenario_resolution
from ..sim.native import check_backend
from ..sweep import execute as sweep_exec
from ..sweep.cluster import DEFAULT_CONNECT_TIMEOUT, cancel_quietly, completed, probe_scheduler
from ..sweep.provenance import check_result, check_workers, checked_call, digest, identity
from ..sweep.security import scheduler_security
from ..sweep.store import write_failure
from . import report as claims_report
from .defaults import (
    DEFAULT_BAND_FACTORS,
    DEFAULT_PERIODS,
    DEFAULT_VARRHO,
    ENCODER_CPR,
    LAYER_CONTROLLERS,
    PAPER_POINT,
    SENSING,
    STORE_NAME,
)
from .store import RECORD_SCHEMA as _RECORD_SCHEMA
from .store import RunStore as _Store

__all__ = ["DEFAULT_PERIODS", "DEFAULT_VARRHO", "SENSING", "ENCODER_CPR", "PAPER_POINT",
           "ClaimsGrid", "grid_scenario", "grid_jobs", "run_job", "evaluate_grid", "run_claims",
           "claims_document", "claims_map"]



# =============================================================================================
# the grid

@dataclass(frozen=True)
class ClaimsGrid:
    """The grid of a claims map.

    Parameters
    ----------
    periods : tuple of float
        Controller periods = communication steps, s; each in [1e-4, 0.1] and dividing the run.
    varrho : tuple of float
        Boundary-layer thicknesses of CSMDC and AFNTSMDC (both components), in (0, 10].
    sensing : tuple of str
        "exact" and/or "encoder".
    encoder_cpr : int
        Encoder counts per wheel revolution for "encoder", >= 1.
    duration : float or None
        Run length, s; None: each experiment's own (the paper's 20 s). Shorter: claims null.
    fmu : str or None
        Plant FMU path (None: the bundled one); fmi_version: 2 or 3.
    backend : str
        "python" or "native" (runner.run_one: the whole run through the closed-loop FMU).
    bands : tuple of float
        Factors of the scenarios' settling bands, each in (0, 100]: the band dimension (every
        run's settling times are taken with each; the runs do not depend on it). The map's
        main verdicts are at factor 1, which is always computed.
    """
    periods: tuple = DEFAULT_PERIODS
    varrho: tuple = DEFAULT_VARRHO
    sensing: tuple = SENSING
    encoder_cpr: int = ENCODER_CPR
    duration: float | None = None
    fmu: str | None = None
    fmi_version: int = 2
    backend: str = "python"
    bands: tuple = DEFAULT_BAND_FACTORS

    def validate(self):
        """A normalised copy (floats, duplicates removed, order kept); raises UserError."""
        periods = _unique([_number("--periods", p, 1e-4, 0.1) for p in _seq("--periods", self.periods)])
        varrho = _unique([_number("--varrho", v, 0.0, 10.0, lo_open=True)
                          for v in _seq("--varrho", self.varrho)])
        sensing = _unique(list(_seq("--sensing", self.sensing)))
        for s in sensing:
            if s not in SENSING:
                raise UserError(f"--sensing {s!r} is unknown; allowed: {', '.join(SENSING)}")
        cpr = self.encoder_cpr
        if isinstance(cpr, bool) or not isinstance(cpr, int) or not 1 <= cpr <= 10**9:
            raise UserError(f"encoder_cpr = {cpr!r} is out of range; allowed: an integer in [1, 1e9]")
        dur = None if self.duration is None else _number("duration", self.duration, 0.0, 3600.0,
                                                         lo_open=True)
        for p in periods:
            for e in PAPER_EXPERIMENTS:
                d = dur if dur is not None else builtin(e).duration
                n = round(d / p)
                if n < 1 or abs(n * p - d) > 1e-9 * max(1.0, d):
                    raise UserError(f"--periods {p:g}: the {e} run of {d:g} s is not a whole "
                                    "number of such periods; allowed: a period that divides it")
        if self.fmi_version not in (2, 3) or isinstance(self.fmi_version, bool):
            raise UserError(f"fmi_version = {self.fmi_version!r} is out of range; allowed: 2 or 3")
        bands = _unique([_number("--bands", f, 0.0, 100.0, lo_open=True)
                         for f in _seq("--bands", self.bands)])
        return ClaimsGrid(tuple(periods), tuple(varrho), tuple(sensing), int(cpr), dur,
                          None if self.fmu is None else str(self.fmu), int(self.fmi_version),
                          check_backend(self.backend), tuple(bands))

    def points(self):
        """[(period, varrho, sensing)] in output order (sensing, then period, then varrho)."""
        return [(p, v, s) for s in self.sensing for p in self.periods for v in self.varrho]

    def identity(self):
        """Everything the grid's results depend on (JSON)."""
        return {"periods": list(self.periods), "varrho": list(self.varrho),
                "sensing": list(self.sensing), "encoder_cpr": self.encoder_cpr,
                "duration": self.duration, "fmu": self.fmu or "bundled",
                "fmi_version": self.fmi_version, "bands": list(self.bands),
                **({"backend": self.backend} if self.backend != "python" else {})}

    def band_factors(self):
        """The band factors evaluated: the grid's, with 1 (the main verdicts) first if absent."""
        return self.bands if 1.0 in self.bands else (1.0,) + tuple(self.bands)


def _seq(name, v):
    if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
        v = (v,)
    v = tuple(v)
    if not v:
        raise UserError(f"{name} is empty; allowed: one or more values")
    return v


def _number(name, v, lo, hi, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or v < lo or v > hi or (lo_open and v == lo):
        raise UserError(f"{name} {v!r} is out of range; allowed: {'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return float(v)


def _unique(xs):
    out = []
    for x in xs:
        if x not in out:
            out.append(x)
    return out


# =============================================================================================
# jobs: one run of one experiment with one controller

def grid_scenario(experiment, controllers, period, varrho, sensing, grid):
    """The validated Scenario of `experiment` at one grid point for `controllers`.

    Parameters
    ----------
    experiment : str
        offset, load or disturbance.
    controllers : list of str
        The controllers it lists; only CSMDC / AFNTSMDC get `varrho` (and their period) as gains.
    period : float
        Controller period = communication step, s.
    varrho : float or None
        Boundary-layer thickness (None only when no layer controller is listed).
    sensing : str
        "exact" or "encoder" (``grid.encoder_cpr`` counts per revolution).
    grid : ClaimsGrid

    Returns
    -------
    Scenario
    """
    sc = builtin(experiment)
    sc.step = period
    if grid.duration is not None:
        sc.duration = grid.duration
    sc.controllers = list(controllers)
    # the period is written into the gains so that scenarios.sampled_layer_gains sees it too
    sc.gains = {c: {"period": period, "varrho": [varrho, varrho]}
                for c in controllers if c in LAYER_CONTROLLERS}
    if sensing == "encoder":
        sc.sensor.encoder_cpr = grid.encoder_cpr
    if grid.fmu:
        sc.fmu_path = grid.fmu
    return sc.validate()


def fmu_identity(grid):
    """The plant FMU's content (``plant.fmu_digest``): a rebuilt plant or another file at the
    same path never reuses the records of the old one."""
    return fmu_digest(grid.fmu or None)


def band_key(f):
    """A band factor as the records' and files' key: "0.5", "1", "2"."""
    return f"{f:g}"


def _job_key(sc, controller, grid, fmu_id=None):
    # the record holds the settling times for these factors: another set is another record
    doc = {"record_schema": _RECORD_SCHEMA, "scenario": scenario_to_dict(sc),
           "bands": [band_key(f) for f in sorted(grid.band_factors())],
           "controller": controller, "fmu": grid.fmu or "bundled", "fmi_version": grid.fmi_version,
           "fmu_content": fmu_id if fmu_id is not None else fmu_identity(grid)}
    if grid.backend != "python":      # python keys as before: existing records stay valid
        doc["backend"] = grid.backend
    text = json.dumps(json_safe(doc), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def grid_jobs(grid):
    """The runs of the grid, each once: [{key, experiment, controller, period, varrho (None for
    CKC and RSMKC), sensing, scenario, fmu, fmi_version}], the longest (shortest period) first
    so that workers finish together."""
    jobs, fmu_id = [], fmu_identity(grid)
    for s in grid.sensing:
        for p in sorted(grid.periods):
            for e in PAPER_EXPERIMENTS:
                for c in PAPER_CONTROLLERS:
                    for v in (grid.varrho if c in LAYER_CONTROLLERS else (None,)):
                        sc = grid_scenario(e, [c], p, v, s, grid)
                        jobs.append({"key": _job_key(sc, c, grid, fmu_id), "experiment": e, "controller": c,
                                     "period": p, "varrho": v, "sensing": s, "scenario": sc,
                                     "fmu": grid.fmu, "fmi_version": grid.fmi_version,
                                     "backend": grid.backend,
                                     "bands": tuple(grid.band_factors())})
    return jobs


def _job_of(jobs, period, varrho, sensing, experiment, controller):
    v = varrho if controller in LAYER_CONTROLLERS else None
    for j in jobs:
        if (j["period"], j["varrho"], j["sensing"], j["experiment"], j["controller"]) == \
                (period, v, sensing, experiment, controller):
            return j
    raise KeyError((period, varrho, sensing, experiment, controller))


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
        master = sweep_exec._master(fmu)      # a failure here is an EnvironmentFailure
        cpu0 = time.process_time()
        res = runner.run_one(master, sc, c, job.get("backend", "python"))
        cpu = time.process_time() - cpu0       # CPU time: the work, whatever the machine's load
        runner.count_run()
    metrics, extra = build_metrics([sc], {sc.name: {c: res}})
    ext = extra["experiments"][sc.name]["controllers"][c]
    rec = {k: job[k] for k in ("key", "experiment", "controller", "period", "varrho", "sensing")}
    rec.update({"schema": _RECORD_SCHEMA, "status": res.status, "fail_time": res.fail_time,
                "fail_reason": res.fail_reason,
                "metrics": metrics["experiments"][sc.name]["controllers"][c],
                "wall_time_s": ext["wall_time_s"], "cpu_time_s": round(cpu, 5),
                "n_steps": ext["n_steps"]})
    wr = metrics["experiments"][sc.name].get("window_reading")
    if wr is not None:
        rec["window_reading"] = wr["controllers"][c]
    win, by_band = sc.metrics_window(), {}
    if res.ok and win is not None:
        for f in job.get("bands", (1.0,)):
            tm = tracking_metrics(res.t, res.errors, win, {b: f * x for b, x in sc.bands().items()},
                                  sc.settling_reference())
            by_band[band_key(f)] = {k: v["settling_time"] for k, v in tm.items()}
    rec["settling_by_band"] = by_band
    return json_safe(rec)


# =============================================================================================
# execution: the one adapter to the sweep's machinery, and the record store

def _claims_task(job):
    """The dask task (module level, so workers import it)."""
    return run_job(job)


def _guarded(job):
    try:
        rec = run_job(job)
        rec["provenance"] = digest(identity(job["fmu"]))
        return rec
    except Exception as exc:  # noqa: BLE001 - not a result: reported as lost, retried on --resume
        return {"lost": " ".join(f"{type(exc).__name__}: {exc}".split())[:500]}


def _dask_results(client, todo, limit):
    from dask.distributed import as_completed
    fmu = todo[0]["fmu"] if todo else None
    mine = identity(fmu)            # every worker must run this code and plant (issue 21)
    check_workers(client, fmu, mine, limit, "claims")
    futs = {client.submit(checked_call, fmu, mine, _claims_task, j, key=f"nwmr-claims-{j['key']}",
                          pure=False, retries=1): j
            for j in todo}
    try:
        for fut in completed(client, as_completed(list(futs)), limit, "claims"):
            job = futs[fut]
            try:
                rec = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker: not a result
                rec = {"lost": " ".join(f"{type(exc).__name__}: {exc}".split())[:500]}
            if "lost" not in rec:
                check_result("claims", rec, mine)   # a refused worker stops the map here
            fut.release()
            yield job, rec
    finally:                          # an exception on its way out: no more work for the workers
        cancel_quietly(client, list(futs))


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
        For a tls:// scheduler (``sweep.security.scheduler_security``).

    Returns
    -------
    (records, lost, info) : ({key: record} of every job recorded, [(key, error)] of the jobs
    lost to an exception or a worker failure, {"runs", "failed_runs", "elapsed_s", "executor"})
    """
    out = Path(outdir)
    wanted = {j["key"] for j in jobs}
    store = _Store(out / STORE_NAME)
    if store.path.exists() and not resume:
        raise UserError(f"'{store.path}' already exists; pass --resume to continue that "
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
            sweep_exec._check_fmu(fmu)
            if scheduler == "sequential" or (scheduler is None and workers == 0):
                results, desc = ((j, _guarded(j)) for j in todo), "sequential (this process)"
            else:
                k = min(workers or (os.cpu_count() or 1), len(todo)) if scheduler is None else None
                driver = sweep_exec._Dask(None, workers=k, scheduler=scheduler,
                                          connect_timeout=connect_timeout
                                          or sweep_exec.DEFAULT_CONNECT_TIMEOUT,
                                          security=security)
                results, desc = _dask_results(driver.client, todo, driver.timeout), driver.description
            # the bar only once the executor is up: a scheduler that does not answer
            # gets its one line, not a bar and a line
            bar = sweep_exec.Progress(len(jobs), done_before, enabled=progress, label="claims",
                                      unit="runs")
            bar.t0 = t0 = time.perf_counter()
            if progress:
                print(f"claims: {len(todo)} of {len(jobs)} runs to do on {desc}", file=sys.stderr)
            for job, rec in results:
                raise_if_interrupted()     # one a __del__ swallowed (core.signals)
                if "lost" in rec:
                    lost.append((job["key"], rec["lost"]))
                    bar.update(0, 0)
                    continue
                store.append(rec)
                # as a resume reads it back (sorted keys): the files then do not depend on
                # which records were run in this call and which were loaded
                have[job["key"]] = json.loads(json.dumps(rec, sort_keys=True))
                runs += 1
                failed += rec["status"] != "ok"
                bar.update(1, rec["status"] != "ok")
    finally:
        if driver is not None:
            results.close()               # its futures cancelled before the workers go
        store.close()
        if driver is not None:
            driver.close()
        if bar is not None:
            bar.close()
    info = {"runs": runs, "failed_runs": failed, "elapsed_s": round(time.perf_counter() - t0, 3),
            "executor": desc, "lost": len(lost), "jobs": len(jobs), "provenance": tag}
    return {k: r for k, r in have.items() if k in wanted}, lost, info


# =============================================================================================
# evaluation

def _claim_specs():
    """[(id, text, (experiments, component, key), SI unit)] of the paper's claims."""
    out = []
    for i, text in enumerate(load_paper_tables()["claims"], 1):
        spec = CLAIM_SPECS.get(text)
        unit = None if spec is None else ("s" if spec[2] == "settling_time" else
                                          "rad" if spec[1] == "phi_e" else "m")
        out.append((i, text, spec, unit))
    return out


def _comparable(grid):
    """The experiments run with the paper's horizon and metrics window (the claims' premise)."""
    out = set()
    for e in PAPER_EXPERIMENTS:
        ref = builtin(e)
        sc = grid_scenario(e, ["CKC"], ref.step, None, "exact", grid)
        if sc.duration == ref.duration and sc.metrics_window() == ref.metrics_window():
            out.add(e)
    return out


def _layer_gains(period, varrho, grid):
    sc = grid_scenario("offset", list(LAYER_CONTROLLERS), period, varrho, "exact", grid)
    return {c: list(g) for c, g in sampled_layer_gains(sc).items()}


def _resolution(period, sensing, grid):
    """The comparisons' resolution at a grid point (``sim.evaluate.scenario_resolution``)."""
    return scenario_resolution(grid_scenario("offset", ["CKC"], period, None, sensing, grid))


def _with_band(block, by_band, f):
    """A metrics block with the settling times of band factor f (factor 1: the block's own)."""
    if block is None or f == 1.0:
        return block
    st = by_band.get(band_key(f)) or {}
    return {k: {**v, "settling_time": st.get(k)} for k, v in block.items()}


def evaluate_grid(grid, jobs, records):
    """Per grid point its runs' metrics and the paper's claims on them.

    Parameters
    ----------
    grid : ClaimsGrid
    jobs : list of dict (``grid_jobs(grid)``)
    records : {key: record} (``_execute``)

    Returns
    -------
    list of dict
        [{period, varrho, sensing, g, resolution, complete, experiments, window_reading,
        settling_by_band, dominance, status, claims, variants}] where experiments is metrics.json's
        {experiment: {"controllers": {controller: block}}}, window_reading the all-window
        blocks {experiment: {controller: block}} where they differ, claims is
        ``report.evaluate_claims``'s list extended with id and unit under the paper's reading
        at band factor 1, and variants {(reading, band factor): claims} every reading and
        band factor (``grid.band_factors``); dominance ``report.dominance`` per experiment
        (the paper's reading, band factor 1).
    """
    paper = load_paper_tables()
    comparable = _comparable(grid)
    specs = _claim_specs()
    points = []
    for p, v, s in grid.points():
        exps, wread, sbb, status, failed, missing = {}, {}, {}, {}, {}, 0
        for e in PAPER_EXPERIMENTS:
            exps[e] = {"controllers": {}}
            for c in PAPER_CONTROLLERS:
                rec = records.get(_job_of(jobs, p, v, s, e, c)["key"])
                if rec is None:
                    missing += 1
                    continue
                exps[e]["controllers"][c] = rec["metrics"]
                if "window_reading" in rec:
                    wread.setdefault(e, {})[c] = rec["window_reading"]
                sbb.setdefault(e, {})[c] = rec.get("settling_by_band", {})
                status.setdefault(e, {})[c] = {k: rec[k] for k in ("status", "fail_time", "fail_reason")}
                if rec["status"] != "ok":
                    failed.setdefault(e, set()).add(c)
        res = _resolution(p, s, grid)
        variants = {}
        for f in grid.band_factors():
            doc = {"experiments": {}}
            for e, x in exps.items():
                ctrls = x["controllers"]
                doc["experiments"][e] = {"controllers": {
                    c: _with_band(b, sbb.get(e, {}).get(c, {}), f) for c, b in ctrls.items()}}
                if e in wread:
                    doc["experiments"][e]["window_reading"] = {"controllers": {
                        c: _with_band(wread[e].get(c, b), sbb.get(e, {}).get(c, {}), f)
                        for c, b in ctrls.items()}}
            for r in READINGS:
                claims = evaluate_claims(doc, paper, comparable, failed, reading=r, resolution=res)
                for (i, _, _, unit), cl in zip(specs, claims):
                    cl.update({"id": i, "unit": unit})
                    if missing:
                        cl.update({"sim_holds": None, "sim_verdict": None, "sim_margin": None,
                                   "sim_detail": f"incomplete: {missing} runs missing (run again "
                                                 "with --resume)"})
                variants[(r, f)] = claims
        dom = {e: dominance(x["controllers"], res) for e, x in exps.items()
               if set(x["controllers"]) == set(PAPER_CONTROLLERS)}
        points.append({"period": p, "varrho": v, "sensing": s, "g": _layer_gains(p, v, grid),
                       "resolution": res, "dominance": dom, "complete": not missing, "experiments": exps,
                       "window_reading": wread, "settling_by_band": sbb, "status": status,
                       "claims": variants[("paper", 1.0)], "variants": variants})
    return points


def _variant_list(pt, margin=lambda m: m):
    return [{"reading": r, "band_factor": f,
             "claims": [{"id": cl["id"], "holds": cl["sim_holds"], "verdict": cl["sim_verdict"],
                         "margin": margin(cl["sim_margin"])} for cl in claims]}
            for (r, f), claims in pt.get("variants", {}).items()]


def claims_document(points, grid=None):
    """claims.json (schema of design.md) from ``evaluate_grid``'s points; margins that are
    not finite (one side never settles or failed) are null there, their sign is in
    claims_metrics.json.

    Beyond design.md's fields: per claim its verdict ("holds", "tie", "does not hold"), the
    resolution of its comparisons (SI, the metric's unit) and its source in the paper; per
    point "variants", the claims under every reading and band factor (holds and margin at
    "paper", factor 1 are the point's claims); at the top the readings, the band factors and
    the resolution's definition."""
    doc = {"schema": 1, "points": [
        {"period": pt["period"], "varrho": pt["varrho"], "sensing": pt["sensing"], "g": pt["g"],
         "claims": [{"id": cl["id"], "text": cl["claim"], "holds": cl["sim_holds"],
                     "margin": cl["sim_margin"], "verdict": cl.get("sim_verdict"),
                     "resolution": cl.get("resolution"), "source": cl.get("source")}
                    for cl in pt["claims"]],
         "variants": _variant_list(pt)}
        for pt in points]}
    if grid is not None:
        doc.update({"readings": dict(READING_TEXT), "default_reading": "paper",
                    "band_factors": list(grid.band_factors()),
                    "resolution": RESOLUTION_DEFINITION})
    return json_safe(doc)


def _signed(x):
    """A margin for JSON keeping its sign when it is not finite."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return None if x is None else "nan"
    if math.isinf(x):
        return "+inf" if x > 0 else "-inf"
    return x


def metrics_document(grid, points):
    """claims_metrics.json: the grid, every point's metrics, run status and claim details."""
    doc = {"schema": 1, "grid": grid.identity(), "paper_point": list(PAPER_POINT),
           "margin": "best other controller's value minus AFNTSMDC's, in the metric's SI unit, the "
                     "smallest over the claim's experiments: > 0 exactly where the claim holds; "
                     "+inf / -inf: only AFNTSMDC / only the others reach a finite value "
                     "(settling), nan: neither",
           "settling": settling_block(builtin("offset").bands(),
                                      {e: builtin(e).settling_reference()
                                       for e in ("offset", "load", "disturbance")}),
           "points": []}
    for pt in points:
        doc["points"].append({
            "period": pt["period"], "varrho": pt["varrho"], "sensing": pt["sensing"], "g": pt["g"],
            "complete": pt["complete"], "status": pt["status"], "experiments": pt["experiments"],
            "window_reading": pt.get("window_reading", {}),
            "settling_by_band": pt.get("settling_by_band", {}), "resolution": pt.get("resolution"),
            "dominance": {e: {**d, "metrics": {k: {**m, "value": _signed(m["value"]),
                                                      "lead": _signed(m["lead"])}
                                                  for k, m in d["metrics"].items()}}
                          for e, d in pt.get("dominance", {}).items()},
            "claims": [{"id": cl["id"], "holds": cl["sim_holds"], "margin": _signed(cl["sim_margin"]),
                        "verdict": cl.get("sim_verdict"), "unit": cl["unit"],
                        "detail": cl["sim_detail"]} for cl in pt["claims"]],
            "variants": _variant_list(pt, _signed)})
    return json_safe(doc)


# =============================================================================================
# driver and CLI

@dataclass
class ClaimsOutcome:
    outdir: Path
    files: list
    document: dict               # claims.json
    points: list                 # evaluate_grid's
    lost: list
    info: dict = field(default_factory=dict)


def run_claims(grid, outdir, workers=None, scheduler=None, resume=False, progress=True,
               stop_after=None, figures=True, connect_timeout=None, tls=None):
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
        prepare([j["scenario"] for j in jobs], grid.fmi_version)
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
    return ClaimsOutcome(Path(outdir), files, doc, points, lost, info)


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
        The Python controllers (default) or native: each run in one C call through the
        closed-loop FMU (the same results).
    bands : sequence of float or None
        Factors of the settling bands, each in (0, 100] (None: 0.5 1 2).

    Returns
    -------
    ClaimsOutcome
        ``lost`` lists the runs lost (an incomplete map). Bad input raises UserError.
    """
    if workers is not None and not 0 <= workers <= 256:
        raise UserError(f"--workers = {workers!r} is out of range; allowed: an integer in [0, 256] "
                        "(0: in this process)")
    if connect_timeout is not None and not 0 < connect_timeout <= 3600:
        raise UserError(f"--connect-timeout = {connect_timeout!r} is out of range; allowed: (0, 3600] s")
    grid = ClaimsGrid(periods=tuple(periods or DEFAULT_PERIODS),
                      varrho=tuple(varrho or DEFAULT_VARRHO),
                      sensing=tuple(sensing or SENSING),
                      backend=backend or "python",
                      bands=tuple(bands or DEFAULT_BAND_FACTORS))
    with sigterm_as_interrupt():    # SIGTERM like Ctrl-C: workers shut down, one line, exit 130
        return run_claims(grid, output, workers=workers, scheduler=scheduler,
                          resume=bool(resume), connect_timeout=connect_timeout, tls=tls)
