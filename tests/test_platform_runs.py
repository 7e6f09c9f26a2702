"""Every native FMU kind runs on every platform it is built for (issue 26, item 3).

The project's C host (tests/c_host/fmu_runner.c) is built for x86_64 Linux, aarch64 Linux
(aarch64-linux-gnu-gcc, run under ``qemu-aarch64 -L /usr/aarch64-linux-gnu``) and x86_64
Windows (x86_64-w64-mingw32-gcc, run under wine) and runs the plant, the AFNTSMDC controller
and the closed loop, FMI 2 and 3, over the paper's three experiments (2000 steps each):

- the plant and the controller FMUs run alone (inputs from the x86_64 run of the closed loop)
  reproduce the closed loop's posture and torques bit for bit: the runs below are the
  experiments, not an unrelated signal;
- aarch64 equals x86_64 Linux bit for bit (every column, the printed text itself);
- Windows differs only by the C library's maths (mingw's libmingwex and msvcrt / wine's
  ``tanh``, ``atan``): the plant the same bits, the controller within 1e-12 of each column's
  largest magnitude, the closed loop the same bits up to the C library's first different
  rounding and then, where the loop amplifies it (payload), no further than a 1-ulp change of
  the initial offset moves the Linux run itself (test_windows_within_the_c_librarys_maths); the
  measured differences are in docs/export.md;
- why no tighter bound: every libm call of the closed loops, evaluated by Windows' C library,
  differs from glibc only in sin / cos, atan and pow, the functions whose results glibc itself
  gives two ways, by CPU (test_windows_c_library_against_glibc_on_the_runs_own_calls), and the
  same Linux binary on glibc's plain (non-FMA) build leaves 1e-12 in the disturbance run as
  Windows does (test_x86_64_linux_itself_rounds_by_cpu).

The binaries are the ones each FMU ships (found by their ELF / PE header, so the FMI 2 aarch64
folder is whatever the export chose).
Without the cross compiler, qemu or wine the tests skip with one line naming the package.
"""

import os

import numpy as np
import pytest

import platform_hosts as P

pytestmark = [pytest.mark.slow, pytest.mark.exhaustive]     # builds ~10 FMUs and runs ~60 host runs (wine: ~5 s to start)

CROSS = ("aarch64-linux", "x86_64-windows")
WINDOWS_BOUND = 1e-12     # relative to the column's largest magnitude over the run


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("platform_runs")


@pytest.fixture(scope="module")
def host_x86(work):
    return P.build_host("x86_64-linux", work)


@pytest.fixture(scope="module")
def cases(work, host_x86):
    return P.experiment_cases(work, host_x86, platforms=P.installed())


@pytest.fixture(scope="module")
def x86_runs(cases, host_x86, work):
    return {k: P.run_case("x86_64-linux", host_x86, c, workdir=work) for k, c in cases.items()}


@pytest.fixture(scope="session")
def wine(tmp_path_factory):
    """One wine prefix for the whole pytest run: under xdist every worker's basetemp is a folder
    of the run's, so the prefix goes in their common parent (without xdist basetemp is the run's
    own); the first worker to get here creates it, the last to finish stops its server and
    removes it (platform_hosts.Wine.shared)."""
    if P.missing("x86_64-windows"):
        yield None
        return
    base, worker = tmp_path_factory.getbasetemp(), os.environ.get("PYTEST_XDIST_WORKER")
    w = P.Wine.shared(base.parent if worker else base, f"{worker or 'main'}-{os.getpid()}")
    yield w
    w.release()


def binary_folder(case, target):
    """The folder holding the binary for target that the FMU ships (every export carries each
    platform whose compiler is installed, and these tests run only where it is)."""
    folder = P.shipped_folder(case.dir, target)
    assert folder, f"{case.fmu.name} ships no {target} binary: {sorted(p.name for p in (case.dir / 'binaries').iterdir())}"
    return folder


def test_split_runs_reproduce_the_closed_loop(x86_runs):
    """The plant and the controller run alone on the closed loop's signals give its posture and
    torques bit for bit (so each FMU kind below runs the experiment itself)."""
    for (kind, v, e), text in x86_runs.items():
        if kind != "closed_loop":
            continue
        hl, loop = P.parse_rows(text)
        hp, plant = P.parse_rows(x86_runs["plant", v, e])
        hc, ctrl = P.parse_rows(x86_runs["controller", v, e])
        assert loop.shape == plant.shape[:1] + loop.shape[1:] and len(loop) == 2001
        for name in ("x", "y", "phi", "v", "omega"):
            assert np.array_equal(loop[:, hl.index(name)], plant[:, hp.index(name)]), (v, e, name)
        for name in ("tau_R", "tau_L"):      # the loop's row n + 1: the torque of the step from t_n
            assert np.array_equal(loop[1:, hl.index(name)], ctrl[1:, hc.index(name)]), (v, e, name)
        assert np.ptp(loop[:, hl.index("tau_R")]) > 0.1


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("kind", P.KINDS)
def test_aarch64_equals_x86_64_bit_for_bit(cases, x86_runs, work, kind, version):
    reason = P.missing("aarch64-linux")
    if reason:
        pytest.skip(reason)
    exe = P.build_host("aarch64-linux", work)
    for e in P.EXPERIMENTS:
        case = cases[kind, version, e]
        text = P.run_case("aarch64-linux", exe, case, binary_folder(case, "aarch64-linux"), workdir=work)
        assert text == x86_runs[kind, version, e], (kind, version, e)


