"""Three platforms in one export vs one (issue 26, item 8; timings live here, never in tests).

  (a) `nwmr-cosim export-controller AFNTSMDC --platforms host`: today's export, this
      machine's binary only (the command's whole wall time: start-up, CasADi's trace and code
      generation, gcc, zip)
  (b) the same with `--platforms x86_64-linux,x86_64-windows,aarch64-linux` (every platform
      whose compiler is installed): the cross builds run at the same time as the native one
      (fmu_build.build.compile_binaries). Target: b / a <= 1.5.
  (c), (d) the compile step alone of that FMU's sources, in this process: the three platforms
      at once (c) and one after another (d), to show what building them at once saves.

Each pair is measured alternately (a, b, a, b, ...) and the best and the median of --repeat
are kept: the machine may be shared, and alternation keeps a load change from favouring one
side.

    python bench/bench_platforms.py [--repeat 7] [--fmi-version 3]
"""

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

from fmu_build import build as B
from fmu_build import sampled_fmu


# what is measured here is the compilers' work: kept objects (fmu_build/cache.py) would hide it
NO_OBJECT_CACHE = dict(os.environ, NWMR_COSIM_OBJECT_CACHE="off")
os.environ["NWMR_COSIM_OBJECT_CACHE"] = "off"      # compile_only's builds, in this process


def cli_export(out, fmi_version, platforms):
    """(wall s, CPU s of the command and its compilers)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "export-controller", "AFNTSMDC", "-o", str(out),
                    "--fmi-version", str(fmi_version), "--platforms", platforms],
                   check=True, stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL, env=NO_OBJECT_CACHE)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def compile_only(src, ident, fmi_version, platforms, root):
    t = time.perf_counter()
    B.compile_binaries(src, sampled_fmu.sources(fmi_version), root, ident, fmi_version, "bench",
                       platforms=platforms, file_warnings=sampled_fmu.FILE_WARNINGS)
    return time.perf_counter() - t


def stats(xs):
    return min(xs), statistics.median(xs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--fmi-version", type=int, choices=(2, 3), default=3)
    a = ap.parse_args(argv)
    plats = [p.name for p in B.PLATFORMS if p.name == B.HOST or __import__("shutil").which(B.compiler_for(p))]
    if len(plats) < 2:
        print("only this machine's compiler is installed: nothing to compare")
        return 1
    allp = ",".join(plats)
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        one, three = [], []
        for i in range(a.repeat):
            one.append(cli_export(td / f"a{i}.fmu", a.fmi_version, "host"))
            three.append(cli_export(td / f"b{i}.fmu", a.fmi_version, allp))
        with zipfile.ZipFile(td / "b0.fmu") as z:
            z.extractall(td / "x")
        ident = next((td / "x" / "binaries" / B.BY_NAME[B.HOST].folder(a.fmi_version)).iterdir()).stem
        src = td / "x" / "sources"
        par, seq = [], []
        for i in range(a.repeat):
            par.append(compile_only(src, ident, a.fmi_version, plats, td / f"p{i}"))
            seq.append(sum(compile_only(src, ident, a.fmi_version, [p], td / f"s{i}{p}") for p in plats))
    (a1, a2), (b1, b2) = stats([w for w, _ in one]), stats([w for w, _ in three])
    (c1, c2), (d1, d2) = stats(par), stats(seq)
    ca, cb = stats([c for _, c in one])[1], stats([c for _, c in three])[1]
    print(f"export-controller AFNTSMDC, FMI {a.fmi_version}, best / median of {a.repeat}, s "
          f"(platforms: {allp}; {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end)")
    print(f"  (a) --platforms host            {a1:6.2f} / {a2:6.2f}   CPU {ca:5.2f} (median)")
    print(f"  (b) --platforms {len(plats)} at once        {b1:6.2f} / {b2:6.2f}   CPU {cb:5.2f}   "
          f"b/a = {b1 / a1:.2f} / {b2 / a2:.2f} (target <= 1.5)")
    print(f"  compile only: (c) {len(plats)} at once {c1:6.2f} / {c2:6.2f}   (d) one after another "
          f"{d1:6.2f} / {d2:6.2f}   d/c = {d1 / c1:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
