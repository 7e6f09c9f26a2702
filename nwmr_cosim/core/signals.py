"""SIGTERM handled like Ctrl-C: the command's `finally` blocks run (workers shut down, lock
released, semaphores freed) and the CLI prints one line instead of dying silently.

Both signals are also recorded (issue 21 item 9): Python drops an exception raised inside a
``__del__`` method or a weakref callback (it only prints "Exception ignored in ..."), so a
Ctrl-C whose KeyboardInterrupt lands there is lost. A dask Future's ``__del__`` runs in the
main thread after every result of a sweep, which is how a sweep once ran all its samples
after a Ctrl-C and exited 0. The wait loops call `raise_if_interrupted`, which raises a
recorded signal again.

``run_stoppable(fn, ...)`` runs a command whose work may sit in native code for a long time
(CasADi tracing and generating C, gcc compiling it: the export commands) in a forked child
process of its own process group with a private TMPDIR, while this process only waits. CasADi's
C++ calls can hold, and even lose, a signal that arrives during them (a Ctrl-C during its code
generation was gone, and the export ran to its end); the waiting parent always sees it. On
Ctrl-C or SIGTERM the parent asks the child to stop (SIGTERM: its ``finally`` blocks remove
partial files and kill its gcc), gives it STOP_GRACE seconds, then kills the child's whole
process group, removes the private TMPDIR with whatever was left in it, and raises
KeyboardInterrupt (the CLI's one line, exit 130).

Children die with their parent (issue 28 items 1, 3): a kill -9 of a command never leaves a
forked worker running (a `paper` run worker blocked on its result pipe held the output
directory's lock for half an hour; an export's child finished and wrote its FMU over a later
export's). ``die_with_parent`` asks the kernel for a signal when the parent dies (Linux
``prctl(PR_SET_PDEATHSIG)``; elsewhere a thread that polls the parent's pid), and exits at once
if the parent is already gone. SIGHUP (a closed terminal) is handled like SIGTERM.

Temporary folders carry their owner's pid (``pid_tempdir``): a process killed with kill -9
cannot remove its own, so the next one removes those of dead pids (``remove_stale_tempdirs``;
``remove_stale_tempdirs_aside`` does it in a forked child, beside this process's own work).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import os
import pickle
import shutil
import signal
import sys
import tempfile
import threading
import time

from .errors import EnvironmentFailure, UserError

__all__ = ["STOP_GRACE", "run_stoppable", "sigterm_as_interrupt", "raise_if_interrupted",
           "die_with_parent", "pid_alive", "pid_tempdir", "remove_stale_tempdirs",
           "remove_stale_tempdirs_aside", "sweep_aside", "ForkSafeRLock", "SWEEP_WAIT",
           "JOB_PREFIX"]

STOP_GRACE = 1.0        # s a child has to stop on its own before its process group is killed
SWEEP_WAIT = 5.0        # s this process waits at its exit for its remove_stale_tempdirs_aside
JOB_PREFIX = "nwmr_job_"   # run_stoppable's private TMPDIR: nwmr_job_<pid>-<random>
_PR_SET_PDEATHSIG = 1
_IN_CHILD = False

# the signal received while a sigterm_as_interrupt is active (outermost one resets it)
_STATE = {"depth": 0, "signal": None}


class _Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM (a KeyboardInterrupt, so cleanup is the same)."""


def raise_if_interrupted():
    """Raise again a SIGINT / SIGTERM received under `sigterm_as_interrupt` (KeyboardInterrupt,
    or its SIGTERM kind): for the loops that wait on work, so that an interrupt whose first
    KeyboardInterrupt Python dropped (inside a ``__del__``) still stops the command."""
    sig = _STATE["signal"]
    if sig == signal.SIGTERM:
        raise _Terminated("terminated (SIGTERM)")
    if sig is not None:
        raise KeyboardInterrupt


