"""No unbounded waits in the dask paths of `sweep` and `claims` (review f1): all workers leaving
mid-run stops the command with one line and exit 1 (a resume continues), and an exception that
leaves `claims` while a worker is stuck in a task ends the command instead of waiting on it.

Every case runs in a subprocess with a `timeout=`: a regression fails the test, it never hangs
the suite."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# s, per subprocess: far above the bounded times (< 20 s measured)
LIMIT = int(os.environ.get("NWMR_TEST_HANG_LIMIT", 150))

SWEEP_TOML = """
base = "offset"
controllers = ["CKC"]
samples = 8
seed = 5

[scenario]
duration = 0.3
"""

# the workers are spawned processes that re-run this file: the slowed run_one is theirs too
WORKERS_LEAVE = """
import logging, sys, threading, time
from pathlib import Path
from nwmr_cosim.sim import runner

def slowed(real):
    def slow(*a, **k):
        time.sleep(0.3)
        return real(*a, **k)
    return slow
runner.run_one = slowed(runner.run_one)            # a claims run
runner.run_one_row = slowed(runner.run_one_row)    # a sweep's run

def leave_after_first_record(cluster, kind, out):
    f = out / ("results.csv" if kind == "sweep" else "runs.jsonl")
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:
        if f.exists() and f.read_bytes().count(b"\\n") >= 2:
            cluster.scale(0)              # every worker leaves mid-run
            return
        time.sleep(0.02)

if __name__ == "__main__":
    from dask.distributed import LocalCluster
    from nwmr_cosim.cli import main
    kind, out = sys.argv[1], Path(sys.argv[2])
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.CRITICAL) as cluster:
        threading.Thread(target=leave_after_first_record, args=(cluster, kind, out),
                         daemon=True).start()
        if kind == "sweep":
            argv = ["sweep", sys.argv[3], "-o", str(out)]
        else:
            argv = ["claims", "-o", str(out), "--periods", "0.01", "--varrho", "0.1",
                    "--sensing", "exact", "--backend", "python"]   # as the resume below
        t0 = time.monotonic()
        rc = main(argv + ["--scheduler", cluster.scheduler_address, "--connect-timeout", "2"])
        print(f"rc={rc} after {time.monotonic() - t0:.1f} s", file=sys.stderr)
    sys.exit(rc)
"""


def _run(script, *args, cwd):
    """Run script in its own session; on the limit kill the whole group (its dask workers)."""
    import signal
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = cwd / "script.py"
    p.write_text(textwrap.dedent(script))
    proc = subprocess.Popen([sys.executable, str(p), *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        _, err = proc.communicate(timeout=LIMIT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        pytest.fail(f"still waiting after {LIMIT} s (an unbounded wait): {err}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    return proc.returncode, err


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sweep", "claims"])
def test_all_workers_leaving_mid_run_stops_with_one_line(kind, tmp_path):
    out = tmp_path / "out"
    toml = tmp_path / "s.toml"
    toml.write_text(SWEEP_TOML)
    rc, err = _run(WORKERS_LEAVE, kind, out, toml, cwd=tmp_path)
    assert rc == 1, err
    assert "Traceback" not in err, err
    if kind == "claims":      # its tasks wait in dask's "no-worker" state: the bound stops it
        lines = [ln for ln in err.splitlines() if ln.startswith("nwmr-cosim:")]
        assert len(lines) == 1, err
        assert "no dask worker has been alive for 2 s" in lines[0] and "--resume" in lines[0]
    else:                     # the scattered config leaves with the last worker: dask cancels
        last = err.strip().splitlines()[-2]     # the samples, reported as lost
        assert "lost" in last and "--resume" in last, err
    # what was recorded is whole, and a resume (in this process) completes it
    if kind == "sweep":
        from nwmr_cosim.montecarlo.sweep import load_config, read_results, run_sweep
        rows, _ = read_results(out / "results.csv")
        assert 1 <= len(rows) < 8 and all(r["status"] == "ok" for r in rows)
        run_sweep(load_config(toml), out, scheduler="sequential", resume=True, progress=False,
                  figures=False)
        assert len(read_results(out / "results.csv")[0]) == 8
    else:
        data = (out / "runs.jsonl").read_bytes()
        assert data.endswith(b"\n") and all(json.loads(x)["key"] for x in data.splitlines())
        from nwmr_cosim.claims import map as claims
        from nwmr_cosim.claims.grid import ClaimsGrid
        grid = ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("exact",))
        again = claims.run_claims(grid, out, workers=0, resume=True, progress=False, figures=False)
        assert not again.lost and again.info["runs"] == 12 - len(data.splitlines())


STUCK = """
import signal, sys, time
from nwmr_cosim.claims import map as claims
from nwmr_cosim.claims.grid import ClaimsGrid
from nwmr_cosim.claims.run_records import RunStore

real_job = claims.run_job
def stuck_job(job):
    if job["controller"] != "CKC":
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})
        time.sleep(3600)              # a worker stuck in a task (on a lock, in a C call)
    return real_job(job)
claims.run_job = stuck_job            # in the spawned workers too (they re-run this file)

def boom(self, rec, **kwargs):
    raise RuntimeError("injected after the cluster started")

if __name__ == "__main__":
    RunStore.append = boom
    grid = ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("exact",))
    try:
        claims.run_claims(grid, sys.argv[1], workers=2, progress=False, figures=False)
    except RuntimeError as exc:
        print(f"raised: {exc}", file=sys.stderr)
        sys.exit(3)
"""


@pytest.mark.slow
def test_an_exception_with_a_worker_stuck_in_a_task_ends_the_command(tmp_path):
    rc, err = _run(STUCK, tmp_path / "out", cwd=tmp_path)
    assert rc == 3, err
    assert "raised: injected after the cluster started" in err
    assert "leaked semaphore" not in err, err
