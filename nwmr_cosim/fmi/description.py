"""An FMU file's model description (fmpy's ``ModelDescription``), read once and kept.

``read_description`` refuses what is not an FMU file with one line (a directory, a device, a
file that is not a zip archive, a broken archive or XML) and keeps each description it parsed
in the cache directory, so that a command's first run neither imports lxml nor parses the XML
again (``fmi.instance`` opens FMUs with it; the Masters, controllers, whole-run FMUs and the
linearisation read it here).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
import zipfile

import fmpy
from fmpy import read_model_description
from fmpy.model_description import ModelDescription

from fmu_build.cache import cache_dir

from ..core.errors import UserError
from ..core.io import atomic_write_bytes, check_regular_file, framed, unframed

__all__ = ["read_description", "DESCRIPTIONS_KEPT"]


def read_description(path):
    """fmpy's ModelDescription of an FMU file; a missing / unreadable file is a UserError.

    A description read once is kept in the cache directory (``descriptions/``, at most
    DESCRIPTIONS_KEPT files, the ones used last), keyed by the file's identity (real path,
    device, inode, size, modification and change times, and the CRC-32 and size of its
    modelDescription.xml) and fmpy's and Python's versions: parsing one took fmpy about 5 ms
    plus 13 ms to import lxml, on the way to every command's first run, where unpickling the
    copy takes under 1 ms. A copy that is damaged (its sha256), unreadable or not a
    ModelDescription is ignored and written again."""
    path = str(path)
    if os.path.isdir(path):
        raise UserError(f"FMU '{path}' is a directory; give the .fmu file")
    check_regular_file(path, "FMU")     # /dev/zero is a character device, not missing
    if not zipfile.is_zipfile(path):
        raise UserError(f"FMU '{path}' cannot be read: not an FMU (not a zip archive)")
    copy = _description_copy(path)
    md = _read_copy(copy) if copy is not None else None
    if md is not None:
        return md
    try:
        md = read_model_description(path)
    except Exception as exc:  # fmpy raises plain Exceptions for broken archives / XML
        raise UserError(f"FMU '{path}' cannot be read: {exc}") from None
    if copy is not None:
        _write_copy(copy, md)
    return md


DESCRIPTIONS_KEPT = 64         # description copies in the cache; the least recently used go first
_DESCRIPTION_MAGIC = b"nwmr-cosim model description 1\n"


def _description_copy(path):
    """The cache file of the description of the FMU file at `path` as it is now, or None."""
    try:
        st = os.stat(path)
        # the stat alone could match another file: one copied over it with its mtime kept
        # (cp -p, rsync), or a new file on a reused inode within a coarse mtime tick; the
        # change time cannot be set back, and the archive's own CRC-32 and size of
        # modelDescription.xml name the very description (read from its central directory)
        with zipfile.ZipFile(path) as z:
            info = z.getinfo("modelDescription.xml")
        key = repr((os.path.realpath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns,
                    st.st_ctime_ns, info.CRC, info.file_size, fmpy.__version__,
                    sys.version_info[:2]))
        return cache_dir() / "descriptions" / f"{hashlib.sha256(key.encode()).hexdigest()}.pickle"
    except Exception:         # noqa: BLE001 - without a copy the file is parsed (and its fault said)
        return None


def _read_copy(copy):
    try:
        with open(copy, "rb") as fh:
            payload = unframed(_DESCRIPTION_MAGIC, fh.read())
        md = pickle.loads(payload) if payload is not None else None
    except Exception:         # noqa: BLE001 - a copy that cannot be read only costs speed
        return None
    if not isinstance(md, ModelDescription):
        return None
    try:
        os.utime(copy)        # the copies kept are the ones used last (DESCRIPTIONS_KEPT)
    except OSError:
        pass
    return md


def _write_copy(copy, md):
    try:
        copy.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(copy, framed(_DESCRIPTION_MAGIC,
                                        pickle.dumps(md, protocol=pickle.HIGHEST_PROTOCOL)))
        kept = sorted(copy.parent.glob("*.pickle"), key=lambda p: p.stat().st_mtime_ns)
        for old in kept[:-DESCRIPTIONS_KEPT]:
            old.unlink(missing_ok=True)
    except Exception:         # noqa: BLE001 - a copy that cannot be written only costs speed
        return
