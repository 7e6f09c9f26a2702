"""Test helper: the project's C host (tests/c_host/fmu_runner.c) built for each platform and run
there: natively on x86_64 Linux, under ``qemu-aarch64 -L /usr/aarch64-linux-gnu`` for aarch64
Linux, under wine for x86_64 Windows; and FMU binaries built from an FMU's own ``sources/``
(the files its buildDescription.xml / SourceFiles list, nothing else) with any compiler and flags.
No pytest in here (tests/test_platform_runs.py, tests/test_source_builds.py).

Wine: one prefix for the whole pytest run, shared by its xdist workers (``Wine.shared``: the
first worker creates it under a lock file, the others wait for it, with a bound; wine runs
several processes on one prefix), its output to files and stdin from /dev/null (wine's server
processes inherit the caller's descriptors: through a pipe a run gains seconds or hangs),
WINEDEBUG=-all, every call bounded by a timeout.
"""

import fcntl
import os
import re
import shutil
import subprocess
import time
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

C_HOST = Path(__file__).parent / "c_host"
# compiler, runner (argv prefix; None: runs here), FMI 2 and FMI 3 binary folders, file extension
TARGETS = {
    "x86_64-linux": ("gcc", (), "linux64", "x86_64-linux", ".so"),
    "aarch64-linux": ("aarch64-linux-gnu-gcc", ("qemu-aarch64", "-L", "/usr/aarch64-linux-gnu"),
                      "aarch64-linux", "aarch64-linux", ".so"),
    "x86_64-windows": ("x86_64-w64-mingw32-gcc", ("wine",), "win64", "x86_64-windows", ".dll"),
}
DEBIAN = {"gcc": "gcc", "aarch64-linux-gnu-gcc": "gcc-aarch64-linux-gnu libc6-dev-arm64-cross",
          "x86_64-w64-mingw32-gcc": "gcc-mingw-w64-x86-64", "qemu-aarch64": "qemu-user", "wine": "wine"}
ELF_MACHINE = {62: "x86_64-linux", 183: "aarch64-linux"}


def installed():
    """The targets this machine can build and run."""
    return [t for t in TARGETS if missing(t) is None]


def missing(target):
    """One line naming what this machine lacks to build and run for target, or None."""
    cc, runner, *_ = TARGETS[target]
    for tool in (cc, *runner[:1]):
        if shutil.which(tool) is None:
            return f"{tool} is not on PATH (Debian: apt-get install {DEBIAN[tool]})"
    return None


def fmi_include():
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


