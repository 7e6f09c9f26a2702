"""Trace controllers, reference trajectories and disturbance sources into CasADi functions:
the ``fmu_build.sampled.SampledModel`` a native (C, no Python) FMU is built from (issue 11).

    controller_model("AFNTSMDC", rho=0.7)      # a built-in name, a class or an instance
    reference_model("circle", radius=0.5)      # a built-in name or a trajectory instance
    disturbance_model(scenario.disturbances)   # scenario Disturbance list or DisturbanceSource

The Python code is the only source of every law: the object's own ``step`` / ``sample`` runs
once on CasADi SX symbols (its ``ops`` namespace switched to ``ops.SX``), the parameters
bound to symbols, so the traced functions compute exactly what the float path computes.
Structural choices (``switching``, ``robust_term``, ``pi_output``, disturbance kinds and
channels) are constants of the trace; they stay FMU parameters with the same Integer codes as
the pythonfmu FMUs, but their range is the single exported value.

The variable table is the pythonfmu FMUs' (``export.fmus``): same names, units, descriptions
and tunable / fixed split (FIXED_PARAMETERS); each parameter's range is the class's RANGES
entry, the table its constructor checks. Functions (``SampledModel.init`` / ``.step``):

    init(p) -> x0                  p: parameters in table order; x0: STATE_VARS
    step(t, u, p, x) -> (y, x_next)

Controllers (kind "sampled"): u = PLANT_SIGNALS + REFERENCE_SIGNALS, y = (tau_R, tau_L) +
DIAGNOSTICS, x = STATE_VARS (the PI integrators int_v, int_omega for CKC / RSMKC, c_hat1..4
for AFNTSMDC, none for CSMDC), so a tunable parameter changed between steps keeps the state
(``ControllerBase.retuned``).

References and disturbances (kind "source"): no inputs, no state; y = REFERENCE_SIGNALS or
(F_d, T_d) at the time argument. They keep the pythonfmu FMUs' ``time_grid`` parameter: a t
within 1e-9 grid steps of k * time_grid is evaluated at k * time_grid exactly. The grid is
anchored at t = 0 (the step function has no t_start); SampledModel.extra says what the
builder should pass as t.

A traceable user controller (``examples/kanayama.py``): a class with ``name``, ``period``,
``DIAGNOSTICS``, ``STATE_VARS``, ``RANGES``, ``get_x`` / ``set_x``, ``reset`` and a ``step``
whose math goes through ``self.ops`` (ControllerBase provides all but ``step``).

Examples
--------
>>> from nwmr_cosim.export.codegen import controller_model
>>> model = controller_model("CKC")
>>> type(model).__name__
'SampledModel'
"""

from __future__ import annotations

import contextlib
import inspect
import math
import re
import warnings
from types import SimpleNamespace

import numpy as np

from fmu_build.sampled_fmu import generate_casadi, model_guid
from fmu_build.sampled import Param, Port, SampledModel

from ..controllers import make_controller
from ..controllers.base import Range
from ..core import ops
from ..core.errors import given
from ..core.errors import UserError
from ..core.signals import ForkSafeRLock
from ..fmi.ports import PLANT_SIGNALS, REFERENCE_SIGNALS, T_END_NEVER, TORQUES
from ..laws.disturbance import DisturbanceSource
from ..laws.trajectories import Circle, RefSample, make_trajectory, range_of
from .interfaces import disturbance_config, flatten_params, reference_config, signal

__all__ = ["controller_model", "reference_model", "disturbance_model", "TRACEABLE_REFERENCES"]

TRACEABLE_REFERENCES = ("circle", "line", "figure_eight")
TIME_NOTE = ("step(t, ...) of a source expects t = t_start + n*h computed as a product (not an "
             "accumulated sum); the time_grid snap is anchored at t = 0")


def _sampled_types():
    # fmu_build is a top-level package of the project (never imports nwmr_cosim)
    return Port, Param, SampledModel


def _port(spec):
    Port, _, _ = _sampled_types()
    return Port(spec["name"], spec.get("unit") or "1", spec.get("description") or "")


