"""Small pieces shared by the controllers: parameter ranges and checks, nominal inversion.

Every controller holds its gains as plain floats (no numpy in the per-step path) and stores the
last call's internals as one tuple, turned into a dict only when ``diagnostics()`` is called.
sgn, sat (55) and sig are the ops layer's primitives (``nwmr_cosim.core.ops``), re-exported here.

Parameter ranges: each class has ONE table ``RANGES`` (name -> ``Range``); the constructor
checks every numeric parameter against it (``ControllerBase._check``) and the native-FMU
description (``nwmr_cosim.export.codegen``) declares the same ranges, so an FMU refuses exactly
what the Python constructor refuses.

Examples
--------
>>> from nwmr_cosim.controllers.base import check_range
>>> check_range("k", 2.0, lo=0.0)
2.0
>>> check_range("k", -1.0, lo=0.0)
Traceback (most recent call last):
    ...
nwmr_cosim.core.errors.UserError: ...
"""

from __future__ import annotations

import copy
import math
from typing import NamedTuple

from ..core import args
from ..core.errors import UserError, UserTypeError
from ..core.ops import FLOAT, sat, sgn, sig

__all__ = ["ControllerBase", "Range", "COMMON_RANGES", "check_param", "check_range",
           "check_vector", "check_choice", "sat", "sig", "sgn", "nominal_torques"]


class Range(NamedTuple):
    """Valid range of one parameter: n values (None: a scalar), each lo <(=) value <(=) hi.

    lo / hi None: unbounded on that side; lo_open / hi_open: that bound itself excluded.
    """
    n: int | None = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = True
    hi_open: bool = True


def positive(n=None):
    """Range > 0 (n values if n)."""
    return Range(n, 0.0)


def nonnegative(n=None):
    """Range >= 0 (n values if n)."""
    return Range(n, 0.0, None, False)


# the nominal model (11) and the sample period, shared by every controller
COMMON_RANGES = {"m0": positive(), "I0": positive(), "r": positive(), "b": positive(),
                 "period": positive()}


def check_param(name, value, rng):
    """value checked against Range rng: a float (scalar) or a tuple of rng.n floats."""
    if rng.n is None:
        return check_range(name, value, rng.lo, rng.hi, rng.lo_open, rng.hi_open)
    return check_vector(name, value, rng.n, rng.lo, rng.hi, rng.lo_open, rng.hi_open)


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
    """value as float if lo <(=) value <(=) hi, else UserError naming name and the range
    (``core.args.number``; UserTypeError: not a number). The range is worded as the native
    FMUs word the same range ("> 0 and <= 10")."""
    return args.number(name, value, -math.inf if lo is None else lo, math.inf if hi is None else hi,
                       lo_open and lo is not None, hi_open and hi is not None,
                       allowed=_describe(lo, hi, lo_open, hi_open))


def check_vector(name, value, n, lo=None, hi=None, lo_open=True, hi_open=True):
    """Tuple of n floats (a scalar is broadcast), each in the range, else UserError
    (UserTypeError: not numbers).

    Used for the diagonal matrices of the paper (alpha = diag(7, 7) is given as (7, 7)).
    """
    allowed = f"{n} values, each {_describe(lo, hi, lo_open, hi_open)}"
    if args.is_real(value):
        vals = (value,) * n
    elif isinstance(value, (str, bytes, dict, set)) or not hasattr(value, "__iter__"):
        raise UserTypeError(f"{name} = {_fmt(value)} is not {n} numbers; allowed: {allowed}")
    else:
        vals = tuple(value)
    if len(vals) != n:
        raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: {allowed}")
    out = []
    for v in vals:
        if not args.is_real(v):
            raise UserTypeError(f"{name} = {_fmt(value)} holds {args.shown(v, 30)}, not a number; "
                                f"allowed: {allowed}")
        try:
            f = float(v)
        except OverflowError:      # an int beyond the double range
            f = math.inf
        if not _in_range(f, lo, hi, lo_open, hi_open):
            raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: {allowed}")
        out.append(f)
    return tuple(out)


