"""Issue 21, item 1: a dask worker that runs other code or another plant than the client is
refused before it runs anything, nothing it computed is stored, every stored row and record
carries the digest of the code and plant that produced it, and `--resume` refuses rows of
another one.

The worker test runs a real second worker from a modified copy of the package (one gain
default and one plant equation changed) beside a correct one on a scheduler on 127.0.0.1.
"""

import json
import shutil
import time
from pathlib import Path

import pytest

from nwmr_cosim.cli import main
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.montecarlo.sweep import load_config, read_results, run_sweep

from dask_procs import ROOT, Procs, env_with
from sweep_configs import sweep_toml

CONFIG = sweep_toml(samples=6, seed=11)

CLAIMS = ["--periods", "0.01", "--varrho", "0.04", "--sensing", "exact"]


@pytest.fixture
def config_path(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(CONFIG)
    return p


def _key(r):
    return (r["sample"], r["controller"])


def _values(r):
    return {k: v for k, v in r.items() if k not in ("wall_time", "provenance")}


def _one_line(capsys, rc, rc_expected, *needles):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("nwmr-cosim:")]
    assert rc == rc_expected, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], err
    return lines[0]


def _modified_copy(dest):
    """The package and fmu_build copied to dest, with CKC's default ke1 and the sign of the
    plant's m h omega^2 term changed (a stale or edited checkout on a worker machine)."""
    for pkg in ("nwmr_cosim", "fmu_build"):
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    for rel, old, new in (("nwmr_cosim/controllers/ckc.py", "ke1=1.7,", "ke1=2.3,"),
                          ("fmu_build/c/nwmr_model.c",
                           "P(der_v) = ((a_R + a_L) / r - m * h * omega * omega",
                           "P(der_v) = ((a_R + a_L) / r + m * h * omega * omega")):
        f = dest / rel
        text = f.read_text()
        assert text.count(old) == 1, rel
        f.write_text(text.replace(old, new))
    return dest


@pytest.mark.slow
def test_a_worker_with_other_code_is_refused_and_nothing_it_computed_is_stored(
        config_path, tmp_path, tmp_path_factory, capsys):
    ref_dir = tmp_path / "ref"
    run_sweep(load_config(config_path), ref_dir, scheduler="sequential", progress=False,
              figures=False)
    reference = {_key(r): r for r in read_results(ref_dir / "results.csv")[0]}
    copy = _modified_copy(tmp_path_factory.mktemp("stale_checkout"))
    with Procs(tmp_path) as procs:
        addr = procs.scheduler()
        good = procs.worker(addr, name="good")
        procs.worker(addr, name="modified", env=env_with(copy))
        names = procs.wait_workers(addr, 2)
        bad = names["modified"]

        out = tmp_path / "sweep"
        rc = main(["sweep", str(config_path), "-o", str(out), "--scheduler", addr,
                   "--connect-timeout", "20"])
        line = _one_line(capsys, rc, 1, f"worker {bad} refused", "nothing it computed is stored")
        assert "sources" in line and "plant" in line           # both differ, and it says so
        rows, _ = read_results(out / "results.csv")
        for r in rows:                                         # only the good worker's, if any
            assert _values(r) == _values(reference[_key(r)])

        # claims on the modified worker alone: refused, nothing recorded
        procs.stop(good)
        from dask.distributed import Client
        with Client(addr, timeout="20s") as c:
            for _ in range(200):
                if len(c.nthreads()) == 1:
                    break
                time.sleep(0.1)
            assert list(c.nthreads()) == [bad]
        cl = tmp_path / "claims"
        rc = main(["claims", "-o", str(cl), *CLAIMS, "--scheduler", addr, "--connect-timeout", "20"])
        _one_line(capsys, rc, 1, f"worker {bad} refused")
        assert not (cl / "runs.jsonl").exists()

        # the per-task guard itself (a worker that joins after the check above): refused
        # without running the task, and the worker never loaded a plant FMU
        from nwmr_cosim.sim import runner
        from nwmr_cosim.montecarlo.provenance import checked_call, identity
        mine = identity(None)
        with Client(addr, timeout="20s") as c:
            res = c.submit(checked_call, None, mine, runner.process_stats, workers=[bad],
                           allow_other_workers=False, pure=False).result(timeout=60)
            assert res["worker"] == bad and "pid" not in res
            assert res["refused"]["code"] != mine["code"]
            assert res["refused"]["plant"] != mine["plant"]
            stats = c.submit(runner.process_stats, workers=[bad], allow_other_workers=False,
                             pure=False).result(timeout=60)
            assert stats["loads"] == 0 and stats["runs"] == 0


