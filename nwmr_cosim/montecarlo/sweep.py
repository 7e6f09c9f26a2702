"""Monte Carlo robustness studies on dask: `nwmr-cosim sweep CONFIG.toml -o DIR`.

    cfg = load_config("examples/sweep.toml", samples=50)
    outcome = run_sweep(cfg, "out/sweep", workers=2)            # local cluster of 2 processes
    outcome = run_sweep(cfg, "out/sweep", scheduler="tcp://host:8786")   # existing cluster
    outcome = run_sweep(cfg, "out/sweep", scheduler="sequential")        # in this process

The work is split by job (this module keeps the public names and the CLI):
- `montecarlo.config`: the config file, its validation and the samples' draws;
- `montecarlo.execute`: running the samples (sequential, LocalCluster, a dask scheduler);
- `montecarlo.result_store`: results.csv, the config identity sweep_config.json, the directory lock;
- `montecarlo.summary`: summary.json, summary.md and the figures;
- `sim.runner`: one run of a scenario and the per-process Master (shared with paper and run).
"""

from __future__ import annotations

import sys

from ..core import args
from ..core.signals import sigterm_as_interrupt
from ..laws.metrics import METRIC_UNITS, METRICS
from ..sim.scoring import run_metrics
from .cluster import study_options
from .config import (
    SweepConfig,
    config_from_dict,
    draw_sample,
    load_config,
    sample_scenario,
)
from .execute import DEFAULT_CONNECT_TIMEOUT, SweepOutcome, run_sweep
from .result_store import read_results, results_header
from .summary import summarize, write_summary
from .tasks import run_sample

__all__ = ["SweepConfig", "load_config", "config_from_dict", "draw_sample", "sample_scenario",
           "run_metrics", "run_sample", "run_sweep", "SweepOutcome", "read_results", "summarize",
           "write_summary", "sweep", "METRICS", "METRIC_UNITS", "results_header"]


def sweep(config, output="out/sweep", samples=None, workers=None, scheduler=None, resume=False,
          connect_timeout=None, backend=None, tls=None):
    """A Monte Carlo sweep from a config file, into `output` (results.csv, summary.json, ...).

    Parameters
    ----------
    config : str or Path
        Sweep TOML file (examples/sweep.toml).
    output : str or Path
        Output directory.
    samples : int or None
        Override the config's number of samples N (>= 1).
    workers : int or None
        Local worker processes in [0, 256] (None: cores; 0: this process).
    scheduler : str or None
        Address of an existing dask scheduler (tcp://HOST:PORT).
    resume : bool
        Skip the samples results.csv already holds.
    connect_timeout : float or None
        Seconds to connect to the scheduler and for its first worker, in (0, 3600] (None: 15).
    backend : {"python", "native"} or None
        Overrides the config's controller backend. Neither given: the sweep's own on
        ``resume``, else native where a C compiler is on PATH (python with one line otherwise).
    tls : dict or None
        {"ca_file", "cert", "key"}: paths for a tls:// scheduler (None entries: dask's config).

    Returns
    -------
    SweepOutcome
        Files written, the summary, the runs lost, ``config`` (the SweepConfig), the rows of
        results.csv (``to_pandas()``: one row per (sample, controller) run) and ``plot()``.
        Bad input raises UserError; a machine failure EnvironmentFailure.

    Raises
    ------
    UserError
        The config file or a bad argument, one line naming it; a script without
        ``if __name__ == "__main__":`` that would start local workers.
    EnvironmentFailure
        The machine failed (a worker or scheduler lost, a worker with other code).

    Examples
    --------
    ``nc.sweep("examples/sweep.toml", "out/sweep", workers=2)`` runs the samples on a local dask
    cluster; the config is read before anything starts:

    >>> nc.sweep("missing.toml")
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: sweep config 'missing.toml' does not exist
    """
    args.path("config", config, "a sweep TOML file")
    args.path("output", output, "a directory")
    workers, scheduler, connect_timeout, tls, resume = study_options(
        workers, scheduler, connect_timeout, tls, resume)       # the same rules as claims_map
    cfg = load_config(config, samples=samples, backend=backend)
    timeout = DEFAULT_CONNECT_TIMEOUT if connect_timeout is None else connect_timeout
    if scheduler and workers:
        print("sweep: --workers is ignored with --scheduler (the cluster's workers are used)",
              file=sys.stderr)
    with sigterm_as_interrupt():
        outcome = run_sweep(cfg, output, workers=workers, scheduler=scheduler,
                            resume=bool(resume), connect_timeout=timeout, tls=tls)
    return outcome
