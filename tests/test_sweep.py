"""`nwmr-cosim sweep`: config validation, failing samples recorded, identical results with 1
and 2 dask workers and after an interrupted-then-resumed run, the FMU loaded once per worker,
and the summary."""

import csv
import json
import math
from pathlib import Path

import pytest

from nwmr_cosim.cli import main
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.montecarlo.sweep import (METRICS, config_from_dict, load_config, read_results, run_sweep,
                              sample_scenario)
from sweep_configs import sweep_toml, without_wall_time as _key

ROOT = Path(__file__).resolve().parents[1]
N = 6

CONFIG = sweep_toml(samples=6, seed=99, duration=1.5, extra="""
[[distributions]]
key = "initial_offset.x"
dist = "normal"
mean = -10.0
std = 3.0
unit = "cm"

# I0 = 1e-6 kg.m2 makes the plant blow up in the first step (the FMU reports a non-finite state)
[[distributions]]
key = "plant.I0"
dist = "choice"
values = [0.56, 1e-6]
weights = [2.0, 1.0]
unit = "kg.m2"

# mostly positive, sometimes a negative friction: an invalid sample, recorded as such
[[distributions]]
key = "plant.c_v"
dist = "normal"
mean = 0.02
std = 0.02
unit = "N.m.s/rad"
""")


@pytest.fixture(scope="module")
def config_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "sweep.toml"
    p.write_text(CONFIG)
    return p


@pytest.fixture(scope="module")
def cfg(config_path):
    return load_config(config_path)


@pytest.fixture(scope="module")
def reference(cfg, tmp_path_factory):
    """The whole sweep, sequential, in this process."""
    out = tmp_path_factory.mktemp("seq")
    outcome = run_sweep(cfg, out, scheduler="sequential", progress=False)
    rows, _ = read_results(out / "results.csv")
    return out, outcome, rows


def test_sequential_sweep_records_every_row_and_failures(cfg, reference):
    out, outcome, rows = reference
    assert [(r["sample"], r["controller"]) for r in rows] == \
        [(i, c) for i in range(N) for c in ("CKC", "AFNTSMDC")]
    # this seed draws both failure kinds (a test of the test: the config must exercise them)
    bad_m0 = [r for r in rows if r["plant.I0"] == 1e-6 and r["plant.c_v"] >= 0]
    neg_cv = [r for r in rows if r["plant.c_v"] < 0]
    assert bad_m0 and neg_cv and any(r["status"] == "ok" for r in rows)
    for r in bad_m0:
        assert r["status"] == "failed"
        assert "non-finite" in r["reason"] and r["fail_time"] is not None
        assert all(r[m] is None for m in METRICS)
    for r in neg_cv:
        assert r["status"] == "failed"
        assert r["reason"].startswith("invalid sample") and "plant.c_v" in r["reason"]
    for r in rows:
        if r["status"] == "ok":
            assert r["reason"] == ""
            assert all(isinstance(r[m], float) and math.isfinite(r[m])
                       for m in METRICS if not m.endswith("settling_time"))
    # the drawn values are those of the sample's own scenario
    for r in rows:
        if r["plant.c_v"] >= 0:
            sc = sample_scenario(cfg, r["sample"])
            assert sc.plant["dm"] == r["plant.dm"] and sc.initial_offset[0] == r["initial_offset.x"]
    # summary: failure rate per controller, statistics over ok runs
    s = json.loads((out / "summary.json").read_text())
    for c in ("CKC", "AFNTSMDC"):
        rc = [r for r in rows if r["controller"] == c]
        nf = sum(r["status"] != "ok" for r in rc)
        b = s["per_controller"][c]
        assert (b["runs"], b["failed"]) == (len(rc), nf)
        assert b["failure_rate"] == pytest.approx(nf / len(rc))
        ok = sorted(r["y_e_rms"] for r in rc if r["status"] == "ok")
        assert b["metrics"]["y_e_rms"]["worst"] == ok[-1]
        assert b["metrics"]["y_e_rms"]["n"] == len(ok)
    assert s["explained_by"]["x_e_max"]["CKC"]["parameter"] in cfg.keys
    for f in ("summary.md", "metric_distributions.png", "metric_vs_parameter.png"):
        assert (out / f).stat().st_size > 0
    assert "| CKC |" in (out / "summary.md").read_text()


def test_interrupted_then_resumed_is_identical(cfg, reference, tmp_path):
    _, _, ref = reference
    # interrupted after 2 samples ...
    first = run_sweep(cfg, tmp_path, scheduler="sequential", progress=False, figures=False, stop_after=2)
    assert first.runs_this_call == 4
    p = tmp_path / "results.csv"
    lines = p.read_text().splitlines(keepends=True)
    assert len(lines) == 1 + 4
    # ... and the last write cut off mid-line, and sample 1 only half done
    p.write_text("".join(lines[:-1]) + lines[-1][:25])
    with pytest.raises(UserError, match=r"resume=True"):
        run_sweep(cfg, tmp_path, scheduler="sequential", progress=False, figures=False)
    second = run_sweep(cfg, tmp_path, scheduler="sequential", progress=False, figures=False, resume=True)
    assert second.runs_this_call == 2 * N - 3            # only the missing (sample, controller)s
    rows, ignored = read_results(p)
    assert ignored == 0
    assert _key(rows) == _key(ref[:len(rows)]) and len(rows) == len(ref)
    # a third resume has nothing to do
    third = run_sweep(cfg, tmp_path, scheduler="sequential", progress=False, figures=False, resume=True)
    assert third.runs_this_call == 0
    assert _key(read_results(p)[0]) == _key(ref)