@pytest.mark.slow
def test_rows_from_correct_workers_carry_the_digest_and_equal_the_sequential_ones(
        config_path, tmp_path):
    from nwmr_cosim.montecarlo.provenance import digest, identity
    ref_dir = tmp_path / "ref"
    run_sweep(load_config(config_path), ref_dir, scheduler="sequential", progress=False,
              figures=False)
    tag = digest(identity(None))
    reference = read_results(ref_dir / "results.csv")[0]
    with Procs(tmp_path) as procs:
        addr = procs.scheduler()
        procs.worker(addr, name="a")
        procs.worker(addr, name="b")
        procs.wait_workers(addr, 2)
        out = tmp_path / "o"
        assert main(["sweep", str(config_path), "-o", str(out), "--scheduler", addr]) == 0
    rows = read_results(out / "results.csv")[0]
    assert [_values(r) for r in rows] == [_values(r) for r in reference]
    assert {r["provenance"] for r in rows} == {r["provenance"] for r in reference} == {tag}


# -- resume refuses rows and records of another digest (fast) -----------------------------------
def test_resume_refuses_a_row_of_other_code_and_changes_nothing(config_path, tmp_path, capsys):
    out = tmp_path / "o"
    run_sweep(load_config(config_path), out, scheduler="sequential", progress=False,
              figures=False, stop_after=2, summary=False)
    csv = out / "results.csv"
    lines = csv.read_text().splitlines(keepends=True)
    tag = lines[2].rstrip("\n").rsplit(",", 1)[1]
    lines[2] = lines[2].replace(tag, "0.1.0+0000000000000000")
    csv.write_text("".join(lines) + "3,CKC,ok,1.")          # and a truncated last line
    before = csv.read_bytes()
    rc = main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--resume"])
    _one_line(capsys, rc, 2, "line 3", "other code or another plant", "0.1.0+0000000000000000",
              tag)
    assert csv.read_bytes() == before                        # nothing cut, nothing added


def test_resume_refuses_a_store_without_provenance(config_path, tmp_path, capsys):
    out = tmp_path / "o"
    run_sweep(load_config(config_path), out, scheduler="sequential", progress=False,
              figures=False, stop_after=1, summary=False)
    csv = out / "results.csv"
    old = "".join(ln.rsplit(",", 1)[0] + "\n" for ln in csv.read_text().splitlines())
    csv.write_text(old)                  # as the code before this column wrote it
    rc = main(["sweep", str(config_path), "-o", str(out), "--workers", "0", "--resume"])
    _one_line(capsys, rc, 2, "no provenance column")
    assert csv.read_text() == old


def test_claims_resume_refuses_a_record_of_other_code(tmp_path, capsys):
    from nwmr_cosim.claims.grid import ClaimsGrid
    from nwmr_cosim.claims.map import run_claims
    from nwmr_cosim.montecarlo.provenance import digest, identity
    grid = ClaimsGrid(periods=(0.01,), varrho=(0.04,), sensing=("exact",))
    out = tmp_path / "c"
    run_claims(grid, out, workers=0, progress=False, figures=False, stop_after=2)
    store = out / "runs.jsonl"
    recs = [json.loads(ln) for ln in store.read_text().splitlines()]
    assert {r["provenance"] for r in recs} == {digest(identity(None))}
    recs[1]["provenance"] = "0.1.0+ffffffffffffffff"
    text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in recs) + '{"key": "abc'
    store.write_text(text)
    with pytest.raises(UserError) as exc:
        run_claims(grid, out, workers=0, progress=False, figures=False, resume=True)
    assert "line 2" in str(exc.value) and "other code or another plant" in str(exc.value)
    assert store.read_text() == text


