"""The closed loop as an SSP 1.0 archive, and two independent masters to run it.

    export_ssp("offset", "offset.ssp", controller="AFNTSMDC")
    res = run_ssp_fmpy("offset.ssp")          # fmpy.ssp.simulation.simulate_ssp
    res = run_ssp_libcosim("offset.ssp")      # Open Simulation Platform libcosim (libcosimpy)

Archive layout:

    SystemStructure.ssd          system "NWMRLoop": components reference, controller, plant,
                                 14 connections (a 4th component "disturbance" and 2 more
                                 connections when the scenario has disturbances),
                                 DefaultExperiment (+ OSP fixed-step annotation)
    resources/Reference_<traj>.fmu, resources/<CONTROLLER>.fmu   (native C, FMI 2.0 CS by
                                 default; backend="pythonfmu": pythonfmu, FMI 2.0 CS)
    resources/NWMRPlant.fmu      the FMI 2.0 plant (fmpy's SSP master runs FMI 1/2 CS only;
                                 fmi_version=3 puts FMI 3.0 FMUs in, for other SSP tools)
    resources/<component>.ssv    the scenario's one parameter set (named after the scenario),
                                 one file per component (names relative to it), each bound
                                 by a component-level ParameterBinding: ecos applies a set by
                                 name (--parameterSet), libcosim every component binding
    resources/README.md          how to run it, what each master does to the loop

Connections (all component to component, as libcosim requires):
    reference.{x_r, y_r, phi_r, v_r, omega_r, dv_r, domega_r} -> controller.(same)
    plant.{x, y, phi, v, omega} -> controller.(same)
    controller.{tau_R, tau_L} -> plant.(same)

What each master does to the loop (measured in tests/test_ssp.py, explained in
docs/export.md): both exchange values only between steps (Jacobi), so the plant's step n uses
the torque the controller computed in step n-1 (one step of loop delay); fmpy additionally
starts every connection at 0.0 (the controller's first sample sees zeros), while libcosim
exchanges the initial outputs before the first step. ``delayed_loop`` reproduces either
coupling in Python with the project's controllers.

Disturbances add a component ``disturbance`` (NWMRDisturbance.fmu: F_d, T_d of the
scenario at its current time, the function the Python master samples) connected to the
plant's F_d, T_d; that path has no delay. Scenarios with a sensor model or a master-side
torque limit have no FMU counterpart here and are refused.
"""

from __future__ import annotations

import io
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from ..core.errors import FMUError, UserError

__all__ = ["export_ssp", "ssp_parameters", "parameter_set_name", "fmpy_parameter_set", "run_ssp_fmpy",
           "run_ssp_libcosim", "SSPResult", "CONNECTIONS", "DISTURBANCE_CONNECTIONS",
           "loop_fmus"]

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)

from fmpy import read_model_description
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import Parameter, ParameterSet

from ..controllers import make_controller
from ..fmi.plant import bundled_fmu, check_platforms
from ..fmi.ports import DISTURBANCES, PLANT_SIGNALS, REFERENCE_SIGNALS, TORQUES  # noqa: E402
from ..laws.trajectories import make_trajectory
from ..scenario.files import scenario_argument
from .fmus import (
    check_backend,
    controller_variables,
    export_controller,
    export_disturbance,
    export_reference,
    reference_variables,
)
from .outfile import output_file, write_output

CONNECTIONS = ([("reference", n, "controller", n) for n in REFERENCE_SIGNALS]
               + [("plant", n, "controller", n) for n in PLANT_SIGNALS]
               + [("controller", n, "plant", n) for n in TORQUES])
# with disturbances in the scenario, a fourth component drives the plant's F_d, T_d
DISTURBANCE_CONNECTIONS = [("disturbance", n, "plant", n) for n in DISTURBANCES]
PLANT_FILE = "resources/NWMRPlant.fmu"


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _scenario(scenario, allow_disturbances=False):
    sc = scenario_argument(scenario)
    problems = []
    if sc.disturbances and not allow_disturbances:
        problems.append("disturbances (F_d, T_d signals)")
    if sc.sensor.active:
        problems.append("a sensor model")
    if sc.torque_limit:
        problems.append("a master-side torque limit (use plant.tau_max)")
    if sc.fmu_path is not None or sc.fmu_names:
        problems.append("a user plant FMU")
    if problems:
        what = "scenarios without them" + ("" if allow_disturbances else " (offset, load)")
        raise UserError(f"scenario {sc.name!r} uses {', '.join(problems)}, which this export "
                        f"cannot represent; allowed: {what}")
    return sc


