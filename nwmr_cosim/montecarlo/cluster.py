"""Talking to dask with bounded waits: connect to a scheduler (a raw handshake probe first,
since dask's own client waits forever on a silent socket), iterate finished futures while
checking that some worker is still alive, cancel what is left, shut a LocalCluster down.

Every wait here has a limit (issue 12): a port that does not speak dask, a scheduler without
workers, all workers leaving mid-run each end in one line (UserError: exit 2 for a bad
address; EnvironmentFailure: exit 1 for a cluster that cannot do the work).
"""

from __future__ import annotations

import atexit
import logging
import multiprocessing
import os
import signal
from contextlib import contextmanager
import socket
import subprocess
import sys
import threading
import time
from urllib.parse import urlsplit

from ..core import args
from ..core.errors import EnvironmentFailure, UserError, UserTypeError, arg
from ..core.signals import raise_if_interrupted
from .security import dask_greeting, probe_tls, speaks_tls

__all__ = ["DEFAULT_CONNECT_TIMEOUT", "LOCAL_CLUSTER_CONFIG", "short_line", "run_on_workers", "leave_quickly", "connect_scheduler", "probe_scheduler", "completed",
           "cancel_quietly", "sigint_ignored", "close_cluster", "scheduler_loss_is_failure", "client_lost",
           "mute_dask_logs", "restore_dask_logs"]


DEFAULT_CONNECT_TIMEOUT = 15.0     # s: TCP connect + dask handshake, and the wait for workers

# The dask settings of the LocalClusters the studies start (issue 29). A task is a batch of C
# calls (~0.25 s); dask's statistical profiler (a stack sample every 10 ms in each worker), its
# 20 ms event-loop tick and 100 ms memory monitor, and the 0.5 s system monitor cost about 3 %
# of a core in each worker and as much again in this process, which hosts the scheduler and
# the nannies (an idle one-worker cluster: 0.095 s of main-process and 0.093 s of worker CPU
# in 3 s, against 0.018 and 0.011 with these; bench/bench_studies.py --workers measures the
# studies). On a machine with one core per worker that CPU is taken from the workers. None of
# them is read by the studies; the nanny's memory limit still acts (once a second).
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
}


def short_line(text, limit=2000):
    """`text` (any object, as str) on one line, its runs of white space one space, cut to
    `limit` characters ("..." at the end when cut): a reason in a results row, a worker's
    error in a message."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[:limit - 3] + "..."


def _probe_dask(address, timeout, security=None):
    """Connect to a tcp:// address and read the scheduler's first (handshake) message within
    `timeout` s. A dask server speaks first; a silent socket, an HTTP server (waiting for a
    request) or an SSH banner (read as an absurd frame length) is refused here, because
    dask's own client waits forever on the first and tries to allocate exabytes on the last."""
    if "://" not in address:
        address = "tcp://" + address
    u = urlsplit(address)
    if u.scheme == "tls" and security is not None:
        return probe_tls(address, security, timeout)
    if u.scheme != "tcp":
        return            # other transports (ucx, inproc): left to dask's own timeout
    what = f"{arg('scheduler')} {address}"
    try:
        host, port = u.hostname, u.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise UserError(f"{what} is malformed; allowed: tcp://HOST:PORT (e.g. tcp://10.0.0.5:8786)")
    deadline = time.monotonic() + timeout

    def left():
        t = deadline - time.monotonic()
        if t <= 0:
            raise socket.timeout()
        return t

    try:
        with socket.create_connection((host, port), timeout=timeout) as s:
            n = dask_greeting(s, left)
            if n is None:
                raise UserError(f"{what} does not speak the dask protocol; give the scheduler's "
                                "address, usually port 8786, not the dashboard's 8787")
    except UserError:
        raise
    except socket.timeout:
        if speaks_tls(host, port, min(2.0, timeout)):     # a TLS server is silent until hello
            raise UserError(f"{what} speaks TLS, not plain TCP; use tls://{host}:{port} with "
                            f"{arg('tls', 'ca_file')}, {arg('tls', 'cert')} and {arg('tls', 'key')} (docs/sweep.md, "
                            "\"Security\")") from None
        raise UserError(f"{what}: no dask handshake within {timeout:g} s (a silent port, or not "
                        "a dask scheduler: the dashboard is 8787, the scheduler usually 8786); "
                        f"{arg('connect_timeout')} sets the limit") from None
    except OSError as exc:
        raise UserError(f"{what}: cannot connect ({exc.strerror or exc}); start one with "
                        "`dask scheduler` and workers with `dask worker ADDRESS`") from None


