"""pandas for the result objects' ``to_pandas()``: an optional dependency, imported on first
use, so runs, workers and the FMUs that ship parts of the package never pay for it."""

from __future__ import annotations

__all__ = ["require_pandas"]


def require_pandas(what):
    """The pandas module, or a one-line ImportError naming `what` and the fix.

    Parameters
    ----------
    what : str
        The caller, as the user wrote it (e.g. "RunResult.to_pandas").

    Returns
    -------
    module
        pandas.

    Raises
    ------
    ImportError
        pandas is not installed (one line: ``pip install pandas``).

    Examples
    --------
    >>> require_pandas("RunResult.to_pandas").DataFrame({"t": [0.0]}).shape
    (1, 1)
    """
    try:
        import pandas  # optional: only to_pandas() needs it (~0.4 s to import)
    except ImportError:
        raise ImportError(f"{what}() needs pandas, which is not installed: "
                          "pip install pandas (or pip install nwmr-cosim[pandas])") from None
    return pandas
