"""Sampled models (controllers, reference trajectories, disturbance sources) as native
co-simulation FMUs: the description a model hands to the builder.

A sampled model is two CasADi functions traced from the Python code (nwmr_cosim.export.codegen makes
them) plus its variable table:

    init(p) -> x0                          discrete state at the start (from the parameters)
    step(t, u, p, x) -> (y, x_next)        one sample

kind "sampled" (a controller): doStep(t_n, h) reads the inputs u at t_n, evaluates
step(t_n, u, p, x), after it the outputs hold y_n (applied over [t_n, t_n + h]) and x = x_next.
Before the first doStep the outputs are 0 (no direct feedthrough).

kind "source" (a reference or a disturbance; no inputs, usually no state): the outputs are
step(t, [], p, x).y at the FMU's current time t: t_start in Initialization Mode (from the
parameters set so far) and t_n + h after doStep(t_n, h).

fmu_build never imports nwmr_cosim; this module only describes, the builder lives beside it.
"""

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Port:
    """An input or output of a sampled model (FMI Real / Float64, continuous... sampled).

    Attributes
    ----------
    name : str
        FMI variable name.
    unit : str
        SI unit string (as in fmu_build.plant_variables.UNITS), "1" for none.
    description : str
        One line.
    """
    name: str
    unit: str
    description: str = ""


@dataclass(frozen=True)
class Param:
    """A parameter with its valid range, the same range the Python constructor checks.

    Attributes
    ----------
    name : str
        FMI variable name.
    unit : str
        SI unit string.
    description : str
        One line.
    start : float
        Default value, in ``unit``.
    lo, hi : float or None
        Bounds of the valid range, in ``unit`` (None: unbounded on that side).
    lo_open, hi_open : bool
        True when that bound itself is excluded.
    nonzero : bool
        True when 0 is excluded too (a range that is not one interval: a circle's omega,
        whose sign is its direction); the setter refuses it like a bound.
    tunable : bool
        True if it may change between doSteps (state carried over, as
        ControllerBase.retuned); False for fixed (set before initialisation only).
    integer : bool
        True for an integer-valued parameter (still carried as a Real in p).
    """
    name: str
    unit: str
    description: str
    start: float
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    nonzero: bool = False
    tunable: bool = True
    integer: bool = False


@dataclass(frozen=True)
class SampledModel:
    """Everything the native builder needs for one FMU.

    Attributes
    ----------
    model_identifier : str
        FMI modelIdentifier and file stem, e.g. "NWMR_AFNTSMDC".
    description : str
        One line for modelDescription.xml.
    kind : str
        "sampled" (controller) or "source" (reference, disturbance); see the module doc.
    period : float
        The sample period, s (DefaultExperiment stepSize).
    inputs, outputs : tuple of Port
        The variable table of u and y, in their order.
    parameters : tuple of Param
        The variable table of p, in its order.
    states : tuple of str
        Names of the entries of x (documentation, diagnostics).
    init : casadi.Function
        init(p) -> x0.
    step : casadi.Function
        step(t, u, p, x) -> (y, x_next); t in s.
    stop_time : float
        DefaultExperiment stopTime, s.
    extra : dict
        Free-form notes (not used by the builder).
    time_grid : str or None
        Kind "source" only: name of a parameter g (s); the FMU evaluates the outputs
        after doStep(t_n, h) at t_start + k g when t_n + h is within 1e-9 g of it (masters
        accumulate time differently; g = 0 switches it off). None: no snap.
    """
    model_identifier: str
    description: str
    kind: str
    period: float
    inputs: tuple
    outputs: tuple
    parameters: tuple
    states: tuple
    init: object
    step: object
    stop_time: float = 20.0
    extra: dict = field(default_factory=dict)
    time_grid: str | None = None
