"""Native co-simulation FMUs (FMI 2.0 and 3.0) of sampled models: a `SampledModel`'s CasADi
functions become C with CasADi's code generator (the generated C includes only math.h), the
generic FMI layer (fmu_core.c, fmi2_api.c / fmi3_api.c) and sampled_model.c serve it, gcc
builds the binary (linked with -lm only), and the FMU carries `sources/` (+
buildDescription.xml for FMI 3) so `fmpy compile` rebuilds it.

    from fmu_build.sampled_fmu import build_native_fmu
    build_native_fmu(model, "NWMR_CKC.fmu", fmi_version=3)

The builder knows nothing about controllers: everything comes from the SampledModel (its
variable table, kind, period and the two functions). Value references: inputs, outputs, Real
parameters (R[] in C), then Integer parameters (I[]), then, in FMI 3, `time`.
"""

import hashlib
import math
import re
import uuid
from pathlib import Path

from .build import BuildError, write_fmu
from .sampled import SampledModel
from .plant_variables import UNITS

C_DIR = Path(__file__).parent / "c"
CORE_SOURCES = ["fmu_core.c", "sampled_model.c", "sampled_params.c"]
GENERATED = "sampled_casadi.c"
HEADERS = ["fp_contract.h", "model.h", "fmu_core.h"]
IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def sources(fmi_version):
    """C files compiled into the binary of an FMI `fmi_version` sampled FMU."""
    return CORE_SOURCES + [GENERATED, f"fmi{fmi_version}_api.c"]


# ---- checks of the description ----

def _fail(msg):
    raise BuildError(msg)


def describe(p):
    """The allowed range as the Python constructors word it (controllers/base.py)."""
    parts = []
    if p.lo is not None:
        parts.append(f"{'>' if p.lo_open else '>='} {p.lo:g}")
    if p.hi is not None:
        parts.append(f"{'<' if p.hi_open else '<='} {p.hi:g}")
    if p.nonzero:
        parts.append("!= 0")
    return " and ".join(parts) if parts else "a finite number"


def in_range(p, v):
    if not math.isfinite(v):
        return False
    if p.lo is not None and (v <= p.lo if p.lo_open else v < p.lo):
        return False
    if p.nonzero and v == 0.0:
        return False
    return not (p.hi is not None and (v >= p.hi if p.hi_open else v > p.hi))


def _shape_check(f, what, n_in, n_out):
    if f.n_in() != len(n_in) or f.n_out() != len(n_out):
        _fail(f"{what} has {f.n_in()} inputs and {f.n_out()} outputs; allowed: {len(n_in)} and {len(n_out)}")
    for i, n in enumerate(n_in):
        if f.numel_in(i) != n or f.size2_in(i) not in (1, 0 if n == 0 else 1):
            _fail(f"{what} input {i} ({f.name_in(i)}) has shape {f.size_in(i)}; allowed: a column of {n}")
    for i, n in enumerate(n_out):
        if f.numel_out(i) != n:
            _fail(f"{what} output {i} ({f.name_out(i)}) has shape {f.size_out(i)}; allowed: a column of {n}")


def check_model(model):
    """Refuse a SampledModel the builder cannot turn into a valid FMU (BuildError)."""
    if not isinstance(model, SampledModel):
        _fail(f"model = {type(model).__name__} is out of range; allowed: a fmu_build.sampled.SampledModel")
    if not IDENT.match(model.model_identifier):
        _fail(f"model_identifier = {model.model_identifier!r} is out of range; allowed: a C identifier")
    if model.kind not in ("sampled", "source"):
        _fail(f"kind = {model.kind!r} is out of range; allowed: 'sampled', 'source'")
    if not (model.period > 0 and math.isfinite(model.period)):
        _fail(f"period = {model.period!r} is out of range; allowed: > 0")
    if model.kind == "source" and model.inputs:
        _fail(f"inputs = {[v.name for v in model.inputs]} are out of range for kind 'source'; allowed: none")
    names = [v.name for v in (*model.inputs, *model.outputs, *model.parameters)]
    dup = sorted({n for n in names if names.count(n) > 1} | ({"time"} & set(names)))
    if dup:
        _fail(f"variable names {dup} are used twice (or 'time', the independent variable)")
    for p in model.parameters:
        if not in_range(p, float(p.start)) or (p.integer and float(p.start) != int(p.start)):
            _fail(f"parameter {p.name}: start {p.start!r} is out of its own range; allowed: {describe(p)}")
    if model.time_grid is not None and model.time_grid not in [p.name for p in model.parameters]:
        _fail(f"time_grid = {model.time_grid!r} is out of range; allowed: the name of a parameter")
    nu, ny, np_, nx = len(model.inputs), len(model.outputs), len(model.parameters), len(model.states)
    _shape_check(model.init, "init", [np_], [nx])
    _shape_check(model.step, "step", [1, nu, np_, nx], [ny, nx])


