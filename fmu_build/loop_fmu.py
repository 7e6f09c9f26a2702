"""The closed loop as one native co-simulation FMU (FMI 2.0 and 3.0): the plant's C
(nwmr_model.c with the plant FMU's RK4), the CasADi-generated C of a controller, a reference
and a disturbance source (the ``SampledModel`` functions of the native FMUs) and the sensor
stage, compiled into one binary by the generic FMI layer (fmu_core.c in its sampled mode,
closed_loop_model.c as the model). No other FMU is loaded at run time.

    from fmu_build.loop_fmu import ClosedLoopModel, build_closed_loop_fmu
    model = ClosedLoopModel("NWMRLoop_offset_AFNTSMDC", "...", controller=ctrl_model,
                            reference=ref_model, disturbance=None, values={"dm": 3.6})
    build_closed_loop_fmu(model, "offset.fmu", fmi_version=3)

Variable table (value references: outputs, Real parameters, Integer parameters, FMI 3 time):

    outputs     the plant's outputs (x, y, phi, v, omega, theta_R, theta_L, omega_R, omega_L,
                tau_R_act, tau_L_act), the reference (x_r .. domega_r), the tracking errors
                x_e, y_e, phi_e of (14), tau_R, tau_L (what the plant applied over the last
                period, after torque_limit), F_d, T_d, the measurement x_meas .. omega_meas,
                and diag_<name> for each of the controller's diagnostics
    parameters  the plant's (fmu_build.plant_variables, same ranges; x0, y0, phi0 replaced by
                offset_x, offset_y, offset_phi from the reference start, as the master sets
                them), torque_limit, coupling (0 Gauss-Seidel, 1 Jacobi with one step of delay),
                sensor.encoder_cpr, sensor.delay_steps, and controller.<p>, reference.<p>,
                disturbance.<p> for the parameters of the three traced models (the controller's
                tunable gains stay tunable; reference and disturbance parameters are fixed; the
                sources' time_grid is not exposed: the loop's clock t0 + n h is exact)

fmu_build never imports nwmr_cosim: nwmr_cosim.export.codegen traces the SampledModels and
nwmr_cosim.export.closed_loop assembles the ClosedLoopModel (nwmr_cosim.sim.whole_run runs it).
"""

import dataclasses
import hashlib
import math
import re
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from . import build as plant_build
from . import sampled_fmu
from . import plant_variables as V
from .build import BuildError
from .sampled import Param, Port, SampledModel

C_DIR = Path(__file__).parent / "c"
GENERATED = "closed_loop_casadi.c"
STATIC = ["fmu_core.c", "sampled_params.c", "closed_loop_model.c", "closed_loop_plant.c"]
# included, not compiled on their own (closed_loop_plant.c includes the plant's C)
HEADERS = ["fp_contract.h", "model.h", "fmu_core.h", "rk4.h", "closed_loop.h", "nwmr_model.c"]
PLANT_HEADER = "plant_vars.h"
COUPLINGS = ("gauss-seidel", "jacobi")
# the plant's parameters the loop sets from its own (x0, y0, phi0 come from the offsets)
_SET_BY_LOOP = ("x0", "y0", "phi0")
_REF_OUT = ("x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r", "domega_r")


def sources(fmi_version):
    """C files compiled into the binary of an FMI `fmi_version` closed-loop FMU."""
    return STATIC + [GENERATED, f"fmi{fmi_version}_api.c"]


@dataclass(frozen=True)
class ClosedLoopModel:
    """Everything the builder needs for one closed-loop FMU.

    Attributes:
        model_identifier: FMI modelIdentifier and binary name (a C identifier).
        description: one line for modelDescription.xml.
        controller: SampledModel of kind "sampled" with the controller contract (inputs
            PLANT_SIGNALS + REFERENCE_SIGNALS, outputs tau_R, tau_L, diagnostics) and a
            ``period`` parameter: the loop period h (s).
        reference: SampledModel of kind "source" with the 7 reference outputs.
        disturbance: SampledModel of kind "source" with outputs F_d, T_d, or None (zero).
        values: start values of the loop's own parameters (plant names, offset_x, offset_y,
            offset_phi, torque_limit, coupling, sensor.encoder_cpr, sensor.delay_steps); the
            others keep their defaults.
        stop_time: DefaultExperiment stopTime (s).
    """
    model_identifier: str
    description: str
    controller: SampledModel
    reference: SampledModel
    disturbance: SampledModel | None = None
    values: dict = field(default_factory=dict)
    stop_time: float = 20.0

    @property
    def period(self):
        return float(next(p.start for p in self.controller.parameters if p.name == "period"))