def _param(var, rng):
    """A Param from an export_fmu variable dict and a Range (or None: unbounded)."""
    _, Param, _ = _sampled_types()
    integer = var.get("type") == "Integer"
    kw = {}
    if rng is not None:
        kw = dict(lo=rng.lo, hi=rng.hi, lo_open=rng.lo_open if rng.lo is not None else False,
                  hi_open=rng.hi_open if rng.hi is not None else False)
    if getattr(rng, "nonzero", False):      # _NONZERO: any finite value but 0
        kw["nonzero"] = True
    if integer:          # a choice: only the exported code is allowed
        kw = dict(lo=float(var["start"]), hi=float(var["start"]))
    return Param(var["name"], var.get("unit") or "1", var.get("description") or "",
                 float(var["start"]), tunable=var.get("variability") == "tunable",
                 integer=integer, **kw)


def _trajectory_range(kind, name):
    """The range of a trajectory parameter as the constructor checks it (trajectories.range_of:
    its kind and its physical bound; "nonzero" excludes 0, Param.nonzero)."""
    lo, hi, lo_open = range_of(kind, name)
    return SimpleNamespace(lo=lo if math.isfinite(lo) else None, hi=hi if math.isfinite(hi) else None,
                           lo_open=lo_open, hi_open=False, nonzero=kind == "nonzero")


def _symbols(pspecs, pvars, ranges):
    """(p symbol vector, {param name: symbol or tuple of symbols}, Params) in pvars order."""
    import casadi as ca
    index = {v["name"]: i for i, v in enumerate(pvars)}
    p = ca.SX.sym("p", len(pvars))
    bound, params = {}, [None] * len(pvars)
    for spec in pspecs:
        name, shape, names = spec["name"], spec["shape"], spec["vars"]
        rng = ranges.get(name)
        if shape == "scalar":
            bound[name] = p[index[names[0]]]
        elif shape == "vector":
            bound[name] = tuple(p[index[n]] for n in names)
        elif shape == "matrix":
            raise UserError(f"parameter {name} (a matrix) cannot be traced; allowed: scalars "
                            "and vectors")
        for n in (names if shape != "matrix" else []):
            params[index[n]] = _param(pvars[index[n]], rng)
    for i, v in enumerate(pvars):      # parameters outside pspecs (time_grid)
        if params[i] is None:
            params[i] = _param(v, ranges.get(v["name"]))
    return p, bound, tuple(params)


def _vec(values):
    import casadi as ca
    return ca.vertcat(*[ca.SX(v) if isinstance(v, (int, float)) else v for v in values]) \
        if values else ca.SX(0, 1)


def _snap(t, grid):
    """t snapped to k * grid when within 1e-9 grid steps of it (grid <= 0: off), in SX."""
    o = ops.SX
    tg = o.rnd(t / grid) * grid
    return o.where(grid > 0.0, o.where(abs(t - tg) <= 1e-9 * grid, tg, t), t)


# ---------------------------------------------------------------------------------------------
# controllers

# A controller's name becomes the FMU's modelIdentifier NWMR_<name>: a C identifier, and the
# file name of its binary (binaries/<platform>/NWMR_<name>.so) within a file system's 255 bytes.
MAX_NAME = 200
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class InterfaceError(UserError):
    """A user object that does not give what the FMU needs (a wrong count or shape): its own
    mistake, not a limit of the trace, so no other backend is suggested."""


def controller_name(ctrl):
    """The name of a controller (class or instance) as an FMU can carry it (UserError if not)."""
    cls = ctrl if inspect.isclass(ctrl) else type(ctrl)
    name = getattr(ctrl, "name", cls.__name__)
    if not isinstance(name, str) or not _IDENT.fullmatch(name):
        raise InterfaceError(f"controller name = {repr(name)[:60]} is out of range; allowed: letters, "
                        "digits and _, not starting with a digit (it names the FMU, "
                        "NWMR_<name>, and its C functions)")
    if len(name) > MAX_NAME:
        raise InterfaceError(f"controller name '{name[:24]}...' is {len(name)} characters long; "
                        f"allowed: at most {MAX_NAME} (it names the FMU's binary file, "
                        "NWMR_<name>.so)")
    return name


