"""Controllers, reference trajectories and disturbance sources exported as co-simulation FMUs.

    export_controller("AFNTSMDC", "AFNTSMDC.fmu", rho=0.7)   # native FMI 2.0, paper defaults
    export_controller("CKC", "CKC3.fmu", fmi_version=3)      # native FMI 3.0
    export_controller("examples/kanayama_torque.py:KanayamaTorque", "K.fmu")   # a user class
    export_reference("circle", "Reference_circle.fmu")
    export_controller("AFNTSMDC", "A.fmu", backend="pythonfmu")   # FMI 2.0, Python inside

Two backends (docs/export.md): "native" (the default; ``export.native_fmus``: C generated from the
traced Python code, no Python at the importer, FMI 2.0 or 3.0) and "pythonfmu" (this
module's builder below: the Python code inside a pythonfmu 0.7 FMU, FMI 2.0 only, the
importer needs Python 3 and numpy; built-in controllers and every reference incl. spline).
Both write the same variable table (``export.interfaces``).
"""

from __future__ import annotations

from fmpy.validation import validate_fmu

from ..controllers import CONTROLLERS
from ..core.errors import UserError
from . import native_fmus, pythonfmu
from .interfaces import (
    controller_config,
    disturbance_config,
    interface,
    reference_config,
)

__all__ = ["export_controller", "export_reference", "export_disturbance", "BACKENDS",
           "check_backend", "controller_variables", "reference_variables", "validate"]

BACKENDS = ("native", "pythonfmu")


def check_backend(backend, fmi_version):
    if backend not in BACKENDS:
        raise UserError(f"backend = {backend!r} is unknown; allowed: {', '.join(BACKENDS)}")
    if fmi_version not in (2, 3):
        raise UserError(f"fmi_version = {fmi_version!r} is out of range; allowed: 2, 3")
    if backend == "pythonfmu" and fmi_version != 2:
        raise UserError(f"fmi_version = {fmi_version} is out of range for backend pythonfmu; "
                        "allowed: 2 (pythonfmu 0.7 writes FMI 2.0 only; use backend native)")


def export_controller(name, output=None, backend="native", fmi_version=2, **params):
    """Export a controller as a co-simulation FMU.

    Parameters
    ----------
    name : str, class or instance
        CKC, RSMKC, CSMDC, AFNTSMDC, ``"FILE.py:CLASS"``, or (native only) a traceable
        controller class or instance (``examples/kanayama_torque.py``).
    output : str or Path, optional
        The .fmu to write (default ``<NAME>.fmu`` in the working directory).
    backend : {"native", "pythonfmu"}
        native: C generated from the traced controller, no Python at the importer; pythonfmu:
        the Python controller inside the FMU (built-in names only, FMI 2.0, the importer needs
        Python 3 and numpy).
    fmi_version : {2, 3}
        FMI version (pythonfmu: 2 only).
    **params
        Override the defaults (the paper's values); they become the parameters' start values.

    Returns
    -------
    Path
        The FMU written.
    """
    check_backend(backend, fmi_version)
    if backend == "native":
        return native_fmus.controller_fmu(name, output, fmi_version, params)
    if not isinstance(name, str) or ":" in name:
        raise UserError(f"controller = {name!r} cannot be exported with backend pythonfmu; "
                        f"allowed: {', '.join(CONTROLLERS)} (backend native takes a class)")
    config, root = controller_config(name, params)
    return pythonfmu.build(config, root, output, f"{config['name']}.fmu")


def export_reference(name, output=None, backend="native", fmi_version=2, **params):
    """Export reference trajectory `name` as a co-simulation FMU (outputs REFERENCE_SIGNALS).

    Parameters
    ----------
    name : str
        circle, line, figure_eight (both backends) or spline (pythonfmu only).
    output : str or Path, optional
        Default ``Reference_<name>.fmu``.
    backend : {"native", "pythonfmu"}
    fmi_version : {2, 3}
        pythonfmu: 2 only.
    **params
        Trajectory parameters (their start values).

    Returns
    -------
    Path
    """
    check_backend(backend, fmi_version)
    if backend == "native":
        return native_fmus.reference_fmu(name, output, fmi_version, params)
    config, root = reference_config(name, params)
    return pythonfmu.build(config, root, output, f"Reference_{config['name']}.fmu")


def export_disturbance(disturbances, output=None, backend="native", fmi_version=2):
    """Export a scenario's disturbances as a source FMU (``NWMRDisturbance``).

    Parameters
    ----------
    disturbances : list of scenarios.Disturbance
    output : str or Path, optional
        Default ``NWMRDisturbance.fmu``.
    backend : {"native", "pythonfmu"}
    fmi_version : {2, 3}

    Returns
    -------
    Path
        Outputs F_d (N) and T_d (N.m): their values at the FMU's current time, the numbers
        the Python master applies (``scenario.scenario.disturbance_signals``).
    """
    check_backend(backend, fmi_version)
    if backend == "native":
        return native_fmus.disturbance_fmu(disturbances, output, fmi_version)
    config, root = disturbance_config(disturbances)
    return pythonfmu.build(config, root, output, "NWMRDisturbance.fmu")


def controller_variables(name, **params):
    """{"inputs": [...], "outputs": [...], "parameters": {var: start}} of a controller FMU."""
    config, _ = controller_config(name, params)
    return interface(config)


def reference_variables(name, **params):
    """The same for a reference FMU."""
    config, _ = reference_config(name, params)
    return interface(config)


def validate(path):
    """fmpy's validation of an FMU.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    list of str
        The problems found (empty: valid).
    """
    return validate_fmu(str(path))


