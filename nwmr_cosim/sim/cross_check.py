"""The native exports in the layout of the Modelica FMI cross-check repository (issue 26, item 6).

    cross_check("xc")       # nwmr-cosim cross-check -o xc

writes, for FMI 2.0 and 3.0 and every platform the FMUs hold (their ``binaries/`` folders:
FMI 2 ``linux64``, ``win64``, ``aarch64-linux``; FMI 3 ``x86_64-linux``, ``x86_64-windows``,
``aarch64-linux``)::

    xc/fmus/<FMI version>/cs/<platform>/nwmr-cosim/<version>/<model>/
        <model>.fmu  <model>_ref.csv  <model>_ref.opt  [<model>_in.csv]  ReadMe.txt

for four models of one experiment (default: the first 9.99 s of the paper's offset experiment,
AFNTSMDC; ``DURATION`` says why):

- ``NWMRPlant``: the plant with the torques of the project's run as ``_in.csv``, started at its
  own start values (the cross-check sets no parameter); ``_ref.csv`` from the project's FMI
  driver (``fmi.instance``) applying each row before the doStep from its time;
- ``NWMR_<controller>``: the controller with the run's posture and reference as ``_in.csv``;
  ``_ref.csv`` from the Python controller on the same rows (a second implementation);
- ``NWMRReference_<trajectory>``: ``_ref.csv`` from ``laws.trajectories`` itself;
- ``NWMRLoop_<experiment>_<controller>``: the closed loop; ``_ref.csv`` from the project's run
  of the experiment (``sim.runner``: the Python controller stepping the plant FMU).

The ``_ref.csv`` of one model is the same in every platform folder (computed once, here, on the
machine that writes it). The files follow fmpy.cross_check's rules: a ``time`` column first,
names unquoted, ``_ref.opt`` with StartTime, StopTime, StepSize, RelTol; each file under 1 MB.
The folder is written beside its final name and renamed into place at the end: it never exists
half written, and an existing non-empty folder is refused.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from fmu_build.build import build_fmu

from ..controllers import make_controller
from ..core.errors import UserError, UserTypeError, arg
from ..core.version import __version__
from ..export.closed_loop import export_closed_loop, supports
from ..export.fmus import export_controller, export_reference
from ..fmi.instance import open_fmu
from ..fmi.plant import check_platforms
from ..laws.trajectories import make_trajectory
from ..scenario.rules import check_duration
from ..scenario.scenario import CONTROLLER_NAMES
from ..scenario.files import load_scenario
from . import runner

__all__ = ["cross_check", "TOOL", "REL_TOL", "DURATION"]

TOOL = "nwmr-cosim"
REL_TOL = 1e-4                      # the _ref.opt's RelTol (the models have no solver tolerance)
# 999 periods, 1000 samples. fmpy (0.3.32) steps a co-simulation FMU at its DefaultExperiment
# stepSize doubled until the run has at most 1000 output points (fmpy.cross_check gives no output
# interval), so a 20 s run would be stepped at 0.02 s, twice the controllers' period; and the
# cross-check's validator (fmpy.cross_check.validate_signal) resamples the reference onto 1000
# points from start to stop: with exactly 1000 samples those are the reference's own, while with
# 1001 a torque that alternates in sign every period (the sampled sliding mode's chattering,
# README) is aliased to a band around 0 and 60 % of its samples fall outside it.
DURATION = 9.99
POSTURE = ("x", "y", "phi", "v", "omega")
REF_SIGNALS = ("x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r", "domega_r")
_REF_FIELDS = ("x", "y", "phi", "v", "omega", "dv", "domega")


def _write_csv(path, t, columns):
    """A cross-check CSV: "time" then the columns, unquoted names, %.17g."""
    names = list(columns)
    data = np.column_stack([t] + [np.asarray(columns[k], float) for k in names])
    with open(path, "w") as f:
        f.write(",".join(["time", *names]) + "\n")
        for row in data:
            f.write(",".join(f"{v:.17g}" for v in row) + "\n")


def _write_opt(path, stop, step):
    with open(path, "w") as f:
        f.write(f"StartTime, 0.0\nStopTime, {stop!r}\nStepSize, {step!r}\nRelTol, {REL_TOL!r}\n")


def _platforms(fmu):
    """The binaries/ folders of an FMU that hold a binary."""
    with zipfile.ZipFile(fmu) as z:
        return sorted({n.split("/")[1] for n in z.namelist()
                       if n.startswith("binaries/") and n.count("/") == 2 and not n.endswith("/")})


def _model_name(fmu):
    return read_model_description(str(fmu)).coSimulation.modelIdentifier


def _driver_run(fmu, t, inputs, outputs):
    """The project's FMI driver on an FMU: inputs row n set before doStep(t_n); the outputs after
    initialisation and after each step."""
    inst = open_fmu(fmu, "cs", "xc")
    try:
        inst.initialize(0.0, None, {})
        ivr = [inst.vr(k) for k in inputs]
        ovr = [inst.vr(k) for k in outputs]
        rows = [inst.get_real(ovr)]
        for n in range(len(t) - 1):
            if ivr:
                inst.set_real(ivr, [float(inputs[k][n]) for k in inputs])
            inst.do_step(t[n], t[n + 1] - t[n])
            rows.append(inst.get_real(ovr))
        inst.terminate()
    finally:
        inst.close()
    rows = np.array(rows, float)
    return {k: rows[:, j] for j, k in enumerate(outputs)}


def project_signals(sc, controller):
    """(t, plant inputs, controller inputs, controller reference outputs, reference outputs,
    closed-loop outputs) of the project's run of scenario sc."""
    res = runner.run_master(runner.master_for(None, fmi_version=2), sc, controller, "python")
    if not res.ok:
        raise UserError(f"the run of {sc.name!r} with {controller} failed at t = {res.fail_time}: "
                        f"{res.fail_reason}")
    t = np.asarray(res.t, float)
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    samples = [traj.sample(float(x)) for x in t]
    ref = {k: np.array([getattr(s, f) for s in samples]) for k, f in zip(REF_SIGNALS, _REF_FIELDS)}
    plant_in = {k: np.asarray(res.inputs[k], float) for k in ("tau_R", "tau_L")}
    ctrl_in = {k: np.asarray(res.outputs[k], float) for k in POSTURE}
    ctrl_in.update(ref)
    # the Python controller on the same rows: doStep(t_n) leaves step(t_n) in the outputs,
    # which fmpy records at t_n+1; 0 before the first step
    c = make_controller(controller)
    taus = np.zeros((len(t), 2))
    for n in range(len(t) - 1):
        taus[n + 1] = c.step(t[n], *(ctrl_in[k][n] for k in POSTURE), samples[n])
    ctrl_out = {"tau_R": taus[:, 0], "tau_L": taus[:, 1]}
    loop_out = {k: np.asarray(res.outputs[k], float) for k in POSTURE}
    loop_out.update({k: ref[k] for k in ("x_r", "y_r", "phi_r")})
    for k in ("tau_R", "tau_L"):    # the loop's row n + 1: the torque applied over [t_n, t_n+1]
        loop_out[k] = np.concatenate([[0.0], np.asarray(res.inputs[k], float)[:-1]])
    return t, plant_in, ctrl_in, ctrl_out, ref, loop_out


