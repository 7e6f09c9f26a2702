"""Issue 12, the sweep side: a resume never drops or mixes rows, the store carries its config's
identity, environment failures are never recorded as results, a --scheduler that is not dask
(or has no workers) gives one line within a timeout, a full disk gives one line and whole
files, a continuous distribution on `duration` is refused at load."""

import errno
import json
import os
import socket
import threading
import time

import pytest

from nwmr_cosim.sim import runner
from nwmr_cosim.cli import main
from nwmr_cosim.core.errors import EnvironmentFailure, UserError
from nwmr_cosim.montecarlo.result_store import ResultWriter
from nwmr_cosim.montecarlo.sweep import config_from_dict, load_config, read_results, run_sweep
from sweep_configs import sweep_toml, without_wall_time as _key

CONFIG = sweep_toml(samples=3, seed=5)


@pytest.fixture
def config_path(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(CONFIG)
    return p


def _one_line_error(capsys, argv, rc_expected, *needles):
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("nwmr-cosim:")]
    assert rc == rc_expected, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], err
    return lines[0]


@pytest.fixture
def reference(config_path, tmp_path):
    out = tmp_path / "ref"
    run_sweep(load_config(config_path), out, scheduler="sequential", progress=False, figures=False)
    return read_results(out / "results.csv")[0]


# -- 1. a resume never drops a recorded row ------------------------------------------------------
@pytest.mark.slow
def test_resume_with_fewer_samples_is_refused_and_keeps_every_row(config_path, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["sweep", str(config_path), "-o", str(out), "--workers", "0"]) == 0
    before = (out / "results.csv").read_bytes()
    assert len(before.splitlines()) == 1 + 3 * 2
    capsys.readouterr()
    _one_line_error(capsys, ["sweep", str(config_path), "-o", str(out), "--workers", "0",
                             "--resume", "--samples", "2"], 2, "holds 3 samples", "--samples >= 3")
    assert (out / "results.csv").read_bytes() == before


# -- 2. the store's identity ---------------------------------------------------------------------
def test_resume_without_a_matching_identity_is_refused(config_path, tmp_path):
    cfg = load_config(config_path, backend="python")     # a chosen backend has a token
    out = tmp_path / "o"
    run_sweep(cfg, out, scheduler="sequential", progress=False, figures=False, stop_after=1)
    ident = out / "sweep_config.json"
    doc = json.loads(ident.read_text())
    assert doc["token"] == cfg.token() and doc["config"]["seed"] == 5
    csv_before = (out / "results.csv").read_bytes()
    other = load_config(config_path)
    other.seed = 999
    # deleted identity: refused, for the same and for another seed; nothing re-created
    ident.unlink()
    for c in (cfg, other):
        with pytest.raises(UserError, match="sweep_config.json' is missing"):
            run_sweep(c, out, scheduler="sequential", progress=False, figures=False, resume=True)
    assert not ident.exists()
    # corrupt identity: refused and left as it is
    ident.write_text('{"config": {"seed": 5')
    with pytest.raises(UserError, match="cannot be read"):
        run_sweep(other, out, scheduler="sequential", progress=False, figures=False, resume=True)
    assert ident.read_text() == '{"config": {"seed": 5'
    assert (out / "results.csv").read_bytes() == csv_before
    # another config's identity with no results yet: a fresh sweep does not take it over
    out2 = tmp_path / "o2"
    out2.mkdir()
    (out2 / "sweep_config.json").write_text(json.dumps(doc))
    with pytest.raises(UserError, match="different sweep config.*seed"):
        run_sweep(other, out2, scheduler="sequential", progress=False, figures=False)
    assert json.loads((out2 / "sweep_config.json").read_text()) == doc
    assert not (out2 / "results.csv").exists()


