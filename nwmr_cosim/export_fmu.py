"""Controllers, reference trajectories and disturbance sources exported as co-simulation FMUs.

    export_controller("AFNTSMDC", "AFNTSMDC.fmu", rho=0.7)   # native FMI 2.0, paper defaults
    export_controller("CKC", "CKC3.fmu", fmi_version=3)      # native FMI 3.0
    export_controller("examples/kanayama_torque.py:KanayamaTorque", "K.fmu")   # a user class
    export_reference("circle", "Reference_circle.fmu")
    export_controller("AFNTSMDC", "A.fmu", backend="pythonfmu")   # FMI 2.0, Python inside

Two backends (docs/export.md): "native" (the default; ``export_native``: C generated from the
traced Python code, no Python at the importer, FMI 2.0 or 3.0) and "pythonfmu" (this
module's builder below: the Python code inside a pythonfmu 0.7 FMU, FMI 2.0 only, the
importer needs Python 3 and numpy; built-in controllers and every reference incl. spline).
Both write the same variable table (this module's ``_controller_config`` /
``_reference_config`` / ``_disturbance_config``, which codegen reuses). The rest of this
docstring describes the pythonfmu FMUs.

Controller FMU (modelIdentifier ``NWMR_<NAME>``):
  inputs   x, y, phi, v, omega (the plant outputs the controller reads, same names as the
           plant's) and x_r, y_r, phi_r, v_r, omega_r, dv_r, domega_r (REFERENCE_SIGNALS);
  outputs  tau_R, tau_L and the controller's diagnostics (its DIAGNOSTICS names);
  parameters every constructor argument with its default (the paper's value unless overridden
           at export): a scalar is one Real, a vector gain ``alpha[1]``, ``alpha[2]``, a choice
           (``switching``, ``robust_term``, ``pi_output``) an Integer code described in the
           variable's description. The controller is built from them in
           exitInitializationMode (bad values are refused there with the controller's own
           range message). Gains and the nominal model (every numeric parameter but
           ``period`` and the initial estimate ``c_hat0``) are ``tunable``: set between doSteps, they take effect at the next
           doStep, integrators and estimates carrying over (``ControllerBase.retuned``); a
           value out of range is refused (logged as an error naming it and its range, the
           old value kept) and the next doStep returns an error.
           ``period``, ``c_hat0`` and the choices are ``fixed``.
  DefaultExperiment stepSize = the controller period (0.01 s).
  One doStep(t_n, h) = one controller sample: inputs at t_n -> outputs u_n held over
  [t_n, t_n + h]. Outputs declare no dependency on inputs (no direct feedthrough).

Reference FMU (``NWMRReference_<name>``): parameters = the trajectory's parameters, outputs
REFERENCE_SIGNALS = sample(t) at the FMU's current time.

Self-contained: the FMU's resources hold the slave module, pythonfmu's Python part (as
pythonfmu's builder ships it) and a private copy of the nwmr_cosim modules the controller or
trajectory imports (found by following their relative imports), under a private package name
``_nwmr_fmu_<digest>``; the slave module itself is ``nwmr_<kind>_<name>_<digest>``. The digest
hashes the shipped sources and defaults, so two different FMUs never share a module in one
interpreter, and two copies of the same FMU share identical code.

pythonfmu 0.7 traps handled here (docs/export.md):
* its modelDescription.xml has no InitialUnknowns and no units: the ModelStructure is
  rewritten (outputs with dependencies="", InitialUnknowns for the calculated outputs) and
  UnitDefinitions + units are added, so ``fmpy.validation.validate_fmu`` passes;
* its C++ wrapper imports the slave module by name (cached in sys.modules for the life of the
  interpreter) and inserts each instance's resources directory into sys.path: with a common
  module name the second FMU in a process would silently run the first one's code; the
  per-content names above prevent that;
* an exception escaping a slave method becomes fmi2Fatal (a crash in some C hosts): the slave
  template catches everything (nwmr_cosim/fmu_templates/slave.py);
* the builder imports the script in the calling process and leaves its directory on sys.path:
  both are undone after the build.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import io
import json
import math
import sys
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from .errors import UserError

__all__ = ["export_controller", "export_reference", "export_disturbance", "BACKENDS",
           "controller_variables",
           "reference_variables", "PLANT_SIGNALS", "REFERENCE_SIGNALS", "TORQUES",
           "cli_export_controller", "cli_export_reference", "validate"]

PLANT_SIGNALS = ("x", "y", "phi", "v", "omega")
REFERENCE_SIGNALS = ("x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r", "domega_r")
TORQUES = ("tau_R", "tau_L")
DISTURBANCES = ("F_d", "T_d")
STEP = 0.01
# a disturbance that never ends (t_end = inf) is exported with this t_end (s): XML has no inf
T_END_NEVER = 1e300

_PKG_ROOT = Path(__file__).resolve().parent
_UNITS = {   # unit -> SI base-unit exponents
    "m": {"m": 1}, "rad": {"rad": 1}, "s": {"s": 1}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2},
    "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1}, "m/s2": {"m": 1, "s": -2},
    "rad/s2": {"rad": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2}, "Hz": {"s": -1},
}
_VAR_UNITS = {
    "x": "m", "y": "m", "phi": "rad", "v": "m/s", "omega": "rad/s",
    "x_r": "m", "y_r": "m", "phi_r": "rad", "v_r": "m/s", "omega_r": "rad/s", "dv_r": "m/s2",
    "domega_r": "rad/s2", "tau_R": "N.m", "tau_L": "N.m",
    "xe": "m", "ye": "m", "phie": "rad", "v_d": "m/s", "omega_d": "rad/s",
    "m0": "kg", "I0": "kg.m2", "r": "m", "b": "m", "period": "s",
    "radius": "m", "x0": "m", "y0": "m", "phi0": "rad", "speed": "m/s", "size": "m",
    "min_speed": "m/s", "waypoints": "m", "times": "s",
    "F_d": "N", "T_d": "N.m", "t_start": "s", "t_end": "s", "frequency": "Hz",
}
_DESCRIPTIONS = {
    "x": "measured posture x_g (plant output x)", "y": "measured posture y_g (plant output y)",
    "phi": "measured heading phi_g, continuous (plant output phi)",
    "v": "measured forward velocity (plant output v)",
    "omega": "measured angular velocity (plant output omega)",
    "x_r": "reference x_r", "y_r": "reference y_r", "phi_r": "reference heading phi_r (unwrapped)",
    "v_r": "reference velocity v_r (16)", "omega_r": "reference angular velocity omega_r (17)",
    "dv_r": "time derivative of v_r", "domega_r": "time derivative of omega_r",
    "tau_R": "right wheel torque command (plant input tau_R)",
    "tau_L": "left wheel torque command (plant input tau_L)",
    "F_d": "disturbance force F_d of (8) (plant input F_d)",
    "T_d": "disturbance torque T_d of (8) (plant input T_d)",
}


# ---------------------------------------------------------------------------------------------
# what gets shipped

def _module_file(modname):
    """nwmr_cosim.a.b -> the file of that module inside this package."""
    parts = modname.split(".")[1:]
    base = _PKG_ROOT.joinpath(*parts)
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    f = base.with_suffix(".py")
    if f.is_file():
        return f
    raise UserError(f"cannot ship module {modname}: no source file under {_PKG_ROOT}")


def _closure(modname):
    """The nwmr_cosim modules `modname` needs (itself + what its relative imports reach).

    Returns {relative path inside the package: source text}. Package __init__ files are not
    followed (the private copy gets empty ones), so only the modules really imported ship.
    An absolute import of nwmr_cosim would escape the private copy and is refused.
    """
    todo, seen, out = [modname], set(), {}
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        seen.add(mod)
        path = _module_file(mod)
        src = path.read_text(encoding="utf-8")
        rel = path.relative_to(_PKG_ROOT).as_posix()
        if not rel.endswith("__init__.py"):
            out[rel] = src
        is_pkg = path.name == "__init__.py"
        pkg_parts = mod.split(".") if is_pkg else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == "nwmr_cosim":
                        raise UserError(f"{rel}: absolute import of {a.name} cannot be shipped")
            elif isinstance(node, ast.ImportFrom):
                if node.level == 0:
                    if (node.module or "").split(".")[0] == "nwmr_cosim":
                        raise UserError(f"{rel}: absolute import of {node.module} cannot be shipped")
                    continue
                base = pkg_parts[:len(pkg_parts) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
                if _module_file(target).name != "__init__.py":
                    todo.append(target)              # from .x import y: module x
                    continue
                for a in node.names:                 # from . import x / from .pkg import mod
                    sub = target + "." + a.name
                    try:
                        _module_file(sub)
                    except UserError:
                        continue                     # a name defined in the package __init__
                    todo.append(sub)
    return out


def _template():
    try:
        from importlib.resources import files
        return (files("nwmr_cosim.fmu_templates") / "slave.py").read_text(encoding="utf-8")
    except Exception:   # pragma: no cover - source checkout without metadata
        return (_PKG_ROOT / "fmu_templates" / "slave.py").read_text(encoding="utf-8")


# ---------------------------------------------------------------------------------------------
# parameters -> FMU variables

def _choices_for(cls, pname):
    if pname == "pi_output":
        from .controllers.pi import PIVelocityLoop
        return tuple(PIVelocityLoop.OUTPUTS)
    for attr in (pname.upper(), pname.upper() + "S"):
        ch = getattr(cls, attr, None)
        if isinstance(ch, tuple) and ch and all(isinstance(c, str) for c in ch):
            return ch
    return None


# Controller parameters that stay fixed in an exported FMU: the period is the FMU's
# communication step, an initial value (c_hat0) only acts at a reset, which restores the
# exported start values anyway, and a choice changes the controller's structure, not a gain.
FIXED_PARAMETERS = ("period", "c_hat0")


def _flatten_params(cls, values, tunable=False):
    """(param specs for the slave, variable specs) from constructor values.

    tunable: numeric parameters (not FIXED_PARAMETERS, not choices) get variability
    "tunable" (settable between doSteps); otherwise every parameter is "fixed".
    """
    params, variables = [], []
    for pname, val in values.items():
        var = "tunable" if tunable and pname not in FIXED_PARAMETERS else "fixed"
        unit = _VAR_UNITS.get(pname)
        desc = f"{cls.__name__} parameter {pname}"
        if val is None:
            continue
        if isinstance(val, str):
            choices = _choices_for(cls, pname)
            if choices is None or val not in choices:
                raise UserError(f"{cls.__name__}.{pname} = {val!r} cannot be exported; allowed: "
                                f"{', '.join(choices or ())}")
            codes = ", ".join(f"{i} = {c}" for i, c in enumerate(choices))
            params.append({"name": pname, "shape": "choice", "vars": [pname], "choices": list(choices)})
            variables.append({"name": pname, "causality": "parameter", "type": "Integer",
                              "start": choices.index(val), "description": f"{desc}: {codes}"})
        elif isinstance(val, bool):
            raise UserError(f"{cls.__name__}.{pname} = {val!r}: Boolean parameters cannot be exported")
        elif isinstance(val, (int, float)):
            params.append({"name": pname, "shape": "scalar", "vars": [pname]})
            variables.append({"name": pname, "causality": "parameter", "start": float(val),
                              "description": desc, "unit": unit, "variability": var})
        else:
            seq = list(val)
            if seq and all(isinstance(e, (list, tuple)) for e in seq):
                names = [[f"{pname}[{i + 1},{j + 1}]" for j in range(len(row))]
                         for i, row in enumerate(seq)]
                params.append({"name": pname, "shape": "matrix", "vars": names})
                for i, row in enumerate(seq):
                    for j, e in enumerate(row):
                        variables.append({"name": names[i][j], "causality": "parameter",
                                          "start": float(e), "description": f"{desc}, row {i + 1} column {j + 1}",
                                          "unit": unit, "variability": var})
            else:
                names = [f"{pname}[{i + 1}]" for i in range(len(seq))]
                params.append({"name": pname, "shape": "vector", "vars": names})
                for i, e in enumerate(seq):
                    variables.append({"name": names[i], "causality": "parameter", "start": float(e),
                                      "description": f"{desc}, element {i + 1}", "unit": unit,
                                      "variability": var})
    return params, variables


def _signal(name, causality, start=0.0, description=None):
    return {"name": name, "causality": causality, "start": start,
            "description": description or _DESCRIPTIONS.get(name, name),
            "unit": _VAR_UNITS.get(name)}


def _controller_config(name, params):
    from .controllers import make_controller
    ctrl = make_controller(name, **params)          # validates name and values (UserError)
    cls = type(ctrl)
    values = {k: getattr(ctrl, k) for k in inspect.signature(cls).parameters}
    pspecs, pvars = _flatten_params(cls, values, tunable=True)
    inputs = [_signal(n, "input") for n in PLANT_SIGNALS + REFERENCE_SIGNALS]
    outs = [_signal(n, "output") for n in TORQUES]
    outs += [_signal(n, "output", description=f"{cls.name} diagnostic {n} (last sample)")
             for n in cls.DIAGNOSTICS]
    module = cls.__module__.split(".", 1)[1]            # controllers.afntsmdc
    return {
        "kind": "controller", "name": cls.name, "class": cls.__name__, "module": module,
        "model_identifier": f"NWMR_{cls.name}",
        "description": f"nwmr-cosim {cls.name} controller (sampled, period {ctrl.period} s): "
                       "plant outputs + reference -> wheel torques",
        "default_experiment": {"start": 0.0, "stop": 20.0, "step": ctrl.period},
        "params": pspecs, "variables": pvars + inputs + outs,
    }, "nwmr_cosim." + module


def _reference_config(name, params):
    from .trajectories import make_trajectory
    traj = make_trajectory(name, **params)          # validates (UserError)
    cls = type(traj)
    values = traj.params()
    sig = inspect.signature(cls).parameters
    values = {k: values.get(k, None) for k in sig if k in values}
    pspecs, pvars = _flatten_params(cls, values)
    pvars.append({"name": "time_grid", "causality": "parameter", "start": STEP, "unit": "s",
                  "description": "communication points within 1e-9 grid steps of "
                                 "t_start + k*time_grid are evaluated exactly there (0: off)"})
    outs = [{"name": n, "causality": "output", "start": None,
             "description": _DESCRIPTIONS[n], "unit": _VAR_UNITS[n]} for n in REFERENCE_SIGNALS]
    return {
        "kind": "reference", "name": traj.name, "class": cls.__name__, "module": "trajectories",
        "model_identifier": f"NWMRReference_{traj.name}",
        "description": f"nwmr-cosim reference trajectory '{traj.name}': x_r, y_r, phi_r, v_r, "
                       "omega_r and their rates at the current time",
        "default_experiment": {"start": 0.0, "stop": 20.0, "step": STEP},
        "params": pspecs, "variables": pvars + outs,
    }, "nwmr_cosim.trajectories"


def _disturbance_config(disturbances):
    from .scenarios import disturbance_source
    src = disturbance_source(disturbances)
    p = src.params()
    if not p["kinds"]:
        raise UserError("no disturbances to export")
    values = {k: tuple(T_END_NEVER if (k == "t_end" and x == math.inf) else x for x in p[k])
              for k in ("amplitude", "t_start", "t_end", "frequency")}
    pspecs, pvars = _flatten_params(type(src), values)
    what = "; ".join(f"[{i + 1}] {k} on {c}" for i, (k, c) in enumerate(zip(p["kinds"], p["channels"])))
    for v in pvars:
        v["description"] = f"disturbance {v['name']} (disturbances: {what})"
        if v["name"].startswith("amplitude"):
            v.pop("unit", None)            # N or N.m by channel
    pvars.append({"name": "time_grid", "causality": "parameter", "start": STEP, "unit": "s",
                  "description": "communication points within 1e-9 grid steps of "
                                 "t_start + k*time_grid are evaluated exactly there (0: off)"})
    outs = [{"name": n, "causality": "output", "start": None,
             "description": _DESCRIPTIONS[n], "unit": _VAR_UNITS[n]} for n in DISTURBANCES]
    return {
        "kind": "disturbance", "name": "disturbance", "class": "DisturbanceSource",
        "module": "disturbance_source",
        "fixed_kwargs": {"kinds": list(p["kinds"]), "channels": list(p["channels"])},
        "model_identifier": "NWMRDisturbance",
        "description": f"nwmr-cosim disturbance source: F_d, T_d at the current time ({what})",
        "default_experiment": {"start": 0.0, "stop": 20.0, "step": STEP},
        "params": pspecs, "variables": pvars + outs,
    }, "nwmr_cosim.disturbance_source"


# ---------------------------------------------------------------------------------------------
# build

def _build(config, root_module, output):
    sources = _closure(root_module)
    tmpl = _template()
    blob = json.dumps({"config": config, "sources": sources, "template": tmpl}, sort_keys=True)
    digest = hashlib.sha256(blob.encode()).hexdigest()[:12]
    pkg = f"_nwmr_fmu_{digest}"
    modname = f"nwmr_{config['kind']}_{config['name'].lower()}_{digest}"
    cfg_json = json.dumps(config, indent=1)
    if "'''" in cfg_json:
        raise UserError("configuration cannot be embedded (contains ''')")
    slave_src = tmpl.replace("__NWMR_PKG__", pkg).replace("__NWMR_CONFIG__", cfg_json)

    output = Path(output)
    if output.suffix.lower() != ".fmu":
        raise UserError(f"output '{output}' must end in .fmu")
    out_dir = output.parent if str(output.parent) else Path(".")
    from .io import ensure_output_dir, atomic_write_bytes
    ensure_output_dir(out_dir)

    from pythonfmu.builder import FmuBuilder
    saved_path = list(sys.path)
    saved_mods = set(sys.modules)
    with tempfile.TemporaryDirectory(prefix="nwmr_export_") as td:
        td = Path(td)
        src_dir = td / "src"
        (src_dir / pkg).mkdir(parents=True)
        script = src_dir / f"{modname}.py"
        script.write_text(slave_src, encoding="utf-8")
        (src_dir / pkg / "__init__.py").write_text(
            f'"""Private copy of the nwmr_cosim modules used by {config["model_identifier"]} '
            f'(digest {digest}); not the nwmr_cosim package."""\n', encoding="utf-8")
        for rel, text in sources.items():
            dest = src_dir / pkg / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            init = dest.parent / "__init__.py"
            if not init.exists():
                init.write_text("", encoding="utf-8")
            dest.write_text(text, encoding="utf-8")
        build_dir = td / "build"
        build_dir.mkdir()
        try:
            fmu = FmuBuilder.build_FMU(script, dest=build_dir / f"{config['model_identifier']}.fmu",
                                       project_files=[src_dir / pkg])
        except UserError:
            raise
        except Exception as exc:
            raise UserError(f"pythonfmu could not build {config['model_identifier']}: {exc}") from None
        finally:
            sys.path[:] = saved_path
            for m in set(sys.modules) - saved_mods:
                if m == modname or m.startswith(pkg):
                    sys.modules.pop(m, None)
        data = _postprocess(Path(fmu), config, digest)
    atomic_write_bytes(output, data)
    return output


