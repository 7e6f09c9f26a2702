"""The closed loop of a scenario as one native FMU of the project's own (issue 19).

    export_closed_loop("offset", "offset.fmu", controller="AFNTSMDC", fmi_version=3)

The FMU (``fmu_build.loop_fmu``) holds the plant's C, the CasADi-generated C of the
controller, the reference and the disturbance (traced by ``export.codegen`` from the Python
code, as the native controller / reference / disturbance FMUs are) and the deterministic sensor
stage; doStep of one controller period is one iteration of the master's loop
(``sim.engine.LoopEngine``), Gauss-Seidel by default, so an exported closed loop reproduces
``nwmr-cosim run`` of the same scenario bit for bit (tests/test_closed_loop_fmu.py).
``coupling="jacobi"`` gives the Jacobi coupling with one step of delay of fmpy's container and
the SSP masters (``sim.delayed.delayed_loop(coupling="container")``).

Not covered (refused with one line): sensor noise in an exported FMU (the FMU has no random
generator; the whole native runs of ``sim.whole_run`` take the master's own noise samples),
a user plant FMU (the plant is compiled in), the spline reference (not traceable).
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

from fmu_build.build import BuildError
from fmu_build.loop_fmu import ClosedLoopModel, build_closed_loop_fmu

from ..core.errors import given
from ..core.errors import EnvironmentFailure, UserError
from ..fmi.plant import check_platforms
from ..laws.trajectories import make_trajectory
from ..scenario.scenario import CONTROLLER_NAMES, run_gains
from ..scenario.files import scenario_argument
from . import codegen
from .outfile import output_file, prepare_parent, write_failure
from .interfaces import disturbance_config, reference_config

__all__ = ["COUPLINGS", "supports", "loop_model", "loop_values", "source_values", "noisy",
           "export_closed_loop"]

COUPLINGS = ("gauss-seidel", "jacobi")


def _traceable_reference(sc):
    return sc.trajectory in codegen.TRACEABLE_REFERENCES


def supports(sc, fmu=None):
    """True when a run of scenario sc can go through the closed-loop FMU (bundled plant,
    traceable reference); else the master's loop runs it.

    Parameters
    ----------
    sc : Scenario
    fmu : str or None
        A user plant FMU (the master's ``fmu``), None for the bundled plant.

    Returns
    -------
    bool
    """
    return fmu is None and not sc.fmu_path and not sc.fmu_names and _traceable_reference(sc)


def _controller_model(sc, ctrl_name):
    """(controller SampledModel, its FMU parameter values) with the scenario's gains."""
    ctrl, values, choices = codegen.split_gains(ctrl_name, run_gains(sc, ctrl_name))
    flat = codegen.flat_parameters(values, type(ctrl))
    model, _ = codegen.trace_controller(ctrl_name, choices)
    if not set(flat) <= {p.name for p in model.parameters}:
        full = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in values.items()))
        model, _ = codegen.trace_controller(ctrl_name, choices, full)
    return model, flat


def _normalised_disturbances(disturbances):
    """The scenario's disturbances with their values replaced by fixed ones: the structure
    (kinds, channels) of the FMU, whose numbers are parameters."""
    return [SimpleNamespace(kind=d.kind, channel=d.channel, amplitude=0.0, t_start=0.0,
                            t_end=math.inf, frequency=1.0) for d in disturbances]


def source_values(sc):
    """{FMU parameter: value} of the scenario's reference and disturbance."""
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    out = {}
    config, _ = reference_config(traj.name, traj.params())
    for v in config["variables"]:
        if v["causality"] == "parameter" and v["name"] != "time_grid":
            out[f"reference.{v['name']}"] = v["start"]
    if sc.disturbances:
        config, _ = disturbance_config(sc.disturbances)
        for v in config["variables"]:
            if v["causality"] == "parameter" and v["name"] != "time_grid":
                out[f"disturbance.{v['name']}"] = v["start"]
    return out


def loop_values(sc, coupling="gauss-seidel"):
    """{FMU parameter: value} of the loop's own parameters for scenario sc."""
    if coupling not in COUPLINGS:
        raise UserError(f"coupling = {coupling!r} is unknown; allowed: {', '.join(COUPLINGS)}")
    v = dict(sc.plant)
    v.update(offset_x=sc.initial_offset[0], offset_y=sc.initial_offset[1],
             offset_phi=sc.initial_offset[2], torque_limit=sc.torque_limit,
             coupling=COUPLINGS.index(coupling))
    v["sensor.encoder_cpr"] = int(sc.sensor.encoder_cpr or 0)
    v["sensor.delay_steps"] = int(sc.sensor.delay_steps or 0)
    return v


def noisy(sc):
    s = sc.sensor
    return bool(s.noise_pos or s.noise_phi or s.noise_v or s.noise_omega)


