"""`nwmr-cosim claims`: the claims at the paper's point equal `paper`'s, a 2-point grid gives
the values of `run` for the same scenarios, resume after an interruption gives the same
claims.json, the margins' definition on synthetic numbers, and bad input."""

import json
import math
import shutil

import pytest

from nwmr_cosim.cli import main

CTRLS = ("CKC", "RSMKC", "CSMDC", "AFNTSMDC")
EXPS = ("offset", "load", "disturbance")


def _point(doc, period, varrho, sensing):
    [pt] = [p for p in doc["points"] if (p["period"], p["varrho"], p["sensing"]) == (period, varrho, sensing)]
    return pt


def _paper_claims(outdir):
    """The claims exactly as `paper`'s report.md computes them, from its files."""
    from nwmr_cosim.laws import paper_claims
    from nwmr_cosim.paper import tables as report
    metrics = json.loads((outdir / "metrics.json").read_text())
    extra = json.loads((outdir / "metrics_extra.json").read_text())
    return metrics, paper_claims.evaluate_claims(metrics, paper_claims.load_paper_tables(),
                                                 report._comparable(extra), report._failed_runs(extra))


def _best_other_minus_afnt(ctrls, comp, key):
    """Independent of paper_claims.check_min: the margin in one experiment, not-settled = inf."""
    val = {c: (math.inf if b[comp][key] is None else b[comp][key]) for c, b in ctrls.items()}
    best = min(v for c, v in val.items() if c != "AFNTSMDC")
    return best - val["AFNTSMDC"]


@pytest.mark.slow
def test_paper_point_equals_paper(tmp_path, capsys):
    paper_dir, claims_dir = tmp_path / "paper", tmp_path / "claims"
    assert main(["paper", "--no-plots", "-o", str(paper_dir)]) == 0
    assert main(["claims", "-o", str(claims_dir), "--periods", "0.01", "--varrho", "0.04",
                 "--sensing", "exact", "--workers", "0"]) == 0
    cap = capsys.readouterr()
    metrics, paper_claims = _paper_claims(paper_dir)
    doc = json.loads((claims_dir / "claims.json").read_text())
    assert doc["schema"] == 1 and len(doc["points"]) == 1
    pt = _point(doc, 0.01, 0.04, "exact")
    assert [c["id"] for c in pt["claims"]] == [1, 2, 3, 4]
    for mine, theirs in zip(pt["claims"], paper_claims):
        assert mine["text"] == theirs["claim"]
        assert mine["holds"] is theirs["sim_holds"] and mine["holds"] is not None
        m = theirs["sim_margin"]
        assert mine["margin"] == (m if math.isfinite(m) else None)
    # the runs are the paper's, bit for bit
    md = json.loads((claims_dir / "claims_metrics.json").read_text())
    assert md["points"][0]["experiments"] == {e: {"controllers": metrics["experiments"][e]["controllers"]}
                                               for e in EXPS}
    # the margins against a direct computation on paper's metrics.json
    px = {e: metrics["experiments"][e]["controllers"] for e in EXPS}
    want = {1: min(_best_other_minus_afnt(px[e], "x_e", "rms") for e in EXPS),
            2: min(_best_other_minus_afnt(px[e], "x_e", "settling_time") for e in ("offset", "load")),
            3: _best_other_minus_afnt(px["disturbance"], "x_e", "max"),
            4: _best_other_minus_afnt(px["load"], "phi_e", "settling_time")}
    for cl in md["points"][0]["claims"]:
        w = want[cl["id"]]
        assert cl["margin"] == (w if math.isfinite(w) else ("+inf" if w > 0 else "-inf"))
        assert (w > 0) is cl["holds"]
    # g: the same numbers paper's report.md gives for the paper's gains at 0.01 s
    from nwmr_cosim.scenario.scenario import sampled_layer_gains
    from nwmr_cosim.scenario.scenario import builtin
    assert pt["g"] == {c: list(g) for c, g in sampled_layer_gains(builtin("offset")).items()
                       if c in ("CSMDC", "AFNTSMDC")}
    rep = (paper_dir / "report.md").read_text()
    assert "nwmr-cosim claims" in rep
    text = (claims_dir / "claims.md").read_text()
    assert "## At the paper's own point" in text and "## Claim 4" in text
    assert "at the paper's point" in cap.out
    assert sorted(p.name for p in claims_dir.glob("*.png")) == [f"claim{i}_heatmap.png" for i in (1, 2, 3, 4)]


