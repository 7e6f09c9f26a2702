"""Issue 28, items 11-15: every failure of a command is one line with the right exit code and
no traceback: a dask scheduler lost mid-study, a full disk or a closed standard stream, a user
controller file that raises a BaseException, calls sys.exit or os._exit or returns NaN, and a
Ctrl-C during the command's first imports.

Each command runs as a real subprocess (`python -m nwmr_cosim.cli`), so what is checked is what
a user's terminal shows.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dask_procs import ROOT, Procs, env_with
from sweep_configs import sweep_toml


def cli(args, tmp, *, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=300, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", *map(str, args)], cwd=tmp,
                          stdout=stdout, stderr=stderr, timeout=timeout, text=True,
                          env=env or env_with(TMPDIR=tmp), **kw)


def one_line(err, *needles):
    """The stderr of a failed command: no traceback, and its last line is the command's own."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("nwmr-cosim:")]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# ---- item 11: a scheduler killed mid-study ---------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("command", ["sweep", "claims"])
def test_a_scheduler_killed_mid_study_is_one_line_exit_1(tmp_path, command):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(sweep_toml(400, 3, controllers=("CKC",), duration=2.0))
    out = tmp_path / "out"
    with Procs(tmp_path) as procs:
        addr = procs.scheduler()
        procs.worker(addr, name="w1")
        procs.wait_workers(addr, 1)
        # --backend python: the default native backend would first build its FMUs (minutes on a
        # loaded machine with an empty cache), and the scheduler must die mid-study, not before
        args = (["sweep", cfg, "--backend", "python"] if command == "sweep" else
                ["claims", "--periods", "0.01", "0.02", "0.05", "--varrho", "0.02", "0.04", "0.08",
                 "--sensing", "exact", "encoder", "--backend", "python"])
        errf = open(tmp_path / "err.txt", "w")
        p = subprocess.Popen([sys.executable, "-m", "nwmr_cosim.cli", *map(str, args), "-o",
                              str(out), "--scheduler", addr], cwd=tmp_path, stdout=subprocess.DEVNULL,
                             stderr=errf, env=env_with(TMPDIR=tmp_path), text=True)
        errf.close()
        store = out / ("results.csv" if command == "sweep" else "runs.jsonl")
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            if store.exists() and len(store.read_bytes().splitlines()) >= 3:
                break
            time.sleep(0.05)
        assert p.poll() is None, (tmp_path / "err.txt").read_text()
        sched = procs.procs[0]
        os.killpg(sched.pid, signal.SIGKILL)
        t0 = time.monotonic()
        rc = p.wait(timeout=120)
        waited = time.monotonic() - t0
    err = (tmp_path / "err.txt").read_text()
    assert rc == 1, err
    one_line(err, "scheduler", "--resume")
    assert waited < 60, waited          # bounded: the loss is seen, not waited out for ever
    assert store.exists()               # what was recorded stays


# ---- item 13: standard streams ------------------------------------------------------------

@pytest.mark.slow       # a whole CLI sweep with its summary figure: about 3 s of CPU
def test_sweep_with_stderr_closed_runs_to_the_end(tmp_path):
    """`nwmr-cosim sweep ... 2>&-`: Python starts with sys.stderr None."""
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(sweep_toml(3, 3, controllers=("CKC",), duration=0.2))
    cmd = (f"{sys.executable} -m nwmr_cosim.cli sweep '{cfg}' -o '{tmp_path / 'o'}' "
           "--workers 0 2>&-")
    p = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, capture_output=True, text=True,
                       timeout=300, env=env_with(TMPDIR=tmp_path))
    assert p.returncode == 0, p.stdout
    rows = (tmp_path / "o" / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 3, rows          # header + 3 samples x 1 controller
    assert (tmp_path / "o" / "summary.json").exists()


@pytest.mark.slow       # a whole CLI sweep with its summary figure: about 3 s of CPU
def test_sweep_into_a_closed_pipe_is_one_line(tmp_path):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(sweep_toml(2, 3, controllers=("CKC",), duration=0.2))
    r, w = os.pipe()
    os.close(r)                               # the reader is gone (`| true`)
    try:
        p = cli(["sweep", cfg, "-o", tmp_path / "o", "--workers", "0"], tmp_path, stdout=w)
    finally:
        os.close(w)
    assert p.returncode == 1, p.stderr
    one_line(p.stderr, "standard output")
    assert (tmp_path / "o" / "summary.json").exists()    # the results were written first


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this machine")
@pytest.mark.parametrize("args", [["build-fmu", "-o", "fmus"],
                                  ["export-controller", "CKC", "-o", "c.fmu"]])
def test_stdout_on_a_full_device_is_one_line(tmp_path, args):
    with open("/dev/full", "w") as full:
        p = cli(args, tmp_path, stdout=full)
    assert p.returncode == 1, p.stderr
    one_line(p.stderr, "standard output", "No space left")


# ---- item 12: a full disk --------------------------------------------------------------------

@pytest.fixture
def full_disk(tmp_path):
    """A 16 KiB tmpfs: a real file system that fills up (needs root and mount; skips otherwise)."""
    d = tmp_path / "small"
    d.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(d)],
                       capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {p.stderr.strip() or p.returncode}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


