"""A third SSP master: ecos (Vico / ecos co-simulation engine, PyPI ``ecospy``).

    res = run_ssp_ecos("offset.ssp")        # the SSP's one parameter set applied by name
    cmd = ecos_command("offset.ssp", ecos)  # the equivalent command line of the ecos executable

ecos applies one named parameter set (``EcosSimulation.init(parameter_set=NAME)``, on the
command line ``--parameterSet NAME``) and none without a name, even when the SSP has only one
(measured: the robot then starts at the FMU default (0, 0) instead of (-0.1, -0.1), with no
message). ``export_ssp`` writes one set named after the scenario; ``run_ssp_ecos`` passes it.

ecos steps every component from the same values and exchanges them after the step (Jacobi),
with the initial outputs exchanged before the first step: the coupling of
``ssp.delayed_loop(coupling="libcosim")`` (tests/test_importers.py measures the difference).

ecospy needs Debian's ``libtbb12`` (``libtbb.so.12``); ``ecos_unavailable`` says why it cannot
run on this machine, or None.
"""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path

import numpy as np

from ..core.errors import EnvironmentFailure, FMUError
from ..fmi.ports import PLANT_SIGNALS, TORQUES
from .ssp import SSPResult, parameter_set_name, read_ssv_files

__all__ = ["ecos_unavailable", "run_ssp_ecos", "ecos_executable", "ecos_command"]


def ecos_unavailable():
    """None if ecospy can run here, else a one-line reason (package or system library missing)."""
    try:
        import ecospy  # noqa: F401  (loads libecosc.so, which needs libtbb.so.12)
    except ImportError:
        return "ecospy is not installed (pip install ecospy)"
    except OSError as exc:
        first = (str(exc).splitlines() or [""])[0]
        return f"ecospy cannot load its library ({first}); Debian: apt-get install libtbb12"
    return None


def ecos_executable(workdir):
    """Path of an executable copy of ecospy's ``ecos`` command-line program in workdir.

    pip installs the program without its execute bit (the wheel ships it as data, in
    ``<prefix>/Scripts/ecos`` and ``site-packages/ecospy/binaries/ecos``), so it is copied and
    made executable; the copy is the same file byte for byte."""
    reason = ecos_unavailable()
    if reason:
        raise EnvironmentFailure(reason)
    import ecospy
    src = Path(ecospy.__file__).parent / "binaries" / "ecos"
    if not src.is_file():
        raise EnvironmentFailure(f"ecospy has no ecos program at '{src}'")
    dst = Path(workdir) / "ecos"
    shutil.copyfile(src, dst)
    os.chmod(dst, os.stat(dst).st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return dst


def ecos_command(ssp, ecos="ecos", duration=None, step=None):
    """The ecos command line that runs the SSP as run_ssp_ecos does (list of str).

    Parameters
    ----------
    ssp : str or Path
    ecos : str or Path
        The ecos program.
    duration, step : float, optional
        s; default the SSP's DefaultExperiment stop time and OSP base step.
    """
    _, stop, h = read_ssv_files(ssp)
    cmd = [str(ecos), "simulate", "--path", str(ssp), "--stepSize", repr(float(step or h)),
           "--stopTime", repr(float(duration or stop))]
    name = parameter_set_name(ssp)
    return cmd + (["--parameterSet", name] if name else [])


def run_ssp_ecos(ssp, duration=None, step=None, parameter_set="auto"):
    """Run the SSP in ecos through ecospy. Returns ssp.SSPResult on t_n = n h.

    Parameters
    ----------
    ssp : str or Path
    duration, step : float, optional
        s; default the SSP's DefaultExperiment stop time and OSP base step.
    parameter_set : str or None
        "auto": the SSP's one parameter set (``export.ssp.parameter_set_name``); None: none (what
        ``ecos simulate`` without ``--parameterSet`` does); else that name.

    Returns
    -------
    SSPResult
        outputs at t_n read after each step (t_0: after initialisation); torques[k][n]: the
        plant's torque input during step n (the same layout as run_ssp_libcosim).
    """
    reason = ecos_unavailable()
    if reason:
        raise EnvironmentFailure(reason)
    from ecospy import EcosLib, EcosSimulation
    _, stop, h = read_ssv_files(ssp)
    duration = float(duration if duration is not None else stop)
    h = float(step if step is not None else h)
    n = int(round(duration / h))
    name = parameter_set_name(ssp) if parameter_set == "auto" else parameter_set
    EcosLib.set_log_level("err")
    try:
        sim = EcosSimulation(ssp_path=str(ssp), step_size=h)
    except Exception as exc:
        raise FMUError(f"ecos cannot load '{ssp}': {exc}") from None
    names = [f"plant::{k}" for k in (*PLANT_SIGNALS, *TORQUES)]
    Y = np.full((n + 1, len(names)), np.nan)
    try:
        if not sim.init(parameter_set=name):
            raise FMUError(f"ecos could not initialise '{ssp}': {EcosLib.get_last_error()}")
        Y[0] = [sim.get_real(k) for k in names]
        for k in range(n):
            sim.step()
            Y[k + 1] = [sim.get_real(k_) for k_ in names]
        sim.terminate()
    finally:
        sim.free()
    if not np.all(np.isfinite(Y)):
        raise FMUError(f"ecos run of '{ssp}' gave non-finite values")
    t = np.arange(n + 1) * h
    outputs = {k: Y[:, i].copy() for i, k in enumerate(PLANT_SIGNALS)}
    # ecos exchanges the values after each step before it returns: the plant's torque input read
    # after step n-1 (after initialisation for n = 0) is the one it uses during step n
    torques = {}
    for i, k in enumerate(TORQUES):
        col = Y[:, len(PLANT_SIGNALS) + i].copy()
        col[n] = col[n - 1]        # the value exchanged after the last step is applied by no step
        torques[k] = col
    return SSPResult("ecos", t, outputs, torques)