def loop_model(sc, ctrl_name, coupling="gauss-seidel", structure_only=False):
    """The ClosedLoopModel of scenario sc with controller ctrl_name.

    Parameters
    ----------
    sc : Scenario
        validated.
    ctrl_name : str
        CKC, RSMKC, CSMDC or AFNTSMDC.
    coupling : {"gauss-seidel", "jacobi"}
    structure_only : bool
        True: the start values are the defaults of the structure (the whole-run cache: one
        build serves every scenario of that structure, the values are set at each reset);
        False: the scenario's values are the start values (the exported FMU).

    Returns
    -------
    fmu_build.loop_fmu.ClosedLoopModel
    """
    if not _traceable_reference(sc):
        raise UserError(f"trajectory = {sc.trajectory!r} cannot be compiled into the closed-loop FMU; "
                        f"allowed: {', '.join(codegen.TRACEABLE_REFERENCES)}")
    ctrl, flat = _controller_model(sc, ctrl_name)
    if structure_only:
        ref = codegen.reference_model(sc.trajectory)
        dist = codegen.disturbance_model(_normalised_disturbances(sc.disturbances)) if sc.disturbances else None
        values = {"coupling": COUPLINGS.index(coupling)}
        ident = f"NWMRLoop_{ctrl_name}"
    else:
        ref = codegen.reference_model(make_trajectory(sc.trajectory, **sc.trajectory_params))
        dist = codegen.disturbance_model(sc.disturbances) if sc.disturbances else None
        values = loop_values(sc, coupling)
        ctrl = _with_starts(ctrl, flat)
        ident = f"NWMRLoop_{''.join(c if c.isalnum() else '_' for c in sc.name)}_{ctrl_name}"
    return ClosedLoopModel(
        model_identifier=ident,
        description=(f"nwmr-cosim closed loop: {ctrl_name} on the {sc.trajectory} reference"
                     + ("" if structure_only else f", scenario {sc.name!r}")
                     + f", {coupling} coupling, plant, controller, reference, disturbance and sensor "
                       "stage in one binary"),
        controller=ctrl, reference=ref, disturbance=dist, values=values,
        stop_time=float(sc.duration) if not structure_only else 20.0)


def _with_starts(model, values):
    return dataclasses.replace(model, parameters=tuple(
        dataclasses.replace(p, start=float(values[p.name])) if p.name in values else p
        for p in model.parameters))


def export_closed_loop(scenario="offset", output=None, controller="AFNTSMDC", fmi_version=3,
                       coupling="gauss-seidel", platforms=None):
    """Write a scenario's closed loop as one native co-simulation FMU.

    Parameters
    ----------
    scenario : str
        Built-in name or TOML path.
    output : str or Path, optional
        The .fmu to write (default ``<scenario>.fmu``).
    controller : str
        CKC, RSMKC, CSMDC, AFNTSMDC.
    fmi_version : {2, 3}
    coupling : {"gauss-seidel", "jacobi"}
        The loop's coupling (a parameter of the FMU: 0 / 1); gauss-seidel reproduces
        ``nwmr-cosim run``, jacobi ``sim.delayed.delayed_loop(coupling="container")``.
    platforms : None, "host", str or iterable of str
        Its binaries: x86_64-linux, x86_64-windows, aarch64-linux (default: every platform whose
        compiler is installed; ``fmi.plant.check_platforms``).

    Returns
    -------
    Path
    """
    if fmi_version not in (2, 3):
        raise UserError(f"fmi_version = {fmi_version!r} is not supported; allowed: 2, 3")
    platforms = check_platforms(platforms)
    controller = str(controller).upper()
    if controller not in CONTROLLER_NAMES:
        raise UserError(f"controller = {controller!r} is unknown; allowed: {', '.join(CONTROLLER_NAMES)}")
    sc = scenario_argument(scenario)      # a copy: validate() normalises it
    sc.validate()
    if noisy(sc):
        raise UserError(f"scenario {sc.name!r} has sensor noise, which the closed-loop FMU does not "
                        "generate; allowed: noise_pos = noise_phi = noise_v = noise_omega = 0 (or "
                        f"{given('container', 'fmpy')})")
    if sc.fmu_path:
        raise UserError(f"scenario {sc.name!r} uses the plant FMU {sc.fmu_path!r}; the closed-loop FMU "
                        f"compiles the bundled plant in (use {given('container', 'fmpy')})")
    output = output_file(output, ".fmu", f"{sc.name}.fmu")     # the check of every export
    model = loop_model(sc, controller, coupling)
    prepare_parent(output)
    try:
        return build_closed_loop_fmu(model, output, fmi_version=fmi_version, platforms=platforms)
    except BuildError as exc:
        first = (str(exc).splitlines() or [""])[0]
        raise EnvironmentFailure(f"building {model.model_identifier} failed: {first}") from None
    except OSError as exc:
        raise write_failure(exc, output) from None