# ---- the variable table ----

def _loop_parameters(values):
    """The loop's own Params (plant, offsets, actuator, coupling, sensor)."""
    out = []
    for v in V.VARIABLES:
        if v.causality != "parameter" or v.name in _SET_BY_LOOP:
            continue
        out.append(Param(v.name, v.unit, v.description, float(v.start), lo=float(v.min),
                         hi=float(v.max), tunable=False, integer=v.type == "Integer"))
    out += [Param("offset_x", "m", "initial x minus the reference's x_r at the start time", 0.0, -100.0, 100.0,
                  tunable=False),
            Param("offset_y", "m", "initial y minus the reference's y_r at the start time", 0.0, -100.0, 100.0,
                  tunable=False),
            Param("offset_phi", "rad", "initial phi minus the reference's phi_r at the start time", 0.0,
                  -math.pi, math.pi, tunable=False),
            Param("torque_limit", "N.m", "master-side clip of each commanded torque to +/- torque_limit "
                  "(0: none)", 0.0, 0.0, 1e3, tunable=False),
            Param("coupling", "1", "0 = Gauss-Seidel (the project's master: the torque computed from "
                  "y(t_n) drives the plant over [t_n, t_n + h]), 1 = Jacobi (the plant gets the "
                  "previous sample's torque, 0 in the first period; ssp.delayed_loop)", 0, 0.0, 1.0,
                  tunable=False, integer=True),
            Param("sensor.encoder_cpr", "1", "encoder counts per wheel revolution; > 0: odometry from "
                  "the quantised wheel angles (sensors.SensorModel), 0: exact measurements", 0, 0.0, 1e9,
                  tunable=False, integer=True),
            Param("sensor.delay_steps", "1", "measurement delay in samples (0 or 1)", 0, 0.0, 1.0,
                  tunable=False, integer=True)]
    known = {p.name for p in out}
    bad = sorted(set(values) - known)
    if bad:
        raise BuildError(f"values {bad} are not parameters of the closed loop; allowed: {sorted(known)}")
    return [dataclasses.replace(p, start=values[p.name]) if p.name in values else p for p in out]


def _prefixed(prefix, params, tunable):
    out = []
    for p in params:
        if p.name == "time_grid":
            continue
        q = dataclasses.replace(p, name=f"{prefix}.{p.name}")
        if not tunable or p.name == "period":
            q = dataclasses.replace(q, tunable=False)
        out.append(q)
    return out


def table(model):
    """(outputs, parameters) of the closed loop: tuples of Port and Param, in value-reference
    order of the Reals (outputs, then Real parameters) and then the Integers."""
    ctrl, ref = model.controller, model.reference
    units = {v.name: v.unit for v in V.VARIABLES}
    outs = [Port(n, units[n], next(v.description for v in V.VARIABLES if v.name == n)) for n in V.OUTPUTS]
    outs += [Port(p.name, p.unit, f"reference {p.description}".strip()) for p in ref.outputs]
    outs += [Port("x_e", "m", "tracking error x_e of (14), robot frame"),
             Port("y_e", "m", "tracking error y_e of (14), robot frame"),
             Port("phi_e", "rad", "tracking error phi_e of (14), wrapped to (-pi, pi]"),
             Port("tau_R", "N.m", "right wheel torque the plant applied over the last period (after torque_limit)"),
             Port("tau_L", "N.m", "left wheel torque the plant applied over the last period (after torque_limit)"),
             Port("F_d", "N", "disturbance force applied over the last period"),
             Port("T_d", "N.m", "disturbance torque applied over the last period")]
    for n, u in (("x", "m"), ("y", "m"), ("phi", "rad"), ("v", "m/s"), ("omega", "rad/s")):
        outs.append(Port(f"{n}_meas", u, f"measured {n} of the last sample (sensor stage, before its delay)"))
    outs += [Port(f"diag_{p.name}", p.unit, p.description) for p in ctrl.outputs[2:]]
    params = _loop_parameters(model.values)
    params += _prefixed("controller", ctrl.parameters, tunable=True)
    params += _prefixed("reference", ref.parameters, tunable=False)
    if model.disturbance is not None:
        params += _prefixed("disturbance", model.disturbance.parameters, tunable=False)
    return tuple(outs), tuple(params)


