"""SIGTERM handled like Ctrl-C: the command's `finally` blocks run (workers shut down, lock
released, semaphores freed) and the CLI prints one line instead of dying silently."""

from __future__ import annotations

import os
import signal
import threading

__all__ = ["sigterm_as_interrupt"]


class _Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM (a KeyboardInterrupt, so cleanup is the same)."""


class sigterm_as_interrupt:
    """Context manager: while active, SIGTERM raises KeyboardInterrupt in the main thread."""

    def __enter__(self):
        self.old = None
        self.pid = os.getpid()
        if threading.current_thread() is threading.main_thread():
            self.old = signal.signal(signal.SIGTERM, self._raise)
        return self

    def _raise(self, signum, frame):
        if os.getpid() != self.pid:
            # a forked worker (multiprocessing pool) inherited the handler: its parent ends it
            # with SIGTERM (Pool.terminate); die as a worker would, without a traceback
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise _Terminated("terminated (SIGTERM)")

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