class sigterm_as_interrupt:
    """Context manager: while active, SIGTERM (and SIGHUP, a closed terminal: issue 28 item 3)
    raises KeyboardInterrupt in the main thread, and SIGTERM, SIGHUP and SIGINT are recorded for
    `raise_if_interrupted`. SIGINT keeps Python's behaviour (KeyboardInterrupt), and SIGINT and
    SIGHUP stay ignored when they were (a job started with `&`, `nohup`)."""

    def __enter__(self):
        self.old = self.old_int = self.old_hup = None
        self.pid = os.getpid()
        self.armed = threading.current_thread() is threading.main_thread()
        if self.armed:
            _STATE["depth"] += 1
            if _STATE["depth"] == 1:
                _STATE["signal"] = None
            self.old = signal.signal(signal.SIGTERM, self._raise)
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self.old_int = signal.signal(signal.SIGINT, self._interrupt)
            if hasattr(signal, "SIGHUP") and signal.getsignal(signal.SIGHUP) is signal.SIG_DFL:
                self.old_hup = signal.signal(signal.SIGHUP, self._raise)
        return self

    def _interrupt(self, signum, frame):
        if os.getpid() == self.pid:      # not in a forked worker that inherited the handler
            _STATE["signal"] = signum
        raise KeyboardInterrupt

    def _raise(self, signum, frame):
        if os.getpid() != self.pid:
            # a forked worker (multiprocessing pool) inherited the handler: its parent ends it
            # with SIGTERM (Pool.terminate); die as a worker would, without a traceback
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        _STATE["signal"] = signal.SIGTERM      # SIGHUP: the same stop
        raise _Terminated(f"terminated ({signal.Signals(signum).name})")

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
        if self.old_int is not None:
            signal.signal(signal.SIGINT, self.old_int)
        if self.old_hup is not None:
            signal.signal(signal.SIGHUP, self.old_hup)
        if self.armed:
            _STATE["depth"] -= 1
            if _STATE["depth"] == 0:
                _STATE["signal"] = None


def _stop_child(pid):
    """SIGTERM to the child, STOP_GRACE s to exit, then SIGKILL to its whole process group."""
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    end = time.monotonic() + STOP_GRACE
    done = False
    while time.monotonic() < end:
        try:
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                done = True
                break
        except ChildProcessError:
            done = True
            break
        time.sleep(0.02)
    for target in (lambda: os.killpg(pid, signal.SIGKILL), lambda: os.kill(pid, signal.SIGKILL)):
        try:                    # the group: anything the child started (gcc, cc1, as) too
            target()
        except (ProcessLookupError, PermissionError):
            pass
    if not done:
        try:
            os.waitpid(pid, 0)
        except ChildProcessError:
            pass


# ---- children that die with their parent; temporaries of dead pids ----------------------------

def pid_alive(pid):
    """Whether a process `pid` exists (a zombie counts: its parent has not reaped it yet)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:          # EPERM: someone else's live process
        return True
    return True


def _pdeathsig(sig):
    """prctl(PR_SET_PDEATHSIG, sig) on Linux; False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent, on_death, period=0.1):
    """A daemon thread that calls on_death() once `parent` is no longer this process's parent
    (it died: the child was handed to init or a subreaper)."""
    def watch():
        while os.getppid() == parent:
            time.sleep(period)
        on_death()
    threading.Thread(target=watch, name="nwmr-parent-watch", daemon=True).start()


def die_with_parent(parent, sig=signal.SIGKILL, watch=False):
    """In a forked child: receive `sig` when the parent `parent` (its pid, taken before the
    fork) dies, kill -9 included; exit at once if it is already gone (the race between the
    fork and this call).

    Parameters
    ----------
    parent : int
        The parent's pid, read in the parent before the fork (os.getppid() in the child would
        already be init's if the parent died before this call).
    sig : signal.Signals
        SIGKILL (a worker with nothing to clean up: its temporaries carry its pid, see
        `remove_stale_tempdirs`) or SIGTERM (a child whose ``finally`` blocks clean up).
    watch : bool
        Also start a thread that polls the parent (the signal can be held by native code;
        where prctl is missing it is the only way): it sends `sig` to this process.
    """
    ok = _pdeathsig(sig)
    if os.getppid() != parent:
        os._exit(1)             # the parent is gone already: nobody wants the result
    if watch or not ok:
        _watch_parent(parent, lambda: os.kill(os.getpid(), sig))


def pid_tempdir(prefix, dir=None):
    """mkdtemp named ``<prefix><pid>-<random>``: what `remove_stale_tempdirs` can tell apart.

    Parameters
    ----------
    prefix : str
    dir : path or None
        The parent folder (None: tempfile.gettempdir()).

    Returns
    -------
    str
    """
    return tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-", dir=dir)


