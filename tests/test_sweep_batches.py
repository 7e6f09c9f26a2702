"""Sweeps run in batches of samples (issue 29): a batched sweep writes the same rows as a sweep of
one sample a task, in this process and on dask; a sweep killed in the middle of a batch and
resumed writes the rows of a clean run; the batch sizes follow the measured run times."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nwmr_cosim.montecarlo import execute, tasks
from nwmr_cosim.montecarlo import batches
from nwmr_cosim.montecarlo.batches import BatchSizer
from nwmr_cosim.montecarlo.sweep import load_config, read_results, run_sweep
from sweep_configs import sweep_toml, without_wall_time as _key

ROOT = Path(__file__).resolve().parents[1]

CONFIG = sweep_toml(samples=12, seed=7, duration=0.5, extra="""
# an invalid sample now and then (negative friction): a recorded failure inside a batch
[[distributions]]
key = "plant.c_v"
dist = "normal"
mean = 0.02
std = 0.02
unit = "N.m.s/rad"
""")


@pytest.fixture
def config_path(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(CONFIG)
    return p


def _sweep(cfg, out, monkeypatch, target_s, per_worker, **kw):
    with monkeypatch.context() as mp:
        mp.setattr(batches, "TASK_SECONDS", target_s)
        mp.setattr(batches, "SEQUENTIAL_BATCH_SECONDS", target_s)
        mp.setattr(batches, "TASKS_PER_WORKER", per_worker)
        run_sweep(cfg, out, progress=False, figures=False, **kw)
    rows, ignored = read_results(out / "results.csv")
    assert ignored == 0
    return rows


def test_batch_sizes_follow_the_measured_run_times():
    s = BatchSizer(100, 2, target_s=0.5, per_worker=4)
    assert s.next() == 1                       # nothing measured yet: one sample
    s.observe(1, 0.01)                         # 10 ms a sample -> 50 for 0.5 s, capped by 99 / 8
    assert s.next() == 13
    s.observe(12, 1.2)                         # now 93 ms a sample -> 6 for at least 0.5 s
    assert s.next() == 6
    sizes = [s.next() for _ in range(200)]
    assert sum(sizes) == 100 - 20 and all(n >= 1 for n in sizes if n) and sizes[-1] == 0
    # the end: tasks shrink with what is left, but not below MIN_TASK_SECONDS of runs
    tail = BatchSizer(40, 2, target_s=0.25, per_worker=2)
    tail.next()
    tail.observe(1, 0.01)                      # 10 ms: 25 for 0.25 s, floor 5 for 50 ms
    sizes = [tail.next() for _ in range(40)]
    sizes = [n for n in sizes if n]
    assert sizes == [10, 8, 6, 5, 5, 5] and sum(sizes) == 39
    tail.refund(3)                             # three of them not taken: left for later
    assert tail.next() == 3 and tail.next() == 0
    slow = BatchSizer(10, 1, target_s=0.5, per_worker=0)
    slow.observe(1, 3.0)                       # a sample longer than the target: one a task
    assert [slow.next() for _ in range(3)] == [1, 1, 1]


def test_a_batched_sweep_equals_a_per_sample_sweep(config_path, tmp_path, monkeypatch):
    """One sample a batch runs each run alone; the big batch, native, runs each controller's
    samples several to a C call (whole_run.run_native_batch, its failed runs again alone)."""
    cfg = load_config(config_path, backend="native")
    one = _sweep(cfg, tmp_path / "one", monkeypatch, 0.0, 0, scheduler="sequential")
    batched, fn = [], tasks.run_native_batch
    monkeypatch.setattr(tasks, "run_native_batch", lambda scs, *a: batched.append(len(scs)) or fn(scs, *a))
    big = _sweep(cfg, tmp_path / "big", monkeypatch, 1e9, 0, scheduler="sequential")
    assert len(one) == 2 * cfg.samples and any(r["status"] == "failed" for r in one)
    assert batched and max(batched) > 1
    assert _key(big) == _key(one)


@pytest.mark.slow
def test_a_batched_dask_sweep_equals_a_per_sample_sweep(config_path, tmp_path, monkeypatch):
    cfg = load_config(config_path)
    one = _sweep(cfg, tmp_path / "one", monkeypatch, 0.0, 0, scheduler="sequential")
    batched = _sweep(cfg, tmp_path / "dask", monkeypatch, 1e9, 1, workers=2)
    assert _key(batched) == _key(one)


def _lines_without_wall_time(path):
    import csv
    rows = list(csv.reader(path.read_text().splitlines(keepends=True)))
    w = rows[0].index("wall_time")
    return sorted(",".join(r[:w] + r[w + 1:]) for r in rows[1:])


@pytest.mark.slow
def test_rows_formatted_by_the_workers_are_the_bytes_this_process_writes(config_path, tmp_path,
                                                                        monkeypatch):
    """On dask the workers format results.csv's lines (run_batch's provenance): this process
    formats none of them, and every cell but the wall time is the sequential sweep's, byte for
    byte (summary=False: the file as the runs left it, not rewritten sorted)."""
    cfg = load_config(config_path, backend="native")
    kw = dict(progress=False, figures=False, summary=False)
    run_sweep(cfg, tmp_path / "seq", scheduler="sequential", **kw)
    here, fn = [], execute.row_values
    monkeypatch.setattr(execute, "row_values", lambda *a: here.append(1) or fn(*a))
    run_sweep(cfg, tmp_path / "dask", workers=2, **kw)
    assert here == []                     # no line of the dask sweep formatted in this process
    seq = _lines_without_wall_time(tmp_path / "seq" / "results.csv")
    assert len(seq) == 2 * cfg.samples and any(",failed," in x for x in seq)
    assert _lines_without_wall_time(tmp_path / "dask" / "results.csv") == seq


@pytest.mark.slow
def test_a_resume_after_a_kill_mid_batch_equals_a_clean_run(tmp_path, monkeypatch):
    """kill -9 while a batch runs (rows of earlier batches on disk, the running batch's not):
    --resume runs what is missing, and the file then holds the clean run's rows."""
    doc = CONFIG.replace("samples = 12", "samples = 300").replace("duration = 0.5", "duration = 1.0")
    cfg_path = tmp_path / "long.toml"
    cfg_path.write_text(doc)
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "nwmr_cosim.cli", "sweep", str(cfg_path), "-o", str(out),
                             "--workers", "0"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    csv = out / "results.csv"
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            if csv.exists() and len(csv.read_bytes().splitlines()) > 1:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    at_kill, _ = read_results(csv)
    cfg = load_config(cfg_path)
    assert 0 < len(at_kill) < 2 * cfg.samples          # killed with work left
    run_sweep(cfg, out, scheduler="sequential", resume=True, progress=False, figures=False)
    resumed, ignored = read_results(csv)
    clean = _sweep(cfg, tmp_path / "clean", monkeypatch, 0.0, 0, scheduler="sequential")
    assert ignored == 0 and _key(resumed) == _key(clean)


def test_tasks_grow_with_the_cluster_so_the_scheduler_keeps_up():
    """The one scheduler serves every worker: tasks of a large cluster carry more work (the
    scheduler at most half busy), a small cluster's the floor TASK_SECONDS."""
    assert BatchSizer(100, 2).target_s == batches.TASK_SECONDS
    big = BatchSizer(10**6, 256)
    assert big.target_s == pytest.approx(2 * 256 * batches.SCHEDULER_TASK_S)
    assert 256 * batches.SCHEDULER_TASK_S / big.target_s <= 0.5
    big.observe(1, 0.02)                         # 20 ms a sample -> at least target_s: 1.792 / 0.02
    assert big.next() == 90


@pytest.mark.slow
def test_a_ctrl_c_while_the_workers_warm_up_leaves_nothing_behind(config_path, monkeypatch):
    """The workers' warm-up is part of the LocalCluster's start (issue 29): a Ctrl-C there
    closes the cluster, its worker processes and its scratch folder before it propagates."""
    import multiprocessing
    cfg = load_config(config_path)
    seen = {}

    def interrupted(client, *a, **k):
        seen["workers"] = [p.pid for p in multiprocessing.active_children()]
        raise KeyboardInterrupt
    monkeypatch.setattr(execute, "run_on_workers", interrupted)
    before = {p.pid for p in multiprocessing.active_children()}
    with pytest.raises(KeyboardInterrupt):
        execute.DaskDriver(cfg, workers=1, warm=tasks.warm_for(None, 2, None, [], tasks.run_batch))
    started = set(seen["workers"]) - before
    assert started                                  # the warm-up ran with a worker up
    alive = {p.pid for p in multiprocessing.active_children()} & started
    assert not alive
    import tempfile
    assert not [d for d in os.listdir(tempfile.gettempdir())
                if d.startswith(f"{execute.SCRATCH_PREFIX}{os.getpid()}-")]
