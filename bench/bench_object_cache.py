"""What the compiled-object cache saves (fmu_build/cache.py; issue 27 item 9): the same
`nwmr-cosim export-controller CKC` (every platform whose compiler is installed) three ways,
alternating, each in a cache folder of its own:

  off   NWMR_COSIM_OBJECT_CACHE=off: every object compiled (what every export did before)
  miss  an empty object cache: compiled, preprocessed for the key and stored
  hit   the cache the previous round filled: preprocessed for the key, then linked

CPU is user + sys of the command and of every compiler it waited for.

    python bench/bench_object_cache.py [--repeat 5]
"""

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def export(cache, out, mode):
    env = dict(os.environ, NWMR_COSIM_CACHE=str(cache), PYTHONPATH=str(ROOT))
    env.pop("NWMR_COSIM_PLATFORMS", None)
    if mode == "off":
        env["NWMR_COSIM_OBJECT_CACHE"] = "off"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "export-controller", "CKC", "-o", str(out)],
                   check=True, stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL, env=env, timeout=600)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    print(time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "bench/bench_object_cache.py; load",
          " ".join(f"{x:.2f}" for x in os.getloadavg()))
    rows = {"off": [], "miss": [], "hit": []}
    with tempfile.TemporaryDirectory(prefix="nwmr-bench-oc-") as d:
        d = Path(d)
        for i in range(a.repeat):
            for mode in ("off", "miss", "hit"):
                cache = d / f"{mode}-{i}" if mode != "hit" else d / f"miss-{i}"
                # the CasADi-built FMU cache would hide the export's work: a fresh one each time
                shutil.rmtree(cache / "native", ignore_errors=True)
                rows[mode].append(export(cache, d / f"{mode}-{i}.fmu", mode))
    for mode, r in rows.items():
        wall = [w for w, _ in r]
        cpu = [c for _, c in r]
        print(f"  {mode:4s}  wall best {min(wall):6.2f} s median {statistics.median(wall):6.2f} s   "
              f"CPU best {min(cpu):6.2f} s median {statistics.median(cpu):6.2f} s")
    off = statistics.median(c for _, c in rows["off"])
    hit = statistics.median(c for _, c in rows["hit"])
    miss = statistics.median(c for _, c in rows["miss"])
    print(f"  CPU median: hit / off = {hit / off:.2f}, miss / off = {miss / off:.2f}")


if __name__ == "__main__":
    sys.exit(main())
