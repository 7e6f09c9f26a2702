"""The disturbance signals F_d(t) (N) and T_d(t) (N.m) of a scenario, as a source object.

One definition serves the Python master (``scenario.scenario.disturbance_signals`` samples it at
t_n = n h) and the disturbance FMU of an SSP export (``export.fmus.export_disturbance``), so
both apply the same numbers to the plant. No dependency beyond the standard library and
``ops`` (the pythonfmu FMU ships a copy of both; the native FMU is traced from ``sample``).

A disturbance is (kind, channel, amplitude, t_start, t_end, frequency):
  kind "halfsine": amplitude * |sin(2 pi frequency t)| for t_start <= t <= t_end (the
  paper's shock (61)); "step" / "constant": amplitude for t_start <= t <= t_end;
  channel "F_d", "T_d" or "both". The window edges have a tolerance of 1e-9 s, so a sample
  time computed as n h is inside the window it should be.

Examples
--------
>>> src = DisturbanceSource(kinds=("halfsine",), channels=("both",), amplitude=(6.0,),
...                         t_start=(12.0,), t_end=(12.5,), frequency=(1.0,))
>>> src.sample(12.25)                  # (F_d in N, T_d in N.m)
(6.0, 6.0)
"""

from __future__ import annotations

import math

from ..core.ops import FLOAT

__all__ = ["DisturbanceSource", "disturbance_value", "KINDS", "CHANNELS", "WINDOW_TOLERANCE"]

KINDS = ("halfsine", "step", "constant")
CHANNELS = ("F_d", "T_d", "both")
WINDOW_TOLERANCE = 1e-9     # s


def disturbance_value(kind, amplitude, t_start, t_end, frequency, t, o=FLOAT):
    """Value of one disturbance at time t (s); 0 outside [t_start, t_end].

    kind is a constant (fixed at trace time); o: ops namespace (FLOAT, or SX when traced).
    """
    if kind == "halfsine":
        val = amplitude * abs(o.sin(2.0 * math.pi * frequency * t))
    else:
        val = amplitude if o is not FLOAT else float(amplitude)
    where = o.where
    return where(t >= t_start - WINDOW_TOLERANCE,
                 where(t <= t_end + WINDOW_TOLERANCE, val, 0.0), 0.0)


class DisturbanceSource:
    """F_d(t), T_d(t) of several disturbances (summed per channel, in the order given).

    Args (one entry per disturbance; messages number them from 1, like the FMU's
    ``amplitude[1]`` ...):
        kinds: "halfsine", "step" or "constant"; channels: "F_d", "T_d" or "both";
        amplitude: N (F_d) or N.m (T_d); t_start, t_end: s (t_end may be inf);
        frequency: Hz (halfsine only).
    """

    name = "disturbance"

    def __init__(self, kinds=(), channels=(), amplitude=(), t_start=(), t_end=(), frequency=()):
        n = len(kinds)
        cols = {"channels": channels, "amplitude": amplitude, "t_start": t_start,
                "t_end": t_end, "frequency": frequency}
        for k, v in cols.items():
            if len(v) != n:
                raise ValueError(f"{k} has {len(v)} entries; allowed: {n}, one per disturbance")
        for i, (kd, ch) in enumerate(zip(kinds, channels)):
            if kd not in KINDS:
                raise ValueError(f"kinds[{i + 1}] = {kd!r} is unknown; allowed: {', '.join(KINDS)}")
            if ch not in CHANNELS:
                raise ValueError(f"channels[{i + 1}] = {ch!r} is unknown; allowed: {', '.join(CHANNELS)}")
            if not t_end[i] >= t_start[i]:
                raise ValueError(f"t_end[{i + 1}] = {t_end[i]!r} is out of range; allowed: >= "
                                 f"t_start[{i + 1}] = {t_start[i]!r}")
        self.items = [tuple(x) for x in zip(kinds, channels, amplitude, t_start, t_end, frequency)]

    def sample(self, t, o=FLOAT):
        """(F_d, T_d) at time t (s); o: ops namespace (FLOAT, or SX when traced)."""
        F = T = 0.0
        for kind, ch, a, t0, t1, f in self.items:
            val = disturbance_value(kind, a, t0, t1, f, t, o)
            if ch in ("F_d", "both"):
                F += val
            if ch in ("T_d", "both"):
                T += val
        return F, T

    def params(self):
        cols = list(zip(*self.items)) if self.items else [()] * 6
        return dict(zip(("kinds", "channels", "amplitude", "t_start", "t_end", "frequency"),
                        (tuple(c) for c in cols)))