def _postprocess(fmu, config, digest):
    """Rewrite modelDescription.xml (ModelStructure, units, DefaultExperiment); zip bytes."""
    with zipfile.ZipFile(fmu) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    root = ET.fromstring(members["modelDescription.xml"])
    root.set("generationTool", f"nwmr-cosim export_fmu (pythonfmu {_pythonfmu_version()}), "
                               f"content digest {digest}")
    root.set("variableNamingConvention", "structured")
    by_name = {s["name"]: s for s in config["variables"]}
    mv = root.find("ModelVariables")
    svs = list(mv)
    used_units = set()
    outputs, initial_unknowns = [], []
    for i, sv in enumerate(svs, start=1):
        spec = by_name.get(sv.get("name"), {})
        unit = spec.get("unit")
        typ = sv.find("Real")
        if unit and typ is not None:
            typ.set("unit", unit)
            used_units.add(unit)
        if sv.get("causality") == "output":
            outputs.append(i)
            if sv.get("initial", "calculated") in ("calculated", "approx"):
                initial_unknowns.append(i)
    # UnitDefinitions go first (FMI 2.0 schema order)
    for old in root.findall("UnitDefinitions"):
        root.remove(old)
    if used_units:
        ud = ET.Element("UnitDefinitions")
        for u in sorted(used_units):
            el = ET.SubElement(ud, "Unit", {"name": u})
            ET.SubElement(el, "BaseUnit", {k: str(v) for k, v in _UNITS[u].items()})
        idx = [c.tag for c in root].index("CoSimulation") + 1
        root.insert(idx, ud)
    de = root.find("DefaultExperiment")
    if de is None:
        de = ET.Element("DefaultExperiment")
        root.insert([c.tag for c in root].index("ModelVariables"), de)
    d = config["default_experiment"]
    de.attrib.clear()
    de.set("startTime", repr(float(d["start"])))
    de.set("stopTime", repr(float(d["stop"])))
    de.set("stepSize", repr(float(d["step"])))
    for old in root.findall("ModelStructure"):
        root.remove(old)
    ms = ET.SubElement(root, "ModelStructure")
    if outputs:
        o = ET.SubElement(ms, "Outputs")
        for i in outputs:
            ET.SubElement(o, "Unknown", {"index": str(i), "dependencies": ""})
    if initial_unknowns:
        iu = ET.SubElement(ms, "InitialUnknowns")
        for i in initial_unknowns:
            ET.SubElement(iu, "Unknown", {"index": str(i)})
    ET.indent(root)
    members["modelDescription.xml"] = (b'<?xml version="1.0" encoding="UTF-8"?>\n'
                                       + ET.tostring(root, encoding="utf-8"))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", members.pop("modelDescription.xml"))
        for name in sorted(members):
            z.writestr(name, members[name])
    return buf.getvalue()


