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
"""

from __future__ import annotations

import contextlib
import os
import pickle
import shutil
import signal
import sys
import tempfile
import threading
import time

from .errors import EnvironmentFailure

__all__ = ["STOP_GRACE", "run_stoppable", "sigterm_as_interrupt", "raise_if_interrupted"]

STOP_GRACE = 1.0        # s a child has to stop on its own before its process group is killed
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
    """Context manager: while active, SIGTERM raises KeyboardInterrupt in the main thread, and
    both SIGTERM and SIGINT are recorded for `raise_if_interrupted`. SIGINT keeps Python's
    behaviour (KeyboardInterrupt), and stays ignored when it was (a job started with `&`)."""

    def __enter__(self):
        self.old = self.old_int = None
        self.pid = os.getpid()
        self.armed = threading.current_thread() is threading.main_thread()
        if self.armed:
            _STATE["depth"] += 1
            if _STATE["depth"] == 1:
                _STATE["signal"] = None
            self.old = signal.signal(signal.SIGTERM, self._raise)
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self.old_int = signal.signal(signal.SIGINT, self._interrupt)
        return self

    def _interrupt(self, signum, frame):
        if os.getpid() == self.pid:      # not in a forked worker that inherited the handler
            _STATE["signal"] = signum
        raise KeyboardInterrupt

    def _raise(self, signum, frame):
        if os.getpid() != self.pid:
            # a forked worker (multiprocessing pool) inherited the handler: its parent ends it
            # with SIGTERM (Pool.terminate); die as a worker would, without a traceback
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        _STATE["signal"] = signum
        raise _Terminated("terminated (SIGTERM)")

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
        if self.old_int is not None:
            signal.signal(signal.SIGINT, self.old_int)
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


def _child(r, w, tmp, fn, args, kwargs):
    """The forked child: run fn, send ("ok", value) or ("err", exception) down the pipe."""
    global _IN_CHILD
    code = 0
    try:
        os.setpgid(0, 0)
        os.close(r)
        _IN_CHILD = True
        signal.signal(signal.SIGINT, signal.SIG_IGN)       # the parent decides, by SIGTERM
        signal.signal(signal.SIGTERM, _raise_terminated)
        os.environ["TMPDIR"] = tmp                          # gcc's temporaries too
        tempfile.tempdir = tmp
        try:
            out = ("ok", fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - sent to the parent, raised there
            out = ("err", exc)
        try:
            data = pickle.dumps(out)
        except Exception:  # noqa: BLE001 - an exception that does not pickle: its text
            data = pickle.dumps(("err", RuntimeError(f"{type(out[1]).__name__}: {out[1]}")))
        view = memoryview(data)
        while view:
            view = view[os.write(w, view):]
    except BaseException:  # noqa: BLE001 - nothing may escape a forked child
        code = 1
    finally:
        for f in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):       # a closed stream: nothing to flush
                f.flush()
        os._exit(code)          # no atexit handlers, no finalisers of the parent's objects


def _raise_terminated(signum, frame):
    raise _Terminated("terminated (SIGTERM)")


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
        On Ctrl-C or SIGTERM: the child's process group is gone and its TMPDIR removed.
    EnvironmentFailure
        The child died without an answer (a crash in native code, the OOM killer).
    """
    if _IN_CHILD or not hasattr(os, "fork") or threading.active_count() > 1:
        # a fork of a process with other threads may inherit a lock one of them held (and
        # wait on it for ever): then in this process, with SIGTERM as Ctrl-C (the CLI has one
        # thread, so its exports always take the child)
        with sigterm_as_interrupt():
            return fn(*args, **kwargs)
    tmp = tempfile.mkdtemp(prefix="nwmr_job_")
    try:
        with sigterm_as_interrupt():
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:
                _child(r, w, tmp, fn, args, kwargs)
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
        how = (f"signal {signal.Signals(os.WTERMSIG(status)).name}" if os.WIFSIGNALED(status)
               else f"exit code {os.WEXITSTATUS(status)}")
        raise EnvironmentFailure(f"the worker process of this command died ({how}) without "
                                 "an answer")
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "err":
        raise value
    return value
