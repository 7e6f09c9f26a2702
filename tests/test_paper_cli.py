"""`nwmr-cosim paper` and `nwmr-cosim run` end to end (short horizons), and every bad input
giving its one-line message and exit code 2."""

import json
import os
import time

import numpy as np
import pytest

from nwmr_cosim.cli import main

CTRLS = ("CKC", "RSMKC", "CSMDC", "AFNTSMDC")
EXPS = ("offset", "load", "disturbance")


@pytest.mark.slow
def test_paper_short_horizon_produces_every_file(tmp_path, capsys):
    out = tmp_path / "paper"
    rc = main(["paper", "--duration", "2", "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    files = set(os.listdir(out))
    expected = {"metrics.json", "metrics_extra.json", "report.md"}
    expected |= {f"{e}_{c}.csv" for e in EXPS for c in CTRLS}
    expected |= {"fig5_offset_tracking.png", "fig6_offset_inputs.png", "fig7_load_tracking.png",
                 "fig8_load_inputs.png", "fig9_disturbance_errors.png", "fig10_disturbance_inputs.png"}
    # the lock and the manifest of this run's own outputs (issue 12 item 8) are the only extras
    expected |= {".nwmr-cosim.lock", ".nwmr-outputs.json"}
    # and the live set itself: DIR's names are links into DIR/.nwmr-set (issue 28 item 8)
    expected |= {".nwmr-set"}
    expected |= {f"{e}_sliding.png" for e in EXPS}          # and the faster-period runs' data
    expected |= {f"{e}_{c}_T0.002_sliding.csv" for e in EXPS for c in ("CSMDC", "AFNTSMDC")}
    assert files == expected                      # nothing missing, no temporary files left
    inside = set(os.listdir(out / ".nwmr-set"))
    assert inside == expected - {".nwmr-cosim.lock", ".nwmr-set"}, inside ^ expected
    owned = json.loads((out / ".nwmr-outputs.json").read_text())["files"]
    assert set(owned) == expected - {".nwmr-cosim.lock", ".nwmr-outputs.json", ".nwmr-set"}
    m = json.loads((out / "metrics.json").read_text())
    assert m["schema"] == 1 and "definition" in m["settling"]
    assert set(m["experiments"]) == set(EXPS)
    for e in EXPS:
        exp = m["experiments"][e]
        assert len(exp["window"]) == 2 and set(exp["controllers"]) == set(CTRLS)
        for c in CTRLS:
            for comp in ("x_e", "y_e", "phi_e"):
                assert set(exp["controllers"][c][comp]) == {"rms", "max", "settling_time"}
    off = m["experiments"]["offset"]
    assert off["window"] == [0.0, 2.0]
    assert off["controllers"]["CKC"]["y_e"]["max"] == pytest.approx(0.10, abs=1e-6)  # initial offset
    # the 11-18 s window lies beyond a 2 s run: no numbers, never made-up ones
    assert m["experiments"]["disturbance"]["controllers"]["CKC"]["x_e"]["rms"] is None
    head = (out / "offset_AFNTSMDC.csv").read_text().splitlines()
    assert head[0].startswith("t,x,y,phi,phi_unwrapped") and len(head) == 202
    rep = (out / "report.md").read_text()
    # a 2 s run is not the paper's 20 s experiment: no paper values beside it, no verdicts
    for needle in ("Scenario offset", "Settling time", "claims", "Not the paper's set-up",
                   "not evaluated: offset, load, disturbance not run as in the paper"):
        assert needle in rep, needle
    assert "(3.298)" not in rep and "(3.298)" not in cap.out
    assert ": holds in the simulation" not in rep and "does not hold in the simulation" not in rep
    ext = json.loads((out / "metrics_extra.json").read_text())
    assert not any(x["paper_values_apply"] for x in ext["experiments"].values())
    assert "AFNTSMDC" in cap.out and "CANNOT BE EVALUATED" in cap.out   # tables on the terminal
    assert "[12/12]" in cap.err                                         # progress


@pytest.mark.slow
def test_paper_full_horizon_is_compared_with_the_paper(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["paper", "--no-plots", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    rep = (out / "report.md").read_text()
    for needle in ("Table 2 (offset)", "Table 3 (load)", "Table 4 (disturbance)", "(3.298)",
                   "Where the simulation disagrees with the paper"):
        assert needle in rep, needle
    assert "Not the paper's set-up" not in rep and "not evaluated" not in rep
    assert "(3.298)" in cap.out
    m = json.loads((out / "metrics.json").read_text())
    claims = [ln for ln in rep.splitlines() if ln.startswith("- **AFNTSMDC") or ln.startswith("- **under")]
    assert len(claims) == 4 and all("in the simulation (" in ln for ln in claims)
    # the claim verdict is recomputed from metrics.json: x_e RMS minimum in all three
    rms = {e: {c: v["x_e"]["rms"] for c, v in x["controllers"].items()}
           for e, x in m["experiments"].items()}
    holds = all(min(r, key=r.get) == "AFNTSMDC" for r in rms.values())
    line = next(ln for ln in claims if "smallest x_e RMS" in ln)
    assert (": holds in the simulation" in line) == holds


@pytest.mark.slow
def test_run_scenario_file(tmp_path, capsys):
    sc = tmp_path / "s.toml"
    sc.write_text('name = "mine"\nduration = 1.0\ncontrollers = ["CKC", "AFNTSMDC"]\n'
                  '[trajectory]\nname = "line"\n[metrics]\nwindow = [0.5, 1.0]\n'
                  '[sensor]\nnoise_pos = 0.001\n')
    out = tmp_path / "run"
    rc = main(["run", str(sc), "-o", str(out), "--fmi-version", "3"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    files = set(os.listdir(out))
    assert {"metrics.json", "report.md", "mine_CKC.csv", "mine_AFNTSMDC.csv",
            "mine_tracking.png", "mine_inputs.png", "mine_errors_window.png"} <= files
    m = json.loads((out / "metrics.json").read_text())
    assert m["experiments"]["mine"]["window"] == [0.5, 1.0]
    assert "x_meas" in (out / "mine_CKC.csv").read_text().splitlines()[0]


def _fails(capsys, argv, *needles):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("nwmr-cosim: error:") and err.count("\n") == 1, err   # one line
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err
    return err


def test_bad_inputs_exit_2_with_one_line_message(tmp_path, capsys):
    out = str(tmp_path / "o")
    _fails(capsys, ["run", "nosuch", "-o", out], "'nosuch' is unknown", "offset, load, disturbance")
    bad = tmp_path / "bad.toml"
    bad.write_text('controllers = ["PID"]\n')
    _fails(capsys, ["run", str(bad), "-o", out], "'PID' is unknown", "CKC, RSMKC, CSMDC, AFNTSMDC")
    bad.write_text('[trajectory]\nname = "square"\n')
    _fails(capsys, ["run", str(bad), "-o", out], "'square' is unknown", "circle")
    bad.write_text('duration = 2.0\n[plant\n')
    _fails(capsys, ["run", str(bad), "-o", out], "bad.toml", "malformed TOML at line 2")
    bad.write_text("[plant]\ndm = 5000.0\n")
    _fails(capsys, ["run", str(bad), "-o", out], "plant.dm = 5000.0 is out of range", "[0, 1000]")
    bad.write_text('duration = 0.5\n[fmu.names]\ntau_R = "torqueRight"\n')
    _fails(capsys, ["run", str(bad), "-o", out], "lacks the contract variables", "tau_R")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _fails(capsys, ["run", "offset", "-o", str(blocker / "sub")], "cannot be written", "sub")
    _fails(capsys, ["paper", "-o", str(blocker / "sub")], "cannot be written")
    _fails(capsys, ["paper", "--duration", "-1", "-o", out], "--duration")
    _fails(capsys, ["paper", "--settling-band", "0", "0.01", "0.01", "-o", out], "--settling-band")
    _fails(capsys, ["paper", "--fmu", str(tmp_path / "none.fmu"), "-o", out], "does not exist")
    assert not os.path.exists(os.path.join(out, "metrics.json"))


@pytest.mark.slow
def test_a_diverging_run_is_marked_failed_and_the_others_complete(tmp_path, capsys):
    # design.md: the literal robust term of (32) diverges on the circle test
    sc = tmp_path / "lit.toml"
    sc.write_text('name = "literal"\ncontrollers = ["CKC", "AFNTSMDC"]\n'
                  '[gains.AFNTSMDC]\nrobust_term = "literal"\n')
    out = tmp_path / "lit"
    rc = main(["run", str(sc), "-o", str(out), "--no-plots"])
    capsys.readouterr()
    assert rc == 1                                       # not a user error, but not all ok
    m = json.loads((out / "metrics.json").read_text())["experiments"]["literal"]["controllers"]
    assert m["CKC"]["x_e"]["rms"] is not None
    assert m["AFNTSMDC"]["x_e"]["rms"] is None
    assert set(m["AFNTSMDC"]) == {"x_e", "y_e", "phi_e"}          # design.md's schema only
    e = json.loads((out / "metrics_extra.json").read_text())["experiments"]["literal"]["controllers"]
    assert e["AFNTSMDC"]["status"] == "failed" and 0 < e["AFNTSMDC"]["fail_time"] < 20
    assert e["AFNTSMDC"]["fail_reason"] and e["CKC"]["status"] == "ok"
    assert "| failed |" in (out / "report.md").read_text()
    assert "**failed** at t =" in (out / "report.md").read_text()
    assert (out / "literal_AFNTSMDC.csv").exists()


def test_plant_cache_problems_are_one_line_errors(tmp_path, capsys, monkeypatch):
    """No gcc on PATH, or a cache directory that cannot be written: exit 2 with a message
    naming the cache, never a traceback (the FMU is built on first use)."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(blocker / "cache"))
    _fails(capsys, ["paper", "--no-plots", "--duration", "0.1", "-o", str(tmp_path / "o")],
           "cannot be written", "NWMR_COSIM_CACHE")
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path / "cache"))
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    _fails(capsys, ["run", "offset", "--no-plots", "--duration", "0.1", "-o", str(tmp_path / "o")],
           "cannot be built", "gcc")
    assert not (tmp_path / "o" / "metrics.json").exists()
    _fails(capsys, ["paper", "--workers", "-3", "-o", str(tmp_path / "o")], "--workers = -3", "[1, 256]")


def test_claims_name_a_failed_run_and_skip_shortened_experiments():
    """evaluate_claims on synthetic metrics: a failed AFNTSMDC is shown as failed (not as
    'not settled') and loses; a claim on an experiment not run as in the paper is not
    evaluated; the verdicts follow the numbers."""
    from nwmr_cosim.laws.paper_claims import evaluate_claims, load_paper_tables
    paper = load_paper_tables()

    def blk(v, s):
        return {k: {"rms": v, "max": v, "settling_time": s} for k in ("x_e", "y_e", "phi_e")}
    exps = ("offset", "load", "disturbance")
    good = {"experiments": {e: {"controllers": {"CKC": blk(0.02, 3.0), "RSMKC": blk(0.03, 4.0),
                                                "CSMDC": blk(0.03, 4.0), "AFNTSMDC": blk(0.01, 1.0)}}
                            for e in exps}}
    assert all(c["sim_holds"] is True for c in evaluate_claims(good, paper))
    bad = json.loads(json.dumps(good))
    for e in exps:
        bad["experiments"][e]["controllers"]["AFNTSMDC"] = blk(None, None)
    cl = evaluate_claims(bad, paper, failed={e: {"AFNTSMDC"} for e in exps})
    assert all(c["sim_holds"] is False and "AFNTSMDC failed" in c["sim_detail"] for c in cl)
    part = evaluate_claims(good, paper, comparable={"load", "disturbance"})
    first = next(c for c in part if "all three" in c["claim"])
    assert first["sim_holds"] is None and "offset not run as in the paper" in first["sim_detail"]
    only_load = next(c for c in part if "payload" in c["claim"])
    assert only_load["sim_holds"] is True


def test_run_into_another_runs_directory_removes_only_its_own_stale_outputs(tmp_path, capsys):
    """Issue 12 item 8: the second run's report is not surrounded by the first run's CSVs; a
    file the tool did not write (listed in no manifest) is never deleted."""
    out = tmp_path / "run"
    sc = tmp_path / "s.toml"
    sc.write_text('name = "mine"\nduration = 0.2\ncontrollers = ["CKC", "AFNTSMDC"]\n')
    assert main(["run", str(sc), "-o", str(out), "--no-plots"]) == 0
    assert (out / "mine_AFNTSMDC.csv").exists()
    (out / "notes.txt").write_text("mine, not the tool's")
    (out / "mine_RSMKC.csv").write_text("t\n0\n")          # user-made, same pattern as outputs
    sc.write_text('name = "mine"\nduration = 0.2\ncontrollers = ["CKC"]\n')
    assert main(["run", str(sc), "-o", str(out), "--no-plots"]) == 0
    capsys.readouterr()
    assert not (out / "mine_AFNTSMDC.csv").exists()
    assert (out / "mine_CKC.csv").exists() and (out / "notes.txt").exists()
    assert (out / "mine_RSMKC.csv").read_text() == "t\n0\n"
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["experiments"]["mine"]["controllers"]) == {"CKC"}
    owned = json.loads((out / ".nwmr-outputs.json").read_text())
    assert "mine_CKC.csv" in owned["files"] and "notes.txt" not in owned["files"]


def test_an_output_directory_in_use_is_refused(tmp_path, capsys):
    from nwmr_cosim.core.outputs import output_lock
    out = tmp_path / "o"
    out.mkdir()
    with output_lock(out, "sweep"):
        _fails(capsys, ["run", "offset", "--duration", "0.1", "--no-plots", "-o", str(out)],
               "another nwmr-cosim command is writing into")
    assert not (out / "metrics.json").exists()


def test_disk_full_in_paper_is_one_line_and_the_previous_set_stays_whole(tmp_path, capsys,
                                                                         disk_full_at):
    """The set is written into a staging folder first (issue 21 item 2): a write that fails
    leaves the folder's previous set as it was, never the new CSVs beside the old report."""
    out = tmp_path / "p"
    assert main(["paper", "--duration", "0.2", "--no-plots", "-o", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    capsys.readouterr()
    disk_full_at("metrics.json")
    rc = main(["paper", "--duration", "0.1", "--no-plots", "-o", str(out)])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("nwmr-cosim:")]
    assert rc == 1 and len(lines) == 1 and "Traceback" not in err, err
    assert "No space left on device" in lines[0] and "metrics.json" in lines[0]
    assert f"'{out / 'metrics.json'}'" in lines[0]       # the user's path, not the staging one
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert len([p for p in out.glob("*.csv")]) == 12


def test_runs_beside_the_figure_preparation_equal_the_runs_in_this_process(monkeypatch):
    """run_scenarios(meanwhile=...) runs in a forked worker while this process does the
    meanwhile work, then this process takes the runs not started yet from the end of the
    hand-out order (runs of more steps first: this process gets the short ones); extra
    scenarios are counted apart: every run bit-for-bit as in this process alone, the results
    in the scenarios' order."""
    import numpy as np
    from nwmr_cosim.paper import study as paper
    from nwmr_cosim.paper.sliding_runs import faster_scenarios
    scs = paper.paper_scenarios(1.0)
    fast = faster_scenarios(scs)
    here = paper.run_scenarios(scs + fast)
    real = paper.run_one

    def run_one(*a, **k):               # tags each result with the process that made it
        res = real(*a, **k)
        res.made_in = os.getpid()
        return res
    monkeypatch.setattr(paper, "run_one", run_one)
    seen, lines = [], []

    def meanwhile(running):              # until the worker has made its first run
        assert running()                 # 18 runs: not over yet
        seen.append(os.getpid())
        t_end = time.monotonic() + 60
        while not lines and time.monotonic() < t_end:
            time.sleep(0.001)
    got = paper.run_scenarios(scs, meanwhile=meanwhile, progress=lines.append, extra=fast)
    assert seen == [os.getpid()]
    made = [r.made_in for runs in got.values() for r in runs.values()]
    assert os.getpid() in made and len(set(made)) == 2
    steps = {pid: [round(sc.duration / sc.step) for sc in scs + fast for c in sc.controllers
                   if got[sc.name][c].made_in == pid] for pid in set(made)}
    worker = (set(made) - {os.getpid()}).pop()
    assert max(steps[os.getpid()]) <= min(steps[worker])       # this process: the short runs
    assert list(got) == [sc.name for sc in scs + fast]
    for name, runs in here.items():
        assert list(got[name]) == list(runs)
        for c, r in runs.items():
            (h1, c1), (h2, c2) = r.columns(), got[name][c].columns()
            assert h1 == h2 and all(np.array_equal(a, b) for a, b in zip(c1, c2)), (name, c)
    assert len(lines) == 18
    assert sum(ln.startswith("[12/12]") for ln in lines) == 1
    assert sum(ln.startswith("[+6/6]") for ln in lines) == 1
    assert all("_T0.002" in ln for ln in lines if ln.startswith("[+"))



def test_the_run_worker_needs_nothing_from_this_process_while_the_meanwhile_work_goes_on(tmp_path):
    """run_scenarios(meanwhile=...): the forked worker takes its runs from a shared counter and
    passes each result through a file, so it makes every run and CSV while this process's
    main thread holds the GIL throughout (as the matplotlib import does, in long stretches):
    a pool fed by this process's thread, or results sent through a pipe (a 20 s run's is
    0.7 MB), would stall it at its first run. The results are the same as made here."""
    import ctypes
    import sys
    import numpy as np
    from nwmr_cosim.paper import study as paper
    scs = paper.paper_scenarios(1.0)                       # 12 runs, ~40 kB each pickled
    here = paper.run_scenarios(scs)
    libc = ctypes.PyDLL(None)           # PyDLL: its calls keep the GIL, no thread can run
    last = os.fsencode(paper.run_csv_path(tmp_path, scs[-1].name, scs[-1].controllers[-1]))
    seen, lines = {}, []

    def meanwhile(running):
        interval = sys.getswitchinterval()
        sys.setswitchinterval(1000.0)   # no other thread of this process asks for the GIL
        try:
            for k in range(4000):       # at most 20 s (5 ms a step), never releasing the GIL
                if libc.access(last, 0) == 0:
                    break
                libc.usleep(5000)
            seen["steps"], seen["lines"] = k, len(lines)
        finally:
            sys.setswitchinterval(interval)
    got = paper.run_scenarios(scs, meanwhile=meanwhile, progress=lines.append,
                              csv_dir=str(tmp_path))
    assert seen["steps"] < 3999, "the worker did not make its runs while the GIL was held"
    assert seen["lines"] == 0 and len(lines) == 12        # reported once this process let go
    assert len(list(tmp_path.glob("*.csv"))) == 12
    for name, runs in here.items():
        for c, r in runs.items():
            (h1, c1), (h2, c2) = r.columns(), got[name][c].columns()
            assert h1 == h2 and all(np.array_equal(a, b) for a, b in zip(c1, c2)), (name, c)


def test_the_figure_preparation_beside_the_runs_goes_without_the_cyclic_collector(monkeypatch):
    """paper._runs: the matplotlib import and the figure templates (plots.prewarm) are made
    with the collector paused (its passes over their objects were ~70 ms); once the runs are
    in, the collector is on again and nothing stays frozen."""
    import gc
    from nwmr_cosim.paper import figures, study
    seen = []
    monkeypatch.setattr(figures, "prewarm",
                        lambda *a: seen.append((gc.isenabled(), gc.get_freeze_count())))
    assert gc.isenabled() and gc.get_freeze_count() == 0
    main_runs, faster, _, _ = study._runs(study.paper_scenarios(1.0)[:1], True, True, 2, None, None,
                                       1, "python")
    assert seen and seen[0][0] is False
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert list(main_runs) == ["offset"] and len(main_runs["offset"]) == 4 and faster


def test_write_outputs_computes_the_metrics_once_and_returns_the_values_it_wrote(tmp_path,
                                                                                 monkeypatch):
    """write_outputs: metrics.json's values are computed once, by the output process that
    writes them, and come back from it (no second build_metrics after the figures); they are
    the values build_metrics gives and metrics.json holds."""
    from nwmr_cosim.paper import study as paper
    scs = paper.paper_scenarios(0.5)
    res = paper.run_scenarios(scs)
    log, real = tmp_path / "calls", paper.build_metrics

    def counted(*a, **k):                  # in whichever process runs it
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        return real(*a, **k)
    monkeypatch.setattr(paper, "build_metrics", counted)
    out = tmp_path / "out"
    out.mkdir()
    files, metrics, extra = paper.write_outputs(str(out), scs, res, paper_mode=True,
                                                plots=False, workers=2)
    assert len(log.read_text().split()) == 1
    assert (metrics, extra) == real(scs, res)
    assert json.loads((out / "metrics.json").read_text()) == metrics
    assert str(out / "metrics.json") in files and str(out / "report.md") == files[-1]


def test_a_full_temp_dir_under_the_run_workers_is_a_machine_failure_naming_it(monkeypatch):
    """A run worker passes its results through a temporary file: when it cannot be written
    (a full temp dir), the command's error names the temp dir, not the output folder."""
    from nwmr_cosim.core.errors import EnvironmentFailure
    from nwmr_cosim.paper import forks
    from nwmr_cosim.paper import study as paper

    def full(fd, data):                    # in the forked worker
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(forks, "_write_all", full)

    def meanwhile(running):                # until the worker has stopped
        t_end = time.monotonic() + 60
        while running() and time.monotonic() < t_end:
            time.sleep(0.005)
    with pytest.raises(EnvironmentFailure, match="temporary directory .*No space left"):
        paper.run_scenarios(paper.paper_scenarios(0.1), meanwhile=meanwhile)


def test_the_figure_preparation_leaves_a_callers_frozen_objects_and_its_collector_as_they_were(
        monkeypatch):
    """A library caller that froze its own objects (before forks of its own) keeps them
    frozen after paper._runs (gc.unfreeze would thaw them too), and a failing figure
    preparation leaves the collector on, as it was."""
    import gc
    from nwmr_cosim.paper import figures, study

    def failing(*a):
        raise RuntimeError("the figures' preparation failed")
    monkeypatch.setattr(figures, "prewarm", failing)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    mine = [[k] for k in range(3)]             # the caller's objects, frozen by it

    def tracked():                              # gc.get_objects: not the frozen ones
        ids = {id(o) for o in gc.get_objects()}
        return [id(o) in ids for o in mine]
    gc.freeze()
    try:
        assert tracked() == [False] * 3
        with pytest.raises(RuntimeError, match="preparation failed"):
            study._runs(study.paper_scenarios(1.0)[:1], True, True, 2, None, None, 1, "python")
        assert gc.isenabled() and tracked() == [False] * 3
    finally:
        gc.unfreeze()
    assert tracked() == [True] * 3               # the check itself can tell


def test_a_run_worker_that_dies_mid_run_is_a_machine_failure_not_a_wait(monkeypatch):
    """A forked run worker that ends without its end mark (killed, crashed: here it leaves
    with os._exit in its first run) is an EnvironmentFailure naming it, once this process's
    own share is done; never a wait for results that will not come."""
    from nwmr_cosim.core.errors import EnvironmentFailure
    from nwmr_cosim.paper import study as paper
    parent = os.getpid()
    real = paper._run_job

    def dying(master, job):
        if os.getpid() != parent:              # in the forked worker
            os._exit(9)
        return real(master, job)
    monkeypatch.setattr(paper, "_run_job", dying)

    def meanwhile(running):                   # this process takes no run before the worker's end
        t_end = time.monotonic() + 60
        while running() and time.monotonic() < t_end:
            time.sleep(0.005)
    t0 = time.monotonic()
    with pytest.raises(EnvironmentFailure, match=r"run worker \(pid \d+\) ended with exit code 9"):
        paper.run_scenarios(paper.paper_scenarios(0.1), meanwhile=meanwhile)
    assert time.monotonic() - t0 < 90


def _refused(text):
    raise TypeError("cannot be rebuilt")


class _Unloadable(Exception):
    """Pickles, but does not unpickle (as fmpy's FMICallException without tblib's pickling
    support, which dask's distributed installs for the exception classes defined before it)."""

    def __reduce__(self):
        return (_refused, (str(self),))


def test_an_exception_that_does_not_unpickle_reaches_the_parent_with_its_words(monkeypatch):
    """A run worker's exception goes to the parent pickled; one that pickles but does not
    unpickle made the parent's recv() raise a TypeError, which replaced the real error. It
    comes as a RuntimeError with its type and words instead; one that comes back whole keeps
    its type (fmpy's FMICallException does once tblib's pickling support is installed: then
    the genuine exception)."""
    from fmpy.fmi1 import FMICallException
    from nwmr_cosim.paper import study as paper

    for exc, kinds, words in ((_Unloadable("a broken FMU call"), RuntimeError,
                               "_Unloadable: a broken FMU call"),
                              (FMICallException("fmi2DoStep", 3), (RuntimeError, FMICallException),
                               "fmi2DoStep failed with status 3"),
                              (ValueError("a plain one"), ValueError, "a plain one")):
        def failing(master, job, exc=exc):      # in the forked worker
            raise exc
        monkeypatch.setattr(paper, "_run_job", failing)

        def meanwhile(running):
            t_end = time.monotonic() + 60
            while running() and time.monotonic() < t_end:
                time.sleep(0.005)
        with pytest.raises(kinds, match=words):
            paper.run_scenarios(paper.paper_scenarios(0.1), meanwhile=meanwhile)


def test_an_interrupt_during_the_run_workers_native_build_runs_the_builds_clean_up(
        monkeypatch, tmp_path, capfd):
    """`paper --backend native` prepares (and may build: CasADi, gcc) its native FMUs in the
    forked run worker. A ^C of the command ends that worker with SIGTERM: the build's
    clean-up (fmu_build kills its compilers' process groups and removes its temporary files
    in a `finally`) must run before it goes, as it did when the build ran in this process;
    the worker goes within the bound, without a traceback."""
    from nwmr_cosim.paper import study as paper
    started, cleaned = tmp_path / "started", tmp_path / "cleaned"

    def building(*args):                       # in the forked worker
        started.write_text("")
        try:
            time.sleep(60)
        finally:
            cleaned.write_text("")
    monkeypatch.setattr(paper, "_prepare_described", building)

    def meanwhile(running):                    # this process: ^C once the build is under way
        t_end = time.monotonic() + 60
        while not started.exists() and time.monotonic() < t_end:
            time.sleep(0.005)
        raise KeyboardInterrupt
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        paper.run_scenarios(paper.paper_scenarios(0.1), backend="native", meanwhile=meanwhile)
    assert started.exists() and cleaned.exists()
    assert time.monotonic() - t0 < 30
    assert "Traceback" not in capfd.readouterr().err


def test_a_hand_out_lock_left_held_by_a_dead_process_is_an_error_not_a_wait(monkeypatch):
    """paper.forks._Ends / _Dispenser: a forked process killed between taking and releasing the
    shared counter's lock leaves it held (a semaphore is not released by the process's end):
    the next take is an EnvironmentFailure within HANDOUT_LOCK_WAIT, never a hang; stop()
    then returns (best effort)."""
    import multiprocessing as mp
    from nwmr_cosim.core.errors import EnvironmentFailure
    from nwmr_cosim.paper import forks
    monkeypatch.setattr(forks, "HANDOUT_LOCK_WAIT", 0.2)
    ctx = mp.get_context("fork")
    ends = forks._Ends(ctx, 4)
    d = forks._Dispenser(ctx, forks._groups(["a", "b", None], 2))
    assert ends.take() == 0 and d.take(0) == 0

    def die_holding():
        ends.ends.get_lock().acquire()
        d.counters[1].get_lock().acquire()
        os._exit(0)
    p = ctx.Process(target=die_holding)
    p.start()
    p.join()
    t0 = time.monotonic()
    with pytest.raises(EnvironmentFailure, match="died while handing out jobs"):
        ends.take(back=True)
    ends.stop()
    with pytest.raises(EnvironmentFailure, match="died while handing out jobs"):
        d.take(1)
    d.stop()
    assert time.monotonic() - t0 < 10

@pytest.mark.slow
def test_output_jobs_share_two_processes_keep_order_and_never_hang(tmp_path):
    """paper.forks.parallel: this process and a forked one each take their kind first; results come
    back in job order; each process calls `finish` once, after its jobs; a job's exception is
    raised here; a worker that dies is an error."""
    from nwmr_cosim.core.errors import EnvironmentFailure
    from nwmr_cosim.paper.forks import parallel as _parallel

    def slow(i):
        time.sleep(0.05)
        return f"{i}:{os.getpid()}"
    jobs = [lambda i=i: slow(i) for i in range(6)]
    kinds = ["a", "a", "b", "b", None, None]
    log = tmp_path / "finish.log"

    def finish():
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()}\n")
    got = _parallel(jobs, 2, kinds, finish=finish)
    assert [g.split(":")[0] for g in got] == [str(i) for i in range(6)]
    pid = {g.split(":")[0]: int(g.split(":")[1]) for g in got}
    assert pid["0"] == pid["1"] == os.getpid() and pid["2"] == pid["3"] != os.getpid()
    finished = sorted(int(ln) for ln in log.read_text().split())
    assert finished == sorted({os.getpid(), pid["2"]})
    log.unlink()
    assert _parallel(jobs[:1], 2, kinds[:1], finish=finish) == got[:1]    # one process
    assert log.read_text().split()[0] == str(os.getpid())

    def fails():
        raise ValueError("disk says no")
    with pytest.raises(ValueError, match="disk says no"):
        _parallel([jobs[0], fails, jobs[1]], 2, ["a", "b", "a"])
    me = os.getpid()

    def dies():                       # only ever in the forked worker, never in pytest itself
        if os.getpid() != me:
            os._exit(3)
        return "ran here"
    with pytest.raises(EnvironmentFailure, match="exit code 3 before its jobs were done"):
        _parallel([lambda: time.sleep(0.3), dies, jobs[1]], 2, ["a", "b", "a"])


def test_a_process_out_of_its_figures_leaves_the_last_of_anothers_kind_to_it():
    """paper.forks._Dispenser: process 1, out of its own jobs, takes process 0's while two or more are
    left, never the last (process 0 draws it next as a later figure of its kind; here it would
    be a first one, about twice the cost), then the common jobs; process 0 takes all of its own."""
    import multiprocessing as mp
    from nwmr_cosim.paper.forks import _Dispenser, _groups
    groups = _groups(["a", "a", "a", "a", "b", None], 2)
    assert groups == [[0, 1, 2, 3], [4], [5]]
    d = _Dispenser(mp.get_context("fork"), groups)
    assert [d.take(1) for _ in range(5)] == [4, 0, 1, 2, 5]     # not 3, the last "a"
    assert d.take(1) is None
    assert [d.take(0), d.take(0)] == [3, None]


@pytest.mark.slow
@pytest.mark.parametrize("what", ["a job raises", "meanwhile raises"])
def test_a_run_that_raises_or_a_failing_meanwhile_drops_the_runs_not_started(monkeypatch, what):
    """run_scenarios on worker processes: when a job raises (not a failed run: an exception)
    or the meanwhile work raises, the exception comes back without first running every
    queued run (they are cancelled; only the runs a worker already holds finish)."""
    from nwmr_cosim.paper import study as paper
    scs = paper.paper_scenarios(0.1)           # 12 runs
    real = paper.run_one

    def run_one(m, sc, c, *a):                 # in the forked workers (and here)
        if what == "a job raises" and (sc.name, c) == ("offset", "CKC"):
            raise RuntimeError("boom")
        time.sleep(0.25)
        return real(m, sc, c, *a)
    monkeypatch.setattr(paper, "run_one", run_one)

    def meanwhile(running):
        raise ValueError("no figures today")
    lines = []
    workers = 2 if what == "a job raises" else 1
    if what == "a job raises":
        with pytest.raises(RuntimeError, match="boom"):
            paper.run_scenarios(scs, workers=workers, progress=lines.append)
    else:
        with pytest.raises(ValueError, match="no figures today"):
            paper.run_scenarios(scs, workers=workers, progress=lines.append,
                                meanwhile=meanwhile)
    # all 11 or 12 runs ran before; now at most those the workers hold (one each) and the
    # pool's call queue (workers + 1) finish
    assert len(lines) <= 2 * workers + 1, lines


def test_native_paper_runs_the_faster_period_runs_in_the_same_pool(monkeypatch):
    """`paper --backend native`: the sliding figures' faster-period runs go into the one
    run_scenarios call (one pool) with the experiments' native runs, native too (issue 29
    item 4: run afterwards, one after another, as Python runs, they made native slower than
    Python; native runs give the same sliding variables, see the test below)."""
    from nwmr_cosim.paper import study as paper
    from nwmr_cosim.paper.sliding_runs import faster_scenarios
    calls = []

    def record(scenarios, **kw):
        calls.append((scenarios, kw))
        return {sc.name: {} for sc in (*scenarios, *kw.get("extra", ()))}

    monkeypatch.setattr(paper, "run_scenarios", record)
    scs = paper.paper_scenarios(1.0)
    paper._runs(scs, True, True, 2, None, None, 2, "native")
    assert len(calls) == 1
    (got, kw), = calls
    assert got == scs and kw["backend"] == "native" and kw["meanwhile"] is not None
    assert [f.name for f in kw["extra"]] == [f.name for f in faster_scenarios(scs)]
    assert kw["extra_backend"] == "native"


@pytest.mark.slow
def test_native_paper_prepares_its_fmus_in_the_run_worker_not_before_the_fork(tmp_path,
                                                                          monkeypatch):
    """`paper --backend native` (one worker, beside the figures' preparation): the native FMUs
    are traced and found in the cache by the forked worker before its runs, not by this
    process before the fork (about 0.17 s of its serial start); the controller FMUs' paths
    for the result's description come back from it, the same as prepared here, and the runs
    are the Python runs to the last bit."""
    from nwmr_cosim.paper import study as paper
    log, real = tmp_path / "prepared", paper.prepare
    scs = paper.paper_scenarios(1.0)
    expected = real(scs, 2)                         # built into the cache if missing

    def counted(scenarios, v):                      # in whichever process prepares
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        return real(scenarios, v)
    monkeypatch.setattr(paper, "prepare", counted)
    main_runs, faster, _, fmus = paper._runs(scs, True, True, 2, None, None, 1, "native")
    pids = set(log.read_text().split())
    assert pids and str(os.getpid()) not in pids
    assert fmus == expected
    python = paper.run_scenarios(scs)
    for name, runs in python.items():
        for c, r in runs.items():
            (h1, c1), (h2, c2) = r.columns(), main_runs[name][c].columns()
            assert h1 == h2 and all(np.array_equal(a, b) for a, b in zip(c1, c2)), (name, c)

def test_run_scenarios_runs_each_job_with_its_own_backend(monkeypatch):
    from nwmr_cosim.paper import study as paper
    from nwmr_cosim.paper.sliding_runs import faster_scenarios
    from nwmr_cosim.sim import runner
    seen = []
    real = runner.run_one

    def spy(master, sc, c, backend="python"):
        seen.append((sc.name, c, backend))
        return real(master, sc, c, "python")          # the backend is what is checked here

    monkeypatch.setattr(paper, "run_one", spy)
    monkeypatch.setattr(paper, "prepare", lambda scs, v: seen.append(("prepare",
                                                                      [s.name for s in scs])))
    scs = paper.paper_scenarios(0.1)[:1]
    fast = faster_scenarios(paper.paper_scenarios(1.0)[:1])
    res = paper.run_scenarios(scs, backend="native", extra=fast, extra_backend="python")
    assert seen[0] == ("prepare", ["offset"])       # only the native runs' FMUs are built
    assert seen[1:] == ([("offset", c, "native") for c in scs[0].controllers]
                        + [(fast[0].name, c, "python") for c in fast[0].controllers])
    assert set(res) == {"offset", fast[0].name}


@pytest.mark.slow
def test_native_faster_runs_give_the_sliding_figures_the_python_runs_numbers(tmp_path):
    """What lets `paper --backend native` run the sliding figures' faster-period runs native:
    their sliding variables and torques equal the Python runs' to the last bit, and the CSVs
    the figure writes from them are the same bytes."""
    from nwmr_cosim.paper import sliding as plots_sliding
    from nwmr_cosim.paper import study as paper
    from nwmr_cosim.paper.sliding_runs import faster_scenarios
    (fast,) = faster_scenarios(paper.paper_scenarios()[:1])
    got = {b: paper.run_scenarios([], extra=[fast], backend=b)[fast.name]
           for b in ("python", "native")}
    for c in fast.controllers:
        py, nat = got["python"][c], got["native"][c]
        assert py.ok and nat.ok and len(py.t) == round(fast.duration / fast.step) + 1
        for k in ("s1", "s2"):
            assert np.array_equal(py.diagnostics[k], nat.diagnostics[k]), (c, k)
        for k in ("tau_R", "tau_L"):
            assert np.array_equal(py.inputs[k], nat.inputs[k]), (c, k)
    for b in got:
        os.makedirs(tmp_path / b)
        plots_sliding._write_sliding_csv(str(tmp_path / b), "offset", 0.002, got[b])
    for c in fast.controllers:
        name = f"offset_{c}_T0.002_sliding.csv"
        assert (tmp_path / "python" / name).read_bytes() == (tmp_path / "native" / name).read_bytes()


def test_the_serial_start_before_the_run_workers_fork_loads_no_report_module():
    """paper.study does not load the report's text (paper.tables, laws.paper_claims) at its
    import: on `paper`'s serial start, before the run workers fork, where every module's
    source is compiled when Python may not write byte code; it is loaded beside the runs
    with the figures, or when the outputs are written."""
    import subprocess
    import sys
    code = ("import sys\nimport nwmr_cosim.cli, nwmr_cosim.paper.study\n"
            "print(sorted(m for m in ('nwmr_cosim.paper.tables', 'nwmr_cosim.laws.paper_claims')"
            " if m in sys.modules))\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": root})
    assert p.returncode == 0 and p.stdout.strip() == "[]", (p.stdout, p.stderr)

@pytest.mark.slow
@pytest.mark.parametrize("argv", [["paper", "--no-plots", "--duration", "0.5"],
                                  ["run", "offset", "--no-plots", "--duration", "0.5"]])
def test_no_plotting_import_on_the_paths_that_draw_nothing(tmp_path, argv):
    """`--no-plots` never imports matplotlib (about 0.5 s of a short command, issue 29 item 4),
    and the Python backend never the native backend's modules (CasADi's code generation, the
    FMU builders: about 40 ms of every start): checked in a fresh interpreter, where nothing
    else could have imported them."""
    import subprocess
    import sys
    native = ["nwmr_cosim.sim.native_controllers", "nwmr_cosim.sim.whole_run",
              "nwmr_cosim.export.codegen", "fmu_build.sampled_fmu", "fmu_build.loop_fmu"]
    code = ("import sys\nfrom nwmr_cosim.cli import main\n"
            f"rc = main({argv + ['-o', str(tmp_path / 'out')]!r})\n"
            "print('MPL', sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib'))\n"
            f"print('NATIVE', sorted(m for m in {native!r} if m in sys.modules))\n"
            "sys.exit(rc)\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": root})
    assert p.returncode == 0, p.stderr
    assert "MPL []" in p.stdout, p.stdout[-500:]
    assert "NATIVE []" in p.stdout, p.stdout[-500:]
    assert (tmp_path / "out" / "metrics.json").exists()


def test_a_lock_another_thread_held_at_the_fork_is_free_in_the_forked_child():
    """runner.MASTER_LOCK (and the other per-process locks of loaded instances and builds)
    are core.signals.ForkSafeRLock: a thread of the parent that held one at the fork does not
    exist in the child, so the child's first `with` would wait for ever (a notebook running
    nc.run in one thread while nc.write_paper forks its workers in another). The child gets it
    free; the forking thread's own hold stays its own."""
    import multiprocessing as mp
    import threading
    from nwmr_cosim.core.signals import ForkSafeRLock
    from nwmr_cosim.sim import runner
    ctx = mp.get_context("fork")

    def child(q, lock):
        got = lock._lock.acquire(timeout=5)
        q.put(got)

    for lock in (runner.MASTER_LOCK, ForkSafeRLock()):
        held, go = threading.Event(), threading.Event()

        def holder(lock=lock):
            with lock:
                held.set()
                go.wait(30)
        t = threading.Thread(target=holder)
        t.start()
        try:
            assert held.wait(30)
            q = ctx.Queue()
            p = ctx.Process(target=child, args=(q, lock))
            p.start()
            assert q.get(timeout=30) is True
            p.join(30)
        finally:
            go.set()
            t.join()
    mine = ForkSafeRLock()                       # held by the forking thread: still its own
    with mine:
        q = ctx.Queue()
        p = ctx.Process(target=lambda q: q.put(mine._lock._is_owned()), args=(q,))
        p.start()
        assert q.get(timeout=30) is True
        p.join(30)