def check_choice(name, value, choices):
    """value if it is one of choices (strings), else UserError listing them."""
    if value not in choices:
        raise UserError(f"{name} = {_fmt(value)} is out of range; allowed: "
                        + ", ".join(repr(c) for c in choices))
    return value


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
    RANGES: dict = COMMON_RANGES
    # names of the discrete state carried between samples, as a flat vector (get_x / set_x):
    # what a native FMU keeps in its state
    STATE_VARS: tuple = ()
    # the math namespace of step(): ops.FLOAT here; codegen traces with ops.SX
    ops = FLOAT

    def _check(self, name, value):
        """value checked against this class's RANGES[name] (UserError naming name, range)."""
        return check_param(name, value, self.RANGES[name])

    def _init_common(self, m0, I0, r, b, period):
        self.m0 = self._check("m0", m0)
        self.I0 = self._check("I0", I0)
        self.r = self._check("r", r)
        self.b = self._check("b", b)
        self.period = self._check("period", period)
        self._last = None
        # an instance attribute (not only the class default): CPython 3.11 specialises that
        # lookup, a class attribute read through the instance costs ~10 % of a CKC step
        self.ops = FLOAT

    def __getstate__(self):
        # the ops namespace is a module (not picklable): a float controller is rebuilt with
        # FLOAT; a traced (SX) copy is never pickled
        st = self.__dict__.copy()
        st.pop("ops", None)
        return st

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.ops = FLOAT

    def get_x(self):
        """The discrete state as a flat list in STATE_VARS order (PI integrators first)."""
        pi = getattr(self, "pi", None)
        return [pi.int_v, pi.int_w] if pi is not None else []

    def set_x(self, xs):
        """Set the discrete state from a flat sequence in STATE_VARS order."""
        pi = getattr(self, "pi", None)
        if pi is not None:
            pi.int_v, pi.int_w = xs[0], xs[1]

    def bind_parameter(self, name, value):
        """Set a numeric parameter without checks (codegen binds symbols), in the nested
        PI loop too when it has that parameter."""
        setattr(self, name, value)
        pi = getattr(self, "pi", None)
        if pi is not None and name in pi.RANGES:
            setattr(pi, name, value)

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

    # names of the mutable internal state a subclass keeps (beside a nested PI loop ``pi``)
    STATE: tuple = ()

    def get_state(self):
        """The internal state (integrators, estimates, last diagnostics) as a plain dict."""
        st = {k: copy.deepcopy(getattr(self, k)) for k in self.STATE}
        st["_last"] = self._last
        st["x"] = list(self.get_x())        # the flat discrete state (user controllers)
        pi = getattr(self, "pi", None)
        if pi is not None:
            st["pi"] = pi.get_state()
        return st

    def set_state(self, state):
        """Restore a state returned by ``get_state`` (of a controller of the same class)."""
        for k in self.STATE:
            setattr(self, k, copy.deepcopy(state[k]))
        self._last = state["_last"]
        if "pi" in state:
            self.pi.set_state(state["pi"])
        if "x" in state:
            self.set_x(list(state["x"]))

    def retuned(self, **changes):
        """A new controller with some parameters changed and the internal state carried over.

        The new values go through the constructor's range checks (UserError naming the
        parameter). Integrators and estimates continue from where they are: this is what a
        gain change during a run means (tunable parameters of an exported FMU). A changed
        initial value such as AFNTSMDC's ``c_hat0`` therefore takes effect at the next reset.

        Parameters
        ----------
        **changes
            Parameter name -> new value (the constructor's units and ranges).

        Returns
        -------
        ControllerBase
            A new controller of the same class.

        Examples
        --------
        >>> from nwmr_cosim.controllers import CKC
        >>> c = CKC()
        >>> c2 = c.retuned(ke1=2.0)          # same integrator state, new gain
        >>> c2.ke1, c2.get_x() == c.get_x()
        (2.0, True)
        """
        unknown = sorted(set(changes) - set(self.PARAMS))
        if unknown:
            raise UserError(f"{type(self).__name__} has no parameter {', '.join(unknown)}; "
                            f"allowed: {', '.join(self.PARAMS)}")
        new = type(self)(**{**self.params(), **changes})
        new.set_state(self.get_state())
        return new

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.params().items())})"