@pytest.mark.slow
def test_two_point_grid_equals_run(tmp_path):
    from nwmr_cosim.laws import paper_claims as report
    from nwmr_cosim.claims.grid import ClaimsGrid, grid_scenario
    from nwmr_cosim.claims.map import run_claims
    from nwmr_cosim.scenario.files import save_scenario
    grid = ClaimsGrid(periods=(0.005,), varrho=(0.2,), sensing=("exact", "encoder")).validate()
    outcome = run_claims(grid, tmp_path / "claims", workers=0, progress=False, figures=False)
    assert not outcome.lost and outcome.info["runs"] == 2 * 3 * 4
    md = json.loads((tmp_path / "claims" / "claims_metrics.json").read_text())
    paper = report.load_paper_tables()
    for s in ("exact", "encoder"):
        run_metrics = {"experiments": {}}
        for e in EXPS:
            toml = save_scenario(grid_scenario(e, list(CTRLS), 0.005, 0.2, s, grid),
                                 tmp_path / f"{e}_{s}.toml")
            out = tmp_path / f"run_{e}_{s}"
            assert main(["run", str(toml), "--no-plots", "-o", str(out)]) == 0
            run_metrics["experiments"][e] = json.loads((out / "metrics.json").read_text())["experiments"][e]
        [pt] = [p for p in md["points"] if p["sensing"] == s]
        assert pt["experiments"] == {e: {"controllers": run_metrics["experiments"][e]["controllers"]}
                                     for e in EXPS}
        expect = report.evaluate_claims(run_metrics, paper)
        got = _point(outcome.document, 0.005, 0.2, s)["claims"]
        assert [c["holds"] for c in got] == [c["sim_holds"] for c in expect]
        assert [c["margin"] for c in got] == [c["sim_margin"] if math.isfinite(c["sim_margin"]) else None
                                              for c in expect]
    # encoder odometry changes what the controllers see, so the numbers differ
    a, b = md["points"]
    assert a["experiments"]["offset"] != b["experiments"]["offset"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    from nwmr_cosim.claims.grid import ClaimsGrid
    from nwmr_cosim.claims.map import run_claims
    d = tmp_path_factory.mktemp("claims_full")
    grid = ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("encoder",))
    run_claims(grid, d, workers=0, progress=False, figures=False)
    return grid, d


@pytest.mark.slow
def test_resume_after_stop_gives_the_same_claims(uninterrupted, tmp_path):
    from nwmr_cosim.claims.map import run_claims
    grid, full = uninterrupted
    d = tmp_path / "c"
    # interrupted on a dask LocalCluster of 2 workers, finished in this process
    first = run_claims(grid, d, workers=2, progress=False, stop_after=5, figures=False)
    assert first.info["runs"] == 5
    assert any(c["holds"] is None for p in first.document["points"] for c in p["claims"])
    with pytest.raises(Exception, match=r"resume=True"):
        run_claims(grid, d, workers=0, progress=False, figures=False)
    again = run_claims(grid, d, workers=0, resume=True, progress=False, figures=False)
    assert again.info["runs"] == 12 - 5
    assert (d / "claims.json").read_bytes() == (full / "claims.json").read_bytes()
    # nothing left to do: a second resume runs nothing and writes the same file
    assert run_claims(grid, d, workers=0, resume=True, progress=False, figures=False).info["runs"] == 0
    assert (d / "claims.json").read_bytes() == (full / "claims.json").read_bytes()