def remove_stale_tempdirs(prefix, dir=None):
    """Remove the `pid_tempdir` folders of `prefix` whose process no longer exists (killed
    with kill -9, by the OOM killer: it could not remove them itself).

    Returns
    -------
    list of str
        The names removed.
    """
    tmp = dir or tempfile.gettempdir()
    try:
        names = os.listdir(tmp)
    except OSError:
        return []
    removed = []
    for name in names:
        if not name.startswith(prefix):
            continue
        pid = name[len(prefix):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not pid_alive(int(pid)):
            shutil.rmtree(os.path.join(tmp, name), ignore_errors=True)
            removed.append(name)
    return removed


class ForkSafeRLock:
    """A re-entrant lock that a forked child gets free when, at the fork, a thread of the
    parent other than the forking one held it: that thread does not exist in the child, so the
    lock would stay held for ever and the child's first ``with`` would wait for ever (a
    notebook that runs ``nc.run`` in one thread while ``nc.write_paper`` forks its run and
    figure workers in another). Held by the forking thread itself, it stays held in the child,
    which releases it as that thread would have. Use it as ``with LOCK:``."""

    def __init__(self):
        self._lock = threading.RLock()
        if hasattr(os, "register_at_fork"):
            os.register_at_fork(after_in_child=self._renew)

    def _renew(self):
        if self._lock.acquire(blocking=False):     # free, or the forking thread's own
            self._lock.release()
        else:
            self._lock = threading.RLock()

    def __enter__(self):
        self._lock.acquire()
        return self

    def __exit__(self, *exc):
        self._lock.release()
        return False


_SWEEPERS = []          # (owner pid, sweeper pid) of remove_stale_tempdirs_aside


def sweep_aside(on=True):
    """Let ``remove_stale_tempdirs_aside`` fork (`on`), for this process's life: the command
    (cli) turns it on; a library caller's process (a notebook) keeps the sweep in place and
    gets no hidden child that its own ``os.wait()`` could reap."""
    _ASIDE[0] = bool(on)


_ASIDE = [False]


def remove_stale_tempdirs_aside(prefix, dir=None):
    """`remove_stale_tempdirs` in a forked child, while this process goes on, when this process
    is the command (``sweep_aside``); here instead when it is not, when it has more than one
    thread (a fork then copies locks other threads may hold) or when it cannot fork.

    Listing the temp dir is the cost: with some 40,000 entries in /tmp (other programs'
    leftovers) it took 20-30 ms of CPU, which the first FMU extraction of every command paid
    before its own work (bench/bench_figures.py --command). The child closes the descriptors
    it inherited (no lock or pipe of this process outlives it: its standard streams go to
    /dev/null, so a caller reading the command's output does not wait for it), takes no signal
    handler of this process (they are blocked across the fork: a ^C then would have unwound
    this process's stack in the child), and this process waits for it at its exit, at most
    SWEEP_WAIT s, so the folders are gone once the command has ended.

    Parameters
    ----------
    prefix : str
    dir : path or None
        The parent folder (None: tempfile.gettempdir(), read here, before the fork).

    Returns
    -------
    int or None
        The child's pid, or None when the folders were removed here.
    """
    tmp = dir or tempfile.gettempdir()
    if not _ASIDE[0] or threading.active_count() != 1 or not hasattr(os, "fork"):
        remove_stale_tempdirs(prefix, tmp)
        return None
    caught = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, caught)
    try:
        pid = os.fork()
    except OSError:
        pid = None
    if pid == 0:                     # the child: the sweep, then out without any clean-up
        code = 1
        try:
            for sig in caught:
                signal.signal(sig, signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            null = os.open(os.devnull, os.O_RDWR)
            for fd in (0, 1, 2):
                os.dup2(null, fd)
            os.closerange(3, os.sysconf("SC_OPEN_MAX"))
            remove_stale_tempdirs(prefix, tmp)
            code = 0
        finally:
            os._exit(code)
    signal.pthread_sigmask(signal.SIG_SETMASK, blocked)   # a signal meanwhile arrives now
    if pid is None:
        remove_stale_tempdirs(prefix, tmp)
        return None
    if not _SWEEPERS:
        atexit.register(_reap_sweepers)
    _SWEEPERS.append((os.getpid(), pid))
    return pid


def _reap_sweepers(wait=None):
    """Wait (at most `wait` s, default SWEEP_WAIT) for this process's sweepers to end."""
    end = time.monotonic() + (SWEEP_WAIT if wait is None else wait)
    for owner, pid in list(_SWEEPERS):
        if owner != os.getpid():     # inherited over fork: not our child
            continue
        while True:
            try:
                done, _ = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                break
            if done or time.monotonic() > end:
                break
            time.sleep(0.002)
        _SWEEPERS.remove((owner, pid))


def _child(r, w, parent, tmp, fn, args, kwargs):
    """The forked child: run fn, send ("ok", value) or ("err", exception) down the pipe. When
    the parent dies (kill -9, SIGHUP of a terminal) the child gets SIGTERM (its ``finally``
    blocks kill its gcc and remove partial files); if that does not end it within STOP_GRACE
    (native code holding the signal) its watcher removes the private TMPDIR and kills its
    process group. It never writes a result its parent will not take."""
    global _IN_CHILD
    code = 0
    try:
        os.setpgid(0, 0)
        os.close(r)
        _IN_CHILD = True
        signal.signal(signal.SIGINT, signal.SIG_IGN)       # the parent decides, by SIGTERM
        signal.signal(signal.SIGTERM, _raise_terminated)
        if hasattr(signal, "SIGHUP"):
            signal.signal(signal.SIGHUP, _raise_terminated)

        def orphaned():
            if not deathsig:
                os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(STOP_GRACE)
            shutil.rmtree(tmp, ignore_errors=True)
            os.killpg(os.getpgid(0), signal.SIGKILL)

        deathsig = _pdeathsig(signal.SIGTERM)
        if os.getppid() != parent:
            os._exit(1)
        _watch_parent(parent, orphaned, period=0.05)
        os.environ["TMPDIR"] = tmp                          # gcc's temporaries too
        tempfile.tempdir = tmp
        try:
            out = ("ok", fn(*args, **kwargs))
        except (Exception, KeyboardInterrupt) as exc:  # sent to the parent, raised there
            out = ("err", exc)
        except BaseException as exc:  # noqa: BLE001 - sys.exit or a BaseException of code it ran
            out = ("err", UserError(_ended_itself(f"raised {type(exc).__name__}"
                                                  f"({', '.join(map(str, exc.args))})")))
        if os.getppid() != parent:
            code = 1                  # nobody reads: the private TMPDIR is ours to remove
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            try:
                data = pickle.dumps(out)
            except Exception:  # noqa: BLE001 - an exception that does not pickle: its text
                first = (str(out[1]).splitlines() or [""])[0]
                data = pickle.dumps(("err", UserError(f"{type(out[1]).__name__}: {first}")))
            view = memoryview(data)
            while view:       # the parent reads until EOF; dead, the write fails (EPIPE)
                view = view[os.write(w, view):]
    except BaseException:  # noqa: BLE001 - nothing may escape a forked child
        code = 1
    finally:
        for f in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):       # a closed stream: nothing to flush
                f.flush()
        os._exit(code)          # no atexit handlers, no finalisers of the parent's objects