def ssp_parameters(scenario, controller="AFNTSMDC", allow_disturbances=False):
    """{component: {variable: value}} the SSP binds: the scenario's values (plant parameters
    incl. the initial posture from trajectory start + offset, trajectory parameters, gains).
    Disturbances are refused unless allow_disturbances (they need a disturbance component,
    whose values are the FMU's own start values)."""
    sc = _scenario(scenario, allow_disturbances)
    ctrl = make_controller(controller, **sc.gains.get(str(controller).upper(), {}))
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    ref0 = traj.sample(0.0)
    plant = {"x0": ref0.x + sc.initial_offset[0], "y0": ref0.y + sc.initial_offset[1],
             "phi0": ref0.phi + sc.initial_offset[2]}
    plant.update(sc.plant)
    refp = reference_variables(sc.trajectory, **sc.trajectory_params)["parameters"]
    ctrlp = controller_variables(ctrl.name, **sc.gains.get(ctrl.name, {}))["parameters"]
    return {"reference": refp, "controller": ctrlp, "plant": plant}, sc, ctrl.name, traj


# the SSP 1.0 value element for each type an FMU declares (fmpy's names: FMI 2 Real / Integer /
# Boolean / Enumeration, FMI 3 Float64 / Int32 / Boolean)
_SSV_TYPES = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer",
              "Enumeration": "Integer", "Boolean": "Boolean"}


def _ssv(name, values, types):
    """One .ssv file of parameter set `name`; types {variable: type the FMU declares}."""
    root = ET.Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": name})
    ps = ET.SubElement(root, _q("ssv", "Parameters"))
    for k, v in values.items():
        typ = _SSV_TYPES.get(types.get(k))
        if typ is None:
            raise UserError(f"parameter {k} has type {types.get(k)!r}; allowed in an SSP 1.0 "
                            f"parameter set: {', '.join(sorted(_SSV_TYPES))}")
        p = ET.SubElement(ps, _q("ssv", "Parameter"), {"name": k})
        text = {"Integer": lambda x: str(int(x)), "Boolean": lambda x: "true" if x else "false",
                "Real": lambda x: repr(float(x))}[typ](v)
        ET.SubElement(p, _q("ssv", typ), {"value": text})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def _fmu_vars(path):
    md = read_model_description(str(path))
    return {v.name: v for v in md.modelVariables}


