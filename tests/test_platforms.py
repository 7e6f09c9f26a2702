"""Issue 26: every native FMU carries x86_64-linux, x86_64-windows and aarch64-linux binaries
(those whose compiler is installed), which load on glibc 2.17 and later and export exactly the
FMI functions of their version plus the documented extras.

The binaries are read with binutils (`objdump -T`, `nm -D`, `objdump -p`), not with the
builder's own tables; the FMI functions expected come from the FMI headers fmpy ships.
"""

import dataclasses
import re
import shutil
import subprocess
import zipfile

import numpy as np
import pytest

import fmu_build.build as B
from nwmr_cosim import cli
from platform_fmus import available_platforms, binaries, build_platform_fmus, missing_tool
from shared_builds import shared

HEADERS = B.fmi_headers()
# the documented extras beyond the FMI functions (docs/export.md, "Platforms")
EXTRAS = {"plant": set(), "controller": set(), "loop": {"nwmr_closed_loop_run", "nwmr_closed_loop_batch"}}


def fmi_functions(version):
    """The functions the FMI headers declare for export (FMI2_Export / FMI3_Export)."""
    text = (HEADERS / f"fmi{version}Functions.h").read_text()
    return set(re.findall(rf"FMI{version}_Export\s+\w+\s+(fmi{version}\w+)\s*;", text))


def test_fmi_function_lists_are_read():
    assert len(fmi_functions(2)) == 44 and "fmi2DoStep" in fmi_functions(2)
    assert len(fmi_functions(3)) == 75 and "fmi3DoStep" in fmi_functions(3)


# ---------------------------------------------------------------- choosing platforms

def test_resolve_platforms_names_order_and_host(monkeypatch):
    monkeypatch.delenv(B.PLATFORMS_ENV, raising=False)
    assert B.resolve_platforms("host") == (B.HOST,)
    assert B.resolve_platforms([B.HOST, B.HOST]) == (B.HOST,)
    monkeypatch.setenv(B.PLATFORMS_ENV, "host")
    assert B.resolve_platforms(None) == (B.HOST,)
    avail = available_platforms()
    if len(avail) > 1:
        assert B.resolve_platforms(",".join(reversed(avail))) == avail    # PLATFORMS order


@pytest.mark.parametrize("bad", ["x86_64-darwin", "win64", "", "x86_64-linux,arm"])
def test_unknown_platform_is_a_user_error(bad):
    with pytest.raises(B.PlatformError, match="allowed: one or more of x86_64-linux, x86_64-windows, aarch64-linux"):
        B.resolve_platforms(bad)


