"""Commands as real subprocesses, killed from outside, and what they leave (issue 28): their
processes (found by session: each command starts a session of its own, and every process it
starts stays in it, even after the command itself died and they were handed to init), the
output directory's lock, and the temporaries in a private TMPDIR.

    p = start(["paper", "-o", str(out)], tmp_path)     # its own session, TMPDIR = tmp_path/tmp
    ...
    os.kill(p.pid, signal.SIGKILL); p.wait()
    assert wait_gone(p.pid) == []
    assert lock_is_free(out)
"""

import fcntl
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOCK_FILE = ".nwmr-cosim.lock"


def command_env(tmp):
    """The environment of a command: this checkout, TMPDIR = tmp (created)."""
    tmp = Path(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    return {**os.environ, "TMPDIR": str(tmp), "PYTHONPATH": str(ROOT)}


def start(argv, tmp, **kw):
    """`nwmr-cosim argv` in a session of its own, TMPDIR = tmp; stdout / stderr piped."""
    return subprocess.Popen([sys.executable, "-m", "nwmr_cosim.cli", *map(str, argv)],
                            env=command_env(tmp), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, **kw)


def _stat(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            rest = f.read().rsplit(") ", 1)[1].split()
    except (OSError, IndexError):
        return None
    return rest                 # state, ppid, pgrp, session, ...


def session_processes(sid):
    """Live (not zombie) processes of session sid: [(pid, command line)]."""
    out = []
    for q in os.listdir("/proc"):
        if not q.isdigit():
            continue
        st = _stat(q)
        if st is None or st[0] == "Z" or int(st[3]) != sid:
            continue
        try:
            with open(f"/proc/{q}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        out.append((int(q), cmd))
    return out


def children_of(pid):
    """Live processes whose parent is pid."""
    out = []
    for q in os.listdir("/proc"):
        if q.isdigit():
            st = _stat(q)
            if st is not None and st[0] != "Z" and int(st[1]) == pid:
                out.append(int(q))
    return out


def wait_gone(sid, timeout=5.0):
    """Wait up to timeout s for every process of session sid to end; return those left (and
    kill them, so that a failing test leaves nothing running)."""
    end = time.monotonic() + timeout
    left = session_processes(sid)
    while left and time.monotonic() < end:
        time.sleep(0.05)
        left = session_processes(sid)
    for pid, _ in left:
        try:
            os.kill(pid, 9)
        except OSError:
            pass
    return left


def kill_session(sid):
    for pid, _ in session_processes(sid):
        try:
            os.kill(pid, 9)
        except OSError:
            pass


def lock_is_free(out):
    """Whether DIR/.nwmr-cosim.lock can be taken now (True also when there is none)."""
    path = Path(out) / LOCK_FILE
    if not path.exists():
        return True
    with open(path, "a+") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    return True


def wait_for(cond, timeout, what="the condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    raise AssertionError(f"{what} did not happen within {timeout} s")
