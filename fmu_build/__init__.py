"""Everything that turns the NWMR plant into FMUs: the variable table, the C sources and the
build driver (`python -m fmu_build -o DIR`)."""

from .build import MODEL_IDENTIFIER, BuildError, build_all, build_fmu  # noqa: F401