# ---- C generation ----

def dense(f, name):
    """f renamed, with dense outputs (the generated C then writes every entry)."""
    import casadi as ca
    ins = f.sx_in() if f.is_a("SXFunction") else f.mx_in()
    outs = f.call(ins)
    return ca.Function(name, ins, [ca.densify(o) for o in outs])


def generate_casadi(model):
    """(C text of init and step, {name: (sz_arg, sz_res, sz_iw, sz_w)})."""
    import casadi as ca
    fs = [dense(model.init, "sm_init"), dense(model.step, "sm_step")]
    cg = ca.CodeGenerator(GENERATED, {"with_header": False, "casadi_real": "double",
                                      "casadi_int": "long long int"})
    for f in fs:
        cg.add(f)
    text = cg.dump()
    includes = set(re.findall(r"#include\s*[<\"]([^>\"]+)", text))
    if includes - {"math.h"}:
        _fail(f"CasADi's generated C includes {sorted(includes)}; allowed: math.h only")
    sizes = {f.name(): (f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w()) for f in fs}
    return generated_c("fmu_build/sampled_fmu.py", text), sizes


# CasADi marks its functions CASADI_SYMBOL_EXPORT (dllexport on Windows, default visibility with
# GCC_HASCLASSVISIBILITY): inside an FMU they are internals the FMI layer calls, so an empty
# definition before the generated code keeps them out of every binary's export table, also
# when an importer builds the FMU from sources/
HIDE_CASADI = ("/* nwmr-cosim: CasADi's functions are internal to the FMU, not exported */\n"
               "#define CASADI_SYMBOL_EXPORT\n")


def generated_c(writer, text):
    """CasADi's C text as written into sources/: a line naming its writer, the include of
    fp_contract.h (no FMA contraction in any importer's build; CasADi's C has most of the
    a * b + c), HIDE_CASADI, then CasADi's text."""
    return (f"/* Generated by {writer} with CasADi's code generator: do not edit. */\n"
            '#include "fp_contract.h"\n' + HIDE_CASADI + text)


def layout(model):
    """(reals, integers): the variables in value-reference order, with causality."""
    reals = [(v, "input") for v in model.inputs] + [(v, "output") for v in model.outputs]
    reals += [(p, "parameter") for p in model.parameters if not p.integer]
    ints = [(p, "parameter") for p in model.parameters if p.integer]
    return reals, ints