def test_a_task_result_without_the_client_digest_is_refused():
    from nwmr_cosim.core.errors import EnvironmentFailure
    from nwmr_cosim.montecarlo.provenance import check_result, checked_call, identity
    mine = identity(None)
    assert check_result("sweep", checked_call(None, mine, dict, {"x": 1}), mine)
    other = dict(mine, code="0" * 64)
    res = checked_call(None, other, pytest.fail, "must not run")
    assert res["refused"] == mine
    with pytest.raises(EnvironmentFailure, match="refused"):
        check_result("sweep", res, other)
    with pytest.raises(EnvironmentFailure, match="cannot report its code"):
        check_result("sweep", {"sample": 1, "rows": []}, mine)       # an old worker's result


# -- issue 28 item 2: the identity covers the code of every task ---------------------------------
def _copy(dest):
    for pkg in ("nwmr_cosim", "fmu_build"):
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


EDIT_LATER = """
import json, sys
from pathlib import Path
from nwmr_cosim.montecarlo.provenance import CHANGED, checked_call, code_digest, identity

mine = identity(None)                     # the first check: claims.map not imported yet
assert "nwmr_cosim.claims.map" not in sys.modules
f = Path(sys.argv[1]) / "nwmr_cosim" / "claims" / "map.py"
original = f.read_bytes()
f.write_bytes(original + b"\\nEDITED = True\\n")          # edited after the worker started

def task():
    import nwmr_cosim.claims.map as m     # imported now: the edited file
    return {"edited": getattr(m, "EDITED", False)}

out = {"after_edit": checked_call(None, mine, task)}
f.write_bytes(original)                   # back as it was (a new inode, a new ctime)
out["restored"] = checked_call(None, mine, lambda: {"ran": True})
out["changed_prefix"] = code_digest().startswith(CHANGED)
print(json.dumps(out))
"""


