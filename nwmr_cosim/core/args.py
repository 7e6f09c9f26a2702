"""The checks of the front door's arguments: one line naming the parameter as the caller wrote it.

Each public function checks its own arguments with these before it does any work, so a bad
argument is one ``UserError`` (a wrong type: ``UserTypeError``, also a ``TypeError``) naming
``duration`` from Python and ``--duration`` from the command line (``errors.arg``), never an
exception from deep inside. Empty lists, NaN, infinities and out-of-range values are refused.

>>> from nwmr_cosim.core import args
>>> args.real("duration", 2, lo=0.0, lo_open=True)
2.0
>>> args.real("duration", float("nan"), lo=0.0)
Traceback (most recent call last):
...
nwmr_cosim.core.errors.UserError: duration = nan is not allowed (NaN is not a number); allowed: a finite number >= 0
>>> args.integer("workers", "2", 1, 256)
Traceback (most recent call last):
...
nwmr_cosim.core.errors.UserTypeError: workers = '2' is not an integer; allowed: an integer in [1, 256]
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from .errors import UserError, UserTypeError, arg, interval_text, out_of_range  # noqa: F401 - arg: re-exported for the checks

__all__ = ["real", "number", "integer", "choice", "flag", "path", "text", "reals", "optional", "shown", "refuse", "is_real", "arg"]


def shown(value, limit=60):
    """repr(value) cut to one short line (a hostile argument may be long or hold newlines)."""
    try:
        r = repr(value)
    except Exception:          # a user object whose __repr__ fails is still named by its type
        r = f"<{type(value).__name__}>"
    r = r.replace("\n", "\\n").replace("\r", "\\r")
    return r if len(r) <= limit else r[:limit - 3] + "..."


def is_real(v):
    """True for an int or float (not bool) or a numpy real scalar."""
    return _is_real(v)


def _is_real(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) or (
        type(v).__module__ == "numpy" and hasattr(v, "dtype") and v.dtype.kind in "iuf"
        and getattr(v, "ndim", 1) == 0)


def real(name, value, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False, unit="", key=None):
    """value as a finite float in the interval, else UserError (UserTypeError: not a number)."""
    return number(arg(name, key), value, lo, hi, lo_open, hi_open, unit=unit)


def number(label, value, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False, unit="",
           integer=False, allowed=None):
    """The one check of a real (or, `integer`, an int) in an interval, named by `label` as
    given: ``real`` names a Python parameter (``arg``), a scenario file its key
    (``plant.m``, ``scenario.rules.num``), a controller its gain (``controllers.base``).

    Parameters
    ----------
    label : str
        What the message calls the value, spelled as the caller wrote it.
    value
        An int or float (not bool) or a numpy real scalar; integer: an int or numpy integer.
    lo, hi : float
        The bounds (infinite: none on that side); lo_open / hi_open exclude the bound itself.
    unit : str
        Appended to the range in the message.
    integer : bool
        Only integers, returned as int (an int beyond the double range is out of range).
    allowed : str or None
        The message's range text instead of ``interval_text`` (the controllers' gains keep
        the wording of the FMUs that declare the same ranges).

    Returns
    -------
    float or int

    Raises
    ------
    UserTypeError
        Not a number (not an integer); also a TypeError.
    UserError
        NaN, infinite or outside the interval.

    Examples
    --------
    >>> number("plant.m", 4, 0.0, 100.0, lo_open=True)
    4.0
    >>> number("seed", 2.0, 0, 10, integer=True)
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserTypeError: seed = 2.0 is not an integer; allowed: [0, 10]
    """
    # the range's text only for a message: a scenario's validation checks ~15 numbers that pass
    def rng():
        return allowed or interval_text(lo, hi, lo_open, hi_open) + (f" {unit}" if unit else "")
    if integer:
        if isinstance(value, bool) or not (isinstance(value, int) or (
                _is_real(value) and type(value).__module__ == "numpy" and value.dtype.kind in "iu")):
            raise UserTypeError(f"{label} = {shown(value)} is not an integer; allowed: {rng()}")
    elif not _is_real(value):
        raise UserTypeError(f"{label} = {shown(value)} is not a number; allowed: {rng()}")
    try:
        f = float(value)
    except OverflowError:          # an int beyond the double range (TOML integers are unbounded)
        f = math.inf
    if not math.isfinite(f) or f < lo or f > hi or (lo_open and f == lo) or (hi_open and f == hi):
        raise out_of_range(label, f if math.isnan(f) else value, rng())
    return int(value) if integer else f


def integer(name, value, lo, hi, note=""):
    """value as an int in [lo, hi], else UserError (UserTypeError: not an integer)."""
    allowed = f"allowed: an integer in [{lo:g}, {hi:g}]{note}"
    if isinstance(value, bool) or not (isinstance(value, int) or (
            _is_real(value) and float(value).is_integer() and not isinstance(value, float))):
        raise UserTypeError(f"{arg(name)} = {shown(value)} is not an integer; {allowed}")
    if not lo <= value <= hi:
        raise UserError(f"{arg(name)} = {shown(value)} is out of range; {allowed}")
    return int(value)


def choice(name, value, choices):
    """value if it is one of choices, else UserError listing them (UserTypeError: another
    type than the choices', e.g. "2" for 2)."""
    allowed = ", ".join(str(c) for c in choices)
    kinds = {type(c) for c in choices}
    if isinstance(value, bool) or not isinstance(value, tuple(kinds)):
        raise UserTypeError(f"{arg(name)} = {shown(value)} is not a "
                            f"{' or '.join(sorted(k.__name__ for k in kinds))}; allowed: {allowed}")
    if value not in choices:
        raise UserError(f"{arg(name)} = {shown(value)} is unknown; allowed: {allowed}")
    return value


def flag(name, value):
    """value if it is True or False, else UserTypeError."""
    if not isinstance(value, bool):
        raise UserTypeError(f"{arg(name)} = {shown(value)} is not a bool; allowed: True or False")
    return value


def text(name, value, allowed="a string"):
    """value if it is a non-empty str, else UserError naming what is allowed."""
    if not isinstance(value, str):
        raise UserTypeError(f"{arg(name)} = {shown(value)} is not a string; allowed: {allowed}")
    if not value.strip():
        raise UserError(f"{arg(name)} = {shown(value)} is empty; allowed: {allowed}")
    return value


def path(name, value, what="a path"):
    """value as a Path (a str or os.PathLike, not empty, no NUL), else UserError."""
    if not isinstance(value, (str, os.PathLike)):
        raise UserTypeError(f"{arg(name)} = {shown(value)} is not a path; allowed: {what} "
                            "(str or pathlib.Path)")
    s = os.fspath(value)
    if not isinstance(s, str):
        raise UserTypeError(f"{arg(name)} = {shown(value)} is not a path; allowed: {what} "
                            "(str or pathlib.Path)")
    if not s or "\x00" in s:
        raise UserError(f"{arg(name)} = {shown(value)} is not a valid path; allowed: {what}")
    return Path(s)


def reals(name, value, lo=-math.inf, hi=math.inf, lo_open=False, unit="", maximum=1000):
    """A non-empty list or tuple of finite floats in the interval, as a list."""
    rng = interval_text(lo, hi, lo_open, False) + (f" {unit}" if unit else "")
    allowed = f"allowed: a non-empty list of numbers, each {rng}"
    if _is_real(value) or isinstance(value, (str, bytes, dict, set)) or not hasattr(value, "__len__"):
        raise UserTypeError(f"{arg(name)} = {shown(value)} is not a list of numbers; {allowed}")
    items = list(value)
    if not items:
        raise UserError(f"{arg(name)} = {shown(value)} is empty; {allowed}")
    if len(items) > maximum:
        raise UserError(f"{arg(name)} holds {len(items)} values; allowed: at most {maximum}")
    out = []
    for v in items:
        if not _is_real(v):
            raise UserTypeError(f"{arg(name)} = {shown(value)} holds {shown(v, 30)}, not a number; "
                                f"{allowed}")
        f = float(v)
        if not math.isfinite(f) or f < lo or f > hi or (lo_open and f == lo):
            raise UserError(f"{arg(name)} = {shown(value)} holds {shown(v, 30)}, out of range; "
                            f"{allowed}")
        out.append(f)
    return out


def optional(check, name, value, *a, **kw):
    """None, or check(name, value, ...)."""
    return None if value is None else check(name, value, *a, **kw)


def refuse(name, value, why):
    """A UserError naming the argument, for a rule these helpers do not cover."""
    return UserError(f"{arg(name)} = {shown(value)} {why}")
