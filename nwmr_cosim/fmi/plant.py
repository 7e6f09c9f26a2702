"""The plant FMU: where the built NWMRPlant FMUs live and how to get them.

`bundled_fmu()` builds the FMU from the C sources in `fmu_build/` the first time it is asked
for and keeps it in a cache keyed by a hash of those sources, so an edited model is rebuilt
and an unchanged one is not.

Examples
--------
>>> import os
>>> from nwmr_cosim.fmi.plant import bundled_fmu
>>> os.path.basename(bundled_fmu(fmi_version=2))
'NWMRPlant-fmi2.fmu'
"""

import contextlib
import fcntl
import hashlib
import os
import tempfile
from pathlib import Path

import fmu_build.build
from fmu_build.cache import cache_dir
from fmu_build.build import BuildError, PlatformError, build_all, build_fmu, platform_key, resolve_platforms

from ..core import args
from ..core.errors import EnvironmentFailure, UserError, UserTypeError, arg
from ..core.io import write_failure

FMI_VERSIONS = (2, 3)


def native_cache_dir():
    """Directory of the native controller and closed-loop FMUs: ``cache_dir()/native``.

    Returns
    -------
    Path
    """
    return cache_dir() / "native"


def check_platforms(platforms):
    """The platforms an export builds (``fmu_build.build.resolve_platforms``), checked once.

    Parameters
    ----------
    platforms : None, "host", str or iterable of str
        None: every platform whose compiler is installed (one line on stderr for each one left
        out); "host": this machine's; else names ("x86_64-linux,x86_64-windows,aarch64-linux").

    Returns
    -------
    tuple of str

    Raises
    ------
    UserError
        An unknown platform name (one line with the allowed ones).
    EnvironmentFailure
        A named platform whose compiler is not installed (one line naming its Debian package).
    """
    if platforms is not None and not isinstance(platforms, str) and not (
            isinstance(platforms, (list, tuple, set, frozenset))
            and all(isinstance(p, str) for p in platforms)):
        raise UserTypeError(f"{arg('platforms')} = {platforms!r} is not a list of names; allowed: "
                            "x86_64-linux, x86_64-windows, aarch64-linux or 'host'")
    try:
        return resolve_platforms(platforms)
    except PlatformError as exc:
        raise UserError(str(exc)) from None
    except BuildError as exc:
        raise EnvironmentFailure(str(exc)) from None


# -- verified cache entries (issue 28: a corrupted cached plant FMU was used for ever) ----------
# Every cached build gets its sha256 written beside it ("<file>.sha256") once it is in place;
# a cache entry is used only when its content still has that digest, else it is rebuilt. The
# check and the rebuild run under a lock per entry, so two processes never pair one build's
# file with another's digest.

def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _digest_path(path):
    return path.with_name(path.name + ".sha256")


def is_verified(path):
    """Whether the cached file at path is the one built there: it exists and its sha256 is the
    one recorded beside it at build time (a missing or unreadable record is no match).

    Parameters
    ----------
    path : Path

    Returns
    -------
    bool
    """
    try:
        want = _digest_path(path).read_text(encoding="ascii").strip()
        return _sha256(path) == want
    except (OSError, UnicodeDecodeError):
        return False


@contextlib.contextmanager
def _entry_lock(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    # not hidden: a dot file in the cache is a temporary of a build (tests look for none)
    with open(path.with_name(f"{path.name}.lock"), "a") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)      # released when the file closes
        yield


def verified_build(path, build):
    """path, a cached build: used as it is when ``is_verified``, else built again by
    ``build()`` (which must put a whole file at path, atomically) and its sha256 recorded
    beside it, under a lock of this entry.

    Parameters
    ----------
    path : Path
        The cache entry.
    build : callable
        Builds it; its exceptions pass through (the entry is then left unverified).

    Returns
    -------
    Path
    """
    path = Path(path)
    if is_verified(path):
        return path
    with _entry_lock(path):
        if not is_verified(path):            # another process may have built it meanwhile
            build()
            digest = _sha256(path)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".sha256.tmp",
                                       dir=path.parent)
            try:
                with os.fdopen(fd, "w", encoding="ascii") as fh:
                    fh.write(digest + "\n")
                os.chmod(tmp, 0o644)
                os.replace(tmp, _digest_path(path))
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
    return path


