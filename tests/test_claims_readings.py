"""Issue 22: the paper's reading of its Table 4 (RMS over the whole run, MAX and settling over
11-18 s) against a hand computation from the run's CSVs, a tie within the resolution is no
win, the band dimension of the claims map against `run` with the band in the scenario, and the
dominance counts of the paper's own tables against a direct count."""

import csv
import json
import math

import numpy as np
import pytest

from nwmr_cosim.cli import main

CTRLS = ("CKC", "RSMKC", "CSMDC", "AFNTSMDC")
EXPS = ("offset", "load", "disturbance")


def _csv_errors(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    return t, {k: np.array([float(r[k]) for r in rows]) for k in ("x_e", "y_e", "phi_e")}


@pytest.mark.slow
def test_whole_run_reading_at_the_paper_point_equals_a_hand_computation(tmp_path):
    paper_dir, claims_dir = tmp_path / "paper", tmp_path / "claims"
    assert main(["paper", "--no-plots", "-o", str(paper_dir)]) == 0
    m = json.loads((paper_dir / "metrics.json").read_text())
    dist = m["experiments"]["disturbance"]
    assert dist["metric_windows"] == {"rms": [0.0, 20.0], "max": [11.0, 18.0],
                                      "settling_time": [11.0, 18.0]}
    hand = {e: {} for e in EXPS}
    for e in EXPS:
        for c in CTRLS:
            t, err = _csv_errors(paper_dir / f"{e}_{c}.csv")
            assert t[0] == 0.0 and abs(t[-1] - 20.0) < 1e-9
            inside = (t >= 11.0 - 1e-9) & (t <= 18.0 + 1e-9)
            hand[e][c] = {k: math.sqrt(float(np.mean(v ** 2))) for k, v in err.items()}
            got = m["experiments"][e]["controllers"][c]
            for k, v in err.items():
                # the paper's reading: RMS over every sample of the 20 s run in all three
                assert got[k]["rms"] == pytest.approx(hand[e][c][k], rel=1e-12, abs=0)
                if e == "disturbance":
                    win = dist["window_reading"]["controllers"][c][k]
                    assert win["rms"] == pytest.approx(math.sqrt(float(np.mean(v[inside] ** 2))),
                                                       rel=1e-12, abs=0)
                    assert win["max"] == got[k]["max"] == pytest.approx(float(np.max(np.abs(v[inside]))),
                                                                        rel=1e-12, abs=0)
                    assert win["settling_time"] == got[k]["settling_time"]
    # claim 1 at the paper's point in the claims map: the margin from the CSVs by hand
    assert main(["claims", "-o", str(claims_dir), "--periods", "0.01", "--varrho", "0.04",
                 "--sensing", "exact", "--workers", "0", "--bands", "1"]) == 0
    doc = json.loads((claims_dir / "claims.json").read_text())
    [pt] = doc["points"]
    c1 = pt["claims"][0]
    want = min(min(hand[e][c]["x_e"] for c in CTRLS if c != "AFNTSMDC") - hand[e]["AFNTSMDC"]["x_e"]
               for e in EXPS)
    assert c1["margin"] == pytest.approx(want, rel=1e-9, abs=0)
    res = 2 * math.pi * 0.042 / 2048                      # one encoder count at the wheel, m
    assert c1["resolution"] == pytest.approx(res, rel=1e-12)
    assert c1["holds"] is (want >= res) and c1["verdict"] == ("holds" if want >= res else
                                                             "tie" if abs(want) < res else "does not hold")
    [win] = [v for v in pt["variants"] if v["reading"] == "window" and v["band_factor"] == 1.0]
    wd = {c: dist["window_reading"]["controllers"][c]["x_e"]["rms"] for c in CTRLS}
    want_w = min([min(hand[e][c]["x_e"] for c in CTRLS if c != "AFNTSMDC") - hand[e]["AFNTSMDC"]["x_e"]
                  for e in ("offset", "load")]
                 + [min(wd[c] for c in CTRLS if c != "AFNTSMDC") - wd["AFNTSMDC"]])
    assert win["claims"][0]["margin"] == pytest.approx(want_w, rel=1e-9, abs=0)
    text = (claims_dir / "claims.md").read_text()
    assert "Where the verdict changes with the band" in text and "wins / ties / loses" in text


def _blk(v, st):
    return {k: {"rms": v, "max": v, "settling_time": st} for k in ("x_e", "y_e", "phi_e")}


def test_a_tie_within_the_resolution_does_not_count_as_a_win():
    from nwmr_cosim.laws.metrics import compare, resolution
    from nwmr_cosim.laws.paper_claims import dominance, evaluate_claims, load_paper_tables
    paper = load_paper_tables()
    res = resolution(0.01)
    r = res["m"]
    for lead, verdict in ((0.5 * r, "tie"), (1.5 * r, "holds")):
        metrics = {"experiments": {e: {"controllers": {
            "CKC": _blk(0.02, 3.0), "RSMKC": _blk(0.03, 4.0), "CSMDC": _blk(0.03, 4.0),
            "AFNTSMDC": _blk(0.02 - lead, 1.0)}} for e in EXPS}}
        [c1] = [c for c in evaluate_claims(metrics, paper) if "all three" in c["claim"]]
        assert c1["sim_verdict"] == verdict and c1["sim_holds"] is (verdict == "holds")
        assert c1["sim_margin"] == pytest.approx(lead) and c1["sim_margin"] > 0   # signed, SI
        assert c1["resolution"] == r
        dom = dominance(metrics["experiments"]["offset"]["controllers"], res)
        assert dom["metrics"]["x_e_rms"]["who"] == ("ties" if verdict == "tie" else "wins")
        assert dom["ties" if verdict == "tie" else "wins"] >= 1
    # a settling time one sample shorter is resolved, though 2.67 - 2.66 is not exactly 0.01
    assert 2.67 - 2.66 < 0.01 and compare(2.66, 2.67, 0.01) == -1 and compare(2.66, 2.665, 0.01) == 0
    assert compare(None, None, 0.01) == 0 and compare(1.0, None, 0.01) == -1


def test_the_paper_dominance_counts_equal_a_direct_count_of_its_tables():
    from nwmr_cosim.laws.metrics import resolution
    from nwmr_cosim.laws.paper_claims import load_paper_tables, paper_dominance
    paper = load_paper_tables()
    res = resolution(0.01)
    for e in EXPS:
        tab = paper["experiments"][e]
        wins = ties = 0
        for comp in ("x_e", "y_e", "phi_e"):
            for i, unit in enumerate(("m" if comp != "phi_e" else "rad",) * 2 + ("s",)):
                scale = 0.01 if (unit == "m") else 1.0
                a = tab["AFNTSMDC"][comp][i] * scale
                best = min(tab[c][comp][i] * scale for c in CTRLS if c != "AFNTSMDC")
                wins += best - a >= res[unit] * (1 - 1e-9)
                ties += abs(best - a) < res[unit] * (1 - 1e-9)
        d = paper_dominance(paper, e)
        assert (d["wins"], d["ties"], d["loses"]) == (wins, ties, 9 - wins - ties)


@pytest.mark.slow
def test_the_band_dimension_gives_the_verdicts_of_run_with_the_band_in_the_scenario(tmp_path):
    from nwmr_cosim.claims.grid import ClaimsGrid, grid_scenario
    from nwmr_cosim.claims.map import run_claims
    from nwmr_cosim.laws import paper_claims as report
    from nwmr_cosim.scenario.files import save_scenario
    grid = ClaimsGrid(periods=(0.01,), varrho=(0.04,), sensing=("exact",), bands=(0.5, 2.0)).validate()
    outcome = run_claims(grid, tmp_path / "claims", workers=0, progress=False, figures=False)
    [pt] = outcome.document["points"]
    paper = report.load_paper_tables()
    for f in (0.5, 2.0):
        run_metrics = {"experiments": {}}
        for e in EXPS:
            sc = grid_scenario(e, list(CTRLS), 0.01, 0.04, "exact", grid)
            sc.settling_band = {k: f * v for k, v in sc.bands().items()}
            out = tmp_path / f"run_{e}_{f:g}"
            assert main(["run", str(save_scenario(sc, tmp_path / f"{e}_{f:g}.toml")), "--no-plots",
                         "-o", str(out)]) == 0
            run_metrics["experiments"][e] = json.loads((out / "metrics.json").read_text())["experiments"][e]
        for reading in ("paper", "window"):
            expect = report.evaluate_claims(run_metrics, paper, reading=reading)
            [got] = [v for v in pt["variants"] if (v["reading"], v["band_factor"]) == (reading, f)]
            assert [c["verdict"] for c in got["claims"]] == [c["sim_verdict"] for c in expect]
            assert [c["margin"] for c in got["claims"]] == [
                c["sim_margin"] if math.isfinite(c["sim_margin"]) else None for c in expect]
    # the band changes a verdict at the paper's point (claim 2: AFNTSMDC settles with x2 only)
    by = {(v["reading"], v["band_factor"]): [c["verdict"] for c in v["claims"]] for v in pt["variants"]}
    assert by[("paper", 0.5)] != by[("paper", 2.0)]


def test_bad_band_factors_are_one_line(tmp_path, capsys):
    for bad in ("0", "-1", "200"):
        assert main(["claims", "-o", str(tmp_path / "c"), "--bands", bad, "--workers", "0"]) == 2
        err = capsys.readouterr().err
        assert "--bands" in err and "(0, 100]" in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "c" / "runs.jsonl").exists()
