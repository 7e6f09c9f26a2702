"""Native (C, no Python at the importer) FMUs of controllers, references and disturbance
sources: ``export.codegen`` traces the Python object into a ``fmu_build.sampled.SampledModel``,
``fmu_build.sampled_fmu.build_native_fmu`` turns it into an FMI 2.0 or 3.0 co-simulation FMU
(binary built here with gcc, linked with -lm only; ``sources/`` inside).

This is the ``backend="native"`` side of ``export.fmus.export_controller`` /
``export_reference`` / ``export_disturbance`` (the default); call those, not this module.

A controller is given as a built-in name (CKC, RSMKC, CSMDC, AFNTSMDC), a traceable class or
instance (``examples/kanayama_torque.py``), or on the command line as ``FILE.py:CLASS``.
What cannot be traced is refused with one line that says why and names the pythonfmu
backend (built-in controllers and the spline reference only; needs Python in the importer).
"""

from __future__ import annotations

import importlib.util
import inspect
import os
import re
from pathlib import Path

from fmu_build.build import BuildError
from fmu_build.sampled_fmu import build_native_fmu, check_model

from ..controllers import make_controller
from ..core.errors import EnvironmentFailure, UserError, user_code
from ..core.io import check_regular_file
from ..laws.trajectories import make_trajectory
from . import codegen
from .outfile import output_file, prepare_parent, write_failure
from .interfaces import disturbance_config

__all__ = ["resolve_controller", "controller_fmu", "reference_fmu", "disturbance_fmu",
           "FMI_VERSIONS"]

FMI_VERSIONS = (2, 3)
_PYTHONFMU_HINT = ("use --backend pythonfmu (backend='pythonfmu'; built-in controllers and "
                   "references only, needs Python and numpy in the importer)")
_SPEC = re.compile(r"^(?P<file>.+\.py):(?P<cls>[A-Za-z_][A-Za-z0-9_]*)$")


def is_file_spec(spec):
    """True for a ``FILE.py:CLASS`` controller spec."""
    return isinstance(spec, str) and _SPEC.match(spec) is not None


def resolve_controller(spec):
    """A controller spec as codegen takes it: ``FILE.py:CLASS`` -> the class; else unchanged.

    Parameters
    ----------
    spec : str, class or instance
        A built-in name, ``path/to/file.py:ClassName`` (the file is imported as a module of
        its own, so it may import nwmr_cosim), a class or an instance.

    Returns
    -------
    str, class or instance
    """
    if not isinstance(spec, str):
        return spec
    m = _SPEC.match(spec)
    if m is None:
        return spec
    path, cname = Path(m["file"]), m["cls"]
    if not path.is_file():
        if os.path.lexists(path):         # /dev/zero, a FIFO, a directory: named, not "missing"
            check_regular_file(path, "controller file")
        raise UserError(f"controller file '{path}' does not exist; allowed: FILE.py:CLASS with "
                        "an existing file, or CKC, RSMKC, CSMDC, AFNTSMDC")
    modname = f"nwmr_user_controller_{abs(hash(str(path.resolve())))}"
    try:
        mspec = importlib.util.spec_from_file_location(modname, path)
        module = importlib.util.module_from_spec(mspec)
        with user_code(f"controller file '{path}' (its import)"):
            mspec.loader.exec_module(module)
    except UserError:
        raise
    except Exception as exc:
        first = (str(exc).splitlines() or [""])[0]
        raise UserError(f"controller file '{path}' cannot be imported "
                        f"({type(exc).__name__}: {first})") from None
    cls = getattr(module, cname, None)
    if not inspect.isclass(cls):
        have = sorted(n for n, v in vars(module).items()
                      if inspect.isclass(v) and v.__module__ == modname)
        raise UserError(f"controller class '{cname}' is not in '{path}'; allowed: "
                        f"{', '.join(have) or 'none defined there'}")
    return cls


