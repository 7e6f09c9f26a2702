"""Everything that turns the NWMR plant into FMUs: the variable table, the C sources and the
build driver (`python -m fmu_build -o DIR`)."""

from .build import build_all, build_fmu, BuildError, MODEL_IDENTIFIER  # noqa: F401