def _readme(model, what, sc, controller):
    return (f"{model}: {what}\n\n"
            f"Exported by {TOOL} {__version__}: co-simulation, fixed step {sc.step} s, "
            f"{sc.duration} s.\n"
            f"Experiment: {sc.name} ({sc.description}), controller {controller}.\n"
            f"{model}_ref.csv is the project's own result; {model}_in.csv (where the model has "
            "inputs) holds the values to set before the doStep from each row's time.\n"
            "Written by `nwmr-cosim cross-check` (nwmr_cosim.sim.cross_check).\n")


def _check_output(output):
    if isinstance(output, bool) or not isinstance(output, (str, os.PathLike)):
        raise UserTypeError(f"{arg('output')} = {output!r} is not a path; allowed: a folder name")
    text = os.fspath(output)
    if not isinstance(text, str) or not text.strip() or "\x00" in text:
        raise UserError(f"{arg('output')} = {output!r} is out of range; allowed: a folder name")
    out = Path(text)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"{arg('output')} = '{out}' exists and is not an empty folder; allowed: a new folder")
    return out


def _check_versions(fmi_versions):
    items = [fmi_versions] if isinstance(fmi_versions, int) else fmi_versions
    if isinstance(fmi_versions, (str, bytes, dict)) or not hasattr(items, "__iter__"):
        raise UserTypeError(f"{arg('fmi_versions')} = {fmi_versions!r} is not a list of versions; "
                            "allowed: 2 and/or 3")
    items = list(items)
    if not items or any(isinstance(v, bool) or v not in (2, 3) for v in items):
        raise UserError(f"{arg('fmi_versions')} = {fmi_versions!r} is out of range; allowed: 2 and/or 3")
    return tuple(dict.fromkeys(int(v) for v in items))


