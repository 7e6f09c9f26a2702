"""Exceptions that the command line turns into one-line messages, and the one refusal of a
value out of its range (``out_of_range``, ``interval_text``)."""

import math


class UserError(Exception):
    """Bad input from the user (a value out of range, an unknown name, a malformed file).

    The message is one line that names the thing and the allowed range; the CLI prints it
    and exits with code 2, without a traceback.
    """


class FMUError(RuntimeError):
    """An FMU call returned an error status.

    Attributes
    ----------
    log : str
        The text the FMU logged before and during the failing call.
    """

    def __init__(self, message, log=""):
        super().__init__(message if not log else f"{message}: {log.strip()}")
        self.log = log


class EnvironmentFailure(RuntimeError):
    """The machine, not the input, failed: the plant FMU cannot be built or loaded on a worker,
    an import fails, a worker is lost, an output file cannot be written (disk full).

    Never recorded as a sample's result; the CLI prints the one-line message and exits with
    code 1 (a resume runs what was not recorded).

    Attributes
    ----------
    worker : str or None
        The worker it happened on ("host:pid", a dask address) or None.
    """

    def __init__(self, message, worker=None):
        super().__init__(message)
        self.worker = worker


class NativeBuildError(UserError):
    """A traced controller's FMU cannot be built or cached on this machine (no compiler, the
    cache not writable): the machine's failure, not the scenario's. A UserError (exit 2) where
    the user runs it (`run`, `paper`, the sweep's check before any worker); on a sweep worker
    ``montecarlo.execute.run_sample`` turns it into an EnvironmentFailure (not a sample's result)."""


def interval_text(lo, hi, lo_open=False, hi_open=False):
    """The allowed range in a message: "[0, 100]", "(0, 1e+04]"; an infinite bound is left out
    (">= 0", "<= 5", "a finite number"), never printed as "[-inf, inf]".

    Examples
    --------
    >>> interval_text(0.0, 100.0, lo_open=True), interval_text(-math.inf, math.inf)
    ('(0, 100]', 'a finite number')
    >>> interval_text(0.0, math.inf)
    'a finite number >= 0'
    """
    low, high = lo is not None and math.isfinite(lo), hi is not None and math.isfinite(hi)
    if low and high:
        return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if low:
        return f"a finite number {'>' if lo_open else '>='} {lo:g}"
    if high:
        return f"a finite number {'<' if hi_open else '<='} {hi:g}"
    return "a finite number"


def out_of_range(name, value, allowed):
    """The UserError of name = value outside `allowed` (a text); NaN is named as such (it lies
    in no range: "nan is out of range; allowed: [-inf, inf]" read as a contradiction)."""
    if isinstance(value, float) and math.isnan(value):
        return UserError(f"{name} = nan is not allowed (NaN is not a number); allowed: {allowed}")
    return UserError(f"{name} = {value!r} is out of range; allowed: {allowed}")
