"""The text progress bar of a study on stderr (sweeps count samples, claims maps runs)."""

from __future__ import annotations

import math
import sys
import time

__all__ = ["Progress"]


class Progress:
    """A text progress bar on stderr: items done (`unit`: "samples" of a sweep, "runs" of a
    claims map), failed runs, throughput, ETA."""

    def __init__(self, total, done=0, stream=None, enabled=True, label="sweep", unit="samples"):
        self.total, self.done, self.start_done = total, done, done
        self.unit = unit
        self.runs = self.failed = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.label = label
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._shown = None
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, runs, failed):
        self.done += 1
        self.runs += runs
        self.failed += failed
        now = time.perf_counter()
        if not self.enabled:
            return
        step = 0.1 if self.tty else 5.0
        if now - self._last >= step or self.done == self.total:
            self._last = now
            self._show(now)
            self._shown = self.done

    def line(self, now=None):
        now = time.perf_counter() if now is None else now
        dt = max(now - self.t0, 1e-9)
        rate = (self.done - self.start_done) / dt
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        w = 24
        fill = int(w * self.done / self.total) if self.total else w
        bar = "#" * fill + "-" * (w - fill)
        eta_s = f"{eta:5.0f} s" if math.isfinite(eta) else "    ? s"
        return (f"{self.label} [{bar}] {self.done}/{self.total} {self.unit} | {self.runs} runs, "
                f"{self.failed} failed | {self.runs / dt:.1f} runs/s | ETA {eta_s}")

    def _show(self, now):
        self.stream.write(("\r" + self.line(now)) if self.tty else (self.line(now) + "\n"))
        self.stream.flush()

    def close(self):
        if self.enabled:
            if self._shown != self.done:
                self._show(time.perf_counter())
            if self.tty:
                self.stream.write("\n")
            self.stream.flush()

    @property
    def elapsed(self):
        return time.perf_counter() - self.t0
