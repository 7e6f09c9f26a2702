"""Metrics against hand-computed values on synthetic signals."""

import math

import numpy as np
import pytest

from nwmr_cosim.laws.metrics import (DEFAULT_BANDS, component_metrics, effort_metrics, max_abs, rms,
                                settling_block, settling_time, total_variation, tracking_errors,
                                tracking_metrics, window_mask, wrap_angle)

h = 0.01


def test_rms_of_a_sine_over_whole_periods():
    t = h * np.arange(400)                 # 4 periods of a 1 Hz sine, end excluded
    A = 0.03
    assert rms(A * np.sin(2 * np.pi * t)) == pytest.approx(A / math.sqrt(2), rel=1e-12)
    assert max_abs(A * np.sin(2 * np.pi * t)) == pytest.approx(A, rel=1e-12)   # sample at t = 0.25
    assert rms(np.full(10, -2.0)) == 2.0


def test_window_selects_both_ends_inclusive():
    t = h * np.arange(2001)
    m = window_mask(t, (11.0, 18.0))
    assert m.sum() == 701 and t[m][0] == pytest.approx(11.0) and t[m][-1] == pytest.approx(18.0)
    e = np.where(t < 11.0, 5.0, 1.0)
    c = component_metrics(t, e, (11.0, 18.0), band=2.0)
    assert c == {"rms": 1.0, "max": 1.0, "settling_time": 0.0}


def test_settling_time_of_a_step():
    t = h * np.arange(1001)                # 0..10 s
    e = np.where(t < 2.0, 1.0, 0.0)        # leaves the band for the last time at t = 1.99
    assert settling_time(t, e, band=0.1) == pytest.approx(2.0, abs=1e-12)
    # measured from a reference time
    assert settling_time(t, e, band=0.1, t_ref=1.5) == pytest.approx(0.5, abs=1e-12)
    # a reference after the step: already settled
    assert settling_time(t, e, band=0.1, t_ref=3.0) == 0.0
    # never back in band: not settled
    assert settling_time(t, np.ones_like(t), band=0.1) is None
    # back in band only transiently
    e2 = e.copy()
    e2[t > 9.0] = 1.0
    assert settling_time(t, e2, band=0.1) is None
    assert settling_time(t, e2, band=0.1, window=(0.0, 8.0)) == pytest.approx(2.0)


def test_settling_time_of_an_exponential_and_a_negative_error():
    t = h * np.arange(1001)
    e = -0.10 * np.exp(-t)                 # |e| <= 0.005 from t = ln 20 = 2.9957 s
    st = settling_time(t, e, band=0.005)
    assert st == pytest.approx(3.00, abs=1e-12)   # the first sample at or after ln 20
    assert st - math.log(20) < h


def test_total_variation_and_effort():
    u = np.array([0.0, 1.0, -1.0, -1.0, 2.0])
    assert total_variation(u) == 1 + 2 + 0 + 3
    t = h * np.arange(5)
    eff = effort_metrics(t, u, -u)
    assert eff["tau_R"]["peak"] == 2.0 and eff["tau_L"]["total_variation"] == 6.0
    assert eff["tau_R"]["rms"] == pytest.approx(math.sqrt((0 + 1 + 1 + 1 + 4) / 5))


def test_wrap_angle_half_open_interval():
    w = wrap_angle([math.pi, -math.pi, 3 * math.pi, 0.5, -0.5 - 2 * math.pi])
    assert w[0] == math.pi and w[1] == math.pi and w[2] == pytest.approx(math.pi)
    assert w[3] == 0.5 and w[4] == pytest.approx(-0.5)


def test_tracking_errors_in_the_robot_frame():
    # robot at the origin heading +y; reference 1 m ahead of it and 0.2 m to its left
    xe, ye, pe = tracking_errors(np.array([0.0]), np.array([0.0]), np.array([math.pi / 2]),
                                 np.array([-0.2]), np.array([1.0]), np.array([math.pi / 2 + 0.1]))
    assert xe[0] == pytest.approx(1.0) and ye[0] == pytest.approx(0.2) and pe[0] == pytest.approx(0.1)


def test_tracking_metrics_block_and_settling_block():
    t = h * np.arange(101)
    errs = {"x_e": np.zeros(101), "y_e": 0.1 * np.exp(-t), "phi_e": np.zeros(101)}
    m = tracking_metrics(t, errs)
    assert set(m) == {"x_e", "y_e", "phi_e"}
    assert m["x_e"] == {"rms": 0.0, "max": 0.0, "settling_time": 0.0}
    assert m["y_e"]["max"] == pytest.approx(0.1)
    assert m["y_e"]["settling_time"] is None        # 0.1 e^-1 > 5 mm at t = 1 s
    b = settling_block(reference_times={"disturbance": 12.0})
    assert b["band"] == DEFAULT_BANDS and "definition" in b and b["reference_time"]["disturbance"] == 12.0
    with pytest.raises(ValueError):
        settling_time(t, errs["x_e"], band=0.0)
