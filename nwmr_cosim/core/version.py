"""What this installation of the package is: its version and the folder its sources are in.

The front door re-exports ``__version__`` (``nc.__version__``); modules that need either read
them here, so none of them imports the package root (an arrow up through the front door).

Examples
--------
>>> from nwmr_cosim.core.version import __version__, package_dir
>>> __version__.count(".") >= 1, package_dir().name
(True, 'nwmr_cosim')
"""

from pathlib import Path

__all__ = ["__version__", "package_dir"]

__version__ = "0.1.0"       # also pyproject.toml's [project] version (tests/test_architecture.py)


def package_dir():
    """The folder of the ``nwmr_cosim`` sources this process imports.

    Returns
    -------
    pathlib.Path
        Absolute, symlinks resolved.

    Examples
    --------
    >>> (package_dir() / "__init__.py").is_file()
    True
    """
    return Path(__file__).resolve().parents[1]
