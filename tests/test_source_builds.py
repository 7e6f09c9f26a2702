"""Any build of an FMU's sources/ gives the shipped binary's numbers bit for bit (issue 26, item 5).

fmu_build/c/fp_contract.h, included first by every C file of the FMUs (the CasADi-generated
ones too), switches FMA contraction off for gcc, clang and MSVC. Each FMU kind (plant, AFNTSMDC
controller, closed loop; FMI 2 and 3) is rebuilt from exactly the files its buildDescription.xml
/ SourceFiles lists (no definitions, include path sources/ and the FMI headers) and run over the
disturbance experiment (2000 steps: payload and shock, the most sensitive of the three; see
tests/test_platform_runs.py) by the project's C host; the printed text must be the shipped
binary's:

- fmpy's own source build (fmpy.build.build_platform_binary: CMake, C99 = -std=gnu99, Release -O3);
- gcc -std=gnu99 -O3 -ffp-contract=fast on x86_64, and cross-built for aarch64 (run under qemu);
- clang with its default (-ffp-contract=on) on x86_64 and aarch64, -pedantic -Wall -Wextra -Werror;
- and, so that the test can fail: the same aarch64 gcc build with fp_contract.h emptied differs.
"""

import shutil
import subprocess
import sys

import pytest

import platform_hosts as P

pytestmark = [pytest.mark.slow, pytest.mark.exhaustive]      # ~6 FMU exports, ~30 builds, qemu runs

GCC_FAST = ["-std=gnu99", "-O3", "-ffp-contract=fast"]
CLANG = ["-std=gnu99", "-O3", "-pedantic", "-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter",
         "-Wno-unused-function"]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("source_builds")


@pytest.fixture(scope="module")
def host_x86(work):
    return P.build_host("x86_64-linux", work)


@pytest.fixture(scope="module")
def cases(work, host_x86):
    return P.experiment_cases(work, host_x86, experiments=("disturbance",))


@pytest.fixture(scope="module")
def shipped(cases, host_x86, work):
    """The shipped x86_64 Linux binary's run of each case (the host's text)."""
    return {k: P.run_case("x86_64-linux", host_x86, c, workdir=work) for k, c in cases.items()}


def copy_case(case, work, tag):
    """The case with its extracted FMU copied (a build must not touch the shipped folder)."""
    d = work / f"{case.dir.name}-{tag}"
    if not d.exists():
        shutil.copytree(case.dir, d)
    return P.Case(**{**case.__dict__, "dir": d})


