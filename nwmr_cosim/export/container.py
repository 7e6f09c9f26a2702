"""The closed loop as one FMU: fmpy's container FMU holding reference, controller and plant.

    export_container("offset", "offset.fmu", controller="AFNTSMDC")      # FMI 3.0 CS
    export_container("offset", "offset-fmi2.fmu", fmi_version=2)         # FMI 2.0 CS
    fmpy.simulate_fmu("offset.fmu", output_interval=0.01)

Built with ``fmpy.container_fmu`` (fmpy 0.3.32: ``cli.create_container_fmu`` and its prebuilt
Rust binary ``container_fmu``). The three FMUs are the ones ``export_ssp`` puts into the SSP,
built the same way (``export.ssp.ssp_parameters`` for the scenario's values, ``export.ssp.loop_fmus`` for
the FMUs and their 14 connections; with disturbances a fourth component and 16):

    resources/Reference_<traj>/   native C, FMI <V> CS       component "reference"
    resources/<CONTROLLER>/       native C, FMI <V> CS       component "controller"
    resources/NWMRPlant-fmi<V>/   native C, FMI <V> CS       component "plant"
    resources/NWMRDisturbance/    native C, FMI <V> CS       component "disturbance" (if any)
    resources/container.json      components, variable mappings, connections, step
    binaries/<platform>/container_fmu.*   fmpy's container (x86_64-linux/darwin/windows,
                                  aarch64-darwin; FMI 2 names linux64/darwin64/win64)

fmi_version selects the container's own interface (2 or 3) and the FMUs inside it (the same
version). With backend="pythonfmu" reference, controller and disturbance are pythonfmu FMUs,
FMI 2 either way (the container hosts FMI 2 and FMI 3 components side by side), and the
importer needs Python.

Variables, all named ``component.variable``:
  parameters  every parameter of the three components, start = the scenario's value where the
              scenario sets one (the values export_ssp writes into the .ssv files: plant x0, y0,
              phi0 from trajectory start + offset, dm, dI, ... ; the trajectory's parameters;
              the controller's gains), else the component's own start. They are real container
              parameters mapped to the components' variables, not baked in: the container sets
              the start values on the components when it is instantiated, and a value the
              importer sets before initialisation is forwarded to the component (tunable
              controller gains also between steps, as in the controller FMU).
  outputs     plant.{x, y, phi, v, omega}, controller.{tau_R, tau_L, diagnostics},
              reference.{x_r, ..., domega_r}; no inputs.
  DefaultExperiment 0..duration, stepSize = the scenario step (the controller period), which
  is also the container's fixedInternalStepSize.

What the container does to the loop (read from the container's Rust source, container-fmu
src/lib.rs doFixedStep/exitInitializationMode, and confirmed by tests/test_container.py bit
for bit):
* Jacobi, one step of loop delay: a doStep(t, k h) runs k fixed steps; each fixed step calls
  doStep(t_n, h) on reference, controller and plant in that order (sequentially;
  ``parallelDoStep`` is written as false: with true the binary panics "not yet implemented"
  at its first step and aborts the importing process, measured), and only afterwards copies
  every connection. So the plant's step n applies
  the torque u_{n-1} the controller computed in the previous step (u_{-1} = 0, the
  controller's start), exactly like fmpy's SSP master and libcosim.
* time: the components get t_n = t_start + n h and h exactly (the container's own step
  counter), whatever arithmetic the importer uses for its communication points; a
  communication step that is not a multiple of h, or a communication point off the
  container's clock, is an error.
* initial values: the container copies the connections once in exitInitializationMode,
  before the components leave initialisation mode. The plant outputs its initial posture
  then, and the reference FMU sample(t_start) (source FMUs compute their outputs when read in
  Initialization Mode), so the controller's first sample is exact: the coupling is
  ``sim.delayed.delayed_loop(coupling="container")`` (libcosim's, with t = n h exact).

Limits: the native FMUs inside are built on this machine (x86_64-linux here; each carries
sources/ to be rebuilt elsewhere), so the container runs where all components have binaries
(x86_64-linux for the archive built here) even though fmpy ships container binaries for more
platforms; with backend="pythonfmu" the importing process also needs Python 3 with numpy; messages of the container itself go to stdout, not to the importer's logger
(the components' messages do reach it); a component that cannot be instantiated takes the
importer down (the binary has no error path there: todo!());
scenarios with a sensor model, a master-side torque limit or a user plant FMU are refused.

fmpy 0.3.32 traps handled here: ``write_configuration`` writes a connection's type as the
component variable's type, so FMI 2 connections come out as "Real", which the container
binary refuses ("unknown variant `Real`") -- the connectors are passed as Float64 copies;
``create_container_fmu`` zips its working directory into itself, leaving an empty
"Container.zip" entry in the FMU -- dropped when the file is written; the binary takes value
reference 0 as time and numbers the variables from 1, so the list starts with a "time"
variable, which in an FMI 2 container is removed from the written modelDescription.xml
(FMI Library, used by libcosim, rejects an FMI 2 independent variable without start).
"""

