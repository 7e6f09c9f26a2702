"""What code and which plant produced a result, and the check that a dask worker runs the same
as the client (issue 21, item 1).

A worker started from another checkout (an edited gain default, an edited plant equation) that
joins the scheduler computes other numbers under the same config; nothing in the task or its
result would show it. So each worker proves, before it runs anything, that its identity

    {"version": core.version.__version__,
     "code":    sha256 of every .py, .c and .h file of the nwmr_cosim and fmu_build packages
                it imports (relative path, size and sha256; __pycache__ left out), looked at
                again for every task: "changed-on-disk:..." once they differ from what they
                were when the process started (issue 28 item 2),
     "plant":   plant.fmu_digest of the plant FMU it will load (the bundled plant's source
                digest, or the sha256 of the FMU file at the config's path on that machine),
     "maths":   `maths_digest`: the C maths library's results on fixed arguments in this
                process}

equals the client's; a worker that differs is refused (one line naming its address, exit 1)
and nothing it computed is stored. Every stored row (results.csv) and record (runs.jsonl)
carries ``digest(identity)``, and a resume refuses rows with another one.

Why the maths library: the plant, the controllers (Python's math module) and the native FMUs
all call the C library's sin, cos, atan and pow, and builds of it round about 0.1 % of arguments
differently. glibc itself has two on x86_64 (an FMA build chosen on CPUs with FMA and AVX2, a
plain one elsewhere): they move a disturbance run by 2.3e-3 of a column's magnitude
(docs/export.md, "Windows"), so a cluster of mixed CPUs would mix two sets of numbers under
one config.

Why every source file and not a list of those "that decide a result": the controllers, the
master loop, sensors, metrics, scenario validation, the native-controller code generator and
the plant's C model all decide numbers, and any module can come onto a run's path; a list of
exceptions would go stale with every move of a module. The cost is that two checkouts that
differ only in, say, a help text of cli.py refuse each other's rows too.

    ident = identity(None)                      # this process, the bundled plant
    tag = digest(ident)                         # "0.1.0+3f2a9c0d1e2b4a5c"
    client.submit(checked_call, None, ident, fn, *args)   # on a worker: refused or fn's dict
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import sys
import threading
from array import array
from pathlib import Path

import fmu_build.build

from ..core.errors import EnvironmentFailure
from ..core.version import __version__, package_dir
from ..fmi.plant import fmu_digest

__all__ = ["identity", "digest", "code_digest", "maths_digest", "CHANGED", "checked_call", "check_result", "check_workers",
           "refusal", "SOURCE_SUFFIXES"]

SOURCE_SUFFIXES = (".py", ".c", ".h")
CHANGED = "changed-on-disk"     # the code digest of a process whose sources changed after it started
_LOCK = threading.Lock()
_PLANT = {}                 # (pid, fmu, stat) -> plant digest
# the sources as this process first saw them: {path: (stat key, sha256)}, and their digest.
# Not per pid: a forked child runs the modules its parent loaded, so it has the parent's start.
_START = {}
_SEEN = {}                  # path -> (stat key, sha256) of the latest look (a hash per change)


def _package_dirs():
    return [package_dir(), Path(fmu_build.build.__file__).resolve().parent]


def _stat_key(st):
    # ctime changes with every write and cannot be set back (mtime can: touch -d, cp -p)
    return (st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)


def _walk(top, rel, files):
    with os.scandir(top) as it:
        entries = sorted(it, key=lambda e: e.name)
    for e in entries:
        if e.is_dir(follow_symlinks=False):
            if e.name != "__pycache__":
                _walk(e.path, f"{rel}{e.name}/", files)
        elif e.name.endswith(SOURCE_SUFFIXES):
            files[rel + e.name] = e.path


def _source_files():
    """{relative name: path} of the package trees' sources on disk (__pycache__ left out),
    and of every nwmr_cosim / fmu_build module loaded in this process from elsewhere."""
    files = {}
    for root in _package_dirs():
        _walk(str(root), f"{root.name}/", files)
    inside = set(files.values())
    for name, mod in list(sys.modules.items()):
        if name.startswith(("nwmr_cosim", "fmu_build")):
            f = getattr(mod, "__file__", None)
            if f and f not in inside and os.path.realpath(f) not in inside:
                files[f"loaded:{name}"] = f
    return files


def _hash(path):
    """(stat key, sha256) of one file, hashed only when its stat changed since the last look."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    key = _stat_key(st)
    seen = _SEEN.get(path)
    if seen is not None and seen[0] == key:
        return seen
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return None
    seen = (key, hashlib.sha256(data).hexdigest(), len(data))
    _SEEN[path] = seen
    return seen