def test_resume_refuses_another_config(cfg, reference, tmp_path, config_path):
    run_sweep(cfg, tmp_path, scheduler="sequential", progress=False, figures=False, stop_after=1)
    other = load_config(config_path)
    other.seed += 1
    with pytest.raises(UserError, match="different sweep config.*seed"):
        run_sweep(other, tmp_path, scheduler="sequential", progress=False, figures=False, resume=True)


@pytest.mark.slow
def test_one_and_two_dask_workers_give_the_same_results(cfg, reference, tmp_path):
    _, _, ref = reference
    for k in (1, 2):
        out = tmp_path / f"w{k}"
        outcome = run_sweep(cfg, out, workers=k, progress=False, figures=False)
        rows, _ = read_results(out / "results.csv")
        assert _key(rows) == _key(ref), f"{k} workers"
        # the FMU is loaded once per worker process, never once per sample
        w = outcome.workers
        assert 1 <= len(w) <= k
        assert sum(v["samples"] for v in w.values()) == N
        assert all(v["fmu_loads"] == 1 for v in w.values()), w
        s = json.loads((out / "summary.json").read_text())
        assert s["run"]["executor"].startswith("dask LocalCluster")


def test_cli_sweep(config_path, reference, tmp_path, monkeypatch):
    import nwmr_cosim.montecarlo.summary as sweep_summary
    monkeypatch.setattr(sweep_summary, "_figures", lambda *a: [])     # figures: checked once above
    _, _, ref = reference
    out = tmp_path / "cli"
    assert main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--samples", "3"]) == 0
    rows, _ = read_results(out / "results.csv")
    assert _key(rows) == _key(ref[:6])
    # an existing sweep is not overwritten; --resume with more samples continues it
    assert main(["sweep", str(config_path), "-o", str(out), "--workers", "0"]) == 2
    assert main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--resume"]) == 0
    assert _key(read_results(out / "results.csv")[0]) == _key(ref)
    assert main(["sweep", str(config_path), "-o", str(out), "--samples", "0"]) == 2


def _doc(**over):
    d = {"base": "offset", "samples": 2, "seed": 1,
         "distributions": [{"key": "plant.dm", "dist": "uniform", "low": 0.0, "high": 1.0, "unit": "kg"}]}
    d.update(over)
    return d


@pytest.mark.parametrize("doc,needle", [
    (_doc(samplez=3), "samplez"),
    (_doc(seed=-1), "seed = -1"),
    (_doc(seed=None) | {"seed": "x"}, "seed = 'x'"),
    (_doc(samples=0), "samples = 0"),
    ({k: v for k, v in _doc().items() if k != "base"}, "base is missing"),
    (_doc(base="nosuch"), "nosuch"),
    (_doc(controllers=["CKC", "PID"]), "'PID'"),
    (_doc(scenario={"duration": -1.0}), "duration"),
    (_doc(distributions=[{"key": "plant.foo", "dist": "uniform", "low": 0, "high": 1, "unit": "kg"}]), "plant.foo"),
    (_doc(distributions=[{"key": "initial_offset.z", "dist": "uniform", "low": 0, "high": 1, "unit": "m"}]), "initial_offset.z"),
    (_doc(distributions=[{"key": "disturbances[0].amplitude", "dist": "uniform", "low": 0, "high": 1, "unit": "N"}]), "disturbances[0]"),
    (_doc(distributions=[{"key": "plant.dm", "dist": "uniform", "low": 0, "high": 1, "unit": "kg"},
                         {"key": "plant.dI", "dist": "normal", "mean": 0, "std": -1, "unit": "kg.m2"}]),
     "distributions[1].std"),
    (_doc(distributions=[{"key": "plant.dm", "dist": "uniform", "low": 0, "high": 1, "unit": "cm"}]), "unit = 'cm'"),
    (_doc(distributions=[{"dist": "uniform", "low": 0, "high": 1, "unit": "kg"}]), "distributions[0].key"),
    (_doc(distributions=[{"key": "name", "dist": "choice", "values": ["a"], "unit": "1"}]), "name"),
    (_doc(summary={"metrics": ["x_e_mean"]}), "x_e_mean"),
])
def test_malformed_config_names_the_key(doc, needle):
    with pytest.raises(UserError) as e:
        config_from_dict(doc)
    assert needle in str(e.value), str(e.value)


