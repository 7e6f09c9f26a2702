"""nwmr-cosim: FMI co-simulation of a nonholonomic wheeled mobile robot (NWMR).

Reproduces "Finite-time tracking control for nonholonomic wheeled mobile robot using adaptive
fast nonsingular terminal sliding mode" (AFNTSMDC) with the plant as a native FMU.

``import nwmr_cosim as nc`` gives the public API (``nc.__all__``), the functions the CLI calls:

- scenarios: ``nc.Scenario``, ``nc.builtin("offset")``, ``nc.load_scenario("my.toml")``;
- the laws: ``nc.make_controller("AFNTSMDC", rho=0.7)``, ``nc.make_trajectory("circle")``;
- runs: ``nc.run(scenario, controllers=[...])`` -> ``nc.Results`` of ``nc.RunResult`` (numpy
  arrays by signal name, metrics, ``.to_pandas()``, ``.plot()``); ``nc.write_paper(dir)`` and ``nc.write_run(scenario, dir)`` write what the
  ``paper`` and ``run`` commands write;
- the plant FMUs: ``nc.bundled_fmu(2)``, ``nc.build_fmus(dir)``;
- export: ``nc.export_controller``, ``nc.export_reference``, ``nc.export_disturbance``,
  ``nc.export_ssp``, ``nc.export_container``, ``nc.validate_fmu``; ``nc.cross_check(dir)``
  writes them in the FMI cross-check repository's layout;
- analysis: ``nc.inner_loop()``, ``nc.cascade_loop()`` (python-control systems),
  ``nc.loop_margins(L)``, ``nc.analyze()``, ``nc.write_analysis(dir)``;
- studies: ``nc.sweep(config, dir)``, ``nc.run_sweep``, ``nc.load_sweep_config``,
  ``nc.claims_map(dir, periods=...)``.

The names load on first use (PEP 562), so ``import nwmr_cosim`` stays cheap for worker
processes and for the pythonfmu FMUs that ship parts of the package, and ``help(nc)`` loads no
plotting library. See docs/python.md.

Attributes
----------
BUILTINS : dict
    {name: function returning a fresh Scenario} of the paper's experiments: offset (Table 2),
    load (Table 3), disturbance (Table 4); ``nc.builtin(name)`` calls one.
CONTROLLERS : tuple of str
    The controllers by name: CKC, RSMKC, CSMDC, AFNTSMDC (``nc.make_controller``).
__version__ : str
    The package version (also in every result's provenance).

Examples
--------
>>> import nwmr_cosim as nc
>>> nc.CONTROLLERS
('CKC', 'RSMKC', 'CSMDC', 'AFNTSMDC')
>>> sorted(nc.BUILTINS)
['disturbance', 'load', 'offset']
"""

import importlib

from .core.version import __version__

# public name -> (module, attribute): the one table of the front door
_API = {
    "Scenario": ("nwmr_cosim.scenario.scenario", "Scenario"),
    "BUILTINS": ("nwmr_cosim.scenario.scenario", "BUILTINS"),
    "builtin": ("nwmr_cosim.scenario.scenario", "builtin"),
    "load_scenario": ("nwmr_cosim.scenario.files", "load_scenario"),
    "save_scenario": ("nwmr_cosim.scenario.files", "save_scenario"),
    "CONTROLLERS": ("nwmr_cosim.controllers", "CONTROLLERS"),
    "make_controller": ("nwmr_cosim.controllers", "make_controller"),
    "make_trajectory": ("nwmr_cosim.laws.trajectories", "make_trajectory"),
    "run": ("nwmr_cosim.api", "run"),
    "Results": ("nwmr_cosim.api", "Results"),
    "RunResult": ("nwmr_cosim.sim.master", "RunResult"),
    "write_paper": ("nwmr_cosim.paper.study", "write_paper"),
    "write_run": ("nwmr_cosim.paper.study", "write_run"),
    "bundled_fmu": ("nwmr_cosim.fmi.plant", "bundled_fmu"),
    "build_fmus": ("nwmr_cosim.fmi.plant", "build_fmus"),
    "export_controller": ("nwmr_cosim.export.fmus", "export_controller"),
    "export_reference": ("nwmr_cosim.export.fmus", "export_reference"),
    "export_disturbance": ("nwmr_cosim.export.fmus", "export_disturbance"),
    "validate_fmu": ("nwmr_cosim.export.fmus", "validate"),
    "export_ssp": ("nwmr_cosim.export.ssp", "export_ssp"),
    "export_container": ("nwmr_cosim.export.container", "export_container"),
    "cross_check": ("nwmr_cosim.sim.cross_check", "cross_check"),
    "FMUController": ("nwmr_cosim.fmi.controller", "FMUController"),
    "analyze": ("nwmr_cosim.analysis.pipeline", "analyze"),
    "AnalysisResult": ("nwmr_cosim.analysis.result", "AnalysisResult"),
    "inner_loop": ("nwmr_cosim.analysis.loops", "inner_loop"),
    "cascade_loop": ("nwmr_cosim.analysis.loops", "cascade_loop"),
    "loop_margins": ("nwmr_cosim.analysis.loops", "loop_margins"),
    "write_analysis": ("nwmr_cosim.analysis.pipeline", "write_analysis"),
    "sweep": ("nwmr_cosim.montecarlo.sweep", "sweep"),
    "run_sweep": ("nwmr_cosim.montecarlo.sweep", "run_sweep"),
    "load_sweep_config": ("nwmr_cosim.montecarlo.sweep", "load_config"),
    "claims_map": ("nwmr_cosim.claims.map", "claims_map"),
    "ClaimsGrid": ("nwmr_cosim.claims.grid", "ClaimsGrid"),
    "UserError": ("nwmr_cosim.core.errors", "UserError"),
    "UserTypeError": ("nwmr_cosim.core.errors", "UserTypeError"),
    "FMUError": ("nwmr_cosim.core.errors", "FMUError"),
    "EnvironmentFailure": ("nwmr_cosim.core.errors", "EnvironmentFailure"),
}

__all__ = sorted(_API) + ["__version__"]


def __getattr__(name):
    try:
        module, attr = _API[name]
    except KeyError:
        raise AttributeError(f"module 'nwmr_cosim' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value          # the next lookup is a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