def probe_scheduler(address, timeout=DEFAULT_CONNECT_TIMEOUT, security=None):
    """Check, within `timeout` s, that a dask scheduler answers at `address` (the handshake of
    ``connect_scheduler``, nothing kept open): so a sweep or claims map can refuse an address
    where nothing answers before it creates its output folder (issue 21). UserError if not;
    "sequential" and None are not addresses and pass."""
    if address and address != "sequential":
        _probe_dask(address, timeout, security)


def connect_scheduler(address, timeout=DEFAULT_CONNECT_TIMEOUT, security=None):
    """A dask Client on an existing scheduler, with bounded waits.

    Parameters
    ----------
    address : str
        tcp://HOST:PORT or tls://HOST:PORT of a dask scheduler.
    timeout : float
        Seconds for the TCP connection and the dask handshake, and again for the first worker.
    security : distributed.Security or None
        For tls:// (``montecarlo.security.scheduler_security``): mutual TLS; None: dask's default.

    Returns
    -------
    distributed.Client

    Raises
    ------
    UserError
        Nothing listens there, or it is not a dask scheduler (exit 2).
    EnvironmentFailure
        The scheduler has no workers within the timeout (exit 1).
    """
    from dask.distributed import Client
    _probe_dask(address, timeout, security)
    try:
        client = Client(address, timeout=f"{timeout}s", security=security)
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, a protocol error
        raise UserError(f"{arg('scheduler')} {address}: cannot connect ({short_line(exc, 300)})") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except Exception:  # noqa: BLE001 - dask raises TimeoutError (asyncio's or the builtin)
        client.close()
        raise EnvironmentFailure(f"{arg('scheduler')} {address}: no workers joined within {timeout:g} s; "
                                 "start some with `dask worker ADDRESS --nthreads 1`") from None
    return client


def _workers_alive(client, timeout):
    """Number of workers the scheduler knows now (0 when it cannot be asked within timeout)."""
    try:
        return len(client.nthreads(callback_timeout=timeout))
    except Exception:  # noqa: BLE001 - a scheduler that went away has no workers for us
        return 0


def completed(client, ac, limit, what="sweep"):
    """The futures of a dask ``as_completed`` as they finish (it may grow meanwhile), with the
    wait bounded: when no worker has been alive for more than `limit` s (all left or were
    killed, the scheduler went away) the tasks would wait forever in dask's "no-worker" state,
    so stop instead.

    Parameters
    ----------
    client : distributed.Client
    ac : distributed.as_completed
    limit : float
        Seconds without any worker before giving up (the connect timeout).
    what : str
        The command, for the message.

    Yields
    ------
    distributed.Future

    Raises
    ------
    EnvironmentFailure
        No worker for `limit` s (exit 1); what was recorded stays, a resume runs the rest.
    """
    since, check = None, 0.0
    while not ac.is_empty():
        raise_if_interrupted()         # a Ctrl-C whose KeyboardInterrupt a __del__ swallowed
        if client_lost(client):
            raise _lost_scheduler(what)
        batch = ac.next_batch(block=False)
        if batch:
            yield from batch
            continue
        now = time.monotonic()
        if now >= check:               # ask the scheduler twice a second, not at every poll
            check = now + 0.5
            if _workers_alive(client, max(limit, 1.0)):
                since = None
            elif since is None:
                since = now
            elif now - since > limit:
                raise EnvironmentFailure(
                    f"{what}: no dask worker has been alive for {limit:g} s (all workers left or "
                    f"were killed); the results recorded so far are kept, `--resume` runs the "
                    f"rest once workers are back")
        # woken by the next finished future (as_completed notifies its thread_condition after
        # queueing it: no wake-up is lost), at the latest after 0.1 s for the checks above. A
        # sleep of 20 ms between polls left each result waiting 10 ms on average (the last one
        # in the runs' time) and woke this process 50 times a second (issue 29)
        with ac.thread_condition:
            if not ac.has_ready():
                ac.thread_condition.wait(timeout=0.1)


