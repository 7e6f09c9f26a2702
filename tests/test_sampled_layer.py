"""The report's "Sampled boundary layer" note: the per-sample gain inside the layer and what it
predicts (g > 2: chattering and a steady error; g < 2: a settled, smooth loop), checked on the
co-simulation."""

import numpy as np
import pytest

from nwmr_cosim.controllers import make_controller
from nwmr_cosim.sim.master import Master
from nwmr_cosim.scenario.scenario import sampled_layer_gains
from nwmr_cosim.scenario.scenario import builtin
from nwmr_cosim.laws.trajectories import make_trajectory


def test_gains_follow_the_formula():
    sc = builtin("offset")
    g = sampled_layer_gains(sc)
    # AFNTSMDC: T (k_i + C_i / varrho_i), C = c_hat(0) at v_r = 0.42 m/s, omega_r = 0.70 rad/s
    assert g["AFNTSMDC"] == pytest.approx((0.01 * (9 + (14 + 8 * 0.42) / 0.04),
                                           0.01 * (4 + (14 + 6 * 0.70) / 0.04)))
    assert g["CSMDC"] == pytest.approx((0.01 * 21 / 0.04, 0.01 * 16 / 0.04))
    assert "CKC" not in g and "RSMKC" not in g
    sc.gains = {"AFNTSMDC": {"varrho": (0.2, 0.2)}}
    assert max(sampled_layer_gains(sc)["AFNTSMDC"]) < 2


def test_gains_use_the_scenario_step_as_the_period():
    """The controllers run once per communication step, so g follows the scenario's step even
    when the gains do not set `period` (a `run` scenario with step = 0.002 s)."""
    import dataclasses
    sc = builtin("offset")
    g10 = sampled_layer_gains(sc)
    fast = dataclasses.replace(sc, step=0.002)
    g2 = sampled_layer_gains(fast)
    for c in ("AFNTSMDC", "CSMDC"):
        assert g2[c] == pytest.approx(tuple(0.2 * g for g in g10[c]), rel=1e-12)


@pytest.mark.parametrize("name", ["AFNTSMDC", "CSMDC"])
def test_prediction_holds_in_cosimulation(name):
    traj = make_trajectory("circle")
    out = {}
    with Master() as m:
        for varrho in ((0.04, 0.04), (0.2, 0.2)):
            r = m.run(make_controller(name, varrho=varrho), traj, duration=12.0,
                      offset=(-0.10, -0.10, 0.0))
            assert r.ok
            tail = slice(-300, None)   # last 3 s
            tv = np.abs(np.diff(r.inputs["tau_R"][tail])).sum()
            err = max(np.abs(r.errors[k][tail]).max() for k in ("x_e", "y_e"))
            out[varrho[0]] = (tv, err)
    (tv_paper, err_paper), (tv_wide, err_wide) = out[0.04], out[0.2]
    assert tv_paper > 100.0            # N.m over 3 s: sample-to-sample chattering
    assert tv_wide < 0.1               # smooth
    assert err_wide < 2e-3 < err_paper  # the chattering leaves a steady error of a few mm