def test_resume_after_losing_part_of_the_store(uninterrupted, tmp_path):
    from nwmr_cosim.claims.map import run_claims
    grid, full = uninterrupted
    d = tmp_path / "c"
    shutil.copytree(full, d)
    lines = (d / "runs.jsonl").read_text().splitlines(keepends=True)
    assert len(lines) == 12
    kept = lines[:3] + lines[7:11] + [lines[11][:len(lines[11]) // 2]]   # 4 gone, last cut mid-write
    (d / "runs.jsonl").write_text("".join(kept))
    (d / "claims.json").unlink()
    out = run_claims(grid, d, workers=0, resume=True, progress=False, figures=False)
    assert out.info["runs"] == 5
    assert (d / "claims.json").read_bytes() == (full / "claims.json").read_bytes()
    # the records that were kept are still there, unchanged
    assert (d / "runs.jsonl").read_text().splitlines(keepends=True)[:7] == lines[:3] + lines[7:11]


def test_margin_definition_on_synthetic_numbers():
    from nwmr_cosim.laws.paper_claims import check_min as _check_min

    def blk(rms, st):
        return {k: {"rms": rms, "max": rms, "settling_time": st} for k in ("x_e", "y_e", "phi_e")}
    per = {"a": {"CKC": blk(0.03, 1.0), "RSMKC": blk(0.02, 2.0), "AFNTSMDC": blk(0.01, None)},
           "b": {"CKC": blk(0.05, None), "RSMKC": blk(0.04, None), "AFNTSMDC": blk(0.045, None)}}
    h, _, m = _check_min(per, ("a",), "x_e", "rms")
    assert h is True and m == pytest.approx(0.01)
    h, _, m = _check_min(per, ("a", "b"), "x_e", "rms")          # the worse experiment decides
    assert h is False and m == pytest.approx(-0.005)
    h, _, m = _check_min(per, ("a",), "x_e", "settling_time")     # only the others settle
    assert h is False and m == -math.inf
    h, _, m = _check_min(per, ("b",), "x_e", "settling_time")     # nobody settles
    assert h is False and math.isnan(m)


def test_lock_and_bad_input(tmp_path, capsys):
    from nwmr_cosim.claims.grid import ClaimsGrid
    from nwmr_cosim.claims.map import run_claims
    from nwmr_cosim.core.errors import UserError
    from nwmr_cosim.core.outputs import output_lock
    d = tmp_path / "locked"
    d.mkdir()
    with output_lock(d, "sweep"):
        with pytest.raises(UserError, match="another"):
            run_claims(ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("exact",)), d,
                       workers=0, progress=False)
    for argv, needle in ((["--periods", "0.3"], "--periods 0.3"),
                         (["--periods", "0.003"], "not a whole number"),
                         (["--varrho", "0"], "--varrho 0"),
                         (["--workers", "-1"], "--workers")):
        assert main(["claims", "-o", str(tmp_path / "bad")] + argv) == 2
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad" / "runs.jsonl").exists()


@pytest.mark.slow
def test_a_lost_run_is_not_a_result(uninterrupted, tmp_path, monkeypatch):
    """An exception outside the co-simulation (here: injected) is not recorded; the point is
    incomplete (claims null) until --resume runs it."""
    from nwmr_cosim.claims import map as claims
    grid, full = uninterrupted
    real = claims.run_job
    calls = []

    def flaky(job):
        calls.append(job["key"])
        if len(calls) == 3:
            raise OSError("worker lost its disk")
        return real(job)
    monkeypatch.setattr(claims, "run_job", flaky)
    d = tmp_path / "c"
    out = claims.run_claims(grid, d, workers=0, progress=False, figures=False)
    assert len(out.lost) == 1 and "worker lost its disk" in out.lost[0][1]
    assert out.info["runs"] == 11 and len((d / "runs.jsonl").read_text().splitlines()) == 11
    assert all(c["holds"] is None and c["margin"] is None for c in out.document["points"][0]["claims"])
    assert "incomplete" in (d / "claims.md").read_text()
    monkeypatch.setattr(claims, "run_job", real)
    again = claims.run_claims(grid, d, workers=0, resume=True, progress=False, figures=False)
    assert again.info["runs"] == 1 and not again.lost
    assert (d / "claims.json").read_bytes() == (full / "claims.json").read_bytes()


# -- review r1: disk full, a scheduler that does not answer, the FMU's content in the key --------
def _one_line(err):
    return "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_disk_full_in_the_store_keeps_every_record_whole(uninterrupted, tmp_path, monkeypatch):
    """ENOSPC on the 4th record: one EnvironmentFailure, the 3 records before it whole, the
    failed one cut back off; a resume gives the uninterrupted claims.json."""
    from nwmr_cosim.claims import map as claims
    from nwmr_cosim.claims import run_records as claims_store
    from nwmr_cosim.core.errors import EnvironmentFailure
    grid, full = uninterrupted
    real, calls = claims_store._os_write, []

    def full_disk(fd, data):
        calls.append(1)
        if len(calls) >= 4:
            real(fd, data[: len(data) // 2])          # half a line reaches the disk
            raise OSError(28, "No space left on device")
        return real(fd, data)
    monkeypatch.setattr(claims_store, "_os_write", full_disk)
    d = tmp_path / "c"
    with pytest.raises(EnvironmentFailure, match="runs.jsonl' cannot be written .No space left"):
        claims.run_claims(grid, d, workers=0, progress=False, figures=False)
    data = (d / "runs.jsonl").read_bytes()
    assert data.endswith(b"\n") and len(data.splitlines()) == 3
    assert all(json.loads(line)["key"] for line in data.splitlines())
    monkeypatch.setattr(claims_store, "_os_write", real)
    again = claims.run_claims(grid, d, workers=0, resume=True, progress=False, figures=False)
    assert again.info["runs"] == 9 and not again.lost
    assert (d / "claims.json").read_bytes() == (full / "claims.json").read_bytes()


@pytest.mark.slow
def test_disk_full_writing_the_map_is_one_line_exit_1(tmp_path, monkeypatch, capsys):
    from nwmr_cosim.claims import writer as claims_report
    real = claims_report.atomic_write_json

    def full_disk(path, doc):
        if path.name == "claims_metrics.json":
            raise OSError(28, "No space left on device")
        return real(path, doc)
    monkeypatch.setattr(claims_report, "atomic_write_json", full_disk)
    d = tmp_path / "c"
    rc = main(["claims", "-o", str(d), "--periods", "0.01", "--varrho", "0.1", "--sensing", "exact",
               "--workers", "0"])
    err = capsys.readouterr().err.strip().splitlines()[-1:]
    assert rc == 1 and "No space left on device" in err[0] and "--resume" in err[0]
    assert len((d / "runs.jsonl").read_text().splitlines()) == 12     # every run recorded


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_leaves_no_store(tmp_path, capsys):
    """One line, exit 2, within --connect-timeout, and no runs.jsonl behind (which made the next
    call without --resume refuse the directory)."""
    import socket
    import time
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)                                     # accepts, never speaks
    d = tmp_path / "c"
    try:
        t0 = time.monotonic()
        rc = main(["claims", "-o", str(d), "--periods", "0.01", "--varrho", "0.1", "--sensing",
                   "exact", "--scheduler", f"tcp://127.0.0.1:{srv.getsockname()[1]}",
                   "--connect-timeout", "1"])
        assert time.monotonic() - t0 < 30
    finally:
        srv.close()
    err = capsys.readouterr().err
    assert rc == 2 and "no dask handshake within 1 s" in err
    assert _one_line(err)
    assert not (d / "runs.jsonl").exists()
    assert main(["claims", "-o", str(d), "--connect-timeout", "0"]) == 2
    assert "--connect-timeout = 0.0 is out of range" in capsys.readouterr().err


def test_the_fmu_content_is_part_of_the_run_key(tmp_path, monkeypatch):
    """Another FMU file at the same path, or a rebuilt bundled plant, never reuses the records
    of the old one (--resume would have mixed two plants in one map)."""
    from fmu_build import build
    from nwmr_cosim.claims.grid import ClaimsGrid, grid_jobs
    f = tmp_path / "plant.fmu"
    f.write_bytes(b"one")
    grid = ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("exact",), fmu=str(f)).validate()
    k1 = [j["key"] for j in grid_jobs(grid)]
    f.write_bytes(b"two")
    k2 = [j["key"] for j in grid_jobs(grid)]
    assert len(set(k1)) == len(k1) == 12 and not set(k1) & set(k2)
    bundled = ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("exact",)).validate()
    b1 = [j["key"] for j in grid_jobs(bundled)]
    monkeypatch.setattr(build, "source_digest", lambda: "0" * 64)
    assert not set(b1) & {j["key"] for j in grid_jobs(bundled)}


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["0", "2"])
def test_sigterm_stops_a_claims_map_cleanly(workers, tmp_path):
    """SIGTERM: one line, exit 130, workers shut down (no leaked semaphores), every record
    whole; before, the process died silently with the dask workers' semaphores leaked."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    out = tmp_path / "c"
    proc = subprocess.Popen([sys.executable, "-m", "nwmr_cosim.cli", "claims", "-o", str(out),
                             "--periods", "0.002", "0.001", "--workers", workers], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        t0 = time.monotonic()
        while not ((out / "runs.jsonl").exists() and (out / "runs.jsonl").read_bytes().count(b"\n") >= 2):
            assert proc.poll() is None and time.monotonic() - t0 < 120, proc.communicate()
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err
    assert "nwmr-cosim: interrupted" in err
    assert "Traceback" not in err and "leaked semaphore" not in err, err
    data = (out / "runs.jsonl").read_bytes()
    assert data.endswith(b"\n") and all(json.loads(x)["key"] for x in data.splitlines())


@pytest.mark.slow
def test_the_lock_is_held_while_the_map_files_are_written(tmp_path, monkeypatch):
    """Another command into DIR is refused until claims.json, claims.md, ... are all written
    (the lock was released before them, so a second claims call with another grid could write
    its claims.json between this one's claims.json and claims.md)."""
    from nwmr_cosim.claims import writer as claims_report
    from nwmr_cosim.claims.grid import ClaimsGrid
    from nwmr_cosim.claims.map import run_claims
    from nwmr_cosim.core.errors import UserError
    from nwmr_cosim.core.outputs import STAGING_DIR, output_lock
    real, seen = claims_report.write_outputs, []

    def probe(out, *a, **k):
        with pytest.raises(UserError, match="another nwmr-cosim command"):
            with output_lock(tmp_path / "c", "claims"):
                pass
        seen.append(out)
        return real(out, *a, **k)
    monkeypatch.setattr(claims_report, "write_outputs", probe)
    grid = ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("exact",))
    run_claims(grid, tmp_path / "c", workers=0, progress=False, figures=False)
    # written into DIR's staging folder, then switched in (issue 21 item 2), under the lock
    assert seen == [tmp_path / "c" / STAGING_DIR]
    assert (tmp_path / "c" / "claims.md").is_file() and not (tmp_path / "c" / STAGING_DIR).exists()


