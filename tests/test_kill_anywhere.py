"""Kill anywhere (issue 28): SIGKILL, SIGTERM or SIGINT (to the process group, as Ctrl-C is) at
seeded random instants of `paper`, `run`, `sweep --resume`, `claims --resume` and each export,
and after each:

- no process of the command is left (its session: every process it starts stays in it, also
  once the command is dead and they were handed to init);
- the output directory's lock is free;
- the output is one complete set to any reader (each visible name opened by path): for
  `paper` / `run` the set of one of the two configurations they alternate, for a sweep and a
  claims map their summary files of one call, for an export the old file or a complete new one
  and nothing beside it;
- what a study has recorded so far equals an uninterrupted study's rows, row for row, and a
  last uninterrupted `--resume` completes it to exactly those (claims.json byte for byte);
- nothing is left in the private TMPDIR but folders of dead processes (named by their pid,
  which they could not remove), and the next command removes those too: TMPDIR is empty after
  the last, uninterrupted, command.

Each command's instants are drawn in [0, 1.1 T] with T its uninterrupted wall time, measured
here, one in each of n equal strata of that interval (stratified: every stretch of the
command, its first instants and its last writes included, gets an instant, which n plain
uniform draws leave to chance), with the three signals in turn in a seeded order; every
instant goes on from the state the previous one left (the chain is the point: a resume of a
resume of a killed resume). The slow set draws n = 4 instants per command (one in each
quarter of the run, and one after it; `--exhaustive`, which CI runs, draws 30, and
$NWMR_KILL_INSTANTS sets n), the fast set 2 for
`paper` (a killed export is in the fast set through tests/test_kill_children.py).
"""

import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import zipfile

import pytest

from kill_tools import command_env, kill_session, lock_is_free, start, wait_gone

SEED = 28
N_SLOW = int(os.environ.get("NWMR_KILL_INSTANTS", "4"))
N_FAST = 2
SIGNALS = (signal.SIGKILL, signal.SIGTERM, signal.SIGINT)
# what a command that is killed may return: 0 it ended first, 130 its one line, -2 / -15 a
# signal before its handlers were installed (Python's start), -9 kill -9
RCS = {0, 130, -signal.SIGINT, -signal.SIGTERM, -signal.SIGKILL}
# the temporaries of the package: <prefix><pid>-<random>
TEMP_PREFIXES = ("nwmr-fmu-", "nwmr_job_", "nwmr_dask_")

SWEEP = """
base = "offset"
controllers = ["CKC", "AFNTSMDC"]
samples = 10
seed = 5

[scenario]
duration = 0.3

[[distributions]]
key = "plant.dm"
dist = "uniform"
low = 0.0
high = 3.0
unit = "kg"
"""
# python as run_claims' grid below (the CLI's default is native where gcc is: other keys)
CLAIMS = ["--periods", "0.01", "--varrho", "0.04", "0.2", "--sensing", "exact", "--backend", "python"]


# -- running, killing, checking ------------------------------------------------------------------
def _run(argv, tmp, timeout=600):
    """Uninterrupted: (wall time, stderr)."""
    t0 = time.monotonic()
    p = start(argv, tmp)
    try:
        _, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            kill_session(p.pid)
            p.communicate()
    assert p.returncode == 0, err[-3000:]
    assert wait_gone(p.pid) == []
    return time.monotonic() - t0, err


def _kill_at(argv, tmp, at, sig):
    """Start, send sig at `at` s (SIGINT to the group), wait; check no process is left."""
    p = start(argv, tmp)
    try:
        end = time.monotonic() + at
        while time.monotonic() < end and p.poll() is None:
            time.sleep(0.005)
        if p.poll() is None:
            if sig == signal.SIGINT:
                os.killpg(p.pid, sig)
            else:
                os.kill(p.pid, sig)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            kill_session(p.pid)
            p.communicate()
    left = wait_gone(p.pid, 5.0)
    assert left == [], (argv, at, sig, left)
    if p.returncode == 1 and sig == signal.SIGINT and err.rstrip().endswith("KeyboardInterrupt"):
        # Ctrl-C while Python imports the CLI: a traceback (issue 28 item 15, another helper's
        # item); the command never started, nothing else to see
        return p.returncode
    assert p.returncode in RCS, (argv, at, sig, p.returncode, err[-3000:])
    if p.returncode == 130:
        assert err.strip().splitlines()[-1] == "nwmr-cosim: interrupted", err[-3000:]
        assert "Traceback" not in err, err[-3000:]
    return p.returncode


