"""A command never replaces another kind of command's results (issue 28 item 6).

Before: a `sweep` or `claims` into a folder that held a `paper` set ran, then its switch
removed the paper's 30 files (they were the folder's "previous set"). Now it is refused
before anything runs: one line, exit 2, the folder unchanged.
"""

import pytest

from nwmr_cosim.cli import main
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.core.outputs import output_lock, staged_outputs

SWEEP = """
base = "offset"
controllers = ["CKC"]
samples = 1
seed = 1

[scenario]
duration = 0.05
"""


def _set(d, command, names):
    """A set written and switched as `command` writes it."""
    d.mkdir(exist_ok=True)
    with output_lock(d, command), staged_outputs(d, command) as stage:
        files = []
        for n in names:
            (stage.path / n).write_text(f"{command} {n}\n")
            files.append(stage.path / n)
        stage.commit(files)


def _snapshot(d):
    return {p.name: p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()
            and p.name != ".nwmr-cosim.lock"}


PAPER_FILES = ["metrics.json", "report.md", "offset_CKC.csv", "fig5_offset_tracking.png"]


@pytest.mark.parametrize("command", ["sweep", "claims"])
def test_sweep_or_claims_into_a_paper_folder_is_refused_and_deletes_nothing(tmp_path, capsys,
                                                                             command):
    d = tmp_path / "paper_out"
    _set(d, "paper", PAPER_FILES)
    before = _snapshot(d)
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SWEEP)
    argv = (["sweep", str(cfg), "-o", str(d), "--workers", "0"] if command == "sweep" else
            ["claims", "-o", str(d), "--periods", "0.01", "--varrho", "0.04", "--sensing",
             "exact", "--workers", "0"])
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "holds the results of `paper`" in lines[0] and command in lines[0], err
    assert _snapshot(d) == before


@pytest.mark.parametrize("theirs,mine", [("paper", "sweep"), ("paper", "claims"),
                                         ("sweep", "paper"), ("claims", "run"),
                                         ("sweep", "claims"), ("claims", "sweep")])
def test_the_lock_refuses_another_kind_of_commands_folder(tmp_path, theirs, mine):
    d = tmp_path / "d"
    _set(d, theirs, ["a.csv"])
    with pytest.raises(UserError, match=f"holds the results of `{theirs}`"):
        with output_lock(d, mine):
            pass
    with output_lock(d, theirs):             # the refusal released the lock
        pass


@pytest.mark.parametrize("theirs,mine", [("paper", "run"), ("run", "paper"),
                                         ("sweep", "sweep"), ("claims", "claims")])
def test_the_same_kind_of_command_replaces_its_set(tmp_path, theirs, mine):
    d = tmp_path / "d"
    _set(d, theirs, ["a.csv", "b.csv"])
    _set(d, mine, ["b.csv"])
    assert not (d / "a.csv").exists() and (d / "b.csv").read_text() == f"{mine} b.csv\n"
