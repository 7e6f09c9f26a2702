"""Small pieces shared by the controllers: parameter checks, sat (55), sig, nominal inversion.

Every controller holds its gains as plain floats (no numpy in the per-step path) and stores the
last call's internals as one tuple, turned into a dict only when ``diagnostics()`` is called.
"""

from __future__ import annotations

import math

from ..errors import UserError

__all__ = ["ControllerBase", "check_range", "check_vector", "check_choice", "sat", "sig",
           "sgn", "nominal_torques"]


def _fmt(value):
    if isinstance(value, (tuple, list)):
        return "(" + ", ".join(_fmt(v) for v in value) + ")"
    return repr(value)


def _describe(lo, hi, lo_open, hi_open):
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    return " and ".join(parts) if parts else "a finite number"


def _in_range(f, lo, hi, lo_open, hi_open):
    if not math.isfinite(f):
        return False
    if lo is not None and (f <= lo if lo_open else f < lo):
        return False
    if hi is not None and (f >= hi if hi_open else f > hi):
        return False
    return True


def check_range(name, value, lo=None, hi=None, lo_open=True, hi_open=True):
    """value as float if lo <(=) value <(=) hi, else UserError naming name and the range."""
    allowed = _describe(lo, hi, lo_open, hi_open)
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: {allowed}") from None
    if isinstance(value, bool) or not _in_range(f, lo, hi, lo_open, hi_open):
        raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: {allowed}")
    return f


def check_vector(name, value, n, lo=None, hi=None, lo_open=True, hi_open=True):
    """Tuple of n floats (a scalar is broadcast), each in the range, else UserError.

    Used for the diagonal matrices of the paper (alpha = diag(7, 7) is given as (7, 7)).
    """
    allowed = f"{n} values, each {_describe(lo, hi, lo_open, hi_open)}"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        vals = (value,) * n
    else:
        try:
            vals = tuple(value)
        except TypeError:
            raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: {allowed}") from None
    if len(vals) != n:
        raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: {allowed}")
    out = []
    for v in vals:
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: {allowed}") from None
        if isinstance(v, bool) or not _in_range(f, lo, hi, lo_open, hi_open):
            raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: {allowed}")
        out.append(f)
    return tuple(out)


def check_choice(name, value, choices):
    """value if it is one of choices (strings), else UserError listing them."""
    if value not in choices:
        raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: "
                        + ", ".join(repr(c) for c in choices))
    return value


def sgn(x):
    """sign(x) with sgn(0) = 0."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def sat(x, layer):
    """(55): sgn(x) outside the boundary layer |x| > layer, x / layer inside it."""
    if x > layer:
        return 1.0
    if x < -layer:
        return -1.0
    return x / layer


def sig(x, a):
    """sig(x)^a = |x|^a sgn(x) (the paper's notation, Sect. 1)."""
    if x > 0.0:
        return x ** a
    if x < 0.0:
        return -((-x) ** a)
    return 0.0


def nominal_torques(a1, a2, m0, I0, r, b):
    """tau = B^-1 M0 a: wheel torques (N.m) giving z' = a (m/s^2, rad/s^2) on the nominal (11).

    B = (1/r) [[1, 1], [b, -b]] so B^-1 = (r / 2b) [[b, 1], [b, -1]].
    """
    f = m0 * a1
    n = I0 * a2 / b
    return 0.5 * r * (f + n), 0.5 * r * (f - n)


class ControllerBase:
    """What every controller shares: name, period, nominal model, reset, diagnostics.

    Subclasses set ``name``, ``DIAGNOSTICS`` (names of the tuple stored in ``self._last`` by
    ``step``) and implement ``_reset_state`` and ``step``.
    """

    name = "controller"
    DIAGNOSTICS: tuple = ()

    def _init_common(self, m0, I0, r, b, period):
        self.m0 = check_range("m0", m0, 0.0)
        self.I0 = check_range("I0", I0, 0.0)
        self.r = check_range("r", r, 0.0)
        self.b = check_range("b", b, 0.0)
        self.period = check_range("period", period, 0.0)
        self._last = None

    def reset(self):
        """Back to the initial internal state (integrators, estimates, diagnostics)."""
        self._last = None
        self._reset_state()

    def _reset_state(self):
        pass

    def diagnostics(self):
        """dict[str, float] of the last step's internals (NaN before the first step)."""
        if self._last is None:
            return dict.fromkeys(self.DIAGNOSTICS, math.nan)
        return dict(zip(self.DIAGNOSTICS, self._last))

    def params(self):
        """The constructor parameters as a dict (for reports and round trips)."""
        return {k: getattr(self, k) for k in self.PARAMS}

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.params().items())})"
