"""The switch of a result set is atomic for any reader, kill -9 included (issue 28 item 8).

Before: the switch moved the new set's files into DIR one by one; a kill -9 three files into
it left a marked mix that a reader other than nwmr-cosim (pandas, a plot script, a copy to a
colleague) read as one set (CSVs of two runs side by side). Now the live set is DIR/.nwmr-set,
DIR's result names are links into it, and the switch is one renameat2(RENAME_EXCHANGE).

The tests look at DIR as a reader would (open each name in DIR, by path) before and after
every step of the switch (each rename, exchange, link, unlink, removal), and after kill -9
at random instants of a real process switching sets back and forth: what can be read is
always one whole set.
"""

import json
import os
import pathlib
import random
import shutil
import signal
import subprocess
import sys
import time

import pytest

import nwmr_cosim.core.outputs as outputs
from nwmr_cosim.core.outputs import (
    INCOMPLETE_FILE,
    MANIFEST_FILE,
    SET_DIR,
    STAGING_DIR,
    exchange_supported,
    output_lock,
    owned_outputs,
    recover_outputs,
    staged_outputs,
)

from kill_tools import command_env

SETS = {
    "A": ["metrics.json", "offset_CKC.csv", "offset_AFNTSMDC.csv", "report.md"],
    "B": ["metrics.json", "offset_CKC.csv", "load_CKC.csv", "fig5.png", "report.md"],
}
USER = {"notes.txt": b"the user's own file\n"}


def _content(tag, name):
    return f"{tag} {name}\n".encode() * 50


def _full(tag):
    return {n: _content(tag, n) for n in SETS[tag]}


def _read(d):
    """What a reader finds in d: {name: bytes} of every visible name it can open (a dangling
    link cannot be opened: ENOENT, as for a file that is not there)."""
    got = {}
    for n in os.listdir(d):
        if n.startswith(".") or n in USER:
            continue
        try:
            with open(d / n, "rb") as f:
                got[n] = f.read()
        except (FileNotFoundError, IsADirectoryError):
            pass
    return got


def _which(d, allow_none=False):
    got = _read(d)
    for tag in SETS:
        if got == _full(tag):
            return tag
    if allow_none and got == {}:
        return None
    raise AssertionError(f"a reader sees a mix: { {n: v[:2] for n, v in got.items()} }")


def _write(d, tag):
    with output_lock(d, "run"), staged_outputs(d, "run") as stage:
        files = []
        for n in SETS[tag]:
            (stage.path / n).write_bytes(_content(tag, n))
            files.append(stage.path / n)
        return stage.commit(files)


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    for n, b in USER.items():
        (d / n).write_bytes(b)
    return d


def _watch_every_step(monkeypatch, d, seen, allow_none=False):
    """Look at d (as a reader) before and after every file-system step the switch takes."""
    def wrap(fn):
        def stepped(*a, **kw):
            seen.append(_which(d, allow_none))
            try:
                return fn(*a, **kw)
            finally:
                seen.append(_which(d, allow_none))
        return stepped
    for name in ("_move", "_exchange"):
        if hasattr(outputs, name):
            monkeypatch.setattr(outputs, name, wrap(getattr(outputs, name)))
    monkeypatch.setattr(outputs.os, "symlink", wrap(os.symlink))
    monkeypatch.setattr(outputs.os, "replace", wrap(os.replace))
    monkeypatch.setattr(outputs.os, "rename", wrap(os.rename))
    monkeypatch.setattr(outputs.os, "link", wrap(os.link))
    monkeypatch.setattr(outputs.shutil, "rmtree", wrap(shutil.rmtree))
    monkeypatch.setattr(pathlib.Path, "unlink", wrap(pathlib.Path.unlink))


def test_the_paths_stay_dir_slash_name_and_the_user_s_files_stay(folder):
    _write(folder, "A")
    assert _which(folder) == "A"
    assert all((folder / n).is_symlink() and os.readlink(folder / n) == f"{SET_DIR}/{n}"
               for n in SETS["A"])
    assert json.loads((folder / MANIFEST_FILE).read_text())["files"] == sorted(SETS["A"])
    removed = _write(folder, "B")
    assert removed == ["offset_AFNTSMDC.csv"]
    assert _which(folder) == "B" and owned_outputs(folder) == set(SETS["B"])
    assert not os.path.lexists(folder / "offset_AFNTSMDC.csv")          # no dangling link
    assert (folder / "notes.txt").read_bytes() == USER["notes.txt"]
    assert sorted(os.listdir(folder / SET_DIR)) == sorted([*SETS["B"], MANIFEST_FILE])
    assert not (folder / STAGING_DIR).exists()


def test_every_step_of_the_switch_shows_one_whole_set(folder, monkeypatch):
    """Before: after the first of the switch's renames a reader saw two sets at once."""
    _write(folder, "A")
    assert exchange_supported(folder)
    seen = []
    _watch_every_step(monkeypatch, folder, seen)
    _write(folder, "B")
    _write(folder, "A")
    assert seen and set(seen) == {"A", "B"}
    # one switch each: A until the swap, B from it on, then A again
    assert [t for i, t in enumerate(seen) if i == 0 or seen[i - 1] != t] == ["A", "B", "A"]


