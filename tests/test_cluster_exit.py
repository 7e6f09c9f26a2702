"""A LocalCluster's workers leave without the interpreter's teardown once closed (issue 29,
``montecarlo.cluster.leave_quickly``), after their own exit work: nothing of it is lost, and the
cluster's shut-down is reported apart from the runs' time."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_SCRIPT = textwrap.dedent("""
    import atexit, sys, types
    from nwmr_cosim.montecarlo.cluster import leave_quickly
    atexit.register(lambda: print("teardown", flush=True))   # stands for the skipped teardown
    worker = types.SimpleNamespace(status=types.SimpleNamespace(name="running"))
    leave_quickly(dask_worker=worker)
    worker.status.name = sys.argv[1]        # what the worker's status is when the process exits
    sys.stdout.write("buffered")            # no newline, no flush: leave_quickly flushes it
    sys.exit(int(sys.argv[2]))
""")


@pytest.mark.parametrize("status, code, out, rc", [
    ("closed", 0, "buffered", 0),                 # closed normally: no teardown, exit 0
    ("running", 3, "buffered" + "teardown\n", 3),   # not closed: Python's own exit, its code
    ("closing", 0, "buffered" + "teardown\n", 0),
])
def test_a_worker_skips_the_teardown_only_once_closed(tmp_path, status, code, out, rc):
    script = tmp_path / "leave.py"
    script.write_text(_SCRIPT)
    p = subprocess.run([sys.executable, str(script), status, str(code)], capture_output=True,
                       text=True, cwd=str(tmp_path), env=dict(os.environ, PYTHONPATH=str(ROOT)),
                       timeout=120)
    assert (p.stdout, p.returncode) == (out, rc), p.stderr[-2000:]


@pytest.mark.slow
def test_local_workers_leave_their_exit_work_done_and_the_shut_down_is_reported(tmp_path):
    """A sweep on two local workers: each worker's FMU extraction folders (removed by
    multiprocessing's finalizers, before ``atexit``) are gone, and summary.json reports the
    shut-down apart from the runs' time."""
    from nwmr_cosim.fmi.plant import bundled_fmu
    bundled_fmu(2)                       # built before: TMPDIR then holds only the run's folders
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    script = tmp_path / "sweep.py"
    script.write_text(textwrap.dedent(f"""
        import json, sys
        from nwmr_cosim.montecarlo.sweep import load_config, run_sweep
        if __name__ == "__main__":
            cfg = load_config({str(ROOT / "examples" / "sweep.toml")!r}, samples=6, backend="native")
            out = run_sweep(cfg, sys.argv[1], workers=2, progress=False, figures=False)
            print(json.dumps([out.runs_this_call, out.elapsed_s, out.cluster_start_s,
                              out.cluster_stop_s, sorted(map(int, out.workers))]))
    """))
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp))
    p = subprocess.run([sys.executable, str(script), str(tmp_path / "out")], capture_output=True,
                       text=True, cwd=str(tmp_path), env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    runs, elapsed, start, stop, pids = json.loads(p.stdout.strip().splitlines()[-1])
    assert runs == 6 * 4 and elapsed > 0 and start > 0 and stop > 0
    assert len(pids) >= 1 and os.getpid() not in pids
    left = [d.name for d in tmp.iterdir() if d.name.startswith("nwmr-fmu-")]
    assert left == []
    run = json.loads((tmp_path / "out" / "summary.json").read_text())["run"]
    assert run["cluster_stop_s"] == round(stop, 3) and run["elapsed_s"] == round(elapsed, 3)
    assert run["runs_per_s"] == round(runs / elapsed, 3)
