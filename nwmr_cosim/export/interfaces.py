"""The variable table of the exported FMUs: one config per controller, reference trajectory or
disturbance source, read by both backends (``export.native_fmus`` through ``export.codegen``, and
``export.pythonfmu``), so both FMUs of one object declare the same variables, units, ranges and
start values.

A config is a dict: kind, name, class, module (under nwmr_cosim), model_identifier,
description, default_experiment, params (how the constructor arguments map onto FMU
variables: scalar, vector ``alpha[1]``, matrix ``M[1,2]``, choice as an Integer code) and
variables (name, causality, start, unit, description, variability).
"""

from __future__ import annotations

import inspect
import math

from ..controllers import make_controller
from ..controllers.pi import PIVelocityLoop
from ..core.errors import UserError
from ..fmi.ports import (
    DISTURBANCES,
    PLANT_SIGNALS,
    REFERENCE_SIGNALS,
    STEP,
    T_END_NEVER,
    TORQUES,
)
from ..laws.trajectories import make_trajectory
from ..scenario.scenario import disturbance_source

__all__ = ["FIXED_PARAMETERS", "UNITS", "VAR_UNITS", "flatten_params", "signal",
           "controller_config", "reference_config", "disturbance_config", "interface"]

UNITS = {   # unit -> SI base-unit exponents
    "m": {"m": 1}, "rad": {"rad": 1}, "s": {"s": 1}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2},
    "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1}, "m/s2": {"m": 1, "s": -2},
    "rad/s2": {"rad": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2}, "Hz": {"s": -1},
}
VAR_UNITS = {
    "x": "m", "y": "m", "phi": "rad", "v": "m/s", "omega": "rad/s",
    "x_r": "m", "y_r": "m", "phi_r": "rad", "v_r": "m/s", "omega_r": "rad/s", "dv_r": "m/s2",
    "domega_r": "rad/s2", "tau_R": "N.m", "tau_L": "N.m",
    "xe": "m", "ye": "m", "phie": "rad", "v_d": "m/s", "omega_d": "rad/s",
    "m0": "kg", "I0": "kg.m2", "r": "m", "b": "m", "period": "s",
    "radius": "m", "x0": "m", "y0": "m", "phi0": "rad", "speed": "m/s", "size": "m",
    "min_speed": "m/s", "waypoints": "m", "times": "s",
    "F_d": "N", "T_d": "N.m", "t_start": "s", "t_end": "s", "frequency": "Hz",
}
DESCRIPTIONS = {
    "x": "measured posture x_g (plant output x)", "y": "measured posture y_g (plant output y)",
    "phi": "measured heading phi_g, continuous (plant output phi)",
    "v": "measured forward velocity (plant output v)",
    "omega": "measured angular velocity (plant output omega)",
    "x_r": "reference x_r", "y_r": "reference y_r", "phi_r": "reference heading phi_r (unwrapped)",
    "v_r": "reference velocity v_r (16)", "omega_r": "reference angular velocity omega_r (17)",
    "dv_r": "time derivative of v_r", "domega_r": "time derivative of omega_r",
    "tau_R": "right wheel torque command (plant input tau_R)",
    "tau_L": "left wheel torque command (plant input tau_L)",
    "F_d": "disturbance force F_d of (8) (plant input F_d)",
    "T_d": "disturbance torque T_d of (8) (plant input T_d)",
}


def _choices_for(cls, pname):
    if pname == "pi_output":
            return tuple(PIVelocityLoop.OUTPUTS)
    for attr in (pname.upper(), pname.upper() + "S"):
        ch = getattr(cls, attr, None)
        if isinstance(ch, tuple) and ch and all(isinstance(c, str) for c in ch):
            return ch
    return None


# Controller parameters that stay fixed in an exported FMU: the period is the FMU's
# communication step, an initial value (c_hat0) only acts at a reset, which restores the
# exported start values anyway, and a choice changes the controller's structure, not a gain.
FIXED_PARAMETERS = ("period", "c_hat0")


def flatten_params(cls, values, tunable=False):
    """(param specs for the slave, variable specs) from constructor values.

    tunable: numeric parameters (not FIXED_PARAMETERS, not choices) get variability
    "tunable" (settable between doSteps); otherwise every parameter is "fixed".
    """
    params, variables = [], []
    for pname, val in values.items():
        var = "tunable" if tunable and pname not in FIXED_PARAMETERS else "fixed"
        unit = VAR_UNITS.get(pname)
        desc = f"{cls.__name__} parameter {pname}"
        if val is None:
            continue
        if isinstance(val, str):
            choices = _choices_for(cls, pname)
            if choices is None or val not in choices:
                raise UserError(f"{cls.__name__}.{pname} = {val!r} cannot be exported; allowed: "
                                f"{', '.join(choices or ())}")
            codes = ", ".join(f"{i} = {c}" for i, c in enumerate(choices))
            params.append({"name": pname, "shape": "choice", "vars": [pname], "choices": list(choices)})
            variables.append({"name": pname, "causality": "parameter", "type": "Integer",
                              "start": choices.index(val), "description": f"{desc}: {codes}"})
        elif isinstance(val, bool):
            raise UserError(f"{cls.__name__}.{pname} = {val!r}: Boolean parameters cannot be exported")
        elif isinstance(val, (int, float)):
            params.append({"name": pname, "shape": "scalar", "vars": [pname]})
            variables.append({"name": pname, "causality": "parameter", "start": float(val),
                              "description": desc, "unit": unit, "variability": var})
        else:
            seq = list(val)
            if seq and all(isinstance(e, (list, tuple)) for e in seq):
                names = [[f"{pname}[{i + 1},{j + 1}]" for j in range(len(row))]
                         for i, row in enumerate(seq)]
                params.append({"name": pname, "shape": "matrix", "vars": names})
                for i, row in enumerate(seq):
                    for j, e in enumerate(row):
                        variables.append({"name": names[i][j], "causality": "parameter",
                                          "start": float(e), "description": f"{desc}, row {i + 1} column {j + 1}",
                                          "unit": unit, "variability": var})
            else:
                names = [f"{pname}[{i + 1}]" for i in range(len(seq))]
                params.append({"name": pname, "shape": "vector", "vars": names})
                for i, e in enumerate(seq):
                    variables.append({"name": names[i], "causality": "parameter", "start": float(e),
                                      "description": f"{desc}, element {i + 1}", "unit": unit,
                                      "variability": var})
    return params, variables