@pytest.mark.slow
def test_resume_with_another_plant_fmu_at_the_same_path_is_refused(tmp_path, capsys):
    """review r1: the identity named the FMU by path only, so another file at that path (or a
    rebuilt bundled plant) added its rows to the old plant's."""
    import shutil
    from nwmr_cosim.fmi.plant import bundled_fmu
    fmu = tmp_path / "plant.fmu"
    shutil.copy(bundled_fmu(2), fmu)
    cfg = tmp_path / "s.toml"
    cfg.write_text('fmu = "plant.fmu"\n' + CONFIG)
    out = tmp_path / "o"
    assert main(["sweep", str(cfg), "-o", str(out), "--workers", "0", "--samples", "1"]) == 0
    capsys.readouterr()
    with open(fmu, "ab") as fh:              # another file at the same path (zip still valid)
        fh.write(b"\0" * 16)
    rows_before = (out / "results.csv").read_bytes()
    _one_line_error(capsys, ["sweep", str(cfg), "-o", str(out), "--workers", "0", "--resume"], 2,
                    "plant FMU", "content differs")
    assert (out / "results.csv").read_bytes() == rows_before


def test_the_identity_is_written_before_the_first_row(config_path, tmp_path, monkeypatch):
    cfg = load_config(config_path)
    seen = []
    orig = ResultWriter.write

    def spy(self, values):
        seen.append((tmp_path / "o" / "sweep_config.json").exists())
        return orig(self, values)
    monkeypatch.setattr(ResultWriter, "write", spy)
    run_sweep(cfg, tmp_path / "o", scheduler="sequential", progress=False, figures=False)
    assert seen and all(seen)


# -- 3. environment failures are not results -----------------------------------------------------
@pytest.mark.slow
def test_an_fmu_that_cannot_be_loaded_on_the_worker_stops_the_sweep(config_path, tmp_path,
                                                                     monkeypatch, capsys, reference):
    calls = {"n": 0}
    real = runner.master_for

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] > 1:               # the main process's check passes, the "worker" cannot
            raise UserError("the plant FMU cache /nope cannot be written (Read-only file system)")
        return real(*a, **k)
    runner.release_master()
    monkeypatch.setattr(runner, "master_for", flaky)
    out = tmp_path / "o"
    line = _one_line_error(capsys, ["sweep", str(config_path), "-o", str(out), "--workers", "0"],
                           1, "worker", "pid", "cannot be written")
    assert "loading the plant FMU failed" in line
    rows, _ = read_results(out / "results.csv")
    assert rows == []                        # nothing recorded as "failed"
    monkeypatch.setattr(runner, "master_for", real)
    assert main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--resume"]) == 0
    assert _key(read_results(out / "results.csv")[0]) == _key(reference)


@pytest.mark.slow
def test_a_dask_worker_with_an_unwritable_fmu_cache_records_nothing(config_path, tmp_path,
                                                                    capsys, reference):
    import logging
    from dask.distributed import LocalCluster
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = tmp_path / "o"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.CRITICAL,
                      env={"NWMR_COSIM_CACHE": str(blocker / "cache")}) as cluster:
        _one_line_error(capsys, ["sweep", str(config_path), "-o", str(out), "--scheduler",
                                 cluster.scheduler_address], 1, "worker", "NWMR_COSIM_CACHE")
    assert read_results(out / "results.csv")[0] == []
    assert main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--resume"]) == 0
    assert _key(read_results(out / "results.csv")[0]) == _key(reference)


