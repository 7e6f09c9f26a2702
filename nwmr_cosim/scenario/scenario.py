"""Scenarios: what one experiment runs (trajectory, initial offset, plant parameters,
disturbances, sensor and actuator options, controllers and gains, metrics window).

The paper's experiments are built in (`BUILTINS`: offset, load, disturbance); user scenarios
are TOML files (every key, unit and range: docs/scenarios.md), read and written by
``scenario.files`` (``load_scenario``, ``save_scenario``). Every bad value raises UserError
with a one-line message naming the key, the value and the allowed range.

Examples
--------
>>> from nwmr_cosim.scenario.scenario import builtin, sampled_layer_gains
>>> sc = builtin("offset")
>>> sc.controllers, sc.step            # controller period (s)
(['CKC', 'RSMKC', 'CSMDC', 'AFNTSMDC'], 0.01)
>>> {c: tuple(round(g, 2) for g in gs) for c, gs in sampled_layer_gains(sc).items()}
{'CSMDC': (5.25, 4.0), 'AFNTSMDC': (4.43, 4.59)}
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from ..controllers import make_controller
from ..core import args
from ..core.errors import UserError, UserTypeError
from ..laws.disturbance import CHANNELS, DisturbanceSource
from ..laws.disturbance import KINDS as DISTURBANCE_KINDS
from ..laws.metrics import COMPONENTS, DEFAULT_BANDS
from ..laws.trajectories import make_trajectory
from .rules import (
    CONTROLLER_NAMES,
    PLANT_PARAMETERS,
    SET_BY_TRAJECTORY,
    check_description,
    check_duration,
    check_name,
    check_parameter_kinds,
    controller_class,
    controller_names,
    duration_arg,
    num,
    trajectory_class,
)

__all__ = ["Disturbance", "SensorSpec", "Scenario", "BUILTINS", "builtin", "validated_builtin", "scenario_to_dict",
           "PLANT_PARAMETERS", "disturbance_signals", "disturbance_source", "CONTROLLER_NAMES",
           "check_duration", "duration_arg", "check_name", "check_parameter_kinds"]

@dataclass
class Disturbance:
    """One disturbance on the plant's generalised inputs F_d (N) and/or T_d (N.m).

    kind "halfsine": amplitude*|sin(2 pi frequency t)| for t_start <= t <= t_end (the shock (61));
    "step" and "constant": amplitude for t_start <= t <= t_end (a step defaults to t_end = inf,
    i.e. on until the end; a constant defaults to the whole run). Sampled at t_n = n h and held
    over the step (zero-order hold like every plant input).
    """
    kind: str = "halfsine"
    channel: str = "both"
    amplitude: float = 6.0
    t_start: float = 12.0
    t_end: float = 12.5
    frequency: float = 1.0

    def validate(self, where="disturbances: "):
        if self.kind not in DISTURBANCE_KINDS:
            raise UserError(f"{where}kind = {self.kind!r} is unknown; allowed: {', '.join(DISTURBANCE_KINDS)}")
        if self.channel not in CHANNELS:
            raise UserError(f"{where}channel = {self.channel!r} is unknown; allowed: {', '.join(CHANNELS)}")
        self.amplitude = num(where, "amplitude", self.amplitude, -1e4, 1e4)
        self.t_start = num(where, "t_start", self.t_start, 0.0, 1e6)
        self.t_end = num(where, "t_end", self.t_end, self.t_start, math.inf) if self.t_end != math.inf else math.inf
        self.frequency = num(where, "frequency", self.frequency, 0.0, 1e3, lo_open=True)


@dataclass
class SensorSpec:
    """Measurement model between plant outputs and controller (all off by default)."""
    seed: int = 0              # seed of the noise generator (numpy default_rng)
    noise_pos: float = 0.0     # m, std of white Gaussian noise on x and y
    noise_phi: float = 0.0     # rad, on phi
    noise_v: float = 0.0       # m/s, on v
    noise_omega: float = 0.0   # rad/s, on omega
    encoder_cpr: int = 0       # counts per wheel revolution; > 0: odometry from quantised wheel angles
    delay_steps: int = 0       # 0 or 1: one-sample measurement delay

    def validate(self, where="sensor."):
        self.seed = num(where, "seed", self.seed, 0, 2**63 - 1, integer=True)
        for k in ("noise_pos", "noise_phi", "noise_v", "noise_omega"):
            setattr(self, k, num(where, k, getattr(self, k), 0.0, 10.0))
        self.encoder_cpr = num(where, "encoder_cpr", self.encoder_cpr, 0, 10**9, integer=True)
        self.delay_steps = num(where, "delay_steps", self.delay_steps, 0, 1, integer=True)

    @property
    def active(self):
        return bool(self.noise_pos or self.noise_phi or self.noise_v or self.noise_omega
                    or self.encoder_cpr or self.delay_steps)


@dataclass
class Scenario:
    """One experiment: the reference, the plant, the controllers and how the run is measured.

    Parameters
    ----------
    name : str
        The scenario's name (the prefix of its CSV files, a table's title).
    description : str
        One line for the report.
    duration : float
        Run length, s, in [0.01, 3600].
    step : float
        Communication step = controller period, s, in [1e-4, 0.1].
    trajectory : str
        circle, line, figure_eight or spline, with ``trajectory_params``.
    trajectory_params : dict
        The trajectory's parameters by name (SI; ``nc.make_trajectory``'s keywords, e.g.
        ``{"radius": 0.6, "omega": 0.7}``); empty: its defaults.
    initial_offset : tuple of 3 float
        Robot start minus the reference start: x (m), y (m), phi (rad).
    plant : dict
        Plant FMU parameters by contract name (SI; ranges from ``fmu_build.plant_variables``).
    disturbances : list of Disturbance
        The disturbance sources (61) on the plant (kind, channel, amplitude, t_start, t_end,
        frequency; the built-in experiment: a 6.0 half-sine at 12-12.5 s); empty: none.
    sensor : SensorSpec
        Noise, encoder odometry, delay (all off by default).
    torque_limit : float
        Master-side saturation, N.m (0: none).
    controllers : list of str
        Which controllers run, by name (CKC, RSMKC, CSMDC, AFNTSMDC).
    gains : dict
        {controller name: {parameter: value}}: overrides of the controllers' paper defaults
        (``nc.make_controller``'s keywords, checked against each controller's ranges).
    window : tuple or None
        Metrics window (start, end), s (None: the whole run).
    settling_from : float or None
        The time the settling time is counted from, s (None: the window's start; the
        built-in disturbance experiment: the shock onset, 12 s).
    settling_band : dict
        {"x_e": m, "y_e": m, "phi_e": rad}: the bands of the settling time (empty: the
        defaults 5 mm, 5 mm, 0.01 rad; docs/scenarios.md).
    rms_over : {"window", "run"}
        The samples of the RMS: the metrics window (default) or the whole run (the built-in
        disturbance experiment, as the paper's Table 4 reads); MAX and settling always use the
        window.
    fmu_path : str or None
        Another plant FMU (None: the bundled one).
    fmu_names : dict
        {contract name: that FMU's variable name} where its names differ.

    Examples
    --------
    >>> sc = Scenario(name="short", duration=2.0, controllers=["CKC"]).validate()
    >>> sc.n_steps, sc.metrics_window()
    (200, (0.0, 2.0))

    Raises
    ------
    UserError
        From ``validate()`` (which ``nc.run`` and the writers call): a value out of its range or
        an unknown name, one line naming the field and what is allowed.
    """

    name: str = "scenario"
    description: str = ""
    duration: float = 20.0                                   # s
    step: float = 0.01                                       # s, communication = controller period
    trajectory: str = "circle"
    trajectory_params: dict = field(default_factory=lambda: {"radius": 0.60, "omega": 0.70})
    initial_offset: tuple = (-0.10, -0.10, 0.0)              # m, m, rad from the reference start
    plant: dict = field(default_factory=dict)
    disturbances: list = field(default_factory=list)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    torque_limit: float = 0.0                                # N.m, 0 = no master-side saturation
    controllers: list = field(default_factory=lambda: list(CONTROLLER_NAMES))
    gains: dict = field(default_factory=dict)
    window: tuple | None = None                              # s, None = whole run
    settling_from: float | None = None                       # s, None = window start
    settling_band: dict = field(default_factory=dict)        # per component, SI; missing = default
    # "run": RMS over the whole run, MAX and settling over the window (the paper's Table 4:
    # its x_e / y_e RMS exceed their MAX and equal Table 3's whole-run values); "window": all
    rms_over: str = "window"
    fmu_path: str | None = None
    fmu_names: dict = field(default_factory=dict)            # contract name -> FMU variable name

    # -- derived ---------------------------------------------------------------------------
    @property
    def n_steps(self):
        return int(round(self.duration / self.step))

    def metrics_window(self):
        """The window actually used: declared window clipped to [0, duration] (None: empty)."""
        t0, t1 = self.window if self.window is not None else (0.0, self.duration)
        t1 = min(t1, self.n_steps * self.step)
        return (t0, t1) if t1 > t0 else None

    def rms_window(self):
        """The samples of the RMS: the whole run with ``rms_over = "run"``, else the metrics
        window (None: empty, as ``metrics_window``)."""
        if self.rms_over == "run":
            return (0.0, self.n_steps * self.step)
        return self.metrics_window()

    def settling_reference(self):
        if self.settling_from is not None:
            return self.settling_from
        return self.window[0] if self.window is not None else 0.0

    def bands(self):
        return {**DEFAULT_BANDS, **self.settling_band}

    def with_duration(self, duration, check_window=False, key="duration"):
        """A copy with another run length (`paper --duration`, `run --duration`).

        Parameters
        ----------
        duration : float
            s; the rule of the TOML key (`check_duration`): (0, 3600] and a whole multiple
            of this scenario's step.
        check_window : bool
            True: refuse a metrics window or settling reference outside the new run
            (`check_window`); `run --duration` should pass True. False keeps the window
            (`paper --duration 2`: its report says the shortened experiments are not the
            paper's and the disturbance window beyond the run gives null metrics).
        key : str
            name of the override in messages.

        Returns
        -------
        Scenario
            the copy (the rest is not re-validated).
        """
        sc = copy.deepcopy(self)
        sc.duration = check_duration(duration, sc.step, key=key)
        if check_window:
            sc.check_window(why=f" (set by {key})")
        return sc

    def check_window(self, why=""):
        """Refuse a metrics window or settling reference that does not lie within the run.

        Parameters
        ----------
        why : str
            appended to the duration in the message (e.g. " (set by --duration)").

        Raises
        ------
        UserError
            naming the window (s) and the duration (s).
        """
        if self.window is not None:
            t0, t1 = self.window
            if not (0.0 <= t0 < t1 <= self.duration):
                raise UserError(f"metrics.window = [{t0:g}, {t1:g}] s does not lie within the run "
                                f"of duration = {self.duration:g} s{why}; allowed: "
                                "0 <= t0 < t1 <= duration (the metrics would be computed "
                                "outside the run)")
        if self.settling_from is not None and not 0.0 <= self.settling_from <= self.duration:
            raise UserError(f"metrics.settling_from = {self.settling_from:g} s does not lie within "
                            f"the run of duration = {self.duration:g} s{why}; allowed: "
                            "[0, duration]")

    # -- validation ------------------------------------------------------------------------
    def validate(self, check_names=True):
        """Check every value; raises UserError. Returns self (values normalised to float)."""
        self._check_kinds()
        check_name(self.name)
        check_description(self.description)
        self.step = num("", "step", self.step, 1e-4, 0.1)
        self.duration = check_duration(self.duration, self.step)
        if not isinstance(self.trajectory_params, dict):
            raise UserError("trajectory.params must be a table")
        if len(self.initial_offset) != 3:
            raise UserError(f"initial_offset = {self.initial_offset!r} needs x, y, phi")
        self.initial_offset = (num("initial_offset.", "x", self.initial_offset[0], -100.0, 100.0),
                               num("initial_offset.", "y", self.initial_offset[1], -100.0, 100.0),
                               num("initial_offset.", "phi", self.initial_offset[2], -math.pi, math.pi))
        for k, v in list(self.plant.items()):
            if k not in PLANT_PARAMETERS:
                if k in SET_BY_TRAJECTORY:
                    raise UserError(f"plant.{k} cannot be set; the initial posture is the "
                                    "trajectory start plus initial_offset")
                raise UserError(f"plant.{k} is unknown; allowed: {', '.join(PLANT_PARAMETERS)}")
            kind, lo, hi, _ = PLANT_PARAMETERS[k]
            self.plant[k] = num("plant.", k, v, lo, hi, integer=(kind == "int"))
        for i, d in enumerate(self.disturbances):
            d.validate(where=f"disturbances[{i}].")
        self.sensor.validate()
        self.torque_limit = num("actuator.", "torque_limit", self.torque_limit, 0.0, 1e3)
        names = self._check_controller_names(check_names)
        for c, g in self.gains.items():
            if c not in names:
                raise UserError(f"gains.{c}: controller {c!r} is unknown; allowed: {', '.join(names)}")
            if not isinstance(g, dict):
                raise UserError(f"gains.{c} must be a table of parameter = value")
        if self.window is not None:
            if len(self.window) != 2:
                raise UserError(f"metrics.window = {list(self.window)!r} needs [t0, t1]")
            self.window = (num("metrics.", "window[0]", self.window[0]),
                           num("metrics.", "window[1]", self.window[1]))
        if self.settling_from is not None:
            self.settling_from = num("metrics.", "settling_from", self.settling_from)
        self.check_window()
        if self.rms_over not in ("window", "run"):
            raise UserError(f"metrics.rms_over = {self.rms_over!r} is unknown; allowed: window, run")
        for k, v in list(self.settling_band.items()):
            if k not in COMPONENTS:
                raise UserError(f"metrics.settling_band.{k} is unknown; allowed: {', '.join(COMPONENTS)}")
            self.settling_band[k] = num("metrics.settling_band.", k, v, 0.0, 100.0, lo_open=True)
        if self.fmu_path is not None and not isinstance(self.fmu_path, str):
            raise UserError(f"fmu.path = {self.fmu_path!r} must be a string")
        from fmu_build.plant_variables import CONTRACT, shared_target  # the table, not the master
        for k, v in self.fmu_names.items():
            if k not in CONTRACT:
                raise UserError(f"fmu.names.{k} is not a contract variable; allowed: {', '.join(CONTRACT)}")
            if not isinstance(v, str):
                raise UserError(f"fmu.names.{k} = {v!r} must be a string")
        clash = shared_target(self.fmu_names) if self.fmu_names else None    # none: no clash
        if clash is not None:
            raise UserError(f"fmu.names: {' and '.join(clash[1])} are all mapped onto the FMU "
                            f"variable {clash[0]!r}; allowed: one contract variable per FMU "
                            "variable (a contract variable not in names keeps its own name)")
        if check_names:
            self.check_objects()
        return self

    def check_controllers(self):
        """The part of ``validate`` that depends on the controllers (their names, no name twice,
        their gains through the constructors) for a validated scenario whose controllers were
        replaced: ``nc.run`` names its own after validating the scenario's (the whole of
        ``validate`` again costs ~0.08 ms a call; issue 29). Raises UserError. Returns self."""
        self._check_controller_names(True)
        self.check_objects()
        return self

    def _check_controller_names(self, check_names):
        if not self.controllers:
            raise UserError("controllers is empty; allowed: one or more of " + ", ".join(CONTROLLER_NAMES))
        names = controller_names() if check_names else CONTROLLER_NAMES
        for c in self.controllers:
            if c not in names:
                raise UserError(f"controller {c!r} is unknown; allowed: {', '.join(names)}")
        if len(set(self.controllers)) != len(self.controllers):
            raise UserError(f"controllers = {self.controllers!r} lists a controller twice")
        return names

    # the containers' kinds: a list where a dict belongs (settling_band=[1]) would fail deep
    # inside with an AttributeError
    _KINDS = {"trajectory_params": (dict, "a dict"), "plant": (dict, "a dict"),
              "disturbances": ((list, tuple), "a list of Disturbance"),
              "sensor": (SensorSpec, "a SensorSpec"), "controllers": ((list, tuple), "a list of names"),
              "gains": (dict, "a dict {controller: {parameter: value}}"),
              "window": ((tuple, list, type(None)), "None or (t0, t1) in s"),
              "initial_offset": ((tuple, list), "(x, y, phi) in m, m, rad"),
              "settling_band": (dict, "a dict {x_e | y_e | phi_e: band}"),
              "fmu_names": (dict, "a dict {contract name: FMU variable name}"),
              "trajectory": (str, "a trajectory name"), "rms_over": (str, "window or run")}

    def _check_kinds(self):
        for key, (kind, what) in self._KINDS.items():
            value = getattr(self, key)
            if not isinstance(value, kind):
                raise UserTypeError(f"{key} = {args.shown(value)} is not {what}")
        for i, d in enumerate(self.disturbances):
            if not isinstance(d, Disturbance):
                raise UserTypeError(f"disturbances[{i}] = {args.shown(d)} is not a Disturbance")
        for i, c in enumerate(self.controllers):
            if not isinstance(c, str):
                raise UserTypeError(f"controllers[{i}] = {args.shown(c)} is not a name; allowed: "
                                    + ", ".join(CONTROLLER_NAMES))
        self.controllers = list(self.controllers)
        self.initial_offset = tuple(self.initial_offset)

    def check_objects(self):
        """Build the trajectory and every controller once, so bad parameters fail up front.

        A set of values that passed is remembered (by value: repr of floats round-trips):
        ``nc.run`` and each sweep sample validate the same gains again, and the constructors'
        checks cost ~0.4 ms a scenario (issue 29)."""
        key = (self.trajectory, repr(sorted(self.trajectory_params.items())),
               tuple(self.controllers), repr(sorted(self.gains.items())))
        if key in _CHECKED:
            return
        check_parameter_kinds("trajectory.params.", trajectory_class(self.trajectory),
                              self.trajectory_params)
        make_trajectory(self.trajectory, **self.trajectory_params)
        for c, g in self.gains.items():       # also gains of controllers not run
            check_parameter_kinds(f"gains.{c}.", controller_class(c), g)
        for c in self.controllers:
            make_controller(c, **self.gains.get(c, {}))
        if len(_CHECKED) >= 256:
            _CHECKED.pop(next(iter(_CHECKED)))
        _CHECKED[key] = True


# the value sets check_objects accepted (a dict as an ordered set; bounded; the GIL makes each
# membership test and insertion atomic, and a lost insertion only costs a re-check)
_CHECKED = {}


# ---------------------------------------------------------------------------------------------
# built-in experiments (Sect. 4.3 and 4.4; design.md)

def _offset():
    return Scenario(name="offset",
                    description="Sect. 4.3 / Table 2: circle r = 0.60 m at 0.70 rad/s, initial "
                                "posture offset (-0.10, -0.10, 0), 20 s, metrics over the whole run")


def _load():
    return replace(_offset(), name="load", plant={"dm": 3.6, "dI": 0.01},
                   description="Sect. 4.4 / Table 3: as offset plus a 3.60 kg payload, "
                               "Delta M = diag(3.60, 0.01)")


def _disturbance():
    return replace(_load(), name="disturbance",
                   disturbances=[Disturbance("halfsine", "both", 6.0, 12.0, 12.5, 1.0)],
                   window=(11.0, 18.0), settling_from=12.0, rms_over="run",
                   description="Sect. 4.4 / Table 4: as load plus the shock (61) "
                               "F_d = T_d = 6|sin(2 pi t)| for 12 <= t <= 12.5 s; RMS over the "
                               "whole run, MAX 11-18 s, settling time from the shock onset (12 s)")


BUILTINS = {"offset": _offset, "load": _load, "disturbance": _disturbance}


def builtin(name):
    """A fresh copy of one of the paper's experiments.

    Parameters
    ----------
    name : {"offset", "load", "disturbance"}
        Sect. 4.3 (initial offset), 4.4 (payload dm = 3.6 kg, dI = 0.01 kg.m2), 4.5 (the
        shock (61) at 15 s).

    Returns
    -------
    Scenario
        Not yet validated (``.validate()`` returns it checked); changing it changes no other.

    Examples
    --------
    >>> sc = builtin("load").validate()
    >>> sc.plant["dm"], sc.duration, sc.step
    (3.6, 20.0, 0.01)

    Raises
    ------
    UserError
        name is not a built-in scenario.
    """
    args.text("name", name, f"one of {', '.join(BUILTINS)}")
    try:
        return BUILTINS[name]()
    except KeyError:
        raise UserError(f"scenario {args.shown(name)} is unknown; allowed: {', '.join(BUILTINS)} "
                        "or a .toml file") from None


def validated_builtin(name):
    """``builtin(name).validate()``: a fresh, validated copy of one of the paper's experiments.

    The first call for a name validates the experiment and compares it with a fresh,
    unvalidated one (``repr``: every field's value and type, 20 against 20.0, a list against
    a tuple); when validation changed nothing, later calls return a fresh ``builtin(name)``
    without validating it again (``nc.run("offset")`` validated it at every call: ~0.2 ms of
    a 4 ms run, issue 29). The memo holds the function that built the experiment, so an
    experiment redefined in ``BUILTINS`` (a reload, a test) is validated again, and nothing
    is shared between calls: each gets its own object.

    Parameters
    ----------
    name : {"offset", "load", "disturbance"}

    Returns
    -------
    Scenario
        Validated; changing it changes no other.

    Raises
    ------
    UserError
        As ``builtin``, then as ``Scenario.validate``.
    """
    make = BUILTINS.get(name) if isinstance(name, str) else None
    if make is not None and _CLEAN_BUILTINS.get(name) is make:
        return make()
    sc = builtin(name).validate()
    if make is not None and repr(sc) == repr(make()):
        _CLEAN_BUILTINS[name] = make
    return sc


# {name: the BUILTINS function whose experiment validate() leaves as it is}
_CLEAN_BUILTINS = {}


# ---------------------------------------------------------------------------------------------
# disturbance signals (vectorised, computed once per run)

def disturbance_source(disturbances):
    """The scenario's disturbances as a DisturbanceSource (the one the SSP export ships)."""
    ds = list(disturbances)
    return DisturbanceSource(kinds=[d.kind for d in ds], channels=[d.channel for d in ds],
                             amplitude=[d.amplitude for d in ds], t_start=[d.t_start for d in ds],
                             t_end=[d.t_end for d in ds], frequency=[d.frequency for d in ds])


def disturbance_signals(disturbances, t):
    """F_d(t_n), T_d(t_n) arrays (N, N.m) for the sample times t (numpy array).

    Sampled point by point from ``laws.disturbance`` (scalar math), so the exported
    disturbance FMU produces the same numbers bit for bit."""
    src = disturbance_source(disturbances)
    t = np.asarray(t, dtype=float)
    FT = np.array([src.sample(float(x)) for x in t.ravel()], dtype=float).reshape(t.shape + (2,))
    return FT[..., 0], FT[..., 1]


def sampled_layer_gains(sc):
    """Per sliding-mode controller of scenario sc, the per-sample gain g_i of s inside the
    boundary layer (55): s[k+1] ~ (1 - g_i) s[k], so g_i > 2 means the sampled loop cannot
    settle inside the layer and s (and the torque) chatters from sample to sample.

    AFNTSMDC: g_i = T (k_i + C_i / varrho_i) with C = c_hat(0) at the reference's v_r, omega_r
    at t = 0 (a lower bound: the adaptation only increases c_hat; the sig(s)^mu term adds more).
    CSMDC: g_i = T k_ci / varrho_i. Returns {controller: (g_1, g_2)}.
    """
    ref = make_trajectory(sc.trajectory, **sc.trajectory_params).sample(0.0)
    out = {}
    for name in sc.controllers:
        # the controller as it runs: once per communication step (runner.make_run_objects)
        c = make_controller(name, **{**sc.gains.get(name, {}), "period": sc.step})
        if c.name == "AFNTSMDC" and c.switching == "sat":
            ch = c.c_hat0
            C = (ch[0] + ch[2] * abs(ref.v), ch[1] + ch[3] * abs(ref.omega))
            out[c.name] = tuple(c.period * (c.K1[i] + C[i] / c.varrho[i]) for i in range(2))
        elif c.name == "CSMDC" and c.switching == "sat":
            out[c.name] = tuple(c.period * c.kc[i] / c.varrho[i] for i in range(2))
    return out


def run_gains(sc, ctrl_name):
    """The constructor parameters of ctrl_name in a run of scenario sc: its gains with
    period = sc.step (s).

    Parameters
    ----------
    sc : Scenario
    ctrl_name : str

    Returns
    -------
    dict
    """
    gains = dict(sc.gains.get(ctrl_name, {}))
    if "period" in gains and abs(float(gains["period"]) - sc.step) > 1e-12:
        raise UserError(f"gains.{ctrl_name}.period = {gains['period']!r} must equal step = {sc.step:g} s "
                        "(the controller runs once per communication step)")
    gains["period"] = sc.step
    return gains


def scenario_to_dict(sc):
    """The TOML document structure of a Scenario (None values omitted; TOML has no null)."""
    d = {"name": sc.name, "description": sc.description, "duration": sc.duration,
         "step": sc.step, "controllers": list(sc.controllers),
         "trajectory": {"name": sc.trajectory, "params": dict(sc.trajectory_params)},
         "initial_offset": dict(zip(("x", "y", "phi"), sc.initial_offset))}
    if sc.plant:
        d["plant"] = dict(sc.plant)
    if sc.disturbances:
        d["disturbances"] = []
        for dist in sc.disturbances:
            d["disturbances"].append({f.name: getattr(dist, f.name) for f in fields(Disturbance)})
    d["sensor"] = {f.name: getattr(sc.sensor, f.name) for f in fields(SensorSpec)}
    d["actuator"] = {"torque_limit": sc.torque_limit}
    if sc.gains:
        d["gains"] = {k: dict(v) for k, v in sc.gains.items()}
    m = {}
    if sc.window is not None:
        m["window"] = list(sc.window)
    if sc.settling_from is not None:
        m["settling_from"] = sc.settling_from
    if sc.settling_band:
        m["settling_band"] = dict(sc.settling_band)
    if sc.rms_over != "window":
        m["rms_over"] = sc.rms_over
    if m:
        d["metrics"] = m
    if sc.fmu_path is not None or sc.fmu_names:
        d["fmu"] = {}
        if sc.fmu_path is not None:
            d["fmu"]["path"] = sc.fmu_path
        if sc.fmu_names:
            d["fmu"]["names"] = dict(sc.fmu_names)
    return d



def paper_values_apply(sc):
    """True if scenario sc is one of the paper's experiments as built in: same settings, same
    duration and metrics window (a shortened run is not compared with the paper's 20 s
    numbers). The controllers listed and the settling bands may differ."""
    if sc.name not in BUILTINS:
        return False
    ref_window, b = _paper_reference(sc.name)
    if sc.metrics_window() != ref_window:
        return False
    return _compared_part(sc) == b


def _compared_part(sc):
    d = scenario_to_dict(sc)
    d.pop("duration", None)          # compared through the metrics window
    d.pop("controllers", None)
    d.pop("description", None)
    d.get("metrics", {}).pop("settling_band", None)
    if not d.get("metrics"):         # a band was its only entry: as a built-in that has none
        d.pop("metrics", None)
    return d


_PAPER_REFERENCE = {}


def _paper_reference(name):
    """(metrics window, compared part) of built-in `name`, computed once per process: the
    built-ins are constants, and nc.run asks for every run (~0.5 ms each, issue 29)."""
    hit = _PAPER_REFERENCE.get(name)
    if hit is None:
        ref = builtin(name).validate()
        hit = _PAPER_REFERENCE[name] = (ref.metrics_window(), _compared_part(ref))
    return hit
