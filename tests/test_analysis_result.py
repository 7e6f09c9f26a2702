"""nc.analyze() returns an AnalysisResult (issue 27, items 5 and 6): its numbers are
analysis.json's, its systems are python-control's (their margins recomputed from the systems
agree), and its Bode figure draws every curve, told apart, with crossover and margins marked
at the values analysis.json holds."""

import json
import math

import matplotlib
import numpy as np
import pytest

import nwmr_cosim as nc

matplotlib.use("Agg")

pytestmark = pytest.mark.slow       # one reduced analysis: ~12 s


@pytest.fixture(scope="module")
def result():
    return nc.analyze(sweep_factors=[0.5, 2.0], sweep_refine=1, validate=False)


def test_to_dict_is_analysis_json(result):
    d = result.to_dict()
    assert isinstance(result, nc.AnalysisResult)
    assert d["schema"] == 1 and set(d) >= {"settings", "plant", "inner_loop", "cascade", "sweep"}
    assert json.loads(json.dumps(d, allow_nan=False)) == d       # finite numbers and null only
    d["schema"] = 99                                               # a copy: the result is unchanged
    assert result.to_dict()["schema"] == 1
    assert len(repr(result)) < 200 and "PM v 67.0 deg" in repr(result)


def test_systems_and_their_margins_agree(result):
    for case in ("nominal", "payload"):
        for model in ("continuous", "sampled", "sampled_delay", "sampled_lag"):
            for ch in ("v", "omega"):
                L = result.loop(ch, case, "circle", model)
                again = nc.loop_margins(L)                 # recomputed from the system
                m = result.margins(ch, case, "circle", model)
                for key in ("pm_deg", "w_gc", "gm", "delay_margin_s"):
                    assert (again[key] is None and m[key] is None) or again[key] == pytest.approx(m[key])
    Tv = result.loop("v", closed=True)
    assert Tv.dt == 0.01 and result.loop(None).ninputs == 2


def test_the_front_door_loop_is_the_analysis_loop(result):
    w = np.logspace(-1, 2, 9)
    a = np.asarray(result.loop("omega", "payload", "circle", "sampled").frequency_response(w).complex).ravel()
    b = np.asarray(nc.inner_loop("omega", case="payload").frequency_response(w).complex).ravel()
    np.testing.assert_allclose(a, b, rtol=1e-6)     # ss vs tf evaluation


def test_to_pandas_has_a_row_per_loop_channel(result):
    df = result.to_pandas()
    assert len(df) == 2 * 2 * 4 * 2
    row = df[(df.case == "payload") & (df.trim == "circle") & (df.model == "sampled_delay")
             & (df.channel == "omega")].iloc[0]
    m = result.margins("omega", "payload", "circle", "sampled_delay")
    assert row.pm_deg == m["pm_deg"] and row.bandwidth == m["bandwidth"]
    assert row.settling_time_s == m["step"]["SettlingTime"]


def test_bode_draws_every_curve_apart_and_marks_the_margins(result):
    import control as ct
    cp = result.plot("bode", channel="v")
    assert isinstance(cp, ct.ControlPlot)
    ax_mag, ax_ph = cp.axes[0, 0], cp.axes[1, 0]
    curves = cp.lines[1, 0]
    assert len(curves) == 6                                     # 2 plants x 3 models
    styles = {(line.get_color(), line.get_linestyle(), line.get_linewidth()) for line in curves}
    assert len(styles) == 6                                     # none hidden under another
    labels = [t.get_text() for t in cp.legend.get_texts()]
    assert len(labels) == 6 and all("PM" in t and "GM" in t for t in labels)
    # per curve: a PM bar at w_gc from the phase down to -180 deg, of the json's length
    bars = [line for line in ax_ph.get_lines() if len(line.get_xdata()) == 2
            and line.get_xdata()[0] == line.get_xdata()[1]]
    for case in ("nominal", "payload"):
        for model in ("continuous", "sampled", "sampled_delay"):
            m = result.margins("v", case, "circle", model)
            hit = [b for b in bars if b.get_xdata()[0] == m["w_gc"]]
            assert hit, (case, model)
            y0, y1 = hit[0].get_ydata()
            assert y0 - y1 == pytest.approx(m["pm_deg"]) and math.remainder(y1 + 180, 360) == pytest.approx(0, abs=1e-6)
            if m["gm"] is not None:                              # a GM bar on |L| at w_pc
                assert any(len(b.get_xdata()) == 2 and b.get_xdata()[0] == m["w_pc"]
                           and min(b.get_ydata()) == pytest.approx(1 / m["gm"]) for b in ax_mag.get_lines())


def test_every_kind_plots_and_a_bad_kind_is_refused(result):
    for kind in ("nyquist", "singular_values", "step", "sweep"):
        assert result.plot(kind).figure is not None
    assert len(result.plot("nyquist", zoom=True).lines) == 4
    with pytest.raises(nc.UserError, match="kind = 'pie' is unknown; allowed: bode, nyquist"):
        result.plot("pie")
    with pytest.raises(nc.UserError, match="needs the co-simulation checks"):
        result.plot("cascade_decay")
    with pytest.raises(nc.UserError, match="case = 'heavy' is unknown"):
        result.margins("v", case="heavy")