@pytest.mark.slow
def test_a_fifo_in_place_of_runs_jsonl_is_refused_not_waited_on(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path
    out = tmp_path / "c"
    out.mkdir()
    os.mkfifo(out / "runs.jsonl")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "claims", "-o", str(out), "--resume",
                        "--periods", "0.01", "--varrho", "0.1", "--sensing", "exact", "--workers", "0"],
                       env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "is a FIFO (named pipe); allowed: a regular file" in p.stderr
    assert _one_line(p.stderr)


@pytest.mark.slow
def test_resume_gives_the_same_claims_metrics_json(uninterrupted, tmp_path):
    """review r1: claims_metrics.json's key order depended on whether a record was run in this
    call or read back from runs.jsonl, so a resumed map differed from an uninterrupted one."""
    from nwmr_cosim.claims.map import run_claims
    grid, full = uninterrupted
    d = tmp_path / "c"
    run_claims(grid, d, workers=0, progress=False, stop_after=5, figures=False)
    run_claims(grid, d, workers=0, resume=True, progress=False, figures=False)
    assert (d / "claims_metrics.json").read_bytes() == (full / "claims_metrics.json").read_bytes()


def test_heat_map_cells_print_margins_as_claims_md_does():
    """review r1: the heat map printed a margin of -5.7e-07 m as "-0.000" (claims.md: -5.7e-05 cm),
    a second formatting of the same number."""
    from nwmr_cosim.claims.heatmaps import cell_text
    assert cell_text({"sim_holds": False, "sim_margin": -5.7e-07}, "m", 1.83) == "fails\n-5.7e-05\ng 1.83"
    assert cell_text({"sim_holds": True, "sim_margin": 0.0001}, "m", 0.5) == "holds\n+0.010\ng 0.50"
    assert cell_text({"sim_holds": False, "sim_margin": -math.inf}, "s", 4.6) == "fails\n-inf\ng 4.60"
    assert cell_text({"sim_holds": None, "sim_margin": None}, "s", 4.6).startswith("n/e\n")


