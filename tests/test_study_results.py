"""nc.sweep and nc.claims_map return result objects (issue 27, item 5), not tuples: their
to_pandas() holds the rows the files hold (results.csv, claims.json) and plot() returns a
control.ControlPlot."""

import dataclasses
import json

import control as ct
import matplotlib
import numpy as np
import pytest

import nwmr_cosim as nc
from nwmr_cosim.claims.grid import ClaimsGrid
from nwmr_cosim.claims.map import ClaimsOutcome, run_claims
from nwmr_cosim.montecarlo.execute import SweepOutcome
from nwmr_cosim.montecarlo.result_store import read_results
from sweep_configs import sweep_toml

matplotlib.use("Agg")

CONFIG = sweep_toml(samples=3, seed=7, duration=0.5)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    (d / "sweep.toml").write_text(CONFIG)
    return nc.sweep(d / "sweep.toml", d / "out", workers=0)


@pytest.mark.slow
def test_sweep_returns_one_object_whose_rows_are_results_csv(swept):
    assert isinstance(swept, SweepOutcome) and not isinstance(swept, tuple)
    assert swept.config.controllers == ["CKC", "AFNTSMDC"] and "6 runs recorded" in repr(swept)
    df = swept.to_pandas()
    rows, _ = read_results(swept.outdir / "results.csv")
    assert len(df) == len(rows) == 6
    assert list(df.columns) == list(rows[0])
    assert sorted(zip(df["sample"], df["controller"])) == sorted((r["sample"], r["controller"]) for r in rows)
    for col in ("plant.dm", "y_e_rms", "x_e_max"):
        np.testing.assert_allclose(sorted(df[col]), sorted(r[col] for r in rows))
    # an outcome that did not read the rows reads results.csv
    lazy = dataclasses.replace(swept, rows=None)
    assert lazy.to_pandas().equals(df)


@pytest.mark.slow
def test_sweep_plots(swept):
    cp = swept.plot()
    assert isinstance(cp, ct.ControlPlot) and cp.axes.size >= 6
    assert isinstance(swept.plot("parameters"), ct.ControlPlot)
    with pytest.raises(nc.UserError, match="kind = 'pie' is unknown; allowed: distributions, parameters"):
        swept.plot("pie")


@pytest.fixture(scope="module")
def claimed(tmp_path_factory):
    grid = ClaimsGrid(periods=(0.01,), varrho=(0.1, 0.4), sensing=("exact",)).validate()
    return run_claims(grid, tmp_path_factory.mktemp("claims"), workers=0, progress=False, figures=False)


@pytest.mark.slow
def test_claims_outcome_rows_are_claims_json(claimed):
    assert isinstance(claimed, ClaimsOutcome) and "2 grid points, 4 claims" in repr(claimed)
    df = claimed.to_pandas()
    assert len(df) == 2 * 4
    doc = json.loads((claimed.outdir / "claims.json").read_text())
    for pt in doc["points"]:
        for cl in pt["claims"]:
            row = df[(df.varrho == pt["varrho"]) & (df.claim_id == cl["id"])].iloc[0]
            assert row.period_s == pt["period"] and row.sensing == pt["sensing"]
            assert row.holds == cl["holds"] or (row.holds is None and cl["holds"] is None)


@pytest.mark.slow
def test_claims_outcome_plots_a_heat_map(claimed):
    cp = claimed.plot(2)
    assert isinstance(cp, ct.ControlPlot)
    assert cp.figure.get_suptitle().startswith("Claim 2:")
    with pytest.raises(nc.UserError, match=r"claim = 9 is unknown; allowed: 1, 2, 3, 4"):
        claimed.plot(9)