def _temps_of_dead_only(tmp):
    """Everything left in TMPDIR is a package temporary of a process that no longer exists."""
    for name in os.listdir(tmp):
        prefix = next((p for p in TEMP_PREFIXES if name.startswith(p)), None)
        assert prefix is not None, f"{name} left in TMPDIR"
        pid = int(name[len(prefix):].split("-", 1)[0])
        try:
            os.kill(pid, 0)
            alive = True
        except ProcessLookupError:
            alive = False
        assert not alive, f"{name}: its process {pid} is alive"


def _instants(name, n, wall):
    """n (instant, signal): instant k uniform in the k-th of n equal strata of [0, 1.1 wall],
    visited in a seeded order (a chain does not go from early kills to late ones); the
    signals in turn, from a seeded start."""
    rng = random.Random(f"{SEED}-{name}")
    width = 1.1 * wall / n
    strata = list(range(n))
    rng.shuffle(strata)
    first = rng.randrange(len(SIGNALS))
    return [((k + rng.random()) * width, SIGNALS[(first + i) % len(SIGNALS)])
            for i, k in enumerate(strata)]


def _readable(d, skip=()):
    """{name: bytes} a reader finds in d (visible names it can open, by path)."""
    got = {}
    for n in sorted(os.listdir(d)):
        if n.startswith(".") or n in skip:
            continue
        try:
            with open(d / n, "rb") as f:
                got[n] = f.read()
        except (FileNotFoundError, IsADirectoryError):
            pass                  # a dangling link of another set's name: nothing to read
    return got


# -- paper and run: two configurations alternate into one folder ---------------------------------
_WALL = re.compile(rb'("(?:simulation_)?wall_time_s": )[-+0-9.eE]+')
_REPORT_WALL = re.compile(rb"(simulation wall time )[0-9.]+( s)")
_RUN_ROW = re.compile(rb"(\| ok \| )[0-9.]+( \|)")


def _normal(name, data):
    """The bytes of a file without the wall-clock times a run records."""
    if name.endswith(".json"):
        data = _WALL.sub(rb"\1X", data)
    if name.endswith(".md"):
        data = _RUN_ROW.sub(rb"\1X\2", _REPORT_WALL.sub(rb"\1X\2", data))
    return data


def _set_of(d, refs):
    got = {n: _normal(n, b) for n, b in _readable(d).items()}
    for tag, ref in refs.items():
        if got == ref:
            return tag
    raise AssertionError(f"a reader sees no single set: {sorted(got)}; "
                         + "; ".join(f"{t}: differs in {sorted(n for n in set(got) | set(r) if got.get(n) != r.get(n))}"
                                     for t, r in refs.items()))


def _study_chain(tmp_path, argv_of, n):
    tmp = tmp_path / "tmp"
    refs = {}
    wall = 0.0
    for tag in ("A", "B"):
        ref = tmp_path / f"ref{tag}"
        w, _ = _run([*argv_of(tag), "-o", ref], tmp)
        wall = max(wall, w)
        refs[tag] = {k: _normal(k, v) for k, v in _readable(ref).items()}
    d = tmp_path / "D"
    shutil.copytree(tmp_path / "refA", d, symlinks=True)
    seen = set()
    for k, (at, sig) in enumerate(_instants(argv_of("A")[0], n, wall)):
        _kill_at([*argv_of("AB"[k % 2]), "-o", d], tmp, at, sig)
        assert lock_is_free(d)
        seen.add(_set_of(d, refs))
        _temps_of_dead_only(tmp)
    _run([*argv_of("B"), "-o", d], tmp)             # the next command tidies everything
    assert _set_of(d, refs) == "B"
    assert os.listdir(tmp) == []
    assert not (d / ".nwmr-staging").exists()
    assert [x for x in os.listdir(d) if os.path.islink(d / x) and not (d / x).exists()] == []
    return seen


