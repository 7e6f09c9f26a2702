"""Ownership of an output directory: the lock that keeps two commands out of one directory,
and the manifest of the files a `paper` / `run` / `claims` wrote, so the next run into the
same directory removes its own stale outputs (a CSV of a controller no longer run, say) and
never a file it did not write.

A command writes its whole set of files into DIR/.nwmr-staging first and then switches
(`staged_outputs`). The live set is the folder DIR/.nwmr-set, and each result name in DIR is
a relative link into it (DIR/metrics.json -> .nwmr-set/metrics.json: the paths of
design.md stay valid); the switch swaps the two folders in one renameat2(RENAME_EXCHANGE)
(issue 28 item 8), so every file any reader opens through DIR is of one set, kill -9
included. What remains, and where RENAME_EXCHANGE is missing: `staged_outputs`. A folder
written before (the set's files in DIR itself) is converted by the next command into it,
its set kept whole all along (hard links). Two configurations are never mixed (issue 21).

    with output_lock(out, "run"), staged_outputs(out, "run") as stage:
        files = ...write the new outputs into stage.path...
        stage.commit(files)                      # the switch: remove old - new, record new
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import os
import shutil
import signal
import sys
import threading
import weakref
from pathlib import Path

from .errors import EnvironmentFailure, UserError
from .io import atomic_write_json

__all__ = ["output_lock", "check_owner", "owned_outputs", "staged_outputs", "recover_outputs",
           "outputs_state", "exchange_supported", "LOCK_FILE", "MANIFEST_FILE", "STAGING_DIR",
           "SET_DIR", "INCOMPLETE_FILE"]

LOCK_FILE = ".nwmr-cosim.lock"
MANIFEST_FILE = ".nwmr-outputs.json"
STAGING_DIR = ".nwmr-staging"
SET_DIR = ".nwmr-set"              # the live set; DIR's result names are links into it
_PREV_DIR = ".nwmr-previous"       # the old set for an instant, where RENAME_EXCHANGE is missing
_LINK_TMP = ".nwmr-link-"          # a new link before its rename over DIR/name (`_point`)
_MIGRATE_DIR = ".nwmr-migrating"   # a set of the layout before issue 28, linked into SET_DIR
INCOMPLETE_FILE = "NWMR-COSIM-INCOMPLETE.txt"     # written by versions before issue 28 only
_RESERVED = (".", "..", LOCK_FILE, MANIFEST_FILE, STAGING_DIR, SET_DIR, _PREV_DIR, _MIGRATE_DIR,
             INCOMPLETE_FILE)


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


def _manifest(out, path=None):
    """DIR's manifest as {"command", "files", "remove", "state"}, or None (none, unreadable).
    A manifest without "state" (written before issue 21) was written after its set: complete.
    DIR/.nwmr-outputs.json is a link to the live set's own manifest (SET_DIR/...), or, in a
    folder of the layout before issue 28, a regular file."""
    try:
        doc = json.loads((Path(path) if path else Path(out) / MANIFEST_FILE)
                         .read_text(encoding="utf-8"))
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


# ---- the staged set and its switch (issue 21 item 2, issue 28 item 8) --------------------------

def _fsync_dir(path):
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _move(src, dst):
    """One rename of the switch (inside DIR's file system: atomic)."""
    os.replace(src, dst)


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_SYS_RENAMEAT2 = {"x86_64": 316, "aarch64": 276, "armv7l": 382, "ppc64le": 357, "s390x": 347,
                  "riscv64": 276}
_UNSUPPORTED = {errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP}


def _libc_renameat2():
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None
    fn = getattr(libc, "renameat2", None)       # glibc >= 2.28
    if fn is not None:
        fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
        return fn
    nr = _SYS_RENAMEAT2.get(os.uname().machine)
    if nr is None or not hasattr(libc, "syscall"):
        return None
    return lambda *a: libc.syscall(nr, *a)


def _exchange(a, b):
    """Swap the directories a and b in one step (Linux renameat2 RENAME_EXCHANGE): a reader
    resolving b sees the old one or the new one, never neither. False where the kernel, the
    C library or the file system (some FUSE and network ones) do not support it."""
    if not sys.platform.startswith("linux"):
        return False
    fn = _libc_renameat2()
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    e = ctypes.get_errno()
    if e in _UNSUPPORTED:
        return False
    raise OSError(e, os.strerror(e), str(b))


def exchange_supported(directory):
    """Whether the switch of a set in `directory` is one RENAME_EXCHANGE (True) or the
    fallback of two renames (False): tried on two empty folders there."""
    d = Path(directory)
    a, b = d / ".nwmr-probe-a", d / ".nwmr-probe-b"
    try:
        a.mkdir()
        b.mkdir()
        return _exchange(a, b)
    finally:
        for x in (a, b):
            with contextlib.suppress(OSError):
                x.rmdir()


def _link_target(name):
    return f"{SET_DIR}/{name}"


def _is_ours(path, name):
    """DIR/name is the link this module makes (into SET_DIR, same name)."""
    try:
        return os.path.islink(path) and os.readlink(path) == _link_target(name)
    except OSError:
        return False


def _point(out, name):
    """DIR/name becomes the link SET_DIR/name (a new link renamed over whatever was there:
    a reader opens the old file or the link, never nothing)."""
    path = out / name
    if _is_ours(path, name):
        return
    tmp = out / f"{_LINK_TMP}{os.getpid()}-{threading.get_ident() % 100000}"
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    os.symlink(_link_target(name), tmp)
    _move(tmp, path)


def _live_names(out):
    """The names of the live set (SET_DIR's own manifest), or None without SET_DIR."""
    doc = _manifest(out, out / SET_DIR / MANIFEST_FILE)
    if doc is None:
        return None
    return [n for n in doc["files"] if os.path.lexists(out / SET_DIR / n)]


def _reconcile(out):
    """DIR's links are exactly the live set's: a link for each of its files and the manifest,
    none left for a name of another set (what a kill -9 between the links and the switch
    leaves). Returns the names whose links were removed."""
    for n in os.listdir(out):
        # a kill -9 between _point's symlink and its rename leaves the new link under its
        # temporary name (dangling once another set is live): never a result, always ours
        if n.startswith(_LINK_TMP) and os.path.islink(out / n):
            with contextlib.suppress(FileNotFoundError):
                (out / n).unlink()
    names = _live_names(out)
    if names is None:
        return []
    for n in names:
        _point(out, n)
    _point(out, MANIFEST_FILE)
    keep = set(names) | {MANIFEST_FILE}
    removed = []
    for n in sorted(os.listdir(out)):
        if n not in keep and _is_ours(out / n, n):
            with contextlib.suppress(FileNotFoundError):
                (out / n).unlink()
                removed.append(n)
    if outputs_state(out) == "complete":
        with contextlib.suppress(FileNotFoundError):
            (out / INCOMPLETE_FILE).unlink()     # a marker of the layout before issue 28
    return removed


class _signals_deferred:
    """While active (main thread only), SIGINT, SIGTERM and SIGHUP are held and delivered to
    their previous handlers on exit: the switch's few steps are never cut in half by Ctrl-C."""

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))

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


