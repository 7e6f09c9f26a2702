"""The pythonfmu backend: a controller, reference or disturbance as a pythonfmu 0.7 FMU (FMI 2.0,
the Python code inside; the importer needs Python 3 and numpy).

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
  template catches everything (nwmr_cosim/export/templates/slave.py);
* the builder imports the script in the calling process and leaves its directory on sys.path:
  both are undone after the build.
"""

from __future__ import annotations

import ast
import hashlib
import io
import json
import sys
import tempfile
import zipfile
from importlib.resources import files
from pathlib import Path
from xml.etree import ElementTree as ET

from ..core.errors import UserError
from .outfile import output_file, write_output
from .interfaces import UNITS

__all__ = ["build", "pythonfmu_version"]

_PKG_ROOT = Path(__file__).resolve().parents[1]   # nwmr_cosim/: the shipped modules are found from here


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
        return (files("nwmr_cosim.export.templates") / "slave.py").read_text(encoding="utf-8")
    except Exception:   # pragma: no cover - source checkout without metadata
        return (_PKG_ROOT / "export" / "templates" / "slave.py").read_text(encoding="utf-8")


# ---------------------------------------------------------------------------------------------
# build

def build(config, root_module, output, default=None):
    """Build the pythonfmu FMU of an export config into `output` (None: `default`, else
    ``<name>.fmu``), checked by ``outfile.output_file``; returns its Path."""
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

    output = output_file(output, ".fmu", default or f"{config['name']}.fmu")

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
    return write_output(output, data)


def _postprocess(fmu, config, digest):
    """Rewrite modelDescription.xml (ModelStructure, units, DefaultExperiment); zip bytes."""
    with zipfile.ZipFile(fmu) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    root = ET.fromstring(members["modelDescription.xml"])
    root.set("generationTool", f"nwmr-cosim export_fmu (pythonfmu {pythonfmu_version()}), "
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
            ET.SubElement(el, "BaseUnit", {k: str(v) for k, v in UNITS[u].items()})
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


def pythonfmu_version():
    try:
        import pythonfmu
        return pythonfmu.__version__
    except Exception:   # pragma: no cover
        return "?"


