"""The one file an export writes (.fmu or .ssp): one check shared by every export command.

    out = output_file(output, ".fmu", default="CKC.fmu")   # checked; nothing is created
    ...                                                     # trace and build
    write_output(out, data)                                 # parent made, written atomically

Every export (``export-controller``, ``export-reference``, ``export-ssp``,
``export-container``, both backends) checks its output with ``output_file`` before any work,
so the same mistake gets the same one line everywhere (exit 2): a name that does not end in
the lower-case extension, an existing directory in its place, a name too long for the file
system (with the room the temporary name needs), a parent that is a file or not writable.
Nothing is created by the check: the parent directory is made only when the file is written,
so a refused input leaves no folder behind.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..core import args

from ..core.errors import UserError
from ..core.io import atomic_write_bytes, ensure_output_dir, write_failure

__all__ = ["output_file", "prepare_parent", "write_output", "write_failure"]  # write_failure: core.io's

# the longest temporary name next to the output: core.io.atomic_write_bytes writes
# ".NAME.<8 random>.tmp", fmu_build.build.write_zip_atomically "NAME.<8 random>.part"
_TEMP_ROOM = 16


def _name_max(path):
    """NAME_MAX of the file system holding path (its first existing ancestor); 255 if unknown."""
    for p in (path, *path.parents):
        try:
            if p.is_dir():
                return os.pathconf(p, "PC_NAME_MAX")
        except (OSError, ValueError):
            return 255
    return 255


def output_file(output, suffix, default):
    """The checked Path of an export's output file; nothing is created.

    Parameters
    ----------
    output : str, Path or None
        What the user gave (-o); None or "" means `default`.
    suffix : {".fmu", ".ssp"}
        The extension the file must end in (lower case, as the FMI and SSP standards name it).
    default : str
        The file name when `output` is None.

    Returns
    -------
    Path

    Raises
    ------
    UserError
        One line naming the output and what is allowed.
    """
    p = args.path("output", output, f"a file name ending in {suffix}") \
        if output not in (None, "") else Path(default)
    allowed = f"allowed: a file name ending in {suffix}"
    name = p.name
    if not name.endswith(suffix):
        if name.lower().endswith(suffix):
            raise UserError(f"output '{p}' must end in {suffix} in lower case (the file "
                            f"extension importers look for); {allowed}")
        raise UserError(f"output '{p}' must end in {suffix}; {allowed}")
    if name == suffix:
        raise UserError(f"output '{p}' has no name before {suffix}; {allowed}")
    limit = _name_max(p.parent if str(p.parent) else Path(".")) - _TEMP_ROOM
    size = len(os.fsencode(name))
    if size > limit:
        raise UserError(f"output file name '{name[:40]}...{suffix}' is {size} bytes long; "
                        f"allowed: at most {limit} (the file system's limit, less room for the "
                        "temporary file it is written through)")
    try:
        if p.is_dir():
            raise UserError(f"output '{p}' is a directory; {allowed} (e.g. "
                            f"'{p / default}')")
        for a in p.parents:
            if os.path.lexists(a):
                if not a.is_dir():
                    raise UserError(f"output '{p}' cannot be written: '{a}' is not a directory")
                if not os.access(a, os.W_OK | os.X_OK):
                    raise UserError(f"output '{p}' cannot be written: '{a}' is not writable")
                break
    except OSError as exc:       # a path too long as a whole, a loop of symbolic links
        raise UserError(f"output '{p}' cannot be used: {exc.strerror or exc}") from None
    return p


def prepare_parent(path):
    """Create the parent directory of a checked output (just before it is written)."""
    ensure_output_dir(path.parent if str(path.parent) else ".")


def write_output(path, data):
    """Write data to a checked output atomically (its parent created first).

    A full disk or an I/O error is the machine's (EnvironmentFailure, exit 1); any other
    refusal of the file system is about the path given (UserError, exit 2).
    """
    prepare_parent(path)
    try:
        atomic_write_bytes(path, data)
    except OSError as exc:
        raise write_failure(exc, path) from None
    return path
