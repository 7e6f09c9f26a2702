"""Ownership of an output directory: the lock that keeps two commands out of one directory,
and the manifest of the files a `paper` / `run` / `claims` wrote, so the next run into the
same directory removes its own stale outputs (a CSV of a controller no longer run, say) and
never a file it did not write.

A command writes its whole set of files into DIR/.nwmr-staging first and then switches
(`staged_outputs`): an interruption at any point, kill -9 included, leaves DIR holding the
complete old set or the complete new set, or, only when kill -9 lands inside the switch (a
few renames), a set marked incomplete (the manifest's state "switching" and a visible
NWMR-COSIM-INCOMPLETE.txt) that the next command into DIR completes before anything else
(`recover_outputs`). Two configurations are never mixed in one folder unmarked (issue 21).

    with output_lock(out, "run"), staged_outputs(out, "run") as stage:
        files = ...write the new outputs into stage.path...
        stage.commit(files)                      # the switch: remove old - new, record new
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import signal
import threading
import weakref
from pathlib import Path

from .errors import EnvironmentFailure, UserError
from .io import atomic_write_bytes, atomic_write_json

__all__ = ["output_lock", "check_owner", "owned_outputs", "replace_outputs", "staged_outputs", "recover_outputs",
           "outputs_state", "LOCK_FILE", "MANIFEST_FILE", "STAGING_DIR", "INCOMPLETE_FILE"]

LOCK_FILE = ".nwmr-cosim.lock"
MANIFEST_FILE = ".nwmr-outputs.json"
STAGING_DIR = ".nwmr-staging"
INCOMPLETE_FILE = "NWMR-COSIM-INCOMPLETE.txt"
_RESERVED = (".", "..", LOCK_FILE, MANIFEST_FILE, STAGING_DIR, INCOMPLETE_FILE)


_HELD = weakref.WeakSet()        # the output_locks this process holds


def _drop_inherited_locks():
    """In a forked child: close the inherited descriptors of the output locks. The lock stays
    the parent's (flock: released when every descriptor of it is closed), and a child that
    outlives its killed parent never keeps DIR locked (issue 28 item 1)."""
    for lock in list(_HELD):
        if lock.fh is not None:
            with contextlib.suppress(OSError):
                lock.fh.close()
            lock.fh = None
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_drop_inherited_locks)


class output_lock:
    """An exclusive lock on DIR/.nwmr-cosim.lock (flock; released when the process ends, even
    on kill -9, and never held by a forked child): two commands never write into one output
    directory at the same time.

    Parameters
    ----------
    out : path
        The output directory (must exist).
    what : str
        The command, for the message ("sweep", "paper", "run").
    """

    def __init__(self, out, what="sweep"):
        self.path = Path(out) / LOCK_FILE
        self.what = what
        self.fh = None

    def __enter__(self):
        try:
            self.fh = open(self.path, "a+")
        except OSError as exc:
            if isinstance(exc, PermissionError) or exc.errno == errno.EROFS:
                # the user's choice of directory (not writable): exit 2
                raise UserError(f"output directory '{self.path.parent}' cannot be locked: "
                                f"{exc.strerror or exc}") from None
            # disk full, an I/O error: the machine's, not the input's (exit 1)
            raise EnvironmentFailure(f"output directory '{self.path.parent}' cannot be locked: "
                                     f"{exc.strerror or exc}") from None
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.close()
            raise UserError(f"another nwmr-cosim command is writing into '{self.path.parent}'; "
                            f"wait for it to end or give {self.what} another output directory") from None
        _HELD.add(self)
        try:
            check_owner(self.path.parent, self.what)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc):
        _HELD.discard(self)
        if self.fh is not None:
            self.fh.close()      # releases the lock
            self.fh = None


# commands whose sets may replace each other in one DIR (a `run` into a `paper` folder
# replaces its set: the same study); any other pair is refused (issue 28 item 6)
_FAMILY = {"paper": "paper", "run": "paper", "sweep": "sweep", "claims": "claims"}


def check_owner(out, command):
    """Refuse `command` into DIR when DIR holds the result set of a command of another kind
    (a `sweep` or `claims` into a `paper` folder would replace the paper's files by its own).

    Parameters
    ----------
    out : path
        The output directory.
    command : str
        "paper", "run", "sweep" or "claims".

    Raises
    ------
    UserError
        One line naming DIR, the command whose set it holds and its number of files.
    """
    doc = _manifest(out)
    if doc is None or not doc["files"]:
        return
    theirs = doc["command"]
    if _FAMILY.get(theirs, theirs) != _FAMILY.get(command, command):
        raise UserError(f"output directory '{out}' holds the results of `{theirs}` "
                        f"({len(doc['files'])} files, listed in {MANIFEST_FILE}); {command} "
                        f"never replaces another command's results: give {command} another "
                        "output directory")


def owned_outputs(out):
    """File names a previous run recorded as its own outputs in DIR (empty if none or the
    manifest is unreadable: then nothing is ever removed).

    Parameters
    ----------
    out : path

    Returns
    -------
    set of str
        Plain file names inside DIR.
    """
    doc = _manifest(out)
    if doc is None:
        return set()
    # an unfinished switch owns both its sets (recover_outputs could not complete it)
    return set(doc["files"]) | set(doc["remove"])


def _plain_names(names):
    """Only plain names of this directory: a manifest can never point outside it."""
    if not isinstance(names, list):
        return []
    return [n for n in names if isinstance(n, str) and n and os.path.basename(n) == n
            and n not in _RESERVED]


def _manifest(out):
    """DIR's manifest as {"command", "files", "remove", "state"}, or None (none, unreadable).
    A manifest without "state" (written before issue 21) was written after its set: complete."""
    try:
        doc = json.loads((Path(out) / MANIFEST_FILE).read_text(encoding="utf-8"))
        files = doc["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not isinstance(doc, dict):
        return None
    state = doc.get("state", "complete")
    return {"command": doc.get("command"), "files": _plain_names(files),
            "remove": _plain_names(doc.get("remove", [])),
            "state": state if state in ("complete", "switching", "incomplete") else "incomplete"}


def outputs_state(out):
    """"complete", "switching" (interrupted inside the switch: mixed, marked), "incomplete"
    (a switch that could not be completed) or None (no manifest) of DIR's output set."""
    doc = _manifest(out)
    return None if doc is None else doc["state"]


def replace_outputs(out, old, files, command):
    """Remove the previous run's outputs that this run did not rewrite, then record this run's.

    Parameters
    ----------
    out : path
        The output directory (locked).
    old : set of str
        owned_outputs(out) read before this run wrote anything.
    files : list of path
        The files this run wrote (inside out).
    command : str
        "paper" or "run", recorded in the manifest.

    Returns
    -------
    list of str
        The names removed.
    """
    out = Path(out)
    new = sorted({Path(f).name for f in files})
    removed = []
    for name in sorted(old - set(new)):
        p = out / name
        if p.is_file() and not p.is_symlink():
            try:
                p.unlink()
                removed.append(name)
            except OSError:
                pass             # a leftover is harmless; the report lists the current files
    atomic_write_json(out / MANIFEST_FILE, {"schema": 1, "command": command, "files": new})
    return removed


# ---- the staged set and its switch (issue 21 item 2) --------------------------------------------

def _fsync_dir(path):
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _move(src, dst):
    """One file of the switch (a rename inside DIR's file system: atomic per file)."""
    os.replace(src, dst)


def _remove_stale(path):
    if path.is_file() and not path.is_symlink():
        try:
            path.unlink()
            return True
        except OSError:
            pass             # a leftover is harmless; the manifest lists the current files
    return False


_INCOMPLETE_TEXT = (
    "This folder is between two sets of nwmr-cosim outputs: a `{command}` was killed while it\n"
    "replaced the previous set, so some files may be the previous run's and some the new run's.\n"
    "Do not use them. The next nwmr-cosim paper, run or claims into this folder completes the\n"
    "new set first (Python: nwmr_cosim.core.outputs.recover_outputs(DIR)).\n")


class _signals_deferred:
    """While active (main thread only), SIGINT and SIGTERM are held and delivered to their
    previous handlers on exit: the switch's few renames are never cut in half by Ctrl-C (a
    KeyboardInterrupt raised between two renames would leave a mix)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self):
        self.old, self.got = {}, []
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self.old[s] = signal.signal(s, lambda n, f: self.got.append(n))
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)
        if self.got:
            s = self.got[0]
            h = self.old.get(s)
            if callable(h):
                h(s, None)           # Ctrl-C: KeyboardInterrupt; SIGTERM as sigterm_as_interrupt
            elif h in (None, signal.SIG_DFL):
                os.kill(os.getpid(), s)


def _roll_forward(out, doc):
    """Complete a switch recorded in the manifest (state "switching"): every name of the new
    set still in the staging folder is moved into DIR, the old set's other names removed.
    Each step may have been done before (a repeated call is harmless). Returns the removed
    names; raises OSError when a file of the new set is in neither place."""
    stage = out / STAGING_DIR
    # the staging folder goes only after the set is recorded complete: without it, which
    # files in DIR are the new set's cannot be told
    if not stage.is_dir():
        missing = list(doc["files"])
    else:
        removed = [n for n in doc["remove"] if _remove_stale(out / n)]
        missing = []
        for name in doc["files"]:
            src = stage / name
            if os.path.lexists(src):
                _move(src, out / name)
            elif not (out / name).is_file():
                missing.append(name)
    if missing:
        atomic_write_json(out / MANIFEST_FILE, {"schema": 1, "command": doc["command"],
                                                "files": doc["files"], "remove": doc["remove"],
                                                "state": "incomplete"})
        raise FileNotFoundError(errno.ENOENT, f"{len(missing)} files of the new set are missing "
                                f"(e.g. {missing[0] if missing else STAGING_DIR}); the next run "
                                "into it replaces the set", str(out))
    _fsync_dir(out)
    try:
        (out / INCOMPLETE_FILE).unlink()
    except FileNotFoundError:
        pass
    atomic_write_json(out / MANIFEST_FILE, {"schema": 1, "command": doc["command"],
                                            "files": doc["files"], "state": "complete"})
    shutil.rmtree(stage, ignore_errors=True)
    return removed


def recover_outputs(out):
    """Bring DIR (locked by the caller) to a complete set: a switch that kill -9 interrupted
    (manifest state "switching") is completed; a staging folder never committed (the command
    was interrupted while it wrote) is discarded, with it the old set is the complete one.

    Returns
    -------
    str or None
        "completed", "discarded", "incomplete" (a switch whose staged files are gone: left
        marked, for the next set to replace) or None (nothing to do).
    """
    out = Path(out)
    doc = _manifest(out)
    if doc is not None and doc["state"] == "switching":
        try:
            _roll_forward(out, doc)
        except FileNotFoundError:
            # the staging folder was removed by hand: the set stays marked incomplete, and the
            # command that called this replaces it whole (owned_outputs names both sets)
            return "incomplete"
        return "completed"
    what = None
    if os.path.lexists(out / STAGING_DIR):
        if (out / STAGING_DIR).is_dir() and not (out / STAGING_DIR).is_symlink():
            shutil.rmtree(out / STAGING_DIR, ignore_errors=True)
        else:
            (out / STAGING_DIR).unlink()
        what = "discarded"
    if doc is not None and doc["state"] == "complete" and (out / INCOMPLETE_FILE).is_file():
        (out / INCOMPLETE_FILE).unlink()     # a marker of a completed switch
    return what


class staged_outputs:
    """Context manager (DIR locked by the caller): the staging folder DIR/.nwmr-staging into
    which a command writes its whole set, and `commit`, the switch. Leaving without commit
    (an error, Ctrl-C, SIGTERM) removes the staging folder: DIR keeps its old set whole.

    Parameters
    ----------
    out : path
        The output directory.
    command : str
        "paper", "run" or "claims", recorded in the manifest.

    Attributes
    ----------
    path : Path
        The staging folder (write the set here, under its final names).
    old : set of str
        The previous set's names (owned_outputs after recover_outputs).
    """

    def __init__(self, out, command):
        self.out = Path(out)
        self.command = command
        self.path = self.out / STAGING_DIR
        self.old = set()
        self.committed = False

    def __enter__(self):
        recover_outputs(self.out)
        self.old = owned_outputs(self.out)
        self.path.mkdir()
        return self

    def commit(self, files):
        """Switch DIR to the staged set: record it (state "switching", the commit point), mark
        DIR incomplete, move each file in, remove the old set's other files, record it
        complete. SIGINT / SIGTERM are held meanwhile and raised once it is done.

        Parameters
        ----------
        files : list of path
            The files of the set, inside `path`.

        Returns
        -------
        list of str
            The names of the old set removed.
        """
        names = sorted({Path(f).name for f in files})
        for f in files:
            if Path(f).resolve().parent != self.path.resolve():
                raise ValueError(f"{f} is not in the staging folder {self.path}")
        _fsync_dir(self.path)
        doc = {"command": self.command, "files": names,
               "remove": sorted(self.old - set(names)), "state": "switching"}
        with _signals_deferred():
            atomic_write_json(self.out / MANIFEST_FILE, {"schema": 1, **doc})
            self.committed = True
            atomic_write_bytes(self.out / INCOMPLETE_FILE,
                               _INCOMPLETE_TEXT.format(command=self.command).encode())
            return _roll_forward(self.out, doc)

    def __exit__(self, *exc):
        if not self.committed:
            shutil.rmtree(self.path, ignore_errors=True)