def as_sampled(model):
    """The table as a SampledModel (no inputs), for sampled_fmu.py's XML writers."""
    outs, params = table(model)
    return SampledModel(model_identifier=model.model_identifier, description=model.description,
                        kind="sampled", period=model.period, inputs=(), outputs=outs,
                        parameters=params, states=(), init=None, step=None,
                        stop_time=model.stop_time)


def check_model(model):
    """Refuse a ClosedLoopModel the builder cannot turn into a valid FMU (BuildError)."""
    if not isinstance(model, ClosedLoopModel):
        raise BuildError(f"model = {type(model).__name__} is out of range; allowed: a ClosedLoopModel")
    if not sampled_fmu.IDENT.match(model.model_identifier):
        raise BuildError(f"model_identifier = {model.model_identifier!r} is out of range; allowed: a C identifier")
    ctrl, ref, dist = model.controller, model.reference, model.disturbance
    sampled_fmu.check_model(ctrl)
    sampled_fmu.check_model(ref)
    if ctrl.kind != "sampled" or [p.name for p in ctrl.inputs] != ["x", "y", "phi", "v", "omega", *_REF_OUT]:
        raise BuildError("controller: allowed: a sampled model with the inputs x, y, phi, v, omega and the reference")
    if [p.name for p in ctrl.outputs[:2]] != ["tau_R", "tau_L"]:
        raise BuildError("controller: allowed: a sampled model whose first outputs are tau_R, tau_L")
    if "period" not in [p.name for p in ctrl.parameters] or not model.period > 0:
        raise BuildError("controller: allowed: a sampled model with a parameter period > 0")
    if ref.kind != "source" or tuple(p.name for p in ref.outputs) != _REF_OUT:
        raise BuildError(f"reference: allowed: a source with the outputs {', '.join(_REF_OUT)}")
    if dist is not None:
        sampled_fmu.check_model(dist)
        if dist.kind != "source" or [p.name for p in dist.outputs] != ["F_d", "T_d"]:
            raise BuildError("disturbance: allowed: a source with the outputs F_d, T_d, or None")
    outs, params = table(model)
    names = [v.name for v in (*outs, *params)]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise BuildError(f"variable names {dup} are used twice")
    for p in params:
        if not sampled_fmu.in_range(p, float(p.start)) or (p.integer and float(p.start) != int(p.start)):
            raise BuildError(f"parameter {p.name}: start {p.start!r} is out of its own range; allowed: "
                             f"{sampled_fmu.describe(p)}")


# ---- C generation ----

def generate_casadi(model):
    """(C text of the four functions, {name: (sz_arg, sz_res, sz_iw, sz_w)})."""
    import casadi as ca
    fs = [sampled_fmu.dense(model.controller.init, "cl_ctrl_init"),
          sampled_fmu.dense(model.controller.step, "cl_ctrl_step"),
          sampled_fmu.dense(model.reference.step, "cl_ref_step")]
    if model.disturbance is not None:
        fs.append(sampled_fmu.dense(model.disturbance.step, "cl_dist_step"))
    cg = ca.CodeGenerator(GENERATED, {"with_header": False, "casadi_real": "double",
                                      "casadi_int": "long long int"})
    for f in fs:
        cg.add(f)
    text = cg.dump()
    includes = set(re.findall(r"#include\s*[<\"]([^>\"]+)", text))
    if includes - {"math.h"}:
        raise BuildError(f"CasADi's generated C includes {sorted(includes)}; allowed: math.h only")
    sizes = {f.name(): (f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w()) for f in fs}
    return sampled_fmu.generated_c("fmu_build/loop_fmu.py", text), sizes


def _c_ident(name):
    return "".join(c if c.isalnum() else "_" for c in name)