def _scalars(what, values, expect, n=None):
    """values (a sequence, or a CasADi column) as a list of scalars; UserError in the user's
    terms (what the code returned, what is expected) when it is something else."""
    if hasattr(values, "numel") and hasattr(values, "shape"):       # an SX / DM / ndarray
        if len(values.shape) > 1 and min(values.shape) > 1:
            raise InterfaceError(f"{what} must {expect}, got a {values.shape[0]} x "
                            f"{values.shape[1]} matrix")
        values = [values[i] for i in range(int(values.numel() if callable(values.numel)
                                                else values.size))]
    elif isinstance(values, (str, bytes, dict)) or not hasattr(values, "__len__"):
        raise InterfaceError(f"{what} must {expect}, got {type(values).__name__} "
                        f"{repr(values)[:40]}")
    values = list(values)
    if n is not None and len(values) != n:
        raise InterfaceError(f"{what} must {expect}, got {len(values)} value"
                        f"{'s' if len(values) != 1 else ''}")
    for k, v in enumerate(values):
        size = v.numel() if hasattr(v, "numel") and callable(v.numel) else getattr(v, "size", 1)
        if isinstance(v, bool) or not (isinstance(v, (int, float)) or hasattr(v, "is_scalar")
                                       or hasattr(v, "dtype")) or size != 1:
            raise InterfaceError(f"{what} must {expect}; value {k} is {type(v).__name__} "
                            f"{repr(v)[:40]}, not a scalar")
    return values


def _controller_instance(controller, params):
    if isinstance(controller, str):
        return make_controller(controller, **params)
    if inspect.isclass(controller):
        return controller(**params)
    if params:      # an instance with overrides: same class, its values + the overrides
        base = controller.params() if hasattr(controller, "params") else {}
        return type(controller)(**{**base, **params})
    return type(controller)(**controller.params()) if hasattr(controller, "params") \
        else controller


@contextlib.contextmanager
def _trace_errors(label):
    """A Python branch on a traced value as a one-line UserError naming the fix.

    CasADi's 20-line FutureWarning about a numpy function called on a casadi value (user code
    that calls numpy on a traced signal) is silenced here: the trace either works (the legacy
    behaviour gives a casadi value, checked against the float path) or fails with one line."""
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"\s*casadi: a numpy function was called",
                                    category=FutureWarning)
            yield
    except RuntimeError as exc:
        if "truth value" not in str(exc):
            raise
        raise UserError(f"{label}: the code branches on a signal (an if / and / or / min / max "
                        "on a traced value); write it as o.where(cond, a, b) or a 0/1 "
                        "indicator 1.0 * (cond), see docs/controllers.md") from None


def _check_trace(label, names, pairs):
    """UserError unless the traced and the float values are equal (NaN equal to NaN).

    pairs: iterable of (traced sequence, float sequence). Catches code that bypasses the
    ops layer: math.cos of a symbol silently gives a NaN constant, an integer power rounds
    differently, a branch on a constant copy of a signal...
    """
    for n, (traced, ref) in enumerate(pairs):
        if len(traced) != len(ref):
            raise UserError(f"{label}: the traced function gives {len(traced)} values, the "
                            f"Python float path {len(ref)}; allowed: the same ({names})")
        for k, (a, b) in enumerate(zip(traced, ref)):
            a, b = float(a), float(b)
            if not (a == b or (math.isnan(a) and math.isnan(b))):
                raise UserError(
                    f"{label}: the traced function differs from the Python float path at "
                    f"check sample {n} ({names[k]} = {a!r}, Python {b!r}); do all math "
                    "through the ops layer (o.sin, o.where, ...; no math.*, no if on a "
                    "signal, no x ** 3), see docs/controllers.md")


def _finite(v):
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return True          # not a number at all: _check_trace words that mistake


def _self_check_controller(name, step, init, parameters, outputs, states, period, make):
    """Run the traced step against a fresh float controller (``make()``) over a short
    closed-loop-like input sequence (circle reference, offset start, state carried)."""
    ctrl = make()
    p = np.array([q.start for q in parameters])
    x = np.array(init(p)).ravel()
    names = list(outputs) + [f"x_next {s}" for s in states]
    traj = Circle()
    pairs = []
    for n in range(25):
        t = n * period
        r = traj.sample(t)
        e = 0.1 * math.cos(0.7 * n)
        u = [r.x - e, r.y + 0.5 * e, r.phi + 0.3 * e, r.v * (1.0 - e), r.omega + e,
             r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega]
        y, x = (np.array(m).ravel() for m in step(t, u, p, x))
        tau = ctrl.step(t, *u[:5], r)
        d = ctrl.diagnostics()
        want = list(tau) + [d[k] for k in ctrl.DIAGNOSTICS] + list(ctrl.get_x())
        bad = [(k, v) for k, v in zip(names, want) if not _finite(v)]
        if bad:      # the law itself: its FMU would refuse its first doStep (non-finite output)
            raise InterfaceError(
                f"{name}: the law gives a non-finite {bad[0][0]} ({bad[0][1]!r}) at t = {t:g} s "
                f"of the export's check (circle reference, offset start, default parameters); "
                f"allowed: finite torques, diagnostics and states")
        pairs.append((list(y) + list(x), want))
    _check_trace(name, names, pairs)


