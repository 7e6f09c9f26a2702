"""Issue 21 item 2: an interrupted `paper`, `run`, `claims` (or a sweep's summary) never mixes two configurations
in one folder. A first command writes the old set; a second one with another configuration
(another duration, another grid) is paused at a chosen point of its write (a patched write or
rename in a subprocess) and sent SIGINT (to its process group, as Ctrl-C is), SIGTERM or
SIGKILL. Afterwards the folder holds the complete old set or the complete new set, kill -9
inside the switch included (issue 28 item 8: the switch is one renameat2 RENAME_EXCHANGE;
before, a kill -9 there left a marked mix for the next command to complete).

Which set a file belongs to is read from its bytes: every case starts from a byte copy of the
old set, and the new configuration changes every file of it."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nwmr_cosim.core.outputs import (
    INCOMPLETE_FILE,
    MANIFEST_FILE,
    STAGING_DIR,
    outputs_state,
    owned_outputs,
    recover_outputs,
)

ROOT = Path(__file__).resolve().parents[1]
STORES = ("runs.jsonl", "results.csv", "sweep_config.json")

# Runs the CLI with one pause: "write:NAME" before the file NAME is written (in whichever
# process writes it), "swap:before" / "swap:after" around the switch itself. The pause writes the
# flag file and waits (bounded) for the go file.
DRIVER = r"""
import os, sys, time
from pathlib import Path
import nwmr_cosim.core.io as io
import nwmr_cosim.core.outputs as outputs
flag, go = Path(os.environ["T_FLAG"]), Path(os.environ["T_GO"])
kind, arg = os.environ["T_POINT"].split(":", 1)

def pause():
    flag.write_text(str(os.getpid()))
    t = time.monotonic()
    while not go.exists() and time.monotonic() - t < 60:
        time.sleep(0.02)

if kind == "write":
    real = io.atomic_write_bytes
    def patched(path, data):
        if Path(path).name == arg:
            pause()
        return real(path, data)
    io.atomic_write_bytes = patched
else:
    # "swap:before" / "swap:after": the one step that switches the set (issue 28 item 8)
    real_exchange = outputs._exchange
    def patched_exchange(a, b):
        if arg == "before":
            pause()
        done = real_exchange(a, b)
        if arg == "after":
            pause()
        return done
    outputs._exchange = patched_exchange