# -- folders written before issue 28: files in DIR itself ------------------------------------------

def _remove_stale(path):
    if path.is_file() and not path.is_symlink():
        try:
            path.unlink()
            return True
        except OSError:
            pass             # a leftover is harmless; the manifest lists the current files
    return False


def _legacy_roll_forward(out, doc):
    """Complete a switch of the layout before issue 28 that kill -9 interrupted (manifest
    state "switching": the new set's files moved one by one from the staging folder into
    DIR). Raises FileNotFoundError when a file of the new set is in neither place."""
    stage = out / STAGING_DIR
    if not stage.is_dir():
        missing = list(doc["files"])
    else:
        for n in doc["remove"]:
            _remove_stale(out / n)
        missing = []
        for name in doc["files"]:
            src = stage / name
            if os.path.lexists(src):
                os.replace(src, out / name)
            elif not (out / name).is_file():
                missing.append(name)
    if missing:
        atomic_write_json(out / MANIFEST_FILE, {"schema": 1, "command": doc["command"],
                                                "files": doc["files"], "remove": doc["remove"],
                                                "state": "incomplete"})
        raise FileNotFoundError(errno.ENOENT, f"{len(missing)} files of the new set are missing",
                                str(out))
    _fsync_dir(out)
    with contextlib.suppress(FileNotFoundError):
        (out / INCOMPLETE_FILE).unlink()
    atomic_write_json(out / MANIFEST_FILE, {"schema": 1, "command": doc["command"],
                                            "files": doc["files"], "state": "complete"})
    shutil.rmtree(stage, ignore_errors=True)