@pytest.mark.slow
def test_a_scheduler_without_workers_is_one_line_exit_1(tmp_path, capsys):
    import logging
    import time
    from dask.distributed import LocalCluster
    d = tmp_path / "c"
    with LocalCluster(n_workers=0, processes=False, dashboard_address=None,
                      silence_logs=logging.CRITICAL) as cluster:
        t0 = time.monotonic()
        rc = main(["claims", "-o", str(d), "--periods", "0.01", "--varrho", "0.1", "--sensing",
                   "exact", "--scheduler", cluster.scheduler_address, "--connect-timeout", "1"])
        assert time.monotonic() - t0 < 30
    err = capsys.readouterr().err
    assert rc == 1 and "no workers joined within 1 s" in err and _one_line(err), err
    assert not (d / "runs.jsonl").exists()


# -- damaged runs.jsonl (issue 21, item 5) ------------------------------------------------------
def _set(k, v):
    def f(r):
        r[k] = v
        return r
    return f


def _drop(k):
    def f(r):
        r.pop(k)
        return r
    return f


def _metric(v):
    def f(r):
        r["metrics"]["y_e"]["rms"] = v
        return r
    return f


@pytest.mark.parametrize("damage,needle", [
    (_set("key", ["a"]), "key = ['a'] is not a run key"),                  # before: TypeError
    (_drop("status"), "status = None"),                                     # KeyError
    (_set("metrics", "abc"), "metrics = 'abc' is not a table"),             # TypeError
    (_drop("metrics"), "metrics = None"),                                   # KeyError
    (_set("status", "done"), "status = 'done'"),                            # kept
    (_metric(-1.0), "metrics.y_e.rms = -1.0"),                               # kept
    (_metric("0.1"), "metrics.y_e.rms = '0.1'"),                             # kept, then TypeError
    (_set("fail_time", -5), "fail_time = -5"),
    (_set("n_steps", 1.5), "n_steps = 1.5"),
    (_set("experiment", "load"), "experiment = 'load' is not that of the run its key"),
    (lambda r: [r], "a list, not a record"),
])
def test_a_damaged_record_is_refused_naming_file_and_line(uninterrupted, tmp_path, damage, needle):
    import copy

    from nwmr_cosim.claims.map import run_claims
    from nwmr_cosim.core.errors import UserError
    grid, full = uninterrupted
    d = tmp_path / "c"
    d.mkdir()
    lines = (full / "runs.jsonl").read_text().splitlines(keepends=True)
    lines[2] = json.dumps(damage(copy.deepcopy(json.loads(lines[2]))), sort_keys=True) + "\n"
    text = "".join(lines[:6]) + lines[6][:30]               # and a truncated last line
    (d / "runs.jsonl").write_text(text)
    with pytest.raises(UserError) as e:
        run_claims(grid, d, workers=0, resume=True, progress=False, figures=False)
    msg = str(e.value)
    assert "runs.jsonl' line 3: " in msg and needle in msg and "damaged" in msg, msg
    assert "\n" not in msg
    assert (d / "runs.jsonl").read_text() == text              # nothing changed
    assert not (d / "claims.json").exists()


