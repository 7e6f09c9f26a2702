"""The Python front door's own functions: ``nc.run`` and the ``Results`` it returns.

Everything else ``import nwmr_cosim as nc`` offers is re-exported from the package that does
the job (``nwmr_cosim/__init__.py`` lists them). This module sits on top of the simulation,
paper and export packages, below the CLI: ``Results.plot`` draws with the paper's figures.

>>> import nwmr_cosim as nc
>>> res = nc.run("offset", controllers=["CKC"], duration=1.0)
>>> res["CKC"].ok, float(res["CKC"].t[-1])
(True, 1.0)
>>> round(res.metrics["CKC"]["x_e"]["rms"], 4) > 0
True
"""

from __future__ import annotations

from dataclasses import dataclass

import math

from .core import args
from .core.errors import UserError, UserTypeError
from .core.frames import control_plot, require_pandas
from .scenario.scenario import Scenario
from .scenario.files import scenario_argument
from .sim import runner
from .sim.master import RunResult
from .sim.backends import BACKENDS, check_backend
from .sim.scoring import controller_metrics

__all__ = ["run", "Results", "RunResult"]


@dataclass(repr=False)
class Results:
    """The runs of one scenario, by controller name.

    Attributes
    ----------
    scenario : Scenario
        The scenario that ran (validated; its duration as run).
    runs : dict
        {controller name: RunResult}: numpy arrays, one row per communication point, every
        signal by name (``res["CKC"]["x_e"]``, ``res["CKC"].time``); see ``nc.RunResult``.
    metrics : dict
        {controller: {"x_e" | "y_e" | "phi_e": {"rms", "max", "settling_time"}}} over the
        scenario's metrics window, SI units: the blocks of metrics.json.

    Examples
    --------
    >>> import nwmr_cosim as nc
    >>> res = nc.run("offset", controllers=["CKC", "RSMKC"], duration=0.2)
    >>> res
    Results('offset', 0.2 s: CKC ok, RSMKC ok)
    >>> df = res.to_pandas()           # index (controller, t), one column per signal
    >>> df.index.names, df.loc["RSMKC"].shape[0]
    (FrozenList(['controller', 't']), 21)

    Raises
    ------
    KeyError
        ``res[name]`` of a controller that did not run.
    """

    scenario: Scenario
    runs: dict
    metrics: dict

    def __getitem__(self, controller):
        return self.runs[controller]

    def __iter__(self):
        return iter(self.runs)

    def __len__(self):
        return len(self.runs)

    def __repr__(self):
        runs = ", ".join(f"{k} {r.status}" for k, r in self.runs.items())
        return f"Results({self.scenario.name!r}, {self.scenario.duration:g} s: {runs})"

    def to_pandas(self):
        """All runs as one DataFrame: wide in signals, the runs stacked.

        Returns
        -------
        pandas.DataFrame
            Index (``controller``, ``t`` [s]), one column per signal (``RunResult.to_pandas``;
            a signal one controller does not record, such as another's diagnostics, is NaN in
            its rows). pandas is an optional dependency, imported here.
        """
        pd = require_pandas("Results.to_pandas")
        return pd.concat({name: run.to_pandas() for name, run in self.runs.items()},
                         names=["controller"])

    def plot(self, kind="tracking"):
        """The runs in one figure, as in the paper's figures.

        Parameters
        ----------
        kind : {"tracking", "inputs"}
            tracking: trajectory, heading and the three errors (Figs. 5, 7); inputs: the
            wheel torques (Figs. 6, 8).

        Returns
        -------
        control.ControlPlot
            ``.figure`` (matplotlib), ``.axes`` (1 x n array) and ``.lines`` (per axes), as
            python-control's plots return them.
        """
        if kind not in ("tracking", "inputs"):
            raise UserError(f"kind = {kind!r} is unknown; allowed: tracking, inputs")
        from .paper import figures  # matplotlib: only when a figure is asked for
        name = self.scenario.name
        if kind == "tracking":
            fig = figures.tracking_figure(self.runs, f"{name}: tracking")
        else:
            whole = (0.0, self.scenario.duration)
            fig = figures.inputs_figure(self.runs, f"{name}: wheel torque commands", whole,
                                        figures.zoom_window(self.scenario, whole))
        return control_plot(fig)