def _pythonfmu_version():
    try:
        import pythonfmu
        return pythonfmu.__version__
    except Exception:   # pragma: no cover
        return "?"


# ---------------------------------------------------------------------------------------------
# public API

BACKENDS = ("native", "pythonfmu")


def _check_backend(backend, fmi_version):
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
    _check_backend(backend, fmi_version)
    if backend == "native":
        from .export_native import controller_fmu
        return controller_fmu(name, output, fmi_version, params)
    if not isinstance(name, str) or ":" in name:
        from .controllers import CONTROLLERS
        raise UserError(f"controller = {name!r} cannot be exported with backend pythonfmu; "
                        f"allowed: {', '.join(CONTROLLERS)} (backend native takes a class)")
    config, root = _controller_config(name, params)
    return _build(config, root, output or f"{config['name']}.fmu")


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
    _check_backend(backend, fmi_version)
    if backend == "native":
        from .export_native import reference_fmu
        return reference_fmu(name, output, fmi_version, params)
    config, root = _reference_config(name, params)
    return _build(config, root, output or f"Reference_{config['name']}.fmu")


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
        the Python master applies (``scenarios.disturbance_signals``).
    """
    _check_backend(backend, fmi_version)
    if backend == "native":
        from .export_native import disturbance_fmu
        return disturbance_fmu(disturbances, output, fmi_version)
    config, root = _disturbance_config(disturbances)
    return _build(config, root, output or "NWMRDisturbance.fmu")


def controller_variables(name, **params):
    """{"inputs": [...], "outputs": [...], "parameters": {var: start}} of a controller FMU."""
    config, _ = _controller_config(name, params)
    return _interface(config)


def reference_variables(name, **params):
    """The same for a reference FMU."""
    config, _ = _reference_config(name, params)
    return _interface(config)


def _interface(config):
    vs = config["variables"]
    return {"inputs": [v["name"] for v in vs if v["causality"] == "input"],
            "outputs": [v["name"] for v in vs if v["causality"] == "output"],
            "parameters": {v["name"]: v["start"] for v in vs if v["causality"] == "parameter"}}


def validate(path):
    """fmpy's validation problems of an FMU (empty list: valid)."""
    from fmpy.validation import validate_fmu
    return validate_fmu(str(path))


def _print_result(path):
    problems = validate(path)
    if problems:
        raise UserError(f"exported FMU '{path}' fails validation: {'; '.join(problems)}")
    print(path)
    return 0


def cli_export_controller(args):
    """`nwmr-cosim export-controller NAME|FILE.py:CLASS [-o FILE] [--backend B] [--fmi-version V]`."""
    return _print_result(export_controller(args.name, args.output, backend=args.backend,
                                           fmi_version=args.fmi_version))


def cli_export_reference(args):
    """`nwmr-cosim export-reference NAME [-o FILE] [--backend B] [--fmi-version V]`."""
    return _print_result(export_reference(args.name, args.output, backend=args.backend,
                                          fmi_version=args.fmi_version))


# ---------------------------------------------------------------------------------------------
# an exported controller FMU behind the Python controller interface

def __getattr__(name):
    # FMUController moved to fmu_controller.py; importable from here as before (lazy: that
    # module imports this one's signal names)
    if name == "FMUController":
        from .fmu_controller import FMUController
        return FMUController
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