def _digest_of(files):
    h = hashlib.sha256()
    for rel in sorted(files):
        got = files[rel]
        h.update(f"{rel}\0{'-' if got is None else got[2]}\0{'-' if got is None else got[1]}\0"
                 .encode())
    return h.hexdigest()


def code_digest():
    """sha256 (hex) of the sources of nwmr_cosim and fmu_build as this process runs them.

    Checked again at every call (every task: issue 28 item 2): the package trees on disk and
    every loaded module's file are compared, by (size, mtime, ctime, inode) and a hash of
    each file whose stat changed, with what this process saw at its first call. A worker
    imports modules lazily (a claims task imports claims.grid long after its first identity
    check), so a file edited on disk after the worker started would run edited code under the
    client's digest; such a process answers CHANGED + the digest on disk, which no client
    expects: it is refused for good (its loaded modules are the old ones), until the files are
    back as they were.

    Returns
    -------
    str
        64 hex digits, or CHANGED + ":" + 64 hex digits.
    """
    with _LOCK:
        files = {rel: _hash(path) for rel, path in _source_files().items()}
        now = _digest_of(files)
        if not _START:
            _START["digest"] = now
            _START["files"] = files
        if now == _START["digest"]:
            return now
        return f"{CHANGED}:{now}"


_MATHS = {}                 # pid -> maths digest


def _maths_arguments():
    # a fixed spread over the ranges the runs use (angles of a few turns, the terminal sliding
    # powers' bases and exponents): 4096 arguments a function tell the two glibc builds apart
    # (at about 0.1 % of arguments each, about 16 differing results a function)
    n = 4096
    u = [((i * 2654435761) % 4294967296) / 4294967296 for i in range(1, 4 * n + 1)]
    return u[:n], u[n:2 * n], u[2 * n:3 * n], u[3 * n:]


def maths_digest():
    """sha256 (16 hex digits) of this process's C maths library: sin, cos, atan and pow on
    4096 fixed arguments each, through Python's math module (the same libm, and the same
    build of it, as the FMUs loaded into this process).

    Returns
    -------
    str

    Examples
    --------
    >>> len(maths_digest())
    16
    """
    pid = os.getpid()
    hit = _MATHS.get(pid)
    if hit is None:
        a, b, c, d = _maths_arguments()
        h = hashlib.sha256()
        for values in ([math.sin(20.0 * x - 10.0) for x in a], [math.cos(20.0 * x - 10.0) for x in b],
                       [math.atan(40.0 * x - 20.0) for x in c],
                       [math.pow(4.0 * x + 1e-3, 2.0 * y) for x, y in zip(d, a)]):
            h.update(array("d", values).tobytes())
        hit = _MATHS[pid] = h.hexdigest()[:16]
    return hit


def _plant_digest(fmu):
    if fmu is None:
        stat = None
    else:
        try:
            st = os.stat(fmu)
            stat = (st.st_size, st.st_mtime_ns, st.st_ino)
        except OSError:
            return "unreadable"
    key = (os.getpid(), None if fmu is None else str(fmu), stat)
    with _LOCK:
        hit = _PLANT.get(key)
    if hit is None:
        hit = fmu_digest(fmu)
        with _LOCK:
            _PLANT[key] = hit
    return hit


def identity(fmu=None):
    """This process's identity for a run on the plant `fmu`.

    Parameters
    ----------
    fmu : str or path or None
        The plant FMU path of the config (None: the bundled plant).

    Returns
    -------
    dict
        {"version", "code", "plant", "maths"} (see the module docstring).
    """
    return {"version": __version__, "code": code_digest(),
            "plant": _plant_digest(None if fmu is None else str(fmu)), "maths": maths_digest()}


def digest(ident):
    """The short tag stored with every row and record: "<version>+<16 hex digits>".

    Parameters
    ----------
    ident : dict
        From `identity`.

    Returns
    -------
    str
    """
    text = json.dumps(ident, sort_keys=True)
    return f"{ident['version']}+{hashlib.sha256(text.encode()).hexdigest()[:16]}"


def _worker_address():
    try:
        from distributed import get_worker
        return get_worker().address
    except Exception:  # noqa: BLE001 - not in a dask worker (a test calling it directly)
        return f"{socket.gethostname()} pid {os.getpid()}"


def checked_call(fmu, expected, func, *args):
    """The dask task wrapper: prove this worker's identity, then run ``func(*args)``.

    Parameters
    ----------
    fmu : str or None
        The plant FMU of the run (None: bundled), as the client gave it.
    expected : dict
        The client's `identity`.
    func : callable
        The task (returns a dict: a sweep sample's result or a claims record).
    *args
        Its arguments.

    Returns
    -------
    dict
        ``{"refused": identity, "worker": address}`` without calling func when this worker's
        identity differs (a result, not an exception: dask would retry an exception on another
        worker and the refusal would go unseen); else func's dict with "provenance" set to
        ``digest(identity)``.
    """
    mine = identity(fmu)
    if mine != expected:
        return {"refused": mine, "worker": _worker_address()}
    out = func(*args)
    out["provenance"] = digest(mine)
    return out