def _c_str(s):
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def generate_header(model, guid, sizes):
    """Text of model_vars.h for sampled_model.c and the generic layer."""
    reals, ints = layout(model)
    allv = reals + ints
    vr = {v.name: i for i, (v, _) in enumerate(allv)}
    caus = {"parameter": "CAUSALITY_PARAMETER", "input": "CAUSALITY_INPUT", "output": "CAUSALITY_OUTPUT"}
    pidx = {p.name: k for k, p in enumerate(model.parameters)}
    P = model.parameters

    def arr(ctype, name, n, vals):
        body = ", ".join(vals) if vals else "0"
        return f"static const {ctype} {name}[{n if vals else 1}] = {{{body}}};"

    flags = [" | ".join(f for f, on in (("PARAM_HAS_LO", p.lo is not None), ("PARAM_HAS_HI", p.hi is not None),
                                        ("PARAM_LO_OPEN", p.lo_open), ("PARAM_HI_OPEN", p.hi_open),
                                        ("PARAM_NONZERO", p.nonzero)) if on) or "0"
             for p in P]
    L = ["/* Generated by fmu_build/sampled_fmu.py from a SampledModel: do not edit. */",
         "#ifndef MODEL_VARS_H", "#define MODEL_VARS_H", "#include <math.h>", "",
         f"#define MODEL_IDENTIFIER_STRING {_c_str(model.model_identifier)}",
         f"#define MODEL_GUID {_c_str(guid)}",
         "#define MODEL_SAMPLED 1", "#define MODEL_HAS_ME 0", "#define MODEL_CHECK_ON_SET 1",
         f"#define MODEL_KIND_SOURCE {1 if model.kind == 'source' else 0}",
         f"#define MODEL_PERIOD {float(model.period)!r}",
         f"#define N_REALS {len(reals)}", f"#define N_INTEGERS {len(ints)}", "#define N_STATES 0",
         f"#define N_DISCRETE {len(model.states)}", f"#define N_INPUTS {len(model.inputs)}",
         f"#define N_OUTPUTS {len(model.outputs)}", f"#define N_PARAMS {len(P)}",
         f"#define TIME_GRID_PARAM {pidx[model.time_grid] if model.time_grid else -1}",
         "#define PARAM_HAS_LO 1", "#define PARAM_HAS_HI 2", "#define PARAM_LO_OPEN 4", "#define PARAM_HI_OPEN 8",
         "#define PARAM_NONZERO 16",
         "#define VAR_TUNABLE(vr) (VAR_TUNABLE_TABLE[vr])", "",
         "enum { CAUSALITY_PARAMETER, CAUSALITY_INPUT, CAUSALITY_OUTPUT, CAUSALITY_LOCAL };", ""]
    for fname, macro in (("sm_init", "SM_INIT"), ("sm_step", "SM_STEP")):
        a, r, iw, w = sizes[fname]
        L += [f"#define {macro} {fname}", f"#define {macro}_SZ_ARG {a}", f"#define {macro}_SZ_RES {r}",
              f"#define {macro}_SZ_IW {iw}", f"#define {macro}_SZ_W {w}"]
    n_all = "N_REALS + N_INTEGERS"
    L += ["",
          arr("char *const", "VAR_NAMES", n_all, [_c_str(v.name) for v, _ in allv]),
          arr("signed char", "VAR_CAUSALITY", n_all, [caus[c] for _, c in allv]),
          arr("signed char", "VAR_TUNABLE_TABLE", n_all, ["1" if c == "parameter" and v.tunable else "0" for v, c in allv]),
          arr("int", "VAR_PARAM_INDEX", n_all, [str(pidx.get(v.name, -1)) if c == "parameter" else "-1" for v, c in allv]),
          arr("double", "REAL_START", "N_REALS", [repr(float(v.start)) if c == "parameter" else "0.0" for v, c in reals]),
          arr("int", "INTEGER_START", "N_INTEGERS", [str(int(v.start)) for v, _ in ints]),
          arr("int", "INPUT_VR", "N_INPUTS", [str(vr[v.name]) for v in model.inputs]),
          arr("int", "OUTPUT_VR", "N_OUTPUTS", [str(vr[v.name]) for v in model.outputs]),
          arr("int", "PARAM_VR", "N_PARAMS", [str(vr[p.name]) for p in P]),
          arr("double", "PARAM_LO", "N_PARAMS", [repr(float(p.lo)) if p.lo is not None else "0.0" for p in P]),
          arr("double", "PARAM_HI", "N_PARAMS", [repr(float(p.hi)) if p.hi is not None else "0.0" for p in P]),
          arr("int", "PARAM_FLAGS", "N_PARAMS", flags),
          arr("char *const", "PARAM_ALLOWED", "N_PARAMS", [_c_str(describe(p)) for p in P]),
          "", "#endif", ""]
    return "\n".join(L)


# ---- model descriptions ----

def _attrs(**kw):
    from xml.sax.saxutils import quoteattr  # here: it loads urllib and http, ~15 ms of every command's start
    return "".join(f" {k}={quoteattr(str(v))}" for k, v in kw.items() if v is not None)


