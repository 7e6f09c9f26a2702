"""Sweep throughput (co-simulation runs per second): a plain sequential loop in one process
against `run_sweep` on dask with 1 and 2 worker processes, all in one run.

    python bench/bench_sweep.py [--samples 40] [--duration 20] [--repeat 2]

Targets (printed, not asserted): 2 workers >= 1.8x one worker; one worker within 1.2x of the
sequential loop (i.e. sequential / one worker <= 1.2).

What is timed:
- sequential loop: one Master in this process; per sample the drawn scenario, then per
  controller runner.run_one + the metrics (the same work as a sweep task, no CSV, no dask).
- sweep K workers (warm): a LocalCluster of K processes is started and warmed up with a few
  samples (imports, FMU load), then `run_sweep(..., scheduler=ADDRESS)` is timed from the first
  submission to the last row written (results.csv streaming included; summary excluded).
- sweep K workers (cold): `run_sweep(..., workers=K)` wall time including the cluster start-up
  and the workers' imports, for reference.
Best of --repeat for each. The machine's other load shows up as noise; numbers are per run.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nwmr_cosim.sim.scoring import run_metrics  # noqa: E402
from nwmr_cosim.sim.runner import open_master, run_one  # noqa: E402
from nwmr_cosim.montecarlo.sweep import load_config, run_sweep, sample_scenario  # noqa: E402


def sequential_loop(cfg):
    runs = 0
    with open_master(cfg.fmu, fmi_version=cfg.fmi_version) as m:
        t0 = time.perf_counter()
        for i in range(cfg.samples):
            sc = sample_scenario(cfg, i)
            for c in cfg.controllers:
                res = run_one(m, sc, c)
                if res.ok:
                    run_metrics(sc, c, res)
                runs += 1
        dt = time.perf_counter() - t0
    return runs, dt


def sweep_warm(cfg, k, tmp):
    from dask.distributed import LocalCluster
    with LocalCluster(n_workers=k, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster:
        warm = type(cfg)(**{**cfg.__dict__, "samples": 2 * k})
        run_sweep(warm, Path(tmp) / f"warm{k}", scheduler=cluster.scheduler_address,
                  progress=False, summary=False)
        out = run_sweep(cfg, Path(tmp) / f"sweep{k}", scheduler=cluster.scheduler_address,
                        progress=False, summary=False)
    return out.runs_this_call, out.elapsed_s


def sweep_cold(cfg, k, tmp):
    t0 = time.perf_counter()
    out = run_sweep(cfg, Path(tmp) / f"cold{k}", workers=k, progress=False, summary=False)
    return out.runs_this_call, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "examples" / "sweep.toml"))
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--duration", type=float, default=None, help="override the scenario length (s)")
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args(argv)
    cfg = load_config(a.config, samples=a.samples)
    if a.duration is not None:
        cfg.base["duration"] = a.duration
        cfg.base.setdefault("metrics", {})["window"] = [0.0, a.duration]
    n_runs = cfg.samples * len(cfg.controllers)
    sc0 = sample_scenario(cfg, 0)
    print(f"config {a.config}: {cfg.samples} samples x {len(cfg.controllers)} controllers = "
          f"{n_runs} runs of {sc0.duration:g} s ({sc0.n_steps} steps); cores: {os.cpu_count()}; "
          f"load average before: {os.getloadavg()[0]:.2f}")
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeat):
            for name, fn in (("sequential loop", lambda: sequential_loop(cfg)),
                             ("sweep 1 worker (warm)", lambda: sweep_warm(cfg, 1, Path(tmp) / f"r{r}")),
                             ("sweep 2 workers (warm)", lambda: sweep_warm(cfg, 2, Path(tmp) / f"r{r}")),
                             ("sweep 1 worker (cold)", lambda: sweep_cold(cfg, 1, Path(tmp) / f"r{r}")),
                             ("sweep 2 workers (cold)", lambda: sweep_cold(cfg, 2, Path(tmp) / f"r{r}"))):
                runs, dt = fn()
                assert runs == n_runs, (name, runs)
                rate = runs / dt
                res[name] = max(res.get(name, 0.0), rate)
                print(f"  repeat {r + 1}: {name:<24s} {runs} runs in {dt:6.2f} s = {rate:7.2f} runs/s",
                      flush=True)
    print("\nbest of", a.repeat)
    for name, rate in res.items():
        print(f"  {name:<24s} {rate:7.2f} runs/s")
    seq, w1, w2 = res["sequential loop"], res["sweep 1 worker (warm)"], res["sweep 2 workers (warm)"]
    print(f"\n2 workers / 1 worker     = {w2 / w1:5.2f}   (target >= 1.8)")
    print(f"sequential / 1 worker    = {seq / w1:5.2f}   (target <= 1.2)")
    print(f"2 workers / sequential   = {w2 / seq:5.2f}")
    print(f"cold: 2 workers / 1 worker = {res['sweep 2 workers (cold)'] / res['sweep 1 worker (cold)']:5.2f}, "
          f"sequential / 1 worker = {seq / res['sweep 1 worker (cold)']:5.2f}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