def relative_differences(text, ref_text):
    """{column: max |a - b| / max |b|} of two host outputs of one run (same header, same rows)."""
    head, rows = P.parse_rows(text)
    ref_head, ref = P.parse_rows(ref_text)
    assert head == ref_head and rows.shape == ref.shape
    out = {}
    for j, name in enumerate(head[1:], start=1):
        scale = np.max(np.abs(ref[:, j]))
        out[name] = float(np.max(np.abs(rows[:, j] - ref[:, j])) / scale) if scale > 0 else float(
            np.max(np.abs(rows[:, j])))
    return out


ULP_OFFSETS = ("offset_x=-0.10000000000000002", "offset_x=-0.099999999999999992", "offset_y=-0.10000000000000002")


def one_ulp_envelope(host_x86, case, work):
    """{column: largest |difference|} that a 1-ulp change of the initial offset (-0.1 m, three
    ways) makes to the x86_64 Linux run of a closed loop: how far one rounding moves this loop."""
    _, ref = P.parse_rows(P.run_case("x86_64-linux", host_x86, case, workdir=work))
    env = None
    for change in ULP_OFFSETS:
        moved = P.Case(**{**case.__dict__, "sets": [change]})
        head, rows = P.parse_rows(P.run_case("x86_64-linux", host_x86, moved, workdir=work))
        d = np.max(np.abs(rows - ref), axis=0)
        env = d if env is None else np.maximum(env, d)
    return dict(zip(head, env))


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("kind", P.KINDS)
def test_windows_within_the_c_librarys_maths(cases, x86_runs, host_x86, work, wine, kind, version):
    """Windows (mingw-w64 DLL, wine's msvcrt) against x86_64 Linux, every column over the whole run.

    The plant: the same bits. The controller alone: within 1e-12 of each column's magnitude (a
    last-bit difference of tanh / atan / pow / exp, never fed back). The closed loop: the same
    bits until the first row where the C library rounds differently, and there within 1e-12
    (posture still identical); in the offset experiment within 1e-12 over the whole run. Under a
    payload (load, disturbance) the sliding-mode loop amplifies that one rounding: the Windows run
    then stays within twice what a 1-ulp change of the initial offset does on Linux itself."""
    reason = P.missing("x86_64-windows")
    if reason:
        pytest.skip(reason)
    exe = P.build_host("x86_64-windows", work)
    worst = {}
    for e in P.EXPERIMENTS:
        case = cases[kind, version, e]
        text = P.run_case("x86_64-windows", exe, case, binary_folder(case, "x86_64-windows"), wine=wine,
                          workdir=work)
        diff = relative_differences(text, x86_runs[kind, version, e])
        for name, d in diff.items():
            worst[name] = max(worst.get(name, 0.0), d)
        if kind == "plant":      # sin, cos, sqrt only: measured the same bits
            assert max(diff.values()) == 0.0, (e, diff)
        elif kind == "controller" or e == "offset":
            for name in ("x", "y", "phi", "tau_R", "tau_L"):
                if name in diff:
                    assert diff[name] <= WINDOWS_BOUND, (kind, version, e, name, diff[name])
            assert max(diff.values()) <= WINDOWS_BOUND, (kind, version, e, diff)
        if kind != "closed_loop":
            continue
        head, win = P.parse_rows(text)
        _, lin = P.parse_rows(x86_runs[kind, version, e])
        differing = np.nonzero(np.any(win != lin, axis=1))[0]
        assert len(differing), (e, "the C libraries round alike everywhere: this test no longer sees them")
        first = differing[0]
        scale = np.maximum(np.max(np.abs(lin), axis=0), 1e-300)
        assert np.max(np.abs(win[first] - lin[first]) / scale) <= WINDOWS_BOUND, (e, first)
        for name in ("x", "y", "phi"):
            assert win[first, head.index(name)] == lin[first, head.index(name)], (e, first, name)
        env = one_ulp_envelope(host_x86, case, work)
        for j, name in enumerate(head[1:], start=1):
            d = np.max(np.abs(win[:, j] - lin[:, j]))
            assert d <= max(2 * env[name], WINDOWS_BOUND * scale[j]), (e, name, d, env[name])
    print(f"windows {kind} FMI {version}: largest relative difference "
          + ", ".join(f"{k} {v:.3g}" for k, v in sorted(worst.items()) if v))


