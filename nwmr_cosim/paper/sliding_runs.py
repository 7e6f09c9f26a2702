"""The extra runs of the sliding-variable figures (plots_sliding): CSMDC and AFNTSMDC of an
experiment again at the faster controller period ``FAST_PERIOD``, from 0 to the end of the
figure's window, and the window itself. No matplotlib here: `paper` builds these runs before
the figures and runs them with the experiment's own runs (one pool, while matplotlib is
imported), see ``faster_scenarios``.

    fast = faster_scenarios(scenarios)             # [Scenario "offset_T0.002", ...]
    res = paper.run_scenarios(scenarios + fast)    # their runs are res["offset_T0.002"], ...
"""

from __future__ import annotations

import copy

__all__ = ["FAST_PERIOD", "SPAN", "SLIDING", "sliding_window", "has_faster", "faster_name",
           "faster_scenario", "faster_scenarios", "faster_problem"]

FAST_PERIOD = 0.002     # s, a period of the claims map's default grid (issue 13) where g < 2
SPAN = 1.0              # s, plotted window: ~100 samples at 10 ms, each step visible
SLIDING = ("CSMDC", "AFNTSMDC")


def sliding_window(sc):
    """(t0, t1), s: SPAN seconds from 0.2 s before the settling reference time (the shock
    onset of the disturbance experiment, else 0), kept inside the run."""
    a = max(0.0, sc.settling_reference() - 0.2)
    a = max(0.0, min(a, sc.duration - SPAN))
    return a, min(sc.duration, a + SPAN)


def has_faster(sc, period=FAST_PERIOD):
    """Whether the sliding figure of sc gets a column at `period` (its own period is slower)."""
    return sc.step > period * (1 + 1e-9)


def faster_name(sc, period=FAST_PERIOD):
    """Name of the faster-period scenario of sc ("offset_T0.002")."""
    return f"{sc.name}_T{period:g}"


def at_period(sc, period, duration=None):
    """A copy of scenario sc with controller period `period` (set in every controller's gains,
    so sampled_layer_gains and the runner both see it) and optionally a shorter horizon."""
    fast = copy.deepcopy(sc)
    fast.step = float(period)
    if duration is not None:
        fast.duration = round(duration / period) * period
    fast.gains = {c: {**fast.gains.get(c, {}), "period": fast.step} for c in fast.controllers}
    fast.window, fast.settling_from = None, None     # no metrics are taken from these runs
    return fast


def faster_scenario(sc, period, t_end, controllers):
    """The validated scenario of the faster runs: sc at `period`, from 0 to `t_end` (s), with
    `controllers` only, named ``faster_name(sc, period)``."""
    fast = at_period(sc, period, t_end)
    fast.controllers = list(controllers)
    fast.name = faster_name(sc, period)
    return fast.validate()


def faster_scenarios(scenarios):
    """The faster-period scenarios of the sliding figures of `scenarios`, to run beside them
    (a scenario that cannot be made is left out: its figure notes why, ``faster_problem``).

    Parameters
    ----------
    scenarios : list of Scenario

    Returns
    -------
    list of Scenario
        One per scenario with CSMDC or AFNTSMDC and a period slower than FAST_PERIOD, over
        0 to the end of its ``sliding_window``.
    """
    out = []
    for sc in scenarios:
        ctrls = [c for c in SLIDING if c in sc.controllers]
        if not ctrls or not has_faster(sc):
            continue
        try:
            out.append(faster_scenario(sc, FAST_PERIOD, sliding_window(sc)[1], ctrls))
        except Exception:     # noqa: BLE001 - the figure job tries again and says what failed
            pass
    return out


def faster_problem(sc, controllers):
    """Why the faster-period scenario of sc's sliding figure cannot be made, or None.

    Parameters
    ----------
    sc : Scenario
    controllers : list of str

    Returns
    -------
    str or None
        The message of the refusal (a UserError of ``faster_scenario``), None if it can be made.
    """
    try:
        faster_scenario(sc, FAST_PERIOD, sliding_window(sc)[1], controllers)
    except Exception as exc:     # noqa: BLE001 - any refusal becomes the figure's note
        return str(exc)
    return None
