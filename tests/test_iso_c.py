"""The C sources every exported FMU ships in sources/ are ISO C99: each file compiles with
``gcc -std=c99 -pedantic -Wall -Wextra -Werror`` (buildDescription.xml declares C99; a
zero-size array, which the reference, disturbance and user-controller FMUs once had, fails
here as MSVC would refuse it).

CasADi's generated file (sampled_casadi.c) is the one exception, and only for one warning:
its functions keep the calling convention (arg, res, iw, w, mem) whether they use every
argument or not, so -Wunused-parameter fires. It is compiled with -Wno-unused-parameter (as
fmu_build.sampled_fmu builds it) and the test checks that this is the only warning it gives.
"""

import re
import shutil
import subprocess
import zipfile

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.exhaustive,
              pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not on PATH")]

FLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror"]
CASADI_FILE = "sampled_casadi.c"


def _fmi_headers():
    from fmu_build.build import fmi_headers
    return fmi_headers()


def _sources(artefact, tmp_path):
    d = tmp_path / artefact.label.replace(":", "_")
    with zipfile.ZipFile(artefact.path) as z:
        for n in z.namelist():
            if n.startswith("sources/"):
                z.extract(n, d)
    return d / "sources"


def _cc(src, c_file, extra=()):
    cmd = ["gcc", *FLAGS, *extra, f"-I{_fmi_headers()}", f"-I{src}", "-c", str(src / c_file), "-o", "/dev/null"]
    return subprocess.run(cmd, capture_output=True, text=True)


def test_every_shipped_source_is_iso_c99(exported, tmp_path):
    fmus = [a for a in exported if a.kind != "ssp"]
    assert {a.kind for a in fmus} == {"plant", "controller", "user-controller", "reference", "disturbance"}
    compiled = 0
    for a in fmus:
        src = _sources(a, tmp_path)
        c_files = sorted(p.name for p in src.glob("*.c"))
        assert c_files, a.label
        for c in c_files:
            res = _cc(src, c, ("-Wno-unused-parameter",) if c == CASADI_FILE else ())
            assert res.returncode == 0, f"{a.label} {c}:\n{res.stderr}"
            compiled += 1
    assert compiled >= 60          # 20 FMUs, 3 to 5 C files each


def test_casadi_file_needs_only_unused_parameter_suppressed(exported, tmp_path):
    """Without -Werror, every diagnostic in CasADi's file is -Wunused-parameter (and nothing else
    in any file): the suppression hides nothing else."""
    seen = 0
    for a in exported:
        if a.kind not in ("controller", "user-controller", "reference", "disturbance"):
            continue
        src = _sources(a, tmp_path)
        res = _cc(src, CASADI_FILE, ("-Wno-error",))
        assert res.returncode == 0, res.stderr
        warnings = re.findall(r"warning: .*\[(-W[^\]]+)\]", res.stderr)
        assert set(warnings) <= {"-Wunused-parameter"}, f"{a.label}: {res.stderr}"
        seen += len(warnings)
    assert seen > 0        # the warning exists, so the suppression is needed


def test_zero_size_array_is_refused_by_the_flags(tmp_path):
    """The check can fail: the flags refuse the construct the sources once had."""
    (tmp_path / "z.c").write_text("#define N 0\nstruct s { double t; int I[N]; };\nint f(void) { return (int)sizeof(struct s); }\n")
    res = subprocess.run(["gcc", *FLAGS, "-c", str(tmp_path / "z.c"), "-o", "/dev/null"], capture_output=True, text=True)
    assert res.returncode != 0 and "zero-size array" in res.stderr
