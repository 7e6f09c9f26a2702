"""The build cache: where built FMUs live (``cache_dir``) and the compiled objects that the
builds of ``build.compile_binaries`` share (``ObjectCache``).

Every native export compiles the same FMI layer, and a study or a test suite exports the same
controller many times; a C compiler at -O2 is most of an export's time (issue 27: 42 of the
60 CPU-s of tests/test_export_native.py were gcc). An object is stored under the sha256 of
what decides its bytes:

- the compiler's identity: its resolved path, size and mtime, and its ``--version`` and
  ``-dumpmachine`` output (a new gcc or another cross compiler is another key);
- the flags of the compile command, without the paths of its input and output;
- the preprocessed source (``-E -P``, with every header it includes, system headers too, and
  the ``-include``'d glibc pins), so an edited header or an upgraded libc is another key.

An entry is written to a temporary name and renamed (concurrent builds of xdist or dask
workers never see a half-written object), and it carries the sha256 of its bytes: a damaged
entry is compiled again and overwritten. A command whose preprocessing fails is compiled as
before (its error message comes from the compiler). ``NWMR_COSIM_OBJECT_CACHE=off`` turns the
cache off (the tests that interrupt a running compiler do).

Examples
--------
>>> import tempfile
>>> from fmu_build.cache import ObjectCache
>>> oc = ObjectCache(tempfile.mkdtemp())
>>> oc.get("0" * 64) is None          # nothing stored under that key
True
"""

import hashlib
import os
import shutil
import signal
import subprocess
import uuid
from pathlib import Path

__all__ = ["cache_dir", "ObjectCache", "object_cache", "compile_key"]

_CACHE_DIRS = {}      # (the environment cache_dir reads) -> Path
_IDENTITIES = {}      # compiler -> identity text (one query per process and compiler file)


def cache_dir():
    """Directory of built FMUs and compiled objects: $NWMR_COSIM_CACHE, else
    ~/.cache/nwmr-cosim.

    Returns
    -------
    Path
    """
    # read at every call (a test or a user may move it), but Path.home() and the Path cost
    # ~20 us, paid several times a run (issue 29): memoised on what they read
    env = os.environ
    key = (env.get("NWMR_COSIM_CACHE"), env.get("HOME"), env.get("USERPROFILE"))
    hit = _CACHE_DIRS.get(key)
    if hit is None:
        root = key[0] or Path.home() / ".cache" / "nwmr-cosim"
        hit = Path(root)
        if len(_CACHE_DIRS) > 16:
            _CACHE_DIRS.clear()
        _CACHE_DIRS[key] = hit
    return hit


def _run(cmd, env, timeout=120):
    """(returncode, stdout bytes) of cmd in a process group of its own; the group is killed if
    anything (Ctrl-C, a timeout) interrupts the wait, so no cc1 outlives its caller."""
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, env=env, process_group=0)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except BaseException:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except OSError:
            pass
        proc.wait()
        raise
    return proc.returncode, out


def _identity(compiler, env):
    path = shutil.which(compiler)
    if path is None:
        return None
    real = os.path.realpath(path)
    st = os.stat(real)
    key = (compiler, real, st.st_size, st.st_mtime_ns)
    hit = _IDENTITIES.get(key)
    if hit is None:
        texts = []
        for flag in ("--version", "-dumpmachine"):
            try:
                rc, out = _run([compiler, flag], env, timeout=60)
            except subprocess.TimeoutExpired:
                return None
            if rc != 0:
                return None
            texts.append(out.decode("utf-8", "replace"))
        hit = "\n".join([real, str(st.st_size), str(st.st_mtime_ns), *texts])
        _IDENTITIES[key] = hit
    return hit


def compile_key(cmd, env):
    """The key of one compile command ``[compiler, flags..., "-c", source, "-o", object]``, or
    None when it cannot be keyed (the compiler or its preprocessing fails).

    Parameters
    ----------
    cmd : list of str
        The command as ``build.compile_binaries`` runs it.
    env : dict
        Its environment (TMPDIR in the build's folder).

    Returns
    -------
    str or None
        64 hex digits.
    """
    ident = _identity(cmd[0], env)
    if ident is None:
        return None
    i = cmd.index("-c")
    source = cmd[i + 1]
    flags = cmd[1:i] + cmd[i + 4:]
    # the -include'd header lives in the build's temporary folder: its text is in the
    # preprocessed output, its path must not be in the key
    flags = ["-include" if f == "-include" else ("<include>" if k and flags[k - 1] == "-include" else f)
             for k, f in enumerate(flags)]
    try:
        rc, text = _run([cmd[0], *cmd[1:i], "-E", "-P", source, "-o", "-"], env)
    except subprocess.TimeoutExpired:
        return None
    if rc != 0:
        return None
    h = hashlib.sha256()
    for part in (ident, "\0".join(f for f in flags if not f.startswith("-I")), os.path.basename(source)):
        h.update(part.encode("utf-8", "surrogateescape") + b"\0\0")
    h.update(text)
    return h.hexdigest()


class ObjectCache:
    """Compiled objects by key, under ``root`` (``cache_dir()/objects`` for the builds).

    Parameters
    ----------
    root : str or Path
    """

    def __init__(self, root):
        self.root = Path(root)

    def _path(self, key):
        return self.root / key[:2] / f"{key}.o"

    def get(self, key):
        """The object's bytes, or None (not stored, or damaged: its sha256 does not match)."""
        try:
            data = self._path(key).read_bytes()
        except OSError:
            return None
        digest, body = data[:32], data[32:]
        if len(data) <= 32 or hashlib.sha256(body).digest() != digest:
            return None
        return body

    def put(self, key, body):
        """Store an object's bytes (atomically; an error of the cache's disk is not a build
        failure, so it is ignored)."""
        path = self._path(key)
        tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_bytes(hashlib.sha256(body).digest() + body)
            os.replace(tmp, path)
        except OSError:
            try:
                tmp.unlink()
            except OSError:
                pass


def object_cache():
    """The builds' ObjectCache, or None when ``NWMR_COSIM_OBJECT_CACHE`` is ``off`` (or 0)."""
    if os.environ.get("NWMR_COSIM_OBJECT_CACHE", "").strip().lower() in ("off", "0", "no", "false"):
        return None
    return ObjectCache(cache_dir() / "objects")