def _paper(tag):
    return ["paper", "--duration", {"A": "0.5", "B": "0.4"}[tag], "--no-plots"]


def _run_offset(tag):
    return ["run", "offset", "--duration", {"A": "0.5", "B": "0.4"}[tag], "--no-plots"]


def test_kill_paper_anywhere_fast(tmp_path):
    _study_chain(tmp_path, _paper, N_FAST)


@pytest.mark.slow
def test_kill_paper_anywhere(tmp_path):
    _study_chain(tmp_path, _paper, N_SLOW)


@pytest.mark.slow
def test_kill_run_anywhere(tmp_path):
    _study_chain(tmp_path, _run_offset, N_SLOW)


# -- sweep --resume and claims --resume: a chain of killed resumes, then one to the end ----------
def _rows(path):
    from nwmr_cosim.montecarlo.sweep import read_results
    rows = read_results(path)[0]
    return {(r["sample"], r["controller"]): {k: v for k, v in r.items() if k != "wall_time"}
            for r in rows}


def _sweep_summary_whole(d):
    got = _readable(d, skip=("results.csv", "sweep_config.json"))
    if not got:
        return
    assert {"summary.json", "summary.md", "metric_distributions.png"} <= set(got), sorted(got)
    doc = json.loads(got["summary.json"])
    assert f"; {doc['rows']} runs recorded in `results.csv`".encode() in got["summary.md"]
    for n, b in got.items():
        assert n in ("summary.json", "summary.md") or (n.endswith(".png")
                                                      and b.endswith(b"IEND\xaeB`\x82")), n


@pytest.mark.slow
def test_kill_sweep_resume_anywhere(tmp_path):
    from nwmr_cosim.montecarlo.sweep import load_config, run_sweep
    tmp = tmp_path / "tmp"
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SWEEP)
    ref = tmp_path / "ref"
    wall, _ = _run(["sweep", cfg, "-o", ref, "--workers", "1"], tmp)
    want = _rows(ref / "results.csv")
    d = tmp_path / "D"
    run_sweep(load_config(cfg), d, scheduler="sequential", progress=False, figures=False,
              stop_after=1, summary=False)
    for k, (at, sig) in enumerate(_instants("sweep", N_SLOW, wall)):
        # a local cluster (worker processes) every other time, this process the others
        _kill_at(["sweep", cfg, "-o", d, "--resume", "--workers", str(k % 2)], tmp, at, sig)
        assert lock_is_free(d)
        got = _rows(d / "results.csv")
        assert {key: want[key] for key in got} == got          # row for row, so far
        _sweep_summary_whole(d)
        _temps_of_dead_only(tmp)
    _run(["sweep", cfg, "-o", d, "--resume", "--workers", "1"], tmp)
    assert _rows(d / "results.csv") == want
    assert [r for r in (d / "results.csv").read_text().splitlines()][0] == \
        (ref / "results.csv").read_text().splitlines()[0]
    _sweep_summary_whole(d)
    assert os.listdir(tmp) == []


def _records(path):
    if not path.exists():
        return {}
    out = {}
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except ValueError:
            continue                                  # a truncated last line (kill -9)
        out[r["key"]] = {k: v for k, v in r.items() if k not in ("wall_time_s", "cpu_time_s")}
    return out


