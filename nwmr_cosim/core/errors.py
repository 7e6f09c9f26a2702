"""Exceptions that the command line turns into one-line messages, the names they use, and the
one refusal of a value out of its range (``out_of_range``, ``interval_text``).

The split follows python-control (``ControlArgument(TypeError)``, ``ControlDimension(ValueError)``):
``UserError`` is a ``ValueError``, ``UserTypeError`` (a value of the wrong type) is both a
``UserError`` and a ``TypeError``, so ``except nc.UserError`` catches every bad argument and
``except TypeError`` / ``except ValueError`` work as for the built-ins.

A message names an argument as the caller wrote it: ``arg("connect_timeout")`` is
``connect_timeout`` in Python and ``--connect-timeout`` while the command line runs
(``cli_spelling``), so one check serves both doors.

>>> from nwmr_cosim.core.errors import UserError, UserTypeError, arg, cli_spelling
>>> issubclass(UserError, ValueError), issubclass(UserTypeError, (UserError, TypeError))
(True, True)
>>> arg("connect_timeout")
'connect_timeout'
>>> with cli_spelling():
...     arg("connect_timeout"), arg("tls", "ca_file")
('--connect-timeout', '--tls-ca-file')
>>> arg("tls", "ca_file")
"tls['ca_file']"
"""

import contextlib
import math

# True while the command line runs (cli.main): arguments are then named by their flags. A
# process-wide flag, not a context variable: the checks also run in threads the command starts.
_CLI = [False]


@contextlib.contextmanager
def cli_spelling():
    """Name arguments by their command-line flags (``--samples``) inside the block."""
    before = _CLI[0]
    _CLI[0] = True
    try:
        yield
    finally:
        _CLI[0] = before


def arg(name, key=None):
    """An argument's name as the caller spelled it.

    Parameters
    ----------
    name : str
        The Python parameter name (``"connect_timeout"``).
    key : str, optional
        A key inside a dict argument (``arg("tls", "ca_file")``).

    Returns
    -------
    str
        ``connect_timeout`` / ``tls['ca_file']`` from Python, ``--connect-timeout`` /
        ``--tls-ca-file`` from the command line.
    """
    if _CLI[0]:
        return "--" + (name if key is None else f"{name}_{key}").replace("_", "-")
    return name if key is None else f"{name}[{key!r}]"


def given(name, value=True):
    """An argument with its value as the caller writes it: ``resume=True`` / ``--resume``,
    ``backend='python'`` / ``--backend python`` (for messages that say what to pass).

    >>> given("resume"), given("backend", "python")
    ('resume=True', "backend='python'")
    """
    if _CLI[0]:
        flag = "--" + name.replace("_", "-")
        return flag if value is True else f"{flag} {value}"
    return f"{name}={value!r}"


class UserError(ValueError):
    """Bad input from the user (a value out of range, an unknown name, a malformed file).

    The message is one line that names the thing and the allowed range (line breaks in it,
    e.g. from a path the user gave, and every other non-printable character are escaped:
    ``one_line``); the CLI prints it and exits with code 2, without a traceback. A
    ``ValueError``; ``UserTypeError`` is the wrong-type kind.

    Examples
    --------
    >>> msg = str(UserError("path = a" + chr(10) + "b does not exist"))
    >>> len(msg.splitlines()), msg
    (1, 'path = a\\\\nb does not exist')
    """

    def __init__(self, *messages):
        if len(messages) == 1 and isinstance(messages[0], str):
            messages = (one_line(messages[0]),)
        super().__init__(*messages)


def one_line(text):
    """text with every non-printable character but the space escaped as Python writes it
    (\\n, \\x85, \\u2028, ...): one line whatever it holds (issue 28: the fuzzing of the
    loaders found an unknown key "a<newline>b" over two lines).

    >>> one_line("a" + chr(10) + "b" + chr(0x2028) + "c d")
    'a\\\\nb\\\\u2028c d'
    """
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii")
                   for c in text)


class UserTypeError(UserError, TypeError):
    """A bad argument of the wrong type (a string where a number is needed, None for a path).

    Both a ``UserError`` (one line, exit 2) and a ``TypeError``, as python-control's
    ``ControlArgument``.

    Examples
    --------
    >>> import nwmr_cosim as nc
    >>> try:
    ...     nc.bundled_fmu("2")
    ... except TypeError as exc:
    ...     print(type(exc).__name__, isinstance(exc, nc.UserError))
    UserTypeError True
    """


class FMUError(RuntimeError):
    """An FMU call returned an error status.

    Attributes
    ----------
    log : str
        The text the FMU logged before and during the failing call.

    Examples
    --------
    >>> import nwmr_cosim as nc
    >>> err = nc.FMUError("fmi2DoStep returned error at t = 1 s", log="[ERROR] model: x diverged")
    >>> str(err), isinstance(err, RuntimeError)
    ('fmi2DoStep returned error at t = 1 s: [ERROR] model: x diverged', True)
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

    Examples
    --------
    >>> import nwmr_cosim as nc
    >>> err = nc.EnvironmentFailure("disk full", worker="host:12")
    >>> err.worker, isinstance(err, RuntimeError), isinstance(err, nc.UserError)
    ('host:12', True, False)
    """

    def __init__(self, message, worker=None):
        super().__init__(message)
        self.worker = worker


class NativeBuildError(UserError):
    """A traced controller's FMU cannot be built or cached on this machine (no compiler, the
    cache not writable): the machine's failure, not the scenario's. A UserError (exit 2) where
    the user runs it (`run`, `paper`, the sweep's check before any worker); on a sweep worker
    ``montecarlo.tasks.run_sample`` turns it into an EnvironmentFailure (not a sample's result)."""


@contextlib.contextmanager
def user_code(what):
    """A block that runs a user's code (a controller file's import, its constructor, its law):
    a ``SystemExit`` (``sys.exit(3)``) or another ``BaseException`` it raises becomes one
    UserError naming it, instead of ending the command with that code or a traceback.
    A Ctrl-C (KeyboardInterrupt) passes through; so does every ``Exception``, which the
    caller words itself.

    Parameters
    ----------
    what : str
        The code, for the message ("controller file 'my.py'").

    Raises
    ------
    UserError
        For a BaseException that is neither an Exception nor a KeyboardInterrupt.

    Examples
    --------
    >>> import sys
    >>> try:
    ...     with user_code("controller file 'my.py'"):
    ...         sys.exit(3)
    ... except UserError as exc:
    ...     print(exc)
    controller file 'my.py' raised SystemExit(3); allowed: a controller returns its values or raises an Exception, it never ends the process
    """
    try:
        yield
    except (Exception, KeyboardInterrupt, GeneratorExit):
        raise
    except BaseException as exc:  # noqa: BLE001 - SystemExit and user BaseException subclasses
        arg = exc.args[0] if len(exc.args) == 1 else ", ".join(map(repr, exc.args))
        raise UserError(f"{what} raised {type(exc).__name__}({arg}); allowed: a controller "
                        "returns its values or raises an Exception, it never ends the process") \
            from None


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