def test_a_worker_whose_code_changes_on_disk_after_its_first_check_is_refused(tmp_path):
    """Before: the code digest was computed once, at the first identity check; a module
    imported later was read from disk as it was then, and its task ran the edited code under
    the client's digest."""
    import subprocess
    import sys
    copy = _copy(tmp_path / "checkout")
    script = tmp_path / "worker.py"
    script.write_text(EDIT_LATER)
    r = subprocess.run([sys.executable, str(script), str(copy)], env=env_with(copy),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    refused = out["after_edit"]
    assert "refused" in refused and "edited" not in refused, refused     # the task never ran
    assert refused["refused"]["code"].startswith("changed-on-disk:")
    # the same bytes again: its loaded modules are what the client expects once more
    assert out["restored"].get("ran") is True and not out["changed_prefix"], out


def test_the_refusal_of_a_changed_worker_says_so():
    from nwmr_cosim.montecarlo.provenance import CHANGED, identity, refusal
    mine = identity(None)
    theirs = dict(mine, code=f"{CHANGED}:{'1' * 64}")
    msg = str(refusal("claims", "tcp://127.0.0.1:1", mine, theirs))
    assert "sources changed on disk after it started" in msg and "\n" not in msg


def _glibc_with_fma():
    import platform
    if platform.libc_ver()[0] != "glibc":
        return False
    try:
        return " fma " in Path("/proc/cpuinfo").read_text().replace("\n", " ") + " "
    except OSError:
        return False


needs_fma_glibc = pytest.mark.skipif(not _glibc_with_fma(),
                                     reason="needs glibc on a CPU with FMA (its two maths builds)")
PLAIN_GLIBC = {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA"}     # glibc's build for CPUs without FMA


@needs_fma_glibc
def test_the_maths_digest_tells_glibcs_two_builds_apart_and_repeats_itself():
    import subprocess
    import sys
    from nwmr_cosim.montecarlo.provenance import maths_digest
    code = "from nwmr_cosim.montecarlo.provenance import maths_digest; print(maths_digest())"
    def other(**env):
        return subprocess.run([sys.executable, "-c", code], env=env_with(**env), capture_output=True,
                              text=True, check=True, timeout=120).stdout.strip()
    assert other() == maths_digest()               # the same library: the same digest
    assert other(**PLAIN_GLIBC) != maths_digest()  # the plain build rounds some arguments otherwise


def test_the_refusal_of_a_worker_with_another_maths_library_names_it():
    from nwmr_cosim.montecarlo.provenance import identity, refusal
    mine = identity(None)
    theirs = dict(mine, maths="0" * 16)
    msg = str(refusal("sweep", "tcp://127.0.0.1:1", mine, theirs))
    assert "C maths library 0000000000000000" in msg and "\n" not in msg
    assert "sources" not in msg and "plant" not in msg


@pytest.mark.exhaustive
@pytest.mark.slow
@needs_fma_glibc
def test_a_worker_on_glibcs_other_maths_build_is_refused_and_nothing_it_computed_is_stored(
        config_path, tmp_path, capsys):
    """A cluster of mixed CPUs: a worker whose glibc picks the plain (non-FMA) maths build
    would compute other numbers for the same config (docs/export.md: up to 2.3e-3 relative in
    the disturbance runs); it is refused like a worker with other code."""
    ref_dir = tmp_path / "ref"
    run_sweep(load_config(config_path), ref_dir, scheduler="sequential", progress=False,
              figures=False)
    reference = {_key(r): r for r in read_results(ref_dir / "results.csv")[0]}
    with Procs(tmp_path) as procs:
        addr = procs.scheduler()
        procs.worker(addr, name="good")
        procs.worker(addr, name="plain", env=env_with(**PLAIN_GLIBC))
        bad = procs.wait_workers(addr, 2)["plain"]
        out = tmp_path / "sweep"
        rc = main(["sweep", str(config_path), "-o", str(out), "--scheduler", addr,
                   "--connect-timeout", "20"])
        line = _one_line(capsys, rc, 1, f"worker {bad} refused", "C maths library")
        assert "sources" not in line and "plant" not in line
        rows, _ = read_results(out / "results.csv")
        for r in rows:
            assert _values(r) == _values(reference[_key(r)])


@pytest.mark.slow
def test_a_worker_edited_between_a_sweep_and_claims_is_refused_and_nothing_is_stored(
        config_path, tmp_path, tmp_path_factory, capsys):
    """The issue's case: a worker started from a copy runs a sweep (its first check), then the
    copy's claims/map.py is edited: `claims --scheduler` is refused, no record is stored."""
    copy = _copy(tmp_path_factory.mktemp("worker_checkout"))
    with Procs(tmp_path) as procs:
        addr = procs.scheduler()
        procs.worker(addr, name="w", env=env_with(copy))
        names = procs.wait_workers(addr, 1)
        out = tmp_path / "sweep"
        assert main(["sweep", str(config_path), "-o", str(out), "--scheduler", addr,
                     "--connect-timeout", "20"]) == 0, capsys.readouterr().err
        capsys.readouterr()
        f = copy / "nwmr_cosim" / "claims" / "map.py"
        f.write_text(f.read_text() + "\n# edited after the worker started\n")
        cl = tmp_path / "claims"
        rc = main(["claims", "-o", str(cl), *CLAIMS, "--scheduler", addr,
                   "--connect-timeout", "20"])
        line = _one_line(capsys, rc, 1, f"worker {names['w']} refused",
                         "sources changed on disk after it started")
        assert "nothing it computed is stored" in line
        assert not (cl / "runs.jsonl").exists()
