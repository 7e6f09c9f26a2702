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

import numpy as np

from .core.errors import UserError
from .core.frames import require_pandas
from .scenario.scenario import Scenario, load_scenario
from .sim import runner
from .sim.master import RunResult
from .sim.scoring import controller_metrics

__all__ = ["run", "Results", "RunResult", "control_plot"]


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


def control_plot(fig):
    """A matplotlib figure as a ``control.ControlPlot`` (axes in a 1 x n array)."""
    import control as ct  # only with a figure: control costs ~0.5 s
    axes = np.empty((1, len(fig.axes)), dtype=object)
    lines = np.empty_like(axes)
    for i, ax in enumerate(fig.axes):
        axes[0, i] = ax
        lines[0, i] = list(ax.get_lines())
    return ct.ControlPlot(lines, axes, fig)


def run(scenario, controllers=None, duration=None, fmi_version=2, fmu=None, backend="python"):
    """Run a scenario's controllers on the plant FMU; nothing is written to disk.

    Parameters
    ----------
    scenario : Scenario, str or Path
        A Scenario, a built-in name (offset, load, disturbance) or a scenario TOML file.
    controllers : list or None
        Names (CKC, RSMKC, CSMDC, AFNTSMDC) and/or controller objects with ``name``,
        ``period`` [s] equal to the scenario's step, ``reset()`` and
        ``step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L)`` [N.m]. None: the scenario's.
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
        status "failed" with its time and reason; bad input raises UserError.
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    sc = sc.validate()
    if duration is not None:
        sc = sc.with_duration(duration, check_window=True)
    wanted = list(sc.controllers) if controllers is None else list(controllers)
    names = [c for c in wanted if isinstance(c, str)]
    objects = [c for c in wanted if not isinstance(c, str)]
    for obj in objects:
        if not (callable(getattr(obj, "step", None)) and callable(getattr(obj, "reset", None))):
            raise UserError(f"controller {obj!r} has no step() and reset(); give a name "
                            "(CKC, RSMKC, CSMDC, AFNTSMDC) or a controller object")
        if abs(float(getattr(obj, "period", sc.step)) - sc.step) > 1e-12:
            raise UserError(f"controller {getattr(obj, 'name', obj)!r}: period = {obj.period!r} "
                            f"must equal the scenario's step = {sc.step:g} s")
    if names:
        sc.controllers = names
        sc = sc.validate()
    master = runner.master_for(fmu or sc.fmu_path, fmi_version, sc.fmu_names or None)
    runs = {}
    with runner.MASTER_LOCK:
        for c in wanted:
            if isinstance(c, str):
                runs[c] = runner.run_one(master, sc, c, backend)
            else:
                name = str(getattr(c, "name", type(c).__name__))
                runs[name] = runner.run_controller(master, sc, c)
    return Results(sc, runs, controller_metrics(sc, runs))