def client_lost(client):
    """True once the client's link to the scheduler is gone (killed, shut down, unreachable):
    dask keeps trying to reconnect in the background, but the tasks of this call are lost."""
    return getattr(client, "status", "running") in ("closing", "closed", "connecting", "failed")


def _lost_scheduler(what):
    return EnvironmentFailure(
        f"{what}: the connection to the dask scheduler was lost mid-run (the scheduler stopped "
        f"or the network failed); the results recorded so far are kept, `--resume` runs the "
        f"rest once a scheduler is back")


# dask logs a broken or closing connection as a traceback, each module on a logger of its own
# (dask's config gives some of them a level, so muting "distributed" alone does not reach them)
_DASK_LOGGERS = ("distributed", "distributed.client", "distributed.core", "distributed.batched",
                 "distributed.comm", "distributed.utils", "distributed.worker", "distributed.nanny")


def mute_dask_logs():
    """Raise dask's loggers to CRITICAL; return their levels for ``restore_dask_logs``."""
    saved = [(lg, lg.level) for lg in map(logging.getLogger, _DASK_LOGGERS)]
    for lg, _ in saved:
        lg.setLevel(logging.CRITICAL)
    return saved


def restore_dask_logs(saved):
    for lg, level in saved:
        lg.setLevel(level)


@contextmanager
def scheduler_loss_is_failure(client, what="sweep"):
    """Turn dask's errors of a lost scheduler (``ClosedClientError`` from a submit,
    ``CommClosedError``, the futures' ``CancelledError``) into one EnvironmentFailure (exit 1,
    one line): the machine failed, not the input, and nothing of it is recorded as a result.
    An error while the client is still connected passes through unchanged.

    Dask logs the broken connection as a traceback before it raises, and again while the
    client shuts down: its loggers are muted for the block, and stay muted after a loss (the
    shutdown that follows is noise), so the command's own line is all the user sees.
    """
    saved = mute_dask_logs()
    lost = False
    try:
        yield
    except (EnvironmentFailure, UserError, KeyboardInterrupt):
        raise
    except Exception as exc:
        if client_lost(client) or type(exc).__name__ in ("ClosedClientError", "CommClosedError"):
            lost = True
            raise _lost_scheduler(what) from None
        raise
    finally:
        if not lost:
            restore_dask_logs(saved)


def cancel_quietly(client, futures):
    """Cancel the futures still pending (an exception is leaving the results loop): the
    scheduler then stops sending work to the workers that are about to be shut down."""
    try:
        client.cancel([f for f in futures if not f.done()], force=True)
    except Exception:  # noqa: BLE001 - a scheduler already gone has nothing left to cancel
        pass


def run_on_workers(client, func, *args, timeout=DEFAULT_CONNECT_TIMEOUT):
    """func(*args) on every worker the scheduler knows now, within `timeout` s: {address:
    result or the exception}, or {} when the call itself fails (a timeout, a lost scheduler:
    the tasks that follow report what is wrong)."""
    try:
        # Client.run has no timeout of its own; its coroutine under client.sync has
        return client.sync(client._run, func, *args, on_error="return",  # dask's Client._run: see above
                           callback_timeout=timeout)
    except Exception:  # noqa: BLE001 - see the docstring
        return {}


