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

import copy
import zipfile

from fmpy.validation import validate_fmu

from ..controllers import CONTROLLERS
from ..core import args
from ..core.errors import UserError, UserTypeError
from ..fmi.plant import check_platforms
from ..scenario.scenario import Disturbance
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


def check_backend(backend, fmi_version, platforms=None):
    """Check an export's backend, FMI version and platforms before any work.

    Returns
    -------
    tuple of str or None
        The native backend's platforms (``fmi.plant.check_platforms``); None for pythonfmu,
        whose FMUs are Linux-only (x86_64-linux: pythonfmu's binary runs the Python inside, so
        the importer needs Linux with Python 3 and numpy).
    """
    args.choice("backend", backend, BACKENDS)
    args.choice("fmi_version", fmi_version, (2, 3))
    if backend == "pythonfmu" and fmi_version != 2:
        raise UserError(f"fmi_version = {fmi_version} is out of range for backend pythonfmu; "
                        "allowed: 2 (pythonfmu 0.7 writes FMI 2.0 only; use backend native)")
    if backend == "pythonfmu":
        if platforms is not None and check_platforms(platforms) != ("x86_64-linux",):
            raise UserError(f"platforms = {platforms!r} is out of range for backend pythonfmu, which "
                            "builds Linux-only FMUs; allowed: x86_64-linux (backend native builds "
                            "x86_64-linux, x86_64-windows and aarch64-linux)")
        return None
    return check_platforms(platforms)


def export_controller(name, output=None, backend="native", fmi_version=2, platforms=None, **params):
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
    platforms : None, "host", str or iterable of str
        The binaries of a native FMU: x86_64-linux, x86_64-windows, aarch64-linux (default:
        every platform whose compiler is installed; docs/export.md, "Platforms"). pythonfmu
        FMUs are Linux-only (x86_64-linux).
    **params
        Override the defaults (the paper's values); they become the parameters' start values.

    Returns
    -------
    Path
        The FMU written.
    """
    platforms = check_backend(backend, fmi_version, platforms)
    if not (isinstance(name, (str, type)) or callable(getattr(name, "step", None))):
        raise UserTypeError(f"name = {args.shown(name)} is not a controller; allowed: "
                            f"{', '.join(CONTROLLERS)}, 'FILE.py:CLASS', or a controller class or "
                            "instance (with step and reset)")
    if isinstance(name, str):
        args.text("name", name, f"{', '.join(CONTROLLERS)} or 'FILE.py:CLASS'")
    args.optional(args.path, "output", output, "a file name ending in .fmu")
    if backend == "native":
        return native_fmus.controller_fmu(name, output, fmi_version, params, platforms)
    if not isinstance(name, str) or ":" in name:
        raise UserError(f"controller = {name!r} cannot be exported with backend pythonfmu; "
                        f"allowed: {', '.join(CONTROLLERS)} (backend native takes a class)")
    config, root = controller_config(name, params)
    return pythonfmu.build(config, root, output, f"{config['name']}.fmu")


def export_reference(name, output=None, backend="native", fmi_version=2, platforms=None, **params):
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
    platforms : None, "host", str or iterable of str
        The binaries of a native FMU: x86_64-linux, x86_64-windows, aarch64-linux (default:
        every platform whose compiler is installed; docs/export.md, "Platforms"). pythonfmu
        FMUs are Linux-only (x86_64-linux).
    **params
        Trajectory parameters (their start values).

    Returns
    -------
    Path
    """
    platforms = check_backend(backend, fmi_version, platforms)
    args.text("name", name, "circle, line, figure_eight, spline")
    args.optional(args.path, "output", output, "a file name ending in .fmu")
    if backend == "native":
        return native_fmus.reference_fmu(name, output, fmi_version, params, platforms)
    config, root = reference_config(name, params)
    return pythonfmu.build(config, root, output, f"Reference_{config['name']}.fmu")


def export_disturbance(disturbances, output=None, backend="native", fmi_version=2, platforms=None):
    """Export a scenario's disturbances as a source FMU (``NWMRDisturbance``).

    Parameters
    ----------
    disturbances : list of scenarios.Disturbance
    output : str or Path, optional
        Default ``NWMRDisturbance.fmu``.
    backend : {"native", "pythonfmu"}
    fmi_version : {2, 3}
    platforms : None, "host", str or iterable of str
        The binaries of a native FMU: x86_64-linux, x86_64-windows, aarch64-linux (default:
        every platform whose compiler is installed; docs/export.md, "Platforms"). pythonfmu
        FMUs are Linux-only (x86_64-linux).

    Returns
    -------
    Path
        Outputs F_d (N) and T_d (N.m): their values at the FMU's current time, the numbers
        the Python master applies (``scenario.scenario.disturbance_signals``).
    """
    platforms = check_backend(backend, fmi_version, platforms)
    if not isinstance(disturbances, (list, tuple)) or not all(
            isinstance(d, Disturbance) for d in disturbances):
        raise UserTypeError(f"disturbances = {args.shown(disturbances)} is not a list of "
                            "Disturbance; allowed: a scenario's disturbances "
                            "(e.g. nc.builtin('disturbance').disturbances)")
    for i, d in enumerate(disturbances):
        copy.deepcopy(d).validate(where=f"disturbances[{i}].")      # the caller's is not changed
    args.optional(args.path, "output", output, "a file name ending in .fmu")
    if backend == "native":
        return native_fmus.disturbance_fmu(disturbances, output, fmi_version, platforms)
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

    Raises
    ------
    UserError
        path is not a path, does not exist or is not an FMU (a zip archive).
    """
    p = args.path("path", path, "an .fmu file")
    if not p.is_file():
        raise UserError(f"path = '{p}' does not exist or is not a file; allowed: an .fmu file")
    if not zipfile.is_zipfile(p):
        raise UserError(f"path = '{p}' is not an FMU (not a zip archive); allowed: an .fmu file")
    try:
        return validate_fmu(str(p))
    except (zipfile.BadZipFile, OSError, KeyError) as exc:     # a damaged archive
        raise UserError(f"path = '{p}' is not a readable FMU ({type(exc).__name__}: "
                        f"{args.shown(str(exc), 100)})") from None


