"""Exceptions that the command line turns into one-line messages, and the names they use.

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


class UserError(ValueError):
    """Bad input from the user (a value out of range, an unknown name, a malformed file).

    The message is one line that names the thing and the allowed range; the CLI prints it
    and exits with code 2, without a traceback. A ``ValueError``; ``UserTypeError`` is the
    wrong-type kind.
    """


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
