"""Monte Carlo robustness studies on dask: `nwmr-cosim sweep CONFIG.toml -o DIR`.

    cfg = load_config("examples/sweep.toml", samples=50)
    outcome = run_sweep(cfg, "out/sweep", workers=2)            # local cluster of 2 processes
    outcome = run_sweep(cfg, "out/sweep", scheduler="tcp://host:8786")   # existing cluster
    outcome = run_sweep(cfg, "out/sweep", scheduler="sequential")        # in this process

The work is split by job (this module keeps the public names and the CLI):
- `sweep_config`: the config file, its validation and the samples' draws;
- `sweep_exec`: running the samples (sequential, LocalCluster, a dask scheduler);
- `result_store`: results.csv, the config identity sweep_config.json, the directory lock;
- `sweep_summary`: summary.json, summary.md and the figures;
- `runner`: one run of a scenario and the per-process Master (shared with paper and run).
"""

from __future__ import annotations

import sys

from .errors import UserError
from .result_store import read_results, results_header
from .runner import METRIC_UNITS, METRICS, run_metrics
from .sweep_config import SweepConfig, config_from_dict, draw_sample, load_config, sample_scenario
from .sweep_exec import DEFAULT_CONNECT_TIMEOUT, SweepOutcome, run_sample, run_sweep
from .sweep_summary import summarize, write_summary

__all__ = ["SweepConfig", "load_config", "config_from_dict", "draw_sample", "sample_scenario",
           "run_metrics", "run_sample", "run_sweep", "SweepOutcome", "read_results", "summarize",
           "write_summary", "cli_sweep", "METRICS", "METRIC_UNITS", "results_header"]


def cli_sweep(args):
    """`nwmr-cosim sweep CONFIG.toml -o DIR [--samples N] [--workers K] [--scheduler ADDR]
    [--resume] [--connect-timeout S]`.

    Returns
    -------
    int
        0: every sample recorded; 1: samples lost to worker crashes or an environment failure
        (raised as EnvironmentFailure, printed by the CLI); 2: bad input (UserError).
    """
    from .signals import sigterm_as_interrupt
    samples = getattr(args, "samples", None)
    if samples is not None and samples < 1:
        raise UserError(f"--samples = {samples!r} is out of range; allowed: >= 1")
    cfg = load_config(args.config, samples=samples, backend=getattr(args, "backend", None))
    workers = getattr(args, "workers", None)
    scheduler = getattr(args, "scheduler", None)
    timeout = getattr(args, "connect_timeout", None)
    timeout = DEFAULT_CONNECT_TIMEOUT if timeout is None else timeout
    if not (timeout > 0 and timeout <= 3600):
        raise UserError(f"--connect-timeout = {timeout!r} is out of range; allowed: (0, 3600] s")
    if workers is not None and not 0 <= workers <= 256:      # the same rule as claims
        raise UserError(f"--workers = {workers!r} is out of range; allowed: an integer in [0, 256] "
                        "(0: in this process)")
    if scheduler and workers:
        print("sweep: --workers is ignored with --scheduler (the cluster's workers are used)",
              file=sys.stderr)
    with sigterm_as_interrupt():
        outcome = run_sweep(cfg, args.output, workers=workers, scheduler=scheduler,
                            resume=bool(getattr(args, "resume", False)), connect_timeout=timeout,
                            tls={k: getattr(args, f"tls_{k}", None) for k in ("ca_file", "cert", "key")})
    s = outcome.summary
    print(f"{'controller':<10s} {'runs':>5s} {'failed':>6s} {'y_e_rms median/p95/worst [cm]':>32s}")
    for c in cfg.controllers:
        b = s["per_controller"][c]
        st = b["metrics"]["y_e_rms"]
        cells = "/".join("-" if st[k] is None else f"{100 * st[k]:.3f}" for k in ("median", "p95", "worst"))
        print(f"{c:<10s} {b['runs']:>5d} {b['failed']:>6d} {cells:>32s}")
    print(f"{outcome.runs_this_call} runs in {outcome.elapsed_s:.1f} s; "
          f"{len(outcome.files)} files in {outcome.outdir}")
    if outcome.lost_samples:
        print(f"sweep: {len(outcome.lost_samples)} samples lost to worker errors (first: "
              f"{outcome.lost_samples[0][1]}); run again with --resume to retry them", file=sys.stderr)
        return 1
    return 0