def leave_quickly(dask_worker=None):
    """Run on a worker of this process's own LocalCluster (``run_on_workers``): once the
    worker has closed normally, its process ends with ``os._exit(0)`` at the start of the
    interpreter's exit instead of tearing the interpreter down module by module.

    That teardown (numpy, CasADi, fmpy, dask: a few thousand objects) took 0.15-0.45 s of CPU a
    worker, while the nanny and the command waited on it: two workers on two cores ended
    0.24-0.48 s after the last result, one 0.16-0.26 s (a cluster close, measured ad hoc
    2026-12-22, load about 2.5; with this 0.03-0.09 s). A worker's own exit work is done
    before: multiprocessing's finalizers (the FMUs' extraction folders are removed there,
    ``fmi.instance``) and the join of its threads run before ``atexit``, and the instances
    still open are only memory. A worker that did not close normally (status not "closed")
    exits as Python does. Never for workers of an existing scheduler: their process is not
    ours to end.

    Parameters
    ----------
    dask_worker : distributed.Worker
        Given by ``Client.run`` (a function with this argument gets the worker it runs on).

    Returns
    -------
    int
        This worker's pid.
    """
    worker = dask_worker

    def leave():
        if getattr(getattr(worker, "status", None), "name", "") != "closed":
            return
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed stream has nothing to flush
                pass
        os._exit(0)

    atexit.register(leave)      # last registered, first run: before the teardown
    return os.getpid()


def close_cluster(cluster):
    """Close a LocalCluster (its nannies terminate, then kill, a worker stuck in a task); a
    worker process still alive when that fails is killed, so the command ends with its one
    line and never waits on it."""
    pids = set()
    for nanny in getattr(cluster, "workers", {}).values():   # this cluster's processes only
        pid = getattr(getattr(getattr(nanny, "process", None), "process", None), "pid", None)
        if pid:
            pids.add(pid)
    procs = [p for p in multiprocessing.active_children() if p.pid in pids]
    try:
        cluster.close()
    except Exception:  # noqa: BLE001 - TimeoutError, a comm error: fall through to the kill
        pass
    for p in procs:
        p.join(timeout=0.5)
        if p.is_alive():
            p.kill()
            p.join(timeout=5)


def study_options(workers=None, scheduler=None, connect_timeout=None, tls=None, resume=False):
    """The options every study (sweep, claims map) shares, checked at the door.

    Returns
    -------
    (workers, scheduler, connect_timeout, tls, resume)
        workers an int in [0, 256] or None, scheduler a non-empty str or None,
        connect_timeout a float in (0, 3600] s or None, tls None or a dict of the keys
        ca_file, cert, key (paths or None), resume a bool.

    Raises
    ------
    UserError
        One line naming the argument (``arg``: Python's name, the flag under the CLI).
    """
    workers = args.optional(args.integer, "workers", workers, 0, 256, " (0: in this process)")
    if scheduler is not None:
        args.text("scheduler", scheduler, "tcp://HOST:PORT, tls://HOST:PORT or 'sequential'")
    connect_timeout = args.optional(args.real, "connect_timeout", connect_timeout, 0.0, 3600.0,
                                    lo_open=True, unit="s")
    if tls is not None:
        if not isinstance(tls, dict):
            raise UserTypeError(f"tls = {args.shown(tls)} is not a dict; allowed: None or "
                                "{'ca_file': PEM, 'cert': PEM, 'key': PEM} (None entries: dask's "
                                "configuration)")
        unknown = [k for k in tls if k not in ("ca_file", "cert", "key")]
        if unknown:
            raise UserError(f"tls = {args.shown(tls)} has the unknown key {args.shown(unknown[0])}; "
                            "allowed: ca_file, cert, key")
        tls = {k: args.optional(args.path, "tls", v, "a PEM file") for k, v in tls.items()}
        tls = {k: None if v is None else str(v) for k, v in tls.items()}
    resume = args.flag("resume", resume)
    return workers, scheduler, connect_timeout, tls, resume