def test_toml_syntax_error_names_file_and_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('base = "offset"\nsamples = 3\nseed = = 4\n')
    with pytest.raises(UserError) as e:
        load_config(p)
    assert "bad.toml" in str(e.value) and "line 3" in str(e.value)
    assert main(["sweep", str(p), "-o", str(tmp_path / "o")]) == 2


def test_example_config_loads():
    cfg = load_config(ROOT / "examples" / "sweep.toml", samples=5)
    assert cfg.samples == 5 and cfg.controllers == ["CKC", "RSMKC", "CSMDC", "AFNTSMDC"]
    keys = set(cfg.keys)
    assert {"plant.dm", "plant.dI", "plant.c_v", "plant.c_c", "disturbances[0].amplitude",
            "initial_offset.x", "initial_offset.y", "initial_offset.phi"} <= keys
    sc = sample_scenario(cfg, 0)
    assert sc.duration == 20.0 and sc.window == (0.0, 20.0)


# -- damaged results.csv (issue 21, item 5) -----------------------------------------------------
def _edit_cell(text, line, col, value):
    """results.csv text with the cell (line, column name) replaced (line 1 is the header)."""
    lines = text.splitlines(keepends=True)
    head = next(csv.reader([lines[0]]))
    row = next(csv.reader([lines[line - 1]]))
    row[head.index(col)] = value
    lines[line - 1] = ",".join(row) + "\n"
    return "".join(lines)


def _extra_row(text, col, value):
    """results.csv text with a copy of its first row appended, its cell col set to value."""
    lines = text.splitlines(keepends=True)
    return _edit_cell("".join(lines + [lines[1]]), len(lines) + 1, col, value)


@pytest.mark.parametrize("damage,line,needle", [
    (lambda t: _edit_cell(t, 3, "sample", "abc"), 3, "sample = 'abc'"),
    (lambda t: _edit_cell(t, 3, "sample", "nan"), 3, "sample = 'nan'"),
    (lambda t: _edit_cell(t, 3, "sample", "inf"), 3, "sample = 'inf'"),
    (lambda t: _extra_row(t, "sample", "-3"), 2 * N + 2, "sample = '-3'"),
    (lambda t: _extra_row(t, "sample", "1.7"), 2 * N + 2, "sample = '1.7'"),
    (lambda t: _extra_row(t, "controller", "PID"), 2 * N + 2, "controller = 'PID'"),
    (lambda t: _edit_cell(t, 2, "status", ""), 2, "status = ''"),
    (lambda t: _edit_cell(t, 2, "status", "done"), 2, "status = 'done'"),
    (lambda t: _edit_cell(t, 2, "y_e_rms", "abc"), 2, "y_e_rms = 'abc'"),
    (lambda t: _edit_cell(t, 2, "y_e_rms", "nan"), 2, "y_e_rms = 'nan'"),
    (lambda t: _edit_cell(t, 2, "x_e_max", "-0.5"), 2, "x_e_max = '-0.5'"),
    (lambda t: _edit_cell(t, 2, "wall_time", "inf"), 2, "wall_time = 'inf'"),
    (lambda t: _edit_cell(t, 2, "plant.dm", "99.0"), 2, "plant.dm = '99.0'"),       # U[0, 4) kg
    (lambda t: _edit_cell(t, 2, "initial_offset.x", "inf"), 2, "initial_offset.x = 'inf'"),
    (lambda t: _edit_cell(t, 2, "plant.I0", "0.3"), 2, "plant.I0 = '0.3'"),         # a choice
])
def test_a_damaged_row_is_refused_naming_file_and_line(cfg, reference, tmp_path, damage, line,
                                                       needle):
    """Before: ValueError / OverflowError tracebacks, or the row kept and counted (a sample -3
    made the summary show 7 runs of 6)."""
    src, _, _ = reference
    out = tmp_path / "s"
    out.mkdir()
    (out / "sweep_config.json").write_bytes((src / "sweep_config.json").read_bytes())
    text = damage((src / "results.csv").read_text())
    (out / "results.csv").write_text(text + "0,CKC,o")     # and a truncated last line
    with pytest.raises(UserError) as e:
        run_sweep(cfg, out, scheduler="sequential", progress=False, figures=False, resume=True)
    msg = str(e.value)
    assert f"results.csv' line {line}: {needle}" in msg and "damaged" in msg, msg
    # nothing changed: neither the damaged row nor the truncated line is touched
    assert (out / "results.csv").read_text() == text + "0,CKC,o"
    assert not (out / "summary.json").exists()


def test_a_damaged_row_is_one_line_exit_2(config_path, reference, tmp_path, capsys):
    src, _, _ = reference
    out = tmp_path / "s"
    out.mkdir()
    (out / "sweep_config.json").write_bytes((src / "sweep_config.json").read_bytes())
    (out / "results.csv").write_text(_extra_row((src / "results.csv").read_text(), "sample", "-3"))
    rc = main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--resume"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("nwmr-cosim: error:") and err.count("\n") == 1, err
    assert "line 14: sample = '-3' is not a sample index" in err
