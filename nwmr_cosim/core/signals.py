"""SIGTERM handled like Ctrl-C: the command's `finally` blocks run (workers shut down, lock
released, semaphores freed) and the CLI prints one line instead of dying silently.

Both signals are also recorded (issue 21 item 9): Python drops an exception raised inside a
``__del__`` method or a weakref callback (it only prints "Exception ignored in ..."), so a
Ctrl-C whose KeyboardInterrupt lands there is lost. A dask Future's ``__del__`` runs in the
main thread after every result of a sweep, which is how a sweep once ran all its samples
after a Ctrl-C and exited 0. The wait loops call `raise_if_interrupted`, which raises a
recorded signal again.
"""

from __future__ import annotations

import os
import signal
import threading

__all__ = ["sigterm_as_interrupt", "raise_if_interrupted"]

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