def controller_model(controller, **params):
    """Trace a controller into a SampledModel (kind "sampled").

    Parameters
    ----------
    controller : str, class or instance
        A built-in name (CKC, RSMKC, CSMDC, AFNTSMDC), a traceable controller class, or an
        instance (its parameter values become the defaults; a fresh copy is traced, the
        instance itself is left untouched).
    **params
        Constructor parameters overriding the defaults (checked by the constructor:
        UserError naming the parameter and its range).

    Returns
    -------
    fmu_build.sampled.SampledModel
        model_identifier ``NWMR_<name>``; period = the controller's sample period (s).
    """
    import casadi as ca
    _, _, SampledModel = _sampled_types()
    ctrl = _controller_instance(controller, params)
    cls = type(ctrl)
    values = {k: getattr(ctrl, k) for k in inspect.signature(cls).parameters}
    pspecs, pvars = flatten_params(cls, values, tunable=True)
    ranges = getattr(cls, "RANGES", {})
    p, bound, parameters = _symbols(pspecs, pvars, ranges)
    name = controller_name(ctrl)
    period = float(ctrl.period)

    # the traced copy: numeric parameters -> symbols, math -> SX
    bind = getattr(ctrl, "bind_parameter", None) or (lambda k, v: setattr(ctrl, k, v))
    for k, sym in bound.items():
        bind(k, sym)
    ctrl.ops = ops.SX
    ctrl.reset()
    x0 = _vec(ctrl.get_x())
    nx = len(cls.STATE_VARS)
    if x0.numel() != nx:
        raise UserError(f"{name}: get_x() gives {x0.numel()} values; allowed: {nx}, one per "
                        f"STATE_VARS entry")
    init = ca.Function(f"NWMR_{name}_init", [p], [x0], ["p"], ["x0"])

    t = ca.SX.sym("t")
    u = ca.SX.sym("u", len(PLANT_SIGNALS) + len(REFERENCE_SIGNALS))
    x = ca.SX.sym("x", nx)
    ctrl.set_x([x[i] for i in range(nx)])
    xm, ym, phim, vm, wm = (u[i] for i in range(5))
    ref = RefSample(t, *(u[5 + i] for i in range(len(REFERENCE_SIGNALS))))
    with _trace_errors(name):
        tau = ctrl.step(t, xm, ym, phim, vm, wm, ref)
        diag = ctrl.diagnostics()
    # what the user's code returned, checked in its terms (the FMU builder would only see a
    # y of the wrong shape)
    tau = _scalars(f"{name}: step", tau, "return the two wheel torques (tau_R, tau_L)", 2)
    if not isinstance(diag, dict) or any(k not in diag for k in cls.DIAGNOSTICS):
        missing = [k for k in cls.DIAGNOSTICS if not isinstance(diag, dict) or k not in diag]
        raise InterfaceError(f"{name}: diagnostics() must give a dict of every DIAGNOSTICS name; "
                        f"missing: {', '.join(missing)}")
    diags = _scalars(f"{name}: diagnostics()", [diag[k] for k in cls.DIAGNOSTICS],
                     "give one number per DIAGNOSTICS name")
    x_next = _vec(_scalars(f"{name}: get_x() after step", ctrl.get_x(),
                           f"give one value per STATE_VARS entry ({nx})", nx))
    y = _vec(tau + diags)
    step = ca.Function(f"NWMR_{name}_step", [t, u, p, x], [y, x_next],
                       ["t", "u", "p", "x"], ["y", "x_next"])

    _self_check_controller(name, step, init, parameters, ("tau_R", "tau_L", *cls.DIAGNOSTICS),
                           cls.STATE_VARS, period, lambda: cls(**values))

    inputs = tuple(_port(signal(n, "input")) for n in PLANT_SIGNALS + REFERENCE_SIGNALS)
    outputs = tuple(_port(signal(n, "output")) for n in TORQUES)
    outputs += tuple(_port(signal(n, "output", description=f"{name} diagnostic {n} "
                                                            "(last sample)"))
                     for n in cls.DIAGNOSTICS)
    return SampledModel(
        model_identifier=f"NWMR_{name}",
        description=f"nwmr-cosim {name} controller (sampled, period {period} s): "
                    "plant outputs + reference -> wheel torques",
        kind="sampled", period=period, inputs=inputs, outputs=outputs, parameters=parameters,
        states=tuple(cls.STATE_VARS), init=init, step=step,
        extra={"class": f"{cls.__module__}.{cls.__qualname__}",
               "period_parameter": "period",
               "choices": {k: v for k, v in values.items() if isinstance(v, str)}})