def cross_check(output, experiment="offset", controller="AFNTSMDC", fmi_versions=(2, 3),
                platforms=None, duration=DURATION):
    """Write the native exports and their reference results in the FMI cross-check layout.

    Parameters
    ----------
    output : str or Path
        The repository folder to create (``fmus/...`` inside); must not exist or be empty.
    experiment : str
        A built-in experiment (offset, load, disturbance) or a scenario TOML file whose loop the
        closed-loop FMU can hold (bundled plant, a traceable reference, no sensor noise).
    controller : str
        One of the four controllers.
    fmi_versions : iterable of int
        2 and/or 3.
    platforms : None, "host", str or iterable of str
        The binaries the FMUs carry (the exports' ``platforms``): one folder per platform.
    duration : float
        The run's length in s (default 9.99 s, 1000 samples: see DURATION).

    Returns
    -------
    Path
        The folder written.

    Raises
    ------
    UserError
        A bad argument (unknown experiment or controller, an output folder that is not empty).

    Examples
    --------
    >>> nc.cross_check("out/xc", controller="nope")
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: ...
    """
    output = _check_output(output)
    if not isinstance(controller, str):
        raise UserTypeError(f"{arg('controller')} = {controller!r} is not a name; allowed: "
                            f"{', '.join(CONTROLLER_NAMES)}")
    if controller not in CONTROLLER_NAMES:
        raise UserError(f"{arg('controller')} = {controller!r} is unknown; allowed: {', '.join(CONTROLLER_NAMES)}")
    versions = _check_versions(fmi_versions)
    sc = load_scenario(experiment)
    duration = check_duration(duration, sc.step, key=arg("duration"))
    if duration > sc.duration:
        raise UserError(f"{arg('duration')} = {duration!r} is out of range; allowed: <= {sc.duration} "
                        f"(the experiment's length)")
    sc = dataclasses.replace(sc, duration=duration)
    platforms = check_platforms(platforms)
    if not supports(sc):
        raise UserError(f"scenario {sc.name!r} cannot be one closed-loop FMU; allowed: the bundled "
                        "plant and a traceable reference (circle, line, figure_eight)")
    parent = output.parent
    parent.mkdir(parents=True, exist_ok=True)
    t, plant_in, ctrl_in, ctrl_out, ref, loop_out = project_signals(sc, controller)
    stage = Path(tempfile.mkdtemp(prefix=f".{output.name}.part-", dir=parent))
    try:
        build = stage / "build"
        for v in versions:
            d = build / str(v)
            d.mkdir(parents=True)
            plant = build_fmu(v, d, platforms=platforms)
            models = [
                (plant, "the robot plant of the paper (Sect. 2)", plant_in,
                 _driver_run(plant, t, plant_in, POSTURE)),
                (export_controller(controller, d / "controller.fmu", fmi_version=v, platforms=platforms),
                 f"the {controller} controller", ctrl_in, ctrl_out),
                (export_reference(sc.trajectory, d / "reference.fmu", fmi_version=v, platforms=platforms,
                                  **sc.trajectory_params),
                 f"the {sc.trajectory} reference trajectory (16)-(17)", None, ref),
                (export_closed_loop(sc, d / "loop.fmu", controller, v, platforms=platforms),
                 f"the closed loop of the {sc.name} experiment (plant, {controller}, reference)", None,
                 loop_out),
            ]
            for fmu, what, inputs, outputs in models:
                name = _model_name(fmu)
                for plat in _platforms(fmu):
                    m = stage / "fmus" / f"{v}.0" / "cs" / plat / TOOL / __version__ / name
                    m.mkdir(parents=True)
                    shutil.copy(fmu, m / f"{name}.fmu")
                    _write_csv(m / f"{name}_ref.csv", t, outputs)
                    _write_opt(m / f"{name}_ref.opt", float(t[-1]), float(sc.step))
                    if inputs:
                        _write_csv(m / f"{name}_in.csv", t, inputs)
                    (m / "ReadMe.txt").write_text(_readme(name, what, sc, controller))
        shutil.rmtree(build)
        if output.exists():
            output.rmdir()
        os.rename(stage, output)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return output
