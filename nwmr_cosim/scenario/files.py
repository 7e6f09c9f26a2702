"""Scenario files: a scenario as TOML and back, and the one reading of a public function's
scenario argument (a Scenario, a built-in name or a .toml file).

``load_scenario(path_or_name)`` reads one (every key, unit and range: docs/scenarios.md),
``scenario_to_toml(sc)`` / ``save_scenario(sc, path)`` write one back (round trip:
``scenario_from_dict(scenario_to_dict(sc)) == sc``). A file's errors are one UserError line
naming the file, the key, the value and the allowed range (TOML syntax errors: the file and
line). What a scenario is, the built-ins and the document form ``scenario_to_dict`` (by which
``paper_values_apply`` compares a scenario with the built-ins) are ``scenario.scenario``'s.

Examples
--------
>>> from nwmr_cosim.scenario.files import scenario_from_dict
>>> from nwmr_cosim.scenario.scenario import builtin, scenario_to_dict
>>> sc = builtin("load")
>>> scenario_from_dict(scenario_to_dict(sc)) == sc
True
>>> scenario_from_dict({"duration": 5.0, "colour": "red"})
Traceback (most recent call last):
...
nwmr_cosim.core.errors.UserError: colour is an unknown key; allowed: ...
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import fields
from pathlib import Path

import tomli_w

from ..core import args
from ..core.errors import UserError, UserTypeError
from ..core.io import atomic_write_text, check_depth, read_toml
from ..laws.disturbance import KINDS as DISTURBANCE_KINDS
from .scenario import (BUILTINS, Disturbance, Scenario, SensorSpec, builtin, scenario_to_dict,
                       validated_builtin)

__all__ = ["load_scenario", "save_scenario", "scenario_argument", "scenario_from_dict",
           "scenario_to_toml"]

_TOP_KEYS = {"name", "description", "duration", "step", "controllers", "trajectory",
             "initial_offset", "plant", "disturbances", "sensor", "actuator", "gains", "metrics", "fmu"}


def _table(where, value):
    """value as a dict, or a one-line UserError if it is not a TOML table."""
    if not isinstance(value, dict):
        raise UserError(f"{where} = {value!r} must be a table (key = value pairs)")
    return dict(value)


def _check_keys(where, table, allowed):
    if not isinstance(table, dict):
        raise UserError(f"{where} must be a table")
    for k in table:
        if k not in allowed:
            raise UserError(f"{where}{'.' if where else ''}{k} is an unknown key; allowed: "
                            f"{', '.join(sorted(allowed))}")


def scenario_from_dict(d, check_names=True):
    """Build and validate a Scenario from the TOML document structure."""
    if isinstance(d, dict):
        check_depth(d, "scenario")     # before any repr or copy meets a deep nesting
    _check_keys("", d, _TOP_KEYS)
    sc = Scenario()
    for k in ("name", "description", "duration", "step"):
        if k in d:
            setattr(sc, k, d[k])
    if "controllers" in d:
        if not isinstance(d["controllers"], list):
            raise UserError(f"controllers = {d['controllers']!r} must be a list of names")
        sc.controllers = list(d["controllers"])
    if "trajectory" in d:
        tr = d["trajectory"]
        _check_keys("trajectory", tr, {"name", "params"})
        sc.trajectory = tr.get("name", sc.trajectory)
        if "params" in tr:
            sc.trajectory_params = _table("trajectory.params", tr["params"])
        elif sc.trajectory != "circle":
            sc.trajectory_params = {}
    if "initial_offset" in d:
        io = d["initial_offset"]
        _check_keys("initial_offset", io, {"x", "y", "phi"})
        sc.initial_offset = (io.get("x", 0.0), io.get("y", 0.0), io.get("phi", 0.0))
    if "plant" in d:
        sc.plant = _table("plant", d["plant"])     # its keys are checked by validate()
    if "disturbances" in d:
        if not isinstance(d["disturbances"], list):
            raise UserError("disturbances must be an array of tables ([[disturbances]])")
        sc.disturbances = []
        for i, dd in enumerate(d["disturbances"]):
            _check_keys(f"disturbances[{i}]", dd, {f.name for f in fields(Disturbance)})
            kind = dd.get("kind", "halfsine")
            if not isinstance(kind, str):       # it picks the defaults below (a dict key)
                raise UserError(f"disturbances[{i}].kind = {kind!r} is unknown; allowed: "
                                f"{', '.join(DISTURBANCE_KINDS)}")
            defaults = {"halfsine": {}, "step": {"t_end": math.inf},
                        "constant": {"t_start": 0.0, "t_end": math.inf}}.get(kind, {})
            sc.disturbances.append(Disturbance(**{**defaults, **dd}))
    if "sensor" in d:
        _check_keys("sensor", d["sensor"], {f.name for f in fields(SensorSpec)})
        sc.sensor = SensorSpec(**d["sensor"])
    if "actuator" in d:
        _check_keys("actuator", d["actuator"], {"torque_limit"})
        sc.torque_limit = d["actuator"].get("torque_limit", 0.0)
    if "gains" in d:
        sc.gains = {k: _table(f"gains.{k}", v) for k, v in _table("gains", d["gains"]).items()}
    if "metrics" in d:
        m = d["metrics"]
        _check_keys("metrics", m, {"window", "settling_from", "settling_band", "rms_over"})
        if "window" in m:
            if not isinstance(m["window"], list):
                raise UserError(f"metrics.window = {m['window']!r} must be [t0, t1]")
            sc.window = tuple(m["window"])
        sc.settling_from = m.get("settling_from")
        if "settling_band" in m:
            sc.settling_band = _table("metrics.settling_band", m["settling_band"])
        sc.rms_over = m.get("rms_over", "window")
    if "fmu" in d:
        _check_keys("fmu", d["fmu"], {"path", "names"})
        sc.fmu_path = d["fmu"].get("path")
        sc.fmu_names = _table("fmu.names", d["fmu"].get("names", {}))
    return sc.validate(check_names=check_names)


def scenario_to_toml(sc):
    return tomli_w.dumps(scenario_to_dict(sc))


def save_scenario(sc, path):
    """Write scenario sc as a TOML file that ``load_scenario`` reads back to an equal scenario.

    Parameters
    ----------
    sc : Scenario
    path : str or Path
        The .toml file (written atomically).

    Returns
    -------
    Path

    Raises
    ------
    UserError
        sc is not a valid Scenario (checked on a copy: sc is not changed), path is not a path
        or is a directory.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as d:
    ...     path = nc.save_scenario(nc.builtin("offset"), pathlib.Path(d) / "mine.toml")
    ...     nc.load_scenario(path) == nc.load_scenario("offset")
    True
    """
    if not isinstance(sc, Scenario):
        raise UserTypeError(f"sc = {args.shown(sc)} is not a Scenario; allowed: an nc.Scenario "
                            "(nc.builtin, nc.load_scenario)")
    target = args.path("path", path, "a .toml file")
    if target.is_dir():
        raise UserError(f"path = '{target}' is a directory; allowed: a .toml file")
    checked = copy.deepcopy(sc).validate()
    return atomic_write_text(target, scenario_to_toml(checked))


def load_scenario(spec, check_names=True):
    """A scenario from a built-in name or a TOML file (docs/scenarios.md lists the keys).

    Parameters
    ----------
    spec : str, Path or Scenario
        offset, load, disturbance, or the path of a .toml file; a Scenario is copied.
    check_names : bool
        Refuse controller names that are not CKC, RSMKC, CSMDC, AFNTSMDC.

    Returns
    -------
    Scenario
        A file's errors raise UserError naming the file, key, value and allowed range.

    Raises
    ------
    UserError
        spec is neither a built-in name nor a readable scenario file, or a key or value of the
        file is refused (the message names the key and the allowed range).

    Examples
    --------
    >>> nc.load_scenario("offset").duration
    20.0
    >>> nc.load_scenario("nope")
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: scenario 'nope' is unknown; allowed: offset, load, disturbance or a .toml file
    """
    return scenario_argument(spec, check_names, name="spec")


def scenario_argument(spec, check_names=True, name="scenario", validated=False):
    """``load_scenario`` of a public function's argument called `name`: a Scenario is copied
    (the function may normalise and change its copy, never the caller's), a str or Path is a
    built-in name or a TOML file; anything else is a UserTypeError naming `name`. validated:
    the copy's ``validate()`` too (a built-in name: ``validated_builtin``, which validates
    each experiment once per process)."""
    if validated:
        if isinstance(spec, str) and spec in BUILTINS:   # what args.path passes, then builtin()
            return validated_builtin(spec)
        return scenario_argument(spec, check_names, name).validate()
    if isinstance(spec, Scenario):
        return copy.deepcopy(spec)
    spec = os.fspath(args.path(name, spec, "a Scenario, a built-in name (offset, load, "
                                           "disturbance) or a .toml file"))
    if spec in BUILTINS:
        return builtin(spec)
    p = Path(spec)
    if p.suffix.lower() != ".toml" and not p.exists():
        raise UserError(f"scenario {spec!r} is unknown; allowed: {', '.join(BUILTINS)} or a .toml file")
    doc = read_toml(p, "scenario file")
    try:
        sc = scenario_from_dict(doc, check_names=check_names)
    except UserError as exc:
        raise UserError(f"{p}: {exc}") from None
    if sc.fmu_path is not None and not Path(sc.fmu_path).is_absolute():
        sc.fmu_path = str((p.parent / sc.fmu_path).resolve())
    return sc