# ---------------------------------------------------------------------------------------------
# sources

def _source_model(identifier, description, pvars, pspecs, ranges, outputs, evaluate, extra):
    import casadi as ca
    _, _, SampledModel = _sampled_types()
    p, bound, parameters = _symbols(pspecs, pvars, ranges)
    names = [v["name"] for v in pvars]
    grid = p[names.index("time_grid")]
    t = ca.SX.sym("t")
    y = _vec(list(evaluate(bound, _snap(t, grid))))
    init = ca.Function(f"{identifier}_init", [p], [ca.SX(0, 1)], ["p"], ["x0"])
    step = ca.Function(f"{identifier}_step", [t, ca.SX(0, 1), p, ca.SX(0, 1)],
                       [y, ca.SX(0, 1)], ["t", "u", "p", "x"], ["y", "x_next"])
    return SampledModel(
        model_identifier=identifier, description=description, kind="source", period=0.01,
        inputs=(), outputs=tuple(_port(v) for v in outputs), parameters=parameters, states=(),
        init=init, step=step, extra={"time": TIME_NOTE, **extra})


def reference_model(trajectory, **params):
    """Trace a reference trajectory's ``sample(t)`` into a SampledModel (kind "source").

    Parameters
    ----------
    trajectory : str or trajectory instance
        One of TRACEABLE_REFERENCES (circle, line, figure_eight) or an instance of one
        (its parameters become the defaults). ``spline`` is not traceable yet (segment
        search and heading table): UserError.
    **params
        Trajectory parameters overriding the defaults (checked by its constructor).

    Returns
    -------
    fmu_build.sampled.SampledModel
        outputs REFERENCE_SIGNALS (m, m, rad, m/s, rad/s, m/s2, rad/s2) at the time argument.
    """
    if isinstance(trajectory, str):
        traj = make_trajectory(trajectory, **params)
    else:
        traj = type(trajectory)(**{**trajectory.params(), **params})
    if traj.name not in TRACEABLE_REFERENCES:
        raise UserError(f"reference = {traj.name!r} cannot be traced to C; allowed: "
                        f"{', '.join(TRACEABLE_REFERENCES)} (use {given('backend', 'pythonfmu')})")
    config, _ = reference_config(traj.name, traj.params())
    vs = config["variables"]
    pvars = [v for v in vs if v["causality"] == "parameter"]
    outs = [v for v in vs if v["causality"] == "output"]
    ranges = {k: _trajectory_range(v, k) for k, v in getattr(type(traj), "RANGES", {}).items()}
    ranges["time_grid"] = Range(None, 0.0, None, False)

    def evaluate(bound, t):
        for k, sym in bound.items():
            setattr(traj, k, sym)
        with _trace_errors(traj.name):
            r = traj.sample(t, ops.SX)
        return r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega

    fresh = type(traj)(**traj.params())        # float copy for the self-check
    model = _source_model(config["model_identifier"], config["description"], pvars,
                         config["params"], ranges, outs, evaluate,
                         {"class": f"{type(traj).__module__}.{type(traj).__qualname__}",
                          "finite": "every parameter must be finite (lo / hi None means no "
                                    "other bound)",
                          **({"constraint": "omega != 0 (> 0 counter-clockwise, < 0 "
                                            "clockwise): Param.nonzero, refused by the "
                                            "setter"} if traj.name == "circle" else {})})
    p = [q.start for q in model.parameters]
    ts = (0.0, 0.37, 5.0, 12.34, 61.5)
    _check_trace(traj.name, [q.name for q in model.outputs],
                 [(list(np.array(model.step(t, [], p, [])[0]).ravel()),
                   [getattr(r, k) for k in ("x", "y", "phi", "v", "omega", "dv", "domega")])
                  for t, r in ((t, fresh.sample(t)) for t in ts)])
    return model