@pytest.mark.slow
@pytest.mark.parametrize("batch", ["one run a call", "batch fails"])
def test_an_os_error_during_a_run_is_not_a_result(config_path, tmp_path, monkeypatch, capsys,
                                                  reference, batch):
    """review r1: an OSError in the middle of a run (too many open files, the worker's temp
    folder full) is the machine's failure: it was recorded as the run's "failed" row, which
    --resume never retries. Native runs go several to a C call (tasks._batched) and take the
    one-run path when that does not give them: the error is met on that path, whether the batch
    was not tried or failed itself."""
    from nwmr_cosim.montecarlo import tasks
    if batch == "one run a call":
        monkeypatch.setattr(tasks, "_batched", lambda cfg, drawn, items: {})
    else:
        def broken(*a, **k):
            raise OSError(24, "Too many open files")
        monkeypatch.setattr(tasks, "run_native_batch", broken)
    real, calls = runner.run_one_row, []      # what a sweep calls for each run not batched

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise OSError(24, "Too many open files")
        return real(*a, **k)
    monkeypatch.setattr(runner, "run_one_row", flaky)
    out = tmp_path / "o"
    _one_line_error(capsys, ["sweep", str(config_path), "-o", str(out), "--workers", "0"], 1,
                    "Too many open files")
    rows, _ = read_results(out / "results.csv")
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
    monkeypatch.setattr(runner, "run_one_row", real)
    assert main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--resume"]) == 0
    assert _key(read_results(out / "results.csv")[0]) == _key(reference)


def test_a_sample_own_fmu_error_stays_a_result(tmp_path):
    doc = {"base": "offset", "samples": 1, "seed": 1, "controllers": ["CKC"],
           "scenario": {"duration": 0.2},
           "distributions": [{"key": "plant.I0", "dist": "choice", "values": [1e-6], "unit": "kg.m2"}]}
    out = run_sweep(config_from_dict(doc), tmp_path / "o", scheduler="sequential", progress=False,
                    figures=False)
    [row] = read_results(tmp_path / "o" / "results.csv")[0]
    assert out.failed_this_call == 1 and row["status"] == "failed" and "non-finite" in row["reason"]


# -- 4. schedulers that are not dask, or have no workers -----------------------------------------
class _FakeServer:
    """A TCP server on 127.0.0.1 that accepts and then says `greeting` (or nothing), or
    answers like an HTTP server once it has read a request."""

    def __init__(self, kind):
        self.kind = kind
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.stop = threading.Event()
        self.conns = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while not self.stop.is_set():
            try:
                c, _ = self.sock.accept()
            except OSError:
                continue
            self.conns.append(c)
            if self.kind == "ssh":
                c.sendall(b"SSH-2.0-OpenSSH_9.6p1 Ubuntu-3ubuntu13\r\n")
            elif self.kind == "http":
                c.settimeout(0.2)
                try:
                    if c.recv(4096):
                        c.sendall(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n")
                except OSError:
                    pass

    def close(self):
        self.stop.set()
        self.thread.join(2)
        for c in self.conns:
            c.close()
        self.sock.close()


@pytest.mark.parametrize("kind", [pytest.param("silent", marks=pytest.mark.slow),
                                  pytest.param("http", marks=pytest.mark.slow), "ssh"])
def test_a_scheduler_port_that_does_not_speak_dask_is_one_line_exit_2(kind, config_path, tmp_path,
                                                                      capsys):
    srv = _FakeServer(kind)
    try:
        t0 = time.monotonic()
        _one_line_error(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"),
                                 "--scheduler", f"tcp://127.0.0.1:{srv.port}",
                                 "--connect-timeout", "1"], 2, f"127.0.0.1:{srv.port}")
        assert time.monotonic() - t0 < 30
    finally:
        srv.close()
    assert not (tmp_path / "o" / "results.csv").exists()      # nothing started


def test_nothing_listening_is_one_line_exit_2(config_path, tmp_path, capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    _one_line_error(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"), "--scheduler",
                             f"tcp://127.0.0.1:{port}", "--connect-timeout", "1"], 2,
                    "cannot connect")


@pytest.mark.slow
def test_a_scheduler_without_workers_is_one_line_exit_1(config_path, tmp_path, capsys):
    import logging
    from dask.distributed import LocalCluster
    with LocalCluster(n_workers=0, processes=False, dashboard_address=None,
                      silence_logs=logging.CRITICAL) as cluster:
        t0 = time.monotonic()
        _one_line_error(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"),
                                 "--scheduler", cluster.scheduler_address, "--connect-timeout", "1"],
                        1, "no workers joined within 1 s")
        assert time.monotonic() - t0 < 30


