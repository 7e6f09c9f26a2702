"""What the result objects' ``to_pandas()`` and ``plot()`` share: pandas (an optional
dependency, imported on first use, so runs, workers and the FMUs that ship parts of the package
never pay for it) and a matplotlib figure as python-control's ``ControlPlot``."""

from __future__ import annotations

import numpy as np

__all__ = ["require_pandas", "control_plot", "use_file_backend"]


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


def control_plot(fig):
    """A matplotlib figure as a ``control.ControlPlot``, what python-control's plots return.

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Returns
    -------
    control.ControlPlot
        ``.figure``, ``.axes`` (a 1 x n array of the figure's axes), ``.lines`` (per axes, the
        list of its lines).

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import matplotlib.pyplot as plt
    >>> fig, axs = plt.subplots(1, 2)
    >>> _ = axs[0].plot([0, 1], [1, 2])
    >>> cp = control_plot(fig)
    >>> cp.axes.shape, len(cp.lines[0, 0]), len(cp.lines[0, 1])
    ((1, 2), 1, 0)
    """
    import control as ct  # only with a figure: control costs ~0.5 s to import
    axes = np.empty((1, len(fig.axes)), dtype=object)
    lines = np.empty_like(axes)
    for i, ax in enumerate(fig.axes):
        axes[0, i] = ax
        lines[0, i] = list(ax.get_lines())
    return ct.ControlPlot(lines, axes, fig)


# backends that draw into a notebook: writing files must not switch them off
_NOTEBOOK_BACKENDS = ("inline", "ipympl", "nbagg", "widget")


def use_file_backend():
    """Draw on matplotlib's Agg backend, unless a notebook's backend is in use.

    The figure writers need no display (Agg), but ``matplotlib.use("Agg")`` in a Jupyter
    kernel would switch its inline backend off for the rest of the session, and every later
    ``plot()`` would show nothing. The backend is read without resolving it (no GUI import).

    Examples
    --------
    >>> use_file_backend()
    >>> import matplotlib
    >>> matplotlib.get_backend().lower() in ("agg", "module://matplotlib_inline.backend_inline")
    True
    """
    import matplotlib
    chosen = str(dict.__getitem__(matplotlib.rcParams, "backend")).lower()
    if not any(k in chosen for k in _NOTEBOOK_BACKENDS):
        matplotlib.use("Agg")
