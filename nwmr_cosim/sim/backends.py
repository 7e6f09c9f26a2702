"""The controller backends of paper, run, sweep and claims by name, with nothing of them loaded:
checking a name and describing a backend in the result files must not load the native
backend's modules (CasADi's code generation, the FMU builders: about 40 ms of every
Python-backend command's start; ``sim.native_controllers`` is the native backend itself).
"""

from __future__ import annotations

from ..core import args

__all__ = ["BACKENDS", "check_backend", "describe"]

BACKENDS = ("python", "native")


def check_backend(backend):
    """The backend name, or UserError naming the allowed ones.

    Parameters
    ----------
    backend : str

    Returns
    -------
    str
    """
    return args.choice("backend", backend, BACKENDS)


def describe(backend, fmus=None, fmi_version=2):
    """The ``controller_backend`` entry of metrics_extra.json / the report.

    Parameters
    ----------
    backend : str
    fmus : dict or None
        {controller: FMU path} (native).
    fmi_version : int

    Returns
    -------
    dict
    """
    if backend == "python":
        return {"name": "python", "what": "the Python controllers (nwmr_cosim.controllers)"}
    return {"name": "native", "fmi_version": int(fmi_version),
            "what": "native C generated from the Python controllers by CasADi (codegen): each "
                    "run of the bundled plant in one C call through the closed-loop FMU "
                    "(sim.whole_run), else the controller FMUs below in the master loop",
            "fmus": dict(fmus or {})}