def test_without_rename_exchange_a_reader_sees_one_set_or_none(folder, monkeypatch):
    """The fallback (no RENAME_EXCHANGE): two renames; between them no file, never a mix."""
    monkeypatch.setattr(outputs, "_exchange", lambda a, b: False)
    _write(folder, "A")
    seen = []
    _watch_every_step(monkeypatch, folder, seen, allow_none=True)
    _write(folder, "B")
    assert _which(folder) == "B" and "A" in seen and None in seen


def test_a_kill_between_the_fallback_s_renames_is_finished_by_the_next_command(folder):
    _write(folder, "A")
    stage = folder / STAGING_DIR
    stage.mkdir()
    for n in SETS["B"]:
        (stage / n).write_bytes(_content("B", n))
    (stage / MANIFEST_FILE).write_text(json.dumps({"schema": 2, "command": "run",
                                                   "files": sorted(SETS["B"]),
                                                   "state": "complete"}))
    for n in SETS["B"]:
        outputs._point(folder, n)
    os.rename(folder / SET_DIR, folder / ".nwmr-previous")     # killed here
    assert _read(folder) == {}
    assert recover_outputs(folder) == "completed"
    assert _which(folder) == "B" and not (folder / ".nwmr-previous").exists()


def test_a_folder_of_the_old_layout_is_converted_with_its_set_whole(folder, monkeypatch):
    """The files in DIR itself and a regular manifest (written before this change): the next
    command hard-links them into the live set and replaces each by its link; a reader sees
    the old set until the swap."""
    for n in SETS["A"]:
        (folder / n).write_bytes(_content("A", n))
    (folder / MANIFEST_FILE).write_text(json.dumps({"schema": 1, "command": "run",
                                                    "files": sorted(SETS["A"]),
                                                    "state": "complete"}))
    seen = []
    _watch_every_step(monkeypatch, folder, seen)
    _write(folder, "B")
    assert [t for i, t in enumerate(seen) if i == 0 or seen[i - 1] != t] == ["A", "B"]
    assert _which(folder) == "B" and (folder / MANIFEST_FILE).is_symlink()


SWITCHER = r"""
import sys
from pathlib import Path
from nwmr_cosim.core.outputs import output_lock, staged_outputs
sets = {sets!r}
d = Path(sys.argv[1])
k = 0
while True:
    tag = "AB"[k % 2]
    k += 1
    with output_lock(d, "run"), staged_outputs(d, "run") as stage:
        files = []
        for n in sets[tag]:
            (stage.path / n).write_bytes(f"{{tag}} {{n}}\n".encode() * 50)
            files.append(stage.path / n)
        stage.commit(files)
    if k == 1:
        (d.parent / "started").write_text("")
"""


def test_a_kill_between_a_new_link_and_its_rename_leaves_nothing_after_recovery(folder):
    """kill -9 after `_point`'s symlink and before its rename leaves `.nwmr-link-PID-TID`
    (dangling once another set is live; seen once in the kill -9 test below): the next command
    removes it, and the live set and the user's files stay."""
    _write(folder, "A")
    _write(folder, "B")
    gone = sorted(set(SETS["A"]) - set(SETS["B"]))[0]
    os.symlink(f"{SET_DIR}/{gone}", folder / ".nwmr-link-4242-17")   # as the kill left it
    recover_outputs(folder)
    assert _which(folder) == "B"
    assert not os.path.lexists(folder / ".nwmr-link-4242-17")
    assert (folder / "notes.txt").read_bytes() == USER["notes.txt"]


@pytest.mark.parametrize("seed", [0, 1])
def test_kill9_at_random_instants_of_switching_leaves_one_whole_set(tmp_path, folder, seed):
    """A process switching A and B back and forth as fast as it can, killed with kill -9 at
    a random instant: without any recovery a reader finds one whole set; the next command
    tidies what is left (the staging folder, dangling links) and finds the same set."""
    rng = random.Random(seed)
    script = tmp_path / "switcher.py"
    script.write_text(SWITCHER.format(sets=SETS))
    for _ in range(3):
        (tmp_path / "started").unlink(missing_ok=True)
        p = subprocess.Popen([sys.executable, str(script), str(folder)],
                             env=command_env(tmp_path / "tmp"), stderr=subprocess.PIPE)
        try:
            end = time.monotonic() + 60
            while not (tmp_path / "started").exists():
                assert p.poll() is None, p.communicate()
                assert time.monotonic() < end
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.3))
            os.kill(p.pid, signal.SIGKILL)
            p.wait(10)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        tag = _which(folder)                          # as the kill left it
        assert not (folder / INCOMPLETE_FILE).exists()
        recover_outputs(folder)
        assert _which(folder) == tag
        assert not (folder / STAGING_DIR).exists()
        assert [n for n in os.listdir(folder) if os.path.islink(folder / n)
                and not (folder / n).exists()] == []
        assert (folder / "notes.txt").read_bytes() == USER["notes.txt"]