def _migrate(out):
    """A folder of the layout before issue 28 (the set's files in DIR, a regular manifest):
    its set is hard-linked into SET_DIR (the same files, so a reader sees that set all along)
    and each of DIR's names replaced by its link. Returns "completed" / "incomplete" when a
    legacy switch was completed or could not be, else None."""
    what = None
    doc = _manifest(out)
    if doc is not None and doc["state"] == "switching":
        try:
            _legacy_roll_forward(out, doc)
            what = "completed"
        except FileNotFoundError:
            what = "incomplete"
        doc = _manifest(out)
    shutil.rmtree(out / STAGING_DIR, ignore_errors=True)
    mig = out / _MIGRATE_DIR
    shutil.rmtree(mig, ignore_errors=True)
    mig.mkdir()
    names = []
    if doc is not None:
        # an incomplete legacy switch owns both its sets: the next set replaces them whole
        for n in sorted(set(doc["files"]) | set(doc["remove"])):
            src = out / n
            if src.is_file() and not src.is_symlink():
                try:
                    os.link(src, mig / n)
                except OSError:      # a file system without hard links: a copy
                    shutil.copy2(src, mig / n)
                names.append(n)
    # a legacy switch that could not be completed stays marked (NWMR-COSIM-INCOMPLETE.txt
    # too) until a complete set replaces it
    state = "incomplete" if doc is not None and doc["state"] == "incomplete" else "complete"
    atomic_write_json(mig / MANIFEST_FILE, {"schema": 2, "command": doc["command"] if doc else None,
                                            "files": names, "state": state})
    _fsync_dir(mig)
    os.rename(mig, out / SET_DIR)
    _fsync_dir(out)
    _reconcile(out)
    return what


def recover_outputs(out):
    """Bring DIR (locked by the caller) to one complete set with its links: a staging folder
    never switched is discarded (the live set stays), the fallback's two renames are finished,
    links of another set's names are removed, a folder of the layout before issue 28 is
    converted (a legacy switch that kill -9 interrupted is completed first).

    Returns
    -------
    str or None
        "completed" (a switch finished), "discarded" (a staging folder removed),
        "incomplete" (a legacy switch whose staged files are gone: its files stay, owned, for
        the next set to replace) or None (nothing to do).
    """
    out = Path(out)
    what = None
    live = out / SET_DIR
    prev = out / _PREV_DIR
    stage = out / STAGING_DIR
    if os.path.lexists(prev):
        # killed between the fallback's two renames: the staged set was complete (its
        # manifest is written before), so it goes in; else the previous one goes back
        if not live.is_dir():
            if _manifest(out, stage / MANIFEST_FILE) is not None:
                _move(stage, live)
                what = "completed"
            else:
                _move(prev, live)
        shutil.rmtree(prev, ignore_errors=True)
    if os.path.lexists(out / _MIGRATE_DIR) and not live.is_dir():
        shutil.rmtree(out / _MIGRATE_DIR, ignore_errors=True)
    if not live.is_dir():
        legacy = _manifest(out)
        if legacy is not None or os.path.lexists(stage):
            if legacy is None and os.path.lexists(stage):
                what = what or "discarded"
            got = _migrate(out)
            return got or what
        return what
    if os.path.lexists(stage):
        if stage.is_dir() and not stage.is_symlink():
            shutil.rmtree(stage, ignore_errors=True)
        else:
            stage.unlink()
        what = what or "discarded"
    _reconcile(out)
    return what