def build_host(target, outdir):
    """tests/c_host/fmu_runner.c compiled for target into outdir; returns the executable."""
    cc = TARGETS[target][0]
    exe = Path(outdir) / f"fmu_runner-{target}{'.exe' if 'windows' in target else ''}"
    flags = ["-std=c99", "-O1", "-Wall", "-Wextra", "-Wno-format-truncation", "-Werror", f"-I{fmi_include()}"]
    if "windows" in target:
        libs = []
        flags.append("-D__USE_MINGW_ANSI_STDIO=1")    # printf's %.17g from mingw-w64, not msvcrt
    else:
        libs = ["-ldl", "-lm"]
        flags.append("-D_DEFAULT_SOURCE")
    res = subprocess.run([cc, *flags, "-o", str(exe), str(C_HOST / "fmu_runner.c"), *libs],
                         capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        raise RuntimeError(f"building the host for {target} failed:\n{res.stderr}")
    return exe


def platform_of(binary):
    """The target a shared library is built for (from its ELF / PE header), or None."""
    head = Path(binary).read_bytes()[:64]
    if head[:4] == b"\x7fELF":
        return ELF_MACHINE.get(int.from_bytes(head[18:20], "little"))
    if head[:2] == b"MZ":
        return "x86_64-windows"
    return None


def shipped_folder(fmu_dir, target):
    """The binaries/ folder of an extracted FMU that holds its binary for target, or None."""
    for f in sorted(Path(fmu_dir, "binaries").glob("*/*")):
        if f.is_file() and f.suffix in (".so", ".dll") and platform_of(f) == target:
            return f.parent.name
    return None


def listed_sources(fmu_dir):
    """(FMI version, model identifier, [C files]) that the FMU tells an importer to compile:
    buildDescription.xml (FMI 3) or the CoSimulation element's SourceFiles (FMI 2)."""
    root = ET.parse(Path(fmu_dir, "modelDescription.xml")).getroot()
    version = int(root.get("fmiVersion")[0])
    cs = root.find("CoSimulation")
    if version == 2:
        files = [f.get("name") for f in cs.find("SourceFiles")]
    else:
        bd = ET.parse(Path(fmu_dir, "sources", "buildDescription.xml")).getroot()
        conf = bd.find("BuildConfiguration")
        assert conf.get("modelIdentifier") == cs.get("modelIdentifier")
        assert not conf.findall(".//PreprocessorDefinition") and not conf.findall(".//IncludeDirectory")
        assert [(x.get("name"), x.get("external")) for x in conf.findall("Library")] == [("m", "true")]
        files = [f.get("name") for f in conf.iter("SourceFile")]
    return version, cs.get("modelIdentifier"), files


def build_from_sources(fmu_dir, target, flags, folder=None, cc=None):
    """Compile exactly the listed sources of an extracted FMU (include path: sources/ and the
    FMI headers; no definitions) with `flags` into binaries/<folder>/ (default: the standard
    folder of target); returns the folder name. Every other .c in sources/ must be #included by a
    listed one (else an importer could not know it)."""
    version, ident, files = listed_sources(fmu_dir)
    src = Path(fmu_dir, "sources")
    others = {p.name for p in src.glob("*.c")} - set(files)
    included = set()
    for f in files:
        included |= set(re.findall(r'#include\s*"([^"]+\.c)"', (src / f).read_text()))
    assert others <= included, f"sources/ holds {sorted(others - included)}, neither listed nor included"
    cc = cc or TARGETS[target][0]
    folder = folder or TARGETS[target][2 if version == 2 else 3]
    ext = TARGETS[target][4]
    out = Path(fmu_dir, "binaries", folder)
    out.mkdir(parents=True, exist_ok=True)
    objdir = Path(fmu_dir).parent / f"obj-{Path(fmu_dir).name}-{target}-{abs(hash(tuple(flags)))}"
    objdir.mkdir(exist_ok=True)
    objs = []
    pic = [] if "windows" in target else ["-fPIC"]
    for f in files:
        obj = objdir / (Path(f).stem + ".o")
        res = subprocess.run([cc, *flags, *pic, f"-I{src}", f"-I{fmi_include()}", "-c", str(src / f), "-o", str(obj)],
                             capture_output=True, text=True, timeout=300)
        if res.returncode != 0:
            raise RuntimeError(f"compiling {f} for {target} with {flags} failed:\n{res.stderr}")
        objs.append(str(obj))
    target_flags = [f for f in flags if f.startswith("--target")]     # clang cross builds
    res = subprocess.run([cc, *target_flags, "-shared", "-o", str(out / (ident + ext)), *objs, "-lm"],
                         capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        raise RuntimeError(f"linking {ident} for {target} failed:\n{res.stderr}")
    return folder


@contextmanager
def locked(path, timeout):
    """Hold an exclusive flock on `path` (created if missing) for the with-block; waits at most
    `timeout` seconds for another process to release it (TimeoutError naming the file)."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{path}: still locked by another process after {timeout} s") from None
                time.sleep(0.05)
        yield
    finally:
        os.close(fd)      # releases the lock


@dataclass
class Wine:
    """One wine prefix (about 5 s and 700 MB to create) and its server.

    ``Wine(prefix)``: created by its first run, for one process. ``Wine.shared(root, user)``: one
    prefix ``root/wineprefix`` for every process that names the same root (the pytest run's
    workers), created once by the first of them; each user is registered under
    ``root/wineprefix.users`` and the last one to ``release`` stops the server and removes it.
    """
    prefix: Path
    user: str | None = None
    timeout: float = 300.0

    @property
    def lock(self):
        return self.prefix.with_name(self.prefix.name + ".lock")

    @property
    def users(self):
        return self.prefix.with_name(self.prefix.name + ".users")

    @classmethod
    def shared(cls, root, user, timeout=300.0):
        """The prefix of everyone using `root`, created (wineboot) if this is the first user;
        waits at most `timeout` s for another user creating it."""
        w = cls(Path(root) / "wineprefix", str(user), timeout)
        with locked(w.lock, timeout):
            ready = w.prefix / ".nwmr-ready"
            if not ready.exists():
                shutil.rmtree(w.prefix, ignore_errors=True)     # a creation that failed half way
                w.prefix.mkdir(parents=True)
                log = w.prefix.parent / "wineboot.log"
                with open(log, "w") as f:
                    res = subprocess.run(["wineboot", "--init"], env=w.env(), stdin=subprocess.DEVNULL,
                                         stdout=f, stderr=f, timeout=timeout, check=False)
                if res.returncode != 0:
                    raise RuntimeError(f"wineboot --init for {w.prefix} exited {res.returncode} (log: {log})")
                ready.write_text("created by " + w.user + "\n")
            w.users.mkdir(exist_ok=True)
            (w.users / w.user).touch()
        return w

    def env(self):
        return dict(os.environ, WINEPREFIX=str(self.prefix), WINEDEBUG="-all",
                    WINEDLLOVERRIDES="mscoree,mshtml=")   # no Mono / Gecko installer at creation

    def release(self):
        """A shared prefix: unregister this user; the last one stops the server and removes the
        prefix. A private one: stop it."""
        if self.user is None:
            return self.stop()
        with locked(self.lock, self.timeout):
            (self.users / self.user).unlink(missing_ok=True)
            if not any(self.users.iterdir()):
                self.stop()

    def stop(self):
        """Stop this prefix's wineserver (only ours: WINEPREFIX names it) and remove the prefix."""
        if self.prefix.exists():
            subprocess.run(["wineserver", "-k"], env=self.env(), stdin=subprocess.DEVNULL,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, check=False)
            shutil.rmtree(self.prefix, ignore_errors=True)


def windows_path(p):
    return "Z:" + str(Path(p).resolve()).replace("/", "\\")


def run_host(target, exe, fmu_dir, args=(), wine=None, inputs=None, workdir=None, timeout=300, env=None):
    """Run the host built for target on an extracted FMU: (return code, stdout, stderr).
    Output goes through files (wine hangs on pipes); stdin is /dev/null. `env`: variables added
    to the environment."""
    cc, runner, *_ = TARGETS[target]
    args = [str(a) for a in args]
    paths = (windows_path if wine is not None else str)
    argv = [*runner, str(exe), paths(fmu_dir), *args]
    if inputs is not None:
        argv += ["--inputs", paths(inputs)]
    workdir = Path(workdir or Path(fmu_dir).parent)
    out, err = workdir / f"host-{target}.out", workdir / f"host-{target}.err"
    with open(out, "w") as fo, open(err, "w") as fe:
        res = subprocess.run(argv, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe, timeout=timeout,
                             env={**(wine.env() if wine is not None else os.environ), **(env or {})}, cwd=workdir)
    return res.returncode, out.read_text(), err.read_text()


def parse_rows(text):
    """(header, rows) of the host's CSV."""
    lines = text.strip().splitlines()
    head = lines[0].split(",")
    return head, np.array([[float(x) for x in line.split(",")] for line in lines[1:]])


def write_inputs(path, t, columns):
    """An --inputs file: time and {name: values}, one row per communication point, %.17g."""
    names = list(columns)
    with open(path, "w") as f:
        f.write(",".join(["time", *names]) + "\n")
        for n in range(len(t)):
            f.write(",".join(f"{v:.17g}" for v in [t[n], *(columns[k][n] for k in names)]) + "\n")
    return path


# ---------------------------------------------------------------- the paper's three experiments

EXPERIMENTS = ("offset", "load", "disturbance")
KINDS = ("plant", "controller", "closed_loop")
CONTROLLER = "AFNTSMDC"
PLANT_INPUTS = ("tau_R", "tau_L", "F_d", "T_d")
CONTROLLER_INPUTS = ("x", "y", "phi", "v", "omega", "x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r", "domega_r")


@dataclass
class Case:
    """One FMU run over one experiment: the extracted FMU, its NAME=VALUE sets, its --inputs
    file (or None), the number of steps and the step."""
    kind: str
    version: int
    experiment: str
    fmu: Path
    dir: Path
    sets: list
    inputs: Path | None
    steps: int
    step: float

    def args(self):
        return ["--steps", self.steps, "--step", repr(self.step), *self.sets]


def experiment_cases(workdir, host_x86, versions=(2, 3), experiments=EXPERIMENTS, platforms="host"):
    """{(kind, version, experiment): Case} for the plant, the AFNTSMDC controller and the closed
    loop, FMI 2 and 3, over the paper's three experiments.

    The closed-loop FMU of each experiment is run by the x86_64 Linux host; its rows give the
    plant's inputs (the torques and disturbance it applied over [t_n, t_n+1]: row n + 1) and the
    controller's (the posture and reference at t_n: row n), so the plant and the controller FMUs
    each run the experiment alone. `platforms`: the binaries the FMUs carry (the exports'
    argument; the suite's default is the host's only, tests/conftest.py)."""
    import fmpy
    from fmu_build.build import build_fmu
    from nwmr_cosim.export.closed_loop import export_closed_loop
    from nwmr_cosim.export.fmus import export_controller
    from nwmr_cosim.scenario.scenario import builtin
    workdir = Path(workdir)

    def extract(path):
        return Path(fmpy.extract(str(path), unzipdir=str(workdir / path.stem)))
    out = {}
    for v in versions:
        plant = build_fmu(v, workdir / f"plant{v}", platforms=platforms)
        ctrl = export_controller(CONTROLLER, workdir / f"{CONTROLLER}_fmi{v}.fmu", fmi_version=v,
                                 platforms=platforms)
        plant_dir, ctrl_dir = extract(plant), extract(ctrl)
        for e in experiments:
            sc = builtin(e)
            n, h = sc.n_steps, sc.step
            loop = export_closed_loop(e, workdir / f"loop_{e}_fmi{v}.fmu", CONTROLLER, v, platforms=platforms)
            loop_dir = extract(loop)
            out["closed_loop", v, e] = Case("closed_loop", v, e, loop, loop_dir, [], None, n, h)
            rc, text, err = run_host("x86_64-linux", host_x86, loop_dir, out["closed_loop", v, e].args())
            assert rc == 0, err
            head, rows = parse_rows(text)
            col = {k: rows[:, i] for i, k in enumerate(head)}
            t = col["time"][:n]
            pin = write_inputs(workdir / f"plant_in_{e}_{v}.csv", t, {k: col[k][1:] for k in PLANT_INPUTS})
            cin = write_inputs(workdir / f"ctrl_in_{e}_{v}.csv", t, {k: col[k][:n] for k in CONTROLLER_INPUTS})
            psets = [f"{k}={float(col[k0][0])!r}" for k, k0 in (("x0", "x"), ("y0", "y"), ("phi0", "phi"))]
            psets += [f"{k}={float(val)!r}" for k, val in sc.plant.items()]
            out["plant", v, e] = Case("plant", v, e, plant, plant_dir, psets, pin, n, h)
            out["controller", v, e] = Case("controller", v, e, ctrl, ctrl_dir, [], cin, n, h)
    return out


def run_case(target, exe, case, folder=None, wine=None, workdir=None, env=None):
    """The host's output text for target on one Case (binary from binaries/<folder>/)."""
    args = case.args() + (["--platform", folder] if folder else [])
    rc, text, err = run_host(target, exe, case.dir, args, wine=wine, inputs=case.inputs, workdir=workdir, env=env)
    assert rc == 0, f"{target} {case.kind} FMI {case.version} {case.experiment}: exit {rc}\n{err[-2000:]}"
    return text


# glibc picks an FMA build of sin, cos, atan, exp, pow (and a few others) where the CPU has FMA
# (ifunc); this tunable makes it take the plain SSE2 build, as on an x86_64 CPU without FMA.
GLIBC_WITHOUT_FMA = {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA"}


def cpu_has_fma():
    """True where /proc/cpuinfo lists the fma flag (x86_64 Linux)."""
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags"))
    except (OSError, StopIteration):
        return False
    return "fma" in flags.split()


# ------------------------------------------- the C library's maths on the runs' own arguments

# the functions tests/c_host/libm_log.c logs and libm_eval.c evaluates, by their index there
LIBM_FUNCTIONS = ("sin", "cos", "atan", "exp", "expm1", "tanh", "nearbyint", "floor", "log", "pow", "sincos")
LIBM_CALL = np.dtype([("fn", "<i8"), ("a", "<f8"), ("b", "<f8")])
LIBM_RECORD = np.dtype([("fn", "<i8"), ("a", "<f8"), ("b", "<f8"), ("r1", "<f8"), ("r2", "<f8")])


def build_libm_log(outdir):
    """tests/c_host/libm_log.c as an LD_PRELOAD library for x86_64 glibc; returns its path."""
    so = Path(outdir) / "libm_log.so"
    res = subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
                          "-o", str(so), str(C_HOST / "libm_log.c"), "-ldl"], capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        raise RuntimeError(f"building libm_log.so failed:\n{res.stderr}")
    return so


def build_libm_eval(target, outdir):
    """tests/c_host/libm_eval.c for target, compiled and linked as the FMU binaries are (-O2;
    on Windows -static-libgcc, the C library's maths from libmingwex and msvcrt)."""
    cc = TARGETS[target][0]
    exe = Path(outdir) / f"libm_eval-{target}{'.exe' if 'windows' in target else ''}"
    libs = ["-static-libgcc"] if "windows" in target else ["-lm"]
    res = subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                          str(C_HOST / "libm_eval.c"), *libs], capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        raise RuntimeError(f"building libm_eval for {target} failed:\n{res.stderr}")
    return exe


def logged_libm_calls(host_x86, case, shim, workdir):
    """(output text, LIBM_RECORD array) of one x86_64 Linux run of `case` with every libm call
    its FMU makes logged (argument and glibc's result)."""
    log = Path(workdir) / f"libm-{case.kind}-{case.version}-{case.experiment}.bin"
    text = run_case("x86_64-linux", host_x86, case, workdir=workdir,
                    env={"LD_PRELOAD": str(shim), "NWMR_LIBM_LOG": str(log)})
    return text, np.fromfile(log, dtype=LIBM_RECORD)


def distinct_calls(records):
    """(LIBM_CALL array, (n, 2) results) of the distinct (function, arguments) of `records`, in
    the order of their first call (arguments compared bit for bit)."""
    calls = np.ascontiguousarray(records[["fn", "a", "b"]]).astype(LIBM_CALL)
    _, first = np.unique(calls.view(np.dtype((np.void, LIBM_CALL.itemsize))), return_index=True)
    first = np.sort(first)
    return calls[first], np.stack([records["r1"][first], records["r2"][first]], axis=1)


def evaluate_libm(target, exe, calls, workdir, wine=None, env=None):
    """(n, 2) results of the C library of target (libm_eval built by build_libm_eval) on `calls`."""
    inp, out = Path(workdir) / f"libm-calls-{target}.bin", Path(workdir) / f"libm-results-{target}.bin"
    calls.tofile(inp)
    paths = windows_path if wine is not None else str
    log = Path(workdir) / f"libm-eval-{target}.err"
    with open(log, "w") as f:
        res = subprocess.run([*TARGETS[target][1], str(exe), paths(inp), paths(out)], stdin=subprocess.DEVNULL,
                             stdout=f, stderr=f, timeout=300, cwd=workdir,
                             env={**(wine.env() if wine is not None else os.environ), **(env or {})})
    assert res.returncode == 0, f"libm_eval on {target}: exit {res.returncode}\n{log.read_text()[-2000:]}"
    return np.fromfile(out).reshape(-1, 2)


def differing_calls(calls, results, ref):
    """{function name: number of distinct calls whose result differs from ref} (bit for bit;
    any NaN equals any NaN)."""
    same = (results.view(np.uint64) == ref.view(np.uint64)) | (np.isnan(results) & np.isnan(ref))
    names, counts = np.unique(calls["fn"][~np.all(same, axis=1)], return_counts=True)
    return {LIBM_FUNCTIONS[n]: int(c) for n, c in zip(names, counts)}