def signal(name, causality, start=0.0, description=None):
    return {"name": name, "causality": causality, "start": start,
            "description": description or DESCRIPTIONS.get(name, name),
            "unit": VAR_UNITS.get(name)}


def controller_config(name, params):
    ctrl = make_controller(name, **params)          # validates name and values (UserError)
    cls = type(ctrl)
    values = {k: getattr(ctrl, k) for k in inspect.signature(cls).parameters}
    pspecs, pvars = flatten_params(cls, values, tunable=True)
    inputs = [signal(n, "input") for n in PLANT_SIGNALS + REFERENCE_SIGNALS]
    outs = [signal(n, "output") for n in TORQUES]
    outs += [signal(n, "output", description=f"{cls.name} diagnostic {n} (last sample)")
             for n in cls.DIAGNOSTICS]
    module = cls.__module__.split(".", 1)[1]            # controllers.afntsmdc
    return {
        "kind": "controller", "name": cls.name, "class": cls.__name__, "module": module,
        "model_identifier": f"NWMR_{cls.name}",
        "description": f"nwmr-cosim {cls.name} controller (sampled, period {ctrl.period} s): "
                       "plant outputs + reference -> wheel torques",
        "default_experiment": {"start": 0.0, "stop": 20.0, "step": ctrl.period},
        "params": pspecs, "variables": pvars + inputs + outs,
    }, "nwmr_cosim." + module


def reference_config(name, params):
    traj = make_trajectory(name, **params)          # validates (UserError)
    cls = type(traj)
    values = traj.params()
    sig = inspect.signature(cls).parameters
    values = {k: values.get(k, None) for k in sig if k in values}
    pspecs, pvars = flatten_params(cls, values)
    pvars.append({"name": "time_grid", "causality": "parameter", "start": STEP, "unit": "s",
                  "description": "communication points within 1e-9 grid steps of "
                                 "t_start + k*time_grid are evaluated exactly there (0: off)"})
    outs = [{"name": n, "causality": "output", "start": None,
             "description": DESCRIPTIONS[n], "unit": VAR_UNITS[n]} for n in REFERENCE_SIGNALS]
    return {
        "kind": "reference", "name": traj.name, "class": cls.__name__, "module": "laws.trajectories",
        "model_identifier": f"NWMRReference_{traj.name}",
        "description": f"nwmr-cosim reference trajectory '{traj.name}': x_r, y_r, phi_r, v_r, "
                       "omega_r and their rates at the current time",
        "default_experiment": {"start": 0.0, "stop": 20.0, "step": STEP},
        "params": pspecs, "variables": pvars + outs,
    }, "nwmr_cosim.laws.trajectories"


def disturbance_config(disturbances):
    src = disturbance_source(disturbances)
    p = src.params()
    if not p["kinds"]:
        raise UserError("no disturbances to export")
    values = {k: tuple(T_END_NEVER if (k == "t_end" and x == math.inf) else x for x in p[k])
              for k in ("amplitude", "t_start", "t_end", "frequency")}
    pspecs, pvars = flatten_params(type(src), values)
    what = "; ".join(f"[{i + 1}] {k} on {c}" for i, (k, c) in enumerate(zip(p["kinds"], p["channels"])))
    for v in pvars:
        v["description"] = f"disturbance {v['name']} (disturbances: {what})"
        if v["name"].startswith("amplitude"):
            v.pop("unit", None)            # N or N.m by channel
    pvars.append({"name": "time_grid", "causality": "parameter", "start": STEP, "unit": "s",
                  "description": "communication points within 1e-9 grid steps of "
                                 "t_start + k*time_grid are evaluated exactly there (0: off)"})
    outs = [{"name": n, "causality": "output", "start": None,
             "description": DESCRIPTIONS[n], "unit": VAR_UNITS[n]} for n in DISTURBANCES]
    return {
        "kind": "disturbance", "name": "disturbance", "class": "DisturbanceSource",
        "module": "laws.disturbance",
        "fixed_kwargs": {"kinds": list(p["kinds"]), "channels": list(p["channels"])},
        "model_identifier": "NWMRDisturbance",
        "description": f"nwmr-cosim disturbance source: F_d, T_d at the current time ({what})",
        "default_experiment": {"start": 0.0, "stop": 20.0, "step": STEP},
        "params": pspecs, "variables": pvars + outs,
    }, "nwmr_cosim.laws.disturbance"


def interface(config):
    vs = config["variables"]
    return {"inputs": [v["name"] for v in vs if v["causality"] == "input"],
            "outputs": [v["name"] for v in vs if v["causality"] == "output"],
            "parameters": {v["name"]: v["start"] for v in vs if v["causality"] == "parameter"}}