def _unit(u):
    return None if u in ("1", "", None) else u


def _unit_definitions(model):
    from xml.sax.saxutils import quoteattr  # here: it loads urllib and http, ~15 ms of every command's start
    used = sorted({_unit(v.unit) for v in (*model.inputs, *model.outputs, *model.parameters)} - {None} | {"s"})
    out = ["  <UnitDefinitions>"]
    for name in used:
        exps = UNITS.get(name)
        base = f"<BaseUnit{_attrs(**exps)}/>" if exps else ""
        out.append(f"    <Unit name={quoteattr(name)}>{base}</Unit>")
    return out + ["  </UnitDefinitions>"]


def _bounds(p):
    num = (lambda x: str(int(x))) if p.integer else (lambda x: repr(float(x)))
    return dict(min=None if p.lo is None else num(p.lo), max=None if p.hi is None else num(p.hi))


def _param_desc(p):
    # the XML's min/max are closed; an excluded bound is stated in the description
    return f"{p.description} (allowed: {describe(p)})".strip()


def _header(model, version, guid):
    key = "guid" if version == 2 else "instantiationToken"
    return [f'<?xml version="1.0" encoding="UTF-8"?>',
            f'<fmiModelDescription fmiVersion="{version}.0"'
            f'{_attrs(modelName=model.model_identifier, description=model.description, **{key: guid})}'
            ' generationTool="nwmr-cosim fmu_build.sampled_fmu" variableNamingConvention="flat"'
            + (' numberOfEventIndicators="0">' if version == 2 else ">")]


_LOG = ["  <LogCategories>", '    <Category name="logStatusError" description="errors: bad parameters, inputs, call order"/>',
        '    <Category name="logStatusWarning" description="warnings: step size differs from the period"/>',
        "  </LogCategories>"]


def _experiment(model):
    return f'  <DefaultExperiment startTime="0" stopTime="{float(model.stop_time)!r}" stepSize="{float(model.period)!r}"/>'


def model_description_fmi2(model, guid, files=None):
    """Text of the FMI 2.0 (co-simulation) modelDescription.xml (files: the C sources, default
    a sampled model's)."""
    reals, ints = layout(model)
    files = "".join(f'<File name="{f}"/>' for f in (files or sources(2)))
    x = _header(model, 2, guid)
    x.append(f'  <CoSimulation modelIdentifier="{model.model_identifier}" canHandleVariableCommunicationStepSize="true"'
             ' canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true">'
             f'<SourceFiles>{files}</SourceFiles></CoSimulation>')
    x += _unit_definitions(model) + _LOG + [_experiment(model), "  <ModelVariables>"]
    for vr, (v, c) in enumerate(reals + ints):
        if c == "parameter":
            head = _attrs(name=v.name, valueReference=vr, description=_param_desc(v), causality="parameter",
                          variability="tunable" if v.tunable else "fixed")
            if v.integer:
                body = f"<Integer{_attrs(start=int(v.start), **_bounds(v))}/>"
            else:
                body = f"<Real{_attrs(unit=_unit(v.unit), start=repr(float(v.start)), **_bounds(v))}/>"
        elif c == "input":
            head = _attrs(name=v.name, valueReference=vr, description=v.description, causality="input", variability="continuous")
            body = f"<Real{_attrs(unit=_unit(v.unit), start='0.0')}/>"
        else:
            head = _attrs(name=v.name, valueReference=vr, description=v.description, causality="output",
                          variability="continuous", initial="calculated")
            body = f"<Real{_attrs(unit=_unit(v.unit))}/>"
        x.append(f"    <ScalarVariable{head}>{body}</ScalarVariable>")
    out_idx = [i + 1 for i, (_, c) in enumerate(reals) if c == "output"]
    x += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    x += [f'      <Unknown index="{i}" dependencies=""/>' for i in out_idx]
    x += ["    </Outputs>", "    <InitialUnknowns>"]
    x += [f'      <Unknown index="{i}"/>' for i in out_idx]
    x += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(x)