def test_connect_timeout_is_checked(config_path, tmp_path, capsys):
    _one_line_error(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"),
                             "--connect-timeout", "0"], 2, "--connect-timeout = 0")


# -- 9. disk full --------------------------------------------------------------------------------
@pytest.mark.slow
def test_disk_full_during_a_sweep_is_one_line_and_the_rows_stay_whole(config_path, tmp_path,
                                                                      monkeypatch, capsys, reference):
    out = tmp_path / "o"
    count = {"n": 0}
    # the 4th write (header + 2 rows, then the disk is full) puts half a line on disk before
    # failing, as a real short write can: the writer must cut it back off
    import nwmr_cosim.montecarlo.result_store as store
    real_write = store._os_write

    def os_write(fd, data):
        count["n"] += 1
        if count["n"] == 4:
            real_write(fd, data[:10])
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)
    monkeypatch.setattr(store, "_os_write", os_write)
    _one_line_error(capsys, ["sweep", str(config_path), "-o", str(out), "--workers", "0"], 1,
                    "results.csv", "No space left on device", "--resume")
    monkeypatch.setattr(store, "_os_write", real_write)
    raw = (out / "results.csv").read_bytes()
    assert raw.endswith(b"\n") and len(raw.splitlines()) == 3     # header + 2 whole rows
    rows, ignored = read_results(out / "results.csv")
    assert ignored == 0 and _key(rows) == _key(reference[:2])
    assert main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--resume"]) == 0
    assert _key(read_results(out / "results.csv")[0]) == _key(reference)


@pytest.mark.slow
def test_disk_full_while_writing_the_summary(config_path, tmp_path, disk_full_at, capsys):
    disk_full_at("summary.json")
    out = tmp_path / "o"
    _one_line_error(capsys, ["sweep", str(config_path), "-o", str(out), "--workers", "0"], 1,
                    "summary.json", "No space left on device")
    assert len(read_results(out / "results.csv")[0]) == 6
    assert not (out / "summary.json").exists()
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


# -- 9. a plant FMU that cannot be loaded --------------------------------------------------------
def _broken_fmu(tmp_path, how):
    import zipfile
    from nwmr_cosim.fmi.plant import bundled_fmu
    src = bundled_fmu(2)
    dst = tmp_path / f"plant_{how}.fmu"
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item)
            if item.filename.startswith("binaries/"):
                if how == "nobinary":
                    continue
                if item.filename.endswith((".so", ".dll", ".dylib")):
                    data = b"\x7fELF this is not a shared library"
            zo.writestr(item, data)
    return dst


@pytest.mark.parametrize("how", ["nobinary", "garbage"])
def test_an_unloadable_plant_fmu_is_one_line(how, tmp_path, capsys):
    import os
    fmu = _broken_fmu(tmp_path, how)
    cwd = os.getcwd()
    _one_line_error(capsys, ["run", "offset", "--duration", "0.1", "--no-plots", "--fmu", str(fmu),
                             "-o", str(tmp_path / "run")], 2, str(fmu))
    cfg = tmp_path / "s.toml"
    # TOML: top-level keys come before the tables
    cfg.write_text(f'fmu = "{fmu}"\n' + CONFIG)
    _one_line_error(capsys, ["sweep", str(cfg), "-o", str(tmp_path / "sw"), "--workers", "0"], 2,
                    str(fmu))
    assert not (tmp_path / "run" / "metrics.json").exists()
    assert os.getcwd() == cwd        # fmpy's failed load chdirs into a directory that is removed


# -- 10. duration cannot be a continuous distribution --------------------------------------------
@pytest.mark.parametrize("dist", [{"dist": "uniform", "low": 1.0, "high": 2.0},
                                  {"dist": "normal", "mean": 1.0, "std": 0.1},
                                  {"dist": "truncnormal", "mean": 1.0, "std": 0.1, "low": 0.5,
                                   "high": 1.5}])