def _differs(mine, theirs):
    if not isinstance(theirs, dict):
        return "it cannot report its code: an nwmr-cosim without code digests"
    parts = []
    changed = str(theirs.get("code")).startswith(CHANGED)
    if theirs.get("version") != mine["version"]:
        parts.append(f"version {theirs.get('version')} (here {mine['version']})")
    if theirs.get("code") != mine["code"] and not changed:
        parts.append(f"sources {str(theirs.get('code'))[:12]} (here {mine['code'][:12]})")
    if theirs.get("plant") != mine["plant"]:
        parts.append(f"plant {str(theirs.get('plant'))[:24]} (here {mine['plant'][:24]})")
    if theirs.get("maths") != mine.get("maths"):
        parts.append(f"C maths library {theirs.get('maths')} (here {mine.get('maths')}: another "
                     "CPU kind or C library rounds sin, cos, atan or pow differently)")
    text = "its " + ", ".join(parts) + " differ" if parts or not changed else ""
    if changed:     # its loaded modules are not the files on disk: restart it
        text = "its sources changed on disk after it started" + (f"; {text}" if text else "")
    return text or "its identity differs"


def refusal(what, worker, mine, theirs):
    """The one-line EnvironmentFailure for a worker that runs other code, another plant or
    another build of the C maths library.

    Parameters
    ----------
    what : str
        "sweep" or "claims".
    worker : str
        The worker's dask address.
    mine, theirs : dict
        The client's and the worker's `identity` (theirs: anything the worker sent).

    Returns
    -------
    EnvironmentFailure
    """
    only_maths = isinstance(theirs, dict) and all(
        theirs.get(k) == mine.get(k) for k in mine if k != "maths")
    if only_maths:      # same code and plant on another CPU kind or C library
        return EnvironmentFailure(
            f"{what}: worker {worker} refused: it computes with another C maths library "
            f"({_differs(mine, theirs)}); nothing it computed is stored; run the study on "
            "workers of one CPU kind and C library (those of the client), then run again with "
            "--resume", worker=worker)
    return EnvironmentFailure(
        f"{what}: worker {worker} refused: it does not run this client's code and plant "
        f"({_differs(mine, theirs)}); nothing it computed is stored; start every worker from the "
        f"same nwmr-cosim checkout and plant FMU, then run again with --resume", worker=worker)


def check_result(what, res, mine):
    """Raise `refusal` for a task result that says "refused", or whose provenance is not
    ``digest(mine)`` (a worker that skipped the check): such a result is never stored.

    Parameters
    ----------
    what : str
    res : dict
        A task's result.
    mine : dict
        The client's identity.

    Returns
    -------
    str
        The result's provenance digest (== digest(mine)).
    """
    if "refused" in res:
        raise refusal(what, res.get("worker", "?"), mine, res["refused"])
    if res.get("provenance") != digest(mine):
        raise refusal(what, res.get("worker", "?"), mine, None)
    return res["provenance"]


def check_workers(client, fmu, mine, timeout, what="sweep", answers=None):
    """Ask every worker the scheduler knows now for its identity, before any task is sent.

    The per-task check (`checked_call`) is the guarantee, also for workers that join later;
    this one refuses a wrong worker before the good ones have spent time, and gives the same
    line whichever worker the scheduler would have picked first.

    Parameters
    ----------
    client : distributed.Client
    fmu : str or None
    mine : dict
        The client's identity.
    timeout : float
        Seconds for all answers; workers that do not answer in time are left to the per-task
        check.
    what : str
    answers : dict or None
        {worker: identity} the workers gave moments ago (a LocalCluster's start,
        ``tasks.warm_worker``): used instead of asking again when every answer is one;
        otherwise (an exception, none) the workers are asked.

    Raises
    ------
    EnvironmentFailure
        A worker with another identity, or one that cannot compute it (an older nwmr-cosim).
    """
    if not answers or not all(isinstance(a, dict) for a in answers.values()):
        try:
            # Client.run has no timeout of its own; its coroutine under client.sync has
            answers = client.sync(client._run, identity, fmu, on_error="return",  # dask's Client._run: see above
                                  callback_timeout=timeout)
        except Exception:  # noqa: BLE001 - a timeout, a scheduler gone: the per-task check decides
            return
    for addr in sorted(answers):
        theirs = answers[addr]
        if theirs != mine:
            raise refusal(what, addr, mine, theirs if isinstance(theirs, dict) else None)


code_digest()     # this process's start: the sources it imports from now on are compared to it