def _ended_itself(how):
    return (f"the code this command ran (a user controller file?) {how} instead of returning "
            "or raising an Exception; allowed: a controller returns its values or raises an "
            "Exception, it never ends the process")


def _raise_terminated(signum, frame):
    # once: a second SIGTERM (the parent's stop after its death signal) must not cut the
    # cleanup of the first short; the parent's SIGKILL of the group is the backstop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
    raise _Terminated(f"terminated ({signal.Signals(signum).name})")


def run_stoppable(fn, *args, **kwargs):
    """fn(*args, **kwargs) in a forked child that Ctrl-C and SIGTERM stop within ~STOP_GRACE s.

    Parameters
    ----------
    fn : callable
        Runs in the child (a fork: nothing is pickled on the way in); its return value and
        any exception it raises are pickled back and returned / raised here.

    Returns
    -------
    object
        What fn returned.

    Raises
    ------
    KeyboardInterrupt
        On Ctrl-C, SIGTERM or SIGHUP: the child's process group is gone and its TMPDIR removed.
    EnvironmentFailure
        The child died without an answer (a crash in native code, the OOM killer).
    """
    if _IN_CHILD or not hasattr(os, "fork") or threading.active_count() > 1:
        # a fork of a process with other threads may inherit a lock one of them held (and
        # wait on it for ever): then in this process, with SIGTERM as Ctrl-C (the CLI has one
        # thread, so its exports always take the child)
        with sigterm_as_interrupt():
            return fn(*args, **kwargs)
    remove_stale_tempdirs(JOB_PREFIX)       # of exports killed with kill -9 before
    tmp = pid_tempdir(JOB_PREFIX)
    try:
        with sigterm_as_interrupt():
            r, w = os.pipe()
            parent = os.getpid()
            pid = os.fork()
            if pid == 0:
                _child(r, w, parent, tmp, fn, args, kwargs)
            os.close(w)
            try:
                try:
                    os.setpgid(pid, pid)       # also here: no window before the child does it
                except (PermissionError, ProcessLookupError):
                    pass
                chunks = []
                while True:
                    b = os.read(r, 1 << 16)
                    if not b:
                        break
                    chunks.append(b)
                _, status = os.waitpid(pid, 0)
            except BaseException:
                _stop_child(pid)
                raise
            finally:
                os.close(r)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if not chunks:
        if os.WIFEXITED(status):      # our child always answers: the code it ran called os._exit
            raise UserError(_ended_itself(f"called os._exit({os.WEXITSTATUS(status)})"))
        how = f"signal {signal.Signals(os.WTERMSIG(status)).name}"
        raise EnvironmentFailure(f"the worker process of this command died ({how}) without "
                                 "an answer")
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "err":
        raise value
    return value