from __future__ import annotations

import io
import json
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import attrs
from fmpy import read_model_description
from fmpy.container_fmu.cli import create_container_fmu
from fmpy.container_fmu.config import Component, Configuration, Connection
from fmpy.model_description import (
    CoSimulation,
    DefaultExperiment,
    ModelDescription,
    ModelVariable,
    Unknown,
)

from ..core import args
from ..core.errors import UserError, arg
from ..fmi.ports import DISTURBANCES, PLANT_SIGNALS, REFERENCE_SIGNALS
from .closed_loop import export_closed_loop
from .outfile import output_file, write_output
from .ssp import loop_fmus, ssp_parameters

__all__ = ["export_container", "export_fmpy_container"]

_TYPES = {2: {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer"},
          3: {"Real": "Float64", "Float64": "Float64", "Integer": "Int32", "Int32": "Int32"}}


def _literal(value, typ):
    return str(int(value)) if typ in ("Integer", "Int32") else repr(float(value))


def _drop_fmi2_time(xml):
    """Remove the FMI 2 container's "time" variable (value reference 0) from its
    modelDescription.xml. The container binary numbers its variables from 1 (0 is time), so
    create_container_fmu needs it in the list, but FMI Library (libcosim, other FMIL-based
    importers) rejects an FMI 2 causality="independent" variable without a start value with
    an error; FMI 2 needs no independent variable. ModelStructure indices shift by one."""
    root = ET.fromstring(xml)
    mvs = root.find("ModelVariables")
    first = mvs[0]
    if first.get("name") != "time" or first.get("causality") != "independent":
        return xml
    mvs.remove(first)
    for u in root.iter("Unknown"):
        u.set("index", str(int(u.get("index")) - 1))
        if u.get("dependencies"):
            u.set("dependencies", " ".join(str(int(i) - 1) for i in u.get("dependencies").split()))
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def export_container(scenario="offset", output=None, controller="AFNTSMDC", fmi_version=3,
                     backend="native", container="native", coupling=None, platforms=None):
    """Write a scenario's closed loop as one FMU: the project's closed-loop FMU (default) or
    fmpy's container of the component FMUs.

    Parameters
    ----------
    scenario : str
        Built-in name or TOML path.
    output : str or Path, optional
        The .fmu to write (default ``<scenario>.fmu``).
    controller : str
        CKC, RSMKC, CSMDC, AFNTSMDC.
    fmi_version : {2, 3}
    backend : {"native", "pythonfmu"}
        pythonfmu components need ``container="fmpy"``.
    container : {"native", "fmpy"}
        native: ``export.closed_loop`` (plant, controller, reference, disturbance and the
        sensor stage compiled into one binary; Gauss-Seidel like ``nwmr-cosim run``); fmpy:
        fmpy's container binary around the component FMUs (Jacobi, one step of delay; its
        defects are listed in docs/export.md).
    coupling : {"gauss-seidel", "jacobi"} or None
        Of the native closed-loop FMU (default gauss-seidel); fmpy's container is always jacobi.
    platforms : None, "host", str or iterable of str
        The binaries of the native closed-loop FMU, or of the native component FMUs inside
        fmpy's container (default: every platform whose compiler is installed). fmpy's container
        binary itself exists for x86_64-linux and x86_64-windows (and macOS) only.

    Returns
    -------
    Path
    """
    args.choice("container", container, ("native", "fmpy"))
    args.choice("fmi_version", fmi_version, (2, 3))
    args.choice("backend", backend, ("native", "pythonfmu"))
    if coupling is not None:
        args.choice("coupling", coupling, ("gauss-seidel", "jacobi"))
    if container == "native":
        if backend != "native":
            raise UserError(f"{arg('backend')} {backend} needs {arg('container')} fmpy (the native "
                            "closed-loop FMU compiles every component into one C binary)")
        return export_closed_loop(scenario, output, controller, fmi_version=fmi_version,
                                  coupling=coupling or "gauss-seidel", platforms=platforms)
    if coupling not in (None, "jacobi"):
        raise UserError(f"{arg('coupling')} {coupling} is not available with {arg('container')} "
                        "fmpy; allowed: "
                        "jacobi (fmpy's container always couples its FMUs with one step of delay)")
    return export_fmpy_container(scenario, output, controller, fmi_version, backend, platforms)


def export_fmpy_container(scenario="offset", output=None, controller="AFNTSMDC", fmi_version=3,
                          backend="native", platforms=None):
    """Write a scenario's closed loop as fmpy's container FMU of the component FMUs.

    Parameters
    ----------
    scenario : str
        Built-in name or TOML path.
    output : str or Path, optional
        The .fmu to write (default ``<scenario>.fmu``).
    controller : str
        CKC, RSMKC, CSMDC, AFNTSMDC.
    fmi_version : {2, 3}
        FMI version of the container, the plant and (backend native) every component.
    backend : {"native", "pythonfmu"}
        How reference, controller and disturbance are built (pythonfmu: FMI 2.0 components,
        the importer needs Python 3 and numpy).
    platforms : None, "host", str or iterable of str
        The binaries of the native component FMUs (``export.ssp.loop_fmus``).

    Returns
    -------
    Path
    """
    if fmi_version not in (2, 3):
        raise UserError(f"fmi_version = {fmi_version!r} is not supported; allowed: 2, 3")
    if backend not in ("native", "pythonfmu"):
        raise UserError(f"backend = {backend!r} is unknown; allowed: native, pythonfmu")
    params, sc, cname, traj = ssp_parameters(scenario, controller, allow_disturbances=True)
    output = output_file(output, ".fmu", f"{sc.name}.fmu")
    types = _TYPES[fmi_version]
    with tempfile.TemporaryDirectory(prefix="nwmr_container_") as td:
        td = Path(td)
        files, connections = loop_fmus(sc, cname, params, td, fmi_version, backend, platforms)
        comps, cvars, units = {}, {}, {}
        for name, path in files.items():
            md = read_model_description(str(path))
            comps[name] = Component(name=name, filename=Path(path), modelDescription=md)
            cvars[name] = {v.name: v for v in md.modelVariables}
            for u in md.unitDefinitions:
                units.setdefault(u.name, u)
            unknown = [k for k in params[name] if k not in cvars[name]]
            if unknown:
                raise UserError(f"{name}: parameters {', '.join(unknown)} are not in {Path(path).name}")

        variables = [ModelVariable(name="time", type=types["Real"], causality="independent",
                                   variability="continuous", description="simulation time")]
        mappings, outputs = {}, []

        def add(comp, v, causality, start=None):
            typ = types[v.type]
            mv = ModelVariable(name=f"{comp}.{v.name}", type=typ, causality=causality,
                               variability=v.variability if causality == "parameter" else "continuous",
                               description=v.description)
            mv.unit = v.unit if v.unit in units else None
            if causality == "parameter":
                mv.initial = "exact"
                mv.start = _literal(start, typ)
            else:
                mv.initial = "calculated"
                outputs.append(mv)
            variables.append(mv)
            mappings[mv] = [(comps[comp], v)]

        for comp in files:
            for v in cvars[comp].values():
                if v.causality == "parameter":
                    add(comp, v, "parameter", params[comp].get(v.name, v.start))
        for comp, names in (("plant", PLANT_SIGNALS),
                            ("controller", [v.name for v in cvars["controller"].values()
                                            if v.causality == "output"]),
                            ("reference", REFERENCE_SIGNALS),
                            ("disturbance", DISTURBANCES if "disturbance" in files else ())):
            for n in names:
                add(comp, cvars[comp][n], "output")

        # a deterministic token: same components and values -> same container
        token_src = json.dumps([[c.modelDescription.guid for c in comps.values()],
                                [(v.name, v.start) for v in variables], fmi_version])
        token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "nwmr-cosim:" + token_src)) + "}"
        md = ModelDescription(
            fmiVersion="3.0" if fmi_version == 3 else "2.0",
            modelName=f"NWMRLoop_{sc.name}_{cname}",
            instantiationToken=token,
            description=(f"nwmr-cosim closed loop, scenario {sc.name!r} ({sc.description or '-'}): "
                         f"{cname} on the {traj.name} reference, Jacobi coupling (fmpy "
                         f"container, {backend} components)"),
            generationTool="nwmr-cosim (fmpy.container_fmu)",
            defaultExperiment=DefaultExperiment(startTime="0.0", stopTime=repr(float(sc.duration)),
                                                stepSize=repr(float(sc.step))),
            coSimulation=CoSimulation(modelIdentifier="container_fmu",
                                      fixedInternalStepSize=float(sc.step)),
            unitDefinitions=list(units.values()),
            modelVariables=variables,
            outputs=[Unknown(variable=v, dependencies=[]) for v in outputs],
            initialUnknowns=[Unknown(variable=v, dependencies=[]) for v in outputs],
        )

        def f64(a, n):      # fmpy writes the connector's own type; the binary wants FMI 3 names
            return [attrs.evolve(cvars[a][n], type="Float64")]

        config = Configuration(
            parallelDoStep=False, modelDescription=md, components=list(comps.values()),
            connections=[Connection(comps[a], f64(a, ac), comps[b], f64(b, bc))
                         for a, ac, b, bc in connections],
            variableMappings=mappings)
        work = td / "container"
        work.mkdir()
        built = td / "built.fmu"
        create_container_fmu(config, work, built)
        buf = io.BytesIO()
        with zipfile.ZipFile(built) as zin, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zout:
            for info in zin.infolist():
                if info.filename == "Container.zip":     # the archive zipped into itself
                    continue
                data = zin.read(info.filename)
                if info.filename == "modelDescription.xml" and fmi_version == 2:
                    data = _drop_fmi2_time(data)
                zout.writestr(info, data)
        data = buf.getvalue()
    return write_output(output, data)
