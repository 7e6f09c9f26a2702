"""Artefacts built once per pytest run and shared by its xdist workers (the pytest-xdist recipe,
"Making session-scoped fixtures execute only once").

    @pytest.fixture(scope="session")
    def exported(tmp_path_factory):
        return shared(tmp_path_factory, "exported", export_all)   # export_all(directory) -> value

The first worker to ask builds into a folder under the run's common temporary directory
(``tmp_path_factory.getbasetemp().parent`` under xdist: one per run, so nothing outlives the
run's temporaries) while holding an ``fcntl.flock`` lock; the others wait for the lock (bounded)
and reuse the folder and the value the builder returned (pickled beside it). Without xdist the
folder is in the process's own basetemp: nothing to share.

The folder is keyed by the content of every source file of the repository (``tree_digest``):
a source edited while the run goes on gives another key, so a worker that sees the edit builds
its own artefacts instead of reusing ones built from the old sources. A builder that dies
leaves no "done" mark: the next worker removes what it left and builds again.

The artefacts are read-only for the tests: a test that changes one copies it into its tmp_path
first.
"""

import fcntl
import hashlib
import os
import pickle
import shutil
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE_DIRS = ("nwmr_cosim", "fmu_build", "examples", "models", "tests")
SOURCE_SUFFIXES = (".py", ".c", ".h", ".mo", ".toml", ".json", ".xml", ".csv", ".txt")
WAIT_S = 1800.0          # a build of every export takes under a minute on a quiet machine

_DIGEST = None


def tree_digest():
    """sha256 of the repository's sources (path and bytes of every source file of SOURCE_DIRS
    and pyproject.toml), computed once per process."""
    global _DIGEST
    if _DIGEST is None:
        h = hashlib.sha256()
        files = [ROOT / "pyproject.toml"]
        for d in SOURCE_DIRS:
            files += [p for p in (ROOT / d).rglob("*")
                      if p.suffix in SOURCE_SUFFIXES and "__pycache__" not in p.parts and p.is_file()]
        for p in sorted(files):
            h.update(str(p.relative_to(ROOT)).encode() + b"\0" + p.read_bytes() + b"\0")
        _DIGEST = h.hexdigest()[:16]
    return _DIGEST


def shared_root(tmp_path_factory):
    """The folder the workers of this run share (their basetemp's parent under xdist)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def _lock(path, wait_s):
    f = open(path, "a+")
    end = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return f
        except BlockingIOError:
            if time.monotonic() > end:
                f.close()
                raise TimeoutError(f"{path}: another worker held the build lock for more than "
                                   f"{wait_s:.0f} s") from None
            time.sleep(0.2)


def shared(tmp_path_factory, name, build, wait_s=WAIT_S):
    """build(folder) run once per run and source tree; its return value (picklable), for every
    worker that asks. `name` names the artefact (a folder name)."""
    root = shared_root(tmp_path_factory)
    folder = root / f"shared-{name}-{tree_digest()}"
    done = folder.with_name(folder.name + ".done")
    with _lock(folder.with_name(folder.name + ".lock"), wait_s):
        if done.exists():
            return pickle.loads(done.read_bytes())
        if folder.exists():
            shutil.rmtree(folder)                     # a builder died midway
        folder.mkdir(parents=True)
        value = build(folder)
        tmp = done.with_name(done.name + ".tmp")
        tmp.write_bytes(pickle.dumps(value))
        os.replace(tmp, done)
        return value
