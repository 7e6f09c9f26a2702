"""A killed command leaves no process behind (issue 28 items 1 and 3).

Before: a kill -9 of `paper` during its runs left the forked run worker blocked on its result
pipe (the other workers held the pipe's read end), still holding DIR/.nwmr-cosim.lock, so every
later command into DIR was refused, for half an hour and more; a kill -9 or SIGHUP of an
export left its child (in its own process group) running to its end, writing its FMU over a
later export's, and its nwmr_job_* folder in TMPDIR.
"""

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from kill_tools import children_of, command_env, lock_is_free, start, wait_for, wait_gone


@pytest.mark.parametrize("argv", [["paper", "--duration", "3"], ["run", "offset"]],
                         ids=["paper", "run"])
def test_kill9_during_the_runs_leaves_no_worker_and_no_lock(tmp_path, argv):
    out = tmp_path / "D"
    p = start([*argv, "-o", out], tmp_path / "tmp")

    def run_worker():
        # a forked child that has extracted the plant into TMPDIR: a run worker, not the sweep
        # of stale extraction folders (core.signals.remove_stale_tempdirs_aside), also a child
        return [c for c in children_of(p.pid) if list((tmp_path / "tmp").glob(f"nwmr-fmu-{c}-*"))]
    try:
        # kill the command while its run worker runs (it ends as soon as its runs are done)
        wait_for(lambda: run_worker() or p.poll() is not None, 60, "a forked run worker")
        assert p.poll() is None, p.communicate()
        os.kill(p.pid, signal.SIGKILL)
        p.communicate(timeout=10)
        left = wait_gone(p.pid, 5.0)
        assert left == [], left
        assert lock_is_free(out)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()


CHILD = textwrap.dedent("""
    import os, sys, time
    from nwmr_cosim.core.signals import run_stoppable

    def work(flag):
        import subprocess, tempfile
        # what an export does: files in its TMPDIR, a compiler in a process group of its own
        open(os.path.join(tempfile.gettempdir(), "partial.o"), "w").close()
        gcc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                               process_group=0)
        try:
            with open(flag, "w") as f:
                f.write(f"{os.getpid()} {gcc.pid}")
            time.sleep(60)
            return "finished"
        finally:
            gcc.kill()
            gcc.wait()

    try:
        print(run_stoppable(work, sys.argv[1]))
    except KeyboardInterrupt:
        sys.exit(130)
""")


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGHUP], ids=["SIGKILL", "SIGHUP"])
def test_a_killed_stoppable_command_leaves_no_child_and_no_job_folder(tmp_path, sig):
    tmp = tmp_path / "tmp"
    flag = tmp_path / "started"
    script = tmp_path / "cmd.py"
    script.write_text(CHILD)
    p = subprocess.Popen([sys.executable, str(script), str(flag)], env=command_env(tmp),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        wait_for(lambda: flag.exists() and flag.read_text().count(" ") == 1
                 or p.poll() is not None, 60, "the child's work")
        assert p.poll() is None, p.communicate()
        child, gcc = map(int, flag.read_text().split())
        assert [d for d in os.listdir(tmp) if d.startswith("nwmr_job_")]
        os.kill(p.pid, sig)
        _, err = p.communicate(timeout=10)
        left = wait_gone(p.pid, 5.0)
        assert left == [], left
        if sig == signal.SIGHUP:     # like SIGTERM: one line, exit 130
            assert p.returncode == 130 and err == "", (p.returncode, err)
        # the child removed its private TMPDIR (its parent could not)
        wait_for(lambda: os.listdir(tmp) == [], 3.0, f"an empty TMPDIR ({os.listdir(tmp)})")
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()


def test_a_job_folder_of_a_dead_pid_is_removed_by_the_next_run(tmp_path):
    tmp = tmp_path / "tmp"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp / f"nwmr_job_{dead.pid}-abc"
    (stale / "sub").mkdir(parents=True)
    (stale / "sub" / "x.o").write_text("x")
    live = tmp / f"nwmr_job_{os.getpid()}-def"       # a live process's: kept
    live.mkdir()
    r = subprocess.run([sys.executable, "-c", "from nwmr_cosim.core.signals import run_stoppable;"
                        "print(run_stoppable(lambda: 'ok'))"], env=command_env(tmp),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout == "ok\n", r
    assert sorted(os.listdir(tmp)) == [live.name]
