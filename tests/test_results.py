"""The result objects at the front door (issue 27, item 5): nc.run's Results and RunResult
(named signals, a short repr, to_pandas, plot), checked against the recorded arrays
themselves; the analysis, sweep and claims result objects are in their own tests."""

import pickle
import sys

import matplotlib
import numpy as np
import pytest

import nwmr_cosim as nc

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def res():
    return nc.run("offset", controllers=["CKC", "AFNTSMDC"], duration=0.3)


def test_run_result_is_public_and_short(res):
    run = res["AFNTSMDC"]
    assert isinstance(run, nc.RunResult)
    text = repr(run)
    assert len(text) < 120 and "'AFNTSMDC'" in text and "ok" in text and "31 samples" in text
    assert len(repr(res)) < 120 and "CKC ok" in repr(res)


def test_failed_run_repr_says_when_and_why():
    t = np.array([0.0, 0.01])
    run = nc.RunResult("X", "failed", t, {"x": t}, {}, {}, {}, fail_time=0.01, fail_reason="diverged")
    assert "failed at t = 0.01 s: diverged" in repr(run)


def test_signals_by_name_are_the_recorded_arrays(res):
    run = res["AFNTSMDC"]
    assert run.time is run.t
    assert run["x_e"] is run.errors["x_e"] and run.x_e is run.errors["x_e"]
    assert run["tau_R"] is run.inputs["tau_R"] and run.phi is run.outputs["phi"]
    assert run["diag_s1"] is run.diagnostics["s1"]
    names = run.signal_names
    assert len(names) == len(set(names))
    # every column of the run's CSV is a signal (the CSV adds the wrapped angles only)
    head, _ = run.columns()
    assert set(head) - set(names) == {"t", "phi_unwrapped", "phi_r_unwrapped"}


def test_an_unknown_signal_is_refused_in_one_line(res):
    run = res["CKC"]
    with pytest.raises(nc.UserError, match=r"signal 'nope' is not recorded.*x_e") as exc:
        run["nope"]
    assert "\n" not in str(exc.value)
    with pytest.raises(AttributeError, match="nope"):
        run.nope


def test_a_run_result_pickles(res):
    # sweep workers send them between processes
    back = pickle.loads(pickle.dumps(res["CKC"]))
    assert np.array_equal(back.x_e, res["CKC"].x_e) and back.controller == "CKC"


def test_run_to_pandas_is_wide_by_time(res):
    run = res["AFNTSMDC"]
    df = run.to_pandas()
    assert df.index.name == "t" and np.array_equal(df.index.to_numpy(), run.t)
    assert list(df.columns) == run.signal_names
    for name in ("x", "phi", "tau_L", "x_r", "phi_e", "diag_c_hat1"):
        assert np.array_equal(df[name].to_numpy(), run[name], equal_nan=True)


def test_results_to_pandas_stacks_the_runs(res):
    df = res.to_pandas()
    assert list(df.index.names) == ["controller", "t"]
    assert len(df) == sum(len(r.t) for r in res.runs.values())
    ckc = df.loc["CKC"]
    assert np.array_equal(ckc["y_e"].to_numpy(), res["CKC"].y_e)
    # AFNTSMDC's diagnostics are not CKC's: NaN in CKC's rows
    assert ckc["diag_c_hat1"].isna().all()


def test_to_pandas_without_pandas_says_what_to_install(res, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)      # import pandas -> ImportError
    with pytest.raises(ImportError, match=r"RunResult.to_pandas\(\) needs pandas.*pip install pandas") as exc:
        res["CKC"].to_pandas()
    assert "\n" not in str(exc.value)


def test_run_plot_draws_the_named_signals(res):
    import control as ct
    run = res["AFNTSMDC"]
    cp = run.plot(["x_e", "tau_R"])
    assert isinstance(cp, ct.ControlPlot) and cp.axes.shape == (2, 1)
    for row, name in enumerate(("x_e", "tau_R")):
        (line,) = cp.lines[row, 0]
        assert np.array_equal(line.get_xdata(), run.t)
        assert np.array_equal(line.get_ydata(), run[name])
    assert run.plot().axes.shape == (5, 1)          # default: the errors and the torques
    with pytest.raises(nc.UserError, match="signal 'zz'"):
        run.plot(["zz"])
    with pytest.raises(nc.UserError, match=r"signals = \[\] is empty"):
        run.plot([])


def test_results_plot_is_a_control_plot(res):
    import control as ct
    cp = res.plot()
    assert isinstance(cp, ct.ControlPlot) and cp.figure.get_size_inches().tolist() == [11.0, 8.5]
    assert cp.axes.shape == (1, len(cp.figure.axes))
    # every run is drawn: the x_e panel (cm) holds one line per controller with its data
    (ax_lines,) = [ls for ax, ls in zip(cp.axes.ravel(), cp.lines.ravel()) if "x_e" in ax.get_ylabel()]
    for name in ("CKC", "AFNTSMDC"):
        assert any(np.allclose(line.get_ydata(), 100 * res[name].x_e) for line in ax_lines)
    assert res.plot("inputs").figure is not cp.figure
    with pytest.raises(nc.UserError, match="kind = 'bode' is unknown"):
        res.plot("bode")