def _instance(controller, params):
    """The controller object with params applied (constructor checks: UserError)."""
    if isinstance(controller, str):
        return make_controller(controller, **params)
    cls = controller if inspect.isclass(controller) else type(controller)
    base = {} if inspect.isclass(controller) else controller.params()
    allowed = list(inspect.signature(cls).parameters)
    unknown = [k for k in params if k not in allowed]
    if unknown:
        raise UserError(f"{getattr(cls, 'name', cls.__name__)}: unknown parameter "
                        f"{', '.join(unknown)}; allowed: {', '.join(allowed)}")
    try:
        with user_code(f"{cls.__name__}(...)"):
            return cls(**{**base, **params})
    except UserError:
        raise
    except Exception as exc:
        raise UserError(f"{cls.__name__}({', '.join(params)}) cannot be constructed "
                        f"({type(exc).__name__}: {exc})") from None


def _trace(label, make):
    """make() -> SampledModel; a failure of the trace as one line naming the fix."""
    try:
        with user_code(label):
            return make()
    except codegen.InterfaceError:   # the object's own mistake: no other backend helps
        raise
    except UserError as exc:
        msg = str(exc)
        raise UserError(msg if "pythonfmu" in msg else f"{msg}; or {_PYTHONFMU_HINT}") from None
    except Exception as exc:   # CasADi or Python refusing a symbol (e.g. float() of a signal)
        first = (str(exc).strip().splitlines() or [""])[0]
        raise UserError(f"{label} cannot be traced to C ({type(exc).__name__}: {first}); do "
                        f"all math through the ops layer (docs/controllers.md), or "
                        f"{_PYTHONFMU_HINT}") from None


def _build(model, output, fmi_version, platforms=None):
    """Build the FMU of a traced model into a checked output (``outfile.output_file``)."""
    try:
        # the model is what the user's object traced to: a description the builder refuses
        # is the input's fault (codegen words the usual ones in the user's terms first)
        check_model(model)
    except BuildError as exc:
        first = (str(exc).splitlines() or [""])[0]
        raise UserError(f"{model.model_identifier}: {first}") from None
    prepare_parent(output)
    try:
        return build_native_fmu(model, output, fmi_version=fmi_version, platforms=platforms)
    except BuildError as exc:      # gcc missing or failing: the machine, not the input
        first = (str(exc).splitlines() or [""])[0]
        raise EnvironmentFailure(f"building {model.model_identifier} failed: {first}") from None
    except OSError as exc:
        raise write_failure(exc, output) from None


def controller_fmu(controller, output, fmi_version, params, platforms=None):
    """Native controller FMU. Returns the Path (default ``<name>.fmu``)."""
    ctrl = _instance(resolve_controller(controller), params)
    name = codegen.controller_name(ctrl)
    output = output_file(output, ".fmu", f"{name}.fmu")      # before the trace: fail fast
    model = _trace(name, lambda: codegen.controller_model(ctrl))
    return _build(model, output, fmi_version, platforms)


def reference_fmu(trajectory, output, fmi_version, params, platforms=None):
    """Native reference FMU (circle, line, figure_eight). Returns the Path."""
    traj = make_trajectory(trajectory, **params) if isinstance(trajectory, str) else trajectory
    output = output_file(output, ".fmu", f"Reference_{traj.name}.fmu")
    model = _trace(traj.name, lambda: codegen.reference_model(traj))
    return _build(model, output, fmi_version, platforms)


def disturbance_fmu(disturbances, output, fmi_version, platforms=None):
    """Native disturbance source FMU (NWMRDisturbance: F_d, T_d). Returns the Path."""
    disturbance_config(disturbances)        # the same checks as the pythonfmu FMU's
    output = output_file(output, ".fmu", "NWMRDisturbance.fmu")
    model = _trace("disturbance", lambda: codegen.disturbance_model(disturbances))
    return _build(model, output, fmi_version, platforms)
