"""Exceptions that the command line turns into one-line messages."""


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