@pytest.mark.slow
def test_kill_claims_resume_anywhere(tmp_path):
    tmp = tmp_path / "tmp"
    ref = tmp_path / "ref"
    wall, _ = _run(["claims", "-o", ref, *CLAIMS, "--workers", "1"], tmp)
    want = _records(ref / "runs.jsonl")
    want_doc = (ref / "claims.json").read_bytes()
    d = tmp_path / "D"
    from nwmr_cosim.claims.grid import ClaimsGrid
    from nwmr_cosim.claims.map import run_claims
    run_claims(ClaimsGrid(periods=(0.01,), varrho=(0.04, 0.2), sensing=("exact",)), d,
               workers=0, progress=False, figures=False, stop_after=2)
    # the map of the two runs recorded (its points incomplete): the old set
    docs = {(d / "claims.json").read_bytes(), want_doc}
    for k, (at, sig) in enumerate(_instants("claims", N_SLOW, wall)):
        _kill_at(["claims", "-o", d, *CLAIMS, "--resume", "--workers", str(k % 2)], tmp, at, sig)
        assert lock_is_free(d)
        got = _records(d / "runs.jsonl")
        assert {key: want[key] for key in got} == got
        files = _readable(d, skip=("runs.jsonl",))
        assert files["claims.json"] in docs      # the old map or the complete one
        assert {"claims.md", "claims_metrics.json", "claims_run.json"} <= set(files)
        assert all(n.startswith("claim") for n in files), sorted(files)
        _temps_of_dead_only(tmp)
    _run(["claims", "-o", d, *CLAIMS, "--resume", "--workers", "1"], tmp)
    assert _records(d / "runs.jsonl") == want
    assert (d / "claims.json").read_bytes() == want_doc
    assert os.listdir(tmp) == []


# -- exports: the old file or a complete new one, nothing beside it ------------------------------
EXPORTS = {
    "export-controller": (["export-controller", "RSMKC"], ["export-controller", "CKC"], ".fmu"),
    "export-reference": (["export-reference", "line"], ["export-reference", "circle"], ".fmu"),
    "export-ssp": (["export-ssp", "load"], ["export-ssp", "offset"], ".ssp"),
    "export-container": (["export-container", "load"], ["export-container", "offset"], ".fmu"),
}


def _archive_names(path):
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None
        return sorted(z.namelist())


def _export_chain(tmp_path, name, n):
    old_argv, new_argv, suffix = EXPORTS[name]
    tmp = tmp_path / "tmp"
    out = tmp_path / "E"
    target = out / f"x{suffix}"
    _run([*old_argv, "-o", target], tmp)
    ref = tmp_path / f"ref{suffix}"
    wall, _ = _run([*new_argv, "-o", ref], tmp)
    new_names = _archive_names(ref)
    for at, sig in _instants(name, n, wall):
        before = target.read_bytes()
        _kill_at([*new_argv, "-o", target], tmp, at, sig)
        assert os.listdir(out) == [target.name]          # no partial file beside it
        now = target.read_bytes()
        if now != before:
            assert _archive_names(target) == new_names   # a whole new export
        time.sleep(0.2)
        assert target.read_bytes() == now                # nothing writes it any more
        _temps_of_dead_only(tmp)
    _run([*new_argv, "-o", target], tmp)
    assert _archive_names(target) == new_names
    assert os.listdir(tmp) == []


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPORTS))
def test_kill_each_export_anywhere(tmp_path, name):
    _export_chain(tmp_path, name, N_SLOW)



def test_a_ctrl_c_during_the_exit_s_clean_up_changes_nothing(tmp_path):
    """A Ctrl-C that arrives once the command is over, while the interpreter's exit frees the
    plant's instance (the atexit release, inside fmpy's freeLibrary), is ignored: the command's
    own exit code, no traceback, no crash. Before, the KeyboardInterrupt cut the release in
    half and the process died with SIGSEGV (found by test_kill_run_anywhere at one instant in
    a few hundred; here the signal is sent from inside freeLibrary, every time)."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(textwrap.dedent("""
        import os, signal
        import fmpy.fmi1
        _free = fmpy.fmi1.freeLibrary
        def freeLibrary(handle):
            os.kill(os.getpid(), signal.SIGINT)     # Ctrl-C, delivered at the next bytecode
            return _free(handle)
        fmpy.fmi1.freeLibrary = freeLibrary
    """))
    env = command_env(tmp_path / "tmp")
    env["PYTHONPATH"] = f"{hook}{os.pathsep}{env['PYTHONPATH']}"
    p = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "run", "offset", "--duration", "0.2",
                        "--no-plots", "-o", str(tmp_path / "out")],
                       env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "Traceback" not in p.stderr and "KeyboardInterrupt" not in p.stderr, p.stderr[-3000:]
    assert (tmp_path / "out" / "metrics.json").exists()