def generate_header(model, guid, sizes):
    """Text of the closed loop's model_vars.h (the sampled layer's tables + the loop's)."""
    sm = as_sampled(model)
    text = sampled_fmu.generate_header(
        dataclasses.replace(sm, kind="sampled"), guid,
        {"sm_init": (1, 1, 0, 0), "sm_step": (1, 1, 0, 0)})
    reals, ints = sampled_fmu.layout(sm)
    allv = reals + ints
    vr = {v.name: i for i, (v, _) in enumerate(allv)}
    L = ["", "/* ---- the closed loop (fmu_build/loop_fmu.py) ---- */", "#define MODEL_STEP_MULTIPLES 1"]
    plant_vr = {v.name: i for i, v in enumerate(V.VARIABLES)}
    L.append(f"#define PLANT_N_REALS {len(V.REALS)}")
    L += [f"#define PVR_{v.name} {plant_vr[v.name]}" for v in V.REALS]
    L += [f"#define N_PLANT_OUT {len(V.OUTPUTS)}",
          "static const int PLANT_OUT_PVR[N_PLANT_OUT] = {" + ", ".join(str(plant_vr[n]) for n in V.OUTPUTS) + "};"]
    pmap = [(vr[v.name], plant_vr[v.name]) for v in V.REALS if v.causality == "parameter" and v.name not in _SET_BY_LOOP]
    L += [f"#define N_PLANT_MAP {len(pmap)}",
          "static const int PLANT_MAP_VR[N_PLANT_MAP] = {" + ", ".join(str(a) for a, _ in pmap) + "};",
          "static const int PLANT_MAP_PVR[N_PLANT_MAP] = {" + ", ".join(str(b) for _, b in pmap) + "};"]
    for n in ("n_substeps", "offset_x", "offset_y", "offset_phi", "torque_limit", "coupling",
              "sensor.encoder_cpr", "sensor.delay_steps"):
        L.append(f"#define VR_{_c_ident(n)} {vr[n]}")
    L += [f"#define OUT_PLANT {vr[V.OUTPUTS[0]]}", f"#define OUT_REF {vr['x_r']}", f"#define OUT_ERR {vr['x_e']}",
          f"#define OUT_TAU {vr['tau_R']}", f"#define OUT_DIST {vr['F_d']}", f"#define OUT_MEAS {vr['x_meas']}"]
    ctrl, ref, dist = model.controller, model.reference, model.disturbance
    ndiag = len(ctrl.outputs) - 2
    L += [f"#define N_DIAG {ndiag}", f"#define OUT_DIAG {vr['diag_' + ctrl.outputs[2].name] if ndiag else 0}"]
    # contiguity of the output groups is what the C relies on
    order = [v.name for v, _ in allv]
    for first, names in ((V.OUTPUTS[0], V.OUTPUTS), ("x_r", _REF_OUT), ("x_e", ("x_e", "y_e", "phi_e")),
                         ("tau_R", ("tau_R", "tau_L")), ("F_d", ("F_d", "T_d")),
                         ("x_meas", ("x_meas", "y_meas", "phi_meas", "v_meas", "omega_meas")),
                         *((("diag_" + ctrl.outputs[2].name, ["diag_" + p.name for p in ctrl.outputs[2:]]),) if ndiag else ())):
        i = order.index(first)
        if order[i:i + len(names)] != list(names):
            raise BuildError(f"the outputs {list(names)} are not contiguous in the table (closed_loop_model.c needs them so)")

    def pvrs(prefix, params):
        return [str(vr[f"{prefix}.{p.name}"]) if p.name != "time_grid" else "-1" for p in params]

    def arr(name, vals):
        return f"static const int {name}[{max(len(vals), 1)}] = {{{', '.join(vals) or '0'}}};"

    for tag, fname in (("CTRL_INIT", "cl_ctrl_init"), ("CTRL_STEP", "cl_ctrl_step"), ("REF_STEP", "cl_ref_step"),
                       *((("DIST_STEP", "cl_dist_step"),) if dist is not None else ())):
        a, r, iw, w = sizes[fname]
        L += [f"#define {tag} {fname}", f"#define {tag}_SZ_ARG {a}", f"#define {tag}_SZ_RES {r}",
              f"#define {tag}_SZ_IW {iw}", f"#define {tag}_SZ_W {w}"]
    L += [f"#define CTRL_NY {len(ctrl.outputs)}", f"#define CTRL_NX {len(ctrl.states)}",
          f"#define CTRL_NP {len(ctrl.parameters)}", arr("CTRL_P_VR", pvrs("controller", ctrl.parameters)),
          f"#define CTRL_PERIOD_VR {vr['controller.period']}",
          f"#define REF_NP {len(ref.parameters)}", arr("REF_P_VR", pvrs("reference", ref.parameters)),
          f"#define HAS_DIST {0 if dist is None else 1}"]
    if dist is not None:
        L += [f"#define DIST_NP {len(dist.parameters)}", arr("DIST_P_VR", pvrs("disturbance", dist.parameters))]
    # the discrete state: plant R[], controller state, n, odometry, delay and Jacobi buffers
    off = 0
    for name, n in (("X_PLANT", len(V.REALS)), ("X_CTRL", len(ctrl.states)), ("X_N", 1), ("X_EST", 3),
                    ("X_PREV", 2), ("X_MPREV", 5), ("X_JAC", 2)):
        L.append(f"#define {name} {off}")
        off += n
    L.append("")
    if "#define N_DISCRETE 0\n" not in text:
        raise BuildError("sampled_fmu.generate_header no longer writes N_DISCRETE 0 for a model without states")
    text = text.replace("#define N_DISCRETE 0\n", f"#define N_DISCRETE {off}\n")
    return text.replace("\n#endif\n", "\n" + "\n".join(L) + "\n#endif\n")