def run(scenario, controllers=None, duration=None, fmi_version=2, fmu=None, backend="python"):
    """Run a scenario's controllers on the plant FMU; nothing is written to disk.

    Parameters
    ----------
    scenario : Scenario, str or Path
        A Scenario, a built-in name (offset, load, disturbance) or a scenario TOML file.
    controllers : str, list or None
        A name (CKC, RSMKC, CSMDC, AFNTSMDC), or a list of names and/or controller objects with
        ``name``, ``period`` [s] equal to the scenario's step, ``reset()`` and
        ``step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L)`` [N.m] (two real numbers).
        None: the scenario's. Each run is keyed by the name (an object's ``name``, else its
        class name); two controllers with one name are refused (UserError), so no run is
        lost: give your objects distinct names.
    duration : float or None
        Override the run length, s.
    fmi_version : {2, 3}
        The bundled plant FMU's FMI version.
    fmu : str or None
        A plant FMU with the contract variables (default: the scenario's, else bundled).
    backend : {"python", "native"}
        For named controllers: the Python laws or their native FMUs.

    Returns
    -------
    Results
        The runs (numpy arrays), their metrics and ``plot()``. A run that diverged has
        status "failed" with its time and reason.

    Raises
    ------
    UserError
        A bad argument, one line naming it (``UserTypeError``, also a TypeError, for a wrong
        type), and a controller object whose ``step`` returns anything but two real numbers.
        No argument is changed (the scenario is copied).

    Examples
    --------
    >>> res = nc.run("offset", controllers="CKC", duration=0.2)
    >>> res["CKC"].status, float(res["CKC"].time[-1])
    ('ok', 0.2)
    """
    sc = scenario_argument(scenario, validated=True)      # a copy: the caller's is not changed
    if duration is not None:
        sc = sc.with_duration(args.real("duration", duration, 0.0, lo_open=True, unit="s"),
                              check_window=True, key=args.arg("duration"))
    fmi_version = args.choice("fmi_version", fmi_version, (2, 3))
    fmu = args.optional(args.path, "fmu", fmu, "a plant FMU file")
    if fmu is not None and not fmu.is_file():
        raise UserError(f"fmu = '{fmu}' does not exist or is not a file; allowed: a plant FMU file")
    backend = check_backend(args.choice("backend", backend, BACKENDS))
    wanted = _controllers(sc, controllers)
    names = [c for _, c in wanted if isinstance(c, str)]
    if names:
        sc.controllers = names          # sc is this call's copy
        sc = sc.check_controllers()     # validate()'s part that depends on them
    master = runner.master_for(fmu or sc.fmu_path, fmi_version, sc.fmu_names or None)
    runs = {}
    with runner.MASTER_LOCK:
        for key, c in wanted:
            if isinstance(c, str):
                runs[key] = runner.run_one(master, sc, c, backend)
            else:
                runs[key] = runner.run_controller(master, sc, _Checked(c, key))
    return Results(sc, runs, controller_metrics(sc, runs))


def _controllers(sc, controllers):
    """[(key, name or object)] of nc.run's ``controllers``, each checked; keys are unique."""
    if controllers is None:
        wanted = list(sc.controllers)
    elif isinstance(controllers, str):
        wanted = [controllers]           # one name, not its letters
    elif isinstance(controllers, (list, tuple)):
        wanted = list(controllers)
    else:
        raise UserTypeError(f"controllers = {args.shown(controllers)} is not a name or a list; "
                            "allowed: a name (CKC, RSMKC, CSMDC, AFNTSMDC) or a list of names "
                            "and controller objects")
    if not wanted:
        raise UserError("controllers = [] is empty; allowed: one or more names (CKC, RSMKC, "
                        "CSMDC, AFNTSMDC) or controller objects")
    out = []
    for i, c in enumerate(wanted):
        if isinstance(c, str):
            out.append((c, c))
            continue
        if not (callable(getattr(c, "step", None)) and callable(getattr(c, "reset", None))):
            raise UserTypeError(f"controllers[{i}] = {args.shown(c)} is neither a name nor an "
                                "object with step() and reset(); allowed: CKC, RSMKC, CSMDC, "
                                "AFNTSMDC or a controller object")
        key = getattr(c, "name", None)
        key = key if isinstance(key, str) and key else type(c).__name__
        period = getattr(c, "period", sc.step)
        where = f"controllers[{i}] ({key!r}): period"
        if isinstance(period, bool) or not isinstance(period, (int, float)) or not math.isfinite(period):
            raise UserError(f"{where} = {args.shown(period)} is not a finite number; allowed: "
                            f"the scenario's step = {sc.step:g} s")
        if abs(float(period) - sc.step) > 1e-12:
            raise UserError(f"{where} = {period!r} must equal the scenario's step = {sc.step:g} s")
        out.append((key, c))
    keys = [k for k, _ in out]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise UserError(f"controllers = {args.shown(keys)} names {', '.join(map(repr, twice))} "
                        "twice; allowed: distinct names (each run is keyed by its controller's "
                        "name; give your objects distinct `name`s)")
    return out


class _Checked:
    """A user's controller whose step is checked: two real numbers, else one UserError line
    (a None, a string, three values or a complex number would fail deep in the loop)."""

    def __init__(self, ctrl, key):
        self._ctrl, self._key = ctrl, key
        self.name, self.period = key, getattr(ctrl, "period", None)
        if hasattr(ctrl, "diagnostics"):
            self.diagnostics = ctrl.diagnostics

    def reset(self):
        return self._ctrl.reset()

    def step(self, t, *a):
        out = self._ctrl.step(t, *a)
        try:
            tR, tL = out
            if not (args.is_real(tR) and args.is_real(tL)):
                raise TypeError
        except (TypeError, ValueError):
            kind = UserError if isinstance(out, (tuple, list)) and len(out) != 2 else UserTypeError
            raise kind(f"controller {self._key!r}: step(t = {t:g} s, ...) returned "
                       f"{args.shown(out)}; allowed: (tau_R, tau_L), two real numbers in N.m") from None
        return tR, tL

    def __getattr__(self, name):      # params(), STATE_VARS, ...: the user's object
        return getattr(self._ctrl, name)