GUARD_HINT = ('put the script\'s code under `if __name__ == "__main__":` (docs/python.md, '
              '"Studies")')


class script_kept_from_workers:
    """While a LocalCluster lives, its worker processes do not run the caller's script.

    dask starts local workers with multiprocessing's spawn (or forkserver) method, which
    re-imports ``__main__`` from its file (or module name) in every new worker, and so runs a
    script's top level again: a script without ``if __name__ == "__main__":`` that clears its
    output folder first deleted the live sweep's folder (issue 27). The tasks are this
    package's functions, never the script's, so the workers need nothing from it: for the
    cluster's lifetime (a worker restarted mid-study is spawned too) ``__main__`` shows spawn
    neither its file nor its module name, and each worker starts from a bare ``__main__``.

    A call from a process that is itself re-running a script's top level for its parent (a
    user's own spawn without the guard) is refused with one line saying what to add.
    """

    def __init__(self, what="sweep"):
        self.what = what
        self.main, self.saved = None, {}

    def __enter__(self):
        main = sys.modules.get("__main__")
        if (main is not None and getattr(main, "__name__", None) == "__mp_main__"
                and multiprocessing.parent_process() is not None):
            raise UserError(f"{self.what} with a local cluster was started by a process that "
                            "re-runs the script's top level for its parent (multiprocessing "
                            f"spawn); {GUARD_HINT}")
        if main is not None:
            self.main = main
            self.saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if k in main.__dict__}
            main.__dict__.pop("__file__", None)
            main.__spec__ = None        # spawn reads getattr(__main__.__spec__, "name", None)
        return self

    def __exit__(self, *exc):
        main, self.main = self.main, None
        if main is not None:
            main.__dict__.pop("__file__", None)
            main.__dict__.pop("__spec__", None)
            main.__dict__.update(self.saved)
            if "__spec__" not in self.saved:
                main.__spec__ = None


class sigint_ignored:
    """SIGINT ignored while worker processes are started (they inherit SIG_IGN), so Ctrl-C
    reaches only this process, which shuts the cluster down: no traceback from every worker.

    This process ignores SIGINT too meanwhile (a LocalCluster start takes 1-2 s, more under
    load): a Ctrl-C then was discarded and the sweep ran to its end (issue 21 item 9). A
    Ctrl-C goes to the terminal's whole process group, so a sentinel child started before
    (a `sleep`, SIGINT at its default) witnesses it: when it died of SIGINT, leaving the
    block raises KeyboardInterrupt (the caller closes what it started)."""

    def __enter__(self):
        self.old = self.sentinel = None
        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGINT) not in (signal.SIG_IGN, None):
                self.sentinel = _sentinel()
            self.old = signal.signal(signal.SIGINT, signal.SIG_IGN)
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGINT, self.old)
        if self.sentinel is not None:
            p, self.sentinel = self.sentinel, None
            seen = p.poll() == -signal.SIGINT
            if p.returncode is None:
                p.kill()
            p.wait(5)
            if seen and exc[0] is None:
                raise KeyboardInterrupt


_SENTINEL = ("import os, sys, time\n"
             "end = time.monotonic() + 3600\n"
             "while os.getppid() == int(sys.argv[1]) and time.monotonic() < end:\n"
             "    time.sleep(0.2)\n")


def _sentinel():
    """A child in this process group whose only job is to die of SIGINT (None if none starts)."""
    try:
        # sys.executable, not `sleep`: present wherever this runs; -S -I: no site, no user code
        # it ends with its parent too (a kill -9 of the command must leave no process behind;
        # issue 28): it polls its parent's pid, given as its argument, for at most an hour
        return subprocess.Popen([sys.executable, "-S", "-I", "-c", _SENTINEL, str(os.getpid())],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, close_fds=True)
    except OSError:
        return None


# -- the driver ----------------------------------------------------------------------------------