# ---- build ----

def guid(model, casadi_c):
    """Hash of everything that goes into the binary and the variable table."""
    h = hashlib.sha256()
    h.update(casadi_c.encode())
    h.update(repr((model.model_identifier, model.description, table(model), model.stop_time)).encode())
    h.update(plant_build.source_digest().encode())
    for f in sorted(set(STATIC + HEADERS + ["fmi2_api.c", "fmi3_api.c"])):
        h.update(f.encode() + (C_DIR / f).read_bytes())
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "nwmr-cosim-closed-loop:" + h.hexdigest())) + "}"


# the generated C has unused parameters, the plant's C included in closed_loop_plant.c unused
# functions (its FMI-facing parts)
WARNINGS = ("-Wno-unused-parameter", "-Wno-unused-function")


def build_closed_loop_fmu(model, output, fmi_version=3, cc="gcc", platforms=None):
    """Build the closed-loop co-simulation FMU.

    Parameters
    ----------
    model : ClosedLoopModel
    output : str or Path
        File to write (suffix .fmu); written atomically (a name unique to this call, then
        renamed), parent directories created.
    fmi_version : int
        2 (FMI 2.0 CS) or 3 (FMI 3.0 CS).
    cc : str
        The host's C compiler command.
    platforms : None, "host", str or iterable of str
        The binaries it carries (``fmu_build.build.resolve_platforms``; default: every
        platform whose compiler is installed).

    Returns
    -------
    Path
        The FMU written.

    Raises
    ------
    BuildError
        The description is invalid (one line) or the compiler failed (its output).
    """
    if fmi_version not in (2, 3):
        raise BuildError(f"fmi_version = {fmi_version!r} is out of range; allowed: 2 or 3")
    output = Path(output)
    if output.suffix != ".fmu":
        raise BuildError(f"output = {str(output)!r} is out of range; allowed: a file name ending in .fmu")
    check_model(model)
    casadi_c, sizes = generate_casadi(model)
    g = guid(model, casadi_c)
    sm = as_sampled(model)
    output.parent.mkdir(parents=True, exist_ok=True)
    files = sources(fmi_version)
    xml = (sampled_fmu.model_description_fmi2(sm, g, files) if fmi_version == 2
           else sampled_fmu.model_description_fmi3(sm, g))
    xml = xml.replace('generationTool="nwmr-cosim fmu_build.sampled_fmu"', 'generationTool="nwmr-cosim fmu_build.loop_fmu"')
    return plant_build.write_fmu(
        output, fmi_version, model.model_identifier, f"the FMI {fmi_version} closed loop",
        copied=STATIC + HEADERS + [f"fmi{fmi_version}_api.c"],
        written={GENERATED: casadi_c, "model_vars.h": generate_header(model, g, sizes),
                 PLANT_HEADER: plant_build.generate_header(plant_build.plant_guid())},
        model_description=xml, files=files, platforms=platforms, cc=cc, warnings=WARNINGS)