class staged_outputs:
    """Context manager (DIR locked by the caller): the staging folder DIR/.nwmr-staging into
    which a command writes its whole set, and `commit`, the switch. Leaving without commit
    (an error, Ctrl-C, SIGTERM) removes the staging folder: DIR keeps its old set whole.

    The layout (issue 28 item 8): the live set is the folder DIR/.nwmr-set with its own
    manifest, and each result name of DIR is a relative link into it (DIR/metrics.json ->
    .nwmr-set/metrics.json), so the paths readers use stay DIR/<name>. The switch swaps the
    staging folder and DIR/.nwmr-set in one renameat2(RENAME_EXCHANGE): every file a reader
    opens through DIR is of one set, kill -9 included, and no marker, no recovery is needed for
    the set to be whole. What remains: the set of names in DIR is not switched with it; links of
    the new set's new names are made just before the swap (until then they dangle: opening
    one fails, ENOENT, as for a file the old set does not have) and those of names only the old
    set had are removed just after it (dangling meanwhile). A kill -9 between leaves such
    dangling links until the next command into DIR. Where RENAME_EXCHANGE is missing (not
    Linux, a kernel before 3.15, a file system without it), the switch is two renames
    (.nwmr-set -> .nwmr-previous, .nwmr-staging -> .nwmr-set): between them every link
    dangles (no file at all, never a mix) and a kill -9 there is finished by the next command.

    Parameters
    ----------
    out : path
        The output directory.
    command : str
        "paper", "run", "claims" or "sweep", recorded in the manifest.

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
        """Switch DIR to the staged set: write its manifest into the staging folder, make the
        links of its new names, swap it with the live set, remove the links of the old set's
        other names and the old set. SIGINT / SIGTERM / SIGHUP are held meanwhile and raised
        once it is done.

        Parameters
        ----------
        files : list of path
            The files of the set, inside `path`.

        Returns
        -------
        list of str
            The names of the old set no longer in DIR.
        """
        names = sorted({Path(f).name for f in files})
        for f in files:
            if Path(f).resolve().parent != self.path.resolve():
                raise ValueError(f"{f} is not in the staging folder {self.path}")
        if MANIFEST_FILE in names or any(n in _RESERVED for n in names):
            raise ValueError(f"a reserved name in the set: {names}")
        atomic_write_json(self.path / MANIFEST_FILE, {"schema": 2, "command": self.command,
                                                      "files": names, "state": "complete"})
        _fsync_dir(self.path)
        out, live = self.out, self.out / SET_DIR
        with _signals_deferred():
            self.committed = True
            for n in names:              # dangling until the swap: the old set has no such file
                _point(out, n)
            _point(out, MANIFEST_FILE)
            if not live.is_dir():
                _move(self.path, live)
            elif _exchange(self.path, live):
                pass                     # the staging folder holds the old set now
            else:
                _move(live, out / _PREV_DIR)
                _move(self.path, live)
                shutil.rmtree(out / _PREV_DIR, ignore_errors=True)
            _fsync_dir(out)
            _reconcile(out)
            shutil.rmtree(self.path, ignore_errors=True)
        return sorted(self.old - set(names))

    def __exit__(self, *exc):
        if not self.committed:
            shutil.rmtree(self.path, ignore_errors=True)