def disturbance_model(disturbances):
    """Trace a disturbance source's ``sample(t)`` into a SampledModel (kind "source").

    Parameters
    ----------
    disturbances : list of scenarios.Disturbance, or a DisturbanceSource
        Kinds and channels are fixed by the trace; amplitude[i] (N or N.m), t_start[i],
        t_end[i] (s; an infinite t_end is exported as export_fmu.T_END_NEVER) and
        frequency[i] (Hz) are parameters, numbered from 1 as in the pythonfmu FMU.

    Returns
    -------
    fmu_build.sampled.SampledModel
        outputs F_d (N), T_d (N.m) at the time argument.
    """
    if isinstance(disturbances, DisturbanceSource):
        p = disturbances.params()
        disturbances = [SimpleNamespace(kind=k, channel=c, amplitude=a, t_start=t0, t_end=t1,
                                        frequency=f)
                        for k, c, a, t0, t1, f in zip(*(p[n] for n in (
                            "kinds", "channels", "amplitude", "t_start", "t_end", "frequency")))]
    config, _ = disturbance_config(disturbances)
    vs = config["variables"]
    pvars = [v for v in vs if v["causality"] == "parameter"]
    outs = [v for v in vs if v["causality"] == "output"]
    kinds, channels = config["fixed_kwargs"]["kinds"], config["fixed_kwargs"]["channels"]

    def evaluate(bound, t):
        n = len(kinds)
        src = DisturbanceSource(kinds=kinds, channels=channels, amplitude=[0.0] * n,
                                t_start=[0.0] * n, t_end=[0.0] * n, frequency=[0.0] * n)
        src.items = [(k, c, bound["amplitude"][i], bound["t_start"][i], bound["t_end"][i],
                      bound["frequency"][i]) for i, (k, c) in enumerate(zip(kinds, channels))]
        return src.sample(t, ops.SX)

    return _source_model(config["model_identifier"], config["description"], pvars,
                         config["params"], {"time_grid": Range(None, 0.0, None, False)}, outs,
                         evaluate,
                         {"kinds": list(kinds), "channels": list(channels),
                          "constraint": "t_end[i] >= t_start[i] (checked by the Python "
                                        "DisturbanceSource; not a per-parameter range)",
                          "t_end_never": T_END_NEVER})


# ---- controllers traced with a scenario's gains (the native backend and the closed-loop FMU) --
# The trace and its key are memoised per process: a sweep over gains traces each structure once.
_TRACE_LOCK = ForkSafeRLock()
_MODELS = {}         # (name, choices, full gains or None) -> (model, key)


def split_gains(name, gains):
    """(controller instance with the gains, structural choices as a sorted tuple)."""
    ctrl = make_controller(name, **gains)          # validates names and ranges (UserError)
    cls = type(ctrl)
    values = {k: getattr(ctrl, k) for k in inspect.signature(cls).parameters}
    choices = tuple(sorted((k, v) for k, v in values.items() if isinstance(v, str)))
    return ctrl, values, choices


def trace_controller(name, choices, full=None):
    """(SampledModel, key) memoised; full: gains to build in (when the variable table of the
    default build does not cover the scenario's parameters)."""
    mkey = (name, choices, full)
    with _TRACE_LOCK:
        hit = _MODELS.get(mkey)
        if hit is not None:
            return hit
        params = dict(full) if full is not None else dict(choices)
        try:
            model = controller_model(name, **params)
            casadi_c, _ = generate_casadi(model)
        except UserError as exc:
            raise UserError(f"{given('backend', 'native')}: controller {name} cannot be traced to C: "
                            f"{exc}") from None
        except Exception as exc:  # noqa: BLE001 - CasADi raises RuntimeError / NotImplemented...
            raise UserError(f"{given('backend', 'native')}: controller {name} cannot be traced to C ("
                            f"{' '.join(str(exc).split())[:300] or type(exc).__name__}); use "
                            f"{given('backend', 'python')}") from None
        key = model_guid(model, casadi_c).strip("{}")[:18]
        _MODELS[mkey] = (model, key)
        return model, key


def flat_parameters(values, cls):
    _, pvars = flatten_params(cls, values, tunable=True)
    return {v["name"]: v["start"] for v in pvars if v.get("type") != "Integer"}
