"""Issue 29: the doors and the studies against the limit L, side by side in one run.

L is bench/loop_limit.c (a plain C host stepping the native plant and AFNTSMDC FMUs through
their FMI calls, bench_closed_loop.py's (L)) on the 20 s AFNTSMDC offset run, us per step. Every
figure below is a ratio to L measured in the same run, in alternating rounds (L, the next
path, L, ...), best of --repeat; `uptime` before and after.

  door        nc.run("offset", controllers=["AFNTSMDC"], backend="native"): the whole call / N
              (target <= 1.15 L); its one C call alone; run_master with a user's plant FMU (a
              copy of the bundled plant at another path, so the master's loop runs), native
              controller (target <= 1.6 L) and Python controller
  sweep       examples/sweep.toml, --backend native, this process (one core): runs/s against
              1 / (N L) (target >= 90 %); and --backend python. Beside it, in the same rounds,
              the native sweep and claims grid with one run a C call (the studies' batch
              functions switched off: before issue 29's nwmr_closed_loop_batch), in runs/s and
              in runs per s of this thread's CPU time (the ratio that survives a loaded machine)
  claims      a claims grid (periods 0.01 0.005, varrho 0.1, both sensings), this process,
              native: runs/s against 1 / (sum of the runs' steps x L) per run
  workers     (--workers) sweep and claims on a LocalCluster of 1 and of 2 workers, both
              backends: runs/s of 2 over 1 (target >= 1.8 on a quiet 2-core machine), the
              cluster start-up and shut-down (reported apart, paid once per call; the workers'
              warm-up, imports and FMUs, is part of the start-up; the runs/s are of the runs,
              from the first task to the last result on disk), and beside them the ratio with
              the shut-down counted in. The claims grid here is larger than the in-process one
              (native: all four default periods, 96 runs; python: 0.01 0.005 0.002, 72 runs), so
              that one worker has seconds of work: the 48 runs of the in-process grid take
              0.5 s native, where the last tasks' imbalance alone is several per cent. For the
              native backend also the studies as the project ships them (examples/sweep.toml's
              200 samples; the default claims grid, 240 runs): the native 80-sample sweep and
              96-run grid are 1-2 s of work on one worker, shorter than a user's study, and the
              fixed costs of a call's first and last tasks weigh several per cent there.
              Below each comparison, one more run of each with the runs' CPU: this process's
              (scheduler, nannies, client, results loop), the workers' and the tasks. Before
              them, a LocalCluster's shut-down with the workers' teardown skipped
              (montecarlo.cluster.leave_quickly) and without, alternating. Last, the size
              curve: the native sweep's ratio at 40 to 400 samples, and the model's fit to it
              (what a call pays that does not halve, the share of the work beyond half)
  scheduler   (--workers) the per-task cost of dask here: a LocalCluster of one worker runs
              --tasks empty tasks one after another (submit, run, result): s per task; the
              efficiency model of docs/sweep.md from it. And an idle cluster's CPU, dask's
              defaults against the studies' settings (LOCAL_CLUSTER_CONFIG)

    python bench/bench_studies.py [--repeat 11] [--samples 40] [--workers] [--tasks 400] [--door-only]
                                  [--workers-only]

--workers-only prints the --workers lines alone (L measured first, for the task plan).
--door-only prints the door's rows alone (a minute, not ten), with the thread's CPU time per
step beside the wall time (a loaded machine inflates the wall time, less the CPU time). Both
modes print the door's whole call over its own C call in thread CPU time, per round, and the
CPU per run outside the C call: L is a wall time, so on a loaded machine that ratio is the
figure to read (whole / L ~ that ratio x the C call's 0.98 L of a quiet machine).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(1, str(HERE))

import bench_closed_loop as bcl  # noqa: E402

import nwmr_cosim as nc  # noqa: E402
from nwmr_cosim.fmi.plant import bundled_fmu  # noqa: E402
from nwmr_cosim.scenario.scenario import builtin  # noqa: E402
from nwmr_cosim.sim import whole_run  # noqa: E402

CTRL = "AFNTSMDC"
# the claims grids of the 1 against 2 workers comparison (see the docstring)
WORKER_PERIODS = {"native": (0.01, 0.005, 0.002, 0.001), "python": (0.01, 0.005, 0.002)}
SWEEP = HERE.parent / "examples" / "sweep.toml"


def uptime():
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def door(user_fmu, N, cpu=None):
    """{path: us per step} of one round (wall time; cpu: a dict that gets the thread's CPU
    time per step of the same calls)."""
    out = {}
    for label, kw in (("nc.run native (whole call)", {"backend": "native"}),
                      ("nc.run, user's plant FMU, native controller", {"backend": "native", "fmu": str(user_fmu)}),
                      ("nc.run, user's plant FMU, Python controller", {"backend": "python", "fmu": str(user_fmu)})):
        c0, t0 = time.thread_time(), time.perf_counter()
        nc.run("offset", controllers=[CTRL], **kw)
        out[label] = (time.perf_counter() - t0) / N * 1e6
        if cpu is not None:
            cpu.setdefault(label, []).append((time.thread_time() - c0) / N * 1e6)
        if label.endswith("(whole call)"):
            out["  its one C call"] = whole_run.LAST_CALL["s"] / N * 1e6
            if cpu is not None:
                cpu.setdefault("  its one C call", []).append(whole_run.LAST_CALL["cpu"] / N * 1e6)
    return out


def _door_rows(L, N, repeat, rows, cpu):
    print(f"L = {L:.3f} us/step (best of {repeat}+: C host, plant + AFNTSMDC FMUs via FMI calls)")
    print(f"door, 20 s AFNTSMDC offset run ({N} steps), best of {repeat}, us per step and / L "
          "(wall; the thread's CPU time beside it):")
    for k, v in rows.items():
        target = {"nc.run native (whole call)": "  (target <= 1.15)",
                  "nc.run, user's plant FMU, native controller": "  (target <= 1.6)"}.get(k, "")
        c = f"   cpu {min(cpu[k]):7.3f}  {min(cpu[k]) / L:5.2f} L" if k in cpu else ""
        print(f"  {k:46s} {min(v):7.3f}  {min(v) / L:5.2f} L{c}{target}")
    whole, call = cpu.get("nc.run native (whole call)"), cpu.get("  its one C call")
    if whole and call:
        # L is wall time (a C program), so on a loaded machine the ratio of the door's CPU time
        # to its own C call's is the figure that holds: the C call is ~0.98 L on a quiet one
        ratios = sorted(w / c for w, c in zip(whole, call))
        print(f"  nc.run native, whole call / its one C call (thread CPU, per round): best "
              f"{ratios[0]:.3f}, median {ratios[len(ratios) // 2]:.3f}; outside the C call "
              f"{min(w - c for w, c in zip(whole, call)) * N / 1e3:.3f} ms a run (best)")


@contextlib.contextmanager
def one_run_a_call(on):
    """on: the studies' native runs one C call each, as before issue 29's batches (the sweep's
    and claims' batch functions answer "nothing batched": every run takes the one-run path)."""
    from nwmr_cosim.claims import map as claims_map
    from nwmr_cosim.montecarlo import tasks
    saved = tasks._batched, claims_map._batched_records
    if on:
        tasks._batched = lambda *a: {}
        claims_map._batched_records = lambda jobs: {}
    try:
        yield
    finally:
        tasks._batched, claims_map._batched_records = saved


def sweep_rate(samples, backend, workers=0, scheduler="sequential", unbatched=False, cpu=None, stop=None):
    """(runs/s of the samples, cluster start-up s); cpu: a list that gets runs per s of this
    thread's CPU time (in this process: the work, whatever the machine's load); stop: a list
    that gets (cluster shut-down s, runs/s with the shut-down counted in)."""
    from nwmr_cosim.montecarlo.sweep import load_config, run_sweep
    cfg = load_config(str(SWEEP), samples=samples, backend=backend)
    with tempfile.TemporaryDirectory() as d, one_run_a_call(unbatched):
        kw = {"scheduler": "sequential"} if not workers else {"workers": workers}
        c0 = time.thread_time()
        out = run_sweep(cfg, d, progress=False, summary=False, figures=False, **kw)
        if cpu is not None:
            cpu.append(out.runs_this_call / (time.thread_time() - c0))
    if stop is not None:
        stop.append((out.cluster_stop_s, out.runs_this_call / (out.elapsed_s + out.cluster_stop_s)))
    return out.runs_this_call / out.elapsed_s, out.cluster_start_s


def claims_rate(backend, workers=0, periods=(0.01, 0.005), unbatched=False, cpu=None, stop=None,
                varrho=(0.1,)):
    """(runs/s, cluster start-up s, total steps of the runs, runs); cpu, stop as ``sweep_rate``'s;
    periods, varrho None: the default grid's."""
    from nwmr_cosim.claims.grid import ClaimsGrid, grid_jobs
    from nwmr_cosim.claims.map import run_claims
    grid = ClaimsGrid(**{k: v for k, v in (("periods", periods), ("varrho", varrho)) if v is not None},
                      backend=backend)
    steps = sum(j["scenario"].n_steps for j in grid_jobs(grid.validate()))
    with tempfile.TemporaryDirectory() as d, one_run_a_call(unbatched):
        c0 = time.thread_time()
        out = run_claims(grid, d, workers=workers, progress=False, figures=False)
        if cpu is not None:
            cpu.append(out.info["runs"] / (time.thread_time() - c0))
    if stop is not None:
        stop.append((out.info["cluster_stop_s"],
                     out.info["runs"] / (out.info["elapsed_s"] + out.info["cluster_stop_s"])))
    return out.info["runs"] / out.info["elapsed_s"], out.info.get("cluster_start_s", 0.0), steps, out.info["runs"]


@contextlib.contextmanager
def runs_window(log):
    """While in the block, each study on dask appends to `log` what its runs cost: (wall s,
    this process's CPU s: scheduler, nannies, client and the results loop; the workers' CPU s
    summed; tasks), from the first task's submission to the last result. The workers are asked
    for their CPU time once before and once after (a round trip each, inside the window: so
    these runs are not among the timed ones)."""
    import resource
    from nwmr_cosim.claims import map as claims_map
    from nwmr_cosim.montecarlo import execute
    saved = execute.DaskDriver.batches, claims_map._dask_batches

    def cpu():
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    def wrap(gen, client):
        w0, m0, k = client.run(_cpu_s), cpu(), 0
        t0 = time.perf_counter()
        for batch in gen:
            k += 1
            yield batch
        t1, m1, w1 = time.perf_counter(), cpu(), client.run(_cpu_s)
        log.append((t1 - t0, m1 - m0, sum(w1[a] - w0[a] for a in w1 if a in w0), k))

    execute.DaskDriver.batches = lambda self, *a: wrap(saved[0](self, *a), self.client)
    claims_map._dask_batches = lambda client, *a: wrap(saved[1](client, *a), client)
    try:
        yield
    finally:
        execute.DaskDriver.batches, claims_map._dask_batches = saved


def scheduler_cost(tasks):
    """s per empty task, one after another, on a LocalCluster of one worker (submit -> result),
    with the studies' dask settings (montecarlo.cluster.LOCAL_CLUSTER_CONFIG)."""
    import dask
    from dask.distributed import Client, LocalCluster
    from nwmr_cosim.montecarlo.cluster import LOCAL_CLUSTER_CONFIG
    with dask.config.set(LOCAL_CLUSTER_CONFIG), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                         silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
        for _ in range(20):
            client.submit(int, 0, pure=False).result()
        t0 = time.perf_counter()
        for _ in range(tasks):
            client.submit(int, 0, pure=False).result()
        serial = (time.perf_counter() - t0) / tasks
        t0 = time.perf_counter()       # many in flight: the scheduler's throughput
        futs = [client.submit(int, i, pure=False) for i in range(tasks)]
        client.gather(futs)
        flight = (time.perf_counter() - t0) / tasks
    return serial, flight


def task_plan(n, t_s, workers, own_s, old=False):
    """(tasks, modelled speed-up of `workers` over one) of montecarlo.batches.BatchSizer's plan
    for n samples of t_s s each, a task costing own_s s beyond its runs, the workers taking the
    next task as they free up; old: the rule before issue 29 (at most left / (4 W), no floor)."""
    import heapq
    from nwmr_cosim.montecarlo import batches

    def makespan(w):
        saved = batches.TASKS_PER_WORKER, batches.MIN_TASK_SECONDS
        if old:
            batches.TASKS_PER_WORKER, batches.MIN_TASK_SECONDS = 4, 0.0
        try:
            sizer, free, k, left = batches.BatchSizer(n, w), [0.0] * w, 0, n
            window = max(2 * w, 4)          # the first tasks go out before any is timed
            while left > 0:
                b = sizer.next() if k >= window else min(1, sizer.next())
                t = heapq.heappop(free)
                heapq.heappush(free, t + b * t_s + own_s)
                if k >= window - 1:
                    sizer.observe(b, b * t_s)
                left, k = left - b, k + 1
        finally:
            batches.TASKS_PER_WORKER, batches.MIN_TASK_SECONDS = saved
        return max(free), k
    one, _ = makespan(1)
    many, tasks = makespan(workers)
    return tasks, one / many


def _cpu_s():
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def idle_cost(seconds=3.0):
    """CPU s per s of an idle one-worker LocalCluster, {"default" | "studies": (this process,
    the worker)}: dask's defaults against montecarlo.cluster.LOCAL_CLUSTER_CONFIG (this process
    hosts the scheduler and the nanny)."""
    import dask
    from dask.distributed import Client, LocalCluster
    from nwmr_cosim.montecarlo.cluster import LOCAL_CLUSTER_CONFIG
    out = {}
    for name, cfg in (("default", {}), ("studies", LOCAL_CLUSTER_CONFIG)):
        with dask.config.set(cfg), \
                LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                             silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
            client.submit(int, 0, pure=False).result()
            time.sleep(0.5)
            w0, m0 = client.run(_cpu_s), time.process_time()
            time.sleep(seconds)
            w1, m1 = client.run(_cpu_s), time.process_time()
            out[name] = ((m1 - m0) / seconds, sum(w1[k] - w0[k] for k in w1) / seconds)
    return out


def workers_rows(args, rounds, N, L):
    """The --workers lines: the task plans, dask's per-task and idle costs, and the 1 against
    2 workers comparison of the sweep and claims, both backends."""
    for old in (True, False):
        tasks, up = task_plan(2 * args.samples, 4 * N * L * 1e-6, 2, 0.010, old)
        print(f"task plan of {2 * args.samples} native samples (t_s = 4 N L) on 2 workers, a task's own "
              f"cost 10 ms, {'before issue 29 (left / 4W, no floor)' if old else 'now (left / 2W, 50 ms floor)'}: "
              f"{tasks} tasks, modelled {up:.2f}x over one worker")
    serial, flight = scheduler_cost(args.tasks)
    print(f"dask per-task cost here ({args.tasks} empty tasks, one worker): {1e3 * serial:.2f} ms "
          f"one after another (submit -> result), {1e3 * flight:.2f} ms each with all in flight")
    idle = idle_cost()
    print("idle one-worker LocalCluster, CPU s per s (this process: scheduler + nanny; the worker): "
          + "; ".join(f"{k} {m:.4f} + {w:.4f}" for k, (m, w) in idle.items())
          + " (studies: montecarlo.cluster.LOCAL_CLUSTER_CONFIG)")
    # the shut-down with the workers' teardown skipped (montecarlo.cluster.leave_quickly) and
    # without, alternating: the baseline of the same run
    from nwmr_cosim.montecarlo import execute
    closes = {(k, q): [] for k in (1, 2) for q in (True, False)}
    saved = execute.leave_quickly
    try:
        for _ in range(2):
            for k in (1, 2):
                for quick in (True, False):
                    execute.leave_quickly = saved if quick else (lambda dask_worker=None: None)
                    stop = []
                    sweep_rate(8, "native", workers=k, stop=stop)
                    closes[(k, quick)].append(stop[0][0])
    finally:
        execute.leave_quickly = saved
    print("LocalCluster shut-down after a sweep, best of 2, 1 / 2 workers: "
          f"{min(closes[(1, True)]):.3f} / {min(closes[(2, True)]):.3f} s with the workers' teardown "
          f"skipped (montecarlo.cluster.leave_quickly), {min(closes[(1, False)]):.3f} / "
          f"{min(closes[(2, False)]):.3f} s without")
    # (study, backend, its size in words, kwargs): the sizes of the comparison since issue 29's
    # first helpers, and for native the studies as the project ships them (examples/sweep.toml's
    # 200 samples, the default claims grid): 1-2 s of native work on one worker is shorter than
    # any study a user runs, and a per-call fixed cost (the first task's, the last one's, the
    # tail) weighs several per cent there; both sizes are printed, the target holds for each
    cases = [("sweep", "native", f"{2 * args.samples} samples", {"samples": 2 * args.samples}),
             ("sweep", "native", "examples/sweep.toml's own 200 samples", {"samples": None}),
             ("sweep", "python", f"{args.samples} samples", {"samples": args.samples}),
             ("claims", "native", "periods 0.01 0.005 0.002 0.001, varrho 0.1",
              {"periods": WORKER_PERIODS["native"]}),
             ("claims", "native", "the default grid", {"periods": None, "varrho": None}),
             ("claims", "python", "periods 0.01 0.005 0.002, varrho 0.1",
              {"periods": WORKER_PERIODS["python"]})]
    for what, backend, size, kw in cases:
        best = {1: 0.0, 2: 0.0}
        start = {1: [], 2: []}
        stop = {1: [], 2: []}
        runs = 0
        for _ in range(max(2, rounds // 2)):
            for k in (1, 2):
                if what == "sweep":
                    r, s = sweep_rate(kw["samples"], backend, workers=k, stop=stop[k])
                else:
                    r, s, _, runs = claims_rate(backend, workers=k, stop=stop[k], **kw)
                best[k] = max(best[k], r)
                start[k].append(s)
        with_stop = {k: max(r for _, r in stop[k]) for k in (1, 2)}
        n = f", {runs} runs" if runs else ""
        cost = {}
        for k in (1, 2):                 # one more run each, with the CPU accounting
            log = []
            with runs_window(log):
                if what == "sweep":
                    sweep_rate(kw["samples"], backend, workers=k)
                else:
                    claims_rate(backend, workers=k, **kw)
            cost[k] = log[-1]
        print(f"{what} ({size}{n}) {backend}: 1 worker {best[1]:.1f} runs/s, 2 workers {best[2]:.1f} runs/s: "
              f"{best[2] / best[1]:.2f}x (target >= 1.8 on a quiet machine); cluster start-up "
              f"{min(start[1]):.1f} / {min(start[2]):.1f} s, shut-down {min(s for s, _ in stop[1]):.3f} / "
              f"{min(s for s, _ in stop[2]):.3f} s (paid once a call, not in runs/s; with the "
              f"shut-down counted in: {with_stop[1]:.1f} / {with_stop[2]:.1f} runs/s = "
              f"{with_stop[2] / with_stop[1]:.2f}x)")
        print("  its runs' CPU, one more run of each (first task to last result; " + "; ".join(
              f"{k} worker{'s' if k > 1 else ''}: {c[0]:.3f} s wall, this process {c[1]:.3f} s CPU "
              f"({100 * c[1] / c[0]:.0f} % of a core), workers {c[2]:.3f} s CPU, {c[3]} tasks"
              for k, c in cost.items()) + f"): the workers' CPU of 2 over 1 {cost[2][2] / cost[1][2]:.3f}")
    two_processes(rounds)
    size_curve(rounds)


def _door_runs(n, q=None):
    t = time.perf_counter()
    for _ in range(n):
        nc.run("offset", controllers=["AFNTSMDC"], backend="native")
    dt = time.perf_counter() - t
    if q is not None:
        q.put(dt)
    return dt


def two_processes(rounds, n=300):
    """The machine's own ceiling for the 1 against 2 workers ratio: the same native runs
    (`n` 20 s AFNTSMDC offset runs through nc.run) in one forked process, then in two at once,
    no dask; throughput of two over one, best of `rounds` alternating (both cores' worth is
    2.0x: below that the cores are not two, or the host takes from them)."""
    import multiprocessing as mp
    ctx = mp.get_context("fork")
    _door_runs(2)                       # built, loaded, before the forks
    best = 0.0
    for _ in range(max(2, rounds)):
        p = ctx.Process(target=_door_runs, args=(n,))
        t = time.perf_counter()
        p.start()
        p.join()
        one = time.perf_counter() - t
        ps = [ctx.Process(target=_door_runs, args=(n,)) for _ in range(2)]
        t = time.perf_counter()
        for q in ps:
            q.start()
        for q in ps:
            q.join()
        two = time.perf_counter() - t
        best = max(best, 2 * one / two)
    print(f"two processes, no dask ({n} native runs each, forked): throughput of two at once "
          f"over one {best:.2f}x (best of {max(2, rounds)}: the machine's ceiling for the ratios above)")


# the native sweep's sizes of the size curve (samples of examples/sweep.toml's config)
CURVE_SAMPLES = (40, 80, 200, 400)


def size_curve(rounds, sizes=CURVE_SAMPLES):
    """The 1 against 2 workers ratio of the native sweep as the study grows, and a fit of the
    model of docs/sweep.md ("Workers on one machine") to it: with T1 and T2 the runs' times on
    one and on two workers (best of `rounds` alternating), T2 - T1 / 2 = a + b T1, where a is
    what a call pays that does not halve (the first task's start, the last result, half a last
    task of imbalance: F / 2 + I) and b the share of the work two workers pay beyond half of
    it ((eps + m / C) / 2: this process's CPU on the workers' cores, two busy cores' slowdown).
    Then S(2) = T1 / T2 -> 1 / (1/2 + b) for a long study, and a tells how long a study must be
    for a given ratio. Least squares over the sizes; printed, nothing fitted is used elsewhere."""
    t1, t2 = [], []
    for n in sizes:
        best = {1: 0.0, 2: 0.0}
        for _ in range(max(2, rounds)):
            for k in (1, 2):
                best[k] = max(best[k], sweep_rate(n, "native", workers=k)[0])
        runs = 4 * n                    # examples/sweep.toml: four controllers a sample
        t1.append(runs / best[1])
        t2.append(runs / best[2])
        print(f"size curve, native sweep of {n} samples ({runs} runs): 1 worker {t1[-1]:.3f} s, "
              f"2 workers {t2[-1]:.3f} s: {t1[-1] / t2[-1]:.2f}x")
    x, y = np.asarray(t1), np.asarray(t2) - np.asarray(t1) / 2
    b, a = np.polyfit(x, y, 1)
    long_run = 1.0 / (0.5 + b)
    room = 1 / 1.8 - 0.5 - b            # T2 <= T1 / 1.8 from T1 >= a / room
    if room <= 0:
        where = "never 1.8x at this b"
    elif a <= 0:
        where = "1.8x at every size measured (a <= 0: the fit is within the noise of the runs)"
    else:
        where = f"1.8x from T1 = {a / room:.2f} s of one worker's runs"
    print(f"  fit T2 - T1/2 = a + b T1: a = {1e3 * a:.1f} ms a call that does not halve, b = "
          f"{100 * b:.2f} % of the work beyond half; the ratio tends to {long_run:.2f}x for a long "
          f"study; {where}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=11)
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--workers", action="store_true", help="also 1 vs 2 workers and the scheduler's cost")
    ap.add_argument("--tasks", type=int, default=400)
    ap.add_argument("--door-only", action="store_true", help="only the door's rows, with CPU time")
    ap.add_argument("--workers-only", action="store_true",
                    help="only the --workers lines (L measured alone, no door or in-process rows)")
    args = ap.parse_args(argv)
    print(time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "bench/bench_studies.py")
    print("before:", uptime())
    sc = builtin("offset").validate()
    N = sc.n_steps
    if args.workers_only:
        with tempfile.TemporaryDirectory() as td:
            d = Path(td)
            exe = bcl.build_limit(d)
            head, sets = bcl.limit_setup(d, sc, 2)
            L = min(bcl.run_limit(exe, head, sets, d / "out.bin") for _ in range(args.repeat))
        sweep_rate(4, "native")             # builds, loads
        print(f"L = {L:.3f} us/step (best of {args.repeat})")
        workers_rows(args, max(2, args.repeat // 4), N, L)
        print("after: ", uptime())
        return 0
    with tempfile.TemporaryDirectory() as td:
        d = Path(td)
        exe = bcl.build_limit(d)
        head, sets = bcl.limit_setup(d, sc, 2)
        user_fmu = d / "user_plant.fmu"
        shutil.copy(bundled_fmu(2), user_fmu)
        lim_out = d / "out.bin"
        door(user_fmu, N)                         # warm-up: builds, loads
        if not args.door_only:
            sweep_rate(4, "native")
            sweep_rate(2, "python")
            claims_rate("native", periods=(0.01,))
        rows, cpu = {}, {}
        Ls = []
        for _ in range(args.repeat):
            Ls.append(bcl.run_limit(exe, head, sets, lim_out))
            for k, v in door(user_fmu, N, cpu).items():
                rows.setdefault(k, []).append(v)
        if args.door_only:
            L = min(Ls)
            _door_rows(L, N, args.repeat, rows, cpu)
            print("after: ", uptime())
            return 0
        rounds = max(2, args.repeat // 4)
        sw = {"native": [], "python": [], "one": []}
        cl, cl1 = [], []
        ccpu = {k: [] for k in ("sweep", "sweep one", "claims", "claims one")}
        for _ in range(rounds):
            Ls.append(bcl.run_limit(exe, head, sets, lim_out))
            sw["native"].append(sweep_rate(args.samples, "native", cpu=ccpu["sweep"])[0])
            sw["one"].append(sweep_rate(args.samples, "native", unbatched=True, cpu=ccpu["sweep one"])[0])
            Ls.append(bcl.run_limit(exe, head, sets, lim_out))
            sw["python"].append(sweep_rate(max(4, args.samples // 4), "python")[0])
            Ls.append(bcl.run_limit(exe, head, sets, lim_out))
            r, _, steps, runs = claims_rate("native", cpu=ccpu["claims"])
            cl.append(r)
            cl1.append(claims_rate("native", unbatched=True, cpu=ccpu["claims one"])[0])
        L = min(Ls)
    _door_rows(L, N, args.repeat, rows, cpu)
    limit = 1e6 / (N * L)
    print(f"sweep examples/sweep.toml, this process, best of {rounds}: native {max(sw['native']):.1f} runs/s "
          f"= {100 * max(sw['native']) / limit:.0f} % of 1/(N L) = {limit:.1f} runs/s (target >= 90 %); "
          f"python {max(sw['python']):.1f} runs/s")
    climit = runs * 1e6 / (steps * L)
    print(f"claims grid (periods 0.01 0.005, varrho 0.1, both sensings: {runs} runs, {steps} steps), this "
          f"process, native, best of {rounds}: {max(cl):.1f} runs/s = {100 * max(cl) / climit:.0f} % of "
          f"{climit:.1f} runs/s (1 / (steps x L) per run)")
    print(f"  against one run a C call (before the batches of nwmr_closed_loop_batch), the same rounds: sweep "
          f"{max(sw['one']):.1f} runs/s = {100 * max(sw['one']) / limit:.0f} %, claims {max(cl1):.1f} runs/s = "
          f"{100 * max(cl1) / climit:.0f} %; runs per s of this thread's CPU time, batched / one a call: "
          f"sweep {max(ccpu['sweep']):.1f} / {max(ccpu['sweep one']):.1f} = {max(ccpu['sweep']) / max(ccpu['sweep one']):.2f}x, "
          f"claims {max(ccpu['claims']):.1f} / {max(ccpu['claims one']):.1f} = "
          f"{max(ccpu['claims']) / max(ccpu['claims one']):.2f}x")
    if args.workers:
        workers_rows(args, rounds, N, L)
    print("after: ", uptime())
    return 0


if __name__ == "__main__":
    sys.exit(main())
