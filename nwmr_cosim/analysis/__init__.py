"""Linearised analysis of the PI inner loops (59) and of the CKC / RSMKC cascades, with
python-control.

What is modelled (docs/analysis.md has the engineer's account):

* **Plant.** The plant FMU linearised at a trim (``analysis/linearize.py``): steady straight motion or
  the paper's steady circle, A, B, C, D from the FMU's directional derivatives. The (v, omega)
  subsystem is what the inner loop sees; at the circle it is coupled through the h-terms and
  locally unstable (I omega' = ... + m h v omega).
* **Controller interpretation of u.** ``PIVelocityLoop`` maps its output u to wheel torques by
  a static matrix (u = commanded acceleration, tau = B^-1 M0 u, by default; ``output="force"``:
  tau = B^-1 u). The matrix is obtained by probing the controller object itself, so the loop
  model follows the code. The loop plant is G(s) = P_tau->z(s) Bu.
* **PI.** Continuous C(s) = k_P + k_I / s per channel; sampled: the controller's own
  discrete rule ``PIVelocityLoop.discrete_tf()``, C(z) = ((k_P + k_I T) z - k_P) / (z - 1), with
  the plant sampled by ``control.c2d(G, T, "zoh")`` (the co-simulation holds the torques over
  a step). Optional: one-sample computation delay (z^-1 in the sampled loop, a Pade
  approximant of e^{-sT} in the continuous one) and the FMU's actuator lag (FMU parameter
  T_act > 0, whose lag states then come with the linearisation).
* **Loops.** MIMO L = G K (broken at the plant output), S = (I + L)^-1, T = L (I + L)^-1
  (``control.feedback``); per channel the loop-at-a-time transfer: channel i broken at its
  controller output with the other channel closed.
* **Cascade.** Error kinematics (18) linearised at p_e = 0 on the circle (v_r, omega_r
  constant: an LTI system), the outer law (CKC (56)-(57); RSMKC (58) with sgn replaced by its
  boundary layer (55), i.e. sat(s/varrho) ~ s/varrho) and the PI inner loop on the FMU's
  velocity linearisation, closed continuous and sampled.

Margins are those of ``control.stability_margins`` (frequencies below ``EPSW`` = 0.01 rad/s are
ignored: the double integrator gives a spurious phase crossing at DC in the sampled loop).
Gain margins above 1 are reported as ``gm`` (gain increase tolerated), below 1 as
``gm_lower`` (gain decrease tolerated, present when the open loop is unstable); the delay
margin is min over gain crossovers of PM / w_gc. Stability is decided from the closed-loop
poles, not from the margins. Sampled-loop bandwidth: ``control.bandwidth`` evaluates
discrete systems at s = j w instead of z = e^{j w T} in python-control 0.10.2 (it fails or is
wrong), so for discrete systems the -3 dB frequency is found on ``frequency_response`` here.

The names below load on first use (PEP 562, as the front door's): python-control imports
matplotlib, and ``nc.AnalysisResult`` (``analysis/result.py``), the front door's functions
(``analysis/loops.py``, ``analysis/pipeline.py``) and the settings (``analysis/settings.py``)
are read without it.

Examples
--------
>>> from nwmr_cosim import analysis as an
>>> pl = an.plant_models()                                   # doctest: +SKIP
>>> loop = an.pi_loop(pl["velocity"], sampled=True)       # doctest: +SKIP
>>> an.loop_metrics(loop)["channels"]["v"]["pm_deg"]         # doctest: +SKIP
67.0...
>>> from nwmr_cosim.analysis import pi_controller
>>> C = pi_controller()                # (59): k_P + k_I / s
>>> C.num[0][0].tolist(), C.den[0][0].tolist()
([30.0, 250.0], [1.0, 0.0])
"""

import importlib

# module of this package -> the public names it defines (each loaded on first use)
_NAMES = {
    "nwmr_cosim.analysis.settings": ["CASES", "CIRCLE", "EPSW", "GM_LOWER_FLOOR", "SETTLING_BAND"],
    "nwmr_cosim.analysis.linear": ["InnerLoop", "bandwidth", "input_map", "loop_metrics", "margins",
                                   "pi_controller", "pi_loop", "plant_models", "stability_sweep"],
    "nwmr_cosim.analysis.cascade_model": ["Cascade", "cascade", "cascade_metrics", "error_kinematics",
                                          "outer_gain"],
    "nwmr_cosim.analysis.nonlinear": ["cosimulate", "fit_decay_rate", "nonlinear_circle_decay",
                                      "nonlinear_velocity_step"],
    "nwmr_cosim.analysis.loops": ["cascade_loop", "inner_loop", "loop_margins"],
    "nwmr_cosim.analysis.result": ["AnalysisResult"],
    "nwmr_cosim.analysis.pipeline": ["LOOP_VARIANTS", "analyze", "markdown", "write_analysis", "write_plots"],
}
_HOME = {name: module for module, names in _NAMES.items() for name in names}

__all__ = ["CASES", "EPSW", "plant_models", "input_map", "pi_controller", "pi_loop", "InnerLoop",
           "inner_loop", "cascade_loop", "loop_margins",
           "loop_metrics", "margins", "bandwidth", "stability_sweep", "outer_gain", "cascade",
           "Cascade", "cascade_metrics", "cosimulate", "nonlinear_velocity_step",
           "nonlinear_circle_decay", "fit_decay_rate", "analyze", "AnalysisResult", "write_analysis"]


def __getattr__(name):
    try:
        module = _HOME[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value          # the next lookup is a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOME))
