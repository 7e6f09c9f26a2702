"""Test helper: the project's C host (tests/c_host/fmu_runner.c) built for each platform and run
there: natively on x86_64 Linux, under ``qemu-aarch64 -L /usr/aarch64-linux-gnu`` for aarch64
Linux, under wine for x86_64 Windows; and FMU binaries built from an FMU's own ``sources/``
(the files its buildDescription.xml / SourceFiles list, nothing else) with any compiler and flags.
No pytest in here (tests/test_platform_runs.py, tests/test_source_builds.py).

Wine: one prefix per process that asks for it (``Wine``; the tests keep one per pytest worker
for the whole session), its output to files and stdin from /dev/null (wine's server processes
inherit the caller's descriptors: through a pipe a run gains seconds or hangs), WINEDEBUG=-all,
every call bounded by a timeout.
"""

import os
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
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


@dataclass
class Wine:
    """One wine prefix (created on the first run, about 5 s and 700 MB) and its server."""
    prefix: Path

    def env(self):
        return dict(os.environ, WINEPREFIX=str(self.prefix), WINEDEBUG="-all",
                    WINEDLLOVERRIDES="mscoree,mshtml=")   # no Mono / Gecko installer at creation

    def stop(self):
        """Stop this prefix's wineserver (only ours: WINEPREFIX names it) and remove the prefix."""
        if self.prefix.exists():
            subprocess.run(["wineserver", "-k"], env=self.env(), stdin=subprocess.DEVNULL,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, check=False)
            shutil.rmtree(self.prefix, ignore_errors=True)


def windows_path(p):
    return "Z:" + str(Path(p).resolve()).replace("/", "\\")


def run_host(target, exe, fmu_dir, args=(), wine=None, inputs=None, workdir=None, timeout=300):
    """Run the host built for target on an extracted FMU: (return code, stdout, stderr).
    Output goes through files (wine hangs on pipes); stdin is /dev/null."""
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
                             env=wine.env() if wine is not None else None, cwd=workdir)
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


def run_case(target, exe, case, folder=None, wine=None, workdir=None):
    """(header, rows) of the host for target on one Case (binary from binaries/<folder>/)."""
    args = case.args() + (["--platform", folder] if folder else [])
    rc, text, err = run_host(target, exe, case.dir, args, wine=wine, inputs=case.inputs, workdir=workdir)
    assert rc == 0, f"{target} {case.kind} FMI {case.version} {case.experiment}: exit {rc}\n{err[-2000:]}"
    return text