from nwmr_cosim.cli import main
sys.exit(main(sys.argv[1:]))
"""

COMMANDS = {
    "paper": (["paper", "--duration", "2", "--no-plots"], ["paper", "--duration", "1", "--no-plots"],
              "load_CKC.csv"),
    "run": (["run", "offset", "--duration", "2", "--no-plots"],
            ["run", "offset", "--duration", "1", "--no-plots"], "offset_CSMDC.csv"),
    # the reported case: claims.json replaced, claims_metrics.json and claims.md not yet
    "claims": (["claims", "--periods", "0.01", "--varrho", "0.4", "--sensing", "exact",
                "--workers", "0"],
               ["claims", "--periods", "0.01", "--varrho", "0.4", "0.2", "--sensing", "exact",
                "--workers", "0", "--resume"], "claims_metrics.json"),
    # the same class: a sweep's summary files (results.csv is its store, not the set)
    "sweep": (["sweep", str(ROOT / "examples" / "sweep.toml"), "--samples", "2", "--workers", "0"],
              ["sweep", str(ROOT / "examples" / "sweep.toml"), "--samples", "3", "--workers", "0",
               "--resume"], "summary.md"),
}


def _env(tmp):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env["T_FLAG"], env["T_GO"] = str(tmp / "flag"), str(tmp / "go")
    return env


def _cli(args, out):
    r = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", *args, "-o", str(out)],
                       capture_output=True, text=True, env=_env(out.parent), timeout=600, check=False)
    assert r.returncode == 0, r.stderr[-2000:]


def _snapshot(d):
    """{name: bytes} of the visible files of d but the stores (claims' runs.jsonl, the sweep's
    results.csv and sweep_config.json: appended record by record, not part of the set)."""
    return {n: (d / n).read_bytes() for n in os.listdir(d)
            if not n.startswith(".") and n not in STORES and (d / n).is_file()}


def _baseline(cmd, base):
    old_args, new_args, _ = COMMANDS[cmd]
    old = base / f"{cmd}-old"
    _cli(old_args, old)
    new = base / f"{cmd}-new"
    shutil.copytree(old, new)
    _cli(new_args, new)
    return old, set(_snapshot(new))


@pytest.fixture(scope="session")
def baselines(tmp_path_factory):
    """baselines(cmd): the old set's folder and the names of the new set (an uninterrupted run
    of the new configuration over a copy of the old folder); made on first use, once per run
    for all xdist workers (tests/shared_builds.py; the old folder is copied, never written)."""
    from shared_builds import shared
    return lambda cmd: shared(tmp_path_factory, f"interrupted-{cmd}", lambda d: _baseline(cmd, d))


def _classify(d, old, new_names):
    """"old", "new", "marked" (an unfinished switch, marked) or "mix: ..."."""
    snap = _snapshot(d)
    names = set(snap)
    if outputs_state(d) != "complete" or INCOMPLETE_FILE in names:
        assert outputs_state(d) in ("switching", "incomplete") and INCOMPLETE_FILE in names, \
            (outputs_state(d), sorted(names))
        return "marked"
    assert owned_outputs(d) == names, "the manifest names exactly the files there"
    same = {n for n in names if old.get(n) == snap[n]}
    if same == names == set(old):
        return "old"
    if not same and names == new_names:
        return "new"
    return f"mix: old {sorted(same)}, new {sorted(names - same)}, missing {sorted(set(old) - names)}"


POINTS = ("staging", "commit", "swap", "swapped")
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)


def _interrupt(tmp, cmd, point, sig, baselines):
    old_dir, new_names = baselines(cmd)
    old = _snapshot(old_dir)
    d = tmp / "out"
    shutil.copytree(old_dir, d)
    _, new_args, mid = COMMANDS[cmd]
    env = _env(tmp)
    env["T_POINT"] = {"staging": f"write:{mid}", "commit": f"write:{MANIFEST_FILE}",
                      "swap": "swap:before", "swapped": "swap:after"}[point]
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, *new_args, "-o", str(d)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        t0 = time.monotonic()
        while not (tmp / "flag").exists():
            assert proc.poll() is None, f"ended before the pause: {proc.communicate()[1][-2000:]}"
            assert time.monotonic() - t0 < 300, "never reached the pause"
            time.sleep(0.02)
        if sig == signal.SIGTERM:
            os.kill(proc.pid, sig)               # kill PID
        else:
            os.killpg(proc.pid, sig)             # Ctrl-C, kill -9 of the whole command
        time.sleep(0.3)
        (tmp / "go").write_text("")
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return d, old, new_names, proc.returncode, err


def _cases():
    """Every command at every write point under every signal; without --exhaustive each
    (command, point) once, the signals in turn, so every signal still meets every command and
    every point."""
    for i, cmd in enumerate(sorted(COMMANDS)):
        for j, point in enumerate(POINTS):
            for k, sig in enumerate(SIGNALS):
                marks = () if (i + j) % len(SIGNALS) == k else (pytest.mark.exhaustive,)
                yield pytest.param(cmd, point, sig, marks=marks, id=f"{cmd}-{point}-{sig.name}")


@pytest.mark.slow
@pytest.mark.parametrize("cmd, point, sig", list(_cases()))
def test_an_interrupted_write_leaves_one_complete_set(tmp_path, baselines, cmd, point, sig):
    d, old, new_names, rc, err = _interrupt(tmp_path, cmd, point, sig, baselines)
    got = _classify(d, old, new_names)
    assert not (d / INCOMPLETE_FILE).exists()      # never a marked mix (issue 28 item 8)
    if sig == signal.SIGKILL:
        assert rc == -signal.SIGKILL
        # whole without any recovery: the old set up to the swap, the new one after it
        assert got == ("new" if point == "swapped" else "old"), got
        # the next command into the folder only tidies (the staging folder, stale links)
        recover_outputs(d)
        assert _classify(d, old, new_names) == got
        assert not (d / STAGING_DIR).exists()
        assert _dangling(d) == []
    else:
        # SIGINT / SIGTERM: one line, exit 130; once the switch has begun it is finished
        # before the interrupt is raised
        assert rc == 130, err[-2000:]
        assert "Traceback" not in err and err.strip().splitlines()[-1] == "nwmr-cosim: interrupted"
        assert got == ("old" if point in ("staging", "commit") else "new"), got
        assert not (d / STAGING_DIR).exists()
        assert _dangling(d) == []


def _dangling(d):
    return sorted(n for n in os.listdir(d) if os.path.islink(d / n) and not (d / n).exists())


def test_a_switch_whose_staged_files_are_gone_is_replaced_whole(tmp_path):
    """kill -9 inside the switch, then the staging folder removed by hand: the folder stays
    marked incomplete (never read as complete) and the next set replaces both sets whole."""
    import json

    from nwmr_cosim.core.outputs import output_lock, staged_outputs
    d = tmp_path / "d"
    d.mkdir()
    (d / "a.csv").write_text("old a\n")
    (d / "b.csv").write_text("new b\n")                     # moved in before the kill
    (d / "old_only.csv").write_text("old\n")
    (d / INCOMPLETE_FILE).write_text("marked\n")
    (d / "notes.txt").write_text("the user's\n")
    (d / MANIFEST_FILE).write_text(json.dumps({"schema": 1, "command": "run", "state": "switching",
                                               "files": ["a.csv", "b.csv"], "remove": ["old_only.csv"]}))
    assert recover_outputs(d) == "incomplete"
    assert outputs_state(d) == "incomplete" and (d / INCOMPLETE_FILE).exists()
    assert owned_outputs(d) == {"a.csv", "b.csv", "old_only.csv"}
    with output_lock(d, "run"), staged_outputs(d, "run") as stage:
        (stage.path / "c.csv").write_text("newest\n")
        stage.commit([stage.path / "c.csv"])
    assert sorted(p.name for p in d.iterdir() if not p.name.startswith(".")) == ["c.csv", "notes.txt"]
    assert outputs_state(d) == "complete" and owned_outputs(d) == {"c.csv"}
    assert not (d / STAGING_DIR).exists()