def bundled_fmu(fmi_version=2, platforms="host"):
    """Path of the plant FMU (model exchange + co-simulation), built on first use.

    Parameters
    ----------
    fmi_version : int
        2 or 3.
    platforms : "host", None, str or iterable of str
        The binaries it carries (``check_platforms``); the cache keeps one FMU per platform set,
        so a set never gets an FMU built for fewer platforms.

    Returns
    -------
    pathlib.Path
        Path of `NWMRPlant-fmi<fmi_version>.fmu`.

    Raises
    ------
    UserError
        The FMU cannot be built (no C compiler, a compiler error) or the cache
        directory cannot be written; the message names the directory and
        $NWMR_COSIM_CACHE, which moves it.

    Examples
    --------
    >>> nc.bundled_fmu(2).name
    'NWMRPlant-fmi2.fmu'
    >>> nc.bundled_fmu(4)
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: fmi_version = 4 is unknown; allowed: 2, 3
    """
    args.choice("fmi_version", fmi_version, FMI_VERSIONS)
    names = check_platforms(platforms)
    d = cache_dir() / fmu_build.build.source_digest()[:16] / platform_key(names)
    path = d / f"NWMRPlant-fmi{fmi_version}.fmu"
    if not is_verified(path):               # missing, or damaged since it was built: rebuilt
        try:
            verified_build(path, lambda: build_fmu(fmi_version, d, platforms=names))
        except BuildError as exc:
            raise UserError(f"the bundled plant FMU cannot be built into {d}: {exc}") from None
        except OSError as exc:
            raise UserError(f"the plant FMU cache {d} cannot be written ({exc.strerror or exc}); "
                            "set NWMR_COSIM_CACHE to a writable directory") from None
    return path


def fmu_digest(fmu=None):
    """What identifies a plant FMU's content, for result stores that must not mix two plants.

    Parameters
    ----------
    fmu : str or path or None
        A plant FMU file; None: the bundled plant.

    Returns
    -------
    str
        "bundled:<source digest>" (the bundled plant's cache key: its variable table and C
        sources), "sha256:<hex>" of the file, or "unreadable" (loading it then fails anyway).
    """
    if fmu is None:
        return f"bundled:{fmu_build.build.source_digest()[:16]}"
    h = hashlib.sha256()
    try:
        with open(fmu, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    except OSError:
        return "unreadable"
    return f"sha256:{h.hexdigest()}"


def build_fmus(outdir, platforms=None):
    """Build both plant FMUs (model exchange and co-simulation, with sources/) into outdir.

    Parameters
    ----------
    outdir : str or Path
        Created if missing; must be writable (else UserError).
    platforms : None, "host", str or iterable of str
        The binaries each FMU carries (``check_platforms``; default: every platform whose
        compiler is installed).

    Returns
    -------
    list of Path
        [NWMRPlant-fmi2.fmu, NWMRPlant-fmi3.fmu]

    Raises
    ------
    UserError
        outdir is not a path or cannot be written, a platform is unknown, or the C build fails
        (``UserTypeError`` for a wrong type).

    Examples
    --------
    >>> nc.build_fmus(None)
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserTypeError: outdir = None is not a path; allowed: ...
    """
    outdir = args.path("outdir", outdir, "a directory")
    if outdir.exists() and not outdir.is_dir():
        raise UserError(f"outdir = '{outdir}' is not a directory; allowed: a directory (created "
                        "if missing)")
    names = check_platforms(platforms)      # before the folder: a bad name creates nothing
    try:
        Path(outdir).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"output directory {outdir} cannot be created: {exc.strerror}") from None
    if not os.access(outdir, os.W_OK):
        raise UserError(f"output directory {outdir} is not writable")
    try:
        return build_all(outdir, platforms=names)
    except BuildError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:          # a full disk: the machine's (exit 1), naming the folder
        raise write_failure(exc, Path(outdir)) from None