def model_description_fmi3(model, guid):
    """Text of the FMI 3.0 (co-simulation) modelDescription.xml."""
    reals, ints = layout(model)
    x = _header(model, 3, guid)
    x.append(f'  <CoSimulation modelIdentifier="{model.model_identifier}" canHandleVariableCommunicationStepSize="true"'
             ' canGetAndSetFMUState="true" canSerializeFMUState="true" hasEventMode="false"/>')
    x += _unit_definitions(model) + _LOG + [_experiment(model), "  <ModelVariables>"]
    x.append(f'    <Float64 name="time" valueReference="{len(reals) + len(ints)}" causality="independent"'
             ' variability="continuous" unit="s" description="simulation time"/>')
    for vr, (v, c) in enumerate(reals + ints):
        if c == "parameter":
            tag = "Int32" if v.integer else "Float64"
            start = str(int(v.start)) if v.integer else repr(float(v.start))
            x.append(f"    <{tag}{_attrs(name=v.name, valueReference=vr, description=_param_desc(v), causality='parameter', variability='tunable' if v.tunable else 'fixed', unit=None if v.integer else _unit(v.unit), start=start, **_bounds(v))}/>")
        elif c == "input":
            x.append(f"    <Float64{_attrs(name=v.name, valueReference=vr, description=v.description, causality='input', variability='continuous', unit=_unit(v.unit), start='0.0')}/>")
        else:
            x.append(f"    <Float64{_attrs(name=v.name, valueReference=vr, description=v.description, causality='output', variability='continuous', initial='calculated', unit=_unit(v.unit))}/>")
    outs = [vr for vr, (_, c) in enumerate(reals) if c == "output"]
    x += ["  </ModelVariables>", "  <ModelStructure>"]
    x += [f'    <Output valueReference="{vr}" dependencies=""/>' for vr in outs]
    x += [f'    <InitialUnknown valueReference="{vr}"/>' for vr in outs]
    x += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(x)


# ---- build ----

def model_guid(model, casadi_c):
    """Hash of everything that goes into the binary and the variable table."""
    h = hashlib.sha256()
    h.update(casadi_c.encode())
    h.update(repr((model.model_identifier, model.kind, model.period, model.inputs, model.outputs,
                   model.parameters, model.states, model.time_grid)).encode())
    for f in sorted(set(CORE_SOURCES + HEADERS + ["fmi2_api.c", "fmi3_api.c"])):
        h.update(f.encode() + (C_DIR / f).read_bytes())
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "nwmr-cosim-native:" + h.hexdigest())) + "}"


# CasADi's generated code has unused parameters: allowed in that file and no other
FILE_WARNINGS = {GENERATED: ("-Wno-unused-parameter",)}


def build_native_fmu(model, output, fmi_version=2, cc="gcc", platforms=None):
    """Build the native co-simulation FMU of a sampled model.

    Parameters
    ----------
    model : fmu_build.sampled.SampledModel
        Variable table, kind, period (s) and the CasADi functions init and step.
    output : str or Path
        File to write (suffix .fmu); written atomically, parent directories created.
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
        The description is invalid (one line naming the field and the allowed values) or the
        compiler failed (its output).
    """
    if fmi_version not in (2, 3):
        raise BuildError(f"fmi_version = {fmi_version!r} is out of range; allowed: 2 or 3")
    output = Path(output)
    if output.suffix != ".fmu":
        raise BuildError(f"output = {str(output)!r} is out of range; allowed: a file name ending in .fmu")
    check_model(model)
    casadi_c, sizes = generate_casadi(model)
    guid = model_guid(model, casadi_c)
    output.parent.mkdir(parents=True, exist_ok=True)
    description = model_description_fmi2(model, guid) if fmi_version == 2 else model_description_fmi3(model, guid)
    return write_fmu(output, fmi_version, model.model_identifier, f"the FMI {fmi_version} sampled FMU",
                     copied=CORE_SOURCES + HEADERS + [f"fmi{fmi_version}_api.c"],
                     written={GENERATED: casadi_c, "model_vars.h": generate_header(model, guid, sizes)},
                     model_description=description, files=sources(fmi_version), platforms=platforms, cc=cc,
                     file_warnings=FILE_WARNINGS)