@pytest.mark.parametrize("version", [2, 3])
def test_x86_64_linux_itself_rounds_by_cpu(cases, x86_runs, host_x86, work, version):
    """Why the closed loop under a payload cannot hold 1e-12 to this machine's run on Windows:
    it does not hold on x86_64 Linux either. glibc runs an FMA build of sin, cos, atan and pow
    where the CPU has FMA (this machine) and a plain one elsewhere; the same shipped binary on
    glibc's plain build (GLIBC_TUNABLES, as on a CPU without FMA) differs in the last bit of
    some torques in the offset and load runs, and in the disturbance run the loop amplifies it
    beyond 1e-12 -- bounded, as Windows, by twice a 1-ulp change of the initial offset."""
    if not P.cpu_has_fma() or not os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc"):
        pytest.skip("needs glibc on an x86_64 CPU with FMA (glibc then has two builds to compare)")
    worst = {}
    for e in P.EXPERIMENTS:
        case = cases["closed_loop", version, e]
        text = P.run_case("x86_64-linux", host_x86, case, workdir=work, env=P.GLIBC_WITHOUT_FMA)
        diff = relative_differences(text, x86_runs["closed_loop", version, e])
        worst[e] = max(diff[k] for k in ("x", "y", "phi", "tau_R", "tau_L"))
        assert 0 < max(diff.values()), (e, "glibc's two builds round alike here: nothing to compare")
        head, plain = P.parse_rows(text)
        _, fma = P.parse_rows(x86_runs["closed_loop", version, e])
        env = one_ulp_envelope(host_x86, case, work)
        for j, name in enumerate(head[1:], start=1):
            d = np.max(np.abs(plain[:, j] - fma[:, j]))
            assert d <= max(2 * env[name], WINDOWS_BOUND * np.max(np.abs(fma[:, j]))), (e, name, d, env[name])
    assert worst["offset"] <= WINDOWS_BOUND and worst["disturbance"] > WINDOWS_BOUND, worst
    print(f"x86_64 Linux, glibc without FMA against with, FMI {version}: largest relative difference of "
          "posture and torques " + ", ".join(f"{e} {v:.3g}" for e, v in worst.items()))


# The functions whose results on Windows (mingw-w64's libmingwex, wine's msvcrt) differ from
# glibc's somewhere on the closed loops' own calls (docs/export.md, "Run on each platform").
WINDOWS_ROUNDS_DIFFERENTLY = {"sin", "cos", "sincos", "atan", "pow"}


def test_windows_c_library_against_glibc_on_the_runs_own_calls(cases, x86_runs, host_x86, work, wine):
    """Every libm call the three closed loops make (FMI 3, x86_64 Linux, logged by an LD_PRELOAD
    shim that changes no bit of the run), evaluated again by the C library of Windows and by
    glibc's plain (non-FMA) build: what the Windows runs differ by, call by call.

    Windows differs from this machine's glibc only in sin / cos, atan and pow, and glibc's own
    plain build differs from its FMA build (the one this CPU runs) in those same functions: no
    one implementation compiled into the Windows binaries can equal "x86_64 Linux", whose
    results depend on the CPU it runs on."""
    reason = P.missing("x86_64-windows")
    if reason:
        pytest.skip(reason)
    if not P.cpu_has_fma() or not os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc"):
        pytest.skip("needs glibc on an x86_64 CPU with FMA (glibc then has two builds to compare)")
    shim = P.build_libm_log(work)
    records = []
    for e in P.EXPERIMENTS:
        text, rec = P.logged_libm_calls(host_x86, cases["closed_loop", 3, e], shim, work)
        assert text == x86_runs["closed_loop", 3, e], (e, "the logging shim changed the run")
        records.append(rec)
    calls, glibc = P.distinct_calls(np.concatenate(records))
    called = {P.LIBM_FUNCTIONS[n] for n in np.unique(calls["fn"])}
    assert {"sincos", "atan", "pow"} <= called, called
    linux = P.build_libm_eval("x86_64-linux", work)
    assert P.differing_calls(calls, P.evaluate_libm("x86_64-linux", linux, calls, work), glibc) == {}, \
        "libm_eval does not call what the FMU calls"
    plain = P.differing_calls(calls, P.evaluate_libm("x86_64-linux", linux, calls, work, env=P.GLIBC_WITHOUT_FMA), glibc)
    windows = P.differing_calls(
        calls, P.evaluate_libm("x86_64-windows", P.build_libm_eval("x86_64-windows", work), calls, work, wine=wine), glibc)
    counts = {f: int(np.sum(calls["fn"] == P.LIBM_FUNCTIONS.index(f))) for f in sorted(called)}
    print(f"distinct libm calls of the three closed loops: {counts}; differing from glibc (FMA build): "
          f"Windows {windows}, glibc's plain build {plain}")
    assert windows and set(windows) <= WINDOWS_ROUNDS_DIFFERENTLY, windows
    assert set(plain) <= set(windows) and {"sincos", "atan", "pow"} <= set(plain), (plain, windows)