KEYS = [(k, v) for k in P.KINDS for v in (2, 3)]


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake is not on PATH (Debian: apt-get install cmake)")
@pytest.mark.parametrize("kind, version", KEYS)
def test_fmpy_cmake_build_equals_shipped(cases, shipped, host_x86, work, kind, version):
    case = copy_case(cases[kind, version, "disturbance"], work, "cmake")
    lib = next(p for p in (case.dir / "binaries").rglob("*.so") if P.platform_of(p) == "x86_64-linux")
    before = lib.read_bytes()
    build_dir = work / f"b-{case.dir.name}"
    build_dir.mkdir(exist_ok=True)
    # in a child: CMake's output goes to its pipes, not into pytest's
    # fmpy's CMake project ignores buildDescription's <Library name="m"/> (FMI 2 cannot say it):
    # the importer's -lm, as docs/export.md says, through CMake's own variable
    res = subprocess.run([sys.executable, "-c", "import sys; from fmpy.build import build_platform_binary; "
                          "build_platform_binary(sys.argv[1], sys.argv[2], "
                          "cmake_options={'CMAKE_C_STANDARD_LIBRARIES:STRING': '-lm'})", str(case.dir), str(build_dir)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert lib.read_bytes() != before      # CMake's build replaced it
    assert P.run_case("x86_64-linux", host_x86, case, workdir=work) == shipped[kind, version, "disturbance"]


@pytest.mark.parametrize("kind, version", KEYS)
def test_gcc_gnu99_fp_contract_fast_equals_shipped(cases, shipped, host_x86, work, kind, version):
    case = cases[kind, version, "disturbance"]
    folder = P.build_from_sources(case.dir, "x86_64-linux", GCC_FAST, folder="x86_64-gnu99-fast")
    assert P.run_case("x86_64-linux", host_x86, case, folder, workdir=work) == shipped[kind, version, "disturbance"]


@pytest.mark.parametrize("kind, version", KEYS)
def test_aarch64_gcc_fp_contract_fast_equals_shipped(cases, shipped, work, kind, version):
    reason = P.missing("aarch64-linux")
    if reason:
        pytest.skip(reason)
    host = P.build_host("aarch64-linux", work)
    case = cases[kind, version, "disturbance"]
    folder = P.build_from_sources(case.dir, "aarch64-linux", GCC_FAST, folder="aarch64-gnu99-fast")
    assert P.run_case("aarch64-linux", host, case, folder, workdir=work) == shipped[kind, version, "disturbance"]


@pytest.mark.parametrize("kind", P.KINDS)
def test_without_the_pragma_aarch64_drifts(cases, shipped, work, kind):
    """The control: the same aarch64 build with fp_contract.h emptied contracts a * b + c into
    fmadd and leaves the shipped numbers (so the equalities above are the pragma's doing)."""
    reason = P.missing("aarch64-linux")
    if reason:
        pytest.skip(reason)
    host = P.build_host("aarch64-linux", work)
    case = copy_case(cases[kind, 3, "disturbance"], work, "nopragma")
    (case.dir / "sources" / "fp_contract.h").write_text("/* emptied by the test */\n")
    folder = P.build_from_sources(case.dir, "aarch64-linux", GCC_FAST, folder="aarch64-no-pragma")
    assert P.run_case("aarch64-linux", host, case, folder, workdir=work) != shipped[kind, 3, "disturbance"]


@pytest.mark.skipif(shutil.which("clang") is None, reason="clang is not on PATH (Debian: apt-get install clang)")
@pytest.mark.parametrize("kind, version", KEYS)
def test_clang_werror_build_equals_shipped(cases, shipped, host_x86, work, kind, version):
    """clang accepts the pragma with -pedantic -Wall -Wextra -Werror and, with its default
    contraction (on: within a statement), gives the shipped numbers on x86_64 and aarch64.
    (clang's -ffp-contract=fast overrides every pragma by its documentation: not covered.)"""
    case = cases[kind, version, "disturbance"]
    folder = P.build_from_sources(case.dir, "x86_64-linux", CLANG, folder="x86_64-clang", cc="clang")
    assert P.run_case("x86_64-linux", host_x86, case, folder, workdir=work) == shipped[kind, version, "disturbance"]
    if P.missing("aarch64-linux"):
        return
    host = P.build_host("aarch64-linux", work)
    folder = P.build_from_sources(case.dir, "aarch64-linux", ["--target=aarch64-linux-gnu", *CLANG],
                                  folder="aarch64-clang", cc="clang")
    assert P.run_case("aarch64-linux", host, case, folder, workdir=work) == shipped[kind, version, "disturbance"]


def test_project_build_passes_werror_with_the_pragma(tmp_path):
    """fp_contract.h compiles silently under the project's ISO flags with gcc (both cross
    compilers too) and clang: -std=c99 -pedantic -Wall -Wextra -Werror."""
    from fmu_build.build import C_DIR
    src = tmp_path / "t.c"
    src.write_text('#include "fp_contract.h"\n#include <math.h>\ndouble f(double a, double b, double c) '
                   "{ return a * b + c + sqrt(a); }\n")
    for cc in ("gcc", "clang", "aarch64-linux-gnu-gcc", "x86_64-w64-mingw32-gcc"):
        if shutil.which(cc) is None:
            continue
        res = subprocess.run([cc, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", f"-I{C_DIR}", "-c",
                              str(src), "-o", str(tmp_path / f"{cc}.o")], capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, (cc, res.stderr)
        if cc == "aarch64-linux-gnu-gcc":     # and it does stop the contraction
            asm = subprocess.run([cc, "-std=gnu99", "-O3", "-ffp-contract=fast", f"-I{C_DIR}", "-S", "-o", "-",
                                  str(src)], capture_output=True, text=True, timeout=60, check=True).stdout
            assert "fmul" in asm and "fmadd" not in asm