@pytest.mark.slow
def test_native_runs_batched_in_one_c_call_give_the_records_of_one_run_a_call(tmp_path, monkeypatch):
    """A claims batch runs each controller's native runs several to a C call
    (whole_run.run_native_batch, issue 29); its records are those of one run a call bit for bit
    (the measured wall and CPU times apart; the failed runs in a batch: tests/test_closed_loop_fmu.py)."""
    from nwmr_cosim.claims import map as claims_map
    from nwmr_cosim.claims.grid import ClaimsGrid
    from nwmr_cosim.montecarlo import batches
    from nwmr_cosim.claims.run_records import RunStore

    def records(out, target_s):
        grid = ClaimsGrid(periods=(0.01, 0.005), varrho=(0.1,), backend="native")
        with monkeypatch.context() as mp:
            mp.setattr(batches, "SEQUENTIAL_BATCH_SECONDS", target_s)
            claims_map.run_claims(grid, out, workers=0, progress=False, figures=False)
        recs = RunStore(out / "runs.jsonl").load()
        return {k: {f: v for f, v in r.items() if f not in ("wall_time_s", "cpu_time_s")}
                for k, r in recs.items()}

    calls, fn = [], claims_map.run_native_batch
    monkeypatch.setattr(claims_map, "run_native_batch", lambda scs, *a: calls.append(len(scs)) or fn(scs, *a))
    one = records(tmp_path / "one", 0.0)              # one job a batch: each run alone
    assert not calls
    big = records(tmp_path / "big", 1e9)
    assert calls and max(calls) > 2
    assert big == one and len(one) == 48
