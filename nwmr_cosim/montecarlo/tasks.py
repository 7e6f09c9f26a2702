"""One task of a sweep: what a worker (or this process) runs for a batch of samples.

``run_batch`` takes a batch of (sample, controllers already recorded); each sample's
scenario is drawn (``_drawn``), the native whole runs of the batch go several to a C call
(``_batched``), and ``run_sample`` runs the rest and turns each run into a results row. A
failure of the sample is a row ("failed" with its reason); a failure of the machine (the
FMU cannot be loaded or built, an import fails) is an ``EnvironmentFailure``, never a row.
``warm_worker`` is a local worker's start (imports, the plant opened, its identity).

The executors that send these tasks, and the store they feed, are ``execute``'s.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

from ..core.errors import EnvironmentFailure, NativeBuildError, UserError
from ..laws.metrics import METRICS
from ..sim import runner
from ..sim.scoring import run_metrics
from ..sim.whole_run import adopt, batchable, built_paths, run_native_batch
from .cluster import short_line
from .config import draw_sample, sample_scenario
from .provenance import identity
from .result_store import csv_line, row_values

__all__ = ["plant_master", "run_sample", "run_batch", "warm_worker", "warm_for"]


def plant_master(cfg):
    """This process's Master for cfg's FMU; a failure to get it is an environment failure."""
    try:
        return runner.master_for(cfg.fmu, cfg.fmi_version, cfg.fmu_names or None)
    except Exception as exc:  # noqa: BLE001 - whatever stops this machine from loading the FMU
        raise runner.environment_failure(exc) from None


def run_sample(cfg, i, skip=(), drawn=None, batched=None):
    """Run every controller of cfg on sample i in this process (with the cached Master).

    Parameters
    ----------
    cfg : SweepConfig
    i : int
        Sample index.
    skip : iterable of str
        Controllers already recorded for this sample.
    drawn : tuple or None
        (draws, scenario or None, why) of ``_drawn`` when the caller has them.
    batched : dict or None
        {controller: (metrics, wall_time)} of the runs the caller ran ok in a batch
        (``run_batch``); the others run here.

    Returns
    -------
    dict
        {"sample", "values" (SI), "rows": [{controller, status, fail_time [s], reason,
        wall_time [s], metrics...}], "pid", "loads"}.

    Raises
    ------
    EnvironmentFailure
        The FMU cannot be loaded here, or an import fails: not a result of the sample.
    """
    draws, sc, why = drawn or _drawn(cfg, i)
    rows = []
    todo = [c for c in cfg.controllers if c not in skip]
    backend = getattr(cfg, "backend", "python")
    for c in todo:
        row = {"controller": c, "status": "failed", "fail_time": None, "reason": "", "wall_time": None}
        row.update({m: None for m in METRICS})
        if sc is None:
            row["reason"] = short_line(why)
            rows.append(row)
            continue
        if batched and c in batched:
            runner.count_run()
            row.update(batched[c][0])
            row["status"], row["wall_time"] = "ok", batched[c][1]
            rows.append(row)
            continue
        t0 = time.perf_counter()
        with runner.MASTER_LOCK:
            master = plant_master(cfg)
            try:
                status, fail_time, reason, _, metrics = runner.run_one_row(master, sc, c, backend)
                runner.count_run()
                if status == "ok":
                    row.update(metrics)
                    row["status"] = "ok"
                else:
                    row["fail_time"] = fail_time
                    row["reason"] = short_line(reason or "failed")
            except NativeBuildError as exc:    # this machine cannot build the controller FMU
                raise runner.environment_failure(exc, f"building a controller FMU for sample {i}") \
                    from None
            except UserError as exc:
                row["reason"] = short_line(f"invalid run: {exc}")
            except (ImportError, MemoryError, OSError) as exc:   # the machine's, not the sample's
                raise runner.environment_failure(exc, f"running sample {i}") from None
            except Exception as exc:  # noqa: BLE001 - any error of one run is a result, not a crash
                row["reason"] = short_line(f"{type(exc).__name__}: {exc}")
        row["wall_time"] = time.perf_counter() - t0
        rows.append(row)
    st = runner.process_stats()
    return {"sample": int(i), "values": draws, "rows": rows, "pid": st["pid"], "loads": st["loads"]}


def warm_worker(fmu, fmi_version, fmu_names, built, *tasks):
    """A local worker's start (``DaskDriver``'s `warm`): the task functions `tasks` arrived, so
    their modules are imported; this machine's whole-run FMU paths are taken
    (``whole_run.adopt``: no controller traced again); the plant FMU is opened. A failure is
    left to the first task, which reports it as an environment failure.

    Parameters
    ----------
    fmu, fmi_version, fmu_names
        The plant (``plant_master``'s).
    built : dict
        ``whole_run.built_paths()`` of the main process.
    *tasks : callable
        The functions the tasks will call.

    Returns
    -------
    dict
        This worker's ``provenance.identity(fmu)`` once warm: the answer ``check_workers``
        would ask for, in the same round trip (``DaskDriver.identities``).
    """
    adopt(built)
    try:
        plant_master(SimpleNamespace(fmu=fmu, fmi_version=fmi_version, fmu_names=fmu_names))
    except EnvironmentFailure:
        pass
    return identity(fmu or None)


def warm_for(fmu, fmi_version, fmu_names, runs, *tasks):
    """DaskDriver's `warm` for a study on the plant `fmu` whose tasks call `tasks`; runs:
    (scenario, controller) of each structure of its whole runs (``whole_run.built_paths``)."""
    return (fmu, fmi_version, fmu_names, built_paths(runs, fmi_version), *tasks)


def _drawn(cfg, i):
    """(draws, scenario or None, why it is None) of sample i."""
    draws = draw_sample(cfg, i)
    try:
        return draws, sample_scenario(cfg, i, draws), None
    except UserError as exc:
        return draws, None, f"invalid sample: {exc}"
    except ImportError as exc:
        raise runner.environment_failure(exc, "importing") from None
    except Exception as exc:  # noqa: BLE001 - recorded, never aborts the sweep
        return draws, None, f"invalid sample: {type(exc).__name__}: {exc}"


def _batched(cfg, drawn, items):
    """{sample: {controller: (metrics, wall_time)}} of the items' native whole runs that ran ok
    with several samples in one C call (``whole_run.run_native_batch``, issue 29: the same
    values as the one-run path, bit for bit); {} where the sweep's runs are not of that kind.
    A run that did not end ok, and every run after an exception here, takes the one-run path
    of ``run_sample``, which gives its outcome, its words and the failure's kind."""
    if getattr(cfg, "backend", "python") != "native" or cfg.fmu:
        return {}
    out = {}
    try:
        with runner.MASTER_LOCK:
            if not getattr(plant_master(cfg), "bundled", False):
                return {}
            for c in cfg.controllers:
                runs = [(i, d[1]) for (i, skip), d in zip(items, drawn)
                        if c not in skip and d[1] is not None and batchable(d[1])]
                if len(runs) < 2:
                    continue
                got = run_native_batch([sc for _, sc in runs], c,
                                       lambda _, sc, v, c=c: (run_metrics(sc, c, v), v.wall))
                for (i, _), g in zip(runs, got):
                    if g is not None:
                        out.setdefault(i, {})[c] = g
    except Exception:  # noqa: BLE001 - the one-run path meets it again and says what it is
        return out
    return out


def run_batch(cfg, items, provenance=None):
    """``run_sample`` for each (sample, controllers already recorded) of items, in order: one
    task of a sweep (dask or this process). With the native backend on the bundled plant each
    controller's runs of the batch go several to a C call (``_batched``).

    Parameters
    ----------
    cfg : SweepConfig
    items : list of (int, tuple of str)
    provenance : str or None
        The client's ``digest(identity)`` (a dask task): each result then carries its rows
        as results.csv's lines with it ("lines"), so that the one process that writes them
        does not format them; they are written only if the task's result is accepted under
        that very provenance (``check_result``), so a line never carries another's.

    Returns
    -------
    dict
        {"results": [run_sample's dict, ...]}
    """
    cpu0 = time.process_time()
    drawn = [_drawn(cfg, i) for i, _ in items]
    pre = _batched(cfg, drawn, items)
    out = [run_sample(cfg, i, skip, d, pre.get(i)) for (i, skip), d in zip(items, drawn)]
    # the batch's CPU time, shared out (``batches.run_seconds``: tasks are sized by it)
    cpu = (time.process_time() - cpu0) / max(1, len(out))
    for res in out:
        res["cpu_s"] = cpu
        if provenance is not None:
            res["lines"] = _lines(cfg, res, provenance)
    return {"results": out}


def _lines(cfg, res, provenance):
    """results.csv's lines of a sample's result (``csv_line`` of ``row_values``: the bytes the
    writing process would make of them), or None when one cannot be written (a cell with a
    line break: the writing process then meets the error itself, as without this)."""
    try:
        return [csv_line(row_values(cfg, res["sample"], res["values"], row, provenance))
                for row in res["rows"]]
    except ValueError:
        return None