def test_a_continuous_duration_is_refused_at_load(dist):
    doc = {"base": "offset", "samples": 2, "seed": 1,
           "distributions": [{"key": "duration", "unit": "s", **dist}]}
    with pytest.raises(UserError, match=r"distributions\[0\]\.dist = '\w+' is refused for 'duration'"):
        config_from_dict(doc)
    doc["distributions"] = [{"key": "duration", "unit": "s", "dist": "choice", "values": [1.0, 2.0]}]
    assert config_from_dict(doc).keys == ["duration"]


def test_environment_failure_is_not_a_user_error():
    assert not issubclass(EnvironmentFailure, UserError)


# -- 9. SIGTERM and Ctrl-C -----------------------------------------------------------------------
def _start_cli(args, tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    return subprocess.Popen([sys.executable, "-m", "nwmr_cosim.cli", *args], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _wait_rows(path, n, proc, limit=120):
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit:
        if path.exists() and len(path.read_bytes().splitlines()) >= 1 + n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    raise AssertionError("no rows appeared")


LONG = CONFIG.replace("samples = 3", "samples = 400").replace("duration = 0.3", "duration = 1.0")


@pytest.mark.slow
@pytest.mark.parametrize("sig,workers", [("SIGTERM", "0"), ("SIGTERM", "1"), ("SIGINT", "1")])
def test_sigterm_and_ctrl_c_stop_cleanly(sig, workers, tmp_path):
    import os
    import signal
    cfg = tmp_path / "long.toml"
    cfg.write_text(LONG)
    out = tmp_path / "o"
    proc = _start_cli(["sweep", str(cfg), "-o", str(out), "--workers", workers], tmp_path)
    try:
        _wait_rows(out / "results.csv", 4, proc)
        # Ctrl-C goes to the terminal's whole process group (the workers too); SIGTERM to one
        if sig == "SIGINT":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err
    assert "nwmr-cosim: interrupted" in err
    assert "Traceback" not in err and "leaked semaphore" not in err and "KeyboardInterrupt" not in err, err
    rows, ignored = read_results(out / "results.csv")
    assert ignored == 0 and len(rows) >= 4
    assert all(r["status"] in ("ok", "failed") for r in rows)


# -- 8 (part). no extracted FMU directories left behind ------------------------------------------
@pytest.mark.slow
def test_a_dask_sweep_leaves_no_extracted_fmus_in_the_temp_folder(config_path, tmp_path):
    """Issue 12 item 8: `nwmr-cosim sweep --workers 2` left 1 + K extracted FMU directories in
    the temp folder (the main process's and each dask worker's cached Master); nothing at all
    is left (the one dask sweep of the suite that checks TMPDIR)."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), TMPDIR=str(tmp))
    r = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "sweep", str(config_path), "-o",
                        str(tmp_path / "o"), "--workers", "2"], env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    left = [p.name for p in tmp.iterdir() if p.name != "dask-scratch-space"]
    assert left == [], left          # before: 1 + K fmpy extraction directories per sweep


@pytest.mark.slow
@pytest.mark.parametrize("name", ["results.csv", "sweep_config.json"])
def test_a_fifo_in_place_of_a_store_file_is_refused_not_waited_on(name, config_path, tmp_path):
    """review r1: the store files were read with read_bytes / read_text, which block forever
    on a FIFO; refused like a FIFO scenario file."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    out = tmp_path / "o"
    out.mkdir()
    if name == "results.csv":
        run_sweep(load_config(config_path), out, scheduler="sequential", progress=False, figures=False)
        (out / name).unlink()
    os.mkfifo(out / name)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "sweep", str(config_path), "-o",
                        str(out), "--workers", "0", "--resume"], env=env, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "is a FIFO (named pipe); allowed: a regular file" in p.stderr
    assert "Traceback" not in p.stderr and p.stderr.count("nwmr-cosim:") == 1


@pytest.mark.parametrize("k", ["-1", "100000"])
def test_workers_out_of_range_is_one_line(k, config_path, tmp_path, capsys):
    """review r1: --workers 100000 started that many local processes (claims refuses > 256)."""
    _one_line_error(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"), "--workers", k],
                    2, f"--workers = {k} is out of range; allowed: an integer in [0, 256]")
    assert not (tmp_path / "o" / "results.csv").exists()


def test_a_bad_fmu_is_exactly_one_line_on_stderr(tmp_path, capsys):
    """review r1: an FMU refused before any work printed an empty progress bar above the one
    line (the other tests count only the lines that start with "nwmr-cosim:")."""
    (tmp_path / "garbage.fmu").write_text("not a zip")
    cfg = tmp_path / "s.toml"
    cfg.write_text('fmu = "garbage.fmu"\n' + CONFIG)
    assert main(["sweep", str(cfg), "-o", str(tmp_path / "o"), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("nwmr-cosim: error: FMU") and "cannot be read" in err, err


# -- review f1: the bar's unit, a lock that cannot be created, a native build on a worker ----------
def test_the_progress_bar_names_its_unit():
    import io
    from nwmr_cosim.montecarlo.progress import Progress
    assert "3/10 samples |" in Progress(10, 3, stream=io.StringIO()).line()
    assert "3/10 runs |" in Progress(10, 3, stream=io.StringIO(), unit="runs").line()


def test_claims_shows_runs_not_samples(tmp_path, monkeypatch, capsys):
    """The claims bar counted runs but called them samples."""
    from nwmr_cosim.claims import map as claims
    from nwmr_cosim.claims.grid import ClaimsGrid
    grid = ClaimsGrid(periods=(0.01,), varrho=(0.1,), sensing=("exact",))
    monkeypatch.setattr(claims, "run_job", lambda job: {"lost": "skipped by the test"})
    claims.run_claims(grid, tmp_path / "c", workers=0, progress=True, figures=False)
    err = capsys.readouterr().err
    assert "12/12 runs |" in err and "samples" not in err, err


@pytest.mark.parametrize("err, exc", [(errno.ENOSPC, EnvironmentFailure), (errno.EIO, EnvironmentFailure),
                                      (errno.EACCES, UserError), (errno.EROFS, UserError)])
def test_a_lock_file_that_cannot_be_created(err, exc, tmp_path, monkeypatch):
    """Disk full is the machine's (exit 1); a directory the user cannot write is theirs (2)."""
    import builtins
    from nwmr_cosim.core import outputs
    real = builtins.open

    def failing(path, *a, **k):
        if str(path).endswith(outputs.LOCK_FILE):
            raise OSError(err, os.strerror(err), str(path)) if err not in (errno.EACCES,) \
                else PermissionError(err, os.strerror(err), str(path))
        return real(path, *a, **k)
    monkeypatch.setattr(builtins, "open", failing)
    with pytest.raises(exc, match="cannot be locked: " + os.strerror(err)) as info:
        with outputs.output_lock(tmp_path, "sweep"):
            pass
    assert type(info.value) is exc


def test_disk_full_at_the_lock_is_exit_1(config_path, tmp_path, monkeypatch, capsys):
    import builtins
    from nwmr_cosim.core import outputs
    real = builtins.open

    def failing(path, *a, **k):
        if str(path).endswith(outputs.LOCK_FILE):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, *a, **k)
    monkeypatch.setattr(builtins, "open", failing)
    _one_line_error(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"), "--workers", "0"],
                    1, "cannot be locked", "No space left")


NATIVE_CONFIG = """
base = "offset"
controllers = ["RSMKC"]
samples = 4
seed = 3
backend = "native"

[scenario]
duration = 0.2

[[distributions]]
key = "gains.RSMKC.switching"
dist = "choice"
values = ["sgn", "sat"]
unit = "1"
"""


@pytest.fixture
def native_cache(tmp_path, monkeypatch):
    from nwmr_cosim.fmi import plant
    from nwmr_cosim.sim import whole_run as closed_loop_fmu
    from nwmr_cosim.sim import native_controllers as native_backend
    monkeypatch.setattr(plant, "native_cache_dir", lambda: tmp_path / "native_cache")
    native_backend._BUILT.clear()
    closed_loop_fmu._BUILT.clear()          # the whole-run FMUs live in the same cache
    yield tmp_path / "native_cache"
    runner.release_master()
    native_backend.release_all()
    native_backend._BUILT.clear()
    closed_loop_fmu.release_all()
    closed_loop_fmu._BUILT.clear()


@pytest.mark.slow
def test_a_native_build_failure_on_a_worker_is_not_a_result(tmp_path, monkeypatch, capsys,
                                                            native_cache):
    """review f1: the main process builds the base scenario's controller FMU; a sample whose
    drawn `switching` needs another build, which fails on the worker (no gcc), was recorded as
    an "invalid run" row that --resume never retried."""
    import fmu_build.loop_fmu as fbl
    import fmu_build.sampled_fmu as fbn
    from fmu_build.build import BuildError
    cfgp = tmp_path / "n.toml"
    cfgp.write_text(NATIVE_CONFIG)
    cfg = load_config(cfgp)
    from nwmr_cosim.montecarlo.config import draw_sample
    draws = [draw_sample(cfg, i)["gains.RSMKC.switching"] for i in range(cfg.samples)]
    assert set(draws) == {"sgn", "sat"}, draws            # both choices are drawn
    def no_gcc(real):
        built = []

        def build(*a, **k):
            built.append(1)
            if len(built) > 1:        # the main process's build passes, the "worker" has no gcc
                raise BuildError("gcc: command not found")
            return real(*a, **k)
        return build
    real, real_loop = fbn.build_native_fmu, fbl.build_closed_loop_fmu
    monkeypatch.setattr(fbn, "build_native_fmu", no_gcc(real))
    # --backend native runs through the whole-run FMU (closed_loop_fmu), built the same way
    monkeypatch.setattr(fbl, "build_closed_loop_fmu", no_gcc(real_loop))
    out = tmp_path / "o"
    line = _one_line_error(capsys, ["sweep", str(cfgp), "-o", str(out), "--workers", "0"], 1,
                           "worker", "pid", "gcc: command not found")
    assert "building a controller FMU" in line
    rows, _ = read_results(out / "results.csv")
    assert all(r["status"] == "ok" for r in rows) and len(rows) < cfg.samples
    monkeypatch.setattr(fbn, "build_native_fmu", real)
    monkeypatch.setattr(fbl, "build_closed_loop_fmu", real_loop)
    assert main(["sweep", str(cfgp), "-o", str(out), "--workers", "0", "--resume"]) == 0
    rows, _ = read_results(out / "results.csv")
    assert len(rows) == cfg.samples and all(r["status"] == "ok" for r in rows)


@pytest.mark.slow
def test_a_trace_failure_of_the_sample_own_values_stays_a_result(tmp_path, monkeypatch,
                                                                 native_cache):
    """The other side: a sample whose values cannot be traced is that sample's result."""
    from nwmr_cosim.export import codegen
    cfgp = tmp_path / "n.toml"
    cfgp.write_text(NATIVE_CONFIG)
    cfg = load_config(cfgp)
    real = codegen.trace_controller

    def picky(name, choices, full=None):
        if dict(choices).get("switching") == "sat":
            raise UserError(f"--backend native: controller {name} cannot be traced to C (test)")
        return real(name, choices, full)
    monkeypatch.setattr(codegen, "trace_controller", picky)
    out = tmp_path / "o"
    run_sweep(cfg, out, scheduler="sequential", progress=False, figures=False)
    rows, _ = read_results(out / "results.csv")
    assert len(rows) == cfg.samples
    failed = [r for r in rows if r["status"] != "ok"]
    assert failed and all("cannot be traced" in r["reason"] for r in failed)
