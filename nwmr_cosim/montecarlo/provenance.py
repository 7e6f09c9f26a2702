"""What code and which plant produced a result, and the check that a dask worker runs the same
as the client (issue 21, item 1).

A worker started from another checkout (an edited gain default, an edited plant equation) that
joins the scheduler computes other numbers under the same config; nothing in the task or its
result would show it. So each worker proves, before it runs anything, that its identity

    {"version": core.version.__version__,
     "code":    sha256 of every .py, .c and .h file of the nwmr_cosim and fmu_build packages
                it imports (relative path, size and bytes; __pycache__ left out),
     "plant":   plant.fmu_digest of the plant FMU it will load (the bundled plant's source
                digest, or the sha256 of the FMU file at the config's path on that machine)}

equals the client's; a worker that differs is refused (one line naming its address, exit 1)
and nothing it computed is stored. Every stored row (results.csv) and record (runs.jsonl)
carries ``digest(identity)``, and a resume refuses rows with another one.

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
import os
import socket
import threading
from pathlib import Path

import fmu_build.build

from ..core.errors import EnvironmentFailure
from ..core.version import __version__, package_dir
from ..fmi.plant import fmu_digest

__all__ = ["identity", "digest", "code_digest", "checked_call", "check_result", "check_workers",
           "refusal", "SOURCE_SUFFIXES"]

SOURCE_SUFFIXES = (".py", ".c", ".h")
_LOCK = threading.Lock()
_CODE = {}                  # pid -> code digest (the files this process imported from)
_PLANT = {}                 # (pid, fmu, stat) -> plant digest


def _package_dirs():
    return [package_dir(), Path(fmu_build.build.__file__).resolve().parent]


def code_digest():
    """sha256 (hex) of the sources of nwmr_cosim and fmu_build as this process imports them.

    Returns
    -------
    str
        64 hex digits; computed once per process (the modules it runs are the ones it imported
        at start, not files edited later).
    """
    pid = os.getpid()
    with _LOCK:
        if pid not in _CODE:
            h = hashlib.sha256()
            for root in _package_dirs():
                files = sorted(p for p in root.rglob("*") if p.suffix in SOURCE_SUFFIXES
                               and "__pycache__" not in p.parts and p.is_file())
                for p in files:
                    data = p.read_bytes()
                    rel = f"{root.name}/{p.relative_to(root).as_posix()}"
                    h.update(f"{rel}\0{len(data)}\0".encode() + data)
            _CODE[pid] = h.hexdigest()
        return _CODE[pid]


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
        {"version", "code", "plant"} (see the module docstring).
    """
    return {"version": __version__, "code": code_digest(),
            "plant": _plant_digest(None if fmu is None else str(fmu))}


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
    if theirs.get("version") != mine["version"]:
        parts.append(f"version {theirs.get('version')} (here {mine['version']})")
    if theirs.get("code") != mine["code"]:
        parts.append(f"sources {str(theirs.get('code'))[:12]} (here {mine['code'][:12]})")
    if theirs.get("plant") != mine["plant"]:
        parts.append(f"plant {str(theirs.get('plant'))[:24]} (here {mine['plant'][:24]})")
    return "its " + ", ".join(parts or ["identity"]) + " differ"


def refusal(what, worker, mine, theirs):
    """The one-line EnvironmentFailure for a worker that runs other code or another plant.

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


def check_workers(client, fmu, mine, timeout, what="sweep"):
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

    Raises
    ------
    EnvironmentFailure
        A worker with another identity, or one that cannot compute it (an older nwmr-cosim).
    """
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