@pytest.mark.parametrize("args", [["build-fmu", "-o", "{d}/fmus"],
                                  # the whole analysis runs before its first write (about 15 s)
                                  pytest.param(["analyze", "-o", "{d}/an"], marks=pytest.mark.slow),
                                  ["export-controller", "CKC", "--backend", "native",
                                   "-o", "{d}/CKC.fmu"]])
def test_a_full_disk_is_one_line_exit_1(tmp_path, full_disk, args):
    p = cli([a.format(d=full_disk) for a in args], tmp_path)
    assert p.returncode == 1, p.stderr
    one_line(p.stderr, "No space left", str(full_disk))


def test_a_full_temporary_folder_is_not_blamed_on_the_output(tmp_path, full_disk):
    p = cli(["export-controller", "CKC", "--backend", "native", "-o", tmp_path / "CKC.fmu"],
            tmp_path, env=env_with(TMPDIR=full_disk))
    assert p.returncode == 1, p.stderr
    line = one_line(p.stderr)
    assert "TMPDIR" in line or "temporary" in line, line
    assert "output" not in line.split(":")[1], line
    assert not (tmp_path / "CKC.fmu").exists()


# ---- item 14: user controller files ----------------------------------------------------------

KANAYAMA = ROOT / "examples" / "kanayama_torque.py"


def _user_file(tmp_path, body, where):
    """examples/kanayama_torque.py with `body` run at `where` ("import" or "step")."""
    src = KANAYAMA.read_text()
    if where == "import":
        src = src + "\n" + body + "\n"
    else:
        src = src.replace("    def step(self, t, x, y, phi, v, omega, ref):\n",
                          "    def step(self, t, x, y, phi, v, omega, ref):\n"
                          + "".join(f"        {ln}\n" for ln in body.splitlines()))
    f = tmp_path / "mine.py"
    f.write_text("import os, sys\n" + src)
    return f


@pytest.mark.slow
@pytest.mark.parametrize("where,body,needle", [
    ("import", "sys.exit(3)", "SystemExit(3)"),
    ("step", "sys.exit(3)", "SystemExit(3)"),
    ("import", "class Stop(BaseException):\n    pass\nraise Stop('no')", "Stop(no)"),
    ("step", "class Stop(BaseException):\n    pass\nraise Stop('no')", "Stop(no)"),
    ("step", "os._exit(4)", "os._exit(4)"),
    ("step", "return float('nan'), 0.0", "non-finite"),
])
def test_a_user_controller_that_ends_the_process_or_returns_nan_is_one_line_exit_2(
        tmp_path, where, body, needle):
    f = _user_file(tmp_path, body, where)
    out = tmp_path / "K.fmu"
    p = cli(["export-controller", f"{f}:KanayamaTorque", "--backend", "native", "-o", out],
            tmp_path)
    assert p.returncode == 2, p.stderr
    one_line(p.stderr, needle)
    assert not out.exists()
    assert not [n for n in os.listdir(tmp_path) if n.startswith("nwmr_job_")]


# ---- item 15: Ctrl-C during the first imports ------------------------------------------------

@pytest.mark.slow
def test_ctrl_c_in_the_first_instants_is_one_line(tmp_path):
    """SIGINT at 20 instants from 0.2 to 0.6 s after the start of `nwmr-cosim analyze` (the
    command's imports: numpy, python-control; before 0.2 s the interpreter's own start-up,
    site-packages' .pth files, may still be running, which is not this project's code):
    never a traceback, exit 130 and one line."""
    import random
    rng = random.Random(15)
    for k in range(20):
        p = subprocess.Popen([sys.executable, "-m", "nwmr_cosim.cli", "analyze", "-o",
                              str(tmp_path / f"a{k}")], cwd=tmp_path, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env=env_with(TMPDIR=tmp_path))
        time.sleep(0.2 + 0.4 * rng.random())
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        assert "Traceback" not in err, (k, err)
        if p.returncode != 0:
            # 130, or death by SIGINT (-2: what a shell shows as 130 too) when the signal comes
            # during the interpreter's exit, after the command's own line
            assert p.returncode in (130, -signal.SIGINT), (k, p.returncode, err)
            assert err.strip().splitlines()[-1] == "nwmr-cosim: interrupted", (k, err)


@pytest.mark.exhaustive
@pytest.mark.slow
def test_ctrl_c_while_numpy_loads_never_crashes(tmp_path):
    """CI saw exit -11 (SIGSEGV) for a Ctrl-C 0.21 s after the start of `export-container`:
    the KeyboardInterrupt was raised inside numpy's C import (the parser's modules), about 1 in
    50 such Ctrl-Cs here. The command now keeps its first handler (one line, exit 130) until
    those modules are loaded. 60 Ctrl-Cs over 0.15 to 0.30 s, where the imports run."""
    import random
    rng = random.Random(29)
    for k in range(60):
        p = subprocess.Popen([sys.executable, "-m", "nwmr_cosim.cli", "export-container", "offset",
                              "-o", str(tmp_path / f"e{k}" / "x.fmu")], cwd=tmp_path,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env=env_with(TMPDIR=tmp_path), start_new_session=True)
        time.sleep(0.15 + 0.15 * rng.random())
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=120)
        assert "Traceback" not in err and "Fatal Python error" not in err, (k, err)
        assert p.returncode in (0, 130, -signal.SIGINT), (k, p.returncode, err)
