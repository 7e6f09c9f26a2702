"""The closed loop with a Jacobi master's coupling (one step of delay), in Python on the FMI 2
plant: what fmpy's and libcosim's SSP masters and the fmpy container FMU compute, so their
runs of an exported SSP can be compared with the project's own loop sample for sample
(``export.ssp``, tests/test_ssp.py).
"""

from __future__ import annotations

import numpy as np

from ..core.errors import FMUError, UserError
from ..export.ssp import SSPResult
from ..fmi.plant import bundled_fmu
from ..fmi.ports import PLANT_SIGNALS, TORQUES
from ..laws.trajectories import RefSample
from ..scenario.scenario import disturbance_signals
from .engine import ZeroFirstSample, plant_loop

__all__ = ["delayed_loop"]


def delayed_loop(controller, trajectory, duration, step=0.01, parameters=None,
                 offset=(0.0, 0.0, 0.0), coupling="libcosim", plant_fmu=None, disturbances=None):
    """The closed loop with a Jacobi master's coupling, in Python, on the FMI 2 plant.

    Step n (t_n = n h): the controller samples its inputs c_n and computes u_n; the plant
    steps over [t_n, t_n + h] with u_{n-1} (the value exchanged after the previous step), and
    only then are the new values exchanged. coupling selects what differs at the start:
      "libcosim": c_n = (plant outputs, reference) at t_n for every n (initial outputs are
                  exchanged before the first step); u_{-1} = 0 (controller start value);
      "fmpy":     c_0 = all zeros (every connection starts at 0.0), c_n as above for n >= 1;
                  u_{-1} = 0 (connection start);
      "container": as "libcosim", but with t_n = n * step and h = step exactly (fmpy's
                  container FMU counts its own steps; libcosim counts integer nanoseconds).
    disturbances (scenarios.Disturbance list): the disturbance component's F_d, T_d; step n
    applies their value at t_n (exchanged after step n-1, the component's time then being
    t_n), except that fmpy's connection gives 0.0 in step 0.
    Returns SSPResult with the same layout as run_ssp_fmpy / run_ssp_libcosim.
    """
    if coupling not in ("libcosim", "fmpy", "container"):
        raise UserError(f"coupling = {coupling!r} is unknown; allowed: libcosim, fmpy, container")
    path = str(plant_fmu or bundled_fmu(2))
    n_steps = int(round(duration / step))
    ref0 = trajectory.sample(0.0)
    params = {"x0": ref0.x + offset[0], "y0": ref0.y + offset[1], "phi0": ref0.phi + offset[2]}
    params.update(parameters or {})
    loop = plant_loop(path, PLANT_SIGNALS, "plant")
    try:
        loop.instance.initialize(0.0, None, params)
        Y = np.full((n_steps + 1, 5), np.nan)
        U = np.zeros((n_steps + 1, 4))        # tau_R, tau_L, F_d, T_d applied over step n
        T = np.empty(n_steps + 1)
        if disturbances:
            U[:, 2:] = np.column_stack(disturbance_signals(disturbances, np.arange(n_steps + 1) * step))
            if coupling == "fmpy":
                U[0, 2:] = 0.0
        loop.read_outputs(Y, 0, 0.0)
        controller.reset()
        refs = [trajectory.sample(n * step) for n in range(n_steps + 1)]
        stage = None
        if coupling == "fmpy":        # every connection starts at 0.0
            refs[0] = RefSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            stage = ZeroFirstSample()
        if coupling == "libcosim":
            # libcosim counts integer nanoseconds; the FMUs get t = count / 1e9 and
            # h = t_{n+1} - t_n, which differ from n * step and step by a few ulps
            ns = int(round(step * 1e9))
            times = [(n * ns) / 1e9 for n in range(n_steps + 1)]
            steps = [((n + 1) * ns) / 1e9 - times[n] for n in range(n_steps)]
        else:
            times = [n * step for n in range(n_steps + 1)]
            steps = [step] * n_steps
        out = loop.run(controller, refs, T, Y, U, times, steps, coupling="jacobi", stage=stage)
        if out.reason is not None:
            raise FMUError(f"delayed loop ({coupling}) failed: {out.reason}")
        U[n_steps, :2] = U[n_steps - 1, :2]
        loop.instance.terminate()
    finally:
        loop.instance.close()
    t = np.arange(n_steps + 1) * step
    return SSPResult(f"python-{coupling}", t, {k: Y[:, i] for i, k in enumerate(PLANT_SIGNALS)},
                     {k: U[:, i] for i, k in enumerate(TORQUES)})