def _ssd(name, components, duration, step, description, connections=CONNECTIONS):
    """components: list of (name, source, vars {name: fmpy var}, connector names)."""
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"version": "1.0", "name": name, "generationTool": "nwmr-cosim"})
    system = ET.SubElement(root, _q("ssd", "System"), {"name": "NWMRLoop",
                                                       "description": description})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    for cname, source, variables, conns, ssv in components:
        comp = ET.SubElement(elements, _q("ssd", "Component"),
                             {"name": cname, "type": "application/x-fmu-sharedlibrary",
                              "source": source})
        cs = ET.SubElement(comp, _q("ssd", "Connectors"))
        for n in conns:
            var = variables[n]
            kind = var.causality
            c = ET.SubElement(cs, _q("ssd", "Connector"), {"name": n, "kind": kind})
            attrs = {"unit": var.unit} if getattr(var, "unit", None) else {}
            ET.SubElement(c, _q("ssc", "Real"), attrs)
        if ssv:
            pb = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            ET.SubElement(pb, _q("ssd", "ParameterBinding"),
                          {"source": ssv, "type": "application/x-ssp-parameter-set"})
    cons = ET.SubElement(system, _q("ssd", "Connections"))
    for a, ac, b, bc in connections:
        ET.SubElement(cons, _q("ssd", "Connection"),
                      {"startElement": a, "startConnector": ac, "endElement": b, "endConnector": bc})
    de = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                       {"startTime": "0.0", "stopTime": repr(float(duration))})
    ann = ET.SubElement(ET.SubElement(de, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        {"type": "com.opensimulationplatform"})
    alg = ET.SubElement(ann, _q("osp", "Algorithm"))
    ET.SubElement(alg, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": repr(float(step))})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


_README = """# {name}.ssp: the nwmr-cosim closed loop ({controller} on the '{traj}' reference)

Scenario `{name}`: {description}

Components: `reference` ({ref_fmu}), `controller` ({ctrl_fmu}), `plant` (NWMRPlant.fmu, FMI {version}.0,
native C). {inside} Run with a fixed communication step of {step} s (the controller period)
for {duration} s.

Parameter values: one parameter set named `{name}`, written as one .ssv file per component
(resources/<component>.ssv, each with that name), bound at component level; values are typed
as the FMU declares them (ssv:Real for Real / Float64, ssv:Integer for Integer / Int32).

* fmpy: `fmpy.ssp.simulation.simulate_ssp("{name}.ssp", stop_time={duration} - {step} / 2, step_size={step},
  parameter_set=nwmr_cosim.export.ssp.fmpy_parameter_set("{name}.ssp"))` -- fmpy ignores the SSD's
  parameter bindings, so pass them (names "component.variable"); or
  without nwmr-cosim: build an fmpy ParameterSet from the three .ssv files with those names.
* libcosim (libcosimpy): `CosimExecution.from_ssp_file("<unzipped dir>")`, which reads the
  DefaultExperiment and the component-level .ssv bindings.
* ecos (ecospy): `ecos simulate --path {name}.ssp --stepSize {step} --stopTime {duration}
  --parameterSet {name}` (or `EcosSimulation(ssp_path=..., step_size={step}).init(parameter_set="{name}")`).
  ecos applies no parameter set unless it is named, even when the SSP has only one: without
  `--parameterSet` the robot starts at the FMU's default posture (0, 0).

Coupling: all three masters exchange values only between steps, so the plant applies the torque
computed one step earlier (one step of delay around the loop compared with the nwmr-cosim
Python master, which calls the controller and then steps the plant within the same step).
fmpy starts every connection at 0.0 (the controller's first sample sees zeros); libcosim and
ecos pass the initial outputs before the first step. See docs/export.md for the measured
differences to the Python co-simulation.
"""


_INSIDE = {
    "native": "The reference and controller FMUs (and the disturbance source) are native C "
              "FMUs generated from the Python code: no Python is needed to run them.",
    "pythonfmu": "The reference and controller FMUs (and the disturbance source) are pythonfmu "
                 "FMUs (FMI 2.0): the host needs Python 3 with numpy, in the same interpreter "
                 "(fmpy, libcosimpy) or one the FMU can start."}


_README_DISTURBANCE = """
Disturbances: a fourth component `disturbance` (NWMRDisturbance.fmu) outputs the
scenario's F_d (N) and T_d (N.m) at its current time, connected to the plant's F_d, T_d. Its
value after step n-1 is the one at t_n, which the plant applies over [t_n, t_n + h]: the same
as the Python master (no delay on this path). fmpy's connections start at 0.0, so in fmpy
step 0 gets no disturbance even if one is active at t = 0; libcosim applies its initial value. Its parameters amplitude[i], t_start[i], t_end[i], frequency[i] are bound in
resources/disturbance.ssv (pass them to fmpy like the others); a t_end of 1e300 s stands for
"until the end".
"""


def loop_fmus(sc, cname, params, workdir, fmi_version=2, backend="native", platforms=None):
    """The FMUs of scenario sc's closed loop, exported into workdir, and their connections.

    Parameters
    ----------
    sc : scenarios.Scenario
    cname : str
        Controller name.
    params : dict
        From ``ssp_parameters``; gets the disturbance component's parameter values added, so
        they are bound like the others.
    workdir : Path
    fmi_version : {2, 3}
        FMI version of the plant and, with backend native, of every component (pythonfmu
        components are FMI 2.0 whatever this is).
    backend : {"native", "pythonfmu"}
        How the reference, controller and disturbance FMUs are built (export_fmu).
    platforms : None, "host", str or iterable of str
        With backend native: the binaries of every FMU, the plant's too (default: every platform
        whose compiler is installed); pythonfmu components are Linux-only, and so is then the
        plant.

    Returns
    -------
    (fmus, connections)
        fmus = {component: Path} in stepping order (disturbance first when the scenario has
        disturbances, then reference, controller, plant); connections = [(from, connector,
        to, connector)]. Shared by the SSP and the container FMU export.
    """
    workdir = Path(workdir)
    native = backend == "native"
    platforms = check_platforms(platforms) if native else "host"     # one report of a missing compiler
    kw = dict(backend=backend, fmi_version=fmi_version if native else 2, platforms=platforms if native else None)
    fmus, connections = {}, list(CONNECTIONS)
    if sc.disturbances:
        fmus["disturbance"] = export_disturbance(sc.disturbances, workdir / "NWMRDisturbance.fmu",
                                                 **kw)
        params["disturbance"] = {k: v.start for k, v in _fmu_vars(fmus["disturbance"]).items()
                                 if v.causality == "parameter" and k != "time_grid"}
        connections += DISTURBANCE_CONNECTIONS
    fmus["reference"] = export_reference(sc.trajectory, workdir / f"Reference_{sc.trajectory}.fmu",
                                         **kw, **sc.trajectory_params)
    fmus["controller"] = export_controller(cname, workdir / f"{cname}.fmu", **kw,
                                           **sc.gains.get(cname, {}))
    fmus["plant"] = Path(bundled_fmu(fmi_version, platforms=platforms))
    return fmus, connections


def export_ssp(scenario="offset", output=None, controller="AFNTSMDC", backend="native",
               fmi_version=2, platforms=None):
    """Write the SSP of a scenario's closed loop.

    Parameters
    ----------
    scenario : str
        Built-in name or TOML path.
    output : str or Path, optional
        The .ssp to write (default ``<scenario>.ssp``).
    controller : str
        CKC, RSMKC, CSMDC, AFNTSMDC.
    backend : {"native", "pythonfmu"}
        How the reference, controller and disturbance FMUs are built (export_fmu).
    fmi_version : {2, 3}
        FMI version of the FMUs inside (pythonfmu: 2). Keep 2 to run it in fmpy's SSP master
        (FMI 1/2 co-simulation only) and libcosim (libcosimpy 0.0.6: FMI 1/2); ecos
        (ssp_ecos) runs both.
    platforms : None, "host", str or iterable of str
        The binaries of the native FMUs inside (``loop_fmus``).

    Returns
    -------
    Path

    Raises
    ------
    UserError
        An unknown scenario, controller or backend, a bad FMI version or output path.

    Examples
    --------
    >>> nc.export_ssp(controller="nope")
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: controller = 'nope' is unknown; allowed: CKC, RSMKC, CSMDC, AFNTSMDC
    """
    platforms = check_backend(backend, fmi_version, platforms)
    params, sc, cname, traj = ssp_parameters(scenario, controller, allow_disturbances=True)
    output = output_file(output, ".ssp", f"{sc.name}.ssp")
    with tempfile.TemporaryDirectory(prefix="nwmr_ssp_") as td:
        fmus, connections = loop_fmus(sc, cname, params, td, fmi_version, backend, platforms)
        files = {c: (PLANT_FILE if c == "plant" else f"resources/{p.name}", p) for c, p in fmus.items()}
        conns = {c: [] for c in fmus}           # each component's connectors
        for a, ac, b, bc in connections:
            for comp, name in ((a, ac), (b, bc)):
                if name not in conns[comp]:
                    conns[comp].append(name)
        comps, ssvs = [], {}
        for comp in fmus:
            src, path = files[comp]
            variables = _fmu_vars(path)
            unknown = [k for k in params[comp] if k not in variables]
            if unknown:
                raise UserError(f"{comp}: parameters {', '.join(unknown)} are not in {path.name}")
            ssv_name = f"resources/{comp}.ssv" if params[comp] else None
            if ssv_name:
                # one parameter set, named after the scenario, spread over the components'
                # files: ecos applies the set of one name (--parameterSet), libcosim every
                # component-level binding, fmpy what fmpy_parameter_set collects
                ssvs[ssv_name] = _ssv(sc.name, params[comp],
                                      {k: variables[k].type for k in params[comp]})
            comps.append((comp, src, variables, conns[comp], ssv_name))
        ssd = _ssd(sc.name, comps, sc.duration, sc.step, sc.description or sc.name, connections)
        readme = _README.format(name=sc.name, controller=cname, traj=traj.name,
                                description=sc.description or "-", ref_fmu=fmus["reference"].name,
                                ctrl_fmu=fmus["controller"].name, step=sc.step, duration=sc.duration,
                                version=fmi_version, inside=_INSIDE[backend])
        if sc.disturbances:
            readme += _README_DISTURBANCE
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd)
            for src, path in files.values():
                z.write(path, src)
            for k, v in ssvs.items():
                z.writestr(k, v)
            z.writestr("resources/README.md", readme)
        data = buf.getvalue()
    return write_output(output, data)


# ---------------------------------------------------------------------------------------------
# running the SSP

@dataclass
class SSPResult:
    """Time series of one SSP run: t[n] = n h and the values at t[n] (n = 0..N).

    outputs: plant x, y, phi, v, omega; torques: the torque the plant applied over
    [t_n, t_n + h] (tau_R, tau_L at index n)."""
    master: str
    t: np.ndarray
    outputs: dict
    torques: dict


def read_ssv_files(ssp):
    with zipfile.ZipFile(ssp) as z:
        ssd = ET.fromstring(z.read("SystemStructure.ssd"))
        out = {}
        for comp in ssd.iter(_q("ssd", "Component")):
            vals = {}
            for pb in comp.iter(_q("ssd", "ParameterBinding")):
                src = pb.get("source")
                if not src:
                    continue
                ps = ET.fromstring(z.read(src))
                for p in ps.iter(_q("ssv", "Parameter")):
                    for typ in ("Real", "Integer", "Boolean"):
                        e = p.find(_q("ssv", typ))
                        if e is not None:
                            v = e.get("value")
                            vals[p.get("name")] = (float(v) if typ == "Real" else int(v) if typ == "Integer"
                                                   else v in ("true", "1"))
            out[comp.get("name")] = vals
        de = ssd.find(_q("ssd", "DefaultExperiment"))
        stop = float(de.get("stopTime")) if de is not None and de.get("stopTime") else None
        step = None
        for a in ssd.iter(_q("osp", "FixedStepAlgorithm")):
            step = float(a.get("baseStepSize"))
    return out, stop, step


def parameter_set_name(ssp):
    """The name of the SSP's parameter set (export_ssp writes one, named after the scenario), or
    None when it binds no parameters; the value to pass to ecos's ``--parameterSet``.

    Raises UserError if the component files carry more than one name."""
    names = set()
    with zipfile.ZipFile(ssp) as z:
        ssd = ET.fromstring(z.read("SystemStructure.ssd"))
        for pb in ssd.iter(_q("ssd", "ParameterBinding")):
            if pb.get("source"):
                names.add(ET.fromstring(z.read(pb.get("source"))).get("name"))
    if len(names) > 1:
        raise UserError(f"'{ssp}' has parameter sets {', '.join(sorted(map(str, names)))}; allowed: one")
    return next(iter(names), None)


def fmpy_parameter_set(ssp):
    """The SSP's component-level parameter values as an fmpy ParameterSet with the names
    "component.variable" that fmpy's simulate_ssp(parameter_set=...) expects."""
    vals, _, _ = read_ssv_files(ssp)
    ps = ParameterSet(name=parameter_set_name(ssp) or "nwmr-cosim")
    for comp, d in vals.items():
        for k, v in d.items():
            p = Parameter(name=f"{comp}.{k}")
            p.type = "Boolean" if isinstance(v, bool) else "Integer" if isinstance(v, int) else "Real"
            p.value = v
            ps.parameters.append(p)
    return ps


def run_ssp_fmpy(ssp, duration=None, step=None, pass_parameters=True):
    """Run the SSP in fmpy's SSP master. Returns SSPResult on t_n = n h.

    fmpy's result row k is labelled with the time *before* its step but holds the connector
    values after it (the outputs at t_{k+1}); here the rows are shifted to t_{k+1}, and t[0]
    gets the initial posture from the parameter set (fmpy records no initial outputs).
    pass_parameters=False runs it the way fmpy reads the SSD alone (bindings ignored).
    """
    vals, stop, h = read_ssv_files(ssp)
    duration = float(duration if duration is not None else stop)
    h = float(step if step is not None else h)
    n = int(round(duration / h))
    ps = fmpy_parameter_set(ssp) if pass_parameters else None
    try:
        rows = simulate_ssp(str(ssp), start_time=0.0, stop_time=n * h - 0.5 * h, step_size=h,
                            parameter_set=ps)
    except Exception as exc:
        raise FMUError(f"fmpy simulate_ssp failed on '{ssp}': {exc}") from None
    # rows: one per step (n of them); row k holds outputs at t_{k+1}, torque computed in step k
    p = vals.get("plant", {}) if pass_parameters else {}
    init = {"x": p.get("x0", 0.0), "y": p.get("y0", 0.0), "phi": p.get("phi0", 0.0),
            "v": p.get("v0", 0.0), "omega": p.get("omega0", 0.0)}
    m = len(rows)
    t = np.arange(m + 1) * h
    outputs = {k: np.concatenate(([init[k]], rows[f"plant.{k}"])) for k in PLANT_SIGNALS}
    # the plant's input connector after step k is the torque applied in step k+1; step 0 got 0.0
    torques = {k: np.concatenate(([0.0], rows[f"plant.{k}"])) for k in TORQUES}
    for k in TORQUES:          # the last exchanged torque is applied by no step: hold the last
        torques[k][-1] = torques[k][-2]
    return SSPResult("fmpy", t, outputs, torques)


def run_ssp_libcosim(ssp, duration=None, step=None, log_level="error"):
    """Run the SSP in libcosim (libcosimpy). Returns SSPResult on t_n = n h.

    libcosim reads the DefaultExperiment (stop time, OSP fixed-step annotation) and the
    component-level .ssv bindings itself; nothing is passed from here but the directory.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(getattr(CosimLogLevel, log_level.upper()))
    vals, stop, h = read_ssv_files(ssp)
    duration = float(duration if duration is not None else stop)
    h = float(step if step is not None else h)
    n = int(round(duration / h))
    names = list(PLANT_SIGNALS) + list(TORQUES)
    Y = np.full((n + 1, len(names)), np.nan)
    with tempfile.TemporaryDirectory(prefix="nwmr_ssp_cosim_") as td:
        with zipfile.ZipFile(ssp) as z:
            z.extractall(td)
        try:
            ex = CosimExecution.from_ssp_file(td)
        except AssertionError as exc:
            raise FMUError(f"libcosim cannot load '{ssp}': {exc}") from None
        infos = {s.name.decode(): s.index for s in ex.slave_infos()}
        pi = infos["plant"]
        pv = {v.name.decode(): v.reference for v in ex.slave_variables(pi)}
        obs = CosimObserver.create_last_value()
        ex.add_observer(obs)
        vrs = [pv[k] for k in names]
        for k in range(n):
            if not ex.step(1):
                raise FMUError(f"libcosim step {k} failed on '{ssp}'")
            Y[k + 1] = obs.last_real_values(pi, vrs)
        del obs, ex
    p = vals.get("plant", {})
    t = np.arange(n + 1) * h
    outputs = {k: Y[:, i].copy() for i, k in enumerate(PLANT_SIGNALS)}
    outputs["x"][0], outputs["y"][0], outputs["phi"][0] = p.get("x0", 0.0), p.get("y0", 0.0), p.get("phi0", 0.0)
    outputs["v"][0], outputs["omega"][0] = p.get("v0", 0.0), p.get("omega0", 0.0)
    # the plant's input value observed after step k is the one it used during step k
    torques = {}
    for i, k in enumerate(TORQUES):
        col = np.empty(n + 1)
        col[:n] = Y[1:, 5 + i]
        col[n] = col[n - 1]
        torques[k] = col
    return SSPResult("libcosim", t, outputs, torques)