def test_unknown_platform_on_the_command_line_exit_2_one_line_nothing_created(tmp_path, capsys):
    out = tmp_path / "fmus"
    assert cli.main(["build-fmu", "-o", str(out), "--platforms", "x86_64-darwin"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "x86_64-darwin" in err and "aarch64-linux" in err, err
    assert not out.exists()


@pytest.mark.parametrize("cmd", [["export-controller", "CKC"], ["export-reference", "circle"],
                                 ["export-container", "offset"], ["export-ssp", "offset"]])
def test_unknown_platform_in_an_export_exit_2_one_line_nothing_written(cmd, tmp_path, capsys):
    out = tmp_path / ("x.ssp" if cmd[0] == "export-ssp" else "x.fmu")
    assert cli.main([*cmd, "-o", str(out), "--platforms", "x86_64-linux,riscv64-linux"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'riscv64-linux' is unknown" in err, err
    assert list(tmp_path.iterdir()) == []


def test_pythonfmu_is_linux_only_and_says_so(tmp_path, capsys):
    out = tmp_path / "x.fmu"
    assert cli.main(["export-controller", "CKC", "-o", str(out), "--backend", "pythonfmu",
                     "--platforms", "aarch64-linux"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Linux-only" in err and "x86_64-linux" in err, err
    assert not out.exists()


@pytest.mark.slow
def test_the_plant_cache_keeps_one_fmu_per_platform_set(tmp_path, monkeypatch):
    """A cached host-only plant is never handed out for a request of more platforms."""
    from nwmr_cosim.fmi.plant import bundled_fmu
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path))
    avail = available_platforms()
    host = bundled_fmu(3)
    assert set(binaries(host)) == {B.HOST}
    every = bundled_fmu(3, platforms=avail)
    assert every != host and set(binaries(every)) == set(avail)
    stamp = (host.stat().st_mtime_ns, every.stat().st_mtime_ns)
    assert (bundled_fmu(3), bundled_fmu(3, platforms=list(reversed(avail)))) == (host, every)
    assert (host.stat().st_mtime_ns, every.stat().st_mtime_ns) == stamp      # reused, not rebuilt


@pytest.mark.slow
def test_two_builds_of_an_fmu_carry_the_same_binaries_for_every_platform(tmp_path):
    """A binary depends on the sources and flags only, not on the build folder or the time:
    the Windows DLL differed in every build (ld's image base from the output path, the link
    time in its headers) until the link fixed both."""
    avail = available_platforms()
    got = []
    for k in (1, 2):
        fmu = B.build_fmu(2, tmp_path / f"build{k}", platforms=avail)
        with zipfile.ZipFile(fmu) as z:
            got.append({n: z.read(n) for n in z.namelist() if n.startswith("binaries/")})
    assert len(got[0]) == len(avail)
    assert {n: len(b) for n, b in got[0].items()} == {n: len(b) for n, b in got[1].items()}
    differ = sorted(n for n in got[0] if got[0][n] != got[1][n])
    assert differ == [], f"{differ} differ between two builds of one FMU"

def _without_cross_compilers(monkeypatch):
    """The cross compilers as if not installed (a name that is on no PATH)."""
    gone = tuple(dataclasses.replace(p, cross_cc=f"nwmr-no-such-{p.name}-gcc") for p in B.PLATFORMS)
    monkeypatch.setattr(B, "PLATFORMS", gone)
    monkeypatch.setattr(B, "BY_NAME", {p.name: p for p in gone})
    return [p for p in gone if p.name != B.HOST]


def test_a_named_platform_without_its_compiler_is_one_line(monkeypatch, tmp_path, capsys):
    other = _without_cross_compilers(monkeypatch)[0]
    with pytest.raises(B.BuildError) as exc:
        B.resolve_platforms(other.name)
    msg = str(exc.value)
    assert "\n" not in msg and other.name in msg and other.package in msg
    out = tmp_path / "fmus"
    assert cli.main(["build-fmu", "-o", str(out), "--platforms", other.name]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and other.package in err and not out.exists()


@pytest.mark.slow
def test_default_leaves_out_a_missing_compiler_and_says_so(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv(B.PLATFORMS_ENV, raising=False)
    others = _without_cross_compilers(monkeypatch)
    path = B.build_fmu(3, tmp_path)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == len(others)
    for line, p in zip(err, others):
        assert p.name in line and p.package in line
    assert set(binaries(path)) == {B.HOST}
    doc = zipfile.ZipFile(path).read("documentation/platforms.txt").decode()
    assert all(p.name in doc and p.package in doc for p in others) and B.HOST in doc


# ---------------------------------------------------------------- the binaries

@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """Built once per run, shared by the xdist workers (read-only)."""
    return shared(tmp_path_factory, "platform_fmus", build_platform_fmus)


def _each_binary(fmus, want=None):
    for (kind, v), path in sorted(fmus.items()):
        for plat, (member, data) in sorted(binaries(path).items()):
            if want is None or want(B.BY_NAME[plat]):
                yield kind, v, plat, member, data


def _write(tmp_path, member, data):
    f = tmp_path / member.replace("/", "_")
    f.write_bytes(data)
    return f


@pytest.mark.exhaustive
@pytest.mark.slow
def test_every_fmu_holds_every_available_platform_in_the_standard_folder(fmus):
    avail = available_platforms()
    folders = {2: {"x86_64-linux": "linux64", "x86_64-windows": "win64", "aarch64-linux": "aarch64-linux"},
               3: {p: p for p in ("x86_64-linux", "x86_64-windows", "aarch64-linux")}}
    for (kind, v), path in fmus.items():
        names = zipfile.ZipFile(path).namelist()
        got = sorted(n for n in names if n.startswith("binaries/") and not n.endswith("/"))
        ident = got[0].rsplit("/", 1)[1].split(".")[0]
        suffix = {"x86_64-windows": ".dll"}
        assert got == sorted(f"binaries/{folders[v][p]}/{ident}{suffix.get(p, '.so')}" for p in avail), (kind, v, got)
        doc = zipfile.ZipFile(path).read("documentation/platforms.txt").decode()
        assert all(f"binaries/{folders[v][p]}/" in doc for p in avail), doc


@pytest.mark.exhaustive
@pytest.mark.slow
def test_linux_binaries_need_no_glibc_above_2_17(fmus, tmp_path):
    reason = missing_tool("objdump")
    if reason:
        pytest.skip(reason)
    seen = 0
    for kind, v, plat, member, data in _each_binary(fmus, lambda p: p.glibc):
        dump = subprocess.run(["objdump", "-T", str(_write(tmp_path, member, data))], capture_output=True,
                              text=True, check=True).stdout
        versions = {tuple(int(x) for x in m.split(".")) for m in re.findall(r"\(GLIBC_([0-9.]+)\)", dump)}
        assert versions and max(versions) <= (2, 17), (kind, v, plat, sorted(versions))
        seen += 1
    assert seen >= 6


def _elf_exports(path):
    out = subprocess.run(["nm", "-D", "--defined-only", str(path)], capture_output=True, text=True,
                         check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def _pe_exports(path):
    out = subprocess.run(["objdump", "-p", str(path)], capture_output=True, text=True, check=True).stdout
    table = out.split("[Ordinal/Name Pointer] Table", 1)
    assert len(table) == 2, "no export table"
    names = []
    for line in table[1].splitlines()[1:]:
        m = re.match(r"\s*\[\s*\d+\]\s+(\S+)$", line)
        if not m:
            break
        names.append(m.group(1))
    return set(names)


@pytest.mark.exhaustive
@pytest.mark.slow
def test_every_binary_exports_exactly_the_fmi_functions_and_the_extras(fmus, tmp_path):
    reason = missing_tool("nm", "objdump")
    if reason:
        pytest.skip(reason)
    kinds = set()
    for kind, v, plat, member, data in _each_binary(fmus):
        f = _write(tmp_path, member, data)
        got = _pe_exports(f) if plat.endswith("windows") else _elf_exports(f)
        want = fmi_functions(v) | EXTRAS[kind]
        assert got == want, (kind, v, plat, sorted(got - want), sorted(want - got))
        kinds.add((kind, plat))
    assert {k for k, _ in kinds} == set(EXTRAS)


# ---------------------------------------------------------------- the pins change no result

_LIBM_CHECK = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#define PIN(f) double f##_old(double); __asm__(".symver " #f "_old," #f "@" GLIBC);
PIN(exp) PIN(exp2) PIN(log) PIN(log2)
double pow_old(double, double); __asm__(".symver pow_old,pow@" GLIBC);
static unsigned long long s = 88172645463325252ULL;
static double rnd(double lo, double hi) {
    s ^= s << 13; s ^= s >> 7; s ^= s << 17;
    return lo + (hi - lo) * ((double)(s >> 11) / 9007199254740992.0);
}
static int same(double a, double b) { return memcmp(&a, &b, sizeof a) == 0; }
int main(int argc, char **argv) {
    long n = atol(argv[1]), bad = 0, i;
    for (i = 0; i < n; i++) {
        double x = rnd(-50.0, 50.0), y = rnd(1e-300, 1e3) * (i % 7 ? 1.0 : 1e-200), e = rnd(-8.0, 8.0);
        bad += !same(exp(x), exp_old(x)) + !same(exp2(x), exp2_old(x));
        bad += !same(log(y), log_old(y)) + !same(log2(y), log2_old(y));
        bad += !same(pow(y, e), pow_old(y, e)) + !same(pow(x, 3.0), pow_old(x, 3.0));
    }
    printf("%ld %ld\n", n, bad);
    return 0;
}
"""


@pytest.mark.slow
@pytest.mark.parametrize("plat", ["x86_64-linux", "aarch64-linux"])
def test_pinned_libm_gives_the_same_bits_as_the_current_one(plat, tmp_path):
    """The old symbol versions the binaries bind to and the current ones agree bit for bit on
    600000 arguments each (exp, exp2, log, log2, pow) on this machine's glibc."""
    p = B.BY_NAME[plat]
    cc = B.compiler_for(p)
    run = [] if plat == B.HOST else ["qemu-aarch64", "-L", "/usr/aarch64-linux-gnu"]
    reason = missing_tool(cc, *run[:1])
    if reason:
        pytest.skip(reason)
    (tmp_path / "c.c").write_text(_LIBM_CHECK)
    exe = tmp_path / "c"
    subprocess.run([cc, "-std=c99", "-O2", "-fno-builtin", f'-DGLIBC="{p.glibc}"', str(tmp_path / "c.c"),
                    "-o", str(exe), "-lm"], check=True)
    dump = subprocess.run(["objdump", "-T", str(exe)], capture_output=True, text=True).stdout
    assert f"({p.glibc}) exp" in dump and re.search(r"\(GLIBC_2\.(29|[3-9]\d)\)\s+exp\b", dump), dump
    out = subprocess.run(run + [str(exe), "100000"], capture_output=True, text=True, check=True,
                         timeout=300).stdout.split()
    assert out == ["100000", "0"], out


@pytest.mark.exhaustive
@pytest.mark.slow
def test_pinned_and_unpinned_closed_loop_run_the_same_bits(tmp_path):
    """A whole closed-loop run (plant, controller, reference: exp, pow, tanh, ...) of the
    shipped, pinned binary equals one built from the same sources without the pins."""
    from fmpy import extract, simulate_fmu
    from nwmr_cosim.export.closed_loop import export_closed_loop
    import fmu_build.loop_fmu as L
    fmu = export_closed_loop("offset", tmp_path / "offset.fmu", fmi_version=3, platforms="host")
    pinned = extract(str(fmu), unzipdir=str(tmp_path / "pinned"))
    unpinned = extract(str(fmu), unzipdir=str(tmp_path / "unpinned"))
    ident = next((tmp_path / "pinned" / "binaries" / B.HOST).iterdir()).name.split(".")[0]
    shutil.rmtree(tmp_path / "unpinned" / "binaries")
    B.compile_binaries(tmp_path / "unpinned" / "sources", L.sources(3), tmp_path / "unpinned", ident, 3,
                       "unpinned", platforms="host", warnings=L.WARNINGS, pin_glibc=False)
    so = lambda d: tmp_path / d / "binaries" / B.HOST / f"{ident}.so"   # noqa: E731
    dumps = [subprocess.run(["objdump", "-T", str(so(d))], capture_output=True, text=True).stdout
             for d in ("pinned", "unpinned")]
    assert "GLIBC_2.29" not in dumps[0] and "GLIBC_2.29" in dumps[1]    # the pins did something
    runs = [simulate_fmu(d, stop_time=20.0, output_interval=0.01) for d in (pinned, unpinned)]
    assert len(runs[0]) == 2001
    for name in runs[0].dtype.names:
        assert np.array_equal(runs[0][name].view(np.uint64), runs[1][name].view(np.uint64)), name
