"""Bad export input is the user's mistake, said in the user's terms, the same for every export
(issue 21, items 6 and 7): one line, exit 2, no traceback, no file or folder written.

Before: ``export-ssp -o DIR.ssp`` (an existing directory) and the pythonfmu backend raised
IsADirectoryError tracebacks; ``-o X.FMU`` and a user class whose ``step`` returns three values
or whose name has 300 characters were reported as environment failures (exit 1, "building ...
failed", a shape (10, 1)); the 300-character name without -o was an OSError traceback.
"""

import os

import pytest

from nwmr_cosim.cli import main

EXPORTS = [["export-controller", "CKC"], ["export-controller", "CKC", "--backend", "pythonfmu"],
           ["export-reference", "circle"], ["export-reference", "circle", "--backend", "pythonfmu"],
           ["export-ssp", "offset"], ["export-container", "offset"]]


def _ext(args):
    return ".ssp" if args[0] == "export-ssp" else ".fmu"


def _refused(capsys, argv, *needles):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (argv, err)
    assert err.startswith("nwmr-cosim: error:") and err.count("\n") == 1, (argv, err)
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (argv, err)
    return err


def _nothing_written(root):
    left = [p for p in root.rglob("*") if p.suffix in (".fmu", ".ssp", ".part", ".tmp")
            and p.is_file()]
    assert not left, left


@pytest.mark.parametrize("args", EXPORTS, ids=lambda a: " ".join(a))
def test_an_existing_directory_as_output_is_refused_by_every_export(capsys, tmp_path, args):
    d = tmp_path / f"d{_ext(args)}"
    d.mkdir()
    _refused(capsys, args + ["-o", str(d)], f"output '{d}' is a directory",
             f"allowed: a file name ending in {_ext(args)}")
    assert list(d.iterdir()) == []
    _nothing_written(tmp_path)


@pytest.mark.parametrize("args", EXPORTS, ids=lambda a: " ".join(a))
def test_an_output_under_a_file_or_with_an_upper_case_extension_is_refused(capsys, tmp_path, args):
    ext = _ext(args)
    f = tmp_path / "plain"
    f.write_text("x")
    _refused(capsys, args + ["-o", str(f / f"x{ext}")], "'plain' is not a directory"[1:])
    upper = tmp_path / f"X{ext.upper()}"
    _refused(capsys, args + ["-o", str(upper)], f"must end in {ext} in lower case")
    _refused(capsys, args + ["-o", str(tmp_path / "new" / ext)], f"no name before {ext}")
    assert not (tmp_path / "new").exists()             # a refused output creates no folder
    _nothing_written(tmp_path)


USER = '''
import sys
sys.path.insert(0, {examples!r})
from kanayama_torque import KanayamaTorque


class Three(KanayamaTorque):
    name = "Three"

    def step(self, *a):
        tau = super().step(*a)
        return (tau[0], tau[1], tau[0])


class One(KanayamaTorque):
    name = "One"

    def step(self, *a):
        return super().step(*a)[0]


class NoDiag(KanayamaTorque):
    name = "NoDiag"

    def diagnostics(self):
        d = super().diagnostics()
        d.pop("xe")
        return d


class StateGrows(KanayamaTorque):
    name = "StateGrows"

    def get_x(self):
        return super().get_x() + ([0.0] if getattr(self, "stepped", False) else [])

    def step(self, *a):
        self.stepped = True
        return super().step(*a)


class Long(KanayamaTorque):
    name = "L" * 300


class Dashed(KanayamaTorque):
    name = "my-controller"
'''


@pytest.fixture
def user(tmp_path):
    examples = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                            "examples")
    p = tmp_path / "user_ctrls.py"
    p.write_text(USER.format(examples=examples))
    return str(p)


@pytest.mark.parametrize("cls,needles", [
    ("Three", ["Three: step must return the two wheel torques (tau_R, tau_L), got 3 values"]),
    ("One", ["One: step must return the two wheel torques (tau_R, tau_L), got 1 value"]),
    ("NoDiag", ["NoDiag: diagnostics() must give a dict of every DIAGNOSTICS name; missing: xe"]),
    ("StateGrows", [("StateGrows: get_x() after step must give one value per STATE_VARS entry "
                     "(3), got 4 values")]),
    ("Long", ["controller name 'LLLL", "is 300 characters long; allowed: at most 200"]),
    ("Dashed", ["controller name = 'my-controller' is out of range; allowed: letters, digits"]),
])
def test_a_user_controller_that_does_not_fit_is_said_in_its_terms(capsys, tmp_path, user, cls,
                                                                  needles):
    err = _refused(capsys, ["export-controller", f"{user}:{cls}", "-o", str(tmp_path / "c.fmu")],
                   *needles)
    assert "building" not in err and "shape" not in err and "pythonfmu" not in err
    _nothing_written(tmp_path)


def test_a_300_character_name_without_o_is_one_line(capsys, tmp_path, user, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _refused(capsys, ["export-controller", f"{user}:Long"], "is 300 characters long")
    _nothing_written(tmp_path)


def test_a_file_name_too_long_for_the_file_system_is_refused(capsys, tmp_path):
    long = tmp_path / ("n" * 250 + ".fmu")
    _refused(capsys, ["export-controller", "CKC", "-o", str(long)], "bytes long; allowed: at most")
    _nothing_written(tmp_path)
