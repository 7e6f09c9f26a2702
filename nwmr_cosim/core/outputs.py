"""Ownership of an output directory: the lock that keeps two commands out of one directory,
and the manifest of the files a `paper` / `run` wrote, so the next run into the same
directory removes its own stale outputs (a CSV of a controller no longer run, say) and never
a file it did not write.

    with output_lock(out, "run"):
        old = owned_outputs(out)                 # what the previous run recorded as its own
        files = ...write the new outputs...
        replace_outputs(out, old, files, "run")  # remove old - new, record new
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
from pathlib import Path

from .errors import EnvironmentFailure, UserError
from .io import atomic_write_json

__all__ = ["output_lock", "owned_outputs", "replace_outputs", "LOCK_FILE", "MANIFEST_FILE"]

LOCK_FILE = ".nwmr-cosim.lock"
MANIFEST_FILE = ".nwmr-outputs.json"


class output_lock:
    """An exclusive lock on DIR/.nwmr-cosim.lock (flock; released when the process ends, even
    on kill -9): two commands never write into one output directory at the same time.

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
        return self

    def __exit__(self, *exc):
        self.fh.close()          # releases the lock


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
    try:
        doc = json.loads((Path(out) / MANIFEST_FILE).read_text(encoding="utf-8"))
        names = doc["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return set()
    # only plain names of this directory: a manifest can never point outside it
    return {n for n in names if isinstance(n, str) and n and os.path.basename(n) == n
            and n not in (".", "..", LOCK_FILE, MANIFEST_FILE)}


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
